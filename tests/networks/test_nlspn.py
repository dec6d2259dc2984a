"""NLSPN: affinity normalisation and propagation against naive float64 loops, and semantics."""

from __future__ import annotations

import math
from typing import Any

import pytest
import torch

from cops.networks import build_network
from cops.networks.nlspn import (
    AFFINITIES,
    NLSPNPropagation,
    neighbour_grid,
    nlspn_affinity,
    propagate_once,
)
from tests.helpers.batches import tiny_batch

# Row-major 3x3 neighbours without the centre, as (dy, dx).
NEIGHBOURS = [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if (dy, dx) != (0, 0)]


def _bilinear(img: torch.Tensor, y: float, x: float) -> float:
    """Naive bilinear sample of a (H, W) image, zeros outside (DCNv2's rule)."""
    h, w = img.shape
    y0, x0 = math.floor(y), math.floor(x)
    total = 0.0
    for yy, xx in ((y0, x0), (y0, x0 + 1), (y0 + 1, x0), (y0 + 1, x0 + 1)):
        if 0 <= yy < h and 0 <= xx < w:
            total += (1.0 - abs(y - yy)) * (1.0 - abs(x - xx)) * float(img[yy, xx])
    return total


def _naive_affinity(
    aff: torch.Tensor, affinity: str, gamma: float, conf: torch.Tensor | None
) -> torch.Tensor:
    """Per-pixel transcription of the official _get_offset_affinity normalisation."""
    b, n, h, w = aff.shape
    out = torch.zeros(b, n + 1, h, w, dtype=torch.float64)
    for bi in range(b):
        for y in range(h):
            for x in range(w):
                a = [float(aff[bi, k, y, x]) for k in range(n)]
                if affinity == "TGASS":
                    a = [math.tanh(v) / (gamma + 1e-8) for v in a]
                elif affinity == "TC":
                    a = [math.tanh(v) / gamma for v in a]  # the layer passes N for TC
                if conf is not None:
                    a = [v * float(conf[bi, k, y, x]) for k, v in enumerate(a)]
                s = sum(abs(v) for v in a) + 1e-4
                if affinity in ("ASS", "TGASS") and s < 1.0:
                    s = 1.0
                if affinity != "TC":
                    a = [v / s for v in a]
                full = [*a[: n // 2], 1.0 - sum(a), *a[n // 2 :]]
                for k, v in enumerate(full):
                    out[bi, k, y, x] = v
    return out


@pytest.mark.parametrize("affinity", AFFINITIES)
def test_affinity_normalisation_matches_naive_loop(affinity: str) -> None:
    g = torch.Generator().manual_seed(0)
    aff = 2.0 * torch.randn(2, 8, 4, 5, generator=g, dtype=torch.float64)
    conf = torch.rand(2, 8, 4, 5, generator=g, dtype=torch.float64)
    out = nlspn_affinity(aff, affinity=affinity, gamma=1.7, confidence=conf)
    ref = _naive_affinity(aff, affinity, 1.7, conf)
    assert torch.allclose(out, ref, atol=1e-12)
    assert torch.allclose(out.sum(dim=1), torch.ones(2, 4, 5, dtype=torch.float64))


def test_tgass_bounds_the_neighbour_weights_and_uses_aff_scale() -> None:
    g = torch.Generator().manual_seed(1)
    aff = 50.0 * torch.randn(1, 8, 6, 6, generator=g, dtype=torch.float64)
    out = nlspn_affinity(aff, affinity="TGASS", gamma=0.5)  # tanh/0.5 can sum to 16: clamped
    neighbours = torch.cat((out[:, :4], out[:, 5:]), dim=1)
    assert (neighbours.abs().sum(dim=1) <= 1.0 + 1e-9).all()
    scaled = nlspn_affinity(aff, affinity="TGASS", gamma=0.5, aff_scale=100.0)
    assert torch.allclose(scaled, nlspn_affinity(aff / 100.0, affinity="TGASS", gamma=0.5))
    assert not torch.allclose(scaled, out)


def test_one_propagation_step_matches_naive_deformable_loop() -> None:
    g = torch.Generator().manual_seed(2)
    b, h, w = 2, 5, 7
    depth = 10.0 * torch.rand(b, 1, h, w, generator=g, dtype=torch.float64)
    offsets = 1.3 * torch.randn(b, 8, 2, h, w, generator=g, dtype=torch.float64)
    weights = torch.randn(b, 9, h, w, generator=g, dtype=torch.float64)
    out = propagate_once(depth, neighbour_grid(offsets, 3), weights)
    ref = torch.zeros_like(out)
    for bi in range(b):
        for y in range(h):
            for x in range(w):
                acc = float(weights[bi, 4, y, x]) * float(depth[bi, 0, y, x])
                for j, (dy, dx) in enumerate(NEIGHBOURS):
                    k = j if j < 4 else j + 1  # kernel index: the centre sits at 4
                    sy = y + dy + float(offsets[bi, j, 0, y, x])
                    sx = x + dx + float(offsets[bi, j, 1, y, x])
                    acc += float(weights[bi, k, y, x]) * _bilinear(depth[bi, 0], sy, sx)
                ref[bi, 0, y, x] = acc
    assert torch.allclose(out, ref, atol=1e-9)


def _random_layer(seed: int, **kw: Any) -> NLSPNPropagation:
    torch.manual_seed(seed)
    layer = NLSPNPropagation(2, **kw).double()
    with torch.no_grad():  # leave the zero init so offsets and affinities are non-trivial
        layer.conv_offset_aff.weight.normal_(0.0, 0.3)
        layer.conv_offset_aff.bias.normal_(0.0, 0.3)
    return layer


@pytest.mark.parametrize("confidence_at", ["official", "neighbour"])
def test_layer_matches_naive_loop_with_either_confidence_point(confidence_at: str) -> None:
    layer = _random_layer(3, confidence_at=confidence_at)
    g = torch.Generator().manual_seed(3)
    b, h, w = 1, 4, 6
    init = 10.0 * torch.rand(b, 1, h, w, generator=g, dtype=torch.float64)
    guide = torch.randn(b, 8, h, w, generator=g, dtype=torch.float64)
    conf = torch.rand(b, 1, h, w, generator=g, dtype=torch.float64)
    res = layer(init, guide, confidence=conf)

    raw = layer.conv_offset_aff(guide).detach()  # (B, 24, H, W): o1 | o2 | aff
    offsets = raw[:, :16].reshape(b, 8, 2, h, w)
    conf_nb = torch.zeros(b, 8, h, w, dtype=torch.float64)
    for y in range(h):
        for x in range(w):
            for j, (dy, dx) in enumerate(NEIGHBOURS):
                # official: p + dp_j (a 1x1 deformable conv); neighbour: p + p_j + dp_j
                gy, gx = (dy, dx) if confidence_at == "neighbour" else (0, 0)
                sy = y + gy + float(offsets[0, j, 0, y, x])
                sx = x + gx + float(offsets[0, j, 1, y, x])
                conf_nb[0, j, y, x] = _bilinear(conf[0, 0], sy, sx)
    weights = _naive_affinity(raw[:, 16:], "TGASS", 4.0, conf_nb)
    assert torch.allclose(res.affinity, weights, atol=1e-10)
    h_ref = init
    for _ in range(2):
        nxt = torch.zeros_like(h_ref)
        for y in range(h):
            for x in range(w):
                acc = float(weights[0, 4, y, x]) * float(h_ref[0, 0, y, x])
                for j, (dy, dx) in enumerate(NEIGHBOURS):
                    k = j if j < 4 else j + 1
                    sy = y + dy + float(offsets[0, j, 0, y, x])
                    sx = x + dx + float(offsets[0, j, 1, y, x])
                    acc += float(weights[0, k, y, x]) * _bilinear(h_ref[0, 0], sy, sx)
                nxt[0, 0, y, x] = acc
        h_ref = nxt
    assert len(res.iterations) == 2
    assert torch.allclose(res.depth, h_ref, atol=1e-9)
    assert res.offsets.shape == (b, 9, 2, h, w) and (res.offsets[:, 4] == 0).all()


@pytest.mark.parametrize("confidence_at", ["official", "neighbour"])
def test_confidence_is_read_at_the_planted_offset(confidence_at: str) -> None:
    # Every neighbour's learned offset is planted at (dy, dx) = (1, -2) and the affinities at
    # a constant: the official default reads the confidence at p + (1, -2) for all eight
    # neighbours, "neighbour" at p + p_j + (1, -2).
    layer = NLSPNPropagation(1, confidence_at=confidence_at).double()
    h, w = 7, 9
    with torch.no_grad():
        layer.conv_offset_aff.bias[0:16:2] = 1.0  # o1|o2 hold (dy_j, dx_j) for j = 0..7
        layer.conv_offset_aff.bias[1:16:2] = -2.0
        layer.conv_offset_aff.bias[16:] = 0.7
    conf = torch.arange(1.0, h * w + 1.0, dtype=torch.float64).view(1, 1, h, w) / (h * w)
    guide = torch.zeros(1, 8, h, w, dtype=torch.float64)
    res = layer(torch.ones(1, 1, h, w, dtype=torch.float64), guide, confidence=conf)
    expected = torch.zeros(1, 8, h, w, dtype=torch.float64)
    for y in range(h):
        for x in range(w):
            for j, (dy, dx) in enumerate(NEIGHBOURS):
                gy, gx = (dy, dx) if confidence_at == "neighbour" else (0, 0)
                sy, sx = y + gy + 1, x + gx - 2
                inside = 0 <= sy < h and 0 <= sx < w
                expected[0, j, y, x] = conf[0, 0, sy, sx] if inside else 0.0
    raw = torch.full((1, 8, h, w), 0.7, dtype=torch.float64)
    assert torch.allclose(res.affinity, _naive_affinity(raw, "TGASS", 4.0, expected), atol=1e-12)
    with pytest.raises(ValueError, match="confidence_at"):
        NLSPNPropagation(1, confidence_at="legacy")


def test_preserve_input_test_mode_keeps_measured_pixels_in_eval_only() -> None:
    # The official test commands pass --preserve_input, the training commands do not.
    torch.manual_seed(7)
    net = build_network("nlspn", size="tiny")
    assert net.prop.preserve_input == "test" and net.test_time_options() == {
        "preserve_input": "test"
    }
    batch = tiny_batch(b=1, h=24, w=40)
    sparse = batch["sparse"]
    m = sparse > 0
    assert m.any()
    with torch.no_grad():
        net.train()
        trained = net(batch)
        net.eval()
        tested = net(batch)
    # Untrained propagation is the identity: eval returns the measurement at every LiDAR
    # pixel (exactly), training returns the initial depth there.
    assert torch.equal(tested.depth[m], sparse[m])
    init = trained.intermediates["pred_init"].clamp(min=0)
    assert torch.equal(trained.depth, init)
    assert not torch.equal(trained.depth[m], sparse[m])
    never = build_network("nlspn", size="tiny", preserve_input=False)
    assert never.prop.preserve_input == "never"
    assert build_network("nlspn", size="tiny", preserve_input=True).prop.preserve_input == (
        "always"
    )
    with pytest.raises(ValueError, match="preserve_input"):
        build_network("nlspn", size="tiny", preserve_input="sometimes")


def test_init_depth_head_ends_in_leaky_relu() -> None:
    # Official id_dec0 = conv_bn_relu(..., relu=True): LeakyReLU(0.2), so a negative
    # pre-activation passes 0.2 of its gradient (ReLU would pass none).
    torch.manual_seed(8)
    net = build_network("nlspn", size="tiny", preserve_input=False)
    head = net.id_head
    assert head.act == "leaky"
    with torch.no_grad():
        head.dec0.bias.fill_(-50.0)  # every pre-activation negative
    feats = net.backbone(*(tiny_batch(b=1, h=16, w=20)[k] for k in ("image", "sparse")))
    _, out = head(feats)
    pre = head.dec0(torch.cat((head.dec1(torch.cat((feats.fd2, feats.fe2), 1)), feats.fe1), 1))
    assert (pre < 0).all()
    assert torch.allclose(out, 0.2 * pre)
    out.sum().backward()
    assert head.dec0.bias.grad is not None
    assert torch.allclose(head.dec0.bias.grad, torch.tensor([0.2 * out.numel()]))


def test_preserve_input_resets_sparse_pixels_before_every_iteration() -> None:
    layer = _random_layer(4, conf_prop=False, preserve_input=True)
    g = torch.Generator().manual_seed(4)
    init = 10.0 * torch.rand(1, 1, 6, 8, generator=g, dtype=torch.float64)
    guide = torch.randn(1, 8, 6, 8, generator=g, dtype=torch.float64)
    sparse = 20.0 * torch.rand(1, 1, 6, 8, generator=g, dtype=torch.float64)
    sparse = sparse * (torch.rand(1, 1, 6, 8, generator=g) < 0.3)
    res = layer(init, guide, sparse=sparse)
    grid = neighbour_grid(res.offsets[:, [0, 1, 2, 3, 5, 6, 7, 8]], 3)
    m = (sparse > 0).double()
    h = init
    for it in res.iterations:
        h = propagate_once((1 - m) * h + m * sparse, grid, res.affinity)
        assert torch.allclose(it, h, atol=1e-12)
    plain = _random_layer(4, conf_prop=False)(init, guide)
    assert not torch.allclose(plain.depth, res.depth)
    with pytest.raises(ValueError, match="sparse"):
        layer(init, guide)


def test_untrained_layer_is_the_identity_and_offsets_learn_once_affinities_do() -> None:
    torch.manual_seed(5)
    net = build_network("nlspn", size="tiny", preserve_input=False)
    net.eval()
    batch = tiny_batch(b=1, h=24, w=40)
    with torch.no_grad():
        out = net(batch)
    init = out.intermediates["pred_init"]
    assert torch.equal(out.depth, init.clamp(min=0))
    assert torch.equal(out.intermediates["aff"][:, 4], torch.ones_like(init[:, 0]))

    layer = _random_layer(5, conf_prop=False)
    guide = torch.randn(1, 8, 5, 6, dtype=torch.float64)
    layer(torch.rand(1, 1, 5, 6, dtype=torch.float64), guide).depth.sum().backward()
    grad = layer.conv_offset_aff.weight.grad
    assert grad is not None and grad[:16].abs().sum() > 0  # the offset channels get gradient


def test_iteration_counts_and_options() -> None:
    with torch.device("meta"):
        paper = build_network("nlspn", size="paper")
        r18 = build_network("nlspn", size="paper", backbone="resnet18")
    assert paper.prop.prop_time == 18 and paper.guidance_channels == 64
    assert [len(s) for s in (paper.backbone.layer1, paper.backbone.layer3)] == [3, 6]
    assert [len(s) for s in (r18.backbone.layer1, r18.backbone.layer3)] == [2, 2]

    torch.manual_seed(6)
    tiny = build_network("nlspn", size="tiny", prop_time=5, conf_prop=False)
    out = tiny(tiny_batch(b=1, h=33, w=47))  # odd sizes: the decoder crops its extra rows/cols
    assert len(out.intermediates["pred_inter"]) == 5
    assert out.intermediates["confidence"] is None and tiny.cf_head is None
    assert out.depth.shape == (1, 1, 33, 47) and out.guidance.shape == (1, 16, 33, 47)
    with pytest.raises(ValueError, match="backbone"):
        build_network("nlspn", size="tiny", backbone="resnet50")
    with pytest.raises(ValueError, match="affinity"):
        build_network("nlspn", size="tiny", affinity="softmax")
