"""The output contract every depth-completion network follows, and the padding wrapper.

Every registered network is a ``DepthNetwork``: ``forward(batch)`` takes a ``cops.data.Batch``
(it reads ``image``, ``sparse`` and, where the network needs them, ``K``) and returns a
``NetOutput``. Networks whose encoder needs H and W divisible by a stride declare it in
``stride``; ``forward`` pads the inputs at the bottom and right (sparse with zeros, i.e. "no
point"; the image by edge replication) and crops every output back, so any input size works.
Bottom/right padding leaves the intrinsics K unchanged.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

import torch.nn.functional as F
from torch import Tensor, nn

from cops.data.batch import Batch

if TYPE_CHECKING:
    from cops.networks.pretrained import PretrainedReport

__all__ = ["DepthNetwork", "NetOutput", "crop_to", "pad_to_multiple"]


@dataclass
class NetOutput:
    """What a network returns.

    Attributes:
        depth: (B, 1, H, W) final dense depth in metres. ``L_e`` and the COPS terms use it,
            and it gets weight 1 in ``L_GT``.
        guidance: (B, C, H, W) the last full-resolution decoder feature (docs/method.md §2.2);
            COPS's 1x1 projection head attaches here during training only.
        aux_preds: further (weight, (B, 1, H, W) depth) pairs that ``L_GT`` also supervises,
            with the network's official multi-output weighting (LRRU's 0.8^k stages, BP-Net's
            2^-k scales). Empty for single-output networks.
        intermediates: anything else worth inspecting (initial depth, per-iteration depths,
            confidence, affinities); never used by the losses.
    """

    depth: Tensor
    guidance: Tensor
    aux_preds: tuple[tuple[float, Tensor], ...] = ()
    intermediates: dict[str, Any] = field(default_factory=dict)


def pad_to_multiple(x: Tensor, multiple: int, *, mode: str = "constant") -> Tensor:
    """Pad (B, C, H, W) at the bottom and right so H and W are multiples of ``multiple``."""
    h, w = x.shape[-2:]
    ph, pw = (-h) % multiple, (-w) % multiple
    if ph == 0 and pw == 0:
        return x
    if mode == "constant":
        return F.pad(x, (0, pw, 0, ph), mode="constant", value=0.0)
    return F.pad(x, (0, pw, 0, ph), mode=mode)


def crop_to(x: Tensor, h: int, w: int) -> Tensor:
    """Crop (..., H', W') back to the top-left (h, w)."""
    return x[..., :h, :w]


class DepthNetwork(nn.Module):
    """Base class: pads to ``stride``, calls ``_forward``, crops the outputs back.

    Subclasses set ``guidance_channels`` (C of ``NetOutput.guidance``) in ``__init__`` and
    implement ``_forward(image, sparse, K)`` on padded tensors. ``unused_parameters`` lists
    parameter names that legitimately get no gradient, each with its reason (the contract test
    checks every other parameter receives one).
    """

    stride: ClassVar[int] = 1
    unused_parameters: ClassVar[Mapping[str, str]] = {}
    guidance_channels: int
    #: Whether the official test code averages in a left-right flipped pass (GuideNet's
    #: ``tta: true``); ``cops.networks.predict_depth(flip=None)`` follows it.
    official_test_flip: ClassVar[bool] = False
    #: Whether a training forward may leave some parameters out of the graph (DySPN's dropped
    #: stochastic-depth blocks); DDP training then looks for unused parameters every step.
    may_skip_parameters: bool = False
    #: What ``network.options.pretrained`` loaded (``cops.networks.pretrained``), else None.
    pretrained_report: PretrainedReport | None = None

    def test_time_options(self) -> dict[str, Any]:
        """The options that change only the evaluation-mode forward (e.g. NLSPN's
        ``preserve_input``), resolved, so that a run records them even when left at their
        default. Empty for most networks."""
        return {}

    def forward(self, batch: Batch) -> NetOutput:
        image: Tensor = batch["image"]  # (B, 3, H, W)
        sparse: Tensor = batch["sparse"]  # (B, 1, H, W)
        K: Tensor | None = batch.get("K")  # (B, 3, 3)
        h, w = image.shape[-2:]
        if self.stride > 1:
            image = pad_to_multiple(image, self.stride, mode="replicate")
            sparse = pad_to_multiple(sparse, self.stride)
        out = self._forward(image, sparse, K)
        if out.depth.shape[-2:] == (h, w):
            return out
        return NetOutput(
            depth=crop_to(out.depth, h, w),
            guidance=crop_to(out.guidance, h, w),
            aux_preds=tuple((wt, crop_to(p, h, w)) for wt, p in out.aux_preds),
            intermediates={
                k: crop_to(v, h, w) if isinstance(v, Tensor) and v.dim() == 4 else v
                for k, v in out.intermediates.items()
            },
        )

    def _forward(self, image: Tensor, sparse: Tensor, K: Tensor | None) -> NetOutput:
        raise NotImplementedError
