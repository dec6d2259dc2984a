"""Mixed precision on the CPU (bfloat16 autocast): every network, the three losses, metrics.

Stated tolerance: on the same batch and weights, the bf16-autocast training loss (and
``L_base``, ``L_contr``) is within ``RTOL`` = 5% of the float32 one; ``L_SI`` within
``RTOL_SI`` = 15%. bfloat16 keeps 8 bits of mantissa (~0.4% per rounding). Measured on this
batch: the total within 0.4% for every network; ``L_base`` 0.0-1.2% and ``L_contr`` under
0.03%; ``L_SI`` under 0.3% except LRRU's 8%: an untrained LRRU predicts depths near 0, whose
log (``L_SI`` is a log-ratio) turns bf16's absolute rounding there into large relative changes.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
import torch

from cops.config import resolve_config
from cops.losses import base_loss, contrastive_loss, scale_invariant_loss
from cops.metrics import MetricAccumulator, per_image_metrics
from cops.networks import NETWORKS
from cops.train import CopsModule, fit
from tests.helpers.batches import tiny_batch

RTOL = 0.05
RTOL_SI = 0.15


@pytest.fixture(autouse=True)
def _one_thread() -> Iterator[None]:
    """bf16 kernels on a CPU are slow and these are small: one thread, no spin-waiting on a
    loaded machine."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _batch() -> dict[str, object]:
    batch = tiny_batch(b=2, h=32, w=72)  # small: bf16 kernels on a CPU are slow
    gt = batch["gt"]
    assert isinstance(gt, torch.Tensor)
    g = torch.Generator().manual_seed(1)
    pseudo = gt * (1 + 0.05 * torch.randn(gt.shape, generator=g))
    sparse_gt = gt * (torch.rand(gt.shape, generator=g) < 0.3)
    return {**batch, "gt": sparse_gt, "pseudo": pseudo}


def _terms(module: CopsModule, batch: dict, *, bf16: bool) -> dict[str, torch.Tensor]:
    torch.manual_seed(2)  # the same SI and contrastive samples in both precisions
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        out = module.network(batch)
        terms = module.compute_loss(batch, out)  # epoch 0: L_base + L_SI (stage-wise)
        assert module.projection is not None
        terms["loss_contr"] = contrastive_loss(
            module.projection(out.guidance), batch["pseudo"], batch["gt"], n=20
        )
        terms["total"] = terms["loss"] + terms["loss_contr"]
    terms["pred"] = out.depth
    return terms


@pytest.mark.parametrize("name", sorted(NETWORKS))
def test_bf16_step_is_finite_and_close_to_float32(name: str) -> None:
    cfg = resolve_config("paper", overrides=[f"network.name={name}", "network.size=tiny"])
    torch.manual_seed(0)
    module = CopsModule(cfg)
    batch = _batch()
    ref = _terms(module, batch, bf16=False)
    mixed = _terms(module, batch, bf16=True)
    for key in ("loss_base", "loss_si", "loss_contr", "total"):
        assert mixed[key].dtype == torch.float32, (name, key, mixed[key].dtype)
        assert torch.isfinite(mixed[key]), (name, key)
        value, want = float(mixed[key].detach()), float(ref[key].detach())
        rel = RTOL_SI if key == "loss_si" else RTOL
        assert value == pytest.approx(want, rel=rel), (name, key)
    # A full optimiser step under autocast: finite gradients, finite weights after it.
    optimizer = torch.optim.Adam(module.parameters(), lr=1e-3)
    mixed["total"].backward()
    grads = [p.grad for p in module.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads), name
    assert all(g.dtype == torch.float32 for g in grads), name  # master weights stay float32
    optimizer.step()
    assert all(torch.isfinite(p).all() for p in module.parameters()), name
    # Metrics are float32 whatever the prediction's dtype.
    pred = mixed["pred"].detach()
    values, _ = per_image_metrics(pred.bfloat16(), batch["gt"])
    assert all(v.dtype == torch.float32 for v in values.values()), name


def test_losses_compute_in_float32_under_autocast() -> None:
    """Inside each loss autocast is off: bf16 inputs give the float32 result on the same
    (bf16-rounded) values, not a bf16 matmul's or log's (which differ by ~1e-2)."""
    g = torch.Generator().manual_seed(0)
    features = torch.randn(2, 16, 24, 40, generator=g).bfloat16()
    gt = 5 + 30 * torch.rand(2, 1, 24, 40, generator=g)
    pseudo = gt * (1 + 0.1 * torch.rand(2, 1, 24, 40, generator=g))
    gt = gt * (torch.rand(gt.shape, generator=g) < 0.2)
    pred = (gt + torch.rand(gt.shape, generator=g)).bfloat16()
    image = torch.rand(2, 3, 24, 40, generator=g).bfloat16()

    def both(fn: object, *args: torch.Tensor, **kw: object) -> tuple[float, float]:
        torch.manual_seed(3)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            mixed = fn(*args, **kw)  # type: ignore[operator]
        torch.manual_seed(3)
        ref = fn(*(a.float() for a in args), **kw)  # type: ignore[operator]
        assert mixed.dtype == torch.float32
        return float(mixed), float(ref)

    for mixed, ref in (
        both(contrastive_loss, features, pseudo, gt, n=30),
        both(scale_invariant_loss, pred, pseudo),
        both(base_loss, pred, gt, image),
    ):
        assert mixed == pytest.approx(ref, rel=1e-6)


def test_metric_accumulator_is_float32_for_half_predictions() -> None:
    batch = tiny_batch()
    gt = batch["gt"]
    assert isinstance(gt, torch.Tensor)
    pred = (gt * 1.1).bfloat16()
    acc = MetricAccumulator(max_depth=80.0)
    acc.update(pred, gt)
    ref = MetricAccumulator(max_depth=80.0)
    ref.update(pred.float(), gt)
    assert acc.compute() == ref.compute()  # bf16 in, the float32 computation


def test_fit_with_bf16_mixed_and_channels_last(tmp_path: Path) -> None:
    cfg = resolve_config(
        "synthetic",
        overrides=[
            f"data.root={tmp_path / 'data'}",
            "data.synthesize.frames=20",
            "data.synthesize.size=[32, 64]",
            "trainer.max_epochs=1",
            "trainer.limit_train_batches=2",
            "trainer.limit_val_batches=1",
            "trainer.limit_test_batches=1",
            "trainer.accelerator=cpu",
            "trainer.precision=bf16-mixed",
            "trainer.channels_last=true",
            "loss.contrastive.n=8",
        ],
    )
    metrics = fit(cfg, ckpt_dir=tmp_path / "ckpt")
    assert metrics["test/all/rmse"] > 0 and metrics["val/rmse"] > 0
    state = torch.load(tmp_path / "ckpt" / "last.ckpt", weights_only=True)
    weights = [v for v in state["state_dict"].values() if v.dim() == 4]
    assert weights and all(v.dtype == torch.float32 for v in weights)
    assert any(v.is_contiguous(memory_format=torch.channels_last) for v in weights)
