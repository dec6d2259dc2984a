"""Where workers run: one worker per GPU (or group), and intra-op threads that fit the host.

The GPU assignment needs no GPU: it is an environment variable per worker process, so the
tests name GPUs explicitly and read back what each worker recorded on its trials.
"""

from __future__ import annotations

import os
import subprocess
import sys
from datetime import datetime
from pathlib import Path

import pytest

from cops import schema
from cops.errors import ConfigError
from cops.sweep import Sweep, run_sweep
from cops.sweep.devices import (
    HostSlot,
    apply_threads,
    choose_threads,
    device_label,
    host_workers,
    parse_gpus,
    pin_gpus,
    plan_gpus,
    usable_cpus,
)
from tests.helpers.cli import cli_output
from tests.helpers.specs import cli_args, sweep_options, tiny_spec, write_spec

# -- the plan -------------------------------------------------------------------------------


def test_auto_is_one_worker_per_visible_gpu_or_one_on_the_cpu() -> None:
    assert plan_gpus(None, visible=4, current=None) == ["0", "1", "2", "3"]
    assert plan_gpus(None, visible=0, current=None) == [None]
    assert plan_gpus(2, visible=0, current=None) == [None, None]  # CPU workers, unpinned
    assert plan_gpus(2, visible=4, current=None) == ["0", "1"]


def test_named_gpus_groups_and_an_inherited_mask() -> None:
    assert plan_gpus(None, gpus=[0, 2, 3], current=None) == ["0", "2", "3"]
    assert plan_gpus(None, gpus=[0, 1, 2, 3], per_trial=2, current=None) == ["0,1", "2,3"]
    # Indices are read through the launcher's own CUDA_VISIBLE_DEVICES (a SLURM allocation).
    assert plan_gpus(None, gpus=[1, 2], current="4,5,6") == ["5", "6"]
    assert plan_gpus(None, visible=2, current="6,7") == ["6", "7"]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"workers": 3, "gpus": [0, 1]}, "--workers: 3 workers, but only 2 GPU group(s)"),
        ({"workers": None, "gpus": [0, 1, 2], "per_trial": 2}, "do not split into groups of 2"),
        ({"workers": None, "visible": 0, "per_trial": 2}, "no GPU is visible here"),
        ({"workers": None, "gpus": [3], "current": "0,1"}, "--gpus: GPU 3 is not among the 2"),
    ],
)
def test_a_plan_that_would_share_or_miss_a_device_is_one_clear_error(
    kwargs: dict, message: str
) -> None:
    kwargs.setdefault("current", None)
    with pytest.raises(ConfigError) as err:
        plan_gpus(**kwargs)
    assert message in str(err.value)


def test_gpu_lists_are_parsed_strictly_and_pinning_sets_the_mask() -> None:
    assert parse_gpus("0, 2,3") == [0, 2, 3]
    for bad in ("", "a", "0,,1", "-1", "1,1"):
        with pytest.raises(ConfigError, match="--gpus"):
            parse_gpus(bad)
    env: dict[str, str] = {}
    assert pin_gpus([1], env) == "1" and env["CUDA_VISIBLE_DEVICES"] == "1"
    env = {"CUDA_VISIBLE_DEVICES": "3,5"}
    assert pin_gpus([1], env) == "5"
    assert device_label(env) == "cuda:5"
    assert device_label({"CUDA_VISIBLE_DEVICES": "0,1"}) == "cuda:0,1"
    assert device_label({"CUDA_VISIBLE_DEVICES": ""}) == "cpu"
    assert device_label({}) == "unpinned"


# -- threads --------------------------------------------------------------------------------


