"""The Lightning pruning callback inside a real Trainer: reports per epoch, prunes, and the
``TrialPruned`` it raises comes out of ``trainer.fit``."""

from __future__ import annotations

from pathlib import Path

import lightning.pytorch as pl
import optuna
import pytest
import torch
from torch.utils.data import DataLoader, TensorDataset

from cops.config import resolve_config
from cops.sweep import TrialContext
from cops.sweep.pruning import PruningCallback


class _Tiny(pl.LightningModule):
    """Logs ``val/rmse`` = ``offset + 1 / (epoch + 1)`` after each epoch."""

    def __init__(self, offset: float) -> None:
        super().__init__()
        self.offset = offset
        self.w = torch.nn.Parameter(torch.zeros(1))

    def training_step(self, batch: list[torch.Tensor], _: int) -> torch.Tensor:
        return (self.w - batch[0]).pow(2).mean()

    def validation_step(self, batch: list[torch.Tensor], _: int) -> None:
        self.log("val/rmse", self.offset + 1.0 / (self.current_epoch + 1))

    def configure_optimizers(self) -> torch.optim.Optimizer:
        return torch.optim.SGD(self.parameters(), lr=0.1)


def _fit(trial: optuna.Trial, offset: float, tmp_path: Path) -> None:
    ctx = TrialContext(
        study="s",
        profile="paper",
        number=trial.number,
        label="x",
        cell_id="c",
        seed=0,
        config=resolve_config("synthetic"),
        ckpt_dir=tmp_path,
        monitor="val/rmse",
        trial=trial,
    )
    (callback,) = ctx.callbacks()
    assert isinstance(callback, PruningCallback)
    data = DataLoader(TensorDataset(torch.ones(4, 1)), batch_size=2)
    trainer = pl.Trainer(
        max_epochs=4,
        callbacks=[callback],
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        num_sanity_val_steps=1,  # the sanity check must not be reported
        accelerator="cpu",
        default_root_dir=str(tmp_path),
    )
    trainer.fit(_Tiny(offset), train_dataloaders=data, val_dataloaders=data)


def test_pruning_callback_reports_each_epoch_and_prunes(tmp_path: Path) -> None:
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(
        pruner=optuna.pruners.MedianPruner(n_startup_trials=1, n_warmup_steps=1)
    )
    good = study.ask()
    _fit(good, 0.0, tmp_path)
    study.tell(good, 0.25)
    assert study.trials[0].intermediate_values == {0: 1.0, 1: 0.5, 2: pytest.approx(1 / 3), 3: 0.25}

    bad = study.ask()
    with pytest.raises(optuna.TrialPruned, match=r"pruned after epoch 1: val/rmse=10\.5"):
        _fit(bad, 10.0, tmp_path)
    # Epoch 0 was inside the warm-up; epoch 1 was worse than the median, so nothing later ran.
    assert study._storage.get_trial(bad._trial_id).intermediate_values == {0: 11.0, 1: 10.5}
