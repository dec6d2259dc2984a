"""The names shared by the sweep service, the tracking store and the table renderer.

Every tracked trial is identifiable without the sweep process: its MLflow run carries the
``TAG_*`` tags below, and its Optuna trial carries the same facts in user attrs. A
``results`` frame (``Sweep.results()``, or the tables' MLflow reader) has one row per run
with the ``COL_*`` columns, one column per varying config key (dotted, e.g.
``loss.contrastive.n``), and one column per metric key (e.g. ``test/day/rmse``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "COLUMNS",
    "OUTCOME_ATTRS",
    "RUN_STATES",
    "TRIAL_ATTRS",
    "CellRef",
]

# MLflow run tags (and the matching Optuna trial user-attr keys, without the "cops." prefix).
TAG_STUDY = "cops.study"  # "<spec name>@<profile>"
TAG_CELL = "cops.cell"  # cell id: hash of the resolved config without the seed
TAG_LABEL = "cops.label"  # the cell's row label in the table
TAG_SEED = "cops.seed"
TAG_TRIAL = "cops.trial"  # Optuna trial number
TAG_STATE = "cops.state"  # Optuna state of the trial: COMPLETE, FAIL, PRUNED, RUNNING, ...
TAG_PROFILE = "cops.profile"
TAG_GIT_SHA = "cops.git_sha"
TAG_CONFIG_HASH = "cops.config_hash"  # hash of the full resolved config, seed included
TAG_ROLE = "cops.role"  # "study" on the parent run, "trial" on children
TAG_ERROR = "cops.error"  # a failed trial's error, one line, truncated to the tag limit
TAG_FIT_SECONDS = "cops.fit_seconds"  # seconds inside the objective
TAG_RESUME_EPOCH = "cops.resume_epoch"  # the epoch a retry resumed after
TAG_RECONCILED = "cops.reconciled"  # "1": the run was ended by reconcile, not its worker

# Columns of a results frame.
COL_STUDY = "study"
COL_TRIAL = "trial"
COL_STATE = "state"
COL_LABEL = "label"
COL_CELL = "cell"
COL_SEED = "seed"
COL_CONFIG_HASH = "config_hash"
COL_RUN_ID = "run_id"
COL_STALE = "stale"  # True when the run's cell is not in the current spec
COL_ERROR = "error"
COLUMNS: tuple[str, ...] = (
    COL_STUDY,
    COL_TRIAL,
    COL_STATE,
    COL_LABEL,
    COL_CELL,
    COL_SEED,
    COL_CONFIG_HASH,
    COL_RUN_ID,
    COL_STALE,
    COL_ERROR,
)

#: The Optuna trial user attrs cops writes. A grid trial gets the identity ones when it is
#: enqueued (a search trial when a worker draws its point); a worker adds the rest.
TRIAL_ATTRS: tuple[str, ...] = (
    "study",  # "<spec name>@<profile>"
    "profile",
    "cell",  # cell id
    "label",
    "seed",
    "config_hash",
    "params",  # the cell's dotted overrides plus "seed": the trial's command-line overrides
    "git_sha",
    "worker",  # "<host>:<pid>" of the worker that ran it
    "run_id",  # its MLflow child run
    "resume_epoch",  # the epoch it resumed at from its cell x seed checkpoint (absent: fresh)
    "metrics",  # final metrics {"test/day/rmse": ...}: the results survive without MLflow
    "fit_seconds",
    "error",  # FAIL: one line
    "pruned",  # PRUNED: the pruner's note
)
#: The attrs of one attempt's outcome: a retry copies the dead attempt's user attrs and must
#: clear these, or it would inherit a result it did not produce.
OUTCOME_ATTRS: tuple[str, ...] = (
    "error",
    "metrics",
    "run_id",
    "pruned",
    "resume_epoch",
    "fit_seconds",
)

#: Trial states, as Optuna names them.
RUN_STATES: tuple[str, ...] = ("COMPLETE", "FAIL", "PRUNED", "RUNNING", "WAITING")


@dataclass(frozen=True)
class CellRef:
    """One row of a sweep's table, independent of its seeds.

    Attributes:
        label: the row label declared in the spec.
        cell_id: hash of the fully resolved TrainConfig with the seed removed.
        overrides: the dotted overrides that define the cell on top of the spec's base.
        config: the flattened resolved config (dotted key -> JSON value), seed excluded.
    """

    label: str
    cell_id: str
    overrides: Mapping[str, Any] = field(default_factory=dict)
    config: Mapping[str, Any] = field(default_factory=dict)
