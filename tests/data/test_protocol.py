"""Our loaders and evaluation follow the official protocols (docs/datasets.md §6): RGB
normalisation, ViViD's stride, the evaluation range per condition, and metrics at the GT's
own resolution."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from cops.config import TrainConfig, flatten
from cops.data import DATASET_INFO, build_dataset
from cops.data.io import read_image
from cops.data.vivid import VIVID_STEPS
from cops.metrics import MetricAccumulator, to_gt_resolution


def test_rgb_normalisation_is_a_named_option_with_the_official_default(ms2_root: Path) -> None:
    ds = build_dataset("ms2", root=ms2_root, split="test_day", modality="rgb")
    raw = read_image(ds.image_path(ds.refs[0]), modality="rgb").astype(np.float32) / 255  # type: ignore[attr-defined]
    official = ds[0]["image"].numpy()
    np.testing.assert_allclose(official, ((raw - 0.45) / 0.225).transpose(2, 0, 1), atol=1e-5)
    other = build_dataset(
        "ms2", root=ms2_root, split="test_day", modality="rgb", rgb_norm="imagenet"
    )
    mean, std = np.array([0.485, 0.456, 0.406]), np.array([0.229, 0.224, 0.225])
    np.testing.assert_allclose(
        other[0]["image"].numpy(), ((raw - mean) / std).transpose(2, 0, 1), atol=1e-5
    )
    assert TrainConfig().data.rgb_norm == "official"


def test_protocol_choices_are_config_fields_so_every_run_records_them() -> None:
    # A run's MLflow params are ``flatten(config)`` (cops.sweep.worker): these land there.
    flat = flatten(TrainConfig())
    assert flat["data.rgb_norm"] == "official" and flat["data.eval_resolution"] == "gt"
    flat = flatten(TrainConfig.model_validate({"data": {"rgb_norm": "imagenet"}}))
    assert flat["data.rgb_norm"] == "imagenet"


def test_vivid_stride_runs_per_sequence_and_drops_each_last_frame(vivid_root: Path) -> None:
    for split in ("train", "val", "test_bright", "test_dark"):
        ds = build_dataset("vivid", root=vivid_root, split=split)
        step = VIVID_STEPS[split]
        expected = [
            f"{seq}/{stem}" for seq, stems in ds.sequences.items() for stem in stems[0:-1:step]
        ]
        assert [r.key for r in ds.refs] == expected and expected
    assert VIVID_STEPS == {"train": 1, "val": 3, "test_bright": 1, "test_dark": 1}
    assert DATASET_INFO["vivid"].default_steps == VIVID_STEPS


def test_evaluation_range_per_condition() -> None:
    ms2, vivid = DATASET_INFO["ms2"], DATASET_INFO["vivid"]
    assert {c: ms2.max_depth_of(c) for _, c in ms2.test_splits} == {
        "day": 80.0,
        "night": 80.0,
        "rain": 80.0,
    }
    assert {c: vivid.max_depth_of(c) for _, c in vivid.test_splits} == {
        "bright": 10.0,
        "dark": 10.0,
    }


def test_metrics_upsample_the_prediction_to_a_gt_stored_larger_than_the_image() -> None:
    pred = torch.tensor([[1.0, 2.0], [3.0, 4.0]]).view(1, 1, 2, 2)  # the image grid
    gt = torch.tensor(  # 4x4: each prediction pixel covers a 2x2 block of the GT
        [[1.0, 1.0, 2.0, 2.5], [1.0, 1.0, 2.0, 2.0], [3.0, 3.0, 0.0, 4.0], [3.0, 3.5, 4.0, 4.0]]
    ).view(1, 1, 4, 4)
    up = to_gt_resolution(pred, gt)
    assert up.shape == gt.shape and torch.equal(up[0, 0, ::2, ::2], pred[0, 0])
    acc = MetricAccumulator(max_depth=80.0, inverse_scale=1.0)
    acc.update(pred, gt)
    err = (up - gt)[gt > 0]
    assert acc.compute()["rmse"] == pytest.approx(float(err.square().mean().sqrt()))
    assert acc.compute()["mae"] == pytest.approx(0.5 * 2 / 15)  # two pixels off by 0.5
    # Shrinking the GT to the image grid instead (the old path) sees no error at all.
    shrunk = MetricAccumulator(max_depth=80.0, inverse_scale=1.0)
    shrunk.update(pred, gt[..., ::2, ::2])
    assert shrunk.compute()["rmse"] == 0.0 < acc.compute()["rmse"]


def test_vivid_evaluation_splits_carry_the_gt_at_its_sensor_resolution(vivid_root: Path) -> None:
    test = build_dataset("vivid", root=vivid_root, split="test_dark")
    item = test[0]
    seq, stem = item["frame"].split("/")
    stored = np.load(vivid_root / seq / "Depth_T" / f"{stem}.npy")
    assert stored.shape == (128, 320) and item["image"].shape[-2:] == (64, 160)
    np.testing.assert_array_equal(item["gt_native"][0].numpy(), stored)
    assert item["gt"].shape[-2:] == (64, 160)  # the image grid, for the sparse draw
    train = build_dataset("vivid", root=vivid_root, split="train", crop=(32, 64), augment=True)
    assert "gt_native" not in train[0]  # training uses the GT on the (augmented) image grid
    grid = build_dataset("vivid", root=vivid_root, split="test_dark", eval_resolution="image")
    assert "gt_native" not in grid[0]
    rgb = build_dataset("vivid", root=vivid_root, split="test_dark", modality="rgb")
    assert rgb[0]["gt_native"].shape[-2:] == (120, 320)  # Depth_RGB: 640x480 at full size


def test_well_lit_copy_reads_its_source_calibration(vivid_root: Path) -> None:
    seq = "indoor_robust_varying_well_lit"
    assert not (vivid_root / seq / "cam_T.txt").exists()  # as the preparation script leaves it
    ds = build_dataset("vivid", root=vivid_root, split="test_bright")
    assert seq in ds.sequences
    src = np.loadtxt(vivid_root / "indoor_robust_varying" / "cam_T.txt")
    k = next(i for i, r in enumerate(ds.refs) if r.sequence == seq)
    np.testing.assert_allclose(ds[k]["K"].numpy(), src, rtol=1e-6)
    for stem in ds.sequences[seq]:  # a copy of the varying sequence's lit frames
        a = (vivid_root / seq / "Thermal" / f"{stem}.png").read_bytes()
        assert a == (vivid_root / "indoor_robust_varying" / "Thermal" / f"{stem}.png").read_bytes()
