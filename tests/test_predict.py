"""``cops.predict`` and ``cops-sweep predict`` with a really trained model (a sweep trial):
each pair gives a depth PNG equal to the network's own output within the PNG quantisation,
the input folder is left as it was, and a malformed pair is skipped with its reason."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from cops.config import SynthSpec, TrainConfig
from cops.data.base import DepthDataset
from cops.data.batch import Batch
from cops.data.io import DEPTH_SCALE, read_depth_png
from cops.data.registry import DATASET_INFO, build_dataset
from cops.data.synth import ensure_synthetic
from cops.errors import ConfigError
from cops.networks import DepthNetwork
from cops.predict import predict_folder
from tests.helpers.cli import cli_output
from tests.helpers.trained import TrainedTrial

pytestmark = pytest.mark.usefixtures("no_inherited_stores")


def _eager(network: DepthNetwork, ds: DepthDataset, index: int) -> np.ndarray:
    """The network's own output on item ``index`` of a real loader: (H, W) metres."""
    sample = ds[index]
    batch: Batch = {
        "image": sample["image"][None],
        "sparse": sample["sparse"][None],
        "gt": sample["gt"][None],
        "K": sample["K"][None],
        "condition": [sample["condition"]],
        "frame": [sample["frame"]],
    }
    with torch.inference_mode():
        return network.eval()(batch).depth[0, 0].numpy()


def _same_within_quantisation(written: Path, eager: np.ndarray) -> None:
    decoded = read_depth_png(written, shape=eager.shape)
    storable = (eager > 0) & (eager * DEPTH_SCALE <= 65535)
    # The session's barely trained NLSPN ends its initial depth in LeakyReLU, as the official
    # one does, so it predicts negative depths in places: a quarter storable is still hundreds
    # of pixels to compare.
    assert storable.mean() > 0.25, "a trained network predicts positive depths"
    err = np.abs(decoded - eager)[storable]
    assert err.max() <= 1.0 / DEPTH_SCALE, err.max()
    assert (decoded[~storable] == 0).all()


def _listing(root: Path) -> dict[str, tuple[int, int]]:
    return {
        str(p.relative_to(root)): (p.stat().st_mtime_ns, p.stat().st_size)
        for p in sorted(root.rglob("*"))
    }


def _test_split(trial: TrainedTrial, cfg: TrainConfig, split: str) -> DepthDataset:
    return build_dataset(
        "ms2", root=trial.data_root, split=split, sample_step=cfg.data.sample_step, seed=cfg.seed
    )


def test_cli_predict_writes_each_pair_and_skips_a_malformed_one(
    trial: TrainedTrial,
    model: tuple[DepthNetwork, TrainConfig],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    network, cfg = model
    ds = _test_split(trial, cfg, "test_day")
    inputs = tmp_path / "in"
    (inputs / "sub").mkdir(parents=True)
    names = []
    for i, ref in enumerate(ds.refs):
        name = f"sub/{ref.stem}" if i == 0 else f"{ref.sequence}_{ref.stem}"
        shutil.copy(ds.image_path(ref), inputs / f"{name}.png")
        shutil.copy(ds.depth_path(ref, "depth"), inputs / f"{name}_depth.png")
        names.append(name)
    # Planted: a sparse depth of another size, and a truncated image.
    ref = ds.refs[0]
    shutil.copy(ds.image_path(ref), inputs / "small.png")
    cv2.imwrite(str(inputs / "small_depth.png"), np.ones((8, 8), np.uint16))
    (inputs / "cut.png").write_bytes(ds.image_path(ref).read_bytes()[:60])
    shutil.copy(ds.depth_path(ref, "depth"), inputs / "cut_depth.png")
    before = _listing(inputs)

    out = tmp_path / "out"
    args = ["predict", str(trial.checkpoint), "--input", str(inputs), "--out", str(out)]
    code, stdout, err = cli_output(
        [*args, "--preview", "--batch-size", "2", "--runs-dir", str(tmp_path)], capsys
    )
    assert code == 1, err
    total = len(names) + 2
    assert f"wrote {len(names)} of {total} (pairs)" in stdout
    (line,) = [ln for ln in err.splitlines() if ln.startswith("skipped")]
    assert line.startswith(f"skipped 2 of {total}: ")
    assert "small: " in line and "expected shape 32x64" in line and "got 8x8" in line
    assert "cut: " in line and "unreadable PNG" in line
    assert _listing(inputs) == before
    for i, name in enumerate(names):
        _same_within_quantisation(out / f"{name}.png", _eager(network, ds, i))
        preview = cv2.imread(str(out / f"{name}_preview.png"))
        assert preview is not None and preview.shape == (32, 64, 3)
    made = {str(p.relative_to(out)) for p in out.rglob("*.png")}
    assert made == {f"{n}{s}.png" for n in names for s in ("", "_preview")}


def test_an_ms2_tree_is_read_as_the_loader_reads_it(
    trial: TrainedTrial, model: tuple[DepthNetwork, TrainConfig], tmp_path: Path
) -> None:
    network, cfg = model
    before = _listing(trial.data_root / "sync_data")
    report = predict_folder(
        network, cfg, input_dir=trial.data_root, out_dir=tmp_path / "pred", batch_size=3
    )
    assert report.layout == "ms2" and report.skipped == []
    frames = sorted(trial.data_root.glob("sync_data/*/thr/img_left/*.png"))
    assert len(report.written) == len(frames)
    for split, _ in DATASET_INFO["ms2"].test_splits:
        ds = _test_split(trial, cfg, split)
        for i, ref in enumerate(ds.refs):
            _same_within_quantisation(tmp_path / "pred" / f"{ref.key}.png", _eager(network, ds, i))
    assert _listing(trial.data_root / "sync_data") == before


def test_predictions_never_go_into_the_input(
    trial: TrainedTrial, model: tuple[DepthNetwork, TrainConfig], tmp_path: Path
) -> None:
    network, cfg = model
    inputs = tmp_path / "in"
    inputs.mkdir()
    for target in (inputs, inputs / "out"):
        with pytest.raises(ConfigError, match="inside the input folder"):
            predict_folder(network, cfg, input_dir=inputs, out_dir=target)
    assert os.listdir(inputs) == []
    with pytest.raises(ConfigError, match="no inputs found"):
        predict_folder(network, cfg, input_dir=inputs, out_dir=tmp_path / "out")


def test_a_vivid_tree_draws_its_sparse_points_from_the_gt(
    model: tuple[DepthNetwork, TrainConfig], tmp_path: Path
) -> None:
    network, cfg = model
    root = tmp_path / "vivid"
    ensure_synthetic(root, SynthSpec(preset="vivid", frames=10, size=(32, 40), seed=0))
    report = predict_folder(network, cfg, input_dir=root, out_dir=tmp_path / "pred", preview=True)
    frames = sorted(root.glob("*/Thermal/*.png"))
    assert report.layout == "vivid" and report.skipped == [] and frames
    assert sorted(report.written) == sorted(
        tmp_path / "pred" / p.parent.parent.name / p.name for p in frames
    )
    assert len(report.previews) == len(frames)
    for path in report.written:
        assert read_depth_png(path, shape=(32, 40)).max() > 0