def test_usable_cpus_reads_the_affinity_and_both_cgroup_quota_formats(tmp_path: Path) -> None:
    v2 = tmp_path / "v2"
    v2.mkdir()
    (v2 / "cpu.max").write_text("150000 100000\n")  # 1.5 CPUs: 1 thread is never throttled
    assert usable_cpus(affinity={0, 1, 2, 3}, cgroup_root=v2) == 1
    (v2 / "cpu.max").write_text("max 100000\n")
    assert usable_cpus(affinity={0, 1, 2, 3}, cgroup_root=v2) == 4
    v1 = tmp_path / "v1" / "cpu,cpuacct"
    v1.mkdir(parents=True)
    (v1 / "cpu.cfs_quota_us").write_text("300000\n")
    (v1 / "cpu.cfs_period_us").write_text("100000\n")
    assert usable_cpus(affinity=set(range(8)), cgroup_root=v1.parent) == 3
    assert usable_cpus(affinity={0, 1}, cgroup_root=v1.parent) == 2  # the affinity is lower
    assert usable_cpus(cgroup_root=tmp_path / "none") == len(os.sched_getaffinity(0))


def test_threads_are_cores_over_workers_unless_the_user_set_them() -> None:
    assert choose_threads(env={}, cpus=8, workers=3).threads == 2
    assert choose_threads(env={}, cpus=2, workers=3).threads == 1  # never 0
    assert choose_threads(env={"OMP_NUM_THREADS": "5"}, cpus=8, workers=3).threads == 5
    assert choose_threads(3, env={"OMP_NUM_THREADS": "5"}, cpus=8, workers=3).source == "--threads"
    # A value a worker chose itself is sized again (workers come and go), not taken as the user's.
    env: dict[str, str] = {}
    apply_threads(choose_threads(env=env, cpus=8, workers=2), env)
    assert env["OMP_NUM_THREADS"] == env["MKL_NUM_THREADS"] == "4"
    assert choose_threads(env=env, cpus=8, workers=4).threads == 2


_HOLD = """
import sys, time
from pathlib import Path
from cops.sweep.devices import HostSlot
with HostSlot(Path(sys.argv[1])):
    print("ready", flush=True)
    time.sleep(60)
"""


def test_host_workers_counts_live_workers_and_forgets_killed_ones(tmp_path: Path) -> None:
    registry = tmp_path / "registry"
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", _HOLD, str(registry)], stdout=subprocess.PIPE, text=True
        )
        for _ in range(2)
    ]
    try:
        for p in procs:
            assert p.stdout is not None and p.stdout.readline().strip() == "ready"
        assert host_workers(registry) == 3  # the two, and this process (not registered)
        with HostSlot(registry):
            assert host_workers(registry) == 3  # registered now: counted once
        procs[0].kill()  # SIGKILL: no clean-up, its lock goes with it
        procs[0].wait()
        assert host_workers(registry) == 2
        assert not (registry / f"{procs[0].pid}.lock").exists()  # the dead entry is removed
    finally:
        for p in procs:
            p.kill()
            p.wait()


# -- end to end: the workers' environments and their trials' devices --------------------------


def _intervals(sweep: Sweep) -> list[tuple[datetime, datetime, str, str, int]]:
    study = sweep.study()
    assert study is not None
    out = []
    for t in study.get_trials():
        assert t.datetime_start is not None and t.datetime_complete is not None
        attrs = t.user_attrs
        out.append(
            (
                t.datetime_start,
                t.datetime_complete,
                attrs[schema.ATTR_DEVICE],
                attrs[schema.ATTR_WORKER],
                attrs[schema.ATTR_THREADS],
            )
        )
    return out


def test_run_pins_each_worker_to_its_own_gpu(stores: Path) -> None:
    path = write_spec(stores / "s.yaml", tiny_spec(cells=4))
    sweep = Sweep.load(path, profile="synthetic", **sweep_options(stores))
    result = run_sweep(
        sweep,
        workers=None,  # --workers auto
        gpus=[1, 0],
        objective="trivial",
        options={"seconds": 1.0},
        show_progress=False,
    )
    assert result.ok and result.started_workers == 2, result
    trials = _intervals(sweep)
    assert len(trials) == 4
    by_worker: dict[str, set[str]] = {}
    for _, _, device, worker, threads in trials:
        by_worker.setdefault(worker, set()).add(device)
        assert threads == max(1, usable_cpus() // 2)  # the coordinator split the cores
    # Each worker process saw exactly one GPU, and the two saw different ones.
    assert all(len(devices) == 1 for devices in by_worker.values()), by_worker
    assert sorted(d for devices in by_worker.values() for d in devices) == ["cuda:0", "cuda:1"]
    # No two trials that ran at the same time shared a device.
    for i, a in enumerate(trials):
        for b in trials[i + 1 :]:
            if a[0] < b[1] and b[0] < a[1]:
                assert a[2] != b[2], (a, b)
    runs = {r.data.tags.get(schema.TAG_DEVICE) for r in _trial_runs(stores, sweep.name)}
    assert runs == {"cuda:0", "cuda:1"}


def _trial_runs(root: Path, study: str) -> list:
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=f"sqlite:///{root / 'mlflow.db'}")
    exp = client.get_experiment_by_name(study)
    assert exp is not None
    runs = client.search_runs([exp.experiment_id], max_results=100)
    return [r for r in runs if r.data.tags.get(schema.TAG_ROLE) == schema.ROLE_TRIAL]


