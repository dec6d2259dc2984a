"""A network of one's own, from a package through the ``cops.networks`` entry point: the
example package tests/plugins/cops_tinyunet (docs/networks.md, "Adding a network"), laid out
as pip installs it (its sources on the path and a ``.dist-info`` holding the entry points its
pyproject declares), then validate, a 2-cell sweep against NLSPN, the table and load_model;
with the package gone, load_model fails in one line."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from cops import plugins
from cops.errors import ConfigError
from cops.networks import build_network, register_network
from cops.testing import check_network
from tests.helpers.plugins import PLUGIN, install_plugin
from tests.helpers.services import BIN
from tests.helpers.specs import fit_spec, write_spec


def _spec(root: Path) -> dict:
    """``fit_spec``'s tiny real fit, with two cells: the package's network against NLSPN."""
    spec = fit_spec(root)
    spec["name"] = "own_net"
    spec["base"]["overrides"].update(
        {"network.size": "tiny", "data.num_workers": 0, "trainer.max_epochs": 1}
    )
    spec["cells"] = [
        {"label": "TinyUNet", "overrides": {"network.name": "tinyunet"}},
        {"label": "NLSPN", "overrides": {"network.name": "nlspn"}},
    ]
    spec["table"] = {
        "caption": "A network of one's own against NLSPN.",
        "columns": [
            {
                "id": "net",
                "title": "Network",
                "key": "network.name",
                "values": {"tinyunet": "TinyUNet", "nlspn": "NLSPN"},
            }
        ],
        "metrics": ["rmse", "mae"],
    }
    return spec


def _cmd(env: dict[str, str], cwd: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        list(args), cwd=cwd, env=env, capture_output=True, text=True, timeout=600, check=False
    )


def test_a_network_from_an_installed_package_is_swept_tabled_and_loaded(tmp_path: Path) -> None:
    site = tmp_path / "site"
    install_plugin(site)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("COPS_", "MLFLOW_"))}
    env.update(
        PYTHONPATH=str(site),
        COPS_RUNS_DIR=str(tmp_path / "runs"),
        OMP_NUM_THREADS="1",
        MLFLOW_TRACKING_URI=f"sqlite:///{tmp_path / 'runs' / 'mlflow.db'}",
    )
    spec = write_spec(tmp_path / "own_net.yaml", _spec(tmp_path))
    cli = str(BIN / "cops-sweep")

    contract = _cmd(
        env,
        tmp_path,
        sys.executable,
        "-c",
        "from cops.testing import check_network; check_network('tinyunet'); print('contract kept')",
    )
    assert contract.returncode == 0 and "contract kept" in contract.stdout, contract.stderr

    valid = _cmd(env, tmp_path, cli, "validate", str(spec))
    assert valid.returncode == 0, valid.stderr
    bad = _cmd(env, tmp_path, cli, "validate", str(spec), "--set", "network.options.depth=3")
    assert bad.returncode == 2 and "network tinyunet has no option 'depth'" in bad.stderr, (
        bad.stderr
    )

    run = _cmd(env, tmp_path, cli, "run", str(spec), "--workers", "1")
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    assert "2/2 done" in run.stdout and "| TinyUNet" in run.stdout, run.stdout

    table = _cmd(env, tmp_path, cli, "table", str(spec))
    assert table.returncode == 0 and "TinyUNet" in table.stdout and "NLSPN" in table.stdout

    load = (
        "import cops, torch\n"
        "model, cfg = cops.load_model('models:/own_net-paper@cell-tinyunet')\n"
        "print(cfg.network.name, tuple(model(torch.zeros(1, 3, 32, 64), "
        "torch.zeros(1, 1, 32, 64)).shape))\n"
    )
    loaded = _cmd(env, tmp_path, sys.executable, "-c", load)
    assert loaded.returncode == 0, loaded.stderr[-3000:]
    assert loaded.stdout.split("\n")[-2] == "tinyunet (1, 1, 32, 64)", loaded.stdout

    # @best is the best row by its mean over seeds, and says which seed it holds.
    best = _cmd(
        env,
        tmp_path,
        sys.executable,
        "-c",
        "from mlflow import MlflowClient; v = MlflowClient().get_model_version_by_alias("
        "'own_net-paper', 'best'); print(v.description)",
    )
    assert best.returncode == 0, best.stderr[-2000:]
    assert best.stdout.startswith("@best: ") and "this version holds its best seed, 0" in (
        best.stdout
    ), best.stdout

    # The package uninstalled: a model that names its network fails in one line.
    shutil.rmtree(site)
    gone = _cmd(
        env,
        tmp_path,
        sys.executable,
        "-m",
        "cops.cli",
        "eval",
        "models:/own_net-paper@cell-tinyunet",
    )
    assert gone.returncode == 2 and "Traceback" not in gone.stderr, gone.stderr[-3000:]
    (line,) = [x for x in gone.stderr.splitlines() if x.startswith("error:")]
    assert "network 'tinyunet', which is not installed" in line and "'cops.networks'" in line


def test_a_network_registered_in_this_process(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.syspath_prepend(str(PLUGIN / "src"))
    monkeypatch.setattr(plugins, "_registered", {})  # this test's registrations end with it
    from cops_tinyunet import build_tinyunet

    register_network("tinyunet_here", build_tinyunet)
    check_network("tinyunet_here")
    net = build_network("tinyunet_here", size="tiny", max_depth=10.0)
    assert net.max_depth == 10.0
    with pytest.raises(ConfigError, match="has no option 'depth'"):
        build_network("tinyunet_here", size="tiny", depth=3)
    with pytest.raises(ConfigError, match="is a built-in one"):
        register_network("nlspn", build_tinyunet)
    with pytest.raises(ConfigError, match="unknown network 'nope'"):
        build_network("nope")
