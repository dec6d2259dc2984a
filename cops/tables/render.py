"""Render a ``Table`` as Markdown, LaTeX (a ``tabular`` in the paper's style), CSV or a frame.

Formatting rules shared by every format:

* one seed: the value in the paper's style (``2.411``); several seeds: ``mean ± std (n=k)``
  where k counts the complete seeds; an entry without a result prints ``—``, and one whose
  row has no cell in that group (a network the dataset does not run) prints nothing;
* best **bold** and second best marked on the mean: Markdown ``**x**`` / ``_x_`` (italic: the
  paper underlines, but Markdown has no underline, and MLflow's Markdown preview prints
  ``<u>`` literally), LaTeX ``\\textbf`` / ``\\underline``;
* ``†`` after an entry whose Welch test against its reference gives p below the spec's level;
* a group with ``compare_to`` prints its signed difference: ``2.347 (-0.014)``; in LaTeX red
  for an improvement, blue for a degradation, black for 0.000 (the paper's colours);
* ``--compare-paper``: ``[paper 2.411, +0.009]`` after the entry (ours minus the paper's);
* footnotes explain every mark used and count missing, failed, running and stale runs.
"""

from __future__ import annotations

import csv
import io
import math
from typing import TYPE_CHECKING, Any

from cops.tables.spec import NO_GROUP, MetricColumn, Text

if TYPE_CHECKING:
    import pandas as pd

    from cops.tables.build import Block, Entry, Row, Table

__all__ = [
    "LATEX_PREAMBLE",
    "latex_escape",
    "metric_column_names",
    "to_csv",
    "to_frame",
    "to_latex",
    "to_markdown",
    "unit_slug",
]

#: What a LaTeX document needs for ``to_latex`` output (the paper's packages and shade).
LATEX_PREAMBLE = "\n".join(
    [
        r"\usepackage{graphicx}",
        r"\usepackage{multirow}",
        r"\usepackage[table]{xcolor}",
        r"\usepackage{amsmath}",
        r"\usepackage{amssymb}",
        r"\definecolor{Gray1}{gray}{0.85}",
    ]
)

MISSING = "—"
DAGGER = "†"

_LATEX_SPECIALS = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
    "—": "---",
    "±": r"$\pm$",
    "✓": r"\checkmark",
    "ψ": r"$\psi$",
    "α": r"$\alpha$",
}


def latex_escape(text: str) -> str:
    """Plain text as LaTeX: specials escaped, the few symbols the tables use translated."""
    return "".join(_LATEX_SPECIALS.get(ch, ch) for ch in text)


def _latex(text: Text) -> str:
    return text.latex if text.latex is not None else latex_escape(text.text)


def _num(value: float, decimals: int) -> str:
    out = f"{value:.{decimals}f}"
    return out[1:] if out.startswith("-") and float(out) == 0.0 else out  # no "-0.000"


def _signed(value: float, decimals: int) -> str:
    out = _num(value, decimals)
    return out if float(out) == 0.0 or out.startswith("-") else f"+{out}"


def _delta_sign(delta: float, metric: MetricColumn) -> int:
    """+1 improvement, -1 degradation, 0 no printed change."""
    printed = float(_num(delta, metric.decimals))
    if printed == 0.0:
        return 0
    better = printed < 0 if metric.goal == "minimize" else printed > 0
    return 1 if better else -1


# ---------------------------------------------------------------------------------------------
# one entry
# ---------------------------------------------------------------------------------------------


def _entry_markdown(entry: Entry | None, metric: MetricColumn, table: Table) -> str:
    if entry is None:
        return ""  # the row has no cell in this group (not a missing result)
    if entry.mean is None:
        return MISSING
    d = metric.decimals
    mean = _num(entry.mean, d)
    text = f"**{mean}**" if entry.rank == 1 else f"_{mean}_" if entry.rank == 2 else mean
    if entry.expected > 1 and entry.std is not None:
        text += f" ± {_num(entry.std, d)}"
    if entry.delta is not None:
        text += f" ({_signed(entry.delta, d)})"
    if entry.significant:
        text += DAGGER
    if entry.expected > 1:
        text += f" (n={entry.n})"
    if table.compare_paper and entry.paper is not None:
        text += f" [paper {_num(entry.paper, d)}, {_signed(entry.mean - entry.paper, d)}]"
    return text