def test_worker_gpu_flag_and_threads_of_a_hand_started_worker(
    stores: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    path = write_spec(stores / "s.yaml", tiny_spec(cells=2))
    common = [str(path), "--profile", "synthetic", *cli_args(stores)]
    code, _, err = cli_output(["run", *common, "--workers", "0", "--no-progress"], capsys)
    assert code == 0, err
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    env["CUDA_VISIBLE_DEVICES"] = "4,7"  # as a SLURM job with two GPUs would set it
    env["COPS_WORKER_REGISTRY"] = str(stores / "registry")
    cmd = [sys.executable, "-c", "from cops.cli import main; main()", "worker", *common]
    done = subprocess.run(
        [*cmd, "--objective", "trivial", "--gpu", "1"], env=env, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    assert "threads: " in done.stderr, done.stderr  # logged once, with its reason
    study = Sweep.load(path, profile="synthetic", **sweep_options(stores)).study()
    assert study is not None
    attrs = [t.user_attrs for t in study.get_trials()]
    assert {a[schema.ATTR_DEVICE] for a in attrs} == {"cuda:7"}
    # Alone on its host, it takes every core it may use (no OMP_NUM_THREADS given).
    assert {a[schema.ATTR_THREADS] for a in attrs} == {usable_cpus()}

    # Bad values are one line and exit 2.
    for args, message in (
        (["--gpu", "x"], "--gpu: expected GPU indices"),
        (["--gpu", "2"], "--gpu: GPU 2 is not among the 2 visible here"),
    ):
        bad = subprocess.run([*cmd, *args], env=env, capture_output=True, text=True)
        assert bad.returncode == 2 and message in bad.stderr, bad.stderr
    code, _, err = cli_output(["run", *common, "--workers", "some"], capsys)
    assert code == 2 and "--workers: expected a count (0: only enqueue) or auto" in err
    code, _, err = cli_output(["run", *common, "--gpus", "0,1", "--workers", "3"], capsys)
    assert code == 2 and "two workers must not share a device" in err, err


def test_the_slurm_node_example_starts_one_pinned_worker_per_gpu_group() -> None:
    script = Path(__file__).resolve().parents[2] / "services" / "slurm" / "cops-node.sbatch"
    assert subprocess.run(["bash", "-n", str(script)], check=False).returncode == 0
    text = script.read_text()
    assert 'cops-sweep worker --study "$STUDY" --gpu "$group" &' in text
    # The loop's groups, run as the script runs them: 4 GPUs in groups of 1 and of 2.
    loop = text[text.index("pids=()") : text.index("trap ")]
    loop = loop.replace('cops-sweep worker --study "$STUDY"', "echo")
    loop = loop.replace(" &\n", "\n").replace("    pids+=($!)\n", "")
    for per_trial, groups in (
        ("1", "--gpu 0\n--gpu 1\n--gpu 2\n--gpu 3\n"),
        ("2", "--gpu 0,1\n--gpu 2,3\n"),
    ):
        head = f"GPUS=(4 5 6 7); GPUS_PER_TRIAL={per_trial}\n"
        out = subprocess.run(["bash", "-c", head + loop], capture_output=True, text=True)
        assert out.stdout == groups, (out.stdout, out.stderr)
