"""``Sweep``: one spec under one profile, as an Optuna study in a SQL store.

``Sweep`` is a thin front. What it delegates to lives in private siblings:

- ``cells``: the spec resolved into the table's cells (done once, at construction);
- ``_optuna``: the sampler, the pruner and the study, created or loaded;
- ``_enqueue``: adding the missing trials (the coordinator) and setting up a claimed one
  (a worker);
- ``_queries``: ``status``, ``progress``, ``results``, ``best``, ``list_studies``;
- ``publish``: the table, from the tracked runs.

The coordinator (``cops-sweep run``, one process) creates the study and enqueues; workers only
ever claim WAITING trials (``cops.sweep.worker``), so a grid runs exactly once however many
workers join. Queries read the study only; they never create a database, a study or a folder.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from cops import schema
from cops._util import mask_url, sqlite_path
from cops.config import TrainConfig, flatten
from cops.errors import ConfigError, SpecError, StorageError, TrackingError
from cops.schema import ATTR_CELL, ATTR_LABEL, CellRef
from cops.sweep import _enqueue, _optuna, _queries
from cops.sweep._enqueue import EnqueueResult, TrialSetup
from cops.sweep._queries import Progress, StudyInfo
from cops.sweep.cells import (
    NO_OVERRIDES,
    Cell,
    UserOverrides,
    check_network_options,
    check_user_overrides,
    label_for,
    resolve_cells,
    resolve_overrides,
    run_name_leads,
)
from cops.sweep.models import registry_name
from cops.sweep.options import StudyRecord, SweepOptions, recordable_uri
from cops.sweep.publish import sweep_table
from cops.sweep.spec import (
    DEFAULT_PROFILE,
    ChoiceParam,
    SweepSpec,
    parse_spec_text,
    read_spec,
    resolve_spec_path,
    spec_hash,
)
from cops.sweep.storage import (
    check_storage_url,
    default_runs_dir,
    default_storage_url,
    open_storage,
    read_record,
    storage_exists,
)
from cops.sweep.tracking import check_tracking_uri, default_tracking_uri
from cops.sweep.ui import MLFLOW_UI_URL_ENV, check_ui_url
from cops.tables.spec import TableSpec

if TYPE_CHECKING:
    import optuna
    import pandas as pd

    from cops.tables import Table

__all__ = [
    "EnqueueResult",
    "Progress",
    "StudyInfo",
    "Sweep",
    "SweepOptions",
    "TrialSetup",
    "dump_spec",
    "list_studies",
    "read_study_record",
]


class Sweep:
    """A sweep spec under one profile, bound to a storage and a tracking URI.

    Build it with ``Sweep.load(path, **options)``, ``Sweep(spec, **options)`` or, for a
    study that was enqueued already, ``Sweep.from_study(name)``; construction validates the
    spec and resolves every cell, and touches no storage.

    ``options`` are the fields of ``SweepOptions`` (profile, storage, tracking_uri, runs_dir,
    heartbeat_interval, grace_period, max_retry, objective, trial_seconds, overrides), given
    as one ``SweepOptions`` or as keywords; their defaults are ``SweepOptions``'s. The user's
    ``overrides`` (``--set``, ``--data-root``) are part of the study's identity: with any,
    the study is ``<spec>@<profile>+<hash>``, so that two data roots never share a study.
    """

    def __init__(
        self,
        spec: SweepSpec,
        *,
        path: Path | None = None,
        text: str | None = None,
        options: SweepOptions | None = None,
        **changes: Any,
    ) -> None:
        opts = options or SweepOptions()
        if changes:
            opts = replace(opts, **changes)  # TypeError names an unknown option
        if opts.runs_dir is not None and not isinstance(opts.runs_dir, Path):
            opts = replace(opts, runs_dir=Path(opts.runs_dir))
        self.options = opts
        self.spec = spec
        self.path = path
        #: The spec's text as the study records it (a file's own text, comments kept).
        self.spec_text = text if text is not None else dump_spec(spec)
        self.source = str(path) if path is not None else spec.name
        self.profile = opts.profile or DEFAULT_PROFILE
        self.user = opts.overrides or NO_OVERRIDES
        self.base_name = spec.study_name(self.profile)  # raises on an unknown profile
        self.name = self.base_name if self.user.empty else f"{self.base_name}+{self.user.key()}"
        check_user_overrides(spec, self.user, source=self.source)
        self.seeds = spec.seeds_for(self.profile)
        self.runs_dir = opts.runs_dir if opts.runs_dir is not None else default_runs_dir()
        self.storage_url = opts.storage or default_storage_url(self.runs_dir)
        self.tracking_uri = opts.tracking_uri or default_tracking_uri(self.runs_dir)
        self.heartbeat_interval = opts.heartbeat_interval
        self.grace_period = opts.grace_period
        self.max_retry = opts.max_retry
        #: Where relative paths of the configs (``data.root``) are resolved when a trial
        #: runs: the folder the sweep was enqueued from (``StudyRecord.workdir``).
        self.workdir = Path.cwd()
        self.spec_hash = spec_hash(spec)
        self._cells: list[Cell] = []
        if spec.mode == "grid":
            self._cells = resolve_cells(spec, self.profile, source=self.source, user=self.user)
            datasets = sorted({c.config.data.dataset for c in self._cells})
            if "" in self.user.data_roots and len(datasets) > 1:
                raise SpecError(
                    f"the cells use {' and '.join(datasets)}: give each its root "
                    f"({' '.join(f'{d}=DIR' for d in datasets)})",
                    source=self.source,
                    field="data_root",
                )
        else:
            self._space_configs()  # every bound and choice of the space resolves
        self._storage: optuna.storages.RDBStorage | None = None
        self._study: optuna.Study | None = None

    @classmethod
    def load(cls, spec_path: str | Path, **options: Any) -> Sweep:
        """Read, validate and resolve a spec under ``options["profile"]``.

        ``spec_path`` is a file, or a spec's name (``ablation_contr``), looked up in the working
        directory's ``sweeps/`` and then among the specs shipped with ``cops``.
        """
        path = resolve_spec_path(spec_path)
        spec, text = read_spec(path)
        return cls(spec, path=path, text=text, **options)

    @classmethod
    def from_study(
        cls,
        name: str,
        *,
        storage: str | None = None,
        tracking_uri: str | None = None,
        runs_dir: str | Path | None = None,
    ) -> Sweep:
        """The sweep that study ``name`` was enqueued as, rebuilt from its record alone: the
        same spec (same hash), profile, overrides, watch settings and objective; no spec
        file is read.

        ``storage`` defaults as ``SweepOptions.storage`` does. The tracking URI is
        ``tracking_uri``, else ``$MLFLOW_TRACKING_URI``, else the study's (recorded without
        credentials). ``StorageError`` when there is no such study, or it has no record (it
        was enqueued by an older cops: give its spec file instead).
        """
        folder = Path(runs_dir) if runs_dir is not None else default_runs_dir()
        url = storage or default_storage_url(folder)
        record = read_study_record(url, name)
        where = f"study {name}"
        spec = parse_spec_text(record.spec_text, source=where)
        tracking = tracking_uri or os.environ.get("MLFLOW_TRACKING_URI") or record.tracking_uri
        if tracking is None:  # it held a token, so the study kept no copy of it
            raise TrackingError(
                f"{where} did not record its tracking URI (it held a credential): set "
                "MLFLOW_TRACKING_URI or give --tracking-uri",
                field="tracking-uri",
            )
        sweep = cls(
            spec,
            text=record.spec_text,
            options=record.options(storage=url, tracking_uri=tracking, runs_dir=folder),
        )
        sweep.source = f"{spec.name} ({where})"
        sweep.workdir = Path(record.workdir)
        if sweep.spec_hash != record.spec_hash or sweep.name != name:
            raise StorageError(
                f"{where}: its record rebuilds as {sweep.name} with spec hash "
                f"{sweep.spec_hash}, not {record.spec_hash}: the study was written by "
                "another version of cops; give its spec file instead",
                field="study",
            )
        return sweep

    def with_options(self, **changes: Any) -> Sweep:
        """This sweep with some ``SweepOptions`` changed (a new ``Sweep``)."""
        other = Sweep(
            self.spec, path=self.path, text=self.spec_text, options=replace(self.options, **changes)
        )
        other.source, other.workdir = self.source, self.workdir
        return other

    def record(self) -> StudyRecord:
        """What the study records of this sweep at enqueue, for ``from_study``."""
        return StudyRecord(
            spec_text=self.spec_text,
            spec_hash=self.spec_hash,
            profile=self.profile,
            workdir=str(self.workdir.resolve()),
            set=dict(self.user.set),
            data_roots=dict(self.user.data_roots),
            heartbeat_interval=self.heartbeat_interval,
            grace_period=self.grace_period,
            max_retry=self.max_retry,
            objective=self.options.objective,
            trial_seconds=self.options.trial_seconds,
            tracking_uri=recordable_uri(absolute_sqlite(self.tracking_uri)),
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

    @functools.cached_property
    def grid_axes(self) -> dict[str, optuna.distributions.BaseDistribution | None]:
        """The config keys whose value differs between the grid's cells, each with the
        distribution it is recorded under (``cops.sweep._optuna.grid_axes``), computed once."""
        return _optuna.grid_axes(self)

    @functools.cached_property
    def axis_keys(self) -> list[str]:
        """The config keys the sweep varies: the grid's axes (``grid_axes``) or the search
        space's keys."""
        if self.is_search:
            assert self.spec.search is not None
            return list(self.spec.search.space)
        return list(self.grid_axes)

    @functools.cached_property
    def run_name_leads(self) -> dict[str, str]:
        """What tells each grid row label apart (``cops.sweep.cells.run_name_leads``)."""
        return run_name_leads([c.label for c in self._cells])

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
            cid = t.user_attrs.get(ATTR_CELL)
            if cid and cid not in refs:
                params = {k: v for k, v in t.params.items() if k != "seed"}
                _, _, cfg = resolve_overrides(
                    self.spec, self.profile, params, source=self.source, user=self.user
                )
                refs[cid] = CellRef(
                    label=t.user_attrs.get(ATTR_LABEL, label_for(params)),
                    cell_id=cid,
                    overrides=params,
                    config=flatten(cfg),
                )
        return list(refs.values())

    def configs(self) -> list[TrainConfig]:
        """The configs the sweep trains: its cells' (grid), or its space's bounds and choices
        (search); what ``check`` and the preflight look at."""
        return self._space_configs() if self.is_search else [c.config for c in self._cells]

    def check(self) -> None:
        """The checks beyond config validation: every network's options exist, and the
        storage and tracking URLs (and ``COPS_MLFLOW_UI_URL``, where set) have a usable
        scheme (before anything is created)."""
        check_storage_url(self.storage_url)
        check_tracking_uri(self.tracking_uri)
        ui_url = os.environ.get(MLFLOW_UI_URL_ENV, "").strip()
        if ui_url:  # publishing writes the notes' links with it, once the trials are done
            check_ui_url(ui_url, field=MLFLOW_UI_URL_ENV)
        check_network_options(self.configs(), source=f"{self.source} [{self.profile}]")

    def _space_configs(self) -> list[TrainConfig]:
        assert self.spec.search is not None
        out = []
        _, _, base = resolve_overrides(
            self.spec, self.profile, {}, source=self.source, user=self.user
        )
        out.append(base)
        for key, param in self.spec.search.space.items():
            values: Sequence[Any]
            if isinstance(param, ChoiceParam):
                values = param.choices
            else:
                values = [param.low, param.high]
            for value in values:
                where = f"{self.source} [{self.profile}] search.space.{key}={value!r}"
                _, _, cfg = resolve_overrides(
                    self.spec, self.profile, {key: value}, source=where, user=self.user
                )
                out.append(cfg)
        return out

    def ckpt_dir(self, cell: str, seed: int) -> Path:
        """The checkpoint folder of a cell x seed: keyed by study, cell and seed, never by
        trial number, so that any retry of that cell x seed resumes from it."""
        return self.runs_dir / "checkpoints" / self.name / f"{cell}-seed{seed}"

    def table_spec(self) -> TableSpec:
        """The spec's ``table:`` block; under a profile other than ``paper`` its caption says
        what the profile really trained. ``ConfigError`` when the spec has none."""
        table = self.spec.table
        if table is None:
            raise ConfigError(
                "the spec has no table: block to render", source=self.source, field="table"
            )
        if self.profile != DEFAULT_PROFILE and table.caption:
            what = self.spec.profiles[self.profile].description.rstrip(".")
            what = what or "not the paper's setting"
            caption = f"{table.caption} [{self.profile}: {what}.]"
            table = table.model_copy(update={"caption": caption})
        return table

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

    def check_overrides(self) -> None:
        """With no study of this name, one of the same spec and profile enqueued with other
        ``--set``/``--data-root`` is a ``StorageError`` that names them (the user forgot or
        mistyped them), rather than an empty result."""
        storage = self.storage()
        if storage is None:
            return
        for frozen in storage.get_all_studies():
            name = frozen.study_name
            sibling = name == self.base_name or name.startswith(self.base_name + "+")
            if sibling and name != self.name:
                theirs = frozen.user_attrs.get(schema.STUDY_USER_OVERRIDES) or {}
                them = UserOverrides(
                    set=theirs.get("set", {}), data_roots=theirs.get("data_root", {})
                )
                raise StorageError(
                    f"{self.base_name} was enqueued with {them.describe()} (study {name}); "
                    f"this has {self.user.describe()}: give the same options",
                    field="storage",
                )

    def other_profiles(self) -> list[str]:
        """The profiles of this spec that have a study in the store, other than this one's,
        in the store's order (a user who ran the demo, ``synthetic``, and then asks for the
        default ``paper`` is told where the results are)."""
        storage = self.storage()
        if storage is None:
            return []
        prefix = f"{self.spec.name}@"
        found: list[str] = []
        for frozen in storage.get_all_studies():
            if frozen.study_name.startswith(prefix):
                profile = frozen.study_name.removeprefix(prefix).split("+", 1)[0]
                if profile != self.profile and profile not in found:
                    found.append(profile)
        return found

    def study(self, *, create: bool = False) -> optuna.Study | None:
        """The Optuna study (created with ``create=True``; otherwise None when missing)."""
        if self._study is None:
            storage = self.storage(create=create)
            if storage is None:
                return None
            self._study = _optuna.open_study(self, storage, create=create)
        return self._study

    def reseed_sampler(self, study: optuna.Study, trial_number: int) -> None:
        """Seed the sampler from the spec's seed and the trial number: reproducible draws,
        and two workers never draw the same point because they share a seed."""
        if self.is_search:
            study.sampler = _optuna.make_sampler(self, seed_offset=trial_number)

    # -- the coordinator and the workers -------------------------------------------------------

    def enqueue(self, *, retry_failed: bool = False) -> EnqueueResult:
        """Add every missing cell x seed (search: the missing trials) as WAITING trials.

        Call it from one process (``cops-sweep run``). Cells already COMPLETE, PRUNED,
        WAITING or RUNNING are skipped; FAIL ones only with ``retry_failed``. WAITING trials
        of cells that left the spec are cancelled (FAIL, error ``stale``).
        """
        study = self.study(create=True)
        assert study is not None
        return _enqueue.enqueue(self, study, retry_failed=retry_failed)

    def setup_trial(self, trial: optuna.Trial) -> TrialSetup:
        """The cell, seed and config of a claimed trial (search: draws the space's params).

        Raises ``StaleTrialError`` when a grid trial's params no longer resolve to its cell.
        """
        return _enqueue.setup_trial(self, trial)

    # -- queries -------------------------------------------------------------------------------

    def status(self) -> dict[str, int]:
        """Trials per state (``COMPLETE``, ``FAIL``, ``PRUNED``, ``RUNNING``, ``WAITING``)."""
        return _queries.status(self)

    def progress(self) -> Progress:
        """Done / expected for the current cells, with running, waiting and failed counts."""
        return _queries.progress(self)

    def results(self, *, by: Literal["trial", "cell"] = "trial") -> pd.DataFrame:
        """``by="trial"``: one row per trial: the ``schema.COLUMNS``, one column per varying
        dotted config key, one per metric key (``test/day/rmse``, ...), read from Optuna's
        user attrs. ``by="cell"``: one row per cell, with the mean, ``:std`` and ``:seeds``
        (per-seed values) of every metric over its COMPLETE seeds, and ``n``
        (``cops.sweep._queries.cell_results``)."""
        if by == "cell":
            return _queries.cell_results(self)
        return _queries.results(self)

    def best(self) -> pd.Series | None:
        """The results row of the single best COMPLETE trial by the objective (one seed of
        one cell: the luckiest seed, not the best cell), or None. The table's best row is
        ``best_cell()``."""
        return _queries.best(self)

    def best_cell(self) -> pd.Series | None:
        """The ``results(by="cell")`` row with the best mean objective over its seeds: the
        table's bold row, and the cell whose best seed the registry's ``@best`` holds."""
        return _queries.best_cell(self)

    def best_model(self) -> str:
        """The registry URI of the sweep's best model, ``models:/<name>@best``, for
        ``cops.load_model``, ``cops-sweep eval`` or ``mlflow.pytorch.load_model`` (registered
        when the sweep finished; ``cops.sweep.models.register_best``)."""
        return f"models:/{registry_name(self.name)}@best"

    def table(self, *, source: str = "mlflow", compare_paper: bool = False) -> Table:
        """The sweep's table laid out by the spec's ``table:`` block, from its tracked runs.

        ``source``: ``mlflow`` (the runs in the tracking store) or ``optuna`` (the trials'
        user attrs; no tracking server needed). ``compare_paper`` puts the paper's value
        beside each of ours. Raises ``ConfigError`` when the spec has no ``table:`` block.
        """
        return sweep_table(self, source=source, compare_paper=compare_paper)


