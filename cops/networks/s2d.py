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
channels that layer1's identity shortcuts carry on into fe2, so an official checkpoint loads
only through ``from_official_state_dict``. ``pretrained`` (off by default, as the official
``--pretrained``) copies a local torchvision / timm ResNet's ``layer1``-``layer4``, as the
official code does.

Guidance feature for COPS: ``cat(convt1, conv1)``, 128 channels at full resolution (paper
size), the input of the final 1x1 conv.
"""

from __future__ import annotations

import re
from collections.abc import Mapping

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

__all__ = ["INIT_STD", "OUTPUT_SCALE", "S2D", "build_s2d", "from_official_state_dict"]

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


#: Official ``DepthCompletionNet`` module -> ours (the ResNet stages keep torchvision's names).
_OFFICIAL_PREFIXES: dict[str, str] = {
    "conv1_d.": "backbone.stem_dep.",
    "conv1_img.": "backbone.stem_rgb.",
    "conv2.": "backbone.layer1.",
    "conv3.": "backbone.layer2.",
    "conv4.": "backbone.layer3.",
    "conv5.": "backbone.layer4.",
    "conv6.": "backbone.conv6.",
    "convt5.": "backbone.dec5.",
    "convt4.": "backbone.dec4.",
    "convt3.": "backbone.dec3.",
    "convt2.": "backbone.dec2.",
    "convt1.": "convt1.",
    "convtf.0.": "convtf.",
}


def from_official_state_dict(state: Mapping[str, Tensor]) -> dict[str, Tensor]:
    """An official ``DepthCompletionNet`` (``rgbd``, ResNet-18/34) state dict in our names.

    ``state`` is what the official training script saves under ``"model"`` (DataParallel's
    ``module.`` prefix is dropped if present). Load the result with
    ``S2D.load_state_dict(..., strict=True)`` into an S2D of the same widths and blocks: its
    training-mode output is then the official training-mode ``100 y`` (evaluation differs only
    in the floor, module docstring).

    Besides the renaming, our fe1 = cat(image stem, depth stem) holds the official
    cat(depth stem, image stem) in another channel order, and layer1's identity shortcuts add
    fe1 to every block's output, so the same order runs through layer1 into fe2. Every tensor
    on that path is permuted, and nothing else:

    - inputs from fe1: each layer1 block's ``conv1`` (the stream entering it is in our order)
      and the fe1 half of ``convtf``;
    - outputs onto the stream: each layer1 block's ``conv2`` and ``bn2`` (weight, bias,
      running statistics), so that the residual sum stays in our order;
    - inputs from fe2: layer2's first ``conv1`` and ``downsample.0``, and the fe2 half of
      ``convt1`` (a transposed conv: its input channels are dim 0).

    The stems, layer1's ``bn1``, layer2 onwards and the decoder are copied as they are.

    Raises:
        ValueError: a key outside the official ``rgbd`` network, or no depth/image stem.
    """
    state = {k.removeprefix("module."): v for k, v in state.items()}
    if "conv1_d.0.weight" not in state or "conv1_img.0.weight" not in state:
        raise ValueError("not an official rgbd DepthCompletionNet: no conv1_d / conv1_img stem")
    dep = state["conv1_d.0.weight"].shape[0]  # official fe1 = cat(depth dep ch, image c0 - dep)
    c0 = dep + state["conv1_img.0.weight"].shape[0]
    # Our fe1 channel i is the official channel perm[i]: the image channels, then the depth ones.
    perm = torch.cat((torch.arange(dep, c0), torch.arange(dep)))
    out: dict[str, Tensor] = {}
    for key, value in state.items():
        prefix = next((p for p in _OFFICIAL_PREFIXES if key.startswith(p)), None)
        if prefix is None:
            raise ValueError(f"{key!r} is not a parameter of the official rgbd DepthCompletionNet")
        ours = _OFFICIAL_PREFIXES[prefix] + key.removeprefix(prefix)
        out[ours] = _to_our_channel_order(ours, value, perm, c0)
    return out


def _to_our_channel_order(key: str, value: Tensor, perm: Tensor, c0: int) -> Tensor:
    # See from_official_state_dict: which tensors sit on the fe1 -> layer1 -> fe2 path.
    if value.dim() == 0:  # BatchNorm's num_batches_tracked
        return value
    half = torch.cat((torch.arange(c0), c0 + perm))  # (other c0 channels, then fe1 / fe2)
    if re.fullmatch(r"backbone\.layer1\.\d+\.conv1\.weight", key) or key in (
        "backbone.layer2.0.conv1.weight",
        "backbone.layer2.0.downsample.0.weight",
    ):
        return value[:, perm]
    if re.fullmatch(r"backbone\.layer1\.\d+\.(conv2\.weight|bn2\.\w+)", key):
        return value[perm]
    if key == "convtf.weight":
        return value[:, half]
    if key == "convt1.0.weight":
        return value[half]
    return value
