"""The COPS losses: the base loss, the depth-aware contrastive loss and pseudo-depth supervision.

Every function is a pure tensor function with keyword-only options; ``method.md`` (sections 2,
4, 5, 6) is the binding specification and the paper's equation numbers are cited on each one.
Tensors are (B, C, H, W) and depths are metres, where 0 means "no measurement"
(``cops.data.valid_mask``).

The LightningModule combines them (eq. 12-13)::

    w_si, w_contr = pseudo_weights(epoch, max_epochs, si=True, contr=True)
    loss = base_loss(out.depth, gt, image, aux_preds=out.aux_preds)
    if w_si:
        loss = loss + w_pseudo * w_si * scale_invariant_loss(out.depth, pseudo)
    if w_contr:
        loss = loss + w_pseudo * w_contr * contrastive_loss(head(out.guidance), pseudo, gt)
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor
from torch.autograd.function import FunctionCtx, once_differentiable

from cops.data.batch import valid_mask

__all__ = [
    "base_loss",
    "contrastive_loss",
    "edge_smoothness",
    "gt_loss",
    "masked_mse",
    "pseudo_weights",
    "scale_invariant_loss",
    "stage_beta",
]

#: Predicted depths are clamped to at least this many metres before the log of L_SI.
SI_MIN_DEPTH = 1e-3

#: Largest (rows x columns) similarity block the contrastive loss materialises at once. About
#: 16 MiB of float32 per block, with at most three such buffers alive, so the loss's working
#: memory stays ~50 MiB at any batch size (paper scale: one pseudo-class of 60 queries against a
#: band of 41 classes is 60 x 2460 = 0.15M, far below this).
CHUNK_ELEMS = 1 << 22


def _zero_with_graph(x: Tensor) -> Tensor:
    """A 0-dim zero connected to ``x``'s graph, so ``backward()`` works (and gives zeros).

    Summing an empty slice, rather than ``x.sum() * 0``, stays 0 even if ``x`` holds inf/NaN.
    """
    return x.flatten()[:0].sum()


def _check_same_shape(name_a: str, a: Tensor, name_b: str, b: Tensor) -> None:
    if a.shape != b.shape:
        raise ValueError(f"{name_a} has shape {tuple(a.shape)} but {name_b} has {tuple(b.shape)}")


# ---------------------------------------------------------------------------------------------
# Base loss (eq. 9-11)
# ---------------------------------------------------------------------------------------------


def gt_loss(pred: Tensor, gt: Tensor) -> Tensor:
    """``L_GT`` (eq. 11): smooth L1 (beta = 1 m) against the ground truth.

    Args:
        pred: (B, 1, H, W) predicted depth, metres.
        gt: (B, 1, H, W) semi-dense ground truth, metres, 0 = no measurement.

    Returns:
        0-dim tensor: the mean over **every GT pixel of the batch** (pooled, not per image),
        i.e. ``sum_j l_j / #{gt_j > 0}``. Resolved (method.md section 2): the paper's
        ``N = total number of pixels`` would make the loss scale with GT density. Zero (with a
        graph) when the batch has no GT pixel.
    """
    _check_same_shape("pred", pred, "gt", gt)
    mask = valid_mask(gt)
    if not bool(mask.any()):
        return _zero_with_graph(pred)
    return F.smooth_l1_loss(pred[mask], gt[mask], beta=1.0)


def edge_smoothness(pred: Tensor, image: Tensor) -> Tensor:
    """``L_e`` (eq. 10): edge-aware smoothness ``|dx D| e^{-|dx I|} + |dy D| e^{-|dy I|}``.

    Forward differences. ``|dx I|`` is the mean over the image's channels of the absolute
    difference; each of the two terms is a mean over its (B, 1, H, W-1) or (B, 1, H-1, W)
    positions and the two means are added (method.md section 2). A term with no position
    (W = 1 or H = 1) is 0.

    Args:
        pred: (B, 1, H, W) predicted depth, metres.
        image: (B, C, H, W) the network's (normalised) input image.
    """
    if pred.shape[0] != image.shape[0] or pred.shape[-2:] != image.shape[-2:]:
        raise ValueError(
            f"pred has shape {tuple(pred.shape)} but image has {tuple(image.shape)}; "
            "expected the same batch size and H x W"
        )
    image = image.detach()  # the input image is data, never optimised
    dx_d = (pred[..., :, 1:] - pred[..., :, :-1]).abs()  # (B, 1, H, W-1)
    dy_d = (pred[..., 1:, :] - pred[..., :-1, :]).abs()  # (B, 1, H-1, W)
    dx_i = (image[..., :, 1:] - image[..., :, :-1]).abs().mean(1, keepdim=True)  # (B, 1, H, W-1)
    dy_i = (image[..., 1:, :] - image[..., :-1, :]).abs().mean(1, keepdim=True)  # (B, 1, H-1, W)
    loss = _zero_with_graph(pred)
    if dx_d.numel():
        loss = loss + (dx_d * torch.exp(-dx_i)).mean()
    if dy_d.numel():
        loss = loss + (dy_d * torch.exp(-dy_i)).mean()
    return loss


def base_loss(
    pred: Tensor,
    gt: Tensor,
    image: Tensor,
    *,
    w_edge: float = 0.01,
    w_gt: float = 1.0,
    aux_preds: Sequence[tuple[float, Tensor]] = (),
) -> Tensor:
    """``L_base = w_e L_e + w_GT L_GT`` (eq. 9).

    Args:
        pred: (B, 1, H, W) final predicted depth, metres; weight 1 in ``L_GT``, and the only
            prediction ``L_e`` sees (method.md section 2).
        gt: (B, 1, H, W) semi-dense ground truth, metres, 0 = no measurement.
        image: (B, C, H, W) the network's normalised input image.
        w_edge, w_gt: the weights ``w_e`` (0.01) and ``w_GT`` (1.0).
        aux_preds: ``(weight, (B, 1, H, W) depth)`` pairs that ``L_GT`` also supervises: a
            multi-output network's official weighting (LRRU 0.8^k, BP-Net 2^-k), i.e.
            ``L_GT = gt_loss(pred) + sum_k weight_k * gt_loss(pred_k)``.
    """
    l_gt = gt_loss(pred, gt)
    for weight, aux in aux_preds:
        l_gt = l_gt + weight * gt_loss(aux, gt)
    return w_edge * edge_smoothness(pred, image) + w_gt * l_gt


def masked_mse(pred: Tensor, gt: Tensor) -> Tensor:
    """GuideNet's official loss, kept as an option: ``mean(((gt > 1e-3) * (pred - gt))^2)``.

    The mean is over **all** pixels of the batch, measured or not, exactly as in GuideNet's
    ``criteria.MSE`` (networks.md section 4), so it scales with GT density.

    Args:
        pred, gt: (B, 1, H, W) depth in metres.
    """
    _check_same_shape("pred", pred, "gt", gt)
    valid = (gt > 1e-3).to(pred.dtype)
    return (valid * (pred - gt)).square().mean()


# ---------------------------------------------------------------------------------------------
# Depth-aware contrastive loss (eq. 1-5)
# ---------------------------------------------------------------------------------------------


class _Samples(NamedTuple):
    """Class-balanced samples, sorted by (image, pseudo-class)."""

    flat: Tensor  # (M,) long, flat index into B*H*W
    batch: Tensor  # (M,) long, image of each sample
    cls: Tensor  # (M,) long, pseudo-class y of each sample


def _pseudo_classes(pseudo_depth: Tensor, gt: Tensor, *, bin_width: float) -> tuple[Tensor, Tensor]:
    """Pseudo-classes ``floor(D_pseudo / bin_width)`` (eq. 1) and the eligible pixels.

    Args:
        pseudo_depth, gt: (B, 1, H, W) metres, 0 = none.

    Returns:
        ``(classes (B, H*W) long, eligible (B, H*W) bool)``; eligible = pseudo-depth and no GT
        (method.md section 4.2). Classes are 0 where not eligible.
    """
    B = pseudo_depth.shape[0]
    pseudo = pseudo_depth.detach().reshape(B, -1)
    eligible = valid_mask(pseudo) & ~valid_mask(gt.detach().reshape(B, -1))
    classes = torch.floor(torch.where(eligible, pseudo, 0.0) / bin_width).long()
    return classes, eligible


def _sample_per_class(
    classes: Tensor, eligible: Tensor, *, n: int | None, generator: torch.Generator | None = None
) -> _Samples:
    """Draw at most ``n`` eligible pixels per (image, pseudo-class), uniformly, no replacement.

    Args:
        classes: (B, N) long pseudo-classes (any value where not eligible).
        eligible: (B, N) bool, the pixels that may be drawn.
        n: the cap per class; None takes every eligible pixel (deterministic).
        generator: random source, on ``classes``' device.

    Returns:
        The drawn samples sorted by (image, class); the order within a class is random.
    """
    N = classes.shape[1]
    flat = eligible.reshape(-1).nonzero().squeeze(1)  # (E,) eligible flat indices
    if n is not None and flat.numel():
        # A uniformly random order, then a stable sort by group: the first n of each group
        # are a uniform draw without replacement.
        perm = torch.randperm(flat.numel(), generator=generator, device=flat.device)
        flat = flat[perm]
    img = flat // N
    y = classes.reshape(-1)[flat]
    span = int(y.max()) - int(y.min()) + 1 if flat.numel() else 1
    group = img * span + (y - (y.min() if flat.numel() else 0))  # (E,) unique per (image, class)
    order = torch.sort(group, stable=True).indices
    flat, img, y, group = flat[order], img[order], y[order], group[order]
    if n is not None and flat.numel():
        _, counts = torch.unique_consecutive(group, return_counts=True)
        starts = torch.cumsum(counts, 0) - counts
        rank = torch.arange(flat.numel(), device=flat.device) - starts.repeat_interleave(counts)
        keep = rank < n
        flat, img, y = flat[keep], img[keep], y[keep]
    return _Samples(flat, img, y)


class _Chunk(NamedTuple):
    """Queries ``rows`` of one pseudo-class, against their band ``cols`` of reference samples.

    All rows share a class, so the band, the positive columns ``[pos0, pos1)`` (``|dy| <
    psi_min``, the query itself included) and the negative columns (the rest of the band:
    ``[col0, pos0)`` and ``[pos1, col1)``) are contiguous ranges of the sorted samples.
    """

    row0: int
    row1: int
    col0: int
    col1: int
    pos0: int
    pos1: int


def _plan_chunks(
    samples: _Samples, *, psi_min: int, psi_max: int | None, max_elems: int
) -> list[_Chunk]:
    """Split the sorted samples into query chunks whose band fits in ``max_elems``.

    One chunk per (image, class) group that has at least one query with a non-empty P(q) and
    N(q) (the others contribute nothing, eq. 4-5, method.md section 4.6); groups larger than
    the budget are split by rows.
    """
    if samples.cls.numel() == 0:
        return []
    y, img = samples.cls, samples.batch
    y_min, y_max = int(y.min()), int(y.max())
    # With no upper margin every class of the image is in the band.
    reach = max(psi_max if psi_max is not None else y_max - y_min, psi_min)
    # One sortable key per sample; images are spaced so no band crosses into the next image.
    stride = (y_max - y_min) + reach + 2
    key = img * stride + (y - y_min)  # (M,) non-decreasing
    g_key, counts = torch.unique_consecutive(key, return_counts=True)  # (G,)
    g_end = torch.cumsum(counts, 0)
    g_start = g_end - counts
    col0 = torch.searchsorted(key, g_key - reach, right=False)
    col1 = torch.searchsorted(key, g_key + reach, right=True)
    pos0 = torch.searchsorted(key, g_key - (psi_min - 1), right=False)
    pos1 = torch.searchsorted(key, g_key + (psi_min - 1), right=True)
    bounds = torch.stack([g_start, g_end, col0, col1, pos0, pos1], 1).tolist()  # one sync
    chunks = []
    for r0, r1, c0, c1, p0, p1 in bounds:
        has_positive = p1 - p0 >= 2  # someone besides the query itself
        has_negative = (p0 - c0) + (c1 - p1) >= 1
        if not (has_positive and has_negative):
            continue
        step = max(1, max_elems // (c1 - c0))
        for s in range(r0, r1, step):
            chunks.append(_Chunk(s, min(s + step, r1), c0, c1, p0, p1))
    return chunks


def _chunk_logits(f: Tensor, c: _Chunk, inv_tau: float) -> Tensor:
    """``s(q, k) / tau`` for the chunk's queries against its band: (R, W)."""
    return (f[c.row0 : c.row1] * inv_tau) @ f[c.col0 : c.col1].T  # (R, C) @ (C, W)


