"""The sweep commands' shared options, declared once.

Every option a sweep takes (``cops.sweep.options.SweepOptions``) has one declaration here;
``sweep_command`` adds the ones a command names to its signature and hands the command one
``SweepArgs``: the spec (or the study), and a ``SweepOptions`` holding only what the user
gave, every other field at ``SweepOptions``'s own default. Adding a sweep option is one field
of ``SweepOptions`` (with its flag in the field's metadata).

A command can name its sweep by its spec (``SPEC``, a file or a shipped name), or by its
study (``--study NAME``, or ``COPS_STUDY``), which a worker joins with nothing else: the study
records the spec, profile and options it was enqueued with (``Sweep.from_study``).
"""

from __future__ import annotations

import functools
import inspect
import os
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from cops.cli._common import fail
from cops.cli._quiet import quiet_libraries

if TYPE_CHECKING:
    from cops.sweep import Sweep
    from cops.sweep.cells import UserOverrides
    from cops.sweep.options import SweepOptions

__all__ = ["SweepArgs", "sweep_command", "user_overrides"]

#: The two flags of ``SweepOptions.overrides``; every other shared option is declared once,
#: by its field's ``flag`` metadata in ``cops.sweep.options``.
_OVERRIDE_FLAGS: dict[str, tuple[Any, Any]] = {
    "data_root": (
        list[str] | None,
        typer.Option(
            "--data-root",
            envvar="COPS_DATA_ROOT",
            help="The dataset root for every cell (DIR), or per dataset (ms2=DIR, "
            "repeatable); made absolute. Part of the study's identity.",
            show_default=False,
        ),
    ),
    "sets": (
        list[str] | None,
        typer.Option(
            "--set",
            help="KEY=VALUE: a dotted override of the base config for every cell "
            "(--set trainer.max_epochs=1; repeatable). Part of the study's identity.",
            show_default=False,
        ),
    ),
}


@functools.cache
def _declared() -> dict[str, tuple[Any, Any]]:
    """Every shared option: name -> (type, typer.Option), from ``SweepOptions``'s fields."""
    import typing

    # deferred: cops.sweep.options imports the config models (pydantic).
    from cops.sweep.options import SweepOptions

    # ``overrides``'s type is imported for type checking only (the module stays a leaf); it
    # has no flag of its own, so a stand-in is enough to evaluate the annotations.
    hints = typing.get_type_hints(SweepOptions, localns={"UserOverrides": object})
    out: dict[str, tuple[Any, Any]] = {}
    for f in fields(SweepOptions):
        meta = dict(f.metadata)
        if "flag" not in meta:
            continue
        decls = [meta.pop("flag")] + ([meta.pop("short")] if meta.get("short") else [])
        meta.pop("short", None)
        meta["help"] = meta["help"].format(default=f.default)
        kind = hints[f.name]
        optional = kind if f.default is None else kind | None  # None: "not given"
        out[f.name] = (optional, typer.Option(*decls, show_default=False, **meta))
    return {**out, **_OVERRIDE_FLAGS}


#: The options that make a study's identity: with ``--study`` the study's record has them.
_IDENTITY = ("profile", "data_root", "sets")
_STUDY = typer.Option(
    "--study",
    envvar="COPS_STUDY",
    help="The study to join, by name (cops-sweep studies lists them): its record holds the "
    "spec, profile and options, so no spec file is needed.",
    show_default=False,
)


@dataclass(frozen=True)
class SweepArgs:
    """What a sweep command was given: its spec or study, and the options the user set."""

    spec: Path | None
    study: str | None
    options: SweepOptions
    given: frozenset[str]

    def load(self, *, unfinished: bool = True) -> Sweep:
        """The sweep: from the spec (checked against ``--study`` when both are given), else
        from the study's record (``--study``, else the storage's only unfinished study, or
        with ``unfinished=False`` its only study)."""
        # deferred: the sweep service's models and SQL helpers (~150 ms) stay out of --help.
        from cops.sweep import Sweep

        quiet_libraries()  # Optuna's INFO lines, once it is imported (not for this)
        if self.spec is not None:
            sweep = Sweep.load(self.spec, options=self.options)
            if self.study is not None and self.study != sweep.name:
                fail(
                    f"--study: {self.study} is not the study of {self.spec} with these "
                    f"options ({sweep.name}); give one of the two"
                )
            return sweep
        clash = [_flag(n) for n in _IDENTITY if n in self.given]
        if clash:
            fail(
                f"{clash[0]}: a study records its profile, --set and --data-root; "
                "with --study (or no spec) give none"
            )
        opts = self.options
        name = self.study or self._pick(unfinished=unfinished)
        sweep = Sweep.from_study(
            name, storage=opts.storage, tracking_uri=opts.tracking_uri, runs_dir=opts.runs_dir
        )
        local = {
            n: getattr(opts, n)
            for n in ("heartbeat_interval", "grace_period", "max_retry", "objective")
            if n in self.given
        }
        return sweep.with_options(**local) if local else sweep

    def _pick(self, *, unfinished: bool) -> str:
        """The storage's only unfinished study (or only study); several: listed, exit 2."""
        # deferred: as in load.
        from cops._util import mask_url
        from cops.sweep import list_studies
        from cops.sweep.storage import default_runs_dir, default_storage_url

        url = self.options.storage or default_storage_url(
            self.options.runs_dir or default_runs_dir()
        )
        found = [s for s in list_studies(url) if s.recorded]
        what = "unfinished study" if unfinished else "study"
        whats = "unfinished studies" if unfinished else "studies"
        pool = [s for s in found if s.unfinished] if unfinished else found
        if len(pool) == 1:
            return pool[0].name
        if not pool:
            fail(
                f"no {what} in {mask_url(url)} to join: give a SPEC or --study NAME "
                "(cops-sweep studies lists them)"
            )
        typer.echo(
            f"error: {len(pool)} {whats} in {mask_url(url)}; pick one with --study:", err=True
        )
        for s in pool:
            counts = ", ".join(f"{k.lower()} {v}" for k, v in s.counts.items() if v)
            typer.echo(f"  {s.name}  ({counts or 'no trials'})", err=True)
        raise typer.Exit(2)


