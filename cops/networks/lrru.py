"""LRRU: Long-short Range Recurrent Updating network (Wang et al., ICCV 2023).

LRRU (YufeiWang777/LRRU ``model/model_dcnv2.py``) does not regress depth from scratch. It
starts from a training-free dense initial depth (IP-Basic, ``cops.networks.ip_basic``) and
refines it with four *target-dependent update* (TDU) units, from long range to short range:

- a two-branch encoder (image, raw sparse LiDAR), stochastic-depth ResNet BasicBlocks,
  layers (2, 2, 2, 2, 2), channels 4bc, 8bc, 16bc, 16bc, 16bc down to 1/16; after stages 1-4
  the LiDAR feature is fused with the image feature by a concat + 3x3 conv (``Guide``);
- a transposed-conv decoder whose features at 1/8, 1/4, 1/2 (each brought to full resolution,
  2bc channels) and 1/1 (``c0``) guide the four TDUs in turn, so the first update sees the
  coarsest, widest context and the last the finest;
- TDU k (paper eq. 3-5): its input depth ``d_in`` (IP-Basic for k = 0, then the previous
  output) is *detached* and reset to the outlier-cleaned sparse depth where that has a point;
  ``BasicDepthEncoder(d_in, context)`` predicts 9 sigmoid weights and 8 offsets (the centre's
  is 0) on a 3x3 grid; the weights are made zero-sum (``w - mean(w)``, ``dkn_residual``) and

      d_out(p) = d_in(p) + b + sum_j K_j (w_j(p) - mean_j w(p)) d_in(p + p_j + dp_j(p))

  with a learnable 3x3 kernel K (init ones) and bias b (init 0) shared by the four units (the
  official ``Post_process_deconv`` parameters). Gathers are bilinear with zeros outside the
  image (``cops.networks.ops.deform_gather``, DCNv2's offset order: (dy, dx) per point).

Every stage's output is supervised (L1 + L2) with the official weights 0.8^(3-k): stages 0-2
go to ``aux_preds`` as (0.512, .), (0.64, .), (0.8, .); stage 3 is ``depth`` (weight 1).

Sizes (official configs): Mini / Tiny / Small / Base = bc 2 / 4 / 8 / 16 with final survival
probability 0.1 / 0.5 / 0.5 / 0.5; our ``tiny`` is Tiny (1.31M), ``small`` Small (5.22M),
``paper`` Base (20.84M). H and W must be multiples of 16 (``stride``; the base class pads).

Extra inputs: LRRU's data loader computes, per sample on the CPU, ``ip`` = IP-Basic
``fill_in_fast(dep, max_depth=100, extrapolate=True, blur_type="gaussian")`` and
``dep_clear`` = ``outlier_removal(dep)``. Here the network does it itself in ``_forward``
(no-grad NumPy/OpenCV round trip per sample, back to the input's device), so a caller only
passes the usual batch. Both run on the padded sparse map (the padding holds no points).

Differences from the official code:
- DCNv2 CUDA op -> ``grid_sample`` (checked against a naive bilinear loop in the tests);
- stochastic depth draws, like the official block, one Bernoulli per block and batch (without
  rescaling in training; scaled by the survival probability in eval), but a dropped block's
  residual branch is computed and multiplied by 0 instead of being skipped (and instead of
  toggling ``requires_grad`` on its convs): the forward values are the same, the dropped
  block's parameters get a zero gradient rather than none;
- ``depth_norm`` (off in every official config) is not implemented.

Guidance feature for COPS: ``c0``, the last full-resolution decoder feature (2bc channels:
32 at Base). Input normalisation conventions are the data pipeline's; depths are metres.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from cops.networks.base import DepthNetwork, NetOutput
from cops.networks.ip_basic import fill_in_fast, outlier_removal
from cops.networks.ops import deform_gather
from cops.networks.resnet import conv_bn_relu

__all__ = [
    "LRRU",
    "STAGE_WEIGHTS",
    "VARIANTS",
    "BasicDepthEncoder",
    "ResidualDeformUpdate",
    "build_lrru",
    "lrru_inputs",
]

#: variant -> (bc, final survival probability) from the official configs/train_lrru_*.yml.
VARIANTS: dict[str, tuple[int, float]] = {
    "mini": (2, 0.1),
    "tiny": (4, 0.5),
    "small": (8, 0.5),
    "base": (16, 0.5),
}

#: Our size names -> official variants.
SIZE_VARIANTS: dict[str, str] = {"paper": "base", "small": "small", "tiny": "tiny"}

#: Loss weights of the four TDU outputs, 0.8^(3-k) (the last one is ``NetOutput.depth``).
STAGE_WEIGHTS: tuple[float, ...] = tuple(0.8 ** (3 - k) for k in range(4))


def lrru_inputs(sparse: Tensor, *, max_depth: float = 100.0) -> tuple[Tensor, Tensor]:
    """LRRU's extra inputs, computed per sample on the CPU with OpenCV, without gradient.

    Args:
        sparse: (B, 1, H, W) sparse depth in metres, 0 = no point, on any device.
        max_depth: IP-Basic's inversion constant in metres (LRRU: 100).

    Returns:
        ``ip``: (B, 1, H, W) IP-Basic dense depth; ``clear``: (B, 1, H, W) the sparse depth
        without its outliers; both on ``sparse``'s device and dtype.
    """
    with torch.no_grad():
        maps = sparse.detach().to("cpu", torch.float32).numpy()  # (B, 1, H, W)
        ip = np.stack([fill_in_fast(m[0], max_depth=max_depth) for m in maps])[:, None]
        clear = np.stack([outlier_removal(m[0]) for m in maps])[:, None]
    return (
        torch.from_numpy(ip).to(sparse.device, sparse.dtype),
        torch.from_numpy(clear).to(sparse.device, sparse.dtype),
    )


def _trans(cin: int, cout: int) -> nn.Sequential:
    """The official ``Basic2dTrans``: 3x3/2 transposed conv (exact x2 upsampling), BN, ReLU."""
    return nn.Sequential(
        nn.ConvTranspose2d(cin, cout, 3, stride=2, padding=1, output_padding=1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class _Block(nn.Module):
    """BasicBlock with stochastic depth (Huang et al. 2016), the official StoDepth_BasicBlock.

    Training: with probability ``survival`` the block is relu(branch(x) + shortcut(x)), else
    relu(shortcut(x)), one draw per batch. Eval: relu(survival * branch(x) + shortcut(x)).
    ``survival=None`` is a plain block; ``act=False`` drops the final ReLU (LRRU's ``ref``).
    """

    def __init__(
        self, cin: int, cout: int, stride: int = 1, *, survival: float | None, act: bool = True
    ) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.downsample: nn.Module | None = None
        if stride != 1 or cin != cout:
            self.downsample = nn.Sequential(
                nn.Conv2d(cin, cout, 1, stride=stride, bias=False), nn.BatchNorm2d(cout)
            )
        self.survival = survival
        self.act = act

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        branch = self.bn2(self.conv2(torch.relu(self.bn1(self.conv1(x)))))
        if self.survival is not None:
            if self.training:
                # (one draw per batch; the branch is gated, not skipped: see module docstring)
                keep = (torch.rand((), device=x.device) < self.survival).to(x.dtype)
                branch = branch * keep
            else:
                branch = branch * self.survival
        out = branch + identity
        return torch.relu(out) if self.act else out


class _Guide(nn.Module):
    """LRRU's fusion: cat(lidar_feat, image_feat) -> 3x3 conv, BN, ReLU (not GuideNet's)."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv = conv_bn_relu(2 * channels, channels)

    def forward(self, lidar: Tensor, image: Tensor) -> Tensor:
        return self.conv(torch.cat([lidar, image], dim=1))


