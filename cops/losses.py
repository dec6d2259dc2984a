"""The COPS losses: the base loss, the depth-aware contrastive loss and pseudo-depth supervision.

Every function is a pure tensor function with keyword-only options; ``docs/method.md`` (§3,
§5, §6, §7) is the binding specification and the paper's equation numbers are cited on each one.
Tensors are (B, C, H, W) and depths are metres, where 0 means "no measurement"
(``cops.data.valid_mask``).

The LightningModule combines them (paper eq. 11-12)::

    w_si, w_contr = pseudo_weights(epoch, max_epochs, si=True, contr=True)
    loss = base_loss(out.depth, gt, image, aux_preds=out.aux_preds)
    if w_si:
        loss = loss + w_pseudo * w_si * scale_invariant_loss(out.depth, pseudo)
    if w_contr:
        loss = loss + w_pseudo * w_contr * contrastive_loss(head(out.guidance), pseudo, gt)

Mixed precision: every loss runs with autocast off and its floating inputs cast up to float32
(``_in_float32``), so the contrastive loss's matmuls, exp and log-sum, the SI loss's logs and the
edge term's exp never run in bfloat16 or float16; the gradient flows back to the half-precision
activations through the casts.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple, ParamSpec, TypeVar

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

#: The contrastive loss keeps its forward exponentials for backward up to this many bytes
#: (one matmul and one exp per pair less in backward) and recomputes the rest.
SAVED_BLOCK_BYTES = 256 << 20


class _BlockSizes(NamedTuple):
    """How the contrastive loss tiles the band of its similarity matrix (docs/method.md §5.8)."""

    max_elems: int
    """Largest (rows x columns) block materialised at once; at most ~3 such buffers are alive."""
    overhead_elems: int
    """The fixed cost of one more block (calls, launches), in block entries' worth of work:
    consecutive pseudo-classes share a block when that wastes fewer entries than this."""


#: Per device type. CPU: 16 MiB float32 blocks; a block's ~25 calls cost about as much as
#: 8k-16k entries (2k-16k all time the same within noise in ``benchmarks/bench_losses.py``).
#: CUDA: bigger blocks, merged eagerly, as a kernel launch costs far more than computing
#: wasted entries (untuned: no GPU was at hand).
BLOCK_SIZES: dict[str, _BlockSizes] = {
    "cpu": _BlockSizes(max_elems=1 << 22, overhead_elems=1 << 13),
    "cuda": _BlockSizes(max_elems=1 << 25, overhead_elems=1 << 21),
}


_P = ParamSpec("_P")
_R = TypeVar("_R")


def _up(x: Any) -> Any:
    """``x`` with every floating tensor in it (tuples and lists too) at least float32."""
    if isinstance(x, Tensor):
        return x.to(torch.promote_types(x.dtype, torch.float32)) if x.is_floating_point() else x
    if isinstance(x, tuple | list):
        return type(x)(_up(v) for v in x)
    return x


def _in_float32(fn: Callable[_P, _R]) -> Callable[_P, _R]:
    """Run a loss with autocast off and its floating inputs cast up to float32 (mixed
    precision: bf16/fp16 activations in, a float32 loss out)."""

    @functools.wraps(fn)
    def wrapper(*args: _P.args, **kwargs: _P.kwargs) -> _R:
        mixed = torch.is_autocast_enabled("cpu") or torch.is_autocast_enabled("cuda")
        if not mixed and not any(_has_half(a) for a in (*args, *kwargs.values())):
            return fn(*args, **kwargs)  # the float32 path is untouched
        with contextlib.ExitStack() as stack:
            for device in ("cpu", "cuda"):
                if torch.is_autocast_enabled(device):
                    stack.enter_context(torch.autocast(device, enabled=False))
            return fn(*_up(args), **{k: _up(v) for k, v in kwargs.items()})

    return wrapper


def _has_half(x: Any) -> bool:
    if isinstance(x, Tensor):
        return x.dtype in (torch.float16, torch.bfloat16)
    if isinstance(x, tuple | list):
        return any(_has_half(v) for v in x)
    return False


def _zero_with_graph(x: Tensor) -> Tensor:
    """A 0-dim zero connected to ``x``'s graph, so ``backward()`` works (and gives zeros).

    Summing an empty slice, rather than ``x.sum() * 0``, stays 0 even if ``x`` holds inf/NaN.
    """
    return x.flatten()[:0].sum()


def _check_same_shape(name_a: str, a: Tensor, name_b: str, b: Tensor) -> None:
    if a.shape != b.shape:
        raise ValueError(f"{name_a} has shape {tuple(a.shape)} but {name_b} has {tuple(b.shape)}")


# ---------------------------------------------------------------------------------------------
# Base loss (paper eq. 7-10)
# ---------------------------------------------------------------------------------------------


@_in_float32
def gt_loss(pred: Tensor, gt: Tensor) -> Tensor:
    """``L_GT`` (eq. 9-10): smooth L1 (beta = 1 m) against the ground truth.

    Args:
        pred: (B, 1, H, W) predicted depth, metres.
        gt: (B, 1, H, W) semi-dense ground truth, metres, 0 = no measurement.

    Returns:
        0-dim tensor: the mean over **every GT pixel of the batch** (pooled, not per image),
        i.e. ``sum_j l_j / #{gt_j > 0}``. Resolved (docs/method.md §3.3): the paper's
        ``N = total number of pixels`` would make the loss scale with GT density. Zero (with a
        graph) when the batch has no GT pixel.
    """
    _check_same_shape("pred", pred, "gt", gt)
    mask = valid_mask(gt)
    if not bool(mask.any()):
        return _zero_with_graph(pred)
    return F.smooth_l1_loss(pred[mask], gt[mask], beta=1.0)


@_in_float32
def edge_smoothness(pred: Tensor, image: Tensor) -> Tensor:
    """``L_e`` (eq. 8): edge-aware smoothness ``|dx D| e^{-|dx I|} + |dy D| e^{-|dy I|}``.

    Forward differences. ``|dx I|`` is the mean over the image's channels of the absolute
    difference; each of the two terms is a mean over its (B, 1, H, W-1) or (B, 1, H-1, W)
    positions and the two means are added (docs/method.md §3.2). A term with no position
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


