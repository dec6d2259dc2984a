"""ImageNet-pretrained ResNet stages from a local file (``network.options.pretrained: PATH``).

Nothing is downloaded: ``PATH`` is a checkpoint that the user fetched elsewhere, in either of
the two layouts the official networks load:

- torchvision's ResNet-18/34/50 state dicts (``torch.save(model.state_dict())``, ``.pth``);
- timm's ``resnet*`` checkpoints, ``.pth`` or ``.safetensors``; timm's ResNet keeps
  torchvision's parameter names (``conv1``, ``bn1``, ``layer{i}.{j}.conv1`` ...,
  ``downsample.0/1``, ``fc``), so one mapping serves both.

A ``.pth``/``.pt`` file is read with ``torch.load(weights_only=True)`` (no code runs), a
``.safetensors`` one with ``safetensors``. A state dict nested under ``state_dict`` / ``model``
and DDP's ``module.`` prefix are unwrapped.

**The mapping is strict and copies what each official code copies** (``STAGES``): file prefix
``layer1`` goes to, e.g., NLSPN's ``backbone.layer1``, and every network parameter under a
mapped prefix must come from the file with its exact shape, or nothing is loaded and a
``ConfigError`` names the first mismatching key and both shapes. Two exceptions, both as in the
official code: BatchNorm's ``num_batches_tracked`` counters may be absent (torchvision's older
files lack them), and parameters that have no ImageNet counterpart inside a mapped stage (DySPN's
squeeze-excitation, ``own``) stay at their initialisation, as DySPN's ``strict=False`` load
leaves them. Everything else in the network (the RGB and depth stems, the decoder, the heads)
keeps its own initialisation; the file's stem (``conv1``, ``bn1``), classifier (``fc``) and
unmapped stages are skipped.

``load_resnet_stages`` returns a ``PretrainedReport``: which network key came from which file
key (``loaded``), which file keys were not copied (``skipped``), which network keys got nothing
(``missing``), the file's SHA-256 and the architecture read off its keys. Training logs it on
the MLflow run as ``pretrained_report.json`` (``REPORT_ARTIFACT``).
"""

from __future__ import annotations

import hashlib
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from cops.errors import ConfigError
from cops.networks.base import DepthNetwork

__all__ = [
    "REPORT_ARTIFACT",
    "STAGES",
    "PretrainedReport",
    "apply_pretrained",
    "expand_path",
    "load_resnet_stages",
    "read_state_dict",
    "resnet_arch",
    "sha256_of",
]

#: The artifact name of the report on a training run.
REPORT_ARTIFACT = "pretrained_report.json"

_FIELD = "network.options.pretrained"
_ALL_STAGES = {f"layer{i}": f"backbone.layer{i}" for i in range(1, 5)}

#: What each network copies from an ImageNet ResNet: file prefix -> network prefix. NLSPN,
#: DySPN and S2D take ``layer1``-``layer4`` of torchvision's ResNet and keep their own stems;
#: CSPN (ours; the official is a ResNet-50 with UpProj) the same on our ResNet-34 backbone;
#: CompletionFormer takes ResNet-34 ``layer1``/``layer2`` as its ``embed_layer1/2``.
STAGES: dict[str, dict[str, str]] = {
    "nlspn": _ALL_STAGES,
    "dyspn": _ALL_STAGES,
    "s2d": _ALL_STAGES,
    "cspn": _ALL_STAGES,
    "completionformer": {
        "layer1": "backbone.former.embed_layer1",
        "layer2": "backbone.former.embed_layer2",
    },
}

_ARCHS: dict[tuple[str, tuple[int, ...]], str] = {
    ("basic", (2, 2, 2, 2)): "resnet18",
    ("basic", (3, 4, 6, 3)): "resnet34",
    ("bottleneck", (3, 4, 6, 3)): "resnet50",
    ("bottleneck", (3, 4, 23, 3)): "resnet101",
    ("bottleneck", (3, 8, 36, 3)): "resnet152",
}


