"""Analytic scenes for the synthetic all-day set: primitives, two layouts and a ray caster.

Frames: the world and every camera use the OpenCV convention, x right, y down, z forward. The
ground is the plane y = 0, so a point above the ground has y < 0. A camera ray through pixel
(u, v) has the camera-frame direction ``d = K^-1 (u, v, 1)``, whose z is 1: the ray parameter
``t`` of a hit is therefore its z-depth in metres, the quantity a projected LiDAR map stores.

Primitives are axis-aligned boxes and vertical cylinders (with a top cap); the background is
either a ground plane under an open sky (outdoor) or the inside of a room box (indoor). The
caster projects each primitive's bounds to a screen rectangle and intersects all the rays of
that rectangle at once (vectorised numpy), nearest primitives first with occlusion culling:
the loop runs over primitives (tens), never over pixels.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from enum import IntEnum

import numpy as np

__all__ = [
    "Camera",
    "Hit",
    "Kind",
    "Scene",
    "cast",
    "look_rotation",
    "room_scene",
    "street_scene",
]

_EPS = 1e-4  # metres: hits closer than this to the ray origin are ignored


class Kind(IntEnum):
    """Surface classes; thermal temperature and RGB albedo are drawn per class."""

    SKY = 0
    GROUND = 1
    BUILDING = 2
    WALL = 3
    POLE = 4
    VEHICLE = 5
    GLASS = 6  # vehicle cabins: cold in thermal (they reflect the sky), dark in RGB
    PEDESTRIAN = 7
    FLOOR = 8
    CEILING = 9
    ROOM_WALL = 10
    TABLE = 11
    LEG = 12  # table and chair legs: thin structures
    CHAIR = 13
    CABINET = 14
    WARM = 15  # radiators, monitors: indoor heat sources


#: Classes a foundation model tends to miss and that are thin in the image.
THIN_KINDS = (Kind.POLE, Kind.LEG)


@dataclass(frozen=True)
class Camera:
    """A pinhole camera: ``K`` (3, 3) in pixels, ``size`` (H, W), pose in the world.

    ``R`` (3, 3) rotates camera-frame directions into the world; ``origin`` (3,) is the
    optical centre in metres.
    """

    K: np.ndarray
    size: tuple[int, int]
    origin: np.ndarray
    R: np.ndarray = field(default_factory=lambda: np.eye(3))

    def rays(self) -> np.ndarray:
        """(H, W, 3) camera-frame ray directions with z = 1."""
        h, w = self.size
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        return np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], axis=-1)

    def moved(self, *, origin: np.ndarray, R: np.ndarray | None = None) -> Camera:
        return replace(self, origin=np.asarray(origin, float), R=self.R if R is None else R)


def look_rotation(*, yaw: float = 0.0, pitch: float = 0.0) -> np.ndarray:
    """Camera-to-world rotation: ``yaw`` turns right, ``pitch`` looks down (radians)."""
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    r_yaw = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    r_pitch = np.array([[1.0, 0.0, 0.0], [0.0, cp, sp], [0.0, -sp, cp]])
    return r_yaw @ r_pitch


@dataclass
class Scene:
    """A static set of primitives plus per-primitive motion and appearance.

    Boxes come first, then cylinders, then the background surfaces; ``kind``, ``temp`` and
    ``albedo`` are indexed by that primitive id. A pixel that hits nothing is sky (id -1).

    Attributes:
        box_lo, box_hi: (NB, 3) box corners, metres.
        box_vel: (NB, 3) motion per frame, metres.
        cyl: (NC, 5) columns centre_x, centre_z, radius, y_top, y_bottom (y_top < y_bottom).
        cyl_vel: (NC, 2) xz motion per frame, metres.
        kind: (P,) ``Kind`` of each primitive (P = NB + NC + background surfaces).
        temp: (P,) surface temperature in degC in daylight, before condition effects.
        albedo: (P, 3) linear RGB reflectance in [0, 1].
        outdoor: ground plane + sky if True, else the inside of ``room``.
        room: (2, 3) lo and hi corners of the room (indoor only).
        lamps: (L, 3) positions of light sources (street lamps, ceiling lights), metres.
    """

    box_lo: np.ndarray
    box_hi: np.ndarray
    box_vel: np.ndarray
    cyl: np.ndarray
    cyl_vel: np.ndarray
    kind: np.ndarray
    temp: np.ndarray
    albedo: np.ndarray
    outdoor: bool
    room: np.ndarray | None = None
    lamps: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    @property
    def n_box(self) -> int:
        return len(self.box_lo)

    @property
    def n_cyl(self) -> int:
        return len(self.cyl)

    def at(self, frame: int) -> Scene:
        """The scene with moving primitives advanced by ``frame`` steps."""
        shift = self.box_vel * frame  # (NB, 3)
        cyl = self.cyl.copy()
        cyl[:, :2] += self.cyl_vel * frame
        return replace(self, box_lo=self.box_lo + shift, box_hi=self.box_hi + shift, cyl=cyl)


@dataclass
class Hit:
    """What a camera sees, per pixel (arrays are (H, W) or (H, W, 3)).

    Attributes:
        depth: z-depth in metres, ``inf`` where the ray hits the sky.
        depth_solid: the same with thin primitives (``THIN_KINDS``) removed: what lies behind.
        prim: primitive id, -1 for sky.
        kind: ``Kind`` per pixel (``Kind.SKY`` for sky).
        normal: unit world-frame surface normal facing the camera (0 for sky).
        point: world-frame hit point, metres (0 for sky).
        rays: camera-frame ray directions (z = 1).
        elevation: world elevation angle of each ray, radians (up is positive).
    """

    depth: np.ndarray
    depth_solid: np.ndarray
    prim: np.ndarray
    kind: np.ndarray
    normal: np.ndarray
    point: np.ndarray
    rays: np.ndarray
    elevation: np.ndarray


# ---------------------------------------------------------------------------------------------
# intersection kernels: o (3,) origin, d (N, 3) world directions -> t (N, M), inf = miss
# ---------------------------------------------------------------------------------------------


def _safe_inv(d: np.ndarray) -> np.ndarray:
    # Axis-parallel rays have d = 0 in some axis; a tiny same-sign value keeps the slab test
    # exact (the slab then spans +-inf) without division warnings.
    return 1.0 / np.where(np.abs(d) < 1e-12, np.where(d < 0, -1e-12, 1e-12), d)


def _boxes_t(o: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    inv = _safe_inv(d)[:, None, :]  # (N, 1, 3)
    t1 = (lo[None] - o) * inv  # (N, NB, 3)
    t2 = (hi[None] - o) * inv
    t_near = np.minimum(t1, t2).max(axis=-1)  # (N, NB)
    t_far = np.maximum(t1, t2).min(axis=-1)
    hit = (t_near <= t_far) & (t_near > _EPS)
    return np.where(hit, t_near, np.inf)


def _cylinders_t(o: np.ndarray, d: np.ndarray, cyl: np.ndarray) -> np.ndarray:
    cx, cz, r, y_top, y_bot = (cyl[:, i][None] for i in range(5))  # each (1, NC)
    dx, dy, dz = d[:, 0:1], d[:, 1:2], d[:, 2:3]  # each (N, 1)
    ox, oz = o[0] - cx, o[2] - cz  # (1, NC)
    a = dx * dx + dz * dz  # (N, 1)
    b = 2.0 * (dx * ox + dz * oz)  # (N, NC)
    c = ox * ox + oz * oz - r * r  # (1, NC)
    disc = b * b - 4.0 * a * c
    root = np.sqrt(np.maximum(disc, 0.0))
    t_side = (-b - root) / (2.0 * np.maximum(a, 1e-12))
    y = o[1] + t_side * dy
    side_ok = (disc >= 0) & (t_side > _EPS) & (y >= y_top) & (y <= y_bot)
    t_side = np.where(side_ok, t_side, np.inf)
    # Top cap (seen from above): the plane y = y_top inside the disc.
    t_cap = (y_top - o[1]) / np.where(np.abs(dy) < 1e-12, 1e-12, dy)
    px, pz = ox + t_cap * dx, oz + t_cap * dz
    cap_ok = (t_cap > _EPS) & (px * px + pz * pz <= r * r)
    return np.minimum(t_side, np.where(cap_ok, t_cap, np.inf))


def _background_t(scene: Scene, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(N, 3) for indoor (floor, ceiling, walls) or (N, 1) for outdoor (ground)."""
    if scene.outdoor:
        dy = d[:, 1:2]
        t = -o[1] / np.where(dy > 1e-12, dy, 1.0)  # ground plane y = 0, only looking down
        return np.where((dy > 1e-12) & (t > _EPS), t, np.inf)
    assert scene.room is not None
    inv = _safe_inv(d)  # (N, 3)
    t1 = (scene.room[0] - o) * inv
    t2 = (scene.room[1] - o) * inv
    t_exit = np.maximum(t1, t2)  # (N, 3): where the ray leaves each slab
    axis = t_exit.argmin(axis=1)  # the wall it leaves through first
    t = t_exit[np.arange(len(d)), axis]
    out = np.full((len(d), 3), np.inf)
    # floor = leaving through y = hi going down; ceiling = y = lo; walls = x or z slabs
    floor = (axis == 1) & (d[:, 1] > 0)
    ceiling = (axis == 1) & (d[:, 1] <= 0)
    wall = axis != 1
    out[floor, 0] = t[floor]
    out[ceiling, 1] = t[ceiling]
    out[wall, 2] = t[wall]
    return out


