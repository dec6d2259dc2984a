"""The synthetic all-day set: the documented layout file for file, formats, physics, safety."""

from __future__ import annotations

import json
import multiprocessing as mp
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np
import pytest

from cops.config import SynthSpec
from cops.data import write_synthetic
from cops.data.ms2 import MS2_LIST_FILES, MS2_SEQUENCES
from cops.data.synth import (
    MARKER,
    _each_sequence,
    _ensure,
    _write_ms2_sequence,
    _write_vivid_sequence,
    allocate,
    ensure_synthetic,
)
from cops.data.thermal import raw_to_celsius
from cops.data.vivid import VIVID_LISTS, VIVID_SEQUENCES
from cops.errors import DataError


def _tree(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*") if p.is_file()}


def _stems(folder: Path, ext: str = ".png") -> list[str]:
    return sorted(p.stem for p in folder.glob(f"*{ext}"))


# --- the layout of docs/datasets.md §1, §2 and §5, rebuilt independently of the writer -------


def _expected_ms2(root: Path) -> set[str]:
    files = {*MS2_LIST_FILES.values(), MARKER, "pseudo_depth/synthetic/model.json"}
    seqs = {s for name in MS2_LIST_FILES.values() for s in (root / name).read_text().split()}
    for seq in seqs:
        files.add(f"sync_data/{seq}/calib.npy")
        stems = _stems(root / "sync_data" / seq / "thr" / "img_left")
        assert stems and stems == [f"{i:06d}" for i in range(len(stems))]
        for stem in stems:
            for mod in ("thr", "rgb", "nir"):
                for side in ("img_left", "img_right"):
                    files.add(f"sync_data/{seq}/{mod}/{side}/{stem}.png")
                for kind in ("depth", "depth_filtered", "depth_dense"):
                    files.add(f"proj_depth/{seq}/{mod}/{kind}/{stem}.png")
                files.add(f"odom/{seq}/{mod}/{stem}.txt")
            for cache in ("thermal", "rgb"):
                files.add(f"pseudo_depth/synthetic/{seq}/{cache}/{stem}.png")
    return files


def _expected_vivid(root: Path) -> set[str]:
    files = {MARKER, "pseudo_depth/synthetic/model.json", *VIVID_LISTS}
    known = {s for group in VIVID_SEQUENCES.values() for s in group} | {"indoor_robust_varying"}
    seqs = {p.name for p in root.iterdir() if p.is_dir() and p.name != "pseudo_depth"}
    assert seqs <= known
    for seq in seqs:
        if not seq.endswith("_well_lit"):  # the preparation script copies images and depth
            for name in ("cam_T.txt", "cam_RGB.txt", "Tr_T2RGB.txt", "poses_T.txt"):
                files.add(f"{seq}/{name}")
            files.add(f"{seq}/poses_RGB.txt")
        for stem in _stems(root / seq / "Thermal"):
            files |= {f"{seq}/Thermal/{stem}.png", f"{seq}/RGB/{stem}.png"}
            for d in ("Depth_T", "Depth_RGB", "Depth_T_dense", "Depth_RGB_dense"):
                files.add(f"{seq}/{d}/{stem}.npy")
            files |= {f"pseudo_depth/synthetic/{seq}/{m}/{stem}.png" for m in ("thermal", "rgb")}
    return files


def test_ms2_tree_matches_the_documented_layout_file_for_file(ms2_root: Path) -> None:
    assert _tree(ms2_root) == _expected_ms2(ms2_root)
    for split, name in MS2_LIST_FILES.items():  # real names, in the official order
        listed = (ms2_root / name).read_text().split()
        assert listed and listed == [s for s in MS2_SEQUENCES[split] if s in listed]


def test_vivid_tree_matches_the_documented_layout_file_for_file(vivid_root: Path) -> None:
    assert _tree(vivid_root) == _expected_vivid(vivid_root)
    present = {p.name for p in vivid_root.iterdir() if p.is_dir()} - {"pseudo_depth"}
    ours = {s for g in VIVID_SEQUENCES.values() for s in g}
    assert present == ours | {"indoor_robust_varying"}  # 30 frames: all 10, and the source
    for name, official in VIVID_LISTS.items():  # only what exists, in the official order
        listed = (vivid_root / name).read_text().splitlines()
        assert listed == [s for s in official if s in present]
    assert (vivid_root / "test_outdoor.txt").read_text() == ""  # no outdoor sequence written


def test_ms2_formats(ms2_root: Path) -> None:
    seq = (ms2_root / "test_rainy_list.txt").read_text().split()[0]
    thr = cv2.imread(str(ms2_root / f"sync_data/{seq}/thr/img_left/000000.png"), -1)
    rgb = cv2.imread(str(ms2_root / f"sync_data/{seq}/rgb/img_left/000000.png"), -1)
    assert thr.dtype == np.uint16 and thr.shape == (64, 160)
    assert rgb.dtype == np.uint8 and rgb.shape == (96, 306, 3)
    celsius = raw_to_celsius(thr)
    assert celsius.min() > -45 and celsius.max() < 60  # radiometric counts of a real scene
    for kind in ("depth", "depth_filtered", "depth_dense"):
        png = cv2.imread(str(ms2_root / f"proj_depth/{seq}/thr/{kind}/000000.png"), -1)
        assert png.dtype == np.uint16 and png.shape == (64, 160)
    calib = np.load(ms2_root / f"sync_data/{seq}/calib.npy", allow_pickle=True).item()
    for key in ("K_rgbL", "K_nirL", "K_thrL", "K_rgbR", "K_nirR", "K_thrR"):
        assert calib[key].shape == (3, 3)
    assert np.array_equal(calib["K_thrR"], calib["K_thrL"])  # rectified pairs
    for key in (
        "R_thrR",
        "T_thrR",
        "R_rgbR",
        "T_rgbR",
        "R_nirR",
        "T_nirR",
        "R_nir2thr",
        "T_nir2thr",
        "R_nir2rgb",
        "T_nir2rgb",
    ):
        assert key in calib
    assert 100 < abs(calib["T_thrR"][0, 0]) < 1000  # a stereo baseline in millimetres
    card = json.loads((ms2_root / "pseudo_depth/synthetic/model.json").read_text())
    assert card["model_id"] == "synthetic"


def test_vivid_formats(vivid_root: Path) -> None:
    seq = "indoor_robust_dark"
    assert cv2.imread(str(vivid_root / seq / "Thermal/000000.png"), -1).dtype == np.uint16
    assert cv2.imread(str(vivid_root / seq / "RGB/000000.png"), -1).shape == (64, 160, 3)
    gt = np.load(vivid_root / seq / "Depth_T/000000.npy")
    assert gt.dtype == np.float32 and gt.shape == (128, 320)  # unresized: thermal 640x512
    assert np.load(vivid_root / seq / "Depth_RGB/000000.npy").shape == (120, 320)  # 640x480
    assert gt[gt > 0].min() > 0 and gt.max() <= 10.0  # metres, no x256, indoor range
    assert np.loadtxt(vivid_root / seq / "cam_T.txt").shape == (3, 3)
    assert np.loadtxt(vivid_root / seq / "Tr_T2RGB.txt").shape == (4, 4)
    n = len(_stems(vivid_root / seq / "Thermal"))
    assert np.loadtxt(vivid_root / seq / "poses_T.txt", ndmin=2).shape == (n, 12)


def _load(root: Path, seq: str, kind: str, mod: str = "thr") -> list[np.ndarray]:
    folder = root / "proj_depth" / seq / mod / kind
    return [cv2.imread(str(p), -1).astype(np.float32) / 256 for p in sorted(folder.glob("*.png"))]


def _seqs(root: Path, split: str) -> list[str]:
    return (root / MS2_LIST_FILES[split]).read_text().split()


def test_depth_maps_behave_like_the_real_ones(ms2_root: Path) -> None:
    stats = {}
    for split in ("test_day", "test_night", "test_rain"):
        seqs = _seqs(ms2_root, split)
        dense = [d for s in seqs for d in _load(ms2_root, s, "depth_dense")]
        gt = [d for s in seqs for d in _load(ms2_root, s, "depth_filtered")]
        sparse = [d for s in seqs for d in _load(ms2_root, s, "depth")]
        pseudo = [
            cv2.imread(str(p), -1).astype(np.float32) / 256
            for s in seqs
            for p in sorted((ms2_root / "pseudo_depth/synthetic" / s / "thermal").glob("*.png"))
        ]
        for d, g, sp, ps in zip(dense, gt, sparse, pseudo, strict=True):
            sky = d == 0
            assert sky.any() and (g[sky] == 0).all()  # no GT in the sky
            assert g.max() <= 80.0  # nothing beyond range
            assert (ps > 0).all() and ps.max() <= 80.0  # dense, capped at the model's max
            assert (ps[sky] == 80.0).all()  # the sky saturates at max depth
            assert 0.005 < (sp > 0).mean() < 0.1  # a single sweep is sparse
        stats[split] = (np.mean([(g > 0).mean() for g in gt]), sparse, dense)
    assert stats["test_rain"][0] < 0.75 * stats["test_day"][0]  # rain: lower GT density

    def spurious(split: str) -> int:  # returns well in front of the true surface
        _, sparse, dense = stats[split]
        return sum(
            int(((s > 0) & (d > 0) & (s < 0.5 * d)).sum())
            for s, d in zip(sparse, dense, strict=True)
        )

    assert spurious("test_rain") > 0 and spurious("test_day") == 0


def test_thermal_is_all_day_and_rgb_is_not(ms2_root: Path) -> None:
    def frames(split: str, mod: str) -> list[np.ndarray]:
        return [
            cv2.imread(str(p), -1)
            for s in _seqs(ms2_root, split)
            for p in sorted((ms2_root / "sync_data" / s / mod / "img_left").glob("*.png"))
        ]

    def spread(img: np.ndarray) -> float:
        c = raw_to_celsius(img)
        return float(np.percentile(c, 90) - np.percentile(c, 10))

    rgb = {s: np.mean([f.mean() for f in frames(s, "rgb")]) for s in ("test_day", "test_night")}
    assert rgb["test_night"] < 0.5 * rgb["test_day"]  # night RGB is dark
    thr = {
        s: np.mean([spread(f) for f in frames(s, "thr")])
        for s in ("test_day", "test_night", "test_rain")
    }
    assert 0.5 < thr["test_night"] / thr["test_day"] < 1.5  # thermal barely changes at night
    assert thr["test_rain"] < thr["test_day"]  # lower contrast in rain


def test_same_seed_same_bytes_other_seed_other_bytes(tmp_path: Path) -> None:
    kw = {"preset": "vivid", "frames": 10, "size": (24, 32)}
    a = write_synthetic(tmp_path / "a", seed=3, **kw)  # type: ignore[arg-type]
    b = write_synthetic(tmp_path / "b", seed=3, **kw)  # type: ignore[arg-type]
    c = write_synthetic(tmp_path / "c", seed=4, **kw)  # type: ignore[arg-type]
    assert _tree(a) == _tree(b) == _tree(c)
    assert all((a / f).read_bytes() == (b / f).read_bytes() for f in _tree(a))
    assert any((a / f).read_bytes() != (c / f).read_bytes() for f in _tree(a) if f.endswith(".png"))


@pytest.mark.parametrize("preset", ["ms2", "vivid"])
def test_the_second_writer_process_writes_the_same_bytes(preset: str, tmp_path: Path) -> None:
    plans = allocate(preset, 20)
    writer = _write_ms2_sequence if preset == "ms2" else _write_vivid_sequence
    for processes in (1, 2):
        (tmp_path / str(processes)).mkdir()
        _each_sequence(writer, tmp_path / str(processes), plans, (24, 32), 5, processes=processes)
    one, two = tmp_path / "1", tmp_path / "2"
    assert _tree(one) == _tree(two) and len(_tree(one)) > 50
    assert all((one / f).read_bytes() == (two / f).read_bytes() for f in _tree(one))


def test_a_failing_second_writer_is_one_line_naming_the_folder(tmp_path: Path) -> None:
    plans = allocate("ms2", 20)
    with pytest.raises(DataError, match=r"second writer process failed .*KeyError"):
        _each_sequence(_write_nothing, tmp_path, plans, (24, 32), 5, processes=2)


def _write_nothing(*_: object) -> None:  # not a writer the second process knows
    return None


def test_small_frame_counts_keep_every_split_non_empty() -> None:
    for frames in (10, 11, 25, 300):
        plans = allocate("ms2", frames)
        assert sum(p.frames for p in plans) == frames
        per_split = {
            s: sum(p.frames for p in plans if p.name in MS2_SEQUENCES[s]) for s in MS2_SEQUENCES
        }
        assert all(n >= 2 for n in per_split.values()), per_split  # stride 1 drops one
    big = {
        s: sum(p.frames for p in allocate("ms2", 300) if p.name in seqs)
        for s, seqs in MS2_SEQUENCES.items()
    }
    assert big == {"train": 180, "val": 30, "test_day": 30, "test_night": 30, "test_rain": 30}
    with pytest.raises(DataError, match="at least 10"):
        allocate("ms2", 9)


def test_bad_arguments_are_one_line_errors(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="too small"):
        write_synthetic(tmp_path / "x", preset="ms2", frames=10, size=(8, 8))
    with pytest.raises(DataError, match="unknown preset"):
        write_synthetic(tmp_path / "x", preset="kitti", frames=10)
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "f").write_text("x")
    with pytest.raises(DataError, match="not empty"):
        write_synthetic(tmp_path / "full", preset="ms2", frames=10, size=(16, 16))
    assert not list(tmp_path.glob(".*partial*"))  # nothing half-written left behind


