"""Data loading throughput at the paper's geometry: samples/s, ``num_workers`` 0 vs 2.

A synthetic MS2 set at the native sizes (thermal 640x256, RGB 1224x384) is written to a
temporary folder; the train split is then read with a 256x640 crop, the thermal chain
(raw/2^14, 1-99% clip, normalisation) and the full augmentation (zoom, flip, jitter), plus the
pseudo-depth cache and dense GT that a COPS run reads. Each setting runs one warm-up epoch,
then is timed over several epochs; workers are persistent so start-up is not counted.

Run: ``.venv/bin/python -m benchmarks.bench_loader``
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

FRAMES = 20  # 12 train frames; repeated over epochs (the OS cache holds them, as in training)
EPOCHS = 6
BATCH = 4


def _throughput(root: Path, *, workers: int, **options: object) -> float:
    import torch
    from torch.utils.data import DataLoader

    from cops.data import build_dataset

    ds = build_dataset(
        "ms2",
        root=root,
        split="train",
        crop=(256, 640),
        augment=True,
        pseudo_dir=root / "pseudo_depth" / "synthetic",
        **options,  # type: ignore[arg-type]
    )
    loader = DataLoader(
        ds,
        batch_size=BATCH,
        shuffle=True,
        num_workers=workers,
        persistent_workers=workers > 0,
        generator=torch.Generator().manual_seed(0),
    )
    for _ in loader:  # warm-up: worker start, file cache
        pass
    n, start = 0, time.perf_counter()
    for _ in range(EPOCHS):
        for batch in loader:
            n += batch["image"].shape[0]
    return n / (time.perf_counter() - start)


def main() -> None:
    from benchmarks._machine import describe
    from cops.data.synth import write_synthetic

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "MS2"
        start = time.perf_counter()
        write_synthetic(root, preset="ms2", frames=FRAMES, size=(256, 640), seed=0)
        gen = (time.perf_counter() - start) / FRAMES
        rows = [
            ("thermal, image-wise clip", {"modality": "thermal"}),
            (
                "thermal, group-wise clip (5 frames)",
                {"modality": "thermal", "thermal_clip": "group"},
            ),
            ("RGB 1224x384 -> crop", {"modality": "rgb"}),
        ]
        results = []
        for label, options in rows:
            w0 = _throughput(root, workers=0, **options)
            w2 = _throughput(root, workers=2, **options)
            results.append((label, w0, w2))
    print(f"machine: {describe()}; load average {os.getloadavg()[0]:.1f}")
    print(f"synthetic MS2 at 640x256 (+ RGB 1224x384): {gen:.2f} s per frame to write")
    print(
        "| train split, crop 256x640, augment, pseudo + dense GT | workers 0 | workers 2 | ratio |"
    )
    print("| --- | --- | --- | --- |")
    for label, w0, w2 in results:
        print(f"| {label} | {w0:.1f} samples/s | {w2:.1f} samples/s | {w2 / w0:.2f} |")


if __name__ == "__main__":
    main()
