"""The single-node SLURM cluster (services/slurm/single-node.sh) behaves as the sbatch scripts
expect of a real one: job arrays, fake GPUs through ``--gres``, a signal to a running job's
steps, a requeue that runs the script again, and no process outliving a cancelled job. Each test
leaves the queue empty."""

from __future__ import annotations

import os
import shlex
import signal
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.helpers.slurm import FINISHED, SlurmCluster

pytestmark = pytest.mark.services

PY = shlex.quote(sys.executable)


@pytest.fixture
def slurm(slurm_cluster: SlurmCluster) -> Iterator[SlurmCluster]:
    """The session's cluster, its queue emptied after the test."""
    yield slurm_cluster
    array_ids = {row["array_id"] for row in slurm_cluster.squeue()}
    if array_ids:
        slurm_cluster.scancel(*sorted(array_ids))
    deadline = time.monotonic() + 30  # KillWait (10 s) for a job that ignores SIGTERM
    while slurm_cluster.squeue():
        assert time.monotonic() < deadline, f"queue not empty: {slurm_cluster.squeue()}"
        time.sleep(0.2)


def wait_for_file(path: Path, timeout: float = 30.0) -> str:
    deadline = time.monotonic() + timeout
    while not (path.exists() and path.read_text()):
        assert time.monotonic() < deadline, f"{path} not written in {timeout:.0f}s"
        time.sleep(0.1)
    return path.read_text()


def script(path: Path, body: str) -> Path:
    path.write_text("#!/bin/bash\n" + body)
    path.chmod(0o755)
    return path


def test_node_is_this_machine(slurm: SlurmCluster) -> None:
    node = slurm.scontrol("show", "node", "-o").splitlines()
    assert len(node) == 1
    fields = dict(kv.split("=", 1) for kv in node[0].split() if "=" in kv)
    assert int(fields["CPUTot"]) == os.cpu_count()
    assert fields["Gres"] == "gpu:2"
    assert fields["Partitions"] == "debug"


def test_array_runs_each_task_once(slurm: SlurmCluster, tmp_path: Path) -> None:
    out = tmp_path / "ran"
    out.mkdir()
    wrap = f'echo "$SLURM_ARRAY_JOB_ID $SLURM_ARRAY_TASK_ID" >> {out}/task-$SLURM_ARRAY_TASK_ID'
    array_id = slurm.sbatch(["--array=0-2", f"--output={tmp_path}/%A_%a.out", "--wrap", wrap])
    tasks = slurm.wait_for_array(array_id, FINISHED, n_tasks=3, timeout=60)
    assert tasks == {0: "COMPLETED", 1: "COMPLETED", 2: "COMPLETED"}
    assert sorted(p.name for p in out.iterdir()) == ["task-0", "task-1", "task-2"]
    for task in range(3):
        assert (out / f"task-{task}").read_text().splitlines() == [f"{array_id} {task}"]


@pytest.mark.parametrize(("gpus", "visible"), [(1, {"0", "1"}), (2, {"0,1"})])
def test_gres_gpu_sets_cuda_visible_devices(
    slurm: SlurmCluster, tmp_path: Path, gpus: int, visible: set[str]
) -> None:
    out = tmp_path / "cvd"
    wrap = f'echo "${{CUDA_VISIBLE_DEVICES-unset}}" > {out}'
    job = slurm.sbatch([f"--gres=gpu:{gpus}", f"--output={tmp_path}/job.out", "--wrap", wrap])
    assert slurm.wait_for_state(job, FINISHED, timeout=30) == "COMPLETED"
    assert out.read_text().strip() in visible
    assert slurm.job(job)["TresPerNode"] == f"gres:gpu:{gpus}"


def test_no_gres_no_cuda_visible_devices(slurm: SlurmCluster, tmp_path: Path) -> None:
    out = tmp_path / "cvd"
    job = slurm.sbatch(
        ["--output=/dev/null", "--wrap", f'echo "${{CUDA_VISIBLE_DEVICES-unset}}" > {out}']
    )
    assert slurm.wait_for_state(job, FINISHED, timeout=30) == "COMPLETED"
    assert out.read_text().strip() == "unset"


