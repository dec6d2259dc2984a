"""What a trial runs: a function ``(TrialContext) -> dict[str, float]`` of final metrics.

``fit_objective`` (the default) trains through ``cops.train.fit``. ``trivial_objective``
stands in for it where the point is orchestration (tests, the overhead benchmark, load tests
of many trials): no data and no network, metrics derived from the config, and the same
checkpoint contract (``last.ckpt`` each epoch in ``ctx.ckpt_dir``, resumed on a retry).

Objectives are picked by name from ``OBJECTIVES`` on the command line (``--objective``),
never from a spec, and Python callers pass any function.
"""

from __future__ import annotations

import hashlib
import os
import time
from argparse import Namespace
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cops.config import TrainConfig

if TYPE_CHECKING:
    import optuna
    from lightning.pytorch import Callback
    from lightning.pytorch.loggers import MLFlowLogger

__all__ = [
    "OBJECTIVES",
    "Objective",
    "TrialContext",
    "fit_objective",
    "read_checkpoint_epoch",
    "trivial_objective",
]


@dataclass
class TrialContext:
    """Everything one trial needs, built by the worker.

    Attributes:
        study: the study name, ``<spec>@<profile>``.
        profile: the profile name.
        number: the Optuna trial number.
        label: the cell's row label.
        cell_id: the cell's hash (resolved config without the seed).
        seed: the trial's seed (``config.seed``).
        config: the trial's fully resolved TrainConfig.
        ckpt_dir: the trial's checkpoint folder, keyed by study, cell and seed (never by trial
            number), so that a retried trial resumes where the killed one stopped.
        run_id: the trial's MLflow child run (None without tracking).
        tracking_uri: the MLflow tracking URI, passed to loggers explicitly.
        resume_epoch: the epoch the trial resumes at (None for a fresh start).
        monitor: the per-epoch metric the pruner judges (None: no pruning).
        options: objective options from the command line (``trivial``: ``seconds``).
        logged: the metric keys the objective logged to the run itself (``logger()`` adds
            them); the worker logs the rest of the returned metrics when the trial ends.
    """

    study: str
    profile: str
    number: int
    label: str
    cell_id: str
    seed: int
    config: TrainConfig
    ckpt_dir: Path
    run_id: str | None = None
    tracking_uri: str | None = None
    resume_epoch: int | None = None
    monitor: str | None = None
    options: Mapping[str, Any] = field(default_factory=dict)
    trial: optuna.Trial | None = field(default=None, repr=False)
    logged: set[str] = field(default_factory=set, repr=False)
    _reported: set[int] = field(default_factory=set, repr=False)

    def report(self, value: float, step: int) -> None:
        """Report the monitored metric after epoch ``step``; raise ``TrialPruned`` if told to."""
        import optuna

        if self.trial is None or self.monitor is None or step in self._reported:
            return  # e.g. several validations in one epoch: the first one is judged
        self._reported.add(step)
        self.trial.report(float(value), step)
        if self.trial.should_prune():
            raise optuna.TrialPruned(f"pruned after epoch {step}: {self.monitor}={value:.4g}")

    def logger(self) -> MLFlowLogger | None:
        """A Lightning ``MLFlowLogger`` bound to this trial's run (explicit URI), or None."""
        if self.run_id is None or self.tracking_uri is None:
            return None
        from lightning.pytorch.loggers import MLFlowLogger

        logged = self.logged
        epoch_steps: set[int | None] = set()  # the steps this run's `epoch` was logged at

        class TrialLogger(MLFlowLogger):
            """Lightning's MLflow logger without its params: the tracker logs the flattened
            config once as params (``loss.contrastive.n``); Lightning's second copy of the
            checkpoint's hyper-parameters (``config/loss/contrastive/n``) listed every key
            twice in MLflow's UI.

            Test metrics are logged at step 0: they are one value per run, and MLflow's
            charts draw a metric logged only at step 0 as a bar per run (at the last
            training step it would be a lone dot on a line chart).

            Lightning adds ``epoch`` to every call (training steps, then validation at the
            same step), and once more with the test metrics, where it has already moved on
            past the last epoch: ``epoch`` is logged once per step, never with test
            metrics."""

            def log_hyperparams(self, params: dict[str, Any] | Namespace) -> None:
                return None

            def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
                rest = dict(metrics)
                epoch = rest.pop("epoch", None)
                test = {k: rest.pop(k) for k in list(rest) if k.startswith("test/")}
                if epoch is not None and not test and step not in epoch_steps:
                    rest["epoch"] = epoch
                    epoch_steps.add(step)
                if test:
                    super().log_metrics(test, 0)
                if rest:
                    super().log_metrics(rest, step)
                logged.update(test, rest)  # once written: a failed write is logged at the end

        return TrialLogger(run_id=self.run_id, tracking_uri=self.tracking_uri)

    def callbacks(self) -> list[Callback]:
        """The Lightning callbacks the sweep adds to training (the pruning callback)."""
        if self.trial is None or self.monitor is None:
            return []
        # deferred: the callback subclasses Lightning's, which imports torch.
        from cops.sweep.pruning import PruningCallback

        return [PruningCallback(self)]


