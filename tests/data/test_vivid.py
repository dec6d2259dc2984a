"""The ViViD loader: split groups, conditions, the 500-point sparse input, missing sequences."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from cops.data import build_dataset
from cops.data.vivid import VIVID_SEQUENCES, VIVID_STEPS
from cops.errors import DataError


def test_items_and_units(vivid_root: Path) -> None:
    cache = vivid_root / "pseudo_depth" / "synthetic"
    item = build_dataset("vivid", root=vivid_root, split="test_bright", pseudo_dir=cache)[0]
    assert item["image"].shape == (3, 64, 160)
    for key in ("sparse", "gt", "gt_dense", "pseudo"):
        assert item[key].shape == (1, 64, 160)  # type: ignore[literal-required]
    assert item["condition"] == "bright"
    seq, stem = item["frame"].split("/")
    gt = np.load(vivid_root / seq / "Depth_T" / f"{stem}.npy")  # unresized: 128x320
    np.testing.assert_array_equal(item["gt_native"][0].numpy(), gt)  # metres, no scale
    np.testing.assert_array_equal(item["gt"][0].numpy(), gt[::2, ::2])  # nearest, image grid
    assert float(item["pseudo"].max()) <= 20.0  # the indoor model's cap


@pytest.mark.parametrize("split", list(VIVID_SEQUENCES))
def test_split_groups_and_conditions(vivid_root: Path, split: str) -> None:
    ds = build_dataset("vivid", root=vivid_root, split=split)
    assert {r.sequence for r in ds.refs} == set(VIVID_SEQUENCES[split])
    step = VIVID_STEPS[split]
    n = sum(
        len(sorted((vivid_root / s / "Thermal").glob("*.png"))[0:-1:step])
        for s in VIVID_SEQUENCES[split]
    )
    assert len(ds) == n  # the official stride within each sequence, its last frame dropped
    expected = {"test_bright": {"bright"}, "test_dark": {"dark"}}.get(split)
    if expected:
        assert {r.condition for r in ds.refs} == expected
    assert {r.condition for r in ds.refs} == {
        "dark" if s.endswith("_dark") else "bright" for s in VIVID_SEQUENCES[split]
    }


def test_sparse_is_500_gt_pixels_seeded_in_evaluation(vivid_root: Path) -> None:
    ds = build_dataset("vivid", root=vivid_root, split="test_dark", seed=0)
    a, b = ds[1], ds[1]
    pts = a["sparse"] > 0
    assert int(pts.sum()) == 500
    assert torch.equal(a["sparse"][pts], a["gt"][pts])  # points are GT pixels
    assert torch.equal(a["sparse"], b["sparse"])  # the same points every evaluation
    other = build_dataset("vivid", root=vivid_root, split="test_dark", seed=1)[1]
    assert not torch.equal(a["sparse"], other["sparse"])
    assert not torch.equal(ds[0]["sparse"] > 0, pts)  # and different per index


def test_training_sparse_is_drawn_afresh(vivid_root: Path) -> None:
    ds = build_dataset("vivid", root=vivid_root, split="train", augment=True)
    torch.manual_seed(0)
    a, b = ds[0], ds[0]
    assert int((a["sparse"] > 0).sum()) == 500 and not torch.equal(a["sparse"], b["sparse"])
    for item in (a, b):  # drawn after augmentation: still on GT pixels
        pts = item["sparse"] > 0
        assert torch.equal(item["sparse"][pts], item["gt"][pts])


def test_rgb_modality_reads_the_rgb_view(vivid_root: Path) -> None:
    item = build_dataset("vivid", root=vivid_root, split="val", modality="rgb")[0]
    seq, stem = item["frame"].split("/")
    gt = np.load(vivid_root / seq / "Depth_RGB" / f"{stem}.npy")  # 120x320, the RGB sensor
    np.testing.assert_array_equal(item["gt_native"][0].numpy(), gt)
    on_grid = cv2.resize(gt, (160, 64), interpolation=cv2.INTER_NEAREST)
    np.testing.assert_array_equal(item["gt"][0].numpy(), on_grid)
    K = np.loadtxt(vivid_root / seq / "cam_RGB.txt")
    np.testing.assert_allclose(item["K"].numpy(), K, rtol=1e-6)


def test_gt_at_another_resolution_is_resampled_by_nearest(vivid_copy: Path) -> None:
    seq = "indoor_robust_dark"
    gt = np.load(vivid_copy / seq / "Depth_T" / "000000.npy")  # 128x320
    big = np.repeat(np.repeat(gt, 2, 0), 2, 1)  # 256x640: four times the image size
    np.save(vivid_copy / seq / "Depth_T" / "000000.npy", big)
    ds = build_dataset("vivid", root=vivid_copy, split="test_dark")
    i = next(i for i, r in enumerate(ds.refs) if r.key == f"{seq}/000000")
    np.testing.assert_array_equal(ds[i]["gt"][0].numpy(), gt[::2, ::2])
    np.testing.assert_array_equal(ds[i]["gt_native"][0].numpy(), big)


def test_missing_sequences_are_skipped_with_a_warning(
    vivid_copy: Path, caplog: pytest.LogCaptureFixture
) -> None:
    shutil.rmtree(vivid_copy / "indoor_unstable_dark")
    ds = build_dataset("vivid", root=vivid_copy, split="test_dark")
    assert "indoor_unstable_dark of split test_dark skipped" in caplog.text
    assert "indoor_unstable_dark" not in {r.sequence for r in ds.refs} and len(ds) > 0
    for seq in VIVID_SEQUENCES["test_dark"]:
        shutil.rmtree(vivid_copy / seq, ignore_errors=True)
    caplog.clear()
    with pytest.raises(DataError, match="none of the sequences of split test_dark"):
        build_dataset("vivid", root=vivid_copy, split="test_dark")
    assert caplog.text.count("skipped") == len(VIVID_SEQUENCES["test_dark"])
