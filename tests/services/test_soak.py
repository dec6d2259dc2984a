"""A chaos soak on loopback: 4 worker processes on PostgreSQL and a real ``mlflow server``
with artifact proxying, split over two runs folders (two "hosts" with no shared disk), run a
grid while a seeded fault driver SIGKILLs random workers (and starts replacements on either
host), cuts their database sessions with ``pg_terminate_backend`` and restarts the MLflow
server once. Then: exactly one COMPLETE per cell x seed, every MLflow run terminal, nothing
WAITING or RUNNING, every retry whose predecessor had uploaded a checkpoint resumed past epoch
0, and the table regenerated complete. The figures are printed (``-s``) and kept in
BENCHMARKS.md.

The trials are the trivial objective's (timed epochs writing real ``last.ckpt`` files), so the
soak measures the orchestration, not training. Bounded to about 3 minutes by default; the
``slow`` variant runs a larger grid with more faults.
"""

from __future__ import annotations

import json
import random
import signal
import subprocess
import time
from collections import Counter
from dataclasses import dataclass
from typing import Any

import pytest
from mlflow.tracking import MlflowClient
from optuna.trial import TrialState

from cops import schema
from cops.sweep import run_sweep
from cops.sweep.reconcile import reconcile
from cops.sweep.storage import application_name
from tests.helpers.services import Postgres, Topology, finish
from tests.helpers.specs import tiny_spec, write_spec

pytestmark = pytest.mark.services


@dataclass(frozen=True)
class Soak:
    cells: int
    seeds: tuple[int, ...]
    trial_seconds: float  # 3 epochs of a third each
    kills: int
    cuts: int
    seed: int = 17
    budget_s: float = 150.0  # the fault phase's bound; the workers then drain