class BasicDepthEncoder(nn.Module):
    """The TDU's weight-and-offset predictor (official ``BasicDepthEncoder``).

    Two 3x3 convs on the depth, two on the context feature, concat, a 3x3 conv and a BasicBlock
    without final ReLU, then 1x1 heads: 9 sigmoid weights and 8 (dy, dx) offsets in pixels; the
    centre point's offset is fixed at zero.
    """

    def __init__(self, bc: int, kernel: int = 3) -> None:
        super().__init__()
        self.kernel = kernel
        c = 2 * bc
        self.convd1 = conv_bn_relu(1, c, bn=False)
        self.convd2 = conv_bn_relu(c, c, bn=False)
        self.convf1 = conv_bn_relu(c, c, bn=False)
        self.convf2 = conv_bn_relu(c, c, bn=False)
        self.conv = conv_bn_relu(2 * c, 2 * c, bn=False)
        self.ref = _Block(2 * c, 2 * c, survival=None, act=False)
        self.conv_weight = nn.Conv2d(2 * c, kernel * kernel, 1)
        self.conv_offset = nn.Conv2d(2 * c, 2 * (kernel * kernel - 1), 1)

    def forward(self, depth: Tensor, context: Tensor) -> tuple[Tensor, Tensor]:
        """(B, 1, H, W) depth, (B, 2bc, H, W) context -> weights (B, k*k, H, W) in (0, 1),
        offsets (B, k*k, 2, H, W)."""
        b, _, h, w = depth.shape
        d = self.convd2(self.convd1(depth))
        f = self.convf2(self.convf1(context))
        feature = self.ref(self.conv(torch.cat([d, f], dim=1)))
        weight = torch.sigmoid(self.conv_weight(feature))  # (B, 9, H, W)
        offset = self.conv_offset(feature).view(b, -1, 2, h, w)  # (B, 8, 2, H, W)
        centre = (self.kernel * self.kernel - 1) // 2
        zero = offset.new_zeros(b, 1, 2, h, w)
        offset = torch.cat([offset[:, :centre], zero, offset[:, centre:]], dim=1)  # (B, 9, 2, H, W)
        return weight, offset


