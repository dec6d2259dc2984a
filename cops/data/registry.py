"""The dataset registry: each dataset's class and the facts training, evaluation and the tables
need about it (``DATASET_INFO``), and ``build_dataset`` to open one split."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cops import schema
from cops.data.base import DepthDataset
from cops.data.ms2 import MS2_STEPS, MS2Dataset
from cops.data.vivid import VIVID_SEQUENCES, VIVID_STEPS, ViViDDataset
from cops.errors import ConfigError

__all__ = ["DATASETS", "DATASET_INFO", "DatasetInfo", "build_dataset"]


@dataclass(frozen=True)
class DatasetInfo:
    """Facts about a dataset that training, evaluation and the tables need.

    Attributes:
        splits: every split name.
        test_splits: (split, condition) pairs in the paper's table order.
        max_depth: evaluation range in metres (GT beyond it is ignored), the default of
            every condition.
        eval_range: condition -> its evaluation range in metres (docs/datasets.md §6).
        inverse_scale: multiplies 1/m to get the tables' inverse-depth unit (MS2 1000 = 1/km,
            ViViD 1 = 1/m).
        pseudo_max_depth: the metric foundation model's cap (outdoor 80 m, indoor 20 m).
        default_steps: the official stride per split when ``sample_step`` is None.
    """

    splits: tuple[str, ...]
    test_splits: tuple[tuple[str, str], ...]
    max_depth: float
    inverse_scale: float
    pseudo_max_depth: float
    default_steps: dict[str, int]
    eval_range: dict[str, float]

    def condition(self, split: str) -> str:
        """The condition of a test split (``test_night`` -> ``night``)."""
        return dict(self.test_splits)[split]

    def max_depth_of(self, condition: str) -> float:
        """The evaluation range of ``condition`` in metres (``max_depth`` if not listed)."""
        return self.eval_range.get(condition, self.max_depth)

    @property
    def test_split_names(self) -> tuple[str, ...]:
        return tuple(s for s, _ in self.test_splits)


DATASET_INFO: dict[str, DatasetInfo] = {
    "ms2": DatasetInfo(
        splits=("train", "val", "test_day", "test_night", "test_rain"),
        test_splits=(("test_day", "day"), ("test_night", "night"), ("test_rain", "rain")),
        max_depth=80.0,
        inverse_scale=1000.0,
        pseudo_max_depth=80.0,
        default_steps=dict(MS2_STEPS),
        # SupDepth4Thermal's compute_depth_errors: 1e-3 to 80 m under every condition.
        eval_range={"day": 80.0, "night": 80.0, "rain": 80.0},
    ),
    "vivid": DatasetInfo(
        splits=tuple(VIVID_SEQUENCES),
        test_splits=(("test_bright", "bright"), ("test_dark", "dark")),
        max_depth=10.0,
        inverse_scale=1.0,
        pseudo_max_depth=20.0,
        default_steps=dict(VIVID_STEPS),
        # ThermalMonoDepth's eval_depth.py, indoor scenes: 1e-3 to 10 m.
        eval_range={"bright": 10.0, "dark": 10.0},
    ),
}

#: name -> dataset class; each takes ``(root, *, split, modality, sample_step, crop, augment,
#: pseudo_dir, seed, thermal_clip, thermal_rearrange, rgb_norm, eval_resolution)``.
DATASETS: dict[str, Callable[..., DepthDataset]] = {"ms2": MS2Dataset, "vivid": ViViDDataset}


def build_dataset(
    name: str,
    *,
    root: Path | str,
    split: str,
    modality: str = "thermal",
    sample_step: int | None = None,
    crop: tuple[int, int] | None = None,
    augment: bool = False,
    pseudo_dir: Path | str | None = None,
    seed: int = 0,
    **options: Any,
) -> DepthDataset:
    """One split of a registered dataset.

    Args:
        name: a key of ``DATASETS`` (``ms2``, ``vivid``).
        root: the dataset root on disk.
        split: one of ``DATASET_INFO[name].splits``.
        modality: ``thermal`` or ``rgb``; each keeps its native resolution.
        sample_step: stride over the split's frames; None = the official one.
        crop: (H, W) random crop for the train split; evaluation always uses the full frame.
        augment: zoom, flip and jitter on the train split.
        pseudo_dir: a pseudo-depth cache folder (``cops.data.pseudo``); None = no pseudo.
        seed: fixes evaluation-time randomness (ViViD's sparse points).
        options: ``thermal_clip`` (``image`` | ``group``), ``thermal_rearrange`` (bool),
            ``rgb_norm`` (``official`` | ``imagenet``), ``eval_resolution`` (``gt`` | ``image``).
    """
    if name not in DATASETS:
        raise ConfigError(
            f"unknown dataset {name!r}; expected one of {sorted(DATASETS)}", field="data.dataset"
        )
    if modality not in schema.MODALITIES:
        raise ConfigError(
            f"unknown modality {modality!r}; expected one of {list(schema.MODALITIES)}",
            field="data.modality",
        )
    return DATASETS[name](
        Path(root),
        split=split,
        modality=modality,
        sample_step=sample_step,
        crop=crop,
        augment=augment,
        pseudo_dir=Path(pseudo_dir) if pseudo_dir is not None else None,
        seed=seed,
        **options,
    )
