"""Datasets (MS2, ViViD, and a synthetic all-day set written in their layouts).

Build a split with ``build_dataset("ms2", root=..., split="test_night")``; its items follow
``Sample`` (``cops.data.batch``). ``DATASET_INFO`` says, per dataset, which test splits exist
(in table order, with their condition), the evaluation range and the inverse-depth unit.
``CopsDataModule`` (``cops.data.module``) wires it all to Lightning from a ``DataConfig``.

- ``batch``: the one batch contract (``Sample``, ``Batch``, ``valid_mask``);
- ``registry``: ``DATASETS``, ``DATASET_INFO``, ``build_dataset``;
- ``ms2`` / ``vivid``: the loaders of the real layouts; ``base``: what they share;
- ``synth`` (with ``scenes``, ``sensors``, ``thermal``): the synthetic set;
- ``layout``: the real releases' layout manifests and ``check_layout`` (``data check --strict``);
- ``tasks``: MS2 stereo pairs and odometry snippets, readers of every camera (thr, rgb, nir);
- ``io``, ``transforms``, ``pseudo``, ``check``, ``show``, ``module``.

This file only re-exports, and lazily: the loaders import OpenCV and the synthetic renderer,
and ``cops.losses`` or ``cops.metrics`` importing ``cops.data.batch`` must not load them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from cops.data.base import DepthDataset, FrameRef
    from cops.data.batch import Batch, Sample, valid_mask
    from cops.data.ms2 import MS2_STEPS, MS2Dataset
    from cops.data.registry import DATASET_INFO, DATASETS, DatasetInfo, build_dataset
    from cops.data.synth import ensure_synthetic, write_synthetic
    from cops.data.vivid import VIVID_SEQUENCES, ViViDDataset

__all__ = [
    "DATASETS",
    "DATASET_INFO",
    "MS2_STEPS",
    "VIVID_SEQUENCES",
    "Batch",
    "DatasetInfo",
    "DepthDataset",
    "FrameRef",
    "MS2Dataset",
    "Sample",
    "ViViDDataset",
    "build_dataset",
    "ensure_synthetic",
    "valid_mask",
    "write_synthetic",
]


def __getattr__(name: str) -> Any:
    # deferred: each name loads its own submodule on first use (OpenCV, the renderer).
    if name in ("DepthDataset", "FrameRef"):
        from cops.data import base

        return getattr(base, name)
    if name in ("Batch", "Sample", "valid_mask"):
        from cops.data import batch

        return getattr(batch, name)
    if name in ("MS2_STEPS", "MS2Dataset"):
        from cops.data import ms2

        return getattr(ms2, name)
    if name in ("DATASETS", "DATASET_INFO", "DatasetInfo", "build_dataset"):
        from cops.data import registry

        return getattr(registry, name)
    if name in ("ensure_synthetic", "write_synthetic"):
        from cops.data import synth

        return getattr(synth, name)
    if name in ("VIVID_SEQUENCES", "ViViDDataset"):
        from cops.data import vivid

        return getattr(vivid, name)
    raise AttributeError(f"module 'cops.data' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *__all__])
