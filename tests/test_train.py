"""The training core: the LightningModule's loss wiring, fit(), resume, and bad input."""

from __future__ import annotations

import logging
import os
from pathlib import Path

import pytest
import torch

from cops.config import resolve_config
from cops.errors import ConfigError
from cops.networks import build_network
from cops.train import CopsModule, NonFiniteLossError, fit
from tests.helpers.batches import tiny_batch


def _tiny_cfg(tmp: Path, *extra: str, frames: int = 40) -> object:
    return resolve_config(
        "synthetic",
        overrides=[
            f"data.root={tmp / 'data'}",
            f"data.synthesize.frames={frames}",
            "data.synthesize.size=[32, 80]",
            "trainer.max_epochs=2",
            "loss.contrastive.n=8",  # keep the smoke test cheap; the loss has its own tests
            *extra,
        ],
    )


def _with_pseudo(batch: dict[str, object]) -> dict[str, object]:
    gt = batch["gt"]
    assert isinstance(gt, torch.Tensor)
    return {**batch, "gt": gt * (torch.rand_like(gt) < 0.3), "pseudo": gt * 1.1}


def test_projection_head_is_training_only() -> None:
    cfg = resolve_config("paper", overrides=["network.size=tiny"])
    module = CopsModule(cfg)
    bare = build_network("nlspn", size="tiny")
    n_net = sum(p.numel() for p in module.network.parameters())
    assert n_net == sum(p.numel() for p in bare.parameters())
    assert module.projection is not None
    n_head = sum(p.numel() for p in module.projection.parameters())
    assert n_head == (module.network.guidance_channels + 1) * cfg.network.proj_dim
    assert sum(p.numel() for p in module.parameters()) == n_net + n_head
    off = CopsModule(
        resolve_config("paper", overrides=["network.size=tiny", "loss.contrastive.enabled=false"])
    )
    assert off.projection is None


def test_stagewise_schedule_picks_one_term_per_half() -> None:
    cfg = resolve_config("paper", overrides=["network.size=tiny", "trainer.max_epochs=4"])
    module = CopsModule(cfg)
    assert [module.pseudo_weights(e) for e in range(4)] == [(1.0, 0.0)] * 2 + [(0.0, 1.0)] * 2
    batch = _with_pseudo(tiny_batch(b=2, h=32, w=64))
    terms = module.compute_loss(batch, module.network(batch))
    # Epoch 0 (no trainer): beta = 1, so L_SI is computed and L_contr is not.
    assert "loss_si" in terms and "loss_contr" not in terms
    expected = terms["loss_base"] + cfg.loss.w_pseudo * terms["loss_si"]
    assert torch.allclose(terms["loss"], expected)
    only = CopsModule(
        resolve_config(
            "paper", overrides=["network.size=tiny", "loss.scale_invariant.enabled=false"]
        )
    )
    terms = only.compute_loss(batch, only.network(batch))
    assert "loss_contr" in terms and "loss_si" not in terms and terms["loss_contr"] > 0


