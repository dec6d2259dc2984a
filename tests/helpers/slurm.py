"""A real single-node SLURM cluster for tests: ``services/slurm/single-node.sh`` (Debian's
``slurm-wlm`` and ``munge``, as root) started into a scratch folder on free loopback ports,
with helpers to submit jobs and watch their states (the fixture is ``slurm_cluster`` in
tests/services/conftest.py).

Every SLURM command needs ``SLURM_CONF``: run them with ``SlurmCluster.env`` (or through
``SlurmCluster.run``); nothing here sets it in this process's environment. There is no
accounting (no ``sacct``): states come from ``scontrol show job``, which keeps a finished job
for MinJobAge (600 s) seconds.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from collections.abc import Collection, Mapping, Sequence
from pathlib import Path

from tests.helpers.services import free_port

SCRIPT = Path(__file__).resolve().parents[2] / "services" / "slurm" / "single-node.sh"
BINARIES = ("slurmctld", "slurmd", "sbatch", "squeue", "scontrol", "scancel", "sinfo", "munged")
INSTALL = "apt-get install slurm-wlm munge"
# Debian puts the daemons (slurmctld, slurmd, munged) in /usr/sbin, not on a user's PATH.
SBIN = ("/usr/sbin", "/sbin")

# JobState values after which a job (or array task) runs no more, unless requeued.
FINISHED = frozenset(
    {
        "COMPLETED",
        "FAILED",
        "CANCELLED",
        "TIMEOUT",
        "NODE_FAIL",
        "PREEMPTED",
        "OUT_OF_MEMORY",
        "BOOT_FAIL",
        "DEADLINE",
    }
)


def _path() -> str:
    parts = os.environ.get("PATH", os.defpath).split(os.pathsep)
    return os.pathsep.join([*parts, *(p for p in SBIN if p not in parts)])


def slurm_available() -> str | None:
    """Why a SLURM cluster cannot be started here, or None when it can."""
    if os.geteuid() != 0:
        return "a SLURM cluster needs root (slurmd runs jobs as their users)"
    missing = [b for b in BINARIES if shutil.which(b, path=_path()) is None]
    if missing:
        return f"{', '.join(missing)} not found: {INSTALL}"
    return None


class SlurmError(RuntimeError):
    """A SLURM command (or single-node.sh) failed; the message has its stderr."""


def parse_record(line: str) -> dict[str, str]:
    """One ``scontrol show ... -o`` line as a dict. A word without ``=`` continues the value
    before it (``Command=/path/job.sh ARG``); an argument with ``=`` in it does not parse."""
    record: dict[str, str] = {}
    key = None
    for word in line.split():
        name, eq, value = word.partition("=")
        if eq and name:
            key = name
            record[key] = value
        elif key is not None:
            record[key] += " " + word
    return record


def expand_task_ids(spec: str) -> list[int]:
    """``ArrayTaskId`` as a list: ``3``, ``0-2``, ``1,4-5``, ``0-7%8`` (a throttle)."""
    ids: list[int] = []
    for part in spec.split("%", 1)[0].split(","):
        lo, _, hi = part.partition("-")
        ids.extend(range(int(lo), int(hi or lo) + 1))
    return ids


class SlurmCluster:
    """``single-node.sh`` over ``root``: ``start``, ``stop``, ``env``, and job helpers."""

    def __init__(
        self, root: Path, *, ctld_port: int | None = None, slurmd_port: int | None = None
    ) -> None:
        self.root = Path(root)
        self.conf = self.root / "slurm.conf"
        self.ctld_port = ctld_port or free_port()
        self.slurmd_port = slurmd_port or free_port()
        while self.slurmd_port == self.ctld_port:
            self.slurmd_port = free_port()

    @property
    def env(self) -> dict[str, str]:
        """This process's environment plus ``SLURM_CONF`` (and /usr/sbin on PATH): for
        every SLURM command and for what runs jobs (``sbatch`` passes it on to them)."""
        return {**os.environ, "PATH": _path(), "SLURM_CONF": str(self.conf)}

    def _script(self, action: str) -> subprocess.CompletedProcess[str]:
        env = {
            **self.env,
            "COPS_SLURMCTLD_PORT": str(self.ctld_port),
            "COPS_SLURMD_PORT": str(self.slurmd_port),
        }
        return subprocess.run(
            ["bash", str(SCRIPT), action, str(self.root)],
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
            check=False,
        )

    def start(self) -> None:
        self.root.mkdir(parents=True, exist_ok=True)
        result = self._script("start")
        if result.returncode != 0:
            raise SlurmError(result.stderr.strip() or f"single-node.sh start: {result}")
        last = result.stdout.strip().splitlines()[-1]
        assert last == f"export SLURM_CONF={self.conf}", last

    def stop(self) -> None:
        """Cancel every job, stop the daemons (munged stays)."""
        result = self._script("stop")
        if result.returncode != 0:
            raise SlurmError(result.stderr.strip())

    def run(self, *args: str, env: Mapping[str, str] | None = None, cwd: Path | None = None) -> str:
        """One SLURM command (``env`` defaults to ``self.env``; its SLURM_CONF is forced);
        its stdout. Raises SlurmError when it fails."""
        result = subprocess.run(
            list(args),
            env={**(env or self.env), "SLURM_CONF": str(self.conf)},
            cwd=cwd or self.root,
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
        if result.returncode != 0:
            raise SlurmError(f"{' '.join(args)}: rc {result.returncode}: {result.stderr.strip()}")
        return result.stdout

    def sbatch(
        self, args: Sequence[str], *, env: Mapping[str, str] | None = None, cwd: Path | None = None
    ) -> int:
        """``sbatch --parsable ARGS`` (from ``cwd``, default ``root``); the job id (an array's
        array job id)."""
        out = self.run("sbatch", "--parsable", *args, env=env, cwd=cwd)
        return int(out.strip().split(";", 1)[0])

    def scancel(self, *args: str) -> None:
        self.run("scancel", *args)

    def scontrol(self, *args: str) -> str:
        return self.run("scontrol", *args)

    def jobs(self, job_id: int | str) -> list[dict[str, str]]:
        """``scontrol show job -o ID``: one record per job (an array: one per task, plus
        one for its pending tasks); [] once SLURM has forgotten the job."""
        try:
            out = self.scontrol("show", "job", "-o", str(job_id))
        except SlurmError as exc:
            if "Invalid job id" in str(exc):
                return []
            raise
        return [parse_record(line) for line in out.splitlines() if line.strip()]

    def job(self, job_id: int | str) -> dict[str, str]:
        """The record of one job (or ``ARRAYID_TASK``); SlurmError when there is none."""
        records = self.jobs(job_id)
        if len(records) != 1:
            raise SlurmError(f"job {job_id}: {len(records)} records")
        return records[0]

    def job_state(self, job_id: int | str) -> str | None:
        """A job's JobState (``PENDING``, ``RUNNING``, ``COMPLETING``, ``COMPLETED``,
        ``CANCELLED``, ...), or None when SLURM does not know it."""
        records = self.jobs(job_id)
        return records[0]["JobState"] if records else None

    def squeue(self) -> list[dict[str, str]]:
        """The queue, one dict per job or array task (``-r``): id, array job id, state,
        reason."""
        out = self.run("squeue", "-h", "-r", "-o", "%i|%F|%T|%r")
        rows = []
        for line in out.splitlines():
            job_id, array_id, state, reason = line.split("|", 3)
            rows.append({"id": job_id, "array_id": array_id, "state": state, "reason": reason})
        return rows

    def array_task_states(self, array_job_id: int) -> dict[int, str]:
        """Each task's JobState, by ArrayTaskId (pending tasks included)."""
        states: dict[int, str] = {}
        for record in self.jobs(array_job_id):
            if "ArrayTaskId" in record:  # not there for a job that is no array
                for task in expand_task_ids(record["ArrayTaskId"]):
                    states[task] = record["JobState"]
        return states

    def wait_for_state(
        self, job_id: int | str, states: Collection[str], timeout: float = 60.0
    ) -> str:
        """Poll until the job's JobState is one of ``states``; that state. AssertionError on
        timeout, with the job's record and the daemons' last log lines."""
        deadline = time.monotonic() + timeout
        while True:
            state = self.job_state(job_id)
            if state is not None and state in states:
                return state
            if time.monotonic() > deadline:
                raise AssertionError(
                    f"job {job_id} not in {sorted(states)} after {timeout:.0f}s "
                    f"(state {state}): {self.jobs(job_id)}\n{self.log_tail()}"
                )
            time.sleep(0.2)

    def wait_for_array(
        self, array_job_id: int, states: Collection[str], n_tasks: int, timeout: float = 60.0
    ) -> dict[int, str]:
        """Poll until ``n_tasks`` tasks are known and each is in ``states``; their states."""
        deadline = time.monotonic() + timeout
        while True:
            tasks = self.array_task_states(array_job_id)
            if len(tasks) == n_tasks and all(s in states for s in tasks.values()):
                return tasks
            if time.monotonic() > deadline:
                raise AssertionError(
                    f"array {array_job_id} not all in {sorted(states)} after {timeout:.0f}s: "
                    f"{tasks}\n{self.log_tail()}"
                )
            time.sleep(0.2)

    def log_tail(self, lines: int = 15) -> str:
        out = []
        for name in ("slurmctld.log", "slurmd.log"):
            path = self.root / name
            if path.exists():
                tail = path.read_text(errors="replace").splitlines()[-lines:]
                out.append(f"--- {path}\n" + "\n".join(tail))
        return "\n".join(out)