def _soak(topology: Topology, postgres: Postgres, plan: Soak) -> dict[str, Any]:
    started = time.monotonic()
    table = {"caption": "soak", "metrics": ["rmse"], "baseline": {"loss.contrastive.n": 30}}
    spec = tiny_spec("soak", cells=plan.cells, seeds=plan.seeds, table=table)
    path = write_spec(topology.root / "soak.yaml", spec)
    sweep = topology.sweep(path, profile="synthetic")
    assert run_sweep(sweep, workers=0).enqueued.added == sweep.expected()
    args = [*topology.worker_args(path, seconds=plan.trial_seconds), "--profile", "synthetic"]
    args += ["--max-retry", str(plan.kills + 1)]  # one trial may be hit by every kill
    hosts = {h: topology.root / f"host-{h}" for h in "ab"}
    rng = random.Random(plan.seed)
    procs: list[tuple[str, subprocess.Popen[bytes]]] = []

    def start(host: str) -> None:
        env = topology.env(COPS_RUNS_DIR=str(hosts[host]))
        log = f"worker-{len(procs)}-{host}.log"
        procs.append((host, topology.cops_sweep(*args, log=log, env=env)))

    for host in "aabb":
        start(host)
    client = MlflowClient(tracking_uri=topology.tracking_uri)

    def busy_victims() -> list[subprocess.Popen[bytes]]:
        """Live workers whose trial has uploaded a checkpoint (a kill that costs epochs)."""
        by_pid = {p.pid: p for _, p in procs if p.poll() is None}
        out = []
        for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
            pid = int(str(t.user_attrs.get(schema.ATTR_WORKER, ":-1")).rsplit(":", 1)[-1])
            run = t.user_attrs.get(schema.ATTR_RUN_ID)
            if pid in by_pid and run and schema.TAG_CKPT_EPOCH in client.get_run(run).data.tags:
                out.append(by_pid[pid])
        return sorted(out, key=lambda p: p.pid)

    study = sweep.study()
    faults: Counter[str] = Counter()
    killed: set[int] = set()
    actions = ["kill"] * plan.kills + ["cut"] * plan.cuts + ["restart"]
    rng.shuffle(actions)
    try:
        for action in actions:
            time.sleep(rng.uniform(2.0, 5.0))
            if time.monotonic() - started > plan.budget_s or sweep.progress().finished:
                break
            if action == "kill":
                deadline = time.monotonic() + 20
                while not (victims := busy_victims()) and time.monotonic() < deadline:
                    time.sleep(0.5)
                victims = victims or [p for _, p in procs if p.poll() is None]
                if not victims:
                    break
                victim = rng.choice(victims)
                victim.send_signal(signal.SIGKILL)
                victim.wait(timeout=30)
                killed.add(victim.pid)
                start(rng.choice("ab"))  # its replacement, on either host
            elif action == "cut":
                postgres.terminate(
                    "cops-sweep", database=_database(topology), keep=application_name()
                )
            else:
                topology.mlflow.stop(kill=True)
                topology.mlflow.start()
            faults[action] += 1
        finish([p for _, p in procs if p.poll() is None], timeout=240)
    finally:
        for _, p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    # Every worker the driver did not kill outlived the faults and exited 0.
    bad = [(i, h, p.returncode) for i, (h, p) in enumerate(procs) if p.pid not in killed]
    bad = [b for b in bad if b[2] != 0]
    assert not bad, [
        (b, (topology.root / f"worker-{b[0]}-{b[1]}.log").read_text()[-2000:]) for b in bad
    ]
    reconcile(sweep)
    seconds = time.monotonic() - started

    # Invariants.
    study = sweep.study()
    trials = {t.number: t for t in study.get_trials()}
    done = Counter(
        (t.user_attrs["cell"], t.user_attrs["seed"])
        for t in trials.values()
        if t.state.name == "COMPLETE"
    )
    assert len(done) == sweep.expected() and set(done.values()) == {1}, done
    assert not [t for t in trials.values() if t.state.name in ("WAITING", "RUNNING")]
    runs = topology.mlflow.runs(sweep.name)
    assert runs and all(r["info"]["status"] in ("FINISHED", "FAILED", "KILLED") for r in runs), [
        r["info"]["status"] for r in runs
    ]
    resumed, across, saved, with_ckpt = 0, 0, 0, 0
    for t in trials.values():
        history = t.system_attrs.get(schema.SYS_RETRY_HISTORY)
        if t.state.name != "COMPLETE" or not history:
            continue
        before = trials[history[-1]].user_attrs.get(schema.ATTR_RUN_ID)
        had = before is not None and schema.TAG_CKPT_EPOCH in client.get_run(before).data.tags
        info = t.user_attrs.get(schema.ATTR_RESUMED_FROM)
        if had:
            with_ckpt += 1
            assert info is not None and info["epoch"] > 0, (t.number, info)
        if info is not None:
            resumed += 1
            saved += int(info["epoch"])
            across += info["source"] == "mlflow"
    assert sweep.table().counts.complete == sweep.expected()
    figures = {
        "trials": sweep.expected(),
        "faults": dict(faults),
        "workers_started": len(procs),
        "retries_with_checkpoint": with_ckpt,
        "resumed": resumed,
        "resumed_across_hosts": across,
        "epochs_saved": saved,
        "wall_s": round(seconds, 1),
    }
    print("soak figures:", json.dumps(figures))
    return figures


def test_soak(topology: Topology, postgres: Postgres) -> None:
    figures = _soak(
        topology, postgres, Soak(cells=4, seeds=(0, 1), trial_seconds=9.0, kills=3, cuts=2)
    )
    assert figures["faults"].get("kill", 0) >= 2 and figures["faults"].get("restart") == 1
    assert figures["retries_with_checkpoint"] >= 1  # the resume invariant was exercised


@pytest.mark.slow
def test_soak_long(topology: Topology, postgres: Postgres) -> None:
    plan = Soak(cells=8, seeds=(0, 1, 2), trial_seconds=9.0, kills=10, cuts=5, budget_s=600.0)
    figures = _soak(topology, postgres, plan)
    assert figures["faults"].get("kill", 0) >= 8 and figures["faults"].get("restart") == 1
    assert figures["retries_with_checkpoint"] >= 4


def _database(topology: Topology) -> str:
    """The test's Optuna database, whose sessions it cuts."""
    from sqlalchemy.engine import make_url

    return str(make_url(topology.storage_url).database)
