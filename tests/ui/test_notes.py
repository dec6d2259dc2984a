"""The notes, as a researcher reads them in the browser with both UIs on ports other than their
defaults: every link in every note opens its run in MLflow's UI, and cops's importance of
each axis shows a number, never 0, for every axis the grid varies."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import optuna
from mlflow.tracking import MlflowClient
from optuna_dashboard import get_note

from cops import schema
from cops.sweep._optuna import grid_axes
from tests.helpers.ui import Servers, Stores

URL = re.compile(r"https?://[^\s)<>\]]+")
RUN = re.compile(r"/#/experiments/(\w+)/runs/(\w+)")


def _dashboard_notes(stores: Stores, servers: Servers) -> list[tuple[str, str, str]]:
    """(page of the dashboard that shows it, its text, what it is) for the note of every
    study in the storage and of each of its trials."""
    out = []
    for summary in optuna.get_all_study_summaries(stores.storage_url):
        study = optuna.load_study(study_name=summary.study_name, storage=stores.storage_url)
        page = f"{servers.dashboard}/dashboard/studies/{study._study_id}"
        out.append((f"{page}/note", get_note(study), f"study {study.study_name}"))
        for t in study.get_trials():
            text = get_note(optuna.Trial(study, t._trial_id))
            where = f"trial {t.number} of {study.study_name}"
            out.append((f"{page}/trials?numbers={t.number}", text, where))
    return out


def _mlflow_notes(stores: Stores) -> list[tuple[str, str]]:
    """(text, what it is) of every experiment's and run's description in the tracking store."""
    client = MlflowClient(stores.tracking_uri)
    out = []
    for exp in client.search_experiments():
        out.append((exp.tags.get(schema.MLFLOW_NOTE, ""), f"experiment {exp.name}"))
        for run in client.search_runs([exp.experiment_id]):
            out.append((run.data.tags.get(schema.MLFLOW_NOTE, ""), f"run {run.info.run_name}"))
    return out


def _opens_its_run(page: Any, url: str, stores: Stores) -> None:
    """Follow ``url`` and wait for MLflow's UI to show the run it names, by its name."""
    found = RUN.search(url)
    assert found is not None, url
    run = MlflowClient(stores.tracking_uri).get_run(found[2])
    assert run.info.experiment_id == found[1], url
    page.goto(url)
    page.get_by_text("Model registry", exact=True).first.wait_for()  # the training view
    page.get_by_text(run.info.run_name, exact=True).first.wait_for()  # the run's own page
    page.get_by_text("Overview", exact=True).first.wait_for()


def test_every_link_in_every_note_opens_its_run(
    page: Any, servers: Servers, ui_stores: Stores, screenshots: Path
) -> None:
    assert not servers.mlflow.endswith(f":{schema.MLFLOW_UI_PORT}")  # not the default port
    links: dict[str, str] = {}  # url -> the note it is in
    for where, text, what in _dashboard_notes(ui_stores, servers):
        urls = URL.findall(text)
        if not urls:
            continue
        page.goto(where)
        for url in urls:
            assert url.startswith(f"{servers.mlflow}/#/experiments/"), (what, url)
            # The note as the dashboard renders it holds the link, clickable.
            page.locator(f'a[href="{url}"]').first.wait_for()
            links.setdefault(url, what)
        if what.startswith("study ") and ui_stores.grid in what:
            page.screenshot(path=screenshots / "dashboard-note-links.png", full_page=True)
        elif what.startswith("trial 0 of") and ui_stores.grid in what:
            page.screenshot(path=screenshots / "dashboard-trial-note.png", full_page=True)
    for text, what in _mlflow_notes(ui_stores):
        for url in URL.findall(text):
            assert url.startswith(f"{servers.mlflow}/"), (what, url)
            links.setdefault(url, what)
    # The grid's study and its 3 trials, the trained trial's study and its trial, at least.
    assert len(links) >= 6, links
    for url in links:
        _opens_its_run(page, url, ui_stores)
        if "trial 0 of" in links[url] and ui_stores.grid in links[url]:
            page.screenshot(path=screenshots / "mlflow-run-from-a-trial-note.png")
        elif links[url].startswith("study ") and ui_stores.grid in links[url]:
            page.screenshot(path=screenshots / "mlflow-parent-from-the-study-note.png")


def test_cops_importance_shows_a_number_for_every_varied_axis(
    page: Any, servers: Servers, ui_stores: Stores, screenshots: Path
) -> None:
    from cops.sweep import Sweep
    from tests.helpers.specs import sweep_options

    grid = Sweep.load(
        ui_stores.root / "tiny.yaml", profile="synthetic", **sweep_options(ui_stores.root)
    )
    axes = list(grid_axes(grid))
    assert axes == ["loss.contrastive.enabled", "loss.contrastive.n"]
    study = optuna.load_study(study_name=ui_stores.grid, storage=ui_stores.storage_url)
    page.goto(f"{servers.dashboard}/dashboard/studies/{study._study_id}/note")
    heading = page.get_by_role("heading", name="Importance of each axis")
    heading.wait_for()
    _no_zero_for(page, axes)
    assert "PED-ANOVA" in page.inner_text("body")  # why not the dashboard's own panel
    heading.evaluate("e => e.scrollIntoView({block: 'start'})")  # the note scrolls inside
    page.screenshot(path=screenshots / "dashboard-note-importance.png")
    # The same on the parent run in MLflow's UI: its description, and importance/<axis>.
    client = MlflowClient(ui_stores.tracking_uri)
    exp = client.get_experiment_by_name(ui_stores.grid)
    assert exp is not None
    (parent,) = client.search_runs(
        [exp.experiment_id], f"tags.`{schema.TAG_ROLE}` = '{schema.ROLE_STUDY}'"
    )
    assert all(parent.data.metrics[f"importance/{a}"] > 0 for a in axes)
    run = f"{servers.mlflow}/#/experiments/{exp.experiment_id}/runs/{parent.info.run_id}"
    page.goto(f"{run}?{schema.MLFLOW_UI_TRAINING_VIEW}")
    page.get_by_text("Importance of each axis", exact=True).first.wait_for()
    page.get_by_text("Show more", exact=True).first.click()  # MLflow folds a long description
    _no_zero_for(page, axes)
    title = page.get_by_text("Importance of each axis", exact=True).first
    title.evaluate("e => e.scrollIntoView({block: 'start'})")  # the run's page scrolls inside
    page.screenshot(path=screenshots / "mlflow-parent-importance.png")


def _no_zero_for(page: Any, axes: list[str]) -> None:
    """The page's eta² table has a number above 0 for each of ``axes``."""
    table = page.get_by_role("table").filter(has_text="eta²").first
    table.wait_for()
    for axis in axes:
        row = table.get_by_role("row").filter(has_text=axis).first
        cells = row.get_by_role("cell").all_inner_texts()
        assert float(cells[1]) > 0, (axis, cells)  # a varied axis: never a 0