def _entry_latex(entry: Entry | None, metric: MetricColumn, table: Table) -> str:
    if entry is None:
        return ""  # the row has no cell in this group
    if entry.mean is None:
        return "---"
    d = metric.decimals
    mean = _num(entry.mean, d)
    text = (
        rf"\textbf{{{mean}}}"
        if entry.rank == 1
        else rf"\underline{{{mean}}}"
        if entry.rank == 2
        else mean
    )
    if entry.expected > 1 and entry.std is not None:
        text += rf" $\pm$ {_num(entry.std, d)}"
    if entry.delta is not None:
        colour = {1: "red", -1: "blue", 0: "black"}[_delta_sign(entry.delta, metric)]
        text += rf"\,(\textcolor{{{colour}}}{{{_signed(entry.delta, d)}}})"
    if entry.significant:
        text += r"$^{\dagger}$"
    if entry.expected > 1:
        text += rf"\,{{\scriptsize($n$={entry.n})}}"
    if table.compare_paper and entry.paper is not None:
        paper, diff = _num(entry.paper, d), _signed(entry.mean - entry.paper, d)
        text += rf"\,{{\scriptsize[{paper}, {diff}]}}"
    return text


# ---------------------------------------------------------------------------------------------
# footnotes
# ---------------------------------------------------------------------------------------------


def _any(table: Table, test: Any) -> bool:
    return any(test(e) for row in table.rows for e in row.entries.values())


def _notes(table: Table) -> list[tuple[str, str]]:
    """(markdown, latex) footnotes for every mark the table uses, in a fixed order."""
    notes: list[tuple[str, str]] = []
    spec, counts = table.spec, table.counts
    # The legend names only the marks the table shows: a column of two rows has a best and
    # no second best (build.py), so a small table's legend promises no italics.
    if _any(table, lambda e: e.rank == 2):
        notes.append(
            (
                "**Bold**: the best, _italic_: the second best in each column "
                "(equal printed values share a mark).",
                r"\textbf{Bold}: The best, \underline{Underline}: The second-best",
            )
        )
    elif _any(table, lambda e: e.rank == 1):
        notes.append(
            (
                "**Bold**: the best in each column (equal printed values share the mark).",
                r"\textbf{Bold}: The best",
            )
        )
    split = "Metrics on the test split (`test/<condition>/<metric>`)"
    if len(table.seeds) > 1:
        notes.append(
            (
                f"{split}: mean ± std over seeds {list(table.seeds)}; n = complete seeds.",
                rf"Test split: mean $\pm$ std over seeds {list(table.seeds)}; "
                "$n$ = complete seeds.",
            )
        )
    else:
        seed = f" (seed {table.seeds[0]})" if table.seeds else ""
        notes.append(
            (
                f"{split}: one seed per cell{seed}.",
                f"Test split: one seed per cell{seed}.",
            )
        )
    if _any(table, lambda e: e.delta is not None):
        notes.append(
            (
                "(±x): difference from the compared group; negative is lower.",
                r"\textcolor{red}{-: Performance improvements}, "
                r"\textcolor{blue}{+: Performance degradation}",
            )
        )
    if table.tests:
        against: list[str] = []
        if spec.baseline is not None and table.baseline is not None:
            against.append("the baseline row " + table.baseline.text)
        for group in spec.groups:
            if group.compare_to is not None:
                ref = next(g for g in spec.groups if g.id == group.compare_to)
                against.append(f"{ref.text.text} (for {group.text.text})")
        what = " and ".join(against) or "the reference"
        marked = sum(1 for row in table.rows for e in row.entries.values() if e.significant)
        level = f"{spec.significance:g}"
        notes.append(
            (
                f"{DAGGER} p < {level} against {what}, Welch's t-test over seeds "
                f"({marked} of {table.tests} differences).",
                rf"$^{{\dagger}}$ $p < {level}$ against {latex_escape(what)}, Welch's $t$-test "
                f"over seeds ({marked} of {table.tests} differences).",
            )
        )
    if counts.incomplete or counts.lacking:
        parts = [
            f"{getattr(counts, name)} {word}"
            for name, word in (
                ("missing", "missing"),
                ("queued", "queued"),
                ("running", "running"),
                ("failed", "failed"),
                ("pruned", "pruned"),
            )
            if getattr(counts, name)
        ]
        if counts.lacking:
            parts.append(f"{counts.lacking} complete without every metric")
        text = (
            f"{MISSING}: no result. {counts.complete} of {counts.expected} runs complete; "
            + ", ".join(parts)
            + "."
        )
        notes.append((text, latex_escape(text)))
    if counts.stale:
        runs = "run" if counts.stale == 1 else "runs"
        text = f"{counts.stale} stale {runs} (not in the current spec) left out."
        notes.append((text, latex_escape(text)))
    if table.compare_paper:
        text = f"[paper x, ±d]: the paper's value ({spec.paper}) and ours minus it."
        notes.append((text, latex_escape(text)))
    return notes