_SPEC = SynthSpec(preset="vivid", frames=10, size=(16, 24), seed=0)


def _ensure_child(root: str, queue: mp.Queue) -> None:  # type: ignore[type-arg]
    queue.put(_ensure(Path(root), _SPEC))


def test_ensure_synthetic_is_idempotent_and_process_safe(tmp_path: Path) -> None:
    root = tmp_path / "synthetic"
    ctx = mp.get_context("spawn")  # a fresh interpreter: a real second process
    queue = ctx.Queue()
    proc = ctx.Process(target=_ensure_child, args=(str(root), queue))
    proc.start()
    # Two more callers in this process: flock also excludes separate open() calls here.
    with ThreadPoolExecutor(2) as pool:
        wrote = list(pool.map(lambda _: _ensure(root, _SPEC), range(2)))
    proc.join(timeout=120)
    assert proc.exitcode == 0
    wrote.append(queue.get(timeout=5))
    assert sorted(wrote) == [False, False, True]  # exactly one caller wrote it
    marker = json.loads((root / MARKER).read_text())
    assert marker["preset"] == "vivid" and marker["size"] == [16, 24]
    assert not [p for p in tmp_path.iterdir() if "partial" in p.name]
    before = (root / MARKER).stat().st_mtime_ns
    assert ensure_synthetic(root, _SPEC) == root
    assert (root / MARKER).stat().st_mtime_ns == before  # not rewritten
    with pytest.raises(DataError, match=f"{root}.*frames 10 .asked 12"):
        ensure_synthetic(root, _SPEC.model_copy(update={"frames": 12}))


def test_ensure_synthetic_clears_what_a_killed_writer_left(tmp_path: Path) -> None:
    stale = tmp_path / ".synthetic.partial-999-dead"
    (stale / "sync_data").mkdir(parents=True)
    ensure_synthetic(tmp_path / "synthetic", _SPEC)
    assert not stale.exists() and (tmp_path / "synthetic" / MARKER).is_file()


def test_ensure_synthetic_refuses_a_foreign_folder(tmp_path: Path) -> None:
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "mine.txt").write_text("not a dataset")
    with pytest.raises(DataError, match="not a synthetic set"):
        ensure_synthetic(tmp_path / "data", _SPEC)
