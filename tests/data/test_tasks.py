"""MS2's other tasks on the same tree: readers of every camera, stereo pairs rendered with the
calibration's baseline, and odometry consistent with the synthetic trajectory."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from cops.data.synth import ms2_sizes
from cops.data.tasks import (
    MS2OdometryDataset,
    MS2StereoDataset,
    depth_to_disparity,
    read_ms2_image,
    read_odom,
)
from cops.errors import DataError
from tests.helpers.batches import SIZE


def _seq(root: Path, split: str = "test_day") -> str:
    return (root / f"{split}_list.txt").read_text().split()[0]


@pytest.mark.parametrize(
    ("camera", "dtype", "channels"),
    [("thr", np.uint16, 1), ("rgb", np.uint8, 3), ("nir", np.uint8, 1)],
)
def test_every_camera_is_read_in_its_format(
    ms2_root: Path, camera: str, dtype: type, channels: int
) -> None:
    for side in ("left", "right"):
        img = read_ms2_image(ms2_root, _seq(ms2_root), camera, side, "000000")
        assert img.dtype == dtype and img.shape[:2] == ms2_sizes(SIZE)[camera]
        assert (1 if img.ndim == 2 else img.shape[2]) == channels


def test_a_camera_in_the_wrong_format_is_one_line(ms2_copy: Path) -> None:
    seq = _seq(ms2_copy)
    victim = ms2_copy / "sync_data" / seq / "nir" / "img_right" / "000000.png"
    rgb = ms2_copy / "sync_data" / seq / "rgb" / "img_left" / "000000.png"
    victim.write_bytes(rgb.read_bytes())
    with pytest.raises(DataError, match=f"{victim}: expected a 1-channel uint8 NIR PNG"):
        read_ms2_image(ms2_copy, seq, "nir", "right", "000000")


def _shift_error(left: np.ndarray, right: np.ndarray, disp: np.ndarray) -> tuple[float, float]:
    """Mean |L - R| with R sampled at x - disparity (the stereo correspondence), and without."""
    h, w = left.shape
    xs = np.arange(w)[None].repeat(h, 0)
    src = np.clip(np.round(xs - disp).astype(int), 0, w - 1)
    warped = np.take_along_axis(right, src, axis=1)
    inside = (xs - disp) >= 0
    return float(np.abs(left - warped)[inside].mean()), float(np.abs(left - right)[inside].mean())


def test_right_images_are_rendered_from_the_right_camera(ms2_root: Path) -> None:
    ds = MS2StereoDataset(ms2_root, split="test_day", camera="thr", sample_step=1)
    item = ds[0]
    left, right = item["left"][0].numpy(), item["right"][0].numpy()  # type: ignore[index]
    assert not np.array_equal(left, right)  # not a copy
    seq, stem = item["frame"].split("/")  # type: ignore[union-attr]
    dense_png = ms2_root / "proj_depth" / seq / "thr" / "depth_dense" / f"{stem}.png"
    dense = cv2.imread(str(dense_png), -1).astype(np.float32) / 256
    disp = depth_to_disparity(dense, focal=item["focal"], baseline=item["baseline"])  # type: ignore[arg-type]
    warped, unwarped = _shift_error(left, right, disp)
    assert warped < 0.6 * unwarped  # the pair matches through the calibration's disparity
    assert abs(item["baseline"] - 0.3) < 1e-9  # T_thrR = -300 mm
    gt_disp = item["disparity"][0].numpy()  # type: ignore[index]
    depth = item["depth"][0].numpy()  # type: ignore[index]
    valid = depth > 0
    np.testing.assert_allclose(gt_disp[valid] * depth[valid], item["focal"] * 0.3, rtol=1e-5)
    assert (gt_disp[~valid] == 0).all()


def test_stereo_split_counts_follow_the_official_stride(ms2_root: Path) -> None:
    from cops.data import build_dataset

    for split in ("train", "val", "test_night"):
        assert len(MS2StereoDataset(ms2_root, split=split, camera="nir")) == len(
            build_dataset("ms2", root=ms2_root, split=split)
        )


def test_odometry_is_the_synthetic_trajectory(ms2_root: Path) -> None:
    seq = _seq(ms2_root, "train")
    poses = [read_odom(ms2_root / "odom" / seq / "thr" / f"{f:06d}.txt") for f in range(2)]
    np.testing.assert_allclose(poses[0], np.eye(4))
    # A static ground pixel of frame 0, moved into frame 1's camera by the odometry, lands
    # where frame 1's own depth map sees the same depth.
    K = np.load(ms2_root / "sync_data" / seq / "calib.npy", allow_pickle=True).item()["K_thrL"]
    d0, d1 = (
        cv2.imread(str(ms2_root / f"proj_depth/{seq}/thr/depth_dense/{f:06d}.png"), -1) / 256
        for f in range(2)
    )
    h, w = d0.shape
    v, u = np.mgrid[int(0.65 * h) : int(0.85 * h), 0:w]  # mostly road, ahead of the car
    z = d0[v, u]
    p0 = (
        np.linalg.inv(K) @ np.stack([u.ravel() * 1.0, v.ravel() * 1.0, np.ones(u.size)]) * z.ravel()
    )
    p1 = (np.linalg.inv(poses[1]) @ np.vstack([p0, np.ones(u.size)]))[:3]
    uv = K @ p1
    u1, v1 = np.round(uv[0] / uv[2]).astype(int), np.round(uv[1] / uv[2]).astype(int)
    inside = (u1 >= 0) & (u1 < w) & (v1 >= 0) & (v1 < h) & (z.ravel() > 0)
    rel = np.abs(d1[v1[inside], u1[inside]] - p1[2, inside]) / p1[2, inside]
    assert inside.sum() > 100 and np.median(rel) < 0.02


def test_odometry_snippets_follow_the_official_crawl(ms2_root: Path) -> None:
    ds = MS2OdometryDataset(ms2_root, split="train", camera="rgb", length=3, sample_step=1)
    item = ds[0]
    assert item["images"].shape[:2] == (3, 3)  # type: ignore[union-attr]
    poses = item["poses"].numpy()  # type: ignore[union-attr]
    assert poses.shape == (3, 4, 4) and np.allclose(np.diff(poses[:, 2, 3]), 1.0)  # 1 m a frame
    frames = item["frames"]
    assert frames[0].endswith("000000") and frames[1].endswith("000001")  # type: ignore[index]
    # Every frame with a neighbour on each side, over the concatenated sequences, last dropped.
    per_seq = [
        len(list((ms2_root / "sync_data" / s / "rgb" / "img_left").glob("*.png"))) - 2
        for s in (ms2_root / "train_list.txt").read_text().split()
    ]
    assert len(ds) == sum(per_seq) - 1
