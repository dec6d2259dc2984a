"""DySPN (naive 7x7): ring sums and the dynamic update against naive loops, replacement,
iteration counts, stochastic depth."""

from __future__ import annotations

import copy

import torch

from cops.networks import build_network
from cops.networks.dyspn import (
    RINGS,
    DySPNPropagation,
    SEStoDepthBlock,
    dyspn_step,
    ring_offsets,
    ring_sum,
)
from tests.helpers.batches import tiny_batch


def _naive_ring(x: torch.Tensor, kernel: int) -> torch.Tensor:
    """out(p) = sum_i x_i(p - d_i), zero outside: the official edge_sum convolution."""
    b, _, h, w = x.shape
    out = torch.zeros(b, 1, h, w, dtype=x.dtype)
    for i, (dy, dx) in enumerate(ring_offsets(kernel)):
        for y in range(h):
            for xx in range(w):
                sy, sx = y - dy, xx - dx
                if 0 <= sy < h and 0 <= sx < w:
                    out[:, 0, y, xx] += x[:, i, sy, sx]
    return out


def test_ring_offsets_cover_each_ring_once() -> None:
    for k in RINGS:
        offs = ring_offsets(k)
        assert len(offs) == 4 * (k - 1) == len(set(offs))
        assert all(max(abs(dy), abs(dx)) == k // 2 for dy, dx in offs)
    assert ring_offsets(3)[:4] == [(-1, -1), (-1, 0), (-1, 1), (0, -1)]


def test_ring_sums_match_naive_loop() -> None:
    g = torch.Generator().manual_seed(0)
    for k in RINGS:
        x = torch.randn(2, 4 * (k - 1), 6, 9, generator=g, dtype=torch.float64)
        assert torch.allclose(ring_sum(x, k), _naive_ring(x, k), atol=1e-12)


def test_dynamic_update_matches_naive_formula_and_keeps_constants() -> None:
    g = torch.Generator().manual_seed(1)
    b, h, w = 1, 8, 9
    aff = torch.randn(b, 48, h, w, generator=g, dtype=torch.float64)
    att = torch.rand(b, 4, h, w, generator=g, dtype=torch.float64)
    cur = 10.0 * torch.rand(b, 1, h, w, generator=g, dtype=torch.float64)
    h0 = 10.0 * torch.rand(b, 1, h, w, generator=g, dtype=torch.float64)
    parts = torch.split(aff, [8, 16, 24], dim=1)
    ones = torch.ones(b, 1, h, w, dtype=torch.float64)
    abs_sums = torch.cat(
        [*(_naive_ring(p.abs(), k) for p, k in zip(parts, RINGS, strict=True)), ones], 1
    )
    sums = torch.cat([*(_naive_ring(p, k) for p, k in zip(parts, RINGS, strict=True)), ones], 1)
    out = dyspn_step(cur, h0, aff, att, abs_sums, sums)
    # Per pixel, straight from the equation (module docstring).
    rings = [_naive_ring(p * cur, k) for p, k in zip(parts, RINGS, strict=True)]
    ref = torch.zeros_like(out)
    for y in range(h):
        for x in range(w):
            a = [float(att[0, r, y, x]) for r in range(4)]
            s = sum(a[r] * float(abs_sums[0, r, y, x]) for r in range(4)) + 1e-4
            gsum = sum(a[r] * float(sums[0, r, y, x]) for r in range(4))
            num = sum(a[r] * float(rings[r][0, 0, y, x]) for r in range(3))
            num += a[3] * float(cur[0, 0, y, x]) + (s - gsum) * float(h0[0, 0, y, x])
            ref[0, 0, y, x] = num / s
    assert torch.allclose(out, ref, atol=1e-10)
    const = torch.full_like(cur, 7.5)  # weights sum to 1: a constant depth is a fixed point
    assert torch.allclose(dyspn_step(const, const, aff, att, abs_sums, sums), const, atol=1e-9)


def test_confidence_gated_replacement_after_every_iteration() -> None:
    g = torch.Generator().manual_seed(2)
    b, h, w, t = 1, 7, 8, 3
    init = 10.0 * torch.rand(b, 1, h, w, generator=g, dtype=torch.float64)
    aff = torch.randn(b, 48, h, w, generator=g, dtype=torch.float64)
    logits = torch.randn(b, 4 * t, h, w, generator=g, dtype=torch.float64)
    conf = torch.rand(b, 1, h, w, generator=g, dtype=torch.float64)
    sparse = 20.0 * torch.rand(b, 1, h, w, generator=g, dtype=torch.float64)
    sparse = sparse * (torch.rand(b, 1, h, w, generator=g) < 0.3)
    depth, inter = DySPNPropagation(t)(init, aff, logits, conf, sparse)
    assert len(inter) == t
    parts = torch.split(aff, [8, 16, 24], dim=1)
    ones = torch.ones_like(init)
    abs_sums = torch.cat(
        [*(ring_sum(p.abs(), k) for p, k in zip(parts, RINGS, strict=True)), ones], 1
    )
    sums = torch.cat([*(ring_sum(p, k) for p, k in zip(parts, RINGS, strict=True)), ones], 1)
    m = (sparse > 0).double()
    cur = init
    for i in range(t):
        att = torch.sigmoid(logits[:, 4 * i : 4 * i + 4])
        cur = dyspn_step(cur, init, aff, att, abs_sums, sums)
        assert torch.allclose(inter[i], cur, atol=1e-12)
        cur = (1 - m * conf) * cur + m * conf * sparse
    assert torch.allclose(depth, cur, atol=1e-12)
    # Full confidence pins LiDAR pixels to the measurement; no point leaves a pixel alone.
    pinned, _ = DySPNPropagation(t)(init, aff, logits, torch.ones_like(conf), sparse)
    assert torch.equal(pinned[m.bool()], sparse[m.bool()])


def test_iteration_counts_head_and_linear_survival_decay() -> None:
    with torch.device("meta"):
        paper = build_network("dyspn")
    assert paper.prop.prop_time == 6 and paper.guidance_channels == 64
    assert paper.gd_head.dec0.out_channels == 48 + 4 * 6 + 2
    blocks = [
        blk
        for stage in (
            paper.backbone.layer1,
            paper.backbone.layer2,
            paper.backbone.layer3,
            paper.backbone.layer4,
        )
        for blk in stage
    ]
    assert len(blocks) == 16 and all(isinstance(blk, SEStoDepthBlock) for blk in blocks)
    survival = torch.tensor([blk.survival for blk in blocks])
    assert torch.allclose(survival, torch.linspace(1.0, 0.5, 16, dtype=survival.dtype))
    torch.manual_seed(3)
    tiny = build_network("dyspn", size="tiny")
    assert tiny.prop.prop_time == 2


def test_stochastic_depth_drops_whole_branches_in_training_and_scales_in_eval() -> None:
    torch.manual_seed(4)
    blk = SEStoDepthBlock(8, 8, survival=0.5)
    x = torch.randn(2, 8, 5, 5)
    blk.eval()
    with torch.no_grad():
        res = blk.bn2(blk.conv2(blk.relu(blk.bn1(blk.conv1(x)))))
        res = res * blk.se(res)[:, :, None, None]
        full, skipped = torch.relu(res + x), torch.relu(x)
        assert torch.allclose(blk(x), torch.relu(0.5 * res + x), atol=1e-6)
        blk.train()
        blk.bn1.eval()  # BN on running stats, as in the reference above
        blk.bn2.eval()
        seen = set()
        for _ in range(40):
            y = blk(x)
            if torch.allclose(y, full, atol=1e-6):
                seen.add("kept")
            elif torch.equal(y, skipped):
                seen.add("dropped")
            else:
                raise AssertionError("a draw neither kept nor dropped the whole branch")
    assert seen == {"kept", "dropped"}


def _activations(net: torch.nn.Module) -> dict[str, torch.nn.Module]:
    """The activation after each conv outside the ResNet blocks: stems, conv6, decoder, the
    head's first conv."""
    bb = net.backbone  # type: ignore[attr-defined]
    head = net.gd_head if hasattr(net, "gd_head") else None  # type: ignore[attr-defined]
    seqs = {
        "stem_rgb": bb.stem_rgb,
        "stem_dep": bb.stem_dep,
        "conv6": bb.conv6,
        **{f"dec{i}": getattr(bb, f"dec{i}") for i in (5, 4, 3, 2)},
        "gd_head.dec1": head.dec1,
    }
    return {name: seq[-1] for name, seq in seqs.items()}


def test_dyspn_uses_relu_where_nlspn_uses_leaky_relu() -> None:
    # DySPN/common.py comments its LeakyReLU(0.2) line out: a negative pre-activation passes
    # no gradient; in NLSPN's (and S2D's) conv_bn_relu it passes 0.2 of it.
    with torch.device("meta"):
        dyspn = build_network("dyspn", size="tiny")
        nlspn = build_network("nlspn", size="tiny")
    for expect_slope, net in ((0.0, dyspn), (0.2, nlspn)):
        for name, act in _activations(net).items():
            x = torch.full((1, 2, 3, 3), -1.5, requires_grad=True)
            act(x.clone()).sum().backward()
            assert x.grad is not None
            assert torch.allclose(x.grad, torch.full_like(x, expect_slope)), name


def _bn_state(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {
        k: v.clone() for k, v in module.state_dict().items() if "running" in k or "batches" in k
    }


def test_a_dropped_block_is_not_run_as_officially() -> None:
    # The official StoDepth block returns relu(shortcut(x)) without touching its branch: the
    # branch's BN statistics must not move and its parameters must get no gradient at all
    # (a zero gradient would still let Adam move them through momentum and weight decay).
    torch.manual_seed(5)
    net = build_network("dyspn", size="tiny")
    blocks = [blk for layer in range(1, 5) for blk in getattr(net.backbone, f"layer{layer}")]
    dropped, kept = blocks[2], blocks[1]  # layer3.0 (stride 2: a projection shortcut), layer2.0
    assert dropped.downsample is not None
    for blk in blocks:
        blk.survival = 1.0
    dropped.survival = 1e-9  # dropped on every draw
    branch = [dropped.conv1, dropped.bn1, dropped.conv2, dropped.bn2, dropped.se]
    before = [_bn_state(m) for m in branch]
    shortcut_before = _bn_state(dropped.downsample)
    net.train()
    out = net(tiny_batch(b=2, h=32, w=48))
    (out.depth.mean() + out.guidance.mean()).backward()
    for m, state in zip(branch, before, strict=True):
        for k, v in _bn_state(m).items():
            assert torch.equal(v, state[k]), k
        for name, p in m.named_parameters():
            assert p.grad is None, name
    # The shortcut's projection runs, as officially; the kept block gets gradients.
    moved = _bn_state(dropped.downsample)["1.running_mean"]
    assert not torch.equal(moved, shortcut_before["1.running_mean"])
    assert all(p.grad is not None for p in dropped.downsample.parameters())
    assert all(p.grad is not None and p.grad.any() for p in kept.parameters())
    # Adam with weight decay leaves the dropped branch where it was.
    weights = [p.detach().clone() for m in branch for p in m.parameters()]
    torch.optim.Adam(net.parameters(), lr=1e-2, weight_decay=1e-2).step()
    for w, p in zip(weights, (p for m in branch for p in m.parameters()), strict=True):
        assert torch.equal(w, p)


def test_a_dropped_block_returns_the_shortcut_through_relu() -> None:
    torch.manual_seed(6)
    blk = SEStoDepthBlock(8, 16, stride=2, survival=1e-9)  # a projection shortcut
    assert blk.downsample is not None
    x = torch.randn(2, 8, 6, 6)
    want = torch.relu(copy.deepcopy(blk.downsample).train()(x))
    blk.train()
    assert torch.equal(blk(x), want)
    assert not blk.bn1.num_batches_tracked and not blk.bn2.num_batches_tracked
