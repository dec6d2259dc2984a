"""What every dataset shares: frame references, the input chain, and ``Sample`` assembly.

A dataset subclass only says where its files are (``_read_image``, ``_read_depths``,
``_intrinsics``). This base turns one frame into a ``cops.data.Sample``::

    read (sensor units, metres) -> [train] random crop -> [train, augment] zoom, flip, jitter
    -> image: thermal raw / 2^14 -> 1-99% clip -> normalise -> 3 channels | RGB /255 -> mean/std
    (``rgb_norm``: official 0.45/0.225 or ImageNet)
    -> tensors
"""

from __future__ import annotations

import abc
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch
from torch.utils.data import Dataset

from cops.data.batch import Sample
from cops.data.io import read_depth_png
from cops.data.pseudo import cache_path
from cops.data.thermal import (
    THERMAL_SCALE,
    groupwise_bounds,
    groupwise_rearrange,
    imagewise_clip,
    normalize_rgb,
    normalize_thermal,
    rescale,
)
from cops.data.transforms import AugmentParams, Frame, jitter, random_augment, random_crop

__all__ = ["GROUP_RADIUS", "DepthDataset", "FrameRef", "stride"]

#: Group-wise thermal options use the frame and its neighbours within this many frames.
GROUP_RADIUS = 2


@dataclass(frozen=True)
class FrameRef:
    """One frame of a sequence: ``key`` = ``<sequence>/<stem>`` is unique in a dataset."""

    sequence: str
    stem: str
    condition: str

    @property
    def key(self) -> str:
        return f"{self.sequence}/{self.stem}"


def stride(refs: Sequence[FrameRef], step: int, *, drop_last: bool) -> list[FrameRef]:
    """Every ``step``-th frame of the concatenated list; MS2's loader also drops the last
    element (``sample_set[0:-1:step]``), which reproduces the paper's test counts."""
    return list(refs[0:-1:step] if drop_last else refs[::step])


