"""A worker: claim a WAITING trial, run it, record it, repeat.

The loop is ours rather than ``study.optimize`` because ``optimize`` creates a new trial
whenever none is waiting, which a grid must never do. It keeps optimize's guarantees:

- before each claim it calls ``optuna.storages.fail_stale_trials``: RUNNING trials whose
  heartbeat went silent (a worker killed with SIGKILL, a lost node) become FAIL, and the
  storage's ``RetryHeartbeatStaleTrialCallback`` re-queues each as a WAITING copy;
- while a trial runs, a thread records its heartbeat every ``heartbeat_interval`` seconds;
- the claim is atomic (``storage.py``), so each WAITING trial runs in exactly one worker;
- every storage call is retried after a lost connection (``retry_transient``): a database
  restart, a failover or ``pg_terminate_backend`` costs a reconnect, not the worker.

Outcomes: the objective returns -> COMPLETE with the objective metric as value;
``TrialPruned`` -> PRUNED (its MLflow run FINISHED, ``cops.state=PRUNED``); any other
exception -> FAIL with the error in the trial's user attrs and on the MLflow run, and the
worker goes on (a lost connection that outlived the retries re-queues the trial, up to
``max_retry`` times); SIGINT/SIGTERM -> the trial is FAIL'ed and re-queued at once (no heartbeat
wait), its run KILLED, and the worker stops. Checkpoints live in a folder keyed by cell and
seed, a cache of their copies on the trial's MLflow run (``checkpoints.py``), so every retry,
on any host, resumes from the last epoch of any earlier attempt. A claimed copy of a cell x
seed that is already done or running elsewhere is cancelled, not trained twice.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import math
import os
import signal
import socket
import sys
import threading
import time
import traceback
import warnings
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from types import FrameType
from typing import TYPE_CHECKING, Any

from cops import schema
from cops._util import mask_url
from cops.config import flatten
from cops.errors import StorageError
from cops.sweep._faults import fault_point
from cops.sweep.cells import run_name, run_name_leads, trial_hash
from cops.sweep.checkpoints import (
    CheckpointSync,
    prepare_resume,
    remove_local_resume,
    remove_uploads,
)
from cops.sweep.devices import HostSlot, apply_threads, choose_threads, device_label, usable_cpus
from cops.sweep.objectives import Objective, TrialContext, fit_objective
from cops.sweep.storage import (
    cancel_if_duplicate,
    heartbeat_storage,
    is_transient,
    register_host,
    requeue,
    retry_transient,
    set_user_attrs,
    study_storage,
    trial_storage_id,
    try_claim,
)
from cops.sweep.study import Sweep, TrialSetup
from cops.sweep.tracking import Tracker, git_sha

if TYPE_CHECKING:
    import optuna

    from cops.sweep.storage import BaseHeartbeat

__all__ = ["Interrupted", "TrialOutcome", "WorkerReport", "claim_next", "run_worker"]

log = logging.getLogger(__name__)


class _Duplicate(Exception):
    """The claimed trial's cell x seed is done or running elsewhere: it was cancelled."""


class Interrupted(BaseException):
    """SIGTERM/SIGINT in a worker: finish the bookkeeping of the current trial, then stop."""


@dataclass(frozen=True)
class TrialOutcome:
    number: int
    label: str
    seed: int | None
    state: str
    value: float | None
    seconds: float
    error: str | None = None


@dataclass
class WorkerReport:
    """What one ``run_worker`` call did."""

    outcomes: list[TrialOutcome]

    def count(self, state: str) -> int:
        return sum(1 for o in self.outcomes if o.state == state)


def claim_next(study: optuna.Study) -> int | None:
    """Atomically move the oldest WAITING trial to RUNNING; its trial id, or None."""
    from optuna.trial import TrialState

    storage = study_storage(study)
    waiting = retry_transient(
        lambda: study.get_trials(deepcopy=False, states=(TrialState.WAITING,)), what="claim"
    )
    for t in waiting:
        if retry_transient(
            functools.partial(try_claim, storage, trial_storage_id(t)), what="claim"
        ):
            fault_point("claimed")  # the claim window: RUNNING, no heartbeat yet
            return trial_storage_id(t)
    return None


