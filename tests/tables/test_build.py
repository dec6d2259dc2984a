"""The table rules on runs with known metric values: text, marks, seeds, tests, gaps."""

from __future__ import annotations

import pytest

from cops.errors import ConfigError
from cops.tables import Table, build_table, load_table_spec
from tests.helpers.tables import cell, frame, run

# A small n-sweep: L_base, then contrastive with n in (45, 60, 90).
CELLS = [
    cell("L_base", loss__contrastive__enabled=False),
    cell("n=45", loss__contrastive__n=45),
    cell("n=60", loss__contrastive__n=60),
    cell("n=90", loss__contrastive__n=90),
]
SPEC = load_table_spec(
    {
        "columns": [
            {
                "id": "loss",
                "title": "Loss",
                "key": "loss.contrastive.enabled",
                "values": {False: "L_base", True: "L_contr"},
                "merge": True,
            },
            {
                "id": "n",
                "title": "n",
                "key": "loss.contrastive.n",
                "when": {"loss.contrastive.enabled": True},
            },
        ],
        "metrics": ["rmse", {"metric": "mae", "decimals": 2}],
        "baseline": {"loss.contrastive.enabled": False},
    }
)


def _runs(values: dict[str, list[tuple[float, float]]], **kw: object) -> list[dict[str, object]]:
    """values: label -> [(rmse, mae) per seed 0, 1, ...]."""
    by_label = {c.label: c for c in CELLS}
    out = []
    for label, seeds in values.items():
        for seed, (rmse, mae) in enumerate(seeds):
            out.append(
                run(
                    by_label[label],
                    seed,
                    {"test/all/rmse": rmse, "test/all/mae": mae},
                    trial=len(out),
                    **kw,
                )  # type: ignore[arg-type]
            )
    return out


def _body(table: Table) -> list[list[str]]:
    """The Markdown table's body cells, stripped."""
    lines = [line for line in table.to_markdown().splitlines() if line.startswith("|")]
    return [[c.strip() for c in line.strip("|").split("|")] for line in lines[2:]]


def test_one_seed_prints_the_papers_style_with_marks() -> None:
    runs = _runs(
        {
            "L_base": [(2.504, 1.441)],
            "n=45": [(2.507, 1.467)],
            "n=60": [(2.434, 1.374)],
            "n=90": [(2.454, 1.428)],
        }
    )
    table = build_table(SPEC, CELLS, frame(runs), seeds=[0])
    assert _body(table) == [
        ["L_base", "-", "2.504", "1.44"],
        ["L_contr", "45", "2.507", "1.47"],
        ["", "60", "**2.434**", "**1.37**"],
        ["", "90", "_2.454_", "_1.43_"],
    ]
    latex = table.to_latex()
    assert r"\multirow{3}{*}{L\_contr} & 45 & 2.507 & 1.47 \\" in latex
    assert r" & 60 & \textbf{2.434} & \textbf{1.37} \\" in latex
    assert r"L\_base & - & 2.504 & 1.44 \\ \hline" in latex
    assert "±" not in table.to_markdown() and "n=" not in table.to_markdown()


def test_ties_share_a_mark_at_the_printed_precision() -> None:
    runs = _runs(
        {
            "L_base": [(2.4004, 1.0)],
            "n=45": [(2.3996, 1.0)],  # prints 2.400 like L_base: a tie for best
            "n=60": [(2.500, 2.0)],
            "n=90": [(2.600, 3.0)],
        }
    )
    table = build_table(SPEC, CELLS, frame(runs), seeds=[0])
    rmse = [row[2] for row in _body(table)]
    assert rmse == ["**2.400**", "**2.400**", "_2.500_", "2.600"]
    mae = [row[3] for row in _body(table)]
    assert mae == ["**1.00**", "**1.00**", "_2.00_", "3.00"]


def test_a_maximize_metric_ranks_high_values_first() -> None:
    spec = load_table_spec(
        {
            "columns": SPEC.model_dump()["columns"],
            "metrics": [{"metric": "delta1", "direction": "maximize", "title": "δ1"}, "rmse"],
        }
    )
    rows = []
    for i, (c, d1, rmse) in enumerate(
        zip(CELLS, [0.90, 0.95, 0.80, 0.93], [1.0, 2.0, 3.0, 4.0], strict=True)
    ):
        rows.append(run(c, 0, {"test/all/delta1": d1, "test/all/rmse": rmse}, trial=i))
    body = _body(build_table(spec, CELLS, frame(rows), seeds=[0]))
    assert [r[2] for r in body] == ["0.900", "**0.950**", "0.800", "_0.930_"]
    assert [r[3] for r in body] == ["**1.000**", "_2.000_", "3.000", "4.000"]


