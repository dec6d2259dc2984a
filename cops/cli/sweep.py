"""``cops-sweep validate | run | worker | status | reconcile | studies | demo | ui``: the
sweep commands.

Each command is a few lines over ``cops.sweep``; options fall back to environment variables
(``COPS_STORAGE``, ``MLFLOW_TRACKING_URI``, ``COPS_RUNS_DIR``, ...). A bad spec, storage URL
or tracking URI exits 2 with one line and creates nothing.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from cops import schema
from cops.cli._common import explain_missing_study, fail

if TYPE_CHECKING:
    from typing_extensions import Unpack

    from cops.sweep import Sweep, SweepOptions
    from cops.sweep.cells import UserOverrides

__all__ = ["register"]

SpecArg = Annotated[
    Path,
    typer.Argument(
        help="A sweep spec: a file, or a name (ablation_contr) from ./sweeps or the shipped "
        "specs (cops-sweep specs lists them).",
        show_default=False,
    ),
]
DataRootOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--data-root",
        envvar="COPS_DATA_ROOT",
        help="The dataset root for every cell (DIR), or per dataset (ms2=DIR, repeatable). "
        "Part of the study's identity: every worker must get the same.",
        show_default=False,
    ),
]
SetOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--set",
        help="KEY=VALUE: a dotted override of the base config for every cell "
        "(--set trainer.max_epochs=1; repeatable). Part of the study's identity.",
        show_default=False,
    ),
]
ProfileOpt = Annotated[
    str | None,
    typer.Option("--profile", "-p", help="Profile of the spec (default: paper)."),
]
StorageOpt = Annotated[
    str | None,
    typer.Option(
        "--storage",
        envvar="COPS_STORAGE",
        help="Optuna storage URL (default: `sqlite:///<runs dir>/optuna.db`).",
    ),
]
TrackingOpt = Annotated[
    str | None,
    typer.Option(
        "--tracking-uri",
        envvar="MLFLOW_TRACKING_URI",
        help="MLflow tracking URI (default: `sqlite:///<runs dir>/mlflow.db`).",
    ),
]
RunsDirOpt = Annotated[
    Path | None,
    typer.Option(
        "--runs-dir",
        envvar="COPS_RUNS_DIR",
        help="Folder of databases, checkpoints and logs (default: cops-runs).",
    ),
]
HeartbeatOpt = Annotated[
    int,
    typer.Option(
        "--heartbeat-interval",
        envvar="COPS_HEARTBEAT_INTERVAL",
        min=1,
        help="Seconds between heartbeats of a running trial.",
    ),
]
GraceOpt = Annotated[
    int,
    typer.Option(
        "--grace-period",
        envvar="COPS_GRACE_PERIOD",
        min=1,
        help="Seconds of silence before a running trial is failed and re-queued.",
    ),
]
MaxRetryOpt = Annotated[
    int,
    typer.Option("--max-retry", min=0, help="Re-queues of a trial whose worker died."),
]
ObjectiveOpt = Annotated[
    str,
    typer.Option(
        "--objective",
        help="What a trial runs: fit (train), or trivial (no training; for load tests).",
    ),
]
TrialSecondsOpt = Annotated[
    float,
    typer.Option("--trial-seconds", min=0.0, help="trivial objective: seconds per trial."),
]
GpusOpt = Annotated[
    str | None,
    typer.Option(
        "--gpus",
        help="GPU indices for the local workers (0,2,3), one worker per GPU (or group); "
        "default: every visible GPU. Each worker gets its own in CUDA_VISIBLE_DEVICES.",
        show_default=False,
    ),
]
GpusPerTrialOpt = Annotated[
    int,
    typer.Option(
        "--gpus-per-trial",
        min=1,
        help="GPUs of one worker, trained on with DDP (needs --set trainer.strategy=ddp "
        "--set trainer.devices=K).",
    ),
]


def _quiet_libraries() -> None:
    """Keep Optuna's and MLflow's INFO lines ("A new study created in RDB", "Creating initial
    MLflow database tables") out of the commands' output, which reports progress itself; their
    warnings still show. ``MLFLOW_LOGGING_LEVEL`` set by the user wins, and workers inherit it."""
    os.environ.setdefault("MLFLOW_LOGGING_LEVEL", "WARNING")
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)


def _sweep(
    spec: Path,
    data_root: list[str] | None = None,
    sets: list[str] | None = None,
    **options: Unpack[SweepOptions],
) -> Sweep:
    """The spec loaded with the options the user gave; the rest keep ``Sweep``'s defaults."""
    _quiet_libraries()
    # deferred: the sweep service's models and SQL helpers (~150 ms) stay out of --help.
    from cops.sweep import Sweep

    given = {k: v for k, v in options.items() if v is not None}
    user = user_overrides(data_root, sets)
    if not user.empty:
        given["overrides"] = user
    return Sweep.load(spec, **given)  # type: ignore[arg-type]


def user_overrides(data_root: list[str] | None, sets: list[str] | None) -> UserOverrides:
    """``--data-root`` (DIR, or DATASET=DIR) and ``--set KEY=VALUE`` as ``UserOverrides``.

    Roots are made absolute: a study's identity must not depend on the working directory.
    """
    # deferred: as in _sweep (pydantic models).
    from cops import schema
    from cops.config import parse_override
    from cops.sweep.cells import UserOverrides

    roots: dict[str, str] = {}
    for text in data_root or []:
        if not text.strip():  # COPS_DATA_ROOT= (empty) means none
            continue
        name, sep, rest = text.partition("=")
        dataset, path = (name, rest) if sep and name in schema.DATASETS else ("", text)
        if not path:
            fail(f"--data-root: expected DIR or DATASET=DIR, got {text!r}")
        if dataset in roots:
            fail(f"--data-root: {dataset or 'the data root'} is given twice")
        roots[dataset] = os.path.abspath(os.path.expanduser(path))
    values: dict[str, object] = {}
    for text in sets or []:
        key, value = parse_override(text)
        if key in values:
            fail(f"--set: {key} is given twice")
        if key == "data.root":
            fail("--set: data.root is set with --data-root (DIR, or DATASET=DIR)")
        values[key] = value
    return UserOverrides(set=values, data_roots=roots)


def _check_objective(name: str) -> None:
    # deferred: as in _sweep.
    from cops.sweep import OBJECTIVES

    if name not in OBJECTIVES:
        fail(f"--objective: unknown objective {name!r}; expected one of {sorted(OBJECTIVES)}")


def validate(
    spec: SpecArg,
    profile: ProfileOpt = None,
    preflight: Annotated[
        bool,
        typer.Option(
            "--preflight",
            help="Also check what training reads: data roots and split lists, the "
            "pseudo-depth cache, files the options name, devices (what `run` checks).",
        ),
    ] = False,
    data_root: DataRootOpt = None,
    sets: SetOpt = None,
) -> None:
    """Check a spec completely (every profile, cell and network); run and create nothing."""
    # deferred: as in _sweep.
    from cops.sweep import validate_spec

    report = validate_spec(
        spec,
        profiles=[profile] if profile else None,
        overrides=user_overrides(data_root, sets),
        preflight=preflight,
    )
    typer.echo(str(report))


def _workers(text: str) -> int | None:
    """``--workers``: a count (0: only enqueue), or ``auto`` (None: one per GPU, or one)."""
    text = text.strip().lower()
    if text == "auto":
        return None
    if not text.isdigit():
        fail(f"--workers: expected a count (0: only enqueue) or auto, got {text!r}")
    return int(text)


def run(
    spec: SpecArg,
    profile: ProfileOpt = None,
    workers: Annotated[
        str,
        typer.Option(
            "--workers",
            "-w",
            help="Local worker processes (0: only enqueue), or auto: one per GPU (or per "
            "--gpus-per-trial group), one on a machine without GPUs.",
        ),
    ] = "1",
    gpus: GpusOpt = None,
    gpus_per_trial: GpusPerTrialOpt = 1,
    retry_failed: Annotated[
        bool, typer.Option("--retry-failed", help="Re-queue cells whose trials failed.")
    ] = False,
    storage: StorageOpt = None,
    tracking_uri: TrackingOpt = None,
    runs_dir: RunsDirOpt = None,
    heartbeat_interval: HeartbeatOpt = 30,
    grace_period: GraceOpt = 120,
    max_retry: MaxRetryOpt = 3,
    objective: ObjectiveOpt = "fit",
    trial_seconds: TrialSecondsOpt = 0.0,
    progress: Annotated[bool, typer.Option(help="Show the live progress bar.")] = True,
    data_root: DataRootOpt = None,
    sets: SetOpt = None,
) -> None:
    """Check what training needs, enqueue every missing cell x seed, then run them in local
    worker processes. Exits 1 when a trial of this run failed, and says why."""
    # deferred: as in _sweep.
    from cops.sweep import run_sweep
    from cops.sweep.devices import parse_gpus

    _check_objective(objective)
    count = _workers(workers)
    gpu_ids = parse_gpus(gpus) if gpus is not None else None
    sweep = _sweep(
        spec,
        data_root,
        sets,
        profile=profile,
        storage=storage,
        tracking_uri=tracking_uri,
        runs_dir=runs_dir,
        heartbeat_interval=heartbeat_interval,
        grace_period=grace_period,
        max_retry=max_retry,
    )
    result = run_sweep(
        sweep,
        workers=count,
        gpus=gpu_ids,
        gpus_per_trial=gpus_per_trial,
        retry_failed=retry_failed,
        objective=objective,
        options={"seconds": trial_seconds},
        show_progress=progress,
    )
    for report in result.reconciled:
        _echo_reconcile(report)
    e = result.enqueued
    typer.echo(
        f"{sweep.name}: enqueued {e.added}, re-queued {e.retried}"
        + (f", cancelled {e.stale_cancelled} stale" if e.stale_cancelled else "")
    )
    _print_status(sweep)
    if count != 0 and result.progress.finished:
        _publish_table(sweep)
        if objective == "fit":  # the trivial objective trains no model
            _register_models(sweep)
    if e.failed_left:
        typer.echo(f"{e.failed_left} cell(s) failed earlier; re-queue them with --retry-failed")
    _echo_failures(result)
    if not result.ok:
        raise typer.Exit(1)


def _echo_failures(result: object) -> None:
    """Each failed cell x seed of this run with its one-line error and its worker's log; and
    each worker that exited non-zero."""
    # deferred: as in _sweep.
    from cops.sweep.coordinator import RunResult

    assert isinstance(result, RunResult)
    if result.failures:
        typer.echo(f"failed: {len(result.failures)} cell x seed(s) of this run", err=True)
    for failure in result.failures:
        typer.echo(f"  {failure}", err=True)
    for code, log in zip(result.worker_codes, result.logs, strict=False):
        if code != 0:
            typer.echo(f"a worker exited with code {code}; see {log}", err=True)


def worker(
    spec: SpecArg,
    profile: ProfileOpt = None,
    forever: Annotated[
        bool, typer.Option("--forever", help="Keep polling for new trials instead of exiting.")
    ] = False,
    poll_interval: Annotated[
        float, typer.Option("--poll-interval", min=0.1, help="Seconds between polls when idle.")
    ] = 2.0,
    storage: StorageOpt = None,
    tracking_uri: TrackingOpt = None,
    runs_dir: RunsDirOpt = None,
    heartbeat_interval: HeartbeatOpt = 30,
    grace_period: GraceOpt = 120,
    max_retry: MaxRetryOpt = 3,
    objective: ObjectiveOpt = "fit",
    trial_seconds: TrialSecondsOpt = 0.0,
    data_root: DataRootOpt = None,
    sets: SetOpt = None,
    gpu: Annotated[
        str | None,
        typer.Option(
            "--gpu",
            help="Pin this worker to GPU N (or a group: 0,1, for DDP trials) through "
            "CUDA_VISIBLE_DEVICES, read through one already set (a SLURM job's).",
            show_default=False,
        ),
    ] = None,
    threads: Annotated[
        int | None,
        typer.Option(
            "--threads",
            envvar="COPS_THREADS",
            min=1,
            help="Torch intra-op threads (default: OMP_NUM_THREADS, else the cores this "
            "process may use divided by the workers on its host).",
            show_default=False,
        ),
    ] = None,
) -> None:
    """Run WAITING trials of a sweep until none is left (or forever); join from any host."""
    # deferred: as in _sweep.
    from cops.sweep import OBJECTIVES, run_worker
    from cops.sweep.devices import parse_gpus, pin_gpus

    _check_objective(objective)
    if gpu is not None:
        pin_gpus(parse_gpus(gpu, option="--gpu"))
    sweep = _sweep(
        spec,
        data_root,
        sets,
        profile=profile,
        storage=storage,
        tracking_uri=tracking_uri,
        runs_dir=runs_dir,
        heartbeat_interval=heartbeat_interval,
        grace_period=grace_period,
        max_retry=max_retry,
    )
    # Each trial's start and outcome are log lines (timestamped, on stderr): a worker's log.
    report = run_worker(
        sweep,
        objective=OBJECTIVES[objective],
        options={"seconds": trial_seconds},
        forever=forever,
        poll_interval=poll_interval,
        threads=threads,
        size_threads=True,
    )
    typer.echo(
        f"worker done: {len(report.outcomes)} trial(s), {report.count('COMPLETE')} complete, "
        f"{report.count('FAIL')} failed, {report.count('PRUNED')} pruned"
    )


def demo(
    workers: Annotated[int, typer.Option("--workers", "-w", min=1, help="Local workers.")] = 2,
    runs_dir: RunsDirOpt = None,
) -> None:
    """The main job (`make demo`): the synthetic ablation_contr sweep, then its table."""
    # deferred: as in _sweep.
    from cops.sweep import run_sweep

    spec = Path("ablation_contr")  # ./sweeps/ablation_contr.yaml, else the shipped one
    sweep = _sweep(spec, profile="synthetic", runs_dir=runs_dir)
    result = run_sweep(sweep, workers=workers, objective="fit")
    _print_status(sweep)
    if result.progress.finished:
        _publish_table(sweep)
        _register_models(sweep)
    where = f" --runs-dir {runs_dir}" if runs_dir is not None else ""
    ports = f"MLflow on :{schema.MLFLOW_UI_PORT}, optuna-dashboard on :{schema.DASHBOARD_PORT}"
    typer.echo(f"watch: cops-sweep ui{where}  ({ports})")
    if result.progress.finished:
        load = f"model, cfg = cops.load_model('{sweep.best_model()}')"
        typer.echo(f"eval:  cops-sweep eval {sweep.best_model()} --split test_night")
        typer.echo(f'use:   python -c "import cops; {load}"')
    if not result.ok:
        _echo_failures(result)
        raise typer.Exit(1)


def status(
    spec: SpecArg,
    profile: ProfileOpt = None,
    storage: StorageOpt = None,
    tracking_uri: TrackingOpt = None,
    runs_dir: RunsDirOpt = None,
    data_root: DataRootOpt = None,
    sets: SetOpt = None,
) -> None:
    """Show a sweep's progress: trials per state, each cell's seeds and objective, and why
    the failed ones failed.

    First ends the MLflow runs whose trials are over (``cops-sweep reconcile`` without
    failing stale trials: a reader does not judge heartbeats).
    """
    # deferred: as in _sweep.
    from cops.sweep.reconcile import reconcile as reconcile_sweep

    sweep = _sweep(
        spec,
        data_root,
        sets,
        profile=profile,
        storage=storage,
        tracking_uri=tracking_uri,
        runs_dir=runs_dir,
    )
    if sweep.study() is None:
        explain_missing_study(sweep)  # not "0 done" where the results are elsewhere
    _echo_reconcile(reconcile_sweep(sweep, reap=False))
    _print_status(sweep)


def reconcile(
    spec: SpecArg,
    profile: ProfileOpt = None,
    storage: StorageOpt = None,
    tracking_uri: TrackingOpt = None,
    runs_dir: RunsDirOpt = None,
    heartbeat_interval: HeartbeatOpt = 30,
    grace_period: GraceOpt = 120,
    reap: Annotated[
        bool,
        typer.Option(help="Fail and re-queue trials whose heartbeat is older than the grace."),
    ] = True,
    data_root: DataRootOpt = None,
    sets: SetOpt = None,
) -> None:
    """Make MLflow agree with Optuna after crashes: end the runs of dead or finished trials.

    Safe at any time, from any host; `run` and `status` call it too.
    """
    # deferred: as in _sweep.
    from cops.sweep.reconcile import reconcile as reconcile_sweep

    sweep = _sweep(
        spec,
        data_root,
        sets,
        profile=profile,
        storage=storage,
        tracking_uri=tracking_uri,
        runs_dir=runs_dir,
        heartbeat_interval=heartbeat_interval,
        grace_period=grace_period,
    )
    report = reconcile_sweep(sweep, reap=reap)
    typer.echo(str(report))
    if report.unreachable:
        raise typer.Exit(1)


def _echo_reconcile(report: object) -> None:
    """Print a reconcile report when it changed something or could not reach MLflow."""
    # deferred: as in _sweep.
    from cops.sweep.reconcile import ReconcileReport

    assert isinstance(report, ReconcileReport)
    if report.changed or report.unreachable:
        typer.echo(str(report), err=report.unreachable)


def studies(storage: StorageOpt = None) -> None:
    """List the studies in a storage with their trials per state."""
    from rich.console import Console
    from rich.table import Table

    # deferred: as in _sweep.
    from cops.sweep import list_studies

    found = list_studies(storage)
    if not found:
        typer.echo("no studies")
        return
    table = Table("study", *(s.lower() for s in schema.RUN_STATES), box=None)
    for info in found:
        table.add_row(info.name, *(str(info.counts.get(s, 0)) for s in schema.RUN_STATES))
    Console().print(table)


def _publish_table(sweep: Sweep) -> None:
    """A finished sweep's table: written (md, tex, csv, PNGs under ``<runs dir>/tables/``),
    logged on the study's parent MLflow run, and printed as Markdown. No ``table:``, no-op."""
    if sweep.spec.table is None:
        return
    # deferred: as in _sweep.
    from cops.sweep.publish import publish_tables

    published = publish_tables(sweep)
    typer.echo("\n" + published.table.to_markdown())
    if published.files:
        typer.echo(f"tables: {published.files[0].parent}")


def _register_models(sweep: Sweep) -> None:
    """Register the best trial of each table row in MLflow's model registry (idempotent)."""
    # deferred: as in _sweep.
    from cops.sweep.models import register_best, registry_name

    registered = register_best(sweep)
    new = sum(r.new for r in registered)
    if registered:
        typer.echo(
            f"models: {registry_name(sweep.name)} ({len(registered)} rows, {new} new); "
            f"best: {sweep.best_model()}"
        )


def _print_status(sweep: Sweep) -> None:
    from rich.console import Console
    from rich.table import Table

    # deferred: as in demo.
    from cops._util import mask_url

    p = sweep.progress()
    typer.echo(
        f"{sweep.name} ({mask_url(sweep.storage_url)}): {p.done}/{p.expected} done, "
        f"running {p.running}, waiting {p.waiting}, failed {p.failed}"
        + (f", pruned {p.pruned}" if p.pruned else "")
    )
    frame = sweep.results()
    if frame.empty:
        return
    metric = sweep.spec.objective.metric
    table = Table("label", "seeds done", "states", metric, box=None)
    current = frame[~frame[schema.COL_STALE].astype(bool)]
    labels = [c.label for c in sweep.cells()] or list(dict.fromkeys(current[schema.COL_LABEL]))
    for label in labels:
        rows = current[current[schema.COL_LABEL] == label]
        done = rows[rows[schema.COL_STATE] == "COMPLETE"]
        states = ", ".join(f"{s} {n}" for s, n in rows[schema.COL_STATE].value_counts().items())
        value = "-"
        if metric in done.columns and done[metric].notna().any():
            value = f"{done[metric].mean():.4g}"
        seeds = f"{done[schema.COL_SEED].nunique()}/{len(sweep.seeds)}"
        table.add_row(str(label), seeds, states or "-", value)
    Console().print(table)
    # Why the failed ones failed: the latest attempt of each cell x seed with no result.
    finished = current[current[schema.COL_STATE].isin(("COMPLETE", "PRUNED"))]
    recovered = set(zip(finished[schema.COL_CELL], finished[schema.COL_SEED], strict=True))
    failed = current[current[schema.COL_STATE] == "FAIL"].sort_values(schema.COL_TRIAL)
    latest = {}
    for row in failed.itertuples(index=False):
        record = row._asdict()
        key = (record[schema.COL_CELL], record[schema.COL_SEED])
        if key not in recovered:
            latest[key] = record
    for record in latest.values():
        typer.echo(
            f"failed: trial {record[schema.COL_TRIAL]} {record[schema.COL_LABEL]!r} seed "
            f"{record[schema.COL_SEED]}: {record[schema.COL_ERROR] or 'no error recorded'}"
        )


def ui(
    storage: StorageOpt = None,
    tracking_uri: TrackingOpt = None,
    runs_dir: RunsDirOpt = None,
    host: Annotated[
        str, typer.Option(help="Address both UIs listen on (neither has a login).")
    ] = "127.0.0.1",
    mlflow_port: Annotated[
        int, typer.Option(min=1, max=65535, help="mlflow ui's port.")
    ] = schema.MLFLOW_UI_PORT,
    dashboard_port: Annotated[
        int, typer.Option(min=1, max=65535, help="optuna-dashboard's port.")
    ] = schema.DASHBOARD_PORT,
) -> None:
    """Open the runs folder's studies in MLflow's UI and optuna-dashboard (Ctrl-C stops both).

    A runs folder that was moved or copied has its artifact locations pointed at its own
    mlartifacts/ first, so every artifact view works from where it is now.
    """
    # deferred: as in _sweep.
    from cops.sweep.storage import default_runs_dir, default_storage_url
    from cops.sweep.tracking import default_tracking_uri
    from cops.sweep.ui import interrupt_on_sigterm, start_uis, stop, wait_ready, watch

    folder = runs_dir or default_runs_dir()
    interrupt_on_sigterm()
    uis = start_uis(
        storage=storage or default_storage_url(folder),
        tracking_uri=tracking_uri or default_tracking_uri(folder),
        log_dir=folder / "logs",
        host=host,
        mlflow_port=mlflow_port,
        dashboard_port=dashboard_port,
    )
    try:
        wait_ready(uis)
        for one in uis:
            typer.echo(f"{one.name}: {one.url}")
        typer.echo("Ctrl-C stops them.")
        fail(watch(uis).failure(), code=1)  # watch returns only when a UI has exited
    except KeyboardInterrupt:
        pass
    finally:
        stop(uis)
    typer.echo("stopped " + " and ".join(u.name for u in uis if u.proc is not None))


def specs() -> None:
    """List the sweep specs a name resolves to: ./sweeps first, then the shipped ones."""
    # deferred: as in _sweep.
    from cops.sweep.spec import available_specs, load_spec, spec_folders
    from cops.sweep.study import Sweep

    found = available_specs()
    if not found:
        typer.echo("no specs")
        return
    folders = {str(folder.resolve()): label for label, folder in spec_folders()}
    rows = [("spec", "from", "mode", "cells", "seeds", "table", "profiles")]
    for name, path in found.items():
        spec = load_spec(path)
        sweep = Sweep(spec, path=path)  # the paper profile
        cells = str(len(sweep.resolved_cells())) if not sweep.is_search else "-"
        paper = spec.table.paper if spec.table is not None and spec.table.paper else "-"
        where = folders.get(str(path.parent.resolve()), str(path.parent))
        seeds = str(len(sweep.seeds)) if not sweep.is_search else f"{sweep.expected()} trials"
        rows.append((name, where, spec.mode, cells, seeds, paper, ", ".join(spec.profiles)))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for row in rows:
        typer.echo("  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)).rstrip())


def register(app: typer.Typer) -> None:
    """Add the sweep commands to the ``cops-sweep`` app."""
    app.command("specs")(specs)
    app.command("validate")(validate)
    app.command("run")(run)
    app.command("worker")(worker)
    app.command("status")(status)
    app.command("reconcile")(reconcile)
    app.command("studies")(studies)
    app.command("demo")(demo)
    app.command("ui")(ui)
