"""A sweep's table end to end: read its runs, build it, write it, log it on the parent run.

``sweep_table(sweep)`` is ``Sweep.table()``; ``publish_tables(sweep)`` is what ``cops-sweep run``
calls when a sweep finishes: it writes ``<name>.md``, ``.tex``, ``.csv`` and the spec's PNGs into
``<runs dir>/tables/<study>/`` and logs them under ``tables/`` on the study's parent MLflow run.

It then annotates the sweep for the UIs (``annotate_study``): the parent run gets the best
trial's metrics under ``winner/`` (``schema.BEST_METRIC_PREFIX``: a prefix MLflow's chart
view sorts after the trials' ``test/``, ``train/`` and ``val/``), ``cops.best_run_id`` /
``cops.best_label`` and the spec as ``spec.yaml``; every child run a name that starts with
what tells it apart (``run_name``) and a description with its overrides and the checkpoint its
test metrics come from; the Optuna
study a note with the table, a link to the parent run, cops's importance of each axis and
each cell's trial numbers, and each trial a note with its label and a link to its run. A
grid's importance (``cops.sweep.importance``: a one-way ANOVA of the objective per axis) is
also on the parent run: its description, ``importance/<axis>`` metrics and
``importance.json``. The links into MLflow's UI start with ``cops.sweep.ui.notes_base``.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cops import schema
from cops._util import write_atomic
from cops.errors import ConfigError
from cops.sweep._optuna import LINK_BASE_ATTR, overrides_text, study_note, write_note
from cops.sweep._queries import best
from cops.sweep.cells import run_name, run_name_leads
from cops.sweep.importance import GridImportance, grid_importance
from cops.sweep.tracking import Tracker
from cops.sweep.ui import notes_base
from cops.tables.build import Table, build_table
from cops.tables.plots import plot_table
from cops.tables.sources import SOURCES, read_mlflow_runs, read_optuna_runs

if TYPE_CHECKING:
    import pandas as pd

    from cops.sweep.study import Sweep

__all__ = [
    "Published",
    "annotate_study",
    "check_table",
    "log_on_parent",
    "publish_tables",
    "read_sweep_runs",
    "run_name",
    "run_name_leads",
    "sweep_table",
]


def check_table(sweep: Sweep) -> Table:
    """Validate the sweep's ``table:`` block against its cells, reading no runs.

    For ``cops-sweep validate``: a cell that matches no column group, two cells on one row, or
    a baseline that matches no cell raise ``ConfigError`` naming the field.
    """
    return build_table(sweep.table_spec(), sweep.cells(), None, seeds=sweep.seeds)


def read_sweep_runs(sweep: Sweep, *, source: str = "mlflow") -> pd.DataFrame:
    """The sweep's results frame from its MLflow store (default) or its Optuna storage.

    Reading never creates a store: a SQLite file that does not exist is an error.
    """
    if source not in SOURCES:
        raise ConfigError(
            f"unknown source {source!r}; expected one of {list(SOURCES)}", field="source"
        )
    cells = sweep.cells()
    if source == "mlflow":
        return read_mlflow_runs(sweep.tracking_uri, sweep.name, cells=cells)
    return read_optuna_runs(sweep.storage_url, sweep.name, cells=cells)


def sweep_table(sweep: Sweep, *, source: str = "mlflow", compare_paper: bool = False) -> Table:
    """The sweep's table under its current spec (``Sweep.table()``)."""
    spec = sweep.table_spec()
    runs = read_sweep_runs(sweep, source=source)
    return build_table(spec, sweep.cells(), runs, seeds=sweep.seeds, compare_paper=compare_paper)


@dataclass
class Published:
    """What ``publish_tables`` wrote and logged."""

    table: Table
    files: list[Path] = field(default_factory=list)
    parent_run_id: str | None = None
    skipped_plots: str | None = None  # why no PNG was drawn, when none was


def publish_tables(
    sweep: Sweep,
    *,
    table: Table | None = None,
    out_dir: str | Path | None = None,
    source: str = "mlflow",
    plots: bool = True,
    log: bool = True,
) -> Published:
    """Write the sweep's table (Markdown, LaTeX, CSV) and PNGs; log them on the parent run.

    Args:
        sweep: a loaded ``cops.sweep.Sweep``.
        table: the table to publish; None = ``sweep_table(sweep, source=source)``.
        out_dir: where the files go; None = ``<sweep.runs_dir>/tables/<study>``.
        plots: draw the spec's plots (skipped, with the reason, while no run is complete).
        log: log the files as artifacts under ``tables/`` on the study's parent MLflow run.

    Raises:
        ConfigError: a bad table spec, or ``log`` without a parent run in the tracking store.
    """
    table = table or sweep_table(sweep, source=source)
    out = Path(out_dir) if out_dir is not None else Path(sweep.runs_dir) / "tables" / sweep.name
    published = Published(table=table)
    stem = sweep.spec.name
    for suffix, text in (
        ("md", table.to_markdown()),
        ("tex", table.to_latex()),
        ("csv", table.to_csv()),
    ):
        path = out / f"{stem}.{suffix}"
        write_atomic(path, text)
        published.files.append(path)
    if plots and table.counts.complete:
        published.files += plot_table(table, out)
    elif plots:
        published.skipped_plots = "no run is complete yet"
    if log:
        published.parent_run_id = log_on_parent(sweep, published.files)
        annotate_study(sweep, table_markdown=table.to_markdown())
    return published


