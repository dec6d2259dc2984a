"""Resume checkpoints through the tracking server's artifact proxy: a trial killed on one
"host" resumes on another that never saw its runs folder; the latest checkpoint is the only
one kept and is never half-written; a corrupt one falls back to the previous epoch, then to a
fresh start, with one logged line."""

from __future__ import annotations

import hashlib
import logging
import os
import signal
from pathlib import Path

import pytest
import torch
from mlflow.tracking import MlflowClient

from cops import schema
from cops.sweep import run_sweep
from cops.sweep.checkpoints import ARTIFACT_DIR, CheckpointSync, prepare_resume
from cops.sweep.tracking import Tracker
from tests.helpers.services import Topology, finish, wait_for
from tests.helpers.specs import tiny_spec, write_spec

pytestmark = pytest.mark.services


def _uploaded(client: MlflowClient, run_id: str) -> list[str]:
    return sorted(a.path.rsplit("/", 1)[-1] for a in client.list_artifacts(run_id, ARTIFACT_DIR))


def _save(path: Path, epoch: int) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save({"epoch": epoch, "global_step": epoch + 1, "pad": torch.zeros(64 + epoch)}, tmp)
    os.replace(tmp, path)


def _server_file(topology: Topology, run_id: str, epoch: int) -> Path:
    (found,) = [
        p for p in topology.mlflow.artifacts.rglob(f"{epoch:04d}/last.ckpt") if run_id in p.parts
    ]
    return found


def test_a_trial_killed_on_one_host_resumes_on_another_from_the_server(
    topology: Topology,
) -> None:
    path = write_spec(topology.root / "hosts.yaml", tiny_spec("hosts", cells=2))
    sweep = topology.sweep(path, profile="synthetic")
    assert run_sweep(sweep, workers=0).enqueued.added == 2
    client = MlflowClient(tracking_uri=topology.tracking_uri)
    args = [*topology.worker_args(path, seconds=9.0), "--profile", "synthetic"]  # 3 s/epoch
    host_a = topology.cops_sweep(*args, log="a.log", env=topology.env())

    def uploaded_run() -> str | None:
        for t in sweep.study().get_trials(deepcopy=False):
            run = t.user_attrs.get(schema.ATTR_RUN_ID)
            if t.state.name == "RUNNING" and run:
                tags = client.get_run(run).data.tags
                if int(tags.get(schema.TAG_CKPT_EPOCH, -1)) >= 0:
                    return str(run)
        return None

    try:
        wait_for("an uploaded checkpoint", lambda: uploaded_run() is not None, 120)
    finally:
        host_a.send_signal(signal.SIGKILL)
        host_a.wait(timeout=60)
    victim_run = uploaded_run()
    assert victim_run is not None
    tags = client.get_run(victim_run).data.tags
    assert len(_uploaded(client, victim_run)) == 1  # only the latest kept
    local = Path(
        client.download_artifacts(victim_run, tags[schema.TAG_CKPT_PATH], str(topology.root))
    )
    assert hashlib.sha256(local.read_bytes()).hexdigest() == tags[schema.TAG_CKPT_SHA256]
    assert local.stat().st_size == int(tags[schema.TAG_CKPT_SIZE])

    # Host B has its own, empty runs folder: the epochs come from the tracking server.
    env_b = topology.env(COPS_RUNS_DIR=str(topology.root / "host-b"))
    host_b = topology.cops_sweep(*args, log="b.log", env=env_b)
    assert finish([host_b], timeout=180) == [0], (topology.root / "b.log").read_text()[-3000:]
    trials = sweep.study().get_trials()
    assert sorted(t.state.name for t in trials) == ["COMPLETE", "COMPLETE", "FAIL"]
    (retry,) = [t for t in trials if "failed_trial" in t.system_attrs]
    resumed = retry.user_attrs[schema.ATTR_RESUMED_FROM]
    assert resumed["run_id"] == victim_run and resumed["source"] == "mlflow", resumed
    assert resumed["epoch"] == int(tags[schema.TAG_CKPT_EPOCH]) + 1 >= 1
    run_b = client.get_run(retry.user_attrs[schema.ATTR_RUN_ID])
    assert run_b.data.tags[schema.TAG_RESUMED_FROM_RUN] == victim_run
    assert int(run_b.data.tags[schema.TAG_RESUMED_FROM_EPOCH]) == resumed["epoch"]
    assert run_b.data.metrics["resumed_from"] == resumed["epoch"]  # the objective's first epoch
    assert _uploaded(client, run_b.info.run_id) == []  # COMPLETE: its resume copies are gone
    # ... and no tag names one of them any more (at 3 s an epoch, it uploaded some).
    assert not [k for k in run_b.data.tags if k.startswith("cops.ckpt.")], run_b.data.tags


def test_a_corrupt_checkpoint_falls_back_to_the_previous_epoch_then_to_a_fresh_start(
    topology: Topology, caplog: pytest.LogCaptureFixture
) -> None:
    tracker = Tracker(topology.tracking_uri, study="ckpt-corrupt@synthetic", profile="synthetic")
    tracker.ensure_study()
    run_id = tracker.start_trial(
        run_name="c s0 #0",
        tags={schema.TAG_CELL: "c0ffee", schema.TAG_SEED: 0, schema.TAG_TRIAL: 0},
        params={"k": 1},
    )
    host_a = topology.root / "a"
    host_a.mkdir()
    sync = CheckpointSync(tracker, run_id, host_a, keep=2)
    for epoch in range(3):
        _save(host_a / "last.ckpt", epoch)
        assert sync.sync()
    assert not sync.sync()  # unchanged: nothing uploaded
    client = tracker.client
    assert _uploaded(client, run_id) == ["0001", "0002"]
    assert client.get_run(run_id).data.tags[schema.TAG_CKPT_PATH].endswith("0002/last.ckpt")

    host_b = topology.root / "b"

    def resume() -> tuple[object, list[str]]:
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="cops.sweep.checkpoints"):
            got = prepare_resume(tracker, cell="c0ffee", seed=0, ckpt_dir=host_b, number=7)
        return got, [r.getMessage() for r in caplog.records]

    got, lines = resume()  # nothing local: the latest from the server, verified
    assert (got.run_id, got.epoch, got.source) == (run_id, 3, "mlflow") and lines == []
    assert torch.load(host_b / "last.ckpt", weights_only=True)["epoch"] == 2

    # A truncated local copy: set aside, and the server's latest is fetched again.
    (host_b / "last.ckpt").write_bytes((host_b / "last.ckpt").read_bytes()[:40])
    got, lines = resume()
    assert got.epoch == 3 and (host_b / "last.ckpt.corrupt").is_file()
    assert len(lines) == 1 and "local one moved" in lines[0] and "epoch 2" in lines[0], lines

    # The latest on the server corrupt (its hash no longer matches): the previous epoch.
    (host_b / "last.ckpt").unlink()
    latest = _server_file(topology, run_id, 2)
    latest.write_bytes(latest.read_bytes()[:-8] + b"garbage!")
    got, lines = resume()
    assert (got.run_id, got.epoch) == (run_id, 2), got
    assert len(lines) == 1 and "1 corrupt" in lines[0] and "epoch 1" in lines[0], lines
    assert "local" not in lines[0]

    # Every copy corrupt: a fresh start, said once.
    (host_b / "last.ckpt").unlink()
    previous = _server_file(topology, run_id, 1)
    previous.write_bytes(previous.read_bytes()[:100])
    got, lines = resume()
    assert got is None and not (host_b / "last.ckpt").exists()
    assert len(lines) == 1 and "starting fresh" in lines[0], lines