def _neg_logsumexp(a: Tensor, c: _Chunk) -> Tensor:
    """``log sum_{k in N(q)} exp(a_qk)`` per row of ``a`` (R, W), max-shifted (stable)."""
    left, right = a[:, : c.pos0 - c.col0], a[:, c.pos1 - c.col0 :]
    parts = [p for p in (left, right) if p.shape[1]]
    m = torch.stack([p.amax(1) for p in parts]).amax(0)  # (R,)
    total = torch.stack([(p - m[:, None]).exp_().sum(1) for p in parts]).sum(0)  # (R,) >= 1
    return m + torch.log(total)


def _self_columns(c: _Chunk, device: torch.device) -> tuple[Tensor, Tensor]:
    """(row, column) of each query itself inside the chunk's positive block."""
    rows = torch.arange(c.row1 - c.row0, device=device)
    return rows, rows + (c.row0 - c.pos0)


class _BandContrast(torch.autograd.Function):
    """Per-query contrastive losses ``l_q`` (eq. 4-5) over the class band, chunk by chunk.

    Forward and backward both recompute each chunk's (R, W) similarities, so memory is
    O(chunk), not O(queries x band), whatever the batch size (the autograd graph of a plain
    implementation would keep every chunk's logits alive until backward). With
    ``a = s / tau``, ``L_q = logsumexp_{N(q)} a`` and ``|P|`` the positives of ``q``::

        l_q = 1/|P| sum_{k+ in P(q)} -log(e^{a_qk+} / (e^{a_qk+} + e^{L_q}))
            = 1/|P| sum_{k+ in P(q)} softplus(L_q - a_qk+)
        dl_q/da_qk+ = -sigmoid(L_q - a_qk+) / |P|
        dl_q/da_qk- = (sum_{k+} sigmoid(L_q - a_qk+)) / |P| * softmax_{N(q)}(a_q)_k-
    """

    @staticmethod
    def forward(ctx: FunctionCtx, f: Tensor, chunks: list[_Chunk], inv_tau: float) -> Tensor:
        # f: (M, C) L2-normalised sample features.
        loss = f.new_zeros(f.shape[0])  # (M,) 0 where a query is not counted
        lse = f.new_zeros(f.shape[0])  # (M,) L_q, kept for backward
        for c in chunks:
            a = _chunk_logits(f, c, inv_tau)  # (R, W)
            L = _neg_logsumexp(a, c)  # (R,)
            pos = F.softplus(L[:, None] - a[:, c.pos0 - c.col0 : c.pos1 - c.col0])  # (R, P+1)
            pos[_self_columns(c, f.device)] = 0.0  # k != q in P(q)
            loss[c.row0 : c.row1] = pos.sum(1) / (c.pos1 - c.pos0 - 1)
            lse[c.row0 : c.row1] = L
        ctx.save_for_backward(f, lse)
        ctx.chunks, ctx.inv_tau = chunks, inv_tau  # type: ignore[attr-defined]
        return loss

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, grad_loss: Tensor) -> tuple[Tensor, None, None]:
        f, lse = ctx.saved_tensors
        inv_tau: float = ctx.inv_tau
        grad_f = torch.zeros_like(f)  # (M, C)
        for c in ctx.chunks:
            rows, cols = slice(c.row0, c.row1), slice(c.col0, c.col1)
            p0, p1 = c.pos0 - c.col0, c.pos1 - c.col0
            L = lse[rows, None]  # (R, 1)
            g = grad_loss[rows, None] / (c.pos1 - c.pos0 - 1)  # (R, 1) dloss/dl_q / |P|
            da = _chunk_logits(f, c, inv_tau)  # (R, W) logits, overwritten with dloss/da
            sig = torch.sigmoid(L - da[:, p0:p1])  # (R, P+1)
            sig[_self_columns(c, f.device)] = 0.0
            g_neg = g * sig.sum(1, keepdim=True)  # (R, 1)
            for part in (da[:, :p0], da[:, p1:]):
                part.sub_(L).exp_().mul_(g_neg)  # softmax over N(q), scaled
            da[:, p0:p1] = -g * sig
            da.mul_(inv_tau)  # d/ds = d/da / tau
            grad_f[rows] += da @ f[cols]  # (R, W) @ (W, C)
            grad_f[cols] += da.T @ f[rows]  # (W, R) @ (R, C)
        return grad_f, None, None


