"""Reading and writing dataset files, with one-line ``DataError`` messages for bad ones.

Every reader checks what it reads (existence, decodability, dtype, channels, shape) and names
the file and what was expected; ``context`` (e.g. ``"frame _2021.../000011 of split
test_day"``) says why the file was needed. Writers are atomic (a temporary file renamed into
place), so an interrupted run never leaves a half-written file behind.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from cops._util import write_atomic
from cops.errors import DataError

__all__ = [
    "DEPTH_SCALE",
    "decode_depth",
    "encode_depth",
    "read_depth_npy",
    "read_depth_png",
    "read_image",
    "read_list",
    "write_depth_png",
    "write_png",
]

#: MS2 depth PNGs (and the pseudo-depth cache) store uint16 = metres x 256; 0 = no depth.
DEPTH_SCALE = 256.0


def _where(context: str | None) -> str:
    return f" ({context})" if context else ""


def _describe(a: np.ndarray) -> str:
    ch = 1 if a.ndim == 2 else a.shape[2]
    return f"{a.dtype} with {ch} channel{'s' if ch != 1 else ''}"


def _check_shape(
    path: Path, a: np.ndarray, shape: tuple[int, int] | None, context: str | None
) -> None:
    if shape is not None and tuple(a.shape[:2]) != tuple(shape):
        raise DataError(
            f"{path}: expected shape {shape[0]}x{shape[1]} (HxW, the image's), "
            f"got {a.shape[0]}x{a.shape[1]}{_where(context)}"
        )


def _imread(path: Path, context: str | None) -> np.ndarray:
    if not path.is_file():
        raise DataError(f"{path}: missing{_where(context)}")
    data = np.fromfile(str(path), dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise DataError(f"{path}: unreadable PNG (empty or corrupt){_where(context)}")
    return img


def read_image(
    path: Path,
    *,
    modality: str,
    shape: tuple[int, int] | None = None,
    context: str | None = None,
) -> np.ndarray:
    """Read a camera frame: thermal -> (H, W) uint16 raw counts; rgb -> (H, W, 3) uint8 RGB;
    nir -> (H, W) uint8 (MS2's near-infrared camera)."""
    img = _imread(path, context)
    if modality == "nir":
        if img.dtype != np.uint8 or img.ndim != 2:
            raise DataError(
                f"{path}: expected a 1-channel uint8 NIR PNG, got {_describe(img)}{_where(context)}"
            )
    elif modality == "thermal":
        if img.dtype != np.uint16 or img.ndim != 2:
            raise DataError(
                f"{path}: expected a 1-channel uint16 thermal PNG, got {_describe(img)}"
                f"{_where(context)}"
            )
    elif img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise DataError(
            f"{path}: expected a 3-channel uint8 RGB PNG, got {_describe(img)}{_where(context)}"
        )
    else:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    _check_shape(path, img, shape, context)
    return img


def decode_depth(png: np.ndarray) -> np.ndarray:
    """uint16 (metres x 256) -> float32 metres; 0 stays 0 (no depth)."""
    return png.astype(np.float32) / DEPTH_SCALE


def encode_depth(depth: np.ndarray) -> np.ndarray:
    """float metres -> uint16 metres x 256. Non-finite, negative, or beyond 255.99 m -> 0."""
    d = np.asarray(depth, dtype=np.float64)
    ok = np.isfinite(d) & (d > 0) & (d * DEPTH_SCALE <= 65535)
    return np.where(ok, np.round(np.where(ok, d, 0) * DEPTH_SCALE), 0).astype(np.uint16)


def read_depth_png(
    path: Path, *, shape: tuple[int, int] | None = None, context: str | None = None
) -> np.ndarray:
    """Read a uint16 depth PNG (metres x 256) as (H, W) float32 metres."""
    img = _imread(path, context)
    if img.dtype != np.uint16 or img.ndim != 2:
        raise DataError(
            f"{path}: expected a 1-channel uint16 depth PNG (metres x 256), got {_describe(img)}"
            f"{_where(context)}"
        )
    _check_shape(path, img, shape, context)
    return decode_depth(img)


def read_depth_npy(path: Path, *, context: str | None = None) -> np.ndarray:
    """Read a float ``.npy`` depth map in metres as (H, W) float32; non-finite or <= 0 -> 0."""
    if not path.is_file():
        raise DataError(f"{path}: missing{_where(context)}")
    try:
        a = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise DataError(f"{path}: unreadable .npy ({exc}){_where(context)}") from None
    if a.ndim == 3 and a.shape[-1] == 1:
        a = a[..., 0]
    if a.ndim != 2 or not np.issubdtype(a.dtype, np.floating):
        raise DataError(
            f"{path}: expected a 2-D float array of metres, got {a.dtype} {a.shape}"
            f"{_where(context)}"
        )
    a = a.astype(np.float32)
    return np.where(np.isfinite(a) & (a > 0), a, 0.0).astype(np.float32)


def read_list(path: Path, *, context: str | None = None) -> list[str]:
    """The non-empty lines of a split list (MS2 lists end every line with a newline)."""
    if not path.is_file():
        raise DataError(f"{path}: missing{_where(context)}")
    return [line.strip() for line in path.read_text().splitlines() if line.strip()]


def write_png(path: Path, img: np.ndarray, *, atomic: bool = False) -> None:
    """Write uint8/uint16 (H, W) or RGB (H, W, 3) (converted to OpenCV's BGR on disk)."""
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".png", img)
    if not ok:  # pragma: no cover - OpenCV encodes every uint8/uint16 array
        raise DataError(f"{path}: could not encode PNG")
    if atomic:
        write_atomic(path, buf.tobytes())
    else:
        path.parent.mkdir(parents=True, exist_ok=True)
        buf.tofile(str(path))


def write_depth_png(path: Path, depth: np.ndarray, *, atomic: bool = False) -> None:
    """Write float metres as a uint16 PNG (metres x 256)."""
    write_png(path, encode_depth(depth), atomic=atomic)
