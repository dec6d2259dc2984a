"""GuideNet: guided dynamic convolution from image features into a LiDAR encoder.

Tang, Tian, Feng, Li, Tan, "Learning Guided Convolutional Network for Depth Completion",
IEEE TIP 2020; official code kakaxi314/GuideNet ``models.py`` (``GN``, ``GNS``). Layout at
``bc = 16`` (c = 2 bc = 32), every stage two ResNet BasicBlocks::

    image  (B, 3, H, W) -> 5x5 conv-BN-ReLU -> c0_img (c, H)
        stages 1..5 (stride 2): 2c, 4c, 8c, 8c, 8c channels at H/2 .. H/32 -> c1_img .. c5_img
        image decoder (3x3/2 transposed conv-BN-ReLU, additive skips):
            mix4 = up(c5_img) + c4_img ; mix3 = up(mix4) + c3_img ; ... ; mix1 = up(mix2) + c1_img
    sparse (B, 1, H, W) -> 5x5 conv-ReLU -> c0_dep (c, H)
        for s in 1..4: c_s = Guide_s(stage_s(c_{s-1}), mix_s)   (guided dynamic convolution)
        c5 = c5_img + stage_5(c4)
    depth decoder: d5 = c5 ; d_{s-1} = up(d_s) + c_{s-1} (c0 = c0_dep) -> c0 (c, H)
    ref(c0) = BasicBlock without the final ReLU -> 3x3 conv -> depth (B, 1, H, W)

Guided dynamic convolution (``GuidedConv``; the official ``Guide``), on the concatenation
``x = cat(depth feature, image feature)``:

1. spatially variant, channel-wise: a 3x3 conv-ReLU then a ``weight_ks`` x ``weight_ks`` conv
   produce a 3x3 kernel per pixel and channel (9C channels), applied with
   ``cops.networks.ops.local_conv`` (the official CUDA ``Conv2dLocal``, zero padding),
   then BN-ReLU;
2. content adaptive, cross-channel: a 3x3 conv-ReLU, a global average pool and a 1x1 conv give
   a C x C matrix per image, applied to every pixel with ``bmm``; then BN-ReLU and a 3x3
   conv-BN-ReLU.

Variants: ``gn`` (``weight_ks = 3``, 73.5M parameters at paper size) and ``gns``
(``weight_ks = 1``, 62.6M; the README's slightly better one).

Guidance feature (docs/networks.md §1.4): ``ref(c0)``, 2bc channels at full resolution, the
feature the depth head reads.

Differences from the official code:

- ``Conv2dLocal`` (CUDA) is ``F.unfold`` based (``local_conv``; exact, parity-tested against a
  naive loop in ``tests/networks/test_guidenet.py``); PyTorch-Encoding's SyncBatchNorm is
  ``nn.BatchNorm2d``.
- Five stride-2 stages with additive skips need H and W divisible by 32 (``stride = 32``): the
  base class pads the inputs and crops the outputs, so any size works.
- Initialisation as the official ``_initialize_weights`` (every ``Conv2d``, not the transposed
  ones, truncated normal at 2 std with std = sqrt(1.3 * 2 / fan_in), biases zero; drawn with
  ``nn.init.trunc_normal_`` instead of scipy so the builder also works on the meta device),
  except the last conv of each kernel generator and of each mixing head: zero weights and an
  identity bias (``GuidedConv.init_identity``), so every guided conv starts as the identity.
  Why: the guided conv is cubic in its input (kernels and mixing matrix both scale with it),
  so with BatchNorm's initial running statistics an untrained official GuideNet overflows to
  NaN in eval mode (measured: 1e4, 1e11, 1e33, then NaN after the four guides, at any input
  depth scale). Training mode normalises, so the trained network is unaffected; BP-Net (same
  authors) starts its generated kernels as the identity the same way. Early in training the
  eval-mode output can still be far off (measured on the contract scenes at 64x160, Adam
  lr 1e-3: eval smooth-L1 36 at step 0, 1e9 at step 10, 22 = the training loss by step 40), because
  the running statistics lag behind the guides' fast-growing activations; validation numbers
  of the first few dozen steps mean little for GuideNet.
- The official loss is a masked MSE (mean over all pixels of ((gt > 1e-3) (pred - gt))^2); the
  benchmark trains every network with the shared base loss, and ``cops.losses.masked_mse`` is
  the official one as an option. The official recipe: AdamW lr 1e-3, wd 0.05, MultiStepLR at
  epochs 5/10/15 (gamma 0.5), 20 epochs, batch 8.

Test time: the official ``test.py`` runs with ``tta: true`` (both configs), averaging in a
left-right flipped pass; ``official_test_flip`` makes that the default of
``cops.networks.predict_depth`` (``network.test_flip: null``). No ImageNet weights: the official
trains from scratch and its encoder is not an ImageNet ResNet, so there is no ``pretrained``
(docs/networks.md §1.7).

Sizes: ``paper`` bc 16, blocks (2, 2, 2, 2, 2); ``small`` bc 8, same blocks; ``tiny`` bc 3, one
block per stage (1.3M parameters for GN; bc 4 would be 2.4M, over the 2M tiny budget, because
the guided convs' kernel generators grow as 9C^2 and their mixing heads as C^3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from cops.networks.base import DepthNetwork, NetOutput
from cops.networks.ops import local_conv
from cops.networks.resnet import BasicBlock, conv_bn_relu, make_layer

__all__ = ["VARIANTS", "GuideNet", "GuidedConv", "build_guidenet"]

#: variant -> weight_ks, the kernel size of the conv that generates the per-pixel kernels.
VARIANTS: dict[str, int] = {"gn": 3, "gns": 1}


@dataclass(frozen=True)
class _Size:
    bc: int
    blocks: tuple[int, int, int, int, int]


_SIZES: dict[str, _Size] = {
    "paper": _Size(bc=16, blocks=(2, 2, 2, 2, 2)),
    "small": _Size(bc=8, blocks=(2, 2, 2, 2, 2)),
    "tiny": _Size(bc=3, blocks=(1, 1, 1, 1, 1)),
}


def _conv_relu(cin: int, cout: int) -> nn.Sequential:
    """3x3 conv with bias, ReLU (the official ``Basic2d`` without a norm layer)."""
    return conv_bn_relu(cin, cout, 3, bn=False)


def _up(cin: int, cout: int) -> nn.Sequential:
    """3x3 stride-2 transposed conv (exactly doubles H and W), BN, ReLU."""
    return nn.Sequential(
        nn.ConvTranspose2d(cin, cout, 3, stride=2, padding=1, output_padding=1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class _LinearOutBlock(BasicBlock):
    """A BasicBlock whose sum is not rectified (GuideNet's ``ref``, ``act=False``)."""

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        return self.bn2(self.conv2(out)) + identity


class GuidedConv(nn.Module):
    """Guided dynamic convolution: per-pixel channel-wise 3x3 kernels, then per-image mixing.

    Args:
        channels: C, channels of the depth feature (input and output).
        guide_channels: channels of the image feature that generates the kernels.
        weight_ks: kernel size of the conv that outputs the per-pixel kernels (3 GN, 1 GNS).
    """

    kernel = 3  # the dynamic kernels are 3x3

    def __init__(self, channels: int, guide_channels: int, *, weight_ks: int) -> None:
        super().__init__()
        cin = channels + guide_channels
        k2 = self.kernel * self.kernel
        self.kernels = nn.Sequential(
            _conv_relu(cin, channels),
            nn.Conv2d(channels, channels * k2, weight_ks, padding=weight_ks // 2),
        )
        self.mixing = nn.Sequential(
            _conv_relu(cin, channels),
            nn.AdaptiveAvgPool2d(1),
            nn.Conv2d(channels, channels * channels, 1),
        )
        self.local_bn = nn.BatchNorm2d(channels)
        self.mix_bn = nn.BatchNorm2d(channels)
        self.relu = nn.ReLU(inplace=True)
        self.out = conv_bn_relu(channels, channels)

    def init_identity(self) -> None:
        """Start as the identity: delta kernels (centre tap 1) and identity mixing matrices.

        The generators' last convs get zero weights and a bias that encodes the identity, so
        the module is a plain conv-BN-ReLU stack until training moves them; their gradients
        are non-zero from the first step.
        """
        gen, mixer = self.kernels[1], self.mixing[2]
        assert isinstance(gen, nn.Conv2d) and isinstance(mixer, nn.Conv2d)
        assert gen.bias is not None and mixer.bias is not None
        c = self.local_bn.num_features
        k2 = self.kernel * self.kernel
        with torch.no_grad():
            nn.init.zeros_(gen.weight)
            delta = torch.zeros(c, k2, device=gen.bias.device, dtype=gen.bias.dtype)
            delta[:, k2 // 2] = 1.0
            gen.bias.copy_(delta.flatten())  # channel c * 9 + j is tap j of channel c
            nn.init.zeros_(mixer.weight)
            eye = torch.eye(c, device=mixer.bias.device, dtype=mixer.bias.dtype)
            mixer.bias.copy_(eye.flatten())  # channel o * C + i is M[o, i]

    def forward(self, x: Tensor, guide: Tensor) -> Tensor:
        """x: (B, C, H, W) depth feature; guide: (B, Cg, H, W) image feature -> (B, C, H, W)."""
        b, c, h, w = x.shape
        xg = torch.cat([x, guide], dim=1)  # (B, C + Cg, H, W)
        kernels = self.kernels(xg).view(b, c, self.kernel**2, h, w)  # (B, C, 9, H, W)
        mix = self.mixing(xg).view(b, c, c)  # (B, C_out, C_in), one matrix per image
        y = self.relu(self.local_bn(local_conv(x, kernels, self.kernel)))  # (B, C, H, W)
        y = torch.bmm(mix, y.reshape(b, c, h * w)).view(b, c, h, w)  # cross-channel 1x1
        return self.out(self.relu(self.mix_bn(y)))


class GuideNet(DepthNetwork):
    """GuideNet (GN / GNS); see the module docstring for the layout.

    Args:
        bc: base channels (16 in the paper); feature widths are 2bc .. 16bc.
        blocks: BasicBlocks in each of the five stride-2 stages (both branches).
        weight_ks: 3 for GN, 1 for GNS.
    """

    stride = 32
    official_test_flip = True  # the official test.py runs with tta: true (GN.yaml, GNS.yaml)

    def __init__(self, *, bc: int, blocks: tuple[int, ...], weight_ks: int) -> None:
        super().__init__()
        if len(blocks) != 5:
            raise ValueError(f"guidenet: blocks must list 5 stages, got {len(blocks)}")
        c = 2 * bc
        widths = (c, 2 * c, 4 * c, 8 * c, 8 * c, 8 * c)  # c0 .. c5: 32, 64, 128, 256, 256, 256
        self.guidance_channels = c

        self.img_stem = conv_bn_relu(3, c, 5)
        self.img_stages = nn.ModuleList(
            make_layer(widths[s], widths[s + 1], blocks[s], stride=2) for s in range(5)
        )
        # img_up[s] maps level s+2 to level s+1: it makes mix_{s+1} for s = 0..3.
        self.img_up = nn.ModuleList(_up(widths[s + 2], widths[s + 1]) for s in range(4))

        self.dep_stem = conv_bn_relu(1, c, 5, bn=False)
        self.dep_stages = nn.ModuleList(
            make_layer(widths[s], widths[s + 1], blocks[s], stride=2) for s in range(5)
        )
        self.guides = nn.ModuleList(
            GuidedConv(widths[s + 1], widths[s + 1], weight_ks=weight_ks) for s in range(4)
        )
        # dep_up[s] maps level s+1 to level s, s = 0..4.
        self.dep_up = nn.ModuleList(_up(widths[s + 1], widths[s]) for s in range(5))

        self.ref = _LinearOutBlock(c, c)
        self.head = nn.Conv2d(c, 1, 3, padding=1)
        self._init_weights()

    def _init_weights(self) -> None:
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                fan_in = m.in_channels // m.groups * m.kernel_size[0] * m.kernel_size[1]
                std = math.sqrt(1.3 * 2.0 / fan_in)
                nn.init.trunc_normal_(m.weight, std=std, a=-2.0 * std, b=2.0 * std)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
        for guide in self.guides:
            assert isinstance(guide, GuidedConv)
            guide.init_identity()

    def _forward(self, image: Tensor, sparse: Tensor, K: Tensor | None) -> NetOutput:
        # Image branch and its decoder: mix[s] is the guide for depth stage s (s = 1..4).
        img = [self.img_stem(image)]  # c0_img (B, c, H, W)
        for stage in self.img_stages:
            img.append(stage(img[-1]))  # c1_img .. c5_img, H/2 .. H/32
        mix: dict[int, Tensor] = {}
        x = img[5]
        for s in (4, 3, 2, 1):
            x = self.img_up[s - 1](x) + img[s]  # (B, widths[s], H/2^s, W/2^s)
            mix[s] = x

        # Depth branch, guided after stages 1..4.
        skips = [self.dep_stem(sparse)]  # c0_dep (B, c, H, W)
        x = skips[0]
        for s in range(1, 5):
            x = self.guides[s - 1](self.dep_stages[s - 1](x), mix[s])
            skips.append(x)  # c_s, the guided feature
        x = img[5] + self.dep_stages[4](x)  # c5 (B, 8c, H/32, W/32)

        for s in (4, 3, 2, 1, 0):
            x = self.dep_up[s](x) + skips[s]  # back to (B, widths[s], H/2^s, W/2^s)
        feat = self.ref(x)  # (B, c, H, W): the guidance feature
        depth = self.head(feat)  # (B, 1, H, W) metres
        return NetOutput(depth=depth, guidance=feat)


def build_guidenet(*, size: str = "paper", variant: str = "gn") -> GuideNet:
    """GuideNet at ``size`` (paper / small / tiny); ``variant`` ``gn`` (weight_ks 3) or ``gns``."""
    if variant not in VARIANTS:
        raise ValueError(f"guidenet: unknown variant {variant!r}; expected one of {list(VARIANTS)}")
    if size not in _SIZES:
        raise ValueError(f"guidenet: unknown size {size!r}; expected one of {list(_SIZES)}")
    cfg = _SIZES[size]
    return GuideNet(bc=cfg.bc, blocks=cfg.blocks, weight_ks=VARIANTS[variant])
