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
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

from cops import schema
from cops._util import mask_url
from cops.config import TrainConfig, flatten
from cops.errors import StorageError
from cops.sweep._faults import fault_point
from cops.sweep.cells import run_name, trial_hash
from cops.sweep.checkpoints import (
    CheckpointSync,
    Resumed,
    prepare_resume,
    remove_local_resume,
    remove_uploads,
)
from cops.sweep.devices import HostSlot, apply_threads, choose_threads, device_label, usable_cpus
from cops.sweep.objectives import OBJECTIVES, Objective, TrialContext
from cops.sweep.storage import (
    cancel_if_duplicate,
    has_copy,
    has_live_copy,
    heartbeat_storage,
    is_transient,
    read_record,
    register_host,
    requeue,
    retry_transient,
    set_user_attrs,
    study_storage,
    trial_storage_id,
    try_claim,
)
from cops.sweep.study import Sweep, TrialSetup
from cops.sweep.tracking import Tracker, axis_params, git_sha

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


@dataclass(frozen=True)
class Claim:
    """A trial this worker moved from WAITING to RUNNING."""

    trial_id: int
    #: The trial as read just before the claim (its state still WAITING there).
    frozen: optuna.trial.FrozenTrial
    #: Whether another live trial (WAITING, RUNNING, COMPLETE, PRUNED) had the same cell x
    #: seed in that read: only then can this one be a duplicate (``cancel_if_duplicate``).
    live_copy: bool
    #: Whether an earlier attempt may have uploaded checkpoints: the trial is a retry, or
    #: another trial of its cell x seed exists. A first attempt skips the search for them.
    retried: bool


def claim(study: optuna.Study) -> Claim | None:
    """Atomically move the oldest WAITING trial to RUNNING, or None when none is WAITING.

    One read of the study serves the claim and the duplicate screen. A copy of the cell x
    seed that appears after that read is added under the queue lock, which refuses it while
    this trial is live, so a trial whose read showed no live copy needs no locked check.
    """
    from optuna.trial import TrialState

    storage = study_storage(study)
    trials = retry_transient(lambda: study.get_trials(deepcopy=False), what="claim")
    for t in trials:
        if t.state != TrialState.WAITING:
            continue
        trial_id = trial_storage_id(t)
        if retry_transient(functools.partial(try_claim, storage, trial_id), what="claim"):
            fault_point("claimed")  # the claim window: RUNNING, no heartbeat yet
            retried = schema.SYS_FAILED_TRIAL in t.system_attrs or has_copy(trials, t)
            return Claim(trial_id, t, has_live_copy(trials, t), retried)
    return None


def claim_next(study: optuna.Study) -> int | None:
    """Atomically move the oldest WAITING trial to RUNNING; its trial id, or None."""
    claimed = claim(study)
    return None if claimed is None else claimed.trial_id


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


#: The signals that stop a worker once its trial is recorded and re-queued: Ctrl-C, and the
#: SIGTERM of ``kill``, Kubernetes, ``scancel`` and SLURM's ``--signal=TERM@<s>``.
STOP_SIGNALS: tuple[signal.Signals, ...] = (signal.SIGTERM, signal.SIGINT)


@contextlib.contextmanager
def _stop_on_signals(signals: tuple[signal.Signals, ...] = STOP_SIGNALS) -> Iterator[_Stop]:
    stop = _Stop()
    if threading.current_thread() is not threading.main_thread():
        yield stop  # signals are delivered to the main thread only
        return
    previous = {s: signal.signal(s, stop.handler) for s in signals}
    try:
        yield stop
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


_SLURM_TAGS = {
    schema.ATTR_SLURM_JOB: schema.TAG_SLURM_JOB,
    schema.ATTR_SLURM_TASK: schema.TAG_SLURM_TASK,
}


def slurm_ids() -> dict[str, str]:
    """The SLURM job (``<array job>_<task>`` in an array) and array task this process runs
    in, as trial attrs; {} outside SLURM."""
    env = os.environ
    array, task = env.get("SLURM_ARRAY_JOB_ID"), env.get("SLURM_ARRAY_TASK_ID")
    if array and task:
        return {schema.ATTR_SLURM_JOB: f"{array}_{task}", schema.ATTR_SLURM_TASK: task}
    job = env.get("SLURM_JOB_ID")
    return {schema.ATTR_SLURM_JOB: job} if job else {}