def _normals(
    scene: Scene, prim: np.ndarray, point: np.ndarray, d: np.ndarray, o: np.ndarray
) -> np.ndarray:
    """(N, 3) unit normals facing against the ray, for the winning primitive of each ray."""
    n = np.zeros_like(point)
    nb, nc = scene.n_box, scene.n_cyl
    box = (prim >= 0) & (prim < nb)
    if box.any():
        lo, hi = scene.box_lo[prim[box]], scene.box_hi[prim[box]]
        inv = _safe_inv(d[box])
        t_near = np.minimum((lo - o) * inv, (hi - o) * inv)  # (n, 3)
        axis = t_near.argmax(axis=1)
        rows = np.nonzero(box)[0]
        n[rows, axis] = -np.sign(d[box][np.arange(len(axis)), axis])
    cyl = (prim >= nb) & (prim < nb + nc)
    if cyl.any():
        c = scene.cyl[prim[cyl] - nb]
        radial = np.stack([point[cyl, 0] - c[:, 0], np.zeros(len(c)), point[cyl, 2] - c[:, 1]], 1)
        on_cap = np.abs(point[cyl, 1] - c[:, 3]) < 1e-3
        radial[on_cap] = (0.0, -1.0, 0.0)
        n[cyl] = radial / np.maximum(np.linalg.norm(radial, axis=1, keepdims=True), 1e-9)
    bg = prim >= nb + nc
    if bg.any():
        j = prim[bg] - nb - nc
        if scene.outdoor:
            n[bg] = (0.0, -1.0, 0.0)
        else:
            nn = np.zeros((int(bg.sum()), 3))
            nn[j == 0] = (0.0, -1.0, 0.0)  # floor faces up
            nn[j == 1] = (0.0, 1.0, 0.0)  # ceiling faces down
            walls = j == 2
            dw = d[bg][walls]
            axis = _wall_axis(scene, o, dw)
            nn[np.nonzero(walls)[0], axis] = -np.sign(dw[np.arange(len(dw)), axis])
            n[bg] = nn
    return n


