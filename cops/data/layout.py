"""Layout manifests of the real MS2 and ViViD releases, and a file-by-file conformance check.

The manifests say what the official loaders open and in which form, written from the
datasets' documentation and the authors' code (docs/datasets.md §1, §2 and §6 name each
file), never from our synthetic writer: ``cops-sweep data check --strict`` runs them on a
user's download as on a synthetic tree.

``check_layout("ms2", root)`` returns every problem it finds, one line each (``<path>:
<what is wrong>, expected <what the release has>``); an empty list means the tree conforms.
It reads every file it names, so on a full download it takes as long as reading the data.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from cops.errors import DataError

__all__ = [
    "MANIFESTS",
    "MS2_CALIB_KEYS",
    "MS2_CALIB_OPTIONAL_KEYS",
    "MS2_OFFICIAL_LISTS",
    "VIVID_OFFICIAL_LISTS",
    "VIVID_SENSOR_SCALE",
    "Manifest",
    "Rule",
    "check_layout",
]

#: MS2 split list -> the official sequence names (MS2 dataset repository, ``MS2dataset/``).
MS2_OFFICIAL_LISTS: dict[str, tuple[str, ...]] = {
    "train_list.txt": (
        "_2021-08-06-10-59-33",
        "_2021-08-06-11-37-46",
        "_2021-08-06-17-21-04",
        "_2021-08-06-17-44-55",
        "_2021-08-13-16-50-57",
        "_2021-08-13-17-06-04",
        "_2021-08-13-21-36-10",
        "_2021-08-13-22-36-41",
    ),
    "val_list.txt": ("_2021-08-13-16-08-46", "_2021-08-13-16-14-48", "_2021-08-13-21-58-13"),
    "test_day_list.txt": (
        "_2021-08-06-11-23-45",
        "_2021-08-13-15-46-56",
        "_2021-08-13-16-31-10",
    ),
    "test_night_list.txt": (
        "_2021-08-13-21-18-04",
        "_2021-08-13-22-03-03",
        "_2021-08-13-22-16-02",
    ),
    "test_rainy_list.txt": (
        "_2021-08-06-16-19-00",
        "_2021-08-06-16-45-28",
        "_2021-08-06-16-59-13",
    ),
}
#: ``calib.npy`` keys the official loaders read, with their shapes (translations in mm).
MS2_CALIB_KEYS: dict[str, tuple[int, ...]] = {
    **{f"K_{m}L": (3, 3) for m in ("rgb", "nir", "thr")},
    **{f"R_{m}R": (3, 3) for m in ("rgb", "nir", "thr")},
    **{f"T_{m}R": (3, 1) for m in ("rgb", "nir", "thr")},
    "R_nir2thr": (3, 3),
    "T_nir2thr": (3, 1),
    "R_nir2rgb": (3, 3),
    "T_nir2rgb": (3, 1),
}
#: Keys no official loader reads but third-party scripts do (the right cameras' K of the
#: rectified pairs, equal to the left ones); checked when present.
MS2_CALIB_OPTIONAL_KEYS: dict[str, tuple[int, ...]] = {
    f"K_{m}R": (3, 3) for m in ("rgb", "nir", "thr")
}
#: ViViD split files (ThermalMonoDepth ``prepare_train_data_VIVID.py``) -> official names.
VIVID_OFFICIAL_LISTS: dict[str, tuple[str, ...]] = {
    "train_indoor.txt": (
        "indoor_aggresive_global",
        "indoor_unstable_local",
        "indoor_robust_global",
        "indoor_robust_local",
        "indoor_unstable_global",
    ),
    "val_indoor.txt": ("indoor_robust_dark", "indoor_aggresive_local"),
    "test_indoor.txt": (
        "indoor_robust_dark",
        "indoor_robust_varying",
        "indoor_aggresive_dark",
        "indoor_unstable_dark",
        "indoor_aggresive_local",
    ),
    "train_outdoor.txt": ("outdoor_robust_day1", "outdoor_robust_day2"),
    "val_outdoor.txt": ("outdoor_robust_night1",),
    "test_outdoor.txt": ("outdoor_robust_night1", "outdoor_robust_night2"),
}
#: ViViD GT is saved unresized: sensor (H, W) / prepared image (H, W). Thermal 640x512 and
#: RGB 640x480 sensors; the preparation script resizes the images (not the depth) to 320x256.
VIVID_SENSOR_SCALE = {"Thermal": (512 / 256, 640 / 320), "RGB": (480 / 256, 640 / 320)}

_THERMAL_MAX = 2**14  # raw 14-bit counts in a uint16 PNG


@dataclass(frozen=True)
class Rule:
    """One file pattern of a release.

    Attributes:
        pattern: path under the root with ``{seq}``, ``{mod}`` and ``{frame}`` placeholders.
        kind: ``png``, ``npy``, ``matrix`` (whitespace-separated numbers) or ``calib``.
        dtype: ``uint8``, ``uint16`` or ``float`` (npy); None for text files.
        channels: 1 or 3 (images).
        shape: what the (H, W) must equal: ``image`` (the frame of the same sequence and
            modality), ``sensor`` (ViViD's unresized GT) or None.
        numbers: the count of numbers per file (``matrix``; ``-12`` = 12 per line, one line
            per frame).
        scale: ``depth256`` (uint16 metres x 256), ``thermal14`` (raw 14-bit counts),
            ``metres`` (float metres) or None.
        mods: the modality folders it exists for (``{mod}``).
        source: the official file that reads it.
    """

    pattern: str
    kind: str
    dtype: str | None = None
    channels: int | None = None
    shape: str | None = None
    numbers: int | None = None
    scale: str | None = None
    mods: tuple[str, ...] = ("",)
    source: str = ""


@dataclass(frozen=True)
class Manifest:
    """A release: its split files (-> official names) and its per-sequence/per-frame rules."""

    dataset: str
    lists: dict[str, tuple[str, ...]]
    sequence_rules: tuple[Rule, ...]
    frame_rules: tuple[Rule, ...]
    #: the folder whose PNGs define a sequence's frames, per modality
    frames_of: str
    plausible_m: tuple[float, float]  # median valid depth of a frame, metres
    skip_rules: dict[str, tuple[str, ...]] = field(default_factory=dict)


_MS2_MODS = ("thr", "rgb", "nir")
_MS2_SRC = "MS2 DataLoader_MS2 / SupDepth4Thermal dataloaders/loaders/MS2_dataset.py"
_MS2 = Manifest(
    dataset="ms2",
    lists=MS2_OFFICIAL_LISTS,
    sequence_rules=(Rule("sync_data/{seq}/calib.npy", "calib", source=_MS2_SRC),),
    frame_rules=(
        Rule("sync_data/{seq}/thr/{side}/{frame}.png", "png", "uint16", 1, "image",
             scale="thermal14", mods=("thr",), source=_MS2_SRC),
        Rule("sync_data/{seq}/rgb/{side}/{frame}.png", "png", "uint8", 3, "image",
             mods=("rgb",), source=_MS2_SRC),
        Rule("sync_data/{seq}/nir/{side}/{frame}.png", "png", "uint8", 1, "image",
             mods=("nir",), source=_MS2_SRC),
        Rule("proj_depth/{seq}/{mod}/depth/{frame}.png", "png", "uint16", 1, "image",
             scale="depth256", mods=_MS2_MODS, source=_MS2_SRC),
        Rule("proj_depth/{seq}/{mod}/depth_filtered/{frame}.png", "png", "uint16", 1, "image",
             scale="depth256", mods=_MS2_MODS, source=_MS2_SRC),
        Rule("odom/{seq}/{mod}/{frame}.txt", "matrix", numbers=16, mods=_MS2_MODS,
             source=_MS2_SRC + " (Odometry, MultiPose)"),
    ),
    frames_of="sync_data/{seq}/{mod}/img_left",
    plausible_m=(1.0, 200.0),
)  # fmt: skip

_VIVID_SRC = "SupDepth4Thermal dataloaders/loaders/ViViD_dataset.py"
_VIVID = Manifest(
    dataset="vivid",
    lists=VIVID_OFFICIAL_LISTS,
    sequence_rules=(
        Rule("{seq}/cam_T.txt", "matrix", numbers=9, source=_VIVID_SRC),
        Rule("{seq}/cam_RGB.txt", "matrix", numbers=9, source=_VIVID_SRC),
        Rule("{seq}/Tr_T2RGB.txt", "matrix", numbers=16, source=_VIVID_SRC),
        Rule("{seq}/poses_T.txt", "matrix", numbers=-12, source=_VIVID_SRC + " (MultiPose)"),
        Rule("{seq}/poses_RGB.txt", "matrix", numbers=-12, source=_VIVID_SRC + " (MultiPose)"),
    ),
    frame_rules=(
        Rule("{seq}/Thermal/{frame}.png", "png", "uint16", 1, "image", scale="thermal14",
             mods=("Thermal",), source=_VIVID_SRC),
        Rule("{seq}/RGB/{frame}.png", "png", "uint8", 3, "image", mods=("RGB",),
             source=_VIVID_SRC),
        Rule("{seq}/Depth_T/{frame}.npy", "npy", "float", shape="sensor", scale="metres",
             mods=("Thermal",), source=_VIVID_SRC + "; ThermalMonoDepth eval_vivid/eval_depth.py"),
        Rule("{seq}/Depth_RGB/{frame}.npy", "npy", "float", shape="sensor", scale="metres",
             mods=("RGB",), source=_VIVID_SRC),
    ),
    frames_of="{seq}/{mod}",
    plausible_m=(0.1, 20.0),
    # The preparation script copies the well-lit frames of indoor_robust_varying into their
    # own folder with images and depth only.
    skip_rules={"_well_lit": ("cam_T.txt", "cam_RGB.txt", "Tr_T2RGB.txt", "poses_")},
)  # fmt: skip

MANIFESTS: dict[str, Manifest] = {"ms2": _MS2, "vivid": _VIVID}


# ---------------------------------------------------------------------------------------------
# the check
# ---------------------------------------------------------------------------------------------


def check_layout(dataset: str, root: Path | str, *, max_frames: int | None = None) -> list[str]:
    """Every problem of ``root`` against the ``dataset`` manifest; [] when it conforms.

    Args:
        dataset: ``ms2`` or ``vivid``.
        root: the dataset root.
        max_frames: check only the first frames of each sequence (None = all).
    """
    if dataset not in MANIFESTS:
        raise DataError(f"unknown dataset {dataset!r}; expected one of {sorted(MANIFESTS)}")
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: not a folder (expected a {dataset} dataset root)")
    m = MANIFESTS[dataset]
    problems: list[str] = []
    sequences = _check_lists(m, root, problems)
    for seq in sequences:
        _check_sequence(m, root, seq, problems, max_frames)
    if dataset == "vivid":  # evaluated by the official test scripts, beside the split files
        extra = root / "indoor_robust_varying_well_lit"
        if extra.is_dir():
            _check_sequence(m, root, extra.name, problems, max_frames)
    return problems


def _check_lists(m: Manifest, root: Path, problems: list[str]) -> list[str]:
    seen: dict[str, None] = {}
    for name, official in m.lists.items():
        path = root / name
        if not path.is_file():
            problems.append(f"{path}: missing (split file listing {', '.join(official)})")
            continue
        text = path.read_text()
        if text and not text.endswith("\n"):
            problems.append(
                f"{path}: last line has no newline (the official loaders cut one character "
                "off every line)"
            )
        for line in text.splitlines():
            seq = line.strip()
            if not seq:
                continue
            if seq not in official:
                problems.append(
                    f"{path}: lists {seq!r}, expected only official names ({', '.join(official)})"
                )
                continue
            folder = root / "sync_data" / seq if m.dataset == "ms2" else root / seq
            if not folder.is_dir():
                problems.append(f"{folder}: missing (sequence listed in {name})")
                continue
            seen[seq] = None
    return list(seen)


def _skipped(m: Manifest, seq: str, pattern: str) -> bool:
    return any(
        seq.endswith(suffix) and any(part in pattern for part in parts)
        for suffix, parts in m.skip_rules.items()
    )


def _check_sequence(
    m: Manifest, root: Path, seq: str, problems: list[str], max_frames: int | None
) -> None:
    for rule in m.sequence_rules:
        if _skipped(m, seq, rule.pattern):
            continue
        path = root / rule.pattern.format(seq=seq)
        if rule.kind == "calib":
            problems.extend(_check_calib(path))
        else:
            frames = len(_frames(m, root, seq, "Thermal")) if rule.numbers == -12 else 0
            problems.extend(_check_matrix(path, rule.numbers or 0, frames=frames))
    mods = {mod for rule in m.frame_rules for mod in rule.mods}
    stems = {mod: _frames(m, root, seq, mod) for mod in sorted(mods)}
    for mod, names in stems.items():
        if not names:
            problems.append(f"{root / m.frames_of.format(seq=seq, mod=mod)}: no PNG frames")
    reference = next((v for v in stems.values() if v), [])
    for mod, names in stems.items():
        if names and names != reference:
            problems.append(
                f"{root / m.frames_of.format(seq=seq, mod=mod)}: frames differ from the other "
                f"cameras' ({len(names)} vs {len(reference)}; the loaders pair them by name)"
            )
    image_shape: dict[str, tuple[int, int]] = {}
    for stem in reference[:max_frames]:
        for rule in m.frame_rules:
            for mod in rule.mods:
                for side in ("img_left", "img_right") if "{side}" in rule.pattern else ("",):
                    path = root / rule.pattern.format(seq=seq, mod=mod, frame=stem, side=side)
                    _check_file(m, rule, path, mod, image_shape, problems)


def _frames(m: Manifest, root: Path, seq: str, mod: str) -> list[str]:
    if m.dataset == "ms2" and mod == "Thermal":
        mod = "thr"
    folder = root / m.frames_of.format(seq=seq, mod=mod)
    return sorted(p.stem for p in folder.glob("*.png")) if folder.is_dir() else []


def _check_file(
    m: Manifest,
    rule: Rule,
    path: Path,
    mod: str,
    image_shape: dict[str, tuple[int, int]],
    problems: list[str],
) -> None:
    if rule.kind == "matrix":
        problems.extend(_check_matrix(path, rule.numbers or 0))
        return
    if not path.is_file():
        problems.append(f"{path}: missing ({rule.source})")
        return
    if rule.kind == "png":
        data = np.fromfile(str(path), dtype=np.uint8)
        a = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
        if a is None:
            problems.append(f"{path}: unreadable PNG")
            return
        channels = 1 if a.ndim == 2 else a.shape[2]
        if str(a.dtype) != rule.dtype or channels != rule.channels:
            problems.append(
                f"{path}: {a.dtype} with {channels} channel(s), expected {rule.dtype} with "
                f"{rule.channels}"
            )
            return
    else:
        try:
            a = np.load(path, allow_pickle=False)
        except (ValueError, OSError, EOFError) as exc:
            problems.append(f"{path}: unreadable .npy ({exc})")
            return
        if a.ndim == 3 and a.shape[-1] == 1:
            a = a[..., 0]
        if a.ndim != 2 or not np.issubdtype(a.dtype, np.floating):
            problems.append(f"{path}: {a.dtype} {a.shape}, expected a 2-D float array of metres")
            return
    problems.extend(_check_values(m, rule, path, a))
    hw = (int(a.shape[0]), int(a.shape[1]))
    want: tuple[int, int] | None = image_shape.get(mod)
    if rule.kind == "png" and rule.scale != "depth256":
        want = image_shape.setdefault(mod, hw)  # the first image fixes the sequence's size
    if want is None:
        return
    if rule.shape == "sensor":
        sy, sx = VIVID_SENSOR_SCALE[mod]
        want = (round(want[0] * sy), round(want[1] * sx))
    if hw != want:
        what = (
            "the sensor resolution (saved unresized)" if rule.shape == "sensor" else "the image's"
        )
        problems.append(f"{path}: shape {hw[0]}x{hw[1]}, expected {want[0]}x{want[1]} ({what})")


def _check_values(m: Manifest, rule: Rule, path: Path, a: np.ndarray) -> Iterator[str]:
    if rule.scale == "thermal14" and int(a.max()) >= _THERMAL_MAX:
        yield f"{path}: raw value {int(a.max())}, expected 14-bit thermal counts (< 16384)"
    if rule.scale in ("depth256", "metres"):
        valid = a[(a > 0) & np.isfinite(a)] if a.dtype.kind == "f" else a[a > 0]
        if valid.size == 0:
            return
        metres = valid / 256.0 if rule.scale == "depth256" else valid
        med = float(np.median(metres))
        lo, hi = m.plausible_m
        if not lo <= med <= hi:
            unit = "uint16 metres x 256" if rule.scale == "depth256" else "float metres"
            yield f"{path}: median depth {med:.3g} m, expected {lo:g}-{hi:g} m ({unit})"


def _check_matrix(path: Path, numbers: int, *, frames: int = 0) -> list[str]:
    if not path.is_file():
        return [f"{path}: missing"]
    try:
        a = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except ValueError as exc:
        return [f"{path}: unreadable numbers ({exc})"]
    if numbers < 0:
        if a.shape[1] != -numbers or a.shape[0] < frames:
            return [
                f"{path}: {a.shape[0]}x{a.shape[1]} numbers, expected {-numbers} a line for "
                f"each of the {frames} frames"
            ]
        return []
    if a.size != numbers:
        return [f"{path}: {a.size} numbers, expected {numbers}"]
    if numbers == 16 and not np.allclose(a.reshape(4, 4)[3], [0, 0, 0, 1]):
        return [f"{path}: last row {a.reshape(4, 4)[3].tolist()}, expected [0, 0, 0, 1]"]
    return []


def _check_calib(path: Path) -> list[str]:
    if not path.is_file():
        return [f"{path}: missing (calibration)"]
    try:
        calib = np.load(path, allow_pickle=True).item()
    except (ValueError, OSError, EOFError, AttributeError) as exc:
        return [f"{path}: unreadable calib.npy, expected a pickled dict ({exc})"]
    if not isinstance(calib, dict):
        return [f"{path}: holds a {type(calib).__name__}, expected a dict"]
    out = []
    for key, shape in MS2_CALIB_KEYS.items():
        if key not in calib:
            out.append(f"{path}: missing key {key} (expected shape {shape})")
    for key, shape in {**MS2_CALIB_KEYS, **MS2_CALIB_OPTIONAL_KEYS}.items():
        if key in calib and np.shape(calib[key]) != shape:
            out.append(f"{path}: {key} has shape {np.shape(calib[key])}, expected {shape}")
    return out
