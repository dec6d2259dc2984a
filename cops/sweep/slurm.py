"""Workers as a SLURM job array, through submitit (``cops-sweep run --launcher slurm``).

``submit_workers`` submits ``count`` array tasks with submitit's ``AutoExecutor``; each task
runs ``WorkerTask``, which joins the study by its name alone (``Sweep.from_study``: the spec,
profile and options come from the study's record, so nothing is copied to the nodes) and
claims WAITING trials until none is left. The storage and tracking URLs travel in the job's
environment (sbatch passes the submitting shell's environment on), never in submitit's
pickles or on a command line.

**Preemption, time limits, requeues.** submitit asks SLURM for its checkpoint signal
(``USR2``, ``signal_delay_s`` before the time limit) and, when it comes, calls the task's
``checkpoint`` and requeues the array task (``scontrol requeue``). A ``WorkerTask`` takes that
signal, and SIGTERM (``scancel --signal=TERM``, a ``--signal=TERM@<s>`` warning), as a worker
stop: the running trial is recorded as interrupted and re-queued in the study first, and only
then is submitit's handler run, which requeues the task. A SIGTERM that comes because the job
is ending anyway (``scancel``, ``scontrol requeue``, the end of the time limit) requeues
nothing: SLURM already decided the task's fate. The interrupted trial resumes, in whichever
task claims it next, from the last checkpoint its run stored in MLflow.
"""

from __future__ import annotations

import logging
import os
import re
import signal
import subprocess
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cops import schema
from cops.errors import ConfigError, CopsError

if TYPE_CHECKING:
    from cops.sweep.study import Sweep

__all__ = ["SlurmArray", "SlurmSettings", "WorkerTask", "parse_minutes", "submit_workers"]

log = logging.getLogger(__name__)

#: squeue's states of a task that is over (``squeue -t all`` keeps them ``MinJobAge`` s).
_OVER = {
    "BOOT_FAIL",
    "CANCELLED",
    "COMPLETED",
    "DEADLINE",
    "FAILED",
    "NODE_FAIL",
    "OUT_OF_MEMORY",
    "PREEMPTED",
    "TIMEOUT",
}
_TIME = re.compile(r"^(?:(\d+)-)?(\d+)(?::(\d+))?(?::(\d+))?$")