def test_overfit_one_batch_with_the_full_cops_loss() -> None:
    torch.manual_seed(0)
    cfg = resolve_config(
        "paper", overrides=["network.size=tiny", "loss.scale_invariant.enabled=false"]
    )
    module = CopsModule(cfg)
    batch = _with_pseudo(tiny_batch(b=2, h=32, w=64, seed=5))
    opt = torch.optim.Adam(module.parameters(), lr=2e-3)
    losses = []
    for _ in range(100):
        loss = module.compute_loss(batch, module.network(batch))["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss))
    assert min(losses[-10:]) <= 0.5 * losses[0], (losses[0], losses[-10:])


def test_non_finite_loss_names_the_term_and_step() -> None:
    module = CopsModule(resolve_config("paper", overrides=["network.size=tiny"]))
    batch = _with_pseudo(tiny_batch(b=2, h=32, w=64))
    with torch.no_grad():  # a diverged weight: every term downstream of it becomes NaN
        next(module.network.parameters()).fill_(float("nan"))
    with pytest.raises(NonFiniteLossError, match=r"train/loss_base became nan at step 0"):
        module.training_step(batch, 0)


def test_fit_smoke_resume_and_metric_keys(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, recwarn: pytest.WarningsRecorder
) -> None:
    caplog.set_level(logging.INFO, logger="lightning.pytorch")
    caplog.set_level(logging.INFO, logger="pytorch_lightning")  # its logger's name, once imported
    import pytorch_lightning  # noqa: F401  (as in the full suite: the logger renamed after it)

    cfg = _tiny_cfg(tmp_path, "trainer.max_epochs=1")
    ckpt = tmp_path / "ckpt"
    metrics = fit(cfg, ckpt_dir=ckpt)  # type: ignore[arg-type]
    for cond in ("day", "night", "rain", "all"):
        for m in ("rmse", "mae", "irmse", "imae"):
            assert metrics[f"test/{cond}/{m}"] > 0
            assert f"test/{cond}/dense/{m}" in metrics
    assert {"val/rmse", "val/mae", "val/irmse", "val/imae"} <= metrics.keys()
    assert (ckpt / "last.ckpt").exists() and (ckpt / "best.ckpt").exists()
    assert (ckpt / "config.yaml").exists()
    assert {p.name for p in (ckpt / "panels").iterdir()} == {"day.png", "night.png", "rain.png"}
    # Same folder, more epochs: resumes from last.ckpt at epoch 1 instead of starting over.
    seen: list[int] = []

    from lightning.pytorch.callbacks import Callback

    class _Epochs(Callback):
        def on_train_epoch_start(self, trainer: object, module: object) -> None:
            seen.append(trainer.current_epoch)  # type: ignore[attr-defined]

    # With an MLflow logger: the metrics reach its run, and Lightning's MLFlowLogger (which
    # exports MLFLOW_TRACKING_URI) leaves the process's default tracking store as it was.
    from lightning.pytorch.loggers import MLFlowLogger
    from mlflow import MlflowClient

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    logger = MLFlowLogger(experiment_name="smoke", tracking_uri=uri)
    before = os.environ.get("MLFLOW_TRACKING_URI")
    cfg2 = _tiny_cfg(tmp_path, "trainer.max_epochs=2")
    fit(cfg2, ckpt_dir=ckpt, callbacks=[_Epochs()], logger=logger)  # type: ignore[arg-type]
    assert seen == [1]
    assert os.environ.get("MLFLOW_TRACKING_URI") == before
    logged = MlflowClient(tracking_uri=uri).get_run(logger.run_id).data.metrics
    assert "test/all/rmse" in logged and "val/rmse" in logged
    state = torch.load(ckpt / "last.ckpt", weights_only=True)
    assert state["epoch"] == 1
    # Lightning's notices that hold by design (the folder is reused) or advertise stay out.
    assert any("rank_zero" in r.name for r in caplog.records)  # its INFO lines are captured
    assert not [r for r in caplog.records if "litlogger" in r.getMessage()]
    assert not [w for w in recwarn if "exists and is not empty" in str(w.message)]


def test_missing_pseudo_depth_is_a_clear_error(tmp_path: Path) -> None:
    cfg = _tiny_cfg(tmp_path, "data.pseudo_model=depth-anything-missing")
    with pytest.raises(
        ConfigError, match="no pseudo-depth cache for model 'depth-anything-missing'"
    ):
        fit(cfg)  # type: ignore[arg-type]


def test_train_cli_rejects_bad_config_with_one_line(tmp_path: Path) -> None:
    import subprocess
    import sys

    bad = tmp_path / "bad.yaml"
    bad.write_text("preset: synthetic\nloss:\n  contrastive:\n    psi_max: 0\n")
    proc = subprocess.run(
        [sys.executable, "-m", "cops.cli", "train", str(bad)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "loss.contrastive.psi_max" in lines[0], proc.stderr
