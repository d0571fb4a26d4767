"""`mbabench report --format html`: one self-contained static page per results folder.

The page holds Table 1, Table 2, the appendix (ours beside the paper), the predicted-motion table,
the learning curves and a per-task gallery of the latest rollout video of each policy, base and
+MBA side by side. Every figure and video is embedded (base64 data URIs) and the page loads
nothing else, so it can be mailed, archived or opened from any folder, offline.
"""

from __future__ import annotations

import base64
from html import escape
from pathlib import Path

from mbabench import constants as C
from mbabench.report.aggregation import PAIRS, method_name
from mbabench.report.render import to_html
from mbabench.report.tables import Table, task_title
from mbabench.results import RunKey

PAGE = "report.html"

_CSS = """
body { font: 14px/1.45 system-ui, sans-serif; margin: 24px auto; max-width: 1200px; padding: 0 16px; color: #222; }
h1 { font-size: 22px; } h2 { font-size: 18px; margin-top: 32px; border-bottom: 1px solid #ddd; }
table.results { border-collapse: collapse; margin: 8px 0 24px; font-size: 12px; }
table.results caption { caption-side: bottom; text-align: left; color: #555; padding-top: 6px; max-width: 1100px; }
table.results th, table.results td { padding: 2px 8px; text-align: right; border-bottom: 1px solid #eee; }
table.results th { background: #f4f4f4; text-align: center; }
table.results td.label { text-align: left; white-space: nowrap; }
table.results tr.section td { text-align: left; font-style: italic; background: #fafafa; }
table.results tr.rule td { border-bottom: 2px solid #bbb; padding: 0; }
.note { color: #888; font-size: 11px; } .missing { color: #bbb; }
.scroll { overflow-x: auto; }
.gallery { display: grid; grid-template-columns: repeat(auto-fill, minmax(540px, 1fr)); gap: 16px; }
.task { border: 1px solid #ddd; border-radius: 6px; padding: 8px; }
.task h3 { margin: 0 0 6px; font-size: 15px; }
.pair { display: flex; gap: 8px; }
figure { margin: 0; } figcaption { font-size: 12px; color: #444; }
video { width: 256px; height: 256px; background: #000; display: block; }
.none { width: 256px; height: 256px; display: flex; align-items: center; justify-content: center; background: #f4f4f4; color: #999; }
img.curves { max-width: 100%; }
.nav { font-size: 13px; } .nav a { color: #2255aa; text-decoration: none; }
"""


def _data_uri(path: Path, mime: str) -> str:
    return f"data:{mime};base64,{base64.b64encode(Path(path).read_bytes()).decode('ascii')}"


def latest_video(results: Path, summary, task: str, policy: str) -> tuple[Path, int] | None:
    """The most recently written MP4 of any seed of (task, policy), and its seed."""
    found = []
    for r in summary[(summary["task"] == task) & (summary["policy"] == policy)].itertuples():
        folder = RunKey(r.task, r.policy, r.profile, int(r.seed), int(r.demo_seed)).folder(results)
        found += [(p.stat().st_mtime, p.name, p, int(r.seed)) for p in (folder / C.RUN_VIDEOS).glob("*.mp4")]
    if not found:
        return None
    _, _, path, seed = max(found)
    return path, seed


def _video_figure(results: Path, summary, task: str, policy: str) -> str:
    found = latest_video(results, summary, task, policy)
    name = escape(method_name(policy))
    if found is None:
        return f"<figure><div class=none>no video</div><figcaption>{name}</figcaption></figure>"
    path, seed = found
    src = _data_uri(path, "video/mp4")
    return (f'<figure><video controls loop muted playsinline preload="metadata" src="{src}"></video>'
            f"<figcaption>{name}, seed {seed}: {escape(path.stem)}</figcaption></figure>")


