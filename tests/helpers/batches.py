"""Tiny inputs: a structured network batch, and the frame size of the synthetic data sets."""

from __future__ import annotations

from cops.testing import H, W, structured_batch

SIZE = (64, 160)  # synthetic sets' thermal (H, W): MS2 RGB gets (96, 306)

__all__ = ["SIZE", "H", "W", "tiny_batch"]


def tiny_batch(b: int = 2, h: int = H, w: int = W, seed: int = 0) -> dict[str, object]:
    """A structured scene (``cops.testing.structured_batch``): a ground ramp plus random
    boxes, an image that shows them, 5% LiDAR."""
    return structured_batch(b, h, w, seed)