def absolute_paths(cfg: TrainConfig, base: Path) -> TrainConfig:
    """``cfg`` with a relative ``data.root`` (and ``data.pseudo_dir``) joined to ``base``:
    the folder the sweep was enqueued from, not whichever one a worker started in."""
    data = cfg.data
    update: dict[str, Any] = {}
    if not data.root.is_absolute():
        update["root"] = base / data.root
    if data.pseudo_dir is not None and not data.pseudo_dir.is_absolute():
        update["pseudo_dir"] = base / data.pseudo_dir
    if not update:
        return cfg
    return cfg.model_copy(update={"data": data.model_copy(update=update)})


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().replace("\n", " ")
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _finite(value: Any) -> bool:
    return isinstance(value, int | float) and math.isfinite(float(value))


def run_worker(
    sweep: Sweep,
    *,
    objective: Objective | None = None,
    options: Mapping[str, Any] | None = None,
    forever: bool = False,
    poll_interval: float = 2.0,
    max_trials: int | None = None,
    on_outcome: Callable[[TrialOutcome], None] | None = None,
    threads: int | None = None,
    size_threads: bool = False,
    stop_signals: tuple[signal.Signals, ...] = STOP_SIGNALS,
) -> WorkerReport:
    """Run trials of ``sweep`` until none is WAITING or RUNNING (``forever``: keep polling).

    A trial RUNNING in another worker may still come back (its worker may die and the trial
    be re-queued once its heartbeat is stale), so the worker waits for those too.
    ``objective`` defaults to the sweep's (``SweepOptions.objective``) and ``options`` (what
    the objective gets in ``TrialContext.options``) to its trial seconds. Raises
    ``StorageError`` when the study does not exist (enqueue it first) and
    ``KeyboardInterrupt`` after one of ``stop_signals``, once the trial is recorded.

    ``threads`` fixes the intra-op threads (``--threads``); ``size_threads`` (what
    ``cops-sweep worker`` passes) sizes them before each trial from the cores this worker may
    use and the workers on its host (``cops.sweep.devices``), unless ``OMP_NUM_THREADS`` is
    set. Neither: the calling process's threads are left as they are.
    """
    study = _join(sweep)
    tracker = Tracker(sweep.tracking_uri, study=sweep.name, profile=sweep.profile)
    tracker.ensure_study(description=sweep.spec.description)
    run = functools.partial(
        _run_trial,
        sweep,
        study,
        tracker=tracker,
        objective=objective or OBJECTIVES[sweep.options.objective],
        options=options if options is not None else {"seconds": sweep.options.trial_seconds},
    )
    report = WorkerReport(outcomes=[])
    reap = _Reaper(study)
    with _stop_on_signals(stop_signals) as stop, HostSlot():  # counted by the host's workers
        try:
            while max_trials is None or len(report.outcomes) < max_trials:
                claimed = _next_trial(
                    study, stop, reap, forever=forever, poll_interval=poll_interval
                )
                if claimed is None:
                    break
                if isinstance(claimed, int):
                    continue  # idle: polled again
                if size_threads or threads is not None:
                    _size_threads(threads)
                outcome = run(claimed, stop=stop)
                report.outcomes.append(outcome)
                if on_outcome is not None:
                    on_outcome(outcome)
        except Interrupted as exc:
            raise KeyboardInterrupt(str(exc)) from None
    return report


def _join(sweep: Sweep) -> optuna.Study:
    """Open the sweep's study as a worker: it must exist; the host is registered, and the
    study's record gives the folder relative paths resolve against."""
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
    record = retry_transient(
        lambda: read_record(study_storage(study), sweep.name), what="worker start"
    )
    if record is not None:
        sweep.workdir = Path(record.workdir)
    log.info("worker %s on %s", sweep.name, mask_url(sweep.storage_url))
    return study


class _Reaper:
    """Fails the study's stale trials (their retry callback re-queues them), at most once
    per ``every`` s: a heartbeat goes stale over its grace period (seconds to minutes), so
    a worker that finishes several trials a second need not look each time."""

    def __init__(self, study: optuna.Study, every: float = 1.0) -> None:
        self.study, self.every = study, every
        self._last = -math.inf

    def __call__(self) -> None:
        import optuna

        if time.monotonic() - self._last < self.every:
            return
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            retry_transient(
                lambda: optuna.storages.fail_stale_trials(self.study), what="reap stale"
            )
        self._last = time.monotonic()


