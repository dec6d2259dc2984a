"""S2D: the ICRA 2019 sparse-to-dense depth-completion network (Ma, Cavalheiro, Karaman).

"Self-supervised Sparse-to-Dense: Self-supervised Depth Completion from LiDAR and Monocular
Camera" (ICRA 2019), ``DepthCompletionNet`` of fangchangma/self-supervised-depth-completion in
its supervised ``rgbd`` mode: the network KITTI depth-completion tables call "S2D", and the
encoder-decoder NLSPN later built on (``cops.networks.nlspn_backbone``, with BN in the stems):

    fe1 = cat(stem_rgb(image) 48 ch, stem_dep(sparse) 16 ch)       (B, 64, H, W)
    fe2, fd2 = layer1 output and the shared decoder output         (B, 64, H, W) each
    convt1 = 3x3 stride-1 transposed conv(cat(fd2, fe2)) -> 64 ch   (B, 64, H, W)
    depth  = convtf 1x1(cat(convt1, fe1))                            (B, 1, H, W)

Output scaling: we predict metres, and so does the official code (its KITTI loader reads
png / 256). Its ``100 * y`` is therefore not a unit conversion but a reparametrisation: every
weight starts from N(0, 1e-3) (the official ``init_weights`` at HEAD; N(0, 0.02) is only in
its first commit, and with the x100 it would start the output at about +-16 m instead of about
+-1 m), the raw output starts near 0, and the x100 lets it reach tens of metres at Adam's step
sizes. We keep both: ``depth = 100 * convtf(.)`` with the official N(0, 1e-3) initialisation
of every conv and transposed conv (the ResNet stages too, unless ``pretrained``), in training
and evaluation alike. The official evaluation-only
``relu(100 y - 0.9) + 0.9`` (the Velodyne's ~0.9 m minimum range) becomes ``clamp(min=0)``:
MS2/ViViD's sensors give us no 0.9 m floor to rely on. Training keeps the raw output so every
pixel gets a gradient.

Other differences from the official code: the decoder crops its extra rows/columns at every
skip (NLSPN's ``_concat``) instead of requiring H and W divisible by 16; the stems are
concatenated (image, depth) where the official has (depth, image), a permutation of fe1's
channels. ``pretrained`` (off by default, as the official ``--pretrained``) copies a local
torchvision / timm ResNet's ``layer1``-``layer4``, as the official code does.

Guidance feature for COPS: ``cat(convt1, conv1)``, 128 channels at full resolution (paper
size), the input of the final 1x1 conv.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from cops.networks.base import DepthNetwork, NetOutput
from cops.networks.nlspn_backbone import (
    BACKBONE_WIDTHS,
    NLSPNBackbone,
    backbone_layers,
    convt_bn_relu,
)
from cops.networks.pretrained import apply_pretrained

__all__ = ["INIT_STD", "OUTPUT_SCALE", "S2D", "build_s2d"]

#: The official fixed output factor (see the module docstring): raw output x 100 = metres.
OUTPUT_SCALE = 100.0

#: Std of the official N(0, std) initialisation of every conv (``init_weights`` at HEAD).
INIT_STD = 1e-3


class S2D(DepthNetwork):
    """The ICRA 2019 DepthCompletionNet (see the module docstring).

    ``intermediates`` is empty: the network has one output.
    """

    def __init__(
        self, *, layers: tuple[int, int, int, int], widths: tuple[int, int, int, int]
    ) -> None:
        super().__init__()
        c0 = widths[0]
        self.backbone = NLSPNBackbone(layers=layers, widths=widths, stem_bn=True)
        self.convt1 = convt_bn_relu(2 * c0, c0, stride=1)
        self.convtf = nn.Conv2d(2 * c0, 1, 1)
        self.guidance_channels = 2 * c0
        self.apply(_official_init)

    def _forward(self, image: Tensor, sparse: Tensor, K: Tensor | None) -> NetOutput:
        feats = self.backbone(image, sparse)
        convt1 = self.convt1(torch.cat((feats.fd2, feats.fe2), dim=1))  # (B, C0, H, W)
        guidance = torch.cat((convt1, feats.fe1), dim=1)  # (B, 2 C0, H, W)
        depth = OUTPUT_SCALE * self.convtf(guidance)  # (B, 1, H, W) metres
        if not self.training:
            depth = depth.clamp(min=0)
        return NetOutput(depth=depth, guidance=guidance)


def _official_init(m: nn.Module) -> None:
    # The official init_weights, used whenever the ResNet is not ImageNet-pretrained.
    if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
        nn.init.normal_(m.weight, 0.0, INIT_STD)
        if m.bias is not None:
            nn.init.zeros_(m.bias)
    elif isinstance(m, nn.BatchNorm2d):
        nn.init.ones_(m.weight)
        nn.init.zeros_(m.bias)


def build_s2d(
    *, size: str = "paper", backbone: str | None = None, pretrained: str | None = None
) -> S2D:
    """S2D at ``size`` (paper: ResNet-34, 26.1M parameters; ResNet-18 16.0M).

    Args:
        size: "paper" (widths 64-512, ResNet-34), "small" (widths 32-256, ResNet-18) or
            "tiny" (widths 16-128, one block per stage).
        backbone: "resnet34" | "resnet18"; None = the size's default.
        pretrained: a local torchvision / timm ResNet file for ``layer1``-``layer4`` (the
            official ``--pretrained``, off by default); None = the official init throughout.
    """
    if size not in BACKBONE_WIDTHS:
        raise ValueError(f"size must be one of {sorted(BACKBONE_WIDTHS)}, got {size!r}")
    net = S2D(layers=backbone_layers(backbone, size), widths=BACKBONE_WIDTHS[size])
    apply_pretrained(net, "s2d", pretrained)
    return net
