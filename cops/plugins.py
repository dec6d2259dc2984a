"""Networks from outside ``cops``: the ``cops.networks`` entry-point group, and networks
registered at run time (``cops.networks.register_network``).

A package of the user's own declares its networks in its ``pyproject.toml``::

    [project.entry-points."cops.networks"]
    tinyunet = "mypkg.nets:build_tinyunet"

and, once installed, ``network.name: tinyunet`` is a network like the built-in ones: the
configs, ``validate``, ``train``, ``run``, ``table``, ``eval`` and ``load_model`` take it. The
builder contract is the built-ins' own: ``builder(*, size, **options) -> DepthNetwork``.

This module is a leaf (it imports only the vocabulary, the errors and ``cops._signature``):
the configs validate a network's name through ``network_names``, which reads the installed
entry points' names and imports none of them, and ``unknown_option`` checks a network's
options against its builder's signature as its source states it, built-in or entry point
alike, importing neither (a builder whose source does not say is imported to ask it). A
builder is loaded on first use only (``plugin_builder``). Specs still name no code: only
names registered one of these two ways.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterable
from importlib.metadata import EntryPoint, entry_points
from typing import Any

from cops import schema
from cops._signature import BuilderOptions, live_options, read_options
from cops.errors import ConfigError

__all__ = [
    "GROUP",
    "add_network",
    "builder_options",
    "network_names",
    "plugin_builder",
    "unknown_network",
    "unknown_option",
]

#: The entry-point group a package's networks are declared in.
GROUP = "cops.networks"

_registered: dict[str, Callable[..., Any]] = {}


@functools.cache
def _entry_points() -> dict[str, EntryPoint]:
    return {ep.name: ep for ep in entry_points(group=GROUP)}


def network_names() -> tuple[str, ...]:
    """Every network a config may name: the built-ins, the installed entry points' and the
    ones registered in this process, sorted."""
    return tuple(sorted({*schema.NETWORK_NAMES, *_entry_points(), *_registered}))


def unknown_network(name: str) -> str:
    """The one line for a network name that nothing provides, with the two ways to add it."""
    return (
        f"unknown network {name!r}; expected one of {list(network_names())} (a network of "
        f"your own: install the package that declares it in the entry-point group {GROUP!r}, "
        "or call cops.networks.register_network in this process)"
    )


def add_network(name: str, builder: Callable[..., Any]) -> None:
    """Register ``builder`` under ``name`` in this process (``register_network``'s store)."""
    _registered[name] = builder


def plugin_builder(name: str) -> Callable[..., Any] | None:
    """The builder of a network registered at run time or declared by an entry point
    (loaded now, once), or None when neither knows ``name``."""
    if name in _registered:
        return _registered[name]
    ep = _entry_points().get(name)
    if ep is None:
        return None
    try:
        builder = ep.load()
    except Exception as exc:  # the user's package: any import error is theirs to fix
        raise ConfigError(
            f"network {name}: its entry point {ep.value!r} (group {GROUP}) does not load: "
            f"{type(exc).__name__}: {exc}",
            field="network.name",
        ) from None
    if not callable(builder):
        raise ConfigError(
            f"network {name}: its entry point {ep.value!r} is not a builder function",
            field="network.name",
        )
    _registered[name] = builder
    return builder


def builder_options(name: str) -> BuilderOptions:
    """The options network ``name``'s builder takes: a built-in's and an entry point's read
    from the source of the module its address names (``cops._signature``), importing nothing;
    a builder registered in this process, or one whose source does not say, asked itself.
    ``ConfigError`` naming the ways to add a network when nothing provides ``name``."""
    address = schema.NETWORK_BUILDERS.get(name)
    if address is None and name in _registered:
        return live_options(_registered[name])
    if address is None:
        ep = _entry_points().get(name)
        if ep is None:
            raise ConfigError(unknown_network(name), field="network.name")
        address = ep.value
    options = read_options(address)
    if options is not None:
        return options
    builder = plugin_builder(name)
    if builder is None:
        # A built-in without its sources (a compiled install): its trial's build_network
        # checks the options against the builder itself.
        return BuilderOptions(names=(), any_name=True)
    return live_options(builder)


def unknown_option(name: str, options: Iterable[str]) -> ConfigError | None:
    """The error for the first option that network ``name``'s builder does not take, or None.

    Only names are checked, from the builder's signature (``builder_options``), so
    ``cops-sweep validate`` and ``run`` refuse an unknown option before anything is built or
    imported (torch and the network's module stay unloaded).
    """
    return builder_options(name).unknown(name, options)
