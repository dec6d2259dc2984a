"""Preflight: find, before a sweep enqueues anything, what would make its trials fail at once.

``preflight(configs)`` looks at the distinct data roots, pseudo-depth caches, option paths and
device requests among a sweep's resolved configs (a sweep's cells share them, so each is
checked once) and returns every problem it finds, each as one line naming the file or field,
with one line saying how to fix it::

    report = preflight(cell.config for cell in cells)
    for problem in report.problems:
        print(problem)    # data.root: /x/MS2 has no train_list.txt (split train); fix: pass ...
    report.splits         # SplitCount(dataset, root, split, samples, ...) per readable split

What is checked, as ``cops.train.fit`` would meet it:

1. the data root: every split the run serves (train, val, each test split) opens with the real
   loaders at the config's modality and stride; a ``data.synthesize`` root that does not exist
   yet is written on first use, so it is not checked (one that exists is, and must hold the
   synthetic set the config asks for);
2. the pseudo-depth cache (``data.pseudo_dir`` or ``<root>/pseudo_depth/<pseudo_model>``): it
   must exist when the loss needs pseudo-depth (``cops.config.needs_pseudo``), and, when it
   exists, hold a file for every frame the served splits read (``CopsDataModule`` refuses an
   incomplete cache whatever the loss);
3. the files that ``network.options`` name (``pretrained``, ``*_path``, ``*_file``, ``*_dir``);
4. the accelerator and devices (``trainer.accelerator``, ``trainer.devices``).

Nothing is written or created. Torch and the loaders are imported only when ``preflight``
runs.
"""

from __future__ import annotations

import json
import os
import shlex
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from cops import schema
from cops.config import PRETRAINED_DIR_VAR, DataConfig, SynthSpec, TrainConfig, needs_pseudo
from cops.data.releases import MS2_LIST_FILES
from cops.errors import CopsError

if TYPE_CHECKING:
    from cops.data.base import DepthDataset

__all__ = ["PreflightReport", "Problem", "SplitCount", "preflight"]

_DATASET_TITLE = {"ms2": "MS2", "vivid": "ViViD"}
_PATH_SUFFIXES = ("_path", "_file", "_dir")
_ACCELERATORS = ("auto", "cpu", "gpu", "cuda", "mps")


@dataclass(frozen=True)
class Problem:
    """One thing that would make a trial fail, and how to fix it.

    Attributes:
        where: what is wrong, one line, starting with the field or file it concerns
            (``data.root: /x/MS2 has no train_list.txt (split train)``).
        fix: what to do about it, one line (a flag, a setting or the exact command).
    """

    where: str
    fix: str

    def __str__(self) -> str:
        return f"{self.where}; fix: {self.fix}"


@dataclass(frozen=True)
class SplitCount:
    """A split that opened, and how many samples a run iterates over in it.

    Attributes:
        dataset: ``ms2`` or ``vivid``.
        root: the data root as configured.
        split: the split name (``train``, ``val``, ``test_night``, ...).
        samples: items at ``step`` (what training or evaluation iterates).
        modality: ``thermal`` or ``rgb``.
        step: the stride used (``data.sample_step``, or the dataset's official one).
    """

    dataset: str
    root: Path
    split: str
    samples: int
    modality: str = "thermal"
    step: int = 1


@dataclass(frozen=True)
class PreflightReport:
    """Every problem found (de-duplicated, in the order the configs meet them) and the sample
    count of every split that opened."""

    problems: tuple[Problem, ...]
    splits: tuple[SplitCount, ...]

    @property
    def ok(self) -> bool:
        return not self.problems


# ---------------------------------------------------------------------------------------------
# the check
# ---------------------------------------------------------------------------------------------


def preflight(configs: Iterable[TrainConfig]) -> PreflightReport:
    """Check the data, pseudo-depth caches, option files and devices of ``configs``; see the
    module docstring. Collects every problem; raises nothing for bad input."""
    checker = _Checker()
    for cfg in configs:
        checker.check(cfg)
    return checker.finish()


_SplitKey = tuple[str, Path, str, str, int | None]  # dataset, root, split, modality, sample_step
_RootState = Literal["ok", "bad", "later"]


