"""Augmentation keeps the image, every depth map and K registered."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from cops.data import build_dataset
from cops.data.io import read_depth_png
from cops.data.transforms import (
    Frame,
    crop,
    hflip,
    jitter,
    random_augment,
    random_crop,
    zoom,
)

H, W = 60, 100


def _planted(square: tuple[int, int, int] = (20, 55, 12)) -> tuple[Frame, np.ndarray]:
    """A bright square in the image, the same square 5 m away in every depth map (20 m
    elsewhere), sparse points on a grid with 3-pixel spacing, and one marker point X."""
    r0, c0, s = square
    image = np.full((H, W), 2000.0, np.float32)
    image[r0 : r0 + s, c0 : c0 + s] = 9000.0
    depth = np.full((H, W), 20.0, np.float32)
    depth[r0 : r0 + s, c0 : c0 + s] = 5.0
    holes = depth.copy()
    holes[::2] = 0.0  # semi-dense: every other row missing
    sparse = np.zeros_like(depth)
    sparse[1::3, 1::3] = depth[1::3, 1::3]
    K = np.array([[80.0, 0, 49.0], [0, 80.0, 31.0], [0, 0, 1]])
    frame = Frame(image, {"sparse": sparse, "gt": holes, "gt_dense": depth, "pseudo": depth}, K)
    return frame, np.array([0.4, -0.3, 5.0])  # a 3-D point on the square's plane


def _project(K: np.ndarray, X: np.ndarray) -> np.ndarray:
    p = K @ X
    return p[:2] / p[2]


def _assert_registered(f: Frame) -> None:
    bright = f.image > 5000
    near = f.depths["gt_dense"] == 5.0
    iou = (bright & near).sum() / (bright | near).sum()
    assert iou > 0.85
    assert (f.depths["pseudo"][bright] == 5.0).mean() > 0.9
    pts = f.depths["sparse"] > 0
    assert (f.depths["sparse"][pts & bright] == 5.0).mean() > 0.9  # points moved with pixels
    gt = f.depths["gt"]
    assert set(np.unique(gt)) <= {0.0, 5.0, 20.0}  # nearest: never an interpolated depth


@pytest.mark.parametrize("scale", [1.0, 1.07, 1.15])
@pytest.mark.parametrize("flip", [False, True])
def test_planted_pattern_stays_registered(scale: float, flip: bool) -> None:
    frame, X = _planted()
    marker = _project(frame.K, X)
    out = zoom(frame, scale)
    if flip:
        out = hflip(out)
    out = crop(out, top=3, left=7, height=50, width=80)
    _assert_registered(out)
    # K' still projects the 3-D point to where its pixel went.
    u, v = marker
    cu, cv = (W - 1) / 2, (H - 1) / 2
    u2, v2 = scale * u + (1 - scale) * cu, scale * v + (1 - scale) * cv
    if flip:  # a mirrored image is the view of the mirrored world (x -> -x)
        u2, X = (W - 1) - u2, X * np.array([-1.0, 1.0, 1.0])
    np.testing.assert_allclose(_project(out.K, X), (u2 - 7, v2 - 3), atol=1e-9)


def test_sparse_points_stay_single_points() -> None:
    frame, _ = _planted()
    before = frame.depths["sparse"]
    for scale in (1.03, 1.15):
        after = zoom(frame, scale).depths["sparse"]
        pts = after > 0
        assert 0 < pts.sum() <= (before > 0).sum()
        assert set(np.unique(after[pts])) <= set(np.unique(before[before > 0]))
        # No point grew into a blob: no two 4-neighbours are both points.
        assert not (pts[1:] & pts[:-1]).any() and not (pts[:, 1:] & pts[:, :-1]).any()


def test_flip_twice_and_crops_compose() -> None:
    frame, _ = _planted()
    back = hflip(hflip(frame))
    np.testing.assert_array_equal(back.image, frame.image)
    np.testing.assert_array_equal(back.K, frame.K)
    a = crop(crop(frame, top=2, left=3, height=40, width=60), top=5, left=4, height=20, width=30)
    b = crop(frame, top=7, left=7, height=20, width=30)
    np.testing.assert_array_equal(a.depths["sparse"], b.depths["sparse"])
    np.testing.assert_array_equal(a.K, b.K)


def test_random_crop_keeps_a_dimension_larger_than_the_image() -> None:
    frame, _ = _planted()
    out = random_crop(frame, (256, 40), generator=torch.Generator().manual_seed(0))
    assert out.size == (H, 40)


def test_jitter_clips_to_the_sensor_range() -> None:
    x = np.array([[0.0, 8000.0, 16000.0]], np.float32)
    y = jitter(x, modality="thermal", brightness=320.0, contrast=1.5)
    assert y.min() >= 0 and y.max() <= 2**14
    assert jitter(x, modality="rgb", brightness=-32.0, contrast=0.5).max() <= 255


def test_random_augment_is_reproducible_with_a_generator() -> None:
    frame, _ = _planted()
    a, pa = random_augment(frame, modality="thermal", generator=torch.Generator().manual_seed(3))
    b, pb = random_augment(frame, modality="thermal", generator=torch.Generator().manual_seed(3))
    assert pa == pb and 1.0 <= pa.scale <= 1.15 and 0.5 <= pa.contrast <= 1.5
    np.testing.assert_array_equal(a.image, b.image)
    _assert_registered(a)


def test_augmented_training_items_keep_real_depth_values(ms2_root: Path) -> None:
    torch.manual_seed(0)
    ds = build_dataset("ms2", root=ms2_root, split="train", crop=(48, 120), augment=True)
    ref = ds.refs[0]
    gt_file = read_depth_png(ds.depth_path(ref, "depth_filtered"))
    sparse_file = read_depth_png(ds.depth_path(ref, "depth"))
    for _ in range(3):
        item = ds[0]
        gt = item["gt"][0].numpy()
        assert set(np.unique(gt[gt > 0])) <= set(np.unique(gt_file[gt_file > 0]))
        sp = item["sparse"][0].numpy()
        assert set(np.unique(sp[sp > 0])) <= set(np.unique(sparse_file[sparse_file > 0]))
        assert (sp > 0).sum() <= (sparse_file > 0).sum()
