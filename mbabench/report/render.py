"""Renderers of a Table: LaTeX (booktabs), Markdown, HTML, the console (rich), and the tidy CSV of a table's
numbers. Every renderer formats a number cell with `_number_text`, so the files and the console agree."""

from __future__ import annotations

import math

from mbabench.report.aggregation import METHODS
from mbabench.report.tables import Cell, Table, by_key, format_number


def _tex_escape(s: str) -> str:
    for a, b in (("\\", r"\textbackslash{}"), ("&", r"\&"), ("%", r"\%"), ("_", r"\_"), ("#", r"\#"),
                 ("±", r"$\pm$"), ("Δ", r"$\Delta$"), ("−", "$-$"), ("—", "---"),
                 ("|", r"\textbar{}"), ("≠", r"$\neq$"), ("≤", r"$\le$"), ("→", r"$\rightarrow$")):
        s = s.replace(a, b)
    return s


def _body(t: Table, rule, section, cells) -> list[str]:
    """A table's body lines, one renderer's way: `rule` for a midrule (None: left out), `section(text)`
    for a section row, `cells(row)` for a row of cells."""
    lines = []
    for row in t.rows:
        if row == "rule":
            if rule is not None:
                lines.append(rule)
        elif isinstance(row, tuple):
            lines.append(section(row[1]))
        else:
            lines.append(cells(row))
    return lines


def _cell_tex(c: Cell) -> str:
    if c.label is not None:
        return _tex_escape(c.label)
    if c.missing:
        return "---"
    body = format_number(c.mean, c.decimals, c.signed)
    if c.std is not None:
        body += r"\pm" + format_number(c.std, c.decimals)
    body = f"\\mathbf{{{body}}}" if c.bold else body
    note = f"^{{\\text{{{_tex_escape(c.note)}}}}}" if c.note else ""
    return f"${body}{note}$"


def to_latex(t: Table) -> str:
    """A booktabs table (needs \\usepackage{booktabs, amsmath}); bold = the better of each base/+MBA pair."""
    n = t.n_cols
    lines = [r"\begin{table*}[t]", r"\centering", r"\scriptsize" if n > 9 else r"\small",
             rf"\begin{{tabular}}{{l{'c' * (n - 1)}}}", r"\toprule"]
    for i, hrow in enumerate(t.header):
        cells = [_tex_escape(text) if span == 1 else rf"\multicolumn{{{span}}}{{c}}{{{_tex_escape(text)}}}"
                 for text, span in hrow]
        lines.append(" & ".join(cells) + r" \\")
        if i < len(t.rules_under):
            lines.append("".join(rf"\cmidrule(lr){{{a}-{b}}}" for a, b in t.rules_under[i]))
    lines.append(r"\midrule")
    lines += _body(t, r"\midrule", lambda text: rf"\multicolumn{{{n}}}{{l}}{{\textit{{{_tex_escape(text)}}}}} \\",
                   lambda row: " & ".join(_cell_tex(c) for c in row) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", rf"\caption{{{_tex_escape(t.caption)}}}",
              rf"\label{{tab:mbabench-{t.name}}}", r"\end{table*}"]
    return "\n".join(lines) + "\n"


def _number_text(c: Cell) -> str:
    """A number cell's mean (± std), half-up rounded: the text Markdown, HTML and the console show."""
    body = format_number(c.mean, c.decimals, c.signed)
    return body + (" ± " + format_number(c.std, c.decimals) if c.std is not None else "")


def _cell_md(c: Cell, bold: str = "**") -> str:
    if c.label is not None:
        return c.label
    if c.missing:
        return "—"
    body = _number_text(c)
    body = f"{bold}{body}{bold}" if c.bold else body
    return f"{body} ({c.note})" if c.note else body


def _md_escape(s: str) -> str:
    return s.replace("|", r"\|")  # a pipe inside a cell would end it


def _flat_header(t: Table) -> list[str]:
    """One name per column, for renderers without column spans: a spanning header prefixed to the names below it."""
    names = [text for text, _ in t.header[-1]]
    if len(t.header) > 1:
        top = [text for text, span in t.header[0] for _ in range(span)]
        names = [f"{a} {b}".strip() if a else b for a, b in zip(top, names)]
    return names


