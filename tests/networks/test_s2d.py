"""S2D (ICRA 2019): output scaling, the guidance feature, the ResNet-18 option, loading an
official checkpoint."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from cops.networks import build_network
from cops.networks.resnet import make_layer
from cops.networks.s2d import INIT_STD, OUTPUT_SCALE, S2D, from_official_state_dict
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


# --- Loading an official checkpoint ----------------------------------------------------------


def _conv(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    # The official conv_bn_relu(kernel_size=3, padding=1): conv, BN, LeakyReLU(0.2).
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.LeakyReLU(0.2)
    )


def _convt(cin: int, cout: int, stride: int = 2) -> nn.Sequential:
    # The official convt_bn_relu(kernel_size=3, padding=1, output_padding=stride - 1).
    return nn.Sequential(
        nn.ConvTranspose2d(cin, cout, 3, stride, 1, stride - 1, bias=False),
        nn.BatchNorm2d(cout),
        nn.LeakyReLU(0.2),
    )


class _OfficialLayout(nn.Module):
    """The official ``DepthCompletionNet`` in ``rgbd`` mode, module names and channel order
    included, at any widths: fe1 = cat(depth stem, image stem), the ResNet stages under
    ``conv2``-``conv5`` with torchvision's names, a decoder without crops (H, W divisible by
    16). ``forward`` returns the training-mode ``100 y`` (no evaluation floor)."""

    def __init__(self, layers: tuple[int, int, int, int], widths: tuple[int, ...]) -> None:
        super().__init__()
        c0, c1, c2, c3 = widths
        self.conv1_d = _conv(1, c0 // 4)
        self.conv1_img = _conv(3, c0 - c0 // 4)
        self.conv2 = make_layer(c0, c0, layers[0], 1)
        self.conv3 = make_layer(c0, c1, layers[1], 2)
        self.conv4 = make_layer(c1, c2, layers[2], 2)
        self.conv5 = make_layer(c2, c3, layers[3], 2)
        self.conv6 = _conv(c3, c3, stride=2)
        self.convt5 = _convt(c3, c3 // 2)
        self.convt4 = _convt(c3 // 2 + c3, c2 // 2)
        self.convt3 = _convt(c2 // 2 + c2, c1 // 2)
        self.convt2 = _convt(c1 // 2 + c1, c0)
        self.convt1 = _convt(2 * c0, c0, stride=1)
        self.convtf = nn.Sequential(nn.Conv2d(2 * c0, 1, 1))

    def forward(self, rgb: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
        conv1 = torch.cat((self.conv1_d(d), self.conv1_img(rgb)), 1)
        conv2 = self.conv2(conv1)
        conv3 = self.conv3(conv2)
        conv4 = self.conv4(conv3)
        conv5 = self.conv5(conv4)
        y = self.convt5(self.conv6(conv5))
        y = self.convt4(torch.cat((y, conv5), 1))
        y = self.convt3(torch.cat((y, conv4), 1))
        y = self.convt2(torch.cat((y, conv3), 1))
        y = self.convt1(torch.cat((y, conv2), 1))
        return 100 * self.convtf(torch.cat((y, conv1), 1))


#: The official module names -> ours, written out independently of the function under test.
_RENAMED = {
    "conv1_d.": "backbone.stem_dep.",
    "conv1_img.": "backbone.stem_rgb.",
    **{f"conv{i + 1}.": f"backbone.layer{i}." for i in range(1, 5)},
    "conv6.": "backbone.conv6.",
    **{f"convt{i}.": f"backbone.dec{i}." for i in range(2, 6)},
    "convt1.": "convt1.",
    "convtf.0.": "convtf.",
}


def _official_checkpoint() -> tuple[_OfficialLayout, dict[str, torch.Tensor]]:
    # Two blocks in layer1, so that the order is carried through a block-to-block shortcut.
    torch.manual_seed(5)
    ref = _OfficialLayout((2, 1, 1, 1), (16, 32, 64, 128)).double()
    g = torch.Generator().manual_seed(6)
    with torch.no_grad():  # every tensor random, the BN statistics included
        for name, t in ref.state_dict().items():
            if name.endswith("running_var"):
                t.copy_(0.5 + 1.5 * torch.rand(t.shape, generator=g))
            elif name.endswith(("running_mean", "bias")):
                t.copy_(0.2 * torch.randn(t.shape, generator=g))
            elif t.dim() == 1:  # BN weight
                t.copy_(1.0 + 0.3 * torch.randn(t.shape, generator=g))
            elif t.dim() > 1:
                t.copy_(torch.randn(t.shape, generator=g) / (t[0].numel() ** 0.5))
    return ref, {"module." + k: v.clone() for k, v in ref.state_dict().items()}


def _rel_l2(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).norm() / b.norm())


def test_official_checkpoint_loads_through_the_layer1_permutation() -> None:
    ref, official = _official_checkpoint()  # as saved by DataParallel: "module." keys
    batch = tiny_batch(b=2, h=32, w=48)
    image, sparse = batch["image"].double(), batch["sparse"].double()  # type: ignore[attr-defined]
    ours = S2D(layers=(2, 1, 1, 1), widths=(16, 32, 64, 128)).double()
    ours.load_state_dict(from_official_state_dict(official))  # strict: every key, every shape
    ref.eval()
    ours.eval()
    with torch.no_grad():
        want = ref(image, sparse)
        got = OUTPUT_SCALE * ours.convtf(ours({"image": image, "sparse": sparse}).guidance)
        assert _rel_l2(got, want) < 1e-12, _rel_l2(got, want)
        ref.train()  # batch statistics: the same in both layouts
        ours.train()
        assert _rel_l2(ours({"image": image, "sparse": sparse}).depth, ref(image, sparse)) < 1e-12

    # The former docs/networks.md mapping, only layer1.0.conv1's input channels permuted, is
    # not enough: layer1's identity shortcuts carry fe1's order into fe2.
    perm = torch.cat((torch.arange(4, 16), torch.arange(4)))
    state = {k.removeprefix("module."): v for k, v in official.items()}
    old = {
        new + k.removeprefix(old): v
        for k, v in state.items()
        for old, new in _RENAMED.items()
        if k.startswith(old)
    }
    assert old.keys() == from_official_state_dict(official).keys()
    old["backbone.layer1.0.conv1.weight"] = state["conv2.0.conv1.weight"][:, perm]
    ours.load_state_dict(old)
    ref.eval()
    ours.eval()
    with torch.no_grad():
        want = ref(image, sparse)
        got = OUTPUT_SCALE * ours.convtf(ours({"image": image, "sparse": sparse}).guidance)
    assert _rel_l2(got, want) > 0.05, _rel_l2(got, want)


def test_official_state_dict_rejects_other_networks() -> None:
    _, official = _official_checkpoint()
    with pytest.raises(ValueError, match="conv1_img"):
        from_official_state_dict({k: v for k, v in official.items() if "conv1_img" not in k})
    with pytest.raises(ValueError, match=r"'fc\.weight' is not a parameter"):
        from_official_state_dict({**official, "fc.weight": torch.zeros(1, 1)})
