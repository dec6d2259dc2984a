"""Pure-PyTorch replacements for the CUDA operators of the official networks.

- ``deform_gather``: the DCNv2 modulated gather used by NLSPN, CompletionFormer and LRRU with a
  1-channel input and an all-ones weight, via ``grid_sample``.
- ``local_conv``: the per-pixel (spatially-variant) K x K convolution of GuideNet and BP-Net,
  via ``unfold``.

Offset convention (DCNv2's): for a k x k kernel with points p_k = (ky - k//2, kx - k//2) in
row-major order, ``offsets[:, j]`` holds (dy_j, dx_j) in pixels and kernel point j samples the
input at p + p_j + (dy_j, dx_j), bilinearly, with zeros outside the image.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["deform_gather", "deformable_grid", "kernel_points", "local_conv", "sample_grid"]


def kernel_points(kernel: int, *, device: torch.device | None = None) -> Tensor:
    """(k*k, 2) regular grid offsets (dy, dx) of a k x k kernel, row-major."""
    r = torch.arange(kernel, device=device, dtype=torch.float32) - kernel // 2
    dy, dx = torch.meshgrid(r, r, indexing="ij")
    return torch.stack([dy.reshape(-1), dx.reshape(-1)], dim=1)


def deformable_grid(offsets: Tensor, kernel: int | None = None) -> Tensor:
    """Sampling grid for ``sample_grid``.

    Args:
        offsets: (B, J, 2, H, W) learned (dy, dx) in pixels per kernel point.
        kernel: add the regular k x k grid points p_j (J must be k*k); None = offsets are
            relative to p itself (e.g. a 1x1 kernel, or LRRU/NLSPN-style neighbour lists that
            already include the grid position).

    Returns:
        (B, J*H, W, 2) normalised (x, y) coordinates for ``grid_sample(align_corners=True)``.
    """
    b, j, _, h, w = offsets.shape
    ys = torch.arange(h, device=offsets.device, dtype=offsets.dtype).view(1, 1, h, 1)
    xs = torch.arange(w, device=offsets.device, dtype=offsets.dtype).view(1, 1, 1, w)
    y = ys + offsets[:, :, 0]  # (B, J, H, W)
    x = xs + offsets[:, :, 1]
    if kernel is not None:
        if kernel * kernel != j:
            raise ValueError(f"{j} offsets do not match a {kernel}x{kernel} kernel")
        pts = kernel_points(kernel, device=offsets.device).to(offsets.dtype)  # (J, 2)
        y = y + pts[:, 0].view(1, j, 1, 1)
        x = x + pts[:, 1].view(1, j, 1, 1)
    # align_corners=True: -1 and 1 are the centres of the first and last pixels.
    gx = 2.0 * x / max(w - 1, 1) - 1.0
    gy = 2.0 * y / max(h - 1, 1) - 1.0
    grid = torch.stack([gx, gy], dim=-1)  # (B, J, H, W, 2)
    return grid.reshape(b, j * h, w, 2)


def sample_grid(x: Tensor, grid: Tensor) -> Tensor:
    """Bilinearly sample (B, C, H, W) at a ``deformable_grid`` -> (B, C, J, H, W)."""
    b, c, h, w = x.shape
    out = F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    return out.view(b, c, -1, h, w)  # (B, C, J, H, W)


def deform_gather(x: Tensor, offsets: Tensor, weights: Tensor, kernel: int) -> Tensor:
    """Modulated deformable gather with an all-ones kernel: sum_j w_j * x(p + p_j + dp_j).

    Args:
        x: (B, C, H, W).
        offsets: (B, k*k, 2, H, W) (dy, dx) per kernel point.
        weights: (B, k*k, H, W) modulation (NLSPN's affinities).

    Returns:
        (B, C, H, W).
    """
    samples = sample_grid(x, deformable_grid(offsets, kernel))  # (B, C, J, H, W)
    return (samples * weights.unsqueeze(1)).sum(dim=2)


def local_conv(x: Tensor, weight: Tensor, kernel: int) -> Tensor:
    """Per-pixel K x K convolution with zero padding.

    Args:
        x: (B, C, H, W).
        weight: (B, C, K*K, H, W) per-channel kernels, or (B, 1, K*K, H, W) shared over C.

    Returns:
        (B, C, H, W): out[b, c, y, x] = sum_j weight[b, c, j, y, x] * x[b, c, y + dy_j, x + dx_j].
    """
    b, c, h, w = x.shape
    cols = F.unfold(x, kernel, padding=kernel // 2).view(b, c, kernel * kernel, h, w)
    return (cols * weight).sum(dim=2)
