"""Test-time options: flip TTA (GuideNet's test.py) and what each network does by default."""

from __future__ import annotations

import pytest
import torch

from cops.networks import build_network, predict_depth
from cops.networks.bpnet import backproject
from cops.networks.testtime import flip_batch, resolve_flip
from tests.helpers.batches import tiny_batch


def test_flip_batch_mirrors_every_map_and_the_intrinsics() -> None:
    batch = tiny_batch(b=2, h=12, w=17)
    flipped = flip_batch(batch)  # type: ignore[arg-type]
    for key in ("image", "sparse", "gt"):
        assert torch.equal(flipped[key], torch.flip(batch[key], dims=[-1]))  # type: ignore[arg-type]
    assert flipped["frame"] == batch["frame"]
    # The mirrored camera: the point seen at column u appears at column W-1-u with X negated
    # (Y and Z kept), so back-projection through the new K gives the mirrored scene.
    depth = batch["gt"]
    xyz = backproject(depth, batch["K"])  # type: ignore[arg-type]
    xyz_f = backproject(flipped["gt"], flipped["K"])
    mirrored = torch.flip(xyz_f, dims=[-1]) * torch.tensor([-1.0, 1.0, 1.0]).view(1, 3, 1, 1)
    torch.testing.assert_close(mirrored, xyz)
    assert not torch.equal(batch["K"], flipped["K"])  # type: ignore[arg-type]  # not in place


def test_flip_averages_the_mirrored_back_prediction() -> None:
    torch.manual_seed(0)
    net = build_network("nlspn", size="tiny").eval()
    batch = tiny_batch(b=1, h=24, w=40)
    with torch.no_grad():
        plain = predict_depth(net, batch, flip=False)  # type: ignore[arg-type]
        both = predict_depth(net, batch, flip=True)  # type: ignore[arg-type]
        mirrored = net(flip_batch(batch)).depth  # type: ignore[arg-type]
    torch.testing.assert_close(plain, net(batch).depth)  # type: ignore[arg-type]
    torch.testing.assert_close(both, (plain + torch.flip(mirrored, dims=[-1])) / 2)
    assert not torch.allclose(both, plain)  # the network is not mirror-symmetric


@pytest.mark.parametrize(
    ("name", "flip", "preserve"),
    [
        ("guidenet", True, None),  # GN.yaml / GNS.yaml: tta: true
        ("lrru", False, None),  # val_lrru_*.yml: tta: False
        ("nlspn", False, "test"),  # the test commands pass --preserve_input
        ("completionformer", False, "never"),  # its test commands do not
        ("bpnet", False, None),
        ("s2d", False, None),
        ("cspn", False, None),
        ("dyspn", False, None),
    ],
)
def test_official_test_time_defaults(name: str, flip: bool, preserve: str | None) -> None:
    with torch.device("meta"):
        net = build_network(name, size="tiny")
    assert resolve_flip(net, None) is flip
    assert resolve_flip(net, not flip) is (not flip)
    assert net.test_time_options() == ({} if preserve is None else {"preserve_input": preserve})
