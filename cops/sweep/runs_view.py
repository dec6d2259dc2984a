"""A study's runs table in MLflow's UI, laid out for the ablation: a saved view, and run colours.

MLflow 3.18's experiment page keeps its layout in a *view state*: the search, the sort, the
columns shown with their order and widths, the charts and their sections. Its **Views** menu
saves one as an experiment tag ``mlflow.sharedViewState.<id>`` (a JSON envelope: ``name``,
``createdAt``, ``updatedAt`` and ``state``, the view state as a JSON string), lists every
such tag under *Saved views*, and opens one from a link whose query has
``viewStateShareKey=<id>``. Nothing else of the layout can be set from outside the browser: the
page's own default columns, the number format of metrics (the stored float, in full) and the
*Compare* page's parallel-coordinates plot (its first shared metric) are fixed by the UI.

``write_runs_view(sweep)`` saves one view per study under the id ``VIEW_ID``:

- the trial runs alone (``tags.cops.role = 'trial'``), flat, best first by the objective;
- columns: the run name, each varied axis (``params.axis.*`` where the trial runs carry those
  short params, else the axes' dotted config keys), the objective, the run's logged model;
  each as wide as its header and a full float, so that no header reads ``loss.contrastive``;
- charts: first a section with a parallel-coordinates chart of the axes against the objective
  and a bar chart of the objective; MLflow adds one chart per other metric after it;
- every run in the charts, not the first ten.

It also gives each table row (label) its own colour (MLflow's ``mlflow.runColor`` run tag; the
UI otherwise hashes run ids into a palette, and two rows can share one). A run that has a
colour keeps it, so a colour picked in the UI stays. ``cops-sweep ui`` writes the view of every
study it serves and prints each link (``write_runs_views``); the view is rewritten at each
start, so save your own layouts under another name. docs/models.md §4 describes the view and
§5 what MLflow does not let a program set.
"""

from __future__ import annotations

import colorsys
import contextlib
import json
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cops import schema
from cops._util import mask_url
from cops.errors import CopsError
from cops.sweep.study import Sweep, list_studies
from cops.sweep.tracking import Tracker, open_client

if TYPE_CHECKING:
    from mlflow.entities import Run
    from mlflow.tracking import MlflowClient

__all__ = [
    "AXIS_PARAM_PREFIX",
    "RUN_COLOR_TAG",
    "VIEW_ID",
    "VIEW_TAG_PREFIX",
    "RunsView",
    "axis_columns",
    "colour_rows",
    "runs_view_url",
    "view_state",
    "write_runs_view",
    "write_runs_views",
]

log = logging.getLogger(__name__)

#: MLflow's UI: the experiment tag prefix of a saved view, and the run tag of a run's colour.
VIEW_TAG_PREFIX = "mlflow.sharedViewState."
RUN_COLOR_TAG = "mlflow.runColor"
#: The id of cops's view in every study's experiment (its tag: ``VIEW_TAG_PREFIX + VIEW_ID``).
VIEW_ID = "cops-trials"
#: The short params a trial run carries for each varied axis (``axis.n``), when it has them.
AXIS_PARAM_PREFIX = "axis."

_SECTION = "cops-objective"  # the uuid of the view's first chart section
_MAX_STATE = 19_000  # characters of state kept plain; MLflow's experiment tags hold 20000
# A qualitative palette (Tableau 10, then its light tones): neighbours read apart.
_PALETTE = (
    "#4e79a7",
    "#f28e2b",
    "#e15759",
    "#76b7b2",
    "#59a14f",
    "#edc948",
    "#b07aa1",
    "#ff9da7",
    "#9c755f",
    "#bab0ac",
    "#a0cbe8",
    "#ffbe7d",
    "#ff9d9a",
    "#8cd17d",
    "#f1ce63",
    "#d4a6c8",
    "#86bcb6",
    "#d7b5a6",
)


@dataclass(frozen=True)
class RunsView:
    """A study's saved view: where it is, and what it shows."""

    study: str
    experiment_id: str
    columns: tuple[str, ...]  # the table's columns after the run name, as MLflow names them

    def url(self, base: str) -> str:
        """The view's link on the MLflow UI at ``base`` (``http://127.0.0.1:5000``)."""
        return runs_view_url(base, self.experiment_id)