@dataclass(frozen=True)
class PretrainedReport:
    """What ``load_resnet_stages`` did.

    Attributes:
        path: the file as given.
        sha256: the file's SHA-256 (hex).
        arch: ``resnet18`` / ``resnet34`` / ``resnet50`` ... read off the file's keys, or a
            description such as ``basic blocks (1, 1, 1, 1)``.
        loaded: network key -> file key, for every tensor copied (bit-exact).
        skipped: file keys not copied (stem, classifier, unmapped stages), sorted.
        missing: network keys that got nothing from the file (kept at their initialisation),
            in the network's order.
    """

    path: str
    sha256: str
    arch: str
    loaded: dict[str, str]
    skipped: tuple[str, ...]
    missing: tuple[str, ...]

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict (what ``pretrained_report.json`` holds)."""
        return {
            "path": self.path,
            "sha256": self.sha256,
            "arch": self.arch,
            "counts": {
                "loaded": len(self.loaded),
                "skipped": len(self.skipped),
                "missing": len(self.missing),
            },
            "loaded": dict(self.loaded),
            "skipped": list(self.skipped),
            "missing": list(self.missing),
        }


def expand_path(path: str | os.PathLike[str]) -> str:
    """``path`` with environment variables and ``~`` expanded (an unset variable stays)."""
    return os.path.expanduser(os.path.expandvars(os.fspath(path)))


def sha256_of(path: str | os.PathLike[str]) -> str:
    """The SHA-256 of a file, read in 1 MiB chunks."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def read_state_dict(path: str | os.PathLike[str], *, network: str = "") -> dict[str, Tensor]:
    """The tensors of a ``.pth``/``.pt`` (``weights_only=True``) or ``.safetensors`` file.

    Unwraps ``state_dict`` / ``model`` nesting and DDP's ``module.`` prefix. Raises
    ``ConfigError`` (``network.options.pretrained``) for a missing or unreadable file or one
    that holds no state dict of tensors.
    """
    who = f"network {network}: " if network else ""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{who}pretrained file {p} does not exist", field=_FIELD)
    try:
        if p.suffix == ".safetensors":
            # deferred: safetensors is needed only for this file format.
            from safetensors.torch import load_file

            raw: Any = load_file(str(p), device="cpu")
        else:
            raw = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as err:  # unpickling / header errors come in many types
        first = " ".join(str(err).split())[:160]
        raise ConfigError(f"{who}cannot read pretrained file {p} ({first})", field=_FIELD) from None
    if isinstance(raw, Mapping):
        for key in ("state_dict", "model"):
            if isinstance(raw.get(key), Mapping):
                raw = raw[key]
                break
    if not isinstance(raw, Mapping) or not raw:
        raise ConfigError(f"{who}pretrained file {p} holds no state dict", field=_FIELD)
    state = {k: v for k, v in raw.items() if isinstance(k, str) and isinstance(v, Tensor)}
    if len(state) != len(raw):
        bad = next(k for k, v in raw.items() if not (isinstance(k, str) and isinstance(v, Tensor)))
        raise ConfigError(
            f"{who}pretrained file {p}: entry {bad!r} is not a tensor; expected a state dict",
            field=_FIELD,
        )
    if all(k.startswith("module.") for k in state):
        state = {k.removeprefix("module."): v for k, v in state.items()}
    return state


def resnet_arch(state: Mapping[str, Tensor]) -> str:
    """``resnet18`` / ``resnet34`` / ``resnet50`` ... from the block keys of a ResNet state dict."""
    kind = "bottleneck" if any(re.match(r"layer\d\.\d+\.conv3\.", k) for k in state) else "basic"
    counts = []
    for i in range(1, 5):
        idx = {int(m.group(1)) for k in state if (m := re.match(rf"layer{i}\.(\d+)\.", k))}
        counts.append(max(idx) + 1 if idx else 0)
    return _ARCHS.get((kind, tuple(counts)), f"{kind} blocks {tuple(counts)}")


