"""Parity of the pure-PyTorch operators against naive float64 loops."""

from __future__ import annotations

import math

import torch

from cops.networks.ops import deform_gather, kernel_points, local_conv


def _bilinear(img: torch.Tensor, y: float, x: float) -> float:
    """Naive bilinear sample of a (H, W) image with zeros outside."""
    h, w = img.shape
    y0, x0 = math.floor(y), math.floor(x)
    total = 0.0
    for yy, xx in ((y0, x0), (y0, x0 + 1), (y0 + 1, x0), (y0 + 1, x0 + 1)):
        wy = 1.0 - abs(y - yy)
        wx = 1.0 - abs(x - xx)
        if 0 <= yy < h and 0 <= xx < w:
            total += wy * wx * float(img[yy, xx])
    return total


def test_deform_gather_matches_naive_bilinear_loop() -> None:
    g = torch.Generator().manual_seed(0)
    b, c, h, w, k = 2, 2, 5, 7, 3
    x = torch.randn(b, c, h, w, generator=g, dtype=torch.float64)
    offsets = 1.5 * torch.randn(b, k * k, 2, h, w, generator=g, dtype=torch.float64)
    weights = torch.randn(b, k * k, h, w, generator=g, dtype=torch.float64)
    out = deform_gather(x, offsets, weights, kernel=k)
    pts = kernel_points(k)
    ref = torch.zeros_like(out)
    for bi in range(b):
        for ci in range(c):
            for yi in range(h):
                for xi in range(w):
                    acc = 0.0
                    for j in range(k * k):
                        sy = yi + float(pts[j, 0]) + float(offsets[bi, j, 0, yi, xi])
                        sx = xi + float(pts[j, 1]) + float(offsets[bi, j, 1, yi, xi])
                        acc += float(weights[bi, j, yi, xi]) * _bilinear(x[bi, ci], sy, sx)
                    ref[bi, ci, yi, xi] = acc
    assert torch.allclose(out, ref, atol=1e-9)


def test_deform_gather_with_zero_offsets_is_a_plain_convolution() -> None:
    g = torch.Generator().manual_seed(1)
    x = torch.randn(1, 1, 6, 8, generator=g, dtype=torch.float64)
    weights = torch.rand(1, 9, 6, 8, generator=g, dtype=torch.float64)
    out = deform_gather(x, torch.zeros(1, 9, 2, 6, 8, dtype=torch.float64), weights, kernel=3)
    expected = local_conv(x, weights.unsqueeze(1), kernel=3)
    assert torch.allclose(out, expected, atol=1e-12)


def test_local_conv_matches_naive_loop() -> None:
    g = torch.Generator().manual_seed(2)
    b, c, h, w, k = 2, 3, 4, 5, 3
    x = torch.randn(b, c, h, w, generator=g, dtype=torch.float64)
    weight = torch.randn(b, c, k * k, h, w, generator=g, dtype=torch.float64)
    out = local_conv(x, weight, kernel=k)
    ref = torch.zeros_like(out)
    for bi in range(b):
        for ci in range(c):
            for yi in range(h):
                for xi in range(w):
                    acc = 0.0
                    for j in range(k * k):
                        dy, dx = j // k - k // 2, j % k - k // 2
                        yy, xx = yi + dy, xi + dx
                        if 0 <= yy < h and 0 <= xx < w:
                            acc += float(weight[bi, ci, j, yi, xi]) * float(x[bi, ci, yy, xx])
                    ref[bi, ci, yi, xi] = acc
    assert torch.allclose(out, ref, atol=1e-12)
