"""Every citation of a document, and every relative Markdown link, points to a file and section that exist.

Scanned: README.md, docs/, results/README.md (Markdown links and `docs/...md#anchor` mentions) and the
text of mbabench/, scripts/ and tests/ (comments and docstrings cite `docs/<file>.md#<anchor>`).
Anchors are GitHub's: the heading lowercased, punctuation dropped, spaces turned into hyphens, a
repeated heading numbered -1, -2, ...
"""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MARKDOWN = ["README.md", "results/README.md", "docs"]
CODE = ["mbabench", "scripts", "tests"]
CODE_SUFFIXES = {".py", ".sh", ".yaml"}

# A repository path to a Markdown file, read from the repository root, with an optional anchor.
ROOT_CITATION = re.compile(r"(?<![\w/.-])((?:docs|results)/[\w./-]*?\.md|README\.md|CHANGELOG\.md)(#[\w-]+)?")
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
# Citations in the style of notes kept outside the repository: a bare note name or a section sign.
STALE = re.compile(r"(?<![\w/])(?:protocol|vrl3|dexart|probe|style)\.md|\.md(?:#[\w-]+)? ?§|\bhabit [0-9]")
HEADING = re.compile(r"^#{1,6}\s+(.*?)\s*#*\s*$")
HTML_ANCHOR = re.compile(r"<a\s+(?:id|name)=\"([^\"]+)\"")


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: markup and punctuation dropped, lowercase, spaces -> '-'."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # a link's text only
    text = re.sub(r"[^\w\- ]", "", text.lower())
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    """The anchors a Markdown file defines (headings outside code fences, explicit <a id>)."""
    found: set[str] = set()
    seen: dict[str, int] = {}
    fenced = False
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.lstrip().startswith(("```", "~~~")):
            fenced = not fenced
            continue
        if fenced:
            continue
        found.update(HTML_ANCHOR.findall(line))
        m = HEADING.match(line)
        if m:
            base = slug(m.group(1))
            n = seen.get(base, 0)
            seen[base] = n + 1
            found.add(base if n == 0 else f"{base}-{n}")
    return found


def _files(root: Path, entries, suffixes) -> list[Path]:
    out = []
    for entry in entries:
        p = root / entry
        if p.is_file():
            out.append(p)
        elif p.is_dir():
            out.extend(sorted(f for f in p.rglob("*") if f.suffix in suffixes and f.is_file()))
    return out


def check(root: Path, skip: tuple[Path, ...] = ()) -> tuple[int, list[str]]:
    """(citations checked, problems) for the repository at `root`."""
    cache: dict[Path, set[str]] = {}
    problems: list[str] = []
    count = 0

    def resolve(where: str, target: Path, anchor: str | None) -> None:
        nonlocal count
        count += 1
        if not target.exists():
            problems.append(f"{where}: {target.relative_to(root) if target.is_relative_to(root) else target} does not exist")
        elif anchor and target.suffix == ".md":
            if target not in cache:
                cache[target] = anchors(target)
            if anchor not in cache[target]:
                problems.append(f"{where}: no section #{anchor} in {target.relative_to(root)}")

    def scan_text(path: Path, text: str, markdown: bool) -> None:
        for lineno, line in enumerate(text.splitlines(), 1):
            where = f"{path.relative_to(root)}:{lineno}"
            if STALE.search(LINK.sub("", line) if markdown else line):  # a Markdown link is checked below
                problems.append(f"{where}: citation of a note outside the repository or a § section: {line.strip()}")
            spans = []
            if markdown:
                for m in LINK.finditer(line):
                    spans.append(m.span(1))
                    target = m.group(1)
                    if re.match(r"^[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:
                        continue
                    file_part, _, anchor = target.partition("#")
                    resolve(where, (path.parent / file_part).resolve() if file_part else path, anchor or None)
            for m in ROOT_CITATION.finditer(line):
                if any(a <= m.start() < b for a, b in spans):
                    continue  # a link target, resolved above relative to its file
                resolve(where, root / m.group(1), m.group(2)[1:] if m.group(2) else None)

    for path in _files(root, MARKDOWN, {".md"}):
        scan_text(path, path.read_text(encoding="utf-8"), markdown=True)
    for path in _files(root, CODE, CODE_SUFFIXES):
        if path.resolve() not in skip:
            scan_text(path, path.read_text(encoding="utf-8"), markdown=False)
    return count, problems


def test_every_citation_and_link_resolves():
    count, problems = check(ROOT, skip=(Path(__file__).resolve(),))
    print(f"{count} citations and links checked")
    assert not problems, "\n".join(problems)
    assert count >= 100  # the scan found the citations it is meant to check


def test_slug_matches_github():
    assert slug("DexArt in DP3's fork") == "dexart-in-dp3s-fork"
    assert slug("Image Diffusion Policy (DP)") == "image-diffusion-policy-dp"
    assert slug("Stage 2: offline") == "stage-2-offline"
    assert slug("`mbabench train`") == "mbabench-train"
    assert slug("Top-5") == "top-5"


def test_broken_citations_are_reported(tmp_path):
    (tmp_path / "docs").mkdir()
    (tmp_path / "mbabench").mkdir()
    (tmp_path / "docs" / "a.md").write_text("# A\n\n## Same\n\n## Same\n\n```\n## Not a heading\n```\n"
                                            "[ok](a.md#same-1) [bad](a.md#not-a-heading) [gone](b.md)\n")
    (tmp_path / "README.md").write_text("See [a](docs/a.md#a) and `docs/a.md#nope`.\n")
    (tmp_path / "mbabench" / "m.py").write_text(
        "# docs/a.md#same is fine, docs/missing.md is not\n# protocol" + ".md §2 is stale, so is style.md habit" + " 3\n")
    count, problems = check(tmp_path)
    assert count == 7
    text = "\n".join(problems)
    assert "no section #not-a-heading in docs/a.md" in text
    assert "docs/b.md does not exist" in text
    assert "no section #nope in docs/a.md" in text
    assert "docs/missing.md does not exist" in text
    assert "mbabench/m.py:2" in text and len(problems) == 5
