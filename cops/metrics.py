"""Depth-completion metrics: RMSE, MAE, iRMSE, iMAE per image, then the mean over images.

Conventions (docs/method.md §9, docs/networks.md §11):

- A pixel is evaluated iff its ground truth is valid (``gt > 0`` and finite, ``valid_mask``) and,
  when ``max_depth`` is given, ``gt <= max_depth`` (MS2 80 m, ViViD 10 m).
- RMSE and MAE are in metres. iRMSE and iMAE compare inverse depths, multiplied by
  ``inverse_scale``: 1000 turns 1/m into 1/km (the MS2 tables), 1.0 keeps 1/m (ViViD).
- Inverse depth of the prediction is guarded as in NLSPN's metric: a predicted depth
  ``<= 1e-4`` m has inverse 0, so a network that outputs zeros does not make iRMSE infinite.
  Predictions are not clamped to ``max_depth`` (as in NLSPN).
- Every metric is computed per image and then averaged over images (the KITTI convention),
  not pooled over pixels. An image with no evaluated pixel has no metric: it is left out of
  the mean (not counted as 0), and ``MetricAccumulator.skipped`` counts it.

The metric names (``METRIC_NAMES``) and whether each is minimised or maximised
(``METRIC_DIRECTIONS``) are vocabulary, in ``cops.schema``, so that the sweeps and the tables
read them without importing torch.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import torch
from torch import Tensor

from cops.data.batch import valid_mask
from cops.schema import METRIC_NAMES

__all__ = ["MetricAccumulator", "depth_metrics", "per_image_metrics", "to_gt_resolution"]

#: Predicted depths at or below this many metres get inverse depth 0 (NLSPN's ``t_valid``).
PRED_INVERSE_MIN = 1e-4


def to_gt_resolution(pred: Tensor, gt: Tensor) -> Tensor:
    """``pred`` (B, 1, H, W) resampled to ``gt``'s (Hg, Wg) with nearest neighbour, as
    SupDepth4Thermal's ``compute_depth_errors`` does before its metrics (docs/datasets.md §6);
    unchanged when the sizes already agree."""
    if pred.shape[-2:] == gt.shape[-2:]:
        return pred
    if pred.dim() != 4:
        raise ValueError(f"expected pred (B, 1, H, W) to resample, got {tuple(pred.shape)}")
    out = torch.nn.functional.interpolate(pred.float(), size=tuple(gt.shape[-2:]), mode="nearest")
    return out.to(pred.dtype)


def per_image_metrics(
    pred: Tensor, gt: Tensor, *, max_depth: float | None = None, inverse_scale: float = 1000.0
) -> tuple[dict[str, Tensor], Tensor]:
    """Each metric of each image, and which images have at least one evaluated pixel.

    Args:
        pred: (B, ...) predicted depth in metres, e.g. (B, 1, H, W).
        gt: ground truth of the same shape, metres, 0 = no measurement.
        max_depth: evaluate only ``gt <= max_depth`` (metres); None = no upper limit.
        inverse_scale: factor applied to inverse depths (1000: 1/km, 1.0: 1/m).

    Returns:
        ``({name: (B,) float32}, has_pixels (B,) bool)``. Rows of images without an evaluated
        pixel are NaN.
    """
    if pred.shape != gt.shape:
        raise ValueError(f"pred has shape {tuple(pred.shape)} but gt has {tuple(gt.shape)}")
    if pred.dim() < 2:
        raise ValueError(f"expected a batch (B, ...) of depth maps, got shape {tuple(pred.shape)}")
    # Metrics are never differentiated; float32 at least, so half-precision predictions from
    # mixed-precision evaluation do not lose the squared errors.
    dtype = torch.promote_types(pred.dtype, torch.float32)
    pred = pred.detach().flatten(1).to(dtype)  # (B, N)
    gt = gt.detach().flatten(1).to(dtype)  # (B, N)
    mask = valid_mask(gt)  # (B, N)
    if max_depth is not None:
        mask &= gt <= max_depth
    count = mask.sum(1).to(dtype)  # (B,) evaluated pixels per image
    zero = pred.new_zeros(())

    err = torch.where(mask, pred - gt, zero)  # (B, N) metres
    safe_gt = torch.where(mask, gt, torch.ones_like(gt))
    safe_pred = torch.where(pred > PRED_INVERSE_MIN, pred, torch.ones_like(pred))
    pred_inv = torch.where(pred > PRED_INVERSE_MIN, 1.0 / safe_pred, zero)
    inv_err = torch.where(mask, (pred_inv - 1.0 / safe_gt) * inverse_scale, zero)

    # count == 0 gives 0/0 = NaN rows, which the image mean then leaves out.
    values = {
        "rmse": (err.square().sum(1) / count).sqrt(),
        "mae": err.abs().sum(1) / count,
        "irmse": (inv_err.square().sum(1) / count).sqrt(),
        "imae": inv_err.abs().sum(1) / count,
    }
    return values, count > 0


def depth_metrics(
    pred: Tensor, gt: Tensor, *, max_depth: float | None = None, inverse_scale: float = 1000.0
) -> dict[str, Tensor]:
    """RMSE, MAE (m) and iRMSE, iMAE (``inverse_scale``/m) of a batch: per image, then the mean.

    Args:
        pred: (B, 1, H, W) predicted depth in metres (any (B, ...) shape works).
        gt: (B, 1, H, W) ground truth in metres, 0 = no measurement.
        max_depth: evaluate only pixels with ``gt <= max_depth`` metres (MS2 80, ViViD 10).
        inverse_scale: 1000 gives iRMSE/iMAE in 1/km (MS2), 1.0 in 1/m (ViViD).

    Returns:
        ``{"rmse", "mae", "irmse", "imae"}``, each a 0-dim float tensor: the mean over the
        images that have at least one evaluated pixel. Images without one are excluded from the
        mean; if no image has one, every value is NaN (there is nothing to measure).
    """
    values, has = per_image_metrics(pred, gt, max_depth=max_depth, inverse_scale=inverse_scale)
    return {name: v[has].mean() for name, v in values.items()}


class MetricAccumulator:
    """Streaming per-image metrics over a dataset: the mean over every image seen.

    ``update`` adds the per-image metrics of a batch; ``compute`` returns their mean over all
    images (an image-count-weighted mean across batches of any size). Accumulators of several
    test conditions pool into one with ``merge`` or ``MetricAccumulator.pool``, which is how a
    table's "Average" row is the mean over all test images of all conditions (docs/method.md
    §9.4). Images without an evaluated pixel are counted in ``skipped``, not in ``count``.

    Example::

        acc = {c: MetricAccumulator(max_depth=80.0) for c in ("day", "night", "rain")}
        ...  # acc[condition].update(pred, gt) for every test batch
        average = MetricAccumulator.pool(acc.values()).compute()["rmse"]
    """

    def __init__(self, *, max_depth: float | None = None, inverse_scale: float = 1000.0) -> None:
        self.max_depth = max_depth
        self.inverse_scale = inverse_scale
        self.reset()

    def reset(self) -> None:
        """Forget every image seen."""
        self.count = 0
        self.skipped = 0
        # Sums of per-image values in Python floats (float64), so a long evaluation does not
        # accumulate float32 rounding.
        self._sums = dict.fromkeys(METRIC_NAMES, 0.0)

    def update(self, pred: Tensor, gt: Tensor) -> None:
        """Add the per-image metrics of a batch: ``pred`` (B, 1, H, W), ``gt`` (B, 1, Hg, Wg)
        in metres; a GT stored at another resolution gets the prediction upsampled to it
        (``to_gt_resolution``)."""
        values, has = per_image_metrics(
            to_gt_resolution(pred, gt),
            gt,
            max_depth=self.max_depth,
            inverse_scale=self.inverse_scale,
        )
        sums = torch.stack([values[name][has].sum() for name in METRIC_NAMES])
        n = int(has.sum())  # one host sync per batch, with the sums below
        for name, s in zip(METRIC_NAMES, sums.tolist(), strict=True):
            self._sums[name] += s
        self.count += n
        self.skipped += has.numel() - n

    def compute(self) -> dict[str, float]:
        """Mean of each metric over every image seen; NaN while ``count`` is 0."""
        if self.count == 0:
            return dict.fromkeys(METRIC_NAMES, math.nan)
        return {name: s / self.count for name, s in self._sums.items()}

    def merge(self, other: MetricAccumulator) -> MetricAccumulator:
        """Add ``other``'s images to this accumulator (in place) and return it."""
        if (other.max_depth, other.inverse_scale) != (self.max_depth, self.inverse_scale):
            raise ValueError(
                "cannot pool metrics computed with different settings: "
                f"max_depth={self.max_depth}, inverse_scale={self.inverse_scale} vs "
                f"max_depth={other.max_depth}, inverse_scale={other.inverse_scale}"
            )
        for name in METRIC_NAMES:
            self._sums[name] += other._sums[name]
        self.count += other.count
        self.skipped += other.skipped
        return self

    @classmethod
    def pool(cls, accumulators: Iterable[MetricAccumulator]) -> MetricAccumulator:
        """A new accumulator holding every image of ``accumulators`` (which are unchanged)."""
        accs = list(accumulators)
        if not accs:
            raise ValueError("pool() needs at least one MetricAccumulator")
        pooled = cls(max_depth=accs[0].max_depth, inverse_scale=accs[0].inverse_scale)
        for acc in accs:
            pooled.merge(acc)
        return pooled

    def __repr__(self) -> str:
        shown = ", ".join(f"{k}={v:.4g}" for k, v in self.compute().items())
        return f"MetricAccumulator(count={self.count}, {shown})"
