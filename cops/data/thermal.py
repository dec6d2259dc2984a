"""Thermal radiometry and the MS2 authors' thermal preprocessing (docs/datasets.md §3).

Raw thermal PNGs hold uint16 radiometric counts of a FLIR A65-like camera. ``celsius_to_raw``
and ``raw_to_celsius`` are the FLIR Planck conversion with the A65 default constants that the
MS2 tools use. The network input chain is::

    raw / 2^14 -> image-wise 1%-99% clip rescaled to [0, 1] -> (x - 0.45) / 0.225 -> 3 channels

in training *and* evaluation (``TensorIWMM`` sits in the authors' eval chain too). Group-wise
clipping and the 30-bin group-wise rearrangement are optional variants; in the authors' code
they only feed an "enhanced" copy used for losses and visualisation, here they may replace the
network input when a config asks for them.

All functions are pure numpy on float32 arrays.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "PLANCK",
    "RGB_NORMS",
    "THERMAL_MEAN",
    "THERMAL_SCALE",
    "THERMAL_STD",
    "celsius_to_raw",
    "groupwise_bounds",
    "groupwise_rearrange",
    "imagewise_clip",
    "normalize_rgb",
    "normalize_thermal",
    "percentile_bounds",
    "raw_to_celsius",
    "rescale",
]

#: FLIR A65 default Planck constants (MS2 ``utils/utils.py``).
PLANCK: dict[str, float] = {"R": 380747.0, "B": 1428.0, "F": 1.0, "O": -88.539}
#: Raw counts are 14-bit: the loaders divide by 2^14.
THERMAL_SCALE = float(2**14)
THERMAL_MEAN, THERMAL_STD = 0.45, 0.225
IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)
#: RGB normalisations (``data.rgb_norm``), mean and std per channel after ``/255``:
#: ``official`` = SupDepth4Thermal's ``custom_transforms.Normalize`` (0.45, 0.225 on every
#: channel, as for thermal); ``imagenet`` = the ImageNet statistics.
RGB_NORMS: dict[str, tuple[np.ndarray, np.ndarray]] = {
    "official": (np.full(3, THERMAL_MEAN, np.float32), np.full(3, THERMAL_STD, np.float32)),
    "imagenet": (IMAGENET_MEAN, IMAGENET_STD),
}


def raw_to_celsius(raw: np.ndarray) -> np.ndarray:
    """degC = B / ln(R / (raw - O) + F) - 273.15, elementwise."""
    r, b, f, o = PLANCK["R"], PLANCK["B"], PLANCK["F"], PLANCK["O"]
    raw = np.asarray(raw, dtype=np.float64)
    return b / np.log(r / np.maximum(raw - o, 1e-6) + f) - 273.15


def celsius_to_raw(celsius: np.ndarray | float) -> np.ndarray:
    """The inverse: raw = R / (exp(B / (degC + 273.15)) - F) + O (about 2852 at 20 degC)."""
    r, b, f, o = PLANCK["R"], PLANCK["B"], PLANCK["F"], PLANCK["O"]
    kelvin = np.asarray(celsius, dtype=np.float64) + 273.15
    return r / (np.exp(b / kelvin) - f) + o


def percentile_bounds(x: np.ndarray, *, lo: float = 0.01, hi: float = 0.99) -> tuple[float, float]:
    """The authors' clip bounds: over the N sorted pixel values, ``tmin`` is the value at index
    ``round(lo * N)`` and ``tmax`` the value at index ``round(hi * N) - 1`` (0-based)."""
    flat = np.asarray(x, dtype=np.float32).ravel()
    n = flat.size
    i_lo = min(max(round(lo * n), 0), n - 1)
    i_hi = min(max(round(hi * n) - 1, 0), n - 1)
    part = np.partition(flat, (i_lo, i_hi))  # O(N): only the two order statistics are needed
    return float(part[i_lo]), float(part[i_hi])


def rescale(x: np.ndarray, tmin: float, tmax: float) -> np.ndarray:
    """Clamp to [tmin, tmax] and map linearly to [0, 1] (all zeros for a flat image)."""
    if tmax <= tmin:
        return np.zeros_like(x, dtype=np.float32)
    return ((np.clip(x, tmin, tmax) - tmin) / (tmax - tmin)).astype(np.float32)


def imagewise_clip(x: np.ndarray) -> np.ndarray:
    """``TensorIWMM``: the image's own 1%/99% bounds, rescaled to [0, 1]."""
    return rescale(x, *percentile_bounds(x))


def groupwise_bounds(images: np.ndarray) -> tuple[float, float]:
    """``TensorGWMM``: each image's 1%/99% bounds, averaged over the group (G, H, W)."""
    bounds = np.array([percentile_bounds(im) for im in images])  # (G, 2)
    return float(bounds[:, 0].mean()), float(bounds[:, 1].mean())


def groupwise_rearrange(image: np.ndarray, group: np.ndarray, *, bins: int = 30) -> np.ndarray:
    """``TensorGWRedist``: a group-wise histogram rearrangement into [0, 1].

    The group's value range is cut into ``bins`` equal bins; each bin is given a share of the
    output range proportional to the fraction of the group's pixels that fall into it, and the
    values inside a bin are mapped linearly into that share. This is a piecewise-linear
    histogram equalisation shared by the whole group (so a temporal sequence keeps consistent
    intensities), our reading of ThermalMonoDepth's temperature-consistent mapping.

    Args:
        image: (H, W) the image to map, in the same units as ``group``.
        group: (G, H', W') the images whose joint histogram defines the mapping.
    """
    g = np.asarray(group, dtype=np.float32).ravel()
    lo, hi = float(g.min()), float(g.max())
    if hi <= lo:
        return np.zeros_like(image, dtype=np.float32)
    hist, edges = np.histogram(g, bins=bins, range=(lo, hi))
    cdf = np.concatenate([[0.0], np.cumsum(hist) / hist.sum()])  # (bins + 1,) output knots
    return np.interp(image, edges, cdf).astype(np.float32)


def normalize_thermal(x01: np.ndarray) -> np.ndarray:
    """(H, W) in [0, 1] -> (3, H, W): ``(x - 0.45) / 0.225`` repeated to three channels."""
    x = (x01.astype(np.float32) - THERMAL_MEAN) / THERMAL_STD
    return np.repeat(x[None], 3, axis=0)


def normalize_rgb(rgb: np.ndarray, *, norm: str = "official") -> np.ndarray:
    """(H, W, 3) RGB in [0, 255] -> (3, H, W): ``/255`` then the mean/std of ``RGB_NORMS[norm]``
    (``official``: 0.45 / 0.225, SupDepth4Thermal's; ``imagenet``)."""
    if norm not in RGB_NORMS:
        raise ValueError(f"unknown RGB normalisation {norm!r}; expected one of {list(RGB_NORMS)}")
    mean, std = RGB_NORMS[norm]
    x = rgb.astype(np.float32) / 255.0
    return ((x - mean) / std).transpose(2, 0, 1).copy()
