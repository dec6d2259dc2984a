"""The sweep spec: one YAML file per experiment, validated before anything runs.

A spec names a base config (a preset plus dotted overrides), the table's rows (``cells``),
the seeds, the objective, the mode (an exhaustive ``grid`` of the cells, or a ``search`` over
a space) and the profiles (``paper``, ``synthetic``, ...) that each give their own study
``<name>@<profile>``. Every key is checked (``extra="forbid"``); an error is one line naming
the file and the field, e.g. ``sweeps/x.yaml: cells[2].grid.loss.contrastive.n: empty grid``.

A spec holds data only: names of presets, networks, samplers and pruners are looked up in
fixed tables, never imported, so a spec cannot make ``cops`` run code of its choosing.

Example (abridged ``sweeps/ablation_contr.yaml``)::

    name: ablation_contr
    base:
      preset: paper
      overrides: {network.options.backbone: resnet18, loss.scale_invariant.enabled: false}
    cells:
      - label: L_base
        overrides: {loss.contrastive.enabled: false}
      - label: "L_base + L_contr (n={loss.contrastive.n})"
        grid: {loss.contrastive.n: [45, 60, 75, 90]}
        overrides: {loss.contrastive.psi_max: null}
    seeds: [0]
    objective: {metric: test/all/rmse}
    profiles:
      paper: {}
      synthetic: {preset: synthetic}
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import (
    Discriminator,
    Field,
    Tag,
    ValidationError,
    field_validator,
    model_validator,
)

from cops import schema
from cops._util import Frozen, json_hash, validation_error
from cops.errors import SpecError
from cops.tables.spec import TableSpec

__all__ = [
    "DEFAULT_PROFILE",
    "BaseSpec",
    "ChoiceParam",
    "ExplicitCell",
    "FloatParam",
    "GridCell",
    "IntParam",
    "ObjectiveSpec",
    "ProfileSpec",
    "PrunerSpec",
    "Rule",
    "SamplerSpec",
    "SearchSpec",
    "SweepSpec",
    "available_specs",
    "load_spec",
    "parse_spec",
    "parse_spec_text",
    "read_spec",
    "resolve_spec_path",
    "spec_folders",
    "spec_hash",
]

#: The profile used when none is named.
DEFAULT_PROFILE = "paper"

Scalar = str | bool | int | float | None
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
_DOTTED = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*$")


def _check_overrides(value: Mapping[str, Any], *, scalars: bool) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, v in value.items():
        if not _DOTTED.match(key):
            raise ValueError(f"{key!r} is not a dotted config key such as loss.contrastive.n")
        if scalars and not isinstance(v, Scalar):
            raise ValueError(
                f"{key}: a cell's value must be a scalar (null, bool, number or string), "
                f"got {type(v).__name__}; put structured values in base.overrides"
            )
        out[key] = v
    return out


# ---------------------------------------------------------------------------------------------
# base, rules and profiles
# ---------------------------------------------------------------------------------------------


class Rule(Frozen):
    """Overrides applied to every cell whose resolved config matches ``match``.

    Rules let one profile set what depends on a cell, e.g. the synthetic ViViD data root for
    the cells with ``data.dataset: vivid``. They run after the cell's own overrides.
    """

    match: dict[str, Any] = Field(min_length=1)
    overrides: dict[str, Any] = Field(min_length=1)

    @field_validator("match")
    @classmethod
    def _match_keys(cls, v: dict[str, Any]) -> dict[str, Any]:
        return _check_overrides(v, scalars=True)

    @field_validator("overrides")
    @classmethod
    def _keys(cls, v: dict[str, Any]) -> dict[str, Any]:
        return _check_overrides(v, scalars=False)


class BaseSpec(Frozen):
    """The config every cell starts from: a preset (``cops.config.PRESETS``) and overrides."""

    preset: str = "paper"
    overrides: dict[str, Any] = Field(default_factory=dict)
    when: tuple[Rule, ...] = ()

    @field_validator("overrides")
    @classmethod
    def _keys(cls, v: dict[str, Any]) -> dict[str, Any]:
        return _check_overrides(v, scalars=False)


class ProfileSpec(Frozen):
    """A named variant of the whole sweep (its own study): e.g. the synthetic set, tiny nets.

    ``preset`` replaces the base's preset; ``overrides`` apply after the base's and before
    the cells'; ``when`` rules after the cells'. ``seeds`` and ``n_trials`` replace the spec's.
    """

    preset: str | None = None
    overrides: dict[str, Any] = Field(default_factory=dict)
    when: tuple[Rule, ...] = ()
    seeds: tuple[int, ...] | None = Field(None, min_length=1)
    n_trials: int | None = Field(None, ge=1)
    description: str = ""

    @field_validator("overrides")
    @classmethod
    def _keys(cls, v: dict[str, Any]) -> dict[str, Any]:
        return _check_overrides(v, scalars=False)


# ---------------------------------------------------------------------------------------------
# cells
# ---------------------------------------------------------------------------------------------


class ExplicitCell(Frozen):
    """One row of the table: a label and the dotted overrides that define it."""

    label: str = Field(min_length=1)
    overrides: dict[str, Any] = Field(default_factory=dict)

    @field_validator("overrides")
    @classmethod
    def _keys(cls, v: dict[str, Any]) -> dict[str, Any]:
        return _check_overrides(v, scalars=True)


class GridCell(Frozen):
    """Rows from the product of ``grid`` values (first key slowest), plus shared overrides.

    ``label`` is a template: ``{loss.contrastive.n}`` is replaced by the row's value (``-``
    for null). Without a label, rows are labelled ``n=45``, ``n=60``, ... by the last part of
    each key (the full key where two keys share a last part).
    """

    grid: dict[str, list[Any]] = Field(min_length=1)
    label: str | None = Field(None, min_length=1)
    overrides: dict[str, Any] = Field(default_factory=dict)

    @field_validator("grid")
    @classmethod
    def _non_empty(cls, v: dict[str, list[Any]]) -> dict[str, list[Any]]:
        for key, values in v.items():
            _check_overrides({key: None}, scalars=True)
            if not values:
                raise ValueError(f"{key}: empty grid (give at least one value)")
            seen: list[Any] = []
            for x in values:
                _check_overrides({key: x}, scalars=True)
                if any(type(x) is type(y) and x == y for y in seen):
                    raise ValueError(f"{key}: value {x!r} is listed twice")
                seen.append(x)
        return v

    @field_validator("overrides")
    @classmethod
    def _keys(cls, v: dict[str, Any]) -> dict[str, Any]:
        return _check_overrides(v, scalars=True)

    @model_validator(mode="after")
    def _template(self) -> GridCell:
        if self.label is not None:
            for name in re.findall(r"\{([^{}]*)\}", self.label):
                if name not in self.grid:
                    raise ValueError(
                        f"label {self.label!r} names {{{name}}}, which is not a grid key "
                        f"(grid keys: {sorted(self.grid)})"
                    )
        both = sorted(set(self.grid) & set(self.overrides))
        if both:
            raise ValueError(f"{both[0]} is both a grid key and an override")
        return self


def _cell_kind(value: Any) -> str:
    # Called on raw YAML data when validating and on model instances when serializing.
    if isinstance(value, GridCell) or (isinstance(value, Mapping) and "grid" in value):
        return "grid_cell"
    return "explicit_cell"


CellSpec = Annotated[
    Annotated[ExplicitCell, Tag("explicit_cell")] | Annotated[GridCell, Tag("grid_cell")],
    Discriminator(_cell_kind),
]


# ---------------------------------------------------------------------------------------------
# objective and search
# ---------------------------------------------------------------------------------------------


class ObjectiveSpec(Frozen):
    """The metric a trial reports to Optuna (its final value) and whether lower is better."""

    metric: str = Field("test/all/rmse", pattern=r"^[a-z0-9_]+(/[a-z0-9_]+)+$")
    direction: Literal["minimize", "maximize"] | None = None

    @model_validator(mode="after")
    def _direction(self) -> ObjectiveSpec:
        if self.direction is None:
            try:
                direction = schema.metric_direction(self.metric)
            except ValueError as exc:
                raise ValueError(f"{exc}; or set objective.direction explicitly") from None
            object.__setattr__(self, "direction", direction)
        return self

    @property
    def resolved_direction(self) -> Literal["minimize", "maximize"]:
        assert self.direction is not None  # set by the validator
        return self.direction


class IntParam(Frozen):
    type: Literal["int"]
    low: int
    high: int
    step: int = Field(1, ge=1)
    log: bool = False

    @model_validator(mode="after")
    def _range(self) -> IntParam:
        if self.low >= self.high:
            raise ValueError(f"inverted range: low ({self.low}) must be < high ({self.high})")
        if self.log and (self.step != 1 or self.low < 1):
            raise ValueError("log scale needs low >= 1 and step 1")
        return self


class FloatParam(Frozen):
    type: Literal["float"]
    low: float
    high: float
    step: float | None = Field(None, gt=0)
    log: bool = False

    @model_validator(mode="after")
    def _range(self) -> FloatParam:
        if not (math.isfinite(self.low) and math.isfinite(self.high)):
            raise ValueError("low and high must be finite")
        if self.low >= self.high:
            raise ValueError(f"inverted range: low ({self.low}) must be < high ({self.high})")
        if self.log and (self.step is not None or self.low <= 0):
            raise ValueError("log scale needs low > 0 and no step")
        return self


class ChoiceParam(Frozen):
    type: Literal["choice"]
    choices: list[Any] = Field(min_length=1)

    @field_validator("choices")
    @classmethod
    def _distinct(cls, v: list[Any]) -> list[Any]:
        for x in v:
            if not isinstance(x, Scalar):
                raise ValueError(f"choice {x!r}: expected a scalar (null, bool, number or string)")
        if len({json.dumps(x) for x in v}) != len(v):
            raise ValueError("choices must be distinct")
        return v


ParamSpec = Annotated[IntParam | FloatParam | ChoiceParam, Field(discriminator="type")]


class SamplerSpec(Frozen):
    """Optuna's sampler with every option pinned (Optuna 5 changed TPE's defaults)."""

    name: Literal["tpe", "random"] = "tpe"
    seed: int = 0
    n_startup_trials: int = Field(10, ge=0, description="tpe: random trials first")
    multivariate: bool = True
    constant_liar: bool = True


class PrunerSpec(Frozen):
    """Optuna's pruner; it judges the ``monitor`` metric reported after each epoch."""

    name: Literal["median", "hyperband", "none"] = "median"
    n_startup_trials: int = Field(5, ge=0, description="median: trials before any pruning")
    n_warmup_steps: int = Field(1, ge=0, description="median: epochs before a trial is judged")
    min_resource: int = Field(1, ge=1, description="hyperband: epochs of the first rung")
    max_resource: int | Literal["auto"] = "auto"
    reduction_factor: int = Field(3, ge=2)
    monitor: str | None = Field(
        None, description="per-epoch metric; None = val/<the objective's last part>"
    )