def to_markdown(t: Table) -> str:
    names = [_md_escape(text) for text in _flat_header(t)]
    lines = [f"**{t.name}.** {t.caption}", "", "| " + " | ".join(names) + " |",
             "|" + "|".join([":--"] + ["--:"] * (len(names) - 1)) + "|"]
    lines += _body(t, None, lambda text: "| " + " | ".join([f"*{text}*"] + [""] * (len(names) - 1)) + " |",
                   lambda row: "| " + " | ".join(_md_escape(_cell_md(c)) for c in row) + " |")
    return "\n".join(lines) + "\n"


def to_csv(ours, paper, keys: list[str]) -> str:
    """Tidy numbers of one table: key, policy, ours (mean, std, n seeds, CI), paper (mean, std), delta."""
    import pandas as pd

    out = []
    o, p = by_key(ours), by_key(paper)
    for key in keys:
        for policy in METHODS:
            a, b = o.get((key, policy)), p.get((key, policy))
            row = {"key": key, "policy": policy}
            if ours is not None:
                row.update({f"ours_{k}": (a[k] if a is not None else math.nan) for k in
                            ("mean", "std", "n_seeds", "n_seeds_expected", "ci95_low", "ci95_high", "n_tasks", "n_tasks_expected",
                             "boot95_low", "boot95_high")})
            if paper is not None:
                row.update(paper_mean=b["mean"] if b is not None else math.nan, paper_std=b["std"] if b is not None else math.nan)
            if ours is not None and paper is not None:
                row["delta"] = row["ours_mean"] - row["paper_mean"]
            out.append(row)
    return pd.DataFrame(out).to_csv(index=False, float_format="%.4g")


def _cell_html(c: Cell, tag: str = "td") -> str:
    from html import escape

    if c.label is not None:
        return f"<{tag} class=label>{escape(c.label)}</{tag}>"
    if c.missing:
        return f"<{tag} class=missing>—</{tag}>"
    body = _number_text(c)
    body = f"<b>{body}</b>" if c.bold else body
    note = f" <span class=note>({escape(c.note)})</span>" if c.note else ""
    return f"<{tag}>{body}{note}</{tag}>"


def to_html(t: Table) -> str:
    """A <table> with its caption; bold = the better of each base/+MBA pair, as in the other renderers."""
    from html import escape

    lines = [f'<table id="{escape(t.name)}" class=results>', f"<caption><b>{escape(t.name)}.</b> {escape(t.caption)}</caption>",
             "<thead>"]
    for hrow in t.header:
        lines.append("<tr>" + "".join(f"<th colspan={span}>{escape(text)}</th>" if span > 1 else f"<th>{escape(text)}</th>"
                                      for text, span in hrow) + "</tr>")
    lines.append("</thead><tbody>")
    lines += _body(t, f"<tr class=rule><td colspan={t.n_cols}></td></tr>",
                   lambda text: f"<tr class=section><td colspan={t.n_cols}>{escape(text)}</td></tr>",
                   lambda row: "<tr>" + "".join(_cell_html(c) for c in row) + "</tr>")
    lines.append("</tbody></table>")
    return "\n".join(lines) + "\n"


def to_console(t: Table, title: str | None = None):
    """A rich table for the terminal (default title: the caption): each cell's text as in the Markdown file, bold
    as bold, never read as rich markup; the row labels and any column of words left-aligned, numbers right-aligned."""
    from rich.table import Table as RichTable
    from rich.text import Text

    rows = [r for r in t.rows if isinstance(r, list)]
    table = RichTable(title=Text(t.caption if title is None else title))
    for i, name in enumerate(_flat_header(t)):
        words = i == 0 or all(c.label is not None and c.label[:1].isalpha() for r in rows for c in r[i:i + 1] if not c.missing)
        table.add_column(Text(name), justify="left" if words else "right")
    for row in t.rows:
        if row == "rule":
            table.add_section()
        elif isinstance(row, tuple):
            table.add_row(Text(row[1], style="italic"), *[""] * (t.n_cols - 1))
        else:
            table.add_row(*(Text(_cell_md(c, bold=""), style="bold" if c.bold else "") for c in row))
    return table
