"""The synthetic all-day dataset, written on disk in the real MS2 and ViViD layouts.

``write_synthetic(out, preset="ms2" | "vivid", frames=N, size=(H, W), seed=S)`` ray-casts
analytic scenes (``cops.data.scenes``) and simulates every sensor (``cops.data.sensors``),
then writes the files, folder names, dtypes, resolutions, scale factors, ``calib.npy`` keys
and split lists that the real datasets have and that their official loaders open (both sides
of every MS2 stereo pair, NIR, odometry; ViViD's split files, its varying-light sequence and
its unresized depth), so the same loaders, ours and the authors', read it and a user's
download. ``cops.data.layout`` checks a tree against the releases' own manifests.
Extra content lives only where the real layouts have nothing (``docs/datasets.md`` §5):

- dense GT: ``proj_depth/<seq>/<mod>/depth_dense/`` (MS2), ``<seq>/Depth_T_dense/`` and
  ``<seq>/Depth_RGB_dense/`` (ViViD);
- pseudo-depth: ``pseudo_depth/synthetic/`` in the cache format of ``cops.data.pseudo``;
- ``cops_synth.json``: the spec that wrote the tree.

``ensure_synthetic(root, spec)`` writes a set once, however many worker processes ask at the
same time (an ``fcntl`` lock beside the root, a temporary folder renamed into place, and the
marker file that makes a different spec at the same root an error).
"""

from __future__ import annotations

import json
import logging
import os
import secrets
import shutil
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cops._util import file_lock
from cops.data.io import write_depth_png, write_png
from cops.data.pseudo import cache_path, write_model_card
from cops.data.releases import (
    MS2_LIST_FILES,
    MS2_SEQUENCES,
    VIVID_LISTS,
    VIVID_SEQUENCES,
    ms2_condition,
    vivid_condition,
)
from cops.data.scenes import Camera, Hit, cast, look_rotation, room_scene, street_scene
from cops.data.sensors import (
    accumulated_gt,
    lidar_sweep,
    nir_image,
    pseudo_depth,
    rgb_image,
    structured_light_gt,
    thermal_counts,
)
from cops.errors import DataError

if TYPE_CHECKING:
    from cops.config import SynthSpec

__all__ = [
    "MARKER",
    "PSEUDO_MODEL_ID",
    "SYNTH_VERSION",
    "allocate",
    "default_size",
    "ensure_synthetic",
    "write_synthetic",
]

log = logging.getLogger(__name__)

#: Bumped whenever the generator's output changes; part of the marker.
SYNTH_VERSION = 2
MARKER = "cops_synth.json"
#: Model id of the emulated foundation model in the pseudo-depth cache.
PSEUDO_MODEL_ID = "synthetic"
MIN_FRAMES = 10
MIN_SIZE = 16
#: Pseudo-depth caps: Depth Anything V2 metric outdoor (VKITTI) 80 m, indoor (Hypersim) 20 m.
_PSEUDO_MAX = {"ms2": 80.0, "vivid": 20.0}
_SPLIT_SHARE = {
    "ms2": {"train": 0.6, "val": 0.1, "test_day": 0.1, "test_night": 0.1, "test_rain": 0.1},
    "vivid": {"train": 0.6, "test_bright": 0.2, "test_dark": 0.2},
}


def default_size(preset: str) -> tuple[int, int]:
    """Thermal (H, W): MS2 640x256, ViViD prepared 320x256."""
    return (256, 640) if preset == "ms2" else (256, 320)


def ms2_rgb_size(size: tuple[int, int]) -> tuple[int, int]:
    """The RGB (H, W) at MS2's own geometry: 1224x384 when the thermal image is 640x256."""
    h, w = size
    return round(h * 384 / 256), round(w * 1224 / 640)


# ---------------------------------------------------------------------------------------------
# which sequences get how many frames
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SequencePlan:
    name: str
    frames: int
    condition: str
    index: int  # position in the dataset's sequence order: seeds the scene


