"""The network contract, as checks a user runs on their own network (and cops on its own).

``check_network(name)`` builds a registered network (a built-in, an entry point's or one
registered with ``cops.networks.register_network``) at ``size="tiny"`` and checks what
training and evaluation rely on:

- ``forward(batch)`` returns a ``NetOutput`` whose ``depth`` is (B, 1, H, W) and whose
  ``guidance`` is (B, C, H, W) with C = ``guidance_channels``, all finite, at a frame size that
  is no multiple of 16 or 32 (a network pads and crops itself: ``DepthNetwork.stride``);
- every ``aux_preds`` entry has a positive weight and the depth's shape;
- a backward pass reaches every trainable parameter, except those the class lists in
  ``unused_parameters`` with a reason;
- two evaluation-mode passes over the same batch agree.

In a test of your own package::

    from cops.testing import check_network

    def test_my_network_keeps_the_contract():
        check_network("tinyunet")            # AssertionError naming what broke

``structured_batch`` is the small input it uses: a ground ramp with boxes, an image that
shows them, 5% LiDAR points and intrinsics.
"""

from __future__ import annotations

from typing import Any

import torch

from cops.networks import DepthNetwork, NetOutput, build_network

__all__ = ["H", "W", "check_backward", "check_forward", "check_network", "structured_batch"]

H, W = 64, 150  # deliberately not a multiple of 16 or 32: networks pad and crop themselves


def structured_batch(b: int = 2, h: int = H, w: int = W, seed: int = 0) -> dict[str, Any]:
    """A structured scene: a ground ramp plus random boxes, an image that shows them, 5% LiDAR."""
    g = torch.Generator().manual_seed(seed)
    rows = torch.linspace(0.0, 1.0, h).view(1, 1, h, 1)
    gt = (40.0 - 35.0 * rows).expand(b, 1, h, w).clone()  # far at the top, near at the bottom
    for i in range(b):
        for _ in range(3):
            y0 = int(torch.randint(0, h // 2, (1,), generator=g))
            x0 = int(torch.randint(0, w - w // 4, (1,), generator=g))
            gt[i, :, y0 : y0 + h // 3, x0 : x0 + w // 5] = float(
                5 + 10 * torch.rand(1, generator=g)
            )
    image = (gt / 40.0).expand(b, 3, h, w) + 0.05 * torch.randn(b, 3, h, w, generator=g)
    sparse = gt * (torch.rand(b, 1, h, w, generator=g) < 0.05)
    K = torch.tensor([[0.8 * w, 0.0, w / 2], [0.0, 0.8 * w, h / 2], [0.0, 0.0, 1.0]])
    return {
        "image": image,
        "sparse": sparse,
        "gt": gt,
        "K": K.expand(b, 3, 3).clone(),
        "condition": ["day"] * b,
        "frame": [f"seq/{i:06d}" for i in range(b)],
    }


def check_forward(net: DepthNetwork, batch: dict[str, Any] | None = None) -> NetOutput:
    """The output contract on one forward pass; the output."""
    batch = batch or structured_batch()
    b, _, h, w = batch["image"].shape
    name = type(net).__name__
    out = net(batch)
    assert isinstance(out, NetOutput), f"{name}.forward returned {type(out).__name__}"
    assert out.depth.shape == (b, 1, h, w), f"{name}: depth {tuple(out.depth.shape)}"
    assert out.guidance.shape[0] == b and out.guidance.shape[-2:] == (h, w), (
        f"{name}: guidance {tuple(out.guidance.shape)}"
    )
    assert out.guidance.shape[1] == net.guidance_channels, (
        f"{name}: guidance has {out.guidance.shape[1]} channels, guidance_channels says "
        f"{net.guidance_channels}"
    )
    assert torch.isfinite(out.depth).all() and torch.isfinite(out.guidance).all(), (
        f"{name}: non-finite output"
    )
    for weight, pred in out.aux_preds:
        assert weight > 0 and pred.shape == (b, 1, h, w), f"{name}: aux pred {weight}"
    return out


def check_backward(net: DepthNetwork, batch: dict[str, Any] | None = None) -> None:
    """A training-mode backward reaches every trainable parameter but the declared unused."""
    net.train()
    net.zero_grad(set_to_none=True)
    out = net(batch or structured_batch())
    loss = out.depth.mean() + out.guidance.mean()
    for weight, pred in out.aux_preds:
        loss = loss + weight * pred.mean()
    loss.backward()
    unused = type(net).unused_parameters
    missing = [
        n
        for n, p in net.named_parameters()
        if p.requires_grad
        and (p.grad is None or not torch.isfinite(p.grad).all())
        and not any(n.startswith(prefix) for prefix in unused)
    ]
    assert not missing, (
        f"{type(net).__name__}: no finite gradient for {missing[:5]} (list a parameter that "
        "legitimately gets none in unused_parameters, with its reason)"
    )


def check_network(name: str, *, size: str = "tiny", **options: Any) -> None:
    """Build network ``name`` and run every check of the contract (the module docstring);
    ``AssertionError`` naming the first that fails."""
    torch.manual_seed(0)
    net = build_network(name, size=size, **options)
    check_forward(net)
    check_backward(net)
    net.eval()
    batch = structured_batch()
    with torch.no_grad():
        first, second = net(batch).depth, net(batch).depth
    assert torch.equal(first, second), f"{name}: two eval passes differ"