class SearchSpec(Frozen):
    """Search mode: ``n_trials`` points of ``space`` drawn by ``sampler``, judged by ``pruner``."""

    sampler: SamplerSpec = SamplerSpec()
    space: dict[str, ParamSpec] = Field(min_length=1)
    n_trials: int = Field(ge=1)
    pruner: PrunerSpec = PrunerSpec()

    @field_validator("space")
    @classmethod
    def _keys(cls, v: dict[str, Any]) -> dict[str, Any]:
        for key in v:
            _check_overrides({key: None}, scalars=True)
        return v


# ---------------------------------------------------------------------------------------------
# the spec
# ---------------------------------------------------------------------------------------------


class SweepSpec(Frozen):
    """One experiment: a table's cells x seeds (grid) or a search, under several profiles."""

    name: str = Field(description="study name prefix; the study is <name>@<profile>")
    description: str = ""
    base: BaseSpec = BaseSpec()
    cells: tuple[CellSpec, ...] = ()
    seeds: tuple[int, ...] = Field((0,), min_length=1)
    objective: ObjectiveSpec = Field(default_factory=ObjectiveSpec)
    mode: Literal["grid", "search"] = "grid"
    search: SearchSpec | None = None
    profiles: dict[str, ProfileSpec] = Field(
        default_factory=lambda: {DEFAULT_PROFILE: ProfileSpec()}
    )
    #: How the table is laid out (``cops.tables.spec``): validated with the rest of the spec.
    table: TableSpec | None = None

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        if not _NAME.match(v):
            raise ValueError(
                f"{v!r}: use letters, digits, '_', '-' and '.' (it names the study and folders)"
            )
        return v

    @field_validator("seeds")
    @classmethod
    def _seeds(cls, v: tuple[int, ...]) -> tuple[int, ...]:
        if len(set(v)) != len(v):
            raise ValueError("seeds must be distinct")
        return v

    @field_validator("profiles")
    @classmethod
    def _profiles(cls, v: dict[str, ProfileSpec]) -> dict[str, ProfileSpec]:
        if not v:
            raise ValueError("give at least one profile")
        for name, profile in v.items():
            if not _NAME.match(name):
                raise ValueError(f"profile name {name!r}: use letters, digits, '_', '-', '.'")
            if profile.seeds is not None and len(set(profile.seeds)) != len(profile.seeds):
                raise ValueError(f"{name}.seeds must be distinct")
        return v

    @model_validator(mode="after")
    def _mode(self) -> SweepSpec:
        if self.mode == "grid":
            if self.search is not None:
                raise ValueError("search: only used with mode: search")
            if not self.cells:
                raise ValueError("cells: a grid sweep needs at least one cell")
        else:
            if self.search is None:
                raise ValueError("search: mode: search needs a search block")
            if self.cells:
                raise ValueError("cells: search mode draws its cells from search.space")
            for name, profile in self.profiles.items():
                seeds = profile.seeds if profile.seeds is not None else self.seeds
                if len(seeds) != 1:
                    raise ValueError(
                        f"seeds: search mode trains each point once; give one seed "
                        f"(profile {name} has {len(seeds)})"
                    )
        return self

    def profile(self, name: str | None) -> ProfileSpec:
        """The named profile (``paper`` when ``None``), or a SpecError listing the valid ones."""
        name = name or DEFAULT_PROFILE
        if name not in self.profiles:
            raise SpecError(
                f"unknown profile {name!r}; expected one of {sorted(self.profiles)}",
                source=self.name,
                field="profile",
            )
        return self.profiles[name]

    def seeds_for(self, profile: str | None) -> tuple[int, ...]:
        p = self.profile(profile)
        return p.seeds if p.seeds is not None else self.seeds

    def n_trials_for(self, profile: str | None) -> int:
        assert self.search is not None
        p = self.profile(profile)
        return p.n_trials if p.n_trials is not None else self.search.n_trials

    def study_name(self, profile: str | None) -> str:
        name = profile or DEFAULT_PROFILE
        self.profile(name)
        return f"{self.name}@{name}"


