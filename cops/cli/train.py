"""``cops-sweep train``: one training run from a config file (or a preset) plus overrides."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from cops import schema

__all__ = ["register"]


def train(
    config: Annotated[
        str,
        typer.Argument(
            help="A YAML config (`preset:` plus differences), or a preset name (paper, synthetic).",
            show_default=False,
        ),
    ],
    overrides: Annotated[
        list[str] | None, typer.Argument(help="Dotted overrides: loss.contrastive.n=60")
    ] = None,
    ckpt_dir: Annotated[
        Path | None,
        typer.Option(
            help="Checkpoints, config and panels; default `cops-runs/train/<config hash>`."
        ),
    ] = None,
    tracking_uri: Annotated[
        str | None,
        typer.Option(envvar="MLFLOW_TRACKING_URI", help="Log the run to this MLflow tracking URI."),
    ] = None,
    print_config: Annotated[
        bool, typer.Option("--print-config", help="Print it and exit.")
    ] = False,
    progress: Annotated[bool, typer.Option(help="Show the progress bar.")] = True,
    data_root: Annotated[
        Path | None,
        typer.Option(
            "--data-root", envvar="COPS_DATA_ROOT", help="The dataset root (sets data.root)."
        ),
    ] = None,
    sets: Annotated[
        list[str] | None,
        typer.Option("--set", help="KEY=VALUE: one more dotted override (repeatable)."),
    ] = None,
) -> None:
    """Train one network and print its test metrics per condition."""
    import yaml

    # deferred: pydantic's models (~100 ms) stay out of --help.
    from cops.config import PRESETS, config_hash, load_config, resolve_config

    every = [*(overrides or []), *(sets or [])]
    if data_root is not None:
        every.append(f"data.root={data_root.expanduser().absolute()}")
    if not Path(config).exists() and config in PRESETS:
        cfg = resolve_config(config, overrides=every, source=f"preset {config}")
    else:
        cfg = load_config(config, every)
    if print_config:
        typer.echo(yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False), nl=False)
        return
    # deferred: torch and Lightning (seconds), kept out of --help and --print-config.
    from cops.train import fit

    logger = None
    if tracking_uri:
        from lightning.pytorch.loggers import MLFlowLogger

        logger = MLFlowLogger(experiment_name="cops-train", tracking_uri=tracking_uri)
    out = ckpt_dir or Path("cops-runs/train") / config_hash(cfg)
    metrics = fit(cfg, logger=logger, ckpt_dir=out, progress=progress)
    _print_metrics(metrics, dataset=cfg.data.dataset)
    typer.echo(f"checkpoints and panels: {out}")


def _print_metrics(metrics: dict[str, float], *, dataset: str) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title="test metrics (vs the semi-dense GT)")
    table.add_column("condition")
    for name in schema.METRIC_NAMES:
        unit = schema.METRIC_UNITS[name][dataset]
        table.add_column(f"{name.upper()} [{unit}]", justify="right")
    conditions = sorted(
        {k.split("/")[1] for k in metrics if k.startswith("test/") and k.count("/") == 2},
        key=lambda c: (c == "all", c),
    )
    for cond in conditions:
        row = [f"{metrics[f'test/{cond}/{n}']:.3f}" for n in schema.METRIC_NAMES]
        table.add_row("Average" if cond == "all" else cond, *row)
    Console().print(table)


def register(app: typer.Typer) -> None:
    """Add ``train`` to the ``cops-sweep`` app."""
    app.command("train")(train)
