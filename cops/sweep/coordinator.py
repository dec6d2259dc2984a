"""``cops-sweep run``: enqueue from one process, start local workers, show progress.

The coordinator validates the spec fully first (nothing is created for a bad spec), then
creates the study, reconciles (``cops.sweep.reconcile``: stale trials of dead workers are failed
and re-queued, their MLflow runs ended), creates the MLflow experiment and parent run (workers
must not race to create them), enqueues what is missing and starts ``workers`` local
``cops-sweep worker`` processes with a live progress bar; once they exit it reconciles again,
which ends the parent run of a finished sweep. Re-running a finished sweep finds nothing to
enqueue, starts no worker and creates nothing in MLflow.

Workers get the storage and tracking URLs in their environment (``COPS_STORAGE``,
``MLFLOW_TRACKING_URI``), never on their command line, which every user of the host can read
(``ps``): a password in a URL stays out of process listings.

GPUs: each local worker gets its own device, or its own group of ``gpus_per_trial`` devices,
in ``CUDA_VISIBLE_DEVICES`` (``cops.sweep.devices.plan_gpus``): no two workers share one, and a
trial sees exactly what it trains on. ``workers=None`` (``--workers auto``) starts one worker
per group, or one on the CPU.

On Ctrl-C (or SIGTERM) the workers are asked to stop: each records its trial as FAIL and
re-queues it at once, so the next ``run`` resumes it from its checkpoint.
"""

from __future__ import annotations

import contextlib
import logging
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cops import schema
from cops._util import mask_url
from cops.errors import ConfigError, PreflightError
from cops.sweep.devices import plan_gpus
from cops.sweep.preflight import PreflightReport, SplitCount, preflight
from cops.sweep.reconcile import ReconcileReport, reconcile
from cops.sweep.study import EnqueueResult, Progress, Sweep
from cops.sweep.tracking import Tracker
from cops.sweep.worker import worker_env

if TYPE_CHECKING:
    import optuna

    from cops.sweep.slurm import SlurmSettings

__all__ = [
    "WORKER_ENTRY",
    "Failure",
    "Requeued",
    "RunResult",
    "SweepDetached",
    "SweepInterrupted",
    "check_preflight",
    "failures",
    "interrupted",
    "run_sweep",
    "split_lines",
    "worker_urls",
]

log = logging.getLogger(__name__)

_STOP_TIMEOUT_S = 60.0


@dataclass(frozen=True)
class Failure:
    """A cell x seed whose trial of this ``run`` ended FAIL, and no later attempt recovered."""

    trial: int
    label: str
    seed: int | None
    error: str
    log: Path | None = None  # the log of the local worker that ran it, when one did

    def __str__(self) -> str:
        where = f"; see {self.log}" if self.log is not None else ""
        return f"trial {self.trial} {self.label!r} seed {self.seed}: {self.error}{where}"


@dataclass(frozen=True)
class RunResult:
    """What ``run_sweep`` did and where the sweep stands afterwards."""

    enqueued: EnqueueResult
    progress: Progress
    started_workers: int = 0
    worker_codes: Sequence[int] = ()
    logs: Sequence[Path] = field(default_factory=tuple)
    reconciled: Sequence[ReconcileReport] = ()
    failures: Sequence[Failure] = ()
    slurm_job: str | None = None  # the SLURM array job of the workers (--launcher slurm)
    slurm_failed: Sequence[str] = ()  # its tasks that ended in another state than COMPLETED

    @property
    def ok(self) -> bool:
        """Every worker exited 0 and no trial of this run failed for good."""
        codes_ok = all(code == 0 for code in self.worker_codes) and not self.slurm_failed
        return codes_ok and not self.failures


