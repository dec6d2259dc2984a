"""The package's layers: every import of ``cops`` points down, never up.

The map (lowest first)::

    0  errors, schema, _util,          names, errors and helpers; import nothing of cops
       _signature, plugins             (plugins: the names of other packages' networks;
                                       _signature: a builder's options, read from its source)
    1  config                          typed configs
    2  data, networks, losses,          the method
       metrics, viz
    3  train, inference,               fit(cfg); a trained network outside training;
       evaluate, predict, export       evaluating it, predicting with it, exporting it
    4  tables                          configs + schema only, never the sweep
    5  sweep                           the service
    6  cli                             the commands
    7  cops (the package itself)       the front: __version__, load_model

A module may import its own layer or a lower one, at module level, inside a function or under
``TYPE_CHECKING``. An import of ``cops`` inside a function is allowed only to defer a heavy
dependency, and says so in a ``# deferred: ...`` comment above it in the same function.
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
import typing
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.helpers.plugins import install_plugin
from tests.helpers.specs import tiny_spec, write_spec

PACKAGE = Path(__file__).resolve().parents[1] / "cops"

LAYERS: tuple[tuple[str, ...], ...] = (
    ("cops.errors", "cops.schema", "cops._util", "cops._signature", "cops.plugins"),
    ("cops.config",),
    ("cops.data", "cops.networks", "cops.losses", "cops.metrics", "cops.viz"),
    (
        "cops.train",
        "cops.inference",
        "cops.evaluate",
        "cops.predict",
        "cops.export",
        "cops.testing",
    ),
    ("cops.tables",),
    ("cops.sweep",),
    ("cops.cli",),
    # The package's front: ``cops.load_model``, over everything (it imports it only on use).
    ("cops",),
)


def layer_of(module: str) -> int:
    """The layer of a module: that of the longest prefix in ``LAYERS``."""
    best, layer = "", -1
    for i, prefixes in enumerate(LAYERS):
        for prefix in prefixes:
            hit = module == prefix or module.startswith(prefix + ".")
            if hit and len(prefix) > len(best):
                best, layer = prefix, i
    if layer < 0:
        raise AssertionError(f"{module} is on no layer; add it to LAYERS")
    return layer


@dataclass(frozen=True)
class Import:
    source: str  # importing module
    target: str  # imported module (or package of the imported name)
    line: int
    in_function: bool
    comment_above: str  # the "# deferred: ..." comment between its def and it, else ""


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(path: Path) -> list[Import]:
    text = path.read_text()
    lines = text.splitlines()
    tree = ast.parse(text)
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out: list[Import] = []

    def deferred(start: int, line: int) -> str:
        # A "# deferred: why" comment above the import, inside the same function.
        for text in reversed(lines[start : line - 1]):
            if text.strip().startswith("# deferred:"):
                return text.strip()
        return ""

    def visit(node: ast.AST, in_function: int) -> None:
        for child in ast.iter_child_nodes(node):
            targets: list[str] = []
            if isinstance(child, ast.Import):
                targets = [a.name for a in child.names]
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    parts = package.split(".")
                    parts = parts[: len(parts) - child.level + 1]
                    base = ".".join([*parts, base] if base else parts)
                # ``from cops import schema`` imports the module cops.schema, not the package.
                targets = [
                    f"{base}.{a.name}" if _is_module(f"{base}.{a.name}") else base
                    for a in child.names
                ]
            for target in targets:
                if target == "cops" or target.startswith("cops."):
                    why = deferred(in_function, child.lineno) if in_function else ""
                    out.append(Import(name, target, child.lineno, bool(in_function), why))
            inner = isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef)
            visit(child, child.lineno if inner and not in_function else in_function)

    visit(tree, 0)
    return out


def _is_module(name: str) -> bool:
    path = PACKAGE.parent / name.replace(".", "/")
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def all_imports() -> list[Import]:
    return [imp for path in sorted(PACKAGE.rglob("*.py")) for imp in imports_of(path)]


def upward(imports: list[Import]) -> list[str]:
    return [
        f"{i.source}:{i.line} imports {i.target} (layer {layer_of(i.target)} > "
        f"{layer_of(i.source)})"
        for i in imports
        if layer_of(i.target) > layer_of(i.source)
    ]


def undeferred(imports: list[Import]) -> list[str]:
    return [
        f"{i.source}:{i.line} imports {i.target} inside a function"
        for i in imports
        if i.in_function and not i.comment_above.startswith("# deferred:")
    ]


def test_every_cops_module_is_on_a_layer() -> None:
    for path in PACKAGE.rglob("*.py"):
        layer_of(module_name(path))


def test_no_import_points_up() -> None:
    assert upward(all_imports()) == []


def test_function_level_imports_of_cops_only_defer_heavy_dependencies() -> None:
    assert undeferred(all_imports()) == []


def test_the_leaf_layer_imports_nothing_of_cops_but_errors() -> None:
    for name in ("errors", "schema"):
        assert imports_of(PACKAGE / f"{name}.py") == [], name
    assert {i.target for i in imports_of(PACKAGE / "_util.py")} == {"cops.errors"}


def test_the_checker_catches_an_upward_and_an_undeferred_import(tmp_path: Path) -> None:
    """The checks above pass only if they can fail: feed them a bad module."""
    bad = [
        Import("cops.tables.x", "cops.sweep.study", 3, in_function=False, comment_above=""),
        Import("cops.config", "cops.networks", 9, in_function=True, comment_above=""),
        Import("cops.sweep.x", "cops.train", 5, in_function=True, comment_above="# deferred: t"),
    ]
    assert upward(bad) == [
        "cops.tables.x:3 imports cops.sweep.study (layer 5 > 4)",
        "cops.config:9 imports cops.networks (layer 2 > 1)",
    ]
    assert undeferred(bad[2:]) == []


_LIGHT = """
import sys
import {module}
heavy = sorted(m for m in {forbidden!r} if m in sys.modules)
print(",".join(heavy))
"""


@pytest.mark.parametrize(
    ("module", "forbidden"),
    [
        # Names and errors are for everyone: nothing heavy behind them.
        ("cops.schema", ("torch", "pydantic", "optuna", "cops.config")),
        ("cops.errors", ("torch", "pydantic", "optuna")),
        # A network's options are checked from its builder's source: nothing of the networks.
        ("cops.plugins", ("torch", "pydantic", "optuna", "cops.networks", "cops.config")),
        # A loss or a metric names the batch contract, not the loaders and the renderer.
        ("cops.losses", ("cv2", "cops.data.ms2", "cops.data.synth", "cops.data.registry")),
        ("cops.metrics", ("cv2", "cops.data.ms2", "cops.data.synth", "lightning")),
        # The tables and the service's front load no torch, Optuna or MLflow until used.
        ("cops.tables", ("torch", "optuna", "mlflow", "cops.sweep")),
        ("cops.sweep", ("torch", "optuna", "mlflow", "lightning")),
        # Using a trained model is not training: eval, predict, export and loading a model
        # leave Lightning (and the torchmetrics it imports, about 5 s) unloaded.
        ("cops.evaluate", ("lightning", "torchmetrics")),
        ("cops.predict", ("lightning", "torchmetrics")),
        ("cops.export", ("lightning", "torchmetrics")),
        ("cops.sweep.models", ("lightning", "torchmetrics")),
        # --help stays instant: no torch, no sweep service, no pydantic model built. The
        # sweep package's front is lazy, and its options (which the commands' shared flags
        # are built from) are a leaf: those two are all --help loads of it.
        (
            "cops.cli",
            (
                "torch",
                "optuna",
                "mlflow",
                "pydantic",
                "cops.config",
                "cops.sweep.study",
                "cops.sweep.cells",
                "cops.data.ms2",
                "cops._util",
            ),
        ),
        ("cops.sweep.options", ("torch", "optuna", "pydantic", "cops.config", "cops._util")),
    ],
)
def test_light_modules_stay_light(module: str, forbidden: tuple[str, ...]) -> None:
    code = _LIGHT.format(module=module, forbidden=forbidden)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"import {module} loaded {out.stdout.strip()}"


_REFUSAL = """
import atexit, sys
atexit.register(lambda: print("loaded:" + ",".join(m for m in {forbidden!r} if m in sys.modules)))
sys.argv = ["cops-sweep", *{args!r}]
from cops.cli import main
main()
"""

#: What a command refused before any work leaves unloaded: torch and Lightning (seconds),
#: Optuna (numpy with it), the network modules, the loaders, the user's network package.
_UNLOADED = (
    "torch",
    "lightning",
    "optuna",
    "cops.networks",
    "cops.data.registry",
    "cops_tinyunet",
)


def _refused(cwd: Path, *args: str, pythonpath: Path | None = None) -> tuple[list[str], str]:
    """``cops-sweep ARGS`` in a folder without data or stores: its error lines, and what
    of ``_UNLOADED`` it had imported when it exited 2."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("COPS_", "MLFLOW_"))}
    env["HOME"] = str(cwd)
    if pythonpath is not None:
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(pythonpath), env.get("PYTHONPATH")]))
    code = _REFUSAL.format(forbidden=_UNLOADED, args=args)
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=cwd, env=env, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 2, out.stderr[-2000:]
    errors = [line for line in out.stderr.splitlines() if line.startswith("error: ")]
    return errors, out.stdout.strip().splitlines()[-1].removeprefix("loaded:")


