"""Reconcile: make MLflow agree with Optuna after crashes (``cops-sweep reconcile``).

Optuna's record is the truth: a trial's state, and its final metrics in user attrs. MLflow has
no heartbeat, so a run whose worker was killed stays RUNNING forever, and a run whose worker
lost the tracking server at the end of a trial lacks its final metrics. ``reconcile(sweep)``:

1. with ``reap=True``, fails the RUNNING trials whose heartbeat is older than the grace period
   and re-queues them (Optuna's ``fail_stale_trials`` and the storage's retry callback), as a
   worker does before each claim;
2. ends every trial run that MLflow still shows RUNNING although its trial is finished:
   - trial FAIL: the run FAILED (KILLED when a signal stopped it), with the trial's error;
   - trial COMPLETE or PRUNED: the final metrics from the trial's user attrs, the state tag and
     the checkpoint folder's artifacts are logged, and the run FINISHED, so that a table read
     from MLflow is complete even when the tracking server was down as the trial ended;
   - a run that its trial does not record (a retried create whose first reply was lost):
     KILLED;
3. sets the parent run FINISHED once every cell x seed is done.

``cops-sweep run`` calls it before and after its workers run, ``cops-sweep status`` without
reaping (a reader should not fail trials with its own grace period), and it is safe to run
at any time from anywhere: each step only moves a run or trial that is already over.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from cops import schema
from cops._util import mask_url
from cops.sweep.storage import retry_transient
from cops.sweep.tracking import Tracker

if TYPE_CHECKING:
    import optuna
    from mlflow.entities import Run

    from cops.sweep.study import Sweep

__all__ = ["ReconcileReport", "reconcile"]


@dataclass(frozen=True)
class ReconcileReport:
    """What ``reconcile`` changed.

    Attributes:
        reaped: RUNNING trials failed for a stale heartbeat (each re-queued unless it ran out
            of retries).
        failed: runs of FAIL trials moved from RUNNING to FAILED or KILLED.
        completed: runs of COMPLETE or PRUNED trials given their final metrics and FINISHED.
        orphaned: runs no trial records, KILLED.
        parent_finished: the parent run was moved to FINISHED.
        skipped: why MLflow was not reconciled (no store yet, server unreachable), or None.
        unreachable: the tracking server did not answer (worth telling the user, unlike a
            store that does not exist yet).
    """

    reaped: int = 0
    failed: int = 0
    completed: int = 0
    orphaned: int = 0
    parent_finished: bool = False
    skipped: str | None = None
    unreachable: bool = False

    @property
    def changed(self) -> int:
        return self.reaped + self.failed + self.completed + self.orphaned + self.parent_finished

    def __str__(self) -> str:
        parts = [
            f"{n} {what}"
            for n, what in (
                (self.reaped, "stale trial(s) failed and re-queued"),
                (self.failed, "run(s) of failed trials ended"),
                (self.completed, "run(s) of finished trials completed from Optuna"),
                (self.orphaned, "orphaned run(s) killed"),
            )
            if n
        ]
        if self.parent_finished:
            parts.append("parent run finished")
        text = "reconciled: " + (", ".join(parts) if parts else "nothing to do")
        return text + (f" (MLflow skipped: {self.skipped})" if self.skipped else "")


def reconcile(
    sweep: Sweep, *, reap: bool = True, tracker: Tracker | None = None
) -> ReconcileReport:
    """Reap stale trials (``reap``) and end the MLflow runs that outlived their trials.

    Creates nothing: without a study, a tracking store or the study's experiment there is
    nothing to reconcile. An unreachable tracking server is skipped (``report.skipped``).
    """
    study = sweep.study()
    if study is None:
        return ReconcileReport(skipped="no study yet")
    reaped = _reap(study) if reap and sweep.heartbeat_interval is not None else 0
    tracker = tracker or Tracker(sweep.tracking_uri, study=sweep.name, profile=sweep.profile)
    if not tracker.reachable():
        return ReconcileReport(
            reaped=reaped,
            skipped=f"{mask_url(tracker.uri)} does not answer /health",
            unreachable=True,
        )
    if not tracker.find_study():
        return ReconcileReport(reaped=reaped, skipped="no MLflow experiment for the study yet")
    trials = {
        t.number: t
        for t in retry_transient(lambda: study.get_trials(deepcopy=False), what="reconcile")
    }
    failed = completed = orphaned = 0
    for run in tracker.trial_runs(running=True):
        outcome = _reconcile_run(sweep, tracker, run, trials)
        failed += outcome == "failed"
        completed += outcome == "completed"
        orphaned += outcome == "orphaned"
    parent = tracker.parent_run_id
    parent_finished = (
        parent is not None and sweep.progress().finished and tracker.run_status(parent) == "RUNNING"
    )
    if parent_finished:
        tracker.set_parent_status("FINISHED")
    return ReconcileReport(
        reaped=reaped,
        failed=failed,
        completed=completed,
        orphaned=orphaned,
        parent_finished=parent_finished,
    )


def _reap(study: optuna.Study) -> int:
    import optuna

    def numbers(state: optuna.trial.TrialState) -> set[int]:
        return {t.number for t in study.get_trials(deepcopy=False, states=(state,))}

    state = optuna.trial.TrialState
    before = retry_transient(lambda: numbers(state.RUNNING), what="reconcile")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        retry_transient(lambda: optuna.storages.fail_stale_trials(study), what="reconcile")
    # RUNNING before, FAIL now (a trial that finished normally meanwhile is not counted).
    return len(before & retry_transient(lambda: numbers(state.FAIL), what="reconcile"))


def _reconcile_run(
    sweep: Sweep, tracker: Tracker, run: Run, trials: dict[int, optuna.trial.FrozenTrial]
) -> str | None:
    """End one RUNNING trial run if its trial is over; what was done, or None."""
    run_id = run.info.run_id
    try:
        number = int(run.data.tags.get(schema.TAG_TRIAL, ""))
    except ValueError:
        return None
    trial = trials.get(number)
    if trial is None:
        why = f"orphaned: no trial {number} in the study"
        tracker.mark(run_id, state="FAIL", status="KILLED", error=why)
        return "orphaned"
    from optuna.trial import TrialState

    state = trial.state
    if state in (TrialState.RUNNING, TrialState.WAITING):
        # Still running, or about to record this run: a retry copy inherits the dead attempt's
        # run_id until its worker has created its own run and stored it.
        return None
    recorded = trial.user_attrs.get(schema.ATTR_RUN_ID)
    if recorded != run_id:
        why = f"orphaned: trial {number} records run {recorded}"
        tracker.mark(run_id, state="FAIL", status="KILLED", error=why)
        return "orphaned"
    if state == TrialState.FAIL:
        error = trial.user_attrs.get(schema.ATTR_ERROR) or "worker lost (heartbeat stale)"
        status = "KILLED" if str(error).startswith("interrupted") else "FAILED"
        tracker.mark(run_id, state="FAIL", status=status, error=str(error))
        return "failed"
    attrs = trial.user_attrs
    metrics = schema.trial_metrics(attrs)
    cell, seed = attrs.get(schema.ATTR_CELL), attrs.get(schema.ATTR_SEED)
    folder = sweep.ckpt_dir(cell, seed) if cell is not None and seed is not None else None
    tags: dict[str, Any] = {schema.TAG_RECONCILED: "1"}
    if schema.ATTR_FIT_SECONDS in attrs:
        tags[schema.TAG_FIT_SECONDS] = f"{float(attrs[schema.ATTR_FIT_SECONDS]):.3f}"
    if folder is not None and not folder.is_dir():
        folder = None  # reconciled from another host than the worker's
    tracker.finish_trial(
        run_id,
        state=state.name,
        metrics={k: float(v) for k, v in metrics.items()},
        tags=tags,
        artifacts=folder,
    )
    return "completed"
