"""What a researcher sees in MLflow's UI and optuna-dashboard, in a real browser.

Each test opens one view, asserts what it must show, and saves a screenshot (``screenshots``
fixture) for a person to look at.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import optuna
import requests
from mlflow.tracking import MlflowClient

from cops import schema
from tests.helpers.ui import Servers, Stores

TRAINING = f"?{schema.MLFLOW_UI_TRAINING_VIEW}"  # the query of every MLflow link cops writes


def _in_training_view(page: Any) -> None:
    """MLflow 3.18 opens in its GenAI view unless a link's query picks "Model training"."""
    page.get_by_text("Model registry", exact=True).first.wait_for()  # the training sidebar
    assert page.get_by_text("Evaluation runs", exact=True).count() == 0  # GenAI's sidebar


def _experiment(stores: Stores, name: str) -> tuple[str, list[Any], Any]:
    client = MlflowClient(stores.tracking_uri)
    exp = client.get_experiment_by_name(name)
    assert exp is not None
    runs = client.search_runs([exp.experiment_id])
    (parent,) = [r for r in runs if r.data.tags[schema.TAG_ROLE] == schema.ROLE_STUDY]
    return exp.experiment_id, [r for r in runs if r is not parent], parent


def test_the_run_table_lists_the_runs_by_name_with_metric_columns(
    page: Any, servers: Servers, ui_stores: Stores, screenshots: Path
) -> None:
    exp, children, parent = _experiment(ui_stores, ui_stores.grid)
    page.set_viewport_size({"width": 2200, "height": 900})  # room for the metric column
    page.goto(f"{servers.mlflow}/#/experiments/{exp}/runs{TRAINING}")
    _in_training_view(page)
    row = page.locator(".ag-row").filter(has_text=parent.info.run_name)
    row.locator("button").first.click()  # unfold the parent's child runs
    for child in children:
        page.get_by_text(child.info.run_name, exact=True).wait_for()
    page.get_by_role("button", name="Columns", exact=True).click()
    page.get_by_text("test/all/rmse", exact=True).click()  # show the objective as a column
    page.keyboard.press("Escape")
    header = page.locator('[role="columnheader"]').filter(has_text="test/all/rmse")
    header.first.wait_for()
    page.screenshot(path=screenshots / "mlflow-runs.png")


def test_a_trials_charts_draw_each_final_metric_once(
    page: Any, servers: Servers, ui_stores: Stores, screenshots: Path
) -> None:
    run_id = ui_stores.trained.run_id
    client = MlflowClient(ui_stores.tracking_uri)
    exp = client.get_run(run_id).info.experiment_id
    # What the chart view draws, as the UI's server hands it over: one point per final key.
    for key in ("test/all/rmse", "test/day/rmse", "val/rmse"):
        answer = requests.get(
            f"{servers.mlflow}/ajax-api/2.0/mlflow/metrics/get-history",
            params={"run_id": run_id, "metric_key": key},
            timeout=10,
        )
        points = answer.json()["metrics"]
        assert len(points) == len({p["step"] for p in points}) >= 1, (key, points)
        if key.startswith("test/"):
            assert len(points) == 1, (key, points)
    page.set_viewport_size({"width": 1600, "height": 1600})  # every test/all chart in view
    page.goto(f"{servers.mlflow}/#/experiments/{exp}/runs/{run_id}/model-metrics{TRAINING}")
    _in_training_view(page)
    page.get_by_text("test/all", exact=False).first.wait_for()
    page.locator(".js-plotly-plot").first.wait_for()
    bars = page.locator(".js-plotly-plot .barlayer .point")
    bars.nth(3).wait_for()  # the charts draw as their data arrives
    assert bars.count() >= 4  # test/all's four metrics: single values, drawn as bars
    # An image card lists every param under the run name by default, which hides the panel;
    # its Configure dialog switches that off (what the README tells users to do).
    card = page.locator("[data-testid='experiment-view-compare-runs-card']")
    card = card.filter(has_text="panel/day").first
    card.locator("[data-testid='experiment-view-compare-runs-card-menu']").click()
    page.get_by_role("menuitem", name="Configure").click()
    page.get_by_role("switch", name="Show run parameters").click()
    page.get_by_role("button", name="Save changes").click()
    panel = card.locator("img").first
    panel.wait_for()
    loaded = "img => img.complete && img.naturalWidth > 0"
    page.wait_for_function(loaded, arg=panel.element_handle())
    assert "seed=" not in card.inner_text()  # the params caption is gone
    page.screenshot(path=screenshots / "mlflow-child-charts.png", full_page=True)


def test_the_parents_artifacts_render_the_table(
    page: Any, servers: Servers, ui_stores: Stores, screenshots: Path
) -> None:
    exp, _, parent = _experiment(ui_stores, ui_stores.grid)
    # The runs folder was moved after the sweep: the run's artifacts are found where it is now.
    assert parent.info.artifact_uri.startswith((ui_stores.root / "mlartifacts").as_uri() + "/")
    run = f"{servers.mlflow}/#/experiments/{exp}/runs/{parent.info.run_id}"
    page.goto(f"{run}/artifacts/tables/tiny.md{TRAINING}")
    table = page.get_by_role("table").filter(has_text="n=30")  # the Markdown preview's grid
    table.first.wait_for()
    assert table.first.locator("strong").count() == 2  # the best of each column
    assert table.first.locator("em").count() == 2  # the second best, as MLflow renders it
    body = page.inner_text("body")
    assert "<u>" not in body and "test split" in body
    page.screenshot(path=screenshots / "mlflow-parent-table.png")


def test_the_dashboard_plots_the_grid_without_an_error(
    page: Any, servers: Servers, ui_stores: Stores, screenshots: Path
) -> None:
    study = optuna.load_study(study_name=ui_stores.grid, storage=ui_stores.storage_url)
    base = f"{servers.dashboard}/dashboard/studies/{study._study_id}"
    page.goto(base)
    page.get_by_text("Hyperparameter Importance").first.wait_for()
    page.get_by_text("loss.contrastive.n", exact=True).first.wait_for()  # importance drawn
    page.screenshot(path=screenshots / "dashboard-study.png", full_page=True)
    body = page.inner_text("body")
    assert "internal server error" not in body.lower() and "Objective 0" not in body
    assert "test/all/rmse" in body
    assert page.locator(".notistack-MuiContent-error, .SnackbarItem-variantError").count() == 0
    page.goto(f"{base}/note")
    page.get_by_text("MLflow parent run", exact=False).first.wait_for()
    assert "#/experiments/" in page.inner_text("body")  # a link into MLflow's UI...
    assert schema.MLFLOW_UI_TRAINING_VIEW in page.inner_text("body")  # ...in its training view
    assert page.get_by_role("table").filter(has_text="n=30").count() >= 1  # table and cells
    page.screenshot(path=screenshots / "dashboard-note.png", full_page=True)
    page.goto(f"{base}/analytics")
    page.get_by_text("Slice").first.wait_for()
    page.locator(".js-plotly-plot .scatterlayer .point").first.wait_for()
    assert page.locator(".js-plotly-plot .scatterlayer .point").count() >= 3
    page.screenshot(path=screenshots / "dashboard-analytics.png", full_page=True)