_BAD_OPTION = ("--set", "network.options.depth=3")


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        # The paper profile without its data (it took 4.9 s, of which 3.4 s importing torch).
        pytest.param(
            ("run", "ablation_contr.yaml"), "data.root: data/MS2 does not exist", id="no-data"
        ),
        pytest.param(
            ("run", "ablation_contr", "--data-root", "."), "has no train_list.txt", id="no-tree"
        ),
        pytest.param(
            ("validate", "ablation_contr", "--preflight"),
            "data.root: data/MS2 does not exist",
            id="validate-no-data",
        ),
        # An option the network's builder does not take, read from its source.
        pytest.param(
            ("run", "ablation_contr", *_BAD_OPTION),
            "network nlspn has no option 'depth'",
            id="bad-option",
        ),
        pytest.param(
            ("validate", "ablation_contr", *_BAD_OPTION),
            "network nlspn has no option 'depth'",
            id="validate-bad-option",
        ),
        pytest.param(("run", "no_such_spec"), "no such spec file", id="no-spec"),
        pytest.param(
            ("run", "ablation_contr", "--storage", "bogus://x"), "storage: 'bogus://x'", id="url"
        ),
        pytest.param(
            ("run", "ablation_contr", "--tracking-uri", "bogus://x"),
            "tracking-uri: 'bogus://x'",
            id="uri",
        ),
        pytest.param(
            ("worker", "ablation_contr", "--storage", "bogus://x"),
            "storage: 'bogus://x'",
            id="worker-url",
        ),
        pytest.param(("worker", "--study", "nope"), "no such database", id="worker-no-store"),
    ],
)
def test_a_refusal_before_any_work_imports_nothing_heavy(
    tmp_path: Path, args: tuple[str, ...], expected: str
) -> None:
    errors, loaded = _refused(tmp_path, *args)
    assert any(expected in line for line in errors), errors
    assert loaded == "", f"cops-sweep {' '.join(args)} loaded {loaded} to refuse"