class _CacheUse:
    """A pseudo-depth cache folder at one modality, and what the configs read from it."""

    def __init__(self, data: DataConfig, cache: Path) -> None:
        self.data = data  # the first config that reads it (names the root in the fix)
        self.cache = cache
        self.needed = False  # some config's loss needs pseudo-depth
        self.has_train = False  # some config's train split opened
        self.frames: dict[str, str] = {}  # frame key -> the first split that reads it

    def problem(self) -> Problem | None:
        data, cache = self.data, self.cache
        if not cache.is_dir():
            # Filling a cache needs the data: a root whose train split fails is reported as such.
            if not (self.needed and self.has_train):
                return None
            return _problem(
                f"data.pseudo_dir: no pseudo-depth cache at {cache} (model "
                f"{data.pseudo_model!r}; loss.contrastive / loss.scale_invariant need it)",
                _pseudo_fix(data, cache),
            )
        # deferred: the pseudo-depth module imports numpy and the thermal chain (OpenCV).
        from cops.data.pseudo import cache_path

        # CopsDataModule refuses an incomplete cache whatever the loss.
        missing: list[Path] = []
        per_split: dict[str, int] = {}
        for frame, split in self.frames.items():
            path = cache_path(cache, frame, data.modality)
            if not path.is_file():
                missing.append(path)
                per_split[split] = per_split.get(split, 0) + 1
        if not missing:
            return None
        counts = ", ".join(f"{s} {n}" for s, n in per_split.items())
        return _problem(
            f"data.pseudo_dir: {cache} lacks {len(missing)} of {len(self.frames)} "
            f"{data.modality} pseudo-depth files the run reads "
            f"({counts}; e.g. {missing[0].relative_to(cache)})",
            _pseudo_fix(data, cache),
        )


