"""The Optuna objects of a sweep: its sampler, its pruner, and its study (created or loaded).

A grid's trials carry every param, so its sampler never samples (the cheapest one is used) and
nothing is pruned. A search gets the spec's sampler, seeded per trial (``reseeded_sampler``),
and the spec's pruner, with every option pinned (Optuna's defaults changed across versions).

**As optuna-dashboard shows a study.** The study is given its metric's name
(``set_metric_names``), its scalar facts as user attrs (``study_attrs``), and a note
(``optuna_dashboard.save_note``) with the spec, its cells and, once published, the table,
cops's importance of each axis and a link to the MLflow parent run (``study_note``). The
notes' links into MLflow's UI start with the base recorded in the study system attr
``cops:mlflow_ui``; ``relink_notes`` points them at another one (``cops-sweep ui`` does, at
the address it serves MLflow on). A grid trial records the sweep's varied axes
(``grid_axes``) as real Optuna params when their value space can grow without breaking the
study: numbers as an int or float range (Optuna accepts a later trial with a wider range), and
booleans as the choice ``(False, True)``, which cannot grow. Any other axis (a string, a
list) would be a categorical whose choices Optuna pins at its first trial, so that a spec that
later adds a value would fail every new trial; those become flat ``axis:<key>`` user attrs.
"""

from __future__ import annotations

import hashlib
import json
import re
import warnings
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

from cops import schema
from cops.errors import SpecError
from cops.sweep.storage import write_record

if TYPE_CHECKING:
    import optuna

    from cops.sweep.study import Sweep

__all__ = [
    "grid_axes",
    "make_pruner",
    "make_sampler",
    "open_study",
    "record_axes",
    "relink_notes",
    "study_attrs",
    "study_note",
    "write_note",
]


def make_sampler(sweep: Sweep, *, seed_offset: int = 0) -> optuna.samplers.BaseSampler:
    """The spec's sampler seeded with ``sampler.seed + seed_offset`` (a grid: RandomSampler)."""
    import optuna

    if not sweep.is_search:
        return optuna.samplers.RandomSampler(seed=0)
    assert sweep.spec.search is not None
    s = sweep.spec.search.sampler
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


def make_pruner(sweep: Sweep) -> optuna.pruners.BasePruner:
    """The spec's pruner (a grid, or ``pruner: none``: NopPruner)."""
    import optuna

    if not sweep.is_search:
        return optuna.pruners.NopPruner()
    assert sweep.spec.search is not None
    p = sweep.spec.search.pruner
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


def open_study(
    sweep: Sweep, storage: optuna.storages.BaseStorage, *, create: bool
) -> optuna.Study | None:
    """Create (``create=True``) or load the sweep's study; None when loading finds none.

    Creating checks that an existing study optimises in the spec's direction, and writes the
    study attrs (``study_attrs``) that changed.
    """
    import optuna

    if not create:
        try:
            return optuna.load_study(
                study_name=sweep.name,
                storage=storage,
                sampler=make_sampler(sweep),
                pruner=make_pruner(sweep),
            )
        except KeyError:
            return None
    try:
        study = optuna.create_study(
            study_name=sweep.name,
            storage=storage,
            direction=sweep.direction,
            sampler=make_sampler(sweep),
            pruner=make_pruner(sweep),
            load_if_exists=True,
        )
    except ValueError as exc:
        raise SpecError(f"study {sweep.name}: {exc}", source=sweep.source) from None
    have = study.direction.name.lower()
    if have != sweep.direction:
        raise SpecError(
            f"study {sweep.name} was created to {have}; the spec now says {sweep.direction} "
            "(use a new spec name)",
            source=sweep.source,
            field="objective.direction",
        )
    # Every attr is one write: only those that changed.
    have_attrs = study.user_attrs
    for key, value in study_attrs(sweep).items():
        if json.dumps(have_attrs.get(key), sort_keys=True) != json.dumps(value, sort_keys=True):
            study.set_user_attr(key, value)
    if study.metric_names != [sweep.spec.objective.metric]:
        with warnings.catch_warnings():  # experimental since Optuna 3.2, unchanged since
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            study.set_metric_names([sweep.spec.objective.metric])
    write_record(study, sweep.record())  # what a worker joining by name alone needs
    write_note(study, study_note(sweep))
    return study


