"""The benchmark's depth-completion networks, as a registry of plain builders.

``NETWORKS`` maps a name to a keyword-only builder ``build_x(*, size="paper", **options)`` that
returns a ``DepthNetwork``. ``build_network`` validates the name and the options and says
which ones are valid. Every network follows the ``NetOutput`` contract (``cops.networks.base``).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any

from cops.networks.base import DepthNetwork, NetOutput
from cops.networks.bpnet import build_bpnet
from cops.networks.completionformer import build_completionformer
from cops.networks.cspn import build_cspn
from cops.networks.dyspn import build_dyspn
from cops.networks.guidenet import build_guidenet
from cops.networks.lrru import build_lrru
from cops.networks.nlspn import build_nlspn
from cops.networks.s2d import build_s2d

__all__ = ["NETWORKS", "SIZES", "DepthNetwork", "NetOutput", "build_network"]

SIZES: tuple[str, ...] = ("paper", "small", "tiny")

NETWORKS: dict[str, Callable[..., DepthNetwork]] = {
    "bpnet": build_bpnet,
    "completionformer": build_completionformer,
    "cspn": build_cspn,
    "dyspn": build_dyspn,
    "guidenet": build_guidenet,
    "lrru": build_lrru,
    "nlspn": build_nlspn,
    "s2d": build_s2d,
}


def build_network(name: str, *, size: str = "paper", **options: Any) -> DepthNetwork:
    """Build a registered network; unknown names, sizes and options fail with the valid ones."""
    if name not in NETWORKS:
        raise ValueError(f"unknown network {name!r}; expected one of {sorted(NETWORKS)}")
    if size not in SIZES:
        raise ValueError(f"network {name}: unknown size {size!r}; expected one of {list(SIZES)}")
    builder = NETWORKS[name]
    params = inspect.signature(builder).parameters
    accepted = sorted(p for p in params if p != "size")
    takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
    unknown = sorted(set(options) - set(accepted))
    if unknown and not takes_any:
        raise ValueError(
            f"network {name}: unknown option {unknown[0]!r}; expected one of {accepted}"
        )
    return builder(size=size, **options)