def test_several_seeds_print_mean_std_and_count() -> None:
    runs = _runs(
        {
            "L_base": [(2.50, 1.40), (2.52, 1.42), (2.54, 1.44)],
            "n=45": [(2.40, 1.30), (2.44, 1.34)],  # seed 2 missing
            "n=60": [(2.45, 1.35), (2.45, 1.35), (2.45, 1.35)],
        }
    )
    table = build_table(SPEC, CELLS, frame(runs), seeds=[0, 1, 2])
    body = _body(table)
    assert body[0][2] == "2.520 ± 0.020 (n=3)"
    assert body[1][2] == "**2.420** ± 0.028 (n=2)"
    # 0.07 below L_base (std 0.02) on 3 seeds each: Welch p = 0.03, so marked.
    assert body[2][2] == "_2.450_ ± 0.000† (n=3)"
    assert body[3][2:] == ["—", "—"]
    md = table.to_markdown()
    assert "mean ± std over seeds [0, 1, 2]; n = complete seeds." in md
    assert "—: no result. 8 of 12 runs complete; 4 missing." in md
    latex = table.to_latex()
    assert r"\textbf{2.420} $\pm$ 0.028\,{\scriptsize($n$=2)}" in latex
    csv = table.to_csv().splitlines()
    assert csv[0] == "loss,n,rmse_m,rmse_m_std,rmse_m_n,rmse_m_p,mae_m,mae_m_std,mae_m_n,mae_m_p"
    assert csv[2].startswith("L_contr,45,2.420,0.028,2,,1.32,0.03,2,")
    assert csv[4] == "L_contr,90,,,0,,,,0,"
    frame_ = table.to_frame()
    assert frame_["rmse_m"].iloc[0] == pytest.approx(2.52)
    assert frame_["rmse_m_n"].tolist() == [3, 2, 3, 0]


def test_a_planted_difference_is_marked_and_a_null_one_is_not() -> None:
    runs = _runs(
        {
            "L_base": [(2.50, 1.40), (2.51, 1.41), (2.52, 1.39)],
            "n=45": [(2.40, 1.41), (2.41, 1.39), (2.42, 1.40)],  # rmse 0.1 lower: planted
            "n=60": [(2.49, 1.40), (2.53, 1.41), (2.51, 1.39)],  # same distribution: null
            "n=90": [(2.30, 1.20), (2.60, 1.60)],  # two seeds only: never tested
        }
    )
    table = build_table(SPEC, CELLS, frame(runs), seeds=[0, 1, 2])
    rows = {r.cells[""].label: r for r in table.rows}
    assert rows["n=45"].entries[("", "rmse")].significant
    assert rows["n=45"].entries[("", "rmse")].p_value < 0.01  # type: ignore[operator]
    assert not rows["n=45"].entries[("", "mae")].significant
    assert not rows["n=60"].entries[("", "rmse")].significant
    assert rows["n=60"].entries[("", "rmse")].p_value > 0.5  # type: ignore[operator]
    assert rows["n=90"].entries[("", "rmse")].p_value is None
    assert rows["L_base"].entries[("", "rmse")].p_value is None  # the baseline itself
    body = _body(table)
    assert body[1][2] == "**2.410** ± 0.010† (n=3)"
    assert "†" not in body[2][2] and "†" not in body[1][3]
    md = table.to_markdown()
    assert "† p < 0.05 against the baseline row L_base, Welch's t-test over seeds (1 of 4" in md
    assert r"\textbf{2.410} $\pm$ 0.010$^{\dagger}$" in table.to_latex()


def test_missing_failed_running_and_stale_runs_are_counted() -> None:
    runs = _runs({"L_base": [(2.5, 1.4)], "n=45": [(2.4, 1.3)]})
    n60, n90 = CELLS[2], CELLS[3]
    runs += [
        run(n60, 0, {}, state="FAIL", trial=10),
        run(n90, 0, {}, state="RUNNING", trial=11),
        # a stale run: flagged by the sweep, or a cell / seed the spec no longer has
        run(n60, 0, {"test/all/rmse": 1.0, "test/all/mae": 1.0}, trial=12, stale=True),
        {**run(n60, 0, {"test/all/rmse": 1.0, "test/all/mae": 1.0}, trial=13), "cell": "old"},
        run(n60, 5, {"test/all/rmse": 1.0, "test/all/mae": 1.0}, trial=14),
    ]
    table = build_table(SPEC, CELLS, frame(runs), seeds=[0])
    assert table.counts.expected == 4 and table.counts.complete == 2
    assert (table.counts.failed, table.counts.running, table.counts.missing) == (1, 1, 0)
    assert table.counts.stale == 3
    # Two values in the column: a best, but no second best (that needs three).
    assert [r[2] for r in _body(table)] == ["2.500", "**2.400**", "—", "—"]
    md = table.to_markdown()
    assert "—: no result. 2 of 4 runs complete; 1 running, 1 failed." in md
    assert "3 stale runs (not in the current spec) left out." in md
    latex = table.to_latex()
    assert r"---: no result. 2 of 4 runs complete; 1 running, 1 failed." in latex
    assert "1.000" not in md  # no stale value leaks into the table