def log_on_parent(sweep: Sweep, files: list[Path]) -> str:
    """Log ``files`` under ``tables/`` on the study's parent MLflow run; returns its id."""
    tracker = Tracker(sweep.tracking_uri, study=sweep.name, profile=sweep.profile)
    if not tracker.find_study() or tracker.parent_run_id is None:
        raise ConfigError(
            f"study {sweep.name!r} has no parent run in the tracking store; run the sweep first",
            field="tracking-uri",
        )
    for path in files:
        tracker.client.log_artifact(tracker.parent_run_id, str(path), artifact_path="tables")
    return tracker.parent_run_id


def _ui_link(base: str, experiment_id: str, run_id: str) -> str:
    """A run's page in MLflow's UI at ``base``, in its "Model training" view."""
    view = schema.MLFLOW_UI_TRAINING_VIEW
    return f"{base}/#/experiments/{experiment_id}/runs/{run_id}?{view}"


def _test_checkpoint(sweep: Sweep, tracker: Tracker, run: Any) -> str:
    cell, seed = run.data.tags.get(schema.TAG_CELL), run.data.tags.get(schema.TAG_SEED)
    local = cell is not None and seed is not None and seed.isdigit()
    if local and (sweep.ckpt_dir(cell, int(seed)) / "best.ckpt").is_file():
        have_best = True
    else:
        have_best = any(
            a.path.endswith("best.ckpt")
            for a in tracker.client.list_artifacts(run.info.run_id, "checkpoints")
        )
    if have_best:
        return (
            "Test metrics (`test/*`) come from `best.ckpt`: the epoch with the lowest "
            "`val/rmse` (logged under `checkpoints/`)."
        )
    return "Test metrics (`test/*`) come from the weights at the end of training (no `best.ckpt`)."


def _child_note(sweep: Sweep, tracker: Tracker, run: Any, cells: dict[str, Any]) -> str:
    tags = run.data.tags
    label, seed = tags.get(schema.TAG_LABEL, "?"), tags.get(schema.TAG_SEED, "?")
    cell = cells.get(tags.get(schema.TAG_CELL, ""))
    overrides = dict(cell.overrides) if cell is not None else {}
    lines = [
        f"**{label}**, seed {seed}, trial {tags.get(schema.TAG_TRIAL, '?')} "
        f"({tags.get(schema.TAG_STATE, '?')}) of `{sweep.name}`.",
        "",
        f"Overrides on the spec's base: `{overrides_text({**overrides, 'seed': seed})}`"
        if cell is not None
        else "Its cell is no longer in the spec.",
        "",
        _test_checkpoint(sweep, tracker, run),
    ]
    return "\n".join(lines)


def annotate_study(sweep: Sweep, *, table_markdown: str | None = None) -> str | None:
    """Annotate a sweep for MLflow's UI and optuna-dashboard; the parent run id (None: the
    tracking store has no study). Idempotent: only what changed is written."""
    tracker = Tracker(sweep.tracking_uri, study=sweep.name, profile=sweep.profile)
    if not tracker.find_study() or tracker.parent_run_id is None:
        return None
    parent = tracker.parent_run_id
    assert tracker.experiment_id is not None
    _annotate_experiment(sweep, tracker)
    importance = grid_importance(sweep)
    _annotate_parent(sweep, tracker, importance)
    runs = _annotate_children(sweep, tracker)
    study = sweep.study()
    if study is not None:
        import optuna

        recorded = study._storage.get_study_system_attrs(study._study_id).get(LINK_BASE_ATTR)
        base = notes_base(tracker.uri, recorded=recorded)
        exp = tracker.experiment_id
        trials = study.get_trials(deepcopy=False)
        write_note(
            study,
            study_note(
                sweep,
                table_markdown=table_markdown,
                mlflow_parent=_ui_link(base, exp, parent),
                importance_markdown=importance.to_markdown() if importance else None,
                trials=[
                    (
                        t.number,
                        t.user_attrs[schema.ATTR_CELL],
                        t.user_attrs.get(schema.ATTR_SEED),
                        t.state.name,
                    )
                    for t in trials
                    if t.user_attrs.get(schema.ATTR_CELL)
                ],
            ),
        )
        for frozen in trials:
            run_id = frozen.user_attrs.get(schema.ATTR_RUN_ID)
            if run_id is None:
                continue
            attrs = frozen.user_attrs
            # A run moved to another experiment (rare) keeps its own; else the study's.
            where = runs.get(run_id, exp)
            body = (
                f"**{attrs.get(schema.ATTR_LABEL, '?')}**, seed {attrs.get(schema.ATTR_SEED)}"
                f"\n\nMLflow run: {_ui_link(base, where, run_id)}\n"
            )
            write_note(optuna.Trial(study, frozen._trial_id), body)
        if recorded != base:
            study._storage.set_study_system_attr(study._study_id, LINK_BASE_ATTR, base)
    return parent


