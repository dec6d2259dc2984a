"""One really trained model for the evaluation and prediction tests, made once per session.

A 1-cell, 1-seed sweep (``tests.helpers.specs.fit_spec``, cut to one epoch with a full test
loop) runs in-process through the real worker, Optuna storage and MLflow store, so the model
is reachable as a checkpoint file and as an MLflow run id, and ``fit``'s test metrics are
known (the trial's ``metrics`` attribute).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import pytest

from cops import schema
from tests.helpers.specs import fit_spec, sweep_options, write_spec


@dataclass(frozen=True)
class TrainedTrial:
    """Where the trained model is and what its training measured."""

    root: Path  # the scratch folder of the sweep's stores
    checkpoint: Path  # the trial's best.ckpt (what fit tested)
    run_id: str  # the trial's MLflow run
    tracking_uri: str
    data_root: Path  # the synthetic MS2 tree it was trained and tested on
    metrics: dict[str, float]  # what cops.train.fit returned

    @property
    def test_metrics(self) -> dict[str, float]:
        """fit's ``test/*`` keys against the semi-dense GT."""
        return {
            k: v for k, v in self.metrics.items() if k.startswith("test/") and "/dense/" not in k
        }

    @property
    def dense_metrics(self) -> dict[str, float]:
        """fit's ``test/<condition>/dense/*`` keys."""
        return {k: v for k, v in self.metrics.items() if k.startswith("test/") and "/dense/" in k}


def trained_trial(tmp_path_factory: pytest.TempPathFactory) -> TrainedTrial:
    """The session's trained trial: trained on the first call, read back on later ones."""
    root = tmp_path_factory.getbasetemp() / "cops-trained-trial"
    record = root / "trial.json"
    if record.is_file():
        raw = json.loads(record.read_text())
        return TrainedTrial(
            **{**raw, **{k: Path(raw[k]) for k in ("root", "checkpoint", "data_root")}}
        )
    from cops.sweep import Sweep, fit_objective, run_sweep, run_worker

    root.mkdir(parents=True, exist_ok=True)
    spec = fit_spec(root)
    overrides = spec["base"]["overrides"]
    overrides["trainer.max_epochs"] = 1
    overrides["data.synthesize"] = {"preset": "ms2", "frames": 30, "size": [32, 64], "seed": 0}
    overrides.pop("trainer.limit_test_batches")  # every test image, as an evaluation reads
    sweep = Sweep.load(write_spec(root / "fit.yaml", spec), **sweep_options(root))
    run_sweep(sweep, workers=0)
    report = run_worker(sweep, objective=fit_objective, poll_interval=0.5)
    assert [o.state for o in report.outcomes] == ["COMPLETE"], report.outcomes
    study = sweep.study()
    assert study is not None
    (trial,) = study.get_trials()
    attrs = trial.user_attrs
    trained = TrainedTrial(
        root=root,
        checkpoint=sweep.ckpt_dir(attrs["cell"], attrs["seed"]) / "best.ckpt",
        run_id=attrs["run_id"],
        tracking_uri=sweep.tracking_uri,
        data_root=Path(overrides["data.root"]),
        metrics=schema.trial_metrics(attrs),
    )
    assert trained.checkpoint.is_file()
    record.write_text(json.dumps(asdict(trained), default=str))
    return trained
