"""The UIs over a small finished sweep: ``mlflow ui`` and ``optuna-dashboard`` on loopback
ports, and Debian's Chromium driven headless through Playwright's Python package.

The stores are a copy of the session's trained trial (``tests.helpers.trained``: real
per-epoch metrics, a checkpoint, panels) plus a 3-cell grid run with the ``trivial`` objective
and published (a table, plots, a best trial, params for the dashboard to plot), then moved
to another folder and opened with ``cops-sweep ui``, as a user who moved ``cops-runs/`` would
(the grid's artifacts move with it; the trained trial's stay where it was). No browser is
downloaded: Playwright launches ``/usr/bin/chromium`` (``apt-get install chromium``); without
it, or without Playwright, the tests skip, and fail under ``COPS_REQUIRE_SERVICES=1`` (CI).
Screenshots land in ``$COPS_UI_SCREENSHOTS`` (default: ``ui-screenshots/`` in pytest's
base temp folder).
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.helpers.services import free_port, unavailable
from tests.helpers.specs import sweep_options, tiny_spec, write_spec
from tests.helpers.trained import TrainedTrial
from tests.helpers.ui import Servers, Stores, copy_sqlite, start, wait_healthy

CHROMIUM = Path(os.environ.get("COPS_CHROMIUM", "/usr/bin/chromium"))
BIN = Path(sys.executable).parent
TABLE = {"caption": "tiny", "metrics": ["rmse", "mae"], "baseline": {"loss.contrastive.n": 30}}


@pytest.fixture(scope="session")
def ui(
    trial: TrainedTrial, browser: Any, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[tuple[Stores, Servers]]:
    """The stores, moved to another folder after the sweep, with ``cops-sweep ui`` serving
    ``mlflow ui`` and ``optuna-dashboard`` over them on free loopback ports. (``browser``
    first: without Chromium nothing is built.)"""
    from cops.sweep import Sweep, run_sweep, run_worker, trivial_objective
    from cops.sweep.publish import annotate_study, publish_tables

    staging = tmp_path_factory.mktemp("ui-before-move")
    for name in ("mlflow.db", "optuna.db"):  # migrated stores: a fresh MLflow one takes ~20 s
        copy_sqlite(trial.root / name, staging / name)
    fitted = Sweep.load(trial.root / "fit.yaml", **sweep_options(staging))  # its own spec
    annotate_study(fitted)  # its run name and description, as publishing writes them
    grid = Sweep.load(
        write_spec(staging / "tiny.yaml", tiny_spec(cells=3, table=TABLE)),
        profile="synthetic",
        **sweep_options(staging),
    )
    run_sweep(grid, workers=0)
    run_worker(grid, objective=trivial_objective, poll_interval=0.2)
    publish_tables(grid)
    # The runs folder is moved before the UIs open it: its artifact views must follow it.
    root = tmp_path_factory.getbasetemp() / "ui-moved" / "cops-runs"
    root.parent.mkdir()
    os.rename(staging, root)
    options = sweep_options(root)
    m_port, d_port = free_port(), free_port()
    servers = Servers(f"http://127.0.0.1:{m_port}", f"http://127.0.0.1:{d_port}")
    args = [str(BIN / "cops-sweep"), "ui", "--runs-dir", str(root)]
    args += ["--storage", options["storage"], "--tracking-uri", options["tracking_uri"]]
    args += ["--mlflow-port", str(m_port), "--dashboard-port", str(d_port)]
    proc = start(args, root / "cops-sweep-ui.log")
    try:
        wait_healthy(proc, f"{servers.mlflow}/health", root / "cops-sweep-ui.log")
        wait_healthy(proc, f"{servers.dashboard}/api/meta", root / "cops-sweep-ui.log")
        stores = Stores(root, options["tracking_uri"], options["storage"], grid.name, trial)
        yield stores, servers
    finally:
        proc.terminate()  # cops-sweep ui stops both servers on SIGTERM
        try:
            proc.wait(timeout=40)
        except subprocess.TimeoutExpired:
            proc.kill()
        assert proc.returncode == 0, (root / "cops-sweep-ui.log").read_text()


@pytest.fixture(scope="session")
def ui_stores(ui: tuple[Stores, Servers]) -> Stores:
    return ui[0]


@pytest.fixture(scope="session")
def servers(ui: tuple[Stores, Servers]) -> Servers:
    return ui[1]


@pytest.fixture(scope="session")
def browser() -> Iterator[Any]:
    """Headless Chromium from Debian's package (``/usr/bin/chromium``), never a download."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        unavailable("playwright is not installed (pip install playwright)")
    if not CHROMIUM.exists():
        unavailable(f"{CHROMIUM} is missing (apt-get install -y chromium)")
    with sync_playwright() as p:
        launched = p.chromium.launch(
            executable_path=str(CHROMIUM), headless=True, args=["--no-sandbox"]
        )
        try:
            yield launched
        finally:
            launched.close()


@pytest.fixture
def page(browser: Any) -> Iterator[Any]:
    context = browser.new_context(viewport={"width": 1600, "height": 1000})
    context.set_default_timeout(30_000)
    tab = context.new_page()
    try:
        yield tab
    finally:
        context.close()


@pytest.fixture(scope="session")
def screenshots(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = Path(
        os.environ.get("COPS_UI_SCREENSHOTS", tmp_path_factory.getbasetemp() / "ui-screenshots")
    )
    folder.mkdir(parents=True, exist_ok=True)
    return folder
