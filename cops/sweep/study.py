"""``Sweep``: one spec under one profile, as an Optuna study in a SQL store.

The coordinator (``cops-sweep run``, one process) creates the study, stores the spec's hash
and resolved cells in its user attrs, and enqueues every cell x seed that is not already
COMPLETE, PRUNED, WAITING or RUNNING as a WAITING trial whose parameters, the cell's dotted
overrides plus ``seed``, are in its ``params`` user attr (and Optuna's ``fixed_params``).
They are not Optuna *params*: Optuna pins a categorical param's choices for the whole study
at its first trial, so a key holding ``null`` in one cell and ``60`` in another, or a value
added to the spec later, could not be recorded. Workers only ever claim WAITING trials
(``cops.sweep.worker``), so a grid runs exactly once however many workers join. In search
mode the coordinator enqueues ``n_trials`` empty WAITING trials; a worker that claims one lets
the sampler draw the space's params (real Optuna params there), so the budget is exact too.

Queries (``status``, ``results``, ``best``, ``cells``) read the study only; they never create
a database, a study or a folder.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from cops.config import TrainConfig
from cops.sweep import schema
from cops.sweep.cells import (
    Cell,
    cell_id,
    check_network_options,
    label_for,
    resolve_cells,
    resolve_overrides,
    trial_hash,
    varying_keys,
)
from cops.sweep.schema import CellRef
from cops.sweep.spec import (
    ChoiceParam,
    FloatParam,
    IntParam,
    SpecError,
    SweepSpec,
    load_spec,
    spec_hash,
)
from cops.sweep.storage import (
    DEFAULT_GRACE_PERIOD,
    DEFAULT_HEARTBEAT_INTERVAL,
    DEFAULT_MAX_RETRY,
    default_runs_dir,
    default_storage_url,
    open_storage,
    storage_exists,
)
from cops.sweep.tracking import default_tracking_uri

if TYPE_CHECKING:
    import optuna
    import pandas as pd

    from cops.tables import Table

__all__ = [
    "EnqueueResult",
    "Progress",
    "StaleTrialError",
    "StudyInfo",
    "Sweep",
    "TrialSetup",
    "list_studies",
]

_ACTIVE = ("COMPLETE", "PRUNED", "RUNNING", "WAITING")  # a cell x seed with one of these is covered


class StaleTrialError(SpecError):
    """A trial whose cell is no longer in the spec (its base or profile changed)."""


@dataclass(frozen=True)
class TrialSetup:
    """What a claimed trial runs: its cell, seed, params and resolved config."""

    label: str
    cell_id: str
    seed: int
    overrides: Mapping[str, Any]
    config: TrainConfig


@dataclass(frozen=True)
class EnqueueResult:
    """What ``Sweep.enqueue`` did: trials added, failed cells re-queued, failed cells left
    alone (re-queue them with ``retry_failed=True``), stale WAITING trials cancelled."""

    added: int = 0
    retried: int = 0
    failed_left: int = 0
    stale_cancelled: int = 0


@dataclass(frozen=True)
class Progress:
    """Where a sweep stands: cell x seed pairs (grid) or trials (search)."""

    expected: int
    done: int
    running: int
    waiting: int
    failed: int
    pruned: int = 0

    @property
    def finished(self) -> bool:
        return self.done >= self.expected


@dataclass(frozen=True)
class StudyInfo:
    """One study in a storage (``list_studies``)."""

    name: str
    profile: str | None
    spec_hash: str | None
    counts: Mapping[str, int] = field(default_factory=dict)

    @property
    def n_trials(self) -> int:
        return sum(self.counts.values())


def _state(trial: optuna.trial.FrozenTrial) -> str:
    return str(trial.state.name)


class Sweep:
    """A sweep spec under one profile, bound to a storage and a tracking URI.

    Build it with ``Sweep.load(path, ...)`` (or ``Sweep.from_spec``); construction validates
    the spec and resolves every cell, and touches no storage. Options default to
    ``$COPS_STORAGE`` / ``sqlite:///cops-runs/optuna.db``, ``$MLFLOW_TRACKING_URI`` /
    ``sqlite:///cops-runs/mlflow.db`` and ``$COPS_RUNS_DIR`` / ``cops-runs``.
    """

    def __init__(
        self,
        spec: SweepSpec,
        *,
        path: Path | None = None,
        profile: str | None = None,
        storage: str | None = None,
        tracking_uri: str | None = None,
        runs_dir: str | Path | None = None,
        heartbeat_interval: int | None = DEFAULT_HEARTBEAT_INTERVAL,
        grace_period: int | None = DEFAULT_GRACE_PERIOD,
        max_retry: int | None = DEFAULT_MAX_RETRY,
    ) -> None:
        self.spec = spec
        self.path = path
        self.source = str(path) if path is not None else spec.name
        self.profile = profile or "paper"
        self.name = spec.study_name(self.profile)  # raises on an unknown profile
        self.seeds = spec.seeds_for(self.profile)
        self.runs_dir = Path(runs_dir) if runs_dir is not None else default_runs_dir()
        self.storage_url = storage or default_storage_url(self.runs_dir)
        self.tracking_uri = tracking_uri or default_tracking_uri(self.runs_dir)
        self.heartbeat_interval = heartbeat_interval
        self.grace_period = grace_period
        self.max_retry = max_retry
        self.spec_hash = spec_hash(spec)
        self._cells: list[Cell] = []
        if spec.mode == "grid":
            self._cells = resolve_cells(spec, self.profile, source=self.source)
        else:
            self._space_configs()  # every bound and choice of the space resolves
        self._storage: optuna.storages.RDBStorage | None = None
        self._study: optuna.Study | None = None

    @classmethod
    def load(
        cls,
        spec_path: str | Path,
        *,
        profile: str | None = None,
        storage: str | None = None,
        tracking_uri: str | None = None,
        runs_dir: str | Path | None = None,
        heartbeat_interval: int | None = DEFAULT_HEARTBEAT_INTERVAL,
        grace_period: int | None = DEFAULT_GRACE_PERIOD,
        max_retry: int | None = DEFAULT_MAX_RETRY,
    ) -> Sweep:
        """Read, validate and resolve ``spec_path`` under ``profile`` (default ``paper``)."""
        path = Path(spec_path)
        spec = load_spec(path)
        return cls(
            spec,
            path=path,
            profile=profile,
            storage=storage,
            tracking_uri=tracking_uri,
            runs_dir=runs_dir,
            heartbeat_interval=heartbeat_interval,
            grace_period=grace_period,
            max_retry=max_retry,
        )

    # -- the spec side -------------------------------------------------------------------------

    @property
    def is_search(self) -> bool:
        return self.spec.mode == "search"

    @property
    def direction(self) -> Literal["minimize", "maximize"]:
        return self.spec.objective.resolved_direction

    @property
    def monitor(self) -> str | None:
        """The per-epoch metric the pruner judges, or None when nothing is pruned."""
        if not self.is_search:
            return None
        assert self.spec.search is not None
        pruner = self.spec.search.pruner
        if pruner.name == "none":
            return None
        return pruner.monitor or "val/" + self.spec.objective.metric.rsplit("/", 1)[-1]

    def expected(self) -> int:
        """Trials a finished sweep holds: cells x seeds, or the search's n_trials."""
        if self.is_search:
            return self.spec.n_trials_for(self.profile)
        return len(self._cells) * len(self.seeds)

    def resolved_cells(self) -> list[Cell]:
        """The grid's cells with their TrainConfigs (search mode: none before it runs)."""
        return list(self._cells)

    def cells(self) -> list[CellRef]:
        """The table's rows in order: the spec's cells (grid) or the trials' points (search)."""
        if not self.is_search:
            return [c.ref() for c in self._cells]
        study = self.study()
        if study is None:
            return []
        refs: dict[str, CellRef] = {}
        for t in study.get_trials(deepcopy=False):
            cid = t.user_attrs.get("cell")
            if cid and cid not in refs:
                params = {k: v for k, v in t.params.items() if k != "seed"}
                _, _, cfg = resolve_overrides(self.spec, self.profile, params, source=self.source)
                from cops.config import flatten

                refs[cid] = CellRef(
                    label=t.user_attrs.get("label", label_for(params)),
                    cell_id=cid,
                    overrides=params,
                    config=flatten(cfg),
                )
        return list(refs.values())

    def check(self) -> None:
        """The checks beyond config validation: every network's options exist, and the
        storage and tracking URLs have a usable scheme (before anything is created)."""
        from cops.sweep.storage import check_storage_url
        from cops.sweep.tracking import check_tracking_uri

        check_storage_url(self.storage_url)
        check_tracking_uri(self.tracking_uri)
        if self.is_search:
            configs = self._space_configs()
        else:
            configs = [c.config for c in self._cells]
        check_network_options(configs, source=f"{self.source} [{self.profile}]")

    def _space_configs(self) -> list[TrainConfig]:
        assert self.spec.search is not None
        out = []
        _, _, base = resolve_overrides(self.spec, self.profile, {}, source=self.source)
        out.append(base)
        for key, param in self.spec.search.space.items():
            values: Sequence[Any]
            if isinstance(param, ChoiceParam):
                values = param.choices
            else:
                values = [param.low, param.high]
            for value in values:
                where = f"{self.source} [{self.profile}] search.space.{key}={value!r}"
                _, _, cfg = resolve_overrides(self.spec, self.profile, {key: value}, source=where)
                out.append(cfg)
        return out

    def ckpt_dir(self, cell: str, seed: int) -> Path:
        """The checkpoint folder of a cell x seed: keyed by study, cell and seed, never by
        trial number, so that any retry of that cell x seed resumes from it."""
        return self.runs_dir / "checkpoints" / self.name / f"{cell}-seed{seed}"

    # -- the storage side ----------------------------------------------------------------------

    def storage(self, *, create: bool = False) -> optuna.storages.RDBStorage | None:
        """The RDB storage (None when ``create`` is False and its SQLite file is missing)."""
        if self._storage is None:
            if not create and not storage_exists(self.storage_url):
                return None
            self._storage = open_storage(
                self.storage_url,
                heartbeat_interval=self.heartbeat_interval,
                grace_period=self.grace_period,
                max_retry=self.max_retry,
            )
        return self._storage

    def _sampler(self, *, seed_offset: int = 0) -> optuna.samplers.BaseSampler:
        import optuna

        if not self.is_search:
            # Grid trials carry every param: the sampler never samples, make it the cheapest.
            return optuna.samplers.RandomSampler(seed=0)
        assert self.spec.search is not None
        s = self.spec.search.sampler
        if s.name == "random":
            return optuna.samplers.RandomSampler(seed=s.seed + seed_offset)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            return optuna.samplers.TPESampler(
                seed=s.seed + seed_offset,
                n_startup_trials=s.n_startup_trials,
                multivariate=s.multivariate,
                constant_liar=s.constant_liar,
            )

    def reseed_sampler(self, study: optuna.Study, trial_number: int) -> None:
        """Seed the sampler from the spec's seed and the trial number: reproducible draws,
        and two workers never draw the same point because they share a seed."""
        if self.is_search:
            study.sampler = self._sampler(seed_offset=trial_number)

    def _pruner(self) -> optuna.pruners.BasePruner:
        import optuna

        if not self.is_search:
            return optuna.pruners.NopPruner()
        assert self.spec.search is not None
        p = self.spec.search.pruner
        if p.name == "median":
            return optuna.pruners.MedianPruner(
                n_startup_trials=p.n_startup_trials, n_warmup_steps=p.n_warmup_steps
            )
        if p.name == "hyperband":
            return optuna.pruners.HyperbandPruner(
                min_resource=p.min_resource,
                max_resource=p.max_resource,
                reduction_factor=p.reduction_factor,
            )
        return optuna.pruners.NopPruner()

    def study(self, *, create: bool = False) -> optuna.Study | None:
        """The Optuna study (created with ``create=True``; otherwise None when missing)."""
        import optuna

        if self._study is not None:
            return self._study
        storage = self.storage(create=create)
        if storage is None:
            return None
        if create:
            try:
                study = optuna.create_study(
                    study_name=self.name,
                    storage=storage,
                    direction=self.direction,
                    sampler=self._sampler(),
                    pruner=self._pruner(),
                    load_if_exists=True,
                )
            except ValueError as exc:
                raise SpecError(f"{self.source}: study {self.name}: {exc}") from None
            have = study.direction.name.lower()
            if have != self.direction:
                raise SpecError(
                    f"{self.source}: objective.direction: study {self.name} was created to "
                    f"{have}; the spec now says {self.direction} (use a new spec name)",
                    field="objective.direction",
                )
            self._publish(study)
        else:
            try:
                study = optuna.load_study(
                    study_name=self.name,
                    storage=storage,
                    sampler=self._sampler(),
                    pruner=self._pruner(),
                )
            except KeyError:
                return None
        self._study = study
        return study

    def _publish(self, study: optuna.Study) -> None:
        # The facts a reader needs without the spec file; written only when they change, since
        # every attr is one write.
        want: dict[str, Any] = {
            "spec_name": self.spec.name,
            "profile": self.profile,
            "spec_hash": self.spec_hash,
            "mode": self.spec.mode,
            "objective": self.spec.objective.metric,
            "direction": self.direction,
            "seeds": list(self.seeds),
            "expected": self.expected(),
            "cells": [
                {
                    "label": c.label,
                    "cell": c.cell_id,
                    "overrides": dict(c.overrides),
                    "config": dict(c.flat),
                }
                for c in self._cells
            ],
            "table": self.spec.table,
            "spec": self.spec.model_dump(mode="json"),
        }
        have = study.user_attrs
        for key, value in want.items():
            if json.dumps(have.get(key), sort_keys=True) != json.dumps(value, sort_keys=True):
                study.set_user_attr(key, value)

    # -- enqueue (the coordinator) -------------------------------------------------------------

    def enqueue(self, *, retry_failed: bool = False) -> EnqueueResult:
        """Add every missing cell x seed (search: the missing trials) as WAITING trials.

        Call it from one process (``cops-sweep run``). Cells already COMPLETE, PRUNED,
        WAITING or RUNNING are skipped; FAIL ones only with ``retry_failed``. WAITING trials
        of cells that left the spec are cancelled (FAIL, error ``stale``).
        """
        import optuna
        from optuna.trial import TrialState

        study = self.study(create=True)
        assert study is not None
        trials = study.get_trials(deepcopy=False)
        if self.is_search:
            return self._enqueue_search(study, trials, retry_failed=retry_failed)

        current = {c.cell_id for c in self._cells}
        stale = 0
        for t in trials:
            if t.state == TrialState.WAITING and t.user_attrs.get("cell") not in current:
                stale += self._cancel(study, t, "stale: its cell is no longer in the spec")
        by_key: dict[tuple[str, int], list[optuna.trial.FrozenTrial]] = {}
        for t in trials:
            key = (t.user_attrs.get("cell"), t.user_attrs.get("seed"))
            by_key.setdefault(key, []).append(t)  # type: ignore[arg-type]
        new: list[optuna.trial.FrozenTrial] = []
        retried = failed_left = 0
        for cell in self._cells:
            for seed in self.seeds:
                have = by_key.get((cell.cell_id, seed), [])
                if any(_state(t) in _ACTIVE for t in have):
                    continue
                params = {**cell.overrides, "seed": seed}
                system: dict[str, Any] = {"fixed_params": params}
                if have:  # every earlier trial of this cell x seed failed
                    if not retry_failed:
                        failed_left += 1
                        continue
                    last = max(have, key=lambda t: t.number)
                    history = [*last.system_attrs.get("retry_history", []), last.number]
                    system.update(failed_trial=history[0], retry_history=history)
                    retried += 1
                new.append(
                    optuna.create_trial(
                        state=TrialState.WAITING,
                        user_attrs={
                            "study": self.name,
                            "profile": self.profile,
                            "cell": cell.cell_id,
                            "label": cell.label,
                            "seed": seed,
                            "config_hash": trial_hash(cell.trial_config(seed)),
                            "params": params,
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
        self,
        study: optuna.Study,
        trials: Sequence[optuna.trial.FrozenTrial],
        *,
        retry_failed: bool,
    ) -> EnqueueResult:
        import optuna
        from optuna.trial import TrialState

        retried_numbers = {n for t in trials for n in t.system_attrs.get("retry_history", [])}
        failed = [
            t for t in trials if t.state == TrialState.FAIL and t.number not in retried_numbers
        ]
        retried = 0
        if retry_failed:
            for t in failed:
                history = [*t.system_attrs.get("retry_history", []), t.number]
                study.add_trial(
                    optuna.create_trial(
                        state=TrialState.WAITING,
                        params=t.params,
                        distributions=t.distributions,
                        user_attrs={"study": self.name, "profile": self.profile},
                        system_attrs={
                            "fixed_params": dict(t.params),
                            "failed_trial": history[0],
                            "retry_history": history,
                        },
                    )
                )
                retried += 1
            retried_numbers |= {t.number for t in failed}
        counted = [
            t for t in trials if not (t.state == TrialState.FAIL and t.number in retried_numbers)
        ]
        missing = self.expected() - len(counted) - retried
        for _ in range(max(0, missing)):
            study.enqueue_trial({}, user_attrs={"study": self.name, "profile": self.profile})
        return EnqueueResult(
            added=max(0, missing),
            retried=retried,
            failed_left=0 if retry_failed else len(failed),
        )

    def _cancel(self, study: optuna.Study, trial: optuna.trial.FrozenTrial, why: str) -> int:
        from optuna.exceptions import UpdateFinishedTrialError
        from optuna.trial import TrialState

        storage = study._storage
        try:  # claim it first (atomic), so that no worker starts it meanwhile
            if not storage.set_trial_state_values(trial._trial_id, state=TrialState.RUNNING):
                return 0
        except UpdateFinishedTrialError:
            return 0
        storage.set_trial_user_attr(trial._trial_id, "error", why)
        storage.set_trial_state_values(trial._trial_id, state=TrialState.FAIL)
        return 1

    # -- what a worker runs --------------------------------------------------------------------

    def setup_trial(self, trial: optuna.Trial) -> TrialSetup:
        """The cell, seed and config of a claimed trial (search: draws the space's params).

        Raises ``StaleTrialError`` when a grid trial's params no longer resolve to its cell
        (the spec's base or profile changed since it was enqueued).
        """
        if self.is_search:
            assert self.spec.search is not None
            overrides: dict[str, Any] = {}
            for key, p in self.spec.search.space.items():
                if isinstance(p, IntParam):
                    overrides[key] = trial.suggest_int(key, p.low, p.high, step=p.step, log=p.log)
                elif isinstance(p, FloatParam):
                    overrides[key] = trial.suggest_float(key, p.low, p.high, step=p.step, log=p.log)
                else:
                    overrides[key] = trial.suggest_categorical(key, p.choices)
            seed = self.seeds[0]
            trial.suggest_int("seed", seed, seed)
            where = f"{self.source} [{self.profile}] trial {trial.number}"
            _, _, cfg = resolve_overrides(self.spec, self.profile, overrides, source=where)
            cfg = cfg.model_copy(update={"seed": seed})
            return TrialSetup(
                label=label_for(overrides),
                cell_id=cell_id(cfg),
                seed=seed,
                overrides=overrides,
                config=cfg,
            )
        params = dict(trial.user_attrs.get("params") or {})
        seed = int(params.pop("seed", self.seeds[0]))
        expected = trial.user_attrs.get("cell")
        by_id = {c.cell_id: c for c in self._cells}
        if expected not in by_id:
            raise StaleTrialError(
                f"stale: cell {expected} of trial {trial.number} is no longer in {self.source} "
                f"[{self.profile}]"
            )
        cell = by_id[expected]
        if dict(cell.overrides) != params:
            raise StaleTrialError(
                f"stale: trial {trial.number}'s params {params} do not match cell "
                f"{cell.label!r} of {self.source} [{self.profile}]"
            )
        return TrialSetup(
            label=cell.label,
            cell_id=cell.cell_id,
            seed=seed,
            overrides=params,
            config=cell.trial_config(seed),
        )

    # -- queries -------------------------------------------------------------------------------

    def status(self) -> dict[str, int]:
        """Trials per state (``COMPLETE``, ``FAIL``, ``PRUNED``, ``RUNNING``, ``WAITING``)."""
        counts = dict.fromkeys(schema.RUN_STATES, 0)
        study = self.study()
        if study is None:
            return counts
        for t in study.get_trials(deepcopy=False):
            counts[_state(t)] = counts.get(_state(t), 0) + 1
        return counts

    def progress(self) -> Progress:
        """Done / expected for the current cells, with running, waiting and failed counts."""
        study = self.study()
        trials = [] if study is None else study.get_trials(deepcopy=False)
        running = sum(1 for t in trials if _state(t) == "RUNNING")
        waiting = sum(1 for t in trials if _state(t) == "WAITING")
        pruned = sum(1 for t in trials if _state(t) == "PRUNED")
        if self.is_search:
            retried = {n for t in trials for n in t.system_attrs.get("retry_history", [])}
            done = sum(1 for t in trials if _state(t) in ("COMPLETE", "PRUNED"))
            failed = sum(1 for t in trials if _state(t) == "FAIL" and t.number not in retried)
            return Progress(self.expected(), done, running, waiting, failed, pruned)
        current = {c.cell_id for c in self._cells}
        states: dict[tuple[str, int], set[str]] = {}
        for t in trials:
            cid, seed = t.user_attrs.get("cell"), t.user_attrs.get("seed")
            if cid in current and seed in self.seeds:
                states.setdefault((cid, seed), set()).add(_state(t))
        done = sum(1 for s in states.values() if s & {"COMPLETE", "PRUNED"})
        failed = sum(1 for s in states.values() if s == {"FAIL"})
        return Progress(self.expected(), done, running, waiting, failed, pruned)

    def results(self) -> pd.DataFrame:
        """One row per trial: the ``schema.COLUMNS``, one column per varying dotted config
        key, one per metric key (``test/day/rmse``, ...), read from Optuna's user attrs."""
        import pandas as pd

        study = self.study()
        trials = [] if study is None else study.get_trials(deepcopy=False)
        if self.is_search:
            assert self.spec.search is not None
            config_keys = list(self.spec.search.space)
            by_id: dict[str, Mapping[str, Any]] = {}
        else:
            config_keys = varying_keys(self._cells)
            by_id = {c.cell_id: c.flat for c in self._cells}
        rows: list[dict[str, Any]] = []
        metric_keys: list[str] = []
        for t in trials:
            ua = t.user_attrs
            cid = ua.get("cell")
            stale = False if self.is_search else cid not in by_id
            row: dict[str, Any] = {
                schema.COL_STUDY: ua.get("study", self.name),
                schema.COL_TRIAL: t.number,
                schema.COL_STATE: _state(t),
                schema.COL_LABEL: ua.get("label"),
                schema.COL_CELL: cid,
                schema.COL_SEED: ua.get("seed"),
                schema.COL_CONFIG_HASH: ua.get("config_hash"),
                schema.COL_RUN_ID: ua.get("run_id"),
                schema.COL_STALE: stale,
                schema.COL_ERROR: ua.get("error"),
            }
            flat = by_id.get(cid, {}) if cid else {}
            params = {**(ua.get("params") or {}), **t.params}
            for key in config_keys:
                row[key] = params[key] if key in params else flat.get(key)
            for key, value in (ua.get("metrics") or {}).items():
                if key not in metric_keys:
                    metric_keys.append(key)
                row[key] = value
            rows.append(row)
        columns = [*schema.COLUMNS, *config_keys, *metric_keys]
        frame = pd.DataFrame(rows, columns=columns)
        for key in config_keys:  # keep 60 an int and null a None (the table's "-"), not NaN
            frame[key] = pd.Series([row.get(key) for row in rows], dtype=object)
        return frame

    def best(self) -> pd.Series | None:
        """The results row of the best COMPLETE, current trial by the objective, or None."""
        frame = self.results()
        metric = self.spec.objective.metric
        if metric not in frame.columns:
            return None
        ok = frame[(frame[schema.COL_STATE] == "COMPLETE") & ~frame[schema.COL_STALE].astype(bool)]
        ok = ok[ok[metric].notna()]
        if ok.empty:
            return None
        index = ok[metric].idxmin() if self.direction == "minimize" else ok[metric].idxmax()
        return ok.loc[index]

    def table(self, *, source: str = "mlflow", compare_paper: bool = False) -> Table:
        """The sweep's table laid out by the spec's ``table:`` block, from its tracked runs.

        ``source``: ``mlflow`` (the runs in the tracking store) or ``optuna`` (the trials'
        user attrs; no tracking server needed). ``compare_paper`` puts the paper's value
        beside each of ours. Raises ``ConfigError`` when the spec has no ``table:`` block.
        """
        from cops.tables import sweep_table

        return sweep_table(self, source=source, compare_paper=compare_paper)


def list_studies(storage: str | None = None) -> list[StudyInfo]:
    """Every study in ``storage`` (default ``$COPS_STORAGE`` or the local SQLite file)."""
    url = storage or default_storage_url()
    if not storage_exists(url):
        return []
    rdb = open_storage(url, heartbeat_interval=None, grace_period=None, max_retry=None)
    out = []
    for frozen in rdb.get_all_studies():
        counts = dict.fromkeys(schema.RUN_STATES, 0)
        for t in rdb.get_all_trials(frozen._study_id, deepcopy=False):
            counts[t.state.name] = counts.get(t.state.name, 0) + 1
        out.append(
            StudyInfo(
                name=frozen.study_name,
                profile=frozen.user_attrs.get("profile"),
                spec_hash=frozen.user_attrs.get("spec_hash"),
                counts=counts,
            )
        )
    return sorted(out, key=lambda s: s.name)
