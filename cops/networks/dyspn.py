"""DySPN: Dynamic Spatial Propagation Network (Lin et al., AAAI 2022), the "naive" 7x7 design.

The S2D/NLSPN encoder-decoder (``cops.networks.nlspn_backbone``) with SE + stochastic-depth
ResNet blocks, one full-resolution head packing 48 + 4T + 2 channels, and T = 6 iterations of
propagation over a 7x7 neighbourhood split by distance into three rings (8 + 16 + 24
neighbours), mixed by per-iteration dynamic attention (paper section 3, "dynamic spatial
propagation"; Kyakaka/DySPN ``Dynamic_7x7_naivev2``, docs/networks.md §6):

    R_r(h)(p)  = sum_{i in ring r} w_i(p - d_i) h(p - d_i)          ring sums, r = 3, 5, 7
    A_r(p)     = sum_i |w_i(p - d_i)|,  G_r(p) = sum_i w_i(p - d_i)  (A_4 = G_4 = 1)
    S          = sum_k a_k^t A_k + 1e-4
    h_{t+1}    = (a0 R_3(h) + a1 R_5(h) + a2 R_7(h) + a3 h + (S - sum_k a_k^t G_k) h0) / S

where a^t = sigmoid(attention channels 4t..4t+3) and h0 is the initial depth, so the weights
(all five terms) sum to 1 and the h0 weight ``(sum_r a_r (A_r - G_r) + 1e-4) / S >= 0`` is the
paper's "diffusion suppression" of the attenuated rings. After every iteration the LiDAR
pixels are pulled towards the measurement by the confidence c = sigmoid(conf):
``h = (1 - m c) h + m c sparse`` with m = [sparse > 0].

Ring convention (the official ``edge_sum`` convolutions, as a gather): ring channel i pairs
with offset d_i, the i-th cell of the ring in row-major order relative to the centre, and both
its weight and its depth are read at the *sending* pixel p - d_i. Zero padding means a
neighbour outside the image adds nothing to R, A or G.

Backbone blocks: ``SEStoDepthBlock`` (a torchvision BasicBlock with a squeeze-excitation of
reduction 4 on the residual branch) with survival probability decaying linearly from 1.0 at
the first block to 0.5 at the last (``se_resnet34_StoDepth_lineardecay``). In training the
residual branch of a block is kept or dropped for the whole batch, and a dropped branch is
not computed, as officially (its BatchNorm statistics do not move and its parameters get no
gradient, so an optimiser leaves them alone); in evaluation it is scaled by its survival
probability, so eval is deterministic.

Activations: ReLU everywhere outside the ResNet blocks (stems, ``conv6``, decoder, the head's
first conv), as the official ``DySPN/common.py`` (its LeakyReLU(0.2) line is commented out);
the shared backbone is built with ``leaky=None`` for that.

ImageNet weights: the official default loads torchvision's ResNet-34 into the SE stages with
``strict=False``; ``pretrained`` names that file locally (``cops.networks.pretrained``):
``layer1``-``layer4`` are copied, the squeeze-excitation layers keep their initialisation.

Differences from the official code: without ``pretrained`` the encoder starts from scratch.
The head's channel order is the official one (48 affinities, 4T attention, confidence,
initial depth). Since a dropped block leaves parameters out of the graph, ``DySPN`` sets
``may_skip_parameters`` and DDP training looks for unused parameters (the official
``ddp_find_unused_parameters_true``).

Guidance feature for COPS: ``gd_fd1``, the head's 64-channel (paper size) full-resolution
feature. The output is the last iteration's depth after replacement, unclamped (official).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from cops.networks.base import DepthNetwork, NetOutput
from cops.networks.nlspn_backbone import (
    BACKBONE_WIDTHS,
    DecoderHead,
    NLSPNBackbone,
    backbone_layers,
)
from cops.networks.pretrained import apply_pretrained

__all__ = [
    "RINGS",
    "DySPN",
    "DySPNPropagation",
    "SEStoDepthBlock",
    "build_dyspn",
    "dyspn_step",
    "ring_offsets",
    "ring_sum",
]

#: Ring kernel sizes and their neighbour counts: 3x3 (8), 5x5 (16), 7x7 (24).
RINGS: tuple[int, ...] = (3, 5, 7)
N_AFF = sum(4 * (k - 1) for k in RINGS)  # 48

#: Iterations per size (official 6; tiny 2, docs/networks.md §1.3).
PROP_TIME: dict[str, int] = {"paper": 6, "small": 6, "tiny": 2}


def ring_offsets(kernel: int) -> list[tuple[int, int]]:
    """The 4(k - 1) cells (dy, dx) on the border of a k x k window, row-major, centre-relative."""
    c = kernel // 2
    return [
        (y - c, x - c)
        for y in range(kernel)
        for x in range(kernel)
        if y in (0, kernel - 1) or x in (0, kernel - 1)
    ]


@functools.lru_cache(maxsize=8)
def _ring_index(kernel: int, h: int, w: int, device: torch.device) -> Tensor:
    # (1, C*H*W) flat indices into the zero-padded (C, H + 2c, W + 2c) input: element (i, y, x)
    # reads channel i at (y, x) - d_i. Cached: a training run sees one or two image sizes.
    c = kernel // 2
    offs = torch.tensor(ring_offsets(kernel), device=device)  # (C, 2)
    n, hp, wp = offs.shape[0], h + 2 * c, w + 2 * c
    ch = torch.arange(n, device=device).view(n, 1, 1)
    ys = torch.arange(h, device=device).view(1, h, 1) - offs[:, 0].view(n, 1, 1) + c
    xs = torch.arange(w, device=device).view(1, 1, w) - offs[:, 1].view(n, 1, 1) + c
    return (ch * (hp * wp) + ys * wp + xs).reshape(1, -1)


def ring_sum(x: Tensor, kernel: int) -> Tensor:
    """``out(p) = sum_i x_i(p - d_i)`` over the ring's offsets, zeros outside the image.

    The official fixed 0/1 ``edge_sum`` convolution, computed as one gather of the padded
    input: the same sum, without the k*k - 4(k - 1) zero taps per channel (5x faster on CPU).

    Args:
        x: (B, 4(k - 1), H, W), channel i paired with ``ring_offsets(kernel)[i]``.

    Returns:
        (B, 1, H, W).
    """
    b, n, h, w = x.shape
    c = kernel // 2
    padded = F.pad(x, (c, c, c, c)).reshape(b, -1)  # (B, C * (H + 2c) * (W + 2c))
    index = _ring_index(kernel, h, w, x.device).expand(b, -1)
    return padded.gather(1, index).view(b, n, h, w).sum(dim=1, keepdim=True)


def _ring_split(x: Tensor) -> list[Tensor]:
    return list(torch.split(x, [4 * (k - 1) for k in RINGS], dim=1))


def dyspn_step(
    h: Tensor, h0: Tensor, aff: Tensor, attention: Tensor, abs_sums: Tensor, sums: Tensor
) -> Tensor:
    """One DySPN iteration (the module docstring's update, before the sparse replacement).

    Args:
        h: (B, 1, H, W) current depth; h0: (B, 1, H, W) initial depth.
        aff: (B, 48, H, W) ring affinities (8 | 16 | 24 channels).
        attention: (B, 4, H, W) this iteration's a^t in [0, 1] (rings 3, 5, 7, then h itself).
        abs_sums, sums: (B, 4, H, W) A_r and G_r per ring, the last channel 1.

    Returns:
        (B, 1, H, W).
    """
    s = (attention * abs_sums).sum(dim=1, keepdim=True) + 1e-4  # (B, 1, H, W)
    rings = [ring_sum(part, k) for part, k in zip(_ring_split(h * aff), RINGS, strict=True)]
    num = attention[:, 3:4] * h  # the current estimate, weight a3 (its "ring sum" is 1)
    for r, ring in enumerate(rings):
        num = num + attention[:, r : r + 1] * ring
    num = num + (s - (attention * sums).sum(dim=1, keepdim=True)) * h0
    return num / s


class DySPNPropagation(nn.Module):
    """The naive 7x7 dynamic propagation (``Dynamic_7x7_naivev2``); no parameters.

    ``forward(init, aff, attention_logits, confidence, sparse)``: ``init`` (B, 1, H, W),
    ``aff`` (B, 48, H, W), ``attention_logits`` (B, 4T, H, W), ``confidence`` (B, 1, H, W) in
    [0, 1], ``sparse`` (B, 1, H, W) metres -> (depth (B, 1, H, W), T iterations before their
    replacement, as the official ``list_feat``).
    """

    def __init__(self, prop_time: int = 6) -> None:
        super().__init__()
        if prop_time < 0:
            raise ValueError(f"prop_time must be >= 0, got {prop_time}")
        self.prop_time = prop_time

    def forward(
        self,
        init: Tensor,
        aff: Tensor,
        attention_logits: Tensor,
        confidence: Tensor,
        sparse: Tensor,
    ) -> tuple[Tensor, tuple[Tensor, ...]]:
        parts = _ring_split(aff)
        ones = torch.ones_like(init)
        abs_sums = torch.cat(
            [*(ring_sum(p.abs(), k) for p, k in zip(parts, RINGS, strict=True)), ones], dim=1
        )  # (B, 4, H, W)
        sums = torch.cat([*(ring_sum(p, k) for p, k in zip(parts, RINGS, strict=True)), ones], 1)
        attention = torch.sigmoid(attention_logits)  # (B, 4T, H, W)
        gate = (sparse > 0).to(init.dtype) * confidence  # (B, 1, H, W)
        h = init
        iterations = []
        for t in range(self.prop_time):
            h = dyspn_step(h, init, aff, attention[:, 4 * t : 4 * t + 4], abs_sums, sums)
            iterations.append(h)
            h = (1.0 - gate) * h + gate * sparse
        return h, tuple(iterations)


class SEStoDepthBlock(nn.Module):
    """BasicBlock + squeeze-excitation (reduction 4) with stochastic depth.

    Training: one draw keep ~ Bernoulli(survival) per forward (per batch, as officially); a kept
    block returns ``relu(se(residual(x)) + shortcut(x))``, a dropped one ``relu(shortcut(x))``
    without running the residual branch, so its BatchNorm statistics stay as they are and its
    parameters get no gradient (``.grad`` stays None; the shortcut's projection, if any, still
    runs, as officially). Evaluation: ``relu(survival * se(residual(x)) + shortcut(x))``.
    """

    def __init__(
        self, cin: int, cout: int, stride: int = 1, *, survival: float = 1.0, reduction: int = 4
    ) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(cout, cout, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.se = nn.Sequential(
            nn.AdaptiveAvgPool2d(1),
            nn.Flatten(),
            nn.Linear(cout, cout // reduction, bias=False),
            nn.ReLU(inplace=True),
            nn.Linear(cout // reduction, cout, bias=False),
            nn.Sigmoid(),
        )
        self.downsample: nn.Module | None = None
        if stride != 1 or cin != cout:
            self.downsample = nn.Sequential(
                nn.Conv2d(cin, cout, 1, stride=stride, bias=False), nn.BatchNorm2d(cout)
            )
        self.survival = survival

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        # The draw is on the CPU generator: a Python bool, no device synchronisation.
        if self.training and self.survival < 1.0 and float(torch.rand(())) >= self.survival:
            return torch.relu(identity)  # dropped: the branch is not run (official)
        out = self.bn2(self.conv2(self.relu(self.bn1(self.conv1(x)))))  # (B, C, H, W)
        out = out * self.se(out)[:, :, None, None]  # channel attention (B, C, 1, 1)
        if not self.training:
            out = self.survival * out
        return self.relu(out + identity)


class _LinearDecayStages:
    """``make_stage`` for ``NLSPNBackbone``: survival 1.0 -> ``last`` linearly over all blocks."""

    def __init__(self, layers: Sequence[int], last: float) -> None:
        self.step = (1.0 - last) / max(sum(layers) - 1, 1)
        self.index = 0

    def __call__(self, cin: int, cout: int, blocks: int, stride: int) -> nn.Sequential:
        out = []
        for b in range(blocks):
            survival = 1.0 - self.step * self.index
            out.append(
                SEStoDepthBlock(
                    cin if b == 0 else cout, cout, stride if b == 0 else 1, survival=survival
                )
            )
            self.index += 1
        return nn.Sequential(*out)


class DySPN(DepthNetwork):
    """DySPN (naive 7x7) on the SE + stochastic-depth NLSPN backbone (module docstring).

    ``intermediates``: ``pred_init`` (B, 1, H, W), ``pred_inter`` (T tensors (B, 1, H, W),
    before each replacement), ``confidence`` (B, 1, H, W), ``attention`` (B, 4T, H, W) after
    the sigmoid, ``aff`` (B, 48, H, W).
    """

    def __init__(
        self,
        *,
        layers: tuple[int, int, int, int],
        widths: tuple[int, int, int, int],
        prop_time: int = 6,
        survival: float = 0.5,
    ) -> None:
        super().__init__()
        if not 0.0 < survival <= 1.0:
            raise ValueError(f"survival must be in (0, 1], got {survival}")
        c0 = widths[0]
        self.backbone = NLSPNBackbone(
            layers=layers,
            widths=widths,
            make_stage=_LinearDecayStages(layers, survival),
            leaky=None,  # the official DySPN uses ReLU (module docstring)
        )
        # One head packs: 48 affinities | 4T attention | confidence | initial depth.
        self.gd_head = DecoderHead(c0, c0, N_AFF + 4 * prop_time + 2, leaky=None)
        self.prop = DySPNPropagation(prop_time)
        self.guidance_channels = c0
        self.may_skip_parameters = survival < 1.0  # a dropped block's branch is not run

    def _forward(self, image: Tensor, sparse: Tensor, K: Tensor | None) -> NetOutput:
        feats = self.backbone(image, sparse)
        gd_fd1, guide = self.gd_head(feats)  # (B, C0, H, W), (B, 48 + 4T + 2, H, W)
        t4 = 4 * self.prop.prop_time
        aff = guide[:, :N_AFF]
        attention_logits = guide[:, N_AFF : N_AFF + t4]
        confidence = torch.sigmoid(guide[:, N_AFF + t4 : N_AFF + t4 + 1])
        pred_init = guide[:, N_AFF + t4 + 1 :]  # (B, 1, H, W), no activation (official)
        depth, iterations = self.prop(pred_init, aff, attention_logits, confidence, sparse)
        return NetOutput(
            depth=depth,
            guidance=gd_fd1,
            intermediates={
                "pred_init": pred_init,
                "pred_inter": iterations,
                "confidence": confidence,
                "attention": torch.sigmoid(attention_logits),
                "aff": aff,
            },
        )


def build_dyspn(
    *,
    size: str = "paper",
    backbone: str | None = None,
    prop_time: int | None = None,
    survival: float = 0.5,
    pretrained: str | None = None,
) -> DySPN:
    """DySPN (AAAI naive 7x7) at ``size`` (paper: SE-ResNet-34, 6 iterations, 26.8M).

    Args:
        size: "paper" (widths 64-512, ResNet-34 stages, 6 iterations), "small" (widths 32-256,
            ResNet-18 stages, 6 iterations) or "tiny" (widths 16-128, one block per stage,
            2 iterations).
        backbone: "resnet34" | "resnet18" block counts; None = the size's default.
        prop_time: iterations T; None = the size's default.
        survival: survival probability of the last block (official 0.5; 1.0 = no stochastic
            depth).
        pretrained: a local torchvision / timm ResNet-34 (or -18) file for ``layer1``-``layer4``
            (the official default loads ImageNet weights); None = from scratch.
    """
    if size not in BACKBONE_WIDTHS:
        raise ValueError(f"size must be one of {sorted(BACKBONE_WIDTHS)}, got {size!r}")
    net = DySPN(
        layers=backbone_layers(backbone, size),
        widths=BACKBONE_WIDTHS[size],
        prop_time=PROP_TIME[size] if prop_time is None else prop_time,
        survival=survival,
    )
    apply_pretrained(net, "dyspn", pretrained, own=(".se.",))
    return net
