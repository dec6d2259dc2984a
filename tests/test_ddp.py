"""One trial on two devices: Lightning's DDP on the CPU (gloo), two spawned ranks.

A run trained under DDP is tested again in one process on the same checkpoint: the test
metrics agree to float32 rounding, because each rank's per-image metrics are gathered, the
sampler's padding duplicates dropped, and only then averaged. Only rank 0 logs: the MLflow
store holds one run with one value per metric.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from lightning.pytorch.loggers import MLFlowLogger
from mlflow import MlflowClient

from cops.config import TrainConfig, resolve_config
from cops.data.module import CopsDataModule
from cops.train import fit


def _cfg(tmp: Path, *extra: str) -> TrainConfig:
    return resolve_config(
        "synthetic",
        overrides=[
            f"data.root={tmp / 'data'}",
            "data.synthesize.frames=40",
            "data.synthesize.size=[32, 64]",
            "data.eval_batch_size=1",
            "trainer.max_epochs=1",
            "trainer.accelerator=cpu",
            "loss.contrastive.n=8",
            *extra,
        ],
    )


def test_ddp_trains_logs_once_and_tests_exactly_as_one_process(tmp_path: Path) -> None:
    ddp = _cfg(tmp_path, "trainer.devices=2", "trainer.strategy=ddp")
    single = _cfg(tmp_path, "trainer.devices=1")
    dm = CopsDataModule(single.data, seed=0)
    dm.prepare_data()
    dm.setup("test")
    sizes = [len(loader.dataset) for loader in dm.test_dataloader()]  # type: ignore[arg-type]
    # An odd split: two ranks see one image twice (the sampler pads), which must count once.
    assert any(n % 2 for n in sizes), sizes

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    logger = MLFlowLogger(experiment_name="ddp", tracking_uri=uri)
    ckpt = tmp_path / "ckpt"
    trained = fit(ddp, ckpt_dir=ckpt, logger=logger)
    assert (ckpt / "best.ckpt").is_file() and (ckpt / "last.ckpt").is_file()
    assert sorted(p.name for p in (ckpt / "panels").iterdir()) == [
        "day.png",
        "night.png",
        "rain.png",
    ]

    # The same checkpoint tested in one process (the finished run is only re-tested).
    again = fit(single, ckpt_dir=ckpt)
    test_keys = sorted(k for k in again if k.startswith("test/"))
    assert test_keys and test_keys == sorted(k for k in trained if k.startswith("test/"))
    # Float tolerance: the per-image metrics are float32 reductions over the pixels, whose
    # order depends on the thread count (Lightning gives each rank cores / ranks); a padded
    # image counted twice, or a lost one, moves a 3-image mean by far more than this.
    assert {k: trained[k] for k in test_keys} == pytest.approx(
        {k: again[k] for k in test_keys}, rel=1e-5
    )

    client = MlflowClient(tracking_uri=uri)
    experiment = client.get_experiment_by_name("ddp")
    assert experiment is not None
    runs = client.search_runs([experiment.experiment_id])
    assert len(runs) == 1  # rank 1 created no run of its own
    metrics = runs[0].data.metrics
    assert metrics["test/all/rmse"] == pytest.approx(trained["test/all/rmse"], rel=1e-6)
    for key in ("test/all/rmse", "test/night/mae", "val/rmse"):
        history = client.get_metric_history(runs[0].info.run_id, key)
        assert len(history) == 1, (key, history)  # one set of metrics, not one per rank
