"""Training-step time of NLSPN at the paper's crop: L_base alone vs the COPS loss terms.

Side by side in one process (the machines are noisy): a full optimiser step (forward,
loss, backward, Adam) of paper-size NLSPN at 256x640, batch 2, on the CPU, with
- ``L_base`` alone;
- ``L_base + w * L_SI`` (alpha 0.25: the first half of the stage-wise schedule);
- ``L_base + w * L_contr`` (n 60, psi_max 20: the second half);
- both terms in the same step (not what the schedule does: an upper bound).
Target (issue 3): the full COPS loss costs at most 10% over ``L_base`` (ratio <= 1.10).

Run: ``.venv/bin/python -m benchmarks.bench_train_step [--repeats 5] [--size paper|tiny]``.
"""

from __future__ import annotations

import argparse
import time

import torch

from benchmarks._machine import describe
from cops.config import resolve_config
from cops.train import CopsModule


def _batch(b: int, h: int, w: int, seed: int = 0) -> dict[str, object]:
    g = torch.Generator().manual_seed(seed)
    rows = torch.linspace(0, 1, h).view(1, 1, h, 1)
    dense = (80.0 - 77.0 * rows).expand(b, 1, h, w) + torch.rand(b, 1, h, w, generator=g)
    gt = dense * (torch.rand(b, 1, h, w, generator=g) < 0.3)  # semi-dense GT
    sparse = dense * (torch.rand(b, 1, h, w, generator=g) < 0.05)
    pseudo = dense * (1.0 + 0.05 * torch.randn(b, 1, 1, 1, generator=g))  # dense, scale error
    K = torch.tensor([[w * 0.7, 0.0, w / 2], [0.0, w * 0.7, h / 2], [0.0, 0.0, 1.0]])
    return {
        "image": torch.randn(b, 3, h, w, generator=g),
        "sparse": sparse,
        "gt": gt,
        "pseudo": pseudo.clamp(max=80.0),
        "K": K.expand(b, 3, 3),
        "condition": ["day"] * b,
        "frame": [f"s/{i}" for i in range(b)],
    }


def _variants(size: str) -> dict[str, list[str]]:
    common = [f"network.size={size}"]
    return {
        "L_base": [*common, "loss.contrastive.enabled=false", "loss.scale_invariant.enabled=false"],
        "L_base + L_SI": [*common, "loss.contrastive.enabled=false"],
        "L_base + L_contr": [*common, "loss.scale_invariant.enabled=false"],
        "L_base + L_SI + L_contr (same step)": common,
    }


def _step_time(overrides: list[str], batch: dict[str, object], repeats: int) -> float:
    torch.manual_seed(0)
    cfg = resolve_config("paper", overrides=overrides)
    module = CopsModule(cfg)
    both = cfg.loss.contrastive.enabled and cfg.loss.scale_invariant.enabled
    if both:  # compute both terms in one step: weights (0.5, 0.5) instead of the schedule
        module.pseudo_weights = lambda epoch: (0.5, 0.5)  # type: ignore[method-assign]
    opt = torch.optim.Adam(module.parameters(), lr=1e-4)
    times = []
    for i in range(repeats + 1):
        t0 = time.perf_counter()
        terms = module.compute_loss(batch, module.network(batch))
        opt.zero_grad(set_to_none=True)
        terms["loss"].backward()
        opt.step()
        if i > 0:  # the first step warms up allocators and caches
            times.append(time.perf_counter() - t0)
    return sorted(times)[len(times) // 2]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--size", default="paper", choices=["paper", "small", "tiny"])
    args = parser.parse_args([] if __name__ != "__main__" else None)
    batch = _batch(2, 256, 640)
    print(f"machine: {describe()}")
    print(f"NLSPN ({args.size}), batch 2, 256x640, CPU; median of {args.repeats} steps")
    # Interleave the variants so drifting machine load hits them all alike.
    variants = _variants(args.size)
    results: dict[str, list[float]] = {name: [] for name in variants}
    for _ in range(2):
        for name, overrides in variants.items():
            results[name].append(_step_time(overrides, batch, max(args.repeats // 2, 2)))
    base = min(results["L_base"])
    print(f"{'loss':40s} {'s/step':>8s} {'ratio':>6s}")
    for name, values in results.items():
        t = min(values)
        print(f"{name:40s} {t:8.3f} {t / base:6.3f}")


if __name__ == "__main__":
    main()
