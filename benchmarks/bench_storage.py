"""Many workers on one study: PostgreSQL vs SQLite, side by side in one run.

``W`` ``cops-sweep worker`` processes (default 8) run a grid of ``N`` trivial trials (default
200: no training, so the figure is the service's own cost) with the default heartbeat. Each
variant keeps both stores on one backend: Optuna's storage and MLflow's tracking store both
on PostgreSQL (fresh databases, dropped afterwards; MLflow's SQL store directly, no server),
or both on SQLite files. The stores are created and migrated before timing.

Throughput is COMPLETE trials per second between the first trial's start and the last one's
end as Optuna recorded them, so the workers' start-up (imports) is not counted. Also
reported: duplicated and lost cell x seed pairs, FAIL trials, worker exit codes and the
"database is locked" / traceback lines in the workers' logs.

    .venv/bin/python -m benchmarks.bench_storage [--workers 8] [--trials 200]
        [--postgres postgresql+psycopg://postgres@127.0.0.1:5432/test]
"""

from __future__ import annotations

import argparse
import os
import secrets
import shutil
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

from benchmarks._machine import describe

_BIN = Path(sys.executable).parent


def _spec(n_trials: int) -> dict[str, Any]:
    values = list(range(30, 30 + (n_trials + 1) // 2))
    return {
        "name": "bench_storage",
        "base": {
            "preset": "synthetic",
            "overrides": {"network.name": "nlspn", "trainer.max_epochs": 1},
        },
        "cells": [{"label": "n={loss.contrastive.n}", "grid": {"loss.contrastive.n": values}}],
        "seeds": [0, 1],
        "objective": {"metric": "test/all/rmse"},
        "profiles": {"paper": {}},
    }


def _admin(url: str) -> Any:
    import psycopg
    from sqlalchemy.engine import make_url

    u = make_url(url)
    return psycopg.connect(
        host=u.host,
        port=u.port or 5432,
        user=u.username,
        password=u.password,
        dbname=u.database,
        autocommit=True,
    )


def _postgres_dbs(url: str, tag: str) -> tuple[dict[str, str], Any]:
    from sqlalchemy.engine import make_url

    names = {"optuna": f"cops_bench_{tag}_optuna", "mlflow": f"cops_bench_{tag}_mlflow"}
    with _admin(url) as conn:
        for name in names.values():
            conn.execute(f'CREATE DATABASE "{name}"')

    def drop() -> None:
        with _admin(url) as conn:
            for name in names.values():
                conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')

    base = make_url(url).set(drivername="postgresql+psycopg")
    urls = {k: base.set(database=v).render_as_string(hide_password=False) for k, v in names.items()}
    return urls, drop


def run_variant(root: Path, storage: str, tracking: str, *, workers: int, n_trials: int) -> dict:
    import yaml
    from mlflow.tracking import MlflowClient

    from cops.sweep import Sweep, run_sweep

    root.mkdir(parents=True)
    spec = root / "bench.yaml"
    spec.write_text(yaml.safe_dump(_spec(n_trials)))
    MlflowClient(tracking_uri=tracking).search_experiments(max_results=1)  # migrations, untimed
    sweep = Sweep.load(spec, storage=storage, tracking_uri=tracking, runs_dir=root / "runs")
    expected = run_sweep(sweep, workers=0).enqueued.added
    env = {
        **os.environ,
        "COPS_STORAGE": storage,
        "MLFLOW_TRACKING_URI": tracking,
        "OMP_NUM_THREADS": "1",
        "PYTHONUNBUFFERED": "1",
    }
    logs = [root / f"worker-{i}.log" for i in range(workers)]
    procs = []
    wall0 = time.perf_counter()
    for log in logs:
        with open(log, "wb") as out:
            procs.append(
                subprocess.Popen(
                    [
                        str(_BIN / "cops-sweep"),
                        "worker",
                        str(spec),
                        "--objective",
                        "trivial",
                        "--runs-dir",
                        str(root / "runs"),
                        "--poll-interval",
                        "0.5",
                    ],
                    env=env,
                    stdout=out,
                    stderr=subprocess.STDOUT,
                )
            )
    codes = [p.wait(timeout=1800) for p in procs]
    wall = time.perf_counter() - wall0
    study = sweep.study()
    assert study is not None
    trials = study.get_trials()
    done = [t for t in trials if t.state.name == "COMPLETE"]
    pairs = Counter((t.user_attrs.get("cell"), t.user_attrs.get("seed")) for t in done)
    span = 0.0
    if done:
        starts = [t.datetime_start for t in trials if t.datetime_start is not None]
        ends = [t.datetime_complete for t in done if t.datetime_complete is not None]
        span = (max(ends) - min(starts)).total_seconds()
    text = "\n".join(log.read_text(errors="replace") for log in logs)
    return {
        "expected": expected,
        "complete": len(done),
        "duplicated": sum(n - 1 for n in pairs.values() if n > 1),
        "lost": expected - len(pairs),
        "failed": sum(1 for t in trials if t.state.name == "FAIL"),
        "codes": codes,
        "locked": text.count("database is locked"),
        "tracebacks": text.count("Traceback"),
        "per_worker": sorted(Counter(t.user_attrs.get("worker") for t in done).values()),
        "span": span,
        "wall": wall,
        "rate": len(done) / span if span else 0.0,
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=8)
    parser.add_argument("--trials", type=int, default=200)
    parser.add_argument(
        "--postgres",
        default=os.environ.get(
            "COPS_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test"
        ),
        help="an admin URL of a PostgreSQL server (fresh databases are made and dropped)",
    )
    args = parser.parse_args(argv)
    root = Path(tempfile.mkdtemp(prefix="bench_storage_"))
    cwd = os.getcwd()
    os.chdir(root)
    urls, drop = _postgres_dbs(args.postgres, secrets.token_hex(4))
    try:
        print(f"machine: {describe()}")
        results = {
            "PostgreSQL": run_variant(
                root / "pg",
                urls["optuna"],
                urls["mlflow"],
                workers=args.workers,
                n_trials=args.trials,
            ),
            "SQLite": run_variant(
                root / "sqlite",
                f"sqlite:///{root / 'sqlite' / 'optuna.db'}",
                f"sqlite:///{root / 'sqlite' / 'mlflow.db'}",
                workers=args.workers,
                n_trials=args.trials,
            ),
        }
    finally:
        os.chdir(cwd)
        drop()
        shutil.rmtree(root, ignore_errors=True)
    print(
        f"{args.workers} workers x {args.trials} trivial trials (Optuna and MLflow on one backend)"
    )
    head = (
        "backend",
        "trials/s",
        "span s",
        "wall s",
        "complete",
        "dup",
        "lost",
        "FAIL",
        "locked",
        "tracebacks",
        "exit codes",
        "trials per worker",
    )
    print(" | ".join(head))
    for name, r in results.items():
        print(
            f"{name} | {r['rate']:.2f} | {r['span']:.1f} | {r['wall']:.1f} | "
            f"{r['complete']}/{r['expected']} | {r['duplicated']} | {r['lost']} | {r['failed']} | "
            f"{r['locked']} | {r['tracebacks']} | {r['codes']} | {r['per_worker']}"
        )
    pg, lite = results["PostgreSQL"], results["SQLite"]
    if lite["rate"]:
        print(f"ratio PostgreSQL / SQLite (trials/s): {pg['rate'] / lite['rate']:.2f}")


if __name__ == "__main__":
    main()