@dataclass(frozen=True)
class Requeued:
    """A trial that a stop interrupted, re-queued to resume from its last checkpoint."""

    trial: int
    label: str
    seed: int | None
    epoch: int | None  # the epoch its checkpoint holds (None: it starts over)

    def __str__(self) -> str:
        seed = "" if self.seed is None else f" s{self.seed}"
        where = "starts over" if self.epoch is None else f"resumes at epoch {self.epoch}"
        return f"trial {self.trial} ({self.label}{seed}) re-queued; {where}"


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C (or SIGTERM) stopped a ``run``: its local workers recorded and re-queued the
    trials they were running (``requeued``); running the same command again resumes them."""

    def __init__(self, requeued: Sequence[Requeued]) -> None:
        super().__init__("interrupted")
        self.requeued = list(requeued)


class SweepDetached(KeyboardInterrupt):
    """Ctrl-C stopped watching a SLURM sweep; its array job ``job_id`` runs on."""

    def __init__(self, job_id: str) -> None:
        super().__init__("detached")
        self.job_id = job_id


#: How a local worker is started: ``cops-sweep worker`` with nothing on its command line;
#: ``worker_urls`` gives it the study, the stores and the runs folder in its environment.
WORKER_ENTRY: tuple[str, ...] = (sys.executable, "-m", "cops.cli", "worker")


def worker_urls(sweep: Sweep) -> dict[str, str]:
    """The environment that makes a ``cops-sweep worker`` join this sweep by its study's
    name (``worker --study``): the study, the storage and tracking URLs, the runs folder."""
    return {
        "COPS_STUDY": sweep.name,
        "COPS_STORAGE": sweep.storage_url,
        "MLFLOW_TRACKING_URI": sweep.tracking_uri,
        "COPS_RUNS_DIR": str(sweep.runs_dir),
    }


def _reconcile(sweep: Sweep, **kwargs: Any) -> ReconcileReport:
    """``reconcile``, but a failure is logged: bookkeeping must not stop a sweep."""
    try:
        return reconcile(sweep, **kwargs)
    except Exception as exc:
        text = mask_url(str(exc).strip().splitlines()[0]) if str(exc).strip() else ""
        log.warning("reconcile: %s: %s", type(exc).__name__, text)
        return ReconcileReport(skipped=f"{type(exc).__name__}")


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    def handler(signum: int, frame: object) -> None:
        raise KeyboardInterrupt(signal.Signals(signum).name)

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def run_sweep(
    sweep: Sweep,
    *,
    workers: int | None = 1,
    gpus: Sequence[int] | None = None,
    gpus_per_trial: int = 1,
    retry_failed: bool = False,
    objective: str | None = None,
    options: Mapping[str, Any] | None = None,
    show_progress: bool = True,
    poll_interval: float = 1.0,
    slurm: SlurmSettings | None = None,
    wait: bool = True,
) -> RunResult:
    """Validate, enqueue, and (``workers`` > 0) run the sweep in local worker processes, or
    in a SLURM job array of ``workers`` tasks (``slurm``).

    ``workers=None`` starts one per GPU group (``gpus``, default every visible GPU, in groups
    of ``gpus_per_trial``), or one on the CPU; each worker is pinned to its group.
    ``objective`` and ``options["seconds"]`` change the sweep's objective and trial seconds
    (what the study records for its workers). ``wait=False`` (SLURM only) returns once the
    array is submitted.

    Raises ``SpecError`` for a bad spec and ``PreflightError`` for data, pseudo-depth, files
    or devices that training would miss (``objective="fit"``), both before anything is
    created; ``SweepInterrupted`` after stopping the local workers when interrupted.
    """
    changes: dict[str, Any] = {}
    if objective is not None:
        changes["objective"] = objective
    if options and "seconds" in options:
        changes["trial_seconds"] = float(options["seconds"])
    if changes:
        sweep = sweep.with_options(**changes)
    sweep.check()
    if gpus_per_trial > 1:
        _check_ddp(sweep, gpus_per_trial)
    if sweep.options.objective == "fit":  # what training reads; trivial reads nothing
        check_preflight(sweep)
    # After the preflight: counting the GPUs imports torch, which a run refused for its data
    # (no data root, no pretrained file) would pay for nothing.
    local = slurm is None and workers != 0
    devices = plan_gpus(workers, gpus=gpus, per_trial=gpus_per_trial) if local else None
    study = sweep.study(create=True)
    assert study is not None
    existing = {t.number: t.state for t in study.get_trials(deepcopy=False)}
    before = _reconcile(sweep)
    enqueued = sweep.enqueue(retry_failed=retry_failed)
    progress = sweep.progress()
    if progress.waiting == 0 and progress.running == 0:
        return RunResult(enqueued=enqueued, progress=progress, reconciled=(before,))

    # Created here even when only enqueueing (workers elsewhere, --workers 0): workers that
    # start together would race to create the parent run, and a tracking server cannot
    # make that create-if-missing atomic.
    tracker = Tracker(sweep.tracking_uri, study=sweep.name, profile=sweep.profile)
    tracker.ensure_study(description=sweep.spec.description)
    tracker.set_parent_status("RUNNING")
    if slurm is not None and workers:
        return _run_on_slurm(
            sweep,
            slurm,
            workers,
            wait=wait,
            show=show_progress,
            poll_interval=poll_interval,
            result=RunResult(enqueued=enqueued, progress=progress, reconciled=(before,)),
            existing=existing,
            tracker=tracker,
        )
    if devices is None:
        return RunResult(enqueued=enqueued, progress=progress, reconciled=(before,))
    procs, logs = _start_local(sweep, devices)
    with _sigterm_as_interrupt():
        try:
            _watch(
                sweep,
                lambda: any(p.poll() is None for p in procs),
                show=show_progress,
                poll_interval=poll_interval,
            )
        except KeyboardInterrupt:
            _stop(procs)
            raise SweepInterrupted(interrupted(study, existing)) from None
    after = _reconcile(sweep, tracker=tracker)  # also ends the parent run once all is done
    by_pid = {p.pid: path for p, path in zip(procs, logs, strict=True)}
    return RunResult(
        enqueued=enqueued,
        progress=sweep.progress(),
        started_workers=len(procs),
        worker_codes=[p.returncode for p in procs],
        logs=logs,
        reconciled=(before, after),
        failures=failures(study, existing, logs=by_pid),
    )


def _start_local(
    sweep: Sweep, devices: Sequence[str | None]
) -> tuple[list[subprocess.Popen[bytes]], list[Path]]:
    """One ``cops-sweep worker`` process per device (None: the CPU), each joining the study
    by its name (``worker_urls``), each with its log under ``<runs dir>/logs/<study>/``."""
    log_dir = sweep.runs_dir / "logs" / sweep.name
    log_dir.mkdir(parents=True, exist_ok=True)
    env = {**worker_env(len(devices)), **worker_urls(sweep)}
    logs = [log_dir / f"worker-{i}.log" for i in range(len(devices))]
    procs: list[subprocess.Popen[bytes]] = []
    try:
        for path, device in zip(logs, devices, strict=True):
            own = env if device is None else {**env, "CUDA_VISIBLE_DEVICES": device}
            if device is not None:
                log.info("worker %s: CUDA_VISIBLE_DEVICES=%s", path.stem, device)
            with open(path, "ab") as out:
                procs.append(
                    subprocess.Popen(WORKER_ENTRY, stdout=out, stderr=subprocess.STDOUT, env=own)
                )
    except BaseException:
        _stop(procs)
        raise
    return procs, logs


def _run_on_slurm(
    sweep: Sweep,
    settings: SlurmSettings,
    workers: int,
    *,
    wait: bool,
    show: bool,
    poll_interval: float,
    result: RunResult,
    existing: Mapping[int, optuna.trial.TrialState],
    tracker: Tracker,
) -> RunResult:
    """Submit ``workers`` array tasks; unless ``wait`` is False, watch the study until the
    array is over. Ctrl-C stops the watching only: the jobs run on (``SweepDetached``)."""
    # deferred: submitit (and its cloudpickle) only for a SLURM run.
    from cops.sweep.slurm import submit_workers

    array = submit_workers(sweep, count=workers, settings=settings)
    log.info("submitted SLURM array job %s (%d tasks)", array.job_id, workers)
    result = replace(result, slurm_job=array.job_id)
    if not wait:
        return result
    study = sweep.study()
    assert study is not None
    with _sigterm_as_interrupt():
        try:
            _watch(sweep, array.alive, show=show, poll_interval=max(poll_interval, 2.0))
        except KeyboardInterrupt:
            raise SweepDetached(array.job_id) from None
    after = _reconcile(sweep, tracker=tracker)
    return replace(
        result,
        progress=sweep.progress(),
        started_workers=workers,
        reconciled=(*result.reconciled, after),
        failures=failures(study, existing),
        slurm_failed=array.failed_tasks(),
    )


def _check_ddp(sweep: Sweep, gpus_per_trial: int) -> None:
    """A trial on a group of GPUs must train on all of them with DDP: say so before anything
    is created."""
    for cfg in sweep.configs():
        tc = cfg.trainer
        if tc.strategy != "ddp" or tc.devices not in ("auto", -1, gpus_per_trial):
            raise ConfigError(
                f"{gpus_per_trial} GPUs per trial need trainer.strategy=ddp and trainer.devices "
                f"auto or {gpus_per_trial} (got {tc.strategy}, {tc.devices}); add --set "
                f"trainer.strategy=ddp --set trainer.devices={gpus_per_trial}",
                field="--gpus-per-trial",
            )


def split_lines(splits: Sequence[SplitCount]) -> list[str]:
    """One line per dataset root: ``ms2 /datasets/MS2 (thermal): train 7,654 | val 1,260``."""
    by_root: dict[tuple[str, str, str], list[str]] = {}
    for c in splits:
        key = (c.dataset, str(c.root), c.modality)
        by_root.setdefault(key, []).append(f"{c.split} {c.samples:,}")
    return [f"{d} {root} ({m}): " + " | ".join(parts) for (d, root, m), parts in by_root.items()]


def check_preflight(sweep: Sweep) -> PreflightReport:
    """``preflight`` over the sweep's configs; ``PreflightError`` (every problem, each with
    its fix) when training could not start. Creates nothing."""
    report = preflight(sweep.configs())
    if not report.ok:
        lines = tuple(str(p) for p in report.problems)
        raise PreflightError(
            f"{len(lines)} problem(s) before anything is enqueued",
            source=f"{sweep.source} [{sweep.profile}]",
            problems=lines,
        )
    for line in split_lines(report.splits):
        log.info("data %s", line)
    return report


def failures(
    study: optuna.Study,
    existing: Mapping[int, optuna.trial.TrialState],
    *,
    logs: Mapping[int, Path] | None = None,
) -> list[Failure]:
    """The cell x seeds whose trial ran in this invocation (new, or WAITING or RUNNING in
    ``existing``, the states before it) and ended FAIL, with no COMPLETE or PRUNED attempt.

    ``logs`` maps a local worker's pid to its log file, to say where the traceback is.
    """
    from optuna.trial import TrialState

    trials = study.get_trials(deepcopy=False)
    live = (TrialState.WAITING, TrialState.RUNNING)
    done = (TrialState.COMPLETE, TrialState.PRUNED)

    def key(t: optuna.trial.FrozenTrial) -> tuple[object, object]:
        return t.user_attrs.get(schema.ATTR_CELL), t.user_attrs.get(schema.ATTR_SEED)

    recovered = {key(t) for t in trials if t.state in done}
    out: dict[tuple[object, object], Failure] = {}
    for t in trials:
        ran_now = t.number not in existing or existing[t.number] in live
        if not ran_now or t.state != TrialState.FAIL or key(t) in recovered:
            continue
        worker = str(t.user_attrs.get(schema.ATTR_WORKER, ""))
        pid = worker.rsplit(":", 1)[-1]
        log = (logs or {}).get(int(pid)) if pid.isdigit() else None
        out[key(t)] = Failure(  # the latest attempt of a cell x seed speaks for it
            trial=t.number,
            label=str(t.user_attrs.get(schema.ATTR_LABEL, "?")),
            seed=t.user_attrs.get(schema.ATTR_SEED),
            error=str(t.user_attrs.get(schema.ATTR_ERROR) or "failed (no error recorded)"),
            log=log,
        )
    return sorted(out.values(), key=lambda f: f.trial)


def interrupted(
    study: optuna.Study, existing: Mapping[int, optuna.trial.TrialState]
) -> list[Requeued]:
    """The trials of this invocation that a stop interrupted and re-queued (FAIL with an
    ``interrupted`` error, and a WAITING copy), with the epoch each resumes at."""
    from optuna.trial import TrialState

    trials = study.get_trials(deepcopy=False)
    waiting = {
        n
        for t in trials
        if t.state == TrialState.WAITING
        for n in t.system_attrs.get(schema.SYS_RETRY_HISTORY, [])
    }
    out = []
    for t in trials:
        ran_now = t.number not in existing or existing[t.number] == TrialState.RUNNING
        error = str(t.user_attrs.get(schema.ATTR_ERROR) or "")
        stopped = t.state == TrialState.FAIL and error.startswith("interrupted")
        if ran_now and stopped and t.number in waiting:
            epoch = t.user_attrs.get(schema.ATTR_CHECKPOINT_EPOCH)
            out.append(
                Requeued(
                    trial=t.number,
                    label=str(t.user_attrs.get(schema.ATTR_LABEL, "?")),
                    seed=t.user_attrs.get(schema.ATTR_SEED),
                    epoch=epoch if isinstance(epoch, int) else None,
                )
            )
    return out


def _stop(procs: Sequence[subprocess.Popen[bytes]]) -> None:
    """Ask every worker to stop (SIGTERM: it re-queues its trial), then wait; kill stragglers."""
    for p in procs:
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                p.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + _STOP_TIMEOUT_S
    for p in procs:
        try:
            p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def _watch(
    sweep: Sweep,
    alive: Callable[[], bool],
    *,
    show: bool,
    poll_interval: float,
) -> None:
    """Show the sweep's progress, read from its storage, until ``alive()`` is False: a live
    bar on a terminal, else (a pipe, a log, ``show=False``) one plain line per finished
    trial. Either way a line says when a trial resumes from a checkpoint."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    columns = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("running {task.fields[running]}  failed {task.fields[failed]}"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
    )
    live = show and sys.stdout.isatty()
    news = _TrialNews(sweep)
    first = sweep.progress()
    with Progress(*columns, disable=not live, transient=False) as bar:
        say = bar.console.print if live else Console(highlight=False, soft_wrap=True).print
        task = bar.add_task(
            sweep.name,
            total=first.expected,
            completed=first.done,
            running=first.running,
            failed=first.failed,
        )
        while True:
            running = alive()
            now = sweep.progress()
            for line in news.lines(finished=not live, done=now.done, expected=now.expected):
                say(line, markup=False)
            bar.update(task, completed=now.done, running=now.running, failed=now.failed)
            if not running:
                break
            time.sleep(poll_interval)


