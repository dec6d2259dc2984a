"""Plots: the declared PNGs, the values and seed error bars they draw, nothing half-written."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest

from cops.errors import ConfigError
from cops.tables import Table, build_table, load_table_spec
from cops.tables.plots import _plot_bars, _plot_line, plot_table
from tests.helpers.tables import PAPER_FILES, frame, paper_spec, paper_specs, paper_sweep

PNG = b"\x89PNG\r\n\x1a\n"


def _three_seeds(name: str) -> Table:
    cells, runs = paper_sweep(name)
    rows = runs.to_dict("records")
    shifted = [
        {**{k: v + d if k.startswith("test/") else v for k, v in r.items()}, "seed": s}
        for r in rows
        for s, d in ((1, 0.02), (2, -0.02))
    ]
    return build_table(paper_spec(name), cells, frame(rows + shifted), seeds=[0, 1, 2])


@pytest.mark.parametrize("name", sorted(PAPER_FILES))
def test_every_paper_table_plots(name: str, tmp_path: Path) -> None:
    table = _three_seeds(name)
    paths = plot_table(table, tmp_path / "plots")
    expected = [p.stem for p in table.spec.plots] or ["rmse_bars"]
    assert [p.stem for p in paths] == expected
    for path in paths:
        data = path.read_bytes()
        assert data.startswith(PNG) and len(data) > 10_000


def test_rmse_vs_n_draws_means_with_seed_error_bars() -> None:
    table = _three_seeds("ablation_contr")
    fig = _plot_line(table, table.spec.plots[0])  # RMSE vs n, psi_max unset
    ax = fig.axes[0]
    (bars,) = ax.containers
    line, _, (segments,) = bars.lines
    assert list(line.get_xdata()) == [45, 60, 75, 90]
    assert list(line.get_ydata()) == pytest.approx([2.507, 2.434, 2.480, 2.454])
    # Seeds at +-0.02 around the paper's value: std (ddof=1) 0.02, bars from mean-std to mean+std.
    for (x0, y0), (x1, y1) in (s for s in segments.get_segments()):
        assert x0 == x1 and y1 - y0 == pytest.approx(0.04)
    assert ax.get_lines()[-1].get_ydata()[0] == pytest.approx(2.504)  # the L_base line
    assert ax.get_xlabel() == "n (samples per pseudo-class)" and ax.get_ylabel() == "RMSE (m)"


def test_benchmark_bars_put_thermal_beside_rgb_per_condition() -> None:
    table = _three_seeds("benchmark_ms2")
    fig = _plot_bars(table, table.spec.plots[0])
    titles = [ax.get_title() for ax in fig.axes if ax.get_visible()]
    assert titles == ["Day", "Night", "Rain", "Average"]
    average = fig.axes[3]
    thermal, rgb = (c for c in average.containers if hasattr(c, "patches"))
    assert [round(p.get_height(), 3) for p in thermal.patches][:2] == [2.664, 2.596]  # CSPN, S2D
    assert [round(p.get_height(), 3) for p in rgb.patches][:2] == [3.450, 3.392]
    assert [t.get_text() for t in average.get_xticklabels()][:3] == ["CSPN", "S2D", "NLSPN"]


def test_a_plot_with_nothing_to_show_writes_nothing(tmp_path: Path) -> None:
    raw = copy.deepcopy(paper_specs()["ablation_contr"])
    raw["plots"].append({"kind": "line", "x": "loss.contrastive.n", "where": {"optim.lr": 9.0}})
    spec = load_table_spec(raw)
    cells, runs = paper_sweep("ablation_contr")
    table = build_table(spec, cells, runs, seeds=[0])
    with pytest.raises(
        ConfigError, match=r"no cell with results matches where \{'optim.lr': 9.0\}"
    ):
        plot_table(table, tmp_path / "out")
    assert not (tmp_path / "out").exists()
    with pytest.raises(ConfigError, match="no results to plot yet"):
        plot_table(
            build_table(
                paper_spec("benchmark_ms2"), paper_sweep("benchmark_ms2")[0], None, seeds=[0]
            ),
            tmp_path / "b",
        )


def test_one_seed_is_not_called_a_mean_and_the_split_is_named() -> None:
    cells, runs = paper_sweep("ablation_contr")
    table = build_table(paper_spec("ablation_contr"), cells, runs, seeds=[0])
    fig = _plot_line(table, table.spec.plots[0])
    labels = [t.get_text() for ax in fig.axes if (leg := ax.get_legend()) for t in leg.get_texts()]
    assert labels and not [t for t in labels if "mean" in t], labels
    assert fig.get_suptitle() == "test split; one seed per cell"
    assert _plot_line(_three_seeds("ablation_contr"), table.spec.plots[0]).get_suptitle() == (
        "test split; error bars: std over 3 seeds"
    )