# ---------------------------------------------------------------------------------------------
# Markdown
# ---------------------------------------------------------------------------------------------


def _merged_blank(rows: list[Row], i: int, j: int, table: Table) -> bool:
    """Row i repeats row i-1 in key columns 0..j (a merged span continues)."""
    columns = table.key_columns
    if j >= len(columns) or not columns[j].merge or i == 0:
        return False
    return rows[i].raw[: j + 1] == rows[i - 1].raw[: j + 1]


def _metric_header(table: Table, block: Block, metric: MetricColumn) -> tuple[str, str | None]:
    return metric.title_text.text, block.units.get(metric.metric)


def _md_cell(text: str) -> str:
    return text.replace("|", r"\|")


def _markdown_block(table: Table, block: Block) -> list[str]:
    spec = table.spec
    header = [c.title.text for c in table.key_columns]
    if spec.conditions is not None:
        header.append(spec.conditions.title.text)
    n_keys = len(header)
    for group in table.groups:
        for metric in table.metrics:
            title, unit = _metric_header(table, block, metric)
            text = f"{title} ({unit})" if unit else title
            header.append(f"{group.text.text} {text}" if group is not None else text)
    body: list[list[str]] = []
    for i, row in enumerate(block.rows):
        cells = []
        for j, key in enumerate(row.keys):
            cells.append("" if _merged_blank(block.rows, i, j, table) else key.text)
        for group in table.groups:
            gid = group.id if group is not None else NO_GROUP
            for metric in table.metrics:
                cells.append(_entry_markdown(row.entries.get((gid, metric.metric)), metric, table))
        body.append([_md_cell(c) for c in cells])
    header = [_md_cell(h) for h in header]
    widths = [max(len(r[k]) for r in [header, *body]) for k in range(len(header))]
    widths = [max(w, 3) for w in widths]

    def line(cells: list[str]) -> str:
        padded = [
            c.ljust(w) if k < n_keys else c.rjust(w)
            for k, (c, w) in enumerate(zip(cells, widths, strict=True))
        ]
        return "| " + " | ".join(padded) + " |"

    # Key columns left-aligned, values right-aligned; each rule cell spans "| x |" padding.
    rule = [
        (":" + "-" * (w + 1)) if k < n_keys else ("-" * (w + 1) + ":") for k, w in enumerate(widths)
    ]
    return [line(header), "|" + "|".join(rule) + "|", *(line(r) for r in body)]


