"""Colour-mapped panels of depth maps and images (OpenCV), for people to look at.

Depth maps use one fixed colour scale per panel (near = warm, far = cool) and show "no
measurement" (0) as black, so sparse points and GT holes are visible as such. Sparse inputs are
dilated for display only, so single LiDAR points are visible at small sizes.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

__all__ = ["colorize_depth", "colorize_error", "image_to_uint8", "labelled_panel"]


def image_to_uint8(image: np.ndarray) -> np.ndarray:
    """(H, W) or (H, W, C) float image of any range -> (H, W, 3) uint8 BGR, min-max stretched."""
    img = np.asarray(image, dtype=np.float32)
    if img.ndim == 3 and img.shape[0] in (1, 3) and img.shape[-1] not in (1, 3):
        img = np.transpose(img, (1, 2, 0))  # (C, H, W) -> (H, W, C)
    if img.ndim == 3 and img.shape[-1] == 1:
        img = img[..., 0]
    lo, hi = float(np.percentile(img, 1)), float(np.percentile(img, 99))
    img = np.clip((img - lo) / max(hi - lo, 1e-6), 0.0, 1.0)
    out = (255.0 * img).astype(np.uint8)
    if out.ndim == 2:
        return cv2.cvtColor(out, cv2.COLOR_GRAY2BGR)
    return cv2.cvtColor(out, cv2.COLOR_RGB2BGR)


def colorize_depth(
    depth: np.ndarray, *, max_depth: float, min_depth: float = 0.0, dilate: int = 0
) -> np.ndarray:
    """(H, W) metres -> (H, W, 3) uint8 BGR (turbo, near = red); zeros stay black."""
    d = np.asarray(depth, dtype=np.float32)
    valid = d > 0
    if dilate > 0:
        kernel = np.ones((2 * dilate + 1, 2 * dilate + 1), np.uint8)
        # Nearest point wins where dilated points overlap: dilate the inverted depth.
        inv = np.where(valid, max_depth + 1.0 - d, 0.0).astype(np.float32)
        inv = np.asarray(cv2.dilate(inv, kernel), dtype=np.float32)
        valid = inv > 0
        d = np.where(valid, max_depth + 1.0 - inv, 0.0).astype(np.float32)
    t = np.clip((d - min_depth) / max(max_depth - min_depth, 1e-6), 0.0, 1.0)
    colour = cv2.applyColorMap((255.0 * (1.0 - t)).astype(np.uint8), cv2.COLORMAP_TURBO)
    colour[~valid] = 0
    return colour


def colorize_error(error: np.ndarray, *, valid: np.ndarray, max_error: float) -> np.ndarray:
    """(H, W) absolute error in metres -> (H, W, 3) uint8 BGR (inferno); invalid pixels black."""
    t = np.clip(np.asarray(error, dtype=np.float32) / max(max_error, 1e-6), 0.0, 1.0)
    colour = cv2.applyColorMap((255.0 * t).astype(np.uint8), cv2.COLORMAP_INFERNO)
    colour[~valid] = 0
    return colour


def labelled_panel(
    tiles: Sequence[np.ndarray], labels: Sequence[str], *, min_width: int = 320
) -> np.ndarray:
    """Stack (H, W, 3) uint8 tiles vertically, each with a caption bar; upscale small tiles."""
    out = []
    for tile, label in zip(tiles, labels, strict=True):
        h, w = tile.shape[:2]
        scale = max(1, int(np.ceil(min_width / w)))
        if scale > 1:
            tile = cv2.resize(tile, (w * scale, h * scale), interpolation=cv2.INTER_NEAREST)
        bar = np.full((22, tile.shape[1], 3), 32, np.uint8)
        cv2.putText(bar, label, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (235, 235, 235), 1)
        out.extend([bar, tile])
    width = max(t.shape[1] for t in out)
    padded = [
        np.pad(t, ((0, 0), (0, width - t.shape[1]), (0, 0))) if t.shape[1] < width else t
        for t in out
    ]
    return np.concatenate(padded, axis=0)
