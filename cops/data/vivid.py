"""ViViD indoor (Lee et al., "ViViD: Vision for Visibility Dataset", ICRA 2019 workshop) in
the Shin group's prepared layout.

The sequence names (``indoor_robust_dark``, ...) and this layout are the original ViViD's, as
ThermalMonoDepth's ``prepare_train_data_VIVID.py`` writes it; ViViD++ (Lee et al., RA-L 2022)
is a later, larger release that these loaders do not read (docs/datasets.md §2).

Layout (docs/datasets.md §2; only what cops reads)::

    <root>/train_indoor.txt, val_indoor.txt, test_indoor.txt (+ _outdoor)   split files
    <root>/<seq>/Thermal/*.png        uint16 raw counts, 1 channel, 320x256
    <root>/<seq>/RGB/*.png            uint8, 3 channels, 320x256
    <root>/<seq>/Depth_T/*.npy        float metres (no x256 scale), unresized: 640x512
    <root>/<seq>/Depth_RGB/*.npy      the same on the RGB view: 640x480
    <root>/<seq>/cam_T.txt, cam_RGB.txt   3x3 K of the resized images
    <root>/<seq>/Depth_T_dense/*.npy, Depth_RGB_dense/*.npy   dense GT (synthetic sets only)

Splits are fixed groups of sequences (the authors' test scripts). Sequences missing on disk
are skipped with a warning; a split with none present is an error. The stride runs over each
sequence and drops its last frame (``imgs[0:-1:step]``, SupDepth4Thermal's ViViD loader;
train 1, val 3, test 1). The sparse input is 500 GT pixels drawn at random after
augmentation: freshly each time in training, seeded by the index in evaluation so that every
evaluation sees the same points (NLSPN/CompletionFormer's NYU sampler). The GT is resampled
to the image grid with nearest neighbour for ``gt``; evaluation splits also carry it as
stored (``gt_native``), and the metrics upsample the prediction to it.
"""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import torch

from cops.data.base import DepthDataset, FrameRef, stride
from cops.data.io import read_depth_npy, read_image
from cops.data.releases import VIVID_LISTS, VIVID_SEQUENCES, vivid_condition
from cops.data.transforms import Frame
from cops.errors import ConfigError, DataError

__all__ = [
    "VIVID_LISTS",
    "VIVID_SEQUENCES",
    "VIVID_SPARSE_POINTS",
    "VIVID_STEPS",
    "ViViDDataset",
    "vivid_condition",
    "vivid_frames",
]

log = logging.getLogger(__name__)

#: Official per-split strides (SupDepth4Thermal base config, ViViD section).
VIVID_STEPS = {"train": 1, "val": 3, "test_bright": 1, "test_dark": 1}
VIVID_SPARSE_POINTS = 500
_MOD = {"thermal": ("Thermal", "Depth_T", "cam_T.txt"), "rgb": ("RGB", "Depth_RGB", "cam_RGB.txt")}


def vivid_frames(
    root: Path, split: str, modality: str
) -> tuple[list[FrameRef], dict[str, list[str]]]:
    """Every frame of ``split`` (unstrided) and each present sequence's stems, in order."""
    if split not in VIVID_SEQUENCES:
        raise ConfigError(
            f"unknown split {split!r}; expected one of {list(VIVID_SEQUENCES)}", source="vivid"
        )
    root = Path(root)
    image_dir = _MOD[modality][0]
    refs: list[FrameRef] = []
    stems: dict[str, list[str]] = {}
    for seq in VIVID_SEQUENCES[split]:
        folder = root / seq / image_dir
        if not folder.is_dir():
            log.warning("ViViD: %s is missing; sequence %s of split %s skipped", folder, seq, split)
            continue
        names = sorted(p.stem for p in folder.glob("*.png"))
        if not names:
            raise DataError(f"{folder}: no PNG frames (sequence {seq} of split {split})")
        stems[seq] = names
        refs.extend(FrameRef(seq, s, vivid_condition(seq)) for s in names)
    if not stems:
        raise DataError(
            f"{root}: none of the sequences of split {split} is present "
            f"(expected folders {', '.join(VIVID_SEQUENCES[split])})"
        )
    return refs, stems