def to_markdown(table: Table) -> str:
    """The table as GitHub Markdown, one pipe table per block, then its footnotes."""
    out: list[str] = []
    if table.spec.caption:
        out += [table.spec.caption, ""]
    for block in table.blocks:
        if block.label is not None:
            out += [f"**{block.label.text}**", ""]
        out += [*_markdown_block(table, block), ""]
    out += [md for md, _ in _notes(table)]
    return "\n".join(out).rstrip() + "\n"


# ---------------------------------------------------------------------------------------------
# LaTeX
# ---------------------------------------------------------------------------------------------


def to_latex(table: Table, *, standalone: bool = False) -> str:
    """A ``tabular`` laid out as the paper's tables (``LATEX_PREAMBLE`` lists its packages).

    ``standalone=True`` wraps it in a compilable ``article`` with a ``table`` and caption.
    """
    spec = table.spec
    columns = table.key_columns
    n_block = 1 if spec.blocks is not None else 0
    n_keys = len(columns) + (1 if spec.conditions is not None else 0)
    groups = table.groups
    n_metrics = len(table.metrics)
    width = n_block + n_keys + n_metrics * len(groups)
    first_value = n_block + n_keys + 1  # 1-based column index of the first metric
    super_line = not spec.groups and (spec.key_title is not None or spec.metric_title is not None)
    merged = [j for j, c in enumerate(columns) if c.merge]

    lines = [rf"\begin{{tabular}}{{{'|'.join(['c'] * width)}}}", r"\hline"]
    for b, block in enumerate(table.blocks):
        has_units = any(block.units.get(m.metric) for m in table.metrics)
        n_header = (1 if spec.groups else 0) + 1 + (1 if has_units else 0)
        header: list[list[str]] = []
        if super_line:
            key_title = _latex(spec.key_title) if spec.key_title else ""
            metric_title = _latex(spec.metric_title) if spec.metric_title else ""
            header.append(
                [
                    rf"\multicolumn{{{n_keys}}}{{c|}}{{{key_title}}}",
                    rf"\multicolumn{{{n_metrics}}}{{c}}{{{metric_title}}}",
                ]
            )
        titles = [_latex(c.title) for c in columns]
        if spec.conditions is not None:
            titles.append(_latex(spec.conditions.title))
        key_cells = [rf"\multirow{{{n_header}}}{{*}}{{{t}}}" if n_header > 1 else t for t in titles]
        if spec.groups:
            spans = [
                rf"\multicolumn{{{n_metrics}}}{{c{'|' if k < len(groups) - 1 else ''}}}"
                rf"{{\textbf{{{_latex(g.text)}}}}}"
                for k, g in enumerate(spec.groups)
            ]
            header.append(key_cells + spans)
            header.append(
                [""] * n_keys + [_latex(m.title_text) for _ in groups for m in table.metrics]
            )
        else:
            header.append(key_cells + [_latex(m.title_text) for m in table.metrics])
        if has_units:
            units = [
                f"({latex_escape(block.units[m.metric] or '')})"
                if block.units.get(m.metric)
                else ""
                for _ in groups
                for m in table.metrics
            ]
            header.append([""] * n_keys + units)
        body_lines = len(header) + len(block.rows)
        label = _latex(block.label) if block.label is not None else ""
        for h, cells in enumerate(header):
            if n_block:
                lead = [rf"\multirow{{{body_lines}}}{{*}}{{{label}}}" if h == 0 else ""]
                # The super-header spans the key columns only; the block column stays its own.
                cells = lead + cells
            rule = ""
            if super_line and h == 0:
                rule = rf" \cline{{{n_block + 1}-{width}}}" if n_block else r" \hline"
            elif spec.groups and h == 0:
                rule = rf" \cline{{{first_value}-{width}}}"
            elif h == len(header) - 1:
                rule = rf" \cline{{2-{width}}}" if n_block else r" \hline\hline"
            lines.append(" & ".join(cells) + r" \\" + rule)
        for i, row in enumerate(block.rows):
            shade = r"\cellcolor{Gray1}" if row.shade else ""
            cells = [""] if n_block else []
            for j, key in enumerate(row.keys):
                is_condition = spec.conditions is not None and j == len(row.keys) - 1
                if is_condition:
                    cells.append(shade + _latex(key))
                elif j in merged:
                    if _merged_blank(block.rows, i, j, table):
                        cells.append("")
                    else:
                        span = 1
                        while i + span < len(block.rows) and _merged_blank(
                            block.rows, i + span, j, table
                        ):
                            span += 1
                        text = _latex(key)
                        cells.append(rf"\multirow{{{span}}}{{*}}{{{text}}}" if span > 1 else text)
                else:
                    cells.append(shade + _latex(key) if row.shade else _latex(key))
            for group in groups:
                gid = group.id if group is not None else NO_GROUP
                for metric in table.metrics:
                    entry = row.entries.get((gid, metric.metric))
                    cells.append(shade + _entry_latex(entry, metric, table))
            rule = ""
            last = i == len(block.rows) - 1
            if last:
                rule = r" \hline"
            elif merged and not _merged_blank(block.rows, i + 1, merged[0], table):
                rule = rf" \cline{{{n_block + 1}-{width}}}" if n_block else r" \hline"
            lines.append(" & ".join(cells) + r" \\" + rule)
        if b < len(table.blocks) - 1:
            lines[-1] += r"\hline"
    for k, (_, note) in enumerate(_notes(table)):
        align = "r" if k == 0 and table.spec.highlight == "best" else "l"
        lines.append(rf"\multicolumn{{{width}}}{{{align}}}{{\scriptsize {note}}} \\")
    lines.append(r"\end{tabular}")
    tabular = "\n".join(lines) + "\n"
    if not standalone:
        needs = (
            r"% needs: \usepackage{multirow} \usepackage[table]{xcolor} \usepackage{amsmath}"
            r" \usepackage{amssymb}"
        )
        return f"{needs} \\definecolor{{Gray1}}{{gray}}{{0.85}}\n{tabular}"
    caption = latex_escape(spec.caption) if spec.caption else ""
    return "\n".join(
        [
            r"\documentclass{article}",
            LATEX_PREAMBLE,
            r"\begin{document}",
            r"\begin{table}[t]",
            r"\centering",
            rf"\caption{{{caption}}}" if caption else "",
            r"\resizebox{\linewidth}{!}{%",
            tabular.rstrip("\n") + "}",
            r"\end{table}",
            r"\end{document}",
            "",
        ]
    )


