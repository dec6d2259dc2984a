"""The MS2 multi-spectral stereo dataset (Shin et al., CVPR 2023), as its official loaders read it.

Layout (docs/datasets.md §1; only what cops reads)::

    <root>/train_list.txt, val_list.txt, test_day_list.txt, test_night_list.txt,
           test_rainy_list.txt                          one sequence per line
    <root>/sync_data/<seq>/calib.npy                    dict: K_thrL, K_rgbL, ...
    <root>/sync_data/<seq>/{thr,rgb}/img_left/*.png     thermal uint16 raw, RGB uint8
    <root>/proj_depth/<seq>/{thr,rgb}/depth/*.png       single-sweep LiDAR: the sparse input
    <root>/proj_depth/<seq>/{thr,rgb}/depth_filtered/*.png   the GT
    <root>/proj_depth/<seq>/{thr,rgb}/depth_dense/*.png      dense GT (synthetic sets only)

Depth PNGs are uint16 = metres x 256. Frames of a split are the sorted ``img_left`` PNGs of its
sequences, concatenated; the official stride (train 1, val 3, test 10) runs over that list and
drops its last element. Each modality keeps its native resolution (thermal 640x256, RGB
1224x384).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from cops.data.base import DepthDataset, FrameRef, stride
from cops.data.io import read_depth_png, read_image, read_list
from cops.data.releases import MS2_LIST_FILES, MS2_SEQUENCES, ms2_condition
from cops.errors import ConfigError, DataError

__all__ = [
    "MS2_LIST_FILES",
    "MS2_SEQUENCES",
    "MS2_STEPS",
    "MS2Dataset",
    "load_calib",
    "ms2_condition",
    "ms2_frames",
]

#: Official per-split strides (SupDepth4Thermal base config).
MS2_STEPS = {"train": 1, "val": 3, "test_day": 10, "test_night": 10, "test_rain": 10}
_MOD_DIR = {"thermal": "thr", "rgb": "rgb", "nir": "nir"}
_K_KEY = {"thermal": "K_thrL", "rgb": "K_rgbL", "nir": "K_nirL"}


def _check_split(split: str) -> None:
    if split not in MS2_LIST_FILES:
        raise ConfigError(
            f"unknown split {split!r}; expected one of {list(MS2_LIST_FILES)}", source="ms2"
        )


def ms2_frames(
    root: Path, split: str, modality: str
) -> tuple[list[FrameRef], dict[str, list[str]]]:
    """Every frame of ``split`` (unstrided) and each sequence's frame stems, in order."""
    _check_split(split)
    root = Path(root)
    listed = root / MS2_LIST_FILES[split]
    sequences = read_list(listed, context=f"split list of {split}")
    refs: list[FrameRef] = []
    stems: dict[str, list[str]] = {}
    for seq in sequences:
        folder = root / "sync_data" / seq / _MOD_DIR[modality] / "img_left"
        if not folder.is_dir():
            raise DataError(f"{folder}: missing (sequence {seq} listed in {listed.name})")
        names = sorted(p.stem for p in folder.glob("*.png"))
        if not names:
            raise DataError(f"{folder}: no PNG frames (sequence {seq} listed in {listed.name})")
        stems[seq] = names
        cond = ms2_condition(seq, split)
        refs.extend(FrameRef(seq, s, cond) for s in names)
    return refs, stems


def load_calib(path: Path, *, wanted: str) -> Any:
    """The pickled object of an MS2 ``calib.npy`` (a dict when well formed); ``wanted`` says
    in the missing-file error what the caller reads from it."""
    if not path.is_file():
        raise DataError(f"{path}: missing ({wanted})")
    try:
        return np.load(path, allow_pickle=True).item()
    except (ValueError, OSError, EOFError, AttributeError) as exc:
        raise DataError(f"{path}: unreadable calib.npy, expected a pickled dict ({exc})") from None


