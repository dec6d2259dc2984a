"""A sweep as MLflow's UI and optuna-dashboard show it.

A trial's MLflow run: metrics at the steps they were logged at, once; each config key as one
param; MLflow's standard source tags and a description. A published sweep: the parent run
points at the best trial, the child runs are named by what tells them apart, and the Optuna
study has its metric's name, the grid's axes as params and its notes instead of JSON attrs.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import optuna
import pytest
from mlflow.tracking import MlflowClient
from optuna_dashboard import get_note

from cops import schema
from cops.sweep import Sweep, run_sweep, run_worker, trivial_objective
from cops.sweep.publish import publish_tables, run_name, run_name_leads
from cops.sweep.tracking import axis_names, git_sha
from tests.helpers.specs import sweep_options, tiny_spec, write_spec
from tests.helpers.trained import TrainedTrial

TABLE = {"caption": "tiny", "metrics": ["rmse", "mae"], "baseline": {"loss.contrastive.n": 30}}


def test_final_metrics_are_one_point_each_at_a_step_the_run_reached(trial: TrainedTrial) -> None:
    client = MlflowClient(trial.tracking_uri)
    run = client.get_run(trial.run_id)
    val = client.get_metric_history(trial.run_id, "val/rmse")
    reached = {m.step for m in val}
    assert len(val) == len(reached) >= 1  # one point per validation, no step-0 replay
    for key in trial.test_metrics:
        history = client.get_metric_history(trial.run_id, key)
        assert len(history) == 1, (key, history)  # logged once: drawn as a value, not a line
        assert history[0].value == pytest.approx(trial.metrics[key], rel=1e-6)
        assert history[0].step == 0  # a value per run: MLflow draws it as a bar, not a dot
    assert run.data.metrics["test/all/rmse"] == pytest.approx(trial.metrics["test/all/rmse"])


def test_the_epoch_metric_is_one_point_per_step_and_none_past_training(
    trial: TrainedTrial,
) -> None:
    client = MlflowClient(trial.tracking_uri)
    epochs = client.get_metric_history(trial.run_id, "epoch")
    validations = client.get_metric_history(trial.run_id, "val/rmse")
    steps = [m.step for m in epochs]
    assert epochs and len(steps) == len(set(steps)), steps  # Lightning logs it per call
    # The test loop's copy (Lightning's counter already past the last epoch) is not logged.
    assert max(m.value for m in epochs) == len(validations) - 1, [m.value for m in epochs]


def test_each_config_key_is_one_param(trial: TrainedTrial) -> None:
    params = MlflowClient(trial.tracking_uri).get_run(trial.run_id).data.params
    assert "loss.contrastive.n" in params and "network.name" in params
    assert not [k for k in params if k.startswith("config/")]


def test_a_trial_run_has_mlflow_standard_tags(trial: TrainedTrial) -> None:
    client = MlflowClient(trial.tracking_uri)
    tags = client.get_run(trial.run_id).data.tags
    assert tags[schema.MLFLOW_GIT_COMMIT] == git_sha() != ""
    assert tags[schema.MLFLOW_SOURCE_NAME] == "cops-sweep" and tags[schema.MLFLOW_USER]
    assert tags[schema.MLFLOW_NOTE].startswith("**COPS**, seed 0, trial 0")
    experiment = client.get_experiment(client.get_run(trial.run_id).info.experiment_id)
    assert experiment.tags[schema.MLFLOW_EXPERIMENT_KIND] == schema.EXPERIMENT_KIND_TRAINING


@pytest.fixture(scope="module")
def published(tmp_path_factory: pytest.TempPathFactory, mlflow_template: Path) -> Sweep:
    """A 3-cell grid (trivial objective) run and published into scratch stores."""
    root = tmp_path_factory.mktemp("published")
    shutil.copy(mlflow_template, root / "mlflow.db")
    path = write_spec(root / "tiny.yaml", tiny_spec(cells=3, table=TABLE))
    sweep = Sweep.load(path, profile="synthetic", **sweep_options(root))
    run_sweep(sweep, workers=0)
    run_worker(sweep, objective=trivial_objective, poll_interval=0.2)
    publish_tables(sweep)
    return sweep


def _runs(sweep: Sweep) -> tuple[MlflowClient, list, object]:
    client = MlflowClient(sweep.tracking_uri)
    exp = client.get_experiment_by_name(sweep.name)
    runs = client.search_runs([exp.experiment_id])
    (parent,) = [r for r in runs if r.data.tags[schema.TAG_ROLE] == schema.ROLE_STUDY]
    return client, [r for r in runs if r is not parent], parent


def test_the_parent_run_points_at_the_best_trial(published: Sweep) -> None:
    client, children, parent = _runs(published)
    best = min(children, key=lambda r: r.data.metrics["test/all/rmse"])
    assert parent.data.tags[schema.TAG_BEST_RUN_ID] == best.info.run_id
    assert parent.data.tags[schema.TAG_BEST_LABEL] == best.data.tags[schema.TAG_LABEL]
    for key, value in best.data.metrics.items():
        if key.startswith(("test/", "val/")):
            assert parent.data.metrics[f"winner/{key}"] == pytest.approx(value)
    spec = client.download_artifacts(parent.info.run_id, "spec.yaml")
    assert Path(spec).read_text() == Path(published.source).read_text()
    publish_tables(published)  # publishing again logs no second point
    assert len(client.get_metric_history(parent.info.run_id, "winner/test/all/rmse")) == 1


def test_children_are_named_by_what_tells_them_apart_and_described(published: Sweep) -> None:
    _, children, _ = _runs(published)
    names = sorted(r.info.run_name for r in children)
    assert names == ["L_base s0 #0", "n=30 s0 #1", "n=40 s0 #2"]
    by_label = {r.data.tags[schema.TAG_LABEL]: r for r in children}
    note = by_label["n=30"].data.tags[schema.MLFLOW_NOTE]
    assert "`loss.contrastive.n=30 seed=0`" in note
    assert "weights at the end of training" in note  # the trivial objective keeps no best.ckpt


def test_runs_carry_their_lead_name_before_publishing(
    tmp_path: Path, mlflow_template: Path
) -> None:
    shutil.copy(mlflow_template, tmp_path / "mlflow.db")
    spec = tiny_spec(cells=3)
    spec["cells"][1]["label"] = "L_base + L_contr (n={loss.contrastive.n})"
    sweep = Sweep.load(
        write_spec(tmp_path / "tiny.yaml", spec), profile="synthetic", **sweep_options(tmp_path)
    )
    run_sweep(sweep, workers=0)
    run_worker(sweep, objective=trivial_objective, poll_interval=0.2)
    _, children, _ = _runs(sweep)  # no publish_tables: the worker's own names
    assert sorted(r.info.run_name for r in children) == [
        "L_base s0 #0",
        "n=30 s0 · L_base + L_contr (n=30) #1",
        "n=40 s0 · L_base + L_contr (n=40) #2",
    ]


def test_run_names_read_apart_at_mlflows_column_width() -> None:
    labels = [
        "L_base",
        *(f"L_base + L_contr (n={n})" for n in (45, 60, 75, 90)),
        *(f"L_base + L_contr (n=60, psi_max={p})" for p in (10, 20, 30)),
    ]
    leads = run_name_leads(labels)
    assert leads["L_base"] == "" and leads["L_base + L_contr (n=45)"] == "n=45"
    assert leads["L_base + L_contr (n=60, psi_max=20)"] == "psi_max=20"
    names = [run_name(label, 0, i, lead=leads[label]) for i, label in enumerate(labels)]
    assert names[1] == "n=45 s0 · L_base + L_contr (n=45) #1"
    assert len({n[:15] for n in names}) == len(names)  # MLflow's column shows ~15 characters
    assert run_name_leads(["a x", "b x"]) == {"a x": "", "b x": ""}  # leads "x" coincide


def test_optuna_dashboard_gets_a_metric_name_params_and_notes(published: Sweep) -> None:
    study = published.study()
    assert study is not None
    assert study.metric_names == ["test/all/rmse"]
    assert not {"spec", "cells", "table"} & set(study.user_attrs)
    for value in study.user_attrs.values():
        assert len(str(value)) < 200, value
    trials = study.get_trials()
    assert {tuple(t.params) for t in trials} == {("loss.contrastive.enabled", "loss.contrastive.n")}
    assert optuna.importance.get_param_importances(study)  # the dashboard's importance works
    note = get_note(study)
    assert "| n=30 |" in note and "## Spec" in note and "cops:host:" in note
    parent = _runs(published)[2].info.run_id
    assert "/#/experiments/" in note and parent in note
    for t in trials:
        trial_note = get_note(optuna.Trial(study, t._trial_id))
        assert t.user_attrs["label"] in trial_note and t.user_attrs["run_id"] in trial_note


def test_each_varied_axis_is_also_a_short_param(published: Sweep) -> None:
    for run in _runs(published)[1]:
        params = run.data.params
        assert params["axis.n"] == params["loss.contrastive.n"]
        assert params["axis.enabled"] == params["loss.contrastive.enabled"]
        assert sorted(k for k in params if k.startswith("axis.")) == ["axis.enabled", "axis.n"]


def test_axis_names_are_the_shortest_suffix_no_other_axis_shares() -> None:
    keys = ["loss.contrastive.n", "loss.contrastive.enabled", "loss.scale_invariant.enabled"]
    assert axis_names(keys) == {
        "loss.contrastive.n": "n",
        "loss.contrastive.enabled": "contrastive.enabled",
        "loss.scale_invariant.enabled": "scale_invariant.enabled",
    }
    assert axis_names(["a.b", "b"]) == {"a.b": "a.b", "b": "b"}


def test_a_grid_that_grows_a_value_keeps_its_params(published: Sweep) -> None:
    grown = tiny_spec(cells=4, table=TABLE)  # n in (30, 40, 50): the range widens
    root = Path(published.runs_dir).parent
    sweep = Sweep.load(
        write_spec(root / "tiny.yaml", grown), profile="synthetic", **sweep_options(root)
    )
    assert run_sweep(sweep, workers=0).enqueued.added == 1
    (outcome,) = run_worker(sweep, objective=trivial_objective, poll_interval=0.2).outcomes
    assert outcome.state == "COMPLETE"
    study = sweep.study()
    assert study is not None
    last = study.get_trials()[-1]
    assert last.params["loss.contrastive.n"] == 50
    assert optuna.importance.get_param_importances(study)


def test_panels_are_images_by_key_with_a_depth_scale(trial: TrainedTrial) -> None:
    import cv2

    client = MlflowClient(trial.tracking_uri)
    images = [a.path for a in client.list_artifacts(trial.run_id, "images")]
    for condition in ("day", "night", "rain"):  # one key per condition, comparable across runs
        # MLflow files key "panel/day" at step 0 as images/panel~day+step+0+...png
        assert [p for p in images if p.startswith(f"images/panel~{condition}+step+0+")], images
    assert not client.list_artifacts(trial.run_id, "panels")  # stored once: as images
    (day,) = [p for p in images if p.startswith("images/panel~day+") and p.endswith(".png")]
    panel = cv2.imread(client.download_artifacts(trial.run_id, day))
    # The panel ends with the colour scale: near (left) red, far (right) blue.
    bar = panel[-30]  # (W, 3) BGR, a row of the bar above its ticks
    near, far = bar[len(bar) // 10], bar[-len(bar) // 10]
    assert near[2] > near[0] + 50 and far[0] > far[2] + 50, (near, far)
