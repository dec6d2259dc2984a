"""``cops-sweep export``: the commands on one trained model.

A model is named as ``cops.sweep.models`` names one: a checkpoint file, an MLflow run id, or
``models:/NAME@ALIAS`` (``models:/NAME/VERSION``). A bad name, or a network that cannot be
exported to the format, exits 2 with one line.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from cops.errors import ConfigError

if TYPE_CHECKING:
    from torch import Tensor

    from cops.config import TrainConfig

__all__ = ["register"]

ModelArg = Annotated[
    str,
    typer.Argument(
        help="A checkpoint file, an MLflow run id, or models:/NAME@ALIAS (models:/NAME/VERSION).",
        show_default=False,
    ),
]
TrackingOpt = Annotated[
    str | None,
    typer.Option(
        "--tracking-uri",
        envvar="MLFLOW_TRACKING_URI",
        help="MLflow tracking URI for run ids and models:/ names "
        "(default: `sqlite:///<runs dir>/mlflow.db`).",
    ),
]


def export(
    model: ModelArg,
    fmt: Annotated[
        str,
        typer.Option(
            "--format",
            help="torchscript (torch.jit.load) or onnx (onnxruntime; needs the export extra).",
            show_default=False,
        ),
    ],
    out: Annotated[Path, typer.Option("--out", help="The file to write.", show_default=False)],
    height: Annotated[
        int | None,
        typer.Option(
            "--height",
            min=1,
            help="Example input height (default: the config's data.crop, else the full frame).",
        ),
    ] = None,
    width: Annotated[
        int | None, typer.Option("--width", min=1, help="Example input width (likewise).")
    ] = None,
    tracking_uri: TrackingOpt = None,
) -> None:
    """Export a trained model (its network, without the training-only projection head) as
    TorchScript or ONNX, with dynamic batch, height and width."""
    if fmt not in ("torchscript", "onnx"):
        raise ConfigError(f"expected torchscript or onnx, got {fmt!r}", field="format")
    # deferred: torch, the networks and MLflow (seconds), kept out of --help.
    from cops.export import export_model
    from cops.sweep.models import load_model
    from cops.sweep.storage import default_runs_dir
    from cops.sweep.tracking import default_tracking_uri

    module, cfg = load_model(
        model,
        tracking_uri=tracking_uri or default_tracking_uri(),
        cache_dir=default_runs_dir() / "models",
    )
    default_h, default_w = _frame_size(cfg)
    h, w = height or default_h, width or default_w
    written = export_model(
        module, fmt="onnx" if fmt == "onnx" else "torchscript", out=out, example=_example(h, w)
    )
    count = sum(p.numel() for p in module.parameters())
    typer.echo(f"wrote {written} ({fmt}, {h} x {w}, {count:,} parameters)")


def _frame_size(cfg: TrainConfig) -> tuple[int, int]:
    """The example's (H, W): the training crop, else the dataset's full frame (a synthetic
    set's own size; MS2's RGB frames are larger than its thermal ones)."""
    if cfg.data.crop is not None:
        return cfg.data.crop
    # deferred: the synthetic writer imports NumPy and OpenCV.
    from cops.data.synth import default_size, ms2_rgb_size

    synth = cfg.data.synthesize
    size = synth.size if synth is not None else default_size(cfg.data.dataset)
    if cfg.data.modality == "rgb" and cfg.data.dataset == "ms2":
        return ms2_rgb_size(size)
    return size


def _example(h: int, w: int) -> tuple[Tensor, Tensor]:
    """A plausible (image, sparse) pair of that size: a ramp of depths, 5% of it as LiDAR
    (what BP-Net-style checks ask of an input), seeded."""
    import torch

    g = torch.Generator().manual_seed(0)
    rows = torch.linspace(0.0, 1.0, h).view(1, 1, h, 1)
    depth = (40.0 - 35.0 * rows).expand(1, 1, h, w)
    image = (depth / 40.0).expand(1, 3, h, w) + 0.05 * torch.randn(1, 3, h, w, generator=g)
    sparse = depth * (torch.rand(1, 1, h, w, generator=g) < 0.05)
    return image, sparse


# ----- eval and predict ----------------------------------------------------------------------

_RunsDirOpt = Annotated[
    Path | None,
    typer.Option(
        "--runs-dir",
        envvar="COPS_RUNS_DIR",
        help="Folder of databases, downloaded models and outputs (default: cops-runs).",
    ),
]
_EvalDataRootOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--data-root",
        help="The dataset root (DIR, or DATASET=DIR, repeatable; default: the root the model "
        "was trained on, which a cross-dataset evaluation must give).",
        show_default=False,
    ),
]
_DeviceOpt = Annotated[
    str, typer.Option("--device", help="auto (cuda when there is one), cpu, cuda, cuda:1, ...")
]
#: Tag prefix of an evaluation run (a child of the model's run) and its ``cops.role``.
TAG_EVAL = "cops.eval"
ROLE_EVAL = "eval"


def _resolve(
    model: str, tracking_uri: str | None, runs_dir: Path | None
) -> tuple[Path, str | None, str]:
    """(checkpoint file, the model's MLflow run id or None, tracking URI) of a model name."""
    import os

    os.environ.setdefault("MLFLOW_LOGGING_LEVEL", "WARNING")
    # deferred: the sweep service's paths and MLflow stay out of --help.
    from cops.sweep.models import resolve_model
    from cops.sweep.storage import default_runs_dir
    from cops.sweep.tracking import default_tracking_uri

    uri = tracking_uri or default_tracking_uri(runs_dir)
    cache = (runs_dir or default_runs_dir()) / "models"
    resolved = resolve_model(model, tracking_uri=uri, cache_dir=cache)
    return resolved.checkpoint, resolved.run_id, uri


def _device(name: str) -> str:
    if name != "auto":
        return name
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


def _root_for(data_root: list[str] | None, dataset: str) -> Path | None:
    """``--data-root`` DIR, or the DATASET=DIR of the evaluated dataset (None: the model's)."""
    # deferred: the vocabulary, imported here so the eval block adds no module-level import.
    from cops import schema

    bare: Path | None = None
    named: dict[str, Path] = {}
    for text in data_root or []:
        if not text.strip():
            continue
        name, sep, rest = text.partition("=")
        if sep and name in schema.DATASETS:
            named[name] = Path(rest).expanduser()
        else:
            bare = Path(text).expanduser()
    return named.get(dataset, bare)


def eval_model(
    model: ModelArg,
    dataset: Annotated[
        str | None,
        typer.Option("--dataset", help="ms2 or vivid (default: the one it was trained on)."),
    ] = None,
    data_root: _EvalDataRootOpt = None,
    split: Annotated[
        list[str] | None,
        typer.Option("--split", help="A split to evaluate (repeatable; default: the test splits)."),
    ] = None,
    modality: Annotated[
        str | None,
        typer.Option("--modality", help="thermal or rgb: must be what it was trained on."),
    ] = None,
    max_depth: Annotated[
        float | None,
        typer.Option("--max-depth", help="Evaluation range in metres (default: the dataset's)."),
    ] = None,
    gt: Annotated[
        str, typer.Option("--gt", help="semi-dense (the dataset's GT) or dense (synthetic sets).")
    ] = "semi-dense",
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            help="Folder for per_image.csv, table.md and panels/ "
            "(default: `<runs dir>/eval/<run id or checkpoint>`).",
        ),
    ] = None,
    log: Annotated[
        bool,
        typer.Option("--log", help="Record the evaluation as a child run of the model's run."),
    ] = False,
    batch_size: Annotated[
        int | None,
        typer.Option("--batch-size", min=1, help="Images per pass (default: the training's)."),
    ] = None,
    device: _DeviceOpt = "auto",
    tracking_uri: TrackingOpt = None,
    runs_dir: _RunsDirOpt = None,
) -> None:
    """Evaluate a trained model: print its per-condition table; write per-image metrics and
    panels (image | sparse | prediction | GT | error); with --log, record it in MLflow."""
    checkpoint, run_id, uri = _resolve(model, tracking_uri, runs_dir)
    if log and run_id is None:
        typer.echo(
            f"error: --log: {model} is a checkpoint file, with no MLflow run to log under; "
            "name the model by its run id or models:/NAME@ALIAS",
            err=True,
        )
        raise typer.Exit(2)
    # deferred: torch, the networks and the loaders (seconds), kept out of --help.
    from cops.evaluate import evaluate
    from cops.inference import load_checkpoint
    from cops.sweep.storage import default_runs_dir

    network, cfg = load_checkpoint(checkpoint)
    if out is None:
        out = (runs_dir or default_runs_dir()) / "eval" / (run_id or _checkpoint_tag(checkpoint))
    result = evaluate(
        network,
        cfg,
        dataset=dataset,
        root=_root_for(data_root, dataset or cfg.data.dataset),
        splits=split or None,
        modality=modality,
        max_depth=max_depth,
        gt=gt,
        batch_size=batch_size,
        device=_device(device),
        panels_dir=out / "panels",
    )
    table = result.table()
    out.mkdir(parents=True, exist_ok=True)
    (out / "table.md").write_text(table + "\n")
    result.write_csv(out / "per_image.csv")
    typer.echo(table)
    typer.echo(f"per-image metrics: {out / 'per_image.csv'}; panels: {out / 'panels'}")
    if log:
        assert run_id is not None
        tags = {
            "dataset": result.dataset,
            "root": str(result.root),
            "splits": ",".join(result.splits),
            "modality": result.modality,
            "gt": result.gt,
            "max_depth": f"{result.max_depth:g}",
            "cross_dataset": str(result.cross_dataset).lower(),
            "images": str(len(result.rows)),
        }
        name = f"eval {result.dataset} {','.join(result.conditions)} {result.gt}"
        child = _log_child(uri, run_id, name=name, tags=tags, metrics=result.metrics, out=out)
        typer.echo(f"logged: run {child} (child of {run_id})")