def runs_view_url(base: str, experiment_id: str) -> str:
    """``<base>/#/experiments/<id>/runs?workflowType=machine_learning&viewStateShareKey=...``:
    the experiment's runs page in the "Model training" view, opened on cops's saved view."""
    query = f"{schema.MLFLOW_UI_TRAINING_VIEW}&viewStateShareKey={VIEW_ID}"
    return f"{base.rstrip('/')}/#/experiments/{experiment_id}/runs?{query}"


def axis_columns(runs: Sequence[Run], axes: Sequence[str]) -> list[str]:
    """The params that name the axes in the table: the short ``axis.*`` params where the trial
    runs carry them (in their first appearance's order), else the axes' full keys."""
    short: dict[str, None] = {}
    for run in runs:
        for key in run.data.params:
            if key.startswith(AXIS_PARAM_PREFIX):
                short.setdefault(key)
    return list(short) if short else list(axes)


def _width(text: str, *, least: int = 0) -> int:
    """Pixels for a column whose header (or value) is ``text``: 7.5 px a character at the
    table's font, with room for the sort mark."""
    return int(max(len(text), least) * 7.5) + 48


def view_state(
    *, objective: str, minimize: bool, params: Sequence[str], trials: int
) -> dict[str, Any]:
    """The view state MLflow's runs page reads (the keys its **Views** menu saves).

    ``params`` are the axes' param keys, ``trials`` the number of trial runs (every one is
    drawn in the bar chart).
    """
    param_cols = [f"params.`{p}`" for p in params]
    metric_col = f"metrics.`{objective}`"
    models_col = "attributes.`Models`"
    widths = {col: _width(p) for col, p in zip(param_cols, params, strict=True)}
    widths[metric_col] = _width(objective, least=18)  # a float in full: 1.5317149292367198
    charts = [
        {
            "uuid": "cops-parallel",
            "type": "PARALLEL",
            "runsCountToCompare": max(10, trials),
            "metricSectionId": _SECTION,
            "deleted": False,
            "isGenerated": False,
            "selectedParams": list(params),
            "selectedMetrics": [objective],
            "showAllRuns": True,
        },
        {
            "uuid": "cops-objective-bar",
            "type": "BAR",
            "runsCountToCompare": max(10, trials),
            "metricSectionId": _SECTION,
            "deleted": False,
            "isGenerated": False,
            "displayName": objective,
            "metricKey": objective,
        },
    ]
    # Sections sort by name unless reordered: this one's ("by axis: ...") precedes "test/...".
    section = {
        "uuid": _SECTION,
        "name": f"by axis: {objective}",
        "display": True,
        "isReordered": False,
        "deleted": False,
        "isGenerated": False,
    }
    return {
        "searchFilter": f"tags.`{schema.TAG_ROLE}` = '{schema.ROLE_TRIAL}'",
        "orderByKey": metric_col,
        "orderByAsc": minimize,
        "startTime": "ALL",
        "lifecycleFilter": "Active",
        "datasetsFilter": [],
        "modelVersionFilter": "All Runs",
        "selectedColumns": [*param_cols, metric_col, models_col],
        "columnOrder": ["attributes.`Run Name`", *param_cols, metric_col, models_col],
        "columnWidths": widths,
        "runsHiddenMode": "SHOW_ALL",
        "viewMaximized": False,
        "runListHidden": False,
        "isAccordionReordered": False,
        "useGroupedValuesInCharts": True,
        "hideEmptyCharts": True,
        "groupBy": None,
        "groupsExpanded": {},
        "globalLineChartConfig": {"xAxisKey": "step", "lineSmoothness": 0},
        "compareRunCharts": charts,
        "compareRunSections": [section],
    }


def _envelope(client: MlflowClient, experiment_id: str, name: str, state: dict[str, Any]) -> str:
    """The saved view's tag value; its creation time kept from an earlier write."""
    import base64
    import zlib

    now = int(time.time() * 1000)
    created = now
    old = client.get_experiment(experiment_id).tags.get(VIEW_TAG_PREFIX + VIEW_ID)
    if old:
        with contextlib.suppress(ValueError, KeyError, TypeError):  # not a view of ours
            created = int(json.loads(old)["createdAt"])
    text = json.dumps(state)
    if len(text) > _MAX_STATE:  # the UI's own compressed form: "deflate;" + base64(zlib)
        text = "deflate;" + base64.b64encode(zlib.compress(text.encode())).decode()
    return json.dumps({"name": name, "createdAt": created, "updatedAt": now, "state": text})


