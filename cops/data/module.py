"""``CopsDataModule``: a ``DataConfig`` turned into Lightning train/val/test loaders.

::

    dm = CopsDataModule(cfg.data, seed=cfg.seed)
    dm.has_pseudo            # a complete pseudo-depth cache was found
    dm.test_conditions       # ["day", "night", "rain"]: one per test loader, same order
    trainer.fit(model, datamodule=dm); trainer.test(model, datamodule=dm)

With ``cfg.synthesize`` set, the synthetic set is written into ``cfg.root`` on first use
(safely, when several processes start at once). The pseudo-depth cache is
``cfg.pseudo_dir`` or ``<root>/pseudo_depth/<pseudo_model>``; a training run only reads it.
"""

from __future__ import annotations

from pathlib import Path

import torch
from lightning.pytorch import LightningDataModule
from torch.utils.data import DataLoader

from cops.config import DataConfig
from cops.data.base import DepthDataset
from cops.data.registry import DATASET_INFO, build_dataset
from cops.data.synth import ensure_synthetic
from cops.errors import ConfigError, DataError

__all__ = ["CopsDataModule"]


class CopsDataModule(LightningDataModule):
    """Loaders for one dataset described by a ``DataConfig``.

    Args:
        cfg: the ``data`` section of a ``TrainConfig``.
        seed: seeds the training shuffle and evaluation-time randomness.

    Attributes:
        test_splits: the test splits served, in table order.
        test_conditions: their condition names (``test/<condition>/<metric>``), same order.
    """

    def __init__(self, cfg: DataConfig, *, seed: int = 0) -> None:
        super().__init__()
        self.cfg = cfg
        self.seed = seed
        self.info = DATASET_INFO[cfg.dataset]
        if cfg.synthesize is not None and cfg.synthesize.preset != cfg.dataset:
            raise ConfigError(
                f"{cfg.synthesize.preset!r} does not match data.dataset {cfg.dataset!r}",
                field="data.synthesize.preset",
            )
        valid = self.info.test_split_names
        splits = tuple(cfg.test_splits) if cfg.test_splits is not None else valid
        bad = [s for s in splits if s not in valid]
        if bad or not splits:
            raise ConfigError(
                f"{bad or 'empty'}; expected some of {list(valid)}",
                field="data.test_splits",
            )
        self.test_splits: list[str] = list(splits)
        self.test_conditions: list[str] = [self.info.condition(s) for s in self.test_splits]
        self._datasets: dict[str, DepthDataset] = {}
        self._has_pseudo: bool | None = None

    # ----- facts --------------------------------------------------------------------------

    @property
    def max_depth(self) -> float:
        """Evaluation range in metres: ``cfg.max_depth`` or the dataset's (MS2 80, ViViD 10)."""
        return float(self.cfg.max_depth or self.info.max_depth)

    @property
    def inverse_scale(self) -> float:
        """1/m -> the tables' inverse-depth unit (MS2 1000 = 1/km, ViViD 1)."""
        return self.info.inverse_scale

    @property
    def pseudo_dir(self) -> Path:
        """The pseudo-depth cache folder this module reads (it may not exist)."""
        if self.cfg.pseudo_dir is not None:
            return Path(self.cfg.pseudo_dir)
        return Path(self.cfg.root) / "pseudo_depth" / self.cfg.pseudo_model

    @property
    def has_pseudo(self) -> bool:
        """True when a pseudo-depth cache covers every frame served; then every sample has
        a ``pseudo`` key. False when there is no cache folder at all."""
        if self._has_pseudo is None:
            self._build()
        assert self._has_pseudo is not None
        return self._has_pseudo

    # ----- Lightning hooks ----------------------------------------------------------------

    def prepare_data(self) -> None:
        if self.cfg.synthesize is not None:
            ensure_synthetic(self.cfg.root, self.cfg.synthesize)

    def setup(self, stage: str | None = None) -> None:
        self._build()

    def train_dataloader(self) -> DataLoader:
        ds = self._split("train")
        g = torch.Generator().manual_seed(self.seed)
        return self._loader(ds, batch_size=self.cfg.batch_size, shuffle=True, generator=g)

    def val_dataloader(self) -> DataLoader:
        return self._loader(self._split("val"), batch_size=self.cfg.eval_batch_size)

    def test_dataloader(self) -> list[DataLoader]:
        """One loader per test split, in ``test_splits`` / ``test_conditions`` order."""
        return [
            self._loader(self._split(s), batch_size=self.cfg.eval_batch_size)
            for s in self.test_splits
        ]

    def dataset(self, split: str) -> DepthDataset:
        """The dataset of ``split`` (train, val or one of ``test_splits``)."""
        return self._split(split)

    # ----- internals ----------------------------------------------------------------------

    def _build(self) -> None:
        if self._datasets:
            return
        self.prepare_data()  # idempotent; needed when setup runs without prepare_data
        cfg = self.cfg
        cache = self.pseudo_dir if self.pseudo_dir.is_dir() else None
        for split in ("train", "val", *self.test_splits):
            self._datasets[split] = build_dataset(
                cfg.dataset,
                root=cfg.root,
                split=split,
                modality=cfg.modality,
                sample_step=cfg.sample_step,
                crop=cfg.crop,
                augment=cfg.augment,
                pseudo_dir=cache,
                seed=self.seed,
                thermal_clip=cfg.thermal_clip,
                thermal_rearrange=cfg.thermal_rearrange,
                rgb_norm=cfg.rgb_norm,
                eval_resolution=cfg.eval_resolution,
            )
        if cache is not None:
            missing = [p for ds in self._datasets.values() for p in ds.missing_pseudo()]
            if missing:
                total = sum(len(ds) for ds in self._datasets.values())
                raise DataError(
                    f"{cache}: pseudo-depth cache is incomplete ({len(missing)} of {total} "
                    f"samples missing, e.g. {missing[0]}); finish it with `cops-sweep "
                    f"pseudo-depth {cfg.root} --dataset {cfg.dataset} --model DIR`"
                )
        self._has_pseudo = cache is not None

    def _split(self, split: str) -> DepthDataset:
        self._build()
        if split not in self._datasets:
            raise ConfigError(
                f"split {split!r} is not served; expected one of {list(self._datasets)}"
            )
        return self._datasets[split]

    def _loader(
        self,
        ds: DepthDataset,
        *,
        batch_size: int,
        shuffle: bool = False,
        generator: torch.Generator | None = None,
    ) -> DataLoader:
        workers = self.cfg.num_workers
        return DataLoader(
            ds,
            batch_size=batch_size,
            shuffle=shuffle,
            num_workers=workers,
            persistent_workers=workers > 0,
            # Page-locked batches let the host-to-device copy overlap the step on a GPU.
            pin_memory=torch.cuda.is_available(),
            generator=generator,
            drop_last=False,
        )
