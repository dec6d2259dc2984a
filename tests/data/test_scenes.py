"""The accelerated ray caster against brute force and against closed-form geometry."""

from __future__ import annotations

import numpy as np
import pytest

from cops.data.scenes import (
    THIN_KINDS,
    Camera,
    Kind,
    _background_t,
    _boxes_t,
    _cylinders_t,
    cast,
    look_rotation,
    room_scene,
    street_scene,
)


def _brute_force(scene, cam: Camera) -> tuple[np.ndarray, np.ndarray]:  # type: ignore[no-untyped-def]
    """Every ray against every primitive: the naive reference."""
    d = cam.rays().reshape(-1, 3) @ cam.R.T
    t = np.concatenate(
        [
            _boxes_t(cam.origin, d, scene.box_lo, scene.box_hi),
            _cylinders_t(cam.origin, d, scene.cyl),
            _background_t(scene, cam.origin, d),
        ],
        axis=1,
    )
    thin = np.isin(scene.kind, THIN_KINDS)
    h, w = cam.size
    return t.min(1).reshape(h, w), np.where(thin[None], np.inf, t).min(1).reshape(h, w)


def _K(h: int, w: int, f: float) -> np.ndarray:
    return np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_street_matches_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    scene = street_scene(rng).at(5)
    cam = Camera(_K(48, 120, 100.0), (48, 120), np.array([1.8, -1.75, 5.0]))
    hit = cast(scene, cam)
    depth, solid = _brute_force(scene, cam)
    np.testing.assert_allclose(hit.depth, depth, rtol=1e-5)
    np.testing.assert_allclose(hit.depth_solid, solid, rtol=1e-5)
    assert (hit.kind == Kind.SKY).any() and (hit.kind == Kind.GROUND).any()


@pytest.mark.parametrize("seed", [0, 3])
def test_room_matches_brute_force(seed: int) -> None:
    scene = room_scene(np.random.default_rng(seed))
    R = look_rotation(yaw=0.3, pitch=0.2)
    cam = Camera(_K(40, 50, 45.0), (40, 50), np.array([0.2, -1.3, 0.0]), R)
    hit = cast(scene, cam)
    depth, solid = _brute_force(scene, cam)
    np.testing.assert_allclose(hit.depth, depth, rtol=1e-5)
    np.testing.assert_allclose(hit.depth_solid, solid, rtol=1e-5)
    assert np.isfinite(hit.depth).all()  # a closed room has no sky
    assert not (hit.kind == Kind.SKY).any()


def test_ground_plane_depth_is_closed_form() -> None:
    scene = street_scene(np.random.default_rng(0))
    scene.box_lo, scene.box_hi = scene.box_lo[:0], scene.box_hi[:0]
    scene.cyl = scene.cyl[:0]
    scene.kind = scene.kind[-1:]  # only the ground is left
    h, w, f, height = 40, 60, 50.0, 1.7
    cam = Camera(_K(h, w, f), (h, w), np.array([0.0, -height, 0.0]))
    hit = cast(scene, cam)
    v = np.arange(h, dtype=np.float64)
    below = v > (h - 1) / 2
    expected = height * f / (v[below] - (h - 1) / 2)  # z = h f / (v - cy): depth, not range
    np.testing.assert_allclose(hit.depth[below, w // 3], expected, rtol=1e-6)
    assert np.isinf(hit.depth[~below]).all()  # the horizon and above: sky
    np.testing.assert_allclose(hit.normal[below, :, 1], -1.0)


def test_thin_structures_are_tracked_separately() -> None:
    scene = street_scene(np.random.default_rng(4))
    cam = Camera(_K(64, 160, 120.0), (64, 160), np.array([1.8, -1.75, 0.0]))
    hit = cast(scene, cam)
    pole = hit.kind == Kind.POLE
    assert pole.any()
    assert (hit.depth_solid[pole] > hit.depth[pole]).all()  # what lies behind a pole
    np.testing.assert_array_equal(hit.depth_solid[~pole], hit.depth[~pole])