class _Heartbeat:
    """Records a trial's heartbeat every ``interval`` s in a thread, from the claim on."""

    def __init__(self, storage: BaseHeartbeat, trial_id: int, interval: int | None) -> None:
        self.storage, self.trial_id, self.interval = storage, trial_id, interval
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def __enter__(self) -> _Heartbeat:
        if self.interval is not None:
            # Before anything can hang, and retried: a claimed trial without any heartbeat
            # is never reaped (Optuna only fails trials whose heartbeat went stale).
            retry_transient(lambda: self.storage.record_heartbeat(self.trial_id), what="heartbeat")
            self._thread = threading.Thread(target=self._beat, daemon=True, name="heartbeat")
            self._thread.start()
        return self

    def _beat(self) -> None:
        assert self.interval is not None
        while not self._stop.wait(self.interval):
            try:
                self.storage.record_heartbeat(self.trial_id)
            except Exception as exc:  # "database is locked" and the like: try next beat
                log.warning("heartbeat of trial id %s: %s", self.trial_id, _one_line(exc))

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()


class _Stop:
    """A stop request from SIGTERM/SIGINT, delivered where it is safe.

    While a trial's objective runs (or the worker idles) the signal raises ``Interrupted``
    at once; during the claim and the bookkeeping it only sets ``requested``, checked after
    the trial is recorded, so a signal never leaves a trial half-recorded. Lightning would
    turn a KeyboardInterrupt into ``SystemExit`` and ignore further Ctrl-C; with this handler
    it sees ``Interrupted`` and re-raises it. A second signal is ignored.
    """

    def __init__(self) -> None:
        self.requested: str | None = None
        self.armed = False

    def handler(self, signum: int, frame: FrameType | None) -> None:
        if self.requested is not None:
            return
        self.requested = signal.Signals(signum).name
        if self.armed:
            raise Interrupted(self.requested)

    def check(self) -> None:
        if self.requested is not None:
            raise Interrupted(self.requested)

    @contextlib.contextmanager
    def interruptible(self) -> Iterator[None]:
        self.check()
        self.armed = True
        try:
            yield
        finally:
            self.armed = False


@contextlib.contextmanager
def _stop_on_signals() -> Iterator[_Stop]:
    stop = _Stop()
    if threading.current_thread() is not threading.main_thread():
        yield stop  # signals are delivered to the main thread only
        return
    previous = {s: signal.signal(s, stop.handler) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield stop
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().replace("\n", " ")
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _finite(value: Any) -> bool:
    return isinstance(value, int | float) and math.isfinite(float(value))


def run_worker(
    sweep: Sweep,
    *,
    objective: Objective = fit_objective,
    options: Mapping[str, Any] | None = None,
    forever: bool = False,
    poll_interval: float = 2.0,
    max_trials: int | None = None,
    on_outcome: Callable[[TrialOutcome], None] | None = None,
    threads: int | None = None,
    size_threads: bool = False,
) -> WorkerReport:
    """Run trials of ``sweep`` until none is WAITING or RUNNING (``forever``: keep polling).

    A trial RUNNING in another worker may still come back (its worker may die and the trial
    be re-queued once its heartbeat is stale), so the worker waits for those too. ``options``
    go to the objective (``TrialContext.options``). Raises ``SpecError`` when the study does
    not exist (enqueue it with ``cops-sweep run SPEC --workers 0``) and ``KeyboardInterrupt``
    after a signal.

    ``threads`` fixes the intra-op threads (``--threads``); ``size_threads`` (what
    ``cops-sweep worker`` passes) sizes them before each trial from the cores this worker may
    use and the workers on its host (``cops.sweep.devices``), unless ``OMP_NUM_THREADS`` is
    set. Neither: the calling process's threads are left as they are.
    """
    import optuna

    # A worker may start while the database is cut or restarting: its start retries too.
    study = retry_transient(sweep.study, what="worker start")
    if study is None:
        sweep.check_overrides()
        raise StorageError(
            f"no study {sweep.name} in {mask_url(sweep.storage_url)}; enqueue it first "
            f"(cops-sweep run {sweep.source} --profile {sweep.profile} --workers 0)",
            field="storage",
        )
    retry_transient(lambda: register_host(study, sweep.storage_url), what="worker start")
    enqueued_with = retry_transient(lambda: study.user_attrs, what="worker start")
    if enqueued_with.get(schema.STUDY_SPEC_HASH) not in (None, sweep.spec_hash):
        log.warning(
            "%s differs from the spec %s was enqueued with; trials whose cells changed will "
            "fail as stale (run the sweep again to re-enqueue)",
            sweep.source,
            sweep.name,
        )
    log.info("worker %s on %s", sweep.name, mask_url(sweep.storage_url))
    tracker = Tracker(sweep.tracking_uri, study=sweep.name, profile=sweep.profile)
    tracker.ensure_study(description=sweep.spec.description)
    report = WorkerReport(outcomes=[])
    with _stop_on_signals() as stop, HostSlot():  # counted by its host's other workers
        try:
            while max_trials is None or len(report.outcomes) < max_trials:
                stop.check()
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                    retry_transient(
                        lambda: optuna.storages.fail_stale_trials(study), what="reap stale"
                    )
                trial_id = claim_next(study)
                if trial_id is None:
                    running = retry_transient(
                        lambda: study.get_trials(
                            deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)
                        ),
                        what="poll",
                    )
                    if not forever and not running:
                        break
                    with stop.interruptible():
                        time.sleep(poll_interval)
                    continue
                if size_threads or threads is not None:
                    _size_threads(threads)
                outcome = _run_trial(
                    sweep, study, trial_id, tracker, objective, options or {}, stop
                )
                report.outcomes.append(outcome)
                if on_outcome is not None:
                    on_outcome(outcome)
        except Interrupted as exc:
            raise KeyboardInterrupt(str(exc)) from None
    return report