class ResidualDeformUpdate(nn.Module):
    """The official ``Post_process_deconv`` with ``dkn_residual=True`` (shared by all TDUs).

    ``d + b + sum_j K_j (w_j - mean(w)) d(p + p_j + dp_j)``, K a learnable k x k kernel
    (init ones) and b a learnable bias (init 0): DCNv2 with a 1-channel input.
    """

    def __init__(self, kernel: int = 3) -> None:
        super().__init__()
        self.kernel_size = kernel
        self.weight = nn.Parameter(torch.ones(1, 1, kernel, kernel))
        self.bias = nn.Parameter(torch.zeros(1))

    def forward(self, depth: Tensor, weight: Tensor, offset: Tensor) -> Tensor:
        """(B, 1, H, W) depth, (B, k*k, H, W) weights, (B, k*k, 2, H, W) offsets -> depth."""
        weight = weight - weight.mean(dim=1, keepdim=True)  # zero-sum: a residual correction
        modulation = weight * self.weight.view(1, -1, 1, 1)  # (B, k*k, H, W)
        update = deform_gather(depth, offset, modulation, self.kernel_size) + self.bias
        return depth + update


class LRRU(DepthNetwork):
    """LRRU at base channel count ``bc`` (see the module docstring)."""

    stride = 16

    def __init__(
        self,
        *,
        bc: int = 16,
        prob: float = 0.5,
        layers: tuple[int, int, int, int, int] = (2, 2, 2, 2, 2),
        kernel: int = 3,
    ) -> None:
        super().__init__()
        c = 2 * bc  # the official ``in_channels``
        self.guidance_channels = c
        self.conv_img = conv_bn_relu(3, c, 5)
        self.conv_lidar = conv_bn_relu(1, c, 5, bn=False)

        # Survival decays linearly over the blocks from 1 to ``prob``; the image and LiDAR
        # blocks at the same depth share it but draw independently.
        n = sum(layers)
        survivals = [1.0 - (1.0 - prob) * i / max(n - 1, 1) for i in range(n)]
        widths = (2 * c, 4 * c, 8 * c, 8 * c, 8 * c)  # 4bc, 8bc, 16bc, 16bc, 16bc
        strides = (1, 2, 2, 2, 2)
        self.img_layers = nn.ModuleList()
        self.lidar_layers = nn.ModuleList()
        cin, i = c, 0
        for width, stride, blocks in zip(widths, strides, layers, strict=True):
            for branch in (self.img_layers, self.lidar_layers):
                stage = [
                    _Block(
                        cin if j == 0 else width,
                        width,
                        stride if j == 0 else 1,
                        survival=survivals[i + j],
                    )
                    for j in range(blocks)
                ]
                branch.append(nn.Sequential(*stage))
            cin, i = width, i + blocks
        self.guides = nn.ModuleList(_Guide(w) for w in widths[:4])

        # Decoder: 1/16 -> 1/8 -> 1/4 -> 1/2 -> 1/1, and each TDU's context at full resolution.
        self.layer4d = _trans(8 * c, 8 * c)
        self.upproj0 = nn.Sequential(_trans(8 * c, 4 * c), _trans(4 * c, 2 * c), _trans(2 * c, c))
        self.layer3d = _trans(8 * c, 8 * c)
        self.upproj1 = nn.Sequential(_trans(8 * c, 4 * c), _trans(4 * c, c))
        self.layer2d = _trans(8 * c, 4 * c)
        self.upproj2 = _trans(4 * c, c)
        self.layer1d = _trans(4 * c, 2 * c)
        self.conv = conv_bn_relu(2 * c, c)
        self.encoders = nn.ModuleList(BasicDepthEncoder(bc, kernel) for _ in range(4))
        self.update = ResidualDeformUpdate(kernel)
        self._init_weights()

    def _init_weights(self) -> None:
        # Official init: truncated normal (+-2 std), std = sqrt(1.3 * 2 / fan_in), on every
        # Conv2d (not the transposed convs), zero biases.
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                fan_in = m.in_channels * m.kernel_size[0] * m.kernel_size[1]
                std = (1.3 * 2.0 / fan_in) ** 0.5
                nn.init.trunc_normal_(m.weight, 0.0, std, -2 * std, 2 * std)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)

    def _forward(self, image: Tensor, sparse: Tensor, K: Tensor | None) -> NetOutput:
        ip, clear = lrru_inputs(sparse)  # (B, 1, H, W) each
        keep = (clear > 0).to(sparse.dtype)  # cleaned sparse points: preserved at every stage

        c0_img = self.conv_img(image)  # (B, 2bc, H, W)
        c0_lidar = self.conv_lidar(sparse)  # the raw sparse depth, as officially
        img, lidar = c0_img, c0_lidar
        fused: list[Tensor] = []
        for k in range(5):
            img = self.img_layers[k](img)
            lidar = self.lidar_layers[k](lidar)
            if k < 4:
                lidar = self.guides[k](lidar, img)
                fused.append(lidar)  # c1..c4: (B, 4bc, H), (8bc, H/2), (16bc, H/4), (16bc, H/8)
        c5 = img + lidar  # (B, 16bc, H/16, W/16)

        c4 = self.layer4d(c5) + fused[3]  # (B, 16bc, H/8, W/8)
        c3 = self.layer3d(c4) + fused[2]  # (B, 16bc, H/4, W/4)
        c2 = self.layer2d(c3) + fused[1]  # (B, 8bc, H/2, W/2)
        c1 = self.layer1d(c2) + fused[0]  # (B, 4bc, H, W)
        c0 = self.conv(c1) + c0_lidar  # (B, 2bc, H, W)
        contexts = (self.upproj0(c4), self.upproj1(c3), self.upproj2(c2), c0)  # long -> short

        depth = ip
        preds: list[Tensor] = []
        for encoder, context in zip(self.encoders, contexts, strict=True):
            # Each TDU starts from a detached estimate reset to the cleaned sparse points.
            d_in = ((1.0 - keep) * depth + keep * clear).detach()
            weight, offset = encoder(d_in, context)
            depth = self.update(d_in, weight, offset)  # (B, 1, H, W)
            preds.append(depth)

        return NetOutput(
            depth=preds[-1],
            guidance=c0,
            aux_preds=tuple(zip(STAGE_WEIGHTS[:-1], preds[:-1], strict=True)),
            intermediates={"ip": ip, "sparse_clean": clear},
        )