def _annotate_experiment(sweep: Sweep, tracker: Tracker) -> None:
    """The experiment's kind (a training one) and its description (the spec's)."""
    client = tracker.client
    assert tracker.experiment_id is not None
    experiment = client.get_experiment(tracker.experiment_id)
    if schema.MLFLOW_EXPERIMENT_KIND not in experiment.tags:  # made before cops set it
        client.set_experiment_tag(
            tracker.experiment_id, schema.MLFLOW_EXPERIMENT_KIND, schema.EXPERIMENT_KIND_TRAINING
        )
    if not experiment.tags.get(schema.MLFLOW_NOTE) and sweep.spec.description:
        client.set_experiment_tag(
            tracker.experiment_id, schema.MLFLOW_NOTE, sweep.spec.description.strip()
        )


def _annotate_parent(sweep: Sweep, tracker: Tracker, importance: GridImportance | None) -> None:
    """The parent run: the best trial's metrics and ids, the spec, and a grid's importance
    of each axis (its description, ``importance/<axis>`` metrics, ``importance.json``)."""
    from mlflow.entities import Metric, RunTag

    client, parent = tracker.client, tracker.parent_run_id
    assert parent is not None
    now = int(time.time() * 1000)
    run = client.get_run(parent)
    have = run.data.metrics
    wanted: dict[str, float] = {}
    tags: list[RunTag] = []
    top = best(sweep)
    if top is not None:
        wanted |= {
            f"{schema.BEST_METRIC_PREFIX}{k}": float(v)
            for k, v in top.items()
            if isinstance(k, str)
            and k.startswith(("test/", "val/"))
            and isinstance(v, (int, float))
            and v == v  # not NaN
        }
        tags += [
            RunTag(schema.TAG_BEST_RUN_ID, str(top[schema.COL_RUN_ID])),
            RunTag(schema.TAG_BEST_LABEL, str(top[schema.COL_LABEL])),
        ]
    if importance is not None:
        wanted |= importance.metrics()
        note = _parent_note(sweep, importance)
        if run.data.tags.get(schema.MLFLOW_NOTE) != note:
            tags.append(RunTag(schema.MLFLOW_NOTE, note))
        client.log_dict(parent, importance.to_dict(), "importance.json")
    metrics = [Metric(k, v, now, 0) for k, v in wanted.items() if have.get(k) != v]
    if metrics or tags:
        client.log_batch(parent, metrics=metrics[:1000], tags=tags)
    spec_path = Path(sweep.source)
    spec_text = (
        spec_path.read_text()
        if spec_path.is_file()
        else json.dumps(sweep.spec.model_dump(mode="json"), indent=2)
    )
    client.log_text(parent, spec_text, "spec.yaml")


def _parent_note(sweep: Sweep, importance: GridImportance) -> str:
    """The parent run's description: the spec's, then the importance of each axis."""
    head = (sweep.spec.description or "").strip()
    return (
        (head + "\n\n" if head else "")
        + "## Importance of each axis\n\n"
        + "A one-way ANOVA of the objective per axis, the seeds as replicates (cops, "
        + "docs/ui.md); also the `importance/<axis>` metrics and `importance.json`.\n\n"
        + importance.to_markdown()
    )


def _annotate_children(sweep: Sweep, tracker: Tracker) -> dict[str, str]:
    """Each trial's run: its name and description. Returns run id -> experiment id."""
    client = tracker.client
    cells = {c.cell_id: c for c in sweep.cells()}
    runs = tracker.trial_runs()
    labels = list(dict.fromkeys([c.label for c in cells.values()]))
    leads = run_name_leads(labels)
    for run in runs:
        run_tags = run.data.tags
        label = run_tags.get(schema.TAG_LABEL, "?")
        name = run_name(
            label,
            run_tags.get(schema.TAG_SEED),
            run_tags.get(schema.TAG_TRIAL),
            lead=leads.get(label, ""),
        )
        if run.info.run_name != name:
            client.update_run(run.info.run_id, name=name)
        note = _child_note(sweep, tracker, run, cells)
        if run_tags.get(schema.MLFLOW_NOTE) != note:
            client.set_tag(run.info.run_id, schema.MLFLOW_NOTE, note)
    return {run.info.run_id: run.info.experiment_id for run in runs}