def _run_trial(
    sweep: Sweep,
    study: optuna.Study,
    trial_id: int,
    tracker: Tracker,
    objective: Objective,
    options: Mapping[str, Any],
    stop: _Stop,
) -> TrialOutcome:
    import optuna
    from optuna.trial import TrialState

    storage = study_storage(study)
    started = time.perf_counter()
    with _Heartbeat(heartbeat_storage(study), trial_id, sweep.heartbeat_interval):
        frozen = retry_transient(lambda: storage.get_trial(trial_id), what="claim")
        number = frozen.number
        setup: TrialSetup | None = None
        run_id: str | None = None
        metrics: dict[str, float] = {}
        error: str | None = None  # FAIL: the one-line error; PRUNED: the pruner's note
        trace: str | None = None
        state = TrialState.FAIL
        value: float | None = None
        fit_seconds = 0.0
        interrupted: BaseException | None = None
        lost_connection = False
        cancelled = False
        sync: CheckpointSync | None = None
        try:
            _reconcile_retry(frozen, tracker, storage, trial_id)
            if not sweep.is_search:  # a copy of a cell x seed done or running elsewhere
                duplicate = retry_transient(
                    lambda: cancel_if_duplicate(study, trial_id), what=f"trial {number}"
                )
                if duplicate is not None:
                    raise _Duplicate(duplicate)
            sweep.reseed_sampler(study, number)
            trial = optuna.Trial(study, trial_id)
            setup = sweep.setup_trial(trial)
            ckpt_dir = sweep.ckpt_dir(setup.cell_id, setup.seed)
            # The local last.ckpt if sound, else the latest one uploaded by an earlier attempt.
            resumed = prepare_resume(
                tracker, cell=setup.cell_id, seed=setup.seed, ckpt_dir=ckpt_dir, number=number
            )
            resume = None if resumed is None else resumed.epoch
            attrs: dict[str, Any] = {
                schema.ATTR_GIT_SHA: git_sha(),
                schema.ATTR_WORKER: f"{socket.gethostname()}:{os.getpid()}",
                schema.ATTR_DEVICE: device_label(),
                schema.ATTR_THREADS: _threads_now(),
            }
            if resumed is not None:
                attrs[schema.ATTR_RESUME_EPOCH] = resumed.epoch
                attrs[schema.ATTR_RESUMED_FROM] = resumed.attr()
            if sweep.is_search:
                attrs.update(
                    {
                        schema.ATTR_STUDY: sweep.name,
                        schema.ATTR_PROFILE: sweep.profile,
                        schema.ATTR_CELL: setup.cell_id,
                        schema.ATTR_LABEL: setup.label,
                        schema.ATTR_SEED: setup.seed,
                        schema.ATTR_CONFIG_HASH: trial_hash(setup.config),
                        schema.ATTR_PARAMS: {**setup.overrides, "seed": setup.seed},
                    }
                )
            log.info(
                "trial %d %r seed %d: started%s",
                number,
                setup.label,
                setup.seed,
                "" if resume is None else f" (resuming at epoch {resume})",
            )
            run_id = tracker.start_trial(
                # A grid's name leads with what tells the cell apart, as publishing keeps it.
                run_name=run_name(
                    setup.label,
                    setup.seed,
                    number,
                    lead=""
                    if sweep.is_search
                    else run_name_leads([c.label for c in sweep.cells()]).get(setup.label, ""),
                ),
                tags={
                    schema.TAG_CELL: setup.cell_id,
                    schema.TAG_LABEL: setup.label,
                    schema.TAG_SEED: setup.seed,
                    schema.TAG_TRIAL: number,
                    schema.TAG_CONFIG_HASH: trial_hash(setup.config),
                    schema.TAG_DEVICE: device_label(),
                    **({} if resume is None else {schema.TAG_RESUME_EPOCH: resume}),
                    **(
                        {}
                        if resumed is None
                        else {
                            schema.TAG_RESUMED_FROM_RUN: resumed.run_id or "local",
                            schema.TAG_RESUMED_FROM_EPOCH: resumed.epoch,
                        }
                    ),
                },
                params=flatten(setup.config),
            )
            attrs[schema.ATTR_RUN_ID] = run_id
            for key, v in attrs.items():
                retry_transient(
                    functools.partial(trial.set_user_attr, key, v), what=f"trial {number}"
                )
            ctx = TrialContext(
                study=sweep.name,
                profile=sweep.profile,
                number=number,
                label=setup.label,
                cell_id=setup.cell_id,
                seed=setup.seed,
                config=setup.config,
                ckpt_dir=ckpt_dir,
                run_id=run_id,
                tracking_uri=tracker.uri,
                resume_epoch=resume,
                monitor=sweep.monitor,
                options=options,
                trial=trial,
            )
            t0 = time.perf_counter()
            try:
                with CheckpointSync(tracker, run_id, ckpt_dir) as sync, stop.interruptible():
                    result = objective(ctx)
            finally:
                fit_seconds = time.perf_counter() - t0
            metrics = {k: float(v) for k, v in result.items() if _finite(v)}
            key = sweep.spec.objective.metric
            if key not in metrics:
                raise KeyError(
                    f"objective metric {key!r} missing or not finite in the trial's metrics "
                    f"(got {sorted(result)[:8]})"
                )
            value = metrics[key]
            state = TrialState.COMPLETE
        except _Duplicate as exc:  # already FAIL'ed, with the reason, by cancel_if_duplicate
            state, error, cancelled = TrialState.FAIL, str(exc), True
        except optuna.TrialPruned as exc:
            state, error = TrialState.PRUNED, str(exc) or "pruned"
        except (KeyboardInterrupt, SystemExit, Interrupted) as exc:
            interrupted = exc
            state, error = TrialState.FAIL, f"interrupted ({_one_line(exc)})"
        except Exception as exc:
            state, error, trace = TrialState.FAIL, _one_line(exc), traceback.format_exc()
            lost_connection = is_transient(exc)
    seconds = time.perf_counter() - started
    final: dict[str, Any] = {
        **schema.metric_attrs(metrics),
        schema.ATTR_FIT_SECONDS: round(fit_seconds, 3),
    }
    if state == TrialState.FAIL:
        final[schema.ATTR_ERROR] = error
    elif state == TrialState.PRUNED:
        final[schema.ATTR_PRUNED] = error
    recorded = cancelled or _record(study, trial_id, state, value, final)
    if recorded and interrupted is not None:
        _requeue(study, trial_id)
    elif recorded and lost_connection:
        _requeue(study, trial_id, max_retry=sweep.max_retry)
    finished = recorded and not cancelled and state in (TrialState.COMPLETE, TrialState.PRUNED)
    if finished and setup is not None:  # never retried now: its resume state is dead weight
        remove_local_resume(sweep.ckpt_dir(setup.cell_id, setup.seed))
    if run_id is not None and setup is not None:
        try:
            tracker.finish_trial(
                run_id,
                state=state.name if recorded else "FAIL",
                status="KILLED" if interrupted is not None else None,
                metrics=metrics,
                artifacts=sweep.ckpt_dir(setup.cell_id, setup.seed),
                error=error if state == TrialState.FAIL else None,
                traceback_text=trace,
                tags={schema.TAG_FIT_SECONDS: f"{fit_seconds:.3f}"},
            )
            if recorded and state != TrialState.FAIL and sync is not None and sync.uploaded:
                remove_uploads(tracker, run_id)  # its best.ckpt is the result now
        except Exception as exc:  # tracking is best effort; the Optuna record is the truth
            log.warning("trial %d: MLflow: %s", number, _one_line(exc))
    outcome = TrialOutcome(
        number=number,
        label=setup.label if setup else "?",
        seed=setup.seed if setup else None,
        state=state.name if recorded else "LOST",
        value=value,
        seconds=seconds,
        error=error if state != TrialState.PRUNED else None,
    )
    level = logging.WARNING if outcome.state in ("FAIL", "LOST") else logging.INFO
    log.log(
        level,
        "trial %d %r seed %s: %s in %.1fs%s%s",
        number,
        outcome.label,
        outcome.seed,
        outcome.state,
        seconds,
        "" if value is None else f" {sweep.spec.objective.metric}={value:.4g}",
        f" ({outcome.error})" if outcome.error else "",
    )
    if trace is not None:
        log.debug("trial %d traceback:\n%s", number, trace)
    if interrupted is not None:
        raise Interrupted(str(interrupted))
    return outcome


