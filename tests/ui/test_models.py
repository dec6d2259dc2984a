"""The registered models in MLflow's UI, in a real browser: the experiment's Models tab, the
runs table's Models column, the registry list with ``@best`` first.

The session's trained trial (its real checkpoint and test metrics, in the moved stores that
``cops-sweep ui`` serves) is registered as a finished sweep registers it (``register_best``);
each test opens one view, asserts what it must show and saves a screenshot.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from mlflow.tracking import MlflowClient

from cops.sweep import Sweep
from cops.sweep.models import Registered, alias_for, register_best, registry_name
from tests.helpers.specs import sweep_options
from tests.helpers.ui import Servers, Stores

TRAINING = "workflowType=machine_learning"


@pytest.fixture(scope="session")
def registered(ui_stores: Stores) -> tuple[Sweep, Registered]:
    """The trained trial's study, registered in the served stores: its one row."""
    sweep = Sweep.load(ui_stores.trained.root / "fit.yaml", **sweep_options(ui_stores.root))
    (row,) = register_best(sweep)
    return sweep, row


def _row_text(page: Any, inside: Any) -> str:
    """The text of the table row holding ``inside``: its pinned and scrolled parts (each an
    element with the row's index)."""
    index = inside.locator("xpath=ancestor::*[@row-index][1]").get_attribute("row-index")
    return " | ".join(page.locator(f".ag-row[row-index='{index}']").all_inner_texts())


def _close(dialog: Any) -> None:
    """Close ``dialog`` if it opens within a few seconds."""
    from playwright.sync_api import TimeoutError as Timeout

    try:
        dialog.wait_for(timeout=5_000)
    except Timeout:
        return
    dialog.get_by_role("button", name="Close").first.click()
    dialog.wait_for(state="hidden")
    dialog.page.locator("[class*='modal-mask']").first.wait_for(state="detached")  # faded


def _experiment_id(stores: Stores, name: str) -> str:
    exp = MlflowClient(stores.tracking_uri).get_experiment_by_name(name)
    assert exp is not None
    return str(exp.experiment_id)


def test_the_experiments_models_tab_lists_the_logged_model_and_its_registry_versions(
    page: Any,
    servers: Servers,
    ui_stores: Stores,
    registered: tuple[Sweep, Registered],
    screenshots: Path,
) -> None:
    sweep, row = registered
    exp = _experiment_id(ui_stores, sweep.name)
    page.set_viewport_size({"width": 2200, "height": 900})  # room for "Registered models"
    page.goto(f"{servers.mlflow}/#/experiments/{exp}/models?{TRAINING}")
    model = page.get_by_role("link", name=f"{row.label} s0", exact=True)
    model.first.wait_for()  # the logged model, by its row's label and seed
    page.get_by_role("link", name=registry_name(sweep.name)).first.wait_for()  # its versions
    text = _row_text(page, model.first)
    assert "Ready" in text and f"{row.label} s0 #0" in text  # its source run, by name
    assert registry_name(sweep.name) in text and f"v{row.version}" in text, text
    page.screenshot(path=screenshots / "mlflow-models-tab.png")
    # The logged model's page: the trial's test metrics are the model's.
    model.first.click()
    page.get_by_text("test/all/rmse", exact=True).first.wait_for()
    page.screenshot(path=screenshots / "mlflow-logged-model.png", full_page=True)


def test_the_runs_models_column_links_the_trial_to_its_registered_model(
    page: Any,
    servers: Servers,
    ui_stores: Stores,
    registered: tuple[Sweep, Registered],
    screenshots: Path,
) -> None:
    sweep, row = registered
    exp = _experiment_id(ui_stores, sweep.name)
    page.set_viewport_size({"width": 2200, "height": 900})  # room for the Models column
    page.goto(f"{servers.mlflow}/#/experiments/{exp}/runs?{TRAINING}")
    parent = page.locator(".ag-row").filter(has_text=sweep.name)
    parent.locator("button").first.click()  # unfold the study's trial runs
    trial = page.get_by_role("link", name=f"{row.label} s0 #0", exact=True)
    page.get_by_role("link", name=registry_name(sweep.name)).first.wait_for()  # Models column
    text = _row_text(page, trial.first)
    assert registry_name(sweep.name) in text and f"v{row.version}" in text, text
    page.screenshot(path=screenshots / "mlflow-runs-models-column.png")


def test_the_registry_list_shows_best_first(
    page: Any,
    servers: Servers,
    registered: tuple[Sweep, Registered],
    screenshots: Path,
) -> None:
    sweep, row = registered
    name = registry_name(sweep.name)
    page.goto(f"{servers.mlflow}/#/models?{TRAINING}")
    notice = page.get_by_role("dialog").filter(has_text="new Model Registry UI")
    line = page.locator("tr, [role='row']").filter(has=page.get_by_role("link", name=name))
    line.first.wait_for()
    _close(notice)  # MLflow's one-time notice about its new registry UI
    cell = line.first.inner_text()
    # MLflow shows one alias per model, the rest behind "+N": @best's, on its newest version.
    assert "best" in cell and f"Version {row.best_version}" in cell, cell
    assert alias_for(row.label) not in cell, cell
    page.screenshot(path=screenshots / "mlflow-registry.png")
    # @best's version page: its source model is the trial's logged model.
    page.goto(f"{servers.mlflow}/#/models/{name}/versions/{row.best_version}?{TRAINING}")
    page.get_by_text("Source Model", exact=True).first.wait_for()
    page.get_by_text("cops.objective", exact=False).first.wait_for()  # the version's tags
    page.screenshot(path=screenshots / "mlflow-best-version.png", full_page=True)
