"""ResNet building blocks, written here because the project does not depend on torchvision.

``BasicBlock`` and ``make_layer`` follow torchvision's ResNet-18/34 layout (3x3-3x3 blocks,
a 1x1 projection on the shortcut when the shape changes), so the official networks' parameter
counts are reproduced. ``RESNET_LAYERS`` gives the block counts per stage.
"""

from __future__ import annotations

from torch import Tensor, nn

__all__ = ["RESNET_LAYERS", "BasicBlock", "conv_bn_relu", "make_layer"]

RESNET_LAYERS: dict[str, tuple[int, int, int, int]] = {
    "resnet18": (2, 2, 2, 2),
    "resnet34": (3, 4, 6, 3),
}


def conv_bn_relu(
    cin: int,
    cout: int,
    kernel: int = 3,
    stride: int = 1,
    *,
    bn: bool = True,
    relu: bool = True,
    leaky: float | None = None,
) -> nn.Sequential:
    """Conv (no bias when followed by BN), optional BN, optional (Leaky)ReLU."""
    layers: list[nn.Module] = [
        nn.Conv2d(cin, cout, kernel, stride=stride, padding=kernel // 2, bias=not bn)
    ]
    if bn:
        layers.append(nn.BatchNorm2d(cout))
    if relu:
        layers.append(nn.LeakyReLU(leaky, inplace=True) if leaky else nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


class BasicBlock(nn.Module):
    """torchvision's ResNet BasicBlock: two 3x3 convs with BN and an identity/1x1 shortcut."""

    expansion = 1

    def __init__(self, cin: int, cout: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(cout, cout, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.downsample: nn.Module | None = None
        if stride != 1 or cin != cout:
            self.downsample = nn.Sequential(
                nn.Conv2d(cin, cout, 1, stride=stride, bias=False), nn.BatchNorm2d(cout)
            )

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


def make_layer(cin: int, cout: int, blocks: int, stride: int = 1) -> nn.Sequential:
    """A ResNet stage: ``blocks`` BasicBlocks, the first with ``stride``."""
    layers = [BasicBlock(cin, cout, stride)]
    layers += [BasicBlock(cout, cout) for _ in range(blocks - 1)]
    return nn.Sequential(*layers)