def _colour(i: int) -> str:
    if i < len(_PALETTE):
        return _PALETTE[i]
    r, g, b = colorsys.hsv_to_rgb((i * 0.618034) % 1.0, 0.55, 0.85)  # golden-angle hues
    return f"#{int(r * 255):02x}{int(g * 255):02x}{int(b * 255):02x}"


def colour_rows(client: MlflowClient, runs: Sequence[Run]) -> int:
    """Give each label (a table row) its own colour, in the order of its first trial; the
    runs of one row (its seeds) share it. A run with a colour keeps it. Returns the runs
    coloured now."""

    def trial(run: Run) -> int:
        try:
            return int(run.data.tags.get(schema.TAG_TRIAL, ""))
        except ValueError:
            return 1 << 30

    labels: dict[str, None] = {}
    for run in sorted(runs, key=trial):
        labels.setdefault(run.data.tags.get(schema.TAG_LABEL, run.info.run_id))
    colour = {label: _colour(i) for i, label in enumerate(labels)}
    done = 0
    for run in runs:
        if RUN_COLOR_TAG not in run.data.tags:
            label = run.data.tags.get(schema.TAG_LABEL, run.info.run_id)
            client.set_tag(run.info.run_id, RUN_COLOR_TAG, colour[label])
            done += 1
    return done


def write_runs_view(sweep: Sweep) -> RunsView | None:
    """Save the study's runs-table view (see the module docstring) and colour its rows; None
    when the tracking store has no experiment of the study yet."""
    client = open_client(sweep.tracking_uri)
    exp = client.get_experiment_by_name(sweep.name)
    if exp is None or exp.lifecycle_stage != "active":
        return None
    runs = _trial_runs(client, exp.experiment_id)
    objective = sweep.spec.objective.metric
    params = axis_columns(runs, sweep.axis_keys)
    state = view_state(
        objective=objective,
        minimize=sweep.direction == "minimize",
        params=params,
        trials=len(runs),
    )
    name = f"cops: trials by {objective}"
    client.set_experiment_tag(
        exp.experiment_id,
        VIEW_TAG_PREFIX + VIEW_ID,
        _envelope(client, exp.experiment_id, name, state),
    )
    colour_rows(client, runs)
    columns = tuple(state["selectedColumns"])
    return RunsView(sweep.name, exp.experiment_id, columns)


def _trial_runs(client: MlflowClient, experiment_id: str) -> list[Run]:
    out: list[Run] = []
    token: str | None = None
    query = f"tags.`{schema.TAG_ROLE}` = '{schema.ROLE_TRIAL}'"
    while True:
        page = client.search_runs(
            [experiment_id], filter_string=query, max_results=1000, page_token=token
        )
        out.extend(page)
        token = page.token
        if not token:
            return out


def write_runs_views(*, storage: str, tracking_uri: str, runs_dir: Path) -> list[RunsView]:
    """``write_runs_view`` for every study in ``storage`` that has an experiment in
    ``tracking_uri``. A study whose view cannot be written (an older study without its record,
    a tracking server that refuses the write) is skipped with one logged warning, and a
    tracking server that does not answer skips them all."""
    from mlflow.exceptions import MlflowException

    if not Tracker(tracking_uri, study="", profile="").reachable():  # its client retries minutes
        log.warning("no runs-table views: %s does not answer", mask_url(tracking_uri))
        return []
    views = []
    for info in list_studies(storage):
        if not info.recorded:
            log.warning("no runs-table view for %s: it has no sweep record", info.name)
            continue
        try:
            sweep = Sweep.from_study(
                info.name, storage=storage, tracking_uri=tracking_uri, runs_dir=runs_dir
            )
            view = write_runs_view(sweep)
        except (CopsError, MlflowException) as exc:
            text = " ".join(str(getattr(exc, "message", exc)).split())[:200]
            log.warning("no runs-table view for %s: %s", info.name, text)
            continue
        if view is not None:
            views.append(view)
    return views
