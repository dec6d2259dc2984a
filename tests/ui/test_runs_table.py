"""The runs table ``cops-sweep ui`` links to, in a real browser: cops's saved view of the grid.

``cops-sweep ui`` (the ``ui`` fixture) saves each study's view and prints its link. Opened, the
link must show the trial runs alone, best first, with the varied axes and the objective as
columns no narrower than their headers and values, each row in its own colour, and the chart
view opening on the axes against the objective. Screenshots as in ``test_views``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from mlflow.tracking import MlflowClient

from cops import schema
from cops.sweep.runs_view import RUN_COLOR_TAG, runs_view_url
from tests.helpers.services import wait_for
from tests.helpers.ui import Servers, Stores

OBJECTIVE = "test/all/rmse"
#: The grid's varied axes (tests.helpers.specs.tiny_spec: L_base, then n=30 and n=40).
AXES = ("loss.contrastive.enabled", "loss.contrastive.n")


def _trials(stores: Stores) -> tuple[str, list[Any]]:
    client = MlflowClient(stores.tracking_uri)
    exp = client.get_experiment_by_name(stores.grid)
    assert exp is not None
    runs = client.search_runs([exp.experiment_id], f"tags.`{schema.TAG_ROLE}` = 'trial'")
    return str(exp.experiment_id), runs


def _printed_link(stores: Stores) -> str:
    """The runs-table link ``cops-sweep ui`` printed for the grid."""
    log = stores.root / "cops-sweep-ui.log"
    lead = f"runs table of {stores.grid}: "
    wait_for("the runs-table link", lambda: lead in log.read_text(), timeout=60)
    (line,) = [ln for ln in log.read_text().splitlines() if ln.startswith(lead)]
    return line.removeprefix(lead)


def _fits(page: Any, selector: str) -> bool:
    """Whether the text of every element matched fits its box (nothing cut off)."""
    return bool(
        page.eval_on_selector_all(
            selector, "els => els.length > 0 && els.every(e => e.scrollWidth <= e.clientWidth)"
        )
    )


def test_the_printed_link_opens_the_trials_with_the_axes_and_the_objective(
    page: Any, servers: Servers, ui_stores: Stores, screenshots: Path
) -> None:
    exp, runs = _trials(ui_stores)
    link = _printed_link(ui_stores)
    assert link == runs_view_url(servers.mlflow, exp)  # the documented form
    short = sorted({k for r in runs for k in r.data.params if k.startswith("axis.")})
    params = short or list(AXES)  # the short axis params when the runs carry them
    page.set_viewport_size({"width": 1800, "height": 900})
    page.goto(link)
    page.locator(".ag-row").nth(len(runs) - 1).wait_for()
    columns = page.eval_on_selector_all(
        ".ag-header-cell[col-id]", "els => els.map(e => e.getAttribute('col-id'))"
    )
    shown = [c for c in columns if c.startswith(("params.", "metrics."))]
    assert sorted(shown[:-1]) == sorted(f"params.`{p}`" for p in params), columns
    assert shown[-1] == f"metrics.`{OBJECTIVE}`", columns
    assert "attributes.`Models`" in columns
    # The trial runs alone (no study row), best first by the objective.
    # (A row is drawn in two parts, the pinned run name and the rest, both with its index.)
    best_first = sorted(runs, key=lambda r: r.data.metrics[OBJECTIVE])
    assert page.locator(".ag-center-cols-container .ag-row").count() == len(runs)
    assert ui_stores.grid not in page.locator(".ag-root").inner_text()
    for i, run in enumerate(best_first):
        text = " ".join(page.locator(f".ag-row[row-index='{i}']").all_inner_texts())
        assert run.info.run_name in text, (i, text)
        assert repr(run.data.metrics[OBJECTIVE]) in text, text  # the float in full
    # No header and no value is cut off: each column is as wide as what it holds.
    assert _fits(page, ".ag-header-cell[col-id^='params.'] [role='columnheader'] > div")
    assert _fits(page, ".ag-header-cell[col-id^='metrics.'] [role='columnheader'] > div")
    assert _fits(page, ".ag-cell[col-id^='metrics.'] .ag-cell-value")
    page.screenshot(path=screenshots / "mlflow-runs-view.png")


def test_each_row_of_the_table_has_its_own_colour(page: Any, ui_stores: Stores) -> None:
    page.goto(_printed_link(ui_stores))
    dots = page.locator("[data-testid='experiment-view-table-run-color']")
    dots.nth(2).wait_for()
    drawn = dots.evaluate_all("els => els.map(e => e.querySelector('input').value)")
    _, runs = _trials(ui_stores)
    colours = {r.data.tags[schema.TAG_LABEL]: r.data.tags[RUN_COLOR_TAG] for r in runs}
    assert len(set(colours.values())) == len(colours) == 3, colours
    assert sorted(drawn) == sorted(colours.values())  # what the table draws


def test_the_views_charts_open_on_the_axes_against_the_objective(
    page: Any, ui_stores: Stores, screenshots: Path
) -> None:
    page.set_viewport_size({"width": 1800, "height": 1200})
    page.goto(_printed_link(ui_stores))
    page.locator(".ag-row").first.wait_for()
    page.locator("label").filter(has=page.locator("input[value='CHART']")).first.click()
    first = page.get_by_text(f"by axis: {OBJECTIVE}", exact=False).first
    first.wait_for()
    card = page.locator("[data-testid='experiment-view-compare-runs-card']")
    card = card.filter(has_text="Parallel Coordinates").first
    card.locator("svg .dimension").nth(len(AXES)).wait_for()  # each axis, then the objective
    # The view's section comes before every generated one (test/all, ...), best/* included.
    sections = page.eval_on_selector_all(
        "[data-testid^='experiment-view-compare-runs-section-header'], h3, [role='heading']",
        "els => els.map(e => e.innerText)",
    )
    titles = [s for s in sections if "/" in s or s.startswith("by axis")]
    assert titles and titles[0].startswith(f"by axis: {OBJECTIVE}"), sections
    assert not any(t.startswith("best/") for t in titles), titles
    page.screenshot(path=screenshots / "mlflow-runs-view-charts.png")