STEP = """\
import pathlib, signal, sys, time
d = pathlib.Path(sys.argv[1])
def term(signum, frame):
    (d / "step-TERM").write_text("TERM")
    sys.exit(0)
signal.signal(signal.SIGTERM, term)
(d / "step-ready").write_text("ready")
time.sleep(120)
"""


def test_scancel_signal_term_reaches_the_step_not_the_shell(
    slurm: SlurmCluster, tmp_path: Path
) -> None:
    (tmp_path / "step.py").write_text(STEP)
    job_sh = script(
        tmp_path / "job.sh",
        f"trap 'echo TERM > {tmp_path}/shell-TERM' TERM\n"
        f"srun {PY} {tmp_path}/step.py {tmp_path} &\n"
        "wait $!\n"
        f"echo $? > {tmp_path}/step-rc\n",
    )
    job = slurm.sbatch([f"--output={tmp_path}/job.out", str(job_sh)])
    wait_for_file(tmp_path / "step-ready")
    slurm.scancel("--signal=TERM", str(job))
    assert wait_for_file(tmp_path / "step-TERM", timeout=15) == "TERM"
    assert slurm.wait_for_state(job, FINISHED, timeout=30) == "COMPLETED"
    assert (tmp_path / "step-rc").read_text().strip() == "0"
    # Without --batch or --full, scancel --signal leaves the batch shell alone.
    assert not (tmp_path / "shell-TERM").exists()


def test_requeue_runs_the_script_again(slurm: SlurmCluster, tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    job_sh = script(
        tmp_path / "job.sh",
        f'echo "restart=${{SLURM_RESTART_COUNT-unset}} job=$SLURM_JOB_ID" >> {runs}\n'
        '[ "${SLURM_RESTART_COUNT-}" = 1 ] && exit 0\n'
        "sleep 120\n",
    )
    job = slurm.sbatch([f"--output={tmp_path}/job.out", str(job_sh)])
    wait_for_file(runs)
    slurm.wait_for_state(job, {"RUNNING"}, timeout=10)
    slurm.scontrol("requeue", str(job))
    # SIGTERM to the job, then PENDING (Reason=BeginTime) for about AuthInfo's cred_expire.
    assert slurm.wait_for_state(job, FINISHED, timeout=45) == "COMPLETED"
    assert runs.read_text().splitlines() == [f"restart=unset job={job}", f"restart=1 job={job}"]
    assert slurm.job(job)["Restarts"] == "1"


STUBBORN = """\
import os, pathlib, signal, sys, time
signal.signal(signal.SIGTERM, signal.SIG_IGN)
pathlib.Path(sys.argv[1]).write_text(str(os.getpid()))
time.sleep(120)
"""


def test_scancel_leaves_no_orphan_behind(slurm: SlurmCluster, tmp_path: Path) -> None:
    # The batch shell dies of SIGTERM; its child, which ignores it, is an orphan then, and must
    # still go with the job (proctrack/linuxproc loses it; pgid and cgroup kill it).
    (tmp_path / "stubborn.py").write_text(STUBBORN)
    pid_file = tmp_path / "pid"
    wrap = f"{PY} {tmp_path}/stubborn.py {pid_file}"
    job = slurm.sbatch([f"--output={tmp_path}/job.out", "--wrap", wrap])
    pid = int(wait_for_file(pid_file))
    slurm.scancel(str(job))
    assert slurm.wait_for_state(job, FINISHED, timeout=30) == "CANCELLED"
    deadline = time.monotonic() + 15  # KillWait (10 s), then SIGKILL
    while Path(f"/proc/{pid}").exists():
        if time.monotonic() > deadline:
            os.kill(pid, signal.SIGKILL)
            pytest.fail(f"process {pid} of cancelled job {job} is still running")
        time.sleep(0.2)
