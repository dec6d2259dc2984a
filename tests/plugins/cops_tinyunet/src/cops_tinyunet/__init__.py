"""TinyUNet: a small encoder-decoder that completes depth from an image and sparse LiDAR.

The smallest network that keeps cops's contract (``cops.testing.check_network``): a
``DepthNetwork`` whose ``_forward(image, sparse, K)`` returns a ``NetOutput`` with the dense
depth and the last full-resolution decoder feature (``guidance``, where COPS's projection head
attaches). Its builder takes the built-ins' arguments: ``size`` and keyword options.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from cops.networks import DepthNetwork, NetOutput

__all__ = ["TinyUNet", "build_tinyunet"]

WIDTHS = {"paper": 64, "small": 32, "tiny": 16}


def _block(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, stride=stride, padding=1), nn.BatchNorm2d(cout), nn.ReLU()
    )


class TinyUNet(DepthNetwork):
    stride = 4  # two stride-2 stages: the base class pads H and W to multiples of 4

    def __init__(self, width: int, max_depth: float) -> None:
        super().__init__()
        self.guidance_channels = width
        self.max_depth = max_depth
        self.enc1 = _block(4, width)
        self.enc2 = _block(width, 2 * width, stride=2)
        self.enc3 = _block(2 * width, 2 * width, stride=2)
        self.up2 = nn.ConvTranspose2d(2 * width, 2 * width, 4, stride=2, padding=1)
        self.dec2 = _block(4 * width, width)
        self.up1 = nn.ConvTranspose2d(width, width, 4, stride=2, padding=1)
        self.dec1 = _block(2 * width, width)
        self.head = nn.Conv2d(width, 1, 3, padding=1)

    def _forward(self, image: Tensor, sparse: Tensor, K: Tensor | None) -> NetOutput:
        x1 = self.enc1(torch.cat([image, sparse / self.max_depth], dim=1))
        x2 = self.enc2(x1)
        x3 = self.enc3(x2)
        d2 = self.dec2(torch.cat([self.up2(x3), x2], dim=1))
        guidance = self.dec1(torch.cat([self.up1(d2), x1], dim=1))
        depth = self.max_depth * torch.sigmoid(self.head(guidance))
        return NetOutput(depth=depth, guidance=guidance)


def build_tinyunet(*, size: str = "paper", max_depth: float = 80.0) -> TinyUNet:
    """TinyUNet at ``size`` (paper, small or tiny widths); ``max_depth`` bounds its output."""
    return TinyUNet(WIDTHS[size], max_depth)