class DepthDataset(Dataset[Sample], abc.ABC):
    """A split of a depth-completion dataset whose items follow ``cops.data.Sample``.

    Args:
        root: the dataset root.
        split: the split name (the dataset's ``DATASET_INFO`` lists them).
        refs: the frames of this split, after striding.
        all_refs: every frame of the split's sequences (for checking and precomputing).
        sequences: every frame stem of each sequence in order (for group-wise options).
        modality: ``thermal`` or ``rgb``.
        crop: (H, W) random training crop (train split only); None = the full frame.
        augment: zoom, flip and jitter (train split only).
        pseudo_dir: a pseudo-depth cache (``cops.data.pseudo``); None = no ``pseudo`` key.
        seed: fixes the random choices of evaluation splits (e.g. ViViD's sparse points).
        thermal_clip: ``image`` (per-image 1-99% bounds) or ``group`` (averaged over
            neighbouring frames).
        thermal_rearrange: apply the 30-bin group-wise rearrangement after clipping.
        rgb_norm: ``official`` (mean 0.45, std 0.225, SupDepth4Thermal's) or ``imagenet``.
    """

    dataset: ClassVar[str]

    def __init__(
        self,
        *,
        root: Path,
        split: str,
        refs: list[FrameRef],
        all_refs: list[FrameRef],
        sequences: dict[str, list[str]],
        modality: str,
        crop: tuple[int, int] | None,
        augment: bool,
        pseudo_dir: Path | None,
        seed: int,
        thermal_clip: str = "image",
        thermal_rearrange: bool = False,
        rgb_norm: str = "official",
    ) -> None:
        self.root = Path(root)
        self.split = split
        self.refs = refs
        self.all_refs = all_refs
        self.sequences = sequences
        self.modality = modality
        self.train = split == "train"
        self.crop = (int(crop[0]), int(crop[1])) if crop is not None else None
        self.augment = augment
        self.pseudo_dir = Path(pseudo_dir) if pseudo_dir is not None else None
        self.seed = seed
        self.thermal_clip = thermal_clip
        self.thermal_rearrange = thermal_rearrange
        self.rgb_norm = rgb_norm

    # ----- what a subclass provides -------------------------------------------------------

    @abc.abstractmethod
    def _read_image(self, ref: FrameRef) -> np.ndarray:
        """Thermal (H, W) uint16 raw counts, or RGB (H, W, 3) uint8."""

    @abc.abstractmethod
    def _read_depths(self, ref: FrameRef, shape: tuple[int, int]) -> dict[str, np.ndarray]:
        """``gt`` and, where the dataset stores them, ``sparse`` and ``gt_dense``: (H, W)
        float32 metres on the image grid."""

    @abc.abstractmethod
    def _intrinsics(self, ref: FrameRef) -> np.ndarray:
        """(3, 3) K of the image as stored."""

    def _finish_sparse(self, frame: Frame, index: int) -> Frame:
        """Hook for datasets that derive the sparse input from GT after augmentation."""
        return frame

    # ----- shared ------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self.refs)

    def context(self, ref: FrameRef) -> str:
        return f"frame {ref.key} of split {self.split}"

    def pseudo_path(self, ref: FrameRef) -> Path | None:
        if self.pseudo_dir is None:
            return None
        return cache_path(self.pseudo_dir, ref.key, self.modality)

    def missing_pseudo(self) -> list[Path]:
        """Cache files this split needs that do not exist (empty without a cache)."""
        paths = (self.pseudo_path(r) for r in self.refs)
        return [p for p in paths if p is not None and not p.is_file()]

    def read_image(self, ref: FrameRef) -> np.ndarray:
        """The stored frame: thermal (H, W) uint16 raw counts or RGB (H, W, 3) uint8."""
        return self._read_image(ref)

    def input_frame(self, index: int) -> Frame:
        """Item ``index`` in sensor units as evaluation sees it (no augmentation; ViViD's
        sparse points drawn): what ``__getitem__`` normalises."""
        return self._finish_sparse(self.load_frame(index), index)

    def check_frame(self, ref: FrameRef) -> tuple[int, int]:
        """Read every dataset file of ``ref`` that an item needs (not the pseudo-depth cache);
        a bad one raises ``DataError``. Returns the image (H, W)."""
        image = self._read_image(ref)
        shape = (int(image.shape[0]), int(image.shape[1]))
        self._read_depths(ref, shape)
        self._intrinsics(ref)
        return shape

    def load_frame(self, index: int) -> Frame:
        """The frame in sensor units with all its depth maps, before any augmentation."""
        ref = self.refs[index]
        image = self._read_image(ref)
        shape = (int(image.shape[0]), int(image.shape[1]))
        depths = self._read_depths(ref, shape)
        pseudo = self.pseudo_path(ref)
        if pseudo is not None:
            depths["pseudo"] = read_depth_png(
                pseudo,
                shape=shape,
                context=f"{self.context(ref)}; write the cache with `cops-sweep pseudo-depth`",
            )
        return Frame(
            image=image.astype(np.float32),
            depths=depths,
            K=np.asarray(self._intrinsics(ref), dtype=np.float64),
        )

    def __getitem__(self, index: int) -> Sample:
        ref = self.refs[index]
        frame = self.load_frame(index)
        params: AugmentParams | None = None
        if self.train and self.crop is not None:
            frame = random_crop(frame, self.crop)
        if self.train and self.augment:
            frame, params = random_augment(frame, modality=self.modality)
        frame = self._finish_sparse(frame, index)
        if self.modality == "thermal":
            image = self._thermal_input(frame.image, index, params)
        else:
            image = normalize_rgb(frame.image, norm=self.rgb_norm)
        sample: Sample = {
            "image": torch.from_numpy(image),  # (3, H, W)
            "sparse": _depth_tensor(frame.depths["sparse"]),  # (1, H, W)
            "gt": _depth_tensor(frame.depths["gt"]),
            "K": torch.from_numpy(frame.K.astype(np.float32)),  # (3, 3)
            "condition": ref.condition,
            "frame": ref.key,
        }
        for key in ("pseudo", "gt_dense", "gt_native"):
            if key in frame.depths:
                sample[key] = _depth_tensor(frame.depths[key])
        return sample

    def _thermal_input(
        self, raw: np.ndarray, index: int, params: AugmentParams | None
    ) -> np.ndarray:
        """(H, W) raw counts -> (3, H, W) normalised network input."""
        x = raw / THERMAL_SCALE
        group = self._group(index, params) if self._needs_group else None
        if group is None:
            return normalize_thermal(imagewise_clip(x))
        if self.thermal_clip == "group":
            lo, hi = groupwise_bounds(group)
            x01, group01 = rescale(x, lo, hi), rescale(group, lo, hi)
        else:
            x01, group01 = imagewise_clip(x), np.stack([imagewise_clip(g) for g in group])
        if self.thermal_rearrange:
            x01 = groupwise_rearrange(x01, group01, bins=30)
        return normalize_thermal(x01)

    def _position(self, ref: FrameRef) -> int:
        """Index of ``ref`` in its sequence (a lazily built lookup: sequences are long)."""
        if not hasattr(self, "_positions"):
            self._positions = {
                (seq, stem): i
                for seq, stems in self.sequences.items()
                for i, stem in enumerate(stems)
            }
        return self._positions[(ref.sequence, ref.stem)]

    @property
    def _needs_group(self) -> bool:
        return self.modality == "thermal" and (
            self.thermal_clip == "group" or self.thermal_rearrange
        )

    def _group(self, index: int, params: AugmentParams | None) -> np.ndarray:
        """(G, H, W) the frame's temporal neighbours as raw / 2^14, with the same jitter."""
        ref = self.refs[index]
        stems = self.sequences[ref.sequence]
        k = self._position(ref)
        images = []
        for stem in stems[max(0, k - GROUP_RADIUS) : k + GROUP_RADIUS + 1]:
            img = self._read_image(replace(ref, stem=stem)).astype(np.float32)
            if params is not None:
                img = jitter(
                    img, modality="thermal", brightness=params.brightness, contrast=params.contrast
                )
            images.append(img / THERMAL_SCALE)
        shapes = {im.shape for im in images}
        if len(shapes) > 1:
            h, w = images[0].shape
            images = [im[:h, :w] for im in images]
        return np.stack(images)


def _depth_tensor(depth: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32))[None]  # (1, H, W)
