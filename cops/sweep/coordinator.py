"""``cops-sweep run``: enqueue from one process, start local workers, show progress.

The coordinator validates the spec fully first (nothing is created for a bad spec), then
creates the study, reaps stale trials, creates the MLflow experiment and parent run (workers
must not race to create them), enqueues what is missing and starts ``workers`` local
``cops-sweep worker`` processes with a live progress bar. Re-running a finished sweep finds
nothing to enqueue, starts no worker and does not even open MLflow.

On Ctrl-C (or SIGTERM) the workers are asked to stop: each records its trial as FAIL and
re-queues it at once, so the next ``run`` resumes it from its checkpoint.
"""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cops.sweep.study import EnqueueResult, Progress, Sweep
from cops.sweep.worker import worker_env

__all__ = ["RunResult", "run_sweep", "worker_command"]

_STOP_TIMEOUT_S = 60.0


@dataclass(frozen=True)
class RunResult:
    """What ``run_sweep`` did and where the sweep stands afterwards."""

    enqueued: EnqueueResult
    progress: Progress
    started_workers: int = 0
    worker_codes: Sequence[int] = ()
    logs: Sequence[Path] = field(default_factory=tuple)

    @property
    def ok(self) -> bool:
        return all(code == 0 for code in self.worker_codes)


def worker_command(
    sweep: Sweep, *, objective: str = "fit", options: Mapping[str, Any] | None = None
) -> list[str]:
    """The ``cops-sweep worker`` command line that joins this sweep with the same settings."""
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
        "--storage",
        sweep.storage_url,
        "--tracking-uri",
        sweep.tracking_uri,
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
    return cmd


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
    workers: int = 1,
    retry_failed: bool = False,
    objective: str = "fit",
    options: Mapping[str, Any] | None = None,
    show_progress: bool = True,
    poll_interval: float = 1.0,
) -> RunResult:
    """Validate, enqueue, and (``workers`` > 0) run the sweep in local worker processes.

    Raises ``SpecError`` for a bad spec before anything is created, and
    ``KeyboardInterrupt`` after stopping the workers when interrupted.
    """
    import optuna

    sweep.check()
    study = sweep.study(create=True)
    assert study is not None
    with contextlib.suppress(Exception), optuna_warnings_quiet():
        optuna.storages.fail_stale_trials(study)
    enqueued = sweep.enqueue(retry_failed=retry_failed)
    progress = sweep.progress()
    if workers == 0 or (progress.waiting == 0 and progress.running == 0):
        return RunResult(enqueued=enqueued, progress=progress)

    from cops.sweep.tracking import Tracker

    tracker = Tracker(sweep.tracking_uri, study=sweep.name, profile=sweep.profile)
    tracker.ensure_study(description=sweep.spec.description)
    tracker.set_parent_status("RUNNING")

    log_dir = sweep.runs_dir / "logs" / sweep.name
    log_dir.mkdir(parents=True, exist_ok=True)
    cmd = worker_command(sweep, objective=objective, options=options)
    env = worker_env(workers)
    procs: list[subprocess.Popen[bytes]] = []
    logs = [log_dir / f"worker-{i}.log" for i in range(workers)]
    with _sigterm_as_interrupt(), contextlib.ExitStack() as files:
        try:
            for log in logs:
                out = files.enter_context(open(log, "ab"))
                procs.append(subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env))
            _watch(sweep, procs, show=show_progress, poll_interval=poll_interval)
        except KeyboardInterrupt:
            _stop(procs)
            raise
    progress = sweep.progress()
    if progress.finished:
        tracker.set_parent_status("FINISHED")
    return RunResult(
        enqueued=enqueued,
        progress=progress,
        started_workers=workers,
        worker_codes=[p.returncode for p in procs],
        logs=logs,
    )


@contextlib.contextmanager
def optuna_warnings_quiet() -> Iterator[None]:
    import warnings

    import optuna

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        yield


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