@_in_float32
def base_loss(
    pred: Tensor,
    gt: Tensor,
    image: Tensor,
    *,
    w_edge: float = 0.01,
    w_gt: float = 1.0,
    aux_preds: Sequence[tuple[float, Tensor]] = (),
) -> Tensor:
    """``L_base = w_e L_e + w_GT L_GT`` (eq. 7).

    Args:
        pred: (B, 1, H, W) final predicted depth, metres; weight 1 in ``L_GT``, and the only
            prediction ``L_e`` sees (docs/method.md §3.4).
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


@_in_float32
def masked_mse(pred: Tensor, gt: Tensor) -> Tensor:
    """GuideNet's official loss, kept as an option: ``mean(((gt > 1e-3) * (pred - gt))^2)``.

    The mean is over **all** pixels of the batch, measured or not, exactly as in GuideNet's
    ``criteria.MSE`` (docs/networks.md §5), so it scales with GT density.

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
        (docs/method.md §5.2). Classes are 0 where not eligible.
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
    if classes.shape[0] * span < 2**31:
        group = group.to(torch.int32)  # sorts about twice as fast as int64
    order = torch.sort(group, stable=True).indices
    flat, img, y, group = flat[order], img[order], y[order], group[order]
    if n is not None and flat.numel():
        _, counts = torch.unique_consecutive(group, return_counts=True)
        starts = torch.cumsum(counts, 0) - counts
        rank = torch.arange(flat.numel(), device=flat.device) - starts.repeat_interleave(counts)
        keep = rank < n
        flat, img, y = flat[keep], img[keep], y[keep]
    return _Samples(flat, img, y)


_Span = tuple[int, int, int, int]  # (r0, r1, c0, c1): rows [r0, r1) against columns [c0, c1)


