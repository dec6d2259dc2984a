"""Pseudo-depth: a tiny random Depth Anything through the provider, the cache, the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cops.data import build_dataset
from cops.data.io import read_depth_png
from cops.data.pseudo import (
    DepthAnythingProvider,
    PseudoDepthProvider,
    cache_path,
    default_model_id,
    precompute,
)
from cops.data.vivid import VIVID_SEQUENCES
from cops.errors import DataError
from tests.helpers.cli import one_line_error, run_cli
from tests.helpers.models import tiny_depth_anything as _tiny_model


@pytest.fixture(scope="module")
def tiny_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    import torch

    torch.manual_seed(0)
    return _tiny_model(tmp_path_factory.mktemp("da") / "Depth-Anything-V2-Metric-Tiny-hf")


def test_tiny_model_through_the_provider(tiny_dir: Path) -> None:
    provider = DepthAnythingProvider(tiny_dir, input_size=32)
    assert isinstance(provider, PseudoDepthProvider)
    assert provider.model_id == "depth-anything-v2-metric-tiny" == default_model_id(tiny_dir)
    rng = np.random.default_rng(0)
    thermal = rng.integers(2500, 3500, (40, 100)).astype(np.uint16)
    depth = provider.predict(thermal)
    assert depth.shape == (40, 100) and depth.dtype == np.float32
    assert np.isfinite(depth).all() and (depth > 0).all() and depth.max() <= 80.0  # metric head
    rgb = rng.integers(0, 255, (30, 70, 3)).astype(np.uint8)
    assert provider.predict(rgb).shape == (30, 70)  # resized back to the input size
    assert provider._target_size(40, 100) == (32, 80)  # short side >= 32, multiple of 16


def test_relative_model_is_refused(tmp_path: Path) -> None:
    relative = _tiny_model(tmp_path / "relative", depth_estimation_type="relative")
    with pytest.raises(DataError, match="depth_estimation_type is 'relative', expected 'metric'"):
        DepthAnythingProvider(relative)


def test_missing_model_says_how_to_get_one(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="huggingface-cli download depth-anything/"):
        DepthAnythingProvider(tmp_path / "nothing")


class CountingProvider:
    """A provider that records its calls: depth = 10 m + the frame's raw mean / 1000."""

    model_id = "counting"

    def __init__(self) -> None:
        self.calls = 0

    def predict(self, image: np.ndarray) -> np.ndarray:
        self.calls += 1
        return np.full(image.shape[:2], 10.0 + float(image.mean()) / 1000, np.float32)


def test_cache_hit_does_not_call_the_model_and_resumes(ms2_copy: Path) -> None:
    datasets = [build_dataset("ms2", root=ms2_copy, split=s) for s in ("val", "test_day")]
    cache = ms2_copy / "pseudo_depth" / "counting"
    provider = CountingProvider()
    n = len({r.key for ds in datasets for r in ds.all_refs})
    assert precompute(datasets, provider, cache, progress=False) == (n, 0)
    assert provider.calls == n
    assert precompute(datasets, provider, cache, progress=False) == (0, n)
    assert provider.calls == n  # every frame was a cache hit: the model was not called
    victim = cache_path(cache, datasets[1].all_refs[0].key, "thermal")
    victim.unlink()
    assert precompute(datasets, provider, cache, progress=False) == (1, n - 1)  # resumes
    assert provider.calls == n + 1
    assert json.loads((cache / "model.json").read_text())["model_id"] == "counting"
    # A training dataset only reads the cache: the values round-trip at 1/256 m.
    ds = build_dataset("ms2", root=ms2_copy, split="test_day", pseudo_dir=cache)
    item = ds[0]
    raw = ds.read_image(ds.refs[0])
    expected = 10.0 + float(raw.mean()) / 1000
    assert float(item["pseudo"].mean()) == pytest.approx(expected, abs=1 / 256)
    assert not list(cache.rglob("*.tmp"))  # atomic writes leave no temporary files


def test_cli_precomputes_with_the_tiny_model(
    tiny_dir: Path,
    vivid_copy: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.delenv("COPS_PSEUDO_MODEL", raising=False)
    args = ["--dataset", "vivid", "--model", str(tiny_dir), "--input-size", "32"]
    assert run_cli("pseudo-depth", str(vivid_copy), *args) == 0
    cache = vivid_copy / "pseudo_depth" / "depth-anything-v2-metric-tiny"
    served = {s for group in VIVID_SEQUENCES.values() for s in group}  # not the varying source
    thermal = sorted(
        p for p in vivid_copy.glob("*/Thermal/*.png") if p.parent.parent.name in served
    )
    cached = sorted(cache.glob("*/thermal/*.png"))
    assert len(cached) == len(thermal) > 0
    seq, stem = thermal[0].parent.parent.name, thermal[0].stem
    depth = read_depth_png(cache_path(cache, f"{seq}/{stem}", "thermal"), shape=(64, 160))
    assert (depth > 0).all() and depth.max() <= 80.0
    assert "computed" in capsys.readouterr().out
    assert run_cli("pseudo-depth", str(vivid_copy), "--dataset", "vivid") == 2
    one_line_error(capsys, "--model", "huggingface-cli download")