def parse_minutes(text: str) -> int:
    """A SLURM time limit as whole minutes (at least 1): ``MM``, ``HH:MM:SS``,
    ``D-HH[:MM[:SS]]`` or ``MM:SS``, as ``sbatch --time`` reads them."""
    m = _TIME.match(text.strip())
    if not m:
        raise ConfigError(
            f"expected MINUTES, HH:MM:SS or D-HH:MM:SS, got {text!r}", field="slurm-time"
        )
    days, a, b, c = m.groups()
    if days is not None:  # D-HH[:MM[:SS]]
        seconds = int(days) * 86400 + int(a) * 3600 + int(b or 0) * 60 + int(c or 0)
    elif c is not None:  # HH:MM:SS
        seconds = int(a) * 3600 + int(b) * 60 + int(c)
    elif b is not None:  # MM:SS
        seconds = int(a) * 60 + int(b)
    else:  # MM
        seconds = int(a) * 60
    return max(1, -(-seconds // 60))


@dataclass(frozen=True)
class SlurmSettings:
    """What the array's tasks ask SLURM for (each None: the cluster's default).

    Attributes:
        partition, account, qos: ``--partition``, ``--account``, ``--qos``.
        time: the time limit (``--time``'s formats; default 24 hours, as submitit must
            give one); submitit's checkpoint signal comes ``signal_delay_s`` before it.
        gpus_per_task, cpus_per_task, mem: ``--gpus-per-task``, ``--cpus-per-task``,
            ``--mem`` (``32G``).
        extra: any other sbatch option, as submitit's ``slurm_additional_parameters``
            (``{"constraint": "a100"}`` is ``--constraint=a100``).
        folder: submitit's job files and the tasks' logs (default
            ``<runs dir>/slurm/<study>``).
        signal_delay_s: seconds between the checkpoint signal and the time limit.
        max_requeues: how often a task may be requeued after a preemption or time limit.
    """

    partition: str | None = None
    time: str = "24:00:00"
    gpus_per_task: int | None = None
    cpus_per_task: int | None = None
    mem: str | None = None
    account: str | None = None
    qos: str | None = None
    extra: Mapping[str, str] = field(default_factory=dict)
    folder: Path | None = None
    signal_delay_s: int = 120
    max_requeues: int = 3

    def parameters(self, *, name: str, count: int) -> dict[str, Any]:
        """submitit's ``update_parameters`` for an array of ``count`` tasks."""
        params: dict[str, Any] = {
            "name": name,
            "slurm_array_parallelism": count,
            "slurm_signal_delay_s": self.signal_delay_s,
            "tasks_per_node": 1,
            "nodes": 1,
        }
        params["timeout_min"] = parse_minutes(self.time)
        for key, value in (
            ("slurm_partition", self.partition),
            ("slurm_gpus_per_task", self.gpus_per_task),
            ("cpus_per_task", self.cpus_per_task),
            ("slurm_mem", self.mem),
            ("slurm_account", self.account),
            ("slurm_qos", self.qos),
        ):
            if value is not None:
                params[key] = value
        if self.extra:
            params["slurm_additional_parameters"] = dict(self.extra)
        return params


class WorkerTask:
    """One array task: a ``cops-sweep worker --study NAME`` in SLURM, with submitit's
    checkpoint protocol (it is ``submitit.helpers.Checkpointable`` in all but the import:
    ``checkpoint`` resubmits the same task, whose state lives in the study)."""

    def __init__(self, study: str, runs_dir: str) -> None:
        self.study, self.runs_dir = study, runs_dir

    def __call__(self, index: int) -> int:
        """Join the study and run trials until none is left; the count it ran."""
        # deferred: this module is imported by the coordinator, which the worker imports.
        from cops.sweep import run_worker
        from cops.sweep.study import Sweep
        from cops.sweep.worker import slurm_ids

        _log_to_stderr()
        try:
            sweep = Sweep.from_study(self.study, runs_dir=self.runs_dir)
        except CopsError as exc:
            log.error("error: %s", exc.message)
            raise SystemExit(2) from None
        checkpoint_signal = _checkpoint_signal()
        ids = slurm_ids()
        log.info(
            "SLURM job %s (restart %s) joins %s",
            ids.get(schema.ATTR_SLURM_JOB, "?"),
            os.environ.get("SLURM_RESTART_COUNT", "0"),
            sweep.name,
        )
        try:
            report = run_worker(
                sweep,
                size_threads=True,
                stop_signals=(signal.SIGTERM, signal.SIGINT, checkpoint_signal),
            )
        except KeyboardInterrupt as exc:  # the trial is recorded and re-queued
            self._after_stop(str(exc), checkpoint_signal)
            return 0
        except CopsError as exc:  # a wrong password, a missing study: one line, no traceback
            log.error("error: %s", exc.message)
            raise SystemExit(2) from None
        return len(report.outcomes)

    def checkpoint(self, *args: Any, **kwargs: Any) -> Any:
        """submitit's requeue hook: the same task again (the study holds every state)."""
        import submitit

        return submitit.helpers.DelayedSubmission(self, *args, **kwargs)

    def _after_stop(self, why: str, checkpoint_signal: signal.Signals) -> None:
        """The trial is recorded and re-queued; now let submitit requeue the task, unless
        SLURM is ending the job anyway."""
        job = os.environ.get("SLURM_JOB_ID")
        ending = why != checkpoint_signal.name and not _still_running(job)
        if ending or job is None:
            log.info("stopped by %s; the job is ending, so the task is not requeued", why)
            return
        handler = signal.getsignal(checkpoint_signal)  # submitit's, restored by run_worker
        if callable(handler):
            log.info("stopped by %s; requeueing this task through submitit", why)
            handler(checkpoint_signal, None)  # checkpoints, requeues, then exits


def _checkpoint_signal() -> signal.Signals:
    from submitit.slurm.slurm import SlurmJobEnvironment

    return signal.Signals(SlurmJobEnvironment._usr_sig())


def _still_running(job: str | None) -> bool:
    """Whether SLURM still holds job ``job`` RUNNING (not cancelled, completing, requeued)."""
    if job is None:
        return False
    try:
        out = subprocess.run(
            ["squeue", "-h", "-j", job, "-o", "%T"],
            capture_output=True,
            text=True,
            timeout=30,
            check=False,
        ).stdout.split()
    except (OSError, subprocess.SubprocessError):
        return False
    return out == ["RUNNING"]


def _log_to_stderr() -> None:
    """cops's log lines on the task's stderr (submitit's log file), once."""
    package = logging.getLogger("cops")
    if not any(getattr(h, "_cops_task", False) for h in package.handlers):
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
        handler._cops_task = True  # type: ignore[attr-defined]
        package.addHandler(handler)
        package.setLevel(os.environ.get("COPS_LOG_LEVEL", "info").upper())
        package.propagate = False
    os.environ.setdefault("MLFLOW_LOGGING_LEVEL", "WARNING")


@dataclass(frozen=True)
class SlurmArray:
    """A submitted array of worker tasks."""

    job_id: str
    count: int
    folder: Path

    def states(self) -> dict[str, str]:
        """Each task's state as squeue has it (``<job>_<task>`` -> ``RUNNING``, ...); a task
        squeue no longer lists (past ``MinJobAge``) is absent."""
        try:
            out = subprocess.run(
                ["squeue", "-h", "-r", "-t", "all", "-j", self.job_id, "-o", "%i %T"],
                capture_output=True,
                text=True,
                timeout=60,
                check=False,
            )
        except (OSError, subprocess.SubprocessError) as exc:
            log.warning("squeue: %s", exc)
            return {}
        states = {}
        for line in out.stdout.splitlines():
            parts = line.split()
            if len(parts) == 2:
                states[parts[0]] = parts[1]
        return states

    def alive(self) -> bool:
        """Whether any task is pending, running or being requeued."""
        return any(state not in _OVER for state in self.states().values())

    def failed_tasks(self) -> list[str]:
        """The tasks that ended in a state other than COMPLETED, with it."""
        failed = _OVER - {"COMPLETED"}
        return [f"{task} {state}" for task, state in self.states().items() if state in failed]


def submit_workers(sweep: Sweep, *, count: int, settings: SlurmSettings) -> SlurmArray:
    """Submit ``count`` worker tasks of ``sweep`` as one SLURM job array; the array.

    ``ConfigError`` (field ``launcher``) when ``sbatch`` is not on this host's PATH.
    """
    import shutil

    if shutil.which("sbatch") is None:
        raise ConfigError(
            "sbatch not found: --launcher slurm submits from a SLURM login node "
            "(or set up one: services/slurm/single-node.sh)",
            field="launcher",
        )
    import submitit

    folder = settings.folder or sweep.runs_dir / "slurm" / sweep.name
    folder = folder.resolve()
    executor = submitit.AutoExecutor(
        folder=folder / "%j", cluster="slurm", slurm_max_num_timeout=settings.max_requeues
    )
    executor.update_parameters(**settings.parameters(name=f"cops-{sweep.name}", count=count))
    task = WorkerTask(sweep.name, str(sweep.runs_dir.resolve()))
    # The job's environment is this process's (sbatch exports it): the URLs go there, with
    # their credentials, and never into submitit's pickles.
    env = {
        "COPS_STORAGE": sweep.storage_url,
        "MLFLOW_TRACKING_URI": sweep.tracking_uri,
        "COPS_RUNS_DIR": str(sweep.runs_dir.resolve()),
        "PYTHONUNBUFFERED": "1",
    }
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        jobs = executor.map_array(task, list(range(count)))
    except submitit.core.utils.FailedJobError as exc:  # sbatch's own error, on its stderr
        text = str(exc).strip().splitlines()
        raise ConfigError(
            f"sbatch refused the array: {text[-1] if text else 'no reason given'}",
            field="launcher",
        ) from None
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
    job_id = jobs[0].job_id.split("_", 1)[0]
    return SlurmArray(job_id=job_id, count=count, folder=folder)