def _checkpoint_tag(path: Path) -> str:
    import hashlib

    digest = hashlib.sha1(str(path.resolve()).encode()).hexdigest()[:12]
    return f"{path.stem}-{digest}"


def _log_child(
    uri: str,
    parent: str,
    *,
    name: str,
    tags: dict[str, str],
    metrics: dict[str, float],
    out: Path,
) -> str:
    """A finished child run of ``parent`` with the ``cops.eval.*`` tags, the metrics logged
    once and ``out``'s files as artifacts; its id."""
    import math
    import time

    from mlflow.entities import Metric, RunStatus

    # deferred: with MLflow, which is what this function needs the vocabulary for.
    from cops import schema
    from cops.sweep.tracking import open_client

    client = open_client(uri)
    experiment = client.get_run(parent).info.experiment_id
    all_tags = {
        "mlflow.parentRunId": parent,
        schema.TAG_ROLE: ROLE_EVAL,
        **{f"{TAG_EVAL}.{k}": v for k, v in tags.items()},
    }
    run_id = client.create_run(experiment, tags=all_tags, run_name=name).info.run_id
    try:
        now = int(time.time() * 1000)
        finite = [Metric(k, v, now, 0) for k, v in metrics.items() if math.isfinite(v)]
        client.log_batch(run_id, metrics=finite)
        client.log_artifacts(run_id, str(out))
    except BaseException:
        client.set_terminated(run_id, RunStatus.to_string(RunStatus.FAILED))
        raise
    client.set_terminated(run_id, RunStatus.to_string(RunStatus.FINISHED))
    return run_id