def contrastive_loss(
    features: Tensor,
    pseudo_depth: Tensor,
    gt: Tensor,
    *,
    n: int | None = 60,
    psi_min: int = 1,
    psi_max: int | None = 20,
    temperature: float = 0.1,
    bin_width: float = 0.5,
    generator: torch.Generator | None = None,
) -> Tensor:
    """``L_contr`` (eq. 1-5): depth-aware contrastive loss with margin sampling.

    1. Pseudo-classes ``y = floor(D_pseudo / bin_width)`` (eq. 1; ``d_min = 0``, 0.5 m bins).
    2. Eligible pixels: ``D_pseudo > 0`` and no GT there (GT pixels are excluded).
    3. Per image and pseudo-class, at most ``n`` eligible pixels drawn uniformly without
       replacement; they are both the queries and the references.
    4. ``P(q) = {k != q : |y_q - y_k| < psi_min}``, ``N(q) = {k : psi_min <= |y_q - y_k| <=
       psi_max}`` (eq. 2-3), within the query's own image.
    5. ``s(q, k) = f_q . f_k`` on L2-normalised features, per-query loss eq. 4-5 with
       temperature ``tau``; a query with empty P(q) or N(q) is not counted.
    6. Reduction (Resolved, method.md section 4.7): per image the mean over its counted
       queries, then the mean over images with at least one counted query.

    Cost: samples are sorted by (image, class); each class's queries meet only the band of
    classes within ``psi_max`` of theirs, chunk by chunk (``CHUNK_ELEMS``), with a
    max-shifted log-sum-exp and a hand-written backward that recomputes the similarities, so
    memory is bounded at any batch size (method.md section 4.8).

    Args:
        features: (B, C, H, W) the projection head's raw output (normalised here).
        pseudo_depth: (B, 1, H, W) pseudo-depth in metres, 0 = none.
        gt: (B, 1, H, W) ground truth in metres, 0 = no measurement.
        n: samples per pseudo-class per image; None = every eligible pixel (deterministic).
        psi_min: the positive margin (classes); ``>= 1``.
        psi_max: the largest negative class distance; None = no upper margin.
        temperature: ``tau`` (Resolved: 0.1; not stated in the paper).
        bin_width: pseudo-class width in metres.
        generator: random source of the sampling, on ``features``' device.

    Returns:
        0-dim loss; 0 (with a graph, so ``backward`` works) when no image has a counted query.
    """
    if features.dim() != 4:
        raise ValueError(f"features must be (B, C, H, W), got shape {tuple(features.shape)}")
    _check_same_shape("pseudo_depth", pseudo_depth, "gt", gt)
    B, _, H, W = features.shape
    if pseudo_depth.shape != (B, 1, H, W):
        raise ValueError(
            f"pseudo_depth has shape {tuple(pseudo_depth.shape)}, expected {(B, 1, H, W)} "
            f"to match features {tuple(features.shape)}"
        )
    if n is not None and n < 1:
        raise ValueError(f"n must be >= 1 or None, got {n}")
    if psi_min < 1:
        raise ValueError(f"psi_min must be >= 1, got {psi_min}")
    if psi_max is not None and psi_max < psi_min:
        raise ValueError(f"psi_max ({psi_max}) must be >= psi_min ({psi_min}) or None")
    if not temperature > 0 or not bin_width > 0:
        raise ValueError(
            f"temperature and bin_width must be > 0, got {temperature} and {bin_width}"
        )

    classes, eligible = _pseudo_classes(pseudo_depth, gt, bin_width=bin_width)  # (B, HW)
    samples = _sample_per_class(classes, eligible, n=n, generator=generator)
    chunks = _plan_chunks(samples, psi_min=psi_min, psi_max=psi_max, max_elems=CHUNK_ELEMS)
    if not chunks:
        return _zero_with_graph(features)

    pix = samples.flat % (H * W)
    f = features[samples.batch, :, pix // W, pix % W]  # (M, C), gathers only the samples
    f = F.normalize(f.to(torch.promote_types(f.dtype, torch.float32)), dim=1)
    per_query: Tensor = _BandContrast.apply(f, chunks, 1.0 / temperature)

    counted = torch.zeros(f.shape[0], dtype=torch.bool, device=f.device)
    for c in chunks:
        counted[c.row0 : c.row1] = True
    n_img = torch.zeros(B, device=f.device).index_add_(0, samples.batch, counted.float())  # (B,)
    sum_img = per_query.new_zeros(B).index_add(0, samples.batch, per_query)  # (B,)
    has = n_img > 0
    return (sum_img[has] / n_img[has]).mean()


# ---------------------------------------------------------------------------------------------
# Pseudo-depth supervision (eq. 6)
# ---------------------------------------------------------------------------------------------


def _sample_si_pixels(
    valid: Tensor, *, alpha: float | None, generator: torch.Generator | None = None
) -> Tensor:
    """``R_sample``: per image, ``round(alpha * count)`` of its ``valid`` pixels, uniformly.

    Args:
        valid: (B, ...) bool, the pixels with pseudo-depth.
        alpha: sampled fraction in (0, 1]; None or 1.0 = every valid pixel.
        generator: random source, on ``valid``'s device.

    Returns:
        (B, ...) bool mask of the drawn pixels. ``round`` is Python's (ties to even).
    """
    if alpha is None or alpha == 1.0:
        return valid.clone()
    if not 0.0 < alpha <= 1.0:
        raise ValueError(f"alpha must be in (0, 1] or None, got {alpha}")
    flat = valid.reshape(valid.shape[0], -1)  # (B, N)
    chosen = torch.zeros_like(flat)
    for b in range(flat.shape[0]):  # a handful of images; each draw is one randperm
        idx = flat[b].nonzero().squeeze(1)
        k = round(alpha * idx.numel())
        perm = torch.randperm(idx.numel(), generator=generator, device=idx.device)
        chosen[b, idx[perm[:k]]] = True
    return chosen.reshape(valid.shape)


def scale_invariant_loss(
    pred: Tensor,
    pseudo_depth: Tensor,
    *,
    alpha: float | None = 0.25,
    lam: float = 0.5,
    generator: torch.Generator | None = None,
) -> Tensor:
    """``L_SI`` (eq. 6, Eigen et al.'s form): ``mean(d^2) - lam * mean(d)^2`` per image.

    ``d_j = log D_pseudo_j - log max(D_pred_j, 1e-3)`` over ``R_sample``: a uniform random
    subset of ``round(alpha * count)`` of the image's pixels with pseudo-depth (``alpha`` None
    or 1.0: all of them). Resolved (method.md section 5): the paper divides the squared sum by
    ``|R|`` only once, which is unbounded below; this divides both sums by ``|R|``.

    Args:
        pred: (B, 1, H, W) predicted depth, metres.
        pseudo_depth: (B, 1, H, W) pseudo-depth, metres, 0 = none.
        alpha: sampled fraction in (0, 1]; None = all pixels.
        lam: ``lambda`` (0.5).
        generator: random source of the sampling, on ``pred``'s device.

    Returns:
        0-dim loss: the mean over images with a non-empty ``R_sample``; 0 (with a graph) if
        none has one.
    """
    _check_same_shape("pred", pred, "pseudo_depth", pseudo_depth)
    pseudo = pseudo_depth.detach()
    chosen = _sample_si_pixels(valid_mask(pseudo), alpha=alpha, generator=generator)
    B = pred.shape[0]
    chosen = chosen.reshape(B, -1)  # (B, N)
    count = chosen.sum(1)  # (B,)
    has = count > 0
    if not bool(has.any()):
        return _zero_with_graph(pred)
    log_pseudo = torch.log(torch.where(chosen, pseudo.reshape(B, -1), 1.0))
    log_pred = torch.log(pred.reshape(B, -1).clamp(min=SI_MIN_DEPTH))
    d = torch.where(chosen, log_pseudo - log_pred, 0.0)  # (B, N), 0 outside R_sample
    n = count[has].to(d.dtype)
    mean_d = d[has].sum(1) / n  # (B',)
    mean_d2 = d[has].square().sum(1) / n  # (B',)
    return (mean_d2 - lam * mean_d.square()).mean()


# ---------------------------------------------------------------------------------------------
# Stage-wise schedule (eq. 12)
# ---------------------------------------------------------------------------------------------


def stage_beta(epoch: int, max_epochs: int) -> float:
    """``beta`` of eq. 12: 1.0 in the first half of training, else 0.0.

    ``beta = 1`` iff ``t <= T / 2`` with the 1-based epoch ``t = epoch + 1`` (``epoch`` is the
    0-based index Lightning reports). T = 40: 1 for epochs 0..19, 0 for 20..39; T = 5: 1 for
    epochs 0 and 1.
    """
    if max_epochs < 1:
        raise ValueError(f"max_epochs must be >= 1, got {max_epochs}")
    if epoch < 0:
        raise ValueError(f"epoch is a 0-based index, got {epoch}")
    return 1.0 if epoch + 1 <= max_epochs / 2 else 0.0


def pseudo_weights(
    epoch: int, max_epochs: int, *, si: bool = True, contr: bool = True
) -> tuple[float, float]:
    """(weight of ``L_SI``, weight of ``L_contr``) inside ``L_pseudo`` (eq. 12).

    Both enabled: ``(beta, 1 - beta)``. Only one enabled (the ablations): that one has weight
    1 in every epoch (method.md section 6). Neither: ``(0, 0)``. A term with weight 0 need not
    be computed at all.
    """
    if si and contr:
        beta = stage_beta(epoch, max_epochs)
        return beta, 1.0 - beta
    return float(si), float(contr)
