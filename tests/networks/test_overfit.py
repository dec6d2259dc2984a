"""Every registered network can fit one fixed synthetic batch (tiny size, 100 steps)."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from cops.networks import NETWORKS, build_network
from tests.networks.test_contract import _batch


def _l_gt(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    valid = gt > 0
    return F.smooth_l1_loss(pred[valid], gt[valid], beta=1.0)


@pytest.mark.parametrize("name", sorted(NETWORKS))
def test_training_loss_halves_within_100_steps(name: str) -> None:
    torch.manual_seed(0)
    net = build_network(name, size="tiny")
    net.train()
    batch = _batch(b=2, h=32, w=64, seed=7)
    opt = torch.optim.Adam(net.parameters(), lr=2e-3)
    losses = []
    for _ in range(100):
        out = net(batch)
        loss = _l_gt(out.depth, batch["gt"])  # type: ignore[arg-type]
        for weight, pred in out.aux_preds:
            loss = loss + weight * _l_gt(pred, batch["gt"])  # type: ignore[arg-type]
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss))
    first, last = losses[0], min(losses[-10:])
    assert last <= 0.5 * first, f"{name}: loss {first:.3f} -> {last:.3f}"
