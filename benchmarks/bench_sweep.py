"""Sweep orchestration overhead per trial: cops-sweep vs plain ``study.optimize`` + MLflow.

Overhead = sweep wall time minus the time spent inside the objective, per trial. Both stores
(Optuna and MLflow, SQLite) are created before timing, since a fresh MLflow store's
migrations are a one-time cost. Side by side in one run, over the same objective:

- **cops-sweep**: ``Sweep.enqueue`` + ``run_worker`` in this process: atomic claims,
  heartbeat thread, a child MLflow run per trial with the flattened config as params, the
  final metrics, tags and the config artifact, user attrs in Optuna.
- **plain**: ``study.optimize(objective, n_trials=N, callbacks=[MLflowCallback(...)])`` from
  optuna-integration, on a plain ``sqlite:///`` URL: one run per trial with the trial's params
  and value.

Objectives: ``trivial`` (no training: isolates the orchestration), and, for cops-sweep, one
real training step through ``cops.train.fit`` (tiny NLSPN on a 20-frame synthetic set, one
train, val and test batch), whose overhead is the figure the issue targets (<= 0.5 s per trial,
and cops-sweep <= 1.5x plain).

With ``--rounds K`` (default 3) the two trivial variants run K times in turn, plain then
cops-sweep, each round on fresh stores in a folder of its own, so that load from other jobs
hits both alike; the table shows the medians and each round's ratio is printed. (One round
of 20 trials of ~0.1 s is at the mercy of the machine: single runs gave ratios of 1.20 to
1.64 within ten minutes.)

    .venv/bin/python -m benchmarks.bench_sweep [--trials 20] [--rounds 3] [--skip-fit]
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

from benchmarks._machine import describe

VALUES = list(range(30, 230, 10))  # loss.contrastive.n: one grid value per trial


SMALL_SET = {"preset": "ms2", "frames": 20, "size": [32, 64], "seed": 0}


def _spec(n_trials: int, *, fit: bool) -> dict[str, Any]:
    overrides: dict[str, Any] = {"network.name": "nlspn", "loss.scale_invariant.enabled": False}
    if fit:
        overrides.update(
            {
                "data.root": "synthetic-small",
                "data.synthesize": SMALL_SET,
                "trainer.max_epochs": 1,
                "trainer.limit_train_batches": 1,
                "trainer.limit_val_batches": 1,
                "trainer.limit_test_batches": 1,
            }
        )
    return {
        "name": "bench_fit" if fit else "bench",
        "base": {"preset": "synthetic", "overrides": overrides},
        "cells": [
            {"label": "n={loss.contrastive.n}", "grid": {"loss.contrastive.n": VALUES[:n_trials]}}
        ],
        "seeds": [0],
        "objective": {"metric": "test/all/rmse"},
        "profiles": {"paper": {}},
    }


def _init_mlflow(uri: str) -> None:
    from mlflow.tracking import MlflowClient

    MlflowClient(tracking_uri=uri).search_experiments(max_results=1)


def bench_cops(root: Path, n_trials: int, *, fit: bool) -> dict[str, float]:
    import yaml

    from cops.sweep import OBJECTIVES, Sweep, run_worker

    spec_path = root / ("fit.yaml" if fit else "trivial.yaml")
    spec_path.write_text(yaml.safe_dump(_spec(n_trials, fit=fit)))
    sweep = Sweep.load(
        spec_path,
        storage=f"sqlite:///{root / 'cops-optuna.db'}",
        tracking_uri=f"sqlite:///{root / 'cops-mlflow.db'}",
        runs_dir=root / "runs",
    )
    sweep.study(create=True)
    t0 = time.perf_counter()
    sweep.check()
    sweep.enqueue()
    report = run_worker(sweep, objective=OBJECTIVES["fit" if fit else "trivial"])
    wall = time.perf_counter() - t0
    study = sweep.study()
    assert study is not None
    inside = sum(t.user_attrs["fit_seconds"] for t in study.trials)
    assert report.count("COMPLETE") == n_trials, [o.error for o in report.outcomes]
    return {"wall": wall, "inside": inside, "overhead": (wall - inside) / n_trials}


def bench_plain(root: Path, n_trials: int) -> dict[str, float]:
    import optuna
    from optuna_integration import MLflowCallback

    from cops.config import resolve_config
    from cops.sweep import TrialContext, trivial_objective
    from cops.sweep.cells import cell_id

    uri = f"sqlite:///{root / 'plain-mlflow.db'}"
    _init_mlflow(uri)
    inside = 0.0

    def objective(trial: optuna.Trial) -> float:
        nonlocal inside
        n = trial.suggest_categorical("loss.contrastive.n", VALUES[:n_trials])
        cfg = resolve_config(
            "synthetic", overrides={"network.name": "nlspn", "loss.contrastive.n": n}
        )
        ctx = TrialContext(
            study="plain",
            profile="paper",
            number=trial.number,
            label=f"n={n}",
            cell_id=cell_id(cfg),
            seed=0,
            config=cfg,
            ckpt_dir=root / "plain-runs" / str(trial.number),
        )
        t = time.perf_counter()
        metrics = trivial_objective(ctx)
        inside += time.perf_counter() - t
        return metrics["test/all/rmse"]

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        callback = MLflowCallback(tracking_uri=uri, metric_name="test/all/rmse")
        t0 = time.perf_counter()
        study = optuna.create_study(
            study_name="plain",
            storage=f"sqlite:///{root / 'plain-optuna.db'}",
            sampler=optuna.samplers.GridSampler({"loss.contrastive.n": VALUES[:n_trials]}, seed=0),
        )
        study.optimize(objective, n_trials=n_trials, callbacks=[callback])
        wall = time.perf_counter() - t0
    assert len(study.trials) == n_trials
    return {"wall": wall, "inside": inside, "overhead": (wall - inside) / n_trials}


def _median(runs: list[dict[str, float]]) -> dict[str, float]:
    return {key: statistics.median(r[key] for r in runs) for key in runs[0]}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--rounds", type=int, default=3, help="plain / cops-sweep rounds")
    parser.add_argument("--skip-fit", action="store_true", help="only the trivial objective")
    args = parser.parse_args(argv)
    root = Path(tempfile.mkdtemp(prefix="bench_sweep_"))
    cwd = os.getcwd()
    os.chdir(root)  # the synthetic set and every store land in the scratch folder
    try:
        print(f"machine: {describe()}")
        plains, copses = [], []
        for i in range(args.rounds):
            folder = root / f"round-{i}"
            folder.mkdir()
            _init_mlflow(f"sqlite:///{folder / 'cops-mlflow.db'}")
            plains.append(bench_plain(folder, args.trials))
            copses.append(bench_cops(folder, args.trials, fit=False))
        ratios = [c["overhead"] / p["overhead"] for p, c in zip(plains, copses, strict=True)]
        plain, cops = _median(plains), _median(copses)
        rows = [("plain optimize + MLflowCallback, trivial", plain), ("cops-sweep, trivial", cops)]
        if not args.skip_fit:
            from cops.config import resolve_config
            from cops.data import ensure_synthetic

            cfg = resolve_config("synthetic")
            assert cfg.data.synthesize is not None
            ensure_synthetic(Path(cfg.data.root), cfg.data.synthesize)  # outside the timing
            _init_mlflow(f"sqlite:///{root / 'cops-mlflow.db'}")
            rows.append(
                ("cops-sweep, one training step (fit)", bench_cops(root, args.trials, fit=True))
            )
        print(f"{args.trials} trials, SQLite Optuna + local SQLite MLflow; trivial rows: median")
        print(f"of {args.rounds} rounds")
        print(f"{'variant':42s} {'wall s':>8s} {'inside s':>9s} {'overhead s/trial':>17s}")
        for name, r in rows:
            print(f"{name:42s} {r['wall']:8.2f} {r['inside']:9.2f} {r['overhead']:17.3f}")
        each = ", ".join(f"{r:.2f}" for r in ratios)
        median = statistics.median(ratios)
        print(f"ratio cops-sweep / plain (trivial): median {median:.2f} ({each})")
    finally:
        os.chdir(cwd)
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
