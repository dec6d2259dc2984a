"""MS2 beyond depth completion: stereo pairs and odometry snippets, and a reader per camera.

The same tree serves the group's other tasks as the MS2 dataset's own loader modes do
(``StereoMatch`` and ``Odometry`` of ``DataLoader_MS2``; docs/datasets.md §1). Training in
cops stays depth completion (``cops.data.ms2``); these loaders give raw sensor values and
leave normalisation to the task.

- ``read_ms2_image(root, seq, camera, side, stem)``: ``thr`` (H, W) uint16 raw counts,
  ``rgb`` (H, W, 3) uint8 RGB, ``nir`` (H, W) uint8.
- ``MS2StereoDataset``: left and right images of one camera with the disparity of
  ``depth_filtered`` from the calibration, ``focal * baseline / depth`` (0 = no depth).
- ``MS2OdometryDataset``: ``length`` consecutive frames with their ``odom`` poses (4x4, each
  relative to the sequence's first frame).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from cops.data.base import FrameRef, stride
from cops.data.io import read_depth_png, read_image
from cops.data.ms2 import MS2_STEPS, load_calib, ms2_frames
from cops.errors import ConfigError, DataError

__all__ = [
    "MS2_CAMERAS",
    "MS2_TASKS",
    "MS2OdometryDataset",
    "MS2StereoDataset",
    "StereoCalib",
    "depth_to_disparity",
    "read_ms2_image",
    "read_odom",
    "read_stereo_calib",
]

#: MS2 camera folder -> the ``read_image`` modality of its frames.
MS2_CAMERAS = {"thr": "thermal", "rgb": "rgb", "nir": "nir"}
_MIN_DEPTH = 1e-3  # metres: less is "no depth" (the official ``depth2disp``)


def _camera(camera: str) -> str:
    if camera not in MS2_CAMERAS:
        raise ConfigError(
            f"unknown MS2 camera {camera!r}; expected one of {list(MS2_CAMERAS)}", field="camera"
        )
    return MS2_CAMERAS[camera]


def read_ms2_image(root: Path, seq: str, camera: str, side: str, stem: str) -> np.ndarray:
    """``sync_data/<seq>/<camera>/img_<side>/<stem>.png`` checked against its camera's format:
    ``thr`` (H, W) uint16, ``rgb`` (H, W, 3) uint8 RGB, ``nir`` (H, W) uint8."""
    if side not in ("left", "right"):
        raise ConfigError(f"expected left or right, got {side!r}", field="side")
    path = Path(root) / "sync_data" / seq / camera / f"img_{side}" / f"{stem}.png"
    return read_image(path, modality=_camera(camera), context=f"{camera} {side} of {seq}")


@dataclass(frozen=True)
class StereoCalib:
    """A rectified pair: ``K`` (3, 3) of the left camera, ``baseline`` in metres, and
    ``left_to_right`` (3, 4) in metres (``calib.npy``'s ``R_*R``, ``T_*R`` / 1000)."""

    K: np.ndarray
    baseline: float
    left_to_right: np.ndarray


def read_stereo_calib(path: Path, camera: str) -> StereoCalib:
    """The stereo calibration of ``camera`` from an MS2 ``calib.npy`` (translations in mm)."""
    _camera(camera)
    calib = load_calib(path, wanted=f"calibration of the {camera} pair")
    keys = (f"K_{camera}L", f"R_{camera}R", f"T_{camera}R")
    missing = [k for k in keys if not isinstance(calib, dict) or k not in calib]
    if missing:
        raise DataError(f"{path}: missing key {missing[0]} (the {camera} stereo pair)")
    K = np.asarray(calib[keys[0]], np.float64)
    R = np.asarray(calib[keys[1]], np.float64)
    T = np.asarray(calib[keys[2]], np.float64).reshape(3, 1) * 1e-3  # mm -> m
    if K.shape != (3, 3) or R.shape != (3, 3):
        raise DataError(f"{path}: {keys[0]} and {keys[1]} must be 3x3")
    return StereoCalib(K=K, baseline=float(abs(T[0, 0])), left_to_right=np.hstack([R, T]))


def depth_to_disparity(depth: np.ndarray, *, focal: float, baseline: float) -> np.ndarray:
    """(H, W) metres -> disparity in pixels, ``focal * baseline / depth``; 0 where there is no
    depth (below 1 mm), as the official ``depth2disp``."""
    d = np.asarray(depth, np.float32)
    disp = np.float32(focal * baseline) / np.where(d < _MIN_DEPTH, 1.0, d)
    return np.where(d < _MIN_DEPTH, 0.0, disp).astype(np.float32)


def read_odom(path: Path) -> np.ndarray:
    """A (4, 4) pose of ``odom/<seq>/<camera>/<frame>.txt`` (16 numbers)."""
    if not path.is_file():
        raise DataError(f"{path}: missing (odometry pose, 16 numbers)")
    try:
        a = np.loadtxt(path, dtype=np.float64)
    except ValueError as exc:
        raise DataError(f"{path}: unreadable, expected 16 numbers ({exc})") from None
    if a.size != 16:
        raise DataError(f"{path}: {a.size} numbers, expected 16 (a 4x4 pose)")
    return a.reshape(4, 4)


def _image_tensor(img: np.ndarray) -> torch.Tensor:
    a = img.astype(np.float32)
    return torch.from_numpy(a[None] if a.ndim == 2 else a.transpose(2, 0, 1).copy())  # (C, H, W)


def _frames(root: Path, split: str, camera: str) -> tuple[list[FrameRef], dict[str, list[str]]]:
    return ms2_frames(root, split, _camera(camera))


class MS2StereoDataset(Dataset[dict[str, object]]):
    """One MS2 split as rectified stereo pairs of one camera (``StereoMatch`` mode).

    Items: ``left``, ``right`` (C, H, W) float32 in sensor units (thermal counts, 0-255),
    ``depth`` (1, H, W) metres (``depth_filtered``), ``disparity`` (1, H, W) pixels,
    ``K`` (3, 3), ``baseline`` (m), ``focal`` (px), ``frame``.

    Args:
        root: the MS2 root.
        split: train, val, test_day, test_night, test_rain.
        camera: ``thr``, ``rgb`` or ``nir``.
        sample_step: stride over the concatenated frames, dropping the last one; None = the
            official per-split stride.
    """

    def __init__(
        self, root: Path, *, split: str, camera: str = "thr", sample_step: int | None = None
    ) -> None:
        self.root, self.camera = Path(root), camera
        all_refs, stems = _frames(self.root, split, camera)
        self.refs = stride(all_refs, sample_step or MS2_STEPS[split], drop_last=True)
        self.calib = {
            seq: read_stereo_calib(self.root / "sync_data" / seq / "calib.npy", camera)
            for seq in stems
        }

    def __len__(self) -> int:
        return len(self.refs)

    def __getitem__(self, index: int) -> dict[str, object]:
        ref = self.refs[index]
        left = read_ms2_image(self.root, ref.sequence, self.camera, "left", ref.stem)
        right = read_ms2_image(self.root, ref.sequence, self.camera, "right", ref.stem)
        if left.shape != right.shape:
            raise DataError(
                f"{self.root}/sync_data/{ref.sequence}/{self.camera}: left and right of "
                f"{ref.stem} differ in shape ({left.shape} vs {right.shape})"
            )
        path = self.root / "proj_depth" / ref.sequence / self.camera / "depth_filtered"
        depth = read_depth_png(
            path / f"{ref.stem}.png", shape=left.shape[:2], context=f"frame {ref.key}"
        )
        cal = self.calib[ref.sequence]
        focal = float(cal.K[0, 0])
        disp = depth_to_disparity(depth, focal=focal, baseline=cal.baseline)
        return {
            "left": _image_tensor(left),
            "right": _image_tensor(right),
            "depth": torch.from_numpy(depth)[None],  # (1, H, W)
            "disparity": torch.from_numpy(disp)[None],  # (1, H, W)
            "K": torch.from_numpy(cal.K.astype(np.float32)),
            "baseline": cal.baseline,
            "focal": focal,
            "frame": ref.key,
        }


class MS2OdometryDataset(Dataset[dict[str, object]]):
    """One MS2 split as snippets of ``length`` frames with their poses (``Odometry`` mode).

    Snippets are centred on every frame that has ``(length - 1) // 2 * interval`` neighbours
    on each side within its sequence; the stride then runs over the concatenated snippets and
    drops the last one, as the official ``crawl_folders_pose``. Items: ``images`` (L, C, H, W)
    float32 sensor units, ``poses`` (L, 4, 4) float64 (each relative to the sequence's first
    frame), ``K`` (3, 3), ``frames`` (L keys).
    """

    def __init__(
        self,
        root: Path,
        *,
        split: str,
        camera: str = "thr",
        length: int = 3,
        interval: int = 1,
        sample_step: int | None = None,
    ) -> None:
        if length < 1 or interval < 1:
            raise ConfigError(f"expected length, interval >= 1, got {length}, {interval}")
        self.root, self.camera = Path(root), camera
        _, stems = _frames(self.root, split, camera)
        half = (length - 1) // 2 * interval
        shifts = [interval * i for i in range(-((length - 1) // 2), (length - 1) // 2 + 1)]
        snippets = [
            [(seq, names[i + s]) for s in shifts]
            for seq, names in stems.items()
            for i in range(half, len(names) - half)
        ]
        self.snippets = snippets[0 : -1 : sample_step or MS2_STEPS[split]]
        self.K = {
            seq: read_stereo_calib(self.root / "sync_data" / seq / "calib.npy", camera).K
            for seq in stems
        }

    def __len__(self) -> int:
        return len(self.snippets)

    def __getitem__(self, index: int) -> dict[str, object]:
        snippet = self.snippets[index]
        images = [read_ms2_image(self.root, seq, self.camera, "left", s) for seq, s in snippet]
        poses = [
            read_odom(self.root / "odom" / seq / self.camera / f"{s}.txt") for seq, s in snippet
        ]
        seq = snippet[0][0]
        return {
            "images": torch.stack([_image_tensor(im) for im in images]),  # (L, C, H, W)
            "poses": torch.from_numpy(np.stack(poses)),  # (L, 4, 4)
            "K": torch.from_numpy(self.K[seq].astype(np.float32)),
            "frames": [f"{seq}/{s}" for seq, s in snippet],
        }


#: Loader modes beyond depth completion (which is ``cops.data.build_dataset``).
MS2_TASKS = {"stereo": MS2StereoDataset, "odometry": MS2OdometryDataset}
