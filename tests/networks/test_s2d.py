"""S2D (ICRA 2019): output scaling, the guidance feature, the ResNet-18 option."""

from __future__ import annotations

import torch

from cops.networks import build_network
from cops.networks.s2d import INIT_STD, OUTPUT_SCALE
from tests.helpers.batches import tiny_batch


def test_output_is_the_scaled_final_conv_and_eval_clamps_negative_depth() -> None:
    torch.manual_seed(0)
    net = build_network("s2d", size="tiny")
    batch = tiny_batch(b=1, h=20, w=30)
    with torch.no_grad():
        net.convtf.bias.fill_(-0.05)  # push part of the raw output below 0 m
        net.train()
        out = net(batch)
        assert torch.allclose(out.depth, OUTPUT_SCALE * net.convtf(out.guidance), atol=1e-5)
        assert (out.depth < 0).any()  # training keeps the raw output
        net.eval()
        ev = net(batch)
        raw = OUTPUT_SCALE * net.convtf(ev.guidance)
    assert (ev.depth >= 0).all()
    assert torch.allclose(ev.depth, raw.clamp(min=0), atol=1e-5)


def test_guidance_is_convt1_concatenated_with_the_stems() -> None:
    torch.manual_seed(1)
    net = build_network("s2d", size="tiny")
    net.eval()
    batch = tiny_batch(b=1, h=17, w=23)  # odd: the decoder crops at every skip
    with torch.no_grad():
        out = net(batch)
        fe1 = net.backbone(batch["image"], batch["sparse"]).fe1
    c0 = fe1.shape[1]
    assert out.guidance.shape == (1, 2 * c0, 17, 23) and net.guidance_channels == 2 * c0
    assert torch.equal(out.guidance[:, c0:], fe1)


def test_paper_sizes_and_official_initialisation() -> None:
    with torch.device("meta"):
        r34 = build_network("s2d")
        r18 = build_network("s2d", backbone="resnet18")
    assert r34.guidance_channels == 128
    n18 = sum(p.numel() for p in r18.parameters())
    assert abs(n18 - 16.0e6) / 16.0e6 < 0.05, n18  # docs/networks.md §2: ICRA19 r18 16.0M
    torch.manual_seed(2)
    tiny = build_network("s2d", size="tiny")
    # The official init_weights at HEAD: N(0, 1e-3) for every conv and transposed conv, the
    # ResNet stages too (N(0, 0.02) was only in its first commit).
    assert INIT_STD == 1e-3
    for name, m in tiny.named_modules():
        if isinstance(m, (torch.nn.Conv2d, torch.nn.ConvTranspose2d)) and m.weight.numel() > 500:
            std = float(m.weight.detach().std())
            assert abs(std - 1e-3) < 2e-4, (name, std)
            if m.bias is not None:
                assert not m.bias.detach().any(), name
