"""The names every layer shares: the vocabulary of metrics, conditions, datasets and networks,
and the keys under which the sweep service records trials in Optuna and MLflow.

This is a leaf module (it imports nothing of ``cops`` and nothing heavy), so that a config,
a table spec or the CLI can name a metric or a tag without importing torch or Optuna.

**Vocabulary.** ``METRIC_NAMES`` and ``METRIC_DIRECTIONS`` (the one table of whether a logged
quantity is minimised or maximised, read by Optuna's study direction and the tables' best
marks), ``CONDITIONS`` and ``DATASET_CONDITIONS``, ``DATASETS`` and ``DATASET_TEST_SPLITS``,
``MODALITIES``, and ``NETWORK_NAMES`` with ``NETWORK_BUILDERS`` (the registry in
``cops.networks`` is checked against them).

**Records.** Every tracked trial is identifiable without the sweep process: its MLflow run
carries the ``TAG_*`` tags below, and its Optuna trial carries the same facts in user attrs. A
``results`` frame (``Sweep.results()``, or the tables' MLflow reader) has one row per run
with the ``COL_*`` columns, one column per varying config key (dotted, e.g.
``loss.contrastive.n``), and one column per metric key (e.g. ``test/day/rmse``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

__all__ = [
    "ATTR_METRIC_PREFIX",
    "COLUMNS",
    "CONDITIONS",
    "DATASETS",
    "DATASET_CONDITIONS",
    "DATASET_TEST_SPLITS",
    "METRIC_DIRECTIONS",
    "METRIC_NAMES",
    "METRIC_TITLES",
    "METRIC_UNITS",
    "MODALITIES",
    "NETWORK_BUILDERS",
    "NETWORK_NAMES",
    "OUTCOME_ATTRS",
    "RUN_STATES",
    "TRIAL_ATTRS",
    "CellRef",
    "Direction",
    "metric_attrs",
    "metric_direction",
    "trial_metrics",
]

# ---------------------------------------------------------------------------------------------
# vocabulary
# ---------------------------------------------------------------------------------------------

#: The evaluation metrics, in table order.
METRIC_NAMES: tuple[str, ...] = ("rmse", "mae", "irmse", "imae")

Direction = Literal["minimize", "maximize"]

#: Whether each logged quantity is better low or high, keyed by the last component of a metric
#: key (``test/rain/rmse`` -> ``rmse``). Optuna study directions and the table renderer's
#: "best" marks both come from here.
METRIC_DIRECTIONS: dict[str, Direction] = {
    "rmse": "minimize",
    "mae": "minimize",
    "irmse": "minimize",
    "imae": "minimize",
    "loss": "minimize",
    "loss_base": "minimize",
    "loss_si": "minimize",
    "loss_contr": "minimize",
}


#: How the tables print each metric's name.
METRIC_TITLES: dict[str, str] = {"rmse": "RMSE", "mae": "MAE", "irmse": "iRMSE", "imae": "iMAE"}

#: Each metric's unit per dataset (docs/method.md §9.3): inverse depth in 1/km on MS2, 1/m on
#: ViViD (the metrics' ``inverse_scale``).
METRIC_UNITS: dict[str, dict[str, str]] = {
    "rmse": {"ms2": "m", "vivid": "m"},
    "mae": {"ms2": "m", "vivid": "m"},
    "irmse": {"ms2": "1/km", "vivid": "1/m"},
    "imae": {"ms2": "1/km", "vivid": "1/m"},
}


def metric_direction(metric_key: str) -> Direction:
    """``minimize`` or ``maximize`` for a metric name or key (``rmse``, ``test/rain/rmse``).

    The key is resolved by its last ``/``-separated part. A name not in ``METRIC_DIRECTIONS``
    raises ``ValueError`` listing the known ones; callers add how to set a direction instead.
    """
    name = metric_key.rsplit("/", 1)[-1]
    try:
        return METRIC_DIRECTIONS[name]
    except KeyError:
        known = ", ".join(sorted(METRIC_DIRECTIONS))
        raise ValueError(
            f"unknown metric {name!r} in key {metric_key!r}; expected one of: {known}"
        ) from None


#: The datasets, and the test conditions each reports, in the paper's table order.
DATASET_CONDITIONS: dict[str, tuple[str, ...]] = {
    "ms2": ("day", "night", "rain"),
    "vivid": ("bright", "dark"),
}
DATASETS: tuple[str, ...] = tuple(DATASET_CONDITIONS)
#: Each dataset's test splits in table order, one per condition (``test_night``): those of
#: ``cops.data.registry.DATASET_INFO``, here for the checks that must not import the loaders.
DATASET_TEST_SPLITS: dict[str, tuple[str, ...]] = {
    name: tuple(f"test_{c}" for c in conditions) for name, conditions in DATASET_CONDITIONS.items()
}
#: Every test condition a dataset can report, in table order.
CONDITIONS: tuple[str, ...] = tuple(c for cs in DATASET_CONDITIONS.values() for c in cs)
#: The image a network sees beside the LiDAR.
MODALITIES: tuple[str, ...] = ("thermal", "rgb")
#: The built-in networks' builders, addressed as an entry point addresses one
#: (``module:function``): ``cops.networks.NETWORKS`` holds exactly these, and a spec's
#: ``network.options`` are checked against their signatures read from these modules' sources
#: (``cops._signature``), without importing torch.
NETWORK_BUILDERS: dict[str, str] = {
    "bpnet": "cops.networks.bpnet:build_bpnet",
    "completionformer": "cops.networks.completionformer:build_completionformer",
    "cspn": "cops.networks.cspn:build_cspn",
    "dyspn": "cops.networks.dyspn:build_dyspn",
    "guidenet": "cops.networks.guidenet:build_guidenet",
    "lrru": "cops.networks.lrru:build_lrru",
    "nlspn": "cops.networks.nlspn:build_nlspn",
    "s2d": "cops.networks.s2d:build_s2d",
}
#: The registered networks (``cops.networks.NETWORKS`` has exactly these keys).
NETWORK_NAMES: tuple[str, ...] = tuple(sorted(NETWORK_BUILDERS))

# ---------------------------------------------------------------------------------------------
# records: MLflow tags, Optuna attrs, results columns
# ---------------------------------------------------------------------------------------------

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
# A sweep trial's latest resume checkpoint, an artifact of its run (cops/sweep/checkpoints.py):
# set only once the upload completed, so a reader never follows a half-written one.
TAG_CKPT_PATH = "cops.ckpt.path"  # artifact path of the latest last.ckpt
TAG_CKPT_EPOCH = "cops.ckpt.epoch"  # the epoch it holds (Lightning's, from 0)
TAG_CKPT_SHA256 = "cops.ckpt.sha256"
TAG_CKPT_SIZE = "cops.ckpt.size"  # bytes
TAG_RESUMED_FROM_RUN = "cops.resumed_from.run"  # the run whose checkpoint a retry resumed
TAG_RESUMED_FROM_EPOCH = "cops.resumed_from.epoch"  # the epoch it resumed at (epochs saved)
TAG_DEVICE = "cops.device"  # as ATTR_DEVICE, on the trial's run
TAG_SLURM_JOB = "cops.slurm.job_id"  # as ATTR_SLURM_JOB
TAG_SLURM_TASK = "cops.slurm.array_task_id"  # as ATTR_SLURM_TASK
TAG_BEST_RUN_ID = "cops.best_run_id"  # on the parent run: the best trial's child run
TAG_BEST_LABEL = "cops.best_label"  # on the parent run: the best trial's row label
#: The prefix of the best trial's metrics logged on the parent run (``winner/test/all/rmse``).
#: MLflow's chart view orders its sections by prefix: these parent-only charts sort after the
#: trials' ``test/``, ``train/`` and ``val/``.
BEST_METRIC_PREFIX = "winner/"
#: The prefix of a trial run's short params for the sweep's varied keys (``axis.n``), beside
#: the full config's (``loss.contrastive.n``), for MLflow's column headers.
PARAM_AXIS_PREFIX = "axis."
# MLflow's own tags, which its UI shows in a run's overview (and an experiment's description).
MLFLOW_NOTE = "mlflow.note.content"  # the description (Markdown) of a run or an experiment
MLFLOW_GIT_COMMIT = "mlflow.source.git.commit"
MLFLOW_SOURCE_NAME = "mlflow.source.name"
MLFLOW_SOURCE_TYPE = "mlflow.source.type"
MLFLOW_USER = "mlflow.user"
MLFLOW_PARENT_RUN_ID = "mlflow.parentRunId"
#: An experiment's kind: ``custom_model_development`` is a training experiment (runs, charts),
#: not a GenAI one (traces). MLflow 3.18's UI no longer reads it for its view: the toggle at
#: its top left ("GenAI" | "Model training") is a per-browser setting, which a link selects
#: with the query ``MLFLOW_UI_TRAINING_VIEW``; every MLflow link cops writes carries it.
MLFLOW_EXPERIMENT_KIND = "mlflow.experimentKind"
EXPERIMENT_KIND_TRAINING = "custom_model_development"
MLFLOW_UI_TRAINING_VIEW = "workflowType=machine_learning"
#: The ports ``cops-sweep ui`` serves on by default (``mlflow ui``'s and optuna-dashboard's own).
MLFLOW_UI_PORT = 5000
DASHBOARD_PORT = 8080
#: Values of ``TAG_ROLE``.
ROLE_STUDY = "study"
ROLE_TRIAL = "trial"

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

# Optuna trial user attrs (see TRIAL_ATTRS for what each holds).
ATTR_STUDY = "study"
ATTR_PROFILE = "profile"
ATTR_CELL = "cell"
ATTR_LABEL = "label"
ATTR_SEED = "seed"
ATTR_CONFIG_HASH = "config_hash"
ATTR_PARAMS = "params"
ATTR_GIT_SHA = "git_sha"
ATTR_WORKER = "worker"
ATTR_RUN_ID = "run_id"
ATTR_RESUME_EPOCH = "resume_epoch"
ATTR_METRICS = "metrics"  # read only: studies written before the metrics were flattened
#: A final metric as one scalar trial attr (``metric:test/all/rmse``), so that
#: optuna-dashboard shows it as a column rather than one JSON line per trial.
ATTR_METRIC_PREFIX = "metric:"
ATTR_FIT_SECONDS = "fit_seconds"
ATTR_ERROR = "error"
ATTR_PRUNED = "pruned"
ATTR_RESUMED_FROM = "resumed_from"  # {"run_id", "epoch", "source": "local" | "mlflow"}
ATTR_DEVICE = "device"  # the worker's device: "cuda:2" (its CUDA_VISIBLE_DEVICES), "cpu"
ATTR_THREADS = "threads"  # the worker's torch intra-op threads during the trial
ATTR_SLURM_JOB = "slurm_job"  # the SLURM job that ran it: "<array job>_<task>" or "<job>"
ATTR_SLURM_TASK = "slurm_array_task"  # its array task id
ATTR_CHECKPOINT_EPOCH = "checkpoint_epoch"  # an interrupted attempt's last stored epoch
#: A grid trial's value on a varied axis that is no Optuna param (``axis:network.name``).
ATTR_AXIS_PREFIX = "axis:"

# Optuna trial system attrs: a re-queued trial's lineage, and Optuna's own enqueue key.
SYS_FAILED_TRIAL = "failed_trial"  # the number of the first attempt of this cell x seed
SYS_RETRY_HISTORY = "retry_history"  # numbers of every earlier attempt, oldest first
SYS_FIXED_PARAMS = "fixed_params"  # Optuna's: the params an enqueued trial must take

# Optuna study user attrs: what a reader needs without the spec file.
STUDY_SPEC_NAME = "spec_name"
STUDY_PROFILE = "profile"
STUDY_SPEC_HASH = "spec_hash"
STUDY_MODE = "mode"
STUDY_OBJECTIVE = "objective"
STUDY_DIRECTION = "direction"
STUDY_SEEDS = "seeds"
STUDY_EXPECTED = "expected"
STUDY_USER_OVERRIDES = "user_overrides"  # {"set": {...}, "data_root": {...}} from the CLI
STUDY_HOST_PREFIX = "cops:host:"  # + hostname -> pid: the hosts that ran workers of the study

#: The Optuna trial user attrs cops writes. A grid trial gets the identity ones when it is
#: enqueued (a search trial when a worker draws its point); a worker adds the rest.
TRIAL_ATTRS: tuple[str, ...] = (
    ATTR_STUDY,  # "<spec name>@<profile>"
    ATTR_PROFILE,
    ATTR_CELL,  # cell id
    ATTR_LABEL,
    ATTR_SEED,
    ATTR_CONFIG_HASH,
    ATTR_PARAMS,  # the cell's dotted overrides plus "seed": the trial's command-line overrides
    ATTR_GIT_SHA,
    ATTR_WORKER,  # "<host>:<pid>" of the worker that ran it
    ATTR_RUN_ID,  # its MLflow child run
    ATTR_RESUME_EPOCH,  # the epoch it resumed at from its cell x seed checkpoint (absent: fresh)
    ATTR_METRIC_PREFIX,  # + key: each final metric, so the results survive without MLflow
    ATTR_FIT_SECONDS,
    ATTR_ERROR,  # FAIL: one line
    ATTR_PRUNED,  # PRUNED: the pruner's note
    ATTR_DEVICE,  # the device it ran on (the worker's pinned GPUs, or cpu)
    ATTR_THREADS,  # its worker's intra-op threads
    ATTR_RESUMED_FROM,  # the checkpoint it resumed from: run id and epoch (absent: fresh)
    ATTR_SLURM_JOB,  # the SLURM job (array job_task) that ran it, when one did
    ATTR_SLURM_TASK,
    ATTR_CHECKPOINT_EPOCH,  # interrupted: the epoch of its last stored checkpoint
)
#: The attrs of one attempt's outcome: a retry copies the dead attempt's user attrs and must
#: clear these, or it would inherit a result it did not produce.
OUTCOME_ATTRS: tuple[str, ...] = (
    ATTR_ERROR,
    ATTR_METRICS,
    ATTR_RUN_ID,
    ATTR_PRUNED,
    ATTR_RESUME_EPOCH,
    ATTR_FIT_SECONDS,
    ATTR_RESUMED_FROM,
    ATTR_SLURM_JOB,
    ATTR_SLURM_TASK,
    ATTR_CHECKPOINT_EPOCH,
)

#: Trial states as a results frame and the ``cops.state`` tag spell them: the names of
#: Optuna's ``TrialState`` (code compares ``TrialState`` members; these are for columns).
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


def metric_attrs(metrics: Mapping[str, float]) -> dict[str, float]:
    """The trial user attrs holding a trial's final ``metrics``, one scalar per key."""
    return {ATTR_METRIC_PREFIX + key: float(value) for key, value in metrics.items()}


def trial_metrics(attrs: Mapping[str, Any]) -> dict[str, float]:
    """A trial's final metrics from its user attrs: the flat ``metric:<key>`` scalars, or the
    one ``metrics`` dict that studies written by earlier versions hold. A cleared attr (None,
    as a retry leaves the dead attempt's outcome) is no metric."""
    legacy = attrs.get(ATTR_METRICS)
    out = {k: float(v) for k, v in legacy.items()} if isinstance(legacy, Mapping) else {}
    for key, value in attrs.items():
        if key.startswith(ATTR_METRIC_PREFIX) and value is not None:
            out[key[len(ATTR_METRIC_PREFIX) :]] = float(value)
    return out