def _next_trial(
    study: optuna.Study, stop: _Stop, reap: _Reaper, *, forever: bool, poll_interval: float
) -> Claim | int | None:
    """Claim the next trial; -1 after an idle poll (trials run elsewhere, or ``forever``);
    None when nothing is WAITING or RUNNING any more."""
    import optuna

    stop.check()
    reap()
    claimed = claim(study)
    if claimed is not None:
        return claimed
    running = retry_transient(
        lambda: study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)),
        what="poll",
    )
    if not forever and not running:
        return None
    with stop.interruptible():
        time.sleep(poll_interval)
    return -1


@dataclass
class _Attempt:
    """One claimed trial as it goes through the steps of ``_run_trial``."""

    sweep: Sweep
    study: optuna.Study
    claim: Claim
    tracker: Tracker
    number: int = -1
    started: float = field(default_factory=time.perf_counter)
    trial: optuna.Trial | None = None
    setup: TrialSetup | None = None
    config: TrainConfig | None = None  # what trains: the cell's, relative paths resolved
    resumed: Resumed | None = None
    run_id: str | None = None
    sync: CheckpointSync | None = None
    metrics: dict[str, float] = field(default_factory=dict)
    logged: set[str] | None = None  # the metric keys the objective logged to the run
    value: float | None = None
    state: str = "FAIL"
    error: str | None = None  # FAIL: the one-line error; PRUNED: the pruner's note
    trace: str | None = None
    fit_seconds: float = 0.0
    interrupted: BaseException | None = None
    lost_connection: bool = False
    cancelled: bool = False

    @property
    def trial_id(self) -> int:
        return self.claim.trial_id

    @property
    def ckpt_dir(self) -> Path:
        assert self.setup is not None
        return self.sweep.ckpt_dir(self.setup.cell_id, self.setup.seed)

    def failed(self, exc: BaseException) -> None:
        """What an exception out of the trial's steps means for its outcome."""
        import optuna

        if isinstance(exc, _Duplicate):  # already FAIL'ed, with the reason, by the check
            self.error, self.cancelled = str(exc), True
        elif isinstance(exc, optuna.TrialPruned):
            self.state, self.error = "PRUNED", str(exc) or "pruned"
        elif isinstance(exc, KeyboardInterrupt | SystemExit | Interrupted):
            self.interrupted, self.error = exc, f"interrupted ({_one_line(exc)})"
        else:
            self.error, self.trace = _one_line(exc), traceback.format_exc()
            self.lost_connection = is_transient(exc)


def _run_trial(
    sweep: Sweep,
    study: optuna.Study,
    claimed: Claim,
    *,
    tracker: Tracker,
    objective: Objective,
    options: Mapping[str, Any],
    stop: _Stop,
) -> TrialOutcome:
    """Claim checks, set-up, resume, train; then record, finish the run and report. An
    interrupted trial is recorded and re-queued before ``Interrupted`` is raised again."""
    a = _Attempt(sweep, study, claimed, tracker)
    with _Heartbeat(heartbeat_storage(study), claimed.trial_id, sweep.heartbeat_interval):
        try:
            _check_claim(a)
            _set_up(a)
            _start_run(a)
            _train(a, objective, options, stop)
        except (KeyboardInterrupt, SystemExit, Interrupted, Exception) as exc:
            a.failed(exc)
    recorded = _record_outcome(a)
    _finish_run(a, recorded)
    outcome = _report(a, recorded)
    if a.interrupted is not None:
        raise Interrupted(str(a.interrupted))
    return outcome


def _check_claim(a: _Attempt) -> None:
    """A retried trial ends its dead attempt's run; a copy of a cell x seed that is done or
    running elsewhere is cancelled (``_Duplicate``)."""
    storage = study_storage(a.study)
    frozen = a.claim.frozen
    a.number = frozen.number
    _reconcile_retry(frozen, a.tracker, storage, a.trial_id)
    if not a.sweep.is_search and a.claim.live_copy:
        duplicate = retry_transient(
            lambda: cancel_if_duplicate(a.study, a.trial_id), what=f"trial {a.number}"
        )
        if duplicate is not None:
            raise _Duplicate(duplicate)