def dump_spec(spec: SweepSpec) -> str:
    """A spec's YAML text, for a spec built in code (``Sweep(spec)``) that has no file: it
    parses back to the same spec (the same ``spec_hash``)."""
    import yaml

    return yaml.safe_dump(spec.model_dump(mode="json"), sort_keys=False)


def absolute_sqlite(url: str) -> str:
    """A ``sqlite:///relative/path`` URL made absolute against the working directory (a
    recorded URL must not depend on the folder a worker starts in); others unchanged."""
    path = sqlite_path(url)
    if path is None or path.is_absolute():
        return url
    return f"sqlite:///{path.resolve()}"


def read_study_record(storage: str, name: str) -> StudyRecord:
    """The record of study ``name`` in ``storage``; ``StorageError`` naming the study when it
    is missing or was enqueued without one."""
    if not storage_exists(storage):
        raise StorageError(f"{mask_url(storage)}: no such database", field="storage")
    rdb = open_storage(storage, heartbeat_interval=None, grace_period=None, max_retry=None)
    try:
        record = read_record(rdb, name)
    finally:
        rdb.engine.dispose()
    if record is None:
        raise StorageError(
            f"study {name} has no sweep record (enqueued by an older cops): give its spec "
            "file instead (cops-sweep worker SPEC --profile ...), or enqueue it again with "
            "cops-sweep run",
            field="study",
        )
    return record


def list_studies(storage: str | None = None) -> list[StudyInfo]:
    """Every study in ``storage`` (default ``$COPS_STORAGE`` or the local SQLite file)."""
    return _queries.list_studies(storage or default_storage_url())