def test_a_retried_run_replaces_its_failure_and_the_latest_complete_wins() -> None:
    base = CELLS[0]
    runs = [
        run(base, 0, {}, state="FAIL", trial=0),
        run(base, 0, {"test/all/rmse": 2.0, "test/all/mae": 1.0}, trial=1),
        run(base, 0, {"test/all/rmse": 3.0, "test/all/mae": 1.5}, trial=2),
    ]
    table = build_table(SPEC, CELLS[:1], frame(runs), seeds=[0])
    assert table.rows[0].entries[("", "rmse")].values == (3.0,)
    assert table.counts.complete == 1 and table.counts.failed == 0


def test_no_runs_gives_a_table_of_dashes_with_the_count() -> None:
    table = build_table(SPEC, CELLS, None, seeds=[0, 1])
    assert all(r[2:] == ["—", "—"] for r in _body(table))
    assert "0 of 8 runs complete; 8 missing." in table.to_markdown()


def test_a_complete_run_without_a_metric_is_counted() -> None:
    runs = [run(CELLS[0], 0, {"test/all/rmse": 2.0}, trial=0)]
    table = build_table(SPEC, CELLS[:1], frame(runs), seeds=[0])
    assert _body(table)[0][2:] == ["2.000", "—"]
    assert "1 of 1 runs complete; 1 complete without every metric." in table.to_markdown()


def test_spec_and_cells_that_do_not_fit_fail_with_one_line() -> None:
    twins = [
        cell("a", loss__contrastive__n=60, optim__lr=1e-3),
        cell("b", loss__contrastive__n=60, optim__lr=1e-4),
    ]
    with pytest.raises(ConfigError, match=r"cells 'a' and 'b' show the same key columns"):
        build_table(SPEC, twins, None, seeds=[0])
    grouped = load_table_spec(
        {
            "metrics": ["rmse"],
            "groups": [{"id": "thr", "text": "T", "where": {"data.modality": "thermal"}}],
        }
    )
    with pytest.raises(ConfigError, match=r"table.groups: cell 'rgb' matches no column group"):
        build_table(grouped, [cell("rgb", data__modality="rgb")], None, seeds=[0])
    with pytest.raises(ConfigError, match=r"table.baseline: .* matches no cell"):
        build_table(SPEC, CELLS[1:], None, seeds=[0])
    mixed = load_table_spec({"metrics": ["irmse"]})
    with pytest.raises(ConfigError, match=r"irmse has different units in one block"):
        build_table(mixed, [cell("a"), cell("b", data__dataset="vivid")], None, seeds=[0])
    with pytest.raises(ConfigError, match=r"seeds: \[0, 0\] lists a seed twice"):
        build_table(SPEC, CELLS, None, seeds=[0, 0])


def test_label_column_by_default_and_explicit_units() -> None:
    spec = load_table_spec({"metrics": [{"metric": "irmse", "unit": "1/mm"}]})
    runs = [run(CELLS[0], 0, {"test/all/irmse": 6.7971}, trial=0)]
    md = build_table(spec, CELLS[:1], frame(runs), seeds=[0]).to_markdown()
    assert md.splitlines()[0] == "| Cell   | iRMSE (1/mm) |"
    assert md.splitlines()[2] == "| L_base |        6.797 |"


def test_a_row_without_a_cell_in_a_group_is_blank_not_missing() -> None:
    spec = load_table_spec(
        {
            "columns": [{"id": "method", "title": "Method", "key": "network.name"}],
            "groups": [
                {"id": "thr", "text": "Thermal", "where": {"data.modality": "thermal"}},
                {"id": "rgb", "text": "RGB", "where": {"data.modality": "rgb"}},
            ],
            "metrics": ["rmse"],
        }
    )
    cells = [
        cell("nlspn thermal", network__name="nlspn", data__modality="thermal"),
        cell("nlspn rgb", network__name="nlspn", data__modality="rgb"),
        cell("lrru thermal", network__name="lrru", data__modality="thermal"),
    ]
    runs = [
        run(c, 0, {"test/all/rmse": v}, trial=i)
        for i, (c, v) in enumerate(zip(cells, [2.1, 3.2, 2.0], strict=True))
    ]
    table = build_table(spec, cells, frame(runs), seeds=[0])
    # Two values in the thermal column: a best only; one in RGB: nothing to rank.
    assert _body(table) == [["nlspn", "2.100", "3.200"], ["lrru", "**2.000**", ""]]
    assert "no result" not in table.to_markdown()
    assert r"lrru & \textbf{2.000} &  \\" in table.to_latex()


