"""The claim window and idempotent re-queues, on PostgreSQL and a real ``mlflow server``.

- A RUNNING trial with no heartbeat at all (its worker died between the claim and the first
  heartbeat) is reaped once its start is older than the grace period, by ``reconcile`` and by
  every worker before it claims: planted directly in the storage, and made by a worker that
  a fault point SIGKILLs right after its claim commits.
- A re-queue whose reply is lost after it committed (a fault point drops the connection
  there) queues one copy, not two; a worker that claims a copy of a cell x seed that is
  already COMPLETE, or RUNNING in another worker, cancels it instead of training it twice.
"""

from __future__ import annotations

import signal
import time
from collections import Counter
from typing import Any

import optuna
import pytest
import sqlalchemy

from cops import schema
from cops.sweep import _faults, run_sweep, run_worker, trivial_objective
from cops.sweep.objectives import TrialContext
from cops.sweep.reconcile import reconcile
from cops.sweep.storage import heartbeat_storage, study_storage, trial_storage_id, try_claim
from tests.helpers.services import GRACE, Topology, finish
from tests.helpers.specs import tiny_spec, write_spec

pytestmark = pytest.mark.services


def _pairs(sweep: Any, state: str) -> Counter[tuple[str, int]]:
    trials = sweep.study().get_trials(deepcopy=False)
    return Counter(
        (t.user_attrs[schema.ATTR_CELL], t.user_attrs[schema.ATTR_SEED])
        for t in trials
        if t.state.name == state
    )


def _exactly_once(sweep: Any) -> None:
    done = _pairs(sweep, "COMPLETE")
    assert len(done) == sweep.expected() and set(done.values()) == {1}, done
    assert not _pairs(sweep, "WAITING") and not _pairs(sweep, "RUNNING")


def _heartbeats(topology: Topology, trial: optuna.trial.FrozenTrial) -> int:
    """Heartbeats recorded for ``trial``, read from the database itself."""
    engine = sqlalchemy.create_engine(topology.storage_url)
    try:
        with engine.connect() as conn:
            sql = sqlalchemy.text("SELECT count(*) FROM trial_heartbeats WHERE trial_id = :t")
            return int(conn.execute(sql, {"t": trial_storage_id(trial)}).scalar_one())
    finally:
        engine.dispose()


def _worker(topology: Topology, path: Any, log: str, **env: str) -> Any:
    args = [*topology.worker_args(path), "--profile", "synthetic"]
    return topology.cops_sweep(*args, log=log, env=topology.env(**env))


def test_a_planted_claim_without_heartbeat_is_reaped_by_reconcile_and_workers(
    topology: Topology,
) -> None:
    path = write_spec(topology.root / "orphan.yaml", tiny_spec("orphan", cells=2))
    sweep = topology.sweep(path, profile="synthetic")
    assert run_sweep(sweep, workers=0).enqueued.added == 2
    study = sweep.study()
    first, second = study.get_trials()
    assert try_claim(study_storage(study), trial_storage_id(first))  # RUNNING, never beaten
    assert _heartbeats(topology, first) == 0
    assert reconcile(sweep).reaped == 0  # younger than the grace period: may be starting
    time.sleep(GRACE + 1)
    assert reconcile(sweep).reaped == 1
    copies = [t for t in study.get_trials() if t.system_attrs.get("failed_trial") == first.number]
    assert [t.state.name for t in copies] == ["WAITING"]

    # The same orphan, found by a worker before it claims (no reconcile): it finishes.
    assert try_claim(study_storage(study), trial_storage_id(second))
    time.sleep(GRACE + 1)
    worker = _worker(topology, path, "w.log")
    assert finish([worker], timeout=120) == [0], (topology.root / "w.log").read_text()[-3000:]
    _exactly_once(sweep)


