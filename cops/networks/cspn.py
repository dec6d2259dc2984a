"""CSPN: Convolutional Spatial Propagation Network (Cheng, Wang, Yang; ECCV 2018 / TPAMI 2020).

This is the documented simplification (docs/networks.md §4), not the official model:

- backbone: the S2D/NLSPN ResNet-34 encoder-decoder (``cops.networks.nlspn_backbone``), with
  NLSPN's two-step heads for the initial ("blur") depth h0 (ReLU) and for 8 affinities;
- propagation: 3x3 linear propagation for 24 steps (paper eq. 1, official ``norm_type='8sum'``):

      w_k(p) = a_k(p) / sum_j |a_j(p)|               over the 8 neighbours q_k = p + s_k
      h_{t+1}(p) = sum_k w_k(p) h_t(q_k) + (1 - sum_k w_k(p)) h0(p)

  the centre term uses the *initial* depth h0, as the official code does;
- replacement: after every step, pixels with a LiDAR point are set to the MEASURED sparse
  depth, ``h = (1 - m) h + m * sparse`` with m = [sparse > 0], as the paper says.

How it differs from the official code (XinJCheng/CSPN ``Affinity_Propagate``, ResNet-50 UpProj):

- the official network is a ResNet-50 with UpProj decoder and hard-coded NYU 228x304 sizes
  (256M parameters, 218M used); we use the S2D/NLSPN ResNet-34 backbone at any size;
- the official code re-inserts its own blur depth at the sparse pixels (CSPN issues #29, #49),
  not the measured value; we insert the measurement;
- the official gates are indexed at the *sending* pixel (each channel is zero-padded so that
  q's gate k weighs what q sends to p); we predict a_k at the receiving pixel p, the paper's
  kappa_{i,j}(a, b). For a learned conv output this is a one-pixel shift of each channel;
  like the official zero padding, a neighbour outside the image gets weight 0 and is left
  out of the normalisation (instead of pulling the border towards 0 m);
- a 1e-8 guards the normalisation against an all-zero affinity; the official has none;
- ImageNet weights: the official ResNet-50 starts from ImageNet; ``pretrained`` copies a local
  torchvision / timm ResNet-34 (or -18, with ``backbone="resnet18"``) file's ``layer1``-
  ``layer4`` into our BasicBlock stages (``cops.networks.pretrained``). A ResNet-50 file does
  not fit them (bottleneck blocks) and is refused with the first mismatching key.

Guidance feature for COPS: ``gd_fd1``, the affinity head's 64-channel (paper size)
full-resolution feature, as for NLSPN. The output is the last step's depth (no clamp, as the
official code); ``intermediates`` holds h0 and every step's depth.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from cops.networks.base import DepthNetwork, NetOutput
from cops.networks.nlspn_backbone import (
    BACKBONE_WIDTHS,
    DecoderHead,
    NLSPNBackbone,
    backbone_layers,
)
from cops.networks.ops import local_conv
from cops.networks.pretrained import apply_pretrained

__all__ = ["CSPN", "build_cspn", "cspn_affinity", "cspn_step"]

#: Propagation steps per size (official default 24).
PROP_TIME: dict[str, int] = {"paper": 24, "small": 24, "tiny": 3}


def _inside(h: int, w: int, *, device: torch.device, dtype: torch.dtype) -> Tensor:
    """(1, 8, H, W): 1 where the neighbour q_k = p + s_k lies inside the image."""
    ones = torch.ones(1, 1, h, w, device=device, dtype=dtype)
    cols = F.unfold(ones, 3, padding=1).view(1, 9, h, w)
    return torch.cat((cols[:, :4], cols[:, 5:]), dim=1)


def cspn_affinity(aff: Tensor) -> tuple[Tensor, Tensor]:
    """CSPN's '8sum' normalisation.

    Args:
        aff: (B, 8, H, W) raw affinities of the 3x3 neighbours in row-major order (centre left
            out), predicted at the receiving pixel.

    Returns:
        ``weights`` (B, 9, H, W) with the neighbour weights ``a_k / sum_j |a_j|`` (neighbours
        outside the image get 0 and do not count in the sum) and 0 at the centre index 4, and
        ``gate_sum`` (B, 1, H, W) = their sum, so the h0 weight is ``1 - gate_sum``.
    """
    h, w = aff.shape[-2:]
    aff = aff * _inside(h, w, device=aff.device, dtype=aff.dtype)
    weights = aff / (aff.abs().sum(dim=1, keepdim=True) + 1e-8)  # (B, 8, H, W)
    gate_sum = weights.sum(dim=1, keepdim=True)
    zero = torch.zeros_like(gate_sum)
    return torch.cat((weights[:, :4], zero, weights[:, 4:]), dim=1), gate_sum


def cspn_step(h: Tensor, h0: Tensor, weights: Tensor, gate_sum: Tensor) -> Tensor:
    """One '8sum' step: ``sum_k w_k h(q_k) + (1 - gate_sum) h0``; (B, 1, H, W) in and out."""
    return local_conv(h, weights.unsqueeze(1), 3) + (1.0 - gate_sum) * h0


class CSPN(DepthNetwork):
    """CSPN on the S2D/NLSPN backbone (see the module docstring).

    ``intermediates``: ``pred_init`` (B, 1, H, W) the blur depth h0, ``pred_inter``
    (T tensors (B, 1, H, W)), ``aff`` (B, 9, H, W) the normalised weights (centre 0).
    """

    def __init__(
        self,
        *,
        layers: tuple[int, int, int, int],
        widths: tuple[int, int, int, int],
        prop_time: int = 24,
        replace_sparse: bool = True,
    ) -> None:
        super().__init__()
        if prop_time < 0:
            raise ValueError(f"prop_time must be >= 0, got {prop_time}")
        c0 = widths[0]
        self.backbone = NLSPNBackbone(layers=layers, widths=widths, stem_bn=False)
        self.id_head = DecoderHead(c0, c0, 1, act="relu")  # blur depth h0
        self.gd_head = DecoderHead(c0, c0, 8)  # 8 affinities
        self.prop_time = prop_time
        self.replace_sparse = replace_sparse
        self.guidance_channels = c0

    def _forward(self, image: Tensor, sparse: Tensor, K: Tensor | None) -> NetOutput:
        feats = self.backbone(image, sparse)
        _, h0 = self.id_head(feats)  # (B, 1, H, W)
        gd_fd1, aff = self.gd_head(feats)  # (B, C0, H, W), (B, 8, H, W)
        weights, gate_sum = cspn_affinity(aff)
        mask = (sparse > 0).to(h0.dtype)
        h = h0
        iterations = []
        for _ in range(self.prop_time):
            h = cspn_step(h, h0, weights, gate_sum)
            if self.replace_sparse:
                h = (1.0 - mask) * h + mask * sparse  # the measurement, not h0
            iterations.append(h)
        return NetOutput(
            depth=h,
            guidance=gd_fd1,
            intermediates={"pred_init": h0, "pred_inter": tuple(iterations), "aff": weights},
        )


def build_cspn(
    *,
    size: str = "paper",
    backbone: str | None = None,
    prop_time: int | None = None,
    replace_sparse: bool = True,
    pretrained: str | None = None,
) -> CSPN:
    """CSPN (the documented simplification) at ``size``.

    Args:
        size: "paper" (ResNet-34, widths 64-512, 24 steps; 26.19M parameters), "small"
            (ResNet-18, widths 32-256, 24 steps) or "tiny" (widths 16-128, one block per
            stage, 3 steps).
        backbone: "resnet34" | "resnet18"; None = the size's default.
        prop_time: propagation steps; None = the size's default.
        replace_sparse: reset LiDAR pixels to the measured depth after every step.
        pretrained: a local torchvision / timm ResNet-34/18 file for ``layer1``-``layer4``;
            None = from scratch.
    """
    if size not in BACKBONE_WIDTHS:
        raise ValueError(f"size must be one of {sorted(BACKBONE_WIDTHS)}, got {size!r}")
    net = CSPN(
        layers=backbone_layers(backbone, size),
        widths=BACKBONE_WIDTHS[size],
        prop_time=PROP_TIME[size] if prop_time is None else prop_time,
        replace_sparse=replace_sparse,
    )
    apply_pretrained(net, "cspn", pretrained)
    return net