def _set_up(a: _Attempt) -> None:
    """The trial's cell, seed and config (relative paths resolved against the folder the
    sweep was enqueued from), and where it resumes: the local ``last.ckpt`` if sound, else
    the latest one an earlier attempt uploaded."""
    import optuna

    a.sweep.reseed_sampler(a.study, a.number)
    a.trial = optuna.Trial(a.study, a.trial_id)
    setup = a.setup = a.sweep.setup_trial(a.trial)
    a.config = absolute_paths(setup.config, a.sweep.workdir)
    a.resumed = prepare_resume(
        a.tracker if a.claim.retried else None,
        cell=setup.cell_id,
        seed=setup.seed,
        ckpt_dir=a.ckpt_dir,
        number=a.number,
    )


def _start_run(a: _Attempt) -> None:
    """The trial's MLflow run, and the attrs that say where and how it runs."""
    sweep, setup, resumed = a.sweep, a.setup, a.resumed
    assert setup is not None and a.trial is not None
    resume = None if resumed is None else resumed.epoch
    slurm = slurm_ids()
    attrs: dict[str, Any] = {
        schema.ATTR_GIT_SHA: git_sha(),
        schema.ATTR_WORKER: f"{socket.gethostname()}:{os.getpid()}",
        schema.ATTR_DEVICE: device_label(),
        schema.ATTR_THREADS: _threads_now(),
        **slurm,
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
        a.number,
        setup.label,
        setup.seed,
        "" if resume is None else f" (resuming at epoch {resume})",
    )
    # A grid's name leads with what tells the cell apart, as publishing keeps it.
    leads = {} if sweep.is_search else sweep.run_name_leads
    flat = flatten(a.config or setup.config)
    a.run_id = a.tracker.start_trial(
        run_name=run_name(setup.label, setup.seed, a.number, lead=leads.get(setup.label, "")),
        tags={
            schema.TAG_CELL: setup.cell_id,
            schema.TAG_LABEL: setup.label,
            schema.TAG_SEED: setup.seed,
            schema.TAG_TRIAL: a.number,
            schema.TAG_CONFIG_HASH: trial_hash(setup.config),
            schema.TAG_DEVICE: device_label(),
            **_resume_tags(resumed),
            **{_SLURM_TAGS[k]: v for k, v in slurm.items()},
        },
        params={**flat, **axis_params(sweep.axis_keys, flat)},
    )
    attrs[schema.ATTR_RUN_ID] = a.run_id
    storage = study_storage(a.study)
    set_attrs = functools.partial(set_user_attrs, storage, a.trial_id, attrs)
    retry_transient(set_attrs, what=f"trial {a.number}")


def _resume_tags(resumed: Resumed | None) -> dict[str, Any]:
    if resumed is None:
        return {}
    return {
        schema.TAG_RESUME_EPOCH: resumed.epoch,
        schema.TAG_RESUMED_FROM_RUN: resumed.run_id or "local",
        schema.TAG_RESUMED_FROM_EPOCH: resumed.epoch,
    }


def _train(a: _Attempt, objective: Objective, options: Mapping[str, Any], stop: _Stop) -> None:
    """Run the objective with its checkpoints synced to the run; COMPLETE with the spec's
    objective metric as the value."""
    setup, sweep = a.setup, a.sweep
    assert setup is not None and a.config is not None
    assert a.run_id is not None and a.trial is not None
    ctx = TrialContext(
        study=sweep.name,
        profile=sweep.profile,
        number=a.number,
        label=setup.label,
        cell_id=setup.cell_id,
        seed=setup.seed,
        config=a.config,
        ckpt_dir=a.ckpt_dir,
        run_id=a.run_id,
        tracking_uri=a.tracker.uri,
        resume_epoch=None if a.resumed is None else a.resumed.epoch,
        monitor=sweep.monitor,
        options=options,
        trial=a.trial,
    )
    a.logged = ctx.logged
    t0 = time.perf_counter()
    try:
        with CheckpointSync(a.tracker, a.run_id, a.ckpt_dir) as a.sync, stop.interruptible():
            result = objective(ctx)
    finally:
        a.fit_seconds = time.perf_counter() - t0
    a.metrics = {k: float(v) for k, v in result.items() if _finite(v)}
    key = sweep.spec.objective.metric
    if key not in a.metrics:
        raise KeyError(
            f"objective metric {key!r} missing or not finite in the trial's metrics "
            f"(got {sorted(result)[:8]})"
        )
    a.value, a.state = a.metrics[key], "COMPLETE"


