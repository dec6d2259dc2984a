"""The experiment-sweep service: Optuna studies schedule training trials, MLflow tracks them.

- ``spec``: the pydantic-validated YAML spec (``load_spec``, ``SweepSpec``).
- ``cells``: spec x profile -> the table's cells, resolved TrainConfigs with a hash identity.
- ``study``: ``Sweep``, a thin front over ``_optuna`` (sampler, pruner, study), ``_enqueue``
  (enqueue, trial set-up) and ``_queries`` (status, results, best, ``list_studies``).
- ``worker``: the claim-run-record loop (``run_worker``); ``objectives``: what a trial runs.
- ``coordinator``: ``run_sweep``, local worker processes with a progress bar.
- ``storage`` / ``tracking``: Optuna's RDB storage and MLflow, set up safely; ``storage`` is
  the only module that touches Optuna's private names.
- ``reconcile``: makes MLflow agree with Optuna after crashes.
- ``publish``: the sweep's table from its tracked runs, written and logged.

The names written into Optuna and MLflow (tags, attrs, columns) are in ``cops.schema``.

Typical use::

    from cops.sweep import Sweep
    sweep = Sweep.load("sweeps/ablation_contr.yaml", profile="synthetic")
    sweep.status()          # {"COMPLETE": 8, "FAIL": 0, ...}
    sweep.results()         # one row per trial: label, config keys, seed, state, metrics
"""

from __future__ import annotations

from types import ModuleType
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from cops.sweep.coordinator import RunResult, run_sweep
    from cops.sweep.objectives import (
        OBJECTIVES,
        Objective,
        TrialContext,
        fit_objective,
        trivial_objective,
    )
    from cops.sweep.options import SweepOptions
    from cops.sweep.publish import Published, publish_tables, sweep_table
    from cops.sweep.spec import SweepSpec, load_spec, parse_spec
    from cops.sweep.study import (
        EnqueueResult,
        Progress,
        StudyInfo,
        Sweep,
        TrialSetup,
        list_studies,
    )
    from cops.sweep.validate import validate_spec
    from cops.sweep.worker import WorkerReport, run_worker


def _module(name: str) -> ModuleType:
    """The sub-module ``name`` of the front, imported now (each by a plain import: nothing is
    imported by a computed name)."""
    # deferred: the front is lazy (below); each sub-module is loaded on its first use.
    from cops.sweep import coordinator, objectives, options, publish, spec, study, validate, worker

    return {
        "coordinator": coordinator,
        "objectives": objectives,
        "options": options,
        "publish": publish,
        "spec": spec,
        "study": study,
        "validate": validate,
        "worker": worker,
    }[name]


#: Where each name of the front lives: imported on first use (PEP 562), so that a light
#: module of the package (``cops.sweep.options``, which the CLI's ``--help`` reads) does not
#: load the service behind it.
_FRONT = {
    "RunResult": "coordinator",
    "run_sweep": "coordinator",
    "OBJECTIVES": "objectives",
    "Objective": "objectives",
    "TrialContext": "objectives",
    "fit_objective": "objectives",
    "trivial_objective": "objectives",
    "SweepOptions": "options",
    "Published": "publish",
    "publish_tables": "publish",
    "sweep_table": "publish",
    "SweepSpec": "spec",
    "load_spec": "spec",
    "parse_spec": "spec",
    "EnqueueResult": "study",
    "Progress": "study",
    "StudyInfo": "study",
    "Sweep": "study",
    "TrialSetup": "study",
    "list_studies": "study",
    "validate_spec": "validate",
    "WorkerReport": "worker",
    "run_worker": "worker",
}


def __getattr__(name: str) -> Any:
    if name not in _FRONT:
        raise AttributeError(f"module 'cops.sweep' has no attribute {name!r}")
    value = getattr(_module(_FRONT[name]), name)
    globals()[name] = value
    return value


__all__ = [
    "OBJECTIVES",
    "EnqueueResult",
    "Objective",
    "Progress",
    "Published",
    "RunResult",
    "StudyInfo",
    "Sweep",
    "SweepOptions",
    "SweepSpec",
    "TrialContext",
    "TrialSetup",
    "WorkerReport",
    "fit_objective",
    "list_studies",
    "load_spec",
    "parse_spec",
    "publish_tables",
    "run_sweep",
    "run_worker",
    "sweep_table",
    "trivial_objective",
    "validate_spec",
]
