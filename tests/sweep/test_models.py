"""The trained models after a sweep: registered in MLflow's registry, loaded back by URI.

One real sweep (two cells, trained for real on a tiny synthetic MS2) is run through the CLI;
the real SQLite MLflow store holds its registry. The services tests repeat the registration
against a real ``mlflow server``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import mlflow
import pytest
import torch
import yaml
from mlflow.tracking import MlflowClient

import cops
from cops.errors import ConfigError
from cops.inference import load_checkpoint
from cops.sweep import Sweep
from cops.sweep.models import (
    alias_for,
    model_of,
    register_best,
    registry_name,
    resolve_model,
)
from tests.helpers.cli import cli_output
from tests.helpers.specs import cli_args, fit_spec, sweep_options, write_spec

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> tuple[Sweep, str, Path]:
    """A finished two-cell sweep, its ``run`` output and its folder (run as its own process: a
    module-scoped fixture cannot use capsys)."""
    root = tmp_path_factory.mktemp("models")
    spec = fit_spec(root)
    spec["base"]["overrides"]["trainer.max_epochs"] = 1
    spec["cells"] = [
        {"label": "L_base", "overrides": {"loss.contrastive.enabled": False}},
        {"label": "COPS", "overrides": {}},
    ]
    path = write_spec(root / "two.yaml", spec)
    argv = ["run", str(path), *cli_args(root), "--no-progress"]
    proc = subprocess.run(
        [sys.executable, "-c", "from cops.cli import main; main()", *argv],
        capture_output=True,
        text=True,
        cwd=root,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    (root / "run.stderr").write_text(proc.stderr)
    return Sweep.load(path, **sweep_options(root)), proc.stdout, root


def test_a_finished_sweep_registers_the_best_trial_of_each_row(
    finished: tuple[Sweep, str, Path],
) -> None:
    sweep, out, _ = finished
    name = registry_name(sweep.name)
    assert name == "fit_resume-paper"
    assert f"models: {name} (2 rows, 2 new); best: models:/{name}@best" in out
    client = MlflowClient(sweep.tracking_uri)
    versions = client.search_model_versions(f"name = '{name}'")
    assert len(versions) == 3  # a version per row, and @best's own
    results = sweep.results()
    metric = sweep.spec.objective.metric
    best_row = results.loc[results[metric].idxmin()]
    best = client.get_model_version_by_alias(name, "best")
    assert best.run_id == best_row["run_id"]
    for label in ("L_base", "COPS"):
        version = client.get_model_version_by_alias(name, alias_for(label))
        row = results.loc[results["label"] == label].iloc[0]
        assert version.run_id == row["run_id"]
        # Each version says which row, seed and objective value it holds.
        assert version.tags["cops.label"] == label and version.tags["cops.seed"] == "0"
        assert version.tags["cops.objective"] == metric
        assert float(version.tags["cops.objective.value"]) == pytest.approx(row[metric], 1e-5)
        assert version.aliases == [alias_for(label)]
    # @best is the newest version, holding the best row's logged model and no other alias:
    # MLflow's registry list shows the newest version's alias first.
    assert int(best.version) == max(int(v.version) for v in versions)
    assert best.aliases == ["best"] and best.description.startswith("@best: ")
    row_version = client.get_model_version_by_alias(name, alias_for(best_row["label"]))
    assert model_of(best) == model_of(row_version) is not None
    assert sweep.best_model() == f"models:/{name}@best"
    # mlflow.pytorch's pickling warning comes at every version it saves: printed once.
    err = (finished[2] / "run.stderr").read_text()
    assert err.count("Saving pytorch model by Pickle") == 1, err[-2000:]


def test_running_a_finished_sweep_again_registers_nothing_twice(
    finished: tuple[Sweep, str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    sweep, _, root = finished
    assert sweep.path is not None
    code, out, _ = cli_output(["run", str(sweep.path), *cli_args(root), "--no-progress"], capsys)
    assert code == 0 and "(2 rows, 0 new)" in out
    client = MlflowClient(sweep.tracking_uri)
    versions = client.search_model_versions(f"name = '{registry_name(sweep.name)}'")
    assert len(versions) == 3
    exp = client.get_experiment_by_name(sweep.name)
    assert len(client.search_logged_models([exp.experiment_id])) == 2


def test_cops_load_model_gives_the_best_trials_network(
    finished: tuple[Sweep, str, Path],
) -> None:
    sweep, _, root = finished
    model, cfg = cops.load_model(
        sweep.best_model(), tracking_uri=sweep.tracking_uri, cache_dir=root / "cache"
    )
    resolved = resolve_model(
        sweep.best_model(), tracking_uri=sweep.tracking_uri, cache_dir=root / "cache"
    )
    row = sweep.results().set_index("run_id").loc[resolved.run_id]
    local = sweep.ckpt_dir(row["cell"], int(row["seed"])) / "best.ckpt"
    network, same = load_checkpoint(local)
    assert cfg == same and not model.training
    assert not any(n.startswith("projection") for n, _ in model.named_parameters())
    image, sparse = torch.rand(1, 3, 32, 64), torch.rand(1, 1, 32, 64) * 10
    sparse[sparse < 8] = 0
    batch = {"image": image, "sparse": sparse, "K": torch.eye(3)[None]}
    with torch.no_grad():
        assert torch.allclose(model(image, sparse), network(batch).depth)


def test_mlflow_loads_the_registered_model_by_alias_in_a_plain_process(
    finished: tuple[Sweep, str, Path],
) -> None:
    sweep, _, root = finished
    code = (
        "import mlflow.pytorch, torch\n"
        f"m = mlflow.pytorch.load_model('models:/{registry_name(sweep.name)}@best')\n"
        "out = m(torch.zeros(2, 3, 32, 64), torch.zeros(2, 1, 32, 64))\n"
        "print(type(m).__name__, tuple(out.shape))\n"
    )
    env = {**os.environ, "MLFLOW_TRACKING_URI": sweep.tracking_uri}
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=root, env=env
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.split("\n")[-2] == "DepthCompleter (2, 1, 32, 64)"


def test_a_model_name_that_names_nothing_is_one_line(finished: tuple[Sweep, str, Path]) -> None:
    sweep, _, root = finished
    kw = {"tracking_uri": sweep.tracking_uri, "cache_dir": root / "cache"}
    with pytest.raises(ConfigError, match=r"^model: 'nope': expected a checkpoint file"):
        resolve_model("nope", **kw)
    with pytest.raises(ConfigError, match=r"models:/fit_resume-paper@worst: not in the model"):
        resolve_model("models:/fit_resume-paper@worst", **kw)
    with pytest.raises(ConfigError, match=r"run 0{32} has no checkpoints/best.ckpt"):
        resolve_model("0" * 32, **kw)


def test_each_version_is_a_logged_model_of_its_run_with_the_trials_test_metrics(
    finished: tuple[Sweep, str, Path],
) -> None:
    sweep, _, root = finished
    client = MlflowClient(sweep.tracking_uri)
    name = registry_name(sweep.name)
    exp = client.get_experiment_by_name(sweep.name)
    assert exp is not None
    models = {m.model_id: m for m in client.search_logged_models([exp.experiment_id])}
    for version in client.search_model_versions(f"name = '{name}'"):
        model = models[model_of(version)]  # version -> logged model -> run
        assert model.source_run_id == version.run_id and str(model.status) == "READY"
        run = client.get_run(version.run_id)
        assert model.name == f"{run.data.tags['cops.label']} s0"
        assert model.tags["cops.label"] == run.data.tags["cops.label"]
        assert (
            model.params["loss.contrastive.enabled"] == run.data.params["loss.contrastive.enabled"]
        )
        tests = {k: v for k, v in run.data.metrics.items() if k.startswith("test/")}
        assert tests and {m.key: m.value for m in model.metrics} == tests
        assert {m.run_id for m in model.metrics} == {run.info.run_id}
        # The model's metrics are the run's own points: the run's history gained none.
        assert len(client.get_metric_history(run.info.run_id, "test/all/rmse")) == 1
        # The run lists it among its outputs (the run page's "Logged models").
        assert [o.model_id for o in run.outputs.model_outputs] == [model.model_id]
        # The model lists its registered versions (the Models tab's "Registered models").
        listed = json.loads(model.tags["mlflow.modelVersions"])
        assert {"name": name, "version": int(version.version)} in listed
        # MLmodel names the logged model (MLflow 3's link from the files to the model).
        folder = mlflow.artifacts.download_artifacts(
            client.get_model_version_download_uri(name, version.version),
            dst_path=str(root / f"mlmodel-{version.version}"),
        )
        meta = yaml.safe_load((Path(folder) / "MLmodel").read_text())
        assert version.source == f"models:/{model.model_id}"  # the UI's "Source model" link
        assert meta["model_id"] == model.model_id and meta["run_id"] == version.run_id


def test_a_version_registered_before_logged_models_is_replaced_by_a_linked_one(
    finished: tuple[Sweep, str, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    sweep, _, root = finished
    elsewhere = f"sqlite:///{root / 'elsewhere.db'}"  # the user's own, never written here
    monkeypatch.setenv("MLFLOW_TRACKING_URI", elsewhere)
    client = MlflowClient(sweep.tracking_uri)
    name = registry_name(sweep.name)
    best = client.get_model_version_by_alias(name, "best")
    run = client.get_run(best.run_id)
    label = run.data.tags["cops.label"]
    row = client.get_model_version_by_alias(name, alias_for(label))
    # What an older cops registered: the run's model folder, no logged model, both aliases.
    old = client.create_model_version(
        name, source=f"{run.info.artifact_uri}/model", run_id=best.run_id, tags={"cops.label": "x"}
    )
    for alias in (alias_for(label), "best"):
        client.set_registered_model_alias(name, alias, old.version)
    registered = {r.label: r for r in register_best(sweep)}
    assert not registered[label].new and registered[label].version == str(row.version)
    assert client.get_model_version_by_alias(name, alias_for(label)).version == row.version
    now = client.get_model_version_by_alias(name, "best")
    assert int(now.version) > int(old.version) and model_of(now) == model_of(best)
    assert registered[label].best_version == str(now.version)
    # Registering set MLflow's process-wide URI for a moment: the user's is back as it was.
    assert os.environ["MLFLOW_TRACKING_URI"] == elsewhere == mlflow.get_tracking_uri()
    assert not (root / "elsewhere.db").exists()
    assert client.get_model_version(name, old.version).aliases == []