def gallery(results: Path, summary) -> str:
    """Per task, the latest video of each policy pair that has one, base left and +MBA right."""
    from mbabench.report.paired import default_pairs

    pairs = [*PAIRS, *(p for p in default_pairs(summary["policy"]) if p not in PAIRS)]  # plug-ins after the paper's
    parts = []
    for task in sorted(summary["task"].unique()):
        policies = set(summary[summary["task"] == task]["policy"])
        rows = []
        for base, mba in pairs:
            if not ({base, mba} & policies):
                continue
            if latest_video(results, summary, task, base) is None and latest_video(results, summary, task, mba) is None:
                continue
            rows.append(f"<div class=pair>{_video_figure(results, summary, task, base)}"
                        f"{_video_figure(results, summary, task, mba)}</div>")
        if rows:
            parts.append(f"<div class=task><h3>{escape(task)} — {escape(task_title(task))}</h3>{''.join(rows)}</div>")
    if not parts:
        return "<p>No rollout videos yet: train with <code>--set eval.video_episodes=2</code> or run <code>mbabench eval --run RUN --video</code>.</p>"
    legend = ("<p>Latest rollout video of each policy (any seed). Green: the object's actual path over the current "
              "chunk's window (ring: where it is now); magenta: the path MBA's object head predicted for it.</p>")
    return legend + f"<div class=gallery>{''.join(parts)}</div>"


def page(title: str, tables: list[Table], results: Path | None, summary, figures: list[Path], note: str = "") -> str:
    """The whole page; `figures` are PNGs (learning curves, forest plot) embedded in order.

    Order: the paper's two main tables, the motion table, the videos, the figures, the statistics,
    and the long appendix last; a contents line links to each section.
    """
    names = {"table1": "Table 1: success rates by difficulty group", "table2": "Table 2: showcased tasks",
             "appendix": "Appendix: every task", "motion": "Predicted object motion (MBA runs)",
             "stats": "MBA against its base policy, over tasks", "paired": "MBA against its base policy, per task",
             "sensitivity": "The same statistics on other run metrics", "runs": "Every run",
             "variance": "Where the spread comes from: demo set, training seed, evaluation episodes"}
    by_name = {t.name: t for t in tables}
    sections: list[tuple[str, str, str]] = []  # (anchor, heading, body)

    def add_table(name: str) -> None:
        if name in by_name:
            t = by_name.pop(name)
            sections.append((f"s-{t.name}", names.get(t.name, t.name), f"<div class=scroll>{to_html(t)}</div>"))

    for name in ("table1", "table2", "motion"):
        add_table(name)
    if results is not None and summary is not None:
        sections.append(("s-videos", "Rollout videos", gallery(Path(results), summary)))
    titles = {"learning_curves": "Learning curves", "task_curves": "Learning curves per task", "forest": "Paired differences (forest plot)",
              "variance": "Variance components per task"}
    for fig in sorted(map(Path, figures), key=lambda f: list(titles).index(f.stem) if f.stem in titles else len(titles)):
        sections.append((f"s-{fig.stem}", titles.get(fig.stem, fig.stem),
                         f'<img class=curves alt="{escape(fig.stem)}" src="{_data_uri(fig, "image/png")}">'))
    for name in ("stats", "paired", "sensitivity"):  # the comparison, then the per-run and per-task detail
        add_table(name)
    for name in [n for n in by_name if n not in ("runs", "appendix")] + ["runs", "appendix"]:
        add_table(name)
    nav = " · ".join(f'<a href="#{a}">{escape(h)}</a>' for a, h, _ in sections)
    body = "".join(f'<h2 id="{a}">{escape(h)}</h2>{b}' for a, h, b in sections)
    head = f"<h1>{escape(title)}</h1>" + (f"<p>{escape(note)}</p>" if note else "") + f"<p class=nav>{nav}</p>"
    return (f"<!DOCTYPE html>\n<html lang=en><head><meta charset=utf-8><title>{escape(title)}</title>"
            f"<meta name=viewport content='width=device-width, initial-scale=1'><style>{_CSS}</style></head>\n"
            f"<body>\n{head}{body}\n</body></html>\n")
