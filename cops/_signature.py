"""What a network builder takes, read from its source without importing it.

A builder is addressed as an entry point addresses it, ``module:function``
(``cops.networks.nlspn:build_nlspn``, ``cops_tinyunet:build_tinyunet``). ``read_options``
finds the module's file with the import system's finders, parses it with ``ast`` and reads the
function's parameters, running none of it: checking a spec's ``network.options`` this way
costs about a millisecond per builder, where importing one costs torch's import (1-3 s, the
whole of a refused ``cops-sweep run``'s time before). docs/networks.md §13.

What reads statically: a name bound at its module's top level by a plain ``def`` (without a
decorator, which may change the signature), or by ``from X import name`` of one (followed, a
few hops, relative imports included). Anything else (a class, a ``functools.partial``, an
assignment, a method, a compiled module, a name bound under an ``if`` or a ``try``) reads as
None: the caller then imports the builder and asks ``inspect.signature`` (``live_options``).
Either way the rule is the one of ``BuilderOptions.unknown``.

This module is a leaf: it imports nothing of ``cops`` but ``cops.errors``.
"""

from __future__ import annotations

import ast
import functools
import importlib.machinery
import importlib.util
import inspect
import sys
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cops.errors import ConfigError

__all__ = ["BuilderOptions", "live_options", "read_options"]

#: Every builder takes ``size`` (``builder(*, size, **options)``): it is no option.
_SIZE = "size"
#: ``from X import name`` links followed before giving up (a package re-exporting a builder
#: from a submodule is one).
_MAX_HOPS = 4


@dataclass(frozen=True)
class BuilderOptions:
    """The options a network builder takes by keyword, ``size`` left out.

    Attributes:
        names: the keyword parameters, in the signature's order.
        any_name: the builder has ``**options``: every name is one it takes.
    """

    names: tuple[str, ...]
    any_name: bool = False

    def unknown(self, network: str, options: Iterable[str]) -> ConfigError | None:
        """The error for the first of ``options`` that network ``network`` does not take
        (sorted by name), or None."""
        if self.any_name:
            return None
        accepted = sorted(self.names)
        unknown = sorted(set(options) - set(accepted))
        if not unknown:
            return None
        return ConfigError(
            f"network {network} has no option {unknown[0]!r}; expected one of {accepted}",
            field=f"network.options.{unknown[0]}",
        )


def live_options(builder: Callable[..., Any]) -> BuilderOptions:
    """A builder's options from the builder itself (``inspect.signature``)."""
    params = inspect.signature(builder).parameters.values()
    keyword = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    return BuilderOptions(
        names=tuple(p.name for p in params if p.kind in keyword and p.name != _SIZE),
        any_name=any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params),
    )


@functools.cache
def read_options(address: str) -> BuilderOptions | None:
    """The options of the builder at ``module:function``, read from the module's source; None
    when the source does not say (see the module docstring). Imports nothing."""
    module, sep, name = address.strip().partition(":")
    if not sep or not module or not name.isidentifier():
        return None  # a dotted attribute (a method, an object's builder) is not read
    return _read(module.strip(), name, hops=_MAX_HOPS)


def _read(module: str, name: str, *, hops: int) -> BuilderOptions | None:
    path = _source(module)
    if path is None:
        return None
    try:
        tree = ast.parse(path.read_bytes(), filename=str(path))
    except (OSError, SyntaxError, ValueError):
        return None
    binding: ast.stmt | None = None
    for node in tree.body:  # the last top-level statement that binds the name wins
        if _binds(node, name):
            binding = node
    if isinstance(binding, ast.FunctionDef) and not binding.decorator_list:
        args = binding.args
        return BuilderOptions(
            names=tuple(a.arg for a in (*args.args, *args.kwonlyargs) if a.arg != _SIZE),
            any_name=args.kwarg is not None,
        )
    if isinstance(binding, ast.ImportFrom) and hops > 0:
        named = [a.name for a in binding.names if a.name != "*" and _bound_name(a) == name]
        package = module if path.name == "__init__.py" else module.rpartition(".")[0]
        target = _absolute(binding, package)
        if named and target is not None:
            return _read(target, named[-1], hops=hops - 1)
    return None


def _binds(node: ast.stmt, name: str) -> bool:
    """Whether the top-level statement ``node`` may bind ``name``: a ``def``, a class, an
    import (a star import may), or any name stored in it outside the functions and classes it
    holds (an assignment, an ``if`` or ``try`` that defines it)."""
    stack: list[ast.AST] = [node]
    while stack:
        sub = stack.pop()
        if isinstance(sub, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            if sub.name == name:
                return True
            continue  # its body binds its own names
        if isinstance(sub, ast.Import | ast.ImportFrom):
            if any(a.name == "*" or _bound_name(a) == name for a in sub.names):
                return True
        elif isinstance(sub, ast.Name) and isinstance(sub.ctx, ast.Store) and sub.id == name:
            return True
        stack.extend(ast.iter_child_nodes(sub))
    return False


def _bound_name(alias: ast.alias) -> str:
    """The name an import binds: ``import a.b`` binds ``a``, ``from a import b as c`` ``c``."""
    return alias.asname or alias.name.split(".")[0]


def _absolute(node: ast.ImportFrom, package: str) -> str | None:
    """The module an ``ImportFrom`` in ``package`` names, relative levels resolved."""
    if not node.level:
        return node.module
    parts = package.split(".")
    if node.level - 1 >= len(parts):
        return None
    base = parts[: len(parts) - (node.level - 1)]
    return ".".join([*base, node.module] if node.module else base)


def _source(module: str) -> Path | None:
    """The ``.py`` file of ``module``, found the way ``import`` would find it, without
    importing it or its parent packages (``importlib.util.find_spec`` of a dotted name
    imports the parents: ``cops.networks``'s ``__init__`` would import torch)."""
    parts = module.split(".")
    if not all(p.isidentifier() for p in parts):
        return None
    spec: importlib.machinery.ModuleSpec | None = None
    for i in range(len(parts)):
        name = ".".join(parts[: i + 1])
        loaded = sys.modules.get(name)
        try:
            if loaded is not None:
                spec = getattr(loaded, "__spec__", None)
            elif i == 0:
                spec = importlib.util.find_spec(name)  # a top-level name: runs nothing
            else:
                assert spec is not None
                locations = spec.submodule_search_locations
                if not locations:
                    return None  # the parent is a module, not a package
                spec = importlib.machinery.PathFinder.find_spec(name, list(locations))
        except (ImportError, ValueError):
            return None
        if spec is None:
            return None
    assert spec is not None
    if not spec.has_location or not spec.origin or not spec.origin.endswith(".py"):
        return None
    path = Path(spec.origin)
    return path if path.is_file() else None
