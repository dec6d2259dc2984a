"""Optuna's and MLflow's INFO lines kept out of the commands' output, without importing them.

The commands report progress themselves, so "A new study created in RDB" and "Creating
initial MLflow database tables" are noise; their warnings still show. MLflow reads its level
from ``MLFLOW_LOGGING_LEVEL`` (a user's setting wins, and workers inherit it). Optuna sets its
own logger to INFO when first imported, so its level can only be set after that import; but
importing Optuna (and numpy with it) costs 0.15-0.45 s, which a command refused before any
work (no data, a bad option) must not pay. ``quiet_libraries`` therefore sets it now if
Optuna is loaded, and otherwise right after the import that loads it, whenever that comes.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import os
import sys
from collections.abc import Callable, Sequence
from types import ModuleType

__all__ = ["after_import", "quiet_libraries"]


def quiet_libraries() -> None:
    """WARNING for MLflow (unless ``MLFLOW_LOGGING_LEVEL`` is set) and Optuna, in this
    process; Optuna is not imported for it."""
    os.environ.setdefault("MLFLOW_LOGGING_LEVEL", "WARNING")
    after_import("optuna", _quiet_optuna)


def _quiet_optuna(optuna: ModuleType) -> None:
    optuna.logging.set_verbosity(optuna.logging.WARNING)


def after_import(name: str, then: Callable[[ModuleType], None]) -> None:
    """Call ``then(module)`` once the top-level module ``name`` is imported: now if it is,
    else just after the import that first loads it (once, however often this is called)."""
    module = sys.modules.get(name)
    if module is not None:
        then(module)
    elif not any(isinstance(f, _AfterImport) and f.name == name for f in sys.meta_path):
        sys.meta_path.insert(0, _AfterImport(name, then))


class _AfterImport(importlib.abc.MetaPathFinder):
    """Finds ``name`` as the finders after it would, and hands its loader to ``_Then``. It
    stays first in ``sys.meta_path`` until the module is imported (a ``find_spec`` that only
    asks whether the module exists imports nothing), then leaves it."""

    def __init__(self, name: str, then: Callable[[ModuleType], None]) -> None:
        self.name = name
        self.then = then

    def find_spec(
        self, fullname: str, path: Sequence[str] | None, target: ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        if fullname != self.name:
            return None
        for finder in sys.meta_path:
            find = getattr(finder, "find_spec", None)
            if finder is self or find is None:
                continue
            spec = find(fullname, path, target)
            if spec is not None:
                if spec.loader is not None:
                    spec.loader = _Then(spec.loader, self)
                return spec
        return None

    def imported(self, module: ModuleType) -> None:
        if self in sys.meta_path:
            sys.meta_path.remove(self)
        self.then(module)


class _Then(importlib.abc.Loader):
    """The module's own loader, then the hook's ``imported``; the module keeps its own
    loader."""

    def __init__(self, loader: importlib.abc.Loader, hook: _AfterImport) -> None:
        self.loader = loader
        self.hook = hook

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType | None:
        return self.loader.create_module(spec)

    def exec_module(self, module: ModuleType) -> None:
        module.__loader__ = self.loader
        if module.__spec__ is not None:
            module.__spec__.loader = self.loader
        self.loader.exec_module(module)
        self.hook.imported(module)