def parse_spec(raw: Any, *, source: str = "spec") -> SweepSpec:
    """Validate a spec already loaded as Python data (``source`` names it in errors)."""
    if not isinstance(raw, Mapping):
        raise SpecError("expected a mapping at the top level", source=source)
    try:
        return SweepSpec.model_validate(dict(raw))
    except ValidationError as exc:
        raise validation_error(exc, SpecError, source=source) from None


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate a spec YAML file (safe loader); errors name the file and field."""
    return read_spec(path)[0]


def read_spec(path: str | Path) -> tuple[SweepSpec, str]:
    """``load_spec``, with the file's text (what a study records)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise SpecError(f"cannot read ({exc.strerror or exc})", source=str(path)) from None
    return parse_spec_text(text, source=str(path)), text


def parse_spec_text(text: str, *, source: str = "spec") -> SweepSpec:
    """Validate a spec's YAML text (a file's, or the one a study recorded)."""
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise SpecError(f"not valid YAML ({exc})", source=source) from None
    return parse_spec(raw, source=source)


#: Where a spec named without a path is looked for, in order: the working directory's
#: ``sweeps/`` folder, then the specs shipped in the package (``cops/specs``).
LOCAL_SPECS = Path("sweeps")


def _shipped_specs() -> Path:
    return Path(str(resources.files("cops") / "specs"))


