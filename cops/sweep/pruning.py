"""The Lightning callback that lets Optuna's pruner stop a trial after an epoch.

It reads the monitored metric (``val/rmse`` by default) from ``trainer.callback_metrics`` at
``on_validation_end`` (skipping the sanity check) and reports it through the trial context,
which raises ``optuna.TrialPruned`` when the pruner says so. Lightning then finalizes the
MLflow run as FAILED; the worker corrects it (FINISHED, ``cops.state=PRUNED``). Only the
``lightning.pytorch`` namespace is used: mixing it with ``pytorch_lightning`` callbacks fails.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from lightning.pytorch import Callback, LightningModule, Trainer

if TYPE_CHECKING:
    from cops.sweep.objectives import TrialContext

__all__ = ["PruningCallback"]


class PruningCallback(Callback):
    """Report ``ctx.monitor`` after each validation; raise ``TrialPruned`` when pruned."""

    def __init__(self, ctx: TrialContext) -> None:
        super().__init__()
        self.ctx = ctx

    def on_validation_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        if trainer.sanity_checking or self.ctx.monitor is None:
            return
        value = trainer.callback_metrics.get(self.ctx.monitor)
        if value is None:
            return  # not logged this epoch (e.g. check_val_every_n_epoch > 1)
        self.ctx.report(float(value), trainer.current_epoch)
