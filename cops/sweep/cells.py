"""From a spec and a profile to the table's cells: fully resolved, hashed TrainConfigs.

Resolution order for one cell (each step a set of dotted overrides, later wins)::

    preset (profile's or base's) -> base.overrides -> profile.overrides -> cell overrides
        -> base.when rules -> profile.when rules      (the seed is set per trial)

A cell's identity is the hash of its resolved config with the seed removed (``cell_id``), so
two specs that spell the same experiment differently share cell ids, and changing ``base``
gives new cells (and leaves the old trials stale, never mixed in).
"""

from __future__ import annotations

import hashlib
import itertools
import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from cops.config import ConfigError, TrainConfig, config_hash, flatten, resolve_config
from cops.sweep.schema import CellRef
from cops.sweep.spec import (
    ExplicitCell,
    GridCell,
    ProfileSpec,
    Rule,
    SpecError,
    SweepSpec,
)

__all__ = [
    "Cell",
    "cell_id",
    "check_network_options",
    "display_value",
    "label_for",
    "resolve_cells",
    "resolve_overrides",
    "trial_hash",
    "varying_keys",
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
    blob = json.dumps(tree, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:length]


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


def resolve_overrides(
    spec: SweepSpec,
    profile_name: str,
    overrides: Mapping[str, Any],
    *,
    source: str,
) -> tuple[str, dict[str, Any], TrainConfig]:
    """Resolve ``overrides`` (a cell's) under a profile: (preset, all overrides, config).

    ``all overrides`` are every dotted key applied on top of the preset, in order, so that the
    returned config is ``resolve_config(preset, overrides=all_overrides)``.
    """
    profile: ProfileSpec = spec.profile(profile_name)
    preset = profile.preset or spec.base.preset
    preset_field = (
        f"profiles.{profile_name}.preset" if profile.preset is not None else "base.preset"
    )
    layered: dict[str, Any] = {**spec.base.overrides, **profile.overrides, **overrides}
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
    return preset, layered, cfg


def _resolve(
    preset: str, overrides: Mapping[str, Any], *, source: str, preset_field: str
) -> TrainConfig:
    try:
        return resolve_config(preset, overrides=overrides, source=source)
    except ConfigError as exc:
        message = str(exc)
        if exc.field == "preset":
            message = message.replace(": preset:", f": {preset_field}:", 1)
        raise SpecError(message, field=exc.field) from None


def resolve_cells(spec: SweepSpec, profile: str, *, source: str | None = None) -> list[Cell]:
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
                    f"{src}: cells[{i}].label: duplicate label {label!r} "
                    f"(also {labels[label]}); every row needs its own label",
                    field=f"cells[{i}].label",
                )
            labels[label] = f"cells[{i}]"
            _, _, cfg = resolve_overrides(spec, profile, overrides, source=where)
            cid = cell_id(cfg)
            if cid in ids:
                raise SpecError(
                    f"{src}: cells[{i}]: {label!r} resolves to the same config as "
                    f"{ids[cid]!r} under profile {profile}; cells must differ",
                    field=f"cells[{i}]",
                )
            ids[cid] = label
            cells.append(
                Cell(label=label, overrides=overrides, config=cfg, cell_id=cid, flat=flatten(cfg))
            )
    return cells


def check_network_options(configs: Iterable[TrainConfig], *, source: str) -> None:
    """Check each config's ``network.options`` against its builder's keyword arguments.

    The same rule as ``cops.networks.build_network``, without building anything (some
    networks take seconds to construct): an unknown option fails ``validate`` instead of a
    trial. Option *values* are checked when the network is built, in the trial.
    """
    import inspect

    from cops.networks import NETWORKS

    seen: set[str] = set()
    for cfg in configs:
        name = cfg.network.name
        key = json.dumps([name, sorted(cfg.network.options)])
        if key in seen:
            continue
        seen.add(key)
        params = inspect.signature(NETWORKS[name]).parameters
        if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
            continue
        accepted = sorted(p for p in params if p != "size")
        unknown = sorted(set(cfg.network.options) - set(accepted))
        if unknown:
            raise SpecError(
                f"{source}: network.options.{unknown[0]}: network {name} has no option "
                f"{unknown[0]!r}; expected one of {accepted}",
                field=f"network.options.{unknown[0]}",
            )


def trial_hash(cfg: TrainConfig) -> str:
    """Hash of a trial's full config, seed included (``cops.config_hash`` tag)."""
    return config_hash(cfg)


def varying_keys(cells: Sequence[Cell]) -> list[str]:
    """The dotted config keys whose value differs between cells, in first-seen order."""
    if not cells:
        return []
    keys: list[str] = []
    for cell in cells:
        for key in cell.flat:
            if key not in keys:
                keys.append(key)
    out = []
    for key in keys:
        values = {json.dumps(c.flat.get(key), sort_keys=True, default=str) for c in cells}
        if len(values) > 1:
            out.append(key)
    return out