def study_attrs(sweep: Sweep) -> dict[str, Any]:
    """The scalar facts a reader of the study needs without the spec file.

    The spec, its cells and the table are in the study's note (``study_note``): as attrs they
    were JSON lines that optuna-dashboard cuts at 1,024 characters.
    """
    spec = sweep.spec
    return {
        schema.STUDY_SPEC_NAME: spec.name,
        schema.STUDY_PROFILE: sweep.profile,
        schema.STUDY_SPEC_HASH: sweep.spec_hash,
        schema.STUDY_USER_OVERRIDES: sweep.user.to_json(),
        schema.STUDY_MODE: spec.mode,
        schema.STUDY_OBJECTIVE: spec.objective.metric,
        schema.STUDY_DIRECTION: sweep.direction,
        schema.STUDY_SEEDS: list(sweep.seeds),
        schema.STUDY_EXPECTED: sweep.expected(),
    }


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def grid_axes(sweep: Sweep) -> dict[str, optuna.distributions.BaseDistribution | None]:
    """The config keys whose resolved value differs between the grid's cells.

    Each maps to the Optuna distribution its values are recorded under as a real param, or
    None for an axis recorded as a flat ``axis:<key>`` user attr (see the module docstring).
    A ``null`` value (an unset option) is never a param: that trial lacks the param.
    """
    from optuna.distributions import (
        CategoricalDistribution,
        FloatDistribution,
        IntDistribution,
    )

    cells = sweep.resolved_cells()
    keys = sorted({k for c in cells for k in c.flat})
    out: dict[str, optuna.distributions.BaseDistribution | None] = {}
    for key in keys:
        values = [c.flat.get(key) for c in cells]
        if len({json.dumps(v, sort_keys=True) for v in values}) < 2:
            continue
        known = [v for v in values if v is not None]
        if known and all(isinstance(v, bool) for v in known):
            out[key] = CategoricalDistribution((False, True))
        elif known and all(_is_int(v) for v in known):
            out[key] = IntDistribution(min(known), max(known))
        elif known and all(_is_int(v) or isinstance(v, float) for v in known):
            out[key] = FloatDistribution(float(min(known)), float(max(known)))
        else:
            out[key] = None
    return out


def record_axes(sweep: Sweep, trial: optuna.Trial, flat: Mapping[str, Any]) -> None:
    """Record a claimed grid trial's values on the sweep's varied axes (``grid_axes``).

    ``flat`` is the trial's flattened resolved config. The params are written to the storage
    directly: ``suggest_*`` would sample the keys a cell does not override itself (a grid
    trial's ``fixed_params`` hold only its cell's own overrides).
    """
    storage, trial_id = trial.storage, trial._trial_id
    for key, dist in sweep.grid_axes.items():
        value = flat.get(key)
        if value is None:
            continue
        if dist is None:
            scalar = value if isinstance(value, (str, int, float)) else json.dumps(value)
            trial.set_user_attr(f"{schema.ATTR_AXIS_PREFIX}{key}", scalar)
            continue
        storage.set_trial_param(trial_id, key, dist.to_internal_repr(value), dist)


