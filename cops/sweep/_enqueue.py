"""Enqueueing a sweep's trials (the coordinator) and setting up a claimed one (a worker).

**Grid.** Every cell x seed that is not already COMPLETE, PRUNED, WAITING or RUNNING becomes a
WAITING trial whose parameters, the cell's dotted overrides plus ``seed``, are in its
``params`` user attr (and Optuna's ``fixed_params``). They are not Optuna *params*: Optuna
pins a categorical param's choices for the whole study at its first trial, so a key holding
``null`` in one cell and ``60`` in another, or a value added to the spec later, could not be
recorded. (The values on the axes that vary between cells are recorded as params where that
is safe, when a worker claims the trial: ``cops.sweep._optuna.record_axes``.) A cell x seed
whose every trial failed is re-queued only when asked, with its
lineage (``failed_trial``, ``retry_history``) in the system attrs. WAITING trials of cells
that left the spec are cancelled.

Every copy of a cell x seed (a re-queue too) carries the identity attrs (study, profile, cell,
label, seed, config hash, params), and no enqueue or re-queue adds one while a WAITING,
RUNNING, COMPLETE or PRUNED copy exists (``storage.queue_lock``).

**Search.** ``n_trials`` empty WAITING trials; a worker that claims one lets the sampler draw
the space's params (real Optuna params there), so the budget is exact too.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from cops import schema
from cops.config import TrainConfig
from cops.errors import StaleTrialError
from cops.sweep._optuna import record_axes
from cops.sweep.cells import cell_id, label_for, resolve_overrides, trial_hash
from cops.sweep.spec import FloatParam, IntParam
from cops.sweep.storage import cancel_waiting, queue_lock

if TYPE_CHECKING:
    import optuna

    from cops.sweep.study import Sweep

__all__ = ["EnqueueResult", "TrialSetup", "enqueue", "setup_trial"]


@dataclass(frozen=True)
class EnqueueResult:
    """What ``Sweep.enqueue`` did: trials added, failed cells re-queued, failed cells left
    alone (re-queue them with ``retry_failed=True``), stale WAITING trials cancelled."""

    added: int = 0
    retried: int = 0
    failed_left: int = 0
    stale_cancelled: int = 0


@dataclass(frozen=True)
class TrialSetup:
    """What a claimed trial runs: its cell, seed, params and resolved config."""

    label: str
    cell_id: str
    seed: int
    overrides: Mapping[str, Any]
    config: TrainConfig


def enqueue(sweep: Sweep, study: optuna.Study, *, retry_failed: bool) -> EnqueueResult:
    """Add the sweep's missing trials to ``study`` (see the module docstring).

    Under the study's queue lock, re-reading the trials: two coordinators, or a coordinator and
    a worker re-queueing, never both add a copy of the same cell x seed.
    """
    with queue_lock(study):
        trials = study.get_trials(deepcopy=False)
        if sweep.is_search:
            return _enqueue_search(sweep, study, trials, retry_failed=retry_failed)
        return _enqueue_grid(sweep, study, trials, retry_failed=retry_failed)


def _enqueue_grid(
    sweep: Sweep,
    study: optuna.Study,
    trials: Sequence[optuna.trial.FrozenTrial],
    *,
    retry_failed: bool,
) -> EnqueueResult:
    import optuna
    from optuna.trial import TrialState

    covered = (TrialState.COMPLETE, TrialState.PRUNED, TrialState.RUNNING, TrialState.WAITING)
    cells = sweep.resolved_cells()
    current = {c.cell_id for c in cells}
    stale = 0
    for t in trials:
        if t.state == TrialState.WAITING and t.user_attrs.get(schema.ATTR_CELL) not in current:
            stale += cancel_waiting(study, t, "stale: its cell is no longer in the spec")
    by_key: dict[tuple[Any, Any], list[optuna.trial.FrozenTrial]] = {}
    for t in trials:
        key = (t.user_attrs.get(schema.ATTR_CELL), t.user_attrs.get(schema.ATTR_SEED))
        by_key.setdefault(key, []).append(t)
    new: list[optuna.trial.FrozenTrial] = []
    retried = failed_left = 0
    for cell in cells:
        for seed in sweep.seeds:
            have = by_key.get((cell.cell_id, seed), [])
            if any(t.state in covered for t in have):
                continue
            params = {**cell.overrides, "seed": seed}
            system: dict[str, Any] = {schema.SYS_FIXED_PARAMS: params}
            if have:  # every earlier trial of this cell x seed failed
                if not retry_failed:
                    failed_left += 1
                    continue
                last = max(have, key=lambda t: t.number)
                history = [*last.system_attrs.get(schema.SYS_RETRY_HISTORY, []), last.number]
                system[schema.SYS_FAILED_TRIAL] = history[0]
                system[schema.SYS_RETRY_HISTORY] = history
                retried += 1
            new.append(
                optuna.create_trial(
                    state=TrialState.WAITING,
                    user_attrs={
                        schema.ATTR_STUDY: sweep.name,
                        schema.ATTR_PROFILE: sweep.profile,
                        schema.ATTR_CELL: cell.cell_id,
                        schema.ATTR_LABEL: cell.label,
                        schema.ATTR_SEED: seed,
                        schema.ATTR_CONFIG_HASH: trial_hash(cell.trial_config(seed)),
                        schema.ATTR_PARAMS: params,
                    },
                    system_attrs=system,
                )
            )
    if new:
        study.add_trials(new)
    return EnqueueResult(
        added=len(new) - retried,
        retried=retried,
        failed_left=failed_left,
        stale_cancelled=stale,
    )


def _enqueue_search(
    sweep: Sweep,
    study: optuna.Study,
    trials: Sequence[optuna.trial.FrozenTrial],
    *,
    retry_failed: bool,
) -> EnqueueResult:
    import optuna
    from optuna.trial import TrialState

    identity = {schema.ATTR_STUDY: sweep.name, schema.ATTR_PROFILE: sweep.profile}
    retried_numbers = {n for t in trials for n in t.system_attrs.get(schema.SYS_RETRY_HISTORY, [])}
    failed = [t for t in trials if t.state == TrialState.FAIL and t.number not in retried_numbers]
    retried = 0
    if retry_failed:
        for t in failed:
            history = [*t.system_attrs.get(schema.SYS_RETRY_HISTORY, []), t.number]
            study.add_trial(
                optuna.create_trial(
                    state=TrialState.WAITING,
                    params=t.params,
                    distributions=t.distributions,
                    user_attrs=identity,
                    system_attrs={
                        schema.SYS_FIXED_PARAMS: dict(t.params),
                        schema.SYS_FAILED_TRIAL: history[0],
                        schema.SYS_RETRY_HISTORY: history,
                    },
                )
            )
            retried += 1
        retried_numbers |= {t.number for t in failed}
    counted = [
        t for t in trials if not (t.state == TrialState.FAIL and t.number in retried_numbers)
    ]
    missing = max(0, sweep.expected() - len(counted) - retried)
    for _ in range(missing):
        study.enqueue_trial({}, user_attrs=identity)
    return EnqueueResult(
        added=missing,
        retried=retried,
        failed_left=0 if retry_failed else len(failed),
    )


def setup_trial(sweep: Sweep, trial: optuna.Trial) -> TrialSetup:
    """The cell, seed and config of a claimed trial (search: draws the space's params).

    Raises ``StaleTrialError`` when a grid trial's params no longer resolve to its cell (the
    spec's base or profile changed since it was enqueued).
    """
    where = f"{sweep.source} [{sweep.profile}]"
    if sweep.is_search:
        assert sweep.spec.search is not None
        overrides: dict[str, Any] = {}
        for key, p in sweep.spec.search.space.items():
            if isinstance(p, IntParam):
                overrides[key] = trial.suggest_int(key, p.low, p.high, step=p.step, log=p.log)
            elif isinstance(p, FloatParam):
                overrides[key] = trial.suggest_float(key, p.low, p.high, step=p.step, log=p.log)
            else:
                overrides[key] = trial.suggest_categorical(key, p.choices)
        seed = sweep.seeds[0]
        trial.suggest_int("seed", seed, seed)
        source = f"{where} trial {trial.number}"
        _, _, cfg = resolve_overrides(
            sweep.spec, sweep.profile, overrides, source=source, user=sweep.user
        )
        cfg = cfg.model_copy(update={"seed": seed})
        return TrialSetup(
            label=label_for(overrides),
            cell_id=cell_id(cfg),
            seed=seed,
            overrides=overrides,
            config=cfg,
        )
    params = dict(trial.user_attrs.get(schema.ATTR_PARAMS) or {})
    seed = int(params.pop("seed", sweep.seeds[0]))
    expected = trial.user_attrs.get(schema.ATTR_CELL)
    by_id = {c.cell_id: c for c in sweep.resolved_cells()}
    if expected not in by_id:
        raise StaleTrialError(
            f"stale: cell {expected} of trial {trial.number} is no longer in {where}"
        )
    cell = by_id[expected]
    if dict(cell.overrides) != params:
        raise StaleTrialError(
            f"stale: trial {trial.number}'s params {params} do not match cell "
            f"{cell.label!r} of {where}"
        )
    record_axes(sweep, trial, cell.flat)  # what optuna-dashboard plots (see cops.sweep._optuna)
    return TrialSetup(
        label=cell.label,
        cell_id=cell.cell_id,
        seed=seed,
        overrides=params,
        config=cell.trial_config(seed),
    )