def test_a_plugin_networks_options_are_refused_without_importing_it(tmp_path: Path) -> None:
    site = install_plugin(tmp_path / "site")
    spec = tiny_spec("own_net")
    spec["base"]["overrides"]["network.name"] = "tinyunet"
    path = write_spec(tmp_path / "own_net.yaml", spec)
    for command in ("validate", "run"):
        errors, loaded = _refused(tmp_path, command, str(path), *_BAD_OPTION, pythonpath=site)
        assert any(
            "network tinyunet has no option 'depth'; expected one of ['max_depth']" in e
            for e in errors
        ), errors
        assert loaded == "", f"cops-sweep {command} loaded {loaded} to refuse"


def test_the_vocabulary_matches_the_registries_and_configs() -> None:
    from cops import schema
    from cops.config import DataConfig, SynthSpec
    from cops.data.registry import DATASET_INFO, DATASETS
    from cops.networks import NETWORKS

    assert tuple(sorted(NETWORKS)) == schema.NETWORK_NAMES
    assert tuple(DATASETS) == schema.DATASETS
    for name, info in DATASET_INFO.items():
        assert tuple(c for _, c in info.test_splits) == schema.DATASET_CONDITIONS[name]
        assert info.test_split_names == schema.DATASET_TEST_SPLITS[name]
    fields = DataConfig.model_fields
    assert typing.get_args(fields["dataset"].annotation) == schema.DATASETS
    assert typing.get_args(fields["modality"].annotation) == schema.MODALITIES
    assert typing.get_args(SynthSpec.model_fields["preset"].annotation) == schema.DATASETS
