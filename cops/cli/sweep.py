"""``cops-sweep validate | run | worker | status | reconcile | studies | demo | ui``: the
sweep commands.

Each command is a few lines over ``cops.sweep``; options fall back to environment variables
(``COPS_STORAGE``, ``MLFLOW_TRACKING_URI``, ``COPS_RUNS_DIR``, ...). A bad spec, storage URL
or tracking URI exits 2 with one line and creates nothing.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from cops import schema
from cops.cli._common import explain_missing_study, fail
from cops.cli._options import SweepArgs, sweep_command

if TYPE_CHECKING:
    from cops.sweep import Sweep

__all__ = ["register"]

SpecArg = Annotated[
    Path,
    typer.Argument(
        help="A sweep spec: a file, or a name (ablation_contr) from ./sweeps or the shipped "
        "specs (cops-sweep specs lists them).",
        show_default=False,
    ),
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
#: The options of every command that names a sweep and reads its results.
_WHERE = ("profile", "storage", "tracking_uri", "runs_dir", "data_root", "sets")
#: ...and of the commands that run or watch its trials.
_WATCH = ("heartbeat_interval", "grace_period", "max_retry")
_TRIALS = ("objective", "trial_seconds")
_SLURM_HELP = "SLURM (--launcher slurm)"


@sweep_command("profile", "data_root", "sets", spec="required", study=False)
def validate(
    args: SweepArgs,
    preflight: Annotated[
        bool,
        typer.Option(
            "--preflight",
            help="Also check what training reads: data roots and split lists, the "
            "pseudo-depth cache, files the options name, devices (what `run` checks).",
        ),
    ] = False,
) -> None:
    """Check a spec completely (every profile, cell and network); run and create nothing."""
    # deferred: the sweep service's models (~150 ms) stay out of --help.
    from cops.sweep import validate_spec

    assert args.spec is not None
    profile = args.options.profile
    report = validate_spec(
        args.spec,
        profiles=[profile] if profile else None,
        overrides=args.options.overrides,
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


def _extra(pairs: list[str] | None) -> dict[str, str]:
    out: dict[str, str] = {}
    for text in pairs or []:
        key, sep, value = text.partition("=")
        if not sep or not key.strip():
            fail(f"--slurm-extra: expected KEY=VALUE (an sbatch option), got {text!r}")
        out[key.strip().lstrip("-").replace("-", "_")] = value
    return out


@sweep_command(*_WHERE, *_WATCH, *_TRIALS, spec="required", study=False)
def run(
    args: SweepArgs,
    workers: Annotated[
        str,
        typer.Option(
            "--workers",
            "-w",
            help="Workers (0: only enqueue): local processes, or SLURM array tasks; auto: one "
            "per GPU (or per --gpus-per-trial group), one on a machine without GPUs.",
        ),
    ] = "1",
    launcher: Annotated[
        str,
        typer.Option(
            "--launcher",
            help="Where the workers run: local (processes on this host) or slurm (one SLURM "
            "job array through submitit).",
        ),
    ] = "local",
    gpus: GpusOpt = None,
    gpus_per_trial: GpusPerTrialOpt = 1,
    retry_failed: Annotated[
        bool, typer.Option("--retry-failed", help="Re-queue cells whose trials failed.")
    ] = False,
    progress: Annotated[bool, typer.Option(help="Show the live progress bar.")] = True,
    wait: Annotated[
        bool,
        typer.Option(
            help="slurm: watch the array until it is done (--no-wait: submit, print the job "
            "and how to follow it, exit)."
        ),
    ] = True,
    slurm_partition: Annotated[
        str | None, typer.Option(help="sbatch --partition.", rich_help_panel=_SLURM_HELP)
    ] = None,
    slurm_time: Annotated[
        str | None,
        typer.Option(
            help="sbatch --time (MINUTES, HH:MM:SS, D-HH:MM:SS; default 24:00:00); the "
            "checkpoint signal comes 2 minutes before it.",
            rich_help_panel=_SLURM_HELP,
        ),
    ] = None,
    slurm_gpus_per_task: Annotated[
        int | None,
        typer.Option(min=0, help="sbatch --gpus-per-task.", rich_help_panel=_SLURM_HELP),
    ] = None,
    slurm_cpus_per_task: Annotated[
        int | None,
        typer.Option(min=1, help="sbatch --cpus-per-task.", rich_help_panel=_SLURM_HELP),
    ] = None,
    slurm_mem: Annotated[
        str | None, typer.Option(help="sbatch --mem (32G).", rich_help_panel=_SLURM_HELP)
    ] = None,
    slurm_account: Annotated[
        str | None, typer.Option(help="sbatch --account.", rich_help_panel=_SLURM_HELP)
    ] = None,
    slurm_qos: Annotated[
        str | None, typer.Option(help="sbatch --qos.", rich_help_panel=_SLURM_HELP)
    ] = None,
    slurm_extra: Annotated[
        list[str] | None,
        typer.Option(
            help="KEY=VALUE: any other sbatch option (constraint=a100; repeatable), as "
            "submitit's additional parameters.",
            rich_help_panel=_SLURM_HELP,
            show_default=False,
        ),
    ] = None,
    slurm_folder: Annotated[
        Path | None,
        typer.Option(
            help="submitit's job files and the tasks' logs (default: `<runs dir>/slurm/<study>`).",
            rich_help_panel=_SLURM_HELP,
            show_default=False,
        ),
    ] = None,
) -> None:
    """Check what training needs, enqueue every missing cell x seed, then run them in local
    worker processes or a SLURM job array. Exits 1 when a trial of this run failed, and says
    why; 130 on Ctrl-C, after saying which trials were re-queued."""
    # deferred: as in SweepArgs.load.
    from cops.sweep import run_sweep
    from cops.sweep.coordinator import SweepDetached, SweepInterrupted
    from cops.sweep.devices import parse_gpus

    if launcher not in ("local", "slurm"):
        fail(f"--launcher: expected local or slurm, got {launcher!r}")
    count = _workers(workers)
    slurm = None
    if launcher == "slurm":
        from cops.sweep.slurm import SlurmSettings, parse_minutes

        if slurm_time is not None:
            parse_minutes(slurm_time)  # a bad --slurm-time before anything is enqueued
        slurm = SlurmSettings(
            partition=slurm_partition,
            time=slurm_time or SlurmSettings.time,
            gpus_per_task=slurm_gpus_per_task,
            cpus_per_task=slurm_cpus_per_task,
            mem=slurm_mem,
            account=slurm_account,
            qos=slurm_qos,
            extra=_extra(slurm_extra),
            folder=slurm_folder,
        )
        count = 1 if count is None else count
    gpu_ids = parse_gpus(gpus) if gpus is not None else None
    sweep = args.load()
    try:
        result = run_sweep(
            sweep,
            workers=count,
            gpus=gpu_ids,
            gpus_per_trial=gpus_per_trial,
            retry_failed=retry_failed,
            show_progress=progress,
            slurm=slurm,
            wait=wait,
        )
    except SweepInterrupted as stop:
        for requeued in stop.requeued:
            typer.echo(f"{requeued}; rerun the same command", err=True)
        typer.echo(f"interrupted: {sweep.name}", err=True)
        raise typer.Exit(130) from None
    except SweepDetached as stop:
        typer.echo(f"stopped watching; SLURM array job {stop.job_id} runs on", err=True)
        typer.echo(f"follow it: squeue -j {stop.job_id}; cops-sweep status --study {sweep.name}")
        raise typer.Exit(130) from None
    for report in result.reconciled:
        _echo_reconcile(report)
    e = result.enqueued
    typer.echo(
        f"{sweep.name}: enqueued {e.added}, re-queued {e.retried}"
        + (f", cancelled {e.stale_cancelled} stale" if e.stale_cancelled else "")
    )
    if result.slurm_job is not None and not wait:
        typer.echo(f"submitted SLURM array job {result.slurm_job} ({count} tasks)")
        typer.echo(f"follow it: squeue -j {result.slurm_job}")
        typer.echo(f"status:    cops-sweep status --study {sweep.name}")
        return
    _print_status(sweep)
    if count != 0 and result.progress.finished:
        _publish_table(sweep)
        if sweep.options.objective == "fit":  # the trivial objective trains no model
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


@sweep_command(*_WHERE, *_WATCH, *_TRIALS)
def worker(
    args: SweepArgs,
    forever: Annotated[
        bool, typer.Option("--forever", help="Keep polling for new trials instead of exiting.")
    ] = False,
    poll_interval: Annotated[
        float, typer.Option("--poll-interval", min=0.1, help="Seconds between polls when idle.")
    ] = 2.0,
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
    """Run WAITING trials of a sweep until none is left (or forever); join from any host.

    `cops-sweep worker --study NAME` needs only the storage (`--storage` or `COPS_STORAGE`):
    the study records its spec, profile and options. With neither a spec nor `--study` the
    worker joins the storage's only unfinished study.
    """
    # deferred: as in SweepArgs.load.
    from cops.sweep import run_worker
    from cops.sweep.devices import parse_gpus, pin_gpus

    if gpu is not None:
        pin_gpus(parse_gpus(gpu, option="--gpu"))
    sweep = args.load()
    # Each trial's start and outcome are log lines (timestamped, on stderr): a worker's log.
    report = run_worker(
        sweep, forever=forever, poll_interval=poll_interval, threads=threads, size_threads=True
    )
    typer.echo(
        f"worker done: {len(report.outcomes)} trial(s), {report.count('COMPLETE')} complete, "
        f"{report.count('FAIL')} failed, {report.count('PRUNED')} pruned"
    )


@sweep_command("runs_dir", spec="none", study=False)
def demo(
    args: SweepArgs,
    workers: Annotated[int, typer.Option("--workers", "-w", min=1, help="Local workers.")] = 2,
) -> None:
    """The main job (`make demo`): the synthetic ablation_contr sweep, then its table."""
    # deferred: as in SweepArgs.load.
    from dataclasses import replace

    from cops.sweep import run_sweep

    runs_dir = args.options.runs_dir
    spec = Path("ablation_contr")  # ./sweeps/ablation_contr.yaml, else the shipped one
    options = replace(args.options, profile="synthetic")
    sweep = replace(args, spec=spec, options=options).load()
    result = run_sweep(sweep, workers=workers)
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


@sweep_command(*_WHERE)
def status(args: SweepArgs) -> None:
    """Show a sweep's progress: trials per state, each cell's seeds and objective, why the
    failed ones failed, and which were interrupted and re-queued.

    First ends the MLflow runs whose trials are over (``cops-sweep reconcile`` without
    failing stale trials: a reader does not judge heartbeats).
    """
    # deferred: as in SweepArgs.load.
    from cops.sweep.reconcile import reconcile as reconcile_sweep

    sweep = args.load(unfinished=False)
    if sweep.study() is None:
        explain_missing_study(sweep)  # not "0 done" where the results are elsewhere
    _echo_reconcile(reconcile_sweep(sweep, reap=False))
    _print_status(sweep)


@sweep_command(*_WHERE, "heartbeat_interval", "grace_period")
def reconcile(
    args: SweepArgs,
    reap: Annotated[
        bool,
        typer.Option(help="Fail and re-queue trials whose heartbeat is older than the grace."),
    ] = True,
) -> None:
    """Make MLflow agree with Optuna after crashes: end the runs of dead or finished trials.

    Safe at any time, from any host; `run` and `status` call it too.
    """
    # deferred: as in SweepArgs.load.
    from cops.sweep.reconcile import reconcile as reconcile_sweep

    sweep = args.load(unfinished=False)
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


@sweep_command("storage", spec="none", study=False)
def studies(args: SweepArgs) -> None:
    """List the studies in a storage with their trials per state."""
    from rich.console import Console
    from rich.table import Table

    # deferred: as in _sweep.
    from cops.sweep import list_studies

    found = list_studies(args.options.storage)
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


def _echo_runs_views(storage: str, tracking_uri: str, runs_dir: Path, base: str) -> None:
    """Save each study's runs-table view in MLflow (``cops.sweep.runs_view``) and print its
    link on the MLflow UI at ``base`` (``http://127.0.0.1:5000``)."""
    # deferred: as in _sweep.
    from cops.sweep.runs_view import write_runs_views

    for view in write_runs_views(storage=storage, tracking_uri=tracking_uri, runs_dir=runs_dir):
        typer.echo(f"runs table of {view.study}: {view.url(base)}")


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
    # By cell id, not label: a cell reused after an axis was added keeps its trials, which
    # recorded the label it had then.
    refs: list[tuple[str, str | None]] = [(c.label, c.cell_id) for c in sweep.cells()]
    if not refs:
        refs = [(str(label), None) for label in dict.fromkeys(current[schema.COL_LABEL])]
    for label, cell in refs:
        if cell is not None:
            rows = current[current[schema.COL_CELL] == cell]
        else:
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
    # One whose latest attempt was interrupted and re-queued (a live copy waits or runs) is
    # not failed: it says where it resumes.
    def keys(states: tuple[str, ...]) -> set[tuple[object, object]]:
        rows = current[current[schema.COL_STATE].isin(states)]
        return set(zip(rows[schema.COL_CELL], rows[schema.COL_SEED], strict=True))

    recovered, live = keys(("COMPLETE", "PRUNED")), keys(("WAITING", "RUNNING"))
    failed = current[current[schema.COL_STATE] == "FAIL"].sort_values(schema.COL_TRIAL)
    latest = {}
    for row in failed.itertuples(index=False):
        record = row._asdict()
        key = (record[schema.COL_CELL], record[schema.COL_SEED])
        if key not in recovered:
            latest[key] = record
    epochs = _checkpoint_epochs(sweep)
    for key, record in latest.items():
        name = f"trial {record[schema.COL_TRIAL]} {record[schema.COL_LABEL]!r} seed {key[1]}"
        error = record[schema.COL_ERROR] or "no error recorded"
        if key in live:
            epoch = epochs.get(record[schema.COL_TRIAL])
            where = "starts over" if epoch is None else f"resumes at epoch {epoch}"
            typer.echo(f"re-queued: {name} ({error}); {where}")
        else:
            typer.echo(f"failed: {name}: {error}")


def _checkpoint_epochs(sweep: Sweep) -> dict[int, int]:
    """Trial number -> the epoch an interrupted attempt's last checkpoint holds."""
    study = sweep.study()
    trials = [] if study is None else study.get_trials(deepcopy=False)
    out = {}
    for t in trials:
        epoch = t.user_attrs.get(schema.ATTR_CHECKPOINT_EPOCH)
        if isinstance(epoch, int):
            out[t.number] = epoch
    return out


@sweep_command("storage", "tracking_uri", "runs_dir", spec="none", study=False)
def ui(
    args: SweepArgs,
    host: Annotated[
        str, typer.Option(help="Address both UIs listen on (neither has a login).")
    ] = "127.0.0.1",
    mlflow_port: Annotated[
        int, typer.Option(min=1, max=65535, help="mlflow ui's port.")
    ] = schema.MLFLOW_UI_PORT,
    dashboard_port: Annotated[
        int, typer.Option(min=1, max=65535, help="optuna-dashboard's port.")
    ] = schema.DASHBOARD_PORT,
    mlflow_ui_url: Annotated[
        str | None,
        typer.Option(
            envvar="COPS_MLFLOW_UI_URL",
            help="The address browsers reach MLflow's UI at, which the notes' links use (a "
            "proxy, a remote host); default: where this serves it, or the tracking server.",
            show_default=False,
        ),
    ] = None,
) -> None:
    """Open the runs folder's studies in MLflow's UI and optuna-dashboard (Ctrl-C stops both).

    A runs folder that was moved or copied has its artifact locations pointed at its own
    mlartifacts/ first, so every artifact view works from where it is now; the notes' links
    into MLflow's UI are pointed at the address it is served at (docs/ui.md).
    """
    # deferred: as in _sweep.
    from cops.sweep import ui as serve
    from cops.sweep.storage import default_runs_dir, default_storage_url
    from cops.sweep.tracking import default_tracking_uri

    opts = args.options
    folder = opts.runs_dir or default_runs_dir()
    storage = opts.storage or default_storage_url(folder)
    tracking_uri = opts.tracking_uri or default_tracking_uri(folder)
    base = serve.link_base(tracking_uri, host=host, port=mlflow_port, url=mlflow_ui_url)
    serve.interrupt_on_sigterm()
    uis = serve.start_uis(
        storage=storage,
        tracking_uri=tracking_uri,
        log_dir=folder / "logs",
        host=host,
        mlflow_port=mlflow_port,
        dashboard_port=dashboard_port,
    )
    mlflow, dashboard = uis  # MLflow's UI (or the tracking server), then the dashboard
    try:
        for one in uis:
            typer.echo(f"{one.name}: " + (one.url if one.proc is None else serve.starting(one)))
        serve.wait_ready([dashboard])  # the storage reads: point its notes' links at MLflow
        if serve.point_notes(storage, base):
            typer.echo(f"notes: their MLflow links now start with {base}")
        typer.echo(f"{dashboard.name}: {dashboard.url}")
        if mlflow.proc is not None:
            serve.wait_ready([mlflow])
            typer.echo(f"{mlflow.name}: {mlflow.url}")
        _echo_runs_views(storage, tracking_uri, folder, base)
        typer.echo("Ctrl-C stops them.")
        fail(serve.watch(uis).failure(), code=1)  # watch returns only when a UI has exited
    except KeyboardInterrupt:
        pass
    finally:
        serve.stop(uis)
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
        # The paper's CSV it is laid out after, "own" for a table of the user's own.
        paper = "-" if spec.table is None else (spec.table.paper or "own")
        where = folders.get(str(path.parent.resolve()), str(path.parent))
        seeds = str(len(sweep.seeds)) if not sweep.is_search else f"{sweep.expected()} trials"
        rows.append((name, where, spec.mode, cells, seeds, paper, ", ".join(spec.profiles)))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for row in rows:
        typer.echo("  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)).rstrip())


def new(
    name: Annotated[str, typer.Argument(help="The spec's name (letters, digits, _ - .).")],
) -> None:
    """Write a commented starter spec to ./sweeps/NAME.yaml (never over an existing file);
    docs/specs.md documents every key."""
    import re
    from importlib import resources

    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", name):
        fail(f"NAME: {name!r}: use letters, digits, '_', '-' and '.' (it names the study)")
    path = Path("sweeps") / f"{name}.yaml"
    if path.exists():
        fail(f"{path} exists; pick another NAME or edit it")
    text = (resources.files("cops") / "templates" / "starter.yaml").read_text()
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text.replace("__NAME__", name))
    typer.echo(f"wrote {path}; check it with: cops-sweep validate {name} --profile synthetic")


def register(app: typer.Typer) -> None:
    """Add the sweep commands to the ``cops-sweep`` app."""
    app.command("specs")(specs)
    app.command("new")(new)
    app.command("validate")(validate)
    app.command("run")(run)
    app.command("worker")(worker)
    app.command("status")(status)
    app.command("reconcile")(reconcile)
    app.command("studies")(studies)
    app.command("demo")(demo)
    app.command("ui")(ui)