class _Block(NamedTuple):
    """Rows ``[r0, r1)`` (queries) against columns ``[c0, c1)`` (references) of the sorted
    samples. A block merged from several (image, class) groups lists each group's own span in
    ``groups``; its entries outside them are zeroed (``_zero_outside``). ``groups`` is empty
    for a block of one group, whose span is the whole block."""

    r0: int
    r1: int
    c0: int
    c1: int
    groups: tuple[_Span, ...] = ()


class _Plan(NamedTuple):
    """Which blocks of the sorted sample-by-sample similarity matrix the loss needs.

    ``neg`` covers each unordered negative pair once: a group's queries against the negatives
    above their class (``psi_min <= y_k - y_q <= psi_max``, same image); the negatives below
    come from the other group's block, by symmetry of ``s``. ``pos``: each counted group's
    queries against their positive region ``|y_q - y_k| < psi_min`` (the query itself
    included, and zeroed). ``n_pos`` (M,) is ``|P(q)|``, clamped to 1 for uncounted queries;
    ``pos0``, ``pos1``, ``band1`` are each query's column bounds.
    """

    neg: list[_Block]
    pos: list[_Block]
    n_pos: Tensor
    pos0: Tensor  # (M,) long: row q's positive region is [pos0[q], pos1[q])
    pos1: Tensor  # (M,) long: row q's upper negatives are [pos1[q], band1[q])
    band1: Tensor  # (M,) long


