"""NLSPN: Non-Local Spatial Propagation Network (Park et al., ECCV 2020).

The S2D/NLSPN ResNet encoder-decoder (``cops.networks.nlspn_backbone``) predicts, at full
resolution, an initial depth, an 8-channel guidance and a confidence map. A propagation layer
(``NLSPNPropagation``) turns the guidance into, per pixel, 8 learned neighbour offsets and
affinities on a 3x3 grid, and refines the initial depth for ``prop_time`` = 18 iterations:

    h_{t+1}(p) = w_c(p) h_t(p) + sum_k w_k(p) h_t(p + p_k + dp_k(p))        (paper eq. 2-3)

with bilinear sampling (zeros outside the image). Affinities follow the official ``TGASS``
normalisation (paper section 3.3, eq. 6-8): ``w_k = tanh(a_k) / gamma`` with a learnable gamma
initialised to 0.5 * 8, multiplied by the confidence of the neighbour it reads, divided by
``max(sum_k |w_k| + 1e-4, 1)``; the centre weight is ``w_c = 1 - sum_k w_k``. The offset and
affinity conv is zero-initialised, so an untrained layer is the identity.

Offset convention (``cops.networks.ops``): ``offsets[:, j]`` is (dy, dx) in pixels for kernel
point j of the 3x3 grid in row-major order (the centre j = 4 is fixed at zero), so neighbour j
is read at p + p_j + dp_j, exactly as the official DCNv2 call does.

Confidence convention (``confidence_at``; offsets detached either way):

- ``"official"`` (the default): the official code's default path samples neighbour j's
  confidence with a 1x1 deformable conv at p + dp_j, i.e. without the grid position p_j, so a
  neighbour is weighted by the confidence of a pixel near p rather than of the one it reads.
  CompletionFormer's ``nlspn_module`` does the same.
- ``"neighbour"``: at the point its depth is read from, p + p_j + dp_j. This is what the
  official ``--legacy`` flag means to do, but not what it does: there ``offset_tmp`` is a view
  of ``offset`` (``.detach()`` shares storage), so its in-place ``+ p_j`` also shifts the
  offsets the propagation then uses (NLSPN_ECCV20 issue #46); that side effect is not
  reproduced here.

Input preservation (``preserve_input``): before every iteration, pixels with sparse depth are
reset to it. The official flag is off in the training commands and on in the test commands of
the released models, so ``"test"`` (the default) applies it in evaluation mode only;
``"always"`` / True and ``"never"`` / False are the other choices.

Differences from the official code: the DCNv2 CUDA op is replaced by ``grid_sample``
(``cops.networks.ops.sample_grid``) and the fixed centre tap is applied directly instead of
being sampled; ImageNet weights come from a local file (``pretrained``,
``cops.networks.pretrained``: ``layer1``-``layer4``, the stems keep their own initialisation),
otherwise the run is the official ``--from_scratch``; the offsets and affinities are computed
once per forward, as in the official code. The init-depth head ends in LeakyReLU(0.2), as the
official ``id_dec0 = conv_bn_relu(..., relu=True)`` does, so the initial depth can be negative
before propagation; the final clamp removes negative depth.

Guidance feature for COPS: ``gd_fd1``, the 64-channel (paper size) output of the guidance
head's first conv, the last full-resolution decoder feature before the 8-channel guidance.
The final prediction is ``clamp(h_T, min=0)``; the loss uses it alone (no auxiliary outputs).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor, nn

from cops.networks.base import DepthNetwork, NetOutput
from cops.networks.nlspn_backbone import (
    BACKBONE_WIDTHS,
    DecoderHead,
    NLSPNBackbone,
    backbone_layers,
)
from cops.networks.ops import deformable_grid, kernel_points, sample_grid
from cops.networks.pretrained import apply_pretrained

__all__ = [
    "AFFINITIES",
    "CONFIDENCE_AT",
    "NLSPN",
    "PRESERVE_INPUT",
    "NLSPNPropagation",
    "PropagationOutput",
    "build_nlspn",
    "neighbour_grid",
    "nlspn_affinity",
    "preserve_mode",
    "propagate_once",
]

#: The official affinity normalisations (paper Table 1): AS (abs-sum), ASS (abs-sum, only when
#: above 1), TC (tanh / fixed 8), TGASS (tanh / learnable gamma, then ASS).
AFFINITIES: tuple[str, ...] = ("AS", "ASS", "TC", "TGASS")

#: Where a neighbour's confidence is sampled (module docstring): p + dp_j or p + p_j + dp_j.
CONFIDENCE_AT: tuple[str, ...] = ("official", "neighbour")

#: When sparse pixels are reset before each iteration: never, in evaluation mode, always.
PRESERVE_INPUT: tuple[str, ...] = ("never", "test", "always")

#: Propagation iterations per size (official default 18).
PROP_TIME: dict[str, int] = {"paper": 18, "small": 18, "tiny": 3}


def nlspn_affinity(
    aff: Tensor,
    *,
    affinity: str = "TGASS",
    gamma: Tensor | float = 4.0,
    aff_scale: float | None = None,
    confidence: Tensor | None = None,
) -> Tensor:
    """NLSPN's affinity normalisation (paper eq. 6-8; official ``_get_offset_affinity``).

    Args:
        aff: (B, N, H, W) raw affinities of the N neighbours.
        affinity: one of ``AFFINITIES``.
        gamma: TGASS/TC divisor after tanh (the learnable ``aff_scale_const``; TC uses N).
        aff_scale: divide ``aff`` by this before the tanh (CompletionFormer uses 100);
            None = 1.
        confidence: (B, N, H, W) confidence of the pixel each neighbour reads, or None.

    Returns:
        (B, N + 1, H, W) weights summing to 1 over dim 1, the centre weight ``1 - sum`` inserted
        at index N // 2 (the centre of the kernel in row-major order).
    """
    if affinity not in AFFINITIES:
        raise ValueError(f"affinity must be one of {list(AFFINITIES)}, got {affinity!r}")
    if aff_scale is not None:
        aff = aff / aff_scale
    if affinity in ("TC", "TGASS"):
        aff = torch.tanh(aff) / (gamma + 1e-8) if affinity == "TGASS" else torch.tanh(aff) / gamma
    if confidence is not None:
        aff = aff * confidence
    abs_sum = aff.abs().sum(dim=1, keepdim=True) + 1e-4  # (B, 1, H, W)
    if affinity in ("ASS", "TGASS"):
        abs_sum = abs_sum.clamp(min=1.0)  # only shrink: a small total keeps its scale
    if affinity != "TC":
        aff = aff / abs_sum
    centre = 1.0 - aff.sum(dim=1, keepdim=True)  # (B, 1, H, W)
    half = aff.shape[1] // 2
    return torch.cat((aff[:, :half], centre, aff[:, half:]), dim=1)  # (B, N + 1, H, W)


def preserve_mode(value: bool | str) -> str:
    """``preserve_input`` as one of ``PRESERVE_INPUT`` (True = "always", False = "never")."""
    if isinstance(value, bool):
        return "always" if value else "never"
    if value not in PRESERVE_INPUT:
        raise ValueError(
            f"preserve_input must be one of {list(PRESERVE_INPUT)} (or true/false), got {value!r}"
        )
    return value


def neighbour_grid(offsets: Tensor, kernel: int) -> Tensor:
    """Sampling grid of the N = k*k - 1 neighbours at p + p_j + dp_j.

    Args:
        offsets: (B, N, 2, H, W) learned (dy, dx) of the non-centre kernel points, row-major.

    Returns:
        (B, N*H, W, 2) grid for ``cops.networks.ops.sample_grid``.
    """
    pts = kernel_points(kernel, device=offsets.device).to(offsets.dtype)  # (k*k, 2)
    centre = kernel * kernel // 2
    pts = torch.cat((pts[:centre], pts[centre + 1 :]))  # (N, 2)
    return deformable_grid(offsets + pts.view(1, -1, 2, 1, 1))


def propagate_once(h: Tensor, grid: Tensor, affinity: Tensor) -> Tensor:
    """One NLSPN step: ``w_c h(p) + sum_j w_j h(p + p_j + dp_j)``.

    Args:
        h: (B, C, H, W) current estimate.
        grid: (B, N*H, W, 2) from ``neighbour_grid``.
        affinity: (B, N + 1, H, W) from ``nlspn_affinity`` (centre at index N // 2).

    Returns:
        (B, C, H, W).
    """
    n = affinity.shape[1] - 1
    half = n // 2
    neighbours = torch.cat((affinity[:, :half], affinity[:, half + 1 :]), dim=1)  # (B, N, H, W)
    samples = sample_grid(h, grid)  # (B, C, N, H, W)
    # The centre tap has a zero offset: apply it directly rather than sampling it.
    return (samples * neighbours.unsqueeze(1)).sum(dim=2) + affinity[:, half : half + 1] * h


class PropagationOutput(NamedTuple):
    """What ``NLSPNPropagation`` returns.

    Attributes:
        depth: (B, 1, H, W) the estimate after the last iteration (not clamped).
        iterations: ``prop_time`` tensors (B, 1, H, W), the estimate after each iteration.
        offsets: (B, k*k, 2, H, W) (dy, dx) per kernel point, the centre's zero included.
        affinity: (B, k*k, H, W) normalised weights, centre at index k*k // 2.
    """

    depth: Tensor
    iterations: tuple[Tensor, ...]
    offsets: Tensor
    affinity: Tensor


class NLSPNPropagation(nn.Module):
    """NLSPN's non-local propagation layer (the official ``NLSPN`` module).

    Stable API, also used by CompletionFormer (``aff_scale=100``, ``prop_time=6``).

    Args:
        prop_time: number of iterations T (official 18; 0 returns the initial depth).
        guidance_channels: channels of the guidance fed to the offset/affinity conv;
            default k*k - 1 (NLSPN's 8-channel guidance head).
        kernel: k of the k x k grid; N = k*k - 1 neighbours (official 3).
        affinity: normalisation, one of ``AFFINITIES`` (official "TGASS").
        gamma: TGASS's learnable divisor starts at ``gamma * N`` (official 0.5, i.e. 4).
        conf_prop: weight each affinity by a sampled confidence.
        confidence_at: where neighbour j's confidence is sampled: "official" (p + dp_j, the
            official default) or "neighbour" (p + p_j + dp_j, where its depth is read).
        aff_scale: divide raw affinities by this before the tanh (CompletionFormer: 100).
        preserve_input: reset pixels with sparse depth > 0 to it before every iteration:
            "never" / False, "test" (in evaluation mode only) or "always" / True.

    ``forward(init, guidance, *, confidence=None, sparse=None) -> PropagationOutput``:
    ``init`` (B, 1, H, W) initial depth; ``guidance`` (B, guidance_channels, H, W);
    ``confidence`` (B, 1, H, W) in [0, 1], required when ``conf_prop``; ``sparse`` (B, 1, H, W)
    metres, 0 = no point, required when ``preserve_input``.
    """

    def __init__(
        self,
        prop_time: int = 18,
        *,
        guidance_channels: int | None = None,
        kernel: int = 3,
        affinity: str = "TGASS",
        gamma: float = 0.5,
        conf_prop: bool = True,
        confidence_at: str = "official",
        aff_scale: float | None = None,
        preserve_input: bool | str = False,
    ) -> None:
        super().__init__()
        if prop_time < 0:
            raise ValueError(f"prop_time must be >= 0, got {prop_time}")
        if kernel < 3 or kernel % 2 == 0:
            raise ValueError(f"kernel must be odd and >= 3, got {kernel}")
        if affinity not in AFFINITIES:
            raise ValueError(f"affinity must be one of {list(AFFINITIES)}, got {affinity!r}")
        if confidence_at not in CONFIDENCE_AT:
            raise ValueError(
                f"confidence_at must be one of {list(CONFIDENCE_AT)}, got {confidence_at!r}"
            )
        if aff_scale is not None and aff_scale <= 0:
            raise ValueError(f"aff_scale must be > 0, got {aff_scale}")
        self.prop_time = prop_time
        self.kernel = kernel
        self.num = kernel * kernel - 1
        self.affinity = affinity
        self.conf_prop = conf_prop
        self.aff_scale = aff_scale
        self.confidence_at = confidence_at
        self.preserve_input = preserve_mode(preserve_input)
        cin = self.num if guidance_channels is None else guidance_channels
        # 2N offset channels then N affinities (official chunk order o1, o2, aff), 3x3 conv.
        self.conv_offset_aff = nn.Conv2d(cin, 3 * self.num, 3, padding=1)
        nn.init.zeros_(self.conv_offset_aff.weight)  # identity propagation at the start
        nn.init.zeros_(self.conv_offset_aff.bias)  # type: ignore[arg-type]
        self.gamma: nn.Parameter | None = None
        if affinity == "TGASS":
            self.gamma = nn.Parameter(torch.full((1,), gamma * self.num))

    def _divisor(self) -> Tensor | float:
        if self.gamma is not None:
            return self.gamma
        return float(self.num)  # TC's fixed divisor; unused by AS/ASS

    def forward(
        self,
        init: Tensor,
        guidance: Tensor,
        *,
        confidence: Tensor | None = None,
        sparse: Tensor | None = None,
    ) -> PropagationOutput:
        b, _, h, w = init.shape
        o1, o2, aff = torch.chunk(self.conv_offset_aff(guidance), 3, dim=1)
        offsets = torch.cat((o1, o2), dim=1).view(b, self.num, 2, h, w)  # (B, N, 2, H, W)
        grid = neighbour_grid(offsets, self.kernel)  # (B, N*H, W, 2)

        conf = None
        if self.conf_prop:
            if confidence is None:
                raise ValueError("NLSPNPropagation(conf_prop=True) needs a confidence map")
            # No gradient flows into the offsets through the confidence (official .detach()).
            if self.confidence_at == "neighbour":
                conf_grid = grid.detach()  # p + p_j + dp_j: where neighbour j is read
            else:
                conf_grid = deformable_grid(offsets.detach())  # p + dp_j: the official default
            conf = sample_grid(confidence, conf_grid)[:, 0]  # (B, N, H, W)
        weights = nlspn_affinity(
            aff,
            affinity=self.affinity,
            gamma=self._divisor(),
            aff_scale=self.aff_scale,
            confidence=conf,
        )  # (B, N + 1, H, W)

        fix: tuple[Tensor, Tensor] | None = None
        mode = self.preserve_input
        if mode == "always" or (mode == "test" and not self.training):
            if sparse is None:
                raise ValueError("NLSPNPropagation(preserve_input=True) needs the sparse depth")
            fix = ((sparse > 0).to(init.dtype), sparse)  # (B, 1, H, W) mask and values

        result = init
        iterations = []
        for _ in range(self.prop_time):
            if fix is not None:
                result = (1.0 - fix[0]) * result + fix[0] * fix[1]
            result = propagate_once(result, grid, weights)
            iterations.append(result)

        centre = torch.zeros_like(offsets[:, :1])
        half = self.num // 2
        full = torch.cat((offsets[:, :half], centre, offsets[:, half:]), dim=1)
        return PropagationOutput(result, tuple(iterations), full, weights)


class NLSPN(DepthNetwork):
    """NLSPN on the S2D/NLSPN backbone (see the module docstring).

    ``intermediates``: ``pred_init`` (B, 1, H, W), ``pred_inter`` (T tensors (B, 1, H, W)),
    ``confidence`` (B, 1, H, W) or None, ``offset`` (B, 9, 2, H, W), ``aff`` (B, 9, H, W),
    ``guide`` (B, 8, H, W) the 8-channel guidance, ``gamma`` (1,) or None.
    """

    def __init__(
        self,
        *,
        layers: tuple[int, int, int, int],
        widths: tuple[int, int, int, int],
        prop_time: int = 18,
        prop_kernel: int = 3,
        affinity: str = "TGASS",
        affinity_gamma: float = 0.5,
        conf_prop: bool = True,
        confidence_at: str = "official",
        preserve_input: bool | str = "test",
    ) -> None:
        super().__init__()
        c0 = widths[0]
        n = prop_kernel * prop_kernel - 1
        self.backbone = NLSPNBackbone(layers=layers, widths=widths, stem_bn=False)
        self.id_head = DecoderHead(c0, c0, 1, act="leaky")  # init depth (official id_dec*)
        self.gd_head = DecoderHead(c0, c0, n)  # guidance (gd_dec*)
        self.cf_head = DecoderHead(c0, c0 // 2, 1, act="sigmoid") if conf_prop else None
        self.prop = NLSPNPropagation(
            prop_time,
            guidance_channels=n,
            kernel=prop_kernel,
            affinity=affinity,
            gamma=affinity_gamma,
            conf_prop=conf_prop,
            confidence_at=confidence_at,
            preserve_input=preserve_input,
        )
        self.guidance_channels = c0

    def test_time_options(self) -> dict[str, object]:
        return {"preserve_input": self.prop.preserve_input}

    def _forward(self, image: Tensor, sparse: Tensor, K: Tensor | None) -> NetOutput:
        feats = self.backbone(image, sparse)
        _, pred_init = self.id_head(feats)  # (B, 1, H, W)
        gd_fd1, guide = self.gd_head(feats)  # (B, C0, H, W), (B, N, H, W)
        confidence = self.cf_head(feats)[1] if self.cf_head is not None else None
        res = self.prop(pred_init, guide, confidence=confidence, sparse=sparse)
        return NetOutput(
            depth=res.depth.clamp(min=0),  # official: remove negative depth
            guidance=gd_fd1,
            intermediates={
                "pred_init": pred_init,
                "pred_inter": res.iterations,
                "confidence": confidence,
                "offset": res.offsets,
                "aff": res.affinity,
                "guide": guide,
                "gamma": None if self.prop.gamma is None else self.prop.gamma.detach(),
            },
        )


def build_nlspn(
    *,
    size: str = "paper",
    backbone: str | None = None,
    prop_time: int | None = None,
    prop_kernel: int = 3,
    affinity: str = "TGASS",
    affinity_gamma: float = 0.5,
    conf_prop: bool = True,
    confidence_at: str = "official",
    preserve_input: bool | str = "test",
    pretrained: str | None = None,
) -> NLSPN:
    """NLSPN at ``size`` (paper: ResNet-34, 26.23M parameters; R18 16.12M).

    Args:
        size: "paper" (widths 64-512, ResNet-34, 18 iterations), "small" (widths 32-256,
            ResNet-18, 18 iterations) or "tiny" (widths 16-128, one block per stage,
            3 iterations).
        backbone: "resnet34" | "resnet18" blocks per stage (the ablation tables use
            ResNet-18); None = the size's default.
        prop_time: propagation iterations; None = the size's default.
        prop_kernel: odd k of the k x k neighbour grid (official 3: 8 neighbours).
        affinity: "TGASS" (official), "ASS", "AS" or "TC".
        affinity_gamma: TGASS's initial gamma per neighbour (official 0.5).
        conf_prop: confidence-weighted affinities (official True).
        confidence_at: "official" (p + dp_j, the official default) or "neighbour"
            (p + p_j + dp_j); see the module docstring.
        preserve_input: reset sparse pixels before every iteration: "test" (the default, as
            the official commands: off in training, on when testing), "always" / True or
            "never" / False.
        pretrained: a local torchvision / timm ResNet-18/34 file whose ``layer1``-``layer4``
            are copied into the encoder (``cops.networks.pretrained``; the official default
            starts from ImageNet); None = from scratch (the official ``--from_scratch``).
    """
    if size not in BACKBONE_WIDTHS:
        raise ValueError(f"size must be one of {sorted(BACKBONE_WIDTHS)}, got {size!r}")
    net = NLSPN(
        layers=backbone_layers(backbone, size),
        widths=BACKBONE_WIDTHS[size],
        prop_time=PROP_TIME[size] if prop_time is None else prop_time,
        prop_kernel=prop_kernel,
        affinity=affinity,
        affinity_gamma=affinity_gamma,
        conf_prop=conf_prop,
        confidence_at=confidence_at,
        preserve_input=preserve_input,
    )
    apply_pretrained(net, "nlspn", pretrained)
    return net
