"""The benchmark's depth-completion networks, as a registry of plain builders.

``NETWORKS`` maps a name to a keyword-only builder ``build_x(*, size="paper", **options)`` that
returns a ``DepthNetwork``. ``build_network`` validates the name and the options and says
which ones are valid. Every network follows the ``NetOutput`` contract (``cops.networks.base``).

Networks of the user's own come from the entry-point group ``cops.networks`` of an installed
package, or from ``register_network`` in the current process (``cops.plugins``);
``network_builder`` finds a builder wherever it is registered, and ``cops.testing`` checks a
network against the contract.

``predict_depth(network, batch, flip=...)`` is how a trained network is applied at test time
(``cops.networks.testtime``: the flip augmentation); the networks whose official code starts
from ImageNet weights take ``pretrained: PATH``, a local torchvision / timm ResNet file
(``cops.networks.pretrained``).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable
from typing import Any

from cops import plugins, schema
from cops._signature import live_options
from cops.errors import ConfigError
from cops.networks.base import DepthNetwork, NetOutput
from cops.networks.bpnet import build_bpnet
from cops.networks.completionformer import build_completionformer
from cops.networks.cspn import build_cspn
from cops.networks.dyspn import build_dyspn
from cops.networks.guidenet import build_guidenet
from cops.networks.lrru import build_lrru
from cops.networks.nlspn import build_nlspn
from cops.networks.s2d import build_s2d
from cops.networks.testtime import predict_depth

__all__ = [
    "NETWORKS",
    "SIZES",
    "DepthNetwork",
    "NetOutput",
    "build_network",
    "network_builder",
    "predict_depth",
    "register_network",
    "unknown_option",
]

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


if tuple(sorted(NETWORKS)) != schema.NETWORK_NAMES:  # pragma: no cover - a developer's slip
    raise ImportError(f"cops.schema.NETWORK_NAMES must list exactly {sorted(NETWORKS)}")
# The addresses the spec checks read each builder's signature from (cops._signature).
_ADDRESSES = {name: f"{b.__module__}:{b.__qualname__}" for name, b in NETWORKS.items()}
if _ADDRESSES != schema.NETWORK_BUILDERS:  # pragma: no cover - a developer's slip
    raise ImportError(f"cops.schema.NETWORK_BUILDERS must be exactly {_ADDRESSES}")


_NAME = re.compile(r"^[a-z][a-z0-9_]*$")


def register_network(name: str, builder: Callable[..., DepthNetwork]) -> None:
    """Make ``builder`` the network ``name`` in this process (a notebook, a script).

    The builder takes the built-ins' arguments, ``builder(*, size, **options)``, and returns
    a ``DepthNetwork``. Configs and specs then name it like a built-in. Worker processes
    started elsewhere (``cops-sweep run``'s workers, SLURM tasks) do not see a network
    registered here: declare it in the entry-point group ``cops.networks`` of an installed
    package instead (``cops.plugins``).
    """
    if not _NAME.match(name):
        raise ConfigError(
            f"network name {name!r}: use lower-case letters, digits and '_'",
            field="network.name",
        )
    if name in NETWORKS:
        raise ConfigError(
            f"network {name!r} is a built-in one; pick another name", field="network.name"
        )
    if not callable(builder):
        raise ConfigError(f"network {name}: the builder must be callable", field="network.name")
    plugins.add_network(name, builder)


def network_builder(name: str) -> Callable[..., DepthNetwork]:
    """The builder of network ``name``: a built-in, a registered one, or an installed entry
    point's (imported now); ``ConfigError`` naming the ways to add one when none is."""
    if name in NETWORKS:
        return NETWORKS[name]
    builder = plugins.plugin_builder(name)
    if builder is None:
        raise ConfigError(plugins.unknown_network(name), field="network.name")
    return builder


def unknown_option(name: str, options: Iterable[str]) -> ConfigError | None:
    """The error for the first option that network ``name``'s builder does not take, or None.

    Only names are checked, against the builder itself (``inspect.signature``): the rule of
    ``cops.plugins.unknown_option``, which the spec checks use to read it from the builder's
    source instead, without importing it.
    """
    return live_options(network_builder(name)).unknown(name, options)


def build_network(name: str, *, size: str = "paper", **options: Any) -> DepthNetwork:
    """Build a registered network; unknown names, sizes and options fail with the valid ones."""
    builder = network_builder(name)
    if size not in SIZES:
        raise ConfigError(
            f"network {name}: unknown size {size!r}; expected one of {list(SIZES)}",
            field="network.size",
        )
    error = unknown_option(name, options)
    if error is not None:
        raise error
    network = builder(size=size, **options)
    if not isinstance(network, DepthNetwork):
        raise ConfigError(
            f"network {name}: its builder returned a {type(network).__name__}, not a "
            "cops.networks.DepthNetwork",
            field="network.name",
        )
    return network