def _merge_spans(spans: list[_Span], sizes: _BlockSizes) -> list[_Block]:
    """Greedily merge consecutive groups' spans into blocks.

    The next group joins the current block when the merged block stays under
    ``sizes.max_elems`` entries and wastes fewer than ``sizes.overhead_elems`` entries more than
    the two blocks would separately (the union of banded spans computes entries nobody wants).
    A group too big for ``max_elems`` on its own is split by rows.
    """
    blocks: list[_Block] = []
    cur: list[_Span] = []  # the groups of the block being built

    def flush() -> None:
        if cur:
            r0, c0, r1, c1 = cur[0][0], cur[0][2], cur[-1][1], cur[-1][3]
            blocks.append(_Block(r0, r1, c0, c1, tuple(cur) if len(cur) > 1 else ()))

    for span in spans:
        r0, r1, c0, c1 = span
        size = (r1 - r0) * (c1 - c0)
        if cur and cur[-1][1] == r0:
            before = (cur[-1][1] - cur[0][0]) * (cur[-1][3] - cur[0][2])
            merged = (r1 - cur[0][0]) * (c1 - cur[0][2])
            if merged <= sizes.max_elems and merged - before - size < sizes.overhead_elems:
                cur.append(span)
                continue
        flush()
        cur = []
        if size > sizes.max_elems:
            step = max(1, sizes.max_elems // (c1 - c0))
            blocks.extend(_Block(s, min(s + step, r1), c0, c1) for s in range(r0, r1, step))
        elif size > 0:
            cur = [span]
    flush()
    return blocks


def _zero_outside(x: Tensor, b: _Block, lo: Tensor, hi: Tensor) -> Tensor:
    """Zero the entries of block ``x`` (R, K) outside each row's ``[lo[q], hi[q])``, in place.

    A block of a few groups zeroes its waste by slicing (cost ~ the waste); one of many small
    groups by a mask (a few whole-block passes, but a constant number of calls).
    """
    if len(b.groups) <= 4:
        for r0, r1, c0, c1 in b.groups:
            rows = slice(r0 - b.r0, r1 - b.r0)
            x[rows, : c0 - b.c0] = 0.0
            x[rows, c1 - b.c0 :] = 0.0
        return x
    cols = torch.arange(b.c0, b.c1, device=x.device)  # (K,)
    keep = (cols >= lo[b.r0 : b.r1, None]) & (cols < hi[b.r0 : b.r1, None])  # (R, K)
    return x.mul_(keep)


def _plan_blocks(
    samples: _Samples, *, psi_min: int, psi_max: int | None, sizes: _BlockSizes
) -> _Plan:
    """Cover the band of the similarity matrix with blocks of ``sizes``.

    Samples are sorted by (image, class), so for one (image, class) group the positives and
    the upper negatives are contiguous column ranges. A query has a loss only if it has a
    positive (another sample within ``psi_min``) and a negative on either side (eq. 4-5,
    docs/method.md §5.6), but every sample still serves as a negative for the others.
    """
    y, img = samples.cls, samples.batch
    if y.numel() == 0:
        return _Plan([], [], *(y.new_zeros(0),) * 4)
    y_min, y_max = int(y.min()), int(y.max())
    # With no upper margin every class of the image is in the band.
    reach = max(psi_max if psi_max is not None else y_max - y_min, psi_min)
    # One sortable key per sample; images are spaced so no band crosses into the next image.
    stride = (y_max - y_min) + reach + 2
    key = img * stride + (y - y_min)  # (M,) non-decreasing
    g_key, counts = torch.unique_consecutive(key, return_counts=True)  # (G,)
    g_end = torch.cumsum(counts, 0)
    g_start = g_end - counts
    band0 = torch.searchsorted(key, g_key - reach, right=False)
    band1 = torch.searchsorted(key, g_key + reach, right=True)
    pos0 = torch.searchsorted(key, g_key - (psi_min - 1), right=False)
    pos1 = torch.searchsorted(key, g_key + (psi_min - 1), right=True)
    bounds = torch.stack([g_start, g_end, band0, band1, pos0, pos1], 1).tolist()  # one sync

    neg_spans, pos_spans = [], []
    for r0, r1, b0, b1, p0, p1 in bounds:
        neg_spans.append((r0, r1, p1, b1))  # the negatives above the group's class
        has_positive = p1 - p0 >= 2  # someone besides the query itself
        has_negative = (p0 - b0) + (b1 - p1) >= 1
        if has_positive and has_negative:
            pos_spans.append((r0, r1, p0, p1))
    pos0_q, pos1_q, band1_q = (t.repeat_interleave(counts) for t in (pos0, pos1, band1))
    return _Plan(
        neg=_merge_spans(neg_spans, sizes),
        pos=_merge_spans(pos_spans, sizes),
        n_pos=(pos1_q - pos0_q - 1).clamp(min=1).to(torch.get_default_dtype()),
        pos0=pos0_q,
        pos1=pos1_q,
        band1=band1_q,
    )


def _self_entries(block: Tensor, b: _Block) -> Tensor:
    """View of each query's entry with itself in its (R, P) positive block."""
    return block.diagonal(offset=b.r0 - b.c0)  # row i is sample r0 + i, column j is c0 + j


class _BandContrast(torch.autograd.Function):
    """Per-query contrastive losses ``l_q`` (eq. 4-5), block by block over the class band.

    With unit features ``a = s / tau`` lies in ``[-1/tau, 1/tau]``, so ``1/tau`` (the logit of
    every query with itself) is the row maximum of the log-sum-exp: ``e_qk = exp(a_qk - 1/tau)``
    never overflows and, as long as ``exp(-2/tau)`` is a normal float, never underflows
    (``_work_dtype``). The shift is the same for every row, so ``e`` is symmetric and each
    negative block serves both its rows and its columns::

        S_q = sum_{k in N(q)} e_qk,   L_q = logsumexp_{N(q)} a_q = 1/tau + log S_q
        l_q = 1/|P| sum_{k+ in P(q)} -log(e^{a_qk+} / (e^{a_qk+} + e^{L_q}))
            = 1/|P| sum_{k+ in P(q)} softplus(L_q - a_qk+)
        dl_q/da_qk+ = -sigmoid(L_q - a_qk+) / |P|
        dl_q/dL_q   = sum_{k+} sigmoid(L_q - a_qk+) / |P|,   dL_q/da_qk- = e_qk- / S_q

    Backward reuses the forward's negative blocks up to ``SAVED_BLOCK_BYTES`` and recomputes
    the rest, so memory stays bounded at any batch size (a plain autograd graph would keep
    every block alive until backward).
    """

    @staticmethod
    def forward(ctx: FunctionCtx, f: Tensor, plan: _Plan, inv_tau: float) -> Tensor:
        # f: (M, C) L2-normalised sample features.
        fq, fk = _shifted_pair(f, inv_tau)
        n_pos = plan.n_pos.to(f.dtype)
        S = f.new_zeros(f.shape[0])  # (M,) sum over N(q) of e_qk
        kept: list[Tensor] = []  # blocks 0 .. len(kept) - 1, for backward
        budget = SAVED_BLOCK_BYTES // f.element_size()
        for i, b in enumerate(plan.neg):
            e = _neg_block(fq, fk, b, plan)  # (R, K)
            S[b.r0 : b.r1] += e.sum(1)
            S[b.c0 : b.c1] += e.sum(0)
            if len(kept) == i and budget >= e.numel():  # a prefix of the blocks
                kept.append(e)
                budget -= e.numel()
        L = torch.log(S) + inv_tau  # (M,), -inf only for queries without negatives
        loss = f.new_zeros(f.shape[0])  # (M,) 0 where a query is not counted
        for b in plan.pos:
            a = fq[b.r0 : b.r1, :-1] @ f[b.c0 : b.c1].T  # (R, P) = s / tau
            terms = _zero_outside(F.softplus(L[b.r0 : b.r1, None] - a), b, plan.pos0, plan.pos1)
            _self_entries(terms, b).zero_()  # k != q in P(q)
            loss[b.r0 : b.r1] = terms.sum(1) / n_pos[b.r0 : b.r1]
        ctx.save_for_backward(f, S, L, *kept)
        ctx.plan, ctx.inv_tau = plan, inv_tau  # type: ignore[attr-defined]
        return loss

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, grad_loss: Tensor) -> tuple[Tensor, None, None]:
        f, S, L, *kept = ctx.saved_tensors
        plan: _Plan = ctx.plan
        inv_tau: float = ctx.inv_tau
        fq, fk = _shifted_pair(f, inv_tau)
        n_pos = plan.n_pos.to(f.dtype)
        grad_f = torch.zeros_like(f)  # (M, C)
        coef = f.new_zeros(f.shape[0])  # (M,) dloss/dL_q / S_q / tau: the negatives' weight
        for b in plan.pos:
            rows, cols = slice(b.r0, b.r1), slice(b.c0, b.c1)
            g = grad_loss[rows] / n_pos[rows]  # (R,) dloss/dl_q / |P|
            sig = torch.sigmoid(L[rows, None] - fq[rows, :-1] @ f[cols].T)  # (R, P)
            _self_entries(_zero_outside(sig, b, plan.pos0, plan.pos1), b).zero_()
            coef[rows] = g * sig.sum(1) / S[rows] * inv_tau  # counted rows have S > 0
            ds = sig.mul_(-inv_tau * g[:, None])  # (R, P) dloss/ds on the positives
            grad_f[rows] += ds @ f[cols]
            grad_f[cols] += ds.T @ f[rows]
        for i, b in enumerate(plan.neg):
            rows, cols = slice(b.r0, b.r1), slice(b.c0, b.c1)
            # s_qk = s_kq enters both L_q and L_k.
            weight = coef[rows, None] + coef[None, cols]  # (R, K)
            if i < len(kept):
                ds = kept[i] * weight
            else:
                ds = _neg_block(fq, fk, b, plan).mul_(weight)  # recomputed
            grad_f[rows] += ds @ f[cols]
            grad_f[cols] += ds.T @ f[rows]
        return grad_f, None, None