class _Checker:
    """The state of one ``preflight`` call: what was checked already, and what was found."""

    def __init__(self) -> None:
        self.splits: list[SplitCount] = []
        self._slots: list[Problem | _CacheUse] = []  # problems, and caches checked at the end
        self._caches: dict[tuple[Path, str], _CacheUse] = {}
        self._done: set[tuple[object, ...]] = set()
        self._roots: dict[tuple[str, Path, SynthSpec | None], _RootState] = {}
        self._opened: dict[_SplitKey, DepthDataset | None] = {}

    # ----- bookkeeping ------------------------------------------------------------------

    def add(self, where: str, fix: str) -> None:
        self._slots.append(_problem(where, fix))

    def once(self, *key: object) -> bool:
        """True the first time ``key`` is seen in this call."""
        if key in self._done:
            return False
        self._done.add(key)
        return True

    # ----- per config -------------------------------------------------------------------

    def check(self, cfg: TrainConfig) -> None:
        self.check_data(cfg)
        self.check_options(cfg)
        self.check_devices(cfg)

    def check_data(self, cfg: TrainConfig) -> None:
        data = cfg.data
        splits = self.served_splits(data)
        state = self.root_state(data)
        if state == "later":
            self.check_pseudo_to_be_written(cfg)
        if state != "ok":
            return
        datasets: dict[str, DepthDataset] = {}
        for split in splits:
            ds = self.open_split(data, split)
            if ds is not None:
                datasets[split] = ds
        self.check_pseudo(cfg, datasets)

    def served_splits(self, data: DataConfig) -> list[str]:
        """train, val and the configured test splits that exist (a bad name is a problem)."""
        # The vocabulary's names, not the registry's: a run refused here (no data) must not
        # pay for importing the loaders (torch, OpenCV).
        valid = schema.DATASET_TEST_SPLITS[data.dataset]
        wanted = tuple(data.test_splits) if data.test_splits is not None else valid
        bad = [s for s in wanted if s not in valid]
        if bad or not wanted:
            shown = ", ".join(bad) if bad else "none"
            self.add(
                f"data.test_splits: {shown} (expected some of {', '.join(valid)})",
                f"set data.test_splits to some of {', '.join(valid)}, or null for all of them",
            )
        return ["train", "val", *(s for s in wanted if s in valid)]

    def root_state(self, data: DataConfig) -> _RootState:
        """``ok`` (open it now), ``bad`` (a problem) or ``later`` (a synthetic set that is
        written on first use)."""
        key = (data.dataset, Path(data.root), data.synthesize)
        if key not in self._roots:
            self._roots[key] = self._check_root(data)
        return self._roots[key]

    def _check_root(self, data: DataConfig) -> _RootState:
        root, synth = Path(data.root), data.synthesize
        title = _DATASET_TITLE[data.dataset]
        if synth is not None:
            if synth.preset != data.dataset:
                self.add(
                    f"data.synthesize.preset: {synth.preset} does not match data.dataset "
                    f"{data.dataset}",
                    f"set data.synthesize.preset={data.dataset}, or data.dataset={synth.preset}",
                )
                return "bad"
            if not root.exists() or (root.is_dir() and not any(root.iterdir())):
                return "later"  # written on first use (cops.data.synth.ensure_synthetic)
            mismatch = _synthetic_mismatch(root, synth)
            if mismatch is not None:
                self.add(
                    f"data.root: {root} {mismatch}",
                    f"point data.root elsewhere, or delete {root} so that it is written again",
                )
                return "bad"
            return "ok"
        if not root.exists():
            self.add(
                f"data.root: {root} does not exist (expected the {title} dataset root)",
                _root_fix(data),
            )
            return "bad"
        if not root.is_dir():
            self.add(
                f"data.root: {root} is not a folder (expected the {title} dataset root)",
                _root_fix(data),
            )
            return "bad"
        return "ok"

    def open_split(self, data: DataConfig, split: str) -> DepthDataset | None:
        """The split at the config's modality and stride, or None (a problem) if it fails."""
        root = Path(data.root)
        key: _SplitKey = (data.dataset, root, split, data.modality, data.sample_step)
        if key in self._opened:
            return self._opened[key]
        listed = root / MS2_LIST_FILES.get(split, "")
        if data.dataset == "ms2" and split in MS2_LIST_FILES and not listed.is_file():
            # Said before the loaders are imported (torch, OpenCV): a folder that is no MS2 tree
            # is refused at once. The loader would refuse it too (cops.data.io.read_list).
            self.add(f"data.root: {root} has no {listed.name} (split {split})", _root_fix(data))
            self._opened[key] = None
            return None
        # deferred: the registry imports the loaders (torch, OpenCV).
        from cops.data.registry import DATASET_INFO, build_dataset

        ds: DepthDataset | None = None
        try:
            ds = build_dataset(
                data.dataset,
                root=root,
                split=split,
                modality=data.modality,
                sample_step=data.sample_step,
            )
        except (CopsError, OSError) as exc:
            self.add(f"data.root: {root} split {split}: {_detail(exc, root)}", _root_fix(data))
        else:
            step = data.sample_step or DATASET_INFO[data.dataset].default_steps[split]
            self.splits.append(
                SplitCount(data.dataset, root, split, len(ds), modality=data.modality, step=step)
            )
        self._opened[key] = ds
        return ds

    def check_pseudo(self, cfg: TrainConfig, datasets: dict[str, DepthDataset]) -> None:
        """Note the frames ``cfg`` reads from its cache; ``finish`` checks each cache once,
        over every frame any config reads from it."""
        data = cfg.data
        cache = _pseudo_dir(data)
        key = (Path(os.path.abspath(cache)), data.modality)
        use = self._caches.get(key)
        if use is None:
            use = self._caches[key] = _CacheUse(data, cache)
            self._slots.append(use)  # its problem, if any, goes where it was first met
        use.needed = use.needed or needs_pseudo(cfg)
        use.has_train = use.has_train or "train" in datasets
        for split, ds in datasets.items():
            for ref in ds.refs:
                use.frames.setdefault(ref.key, split)

    def finish(self) -> PreflightReport:
        problems: list[Problem] = []
        for slot in self._slots:
            found = slot.problem() if isinstance(slot, _CacheUse) else slot
            if found is not None and found not in problems:
                problems.append(found)
        return PreflightReport(tuple(problems), tuple(self.splits))

    def check_pseudo_to_be_written(self, cfg: TrainConfig) -> None:
        """A synthetic set still to be written brings one cache, ``pseudo_depth/synthetic``:
        a loss that needs pseudo-depth must read that one (or a folder that exists)."""
        # deferred: cops.data.synth imports the renderer (OpenCV).
        from cops.data.synth import PSEUDO_MODEL_ID

        data = cfg.data
        cache = _pseudo_dir(data)
        written = Path(data.root) / "pseudo_depth" / PSEUDO_MODEL_ID
        if not needs_pseudo(cfg) or _same_path(cache, written) or cache.is_dir():
            return
        if data.pseudo_dir is None:
            fix = f"set data.pseudo_model={PSEUDO_MODEL_ID}"
        else:
            fix = f"set data.pseudo_dir=null and data.pseudo_model={PSEUDO_MODEL_ID}"
        self.add(
            f"data.pseudo_dir: no pseudo-depth cache at {cache} (the synthetic set written into "
            f"{data.root} brings only pseudo_depth/{PSEUDO_MODEL_ID})",
            fix,
        )

    def check_options(self, cfg: TrainConfig) -> None:
        for name, value in cfg.network.options.items():
            if name != "pretrained" and not name.endswith(_PATH_SUFFIXES):
                continue
            if not isinstance(value, str) or not value.strip():
                continue
            if not self.once("option", name, value):
                continue
            # The paper preset names ${COPS_PRETRAINED_DIR}/<resnet>.pth; the builder expands it.
            expanded = os.path.expandvars(value)
            path = Path(expanded).expanduser()
            if not path.exists():
                what = "does not exist"
            elif name.endswith("_dir") and not path.is_dir():
                what = "is not a folder"
            elif (name == "pretrained" or name.endswith("_file")) and not path.is_file():
                what = "is not a file"
            else:
                continue
            unset = f"${{{PRETRAINED_DIR_VAR}}}" in expanded or f"${PRETRAINED_DIR_VAR}" in expanded
            if unset:
                what = f"needs {PRETRAINED_DIR_VAR}, which is not set"
            shown = value if expanded == value else f"{value} ({path})"
            fix = f"check the path, or remove network.options.{name}"
            if name == "pretrained" and (expanded != value or unset):
                # Never train from scratch silently where the authors start from ImageNet.
                fix = (
                    f"put torchvision's or timm's {path.name} there (set {PRETRAINED_DIR_VAR} to "
                    "its folder), or --set network.options.pretrained=PATH, or "
                    "network.options.pretrained=null to train from scratch"
                )
            self.add(f"network.options.{name}: {shown} {what}", fix)

    def check_devices(self, cfg: TrainConfig) -> None:
        accelerator = cfg.trainer.accelerator.strip().lower()
        devices = cfg.trainer.devices
        if not self.once("devices", accelerator, devices):
            return
        request = _parse_devices(devices)
        if request is None:
            self.add(
                f"trainer.devices: {devices!r} is not auto, -1, a count or a list of indices "
                "such as 0,1",
                "set trainer.devices=auto (--set trainer.devices=auto)",
            )
            return
        if accelerator not in _ACCELERATORS:
            self.add(
                f"trainer.accelerator: {cfg.trainer.accelerator!r} is not one of "
                f"{', '.join(_ACCELERATORS)}",
                "set trainer.accelerator=auto (--set trainer.accelerator=auto)",
            )
        elif accelerator == "mps":
            # deferred: torch is imported only to ask which devices exist.
            import torch

            if not torch.backends.mps.is_available():
                self.add(
                    "trainer.accelerator: mps requested but MPS is not available here",
                    "set trainer.accelerator=cpu (--set trainer.accelerator=cpu), "
                    "or run on a Mac with MPS",
                )
        elif accelerator in ("gpu", "cuda"):
            self._check_gpus(accelerator, devices, request)

    def _check_gpus(self, accelerator: str, devices: int | str, request: int | list[int]) -> None:
        # deferred: torch is imported only to ask which devices exist.
        import torch

        visible = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if isinstance(request, list):
            wanted = max(request) + 1
        else:
            wanted = max(request, 1)  # -1 (all) and auto need one at least
        fix = (
            "set trainer.accelerator=cpu (--set trainer.accelerator=cpu), "
            f"or run on a machine with {wanted} GPU{'s' if wanted != 1 else ''}"
        )
        if visible == 0:
            self.add(
                f"trainer.accelerator: {accelerator} requested but no CUDA device is visible", fix
            )
        elif isinstance(request, list):
            absent = [i for i in request if i >= visible]
            if absent:
                self.add(
                    f"trainer.devices: {devices} names GPU index "
                    f"{', '.join(map(str, absent))}, but only {_gpus(visible)} visible "
                    f"(indices 0-{visible - 1})",
                    fix,
                )
        elif request > visible:
            self.add(
                f"trainer.devices: {request} GPUs requested, but only {_gpus(visible)} visible",
                fix,
            )


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------


