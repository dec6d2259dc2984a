"""Preflight: every problem that would fail a sweep's trials at once, found before it enqueues.

Real trees written by the synthetic writer (MS2 and ViViD layouts), damaged file by file; the
counts are compared with what the loaders themselves serve. No mocks.
"""

from __future__ import annotations

import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pytest
import torch

from cops.config import TrainConfig, resolve_config
from cops.data.pseudo import cache_path
from cops.data.registry import DATASET_INFO, build_dataset
from cops.data.synth import write_synthetic
from cops.sweep.preflight import PreflightReport, Problem, SplitCount, preflight

FRAMES = 20
SIZE = (32, 64)  # thermal (H, W); MS2's RGB gets its own geometry


@pytest.fixture(scope="module")
def ms2_tree(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_synthetic(
        tmp_path_factory.mktemp("pre") / "MS2", preset="ms2", frames=FRAMES, size=SIZE
    )


@pytest.fixture(scope="module")
def vivid_tree(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_synthetic(
        tmp_path_factory.mktemp("pre") / "ViViD", preset="vivid", frames=FRAMES, size=SIZE
    )


@pytest.fixture
def ms2_copy(ms2_tree: Path, tmp_path: Path) -> Path:
    """A private copy a test may damage."""
    return Path(shutil.copytree(ms2_tree, tmp_path / "MS2"))


@pytest.fixture
def vivid_copy(vivid_tree: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(vivid_tree, tmp_path / "ViViD"))


def _cfg(
    root: Path,
    dataset: str = "ms2",
    preset: str = "synthetic",
    overrides: Mapping[str, Any] | None = None,
) -> TrainConfig:
    """A config reading ``root`` as a real tree (no ``synthesize``), its cache ``synthetic``."""
    return resolve_config(
        preset,
        overrides={
            "data.root": str(root),
            "data.dataset": dataset,
            "data.synthesize": None,
            "data.pseudo_model": "synthetic",
            **(overrides or {}),
        },
    )


def _counts(cfg: TrainConfig) -> list[SplitCount]:
    """What the loaders serve for every split a run of ``cfg`` opens."""
    data = cfg.data
    info = DATASET_INFO[data.dataset]
    out = []
    for split in ("train", "val", *(data.test_splits or info.test_split_names)):
        ds = build_dataset(
            data.dataset,
            root=data.root,
            split=split,
            modality=data.modality,
            sample_step=data.sample_step,
        )
        step = data.sample_step or info.default_steps[split]
        out.append(SplitCount(data.dataset, data.root, split, len(ds), data.modality, step))
    return out


def _lines(report: PreflightReport) -> list[str]:
    return [str(p) for p in report.problems]


ROOT_FIX = {
    "ms2": "pass --data-root DIR (the root of your MS2 tree), or --profile synthetic",
    "vivid": "pass --data-root DIR (the root of your ViViD tree), or --profile synthetic",
}


# ---------------------------------------------------------------------------------------------
# a good tree
# ---------------------------------------------------------------------------------------------


@pytest.fixture
def imagenet_dir(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Path:
    """COPS_PRETRAINED_DIR with the ResNet-34 file the paper preset's NLSPN names."""
    folder = tmp_path / "imagenet"
    folder.mkdir()
    (folder / "resnet34.pth").write_bytes(b"")  # the preflight checks that it is a file
    monkeypatch.setenv("COPS_PRETRAINED_DIR", str(folder))
    return folder


@pytest.mark.parametrize(
    ("dataset", "preset", "modality"),
    [("ms2", "synthetic", "thermal"), ("ms2", "paper", "rgb"), ("vivid", "synthetic", "rgb")],
)
@pytest.mark.usefixtures("imagenet_dir")
def test_a_good_tree_passes_with_the_loaders_counts(
    ms2_tree: Path, vivid_tree: Path, dataset: str, preset: str, modality: str
) -> None:
    root = ms2_tree if dataset == "ms2" else vivid_tree
    cfg = _cfg(root, dataset, preset, {"data.modality": modality})
    report = preflight([cfg])
    assert report.problems == ()
    assert report.ok
    assert list(report.splits) == _counts(cfg)
    assert [s.split for s in report.splits] == ["train", *DATASET_INFO[dataset].splits[1:]]
    if preset == "paper":  # the official strides: train 1, val 3, test 10
        assert [s.step for s in report.splits] == [1, 3, 10, 10, 10]


def test_configured_test_splits_are_the_ones_checked(ms2_tree: Path) -> None:
    cfg = _cfg(ms2_tree, overrides={"data.test_splits": ["test_night"]})
    report = preflight([cfg])
    assert report.ok
    assert [s.split for s in report.splits] == ["train", "val", "test_night"]
    bad = preflight([_cfg(ms2_tree, overrides={"data.test_splits": ["test_snow"]})])
    assert _lines(bad) == [
        "data.test_splits: test_snow (expected some of test_day, test_night, test_rain); "
        "fix: set data.test_splits to some of test_day, test_night, test_rain, or null for all "
        "of them"
    ]


def test_cells_sharing_a_root_are_checked_once(ms2_tree: Path, tmp_path: Path) -> None:
    """A sweep's cells differ in their loss, not their data: one root, one set of counts."""
    grid = [_cfg(ms2_tree, overrides={"loss.contrastive.n": n}) for n in (45, 60, 75, 90)]
    report = preflight(grid)
    assert report.ok
    assert list(report.splits) == _counts(grid[0])
    missing = [_cfg(tmp_path / "nope", overrides={"loss.contrastive.n": n}) for n in (45, 60)]
    assert len(preflight(missing).problems) == 1
    assert preflight(missing) == preflight(missing)  # deterministic


# ---------------------------------------------------------------------------------------------
# the data root
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("dataset", ["ms2", "vivid"])
def test_a_missing_root_is_one_problem_with_the_fix(tmp_path: Path, dataset: str) -> None:
    root = tmp_path / "nope"
    report = preflight([_cfg(root, dataset)])
    title = {"ms2": "MS2", "vivid": "ViViD"}[dataset]
    assert report.problems == (
        Problem(
            f"data.root: {root} does not exist (expected the {title} dataset root)",
            ROOT_FIX[dataset],
        ),
    )
    assert report.splits == ()
    assert not report.ok


def test_a_missing_split_list_names_the_file_and_split(ms2_copy: Path) -> None:
    (ms2_copy / "val_list.txt").unlink()
    cfg = _cfg(ms2_copy)
    report = preflight([cfg])
    assert report.problems == (
        Problem(f"data.root: {ms2_copy} has no val_list.txt (split val)", ROOT_FIX["ms2"]),
    )
    # The other splits still opened, and are counted.
    assert [s.split for s in report.splits] == ["train", "test_day", "test_night", "test_rain"]


def test_every_split_list_missing_is_reported_at_once(tmp_path: Path) -> None:
    """A folder that is not an MS2 root: each split says which list it lacks."""
    root = tmp_path / "empty"
    root.mkdir()
    report = preflight([_cfg(root)])
    lists = ["train", "val", "test_day", "test_night", "test_rainy"]
    splits = ["train", "val", "test_day", "test_night", "test_rain"]
    assert [p.where for p in report.problems] == [
        f"data.root: {root} has no {f}_list.txt (split {s})"
        for f, s in zip(lists, splits, strict=True)
    ]
    assert {p.fix for p in report.problems} == {ROOT_FIX["ms2"]}


def test_a_vivid_split_with_no_sequence_present(vivid_copy: Path) -> None:
    for seq in ("indoor_unstable_dark", "indoor_aggresive_dark", "indoor_robust_dark"):
        shutil.rmtree(vivid_copy / seq, ignore_errors=True)
    report = preflight([_cfg(vivid_copy, "vivid")])
    # val lost indoor_robust_dark but keeps indoor_aggresive_local; test_dark lost all three.
    assert report.problems == (
        Problem(
            f"data.root: {vivid_copy} split test_dark: none of the sequences of split test_dark "
            "is present (expected folders indoor_robust_dark, indoor_unstable_dark, "
            "indoor_aggresive_dark)",
            ROOT_FIX["vivid"],
        ),
    )
    assert [s.split for s in report.splits] == ["train", "val", "test_bright"]


def test_a_missing_sequence_folder_is_named_relative_to_the_root(ms2_copy: Path) -> None:
    seq = (ms2_copy / "test_day_list.txt").read_text().split()[0]
    shutil.rmtree(ms2_copy / "sync_data" / seq / "thr")
    report = preflight([_cfg(ms2_copy)])
    assert _lines(report) == [
        f"data.root: {ms2_copy} split test_day: sync_data/{seq}/thr/img_left: missing "
        f"(sequence {seq} listed in test_day_list.txt); fix: {ROOT_FIX['ms2']}"
    ]


# ---------------------------------------------------------------------------------------------
# the pseudo-depth cache
# ---------------------------------------------------------------------------------------------


def test_a_missing_cache_is_a_problem_only_when_the_loss_needs_it(ms2_copy: Path) -> None:
    cache = ms2_copy / "pseudo_depth" / "synthetic"
    shutil.rmtree(cache)
    report = preflight([_cfg(ms2_copy)])
    assert report.problems == (
        Problem(
            f"data.pseudo_dir: no pseudo-depth cache at {cache} (model 'synthetic'; "
            "loss.contrastive / loss.scale_invariant need it)",
            f"run `cops-sweep pseudo-depth {ms2_copy} --dataset ms2 --model DIR "
            "--model-id synthetic`",
        ),
    )
    assert len(report.splits) == 5  # the data itself is fine
    base_only = {"loss.contrastive.enabled": False, "loss.scale_invariant.enabled": False}
    assert preflight([_cfg(ms2_copy, overrides=base_only)]).ok
    assert preflight([_cfg(ms2_copy, overrides={"loss.w_pseudo": 0.0})]).ok


@pytest.mark.usefixtures("imagenet_dir")
def test_the_default_cache_follows_the_pseudo_model(ms2_tree: Path) -> None:
    """The paper preset reads pseudo_depth/depth-anything-v2-metric-outdoor-large."""
    cfg = resolve_config("paper", overrides={"data.root": str(ms2_tree)})
    cache = ms2_tree / "pseudo_depth" / "depth-anything-v2-metric-outdoor-large"
    assert [p.fix for p in preflight([cfg]).problems] == [
        f"run `cops-sweep pseudo-depth {ms2_tree} --dataset ms2 --model DIR "
        "--model-id depth-anything-v2-metric-outdoor-large`"
    ]
    assert str(cache) in preflight([cfg]).problems[0].where


def test_a_partial_cache_counts_exactly_the_files_a_run_reads(ms2_copy: Path) -> None:
    cfg = _cfg(ms2_copy)
    cache = ms2_copy / "pseudo_depth" / "synthetic"
    train = build_dataset("ms2", root=ms2_copy, split="train", sample_step=1)
    val = build_dataset("ms2", root=ms2_copy, split="val", sample_step=1)
    gone = [train.refs[0], train.refs[4], train.refs[-1], val.refs[0]]
    # MS2's stride drops the last frame of a split: its cache file is never read.
    dropped = train.all_refs[-1]
    assert dropped not in train.refs
    for ref in [*gone, dropped]:
        cache_path(cache, ref.key, "thermal").unlink()
    total = sum(s.samples for s in _counts(cfg))
    report = preflight([cfg])
    example = cache_path(cache, gone[0].key, "thermal").relative_to(cache)
    assert _lines(report) == [
        f"data.pseudo_dir: {cache} lacks 4 of {total} thermal pseudo-depth files the run reads "
        f"(train 3, val 1; e.g. {example}); fix: run `cops-sweep pseudo-depth {ms2_copy} "
        "--dataset ms2 --model DIR --model-id synthetic`"
    ]
    # CopsDataModule refuses an incomplete cache whatever the loss: still a problem.
    base_only = {"loss.contrastive.enabled": False, "loss.scale_invariant.enabled": False}
    assert len(preflight([_cfg(ms2_copy, overrides=base_only)]).problems) == 1


def test_configs_sharing_a_cache_give_one_line_over_all_they_read(ms2_copy: Path) -> None:
    """Two cells evaluating on different test splits read one cache: one line, both misses."""
    cache = ms2_copy / "pseudo_depth" / "synthetic"
    day, night = (
        build_dataset("ms2", root=ms2_copy, split=s, sample_step=1)
        for s in ("test_day", "test_night")
    )
    for ref in (day.refs[0], night.refs[0]):
        cache_path(cache, ref.key, "thermal").unlink()
    configs = [
        _cfg(ms2_copy, overrides={"data.test_splits": [s]}) for s in ("test_day", "test_night")
    ]
    total = sum(s.samples for s in preflight(configs).splits)
    (problem,) = preflight(configs).problems
    assert problem.where.startswith(
        f"data.pseudo_dir: {cache} lacks 2 of {total} thermal pseudo-depth files the run reads "
        "(test_day 1, test_night 1; e.g. "
    )
    # One config alone reads one of the two missing files.
    assert "lacks 1 of" in preflight(configs[:1]).problems[0].where


def test_a_shared_sequence_is_counted_once(vivid_copy: Path) -> None:
    """ViViD's val and test_bright share indoor_aggresive_local: one file, one miss."""
    cfg = _cfg(vivid_copy, "vivid", overrides={"data.modality": "rgb"})
    cache = vivid_copy / "pseudo_depth" / "synthetic"
    val = build_dataset("vivid", root=vivid_copy, split="val", modality="rgb")
    shared = next(r for r in val.refs if r.sequence == "indoor_aggresive_local")
    cache_path(cache, shared.key, "rgb").unlink()
    distinct = {
        r.key
        for split in DATASET_INFO["vivid"].splits
        for r in build_dataset("vivid", root=vivid_copy, split=split, modality="rgb").refs
    }
    (problem,) = preflight([cfg]).problems
    assert problem.where.startswith(
        f"data.pseudo_dir: {cache} lacks 1 of {len(distinct)} rgb pseudo-depth files the run "
        "reads (val 1; e.g. "
    )
    assert problem.fix == (
        f"run `cops-sweep pseudo-depth {vivid_copy} --dataset vivid --model DIR "
        "--model-id synthetic --modality rgb`"
    )


def test_a_cache_outside_the_root_says_where_the_command_writes(
    ms2_tree: Path, tmp_path: Path
) -> None:
    elsewhere = tmp_path / "caches" / "dav2"
    report = preflight([_cfg(ms2_tree, overrides={"data.pseudo_dir": str(elsewhere)})])
    default = ms2_tree / "pseudo_depth" / "dav2"
    assert [p.fix for p in report.problems] == [
        f"run `cops-sweep pseudo-depth {ms2_tree} --dataset ms2 --model DIR --model-id dav2`, "
        f"then move {default} to {elsewhere} (or set data.pseudo_dir={default})"
    ]


# ---------------------------------------------------------------------------------------------
# option files and devices
# ---------------------------------------------------------------------------------------------


def test_an_unset_pretrained_dir_is_named(ms2_tree: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("COPS_PRETRAINED_DIR", raising=False)
    value = "${COPS_PRETRAINED_DIR}/resnet34.pth"
    cfg = _cfg(ms2_tree, overrides={"network.options.pretrained": value})
    (line,) = _lines(preflight([cfg]))
    assert line.startswith(
        f"network.options.pretrained: {value} needs COPS_PRETRAINED_DIR, which is not set; "
        "fix: put torchvision's or timm's resnet34.pth there"
    )


def test_a_missing_pretrained_file(ms2_tree: Path, tmp_path: Path) -> None:
    weights = tmp_path / "encoder.pth"
    cfg = _cfg(
        ms2_tree,
        overrides={"network.name": "completionformer", "network.options.pretrained": str(weights)},
    )
    assert _lines(preflight([cfg])) == [
        f"network.options.pretrained: {weights} does not exist; "
        "fix: check the path, or remove network.options.pretrained"
    ]
    weights.write_bytes(b"")
    assert preflight([cfg]).ok
    folder = _cfg(ms2_tree, overrides={"network.options.cache_dir": str(weights)})
    assert [p.where for p in preflight([folder]).problems] == [
        f"network.options.cache_dir: {weights} is not a folder"
    ]
    not_paths = {"network.options.backbone": "resnet18", "network.options.pretrained": ""}
    assert preflight([_cfg(ms2_tree, overrides=not_paths)]).ok


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
@pytest.mark.parametrize(("devices", "n"), [("auto", 1), (2, 2), ("0,3", 4)])
def test_gpu_on_a_cpu_only_machine(ms2_tree: Path, devices: object, n: int) -> None:
    cfg = _cfg(ms2_tree, overrides={"trainer.accelerator": "gpu", "trainer.devices": devices})
    gpus = "1 GPU" if n == 1 else f"{n} GPUs"
    assert preflight([cfg]).problems == (
        Problem(
            "trainer.accelerator: gpu requested but no CUDA device is visible",
            f"set trainer.accelerator=cpu (--set trainer.accelerator=cpu), "
            f"or run on a machine with {gpus}",
        ),
    )


@pytest.mark.parametrize("accelerator", ["auto", "cpu", "CPU"])
def test_auto_and_cpu_are_always_fine(ms2_tree: Path, accelerator: str) -> None:
    cfg = _cfg(ms2_tree, overrides={"trainer.accelerator": accelerator, "trainer.devices": 1})
    assert preflight([cfg]).ok


def test_more_gpus_than_visible(ms2_tree: Path) -> None:
    """Holds with or without CUDA: no machine has 4096 GPUs."""
    cfg = _cfg(ms2_tree, overrides={"trainer.accelerator": "cuda", "trainer.devices": 4096})
    (problem,) = preflight([cfg]).problems
    assert problem.fix.endswith("or run on a machine with 4096 GPUs")
    bad = _cfg(ms2_tree, overrides={"trainer.devices": "two"})
    assert _lines(preflight([bad])) == [
        "trainer.devices: 'two' is not auto, -1, a count or a list of indices such as 0,1; "
        "fix: set trainer.devices=auto (--set trainer.devices=auto)"
    ]


# ---------------------------------------------------------------------------------------------
# a synthetic root, and everything at once
# ---------------------------------------------------------------------------------------------


def test_a_synthetic_root_to_be_written_is_fine(tmp_path: Path) -> None:
    root = tmp_path / "later" / "synthetic-ms2"
    cfg = resolve_config("synthetic", overrides={"data.root": str(root)})
    report = preflight([cfg])
    assert report == PreflightReport(problems=(), splits=())
    assert not root.exists()  # preflight writes nothing
    # ...unless its loss reads a cache the synthetic set does not bring.
    other = resolve_config(
        "synthetic", overrides={"data.root": str(root), "data.pseudo_model": "dav2"}
    )
    assert _lines(preflight([other])) == [
        f"data.pseudo_dir: no pseudo-depth cache at {root / 'pseudo_depth' / 'dav2'} (the "
        f"synthetic set written into {root} brings only pseudo_depth/synthetic); "
        "fix: set data.pseudo_model=synthetic"
    ]


def test_an_existing_synthetic_root_is_checked(ms2_copy: Path) -> None:
    spec = {"preset": "ms2", "frames": FRAMES, "size": list(SIZE), "seed": 0}
    cfg = resolve_config(
        "synthetic", overrides={"data.root": str(ms2_copy), "data.synthesize": spec}
    )
    report = preflight([cfg])
    assert report.ok
    assert list(report.splits) == _counts(cfg)
    other = resolve_config(
        "synthetic", overrides={"data.root": str(ms2_copy), "data.synthesize.frames": 300}
    )
    assert _lines(preflight([other])) == [
        f"data.root: {ms2_copy} holds a different synthetic set (frames 20 (asked 300), "
        "size [32, 64] (asked [64, 160])); "
        f"fix: point data.root elsewhere, or delete {ms2_copy} so that it is written again"
    ]


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_every_problem_at_once(ms2_copy: Path, tmp_path: Path) -> None:
    (ms2_copy / "test_night_list.txt").unlink()
    shutil.rmtree(ms2_copy / "pseudo_depth")
    weights = tmp_path / "w.pth"
    configs = [
        _cfg(
            ms2_copy,
            overrides={
                "network.name": "completionformer",
                "network.options.pretrained": str(weights),
                "trainer.accelerator": "gpu",
                "loss.contrastive.n": n,
            },
        )
        for n in (45, 60, 75)
    ]
    configs.append(_cfg(tmp_path / "ViViD", "vivid"))
    report = preflight(configs)
    assert _lines(report) == [
        f"data.root: {ms2_copy} has no test_night_list.txt (split test_night); "
        f"fix: {ROOT_FIX['ms2']}",
        f"data.pseudo_dir: no pseudo-depth cache at {ms2_copy / 'pseudo_depth' / 'synthetic'} "
        "(model 'synthetic'; loss.contrastive / loss.scale_invariant need it); "
        f"fix: run `cops-sweep pseudo-depth {ms2_copy} --dataset ms2 --model DIR "
        "--model-id synthetic`",
        f"network.options.pretrained: {weights} does not exist; "
        "fix: check the path, or remove network.options.pretrained",
        "trainer.accelerator: gpu requested but no CUDA device is visible; "
        "fix: set trainer.accelerator=cpu (--set trainer.accelerator=cpu), "
        "or run on a machine with 1 GPU",
        f"data.root: {tmp_path / 'ViViD'} does not exist (expected the ViViD dataset root); "
        f"fix: {ROOT_FIX['vivid']}",
    ]
    assert all("\n" not in line for line in _lines(report))
    assert [s.split for s in report.splits] == ["train", "val", "test_day", "test_rain"]
