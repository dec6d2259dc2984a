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
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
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

__all__ = [
    "Failure",
    "RunResult",
    "check_preflight",
    "failures",
    "run_sweep",
    "split_lines",
    "worker_command",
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

    @property
    def ok(self) -> bool:
        """Every worker exited 0 and no trial of this run failed for good."""
        return all(code == 0 for code in self.worker_codes) and not self.failures


def worker_command(
    sweep: Sweep, *, objective: str = "fit", options: Mapping[str, Any] | None = None
) -> list[str]:
    """The ``cops-sweep worker`` command line that joins this sweep with the same settings
    (run it with ``worker_urls(sweep)`` in its environment)."""
    if sweep.path is None:
        raise ValueError("run_sweep needs a sweep loaded from a spec file (Sweep.load)")
    cmd = [
        sys.executable,
        "-c",
        "from cops.cli import main; main()",
        "worker",
        str(sweep.path),
        "--profile",
        sweep.profile,
        "--runs-dir",
        str(sweep.runs_dir),
        "--objective",
        objective,
    ]
    if sweep.heartbeat_interval is not None:
        cmd += ["--heartbeat-interval", str(sweep.heartbeat_interval)]
    if sweep.grace_period is not None:
        cmd += ["--grace-period", str(sweep.grace_period)]
    if sweep.max_retry is not None:
        cmd += ["--max-retry", str(sweep.max_retry)]
    if options and "seconds" in options:
        cmd += ["--trial-seconds", str(options["seconds"])]
    for dataset, root in sweep.user.data_roots.items():
        cmd += ["--data-root", f"{dataset}={root}" if dataset else root]
    for arg in sweep.user.set_args():
        cmd += ["--set", arg]
    return cmd


def worker_urls(sweep: Sweep) -> dict[str, str]:
    """The environment variables that give a worker the sweep's storage and tracking URLs."""
    return {"COPS_STORAGE": sweep.storage_url, "MLFLOW_TRACKING_URI": sweep.tracking_uri}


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
    objective: str = "fit",
    options: Mapping[str, Any] | None = None,
    show_progress: bool = True,
    poll_interval: float = 1.0,
) -> RunResult:
    """Validate, enqueue, and (``workers`` > 0) run the sweep in local worker processes.

    ``workers=None`` starts one per GPU group (``gpus``, default every visible GPU, in groups
    of ``gpus_per_trial``), or one on the CPU; each worker is pinned to its group.

    Raises ``SpecError`` for a bad spec and ``PreflightError`` for data, pseudo-depth, files
    or devices that training would miss (``objective="fit"``), both before anything is
    created; ``KeyboardInterrupt`` after stopping the workers when interrupted.
    """
    sweep.check()
    devices = None if workers == 0 else plan_gpus(workers, gpus=gpus, per_trial=gpus_per_trial)
    if gpus_per_trial > 1:
        _check_ddp(sweep, gpus_per_trial)
    if objective == "fit":  # what training reads; the trivial objective reads nothing
        check_preflight(sweep)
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
    if devices is None:
        return RunResult(enqueued=enqueued, progress=progress, reconciled=(before,))
    workers = len(devices)

    log_dir = sweep.runs_dir / "logs" / sweep.name
    log_dir.mkdir(parents=True, exist_ok=True)
    cmd = worker_command(sweep, objective=objective, options=options)
    env = {**worker_env(workers), **worker_urls(sweep)}
    procs: list[subprocess.Popen[bytes]] = []
    logs = [log_dir / f"worker-{i}.log" for i in range(workers)]
    with _sigterm_as_interrupt(), contextlib.ExitStack() as files:
        try:
            for path, device in zip(logs, devices, strict=True):
                out = files.enter_context(open(path, "ab"))
                own = env if device is None else {**env, "CUDA_VISIBLE_DEVICES": device}
                if device is not None:
                    log.info("worker %s: CUDA_VISIBLE_DEVICES=%s", path.stem, device)
                procs.append(subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=own))
            _watch(sweep, procs, show=show_progress, poll_interval=poll_interval)
        except KeyboardInterrupt:
            _stop(procs)
            raise
    after = _reconcile(sweep, tracker=tracker)  # also ends the parent run once all is done
    by_pid = {p.pid: path for p, path in zip(procs, logs, strict=True)}
    return RunResult(
        enqueued=enqueued,
        progress=sweep.progress(),
        started_workers=workers,
        worker_codes=[p.returncode for p in procs],
        logs=logs,
        reconciled=(before, after),
        failures=failures(study, existing, logs=by_pid),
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
    procs: Sequence[subprocess.Popen[bytes]],
    *,
    show: bool,
    poll_interval: float,
) -> None:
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
    first = sweep.progress()
    with Progress(*columns, disable=not show, transient=False) as bar:
        task = bar.add_task(
            sweep.name,
            total=first.expected,
            completed=first.done,
            running=first.running,
            failed=first.failed,
        )
        while True:
            alive = [p for p in procs if p.poll() is None]
            now = sweep.progress()
            bar.update(task, completed=now.done, running=now.running, failed=now.failed)
            if not alive:
                break
            time.sleep(poll_interval)
