"""From a spec and a profile to the table's cells: fully resolved, hashed TrainConfigs.

Resolution order for one cell (each step a set of dotted overrides, later wins)::

    preset (profile's or base's) -> base.overrides -> profile.overrides -> cell overrides
        -> base.when rules -> profile.when rules      (the seed is set per trial)

A cell's identity is the hash of its resolved config with the seed removed (``cell_id``), so
two specs that spell the same experiment differently share cell ids, and changing ``base``
gives new cells (and leaves the old trials stale, never mixed in).
"""

from __future__ import annotations

import itertools
import json
import shlex
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from cops import plugins, schema
from cops._util import json_hash
from cops.config import TrainConfig, config_hash, flatten, resolve_config
from cops.errors import ConfigError, SpecError
from cops.schema import CellRef
from cops.sweep.spec import ExplicitCell, GridCell, ProfileSpec, Rule, SweepSpec

__all__ = [
    "NO_OVERRIDES",
    "Cell",
    "UserOverrides",
    "cell_id",
    "check_network_options",
    "check_user_overrides",
    "display_value",
    "label_for",
    "resolve_cells",
    "resolve_overrides",
    "run_name",
    "run_name_leads",
    "trial_hash",
]


@dataclass(frozen=True)
class Cell:
    """One row of a sweep's table: its label, its own overrides and its resolved config.

    ``overrides`` are the cell's dotted keys (a trial's params, with ``seed``); ``config`` is
    the resolved TrainConfig with the preset's seed (``trial_config`` sets a trial's seed).
    """

    label: str
    overrides: Mapping[str, Any]
    config: TrainConfig
    cell_id: str
    flat: Mapping[str, Any] = field(repr=False, default_factory=dict)

    def trial_config(self, seed: int) -> TrainConfig:
        return self.config.model_copy(update={"seed": int(seed)})

    def ref(self) -> CellRef:
        return CellRef(
            label=self.label,
            cell_id=self.cell_id,
            overrides=dict(self.overrides),
            config=dict(self.flat),
        )


def cell_id(cfg: TrainConfig, *, length: int = 12) -> str:
    """Hash of the fully resolved config without its seed: the identity of a table cell."""
    tree = cfg.model_dump(mode="json")
    tree.pop("seed", None)
    return json_hash(tree, length=length)


def display_value(value: Any) -> str:
    """How a config value reads in a label: ``-`` for null (the paper's mark for unset)."""
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


def label_for(values: Mapping[str, Any]) -> str:
    """``n=45, psi_max=-``: each key by its last part, or in full where two would clash."""
    leaves = [k.rsplit(".", 1)[-1] for k in values]
    names = [
        leaf if leaves.count(leaf) == 1 else key for key, leaf in zip(values, leaves, strict=True)
    ]
    return ", ".join(f"{n}={display_value(v)}" for n, v in zip(names, values.values(), strict=True))


def _fill(template: str, values: Mapping[str, Any]) -> str:
    out = template
    for key, value in values.items():
        out = out.replace("{" + key + "}", display_value(value))
    return out


def _expand(cell: ExplicitCell | GridCell) -> list[tuple[str, dict[str, Any]]]:
    if isinstance(cell, ExplicitCell):
        return [(cell.label, dict(cell.overrides))]
    keys = list(cell.grid)
    rows = []
    for combo in itertools.product(*(cell.grid[k] for k in keys)):
        values = dict(zip(keys, combo, strict=True))
        label = _fill(cell.label, values) if cell.label else label_for(values)
        rows.append((label, {**cell.overrides, **values}))
    return rows


def _matches(flat: Mapping[str, Any], rule: Rule) -> bool:
    for key, want in rule.match.items():
        if key not in flat:
            return False
        have = flat[key]
        if type(have) is not type(want) and not (
            isinstance(have, int | float)
            and isinstance(want, int | float)
            and not isinstance(have, bool)
            and not isinstance(want, bool)
        ):
            return False
        if have != want:
            return False
    return True