def test_markdown_names_its_split_and_seeds_and_marks_what_mlflow_renders() -> None:
    one = {"L_base": [(2.5, 1.5)], "n=45": [(2.4, 1.4)], "n=60": [(2.3, 1.3)], "n=90": [(2.6, 1.6)]}
    markdown = build_table(SPEC, CELLS, frame(_runs(one)), seeds=[0]).to_markdown()
    assert "<u>" not in markdown and "_2.400_" in markdown  # MLflow's preview prints <u> as is
    assert (
        "Metrics on the test split (`test/<condition>/<metric>`): one seed per cell (seed 0)."
        in markdown
    )
    assert "mean" not in markdown.lower()
    two = {k: [v[0], (v[0][0] + 0.1, v[0][1])] for k, v in one.items()}
    markdown = build_table(SPEC, CELLS, frame(_runs(two)), seeds=[0, 1]).to_markdown()
    assert "test split" in markdown and "mean ± std over seeds [0, 1]" in markdown


@pytest.mark.parametrize(
    ("labels", "italic"), [(["L_base", "n=45"], False), (["L_base", "n=45", "n=60"], True)]
)
def test_the_legend_names_only_the_marks_the_table_shows(labels: list[str], italic: bool) -> None:
    """Two rows have a best and no second best: their legend promises no italics."""
    values = {"L_base": [(3.0, 2.0)], "n=45": [(2.0, 1.0)], "n=60": [(2.5, 1.5)]}
    cells = [c for c in CELLS if c.label in labels]
    table = build_table(SPEC, cells, frame(_runs({k: values[k] for k in labels})), seeds=[0])
    text = table.to_markdown()
    assert "**Bold**: the best" in text
    assert ("_italic_" in text) is italic, text
    assert (text.count("_2.500_") == 1) is italic, text


def test_groups_from_puts_one_axis_across_the_columns() -> None:
    """``groups_from: KEY`` is the pivot shortcut: the same table as one group per value."""
    cells = [
        cell(f"{net} {'ours' if on else 'base'}", network__name=net, loss__contrastive__enabled=on)
        for net in ("nlspn", "lrru")
        for on in (False, True)
    ]
    rows = [run(c, 0, {"test/all/rmse": 1.0 + i}, trial=i) for i, c in enumerate(cells)]
    common = {
        "columns": [{"id": "net", "title": "Network", "key": "network.name"}],
        "metrics": ["rmse"],
    }
    pivot = load_table_spec({**common, "groups_from": "loss.contrastive.enabled"})
    explicit = load_table_spec(
        {
            **common,
            "groups": [
                {
                    "id": "enabled_false",
                    "text": "false",
                    "where": {"loss.contrastive.enabled": False},
                },
                {"id": "enabled_true", "text": "true", "where": {"loss.contrastive.enabled": True}},
            ],
        }
    )
    got = build_table(pivot, cells, frame(rows), seeds=[0])
    want = build_table(explicit, cells, frame(rows), seeds=[0])
    assert got.to_markdown() == want.to_markdown()
    assert got.render("csv") == want.render("csv")
    assert len(_body(got)) == 2  # one row per network, the two variants side by side
    with pytest.raises(ConfigError, match="groups or groups_from"):
        load_table_spec({**explicit.model_dump(mode="json"), "groups_from": "network.name"})


def test_the_csv_holds_each_seeds_value_with_per_seed() -> None:
    rows = _runs({"L_base": [(3.0, 2.0), (5.0, 4.0)], "n=45": [(2.0, 1.0)]})
    table = build_table(SPEC, CELLS[:2], frame(rows), seeds=[0, 1])
    plain = table.to_csv().splitlines()
    assert "rmse_m_seed0" not in plain[0]
    header, base, n45 = table.to_csv(per_seed=True).splitlines()
    names = header.split(",")
    assert names[names.index("rmse_m") : names.index("rmse_m") + 5] == [
        "rmse_m",
        "rmse_m_std",
        "rmse_m_n",
        "rmse_m_seed0",
        "rmse_m_seed1",
    ]
    fields = dict(zip(names, base.split(","), strict=True))
    assert (fields["rmse_m"], fields["rmse_m_seed0"], fields["rmse_m_seed1"]) == (
        "4.000",
        "3.000",
        "5.000",
    )
    fields = dict(zip(names, n45.split(","), strict=True))
    assert (fields["rmse_m_n"], fields["rmse_m_seed0"], fields["rmse_m_seed1"]) == (
        "1",
        "2.000",
        "",
    )
