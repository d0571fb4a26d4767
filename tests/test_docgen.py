"""docs/cli.md is what `python -m mbabench.docgen` writes from the Typer app today (regenerate it after a CLI change)."""

from mbabench import docgen


def test_cli_reference_is_current():
    assert docgen.DOC.read_text(encoding="utf-8") == docgen.render(), "docs/cli.md is stale: run python -m mbabench.docgen"


def test_cli_reference_covers_every_command():
    text = docgen.render()
    for command in ("tasks", "generate-demos", "train-expert", "eval-expert", "train", "eval", "sweep", "report",
                    "bench demos", "bench policy", "bench train", "bench eval"):
        assert f"## `mbabench {command}`" in text, command
    assert "| `--study <str>` |" in text  # options come from the app, with their types
