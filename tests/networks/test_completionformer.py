"""CompletionFormer: JCAT block against a naive reference, residual init, propagation, weights."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

from cops.networks.completionformer import (
    CFG,
    JCATBlock,
    PVTEncoder,
    build_completionformer,
    load_encoder_weights,
)
from tests.helpers.batches import tiny_batch


def _naive_sra(blk: JCATBlock, x: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """PVT spatial-reduction attention written out head by head with an explicit softmax."""
    attn = blk.attn
    b, _, c = x.shape
    d = c // attn.heads
    q = attn.q(x)
    if attn.sr_ratio > 1:
        reduced = attn.sr(x.transpose(1, 2).reshape(b, c, h, w)).flatten(2).transpose(1, 2)
        kv_in = attn.norm(reduced)
    else:
        kv_in = x
    kv = attn.kv(kv_in)
    k, v = kv[..., :c], kv[..., c:]
    heads = []
    for i in range(attn.heads):
        qi, ki, vi = (t[..., i * d : (i + 1) * d] for t in (q, k, v))
        weights = torch.softmax(qi @ ki.transpose(1, 2) / d**0.5, dim=-1)  # (B, N, M)
        heads.append(weights @ vi)
    return attn.proj(torch.cat(heads, dim=-1))


@pytest.mark.parametrize("sr_ratio", [1, 2])
def test_jcat_block_matches_a_naive_two_branch_reference(sr_ratio: int) -> None:
    torch.manual_seed(0)
    blk = JCATBlock(dim=20, heads=4, mlp_ratio=2, sr_ratio=sr_ratio, drop_path=0.1).eval()
    h, w = 6, 8
    x = torch.randn(2, h * w, 20)
    with torch.no_grad():
        out = blk(x, h, w)
        y = x + _naive_sra(blk, blk.norm1(x), h, w)
        y = y + blk.mlp.fc2(F.gelu(blk.mlp.fc1(blk.norm2(y))))
        # CBAM branch on the input tokens as a map: channel then spatial attention, residual.
        r = blk.resblock
        m = x.transpose(1, 2).reshape(2, 20, h, w)
        f = r.bn2(r.conv2(torch.relu(r.bn1(r.conv1(m)))))
        ca = torch.sigmoid(r.ca.fc(f.mean((2, 3), keepdim=True)) + r.ca.fc(f.amax((2, 3), True)))
        f = ca * f
        sa = torch.sigmoid(
            r.sa.conv1(torch.cat([f.mean(1, keepdim=True), f.max(1, keepdim=True)[0]], 1))
        )
        z = torch.relu(sa * f + m)
        fused = blk.concat_conv(torch.cat([y.transpose(1, 2).reshape(2, 20, h, w), z], 1))
    torch.testing.assert_close(out, fused.flatten(2).transpose(1, 2), atol=1e-5, rtol=1e-4)


def test_drop_path_is_per_sample_in_training_only() -> None:
    torch.manual_seed(0)
    blk = JCATBlock(dim=8, heads=1, mlp_ratio=2, sr_ratio=1, drop_path=0.5)
    x = torch.randn(16, 12, 8)
    with torch.no_grad():
        blk.eval()
        a, b = blk(x, 3, 4), blk(x, 3, 4)
        blk.train()
        c = blk(x, 3, 4)
    assert torch.equal(a, b)
    assert not torch.allclose(a, c)


def test_initial_depth_is_a_residual_on_the_sparse_input_and_prop_starts_as_identity() -> None:
    torch.manual_seed(0)
    net = build_completionformer(size="tiny", prop_time=6).eval()
    batch = tiny_batch(b=2, h=64, w=96, seed=1)
    with torch.no_grad():
        out = net(batch)
        init, _, _, _ = net.backbone(batch["image"], batch["sparse"])
    sparse = batch["sparse"]
    assert isinstance(sparse, torch.Tensor)
    torch.testing.assert_close(out.intermediates["pred_init"], init + sparse)
    assert (init >= 0).all()  # the residual head ends in a ReLU
    assert len(out.intermediates["pred_inter"]) == 6
    # The offset/affinity conv starts at zero: every neighbour weight is tanh(0) = 0, the
    # centre weight 1, so an untrained propagation returns its input.
    aff = out.intermediates["aff"]
    torch.testing.assert_close(aff[:, 4], torch.ones_like(aff[:, 4]))
    torch.testing.assert_close(out.depth, out.intermediates["pred_init"].clamp(min=0))


def test_trained_affinities_use_tanh_over_100() -> None:
    torch.manual_seed(0)
    net = build_completionformer(size="tiny").eval()
    with torch.no_grad():
        net.prop_layer.conv_offset_aff.bias[16:] = 50.0  # raw affinity 50 for all 8 neighbours
        out = net(tiny_batch(b=1, h=64, w=64))
    # Zero offsets. TGASS with CompletionFormer's scaling gives tanh(50 / 100) / gamma
    # (gamma = 0.5 * 8) times the confidence, which the official nlspn_module samples at
    # p + dp_k = p for every neighbour (its default, non-legacy path); the abs-sum stays
    # below 1, so it is not renormalised.
    conf = out.intermediates["confidence"]  # (1, 1, 64, 64)
    aff = out.intermediates["aff"]
    scale = torch.tanh(torch.tensor(0.5)) / (4.0 + 1e-8)
    for k in range(9):
        if k == 4:
            continue
        torch.testing.assert_close(aff[:, k], scale * conf[:, 0], atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(aff.sum(1), torch.ones_like(aff[:, 0]))

    # "neighbour": neighbour k's confidence is read where it reads the depth, p + p_k (0
    # outside the image).
    torch.manual_seed(0)
    nb = build_completionformer(size="tiny", confidence_at="neighbour").eval()
    with torch.no_grad():
        nb.prop_layer.conv_offset_aff.bias[16:] = 50.0
        out = nb(tiny_batch(b=1, h=64, w=64))
    conf = F.pad(out.intermediates["confidence"], (1, 1, 1, 1))  # (1, 1, 66, 66)
    aff = out.intermediates["aff"]
    for k in range(9):
        if k == 4:
            continue
        dy, dx = divmod(k, 3)
        expected = scale * conf[:, 0, dy : dy + 64, dx : dx + 64]
        torch.testing.assert_close(aff[:, k], expected, atol=1e-6, rtol=1e-5)


def test_paper_configuration_and_counts() -> None:
    cfg = CFG["paper"]
    assert cfg.dims == (64, 128, 320, 512) and cfg.depths == (3, 4, 6, 3)
    assert cfg.heads == (1, 2, 5, 8) and cfg.sr_ratios == (8, 4, 2, 1) and cfg.prop_time == 6
    with torch.device("meta"):
        net = build_completionformer(size="paper")
    former = sum(p.numel() for p in net.backbone.former.parameters())
    assert abs(former - 79.4e6) / 79.4e6 < 0.01  # docs/networks.md §7: the former alone is 79.4M
    assert net.guidance_channels == 64


def test_positional_embedding_is_resized_to_the_token_grid() -> None:
    pos = torch.randn(1, 7 * 7, 3)
    assert PVTEncoder._pos_embed(pos, 7, 7, 7) is pos
    resized = PVTEncoder._pos_embed(pos, 7, 2, 5)
    expected = F.interpolate(pos.reshape(1, 7, 7, 3).permute(0, 3, 1, 2), (2, 5), mode="bilinear")
    assert resized.shape == (1, 10, 3)
    torch.testing.assert_close(resized, expected.flatten(2).transpose(1, 2))


def test_pretrained_encoder_weights_load_strictly(tmp_path: Path) -> None:
    torch.manual_seed(0)
    source = build_completionformer(size="tiny")
    state = source.backbone.former.state_dict()
    path = tmp_path / "encoder.pth"
    torch.save(state, path)
    torch.manual_seed(1)
    net = build_completionformer(size="tiny", pretrained=str(path))
    for k, v in net.backbone.former.state_dict().items():
        assert torch.equal(v, state[k]), k
    assert not torch.equal(net.backbone.conv1[0].weight, source.backbone.conv1[0].weight)

    # A whole official-style checkpoint: only its backbone.former.* part is read.
    full = {"net": {f"module.{k}": v for k, v in source.state_dict().items()}}
    torch.save(full, tmp_path / "full.pt")
    net = build_completionformer(size="tiny")
    load_encoder_weights(net.backbone.former, tmp_path / "full.pt")
    assert torch.equal(net.backbone.former.pos_embed1, state["pos_embed1"])


def test_pretrained_mismatch_lists_missing_unexpected_and_shapes(tmp_path: Path) -> None:
    state = build_completionformer(size="tiny").backbone.former.state_dict()
    broken = dict(state)
    del broken["block1.0.attn.q.weight"]
    broken["head.weight"] = torch.zeros(3)
    broken["pos_embed2"] = torch.zeros(1, 5, 32)
    path = tmp_path / "broken.pth"
    torch.save(broken, path)
    net = build_completionformer(size="tiny")
    before = net.backbone.former.pos_embed1.detach().clone()
    with pytest.raises(ValueError) as err:
        load_encoder_weights(net.backbone.former, path)
    message = str(err.value)
    assert "\n" not in message and str(path) in message
    assert "missing 1 key(s): block1.0.attn.q.weight" in message
    assert "unexpected 1 key(s): head.weight" in message
    assert "pos_embed2 (1, 5, 32) vs (1, 784, 32)" in message
    assert torch.equal(net.backbone.former.pos_embed1, before)  # nothing half-loaded


def test_pretrained_path_errors_are_one_line(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"pretrained file .*nope\.pth does not exist"):
        build_completionformer(size="tiny", pretrained=str(tmp_path / "nope.pth"))
    torch.save({"epoch": 3}, tmp_path / "odd.pth")
    with pytest.raises(ValueError, match="holds no state dict of tensors"):
        build_completionformer(size="tiny", pretrained=str(tmp_path / "odd.pth"))
    (tmp_path / "junk.pth").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="cannot read pretrained file"):
        build_completionformer(size="tiny", pretrained=str(tmp_path / "junk.pth"))
