"""Hand-started workers on one host: torch's default threads vs threads sized to the host.

``cops-sweep worker`` processes started by hand (as SLURM and Kubernetes start them) used to
keep torch's default, one intra-op thread per core each, so N workers on a host ran N x cores
OpenMP threads that spin-wait on each other. A worker now takes its usable cores divided by
the workers on its host (``cops.sweep.devices``). Side by side in one run, on the same tiny
sweep (a fresh study each), ``--workers`` processes started by hand with no
``OMP_NUM_THREADS``:

- **before**: ``--threads <cores>``, what an unsized worker used;
- **after**: no flag: sized from the host.

Reported: wall time of the whole sweep and the mean time inside a trial's objective
(``fit_seconds``).

    .venv/bin/python -m benchmarks.bench_threads [--workers 2] [--cells 4]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from benchmarks._machine import describe


def _spec(cells: int, data: Path) -> dict[str, Any]:
    return {
        "name": "bench_threads",
        "base": {
            "preset": "synthetic",
            "overrides": {
                "network.name": "nlspn",
                "data.root": str(data),
                "data.synthesize": {"preset": "ms2", "frames": 60, "size": [48, 120], "seed": 0},
                "trainer.max_epochs": 2,
            },
        },
        "cells": [
            {"label": "L_base", "overrides": {"loss.contrastive.enabled": False}},
            {
                "label": "n={loss.contrastive.n}",
                "grid": {"loss.contrastive.n": [30 + 15 * i for i in range(cells - 1)]},
            },
        ],
        "seeds": [0],
        "objective": {"metric": "test/all/rmse"},
        "profiles": {"paper": {}},
    }


def _variant(root: Path, spec: Path, *, workers: int, threads: int | None) -> dict[str, float]:
    import optuna

    stores = ["--storage", f"sqlite:///{root / 'optuna.db'}", "--runs-dir", str(root / "runs")]
    stores += ["--tracking-uri", f"sqlite:///{root / 'mlflow.db'}"]
    cli = [sys.executable, "-c", "from cops.cli import main; main()"]
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    env["COPS_WORKER_REGISTRY"] = str(root / "registry")
    subprocess.run([*cli, "run", str(spec), *stores, "--workers", "0"], env=env, check=True)
    extra = [] if threads is None else ["--threads", str(threads)]
    t0 = time.perf_counter()
    procs = [
        subprocess.Popen(
            [*cli, "worker", str(spec), *stores, *extra],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=open(root / f"worker-{i}.log", "w"),  # noqa: SIM115 - closed with the process
        )
        for i in range(workers)
    ]
    codes = [p.wait() for p in procs]
    wall = time.perf_counter() - t0
    if any(codes):
        raise SystemExit(f"a worker failed ({codes}); see {root}/worker-*.log")
    study = optuna.load_study(
        study_name="bench_threads@paper", storage=f"sqlite:///{root / 'optuna.db'}"
    )
    fits = [float(t.user_attrs["fit_seconds"]) for t in study.trials]
    used = sorted({int(t.user_attrs.get("threads") or 0) for t in study.trials})
    return {"wall": wall, "trial": sum(fits) / len(fits), "trials": len(fits), "threads": used}  # type: ignore[dict-item]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--cells", type=int, default=4)
    args = parser.parse_args(sys.argv[2:] if sys.argv[1:2] == ["bench_threads"] else None)
    import yaml

    cores = len(os.sched_getaffinity(0))
    print(describe(), f"load average {os.getloadavg()[0]:.1f}", flush=True)
    scratch = Path(tempfile.mkdtemp(prefix="cops-bench-threads-"))
    try:
        data = scratch / "data"
        rows = []
        for name, threads in ((f"before: --threads {cores}", cores), ("after: sized", None)):
            root = scratch / name.split(":")[0]
            root.mkdir()
            spec = root / "bench_threads.yaml"
            spec.write_text(yaml.safe_dump(_spec(args.cells, data), sort_keys=False))
            r = _variant(root, spec, workers=args.workers, threads=threads)
            rows.append((name, r))
            print(f"{name}: {r}", flush=True)
        base = rows[0][1]
        print(f"\n{args.workers} hand-started workers, {args.cells} trials, {cores} usable cores")
        print("| variant | threads per worker | sweep wall s | mean trial s | trial speed-up |")
        print("|---|---|---|---|---|")
        for name, r in rows:
            speed = base["trial"] / r["trial"]
            print(
                f"| {name} | {r['threads']} | {r['wall']:.1f} | {r['trial']:.1f} | {speed:.2f}x |"
            )
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


if __name__ == "__main__":
    main()