Objective = Callable[[TrialContext], Mapping[str, float]]


def fit_objective(ctx: TrialContext) -> Mapping[str, float]:
    """Train ``ctx.config`` with ``cops.train.fit``; resumes from ``ctx.ckpt_dir/last.ckpt``."""
    # deferred: torch and Lightning load in the worker that trains, not in the coordinator.
    from cops.train import fit

    metrics: Mapping[str, float] = fit(
        ctx.config, callbacks=ctx.callbacks(), logger=ctx.logger(), ckpt_dir=ctx.ckpt_dir
    )
    return metrics


_CONDITIONS = {"ms2": ("day", "night", "rain"), "vivid": ("bright", "dark")}


def read_checkpoint_epoch(path: Path) -> int | None:
    """The epoch stored in a Lightning checkpoint (``weights_only`` load), or None."""
    if not path.is_file():
        return None
    import torch

    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
    except Exception:  # a truncated file from a kill mid-write: start over
        return None
    epoch = ckpt.get("epoch") if isinstance(ckpt, dict) else None
    return int(epoch) if isinstance(epoch, int) else None


def trivial_objective(ctx: TrialContext) -> dict[str, float]:
    """A stand-in for training, for orchestration tests and benchmarks.

    Runs ``trainer.max_epochs`` "epochs" of ``options["seconds"] / max_epochs`` each (default
    0), reports ``val/<metric>`` after each for pruning, writes ``last.ckpt`` (``{"epoch":
    e}``, like Lightning's) and ``config.yaml`` into ``ctx.ckpt_dir``, and resumes after the
    last finished epoch. Returns the keys ``fit`` returns (``val/*``, ``test/<condition>/*``,
    ``test/all/*``), deterministic in the cell and seed; ``resumed_from`` is the first epoch
    this call ran.
    """
    import torch
    import yaml

    cfg = ctx.config
    epochs = cfg.trainer.max_epochs
    per_epoch = float(ctx.options.get("seconds", 0.0)) / epochs
    ctx.ckpt_dir.mkdir(parents=True, exist_ok=True)
    (ctx.ckpt_dir / "config.yaml").write_text(yaml.safe_dump(cfg.model_dump(mode="json")))
    last = ctx.ckpt_dir / "last.ckpt"
    done = read_checkpoint_epoch(last)
    start = 0 if done is None else done + 1
    digest = hashlib.sha256(f"{ctx.cell_id}:{ctx.seed}".encode()).digest()
    score = 1.0 + int.from_bytes(digest[:4], "big") / 2**32  # in [1, 2)

    def at(epoch: int) -> float:
        return score * (1.0 + 1.0 / (epoch + 1))

    for epoch in range(start, epochs):
        if per_epoch:
            time.sleep(per_epoch)
        tmp = last.with_suffix(".tmp")
        torch.save({"epoch": epoch, "global_step": epoch + 1}, tmp)
        os.replace(tmp, last)  # atomic: a kill never leaves half a checkpoint
        ctx.report(at(epoch), epoch)
    rmse = at(epochs - 1)
    conditions = _CONDITIONS.get(cfg.data.dataset, ("all",))
    out: dict[str, float] = {"resumed_from": float(start)}
    per_image = []
    for i, cond in enumerate(conditions):
        r = rmse * (1.0 + 0.1 * i)
        per_image.append(r)
        out.update(_metric_set(f"test/{cond}", r))
    out.update(_metric_set("test/all", sum(per_image) / len(per_image)))
    out.update(_metric_set("val", rmse))
    return out


def _metric_set(prefix: str, rmse: float) -> dict[str, float]:
    return {
        f"{prefix}/rmse": rmse,
        f"{prefix}/mae": 0.55 * rmse,
        f"{prefix}/irmse": 3.0 * rmse,
        f"{prefix}/imae": 1.8 * rmse,
    }


#: Objectives selectable by name from the command line (``--objective``).
OBJECTIVES: dict[str, Objective] = {
    "fit": fit_objective,
    "trivial": trivial_objective,
}