def write_note(study_or_trial: optuna.Study | optuna.Trial, body: str) -> bool:
    """``optuna_dashboard.save_note`` unless cops last wrote this same note; True when written.

    A study system attr (``cops:note_sha256``, ``cops:<trial id>:note_sha256`` for a trial)
    holds the SHA-256 of the note cops last wrote, so an unchanged note costs one read and
    not the import of optuna-dashboard (about 2 s: it loads scikit-learn for its importance
    plot), paid by every worker and command that opens the study. A note the user edited
    in the dashboard stays until cops's own text for it changes.
    """
    import optuna

    if isinstance(study_or_trial, optuna.Study):
        storage, study_id, trial_id = study_or_trial._storage, study_or_trial._study_id, None
    else:
        storage, study_id = study_or_trial.storage, study_or_trial.study._study_id
        trial_id = study_or_trial._trial_id
    key = _digest_key(trial_id)
    digest = _sha256(body)
    if storage.get_study_system_attrs(study_id).get(key) == digest:
        return False
    from optuna_dashboard import get_note, save_note

    written = get_note(study_or_trial) != body
    if written:
        save_note(study_or_trial, body)
    storage.set_study_system_attr(study_id, key, digest)
    return written


def _digest_key(trial_id: int | None) -> str:
    return "cops:note_sha256" if trial_id is None else f"cops:{trial_id}:note_sha256"