def _wall_axis(scene: Scene, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """0 where a wall ray leaves the room through an x slab, 2 through a z slab."""
    assert scene.room is not None
    inv = _safe_inv(d)
    t_exit = np.maximum((scene.room[0] - o) * inv, (scene.room[1] - o) * inv)
    return np.where(t_exit[:, 0] < t_exit[:, 2], 0, 2)


_EDGES = np.array(
    [(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7)]
)
_NEAR = 0.05  # metres: the clipping plane for screen rectangles


def _bounds(scene: Scene) -> np.ndarray:
    """(P, 2, 3) world AABB of every primitive (boxes, cylinders)."""
    cyl = scene.cyl
    lo = np.stack([cyl[:, 0] - cyl[:, 2], cyl[:, 3], cyl[:, 1] - cyl[:, 2]], axis=1)
    hi = np.stack([cyl[:, 0] + cyl[:, 2], cyl[:, 4], cyl[:, 1] + cyl[:, 2]], axis=1)
    return np.concatenate(
        [np.stack([scene.box_lo, scene.box_hi], 1), np.stack([lo, hi], 1)], axis=0
    )


_CORNER_BITS = np.array([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)])  # (8, 3)


def _screen_rects(bounds: np.ndarray, cam: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Pixel rectangles covering each AABB of ``bounds`` (P, 2, 3).

    Returns ``rects`` (P, 4) int as (v0, v1, u0, u1) and ``z_near`` (P,), the nearest camera
    z; an empty rectangle (v0 == v1) means behind the camera or outside the image. Exact for
    each box clipped to the near plane: its vertices are the corners in front plus the points
    where the 12 edges cross the plane.
    """
    h, w = cam.size
    corners = np.stack([bounds[:, _CORNER_BITS[:, k], k] for k in range(3)], axis=-1)  # (P, 8, 3)
    pc = (corners - cam.origin) @ cam.R  # (P, 8, 3) camera frame
    a, b = pc[:, _EDGES[:, 0]], pc[:, _EDGES[:, 1]]  # (P, 12, 3) edge end points
    za, zb = a[..., 2] - _NEAR, b[..., 2] - _NEAR
    cross = za * zb < 0
    s = np.where(cross, -za / np.where(cross, zb - za, 1.0), 0.0)
    pts = np.concatenate([pc, a + s[..., None] * (b - a)], axis=1)  # (P, 20, 3)
    ok = np.concatenate([pc[..., 2] >= _NEAR, cross], axis=1)  # (P, 20)
    z = np.where(ok, np.maximum(pts[..., 2], _NEAR * 0.999), 1.0)
    u = cam.K[0, 0] * pts[..., 0] / z + cam.K[0, 2]
    v = cam.K[1, 1] * pts[..., 1] / z + cam.K[1, 2]
    big = 1e9
    u0 = np.floor(np.where(ok, u, big).min(1)) - 1
    u1 = np.ceil(np.where(ok, u, -big).max(1)) + 2
    v0 = np.floor(np.where(ok, v, big).min(1)) - 1
    v1 = np.ceil(np.where(ok, v, -big).max(1)) + 2
    rects = np.stack(
        [np.clip(v0, 0, h), np.clip(v1, 0, h), np.clip(u0, 0, w), np.clip(u1, 0, w)], axis=1
    ).astype(np.int64)
    empty = (rects[:, 0] >= rects[:, 1]) | (rects[:, 2] >= rects[:, 3]) | ~ok.any(1)
    rects[empty] = 0
    z_near = np.where(ok, pts[..., 2], big).min(1)
    return rects, np.maximum(z_near, 0.0)


def cast(scene: Scene, cam: Camera) -> Hit:
    """Ray-cast ``scene`` from ``cam``: depth, the primitive hit, normals and hit points.

    The background (ground or room) is intersected by every ray; each primitive only by the
    rays inside its screen rectangle, nearest primitives first, skipping any whose nearest
    point lies behind everything already drawn in its rectangle.
    """
    h, w = cam.size
    rays = cam.rays()  # (H, W, 3), z = 1
    d_img = rays @ cam.R.T  # (H, W, 3) world directions
    o = np.asarray(cam.origin, dtype=np.float64)
    nb, nc = scene.n_box, scene.n_cyl
    bg = _background_t(scene, o, d_img.reshape(-1, 3))  # (N, 1 or 3)
    depth = bg.min(axis=1)
    prim = np.where(np.isfinite(depth), nb + nc + bg.argmin(axis=1), -1)
    depth, prim = depth.reshape(h, w), prim.reshape(h, w)
    solid = depth.copy()
    thin = np.isin(scene.kind, THIN_KINDS)
    rects, z_near = _screen_rects(_bounds(scene), cam)
    visible = np.flatnonzero(rects[:, 1] > rects[:, 0])
    for i in visible[np.argsort(z_near[visible], kind="stable")]:
        v0, v1, u0, u1 = rects[i]
        sl = (slice(v0, v1), slice(u0, u1))
        zb = depth[sl]
        if z_near[i] > zb.max() and (thin[i] or z_near[i] > solid[sl].max()):
            continue  # hidden behind what is already drawn
        dd = d_img[sl].reshape(-1, 3)
        if i < nb:
            t = _boxes_t(o, dd, scene.box_lo[i : i + 1], scene.box_hi[i : i + 1])
        else:
            t = _cylinders_t(o, dd, scene.cyl[i - nb : i - nb + 1])
        t = t.reshape(zb.shape)
        closer = t < zb
        zb[closer] = t[closer]
        prim[sl][closer] = i
        if not thin[i]:
            sb = solid[sl]
            np.minimum(sb, t, out=sb)
    flat_prim = prim.reshape(-1)
    flat_depth = depth.reshape(-1)
    d_all = d_img.reshape(-1, 3)
    sky = flat_prim < 0
    point = o + np.where(sky, 0.0, flat_depth)[:, None] * d_all
    point[sky] = 0.0
    normal = _normals(scene, flat_prim, point, d_all, o)
    kind = np.where(sky, int(Kind.SKY), scene.kind[np.maximum(flat_prim, 0)])
    return Hit(
        depth=depth.astype(np.float32),
        depth_solid=solid.astype(np.float32),
        prim=prim.astype(np.int32),
        kind=kind.reshape(h, w).astype(np.int16),
        normal=normal.reshape(h, w, 3).astype(np.float32),
        point=point.reshape(h, w, 3).astype(np.float32),
        rays=rays.astype(np.float32),
        elevation=np.arctan2(-d_img[..., 1], np.hypot(d_img[..., 0], d_img[..., 2])).astype(
            np.float32
        ),
    )


# ---------------------------------------------------------------------------------------------
# layouts
# ---------------------------------------------------------------------------------------------

# (mean temperature degC in daylight, spread) and (albedo RGB) per class. Thermal: people and
# engines warm, glass cold (it reflects the sky), sunlit asphalt warm; indoor close to 22 degC.
_TEMP: dict[Kind, tuple[float, float]] = {
    Kind.GROUND: (36.0, 1.5),
    Kind.BUILDING: (27.0, 3.0),
    Kind.WALL: (25.0, 2.5),
    Kind.POLE: (23.0, 2.0),
    Kind.VEHICLE: (36.0, 5.0),
    Kind.GLASS: (14.0, 2.0),
    Kind.PEDESTRIAN: (32.5, 1.0),
    Kind.FLOOR: (21.5, 0.4),
    Kind.CEILING: (23.0, 0.4),
    Kind.ROOM_WALL: (22.3, 0.4),
    Kind.TABLE: (22.6, 0.5),
    Kind.LEG: (21.8, 0.4),
    Kind.CHAIR: (24.0, 0.8),
    Kind.CABINET: (22.0, 0.5),
    Kind.WARM: (38.0, 4.0),
}
_ALBEDO: dict[Kind, tuple[float, float, float]] = {
    Kind.GROUND: (0.22, 0.22, 0.23),
    Kind.BUILDING: (0.55, 0.48, 0.42),
    Kind.WALL: (0.60, 0.58, 0.55),
    Kind.POLE: (0.35, 0.37, 0.38),
    Kind.VEHICLE: (0.60, 0.15, 0.12),
    Kind.GLASS: (0.08, 0.10, 0.12),
    Kind.PEDESTRIAN: (0.30, 0.28, 0.45),
    Kind.FLOOR: (0.45, 0.36, 0.26),
    Kind.CEILING: (0.85, 0.85, 0.82),
    Kind.ROOM_WALL: (0.75, 0.74, 0.70),
    Kind.TABLE: (0.55, 0.40, 0.25),
    Kind.LEG: (0.20, 0.20, 0.22),
    Kind.CHAIR: (0.20, 0.30, 0.55),
    Kind.CABINET: (0.65, 0.62, 0.55),
    Kind.WARM: (0.15, 0.15, 0.17),
}


class _Builder:
    """Collects primitives with their class, temperature and albedo, then freezes a Scene."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.boxes: list[tuple[np.ndarray, np.ndarray, np.ndarray, Kind]] = []
        self.cyls: list[tuple[np.ndarray, np.ndarray, Kind]] = []
        self.lamps: list[tuple[float, float, float]] = []

    def box(
        self,
        lo: tuple[float, float, float],
        hi: tuple[float, float, float],
        kind: Kind,
        vel: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> None:
        self.boxes.append((np.array(lo, float), np.array(hi, float), np.array(vel, float), kind))

    def cylinder(
        self,
        x: float,
        z: float,
        r: float,
        top: float,
        bottom: float,
        kind: Kind,
        vel: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        self.cyls.append((np.array([x, z, r, top, bottom], float), np.array(vel, float), kind))

    def _look(self, kind: Kind) -> tuple[float, np.ndarray]:
        mean, spread = _TEMP.get(kind, (20.0, 1.0))
        temp = mean + spread * self.rng.standard_normal()
        # Brightness varies per object; hue mostly for things that come in many colours.
        hue = 0.3 if kind in (Kind.VEHICLE, Kind.PEDESTRIAN, Kind.CHAIR, Kind.CABINET) else 0.05
        tint = np.clip(
            (1.0 + 0.2 * self.rng.standard_normal()) * (1.0 + hue * self.rng.standard_normal(3)),
            0.4,
            1.8,
        )
        return temp, np.clip(np.array(_ALBEDO.get(kind, (0.5, 0.5, 0.5))) * tint, 0.02, 0.95)

    def build(
        self, *, outdoor: bool, background: list[Kind], room: np.ndarray | None = None
    ) -> Scene:
        kinds = [b[3] for b in self.boxes] + [c[2] for c in self.cyls] + background
        looks = [self._look(k) for k in kinds]
        return Scene(
            box_lo=np.array([b[0] for b in self.boxes]).reshape(-1, 3),
            box_hi=np.array([b[1] for b in self.boxes]).reshape(-1, 3),
            box_vel=np.array([b[2] for b in self.boxes]).reshape(-1, 3),
            cyl=np.array([c[0] for c in self.cyls]).reshape(-1, 5),
            cyl_vel=np.array([c[1] for c in self.cyls]).reshape(-1, 2),
            kind=np.array([int(k) for k in kinds], dtype=np.int16),
            temp=np.array([t for t, _ in looks]),
            albedo=np.array([a for _, a in looks]),
            outdoor=outdoor,
            room=room,
            lamps=np.array(self.lamps, float).reshape(-1, 3),
        )


def street_scene(rng: np.random.Generator, *, length: float = 200.0) -> Scene:
    """An urban street along +z: buildings and walls, poles with lamps, cars, pedestrians.

    The road spans x in [-road, road]; sidewalks lie beyond it; the ego lane is x ~ +1.8.
    """
    b = _Builder(rng)
    road = float(rng.uniform(4.5, 6.5))
    walk = float(rng.uniform(2.0, 3.5))
    for side in (-1.0, 1.0):
        z = -10.0
        while z < length:
            seg = float(rng.uniform(8.0, 30.0))
            if rng.random() < 0.25:  # a gap between buildings
                z += float(rng.uniform(3.0, 10.0))
                continue
            inner = road + walk + float(rng.uniform(0.0, 2.0))
            depth = float(rng.uniform(8.0, 15.0))
            if rng.random() < 0.2:  # a low wall instead of a building
                height, kind, depth = float(rng.uniform(1.0, 2.5)), Kind.WALL, 0.4
            else:
                height, kind = float(rng.uniform(5.0, 25.0)), Kind.BUILDING
            x0, x1 = sorted((side * inner, side * (inner + depth)))
            b.box((x0, -height, z), (x1, 0.0, z + seg), kind)
            z += seg + float(rng.uniform(0.0, 1.5))
        z = float(rng.uniform(0.0, 10.0))
        while z < length:  # poles with a lamp on top at the kerb
            x = side * (road + 0.4)
            height = float(rng.uniform(5.0, 9.0))
            b.cylinder(x, z, float(rng.uniform(0.07, 0.14)), -height, 0.0, Kind.POLE)
            b.lamps.append((x - side * 0.8, -height, z))
            z += float(rng.uniform(12.0, 25.0))
        for _ in range(int(rng.integers(2, 6))):  # parked cars
            _vehicle(b, side * (road - 1.1), float(rng.uniform(5.0, length * 0.6)), rng)
        for _ in range(int(rng.integers(1, 4))):  # pedestrians on the sidewalk
            x = side * (road + float(rng.uniform(0.6, walk - 0.4)))
            _pedestrian(b, x, float(rng.uniform(4.0, 60.0)), rng)
    for _ in range(int(rng.integers(0, 3))):  # traffic ahead (same lane) and oncoming
        lane = 1.8 if rng.random() < 0.6 else -1.8
        speed = 0.9 if lane > 0 else -0.8  # metres per frame; the ego car moves 1.0
        _vehicle(b, lane, float(rng.uniform(10.0, 45.0)), rng, speed=speed)
    return b.build(outdoor=True, background=[Kind.GROUND])


def _vehicle(
    b: _Builder, x: float, z: float, rng: np.random.Generator, *, speed: float = 0.0
) -> None:
    width, length = float(rng.uniform(1.7, 1.95)), float(rng.uniform(3.8, 4.9))
    body, cabin = float(rng.uniform(0.85, 1.1)), float(rng.uniform(0.45, 0.65))
    vel = (0.0, 0.0, speed)
    b.box((x - width / 2, -body, z), (x + width / 2, 0.0, z + length), Kind.VEHICLE, vel)
    inset = 0.12 * width
    cz0, cz1 = z + 0.25 * length, z + 0.8 * length
    b.box(
        (x - width / 2 + inset, -body - cabin, cz0),
        (x + width / 2 - inset, -body, cz1),
        Kind.GLASS,
        vel,
    )


def _pedestrian(b: _Builder, x: float, z: float, rng: np.random.Generator) -> None:
    height = float(rng.uniform(1.55, 1.9))
    vel = (0.0, float(rng.choice([-0.12, 0.12])))  # walking ~1.2 m/s at 10 frames/s
    b.cylinder(x, z, float(rng.uniform(0.18, 0.25)), -0.84 * height, 0.0, Kind.PEDESTRIAN, vel)
    b.cylinder(x, z, 0.11, -height, -0.84 * height, Kind.PEDESTRIAN, vel)


def room_scene(rng: np.random.Generator) -> Scene:
    """An office-like room: tables with thin legs, chairs, cabinets and a heat source.

    The room spans x in [-w/2, w/2], y in [-h, 0], z in [-1, depth]; the handheld camera
    starts near (0, -1.3, 0).
    """
    b = _Builder(rng)
    w, h, depth = (
        float(rng.uniform(5.0, 9.0)),
        float(rng.uniform(2.6, 3.2)),
        float(rng.uniform(6.0, 10.0)),
    )
    room = np.array([[-w / 2, -h, -1.0], [w / 2, 0.0, depth]])
    for _ in range(int(rng.integers(1, 4))):
        _table(
            b,
            float(rng.uniform(-w / 2 + 1.2, w / 2 - 1.2)),
            float(rng.uniform(2.0, depth - 1.2)),
            rng,
        )
    for _ in range(int(rng.integers(2, 6))):
        _chair(
            b,
            float(rng.uniform(-w / 2 + 0.6, w / 2 - 0.6)),
            float(rng.uniform(1.5, depth - 0.6)),
            rng,
        )
    for _ in range(int(rng.integers(1, 4))):  # cabinets and shelves against the side walls
        side = float(rng.choice([-1.0, 1.0]))
        z0 = float(rng.uniform(0.5, depth - 2.0))
        d, ht = float(rng.uniform(0.4, 0.6)), float(rng.uniform(0.9, 2.0))
        x0, x1 = sorted((side * w / 2, side * (w / 2 - d)))
        b.box((x0, -ht, z0), (x1, 0.0, z0 + float(rng.uniform(0.8, 1.8))), Kind.CABINET)
    # A radiator under the far wall and sometimes a person: warm in thermal, dark in RGB.
    rx = float(rng.uniform(-w / 2 + 1.0, w / 2 - 2.0))
    b.box((rx, -0.7, depth - 0.12), (rx + 1.2, -0.15, depth), Kind.WARM)
    if rng.random() < 0.5:
        _pedestrian(b, float(rng.uniform(-w / 4, w / 4)), float(rng.uniform(3.0, depth - 1.0)), rng)
        b.cyls[-1] = (b.cyls[-1][0], np.zeros(2), b.cyls[-1][2])  # standing still
        b.cyls[-2] = (b.cyls[-2][0], np.zeros(2), b.cyls[-2][2])
    for lx in np.linspace(-w / 4, w / 4, 2):
        for lz in np.linspace(1.5, depth - 1.5, 2):
            b.lamps.append((float(lx), -h + 0.05, float(lz)))
    return b.build(outdoor=False, background=[Kind.FLOOR, Kind.CEILING, Kind.ROOM_WALL], room=room)


def _table(b: _Builder, x: float, z: float, rng: np.random.Generator) -> None:
    tw, td = float(rng.uniform(1.0, 1.8)), float(rng.uniform(0.6, 0.9))
    top = float(rng.uniform(0.71, 0.76))
    b.box((x - tw / 2, -top - 0.04, z - td / 2), (x + tw / 2, -top, z + td / 2), Kind.TABLE)
    for sx in (-1, 1):
        for sz in (-1, 1):
            lx, lz = x + sx * (tw / 2 - 0.06), z + sz * (td / 2 - 0.06)
            b.cylinder(lx, lz, 0.025, -top, 0.0, Kind.LEG)
    if rng.random() < 0.5:  # a monitor on the table: a small heat source
        b.box((x - 0.25, -top - 0.4, z - 0.05), (x + 0.25, -top - 0.04, z + 0.02), Kind.WARM)


def _chair(b: _Builder, x: float, z: float, rng: np.random.Generator) -> None:
    s = float(rng.uniform(0.4, 0.5))
    seat = float(rng.uniform(0.42, 0.48))
    b.box((x - s / 2, -seat - 0.05, z - s / 2), (x + s / 2, -seat, z + s / 2), Kind.CHAIR)
    back = z + s / 2 if rng.random() < 0.5 else z - s / 2
    b.box(
        (x - s / 2, -seat - 0.45, back - 0.03), (x + s / 2, -seat - 0.05, back + 0.03), Kind.CHAIR
    )
    for sx in (-1, 1):
        for sz in (-1, 1):
            b.cylinder(
                x + sx * (s / 2 - 0.03), z + sz * (s / 2 - 0.03), 0.018, -seat, 0.0, Kind.LEG
            )
