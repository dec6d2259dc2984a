"""The layout manifests (written from the releases' documentation and official loaders) and
``data check --strict``: synthetic trees conform; each kind of damage is reported, all of it."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from cops.data.layout import (
    MS2_CALIB_KEYS,
    MS2_OFFICIAL_LISTS,
    VIVID_OFFICIAL_LISTS,
    check_layout,
)
from tests.helpers.cli import cli_output


@pytest.mark.parametrize("preset", ["ms2", "vivid"])
def test_a_synthetic_tree_of_each_preset_conforms(
    preset: str, ms2_root: Path, vivid_root: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = ms2_root if preset == "ms2" else vivid_root
    assert check_layout(preset, root) == []
    code, out, err = cli_output(
        ["data", "check", str(root), "--dataset", preset, "--strict"], capsys
    )
    assert code == 0, err
    assert "conforms to the release layout" in out


def test_the_manifest_holds_the_official_names_and_keys() -> None:
    # Not the writer's tables: the lists of the MS2 repository and the ViViD preparation script.
    assert len(MS2_OFFICIAL_LISTS["train_list.txt"]) == 8
    assert "_2021-08-13-15-42-41" not in {s for v in MS2_OFFICIAL_LISTS.values() for s in v}
    assert "indoor_robust_varying" in VIVID_OFFICIAL_LISTS["test_indoor.txt"]
    assert set(VIVID_OFFICIAL_LISTS) >= {"train_outdoor.txt", "val_outdoor.txt", "test_outdoor.txt"}
    assert MS2_CALIB_KEYS["T_thrR"] == (3, 1) and MS2_CALIB_KEYS["K_nirL"] == (3, 3)


def _first(root: Path) -> str:
    return (root / "test_day_list.txt").read_text().split()[0]


def test_every_problem_of_an_ms2_tree_is_reported(
    ms2_copy: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    seq = _first(ms2_copy)
    sync, proj = ms2_copy / "sync_data" / seq, ms2_copy / "proj_depth" / seq
    shutil.rmtree(sync / "thr" / "img_right")  # what failed the official loaders
    (ms2_copy / "odom" / seq / "rgb" / "000000.txt").unlink()
    calib = np.load(sync / "calib.npy", allow_pickle=True).item()
    del calib["T_nirR"]
    calib["K_rgbR"] = np.eye(2)
    np.save(sync / "calib.npy", np.array(calib, dtype=object), allow_pickle=True)
    metres = cv2.imread(str(proj / "thr/depth_filtered/000001.png"), -1) // 256  # no x256
    cv2.imwrite(str(proj / "thr/depth_filtered/000001.png"), metres)
    cv2.imwrite(str(sync / "thr/img_left/000001.png"), np.full((64, 160), 2**14, np.uint16))
    cv2.imwrite(str(sync / "nir/img_left/000000.png"), np.zeros((88, 320, 3), np.uint8))
    with (ms2_copy / "val_list.txt").open("a") as f:
        f.write("_2021-08-13-15-42-41\n")  # removed from the official lists in 2024

    problems = check_layout("ms2", ms2_copy)
    text = "\n".join(problems)
    assert f"{sync / 'thr' / 'img_right'}" in text and "img_right/000000.png: missing" in text
    assert f"odom/{seq}/rgb/000000.txt: missing" in text
    assert "missing key T_nirR" in text and "K_rgbR has shape (2, 2)" in text
    assert "depth_filtered/000001.png: median depth" in text and "metres x 256" in text
    assert "thr/img_left/000001.png: raw value 16384, expected 14-bit" in text
    assert "nir/img_left/000000.png: uint8 with 3 channel(s), expected uint8 with 1" in text
    assert "val_list.txt: lists '_2021-08-13-15-42-41'" in text
    code, _, err = cli_output(["data", "check", str(ms2_copy), "--strict"], capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == len(problems) + 1 and all(x.startswith("problem: ") for x in lines[:-1])
    assert (
        lines[-1] == f"error: {ms2_copy}: {len(problems)} problems against the ms2 release layout"
    )


def test_every_problem_of_a_vivid_tree_is_reported(vivid_copy: Path) -> None:
    seq = "indoor_robust_dark"
    gt = np.load(vivid_copy / seq / "Depth_T" / "000000.npy")
    np.save(vivid_copy / seq / "Depth_T" / "000000.npy", gt[::2, ::2])  # resized to the image
    (vivid_copy / "val_outdoor.txt").unlink()
    (vivid_copy / "indoor_aggresive_global" / "poses_T.txt").write_text("1 2 3\n")
    (vivid_copy / "train_indoor.txt").write_text("indoor_aggresive_global")  # no newline
    shutil.rmtree(vivid_copy / "indoor_unstable_dark")
    text = "\n".join(check_layout("vivid", vivid_copy))
    assert "Depth_T/000000.npy: shape 64x160, expected 128x320 (the sensor resolution" in text
    assert "val_outdoor.txt: missing" in text
    assert "poses_T.txt: 1x3 numbers, expected 12 a line" in text
    assert "train_indoor.txt: last line has no newline" in text
    assert f"{vivid_copy / 'indoor_unstable_dark'}: missing (sequence listed in test_indoor" in text


def test_keys_no_official_loader_reads_are_optional(ms2_copy: Path) -> None:
    seq = _first(ms2_copy)
    path = ms2_copy / "sync_data" / seq / "calib.npy"
    calib = np.load(path, allow_pickle=True).item()
    for cam in ("rgb", "nir", "thr"):
        del calib[f"K_{cam}R"]  # a release without them still conforms
    np.save(path, np.array(calib, dtype=object), allow_pickle=True)
    assert check_layout("ms2", ms2_copy) == []
