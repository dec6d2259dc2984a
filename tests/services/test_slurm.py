"""Sweeps on a real SLURM (the single-node cluster of services/slurm/single-node.sh), with the
real PostgreSQL storage and ``mlflow server``: ``run --launcher slurm`` through submitit, a
task cancelled mid-trial, the time-limit warning and a requeue, the shipped sbatch scripts
joining by ``--study``. The trials run the trivial objective, which writes a checkpoint each
epoch and resumes from it like a fit, so that every test takes seconds, not minutes."""

from __future__ import annotations

import re
import subprocess
import time
from collections import Counter
from pathlib import Path
from typing import Any

import pytest

from cops import schema
from cops.sweep import Sweep
from tests.helpers.recovery import running_with_checkpoint, wait_until
from tests.helpers.services import BIN, GRACE, HEARTBEAT, Topology
from tests.helpers.slurm import SlurmCluster
from tests.helpers.specs import ROOT, tiny_spec, write_spec

pytestmark = pytest.mark.services

# Each task: one of the node's cores and a slice of its memory (a job without --mem would
# take all of it, and the tasks would run one at a time).
TASK = ["--slurm-cpus-per-task", "1", "--slurm-mem", "1G"]
WATCH = ["--heartbeat-interval", str(HEARTBEAT), "--grace-period", str(GRACE)]


def _env(topology: Topology, cluster: SlurmCluster, **extra: str) -> dict[str, str]:
    env = topology.env(**extra)
    env.update(PATH=f"{BIN}:{cluster.env['PATH']}", SLURM_CONF=cluster.env["SLURM_CONF"])
    return env


