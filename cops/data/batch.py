"""The one batch contract shared by datasets, networks, losses and metrics.

A dataset item is a ``Sample``; a collated mini-batch is a ``Batch`` with a leading batch
dimension on every tensor and lists for the string fields. Depths are metres, float32, and a
depth of exactly 0 means "no measurement" everywhere (``valid_mask``).
"""

from __future__ import annotations

from typing import TypedDict

import torch
from torch import Tensor

__all__ = ["CONDITIONS", "Batch", "Sample", "valid_mask"]

#: Every test condition a dataset can report, in table order.
CONDITIONS: tuple[str, ...] = ("day", "night", "rain", "bright", "dark")


class _SampleRequired(TypedDict):
    image: Tensor
    """(3, H, W) float32, normalised network input (thermal repeated to 3 channels, or RGB)."""
    sparse: Tensor
    """(1, H, W) float32 metres: the LiDAR input, 0 = no point."""
    gt: Tensor
    """(1, H, W) float32 metres: semi-dense ground truth, 0 = no measurement."""
    K: Tensor
    """(3, 3) float32 pinhole intrinsics of ``image`` after any crop, resize or flip."""
    condition: str
    """One of ``CONDITIONS``: day, night, rain (MS2); bright, dark (ViViD)."""
    frame: str
    """``<sequence>/<file stem>``: unique within a dataset."""


class Sample(_SampleRequired, total=False):
    pseudo: Tensor
    """(1, H, W) float32 metres: foundation-model pseudo-depth, present when a cache exists."""
    gt_dense: Tensor
    """(1, H, W) float32 metres: the full dense truth; synthetic data only."""
    gt_native: Tensor
    """(1, Hg, Wg) float32 metres: the GT as stored, when that is not the image's resolution
    (ViViD's unresized depth), evaluation splits only; the metrics upsample the prediction to
    it (``cops.metrics.to_gt_resolution``)."""


class _BatchRequired(TypedDict):
    image: Tensor  # (B, 3, H, W)
    sparse: Tensor  # (B, 1, H, W)
    gt: Tensor  # (B, 1, H, W)
    K: Tensor  # (B, 3, 3)
    condition: list[str]
    frame: list[str]


class Batch(_BatchRequired, total=False):
    pseudo: Tensor  # (B, 1, H, W)
    gt_dense: Tensor  # (B, 1, H, W)
    gt_native: Tensor  # (B, 1, Hg, Wg)


def valid_mask(depth: Tensor) -> Tensor:
    """Boolean mask of pixels that hold a measurement (depth > 0, finite)."""
    return (depth > 0) & torch.isfinite(depth)
