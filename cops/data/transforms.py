"""Geometric and photometric augmentation that keeps an image and its depth maps registered.

A ``Frame`` is one camera frame before normalisation: the image in sensor units (thermal raw
counts, or RGB in [0, 255]), its depth maps in metres (0 = none) and its intrinsics ``K``.
Every geometric op moves all of them together and updates ``K``:

- the image is resampled bilinearly;
- dense and semi-dense depth maps (GT, dense GT, pseudo-depth) are resampled with nearest
  neighbour, so a value is always a real measurement and is never interpolated across a hole;
- point maps (the sparse LiDAR input) are forward-mapped point by point, so points stay single
  points (the nearest one wins where two land on one pixel).

Pixel centres are at integer coordinates, as in ``K``. Randomness comes from ``torch``
(optionally a ``torch.Generator``) so that Lightning's worker seeding makes it reproducible.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np
import torch

from cops.data.thermal import THERMAL_SCALE

__all__ = [
    "ZOOM_RANGE",
    "AugmentParams",
    "Frame",
    "crop",
    "draw_params",
    "hflip",
    "jitter",
    "random_augment",
    "random_crop",
    "zoom",
]

#: Random centre crop-and-resize scale (the authors' RandomScaleCenterCrop).
ZOOM_RANGE = (1.0, 1.15)
#: Brightness delta and contrast factor ranges: thermal in raw counts (32 x 10), RGB in 0..255.
_JITTER = {"thermal": (320.0, (0.5, 1.5)), "rgb": (32.0, (0.5, 1.5))}


@dataclass
class Frame:
    """One frame in sensor units.

    Attributes:
        image: (H, W) float32 thermal raw counts, or (H, W, 3) float32 RGB in [0, 255].
        depths: name -> (H, W) float32 metres, 0 = no measurement.
        K: (3, 3) float64 intrinsics of ``image``.
        points: names in ``depths`` that are point sets (forward-mapped, never resampled).
    """

    image: np.ndarray
    depths: dict[str, np.ndarray]
    K: np.ndarray
    points: frozenset[str] = field(default_factory=lambda: frozenset({"sparse"}))

    @property
    def size(self) -> tuple[int, int]:
        return int(self.image.shape[0]), int(self.image.shape[1])


def crop(frame: Frame, *, top: int, left: int, height: int, width: int) -> Frame:
    """The window ``[top, top + height) x [left, left + width)``; K's principal point moves."""
    sl = (slice(top, top + height), slice(left, left + width))
    K = frame.K.copy()
    K[0, 2] -= left
    K[1, 2] -= top
    return replace(
        frame,
        image=np.ascontiguousarray(frame.image[sl]),
        depths={k: np.ascontiguousarray(v[sl]) for k, v in frame.depths.items()},
        K=K,
    )


def _forward_points(depth: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Map each nonzero pixel of ``depth`` through the 2x3 affine ``M``; nearest wins ties."""
    h, w = depth.shape
    ys, xs = np.nonzero(depth > 0)
    vals = depth[ys, xs]
    u = np.round(M[0, 0] * xs + M[0, 1] * ys + M[0, 2]).astype(np.int64)
    v = np.round(M[1, 0] * xs + M[1, 1] * ys + M[1, 2]).astype(np.int64)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    u, v, vals = u[inside], v[inside], vals[inside]
    order = np.argsort(-vals, kind="stable")  # far first: the nearest point is written last
    out = np.zeros_like(depth)
    out[v[order], u[order]] = vals[order]
    return out


def zoom(frame: Frame, scale: float) -> Frame:
    """Centre crop-and-resize by ``scale`` >= 1: the output keeps the size and shows the
    central 1/scale of the view, magnified. ``u' = s u + (1 - s) c`` with ``c`` the centre."""
    h, w = frame.size
    cu, cv_ = (w - 1) / 2.0, (h - 1) / 2.0
    M = np.array([[scale, 0.0, (1 - scale) * cu], [0.0, scale, (1 - scale) * cv_]])
    image = cv2.warpAffine(
        frame.image, M, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )
    depths = {}
    for name, d in frame.depths.items():
        if name in frame.points:
            depths[name] = _forward_points(d, M)
        else:
            depths[name] = cv2.warpAffine(
                d, M, (w, h), flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0
            )
    K = frame.K.copy()
    K[0, 0] *= scale
    K[1, 1] *= scale
    K[0, 2] = scale * K[0, 2] + (1 - scale) * cu
    K[1, 2] = scale * K[1, 2] + (1 - scale) * cv_
    return replace(frame, image=image, depths=depths, K=K)


def hflip(frame: Frame) -> Frame:
    """Mirror left-right: ``u' = W - 1 - u``. The result is the view of the mirrored world
    (x -> -x), for which K keeps fx > 0 and gets the mirrored principal point."""
    w = frame.size[1]
    K = frame.K.copy()
    K[0, 2] = (w - 1) - K[0, 2]
    return replace(
        frame,
        image=np.ascontiguousarray(frame.image[:, ::-1]),
        depths={k: np.ascontiguousarray(v[:, ::-1]) for k, v in frame.depths.items()},
        K=K,
    )


def jitter(image: np.ndarray, *, modality: str, brightness: float, contrast: float) -> np.ndarray:
    """Contrast about the image mean, then a brightness shift, clipped to the sensor range
    (thermal ``[0, 2^14]`` raw counts, RGB ``[0, 255]``)."""
    top = THERMAL_SCALE if modality == "thermal" else 255.0
    mean = float(image.mean())
    return np.clip((image - mean) * contrast + mean + brightness, 0.0, top).astype(np.float32)


def _uniform(lo: float, hi: float, generator: torch.Generator | None) -> float:
    return lo + (hi - lo) * float(torch.rand((), generator=generator))


def random_crop(
    frame: Frame, size: tuple[int, int], *, generator: torch.Generator | None = None
) -> Frame:
    """A uniformly placed ``size`` (H, W) window; a dimension larger than the image is kept
    whole (so a 256x640 crop of a 256x320 ViViD frame keeps the full frame)."""
    h, w = frame.size
    ch, cw = min(size[0], h), min(size[1], w)
    top = int(torch.randint(0, h - ch + 1, (), generator=generator))
    left = int(torch.randint(0, w - cw + 1, (), generator=generator))
    return crop(frame, top=top, left=left, height=ch, width=cw)


@dataclass(frozen=True)
class AugmentParams:
    """One draw of the training augmentation."""

    scale: float
    flip: bool
    brightness: float
    contrast: float


def draw_params(modality: str, *, generator: torch.Generator | None = None) -> AugmentParams:
    delta, (c_lo, c_hi) = _JITTER[modality]
    return AugmentParams(
        scale=_uniform(*ZOOM_RANGE, generator),
        flip=bool(torch.rand((), generator=generator) < 0.5),
        brightness=_uniform(-delta, delta, generator),
        contrast=_uniform(c_lo, c_hi, generator),
    )


def random_augment(
    frame: Frame, *, modality: str, generator: torch.Generator | None = None
) -> tuple[Frame, AugmentParams]:
    """Zoom in [1, 1.15], flip with p = 0.5, brightness/contrast jitter (the image only).

    Returns the frame and the parameters drawn (so a group of images can get the same jitter).
    """
    p = draw_params(modality, generator=generator)
    frame = zoom(frame, p.scale)
    if p.flip:
        frame = hflip(frame)
    image = jitter(frame.image, modality=modality, brightness=p.brightness, contrast=p.contrast)
    return replace(frame, image=image), p