# ---------------------------------------------------------------------------------------------
# CSV and DataFrame
# ---------------------------------------------------------------------------------------------


def _records(
    table: Table, *, per_seed: bool = False
) -> tuple[list[str], list[list[Any]], dict[str, int | None]]:
    """(header, rows of Python values, decimals per column): the CSV layout, unformatted;
    ``per_seed`` adds each seed's value after a value's mean (``<col>_seed<s>``)."""
    spec = table.spec
    long = spec.csv_layout == "long"
    names = metric_column_names(table)
    multi = len(table.seeds) > 1
    tested = len(table.seeds) >= 3 and (
        spec.baseline is not None or any(g.compare_to for g in spec.groups)
    )
    keys = [spec.blocks.id] if spec.blocks else []
    keys += [c.id for c in table.key_columns]
    keys += [spec.conditions.id] if spec.conditions else []
    keys += [spec.group_column] if long else []
    header = list(keys)
    decimals: dict[str, int | None] = {k: None for k in keys}
    slots: list[tuple[str, MetricColumn, str]] = []  # (group id, metric, column) per value set

    def add(group: str, metric: MetricColumn) -> None:
        column = names[(group, metric.metric)]
        slots.append((group, metric, column))
        extra = [column]
        extra += [f"{column}_std", f"{column}_n"] if multi else []
        extra += [f"{column}_seed{seed}" for seed in table.seeds] if per_seed else []
        extra += [f"{column}_p"] if tested else []
        extra += [f"{column}_paper", f"{column}_paper_diff"] if table.compare_paper else []
        for name in extra:
            header.append(name)
            decimals[name] = None if name.endswith(("_n", "_p")) else metric.decimals

    first_groups = table.groups[:1] if long else table.groups
    for group in first_groups:
        for metric in table.metrics:
            add(group.id if group is not None else NO_GROUP, metric)

    def values(entry: Entry | None) -> list[Any]:
        out: list[Any] = [entry.mean if entry else None]
        if multi:
            out += [entry.std if entry else None, entry.n if entry else 0]
        if per_seed:
            known = entry.by_seed() if entry else {}
            out += [known.get(seed) for seed in table.seeds]
        if tested:
            out += [entry.p_value if entry else None]
        if table.compare_paper:
            paper = entry.paper if entry else None
            diff = (
                None if paper is None or entry is None or entry.mean is None else entry.mean - paper
            )
            out += [paper, diff]
        return out

    rows: list[list[Any]] = []
    for block in table.blocks:
        lead = [block.label.csv_text] if block.label is not None else []
        for row in block.rows:
            keys_text = lead + [k.csv_text for k in row.keys]
            if long:
                for group in spec.groups:
                    rec = [*keys_text, group.id]
                    for _, metric, _ in slots:
                        rec += values(row.entries.get((group.id, metric.metric)))
                    rows.append(rec)
            else:
                rec = list(keys_text)
                for gid, metric, _ in slots:
                    rec += values(row.entries.get((gid, metric.metric)))
                rows.append(rec)
    return header, rows, decimals


