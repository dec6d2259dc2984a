"""Colour-mapped panels of depth maps and images (OpenCV), for people to look at.

Depth maps use one fixed colour scale per panel (near = warm, far = cool) and show "no
measurement" (0) as black, so sparse points and GT holes are visible as such. Sparse inputs are
dilated for display only, so single LiDAR points are visible at small sizes.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

if TYPE_CHECKING:
    from torch import Tensor

    from cops.data.batch import Batch

__all__ = [
    "colorize_depth",
    "colorize_error",
    "depth_colorbar",
    "image_to_uint8",
    "labelled_panel",
    "titled",
    "write_prediction_panel",
]

_FONT = cv2.FONT_HERSHEY_SIMPLEX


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


def depth_colorbar(
    width: int, *, max_depth: float, min_depth: float = 0.0, ticks: int = 5
) -> np.ndarray:
    """(38, width, 3) uint8 BGR: ``colorize_depth``'s scale from ``min_depth`` (left, red) to
    ``max_depth`` (right, blue), with ``ticks`` labelled depths in metres under it."""
    t = np.linspace(0.0, 1.0, width, dtype=np.float32)[None, :]  # (1, W)
    row = cv2.applyColorMap((255.0 * (1.0 - t)).astype(np.uint8), cv2.COLORMAP_TURBO)
    bar = np.repeat(row, 18, axis=0)  # (18, W, 3)
    scale = np.full((20, width, 3), 32, np.uint8)
    for i in range(ticks):
        x = round(i * (width - 1) / max(ticks - 1, 1))
        value = min_depth + (max_depth - min_depth) * i / max(ticks - 1, 1)
        text = f"{value:.0f} m" if i == ticks - 1 else f"{value:.0f}"
        (w, _), _ = cv2.getTextSize(text, _FONT, 0.4, 1)
        left = min(max(x - w // 2, 2), width - w - 2)
        cv2.line(scale, (x, 0), (x, 4), (235, 235, 235), 1)
        cv2.putText(scale, text, (left, 16), _FONT, 0.4, (235, 235, 235), 1)
    return np.concatenate([bar, scale], axis=0)


def _fit(text: str, width: int) -> tuple[str, float]:
    """``text`` and a font scale that fit ``width`` pixels: smaller type down to 0.35, then the
    start cut (a frame name's end is what tells it apart)."""
    size = 0.5
    (w, _), _ = cv2.getTextSize(text, _FONT, size, 1)
    if w > width:
        size = max(0.35, size * width / w)
    while len(text) > 4 and cv2.getTextSize(text, _FONT, size, 1)[0][0] > width:
        text = "..." + text[4:]
    return text, size


def _wrap(text: str, width: int, size: float) -> list[str]:
    """``text`` broken at spaces into lines of at most ``width`` pixels at font ``size``; a
    word longer than a line is broken where it reaches the edge."""
    lines: list[str] = []
    line = ""
    for word in text.split(" "):
        candidate = f"{line} {word}" if line else word
        if cv2.getTextSize(candidate, _FONT, size, 1)[0][0] <= width:
            line = candidate
            continue
        if line:
            lines.append(line)
        line = word
        while len(line) > 1 and cv2.getTextSize(line, _FONT, size, 1)[0][0] > width:
            cut = len(line) - 1
            while cut > 1 and cv2.getTextSize(line[:cut], _FONT, size, 1)[0][0] > width:
                cut -= 1
            lines.append(line[:cut])
            line = line[cut:]
    return [*lines, line] if line else lines or [""]


def titled(panel: np.ndarray, title: str) -> np.ndarray:
    """A (H, W, 3) uint8 panel with a title bar on top (a run's label, for MLflow's image
    view, where panels of several runs sit side by side). A title wider than the panel
    wraps onto more lines: none of it is cut."""
    lines = _wrap(title, panel.shape[1] - 12, 0.6)
    bar = np.full((30 + 22 * (len(lines) - 1), panel.shape[1], 3), 16, np.uint8)
    for i, line in enumerate(lines):
        cv2.putText(bar, line, (6, 21 + 22 * i), _FONT, 0.6, (255, 255, 255), 1)
    return np.concatenate([bar, panel], axis=0)


def labelled_panel(
    tiles: Sequence[np.ndarray],
    labels: Sequence[str],
    *,
    min_width: int = 320,
    colorbar: tuple[float, float] | None = None,
) -> np.ndarray:
    """Stack (H, W, 3) uint8 tiles vertically, each with a caption bar; upscale small tiles.

    ``colorbar=(min_depth, max_depth)`` ends the panel with the depth tiles' colour scale
    (``depth_colorbar``) at the panel's width.
    """
    out = []
    for tile, label in zip(tiles, labels, strict=True):
        h, w = tile.shape[:2]
        scale = max(1, int(np.ceil(min_width / w)))
        if scale > 1:
            tile = cv2.resize(tile, (w * scale, h * scale), interpolation=cv2.INTER_NEAREST)
        bar = np.full((22, tile.shape[1], 3), 32, np.uint8)
        text, size = _fit(label, tile.shape[1] - 12)
        cv2.putText(bar, text, (6, 16), _FONT, size, (235, 235, 235), 1)
        out.extend([bar, tile])
    width = max(t.shape[1] for t in out)
    if colorbar is not None:
        caption = np.full((22, width, 3), 32, np.uint8)
        text = "depth scale (black = no measurement)"
        cv2.putText(caption, text, (6, 16), _FONT, 0.5, (235, 235, 235), 1)
        out += [caption, depth_colorbar(width, min_depth=colorbar[0], max_depth=colorbar[1])]
    padded = [
        np.pad(t, ((0, 0), (0, width - t.shape[1]), (0, 0))) if t.shape[1] < width else t
        for t in out
    ]
    return np.concatenate(padded, axis=0)


def write_prediction_panel(
    path: Path, batch: Batch, pred: Tensor, *, max_depth: float | None
) -> None:
    """image | sparse | prediction | GT | |error| of a batch's first sample, as a PNG, ending
    with the depth tiles' colour scale."""
    image = batch["image"][0].detach().float().cpu().numpy()  # (3, H, W)
    sparse = batch["sparse"][0, 0].detach().float().cpu().numpy()
    gt = batch["gt"][0, 0].detach().float().cpu().numpy()
    p = pred[0, 0].detach().float().cpu().numpy()
    top = float(max_depth or max(gt.max(), p.max(), 1.0))
    valid = gt > 0
    error = abs(p - gt)
    tiles = [
        image_to_uint8(image),
        colorize_depth(sparse, max_depth=top, dilate=1),
        colorize_depth(p, max_depth=top),
        colorize_depth(gt, max_depth=top),
        colorize_error(error, valid=valid, max_error=max(top / 10.0, 1e-3)),
    ]
    mae = float(error[valid].mean()) if valid.any() else float("nan")
    labels = [
        f"image, {batch['condition'][0]}: {batch['frame'][0]}",  # a narrow tile cuts the end
        "sparse LiDAR input",
        "prediction",
        "ground truth (black = none)",
        f"|error| on GT pixels, 0..{top / 10.0:.1f} m (MAE {mae:.2f} m)",
    ]
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), labelled_panel(tiles, labels, colorbar=(0.0, top)))
