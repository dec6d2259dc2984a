"""Results per cell: the mean, spread and per-seed values of a 2-cell x 2-seed sweep, the best
cell by its mean, and the registry's ``@best`` rule, which follows the best cell (the table's
bold row), not the single luckiest seed."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import pytest

from cops.sweep import Sweep, TrialContext, run_sweep, run_worker, trivial_objective
from cops.sweep.models import choose_models
from tests.helpers.cli import cli_output
from tests.helpers.specs import sweep_options, tiny_spec, write_spec

# L_base: one lucky seed (1.0) and a bad one (5.0), mean 3.0; n=30: 2.0 and 2.2, mean 2.1.
RMSE = {("L_base", 0): 1.0, ("L_base", 1): 5.0, ("n=30", 0): 2.0, ("n=30", 1): 2.2}


def _objective(ctx: TrialContext) -> Mapping[str, float]:
    out = dict(trivial_objective(ctx))
    out["test/all/rmse"] = RMSE[(ctx.label, ctx.seed)]
    return out


def _sweep(stores: Path) -> Sweep:
    path = write_spec(stores / "cells.yaml", tiny_spec("cells", cells=2, seeds=(0, 1)))
    sweep = Sweep.load(path, profile="synthetic", **sweep_options(stores))
    run_sweep(sweep, workers=0, objective="trivial")
    run_worker(sweep, objective=_objective)
    return sweep


def test_results_by_cell_and_the_best_cell(stores: Path) -> None:
    sweep = _sweep(stores)
    cells = sweep.results(by="cell")
    assert list(cells["label"]) == ["L_base", "n=30"]  # the table's order
    base, n30 = cells.iloc[0], cells.iloc[1]
    assert (base["n"], base["seeds"]) == (2, [0, 1])
    assert base["test/all/rmse"] == 3.0 and math.isclose(base["test/all/rmse:std"], math.sqrt(8))
    assert base["test/all/rmse:seeds"] == {0: 1.0, 1: 5.0}
    assert math.isclose(n30["test/all/rmse"], 2.1)
    assert sweep.best_cell()["label"] == "n=30"
    assert sweep.best()["label"] == "L_base"  # the single luckiest seed is another row's


def test_at_best_follows_the_best_cell_not_the_luckiest_seed(stores: Path) -> None:
    sweep = _sweep(stores)
    chosen = choose_models(sweep.results(), "test/all/rmse", minimize=True)
    assert chosen is not None
    per_row, overall, why = chosen
    assert {k: v["seed"] for k, v in per_row.items()} == {"L_base": 0, "n=30": 0}
    assert overall["label"] == "n=30" and overall["seed"] == 0
    assert why.startswith("@best: n=30, the table's best row by its mean test/all/rmse")
    assert "over 2 seed(s) (2.1 ± 0.1414)" in why and "best seed, 0 (2)" in why, why


def test_status_counts_cells_reused_after_an_axis_is_added(
    stores: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A grid that gains an axis keeps the cells whose config did not change (psi_max 20 is
    the default); status counts their trials under their new labels."""
    spec = tiny_spec("axis", cells=3, seeds=(0, 1))
    spec["cells"][1] = {"grid": {"loss.contrastive.n": [30, 40]}}
    path = write_spec(stores / "axis.yaml", spec)
    sweep = Sweep.load(path, profile="synthetic", **sweep_options(stores))
    run_sweep(sweep, workers=0, objective="trivial")
    run_worker(sweep, objective=trivial_objective)
    spec["cells"][1] = {
        "grid": {"loss.contrastive.n": [30, 40], "loss.contrastive.psi_max": [20, 30]}
    }
    write_spec(path, spec)
    store = ["--storage", sweep.storage_url, "--runs-dir", str(stores / "runs")]
    code, out, err = cli_output(["status", str(path), "--profile", "synthetic", *store], capsys)
    assert code == 0, err
    assert "6/10 done" in out, out
    rows = {line.split("  ")[0].strip(): line for line in out.splitlines()[1:] if "/2" in line}
    assert "2/2" in rows["n=30, psi_max=20"] and "2/2" in rows["n=40, psi_max=20"], out
    assert "0/2" in rows["n=30, psi_max=30"], out