def to_csv(table: Table, *, per_seed: bool = False) -> str:
    """The table as CSV in the layout of the paper's CSVs (``cops/paper_tables``).

    Key columns hold their CSV text (unset = empty); values are rounded to the metric's
    decimals; several seeds add ``<col>_std`` and ``<col>_n``, ``per_seed`` each seed's value
    (``<col>_seed<s>``, empty for a seed not done), 3+ seeds with a reference add
    ``<col>_p``, and ``compare_paper`` adds ``<col>_paper`` and ``<col>_paper_diff``.
    """
    header, rows, decimals = _records(table, per_seed=per_seed)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    for rec in rows:
        out = []
        for name, value in zip(header, rec, strict=True):
            if value is None or (isinstance(value, float) and math.isnan(value)):
                out.append("")
            elif isinstance(value, float) and name.endswith("_p"):
                out.append(f"{value:.4g}")
            elif isinstance(value, float) and decimals.get(name) is not None:
                out.append(_num(value, decimals[name] or 0))
            else:
                out.append(str(value))
        writer.writerow(out)
    return buf.getvalue()


def to_frame(table: Table) -> pd.DataFrame:
    """The CSV layout as a DataFrame, values unrounded (NaN where missing)."""
    import pandas as pd

    header, rows, decimals = _records(table)
    frame = pd.DataFrame(rows, columns=header)
    for name, d in decimals.items():
        if d is not None or name.endswith("_p"):
            frame[name] = pd.to_numeric(frame[name], errors="coerce").astype(float)
    return frame


def unit_slug(unit: str) -> str:
    """A unit as it appears in a CSV column name: ``1/km`` -> ``1_per_km``."""
    return unit.replace("/", "_per_").replace(" ", "_")


def metric_column_names(table: Table) -> dict[tuple[str, str], str]:
    """(group id, metric) -> CSV column name: ``thr_irmse_1_per_km``, ``rmse_m``, ``irmse``."""
    names: dict[tuple[str, str], str] = {}
    for metric in table.metrics:
        units = {block.units.get(metric.metric) for block in table.blocks}
        unit = units.pop() if len(units) == 1 else None
        base = f"{metric.metric}_{unit_slug(unit)}" if unit else metric.metric
        for group in table.groups:
            wide = group is not None and table.spec.csv_layout == "wide"
            gid = group.id if group is not None else NO_GROUP
            names[(gid, metric.metric)] = f"{gid}_{base}" if wide else base
    return names
