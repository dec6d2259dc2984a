"""Faults against the real pieces, each bounded in count and time, on loopback only: a worker
SIGKILLed in the middle of a real fit, database sessions cut under four busy workers, and the
MLflow server restarted in the middle of a sweep."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from collections import Counter
from typing import Any

import pytest

from cops.sweep import fit_objective, run_sweep, run_worker
from cops.sweep.models import alias_for, register_best
from cops.sweep.reconcile import reconcile
from cops.sweep.storage import application_name
from tests.helpers.recovery import running_with_checkpoint
from tests.helpers.services import GRACE, HEARTBEAT, Postgres, Topology, finish, wait_for
from tests.helpers.specs import fit_spec, tiny_spec, write_spec

pytestmark = pytest.mark.services


def _one_complete_per_pair(sweep: Any) -> list[Any]:
    """Every cell x seed COMPLETE exactly once (no loss, no duplicate); the COMPLETE trials."""
    study = sweep.study()
    done = [t for t in study.get_trials() if t.state.name == "COMPLETE"]
    pairs = Counter((t.user_attrs["cell"], t.user_attrs["seed"]) for t in done)
    assert len(pairs) == sweep.expected(), f"lost: {sweep.expected() - len(pairs)}"
    assert set(pairs.values()) == {1}, f"duplicated: {[p for p, n in pairs.items() if n > 1]}"
    return done


def _runs_by_id(topology: Topology, study: str) -> dict[str, dict[str, Any]]:
    out = {}
    for run in topology.mlflow.runs(study):
        tags = {t["key"]: t["value"] for t in run["data"].get("tags", [])}
        metrics = {m["key"] for m in run["data"].get("metrics", [])}
        out[run["info"]["run_id"]] = {"status": run["info"]["status"], "tags": tags, "m": metrics}
    return out


def _log(topology: Topology, name: str) -> str:
    return (topology.root / name).read_text(errors="replace")[-3000:]


def test_a_worker_killed_mid_fit_resumes_and_its_run_is_reconciled(topology: Topology) -> None:
    spec = fit_spec(topology.root)
    spec["name"] = "killed_fit"
    # Enough epochs after the first checkpoint that the kill lands mid-fit: with 3, a slow
    # poll once landed after Lightning had finished (and ended the MLflow run) but before the
    # worker recorded the trial.
    spec["base"]["overrides"]["trainer.max_epochs"] = 8
    path = write_spec(topology.root / "fit.yaml", spec)
    sweep = topology.sweep(path)
    assert run_sweep(sweep, workers=0).enqueued.added == 1
    worker = topology.cops_sweep(
        "worker",
        str(path),
        "--heartbeat-interval",
        str(HEARTBEAT),
        "--grace-period",
        str(GRACE),
        log="worker.log",
    )
    try:
        wait_for("the first epoch's checkpoint", lambda: bool(running_with_checkpoint(sweep)), 300)
    finally:
        worker.send_signal(signal.SIGKILL)  # no handler runs: the trial stays RUNNING
        worker.wait(timeout=60)
    study = sweep.study()
    (victim,) = study.get_trials()
    assert victim.state.name == "RUNNING", _log(topology, "worker.log")
    victim_run = victim.user_attrs["run_id"]
    assert _runs_by_id(topology, sweep.name)[victim_run]["status"] == "RUNNING"

    # A reader does not reap; `cops-sweep reconcile` does once the heartbeat is stale.
    assert reconcile(sweep, reap=False).changed == 0
    time.sleep(GRACE + 1)
    report = reconcile(sweep)
    assert (report.reaped, report.failed) == (1, 1), report
    run = _runs_by_id(topology, sweep.name)[victim_run]
    assert run["status"] == "FAILED" and run["tags"]["cops.state"] == "FAIL"

    outcomes = run_worker(sweep, objective=fit_objective, poll_interval=0.5).outcomes
    assert [o.state for o in outcomes] == ["COMPLETE"], outcomes
    (retry,) = _one_complete_per_pair(sweep)
    assert retry.system_attrs["failed_trial"] == victim.number
    assert retry.user_attrs["resume_epoch"] >= 1  # from the killed attempt's last.ckpt
    runs = _runs_by_id(topology, sweep.name)
    assert runs[retry.user_attrs["run_id"]]["status"] == "FINISHED"
    assert "test/all/rmse" in runs[retry.user_attrs["run_id"]]["m"]
    assert [r["status"] for r in runs.values() if r["tags"].get("cops.role") == "trial"].count(
        "RUNNING"
    ) == 0

    # The finished sweep's best model goes to the server's registry (through its artifact
    # proxy) and loads back by alias in a plain process; registering again adds nothing.
    (first,) = register_best(sweep)
    assert first.new and first.aliases == (alias_for("COPS"), "best")
    assert [r.new for r in register_best(sweep)] == [False]
    code = (
        "import mlflow.pytorch, torch\n"
        f"m = mlflow.pytorch.load_model('{sweep.best_model()}')\n"
        "print(tuple(m(torch.zeros(1, 3, 32, 64), torch.zeros(1, 1, 32, 64)).shape))\n"
    )
    env = topology.env()
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert proc.returncode == 0 and proc.stdout.split("\n")[-2] == "(1, 1, 32, 64)", proc.stderr


def test_cut_database_sessions_under_four_workers_lose_and_duplicate_nothing(
    topology: Topology, postgres: Postgres
) -> None:
    # Also the load test in small (benchmarks/bench_storage.py runs 8 workers x 200).
    path = write_spec(topology.root / "cut.yaml", tiny_spec("cut", cells=20, seeds=(0, 1)))
    sweep = topology.sweep(path, profile="synthetic")
    assert run_sweep(sweep, workers=0).enqueued.added == 40
    workers = [
        topology.cops_sweep(
            *topology.worker_args(path, seconds=0.1), "--profile", "synthetic", log=f"w{i}.log"
        )
        for i in range(4)
    ]
    cut = 0
    try:
        for done in (8, 18, 28):  # three cuts, spread over the sweep
            wait_for(f"{done} trials done", lambda d=done: sweep.progress().done >= d, 180)
            cut += postgres.terminate(
                "cops-sweep", database=_database(topology), keep=application_name()
            )
    finally:
        codes = finish(workers)
    assert cut >= 3, "no worker session was cut"
    assert codes == [0, 0, 0, 0], _log(topology, "w0.log")
    done = _one_complete_per_pair(sweep)
    assert len(done) == 40
    reconcile(sweep)
    runs = _runs_by_id(topology, sweep.name)
    for t in done:
        assert runs[t.user_attrs["run_id"]]["status"] == "FINISHED"


def test_an_mlflow_server_restart_mid_sweep_loses_no_result(topology: Topology) -> None:
    table = {"caption": "restart", "metrics": ["rmse"], "baseline": {"loss.contrastive.n": 30}}
    spec = tiny_spec("restart", cells=3, seeds=(0, 1), table=table)
    path = write_spec(topology.root / "restart.yaml", spec)
    sweep = topology.sweep(path, profile="synthetic")
    assert run_sweep(sweep, workers=0).enqueued.added == 6
    workers = [
        topology.cops_sweep(
            *topology.worker_args(path, seconds=1.0), "--profile", "synthetic", log=f"w{i}.log"
        )
        for i in range(2)
    ]
    try:
        wait_for("two trials done", lambda: sweep.progress().done >= 2, 180)
        topology.mlflow.stop(kill=True)  # a crash; the workers' calls retry meanwhile
        topology.mlflow.start()  # same port and store
    finally:
        codes = finish(workers)
    assert codes == [0, 0], _log(topology, "w0.log")
    done = _one_complete_per_pair(sweep)
    reconcile(sweep)  # a run whose end was not logged is completed from Optuna's record
    runs = _runs_by_id(topology, sweep.name)
    for t in done:
        run = runs[t.user_attrs["run_id"]]
        assert run["status"] == "FINISHED" and "test/all/rmse" in run["m"], run
    assert sweep.table().counts.complete == 6


def _database(topology: Topology) -> str:
    """The test's Optuna database, whose sessions it cuts."""
    from sqlalchemy.engine import make_url

    return str(make_url(topology.storage_url).database)