def _problem(where: str, fix: str) -> Problem:
    return Problem(" ".join(str(where).split()), " ".join(str(fix).split()))


def _gpus(n: int) -> str:
    return f"{n} GPU is" if n == 1 else f"{n} GPUs are"


def _root_fix(data: DataConfig) -> str:
    if data.synthesize is not None:
        return f"delete {data.root} so that the synthetic set is written again on first use"
    title = _DATASET_TITLE[data.dataset]
    return f"pass --data-root DIR (the root of your {title} tree), or --profile synthetic"


def _detail(exc: BaseException, root: Path) -> str:
    """The error's text with the root it is about left out (the Problem names it)."""
    text = exc.message if isinstance(exc, CopsError) else f"{type(exc).__name__}: {exc}"
    prefix = f"{root}: "
    if text.startswith(prefix):
        text = text[len(prefix) :]
    return text.replace(f"{root}{os.sep}", "")


def _pseudo_dir(data: DataConfig) -> Path:
    """The cache folder ``CopsDataModule`` reads (``data.pseudo_dir`` or the default)."""
    if data.pseudo_dir is not None:
        return Path(data.pseudo_dir)
    return Path(data.root) / "pseudo_depth" / data.pseudo_model


def _same_path(a: Path, b: Path) -> bool:
    return os.path.abspath(a) == os.path.abspath(b)


