"""Validate a dataset tree file by file before anything trains on it.

``check_dataset("ms2", root)`` reads every file that any split's items need (frames, depth
maps, calibration, cached pseudo-depth): a missing file named by a split, a wrong bit depth,
channel count or shape, or an unreadable PNG raises ``DataError`` with one line naming the
file and what was expected. It returns per-split counts.

This checks what cops's loaders read. ``cops.data.layout.check_layout`` (``data check
--strict``) checks every file the official loaders open against the release's manifest and
lists every problem instead of stopping at the first.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from cops.data.io import read_depth_png
from cops.data.pseudo import cache_path
from cops.data.registry import DATASET_INFO, build_dataset
from cops.errors import DataError

__all__ = ["SplitReport", "check_dataset"]


class _Collect(logging.Handler):
    def __init__(self, into: list[str]) -> None:
        super().__init__(logging.WARNING)
        self.into = into

    def emit(self, record: logging.LogRecord) -> None:
        self.into.append(record.getMessage())


@contextlib.contextmanager
def _notes() -> Iterator[list[str]]:
    """The warnings the loaders log while the block runs (a sequence missing on disk)."""
    notes: list[str] = []
    logger = logging.getLogger("cops.data")
    handler = _Collect(notes)
    logger.addHandler(handler)
    try:
        yield notes
    finally:
        logger.removeHandler(handler)


@dataclass
class SplitReport:
    """What a split holds.

    Attributes:
        split: the split name.
        sequences: sequences present.
        frames: every frame of those sequences.
        samples: items at the official stride (what training / evaluation iterate).
        pseudo: model id -> frames with cached pseudo-depth.
        notes: warnings (e.g. ViViD sequences missing on disk).
    """

    split: str
    sequences: int
    frames: int
    samples: int
    pseudo: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def check_dataset(
    name: str, root: Path | str, *, modality: str = "thermal", progress: bool = False
) -> list[SplitReport]:
    """Check every file of every split of ``root``; see the module docstring."""
    from rich.console import Console
    from rich.progress import Progress

    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: not a folder (expected a {name} dataset root)")
    caches = sorted(p for p in (root / "pseudo_depth").glob("*") if p.is_dir())
    reports = []
    datasets = []
    for split in DATASET_INFO[name].splits:
        with _notes() as notes:
            ds = build_dataset(name, root=root, split=split, modality=modality)
        datasets.append(ds)
        reports.append(
            SplitReport(split, len(ds.sequences), len(ds.all_refs), len(ds), notes=notes)
        )
    total = sum(len(ds.all_refs) for ds in datasets)
    with Progress(console=Console(stderr=True), disable=not progress, transient=True) as bar:
        task = bar.add_task(f"checking {root}", total=total)
        for ds, report in zip(datasets, reports, strict=True):
            for ref in ds.all_refs:
                shape = ds.check_frame(ref)
                for cache in caches:  # an incomplete cache is reported, a bad file is an error
                    path = cache_path(cache, ref.key, modality)
                    found = path.is_file()
                    if found:
                        read_depth_png(path, shape=shape, context=ds.context(ref))
                    report.pseudo[cache.name] = report.pseudo.get(cache.name, 0) + found
                bar.advance(task)
    return reports
