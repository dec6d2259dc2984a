"""``cops-sweep data synth|check|show`` and ``cops-sweep pseudo-depth``.

Each command is a few lines over ``cops.data``; bad input (a size, a dataset file, a missing
model folder) is one line on stderr and exit code 2.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from cops import schema
from cops.cli._common import UsageError, fail

__all__ = ["register"]

RootArg = Annotated[Path, typer.Argument(help="dataset root", show_default=False)]
DatasetOpt = Annotated[str, typer.Option(help="ms2 or vivid")]
ModalityOpt = Annotated[str, typer.Option(help="thermal or rgb")]


def _size(text: str | None) -> tuple[int, int] | None:
    if text is None:
        return None
    h, sep, w = text.lower().partition("x")
    if not sep or not h.strip().isdigit() or not w.strip().isdigit():
        raise UsageError(
            f"--size: expected HxW such as 64x160 (thermal height x width), got {text!r}"
        )
    return int(h), int(w)


def _dataset(name: str) -> str:
    if name not in schema.DATASETS:
        raise UsageError(
            f"--dataset: unknown dataset {name!r}; expected one of {list(schema.DATASETS)}"
        )
    return name


def _modality(name: str) -> str:
    if name not in schema.MODALITIES:
        raise UsageError(f"--modality: expected thermal or rgb, got {name!r}")
    return name


def synth(
    out: Annotated[Path, typer.Argument(help="new folder to write the dataset into")],
    preset: Annotated[str, typer.Option(help="ms2 (outdoor day/night/rain) or vivid (indoor)")] = (
        "ms2"
    ),
    frames: Annotated[int, typer.Option(help="total frames over all splits (>= 10)")] = 300,
    size: Annotated[
        str | None, typer.Option(help="thermal HxW; default 256x640 (ms2), 256x320 (vivid)")
    ] = None,
    seed: Annotated[int, typer.Option(help="the output is deterministic for a seed")] = 0,
) -> None:
    """Write a synthetic all-day dataset in the real MS2 or ViViD layout."""
    import time

    # deferred: the renderer imports numpy and OpenCV.
    from cops.data.synth import write_synthetic

    start = time.perf_counter()
    path = write_synthetic(out, preset=preset, frames=frames, size=_size(size), seed=seed)
    typer.echo(f"wrote {frames} {preset} frames to {path} in {time.perf_counter() - start:.1f} s")


def check(
    root: RootArg,
    dataset: DatasetOpt = "ms2",
    modality: ModalityOpt = "thermal",
    strict: Annotated[
        bool,
        typer.Option(
            "--strict",
            help="also check every file the official loaders open against the release's "
            "layout manifest (all cameras, splits, calibration, odometry); list every problem",
        ),
    ] = False,
) -> None:
    """Read every file of every split; print counts, or one line naming a bad file."""
    # deferred: the loaders import torch and OpenCV.
    from cops.data.check import check_dataset
    from cops.data.layout import check_layout

    if strict:
        problems = check_layout(_dataset(dataset), root)
        for problem in problems:
            typer.echo(f"problem: {problem}", err=True)
        if problems:
            fail(f"{root}: {len(problems)} problems against the {dataset} release layout")
    reports = check_dataset(_dataset(dataset), root, modality=_modality(modality), progress=True)
    caches = sorted({m for r in reports for m in r.pseudo})
    head = f"{'split':<12} {'sequences':>9} {'frames':>7} {'samples':>7}"
    typer.echo(head + "".join(f"  pseudo[{m}]" for m in caches))
    for r in reports:
        line = f"{r.split:<12} {r.sequences:>9} {r.frames:>7} {r.samples:>7}"
        typer.echo(line + "".join(f"  {r.pseudo[m]:>{len(m) + 8}}" for m in caches))
    for r in reports:
        for note in r.notes:
            typer.echo(f"note: {note}")
    what = "conforms to the release layout and is readable" if strict else "is readable"
    typer.echo(f"ok: {root} {what} as a {dataset} tree ({modality})")


def show(
    root: RootArg,
    dataset: DatasetOpt = "ms2",
    split: Annotated[str, typer.Option(help="split name")] = "test_night",
    index: Annotated[
        int, typer.Option(help="sample index within the split (evaluation stride)")
    ] = 0,
    out: Annotated[Path, typer.Option(help="PNG to write")] = Path("panel.png"),
    modality: ModalityOpt = "thermal",
    pseudo_dir: Annotated[
        Path | None, typer.Option(help="pseudo-depth cache; default: found under ROOT/pseudo_depth")
    ] = None,
) -> None:
    """Write a labelled panel: thermal | RGB | sparse | GT | pseudo-depth."""
    # deferred: the loaders import torch and OpenCV.
    from cops.data.show import write_panel

    path = write_panel(
        out,
        name=_dataset(dataset),
        root=root,
        split=split,
        index=index,
        modality=_modality(modality),
        pseudo_dir=pseudo_dir,
    )
    typer.echo(f"wrote {path}")


def pseudo_depth(
    root: Annotated[
        Path | None,
        typer.Argument(help="dataset root (default: --data-root)", show_default=False),
    ] = None,
    dataset: DatasetOpt = "ms2",
    model: Annotated[
        Path | None,
        typer.Option(
            envvar="COPS_PSEUDO_MODEL", help="local Depth Anything V2 metric model folder"
        ),
    ] = None,
    model_id: Annotated[
        str | None, typer.Option(help="cache key; default from the folder name")
    ] = None,
    modality: Annotated[str, typer.Option(help="the image the model runs on")] = "thermal",
    device: Annotated[str, typer.Option(help="torch device")] = "cpu",
    input_size: Annotated[int, typer.Option(help="short-side size fed to the model")] = 518,
    data_root: Annotated[
        Path | None,
        typer.Option("--data-root", envvar="COPS_DATA_ROOT", help="dataset root, if not ROOT"),
    ] = None,
) -> None:
    """Precompute the pseudo-depth cache (resumes where it stopped); training only reads it."""
    # deferred: torch, OpenCV and (on use) transformers.
    from cops.data.pseudo import MODEL_HELP, DepthAnythingProvider, precompute
    from cops.data.registry import DATASET_INFO, build_dataset

    root = root or data_root
    if root is None:
        raise UsageError("ROOT: give the dataset root (or --data-root, or COPS_DATA_ROOT)")
    if model is None:
        raise UsageError(f"--model: no model folder given; {MODEL_HELP}")
    name = _dataset(dataset)
    provider = DepthAnythingProvider(model, model_id=model_id, device=device, input_size=input_size)
    splits = DATASET_INFO[name].splits
    datasets = [
        build_dataset(name, root=root, split=s, modality=_modality(modality)) for s in splits
    ]
    cache = Path(root) / "pseudo_depth" / provider.model_id
    done, skipped = precompute(datasets, provider, cache, progress=True, source=str(model))
    typer.echo(f"{cache}: computed {done} frames, {skipped} already cached")


def register(app: typer.Typer) -> None:
    """Add ``data synth|check|show`` and ``pseudo-depth`` to the ``cops-sweep`` app."""
    data = typer.Typer(
        help="Datasets: write the synthetic all-day set, check a tree, look at a sample.",
        no_args_is_help=True,
        rich_markup_mode="markdown",
    )
    data.command("synth")(synth)
    data.command("check")(check)
    data.command("show")(show)
    app.add_typer(data, name="data")
    app.command("pseudo-depth")(pseudo_depth)