def _pseudo_fix(data: DataConfig, cache: Path) -> str:
    """The exact command that fills ``cache`` (``cops-sweep pseudo-depth`` writes
    ``<root>/pseudo_depth/<model id>``; a synthetic set writes its own)."""
    # deferred: cops.data.synth imports the renderer (OpenCV).
    from cops.data.synth import PSEUDO_MODEL_ID

    root = Path(data.root)
    default = root / "pseudo_depth" / cache.name
    if data.synthesize is not None and _same_path(cache, root / "pseudo_depth" / PSEUDO_MODEL_ID):
        return f"delete {root} so that the synthetic set, with its pseudo-depth, is written again"
    command = (
        f"cops-sweep pseudo-depth {shlex.quote(str(root))} --dataset {data.dataset} "
        f"--model DIR --model-id {shlex.quote(cache.name)}"
    )
    if data.modality == "rgb":
        command += " --modality rgb"
    if _same_path(cache, default):
        return f"run `{command}`"
    return f"run `{command}`, then move {default} to {cache} (or set data.pseudo_dir={default})"


def _synthetic_mismatch(root: Path, spec: SynthSpec) -> str | None:
    """Why ``ensure_synthetic`` would refuse the existing ``root`` for ``spec``, or None."""
    # deferred: cops.data.synth imports the renderer (OpenCV).
    from cops.data.synth import MARKER, SYNTH_VERSION

    if not root.is_dir():
        return "is not a folder (expected a synthetic set)"
    marker = root / MARKER
    if not marker.is_file():
        return f"exists and is not a synthetic set (no {MARKER})"
    try:
        have = json.loads(marker.read_text())
    except (OSError, ValueError):
        have = None
    if not isinstance(have, dict):
        return f"holds a synthetic set with an unreadable {MARKER}"
    want = {
        "version": SYNTH_VERSION,
        "preset": spec.preset,
        "frames": spec.frames,
        "size": [int(spec.size[0]), int(spec.size[1])],
        "seed": spec.seed,
    }
    diff = [f"{k} {have.get(k)!r} (asked {v!r})" for k, v in want.items() if have.get(k) != v]
    return f"holds a different synthetic set ({', '.join(diff)})" if diff else None


def _parse_devices(devices: int | str) -> int | list[int] | None:
    """Lightning's reading of ``trainer.devices``: a count (-1 = all; ``auto`` = 0 here), a
    list of indices (``"0,1"``, ``"[2]"``, ``"2,"``), or None when it is neither."""
    if isinstance(devices, int):
        return devices if devices >= 1 or devices == -1 else None
    text = devices.strip().lower()
    if text == "auto":
        return 0
    if text.startswith("[") and text.endswith("]"):
        text = text[1:-1] + ","
    if "," in text:
        parts = [p.strip() for p in text.split(",") if p.strip()]
        if parts and all(p.isdigit() for p in parts):
            return sorted({int(p) for p in parts})
        return None
    if text == "-1":
        return -1
    if text.isdigit() and int(text) >= 1:
        return int(text)
    return None
