"""``reconcile`` on each kind of disagreement between MLflow and Optuna, made on purpose after
a real sweep: a finished trial whose run still shows RUNNING (the tracking server was down
as it ended),
a run no trial records (a create whose reply was lost), and a run of a trial that is not in
the study at all."""

from __future__ import annotations

import pytest
from mlflow.tracking import MlflowClient

from cops import schema
from cops.sweep import run_sweep, run_worker, trivial_objective
from cops.sweep.reconcile import reconcile
from cops.sweep.tracking import Tracker
from tests.helpers.services import Topology
from tests.helpers.specs import tiny_spec, write_spec

pytestmark = pytest.mark.services


def test_reconcile_completes_lost_ends_and_kills_orphans(topology: Topology) -> None:
    path = write_spec(topology.root / "rec.yaml", tiny_spec("rec", cells=2))
    sweep = topology.sweep(path, profile="synthetic")
    run_sweep(sweep, workers=0)
    assert {o.state for o in run_worker(sweep, objective=trivial_objective).outcomes} == {
        "COMPLETE"
    }
    first_pass = reconcile(sweep)  # in agreement but for the parent run, still RUNNING
    assert first_pass.parent_finished and first_pass.changed == 1, first_pass
    study = sweep.study()
    assert study is not None
    first, second = study.get_trials()
    tracker = Tracker(sweep.tracking_uri, study=sweep.name, profile=sweep.profile)
    tracker.ensure_study()

    def trial_run(number: int) -> str:
        return tracker.start_trial(
            run_name=f"#{number}", tags={schema.TAG_TRIAL: number}, params={"k": 1}
        )

    lost_end = first.user_attrs["run_id"]  # as if the worker lost the server at the end
    tracker.client.update_run(lost_end, status="RUNNING")
    unrecorded = trial_run(second.number)  # the trial records another run
    stranger = trial_run(999)  # no such trial

    report = reconcile(sweep, reap=False)
    assert (report.completed, report.orphaned, report.failed) == (1, 2, 0), report
    client = MlflowClient(tracking_uri=sweep.tracking_uri)
    done = client.get_run(lost_end)
    assert done.info.status == "FINISHED" and done.data.tags[schema.TAG_STATE] == "COMPLETE"
    assert done.data.metrics["test/all/rmse"] == pytest.approx(
        schema.trial_metrics(first.user_attrs)["test/all/rmse"]
    )
    assert done.data.tags["cops.reconciled"] == "1"
    for run_id in (unrecorded, stranger):
        run = client.get_run(run_id)
        assert run.info.status == "KILLED" and run.data.tags["cops.error"].startswith("orphaned")
    assert reconcile(sweep, reap=False).changed == 0  # idempotent