def _flag(name: str) -> str:
    info = _declared()[name][1]
    return str(info.default)  # typer keeps the first declaration in ``default``


def user_overrides(data_root: list[str] | None, sets: list[str] | None) -> UserOverrides:
    """``--data-root`` (DIR, or DATASET=DIR) and ``--set KEY=VALUE`` as ``UserOverrides``.

    Roots are made absolute: a study's identity must not depend on the working directory.
    """
    # deferred: as in SweepArgs.load (pydantic models).
    from cops import schema
    from cops.config import parse_override
    from cops.sweep.cells import UserOverrides

    roots: dict[str, str] = {}
    for text in data_root or []:
        if not text.strip():  # COPS_DATA_ROOT= (empty) means none
            continue
        name, sep, rest = text.partition("=")
        dataset, path = (name, rest) if sep and name in schema.DATASETS else ("", text)
        if not path:
            fail(f"--data-root: expected DIR or DATASET=DIR, got {text!r}")
        if dataset in roots:
            fail(f"--data-root: {dataset or 'the data root'} is given twice")
        roots[dataset] = os.path.abspath(os.path.expanduser(path))
    values: dict[str, object] = {}
    for text in sets or []:
        key, value = parse_override(text)
        if key in values:
            fail(f"--set: {key} is given twice")
        if key == "data.root":
            fail("--set: data.root is set with --data-root (DIR, or DATASET=DIR)")
        values[key] = value
    return UserOverrides(set=values, data_roots=roots)


def _parameter(name: str) -> inspect.Parameter:
    kind, info = _declared()[name]
    return inspect.Parameter(
        name, inspect.Parameter.KEYWORD_ONLY, default=None, annotation=Annotated[kind, info]
    )


def sweep_command(
    *names: str, spec: str = "optional", study: bool = True
) -> Callable[[Callable[..., None]], Callable[..., None]]:
    """Give a command the shared options ``names`` (``SweepOptions`` fields, ``data_root``
    and ``sets``), the SPEC argument
    (``spec``: ``required``, ``optional`` or ``none``) and ``--study``. The command takes
    ``args: SweepArgs`` first, then its own parameters."""

    def wrap(command: Callable[..., None]) -> Callable[..., None]:
        own = list(inspect.signature(command, eval_str=True).parameters.values())[1:]
        extra: list[inspect.Parameter] = []
        if spec != "none":
            spec_type: Any = Path if spec == "required" else Path | None
            arg = typer.Argument(
                help="A sweep spec: a file, or a name (ablation_contr) from ./sweeps or the "
                "shipped specs (cops-sweep specs lists them)"
                + ("." if spec == "required" else "; or none, with --study NAME."),
                show_default=False,
            )
            extra.append(
                inspect.Parameter(
                    "spec",
                    inspect.Parameter.POSITIONAL_OR_KEYWORD,
                    default=inspect.Parameter.empty if spec == "required" else None,
                    annotation=Annotated[spec_type, arg],
                )
            )
        params = [p.replace(kind=inspect.Parameter.KEYWORD_ONLY) for p in own]
        if study:
            params.append(
                inspect.Parameter(
                    "study",
                    inspect.Parameter.KEYWORD_ONLY,
                    default=None,
                    annotation=Annotated[str | None, _STUDY],
                )
            )
        params += [_parameter(n) for n in names]

        @functools.wraps(command)
        def run(**kwargs: Any) -> None:
            shared = {n: kwargs.pop(n) for n in names}
            args = _args(kwargs.pop("spec", None), kwargs.pop("study", None), shared)
            command(args, **kwargs)

        run.__signature__ = inspect.Signature(extra + params)  # type: ignore[attr-defined]
        run.__annotations__ = {p.name: p.annotation for p in extra + params}
        del run.__wrapped__  # typer must read the signature above, not the command's
        return run

    return wrap


def _args(spec: Path | None, study: str | None, shared: dict[str, Any]) -> SweepArgs:
    # deferred: the config models (pydantic) stay out of --help.
    from cops.sweep.options import SweepOptions

    given = {n for n, v in shared.items() if v is not None and v != []}
    data_root, sets = shared.pop("data_root", None), shared.pop("sets", None)
    values = {n: v for n, v in shared.items() if v is not None}
    if data_root or sets:
        values["overrides"] = user_overrides(data_root, sets)
    objective = values.get("objective")
    if objective is not None:
        # deferred: as above.
        from cops.sweep.objectives import OBJECTIVES

        if objective not in OBJECTIVES:
            fail(
                f"--objective: unknown objective {objective!r}; expected one of "
                f"{sorted(OBJECTIVES)}"
            )
    return SweepArgs(spec=spec, study=study, options=SweepOptions(**values), given=frozenset(given))
