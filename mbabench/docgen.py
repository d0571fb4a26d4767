"""The CLI reference, docs/cli.md, written from the Typer app itself so that it cannot drift from `--help`.

`python -m mbabench.docgen` rewrites docs/cli.md; `python -m mbabench.docgen --check` exits 1 when the
file differs from what the app would write (tests/test_docgen.py runs the same check in-process).
"""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from mbabench.cli import app
from mbabench.io import write_text

DOC = Path(__file__).resolve().parents[1] / "docs" / "cli.md"

HEADER = """# Command-line reference

Generated from the Typer app by `python -m mbabench.docgen`; do not edit it by hand (a test fails when
this file and the CLI disagree). `mbabench COMMAND --help` prints the same options."""


def _cell(text: str | None) -> str:
    """One Markdown line or table cell: whitespace collapsed, pipes and angle brackets escaped."""
    return " ".join((text or "").split()).replace("|", "\\|").replace("<", "&lt;").replace(">", "&gt;")


def _command(path: str, command, context_class) -> list[str]:
    """A command's section: its help, usage and one table row per option, as `--help` words them."""
    ctx = context_class(command, info_name=path)
    usage = command.get_usage(ctx).removeprefix("Usage: ")
    lines = [f"## `{path}`", "", _cell(command.help), "", "```", usage, "```", ""]
    records = [p.get_help_record(ctx) for p in command.get_params(ctx) if p.name != "help"]
    records = [r for r in records if r]
    if records:
        lines += ["| option | meaning |", "|---|---|"]
        lines += [f"| `{' '.join(names.split())}` | {_cell(help_text)} |" for names, help_text in records]
        lines.append("")
    return lines


def _walk(path: str, group, context_class) -> list[str]:
    lines: list[str] = []
    for name, sub in group.commands.items():  # the order the CLI declares them in
        if getattr(sub, "commands", None):
            lines += _walk(f"{path} {name}", sub, context_class)
        else:
            lines += _command(f"{path} {name}", sub, context_class)
    return lines


def render() -> str:
    """The whole reference: an index, then one section per command."""
    root = typer.main.get_command(app)
    body = _walk("mbabench", root, root.context_class)
    names = [line[4:-1] for line in body if line.startswith("## `")]
    index = [f"- [`{n}`](#{n.replace(' ', '-')})" for n in names]
    return "\n".join([HEADER, "", _cell(root.help), ""] + index + [""] + body).rstrip() + "\n"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    text = render()
    if "--check" in argv:
        if DOC.exists() and DOC.read_text(encoding="utf-8") == text:
            return 0
        print(f"{DOC.name} is stale: run python -m mbabench.docgen", file=sys.stderr)
        return 1
    write_text(DOC, text)
    print(f"wrote {DOC}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
