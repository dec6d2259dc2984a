"""``cops-sweep data synth|check|show`` and ``cops-sweep pseudo-depth``.

Each command is a few lines over ``cops.data``; bad input (a size, a dataset file, a missing
model folder) is one line on stderr and exit code 2.
"""

from __future__ import annotations

from pathlib import Path

import typer

from cops.cli._common import UsageError

__all__ = ["register"]

_DATASETS = ("ms2", "vivid")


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
    if name not in _DATASETS:
        raise UsageError(f"--dataset: unknown dataset {name!r}; expected one of {list(_DATASETS)}")
    return name


def _modality(name: str) -> str:
    if name not in ("thermal", "rgb"):
        raise UsageError(f"--modality: expected thermal or rgb, got {name!r}")
    return name


def register(app: typer.Typer) -> None:
    data = typer.Typer(
        help="Datasets: write the synthetic all-day set, check a tree, look at a sample.",
        no_args_is_help=True,
    )

    @data.command("synth")
    def synth(
        out: Path = typer.Argument(..., help="new folder to write the dataset into"),
        preset: str = typer.Option("ms2", help="ms2 (outdoor day/night/rain) or vivid (indoor)"),
        frames: int = typer.Option(300, help="total frames over all splits (>= 10)"),
        size: str | None = typer.Option(
            None, help="thermal HxW; default 256x640 (ms2), 256x320 (vivid)"
        ),
        seed: int = typer.Option(0, help="the output is deterministic for a seed"),
    ) -> None:
        """Write a synthetic all-day dataset in the real MS2 or ViViD layout."""
        import time

        from cops.data.synth import write_synthetic

        start = time.perf_counter()
        path = write_synthetic(out, preset=preset, frames=frames, size=_size(size), seed=seed)
        typer.echo(
            f"wrote {frames} {preset} frames to {path} in {time.perf_counter() - start:.1f} s"
        )

    @data.command("check")
    def check(
        root: Path = typer.Argument(..., help="dataset root"),
        dataset: str = typer.Option("ms2", help="ms2 or vivid"),
        modality: str = typer.Option("thermal", help="thermal or rgb"),
    ) -> None:
        """Read every file of every split; print counts, or one line naming a bad file."""
        from cops.data.check import check_dataset

        reports = check_dataset(
            _dataset(dataset), root, modality=_modality(modality), progress=True
        )
        caches = sorted({m for r in reports for m in r.pseudo})
        head = f"{'split':<12} {'sequences':>9} {'frames':>7} {'samples':>7}"
        typer.echo(head + "".join(f"  pseudo[{m}]" for m in caches))
        for r in reports:
            line = f"{r.split:<12} {r.sequences:>9} {r.frames:>7} {r.samples:>7}"
            typer.echo(line + "".join(f"  {r.pseudo[m]:>{len(m) + 8}}" for m in caches))
        for r in reports:
            for note in r.notes:
                typer.echo(f"note: {note}")
        typer.echo(f"ok: {root} is a readable {dataset} tree ({modality})")

    @data.command("show")
    def show(
        root: Path = typer.Argument(..., help="dataset root"),
        dataset: str = typer.Option("ms2", help="ms2 or vivid"),
        split: str = typer.Option("test_night", help="split name"),
        index: int = typer.Option(0, help="sample index within the split (evaluation stride)"),
        out: Path = typer.Option(Path("panel.png"), help="PNG to write"),
        modality: str = typer.Option("thermal", help="thermal or rgb"),
        pseudo_dir: Path | None = typer.Option(
            None, help="pseudo-depth cache; default: found under ROOT/pseudo_depth"
        ),
    ) -> None:
        """Write a labelled panel: thermal | RGB | sparse | GT | pseudo-depth."""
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

    app.add_typer(data, name="data")

    @app.command("pseudo-depth")
    def pseudo_depth(
        root: Path = typer.Argument(..., help="dataset root"),
        dataset: str = typer.Option("ms2", help="ms2 or vivid"),
        model: Path | None = typer.Option(
            None, envvar="COPS_PSEUDO_MODEL", help="local Depth Anything V2 metric model folder"
        ),
        model_id: str | None = typer.Option(None, help="cache key; default from the folder name"),
        modality: str = typer.Option("thermal", help="the image the model runs on"),
        device: str = typer.Option("cpu", help="torch device"),
        input_size: int = typer.Option(518, help="short-side size fed to the model"),
    ) -> None:
        """Precompute the pseudo-depth cache (resumes where it stopped); training only reads it."""
        from cops.data import DATASET_INFO, build_dataset
        from cops.data.pseudo import MODEL_HELP, DepthAnythingProvider, precompute

        if model is None:
            raise UsageError(f"--model: no model folder given; {MODEL_HELP}")
        name = _dataset(dataset)
        provider = DepthAnythingProvider(
            model, model_id=model_id, device=device, input_size=input_size
        )
        splits = DATASET_INFO[name].splits
        datasets = [
            build_dataset(name, root=root, split=s, modality=_modality(modality)) for s in splits
        ]
        cache = Path(root) / "pseudo_depth" / provider.model_id
        done, skipped = precompute(datasets, provider, cache, progress=True, source=str(model))
        typer.echo(f"{cache}: computed {done} frames, {skipped} already cached")