def spec_folders() -> list[tuple[str, Path]]:
    """(label, folder) of every place a spec name is looked up, in lookup order."""
    folders = [("./sweeps", LOCAL_SPECS)]
    shipped = _shipped_specs()
    if not LOCAL_SPECS.is_dir() or LOCAL_SPECS.resolve() != shipped.resolve():
        folders.append(("shipped", shipped))
    return folders


def available_specs() -> dict[str, Path]:
    """Spec name -> file, over ``spec_folders()`` (an earlier folder hides a later one)."""
    found: dict[str, Path] = {}
    for _, folder in spec_folders():
        if folder.is_dir():
            for path in sorted(folder.glob("*.yaml")):
                found.setdefault(path.stem, path)
    return found


def resolve_spec_path(spec: str | Path) -> Path:
    """The spec file that ``spec`` names: a path that exists, else a name (with or without
    ``.yaml``) in the working directory's ``sweeps/``, else one shipped with ``cops``.

    Raises ``SpecError`` (one line, listing the known names) when none matches.
    """
    path = Path(spec)
    if path.is_file():
        return path
    name = path.name.removesuffix(".yaml").removesuffix(".yml")
    if path.parent == Path(".") and name:
        for _, folder in spec_folders():
            for candidate in (folder / f"{name}.yaml", folder / f"{name}.yml"):
                if candidate.is_file():
                    return candidate
    known = sorted(available_specs())
    raise SpecError(
        f"no such spec file, and no spec named {name!r} in ./sweeps or shipped with cops "
        f"(known: {', '.join(known) or 'none'})",
        source=str(spec),
    )


def spec_hash(spec: SweepSpec, *, length: int = 12) -> str:
    """A stable hash of the validated spec (defaults filled in), stored on the study."""
    return json_hash(spec.model_dump(mode="json"), length=length)
