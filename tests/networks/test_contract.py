"""The contract every registered network keeps, run over the whole registry (``NETWORKS``)."""

from __future__ import annotations

import pytest
import torch

from cops.networks import NETWORKS, build_network
from cops.networks.dyspn import SEStoDepthBlock
from cops.testing import check_backward, check_forward
from tests.helpers.batches import tiny_batch
from tests.networks.reference import PAPER_PARAMS


def _n_params(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_registry_is_not_empty() -> None:
    assert NETWORKS, "no network registered"


@pytest.fixture(params=sorted(NETWORKS), ids=str)
def tiny(request: pytest.FixtureRequest) -> tuple[str, torch.nn.Module]:
    torch.manual_seed(0)
    return request.param, build_network(request.param, size="tiny")


def test_output_shapes_and_finite(tiny: tuple[str, torch.nn.Module]) -> None:
    _, net = tiny
    check_forward(net, tiny_batch())


def test_backward_reaches_every_parameter(tiny: tuple[str, torch.nn.Module]) -> None:
    _, net = tiny
    # A dropped stochastic-depth block (DySPN) is not run, so its parameters rightly get no
    # gradient (test_dyspn.py checks that); here every block is kept.
    for m in net.modules():
        if isinstance(m, SEStoDepthBlock):
            m.survival = 1.0
    check_backward(net, tiny_batch())


def test_eval_is_deterministic(tiny: tuple[str, torch.nn.Module]) -> None:
    name, net = tiny
    net.eval()
    batch = tiny_batch(seed=3)
    with torch.no_grad():
        a, b = net(batch).depth, net(batch).depth
    assert torch.equal(a, b), name


def test_tiny_is_under_two_million_parameters(tiny: tuple[str, torch.nn.Module]) -> None:
    name, net = tiny
    assert _n_params(net) < 2_000_000, f"{name}: {_n_params(net):,} parameters at tiny size"


@pytest.mark.parametrize(
    ("name", "options", "expected"),
    [p for p in PAPER_PARAMS if p[0] in NETWORKS],
    ids=lambda v: str(v) if not isinstance(v, float) else f"{v / 1e6:.2f}M",
)
def test_paper_parameter_count(name: str, options: dict[str, object], expected: float) -> None:
    with torch.device("meta"):  # count without allocating paper-size weights
        net = build_network(name, size="paper", **options)
    count = _n_params(net)
    assert abs(count - expected) / expected < 0.05, (
        f"{name} {options}: {count:,} vs {expected:,.0f}"
    )


def test_every_reference_network_is_registered_or_pending() -> None:
    # A reference count whose network is not registered yet is reported, not hidden.
    pending = sorted({p[0] for p in PAPER_PARAMS} - set(NETWORKS))
    if pending:
        pytest.xfail(f"not registered yet: {pending}")


def test_unknown_network_and_option_are_rejected() -> None:
    with pytest.raises(ValueError, match="unknown network 'nope'"):
        build_network("nope")
    name = sorted(NETWORKS)[0]
    with pytest.raises(ValueError, match="has no option 'bogus'"):
        build_network(name, size="tiny", bogus=1)