def _shifted_pair(f: Tensor, inv_tau: float) -> tuple[Tensor, Tensor]:
    """(M, C+1) query and key features with ``[f_q/tau, -1/tau] . [f_k, 1] = a_qk - 1/tau``:
    the log-sum-exp shift folded into the matmul."""
    ones = f.new_ones(f.shape[0], 1)
    return torch.cat([f * inv_tau, -inv_tau * ones], 1), torch.cat([f, ones], 1)


def _neg_block(fq: Tensor, fk: Tensor, b: _Block, plan: _Plan) -> Tensor:
    """(R, K) ``e_qk = exp(a_qk - 1/tau)`` of a negative block, 0 outside its groups' spans."""
    e = (fq[b.r0 : b.r1] @ fk[b.c0 : b.c1].T).exp_()
    return _zero_outside(e, b, plan.pos1, plan.band1)


def _work_dtype(dtype: torch.dtype, temperature: float) -> torch.dtype:
    """The dtype the contrastive loss computes in: float32 or better, float64 for tiny tau.

    The shifted exponentials reach ``exp(-2/tau)``; that must stay a normal number (float32:
    ``2/tau < 87``, float64: ``< 708``), or negatives would silently round to zero.
    """
    dtype = torch.promote_types(dtype, torch.float32)
    if 2.0 / temperature < 80.0:
        return dtype
    if 2.0 / temperature < 700.0:
        return torch.float64
    raise ValueError(
        f"temperature {temperature} is too small: exp(-2/temperature) underflows even in "
        "float64; use temperature >= 0.003"
    )


