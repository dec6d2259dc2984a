"""A trained network outside training: load it from a checkpoint, run it on an image and
sparse LiDAR, and hand it on as a plain module.

A checkpoint written by ``cops.train.fit`` (``best.ckpt``, ``last.ckpt``) holds the network's
weights under ``network.``, COPS's projection head under ``projection.`` (training only), and
the fully resolved ``TrainConfig`` in its hyper-parameters, and, with ``optim.ema_decay``, the
averaged weights that validation and testing used, in the EMA callback's state.
``load_checkpoint`` rebuilds the network from that config and loads its weights strictly (the
averaged ones where they exist); the projection head is dropped, as the paper says
(docs/method.md §2.3): the deployed model costs what the base network costs.

``DepthCompleter`` wraps the network as ``(image, sparse) -> depth``: the module exported by
``cops-sweep export`` and returned by ``cops.load_model``.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import torch
from torch import Tensor, nn

from cops import plugins
from cops.config import TrainConfig
from cops.errors import ConfigError
from cops.networks import DepthNetwork, build_network

if TYPE_CHECKING:
    from cops.data.batch import Batch

__all__ = ["DepthCompleter", "load_checkpoint", "read_checkpoint_config"]


def _read(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise ConfigError("no such checkpoint file", source=str(path))
    try:
        # weights_only: a checkpoint is data; one holding code is refused, never run.
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # truncated, not a torch file, or holds objects
        text = " ".join(str(exc).split())[:200]
        raise ConfigError(
            f"not a readable checkpoint ({type(exc).__name__}: {text})", source=str(path)
        ) from None
    if not isinstance(blob, dict) or "state_dict" not in blob:
        raise ConfigError("not a cops training checkpoint (no state_dict)", source=str(path))
    return blob


def read_checkpoint_config(path: str | Path) -> TrainConfig:
    """The training config stored in a checkpoint (``ConfigError`` naming the file if none)."""
    blob = _read(Path(path))
    raw = (blob.get("hyper_parameters") or {}).get("config")
    if not isinstance(raw, dict):
        raise ConfigError("the checkpoint holds no cops training config", source=str(path))
    network = raw.get("network")
    name = network.get("name") if isinstance(network, dict) else None
    if isinstance(name, str) and name not in plugins.network_names():
        raise ConfigError(
            f"it was trained with network {name!r}, which is not installed here: install the "
            f"package that declares {name!r} in the entry-point group {plugins.GROUP!r} (or "
            "register it with cops.networks.register_network)",
            source=str(path),
        )
    try:
        return TrainConfig.model_validate(raw)
    except Exception as exc:
        first = " ".join(str(exc).split())[:200]
        raise ConfigError(
            f"its stored config does not validate ({first})", source=str(path)
        ) from None


def load_checkpoint(path: str | Path) -> tuple[DepthNetwork, TrainConfig]:
    """The network of a training checkpoint, in eval mode on the CPU, and its config.

    Raises ``ConfigError`` (one line naming the file) for a missing or unreadable file, one
    without a config, or weights that do not fit the network the config builds (the first
    mismatching key).
    """
    path = Path(path)
    cfg = read_checkpoint_config(path)
    blob = _read(path)
    state = blob["state_dict"]
    net = cfg.network
    # The checkpoint holds every weight: an ImageNet file named at training time is not read.
    options = {k: v for k, v in net.options.items() if k != "pretrained"}
    network = build_network(net.name, size=net.size, **options)
    weights = {k.removeprefix("network."): v for k, v in state.items() if k.startswith("network.")}
    missing, unexpected = network.load_state_dict(weights, strict=False)
    if missing or unexpected:
        what = f"missing {missing[0]!r}" if missing else f"unexpected {unexpected[0]!r}"
        raise ConfigError(
            f"weights do not fit network {net.name} ({net.size}): {what} "
            f"({len(missing)} missing, {len(unexpected)} unexpected)",
            source=str(path),
        )
    shadow = _ema_shadow(blob)
    if shadow:
        # Training validates and tests with the averaged weights (optim.ema_decay); so does
        # every use of the checkpoint. Lightning keeps them in the callback's state only.
        own = network.state_dict()
        unknown = sorted(set(shadow) - set(own))
        if unknown:
            raise ConfigError(
                f"EMA weights do not fit the network: {unknown[0]!r}", source=str(path)
            )
        network.load_state_dict({**own, **shadow})
    return network.eval(), cfg


def _ema_shadow(blob: dict[str, Any]) -> dict[str, Tensor]:
    """The EMA callback's averaged network weights in a checkpoint, or {} without EMA."""
    for key, state in (blob.get("callbacks") or {}).items():
        if "EMACallback" in str(key) and isinstance(state, dict):
            shadow = state.get("shadow") or {}
            return {k: v for k, v in shadow.items() if isinstance(v, Tensor)}
    return {}


class DepthCompleter(nn.Module):
    """``(image, sparse) -> depth``: a trained network without its training-only parts.

    Args:
        network: a ``DepthNetwork`` (``load_checkpoint``).
        K: (3, 3) pinhole intrinsics for the networks that use them (BP-Net); kept as a
            buffer, so that the module's inputs are the image and the LiDAR alone.

    ``forward(image, sparse)``: image (B, 3, H, W) normalised as in training (thermal
    repeated to 3 channels, or RGB), sparse (B, 1, H, W) metres with 0 where no point;
    returns (B, 1, H, W) metres.
    """

    def __init__(self, network: DepthNetwork, *, K: Tensor | None = None) -> None:
        super().__init__()
        self.network = network
        self.register_buffer("K", torch.eye(3) if K is None else K.detach().float().clone())

    def forward(self, image: Tensor, sparse: Tensor) -> Tensor:
        K = self.get_buffer("K").expand(image.shape[0], 3, 3)  # (B, 3, 3)
        # A network reads only these keys of a batch; there is no ground truth at inference.
        batch = cast("Batch", {"image": image, "sparse": sparse, "K": K})
        return self.network(batch).depth
