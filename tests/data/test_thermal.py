"""Thermal radiometry and the input chain against their definitions (docs/datasets.md §3)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from cops.data import build_dataset
from cops.data.thermal import (
    celsius_to_raw,
    groupwise_bounds,
    groupwise_rearrange,
    imagewise_clip,
    normalize_rgb,
    normalize_thermal,
    percentile_bounds,
    raw_to_celsius,
)


def test_planck_conversion_matches_the_documented_counts() -> None:
    for celsius, raw in ((0.0, 1965), (20.0, 2852), (40.0, 3937)):
        assert float(celsius_to_raw(celsius)) == pytest.approx(raw, abs=2)
    t = np.linspace(-40, 120, 50)
    np.testing.assert_allclose(raw_to_celsius(celsius_to_raw(t)), t, atol=1e-9)


@pytest.mark.parametrize("n", [7, 50, 150, 1000, 10_240])
def test_percentile_bounds_follow_the_index_definition(n: int) -> None:
    x = np.random.default_rng(n).normal(3000, 200, n).astype(np.float32)
    s = np.sort(x)
    lo, hi = percentile_bounds(x)
    assert lo == s[round(0.01 * n)]
    assert hi == s[round(0.99 * n) - 1]


def test_imagewise_clip_clamps_and_rescales() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(0.2, 0.01, (64, 160)).astype(np.float32)
    x[0, :5] = 5.0  # hot outliers beyond the 99th percentile
    s = np.sort(x.ravel())
    lo, hi = s[round(0.01 * x.size)], s[round(0.99 * x.size) - 1]
    y = imagewise_clip(x)
    np.testing.assert_allclose(y, (np.clip(x, lo, hi) - lo) / (hi - lo), rtol=1e-6, atol=1e-7)
    assert y.min() == 0.0 and y.max() == 1.0
    assert (y[0, :5] == 1.0).all()
    assert imagewise_clip(np.full((4, 4), 7.0, np.float32)).max() == 0.0  # flat: no NaN


def test_groupwise_bounds_average_the_images_bounds() -> None:
    rng = np.random.default_rng(1)
    group = rng.normal(0.3, 0.05, (5, 32, 40)).astype(np.float32)
    per_image = np.array([percentile_bounds(g) for g in group])
    assert groupwise_bounds(group) == pytest.approx(tuple(per_image.mean(0)))


def test_groupwise_rearrange_equalises_the_histogram() -> None:
    rng = np.random.default_rng(2)
    image = rng.gamma(2.0, 1.0, (64, 64)).astype(np.float32)  # skewed
    out = groupwise_rearrange(image, image[None], bins=30)
    assert out.min() >= 0 and out.max() <= 1
    order = np.argsort(image.ravel())
    assert (np.diff(out.ravel()[order]) >= -1e-6).all()  # monotone in the input
    # Piecewise-linear equalisation with 30 bins: output quantiles track the input ranks.
    for q in (0.1, 0.25, 0.5, 0.75, 0.9):
        assert float((out < q).mean()) == pytest.approx(q, abs=1.5 / 30)


def test_normalisation() -> None:
    x = normalize_thermal(np.full((2, 3), 0.45, np.float32))
    assert x.shape == (3, 2, 3) and np.allclose(x, 0.0)
    assert np.allclose(normalize_thermal(np.ones((1, 1), np.float32)), (1 - 0.45) / 0.225)
    rgb = np.broadcast_to(np.array([0.485, 0.456, 0.406]) * 255, (2, 3, 3)).astype(np.float32)
    y = normalize_rgb(rgb, norm="imagenet")
    assert y.shape == (3, 2, 3) and np.allclose(y, 0.0, atol=1e-6)
    grey = np.full((2, 3, 3), 0.45 * 255, np.float32)  # the official default: 0.45 / 0.225
    assert np.allclose(normalize_rgb(grey), 0.0, atol=1e-6)
    assert np.allclose(normalize_rgb(np.full((1, 1, 3), 255.0)), (1 - 0.45) / 0.225)
    with pytest.raises(ValueError, match="unknown RGB normalisation"):
        normalize_rgb(grey, norm="coco")


def test_dataset_image_is_the_documented_chain(ms2_root: Path) -> None:
    ds = build_dataset("ms2", root=ms2_root, split="test_day", sample_step=1)
    item = ds[0]
    raw = cv2.imread(str(ds.image_path(ds.refs[0])), cv2.IMREAD_UNCHANGED)
    expected = normalize_thermal(imagewise_clip(raw.astype(np.float32) / 2**14))
    np.testing.assert_allclose(item["image"].numpy(), expected, rtol=1e-6, atol=1e-6)


def test_group_options_use_the_neighbouring_frames(ms2_root: Path) -> None:
    kw = {"root": ms2_root, "split": "train", "sample_step": 1}
    ds = build_dataset("ms2", **kw, thermal_clip="group")
    i = 3
    ref = ds.refs[i]
    stems = ds.sequences[ref.sequence]
    k = stems.index(ref.stem)
    neighbours = [
        cv2.imread(str(ds.image_path(type(ref)(ref.sequence, s, ref.condition))), -1)
        for s in stems[max(0, k - 2) : k + 3]
    ]
    group = np.stack(neighbours).astype(np.float32) / 2**14
    lo, hi = groupwise_bounds(group)
    raw = cv2.imread(str(ds.image_path(ref)), -1).astype(np.float32) / 2**14
    expected = normalize_thermal(np.clip((raw - lo) / (hi - lo), 0, 1))
    np.testing.assert_allclose(ds[i]["image"].numpy(), expected, rtol=1e-5, atol=1e-5)
    plain = build_dataset("ms2", **kw)[i]["image"]
    rearranged = build_dataset("ms2", **kw, thermal_rearrange=True)[i]["image"]
    assert not np.allclose(plain.numpy(), expected) and not np.allclose(rearranged, plain)