@dataclass(frozen=True)
class UserOverrides:
    """What the user adds to a spec on the command line, for every cell of the sweep.

    Attributes:
        set: dotted overrides of the base config (``--set trainer.max_epochs=1``), applied
            after the base's and the profile's overrides and before the cells'.
        data_roots: dataset name -> data root (``--data-root ms2=/datasets/MS2``); the key
            ``""`` is the root of every dataset. Applied last: the user's data wins.

    They are part of a study's identity (``key``): a sweep with other overrides is another
    study, so that two data roots never share one.
    """

    set: Mapping[str, Any] = field(default_factory=dict)
    data_roots: Mapping[str, str] = field(default_factory=dict)

    @property
    def empty(self) -> bool:
        return not self.set and not self.data_roots

    def to_json(self) -> dict[str, Any]:
        return {"set": dict(self.set), "data_root": dict(self.data_roots)}

    def key(self) -> str:
        """A short hash of the overrides: the suffix of the study's name (``+3fa2c1d0``)."""
        return json_hash(self.to_json(), length=8)

    def describe(self) -> str:
        """``--data-root /d/MS2 --set trainer.max_epochs=1``: as they would be typed in a shell."""
        parts = [
            f"--data-root {shlex.quote(root if not ds else f'{ds}={root}')}"
            for ds, root in self.data_roots.items()
        ]
        # Each value as compact JSON, which the CLI parses back as YAML.
        compact = {k: json.dumps(v, separators=(",", ":")) for k, v in self.set.items()}
        parts += [f"--set {shlex.quote(f'{k}={v}')}" for k, v in compact.items()]
        return " ".join(parts) or "no overrides"


NO_OVERRIDES = UserOverrides()


def check_user_overrides(spec: SweepSpec, user: UserOverrides, *, source: str) -> None:
    """A ``--set`` key must not be one the spec's cells vary (they are what it compares), and a
    plain ``--data-root`` needs a spec of one dataset."""
    for i, cell in enumerate(spec.cells):
        keys = set(cell.overrides) | (set(cell.grid) if isinstance(cell, GridCell) else set())
        clash = sorted(keys & set(user.set))
        if clash:
            raise SpecError(
                f"{clash[0]}: cells[{i}] sets this key; a sweep's cells are what it compares, "
                "so they cannot be overridden",
                source=source,
                field="set",
            )
    for name in user.data_roots:
        if name and name not in schema.DATASETS:
            raise SpecError(
                f"unknown dataset {name!r} in {name}=DIR; expected one of {list(schema.DATASETS)}",
                source=source,
                field="data_root",
            )


def resolve_overrides(
    spec: SweepSpec,
    profile_name: str,
    overrides: Mapping[str, Any],
    *,
    source: str,
    user: UserOverrides = NO_OVERRIDES,
) -> tuple[str, dict[str, Any], TrainConfig]:
    """Resolve ``overrides`` (a cell's) under a profile: (preset, all overrides, config).

    ``all overrides`` are every dotted key applied on top of the preset, in order, so that the
    returned config is ``resolve_config(preset, overrides=all_overrides)``. The user's
    ``--set`` comes before the cell's overrides, the user's data roots after everything.
    """
    profile: ProfileSpec = spec.profile(profile_name)
    preset = profile.preset or spec.base.preset
    preset_field = (
        f"profiles.{profile_name}.preset" if profile.preset is not None else "base.preset"
    )
    layered: dict[str, Any] = {
        **spec.base.overrides,
        **profile.overrides,
        **user.set,
        **overrides,
    }
    cfg = _resolve(preset, layered, source=source, preset_field=preset_field)
    rules = [*spec.base.when, *profile.when]
    if rules:
        flat = flatten(cfg)
        extra: dict[str, Any] = {}
        for rule in rules:
            if _matches(flat, rule):
                extra.update(rule.overrides)
        if extra:
            layered = {**layered, **extra}
            cfg = _resolve(preset, layered, source=source, preset_field=preset_field)
    root = user.data_roots.get(cfg.data.dataset, user.data_roots.get(""))
    if root is not None:
        # The user's data is real data: nothing is synthesized into it, whatever the profile.
        layered = {**layered, "data.root": root, "data.synthesize": None}
        cfg = _resolve(preset, layered, source=source, preset_field=preset_field)
    return preset, layered, cfg


def _resolve(
    preset: str, overrides: Mapping[str, Any], *, source: str, preset_field: str
) -> TrainConfig:
    try:
        return resolve_config(preset, overrides=overrides, source=source)
    except ConfigError as exc:
        # The config's own field names the preset "preset"; in a spec it is one of two fields.
        field = preset_field if exc.field == "preset" else exc.field
        raise SpecError(exc.detail, source=exc.source, field=field) from None


