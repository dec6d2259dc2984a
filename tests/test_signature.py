"""A network builder's options read from its source (``cops._signature``), and the checks of
``cops.plugins`` built on it: equal to ``inspect.signature`` for every built-in and for the
example package, importing nothing, and falling back to the builder itself where the source
does not say."""

from __future__ import annotations

import sys
from importlib.metadata import EntryPoint
from pathlib import Path

import pytest

from cops import plugins, schema
from cops._signature import BuilderOptions, live_options, read_options
from cops.errors import ConfigError
from cops.networks import NETWORKS
from tests.helpers.specs import ROOT

TINYUNET = ROOT / "tests" / "plugins" / "cops_tinyunet" / "src"

# Importing any module below fails the test that did it: reading a source must run none of it.
_TRAP = 'raise RuntimeError("imported")\n'


def _package(root: Path, name: str, files: dict[str, str]) -> Path:
    """A package ``name`` under ``root`` (``files``: relative path -> source)."""
    for rel, text in files.items():
        path = root / name / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


@pytest.fixture
def site(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A folder on ``sys.path``, its modules forgotten (and never imported) after the test."""
    monkeypatch.syspath_prepend(str(tmp_path))
    read_options.cache_clear()  # one address, another source in each test
    before = set(sys.modules)
    yield tmp_path
    read_options.cache_clear()
    for name in set(sys.modules) - before:
        if name.startswith("netpkg"):
            del sys.modules[name]


@pytest.mark.parametrize("name", schema.NETWORK_NAMES)
def test_every_built_in_reads_as_its_signature_says(name: str) -> None:
    assert (
        f"{NETWORKS[name].__module__}:{NETWORKS[name].__name__}" == (schema.NETWORK_BUILDERS[name])
    )
    static = read_options(schema.NETWORK_BUILDERS[name])
    assert static is not None and static == live_options(NETWORKS[name])
    assert static.names and "size" not in static.names and not static.any_name


def test_the_example_package_reads_as_its_signature_says(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.syspath_prepend(str(TINYUNET))
    static = read_options("cops_tinyunet:build_tinyunet")
    assert static == BuilderOptions(names=("max_depth",))
    from cops_tinyunet import build_tinyunet

    assert static == live_options(build_tinyunet)


def test_a_module_and_its_parent_packages_are_read_not_imported(site: Path) -> None:
    _package(
        site,
        "netpkg",
        {
            "__init__.py": _TRAP,
            "nets/__init__.py": _TRAP + "from .impl import build_a as build_b\n",
            "nets/impl.py": _TRAP
            + 'def build_a(*, size="paper", width=8, depth=2, **extra): ...\n',
        },
    )
    assert read_options("netpkg.nets.impl:build_a") == BuilderOptions(
        names=("width", "depth"), any_name=True
    )
    # A package re-exporting a builder from a submodule under another name: followed.
    assert read_options("netpkg.nets:build_b") == read_options("netpkg.nets.impl:build_a")
    assert not any(m.startswith("netpkg") for m in sys.modules)


_UNREAD = {
    "decorated": "import functools\n@functools.cache\ndef build(*, size, a=1): ...\n",
    "a class": "class build:\n    def __init__(self, *, size, a=1): ...\n",
    "a partial": "import functools\ndef _b(*, size, a=1): ...\nbuild = functools.partial(_b)\n",
    "rebound after": "def build(*, size, a=1): ...\nbuild = None\n",
    "under an if": "import os\nif os.name:\n    def build(*, size, a=1): ...\n",
    "a star import after": "def build(*, size, a=1): ...\nfrom os.path import *\n",
    "not defined": "def other(*, size): ...\n",
}


@pytest.mark.parametrize("why", _UNREAD)
def test_what_the_source_does_not_say_reads_as_none(site: Path, why: str) -> None:
    _package(site, "netpkg", {"__init__.py": "", "nets.py": _TRAP + _UNREAD[why]})
    assert read_options("netpkg.nets:build") is None
    assert "netpkg" not in sys.modules


def test_addresses_that_name_no_readable_function_read_as_none(site: Path) -> None:
    _package(site, "netpkg", {"__init__.py": "def build(*, size): ...\n"})
    assert read_options("netpkg:build") == BuilderOptions(names=())
    for address in ("netpkg", "netpkg:Net.build", "netpkg.absent:build", "no_such_pkg:build"):
        assert read_options(address) is None, address
    assert read_options("json.decoder.x:build") is None  # json.decoder is no package


def test_an_unknown_option_is_one_line_naming_the_field_and_the_valid_ones() -> None:
    options = BuilderOptions(names=("prop_time", "backbone"))
    error = options.unknown("nlspn", ["prop_time", "zeta", "depth"])
    assert isinstance(error, ConfigError) and error.field == "network.options.depth"
    assert error.detail == "network nlspn has no option 'depth'; expected one of " + str(
        ["backbone", "prop_time"]
    )
    assert options.unknown("nlspn", ["backbone"]) is None
    assert BuilderOptions(names=(), any_name=True).unknown("x", ["anything"]) is None


def _entry_points(monkeypatch: pytest.MonkeyPatch, **points: str) -> None:
    eps = {n: EntryPoint(name=n, value=v, group=plugins.GROUP) for n, v in points.items()}
    monkeypatch.setattr(plugins, "_entry_points", lambda: eps)


def test_an_entry_points_options_are_checked_without_importing_it(
    site: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    _package(site, "netpkg", {"__init__.py": _TRAP + "def build(*, size, width=8): ...\n"})
    _entry_points(monkeypatch, mine="netpkg:build")
    assert plugins.unknown_option("mine", ["width"]) is None
    error = plugins.unknown_option("mine", ["depth"])
    assert error is not None and "network mine has no option 'depth'" in error.detail
    assert "netpkg" not in sys.modules


def test_an_entry_point_the_source_does_not_describe_is_imported_to_ask_it(
    site: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    source = "import functools\ndef _b(*, size, width=8): ...\nbuild = functools.partial(_b)\n"
    _package(site, "netpkg", {"__init__.py": source})
    _entry_points(monkeypatch, mine="netpkg:build")
    monkeypatch.setattr(plugins, "_registered", {})
    assert plugins.builder_options("mine") == BuilderOptions(names=("width",))
    assert "netpkg" in sys.modules


def test_registered_and_unknown_networks(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(plugins, "_registered", {})
    _entry_points(monkeypatch)

    def build_here(*, size: str = "paper", gain: float = 1.0) -> None: ...

    plugins.add_network("here", build_here)
    assert plugins.builder_options("here") == BuilderOptions(names=("gain",))
    assert plugins.builder_options("nlspn") == read_options(schema.NETWORK_BUILDERS["nlspn"])
    with pytest.raises(ConfigError, match="unknown network 'nope'") as caught:
        plugins.unknown_option("nope", [])
    assert caught.value.field == "network.name"