def cam_path(root: Path, seq: str, name: str) -> Path:
    """``<seq>/<name>``; the well-lit copy of a sequence has none and uses its source's
    (``prepare_train_data_VIVID.py`` copies only images and depth into it)."""
    path = root / seq / name
    if not path.is_file() and seq.endswith("_well_lit"):
        return root / seq.removesuffix("_well_lit") / name
    return path


def read_cam(path: Path) -> np.ndarray:
    """A 3x3 K from a whitespace-separated text file."""
    if not path.is_file():
        raise DataError(f"{path}: missing (3x3 camera intrinsics)")
    try:
        K = np.loadtxt(path, dtype=np.float64)
    except ValueError as exc:
        raise DataError(f"{path}: unreadable, expected a 3x3 matrix of numbers ({exc})") from None
    if K.shape != (3, 3):
        raise DataError(f"{path}: expected a 3x3 matrix, got shape {K.shape}")
    return K


class ViViDDataset(DepthDataset):
    """One ViViD indoor split: thermal or RGB image, 500-point sparse input, Depth GT.

    Args:
        root: the prepared ViViD root (one folder per sequence).
        split: train, val, test_bright, test_dark.
        sample_step: stride within each sequence, dropping its last frame; None = the
            official per-split stride (``VIVID_STEPS``).
        eval_resolution: ``gt`` (evaluation splits carry ``gt_native``, the GT as stored) or
            ``image`` (only the GT resampled to the image grid).
        Other arguments as ``DepthDataset``.
    """

    dataset = "vivid"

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
        all_refs, stems = vivid_frames(root, split, modality)
        step = sample_step or VIVID_STEPS[split]
        refs = [r for seq in stems for r in stride([x for x in all_refs if x.sequence == seq],
                                                   step, drop_last=True)]  # fmt: skip
        if not refs:
            raise DataError(
                f"{root}: split {split} has no frames at sample_step {step} "
                f"({len(all_refs)} frames; the stride drops each sequence's last one)"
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
        self.eval_resolution = eval_resolution
        self._image_dir, self._depth_dir, cam = _MOD[modality]
        self._K = {seq: read_cam(cam_path(root, seq, cam)) for seq in stems}
        self._dense = {seq: (root / seq / f"{self._depth_dir}_dense").is_dir() for seq in stems}

    def image_path(self, ref: FrameRef) -> Path:
        return self.root / ref.sequence / self._image_dir / f"{ref.stem}.png"

    def depth_path(self, ref: FrameRef, *, dense: bool = False) -> Path:
        folder = f"{self._depth_dir}_dense" if dense else self._depth_dir
        return self.root / ref.sequence / folder / f"{ref.stem}.npy"

    def _read_image(self, ref: FrameRef) -> np.ndarray:
        return read_image(self.image_path(ref), modality=self.modality, context=self.context(ref))

    def _read_depths(self, ref: FrameRef, shape: tuple[int, int]) -> dict[str, np.ndarray]:
        ctx = self.context(ref)
        stored = read_depth_npy(self.depth_path(ref), context=ctx)
        out = {"gt": _to_grid(stored, shape)}
        if not self.train and self.eval_resolution == "gt" and stored.shape != shape:
            out["gt_native"] = stored  # evaluated at its own resolution (docs/datasets.md §6)
        if self._dense[ref.sequence]:
            dense = read_depth_npy(self.depth_path(ref, dense=True), context=ctx)
            out["gt_dense"] = _to_grid(dense, shape)
        out["sparse"] = np.zeros(shape, np.float32)  # drawn from GT after augmentation
        return out

    def _intrinsics(self, ref: FrameRef) -> np.ndarray:
        return self._K[ref.sequence]

    def _finish_sparse(self, frame: Frame, index: int) -> Frame:
        gt = frame.depths["gt"]
        valid = np.flatnonzero(gt > 1e-4)
        # Train: the global torch RNG (seeded per worker by Lightning); eval: fixed per index.
        g = None if self.train else torch.Generator().manual_seed(self.seed * 1_000_003 + index)
        keep = valid[torch.randperm(len(valid), generator=g)[:VIVID_SPARSE_POINTS].numpy()]
        sparse = np.zeros_like(gt)
        sparse.flat[keep] = gt.flat[keep]
        return replace(frame, depths={**frame.depths, "sparse": sparse})


def _to_grid(depth: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    if depth.shape == shape:
        return depth
    return cv2.resize(depth, (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST)