def test_a_worker_killed_between_claim_and_first_heartbeat_leaves_no_orphan(
    topology: Topology,
) -> None:
    path = write_spec(topology.root / "window.yaml", tiny_spec("window", cells=2))
    sweep = topology.sweep(path, profile="synthetic")
    assert run_sweep(sweep, workers=0).enqueued.added == 2
    victim = _worker(topology, path, "victim.log", COPS_FAULT="claimed:kill")
    assert victim.wait(timeout=120) == -signal.SIGKILL
    (orphan,) = sweep.study().get_trials(states=(optuna.trial.TrialState.RUNNING,))
    assert _heartbeats(topology, orphan) == 0
    worker = _worker(topology, path, "w.log")
    assert finish([worker], timeout=120) == [0], (topology.root / "w.log").read_text()[-3000:]
    _exactly_once(sweep)
    after = {t.number: t for t in sweep.study().get_trials()}
    assert after[orphan.number].state.name == "FAIL"
    (copy,) = [t for t in after.values() if t.system_attrs.get("failed_trial") == orphan.number]
    assert copy.state.name == "COMPLETE"


def test_a_requeue_whose_reply_is_lost_queues_one_copy(
    topology: Topology, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = write_spec(topology.root / "lost.yaml", tiny_spec("lost", cells=2))
    sweep = topology.sweep(path, profile="synthetic")
    assert run_sweep(sweep, workers=0).enqueued.added == 2
    calls: list[int] = []

    def loses_its_connection_once(ctx: TrialContext) -> dict[str, float]:
        calls.append(ctx.number)
        if len(calls) == 1:
            raise ConnectionError("server closed the connection unexpectedly")
        return trivial_objective(ctx)

    monkeypatch.setattr(_faults, "_fired", set())
    monkeypatch.setenv("COPS_FAULT", "requeued:drop")
    outcomes = run_worker(sweep, objective=loses_its_connection_once, poll_interval=0.5)
    states = Counter(o.state for o in outcomes.outcomes)
    assert states == {"FAIL": 1, "COMPLETE": 2}, outcomes
    assert "requeued" in _faults._fired  # the reply of the re-queue was lost
    trials = sweep.study().get_trials()
    assert sum(1 for t in trials if t.system_attrs.get("failed_trial") == 0) == 1
    _exactly_once(sweep)


def test_a_claimed_duplicate_of_a_done_or_running_pair_is_cancelled(topology: Topology) -> None:
    path = write_spec(topology.root / "dup.yaml", tiny_spec("dup", cells=2))
    sweep = topology.sweep(path, profile="synthetic")
    assert run_sweep(sweep, workers=0).enqueued.added == 2
    study = sweep.study()
    originals = study.get_trials()

    def duplicate(t: optuna.trial.FrozenTrial) -> None:  # as a lost enqueue reply would
        study.add_trial(
            optuna.create_trial(
                state=optuna.trial.TrialState.WAITING,
                user_attrs=t.user_attrs,
                system_attrs=t.system_attrs,
            )
        )

    # Pair 0 is RUNNING in a live worker (heartbeat recorded) when its duplicate is claimed.
    storage = study_storage(study)
    assert try_claim(storage, trial_storage_id(originals[0]))
    heartbeat_storage(study).record_heartbeat(trial_storage_id(originals[0]))
    duplicate(originals[0])
    first = run_worker(sweep, objective=trivial_objective, max_trials=2).outcomes
    assert [o.state for o in first] == ["COMPLETE", "FAIL"], first  # pair 1, then the copy
    cancelled = study.get_trials()[-1]
    assert cancelled.user_attrs[schema.ATTR_ERROR].startswith("duplicate"), cancelled.user_attrs
    assert schema.ATTR_RUN_ID not in cancelled.user_attrs  # no MLflow run was started for it

    # Pair 1 is COMPLETE when its duplicate is claimed; pair 0's original finishes meanwhile.
    storage.set_trial_state_values(
        trial_storage_id(originals[0]), state=optuna.trial.TrialState.FAIL
    )
    run_sweep(sweep, workers=0, retry_failed=True)
    duplicate(study.get_trials()[1])
    second = run_worker(sweep, objective=trivial_objective).outcomes
    assert sorted(o.state for o in second) == ["COMPLETE", "FAIL"], second
    _exactly_once(sweep)