def _record_outcome(a: _Attempt) -> bool:
    """Store the outcome in Optuna (the truth) and re-queue what must run again: an
    interrupted trial always, one that lost its connection up to ``max_retry`` times.
    Whether this worker's record stands (False: another declared the trial stale)."""
    from optuna.trial import TrialState

    final: dict[str, Any] = {
        **schema.metric_attrs(a.metrics),
        schema.ATTR_FIT_SECONDS: round(a.fit_seconds, 3),
    }
    if a.state == "FAIL":
        final[schema.ATTR_ERROR] = a.error
    elif a.state == "PRUNED":
        final[schema.ATTR_PRUNED] = a.error
    if a.interrupted is not None:
        stored = a.sync.last_epoch if a.sync is not None else None
        epoch = stored if stored is not None else (a.resumed.epoch if a.resumed else None)
        if epoch is not None:
            final[schema.ATTR_CHECKPOINT_EPOCH] = epoch
    state = TrialState[a.state]
    recorded = a.cancelled or _record(a.study, a.trial_id, state, a.value, final)
    if recorded and a.interrupted is not None:
        _requeue(a.study, a.trial_id)
    elif recorded and a.lost_connection:
        _requeue(a.study, a.trial_id, max_retry=a.sweep.max_retry)
    finished = recorded and not a.cancelled and a.state in ("COMPLETE", "PRUNED")
    if finished and a.setup is not None:  # never retried now: its resume state is dead weight
        remove_local_resume(a.ckpt_dir)
    return recorded


def _finish_run(a: _Attempt, recorded: bool) -> None:
    """End the trial's MLflow run with its metrics and artifacts (best effort: the Optuna
    record is the truth); a finished trial's uploaded resume checkpoints are deleted."""
    if a.run_id is None or a.setup is None:
        return
    try:
        a.tracker.finish_trial(
            a.run_id,
            state=a.state if recorded else "FAIL",
            status="KILLED" if a.interrupted is not None else None,
            metrics=a.metrics,
            artifacts=a.ckpt_dir,
            error=a.error if a.state == "FAIL" else None,
            traceback_text=a.trace,
            tags={schema.TAG_FIT_SECONDS: f"{a.fit_seconds:.3f}"},
            logged=a.logged,
            label=a.setup.label,
        )
        if recorded and a.state != "FAIL" and a.sync is not None and a.sync.uploaded:
            remove_uploads(a.tracker, a.run_id)  # its best.ckpt is the result now
    except Exception as exc:
        log.warning("trial %d: MLflow: %s", a.number, _one_line(exc))


def _report(a: _Attempt, recorded: bool) -> TrialOutcome:
    """The trial's outcome, as one log line (a worker's log) and a ``TrialOutcome``."""
    outcome = TrialOutcome(
        number=a.number,
        label=a.setup.label if a.setup else "?",
        seed=a.setup.seed if a.setup else None,
        state=a.state if recorded else "LOST",
        value=a.value,
        seconds=time.perf_counter() - a.started,
        error=a.error if a.state != "PRUNED" else None,
    )
    level = logging.WARNING if outcome.state in ("FAIL", "LOST") else logging.INFO
    log.log(
        level,
        "trial %d %r seed %s: %s in %.1fs%s%s",
        a.number,
        outcome.label,
        outcome.seed,
        outcome.state,
        outcome.seconds,
        "" if a.value is None else f" {a.sweep.spec.objective.metric}={a.value:.4g}",
        f" ({outcome.error})" if outcome.error else "",
    )
    if a.trace is not None:
        log.debug("trial %d traceback:\n%s", a.number, a.trace)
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
    inherited = {
        key: None
        for key, value in frozen.user_attrs.items()
        if (key in schema.OUTCOME_ATTRS or key.startswith(schema.ATTR_METRIC_PREFIX))
        and value is not None
    }
    set_user_attrs(storage, trial_id, inherited)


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