def build_lrru(
    *,
    size: str = "paper",
    variant: str | None = None,
    bc: int | None = None,
    prob: float | None = None,
    layers: tuple[int, int, int, int, int] | list[int] = (2, 2, 2, 2, 2),
) -> LRRU:
    """Build LRRU.

    Args:
        size: ``paper`` (Base, bc 16, 20.84M), ``small`` (Small, bc 8), ``tiny`` (Tiny, bc 4).
        variant: ``mini`` / ``tiny`` / ``small`` / ``base``, overriding ``size``.
        bc: base channel count, overriding ``size`` (not together with ``variant``); a bc of
            an official variant takes that variant's survival probability.
        prob: final stochastic-depth survival probability (official: 0.5; Mini 0.1).
        layers: BasicBlocks per encoder stage.
    """
    if variant is not None and bc is not None:
        raise ValueError("network lrru: give 'variant' or 'bc', not both")
    if variant is not None and variant not in VARIANTS:
        raise ValueError(
            f"network lrru: unknown variant {variant!r}; expected one of {list(VARIANTS)}"
        )
    if size not in SIZE_VARIANTS:
        raise ValueError(f"network lrru: unknown size {size!r}; expected {list(SIZE_VARIANTS)}")
    if bc is None:
        bc, official_prob = VARIANTS[variant or SIZE_VARIANTS[size]]
    else:
        if bc < 1:
            raise ValueError(f"network lrru: bc must be a positive integer, got {bc}")
        official_prob = {v[0]: v[1] for v in VARIANTS.values()}.get(bc, 0.5)
    prob = official_prob if prob is None else prob
    if not 0.0 < prob <= 1.0:
        raise ValueError(f"network lrru: prob must be in (0, 1], got {prob}")
    layers_t: Any = tuple(layers)
    if len(layers_t) != 5 or min(layers_t) < 1:
        raise ValueError(f"network lrru: layers must be 5 positive block counts, got {layers}")
    return LRRU(bc=bc, prob=prob, layers=layers_t)
