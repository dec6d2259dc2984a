"""The S2D (ICRA 2019) / NLSPN encoder-decoder shared by S2D, NLSPN, CSPN and DySPN.

Layout (Ma et al. ICRA 2019 ``DepthCompletionNet``; Park et al. ECCV 2020 ``NLSPNModel``), for
paper widths (64, 128, 256, 512) and ResNet-34 stages (3, 4, 6, 3)::

    image  (B, 3, H, W) -> stem_rgb 3x3 -> 48 ch ┐
    sparse (B, 1, H, W) -> stem_dep 3x3 -> 16 ch ┴ cat -> fe1 (B, 64, H, W)
    fe1 -> layer1 (stride 1) -> fe2 (B, 64, H, W)
        -> layer2 -> fe3 (B, 128, H/2)  -> layer3 -> fe4 (B, 256, H/4)
        -> layer4 -> fe5 (B, 512, H/8)  -> conv6 3x3/2 -> fe6 (B, 512, H/16)
    decoder (3x3/2 transposed convs, each followed by a skip concatenation):
        dec5(fe6) -> 256 ch, H/8 ; dec4(cat(., fe5)) -> 128, H/4 ;
        dec3(cat(., fe4)) -> 64, H/2 ; dec2(cat(., fe3)) -> fd2 (B, 64, H, W)

There is no 7x7 stem and no max-pool: layer1 runs at full resolution. A stride-2 conv maps a
side n to ceil(n / 2) and a transposed conv doubles it, so the decoder may come out one row or
column larger than the skip it meets; ``concat`` crops the extra bottom/right pixels (NLSPN's
``_concat``). Any H and W therefore work and the networks built on this need no ``stride``.

``DecoderHead`` is the two-step full-resolution head NLSPN uses three times (init depth,
guidance, confidence): ``dec1(cat(fd2, fe2))`` then ``dec0(cat(., fe1))``.

Activations: the official NLSPN and S2D ``conv_bn_relu`` / ``convt_bn_relu`` end in
LeakyReLU(0.2) (their ``relu=True`` means that), DySPN's in ReLU (its LeakyReLU line is commented
out), so ``leaky`` picks the slope of every activation outside the ResNet blocks (stems,
``conv6``, decoder, the heads' first conv): 0.2, or None for ReLU.

Differences from the official code: the ResNet stages are ours (``cops.networks.resnet``, or a
caller-supplied ``make_stage`` such as DySPN's SE + stochastic-depth stages), with parameter
names equal to torchvision's inside each stage, so ImageNet ``layer1``-``layer4`` weights load
through ``cops.networks.pretrained``; without them a run is the official ``--from_scratch`` mode,
with torchvision's ResNet initialisation (Kaiming-normal fan-out) for the encoder stages.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from cops.networks.resnet import RESNET_LAYERS, conv_bn_relu, make_layer

__all__ = [
    "BACKBONE_WIDTHS",
    "BackboneFeatures",
    "DecoderHead",
    "NLSPNBackbone",
    "backbone_layers",
    "concat",
    "convt_bn_relu",
]

#: Stage widths per network size. ``paper`` is ResNet-18/34's; the others keep the layout.
BACKBONE_WIDTHS: dict[str, tuple[int, int, int, int]] = {
    "paper": (64, 128, 256, 512),
    "small": (32, 64, 128, 256),
    "tiny": (16, 32, 64, 128),
}

#: The official networks use LeakyReLU(0.2) everywhere outside the ResNet blocks.
LEAKY = 0.2


def backbone_layers(backbone: str | None, size: str) -> tuple[int, int, int, int]:
    """Blocks per stage: ``backbone`` ("resnet34" | "resnet18") or the size's default.

    Defaults: paper -> ResNet-34, small -> ResNet-18, tiny -> one block per stage.
    """
    if backbone is None:
        return {"paper": RESNET_LAYERS["resnet34"], "small": RESNET_LAYERS["resnet18"]}.get(
            size, (1, 1, 1, 1)
        )
    if backbone not in RESNET_LAYERS:
        raise ValueError(f"backbone must be one of {sorted(RESNET_LAYERS)}, got {backbone!r}")
    return RESNET_LAYERS[backbone]


def convt_bn_relu(
    cin: int, cout: int, *, stride: int = 2, bn: bool = True, leaky: float | None = LEAKY
) -> nn.Sequential:
    """3x3 transposed conv (doubles H and W at stride 2), BN, LeakyReLU(``leaky``) or ReLU."""
    layers: list[nn.Module] = [
        nn.ConvTranspose2d(
            cin, cout, 3, stride=stride, padding=1, output_padding=stride - 1, bias=not bn
        )
    ]
    if bn:
        layers.append(nn.BatchNorm2d(cout))
    layers.append(nn.LeakyReLU(leaky, inplace=True) if leaky else nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


def concat(fd: Tensor, fe: Tensor) -> Tensor:
    """cat((fd, fe), dim=1) after cropping fd's extra bottom rows / right columns to fe's size."""
    h, w = fe.shape[-2:]
    return torch.cat((fd[..., :h, :w], fe), dim=1)


@dataclass(frozen=True)
class BackboneFeatures:
    """The full-resolution features the heads read.

    Attributes:
        fe1: (B, C0, H, W) stem output, cat(rgb stem, depth stem).
        fe2: (B, C0, H, W) layer1 output.
        fd2: (B, C0, H, W) last shared decoder feature.
    """

    fe1: Tensor
    fe2: Tensor
    fd2: Tensor


class NLSPNBackbone(nn.Module):
    """The S2D/NLSPN encoder and shared decoder (see the module docstring).

    Args:
        layers: blocks per ResNet stage, e.g. ``RESNET_LAYERS["resnet34"]``.
        widths: stage widths (C0, C1, C2, C3); the stems give 3/4 C0 (image) + 1/4 C0 (depth).
        stem_bn: BN after the stem convs (S2D has it; NLSPN does not).
        make_stage: ``(cin, cout, blocks, stride) -> nn.Module`` building one ResNet stage.
        leaky: LeakyReLU slope of the stems, ``conv6`` and the decoder (NLSPN, S2D: 0.2);
            None = ReLU (DySPN).

    ``channels`` is C0: the width of fe1, fe2 and fd2.
    """

    def __init__(
        self,
        *,
        layers: Sequence[int] = RESNET_LAYERS["resnet34"],
        widths: Sequence[int] = BACKBONE_WIDTHS["paper"],
        stem_bn: bool = False,
        make_stage: Callable[[int, int, int, int], nn.Module] = make_layer,
        leaky: float | None = LEAKY,
    ) -> None:
        super().__init__()
        c0, c1, c2, c3 = widths
        dep = c0 // 4
        self.channels = c0
        self.stem_rgb = conv_bn_relu(3, c0 - dep, 3, bn=stem_bn, leaky=leaky)
        self.stem_dep = conv_bn_relu(1, dep, 3, bn=stem_bn, leaky=leaky)
        self.layer1 = make_stage(c0, c0, layers[0], 1)  # 1/1
        self.layer2 = make_stage(c0, c1, layers[1], 2)  # 1/2
        self.layer3 = make_stage(c1, c2, layers[2], 2)  # 1/4
        self.layer4 = make_stage(c2, c3, layers[3], 2)  # 1/8
        self.conv6 = conv_bn_relu(c3, c3, 3, stride=2, leaky=leaky)  # 1/16
        self.dec5 = convt_bn_relu(c3, c3 // 2, leaky=leaky)  # 1/8
        self.dec4 = convt_bn_relu(c3 // 2 + c3, c2 // 2, leaky=leaky)  # 1/4
        self.dec3 = convt_bn_relu(c2 // 2 + c2, c1 // 2, leaky=leaky)  # 1/2
        self.dec2 = convt_bn_relu(c1 // 2 + c1, c0, leaky=leaky)  # 1/1
        for stage in (self.layer1, self.layer2, self.layer3, self.layer4):
            _torchvision_resnet_init(stage)

    def forward(self, image: Tensor, sparse: Tensor) -> BackboneFeatures:
        fe1 = torch.cat((self.stem_rgb(image), self.stem_dep(sparse)), dim=1)  # (B, C0, H, W)
        fe2 = self.layer1(fe1)  # (B, C0, H, W)
        fe3 = self.layer2(fe2)  # (B, C1, H/2, W/2)
        fe4 = self.layer3(fe3)  # (B, C2, H/4, W/4)
        fe5 = self.layer4(fe4)  # (B, C3, H/8, W/8)
        fe6 = self.conv6(fe5)  # (B, C3, H/16, W/16)
        fd5 = self.dec5(fe6)  # (B, C3/2, H/8, W/8)
        fd4 = self.dec4(concat(fd5, fe5))  # (B, C2/2, H/4, W/4)
        fd3 = self.dec3(concat(fd4, fe4))  # (B, C1/2, H/2, W/2)
        fd2 = self.dec2(concat(fd3, fe3))  # (B, C0, H', W') with H' >= H
        h, w = fe1.shape[-2:]
        return BackboneFeatures(fe1=fe1, fe2=fe2, fd2=fd2[..., :h, :w])


class DecoderHead(nn.Module):
    """NLSPN's two-step full-resolution head.

    ``feature = dec1(cat(fd2, fe2))`` (3x3 conv, BN, LeakyReLU(``leaky``) or ReLU) and
    ``out = act(dec0(cat(feature, fe1)))`` (3x3 conv with bias, no BN).

    Args:
        channels: C0 of the backbone (the width of fd2, fe2 and fe1).
        mid: width of ``feature``.
        out: output channels.
        act: "none", "leaky" (LeakyReLU(0.2): NLSPN's init depth, whose official
            ``conv_bn_relu(relu=True)`` means LeakyReLU), "relu" or "sigmoid" (confidence).
        leaky: slope of ``dec1``'s activation (0.2); None = ReLU (DySPN).
    """

    def __init__(
        self,
        channels: int,
        mid: int,
        out: int,
        *,
        act: str = "none",
        leaky: float | None = LEAKY,
    ) -> None:
        super().__init__()
        if act not in ("none", "leaky", "relu", "sigmoid"):
            raise ValueError(f"act must be 'none', 'leaky', 'relu' or 'sigmoid', got {act!r}")
        self.dec1 = conv_bn_relu(2 * channels, mid, 3, leaky=leaky)
        self.dec0 = nn.Conv2d(mid + channels, out, 3, padding=1)
        self.act = act

    def forward(self, feats: BackboneFeatures) -> tuple[Tensor, Tensor]:
        """-> (feature (B, mid, H, W), out (B, out, H, W))."""
        feature = self.dec1(torch.cat((feats.fd2, feats.fe2), dim=1))
        out = self.dec0(torch.cat((feature, feats.fe1), dim=1))
        if self.act == "leaky":
            out = F.leaky_relu(out, LEAKY)
        elif self.act == "relu":
            out = torch.relu(out)
        elif self.act == "sigmoid":
            out = torch.sigmoid(out)
        return feature, out


def _torchvision_resnet_init(module: nn.Module) -> None:
    # torchvision's ResNet init, which the official code gets with --from_scratch.
    for m in module.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        elif isinstance(m, nn.BatchNorm2d):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)