def _record(
    study: optuna.Study,
    trial_id: int,
    state: optuna.trial.TrialState,
    value: float | None,
    attrs: Mapping[str, Any],
) -> bool:
    """Store the outcome; False when another worker already declared this trial stale."""
    from optuna.exceptions import UpdateFinishedTrialError
    from optuna.trial import TrialState

    storage = study_storage(study)
    what = f"recording trial id {trial_id}"
    values = [value] if state == TrialState.COMPLETE and value is not None else None
    try:
        retry_transient(functools.partial(set_user_attrs, storage, trial_id, attrs), what=what)
        return bool(
            retry_transient(
                lambda: storage.set_trial_state_values(trial_id, state=state, values=values),
                what=what,
            )
        )
    except UpdateFinishedTrialError:
        # A connection lost after the commit but before its reply: the retry finds the
        # trial already finished, by this very call.
        now = retry_transient(lambda: storage.get_trial(trial_id), what=what)
        if now.state == state and (values is None or now.values == values):
            return True
        log.warning(
            "trial id %s was failed as stale by another worker while it ran (heartbeat "
            "starved?); its retry counts, this result is only in MLflow",
            trial_id,
        )
        return False


def _requeue(study: optuna.Study, trial_id: int, *, max_retry: int | None = None) -> None:
    """Re-queue a FAIL'ed trial now, as the heartbeat retry would after the grace period:
    an interrupted one always, one that lost its connection up to ``max_retry`` times
    (idempotent: a retry after a lost reply finds the copy and adds none)."""
    retry_transient(
        lambda: requeue(study, study_storage(study).get_trial(trial_id), max_retry=max_retry),
        what="re-queue",
    )


