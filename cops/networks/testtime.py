"""How a trained network is applied at test time: ``predict_depth`` and its flip option.

``predict_depth(network, batch, flip=...)`` is what the test loop of training and
``cops.evaluate`` call instead of ``network(batch).depth``. With ``flip`` it is GuideNet's
test-time augmentation (its official ``test.py`` with ``tta: true``; LRRU's ``val.py`` has the
same, off in its configs): the network also sees the batch mirrored left-right, and the
prediction is the mean of the plain one and the mirrored-back one. ``flip=None`` (the config's
``network.test_flip: null``, the default) follows the official test code of the network
(``DepthNetwork.official_test_flip``): on for GuideNet, off for the others. The official code
runs both halves as one concatenated batch; in evaluation mode BatchNorm uses running
statistics, so two forward passes give the same result with half the peak memory.

Mirroring a batch flips every (B, C, H, W) tensor along W and changes the intrinsics to those
of the mirrored image, ``cx' = (W - 1) - cx`` (fx, fy and cy are unchanged), so BP-Net's
back-projection sees a consistent (mirrored) scene. Options that act inside a network's own
evaluation-mode forward, such as NLSPN's ``preserve_input``, apply to both passes.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from cops.data.batch import Batch
from cops.networks.base import DepthNetwork

__all__ = ["TEST_TIME_ARTIFACT", "flip_batch", "predict_depth", "resolve_flip"]

#: The artifact on a training run that records the resolved test-time options.
TEST_TIME_ARTIFACT = "test_time.json"


def flip_batch(batch: Batch) -> Batch:
    """The batch mirrored left-right: every 4-D tensor flipped along W, K's cx mirrored."""
    out: dict[str, Any] = dict(batch)
    width = batch["image"].shape[-1]
    for key, value in batch.items():
        if isinstance(value, Tensor) and value.dim() == 4:
            out[key] = torch.flip(value, dims=[-1])
    K = batch.get("K")
    if isinstance(K, Tensor):
        K = K.clone()  # (B, 3, 3)
        K[:, 0, 2] = (width - 1) - K[:, 0, 2]
        out["K"] = K
    return out  # type: ignore[return-value]


def resolve_flip(network: DepthNetwork, flip: bool | None) -> bool:
    """``flip``, or the network's official test setting when None."""
    return network.official_test_flip if flip is None else flip


def predict_depth(network: DepthNetwork, batch: Batch, *, flip: bool | None = None) -> Tensor:
    """(B, 1, H, W) test-time depth of ``network`` on ``batch``; ``flip`` averages in the
    prediction on the mirrored batch, mirrored back (GuideNet's TTA; module docstring), None
    follows the network's official test code."""
    depth = network(batch).depth
    flip = resolve_flip(network, flip)
    if not flip:
        return depth
    mirrored = torch.flip(network(flip_batch(batch)).depth, dims=[-1])  # (B, 1, H, W)
    return (depth + mirrored) / 2.0