def read_calib(path: Path, modality: str) -> np.ndarray:
    """K (3, 3) of the left camera of ``modality`` from an MS2 ``calib.npy``."""
    key = _K_KEY[modality]
    calib = load_calib(path, wanted=f"calibration with {key}")
    if not isinstance(calib, dict) or key not in calib:
        raise DataError(f"{path}: missing key {key} (expected a dict with K_thrL, K_rgbL, ...)")
    K = np.asarray(calib[key], dtype=np.float64)
    if K.shape != (3, 3):
        raise DataError(f"{path}: {key} has shape {K.shape}, expected (3, 3)")
    return K


class MS2Dataset(DepthDataset):
    """One MS2 split: thermal or RGB left images, single-sweep sparse, ``depth_filtered`` GT.

    Args:
        root: the MS2 root (holding ``sync_data``, ``proj_depth`` and the split lists).
        split: train, val, test_day, test_night, test_rain.
        sample_step: stride over the concatenated frame list (dropping the last frame);
            None = the official per-split stride (``MS2_STEPS``).
        rgb_norm, eval_resolution: as ``ViViDDataset`` (MS2's GT is stored at the image's
            resolution, so ``eval_resolution`` changes nothing here).
        Other arguments as ``DepthDataset``.
    """

    dataset = "ms2"

    def __init__(
        self,
        root: Path,
        *,
        split: str,
        modality: str = "thermal",
        sample_step: int | None = None,
        crop: tuple[int, int] | None = None,
        augment: bool = False,
        pseudo_dir: Path | None = None,
        seed: int = 0,
        thermal_clip: str = "image",
        thermal_rearrange: bool = False,
        rgb_norm: str = "official",
        eval_resolution: str = "gt",
    ) -> None:
        root = Path(root)
        all_refs, stems = ms2_frames(root, split, modality)
        step = sample_step or MS2_STEPS[split]
        refs = stride(all_refs, step, drop_last=True)
        if not refs:
            raise DataError(
                f"{root}: split {split} has no frames at sample_step {step} "
                f"({len(all_refs)} frames; the stride drops the last one)"
            )
        super().__init__(
            root=root,
            split=split,
            refs=refs,
            all_refs=all_refs,
            sequences=stems,
            modality=modality,
            crop=crop,
            augment=augment,
            pseudo_dir=pseudo_dir,
            seed=seed,
            thermal_clip=thermal_clip,
            thermal_rearrange=thermal_rearrange,
            rgb_norm=rgb_norm,
        )
        self.eval_resolution = eval_resolution  # MS2 stores its GT on the image grid
        self._mod = _MOD_DIR[modality]
        self._K = {
            seq: read_calib(root / "sync_data" / seq / "calib.npy", modality) for seq in stems
        }
        self._dense = {
            seq: (root / "proj_depth" / seq / self._mod / "depth_dense").is_dir() for seq in stems
        }

    def image_path(self, ref: FrameRef) -> Path:
        return self.root / "sync_data" / ref.sequence / self._mod / "img_left" / f"{ref.stem}.png"

    def depth_path(self, ref: FrameRef, kind: str) -> Path:
        return self.root / "proj_depth" / ref.sequence / self._mod / kind / f"{ref.stem}.png"

    def _read_image(self, ref: FrameRef) -> np.ndarray:
        return read_image(self.image_path(ref), modality=self.modality, context=self.context(ref))

    def _read_depths(self, ref: FrameRef, shape: tuple[int, int]) -> dict[str, np.ndarray]:
        ctx = self.context(ref)
        out = {
            "sparse": read_depth_png(self.depth_path(ref, "depth"), shape=shape, context=ctx),
            "gt": read_depth_png(self.depth_path(ref, "depth_filtered"), shape=shape, context=ctx),
        }
        if self._dense[ref.sequence]:
            out["gt_dense"] = read_depth_png(
                self.depth_path(ref, "depth_dense"), shape=shape, context=ctx
            )
        return out

    def _intrinsics(self, ref: FrameRef) -> np.ndarray:
        return self._K[ref.sequence]