def _sha256(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


#: The study system attr holding the base URL of MLflow's UI that the notes link to.
LINK_BASE_ATTR = "cops:mlflow_ui"
#: A link into MLflow's UI as the notes write it: the base is what stands before ``/#/``.
_MLFLOW_LINK = re.compile(r"https?://[^\s()<>\[\]\"']+?(?=/#/experiments/)")
_TRIAL_DIGEST = re.compile(r"cops:(\d+):note_sha256")


def relink(text: str, base: str) -> str:
    """``text`` with the base of every link into MLflow's UI replaced by ``base``."""
    return _MLFLOW_LINK.sub(lambda _: base.rstrip("/"), text)


def relink_notes(study: optuna.Study, base: str) -> int:
    """Point the MLflow links of the notes cops wrote on ``study`` (its own and its trials')
    at ``base``; the number of notes rewritten.

    One read when the study's notes already link to ``base`` (``LINK_BASE_ATTR``). A note
    the user edited in the dashboard (its text is not the one cops last wrote) is left as
    it is. The notes of a study published before links had a recorded base are rewritten
    too: whatever base their links have is replaced.
    """
    import optuna

    storage, study_id = study._storage, study._study_id
    base = base.rstrip("/")
    attrs = storage.get_study_system_attrs(study_id)
    if attrs.get(LINK_BASE_ATTR) == base:
        return 0
    trial_ids: list[int | None] = [None] if _digest_key(None) in attrs else []
    trial_ids += sorted(int(m[1]) for k in attrs if (m := _TRIAL_DIGEST.fullmatch(k)))
    written = 0
    if trial_ids:
        from optuna_dashboard import get_note  # ~2 s of imports (scikit-learn): only on use
    for trial_id in trial_ids:
        target = study if trial_id is None else optuna.Trial(study, trial_id)
        text = get_note(target)
        if _sha256(text) != attrs[_digest_key(trial_id)]:
            continue  # edited by hand in the dashboard: the user's text stays
        written += write_note(target, relink(text, base))
    storage.set_study_system_attr(study_id, LINK_BASE_ATTR, base)
    return written


def _yaml(data: Any) -> str:
    import yaml

    return str(yaml.safe_dump(data, sort_keys=False, allow_unicode=True)).rstrip()


def overrides_text(overrides: Mapping[str, Any]) -> str:
    """Dotted overrides as the CLI takes them: ``loss.contrastive.n=60 optim.lr=0.001``."""
    return " ".join(
        f"{k}={json.dumps(v) if not isinstance(v, str) else v}" for k, v in overrides.items()
    )


def _grid_reading(
    sweep: Sweep, importance_markdown: str | None, trials: Sequence[tuple[int, str, Any, str]]
) -> list[str]:
    """The grid's sections of the study note: its axes and importance, how to read the
    dashboard's plots on a grid, and its cells with the trials of each."""
    axes = sweep.grid_axes
    params = [k for k, d in axes.items() if d is not None]
    flat = [k for k, d in axes.items() if d is None]
    lines = []
    if importance_markdown:
        lines += [
            "## Importance of each axis",
            "",
            "cops's own figure: a one-way ANOVA of the objective per axis, the seeds as "
            "replicates (docs/ui.md). The dashboard's *Hyperparameter Importance* panel "
            "misleads on a grid: it scores an axis by where the best tenth of the trials lie "
            "on it (PED-ANOVA), among the trials that set it, so with a few trials it judges "
            "by the single best one, and an axis the best trial leaves unset (`-`) scores 0 "
            "however much its values move the objective.",
            "",
            importance_markdown.strip(),
            "",
        ]
    lines += [
        "## How to read this study",
        "",
        "A grid is not an optimisation: the history plot's best-so-far line only shows the "
        "best cell met so far in enqueue order.",
        "",
        "Varied axes recorded as params (plots): "
        + (", ".join(f"`{k}`" for k in params) or "none")
        + ".",
    ]
    if flat:
        lines.append(
            f"Recorded as `{schema.ATTR_AXIS_PREFIX}<key>` user attrs (not plottable): "
            + ", ".join(f"`{k}`" for k in flat)
            + "."
        )
    lines += [
        "A cell that leaves an axis unset (null) has no param for it, and the plots drop it "
        "from that axis: *Parallel coordinates* leaves out every trial without a ticked axis; "
        "*Contour* interpolates a surface between the few cells there are (a boolean against "
        "a number included), so read only its points; *Slice* shades points by trial number, "
        "the first trials near white.",
        "",
        "The plots name a point by its trial number (hover over it) and its params, not by "
        "its cell: the **trials** column of the table below gives the trial numbers of each "
        "cell, and *Trials (List)* shows each trial's `label` among its user attributes.",
        "",
        "## Cells",
        "",
        "| label | cell | trials (seed) | overrides |",
        "| --- | --- | --- | --- |",
    ]
    by_cell: dict[str, list[str]] = {}
    for number, cell, seed, state in sorted(trials, key=lambda t: t[0]):
        mark = "" if state == "COMPLETE" else f", {state}"
        by_cell.setdefault(cell, []).append(f"{number} (s{seed}{mark})")
    for c in sweep.resolved_cells():
        numbers = ", ".join(by_cell.get(c.cell_id, [])) or "-"
        lines.append(f"| {c.label} | `{c.cell_id}` | {numbers} | `{overrides_text(c.overrides)}` |")
    lines.append("")
    return lines


def study_note(
    sweep: Sweep,
    *,
    table_markdown: str | None = None,
    mlflow_parent: str | None = None,
    importance_markdown: str | None = None,
    trials: Sequence[tuple[int, str, Any, str]] = (),
) -> str:
    """The study's note in optuna-dashboard (Markdown): what the sweep is and where it went.

    ``mlflow_parent`` is a link (or the id) of the study's MLflow parent run; the table, the
    link, cops's importance of each axis (``cops.sweep.importance``) and each cell's trials
    (``trials``: number, cell id, seed, state name) are added by ``publish_tables`` once the
    sweep has results.
    """
    spec = sweep.spec
    lines = [f"# {sweep.name}", ""]
    if spec.description:
        lines += [spec.description.strip(), ""]
    lines += [
        f"A {spec.mode} of {len(sweep.resolved_cells()) if not sweep.is_search else 'searched'} "
        f"cells x seeds {list(sweep.seeds)}; objective `{spec.objective.metric}` "
        f"({sweep.direction}).",
        "",
    ]
    if mlflow_parent:
        lines += [f"MLflow parent run (table, plots, the best trial): {mlflow_parent}", ""]
    if table_markdown:
        lines += ["## Table", "", table_markdown.strip(), ""]
    if not sweep.is_search:
        lines += _grid_reading(sweep, importance_markdown, trials)
    lines += [
        "## Attributes",
        "",
        f"`{schema.STUDY_HOST_PREFIX}<host>`: the process id of the first worker on that host; "
        "cops warns when a SQLite study is used from several hosts.",
        "",
        "## Spec",
        "",
        "```yaml",
        _yaml(spec.model_dump(mode="json", exclude_defaults=True)),
        "```",
    ]
    return "\n".join(lines) + "\n"
