"""The real thing: a worker training through ``cops.train.fit`` is killed with SIGKILL in
the middle of a trial; the retry resumes Lightning from the trial's ``last.ckpt``."""

from __future__ import annotations

import signal
from pathlib import Path

from mlflow.tracking import MlflowClient

from cops import schema
from cops.sweep import Sweep, fit_objective, run_sweep, run_worker
from tests.helpers.cli import cops_sweep
from tests.helpers.recovery import one_complete_per_cell, running_with_checkpoint, wait_until
from tests.helpers.specs import cli_args, fit_spec, sweep_options, write_spec


def test_a_worker_killed_mid_fit_resumes_from_last_checkpoint(stores: Path) -> None:
    path = write_spec(stores / "fit.yaml", fit_spec(stores))
    sweep = Sweep.load(path, **sweep_options(stores))
    assert run_sweep(sweep, workers=0).enqueued.added == 1
    log = open(stores / "worker.log", "wb")  # noqa: SIM115 - closed below
    worker = cops_sweep("worker", str(path), *cli_args(stores), cwd=stores, stdout=log, stderr=log)
    try:
        wait_until(
            "the first epoch's checkpoint", lambda: bool(running_with_checkpoint(sweep)), 600
        )
    finally:
        worker.send_signal(signal.SIGKILL)
        worker.wait(timeout=60)
        log.close()
    study = sweep.study()
    assert study is not None
    (victim,) = study.get_trials()
    assert victim.state.name == "RUNNING", (stores / "worker.log").read_text()[-3000:]

    report = run_worker(sweep, objective=fit_objective, poll_interval=0.5)
    assert [o.state for o in report.outcomes] == ["COMPLETE"], report.outcomes
    one_complete_per_cell(sweep)
    retry = study.get_trials()[-1]
    assert retry.system_attrs["failed_trial"] == victim.number
    assert retry.user_attrs["resume_epoch"] >= 1
    metrics = schema.trial_metrics(retry.user_attrs)
    assert {"test/day/rmse", "test/night/rmse", "test/rain/rmse", "test/all/rmse"} <= set(metrics)
    # Lightning itself restarted past epoch 0: the retry's run logs no epoch-0 step.
    client = MlflowClient(tracking_uri=sweep.tracking_uri)
    epochs = [m.value for m in client.get_metric_history(retry.user_attrs["run_id"], "epoch")]
    assert epochs and min(epochs) >= 1
    run = client.get_run(retry.user_attrs["run_id"])
    assert run.info.status == "FINISHED" and run.data.tags[schema.TAG_STATE] == "COMPLETE"
    assert "train/loss" in run.data.metrics and "val/rmse" in run.data.metrics
    artifacts = {a.path for a in client.list_artifacts(run.info.run_id)}
    assert {"config.yaml", "checkpoints", "images"} <= artifacts
    images = [Path(a.path).name for a in client.list_artifacts(run.info.run_id, "images")]
    for condition in ("day", "night", "rain"):  # each panel as an MLflow image at step 0
        assert [name for name in images if name.startswith(f"panel~{condition}+step+0+")]
    assert client.get_run(victim.user_attrs["run_id"]).info.status == "FAILED"
