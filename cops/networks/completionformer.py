"""CompletionFormer (Zhang et al., CVPR 2023): convolutions and vision transformers, then NLSPN.

Layout of the official code (youmi-zym/CompletionFormer ``src/model``), which the module and
parameter names here mirror so that official encoder weights load by name:

- **Stems** ``conv1_rgb`` (3 -> 48) and ``conv1_dep`` (1 -> 16, the raw sparse depth), 3x3 with
  ReLU and no BN, concatenated and fused by ``conv1`` (64 -> 64): ``fe1`` at 1/1.
- **Embedding** (``former.embed_layer1/2``): ResNet-34 ``layer1`` (``fe2``, 64 ch, 1/1) and
  ``layer2`` (``fe3``, 128 ch, 1/2); ImageNet-pretrained in the original.
- **PVT-Small with JCAT blocks** (``former.patch_embed{i}``, ``pos_embed{i}``, ``block{i}``):
  four stages, each a patch embedding (conv with kernel = stride = 2, LayerNorm) and
  ``depths`` = (3, 4, 6, 3) *joint convolution-attention* blocks at dims (64, 128, 320, 512),
  giving ``fe4..fe7`` at 1/4 .. 1/32. A JCAT block runs two branches on the same tokens x:

      attention: y = x + SRA(LN(x)); y = y + MLP(LN(y))     (PVT, spatial-reduction attention)
      conv:      z = CBAM-BasicBlock(x as a (B, C, H, W) map)
      out = Conv3x3([y, z]) (no bias)                        (fusion; no outer residual)

  SRA reduces K and V by a conv with kernel = stride = sr (sr = 8, 4, 2, 1) and a LayerNorm;
  heads (1, 2, 5, 8), MLP ratios (8, 8, 4, 4), stochastic depth 0 -> 0.1 over the 16 blocks.
  Positional embeddings are learnt for a 224 x 224 input and resized bilinearly to the actual
  token grid (the last stage's extra class token is skipped, as officially).
- **Decoder** ``dec6..dec2``: 3x3/2 transposed conv + BN + ReLU, then a CBAM BasicBlock, each
  on ``cat(previous, skip)`` with the decoder feature resized bilinearly to the skip
  (``_concat``), so any input size works without padding (H, W >= 32).
- **Heads** as NLSPN's: ``dep_dec`` (init depth, ReLU), ``gd_dec`` (8-ch guidance), ``cf_dec``
  (confidence, sigmoid). The initial depth is a *residual on the sparse input*:
  ``pred_init = dep_dec(...) + sparse``.
- **Propagation**: ``cops.networks.nlspn.NLSPNPropagation`` with ``prop_time=6``, 3x3 kernel,
  TGASS with ``tanh(aff / 100)`` (``aff_scale=100``), gamma 0.5 * 8, confidence; the output is
  ``clamp(h_T, min=0)``. The loss uses it alone (``aux_preds`` is empty).

Guidance feature for COPS: ``gd_fd1``, the 64-channel (paper size) output of ``gd_dec1``.

Differences from the official code:
- DCNv2 CUDA op -> ``grid_sample`` (via ``NLSPNPropagation``). Each neighbour's confidence is
  sampled at p + dp_k as in the official ``nlspn_module`` (``confidence_at="official"``, the
  default); ``confidence_at="neighbour"`` samples it where the neighbour is read,
  p + p_k + dp_k (see ``cops.networks.nlspn``). The offsets/affinity conv, gamma and
  normalisation are the same. ``preserve_input`` is off by default, in training and testing,
  as the official commands have it.
- Attention uses ``F.scaled_dot_product_attention`` (the same softmax(q k^T / sqrt(d)) v).
- Positional embeddings are resized whenever the token grid differs from the learnt one
  (the official test compares every stage with stage 1's token count, which only matters at
  inputs of about 448 x 448 and above).
- No ImageNet weights are bundled: the model trains from scratch (torchvision's ResNet init
  for the embedding layers, the official trunc-normal init elsewhere) unless ``pretrained``
  names a local file: a torchvision / timm ResNet-34 file gives ``embed_layer1/2`` (its
  ``layer1``/``layer2``, as the official ``get_resnet34``; ``cops.networks.pretrained``), a
  whole-encoder file goes through ``load_encoder_weights``. The official PVT-Small ImageNet
  weights (``pvt.pth``) have no local stand-in here: the official code loads them with
  ``strict=False`` into blocks that are mostly not PVT's (see ``load_encoder_weights``).

Sizes: ``paper`` is the official PVT-Small configuration (83.5M parameters). ``small`` halves
every width (32-256). ``tiny`` (docs/networks.md §1.3): dims (16, 32, 64, 128), one block per
stage, heads (1, 1, 2, 4), MLP ratio 2, embedding widths 16 / 32, 2 propagation iterations.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from cops.errors import ConfigError
from cops.networks.base import DepthNetwork, NetOutput
from cops.networks.nlspn import NLSPNPropagation
from cops.networks.pretrained import apply_pretrained, expand_path, read_state_dict
from cops.networks.resnet import conv_bn_relu, make_layer

__all__ = [
    "CFG",
    "CompletionFormer",
    "FormerConfig",
    "JCATBlock",
    "PVTEncoder",
    "build_completionformer",
    "load_encoder_weights",
]


@dataclass(frozen=True)
class FormerConfig:
    """Widths and depths of one CompletionFormer size."""

    stems: tuple[int, int]  # RGB / depth stem channels (their sum is the embedding width)
    embed: tuple[int, int]  # ResNet layer1 / layer2 widths (fe2, fe3)
    embed_blocks: tuple[int, int]  # BasicBlocks in layer1 / layer2 (ResNet-34: 3, 4)
    dims: tuple[int, int, int, int]
    depths: tuple[int, int, int, int]
    heads: tuple[int, int, int, int]
    mlp_ratios: tuple[float, float, float, float]
    sr_ratios: tuple[int, int, int, int]
    decoder: tuple[int, int, int, int, int]  # dec6 .. dec2
    head: int  # dep/gd head width (gd_fd1 = the guidance feature)
    conf_head: int
    prop_time: int
    drop_path: float = 0.1


CFG: dict[str, FormerConfig] = {
    "paper": FormerConfig(
        stems=(48, 16),
        embed=(64, 128),
        embed_blocks=(3, 4),
        dims=(64, 128, 320, 512),
        depths=(3, 4, 6, 3),
        heads=(1, 2, 5, 8),
        mlp_ratios=(8, 8, 4, 4),
        sr_ratios=(8, 4, 2, 1),
        decoder=(256, 128, 64, 64, 64),
        head=64,
        conf_head=32,
        prop_time=6,
    ),
    "small": FormerConfig(
        stems=(24, 8),
        embed=(32, 64),
        embed_blocks=(2, 2),
        dims=(32, 64, 160, 256),
        depths=(2, 2, 2, 2),
        heads=(1, 2, 5, 8),
        mlp_ratios=(8, 8, 4, 4),
        sr_ratios=(8, 4, 2, 1),
        decoder=(128, 64, 32, 32, 32),
        head=32,
        conf_head=16,
        prop_time=6,
    ),
    "tiny": FormerConfig(
        stems=(12, 4),
        embed=(16, 32),
        embed_blocks=(1, 1),
        dims=(16, 32, 64, 128),
        depths=(1, 1, 1, 1),
        heads=(1, 1, 2, 4),
        mlp_ratios=(2, 2, 2, 2),
        sr_ratios=(8, 4, 2, 1),
        decoder=(64, 32, 16, 16, 16),
        head=16,
        conf_head=8,
        prop_time=2,
    ),
}

_IMG_SIZE = 224  # positional embeddings are learnt for this input size, as officially


def _drop_path(x: Tensor, p: float, training: bool) -> Tensor:
    """Stochastic depth per sample (timm's DropPath): zero a sample's branch, rescale the rest."""
    if p == 0.0 or not training:
        return x
    keep = 1.0 - p
    mask = x.new_empty((x.shape[0],) + (1,) * (x.dim() - 1)).bernoulli_(keep)
    return x * mask / keep


class _ChannelAttention(nn.Module):
    """CBAM channel attention: shared MLP on avg- and max-pooled features, sigmoid."""

    def __init__(self, channels: int, ratio: int) -> None:
        super().__init__()
        hidden = max(channels // ratio, 1)
        self.fc = nn.Sequential(
            nn.Conv2d(channels, hidden, 1, bias=False),
            nn.ReLU(),
            nn.Conv2d(hidden, channels, 1, bias=False),
        )

    def forward(self, x: Tensor) -> Tensor:
        avg = self.fc(F.adaptive_avg_pool2d(x, 1))
        mx = self.fc(F.adaptive_max_pool2d(x, 1))
        return torch.sigmoid(avg + mx)  # (B, C, 1, 1)


class _SpatialAttention(nn.Module):
    """CBAM spatial attention: 7x7 conv on channel mean and max, sigmoid."""

    def __init__(self, kernel: int = 7) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(2, 1, kernel, padding=kernel // 2, bias=False)

    def forward(self, x: Tensor) -> Tensor:
        pooled = torch.cat([x.mean(dim=1, keepdim=True), x.amax(dim=1, keepdim=True)], dim=1)
        return torch.sigmoid(self.conv1(pooled))  # (B, 1, H, W)


class _CBAMBlock(nn.Module):
    """The official ``resnet_cbam.BasicBlock`` (same channels in and out, stride 1)."""

    def __init__(self, channels: int, ratio: int = 16) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(channels)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(channels)
        self.ca = _ChannelAttention(channels, ratio)
        self.sa = _SpatialAttention()

    def forward(self, x: Tensor) -> Tensor:
        out = self.bn2(self.conv2(torch.relu(self.bn1(self.conv1(x)))))
        out = self.ca(out) * out
        out = self.sa(out) * out
        return torch.relu(out + x)


class _Attention(nn.Module):
    """PVT spatial-reduction attention (K and V from a sr-times downsampled map)."""

    def __init__(self, dim: int, heads: int, sr_ratio: int) -> None:
        super().__init__()
        if dim % heads:
            raise ValueError(f"attention width {dim} is not divisible by {heads} heads")
        self.heads = heads
        self.q = nn.Linear(dim, dim, bias=True)
        self.kv = nn.Linear(dim, 2 * dim, bias=True)
        self.proj = nn.Linear(dim, dim)
        self.sr_ratio = sr_ratio
        if sr_ratio > 1:
            self.sr = nn.Conv2d(dim, dim, sr_ratio, stride=sr_ratio)
            self.norm = nn.LayerNorm(dim)

    def forward(self, x: Tensor, h: int, w: int) -> Tensor:
        b, n, c = x.shape
        q = self.q(x).view(b, n, self.heads, c // self.heads).transpose(1, 2)  # (B, h, N, d)
        if self.sr_ratio > 1:
            x_ = self.sr(x.transpose(1, 2).reshape(b, c, h, w))  # (B, C, H/sr, W/sr)
            x = self.norm(x_.flatten(2).transpose(1, 2))  # (B, N/sr^2, C)
        kv = self.kv(x).view(b, -1, 2, self.heads, c // self.heads).permute(2, 0, 3, 1, 4)
        out = F.scaled_dot_product_attention(q, kv[0], kv[1])  # (B, h, N, d)
        return self.proj(out.transpose(1, 2).reshape(b, n, c))


class _Mlp(nn.Module):
    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.fc2(F.gelu(self.fc1(x)))


class JCATBlock(nn.Module):
    """Joint convolution-attention block: a PVT block and a CBAM block fused by a 3x3 conv.

    ``forward(x, h, w)``: (B, N = h*w, C) tokens -> (B, N, C) tokens.
    """

    def __init__(
        self, dim: int, heads: int, mlp_ratio: float, sr_ratio: int, drop_path: float
    ) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=1e-6)
        self.attn = _Attention(dim, heads, sr_ratio)
        self.norm2 = nn.LayerNorm(dim, eps=1e-6)
        self.mlp = _Mlp(dim, int(dim * mlp_ratio))
        self.drop_path = drop_path
        self.resblock = _CBAMBlock(dim, ratio=16)
        self.concat_conv = nn.Conv2d(2 * dim, dim, 3, padding=1, bias=False)

    def forward(self, x: Tensor, h: int, w: int) -> Tensor:
        b, _, c = x.shape
        y = x + _drop_path(self.attn(self.norm1(x), h, w), self.drop_path, self.training)
        y = y + _drop_path(self.mlp(self.norm2(y)), self.drop_path, self.training)
        z = self.resblock(x.transpose(1, 2).reshape(b, c, h, w))  # (B, C, h, w)
        y_map = y.transpose(1, 2).reshape(b, c, h, w)
        fused = self.concat_conv(torch.cat([y_map, z], dim=1))  # (B, C, h, w)
        return fused.flatten(2).transpose(1, 2)  # (B, N, C)


class _PatchEmbed(nn.Module):
    """Conv with kernel = stride = 2, then LayerNorm over channels."""

    def __init__(self, cin: int, dim: int, grid: int) -> None:
        super().__init__()
        self.proj = nn.Conv2d(cin, dim, 2, stride=2)
        self.norm = nn.LayerNorm(dim)
        self.grid = grid  # token grid side of the 224 x 224 input the pos_embed is learnt for

    def forward(self, x: Tensor) -> tuple[Tensor, int, int]:
        x = self.proj(x)  # (B, dim, H/2, W/2)
        h, w = x.shape[-2:]
        return self.norm(x.flatten(2).transpose(1, 2)), h, w  # (B, N, dim)


class PVTEncoder(nn.Module):
    """ResNet-34 layer1/layer2 embedding, then four PVT stages of JCAT blocks.

    ``forward(fe1)``: (B, C0, H, W) -> [fe2 (1/1), fe3 (1/2), fe4 (1/4), ..., fe7 (1/32)].
    Parameter names are the official ``PyramidVisionTransformer``'s.
    """

    def __init__(self, cfg: FormerConfig) -> None:
        super().__init__()
        c0 = sum(cfg.stems)
        self.embed_layer1 = make_layer(c0, cfg.embed[0], cfg.embed_blocks[0])
        self.embed_layer2 = make_layer(cfg.embed[0], cfg.embed[1], cfg.embed_blocks[1], stride=2)
        total = sum(cfg.depths)
        rates = [cfg.drop_path * i / max(total - 1, 1) for i in range(total)]
        cin, cur = cfg.embed[1], 0
        self.num_stages = 4
        for i in range(4):
            # The official token grids of a 224 input: 28, 14, 7 for stages 2-4, but 112 for
            # stage 1 (computed as if it patchified the 224 input itself; it sees the 1/2
            # map). Each is resized to the actual grid anyway.
            grid = _IMG_SIZE // 2 if i == 0 else _IMG_SIZE // 2 ** (i + 1) // 2
            tokens = grid * grid + (1 if i == 3 else 0)  # the last stage's unused class token
            setattr(self, f"patch_embed{i + 1}", _PatchEmbed(cin, cfg.dims[i], grid))
            setattr(self, f"pos_embed{i + 1}", nn.Parameter(torch.zeros(1, tokens, cfg.dims[i])))
            blocks = nn.ModuleList(
                JCATBlock(
                    cfg.dims[i], cfg.heads[i], cfg.mlp_ratios[i], cfg.sr_ratios[i], rates[cur + j]
                )
                for j in range(cfg.depths[i])
            )
            setattr(self, f"block{i + 1}", blocks)
            cin, cur = cfg.dims[i], cur + cfg.depths[i]
        self._init_weights()

    def _init_weights(self) -> None:
        for name, m in self.named_modules():
            if isinstance(m, nn.Linear):
                nn.init.trunc_normal_(m.weight, std=0.02)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
            elif isinstance(m, nn.LayerNorm):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
            elif isinstance(m, nn.Conv2d) and name.startswith("embed_layer"):
                # torchvision's ResNet init (what the embedding has without ImageNet weights)
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        for i in range(4):
            nn.init.trunc_normal_(getattr(self, f"pos_embed{i + 1}"), std=0.02)

    @staticmethod
    def _pos_embed(pos: Tensor, grid: int, h: int, w: int) -> Tensor:
        if (h, w) == (grid, grid):
            return pos
        pos = pos.reshape(1, grid, grid, -1).permute(0, 3, 1, 2)  # (1, C, g, g)
        pos = F.interpolate(pos, size=(h, w), mode="bilinear")
        return pos.reshape(1, -1, h * w).transpose(1, 2)  # (1, h*w, C)

    def forward(self, x: Tensor) -> list[Tensor]:
        b = x.shape[0]
        x = self.embed_layer1(x)
        outs = [x]  # fe2
        x = self.embed_layer2(x)
        outs.append(x)  # fe3
        for i in range(self.num_stages):
            embed: _PatchEmbed = getattr(self, f"patch_embed{i + 1}")
            pos: Tensor = getattr(self, f"pos_embed{i + 1}")
            tokens, h, w = embed(x)  # (B, h*w, C)
            if i == self.num_stages - 1:
                pos = pos[:, 1:]
            tokens = tokens + self._pos_embed(pos, embed.grid, h, w)
            for blk in getattr(self, f"block{i + 1}"):
                tokens = blk(tokens, h, w)
            x = tokens.transpose(1, 2).reshape(b, -1, h, w)  # (B, C, h, w)
            outs.append(x)  # fe4 .. fe7
        return outs


def _convt_bn_relu(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(
        nn.ConvTranspose2d(cin, cout, 3, stride=2, padding=1, output_padding=1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


def _concat(fd: Tensor, fe: Tensor) -> Tensor:
    """Resize the decoder feature to the skip's size (bilinear, align_corners) and concat."""
    fd = F.interpolate(fd, size=fe.shape[-2:], mode="bilinear", align_corners=True)
    return torch.cat([fd, fe], dim=1)


class _Backbone(nn.Module):
    """Stems, ``former`` encoder, shared decoder and the three heads (official ``Backbone``)."""

    def __init__(self, cfg: FormerConfig, neighbours: int) -> None:
        super().__init__()
        c0 = sum(cfg.stems)
        self.conv1_rgb = conv_bn_relu(3, cfg.stems[0], bn=False)
        self.conv1_dep = conv_bn_relu(1, cfg.stems[1], bn=False)
        self.conv1 = conv_bn_relu(c0, c0, bn=False)
        self.former = PVTEncoder(cfg)
        d6, d5, d4, d3, d2 = cfg.decoder
        dims, (e2, e3) = cfg.dims, cfg.embed
        self.dec6 = nn.Sequential(_convt_bn_relu(dims[3], d6), _CBAMBlock(d6, 16))  # 1/16
        self.dec5 = nn.Sequential(_convt_bn_relu(d6 + dims[2], d5), _CBAMBlock(d5, 8))  # 1/8
        self.dec4 = nn.Sequential(_convt_bn_relu(d5 + dims[1], d4), _CBAMBlock(d4, 4))  # 1/4
        self.dec3 = nn.Sequential(_convt_bn_relu(d4 + dims[0], d3), _CBAMBlock(d3, 4))  # 1/2
        self.dec2 = nn.Sequential(_convt_bn_relu(d3 + e3, d2), _CBAMBlock(d2, 4))  # 1/1
        self.dep_dec1 = conv_bn_relu(d2 + e2, cfg.head)
        self.dep_dec0 = conv_bn_relu(cfg.head + c0, 1, bn=False, relu=True)
        self.gd_dec1 = conv_bn_relu(d2 + e2, cfg.head)
        self.gd_dec0 = conv_bn_relu(cfg.head + c0, neighbours, bn=False, relu=False)
        self.cf_dec1 = conv_bn_relu(d2 + e2, cfg.conf_head)
        self.cf_dec0 = nn.Sequential(nn.Conv2d(cfg.conf_head + c0, 1, 3, padding=1), nn.Sigmoid())

    def forward(self, rgb: Tensor, dep: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """-> init depth (B, 1, H, W) >= 0, guide (B, 8, H, W), confidence (B, 1, H, W),
        gd_fd1 (B, head, H, W)."""
        fe1 = self.conv1(torch.cat([self.conv1_rgb(rgb), self.conv1_dep(dep)], dim=1))
        fe2, fe3, fe4, fe5, fe6, fe7 = self.former(fe1)
        fd6 = self.dec6(fe7)
        fd5 = self.dec5(_concat(fd6, fe6))
        fd4 = self.dec4(_concat(fd5, fe5))
        fd3 = self.dec3(_concat(fd4, fe4))
        fd2 = self.dec2(_concat(fd3, fe3))  # (B, d2, H, W)
        init = self.dep_dec0(_concat(self.dep_dec1(_concat(fd2, fe2)), fe1))
        gd_fd1 = self.gd_dec1(_concat(fd2, fe2))
        guide = self.gd_dec0(_concat(gd_fd1, fe1))
        confidence = self.cf_dec0(_concat(self.cf_dec1(_concat(fd2, fe2)), fe1))
        return init, guide, confidence, gd_fd1


class CompletionFormer(DepthNetwork):
    """CompletionFormer at one size (see the module docstring).

    ``intermediates``: ``pred_init`` (B, 1, H, W), ``pred_inter`` (prop_time tensors),
    ``confidence`` (B, 1, H, W), ``offset`` (B, 9, 2, H, W), ``aff`` (B, 9, H, W),
    ``guide`` (B, 8, H, W).
    """

    def __init__(
        self,
        cfg: FormerConfig,
        *,
        prop_time: int | None = None,
        preserve_input: bool | str = False,
        confidence_at: str = "official",
    ) -> None:
        super().__init__()
        self.cfg = cfg
        self.backbone = _Backbone(cfg, neighbours=8)
        self.prop_layer = NLSPNPropagation(
            cfg.prop_time if prop_time is None else prop_time,
            guidance_channels=8,
            kernel=3,
            affinity="TGASS",
            gamma=0.5,
            conf_prop=True,
            confidence_at=confidence_at,
            aff_scale=100.0,
            preserve_input=preserve_input,
        )
        self.guidance_channels = cfg.head

    def test_time_options(self) -> dict[str, object]:
        return {"preserve_input": self.prop_layer.preserve_input}

    def _forward(self, image: Tensor, sparse: Tensor, K: Tensor | None) -> NetOutput:
        init, guide, confidence, gd_fd1 = self.backbone(image, sparse)
        pred_init = init + sparse  # the head predicts a residual on the sparse input
        res = self.prop_layer(pred_init, guide, confidence=confidence, sparse=sparse)
        return NetOutput(
            depth=res.depth.clamp(min=0),  # official: remove negative depth
            guidance=gd_fd1,
            intermediates={
                "pred_init": pred_init,
                "pred_inter": res.iterations,
                "confidence": confidence,
                "offset": res.offsets,
                "aff": res.affinity,
                "guide": guide,
            },
        )


def _unwrap_state(obj: Any, path: str) -> dict[str, Tensor]:
    """A state dict from a checkpoint: raw, or under "state_dict" / "model" / "net"."""
    if isinstance(obj, Mapping):
        for key in ("state_dict", "model", "net"):
            if isinstance(obj.get(key), Mapping):
                obj = obj[key]
                break
    if not isinstance(obj, Mapping) or not all(
        isinstance(k, str) and isinstance(v, Tensor) for k, v in obj.items()
    ):
        raise ValueError(
            f"network completionformer: pretrained file {path} holds no state dict of tensors"
        )
    state = dict(obj)
    for prefix in ("module.", "backbone.former."):
        # DDP's prefix, then an official CompletionFormer checkpoint: keep its encoder part.
        if any(k.startswith(prefix) for k in state):
            state = {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}
    return state


def _listing(keys: list[str], limit: int = 8) -> str:
    shown = ", ".join(keys[:limit])
    return shown + (f", ... ({len(keys) - limit} more)" if len(keys) > limit else "")


def load_encoder_weights(encoder: PVTEncoder, path: str | os.PathLike[str]) -> None:
    """Load pretrained encoder weights (ResNet-34 embedding + PVT JCAT stages), strictly.

    The file (``torch.save``) holds the encoder's state dict in the official names
    (``embed_layer1.*``, ``embed_layer2.*``, ``patch_embed{i}.*``, ``pos_embed{i}``,
    ``block{i}.{j}.*``), either raw, under "state_dict" / "model" / "net", or as a whole
    official CompletionFormer checkpoint (keys ``backbone.former.*``, optionally after DDP's
    ``module.``); only that encoder part is read. Every encoder key must be present with its
    shape and no other key may remain: otherwise a ValueError lists the missing, unexpected
    and mis-shaped keys and nothing is loaded.

    ImageNet weights alone do not cover the encoder: torchvision's ResNet-34 gives
    ``layer1.* -> embed_layer1.*`` and ``layer2.* -> embed_layer2.*``, PVT-Small the attention
    half of every block, ``patch_embed2-4`` and ``pos_embed2-4``; the CBAM branches
    (``resblock``), fusion convs (``concat_conv``), ``patch_embed1.proj`` (128 -> 64, 2x2) and
    ``pos_embed1`` (112 x 112 tokens) have no ImageNet counterpart (the official code silently
    keeps them at their init with ``strict=False``). To use them, start from
    ``net.backbone.former.state_dict()``, overwrite the covered entries and save the result.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ValueError(f"network completionformer: pretrained file {path} does not exist")
    try:
        raw = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # unpickling errors come in many types
        raise ValueError(
            f"network completionformer: cannot read pretrained file {path}: {err}"
        ) from err
    state = _unwrap_state(raw, path)
    expected = encoder.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    shapes = sorted(
        f"{k} {tuple(state[k].shape)} vs {tuple(v.shape)}"
        for k, v in expected.items()
        if k in state and state[k].shape != v.shape
    )
    problems = [
        f"{label} {len(keys)} key(s): {_listing(keys)}"
        for label, keys in (("missing", missing), ("unexpected", unexpected), ("shape", shapes))
        if keys
    ]
    if problems:
        raise ValueError(
            f"network completionformer: pretrained file {path} does not match the encoder: "
            + "; ".join(problems)
        )
    encoder.load_state_dict(state, strict=True)


def build_completionformer(
    *,
    size: str = "paper",
    prop_time: int | None = None,
    preserve_input: bool | str = False,
    confidence_at: str = "official",
    pretrained: str | None = None,
) -> CompletionFormer:
    """Build CompletionFormer.

    Args:
        size: ``paper`` (PVT-Small, 83.5M), ``small`` (half widths) or ``tiny``.
        prop_time: NLSPN iterations; None = the size's (6; tiny 2).
        preserve_input: reset the sparse points before every iteration: "never" / False
            (official, training and testing), "test" or "always" / True.
        confidence_at: "official" (p + dp_k) or "neighbour" (p + p_k + dp_k).
        pretrained: a torchvision / timm ResNet-34 file (its ``layer1``/``layer2`` become
            ``embed_layer1/2``, with a ``pretrained_report``), or whole-encoder weights
            (``load_encoder_weights``); None = from scratch.
    """
    if size not in CFG:
        raise ValueError(f"network completionformer: unknown size {size!r}; expected {list(CFG)}")
    net = CompletionFormer(
        CFG[size], prop_time=prop_time, preserve_input=preserve_input, confidence_at=confidence_at
    )
    if pretrained is not None:
        pretrained = expand_path(pretrained)
    if pretrained is not None and _is_resnet_file(pretrained):
        apply_pretrained(net, "completionformer", pretrained)
    elif pretrained is not None:
        load_encoder_weights(net.backbone.former, pretrained)
    return net


def _is_resnet_file(path: str) -> bool:
    # A torchvision / timm ResNet (its stem and first block), not an encoder checkpoint.
    try:
        state = read_state_dict(path, network="completionformer")
    except ConfigError:
        return False  # load_encoder_weights says what is wrong with it
    return "conv1.weight" in state and "layer1.0.conv1.weight" in state