class _TrialNews:
    """What changed in the study since the last look: trials that started from a checkpoint,
    and trials that finished, each said once."""

    def __init__(self, sweep: Sweep) -> None:
        from optuna.trial import TrialState

        self.sweep = sweep
        study = sweep.study()
        trials = [] if study is None else study.get_trials(deepcopy=False)
        self._said_done = {t.number for t in trials if t.state.is_finished()}
        # A trial that runs already started before this look: only WAITING ones are news.
        self._said_resumed = {t.number for t in trials if t.state != TrialState.WAITING}

    def lines(self, *, finished: bool, done: int, expected: int) -> list[str]:
        from optuna.trial import TrialState

        study = self.sweep.study()
        out: list[str] = []
        for t in [] if study is None else study.get_trials(deepcopy=False):
            attrs = t.user_attrs
            label, seed = attrs.get(schema.ATTR_LABEL, "?"), attrs.get(schema.ATTR_SEED)
            name = f"trial {t.number} {label!r} seed {seed}"
            resume = attrs.get(schema.ATTR_RESUME_EPOCH)
            if t.number not in self._said_resumed and resume is not None:
                self._said_resumed.add(t.number)
                out.append(f"{name}: resuming at epoch {resume} from its checkpoint")
            if t.state.is_finished() and t.number not in self._said_done:
                self._said_done.add(t.number)
                if finished:
                    out.append(f"{name}: {self._outcome(t)} ({done}/{expected} done)")
            elif t.state == TrialState.RUNNING and resume is None:
                self._said_resumed.add(t.number)  # started fresh: nothing to say
        return out

    def _outcome(self, t: optuna.trial.FrozenTrial) -> str:
        metric = self.sweep.spec.objective.metric
        if t.state.name == "COMPLETE" and t.value is not None:
            return f"COMPLETE {metric}={t.value:.4g}"
        if t.state.name == "FAIL":
            return f"FAIL ({t.user_attrs.get(schema.ATTR_ERROR) or 'no error recorded'})"
        return t.state.name
