"""The experiment-sweep service: Optuna studies schedule training trials, MLflow tracks them.

- ``spec``: the pydantic-validated YAML spec (``load_spec``, ``SweepSpec``).
- ``cells``: spec x profile -> the table's cells, resolved TrainConfigs with a hash identity.
- ``study``: ``Sweep`` (enqueue, status, results, best, cells) and ``list_studies``.
- ``worker``: the claim-run-record loop (``run_worker``); ``objectives``: what a trial runs.
- ``coordinator``: ``run_sweep``, local worker processes with a progress bar.
- ``storage`` / ``tracking``: Optuna's RDB storage and MLflow, set up safely.
- ``schema``: the tag and column names shared with the table renderer.

Typical use::

    from cops.sweep import Sweep
    sweep = Sweep.load("sweeps/ablation_contr.yaml", profile="synthetic")
    sweep.status()          # {"COMPLETE": 8, "FAIL": 0, ...}
    sweep.results()         # one row per trial: label, config keys, seed, state, metrics
"""

from cops.sweep.coordinator import RunResult, run_sweep
from cops.sweep.objectives import (
    OBJECTIVES,
    Objective,
    TrialContext,
    fit_objective,
    trivial_objective,
)
from cops.sweep.schema import CellRef
from cops.sweep.spec import SpecError, SweepSpec, load_spec, parse_spec
from cops.sweep.study import EnqueueResult, Progress, StudyInfo, Sweep, list_studies
from cops.sweep.validate import validate_spec
from cops.sweep.worker import WorkerReport, run_worker

__all__ = [
    "OBJECTIVES",
    "CellRef",
    "EnqueueResult",
    "Objective",
    "Progress",
    "RunResult",
    "SpecError",
    "StudyInfo",
    "Sweep",
    "SweepSpec",
    "TrialContext",
    "WorkerReport",
    "fit_objective",
    "list_studies",
    "load_spec",
    "parse_spec",
    "run_sweep",
    "run_worker",
    "trivial_objective",
    "validate_spec",
]
