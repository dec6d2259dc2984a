"""The LaTeX output is a valid ``tabular``: balanced, consistent column counts, sane spans.

A structural checker stands in for a TeX engine (none is installed here); the ``slow`` test
compiles the standalone document when ``pdflatex`` exists.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from cops.tables import Table, build_table, load_table_spec
from tests.tables._helpers import PAPER_FILES, cell, frame, paper_spec, paper_sweep, run


def _split_top(text: str, sep: str) -> list[str]:
    """Split at ``sep`` outside braces (``\\&`` and ``\\\\`` escapes respected by callers)."""
    out, depth, start, i = [], 0, 0, 0
    while i < len(text):
        ch = text[i]
        if ch == "\\":
            if text.startswith(sep, i) and depth == 0:
                out.append(text[start:i])
                start = i = i + len(sep)
                continue
            i += 2
            continue
        if ch == "{":
            depth += 1
        elif ch == "}":
            depth -= 1
        elif depth == 0 and text.startswith(sep, i):
            out.append(text[start:i])
            start = i = i + len(sep)
            continue
        i += 1
    out.append(text[start:])
    return out


def check_tabular(latex: str) -> int:
    """Assert ``latex`` holds one well-formed tabular; return its number of body rows."""
    body = "\n".join(line for line in latex.splitlines() if not line.startswith("%"))
    depth = 0
    for i, ch in enumerate(body):
        if ch in "{}" and (i == 0 or body[i - 1] != "\\"):
            depth += 1 if ch == "{" else -1
            assert depth >= 0, f"unbalanced '}}' at {i}"
    assert depth == 0, "unbalanced braces"
    stack: list[str] = []
    for kind, name in re.findall(r"\\(begin|end)\{(\w+)\}", body):
        if kind == "begin":
            stack.append(name)
        else:
            assert stack and stack.pop() == name, f"\\end{{{name}}} does not close its begin"
    assert not stack, f"unclosed environments {stack}"
    match = re.search(r"\\begin\{tabular\}\{([^}]*)\}(.*)\\end\{tabular\}", body, re.S)
    assert match, "no tabular"
    width = match.group(1).count("c") + match.group(1).count("l") + match.group(1).count("r")
    rows = [r for r in _split_top(match.group(2), r"\\") if r.strip()]
    rule = re.compile(r"^\s*((\\hline|\\cline\{\d+-\d+\})\s*)*")
    grid: list[list[str]] = []
    for raw in rows:
        text = rule.sub("", raw).strip()
        if not text:
            continue  # only rules after the last row
        cells = _split_top(text, "&")
        span = 0
        for c in cells:
            m = re.match(r"\s*\\multicolumn\{(\d+)\}", c)
            span += int(m.group(1)) if m else 1
        assert span == width, f"row has {span} columns, the tabular {width}: {text[:80]}"
        grid.append([c.strip() for c in cells])
    # Every \multirow{k} at column j is followed by k - 1 rows left empty at column j.
    for i, cells in enumerate(grid):
        for j, c in enumerate(cells):
            m = re.match(r"\\multirow\{(\d+)\}", c)
            if m and len(cells) == width:
                k = int(m.group(1))
                assert i + k <= len(grid), f"multirow {k} at row {i} runs past the table"
                for below in grid[i + 1 : i + k]:
                    assert below[j] == "", f"row under a multirow fills column {j}: {below}"
    return len(grid)


def _tables() -> list[tuple[str, Table]]:
    out = []
    for name in sorted(PAPER_FILES):
        cells, runs = paper_sweep(name)
        out.append((name, build_table(paper_spec(name), cells, runs, seeds=[0])))
        # Three seeds (seeds 1 and 2 shifted) but the first cell has only seed 0; vs the paper.
        rows = runs.to_dict("records")
        more = []
        for r in rows[1:]:
            for seed, shift in ((1, 0.01), (2, -0.01)):
                more.append(
                    {
                        **{k: (v + shift if k.startswith("test/") else v) for k, v in r.items()},
                        "seed": seed,
                    }
                )
        table = build_table(
            paper_spec(name), cells, frame(rows + more), seeds=[0, 1, 2], compare_paper=True
        )
        out.append((f"{name}-seeds", table))
    return out


@pytest.mark.parametrize(
    ("name", "table"), _tables(), ids=lambda v: v if isinstance(v, str) else ""
)
def test_latex_is_a_valid_tabular(name: str, table: Table) -> None:
    n_rows = check_tabular(table.to_latex())
    assert n_rows > len(table.rows)  # header and footnote rows too
    check_tabular(table.to_latex(standalone=True))
    assert table.to_latex(standalone=True).startswith(r"\documentclass{article}")


def test_checker_catches_broken_tabulars() -> None:
    good = "\\begin{tabular}{c|c}\n\\hline\na & b \\\\ \\hline\n\\end{tabular}\n"
    check_tabular(good)
    for bad in [
        good.replace("a & b", "a & b & c"),  # a column too many
        good.replace("a & b", "\\textbf{a & b"),  # unbalanced brace
        good.replace("\\end{tabular}", "\\end{table}"),
        "\\begin{tabular}{cc}\n\\multirow{2}{*}{a} & b \\\\\nx & c \\\\\n\\end{tabular}",
    ]:
        with pytest.raises(AssertionError):
            check_tabular(bad)


def test_special_characters_are_escaped() -> None:
    spec = load_table_spec({"metrics": ["rmse"], "caption": "50% of a_b & c"})
    c = cell("n_60 & #1 {x}", loss__contrastive__n=60)
    table = build_table(spec, [c], frame([run(c, 0, {"test/all/rmse": 1.0})]), seeds=[0])
    latex = table.to_latex(standalone=True)
    assert r"n\_60 \& \#1 \{x\}" in latex and r"\caption{50\% of a\_b \& c}" in latex
    check_tabular(latex)
    assert r"n_60 & #1 {x}" in table.to_markdown()


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("pdflatex") is None, reason="pdflatex is not installed")
def test_standalone_latex_compiles(tmp_path: Path) -> None:
    for name, table in _tables():
        tex = tmp_path / f"{name}.tex"
        tex.write_text(table.to_latex(standalone=True))
        done = subprocess.run(
            ["pdflatex", "-interaction=nonstopmode", "-halt-on-error", tex.name],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=120,
        )
        errors = [line for line in done.stdout.splitlines() if line.startswith("!")]
        assert done.returncode == 0, f"{name}: {errors or done.stdout[-2000:]}"