@_in_float32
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
    6. Reduction (Resolved, docs/method.md §5.7): per image the mean over its counted
       queries, then the mean over images with at least one counted query.

    Cost: samples are sorted by (image, class); each class's queries meet only the band of
    classes within ``psi_max`` of theirs, block by block (``BLOCK_SIZES``), with a
    max-shifted log-sum-exp and a hand-written backward that reuses or recomputes the blocks,
    so memory is bounded at any batch size (docs/method.md §5.8).

    Args:
        features: (B, C, H, W) the projection head's raw output (normalised here).
        pseudo_depth: (B, 1, H, W) pseudo-depth in metres, 0 = none.
        gt: (B, 1, H, W) ground truth in metres, 0 = no measurement.
        n: samples per pseudo-class per image; None = every eligible pixel (deterministic).
        psi_min: the positive margin (classes); ``>= 1``.
        psi_max: the largest negative class distance; None = no upper margin.
        temperature: ``tau`` (Resolved: 0.1; not stated in the paper; docs/method.md §5.5).
        bin_width: pseudo-class width in metres.
        generator: random source of the sampling, on ``features``' device.

    Returns:
        0-dim loss (float32, or the features' dtype if wider); 0 (with a graph, so
        ``backward`` works) when no image has a counted query.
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
    dtype = _work_dtype(features.dtype, temperature)
    sizes = BLOCK_SIZES.get(features.device.type, BLOCK_SIZES["cpu"])
    plan = _plan_blocks(samples, psi_min=psi_min, psi_max=psi_max, sizes=sizes)
    if not plan.pos:
        return _zero_with_graph(features)

    pix = samples.flat % (H * W)
    f = features[samples.batch, :, pix // W, pix % W]  # (M, C), gathers only the samples
    f = F.normalize(f.to(dtype), dim=1)
    per_query: Tensor = _BandContrast.apply(f, plan, 1.0 / temperature)

    counted = torch.zeros(f.shape[0], dtype=torch.bool, device=f.device)
    for b in plan.pos:
        counted[b.r0 : b.r1] = True
    n_img = torch.zeros(B, device=f.device).index_add_(0, samples.batch, counted.float())  # (B,)
    sum_img = per_query.new_zeros(B).index_add(0, samples.batch, per_query)  # (B,)
    has = n_img > 0
    loss = (sum_img[has] / n_img[has]).mean()
    return loss.to(torch.promote_types(features.dtype, torch.float32))  # float64 only for tiny tau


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


@_in_float32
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
    or 1.0: all of them). Resolved (docs/method.md §6.2): the paper divides the squared sum by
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
# Stage-wise schedule (paper eq. 11)
# ---------------------------------------------------------------------------------------------


def stage_beta(epoch: int, max_epochs: int) -> float:
    """``beta`` of eq. 11: 1.0 in the first half of training, else 0.0.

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
    """(weight of ``L_SI``, weight of ``L_contr``) inside ``L_pseudo`` (eq. 11).

    Both enabled: ``(beta, 1 - beta)``. Only one enabled (the ablations): that one has weight
    1 in every epoch (docs/method.md §7.2). Neither: ``(0, 0)``. A term with weight 0 need not
    be computed at all.
    """
    if si and contr:
        beta = stage_beta(epoch, max_epochs)
        return beta, 1.0 - beta
    return float(si), float(contr)