def _reconcile_retry(
    frozen: optuna.trial.FrozenTrial,
    tracker: Tracker,
    storage: optuna.storages.BaseStorage,
    trial_id: int,
) -> None:
    """A retried trial inherits the dead attempt's user attrs: end that attempt's MLflow run
    (it stayed RUNNING, MLflow has no heartbeat) and clear the inherited outcome."""
    if schema.SYS_FAILED_TRIAL not in frozen.system_attrs:
        return
    old_run = frozen.user_attrs.get(schema.ATTR_RUN_ID)
    if old_run and tracker.run_status(old_run) == "RUNNING":
        with contextlib.suppress(Exception):
            tracker.mark(
                old_run,
                state="FAIL",
                status="FAILED",
                error="worker lost (heartbeat stale); retried as a new trial",
            )
    for key, value in frozen.user_attrs.items():
        outcome = key in schema.OUTCOME_ATTRS or key.startswith(schema.ATTR_METRIC_PREFIX)
        if outcome and value is not None:
            storage.set_trial_user_attr(trial_id, key, None)


_last_threads: int | None = None


def _size_threads(explicit: int | None) -> None:
    """Size the intra-op threads before a trial (workers on the host may have come or gone)."""
    global _last_threads
    choice = choose_threads(explicit)
    apply_threads(choice)
    if choice.threads != _last_threads:
        log.info("threads: %d (%s)", choice.threads, choice.source)
        _last_threads = choice.threads


def _threads_now() -> int | None:
    torch = sys.modules.get("torch")
    return int(torch.get_num_threads()) if torch is not None else _last_threads


def worker_env(workers: int) -> dict[str, str]:
    """Environment for one of ``workers`` local worker processes: the cores this process may
    use split evenly (unless the user pinned them), so N trainings do not fight over them."""
    env = dict(os.environ)
    if "OMP_NUM_THREADS" not in env:
        threads = max(1, usable_cpus() // max(1, workers))
        env["OMP_NUM_THREADS"] = str(threads)
        env["MKL_NUM_THREADS"] = str(threads)
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env