def _shape(t: Tensor) -> tuple[int, ...]:
    return tuple(t.shape)


def load_resnet_stages(
    module: nn.Module,
    path: str | os.PathLike[str],
    *,
    stages: Mapping[str, str],
    network: str,
    own: Sequence[str] = (),
) -> PretrainedReport:
    """Copy a ResNet file's stages into ``module``, strictly; see the module docstring.

    Args:
        module: the network (its ``state_dict`` keys are the targets).
        path: a torchvision or timm ResNet checkpoint (``.pth``, ``.pt``, ``.safetensors``).
        stages: file prefix -> network prefix, e.g. ``{"layer1": "backbone.layer1"}``.
        network: the network's registry name (for the messages).
        own: substrings of network keys inside a mapped stage that have no ImageNet
            counterpart and keep their initialisation (DySPN's ``.se.``).

    Returns:
        The report. Raises ``ConfigError`` naming the first key that is missing from the file,
        has another shape there, or is in a mapped stage of the file but not in the network;
        then nothing has been copied.
    """
    state = read_state_dict(path, network=network)
    arch = resnet_arch(state)
    target = module.state_dict()
    where = f"network {network}: pretrained file {path} ({arch})"
    loaded: dict[str, str] = {}
    for dst_prefix in stages.values():
        if not any(k.startswith(dst_prefix + ".") for k in target):
            raise ValueError(f"network {network} has no module {dst_prefix}")  # a developer's slip
    for src_prefix, dst_prefix in stages.items():
        for key, value in target.items():
            if not key.startswith(dst_prefix + "."):
                continue
            src = src_prefix + key[len(dst_prefix) :]
            if src not in state:
                if key.endswith("num_batches_tracked") or any(o in key for o in own):
                    continue
                raise ConfigError(
                    f"{where} does not match: {src} is missing (the network's {key} is "
                    f"{_shape(value)})",
                    field=_FIELD,
                )
            if state[src].shape != value.shape:
                raise ConfigError(
                    f"{where} does not match: {src} is {_shape(state[src])} in the file, "
                    f"{_shape(value)} in the network ({key})",
                    field=_FIELD,
                )
            loaded[key] = src
        extra = sorted(
            k
            for k in state
            if k.startswith(src_prefix + ".") and dst_prefix + k[len(src_prefix) :] not in target
        )
        if extra:
            raise ConfigError(
                f"{where} does not match: {extra[0]} {_shape(state[extra[0]])} has no "
                f"counterpart in the network (under {dst_prefix})",
                field=_FIELD,
            )
    with torch.no_grad():
        for key, src in loaded.items():
            target[key].copy_(state[src])  # state_dict() tensors share the parameters' storage
    used = set(loaded.values())
    return PretrainedReport(
        path=os.fspath(path),
        sha256=sha256_of(path),
        arch=arch,
        loaded=loaded,
        skipped=tuple(sorted(k for k in state if k not in used)),
        missing=tuple(k for k in target if k not in loaded),
    )


def apply_pretrained(
    net: DepthNetwork, name: str, path: str | os.PathLike[str] | None, *, own: Sequence[str] = ()
) -> None:
    """Load ``STAGES[name]`` from ``path`` into ``net`` and keep the report on
    ``net.pretrained_report``; ``path`` None leaves ``net`` as built (report None).
    Environment variables (``${COPS_PRETRAINED_DIR}``, the paper preset's) and ``~`` in
    ``path`` are expanded first."""
    if path is None:
        return
    if not isinstance(path, str | os.PathLike) or not os.fspath(path).strip():
        raise ConfigError(
            f"network {name}: pretrained must be a file path, got {path!r}", field=_FIELD
        )
    path = expand_path(path)
    report = load_resnet_stages(net, path, stages=STAGES[name], network=name, own=own)
    net.pretrained_report = report
