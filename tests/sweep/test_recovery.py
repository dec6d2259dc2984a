"""Recovery: an interrupted run resumes, a worker killed mid-trial is retried from its
checkpoint, and nothing runs twice."""

from __future__ import annotations

import signal
import subprocess
from pathlib import Path

from mlflow.tracking import MlflowClient

from cops import schema
from cops.sweep import Sweep, run_sweep, run_worker, trivial_objective
from cops.sweep.objectives import read_checkpoint_epoch
from tests.helpers.cli import cops_sweep
from tests.helpers.recovery import one_complete_per_cell, running_with_checkpoint, wait_until
from tests.helpers.services import BIN
from tests.helpers.specs import cli_args, sweep_options, tiny_spec, write_spec


def test_an_interrupted_run_resumes_only_what_is_missing(stores: Path) -> None:
    path = write_spec(stores / "grid.yaml", tiny_spec(cells=4))
    sweep = Sweep.load(path, profile="synthetic", **sweep_options(stores))
    proc = cops_sweep(
        "run",
        str(path),
        "--profile",
        "synthetic",
        "--workers",
        "2",
        "--objective",
        "trivial",
        "--trial-seconds",
        "6",  # 3 epochs of 2 s: time to stop one in the middle
        "--no-progress",
        *cli_args(stores),
        cwd=stores,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    try:
        wait_until("a trial past its first epoch", lambda: bool(running_with_checkpoint(sweep)))
    except AssertionError:
        proc.kill()
        raise
    proc.send_signal(signal.SIGINT)  # Ctrl-C on the coordinator only: it stops the workers
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 130, out.decode()

    study = sweep.study()
    assert study is not None
    trials = study.get_trials()
    assert not [t for t in trials if t.state.name == "RUNNING"]  # every worker cleaned up
    stopped = [t for t in trials if t.state.name == "FAIL"]
    assert stopped and all(t.user_attrs["error"].startswith("interrupted") for t in stopped)
    copies = [t for t in trials if t.state.name == "WAITING" and "failed_trial" in t.system_attrs]
    assert sorted(t.system_attrs["failed_trial"] for t in copies) == sorted(
        t.number for t in stopped
    )
    client = MlflowClient(tracking_uri=sweep.tracking_uri)
    for t in stopped:
        assert client.get_run(t.user_attrs["run_id"]).info.status == "KILLED"
    done_before = {t.number for t in trials if t.state.name == "COMPLETE"}
    # Each stopped trial resumes where it stopped: past epoch 0 if it had a checkpoint.
    had_ckpt = {
        t.number: read_checkpoint_epoch(
            sweep.ckpt_dir(t.user_attrs["cell"], t.user_attrs["seed"]) / "last.ckpt"
        )
        is not None
        for t in stopped
    }
    assert any(had_ckpt.values())
    # What the user reads: one line per stopped trial, with where it resumes.
    text = out.decode()
    for t in stopped:
        epoch = t.user_attrs.get("checkpoint_epoch")
        where = "starts over" if epoch is None else f"resumes at epoch {epoch}"
        line = (
            f"trial {t.number} ({t.user_attrs['label']} s{t.user_attrs['seed']}) re-queued; "
            f"{where}; rerun the same command"
        )
        assert line in text, text
    assert any(t.user_attrs.get("checkpoint_epoch") is not None for t in stopped)
    status = subprocess.run(
        [
            str(BIN / "cops-sweep"),
            "status",
            "--study",
            sweep.name,
            *cli_args(stores, heartbeat=False),
        ],
        cwd=stores,
        capture_output=True,
        text=True,
        check=False,
    )
    assert status.returncode == 0 and "failed:" not in status.stdout, status.stdout
    assert status.stdout.count("re-queued: trial") == len(stopped), status.stdout

    # Re-running does only what is missing, and the stopped trials resume from checkpoints,
    # which the run says.
    rerun = subprocess.run(
        [
            str(BIN / "cops-sweep"),
            "run",
            str(path),
            "--profile",
            "synthetic",
            "--workers",
            "1",
            "--objective",
            "trivial",
            "--trial-seconds",
            "6",
            *cli_args(stores),
        ],
        cwd=stores,
        capture_output=True,
        text=True,
        check=False,
    )
    assert rerun.returncode == 0, rerun.stdout + rerun.stderr
    assert "enqueued 0" in rerun.stdout, rerun.stdout
    resumed = [t for t in stopped if had_ckpt[t.number]]
    assert rerun.stdout.count("from its checkpoint") == len(resumed), rerun.stdout
    assert rerun.stdout.count(": COMPLETE test/all/rmse=") == 4 - len(done_before), rerun.stdout
    one_complete_per_cell(sweep)
    finished = {t.number: t for t in study.get_trials()}
    for copy in copies:
        again = finished[copy.number]
        assert again.state.name == "COMPLETE"
        if had_ckpt[copy.system_attrs["failed_trial"]]:
            assert again.user_attrs["resume_epoch"] >= 1
            assert schema.trial_metrics(again.user_attrs)["resumed_from"] >= 1
        else:
            assert again.user_attrs.get("resume_epoch") is None
            assert schema.trial_metrics(again.user_attrs)["resumed_from"] == 0
        assert again.user_attrs["error"] is None  # the stopped attempt's error is not inherited
    assert {n for n, t in finished.items() if t.state.name == "COMPLETE"} >= done_before


def test_a_killed_worker_is_retried_from_its_checkpoint(stores: Path) -> None:
    path = write_spec(stores / "grid.yaml", tiny_spec(cells=2))
    sweep = Sweep.load(path, profile="synthetic", **sweep_options(stores))
    run_sweep(sweep, workers=0)
    worker = cops_sweep(
        "worker",
        str(path),
        "--profile",
        "synthetic",
        "--objective",
        "trivial",
        "--trial-seconds",
        "9",
        *cli_args(stores),
        cwd=stores,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        wait_until("a trial past its first epoch", lambda: bool(running_with_checkpoint(sweep)))
    finally:
        worker.send_signal(signal.SIGKILL)  # no handler, no cleanup: the trial stays RUNNING
        worker.wait(timeout=60)
    study = sweep.study()
    assert study is not None
    (victim,) = [t for t in study.get_trials() if t.state.name == "RUNNING"]
    victim_run = victim.user_attrs["run_id"]

    # Another worker waits for the silent trial to go stale (heartbeat), fails it, re-queues
    # it, and resumes it from the checkpoint folder of its cell and seed.
    report = run_worker(sweep, objective=trivial_objective, poll_interval=0.5)
    assert {o.state for o in report.outcomes} == {"COMPLETE"}
    trials = {t.number: t for t in study.get_trials()}
    assert trials[victim.number].state.name == "FAIL"
    (retry,) = [t for t in trials.values() if t.system_attrs.get("failed_trial") == victim.number]
    assert retry.state.name == "COMPLETE"
    assert retry.user_attrs["cell"] == victim.user_attrs["cell"]
    assert retry.user_attrs["resume_epoch"] >= 1
    assert schema.trial_metrics(retry.user_attrs)["resumed_from"] >= 1
    one_complete_per_cell(sweep)
    client = MlflowClient(tracking_uri=sweep.tracking_uri)
    dead = client.get_run(victim_run)
    assert dead.info.status == "FAILED"  # reconciled, not RUNNING forever
    assert dead.data.tags[schema.TAG_STATE] == "FAIL"
    assert client.get_run(retry.user_attrs["run_id"]).info.status == "FINISHED"