def resolve_cells(
    spec: SweepSpec,
    profile: str,
    *,
    source: str | None = None,
    user: UserOverrides = NO_OVERRIDES,
) -> list[Cell]:
    """Every cell of a grid spec under ``profile``, in table order, validated and hashed.

    Errors name the spec, the cell and the config field, e.g.
    ``x.yaml [synthetic] cells[1] 'n=45': loss.contrastive.n: ...``; duplicate labels and two
    cells resolving to the same config are errors too.
    """
    src = source or spec.name
    cells: list[Cell] = []
    labels: dict[str, str] = {}
    ids: dict[str, str] = {}
    for i, cell_spec in enumerate(spec.cells):
        for label, overrides in _expand(cell_spec):
            where = f"{src} [{profile}] cells[{i}] {label!r}"
            if label in labels:
                raise SpecError(
                    f"duplicate label {label!r} (also {labels[label]}); "
                    "every row needs its own label",
                    source=src,
                    field=f"cells[{i}].label",
                )
            labels[label] = f"cells[{i}]"
            _, _, cfg = resolve_overrides(spec, profile, overrides, source=where, user=user)
            cid = cell_id(cfg)
            if cid in ids:
                raise SpecError(
                    f"{label!r} resolves to the same config as {ids[cid]!r} under profile "
                    f"{profile}; cells must differ",
                    source=src,
                    field=f"cells[{i}]",
                )
            ids[cid] = label
            cells.append(
                Cell(label=label, overrides=overrides, config=cfg, cell_id=cid, flat=flatten(cfg))
            )
    return cells


def check_network_options(configs: Iterable[TrainConfig], *, source: str) -> None:
    """Check each config's ``network.options`` against its builder's keyword arguments.

    The same rule as ``cops.networks.build_network``, without building or importing anything:
    the signatures are read from the builders' sources (``cops.plugins.unknown_option``), so
    an unknown option fails ``validate`` and ``run`` at once instead of a trial, and without
    torch's import. Option *values* are checked when the network is built, in the trial.
    """
    seen: set[str] = set()
    for cfg in configs:
        key = json.dumps([cfg.network.name, sorted(cfg.network.options)])
        if key in seen:
            continue
        seen.add(key)
        error = plugins.unknown_option(cfg.network.name, cfg.network.options)
        if error is not None:
            raise SpecError(error.detail, source=source, field=error.field)


def trial_hash(cfg: TrainConfig) -> str:
    """Hash of a trial's full config, seed included (``cops.config_hash`` tag)."""
    return config_hash(cfg)


def run_name_leads(labels: Sequence[str]) -> dict[str, str]:
    """For each row label, the words that tell it apart from the others ("" when none do).

    A label's lead is what follows the longest run of leading words it shares with another
    label (``L_base + L_contr (n=45)`` against ``... (n=60)``: ``n=45``), without brackets and
    joining signs. A label that is another's start (``L_base``) leads with itself; when two
    leads coincide, neither is used.
    """
    words = {label: label.split() for label in labels}
    leads: dict[str, str] = {}
    for label, mine in words.items():
        shared = 0
        for other, theirs in words.items():
            if other == label:
                continue
            n = 0
            while n < min(len(mine), len(theirs)) and mine[n] == theirs[n]:
                n += 1
            shared = max(shared, n)
        lead = " ".join(mine[shared:]).strip("()[],+ ")
        leads[label] = lead if lead != label else ""
    counts: dict[str, int] = {}
    for lead in leads.values():
        counts[lead] = counts.get(lead, 0) + 1
    return {k: v if v and counts[v] == 1 else "" for k, v in leads.items()}


def run_name(label: str, seed: Any, number: Any, *, lead: str = "") -> str:
    """A child run's name: what tells it apart first, so that MLflow's run-name column (about
    20 characters wide) reads ``n=45 s0 · L_base + L_c…`` rather than ``L_base + L_con…``
    seven times; the trial number keeps it unique."""
    if lead:
        return f"{lead} s{seed} · {label} #{number}"
    return f"{label} s{seed} #{number}"