def predict(
    model: ModelArg,
    input_dir: Annotated[
        Path,
        typer.Option(
            "--input",
            help="An MS2 tree, a ViViD tree, or `<name>.png` + `<name>_depth.png` pairs "
            "(cops.predict); never written to.",
            show_default=False,
        ),
    ],
    out: Annotated[
        Path,
        typer.Option(
            "--out", help="Where `<name>.png` (uint16, metres x 256) goes.", show_default=False
        ),
    ],
    preview: Annotated[
        bool, typer.Option("--preview", help="Also write `<name>_preview.png`, colourised.")
    ] = False,
    batch_size: Annotated[int, typer.Option("--batch-size", min=1, help="Images per pass.")] = 4,
    device: _DeviceOpt = "auto",
    progress: Annotated[bool, typer.Option(help="Show the progress bar (stderr).")] = True,
    tracking_uri: TrackingOpt = None,
    runs_dir: _RunsDirOpt = None,
) -> None:
    """Predict dense depth for a folder of images and sparse LiDAR. Exits 1 when an input was
    skipped (after writing the others), naming each with its reason."""
    checkpoint, _, _ = _resolve(model, tracking_uri, runs_dir)
    # deferred: torch, the networks and the loaders (seconds), kept out of --help.
    from cops.inference import load_checkpoint
    from cops.predict import predict_folder

    network, cfg = load_checkpoint(checkpoint)
    report = predict_folder(
        network,
        cfg,
        input_dir=input_dir,
        out_dir=out,
        batch_size=batch_size,
        device=_device(device),
        preview=preview,
        progress=progress,
    )
    typer.echo(f"wrote {len(report.written)} of {report.total} ({report.layout}) to {out}")
    if report.skipped:
        reasons = "; ".join(f"{name}: {why}" for name, why in report.skipped)
        typer.echo(f"skipped {len(report.skipped)} of {report.total}: {reasons}", err=True)
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    """Add the model commands to the ``cops-sweep`` app."""
    app.command("export")(export)
    app.command("eval")(eval_model)
    app.command("predict")(predict)