def _run(topology: Topology, cluster: SlurmCluster, *args: str, timeout: float = 300) -> str:
    """``cops-sweep ARGS`` to its end; its output (stdout and stderr). Fails on a non-zero
    exit with the output and the cluster's logs."""
    proc = subprocess.run(
        [str(BIN / "cops-sweep"), *args],
        cwd=topology.root,
        env=_env(topology, cluster),
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, f"rc {proc.returncode}\n{out[-4000:]}\n{cluster.log_tail()}"
    return out


def _submit(topology: Topology, cluster: SlurmCluster, spec: Path, workers: int) -> str:
    """``run SPEC --launcher slurm --no-wait`` of 2 s epochs (6 per trial); the array job."""
    out = _run(
        topology,
        cluster,
        "run",
        str(spec),
        "--profile",
        "synthetic",
        "--launcher",
        "slurm",
        "--workers",
        str(workers),
        "--no-wait",
        "--objective",
        "trivial",
        "--trial-seconds",
        "12",
        *TASK,
        *WATCH,
    )
    assert f"cops-sweep status --study {spec.stem}@synthetic" in out, out
    return _submitted(out)


def _submitted(out: str) -> str:
    """The array job id ``run`` reported (its log line, or --no-wait's own line)."""
    ids = set(re.findall(r"submitted SLURM array job (\d+)", out))
    assert len(ids) == 1, out
    return ids.pop()


def _exactly_once(sweep: Sweep) -> list[Any]:
    done = [t for t in sweep.study().get_trials() if t.state.name == "COMPLETE"]
    pairs = Counter((t.user_attrs["cell"], t.user_attrs["seed"]) for t in done)
    assert len(pairs) == sweep.expected(), f"lost: {sweep.expected() - len(pairs)}"
    assert set(pairs.values()) == {1}, f"duplicated: {[p for p, n in pairs.items() if n > 1]}"
    return done


def _task_logs(topology: Topology, sweep: Sweep) -> str:
    folder = topology.root / "runs" / "slurm" / sweep.name
    return "\n".join(p.read_text(errors="replace") for p in sorted(folder.rglob("*.err")))


def test_run_on_slurm_runs_every_cell_once_and_prints_the_table(
    topology: Topology, slurm_cluster: SlurmCluster
) -> None:
    """ablation_contr's 8 cells on 3 array tasks: each cell x seed once, each trial with its
    SLURM job and task (attr and MLflow tag), progress as plain lines, then the table."""
    t0 = time.monotonic()
    out = _run(
        topology,
        slurm_cluster,
        "run",
        "ablation_contr",
        "--profile",
        "synthetic",
        "--launcher",
        "slurm",
        "--workers",
        "3",
        "--objective",
        "trivial",
        "--trial-seconds",
        "1",
        *TASK,
        *WATCH,
    )
    sweep = Sweep.from_study(
        "ablation_contr@synthetic", storage=topology.storage_url, runs_dir=topology.root / "runs"
    )
    done = _exactly_once(sweep)
    assert "8/8 done" in out and "| L_base + L_contr | 45" in out, out
    assert out.count("COMPLETE test/all/rmse=") == 8, out  # one plain line per trial
    job = _submitted(out)
    assert {t.user_attrs[schema.ATTR_SLURM_JOB].split("_")[0] for t in done} == {job}
    tasks = {t.user_attrs[schema.ATTR_SLURM_TASK] for t in done}
    assert tasks <= {"0", "1", "2"} and len(tasks) >= 2, tasks
    runs = [r for r in topology.mlflow.runs(sweep.name)]
    tags = [{t["key"]: t["value"] for t in r["data"].get("tags", [])} for r in runs]
    trial_tags = [t for t in tags if t.get(schema.TAG_ROLE) == schema.ROLE_TRIAL]
    assert len(trial_tags) == 8, len(trial_tags)
    for t in trial_tags:
        assert t[schema.TAG_SLURM_JOB] == f"{job}_{t[schema.TAG_SLURM_TASK]}", t
    assert sweep.record().tracking_uri == topology.tracking_uri
    print(f"slurm run of 8 trials on 3 tasks: {time.monotonic() - t0:.1f} s")


def _kill_spec(topology: Topology, name: str, cells: int) -> Path:
    spec = tiny_spec(name, cells=cells)
    spec["profiles"]["synthetic"]["overrides"]["trainer.max_epochs"] = 6
    return write_spec(topology.root / f"{name}.yaml", spec)


def test_a_task_cancelled_mid_trial_is_resumed_by_another_task_exactly_once(
    topology: Topology, slurm_cluster: SlurmCluster
) -> None:
    """``scancel`` of one array task while its trial has a checkpoint: the trial is recorded
    as interrupted and re-queued, and the other task resumes it from its checkpoint."""
    path = _kill_spec(topology, "slurm_cancel", cells=2)
    t0 = time.monotonic()
    job = _submit(topology, slurm_cluster, path, workers=2)
    sweep = topology.sweep(path, profile="synthetic")
    wait_until("both trials with a checkpoint", lambda: len(running_with_checkpoint(sweep)) == 2)
    victim = running_with_checkpoint(sweep)[0]
    task = victim.user_attrs[schema.ATTR_SLURM_JOB]
    assert task.startswith(f"{job}_"), task
    t_kill = time.monotonic()
    slurm_cluster.scancel(task)
    wait_until(
        "both trials done",
        lambda: sum(t.state.name == "COMPLETE" for t in sweep.study().get_trials()) == 2,
        timeout=180,
    )
    resumed_in = time.monotonic() - t_kill
    done = _exactly_once(sweep)
    first = sweep.study().trials[victim.number]
    assert first.state.name == "FAIL" and first.user_attrs["error"].startswith("interrupted")
    (retry,) = [t for t in done if t.system_attrs.get("failed_trial") == victim.number]
    assert retry.user_attrs[schema.ATTR_RESUME_EPOCH] >= 1, retry.user_attrs
    assert retry.user_attrs[schema.ATTR_SLURM_JOB] != task  # the other task took it
    assert slurm_cluster.job_state(task) == "CANCELLED"
    status = _run(topology, slurm_cluster, "status", "--study", sweep.name)
    assert "2/2 done" in status and "failed:" not in status, status
    print(
        f"scancel of {task}: the retry finished {resumed_in:.1f} s later, resumed at epoch "
        f"{retry.user_attrs[schema.ATTR_RESUME_EPOCH]}; {time.monotonic() - t0:.1f} s in all"
    )


def test_the_time_limit_signal_and_a_requeue_resume_the_trial_in_the_same_task(
    topology: Topology, slurm_cluster: SlurmCluster
) -> None:
    """One task: ``scancel --signal=TERM`` (what ``--signal=TERM@120`` sends before a time
    limit) re-queues the trial and submitit requeues the task; later ``scontrol requeue``
    does the same from SLURM's side. Each time the task rejoins and resumes the trial."""
    path = _kill_spec(topology, "slurm_requeue", cells=2)
    job = _submit(topology, slurm_cluster, path, workers=1)
    sweep = topology.sweep(path, profile="synthetic")
    timings = []
    for how in ("scancel --signal=TERM", "scontrol requeue"):
        wait_until(
            f"a trial with a checkpoint before {how}", lambda: running_with_checkpoint(sweep)
        )
        (victim,) = running_with_checkpoint(sweep)
        task = victim.user_attrs[schema.ATTR_SLURM_JOB]  # one task: submitit's plain job
        assert task == job, task
        t_signal = time.monotonic()
        if how == "scontrol requeue":
            slurm_cluster.scontrol("requeue", task)
        else:
            slurm_cluster.scancel("--signal=TERM", task)
        wait_until(
            f"trial {victim.number} re-queued after {how}",
            lambda v=victim: sweep.study().trials[v.number].state.name == "FAIL",
            timeout=60,
        )
        wait_until(
            f"the retry of trial {victim.number} running after {how}",
            lambda v=victim: any(
                t.system_attrs.get("failed_trial") in (v.number, v.system_attrs.get("failed_trial"))
                and t.state.name in ("RUNNING", "COMPLETE")
                and t.number != v.number
                for t in sweep.study().get_trials()
            ),
            timeout=120,
        )
        timings.append((how, time.monotonic() - t_signal))
    wait_until(
        "both trials done",
        lambda: sum(t.state.name == "COMPLETE" for t in sweep.study().get_trials()) == 2,
        timeout=180,
    )
    done = _exactly_once(sweep)
    assert any(t.user_attrs.get(schema.ATTR_RESUME_EPOCH, 0) >= 1 for t in done), [
        t.user_attrs for t in done
    ]
    interrupted = [
        t for t in sweep.study().get_trials() if str(t.user_attrs.get("error")).startswith("int")
    ]
    assert len(interrupted) == 2, [t.user_attrs.get("error") for t in sweep.study().get_trials()]
    assert {t.user_attrs[schema.ATTR_SLURM_JOB] for t in sweep.study().get_trials()} == {task}
    assert int(slurm_cluster.job(task).get("Restarts", "0")) == 2, slurm_cluster.job(task)
    logs = _task_logs(topology, sweep)
    assert "requeueing this task through submitit" in logs, logs
    print("; ".join(f"{how}: the trial ran again {s:.1f} s later" for how, s in timings))


def test_the_shipped_sbatch_scripts_join_by_study(
    topology: Topology, slurm_cluster: SlurmCluster
) -> None:
    """services/slurm/cops-worker.sbatch and cops-node.sbatch as shipped: only the stores,
    the study and the runs folder come from the environment, and the sbatch options the
    test node cannot grant (8 cores, 4 GPUs) from the command line."""
    path = write_spec(topology.root / "sbatch.yaml", tiny_spec("slurm_sbatch", cells=4))
    sweep = topology.sweep(path, profile="synthetic")
    _run(
        topology,
        slurm_cluster,
        "run",
        str(path),
        "--profile",
        "synthetic",
        "--workers",
        "0",
        "--objective",
        "trivial",
        "--trial-seconds",
        "1",
        *WATCH,
    )
    env = _env(topology, slurm_cluster, COPS_STUDY=sweep.name)
    env.pop("COPS_RUNS_DIR")  # the scripts' default, $HOME/cops-runs, is fine too; set below
    env["COPS_RUNS_DIR"] = str(topology.root / "runs")
    fit = ["--cpus-per-task=1", "--mem=1G", f"--output={topology.root}/%x-%A_%a.log"]
    worker = slurm_cluster.sbatch(
        [*fit, "--array=0-1", str(ROOT / "services" / "slurm" / "cops-worker.sbatch")],
        env=env,
        cwd=topology.root,
    )
    node = slurm_cluster.sbatch(
        [*fit, "--gres=gpu:2", str(ROOT / "services" / "slurm" / "cops-node.sbatch")],
        env=env,
        cwd=topology.root,
    )
    slurm_cluster.wait_for_array(worker, {"COMPLETED"}, 2, timeout=240)
    slurm_cluster.wait_for_state(node, {"COMPLETED"}, timeout=240)
    done = _exactly_once(sweep)
    ran = Counter(t.user_attrs[schema.ATTR_SLURM_JOB].split("_")[0] for t in done)
    assert set(ran) <= {str(worker), str(node)}, ran
    logs = "\n".join(p.read_text() for p in topology.root.glob("cops-*.log"))
    assert "worker done:" in logs, logs
    # cops-node.sbatch's workers each took one of the job's (fake) GPUs.
    on_node = {
        t.user_attrs[schema.ATTR_DEVICE]
        for t in done
        if t.user_attrs[schema.ATTR_SLURM_JOB] == str(node)
    }
    assert on_node <= {"cuda:0", "cuda:1"}, on_node