def allocate(preset: str, frames: int) -> list[SequencePlan]:
    """Spread ``frames`` over the splits (MS2: ~60% train, 10% val, 10% per test condition;
    ViViD: 60% train, 20% per test condition, val being part of the test sequences as in the
    real protocol) and over each split's sequences. Every split, and every sequence, gets at
    least 2 frames, so a stride-1 split that drops its last frame (MS2: of the split, ViViD: of
    each sequence) is still non-empty; a small set uses only the first sequences of a split."""
    if frames < MIN_FRAMES:
        raise DataError(f"frames: {frames} is too few, expected at least {MIN_FRAMES}")
    share = _SPLIT_SHARE[preset]
    counts = {s: max(2, int(f * frames)) for s, f in share.items() if s != "train"}
    counts["train"] = frames - sum(counts.values())
    groups = MS2_SEQUENCES if preset == "ms2" else VIVID_SEQUENCES
    order = [s for split in groups.values() for s in split]
    order = list(dict.fromkeys(order))  # ViViD's val sequences repeat test ones
    plans: list[SequencePlan] = []
    for split, n in counts.items():
        seqs = groups[split]
        per_seq_min = 2  # both loaders drop a last frame (ViViD: of every sequence)
        k = max(1, min(len(seqs), n // per_seq_min))
        sizes = [n // k + (1 if i < n % k else 0) for i in range(k)]
        for seq, m in zip(seqs[:k], sizes, strict=True):
            cond = ms2_condition(seq, split) if preset == "ms2" else vivid_condition(seq)
            plans.append(SequencePlan(seq, m, cond, order.index(seq)))
    return plans


# ---------------------------------------------------------------------------------------------
# MS2
# ---------------------------------------------------------------------------------------------


def _pinhole(
    h: int, w: int, hfov_deg: float, *, shift: tuple[float, float] = (0.0, 0.0)
) -> np.ndarray:
    f = (w / 2) / np.tan(np.deg2rad(hfov_deg) / 2)
    return np.array(
        [[f, 0.0, (w - 1) / 2 + shift[0] * w], [0.0, f, (h - 1) / 2 + shift[1] * h], [0, 0, 1.0]]
    )


# Rig of the synthetic car (metres, thermal-left frame): the thermal stereo pair sits on the
# roof; RGB and NIR cameras look through the windscreen, lower and further back.
_MS2_RIG = {
    "thr": np.array([0.0, 0.0, 0.0]),
    "rgb": np.array([0.05, 0.4, -0.6]),
    "nir": np.array([0.15, 0.4, -0.6]),
}
_MS2_BASELINE_MM = {"thr": 300.0, "rgb": 250.0, "nir": 250.0}


def ms2_nir_size(size: tuple[int, int]) -> tuple[int, int]:
    """The NIR (H, W) at MS2's own geometry: 1280x352 when the thermal image is 640x256."""
    h, w = size
    return round(h * 352 / 256), round(w * 1280 / 640)


def ms2_sizes(size: tuple[int, int]) -> dict[str, tuple[int, int]]:
    """(H, W) of each MS2 camera folder (``thr``, ``rgb``, ``nir``) for a thermal ``size``."""
    thr = (int(size[0]), int(size[1]))
    return {"thr": thr, "rgb": ms2_rgb_size(size), "nir": ms2_nir_size(size)}


def ms2_calib(size: tuple[int, int]) -> dict[str, np.ndarray]:
    """An MS2-style ``calib.npy`` dict (translations in mm, like the real one).

    Every pair is rectified: the right camera has the left one's K (``K_*R``, which only
    third-party scripts read) and rotation I, shifted by the baseline along x.
    """
    sizes = ms2_sizes(size)
    shifts = {"thr": (0.008, -0.012), "rgb": (-0.006, 0.01), "nir": (0.004, 0.006)}
    calib: dict[str, np.ndarray] = {}
    for cam in ("rgb", "nir", "thr"):
        K = _pinhole(*sizes[cam], 60.0, shift=shifts[cam])
        calib[f"K_{cam}L"] = K
        calib[f"K_{cam}R"] = K.copy()
    for cam in ("rgb", "nir", "thr"):
        calib[f"R_{cam}R"] = np.eye(3)
        calib[f"T_{cam}R"] = np.array([[-_MS2_BASELINE_MM[cam]], [0.0], [0.0]])
    # p_thr = R p_nir + T with T = (c_nir - c_thr) for parallel cameras, in mm.
    for other in ("thr", "rgb"):
        calib[f"R_nir2{other}"] = np.eye(3)
        calib[f"T_nir2{other}"] = ((_MS2_RIG["nir"] - _MS2_RIG[other]) * 1000.0)[:, None]
    return calib


#: Real widths of MS2's cameras: the LiDAR sweep is projected at that geometry.
_MS2_NATIVE_WIDTH = {"thr": 640, "rgb": 1224, "nir": 1280}
_MS2_CACHE = {"thr": "thermal", "rgb": "rgb"}  # pseudo-depth runs on these images


def ms2_pose(frame: int) -> np.ndarray:
    """(4, 4) pose of every camera at ``frame`` in its own frame-0 coordinates: the car drives
    1 m per frame along the optical axis without turning (``odom/<seq>/<cam>/<frame>.txt``)."""
    pose = np.eye(4)
    pose[2, 3] = float(frame)
    return pose


def _write_ms2_sequence(
    out: Path, plan: SequencePlan, size: tuple[int, int], seed: int, pseudo_dir: Path
) -> None:
    calib = ms2_calib(size)
    sizes = ms2_sizes(size)
    seq_rng = np.random.default_rng([seed, 0, plan.index])
    scene = street_scene(seq_rng)
    fpn = seq_rng.normal(0.0, 2.0, size[1])  # the thermal sensor's column pattern
    lane = 1.8 + float(seq_rng.uniform(-0.2, 0.2))
    sync = out / "sync_data" / plan.name
    sync.mkdir(parents=True)
    np.save(sync / "calib.npy", np.array(calib, dtype=object), allow_pickle=True)
    roof = np.array([lane, -1.75, 0.0])  # thermal camera 1.75 m above the road
    for f in range(plan.frames):
        rng = np.random.default_rng([seed, 1, plan.index, f])
        stem = f"{f:06d}"
        s = scene.at(f)
        for mod in ("thr", "rgb", "nir"):
            left = roof + _MS2_RIG[mod] + np.array([0.0, 0.0, 1.0 * f])
            baseline = -float(calib[f"T_{mod}R"][0, 0]) / 1000.0  # metres, right of the left
            for side, origin in (("left", left), ("right", left + np.array([baseline, 0, 0]))):
                cam = Camera(calib[f"K_{mod}{side[0].upper()}"], sizes[mod], origin)
                hit = cast(s, cam)
                if mod == "thr":
                    img = thermal_counts(
                        s, hit, cam, rng, condition=plan.condition, fixed_pattern=fpn
                    )
                else:
                    render = rgb_image if mod == "rgb" else nir_image
                    img = render(
                        s, hit, cam, rng, condition=plan.condition, frame=f, windscreen=True
                    )
                write_png(sync / mod / f"img_{side}" / f"{stem}.png", img)
                if side == "left":
                    _write_ms2_depths(out, plan, mod, stem, hit, cam, rng, pseudo_dir)
            odom = out / "odom" / plan.name / mod
            odom.mkdir(parents=True, exist_ok=True)
            np.savetxt(odom / f"{stem}.txt", ms2_pose(f), fmt="%.6f")


def _write_ms2_depths(
    out: Path,
    plan: SequencePlan,
    mod: str,
    stem: str,
    hit: Hit,
    cam: Camera,
    rng: np.random.Generator,
    pseudo_dir: Path,
) -> None:
    """``proj_depth`` of the left camera of ``mod``, and its pseudo-depth cache entry."""
    native = _MS2_NATIVE_WIDTH[mod]
    sweep = lidar_sweep(hit, cam, rng, condition=plan.condition, native_width=native)
    gt = accumulated_gt(hit, cam, sweep, rng, condition=plan.condition, max_range=80.0)
    proj = out / "proj_depth" / plan.name / mod
    write_depth_png(proj / "depth" / f"{stem}.png", sweep)
    write_depth_png(proj / "depth_filtered" / f"{stem}.png", gt)
    write_depth_png(proj / "depth_dense" / f"{stem}.png", hit.depth)
    if mod in _MS2_CACHE:
        pseudo = pseudo_depth(hit, rng, max_depth=_PSEUDO_MAX["ms2"])
        write_depth_png(cache_path(pseudo_dir, f"{plan.name}/{stem}", _MS2_CACHE[mod]), pseudo)


def _each_sequence(
    fn: Any,
    out: Path,
    plans: list[SequencePlan],
    size: tuple[int, int],
    seed: int,
    *,
    processes: int | None = None,
) -> None:
    """Write the sequences, on two processes where two cores are free to this one (default):
    a frame is mostly small numpy operations that hold the GIL, so two threads wrote no faster
    than one. Each sequence draws from its own seeded generator: the output does not depend on
    which process wrote which sequence."""
    pseudo_dir = out / "pseudo_depth" / PSEUDO_MODEL_ID
    if processes is None:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
        processes = min(2, cores or os.cpu_count() or 1, len(plans))
    if processes <= 1:
        for plan in plans:
            fn(out, plan, size, seed, pseudo_dir)
        return
    mine, theirs = _halves(plans)
    child = _start_writer(fn.__name__, out, theirs, size, seed)
    try:
        for plan in mine:
            fn(out, plan, size, seed, pseudo_dir)
    except BaseException:
        child.kill()
        child.wait()
        raise
    _, err = child.communicate()
    if child.returncode != 0:
        last = (err.strip().splitlines() or ["(no output)"])[-1]
        raise DataError(
            f"{out}: the second writer process failed (exit {child.returncode}): {last}"
        )


def _halves(plans: list[SequencePlan]) -> tuple[list[SequencePlan], list[SequencePlan]]:
    """``plans`` in two groups of about the same number of frames."""
    groups: tuple[list[SequencePlan], list[SequencePlan]] = ([], [])
    load = [0, 0]
    for plan in sorted(plans, key=lambda p: -p.frames):
        i = 0 if load[0] <= load[1] else 1
        groups[i].append(plan)
        load[i] += plan.frames
    return groups


def _start_writer(
    fn: str, out: Path, plans: list[SequencePlan], size: tuple[int, int], seed: int
) -> subprocess.Popen[str]:
    """A ``python -c`` process that writes ``plans`` with ``fn`` (``_writer_main``): a plain
    interpreter, so neither the caller's ``__main__`` nor its threads are copied."""
    job = {
        "fn": fn,
        "out": str(out),
        "plans": [vars(p) for p in plans],
        "size": list(size),
        "seed": seed,
        "parent": os.getpid(),
    }
    env = {**os.environ, "OMP_NUM_THREADS": "1"}  # one core each: no oversubscription
    code = "import sys; from cops.data.synth import _writer_main; _writer_main(sys.argv[1])"
    return subprocess.Popen(
        [sys.executable, "-c", code, json.dumps(job)], stderr=subprocess.PIPE, text=True, env=env
    )


def _writer_main(text: str) -> None:
    """The second writer process, given its job as JSON; it stops if its parent dies (the
    parent removes the partial folder; a writer left running would fill it again)."""
    job = json.loads(text)
    parent = int(job["parent"])

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()
    fn = {
        "_write_ms2_sequence": _write_ms2_sequence,
        "_write_vivid_sequence": _write_vivid_sequence,
    }
    out = Path(job["out"])
    size = (int(job["size"][0]), int(job["size"][1]))
    for raw in job["plans"]:
        fn[job["fn"]](
            out, SequencePlan(**raw), size, int(job["seed"]), out / "pseudo_depth" / PSEUDO_MODEL_ID
        )


def _write_ms2(out: Path, plans: list[SequencePlan], size: tuple[int, int], seed: int) -> None:
    pseudo_dir = out / "pseudo_depth" / PSEUDO_MODEL_ID
    _each_sequence(_write_ms2_sequence, out, plans, size, seed)
    written = {p.name for p in plans}
    for split, name in MS2_LIST_FILES.items():
        seqs = [s for s in MS2_SEQUENCES[split] if s in written]
        (out / name).write_text("".join(f"{s}\n" for s in seqs))  # every line ends in \n
    write_model_card(
        pseudo_dir,
        model_id=PSEUDO_MODEL_ID,
        source="cops.data.sensors.pseudo_depth",
        modality="thermal+rgb",
        max_depth=_PSEUDO_MAX["ms2"],
        format="uint16 png, metres x 256, 0 = none",
    )


# ---------------------------------------------------------------------------------------------
# ViViD
# ---------------------------------------------------------------------------------------------

_VIVID_RGB_OFFSET = np.array([0.05, 0.0, 0.0])  # metres, thermal frame
_MOTION = {"robust": 0.12, "unstable": 0.25, "aggresive": 0.45}  # yaw amplitude, radians


def vivid_cameras(size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(K_T, K_RGB) of the resized prepared images (FLIR A65: 45 degrees horizontal)."""
    h, w = size
    return _pinhole(h, w, 45.0, shift=(0.01, -0.01)), _pinhole(h, w, 47.0, shift=(-0.01, 0.005))


#: ViViD's sensors (thermal 640x512, RGB 640x480) over the prepared 320x256 images, (y, x):
#: the preparation script resizes the images but saves the depth unresized.
_VIVID_SENSOR = {"T": (512 / 256, 640 / 320), "RGB": (480 / 256, 640 / 320)}
WELL_LIT = "indoor_robust_varying_well_lit"
VARYING = "indoor_robust_varying"


def vivid_sensor_size(size: tuple[int, int], mod: str) -> tuple[int, int]:
    """(H, W) of ViViD's ``Depth_T`` (``mod="T"``) or ``Depth_RGB`` for a prepared ``size``."""
    sy, sx = _VIVID_SENSOR[mod]
    return round(size[0] * sy), round(size[1] * sx)


def _sensor_K(K: np.ndarray, scale: tuple[float, float]) -> np.ndarray:
    """The sensor's K from the prepared image's: the preparation script multiplies the first
    two rows by the resize factor, so this divides them by it."""
    Ks = K.copy()
    Ks[0] *= scale[1]
    Ks[1] *= scale[0]
    return Ks


def _strided(hit: Hit, step: int) -> Hit:
    """What the camera with K / ``step`` sees: every ``step``-th ray of ``hit`` exactly."""
    return Hit(**{f.name: np.ascontiguousarray(getattr(hit, f.name)[::step, ::step])
                  for f in fields(Hit)})  # fmt: skip


def _varying_frames(well_lit: int) -> tuple[int, list[int]]:
    """Length of the varying-light sequence that holds ``well_lit`` well-lit frames, and
    which they are (lights on for 3 frames, off for 3)."""
    lit: list[int] = []
    f = 0
    while len(lit) < well_lit:
        if (f // 3) % 2 == 0:
            lit.append(f)
        f += 1
    return lit[-1] + 1, lit


def _write_vivid_sequence(
    out: Path, plan: SequencePlan, size: tuple[int, int], seed: int, pseudo_dir: Path
) -> None:
    lit: list[int] | None = None
    if plan.name == WELL_LIT:  # written as the preparation script does: a copy of the lit
        n, lit = _varying_frames(plan.frames)  # frames of the varying-light sequence
        plan = SequencePlan(VARYING, n, "varying", plan.index)
    h, w = size
    K_t, K_rgb = vivid_cameras(size)
    seq_rng = np.random.default_rng([seed, 0, plan.index])
    scene = room_scene(seq_rng)
    fpn = seq_rng.normal(0.0, 2.0, w)
    amp = next((a for k, a in _MOTION.items() if f"_{k}_" in plan.name), 0.2)
    phase = seq_rng.uniform(0, 2 * np.pi, 3)
    root = out / plan.name
    for sub in ("Thermal", "RGB", "Depth_T", "Depth_RGB", "Depth_T_dense", "Depth_RGB_dense"):
        (root / sub).mkdir(parents=True)
    np.savetxt(root / "cam_T.txt", K_t)
    np.savetxt(root / "cam_RGB.txt", K_rgb)
    tr = np.eye(4)
    tr[:3, 3] = -_VIVID_RGB_OFFSET  # p_rgb = p_thermal - offset (parallel cameras)
    np.savetxt(root / "Tr_T2RGB.txt", tr)
    poses: dict[str, list[np.ndarray]] = {"T": [], "RGB": []}
    for f in range(plan.frames):
        rng = np.random.default_rng([seed, 1, plan.index, f])
        stem = f"{f:06d}"
        condition = plan.condition
        if condition == "varying":
            condition = "bright" if (f // 3) % 2 == 0 else "dark"
        t = 2 * np.pi * f
        R = look_rotation(
            yaw=amp * np.sin(t / 30 + phase[0]), pitch=0.12 + 0.3 * amp * np.sin(t / 17)
        )
        origin = np.array(
            [
                0.6 * np.sin(t / 50 + phase[1]),
                -1.3 + 0.04 * np.sin(t / 9),
                -0.4 + 0.8 * (0.5 + 0.5 * np.sin(t / 70 + phase[2])),
            ]
        )
        for mod, K in (("T", K_t), ("RGB", K_rgb)):
            o = origin if mod == "T" else origin + R @ _VIVID_RGB_OFFSET
            sensor = Camera(_sensor_K(K, _VIVID_SENSOR[mod]), vivid_sensor_size(size, mod), o, R)
            cam = Camera(K, (h, w), o, R)
            full = cast(scene, sensor)  # the depth camera's view, at the sensor resolution
            # Thermal: the sensor is exactly twice the image, so the image's rays are every
            # other sensor ray; RGB's 480 -> 256 rows are not, so it is cast again.
            hit = _strided(full, 2) if mod == "T" else cast(scene, cam)
            if mod == "T":
                img = thermal_counts(scene, hit, cam, rng, condition=condition, fixed_pattern=fpn)
                write_png(root / "Thermal" / f"{stem}.png", img)
            else:
                img = rgb_image(scene, hit, cam, rng, condition=condition, frame=f)
                write_png(root / "RGB" / f"{stem}.png", img)
            gt = structured_light_gt(full, rng, max_range=10.0)
            np.save(root / f"Depth_{mod}" / f"{stem}.npy", gt)
            dense = np.where(np.isfinite(hit.depth), hit.depth, 0.0).astype(np.float32)
            np.save(root / f"Depth_{mod}_dense" / f"{stem}.npy", dense)
            pseudo = pseudo_depth(hit, rng, max_depth=_PSEUDO_MAX["vivid"])
            modality = "thermal" if mod == "T" else "rgb"
            write_depth_png(cache_path(pseudo_dir, f"{plan.name}/{stem}", modality), pseudo)
            poses[mod].append(np.hstack([R, o[:, None]]).ravel())
    np.savetxt(root / "poses_T.txt", np.array(poses["T"]), fmt="%.6e")
    np.savetxt(root / "poses_RGB.txt", np.array(poses["RGB"]), fmt="%.6e")
    if lit is not None:
        _copy_well_lit(out, lit, pseudo_dir)


def _copy_well_lit(out: Path, frames: list[int], pseudo_dir: Path) -> None:
    """``indoor_robust_varying_well_lit``: the lit frames' images and depth, copied under
    their own names, with no calibration or poses (``prepare_train_data_VIVID.py``)."""
    src, dst = out / VARYING, out / WELL_LIT
    folders = {"Thermal": ".png", "RGB": ".png", "Depth_T": ".npy", "Depth_RGB": ".npy"}
    folders |= {"Depth_T_dense": ".npy", "Depth_RGB_dense": ".npy"}
    for sub, ext in folders.items():
        (dst / sub).mkdir(parents=True)
        for f in frames:
            shutil.copyfile(src / sub / f"{f:06d}{ext}", dst / sub / f"{f:06d}{ext}")
    for f in frames:
        for modality in ("thermal", "rgb"):
            a = cache_path(pseudo_dir, f"{VARYING}/{f:06d}", modality)
            b = cache_path(pseudo_dir, f"{WELL_LIT}/{f:06d}", modality)
            b.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(a, b)


def _write_vivid(out: Path, plans: list[SequencePlan], size: tuple[int, int], seed: int) -> None:
    pseudo_dir = out / "pseudo_depth" / PSEUDO_MODEL_ID
    _each_sequence(_write_vivid_sequence, out, plans, size, seed)
    # The split files of the preparation script, listing only the sequences written (a
    # small set fills the first sequences of each split); no outdoor sequence is written.
    written = {p.name for p in out.iterdir() if p.is_dir()}
    for name, official in VIVID_LISTS.items():
        (out / name).write_text("".join(f"{s}\n" for s in official if s in written))
    write_model_card(
        pseudo_dir,
        model_id=PSEUDO_MODEL_ID,
        source="cops.data.sensors.pseudo_depth",
        modality="thermal+rgb",
        max_depth=_PSEUDO_MAX["vivid"],
        format="uint16 png, metres x 256, 0 = none",
    )


# ---------------------------------------------------------------------------------------------
# public entry points
# ---------------------------------------------------------------------------------------------


def _spec_record(preset: str, frames: int, size: tuple[int, int], seed: int) -> dict[str, Any]:
    return {
        "generator": "cops.data.synth",
        "version": SYNTH_VERSION,
        "preset": preset,
        "frames": int(frames),
        "size": [int(size[0]), int(size[1])],
        "seed": int(seed),
    }


def write_synthetic(
    out: Path | str,
    *,
    preset: str = "ms2",
    frames: int = 300,
    size: tuple[int, int] | None = None,
    seed: int = 0,
) -> Path:
    """Write a synthetic set of ``frames`` frames into the new folder ``out``.

    Args:
        out: a folder that does not exist yet (or is empty). The set is written into a
            temporary sibling and renamed into place, so ``out`` is either complete or absent.
        preset: ``ms2`` (outdoor street; day, night and rain sequences) or ``vivid`` (indoor
            room; well-lit and dark sequences).
        frames: total frames over all splits (at least 10).
        size: thermal (H, W); default 256x640 (MS2) or 256x320 (ViViD). MS2's RGB frames get
            MS2's own geometry (1224x384 at the default size), ViViD's RGB the thermal size.
        seed: the output is a deterministic function of (preset, frames, size, seed).

    Returns:
        ``out``.
    """
    if preset not in _SPLIT_SHARE:
        raise DataError(
            f"preset: unknown preset {preset!r}; expected one of {sorted(_SPLIT_SHARE)}"
        )
    h, w = size or default_size(preset)
    if min(h, w) < MIN_SIZE:
        raise DataError(f"size: {h}x{w} is too small, expected H and W >= {MIN_SIZE}")
    plans = allocate(preset, frames)
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise DataError(f"{out}: already exists and is not empty; choose a new folder")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.partial-{os.getpid()}-{secrets.token_hex(4)}"
    try:
        tmp.mkdir()
        writer = _write_ms2 if preset == "ms2" else _write_vivid
        writer(tmp, plans, (h, w), seed)
        record = _spec_record(preset, frames, (h, w), seed)
        (tmp / MARKER).write_text(json.dumps(record, indent=2) + "\n")
        if out.exists():
            out.rmdir()
        os.rename(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def _ensure(root: Path, spec: SynthSpec) -> bool:
    """``ensure_synthetic``; True if this call wrote the set."""
    root = Path(root)
    want = _spec_record(spec.preset, spec.frames, spec.size, spec.seed)
    with file_lock(root.parent / f".{root.name}.lock"):
        # Whoever writes through this function holds the lock, so a partial folder seen
        # now was left by a writer that died (killed mid-write): remove it.
        for stale in root.parent.glob(f".{root.name}.partial-*"):
            shutil.rmtree(stale, ignore_errors=True)
        if root.exists():
            marker = root / MARKER
            if marker.is_file():
                try:
                    have = json.loads(marker.read_text())
                except ValueError:
                    have = None
                if have == want:
                    return False
                diff = ", ".join(
                    f"{k} {have.get(k)!r} (asked {want[k]!r})"
                    for k in want
                    if isinstance(have, dict) and have.get(k) != want[k]
                )
                raise DataError(
                    f"{root}: holds a different synthetic set ({diff or 'unreadable marker'}); "
                    "point data.root elsewhere or delete the folder"
                )
            if any(root.iterdir()):
                raise DataError(
                    f"{root}: exists and is not a synthetic set (no {MARKER}); "
                    "point data.root elsewhere or empty it"
                )
        # One line, so that a worker that writes a dataset (a relative data.root it did not
        # expect, another host's folder) says so and where.
        log.info(
            "synthesizing %d %s frames (%dx%d, seed %d) into %s",
            spec.frames,
            spec.preset,
            spec.size[0],
            spec.size[1],
            spec.seed,
            root.resolve(),
        )
        write_synthetic(
            root, preset=spec.preset, frames=spec.frames, size=spec.size, seed=spec.seed
        )
        return True


def ensure_synthetic(root: Path | str, spec: SynthSpec) -> Path:
    """Make sure ``root`` holds the synthetic set ``spec`` describes, writing it if absent.

    Safe when several processes call it at once: one writes, the others wait on the lock and
    then find the marker. A root that holds another spec's set, or anything else, is an error
    naming the root.
    """
    _ensure(Path(root), spec)
    return Path(root)
