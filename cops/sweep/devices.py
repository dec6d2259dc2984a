"""Where a worker runs: its CPU threads and its GPUs.

**Threads.** PyTorch and OpenMP default to one thread per core of the machine. Several
trainings on one host then each spin up that many threads, and the OpenMP threads spin-wait on
each other: measured on a 2-core host, 2-3 hand-started workers took 6-7 minutes per synthetic
trial against about 70 s with the threads split (``BENCHMARKS.md``). A worker therefore takes
``usable_cpus() // workers on its host``, where:

- ``usable_cpus`` is what this process may run on: its CPU affinity (``taskset``, a SLURM
  cpuset), capped by the cgroup CPU quota (a Kubernetes CPU limit, docker ``--cpus``);
- the workers on its host are counted with ``HostSlot``: a lock file per worker process in a
  host-local folder, held (``flock``) while the worker lives, so a killed worker stops counting
  at once; only workers with the same CPU set count (two SLURM jobs with their own cpusets do
  not share cores).

``OMP_NUM_THREADS`` set by the user, or ``cops-sweep worker --threads N``, wins.

**GPUs.** A worker is pinned to its GPU(s) by ``CUDA_VISIBLE_DEVICES`` in its environment, set
before CUDA is initialised, so a trial sees one device (``trainer.devices: auto`` is then 1)
or the group of ``--gpus-per-trial`` devices it trains on with DDP. Indices are those the
launching process sees: when ``CUDA_VISIBLE_DEVICES`` is already set (a SLURM ``--gres`` job),
index 1 is its second entry. ``plan_gpus`` makes the groups of ``cops-sweep run``;
nothing here needs a GPU, so the assignment is tested on any machine.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import logging
import math
import os
import sys
import tempfile
from collections.abc import Mapping, MutableMapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from cops.errors import ConfigError

__all__ = [
    "THREAD_VARS",
    "HostSlot",
    "ThreadChoice",
    "apply_threads",
    "choose_threads",
    "device_label",
    "host_workers",
    "parse_gpus",
    "pin_gpus",
    "plan_gpus",
    "usable_cpus",
    "visible_gpu_count",
]

log = logging.getLogger(__name__)

#: The environment variables that size the thread pools of torch's backends (OpenMP, MKL).
THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS")

_CGROUP = Path("/sys/fs/cgroup")
#: Set beside OMP_NUM_THREADS when a worker chose it, so the next choice is not mistaken for
#: the user's.
_AUTO_MARK = "COPS_THREADS_AUTO"


# -- CPUs -----------------------------------------------------------------------------------


def _cgroup_quota(root: Path) -> float | None:
    """CPUs allowed by the cgroup quota (v2 ``cpu.max``, v1 ``cfs_quota_us``), None = no limit."""
    candidates: list[tuple[Path, Path | None]] = [(root / "cpu.max", None)]
    for sub in ("cpu", "cpu,cpuacct"):
        candidates.append((root / sub / "cpu.cfs_quota_us", root / sub / "cpu.cfs_period_us"))
    for quota_file, period_file in candidates:
        try:
            text = quota_file.read_text().split()
            if period_file is None:  # v2: "max 100000" or "200000 100000"
                quota, period = text[0], text[1]
            else:
                quota, period = text[0], period_file.read_text().split()[0]
        except (OSError, IndexError):
            continue
        if quota in ("max", "-1"):
            return None
        try:
            q, p = float(quota), float(period)
        except ValueError:
            continue
        if q > 0 and p > 0:
            return q / p
    return None


def _affinity() -> set[int]:
    if hasattr(os, "sched_getaffinity"):
        return set(os.sched_getaffinity(0))
    return set(range(os.cpu_count() or 1))


def usable_cpus(*, affinity: set[int] | None = None, cgroup_root: Path = _CGROUP) -> int:
    """The cores this process may use: its affinity, capped by the cgroup quota (rounded
    down: 1.5 CPUs of quota give 1 thread, which is never throttled)."""
    cpus = len(affinity if affinity is not None else _affinity())
    quota = _cgroup_quota(cgroup_root)
    if quota is not None:
        cpus = min(cpus, max(1, math.floor(quota)))
    return max(1, cpus)


def _cpu_signature() -> str:
    """Which cores a worker shares: its affinity and its cgroup (workers with the same one
    compete for the same cores)."""
    cores = ",".join(str(c) for c in sorted(_affinity()))
    try:
        cgroup = Path("/proc/self/cgroup").read_text().strip().replace("\n", ";")
    except OSError:
        cgroup = ""
    return f"{cores}|{cgroup}"


def _registry() -> Path:
    """The host-local folder of worker lock files (shared by the host's users)."""
    return Path(
        os.environ.get("COPS_WORKER_REGISTRY") or Path(tempfile.gettempdir()) / "cops-workers"
    )


class HostSlot:
    """This worker's entry in the host's worker registry, held while the worker runs.

    ``with HostSlot(): ...`` creates ``<registry>/<pid>.lock`` holding this process's CPU
    signature, under an exclusive ``flock`` for as long as the block runs. The file is
    written under a temporary name, locked, then renamed, so a counter never sees an unlocked
    live entry.
    """

    def __init__(self, folder: Path | None = None) -> None:
        self.folder = folder if folder is not None else _registry()
        self.path = self.folder / f"{os.getpid()}.lock"
        self._file: IO[str] | None = None

    def __enter__(self) -> HostSlot:
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            with contextlib.suppress(OSError):  # others' workers register here too
                self.folder.chmod(0o1777)
            tmp = self.folder / f".{os.getpid()}.tmp"
            f = open(tmp, "w")  # held open (and locked) until __exit__
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            f.write(_cpu_signature())
            f.flush()
            os.replace(tmp, self.path)
            self._file = f
        except OSError as exc:  # a read-only /tmp: count this worker alone
            log.warning("worker registry %s: %s; threads sized for one worker", self.folder, exc)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._file is not None:
            with contextlib.suppress(OSError):
                self.path.unlink()
            self._file.close()
            self._file = None


def host_workers(folder: Path | None = None) -> int:
    """Live workers on this host with this process's CPU signature (at least 1: itself).

    An entry whose lock can be taken belongs to a dead worker: it is removed (if this user
    may) and not counted.
    """
    folder = folder if folder is not None else _registry()
    mine = _cpu_signature()
    live = 0
    own = False
    with contextlib.suppress(OSError):
        for path in folder.glob("*.lock"):
            if path.stem == str(os.getpid()):
                own = True
                live += 1
                continue
            try:
                with open(path) as f:
                    try:
                        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    except OSError as exc:
                        if exc.errno in (errno.EAGAIN, errno.EACCES) and f.read() == mine:
                            live += 1
                        continue
                    with contextlib.suppress(OSError):
                        path.unlink()  # dead: nobody holds its lock
            except OSError:
                continue
    return live + (0 if own else 1)


@dataclass(frozen=True)
class ThreadChoice:
    """How many intra-op threads a worker uses, and why (``source``)."""

    threads: int
    source: str  # "--threads", "OMP_NUM_THREADS", or "N cores / M workers"


def choose_threads(
    explicit: int | None = None,
    *,
    env: Mapping[str, str] | None = None,
    cpus: int | None = None,
    workers: int | None = None,
) -> ThreadChoice:
    """``--threads`` if given, else a positive ``OMP_NUM_THREADS``, else usable cores divided
    by the host's workers (at least 1)."""
    env = os.environ if env is None else env
    if explicit is not None:
        return ThreadChoice(max(1, explicit), "--threads")
    raw = env.get("OMP_NUM_THREADS", "").strip()
    if raw.isdigit() and int(raw) > 0 and env.get(_AUTO_MARK) != raw:
        return ThreadChoice(int(raw), "OMP_NUM_THREADS")
    cpus = usable_cpus() if cpus is None else cpus
    workers = host_workers() if workers is None else workers
    return ThreadChoice(max(1, cpus // max(1, workers)), f"{cpus} cores / {workers} workers")


def apply_threads(choice: ThreadChoice, env: MutableMapping[str, str] | None = None) -> None:
    """Size the thread pools: the environment (for torch imported later and for child
    processes) and, when torch is loaded, ``torch.set_num_threads`` (it may change between
    trials, as workers come and go)."""
    env = os.environ if env is None else env
    if choice.source != "OMP_NUM_THREADS":
        for name in THREAD_VARS:
            env[name] = str(choice.threads)
        env[_AUTO_MARK] = str(choice.threads)  # ours, not the user's: sized again next time
    torch = sys.modules.get("torch")
    if torch is not None and torch.get_num_threads() != choice.threads:
        torch.set_num_threads(choice.threads)


# -- GPUs -----------------------------------------------------------------------------------


def parse_gpus(text: str, *, option: str = "--gpus") -> list[int]:
    """``"0,2,3"`` -> ``[0, 2, 3]``; ``ConfigError`` naming ``option`` for anything else."""
    parts = [p.strip() for p in text.split(",")]
    if not parts or any(not p.isdigit() for p in parts):
        raise ConfigError(f"expected GPU indices such as 0,2,3, got {text!r}", field=option)
    ids = [int(p) for p in parts]
    if len(set(ids)) != len(ids):
        raise ConfigError(f"{text!r} names a GPU twice", field=option)
    return ids


def _physical(ids: Sequence[int], current: str | None, *, option: str) -> list[str]:
    """The ``CUDA_VISIBLE_DEVICES`` entries of ``ids``, read through an already set one."""
    if current is None or not current.strip():
        return [str(i) for i in ids]
    entries = [e.strip() for e in current.split(",") if e.strip()]
    absent = [i for i in ids if i >= len(entries)]
    if absent:
        raise ConfigError(
            f"GPU {', '.join(map(str, absent))} is not among the "
            f"{len(entries)} visible here (CUDA_VISIBLE_DEVICES={current})",
            field=option,
        )
    return [entries[i] for i in ids]


def visible_gpu_count() -> int:
    """CUDA devices this process sees (0 without CUDA); imports torch."""
    # deferred: torch (seconds) is imported only to count the GPUs.
    import torch

    return torch.cuda.device_count() if torch.cuda.is_available() else 0


def plan_gpus(
    workers: int | None,
    *,
    gpus: Sequence[int] | None = None,
    per_trial: int = 1,
    visible: int | None = None,
    current: str | None = None,
) -> list[str | None]:
    """The ``CUDA_VISIBLE_DEVICES`` value of each local worker (None: no GPU, on the CPU).

    Args:
        workers: how many workers; None = ``--workers auto``, one per group of GPUs (one
            worker on the CPU when there is no GPU).
        gpus: the GPU indices to use (``--gpus 0,2,3``); None = every visible one.
        per_trial: GPUs per worker (``--gpus-per-trial``): consecutive ones form a group.
        visible: the visible GPU count (None: ask torch, only when ``gpus`` is None).
        current: the launching process's ``CUDA_VISIBLE_DEVICES`` (indices are read through
            it); None = from the environment.

    No two workers share a GPU: more workers than groups is a ``ConfigError``.
    """
    if per_trial < 1:
        raise ConfigError(f"expected 1 or more, got {per_trial}", field="--gpus-per-trial")
    if current is None:
        current = os.environ.get("CUDA_VISIBLE_DEVICES")
    if gpus is None:
        count = visible_gpu_count() if visible is None else visible
        ids = list(range(count))
    else:
        ids = list(gpus)
    if not ids:
        if per_trial > 1:
            raise ConfigError(
                f"{per_trial} GPUs per trial, but no GPU is visible here", field="--gpus-per-trial"
            )
        return [None] * (1 if workers is None else workers)
    if len(ids) % per_trial:
        raise ConfigError(
            f"{len(ids)} GPU(s) ({','.join(map(str, ids))}) do not split into groups of "
            f"{per_trial}",
            field="--gpus-per-trial",
        )
    physical = _physical(ids, current, option="--gpus")
    groups = [",".join(physical[i : i + per_trial]) for i in range(0, len(physical), per_trial)]
    if workers is None:
        return list(groups)
    if workers > len(groups):
        raise ConfigError(
            f"{workers} workers, but only {len(groups)} GPU group(s) of {per_trial} "
            f"({' '.join(groups)}), and two workers must not share a device; give --workers "
            f"auto or at most {len(groups)} (or --gpus to name others)",
            field="--workers",
        )
    return list(groups[:workers])


def pin_gpus(ids: Sequence[int], env: MutableMapping[str, str] | None = None) -> str:
    """Pin this process to ``ids`` (``cops-sweep worker --gpu N``): set its
    ``CUDA_VISIBLE_DEVICES`` before CUDA starts; returns the value set."""
    env = os.environ if env is None else env
    torch = sys.modules.get("torch")
    if torch is not None and torch.cuda.is_initialized():
        raise ConfigError(
            "CUDA is already initialised in this process; pin it earlier", field="--gpu"
        )
    value = ",".join(_physical(ids, env.get("CUDA_VISIBLE_DEVICES"), option="--gpu"))
    env["CUDA_VISIBLE_DEVICES"] = value
    return value


def device_label(env: Mapping[str, str] | None = None) -> str:
    """The device a worker's trials run on, as recorded on each trial: ``cuda:2`` (physical
    GPU 2), ``cuda:0,1`` for a group, ``cpu`` when the worker is pinned to no GPU."""
    env = os.environ if env is None else env
    value = env.get("CUDA_VISIBLE_DEVICES")
    if value is None:
        return "unpinned"  # whatever the trainer finds
    value = value.strip()
    return f"cuda:{value}" if value and value != "-1" else "cpu"
