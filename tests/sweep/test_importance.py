"""cops's importance of each axis of a grid (``cops.sweep.importance``): a one-way ANOVA of the
objective per axis with the seeds as replicates, checked against a naive numpy computation on
a conditional grid, and shown where a researcher looks (the study's note, the parent run)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest
from mlflow.tracking import MlflowClient
from optuna_dashboard import get_note
from scipy import stats

from cops import schema
from cops.sweep import Sweep, run_sweep, run_worker, trivial_objective
from cops.sweep.importance import grid_importance
from cops.sweep.publish import publish_tables
from tests.helpers.specs import sweep_options, tiny_spec, write_spec

AXES = ("loss.contrastive.enabled", "loss.contrastive.n", "loss.contrastive.psi_max")


def conditional_spec() -> dict[str, Any]:
    """ablation_contr's shape in small: L_base leaves n and psi_max unset, one grid varies n
    (no psi_max), another psi_max at n=30; two seeds per cell."""
    spec = tiny_spec("cond", seeds=[0, 1], table={"caption": "cond", "metrics": ["rmse"]})
    spec["cells"] = [
        {
            "label": "L_base",
            "overrides": {
                "loss.contrastive.enabled": False,
                "loss.contrastive.n": None,
                "loss.contrastive.psi_max": None,
            },
        },
        {
            "label": "n={loss.contrastive.n}",
            "grid": {"loss.contrastive.n": [30, 40]},
            "overrides": {"loss.contrastive.psi_max": None},
        },
        {
            "label": "n=30, psi_max={loss.contrastive.psi_max}",
            "grid": {"loss.contrastive.psi_max": [10, 30]},
            "overrides": {"loss.contrastive.n": 30},
        },
    ]
    return spec


def _sweep(root: Path, mlflow_template: Path) -> Sweep:
    shutil.copy(mlflow_template, root / "mlflow.db")
    path = write_spec(root / "cond.yaml", conditional_spec())
    return Sweep.load(path, profile="synthetic", **sweep_options(root))


@pytest.fixture(scope="module")
def conditional(tmp_path_factory: pytest.TempPathFactory, mlflow_template: Path) -> Sweep:
    """The conditional grid, run with the trivial objective and published."""
    sweep = _sweep(tmp_path_factory.mktemp("importance"), mlflow_template)
    run_sweep(sweep, workers=0)
    run_worker(sweep, objective=trivial_objective, poll_interval=0.2)
    publish_tables(sweep)
    return sweep


def _by_hand(sweep: Sweep, axis: str) -> tuple[float, float, float, dict[str, float]]:
    """eta squared, F, p and each value's part, from the trials' rows with numpy."""
    frame = sweep.results()
    metric = sweep.spec.objective.metric
    done = frame[frame[schema.COL_STATE] == "COMPLETE"]
    flat = {c.cell_id: c.flat for c in sweep.resolved_cells()}
    keys = [str(flat[c].get(axis)) for c in done[schema.COL_CELL]]
    y = done[metric].to_numpy(float)
    groups = {k: y[[i for i, key in enumerate(keys) if key == k]] for k in dict.fromkeys(keys)}
    ss_total = float(((y - y.mean()) ** 2).sum())
    parts = {k: len(g) * (g.mean() - y.mean()) ** 2 / ss_total for k, g in groups.items()}
    f, p = stats.f_oneway(*groups.values())
    return sum(parts.values()), float(f), float(p), parts


def test_each_axis_of_a_conditional_grid_gets_its_one_way_anova(conditional: Sweep) -> None:
    got = grid_importance(conditional)
    assert got is not None
    assert (got.trials, got.cells, got.expected) == (10, 5, 10)  # 5 cells x 2 seeds
    assert [a.axis for a in got.axes] == list(AXES)
    for axis in got.axes:
        eta, f, p, parts = _by_hand(conditional, axis.axis)
        assert axis.eta_squared == pytest.approx(eta, rel=1e-9)
        assert axis.eta_squared > 0  # every axis moves this objective: none reads 0
        assert axis.f == pytest.approx(f, rel=1e-9) and axis.p == pytest.approx(p, rel=1e-9)
        assert [v.share for v in axis.values] == pytest.approx(list(parts.values()), rel=1e-9)
        assert sum(v.trials for v in axis.values) == 10  # every trial counted, unset included
    unset = {a.axis: [v.value for v in a.values] for a in got.axes}
    assert unset["loss.contrastive.n"] == ["-", "30", "40"]  # L_base's unset n: its own value
    assert unset["loss.contrastive.psi_max"] == ["-", "10", "30"]


def test_the_study_note_and_the_parent_run_show_it(conditional: Sweep) -> None:
    got = grid_importance(conditional)
    assert got is not None
    study = conditional.study()
    assert study is not None
    note = get_note(study)
    section = note.split("## Importance of each axis", 1)[1].split("\n## ", 1)[0]
    assert "PED-ANOVA" in section and "scores 0" in section  # why the dashboard's misleads
    summary = section.split("| axis | value |", 1)[0]  # the first table: one row per axis
    for axis in got.axes:
        (row,) = [ln for ln in summary.splitlines() if ln.startswith(f"| `{axis.axis}` | ")]
        shown = row.split("|")[2].strip()
        assert float(shown) == pytest.approx(axis.eta_squared, abs=0.006) and float(shown) > 0
    # Each cell's trial numbers, the plots' only name for a point.
    cells = note.split("## Cells", 1)[1]
    for t in study.get_trials():
        (row,) = [ln for ln in cells.splitlines() if f"`{t.user_attrs['cell']}`" in ln]
        assert f"{t.number} (s{t.user_attrs['seed']})" in row

    client = MlflowClient(conditional.tracking_uri)
    exp = client.get_experiment_by_name(conditional.name)
    (parent,) = client.search_runs(
        [exp.experiment_id], f"tags.`{schema.TAG_ROLE}` = '{schema.ROLE_STUDY}'"
    )
    for axis in got.axes:
        assert parent.data.metrics[f"importance/{axis.axis}"] == pytest.approx(axis.eta_squared)
    assert "## Importance of each axis" in parent.data.tags[schema.MLFLOW_NOTE]
    saved = Path(client.download_artifacts(parent.info.run_id, "importance.json"))
    assert json.loads(saved.read_text()) == json.loads(json.dumps(got.to_dict()))
    history = client.get_metric_history(parent.info.run_id, f"importance/{AXES[1]}")
    publish_tables(conditional)  # publishing again logs no second point
    again = client.get_metric_history(parent.info.run_id, f"importance/{AXES[1]}")
    assert len(again) == len(history) == 1


def test_an_axis_with_one_value_so_far_shows_why_not_a_zero(
    tmp_path: Path, mlflow_template: Path
) -> None:
    sweep = _sweep(tmp_path, mlflow_template)
    run_sweep(sweep, workers=0)
    run_worker(sweep, objective=trivial_objective, poll_interval=0.2, max_trials=2)
    got = grid_importance(sweep)
    assert got is not None and got.trials == 2  # L_base's two seeds, enqueued first
    assert all(a.eta_squared is None for a in got.axes)
    assert {a.why_none for a in got.axes} == {"one value so far (false)", "one value so far (-)"}
    table = got.to_markdown()
    assert "8 of the 10 cells x seeds the spec expects are not complete" in table
    assert "| `loss.contrastive.n` | none: one value so far (-) |" in table
    assert got.metrics() == {}  # nothing logged as a number on the parent run


def test_a_search_has_no_grid_importance(tmp_path: Path) -> None:
    spec = tiny_spec(
        "searched",
        mode="search",
        search={
            "n_trials": 2,
            "space": {"loss.contrastive.n": {"type": "int", "low": 30, "high": 60}},
        },
    )
    spec.pop("cells")
    sweep = Sweep.load(write_spec(tmp_path / "s.yaml", spec), **sweep_options(tmp_path))
    assert grid_importance(sweep) is None  # Optuna's own importance is meant for a search
