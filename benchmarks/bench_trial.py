"""One demo trial, phase by phase: where a trial's wall time goes, from process start to record.

The trial is the first cell of ``ablation_contr`` under its ``synthetic`` profile (what
``make demo`` runs, 8 of them on 2 workers), trained through the real worker, Optuna storage
(SQLite) and MLflow store (SQLite) in a fresh interpreter, as a ``cops-sweep worker`` process
would. The synthetic set is written beforehand and timed apart (once per sweep, not per trial).

The child process times each phase by wrapping the functions that do it (a benchmark's
instrumentation, never the package's): the imports, the worker's steps (claim, set-up, run
start, training, record, run end), and inside training the data module's set-up, the model's
construction, the Trainer's, each epoch's training and validation, checkpoint saves, the
checkpoint uploads (a thread beside training), the test loop and the panels.

    .venv/bin/python -m benchmarks.bench_trial [--threads 1] [--cell 0] [--tree DIR]

``--threads 1`` is what each of the demo's 2 workers gets on a 2-core machine. ``--tree DIR``
profiles another checkout's ``cops`` (e.g. ``git archive <commit> | tar -x -C DIR``) with
this script, for a before-and-after on the same machine.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from benchmarks._machine import describe

_CHILD = "--child"
_SYNTH = """
import time
from pathlib import Path
from typing import Any
from cops.config import resolve_config
from cops.data import ensure_synthetic
cfg = resolve_config("synthetic")
t = time.perf_counter()
ensure_synthetic(Path(cfg.data.root), cfg.data.synthesize)
print(time.perf_counter() - t)
"""


def _sweep(root: Path) -> Any:
    """The one-cell sweep in ``root``, on its SQLite stores."""
    from cops.sweep import Sweep

    return Sweep.load(
        root / "spec.yaml",
        profile="synthetic",
        storage=f"sqlite:///{root / 'optuna.db'}",
        tracking_uri=f"sqlite:///{root / 'mlflow.db'}",
        runs_dir=root / "runs",
    )


def _child(root: Path, threads: int, spawned: float) -> None:
    import collections
    import functools

    t_start = time.time()
    phases: dict[str, float] = collections.defaultdict(float)
    marks: list[tuple[str, float]] = [("interpreter start", t_start - spawned)]

    def timed(owner: object, name: str, label: str) -> None:
        fn = getattr(owner, name, None)
        if fn is None:  # an older tree (--tree) without this step
            return

        @functools.wraps(fn)
        def wrapper(*args: object, **kwargs: object) -> object:
            t = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                phases[label] += time.perf_counter() - t

        setattr(owner, name, wrapper)

    t = time.perf_counter()
    import cops.sweep.worker

    marks.append(("import cops.sweep.worker (Optuna, MLflow)", time.perf_counter() - t))
    t = time.perf_counter()
    import lightning.pytorch as pl

    import cops.train

    marks.append(("import cops.train (torch, Lightning)", time.perf_counter() - t))

    from cops.data.module import CopsDataModule
    from cops.sweep import checkpoints as ckpt
    from cops.sweep import fit_objective, run_worker, tracking, worker

    for step in ("_check_claim", "_set_up", "_start_run", "_record_outcome", "_finish_run"):
        timed(worker, step, f"worker {step.lstrip('_').replace('_', ' ')}")
    timed(worker, "claim", "worker claim")
    timed(CopsDataModule, "setup", "data: module set-up (index, splits)")
    timed(cops.train.CopsModule, "__init__", "model: network + losses built")
    timed(pl.Trainer, "__init__", "Trainer built")
    timed(pl.Trainer, "save_checkpoint", "checkpoint saves (last + best)")
    timed(ckpt.CheckpointSync, "_upload", "checkpoint uploads (thread beside training)")
    timed(tracking.Tracker, "_log_artifacts", "run end: artifacts (best.ckpt, panels)")

    clock: dict[str, float] = {}

    class Phases(pl.Callback):
        def _start(self, key: str) -> None:
            clock[key] = time.perf_counter()

        def _stop(self, key: str, label: str) -> None:
            phases[label] += time.perf_counter() - clock.pop(key)

        def on_train_epoch_start(self, trainer: pl.Trainer, *_: object) -> None:
            self._start("train")
            if trainer.current_epoch == 0:
                self._start("first-batch")

        def on_train_batch_end(self, trainer: pl.Trainer, *_: object) -> None:
            if "first-batch" in clock:
                self._stop("first-batch", "of which the first training batch")

        def on_train_epoch_end(self, trainer: pl.Trainer, *_: object) -> None:
            self._stop("train", f"epoch {trainer.current_epoch}: training")

        def on_validation_epoch_start(self, trainer: pl.Trainer, *_: object) -> None:
            self._start("val")

        def on_validation_epoch_end(self, trainer: pl.Trainer, *_: object) -> None:
            self._stop("val", f"epoch {trainer.current_epoch}: validation")

        def on_test_start(self, *_: object) -> None:
            self._start("test")

        def on_test_end(self, *_: object) -> None:
            self._stop("test", "test (3 conditions, panels included)")

    def objective(ctx: object) -> object:
        original = ctx.callbacks  # type: ignore[attr-defined]
        ctx.callbacks = lambda: [*original(), Phases()]  # type: ignore[attr-defined]
        t = time.perf_counter()
        try:
            return fit_objective(ctx)  # type: ignore[arg-type]
        finally:
            phases["training: fit() in all"] += time.perf_counter() - t

    import torch

    torch.set_num_threads(threads)
    sweep = _sweep(root)
    t = time.perf_counter()
    report = run_worker(sweep, objective=objective, max_trials=1, poll_interval=0.2)
    worker_wall = time.perf_counter() - t
    (outcome,) = report.outcomes
    assert outcome.state == "COMPLETE", outcome
    print(
        json.dumps(
            {
                "marks": marks,
                "phases": dict(phases),
                "worker_wall": worker_wall,
                "process_wall": time.time() - spawned,
                "threads": threads,
            }
        )
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1, help="intra-op threads of the trial")
    parser.add_argument("--cell", type=int, default=0, help="which of the grid's cells")
    parser.add_argument("--tree", type=Path, help="profile this checkout's cops instead")
    parser.add_argument(_CHILD, nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        _child(Path(args.child[0]), args.threads, float(args.child[1]))
        return

    import yaml

    from cops.sweep import run_sweep
    from cops.sweep.spec import resolve_spec_path

    root = Path(tempfile.mkdtemp(prefix="bench_trial_"))
    cwd = os.getcwd()
    os.chdir(root)  # the synthetic set lands under ./cops-runs/data, as the demo's does
    try:
        print(f"machine: {describe()}")
        source = yaml.safe_load(resolve_spec_path("ablation_contr").read_text())
        source["cells"] = [source["cells"][args.cell]]
        (root / "spec.yaml").write_text(yaml.safe_dump(source, sort_keys=False))
        tree = str(args.tree.resolve()) if args.tree is not None else cwd
        env = {**os.environ, "PYTHONPATH": tree + os.pathsep + os.environ.get("PYTHONPATH", "")}
        # The set is written by the tree's own code, in a process of its own, as a worker would.
        out = subprocess.run(
            [sys.executable, "-c", _SYNTH], capture_output=True, text=True, cwd=root, env=env
        )
        if out.returncode != 0:
            raise SystemExit(out.stderr[-4000:])
        synth = float(out.stdout.strip().splitlines()[-1])
        run_sweep(_sweep(root), workers=0)  # enqueue only, and the stores' first migrations
        # This file as a script: an older tree has no bench_trial of its own.
        cmd = [sys.executable, str(Path(__file__).resolve()), "--threads", str(args.threads)]
        spawned = time.time()
        out = subprocess.run(
            [*cmd, _CHILD, str(root), repr(spawned)],
            capture_output=True,
            text=True,
            check=False,
            cwd=root,
            env=env,
        )
        if out.returncode != 0:
            raise SystemExit(out.stderr[-4000:])
        got = json.loads(out.stdout.strip().splitlines()[-1])
        print(f"synthetic set written once per sweep (300 frames, 64x160): {synth:.1f} s")
        print(f"one trial, {got['threads']} thread(s); process wall {got['process_wall']:.1f} s")
        print("| phase | s |\n| --- | --- |")
        for name, seconds in got["marks"]:
            print(f"| {name} | {seconds:.2f} |")
        print(f"| worker: run_worker in all | {got['worker_wall']:.2f} |")
        for name, seconds in sorted(got["phases"].items(), key=lambda kv: kv[0]):
            print(f"| {name} | {seconds:.2f} |")
    finally:
        os.chdir(cwd)


if __name__ == "__main__":
    main()
