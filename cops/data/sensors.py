"""Sensor models for the synthetic all-day set: what each sensor makes of a ray-cast ``Hit``.

- ``thermal_counts``: uint16 raw counts via the FLIR Planck formula. People and engines are
  warm, the sky cold, glass reflects the sky; optics blur, sensor noise and column
  fixed-pattern noise; nearly unchanged at night; lower contrast in rain.
- ``rgb_image``: sunlit and textured by day; dark, noisy and full of lamp glare at night; rain
  streaks, droplet blur and a windscreen wiper in rain (the MS2 RGB camera sits inside the car).
- ``nir_image``: MS2's near-infrared camera: one 8-bit channel, the visible rendering weighted
  towards red.
- ``lidar_sweep``: one sweep of a ~32-beam spinning LiDAR projected into the camera (dropout;
  rain: more dropout and a few spurious near returns).
- ``accumulated_gt``: like MS2's ``depth_filtered``: accumulated sweeps, semi-dense, nothing
  in the sky or beyond range, unreliable points at depth edges filtered out; rain leaves large
  missing blobs and lower density.
- ``structured_light_gt``: like ViViD's depth: dense with range limits, edge shadows and holes.
- ``pseudo_depth``: what a metric foundation model run on the thermal image returns: dense,
  sky included (capped at its max depth), sharp boundaries, a per-image scale error, a smooth
  low-frequency distortion, and thin structures missed.

Everything is vectorised numpy/OpenCV over whole images; randomness comes from the caller's
``numpy.random.Generator`` so a seed fixes the output.
"""

from __future__ import annotations

import cv2
import numpy as np

from cops.data.scenes import THIN_KINDS, Camera, Hit, Kind, Scene
from cops.data.thermal import THERMAL_SCALE, celsius_to_raw

__all__ = [
    "accumulated_gt",
    "lidar_sweep",
    "nir_image",
    "pseudo_depth",
    "rgb_image",
    "smooth_field",
    "structured_light_gt",
    "thermal_counts",
]

_SUN = np.array([-0.45, -0.75, 0.48]) / np.linalg.norm([-0.45, -0.75, 0.48])  # towards the sun


def smooth_field(rng: np.random.Generator, shape: tuple[int, int], cells: int) -> np.ndarray:
    """(H, W) smooth random field in [-1, 1] with about ``cells`` bumps across the width."""
    h, w = shape
    gy = max(2, round(cells * h / max(w, 1)) + 1)
    grid = rng.standard_normal((gy, cells + 1)).astype(np.float32)
    field = cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)
    return field / max(float(np.abs(field).max()), 1e-6)


def _texture(hit: Hit, scale: float = 1.0) -> np.ndarray:
    """(H, W) deterministic surface texture in about [-1, 1], fixed to the world (so it moves
    with the surface from frame to frame) and decorrelated between primitives."""
    p = hit.point  # (H, W, 3) float32
    phase = hit.prim.astype(np.float32) * np.float32(1.618)
    dirs = np.array([[0.8, 0.3, 0.52], [-0.2, 0.9, 0.38], [0.5, -0.4, 0.77]], np.float32)
    out = np.zeros(hit.depth.shape, np.float32)
    for k, (f, dvec) in enumerate(zip((0.9, 2.7, 7.3), dirs, strict=True)):
        out += np.sin(np.float32(f * scale) * (p @ dvec) + phase * (k + 1)) / (k + 1)
    return out / np.float32(1.83)


def _windows(hit: Hit) -> np.ndarray:
    """(H, W) bool: window panes on building facades (a regular grid above the ground floor)."""
    p, n = hit.point, hit.normal
    along = np.where(np.abs(n[..., 0]) > 0.5, p[..., 2], p[..., 0])
    up = -p[..., 1]
    fx, fy = np.mod(along / 3.5, 1.0), np.mod(up / 3.2, 1.0)
    grid = (fx > 0.25) & (fx < 0.75) & (fy > 0.35) & (fy < 0.8) & (up > 2.5)
    return grid & (hit.kind == Kind.BUILDING)


def _blur(x: np.ndarray, sigma: float) -> np.ndarray:
    return cv2.GaussianBlur(x, (0, 0), sigmaX=max(sigma, 0.3), borderType=cv2.BORDER_REFLECT)


# ---------------------------------------------------------------------------------------------
# thermal
# ---------------------------------------------------------------------------------------------

# Night: sun-heated surfaces cool down, everything else keeps its temperature.
_NIGHT_COOLING = {Kind.GROUND: 10.0, Kind.BUILDING: 3.0, Kind.WALL: 3.0, Kind.POLE: 2.0}
_AIR_TEMP = {"day": 26.0, "night": 21.0, "rain": 18.0, "bright": 22.0, "dark": 22.0}


def thermal_counts(
    scene: Scene,
    hit: Hit,
    cam: Camera,
    rng: np.random.Generator,
    *,
    condition: str,
    fixed_pattern: np.ndarray | None = None,
) -> np.ndarray:
    """(H, W) uint16 raw counts of a FLIR A65-like camera.

    Args:
        condition: day, night or rain (outdoor); bright or dark (indoor: no effect).
        fixed_pattern: (W,) column offsets in counts, fixed per sequence like a real sensor's.
    """
    h, w = hit.depth.shape
    sky = hit.kind == Kind.SKY
    temp = scene.temp[np.maximum(hit.prim, 0)].astype(np.float32)  # (H, W) degC
    temp += (0.9 if scene.outdoor else 0.25) * _texture(hit, 0.5)
    temp = np.where(_windows(hit), 12.0 + 2.0 * _texture(hit, 3.0), temp)  # glass: sky mirror
    if condition == "night":
        for kind, drop in _NIGHT_COOLING.items():
            temp = np.where(hit.kind == kind, temp - drop, temp)
    air = _AIR_TEMP.get(condition, 22.0)
    if condition == "rain":  # wet surfaces converge to the air temperature
        temp = air + 0.55 * (temp - air)
    if scene.outdoor:
        elev = hit.elevation
        zenith = np.clip(elev / 0.6, 0.0, 1.0)
        sky_temp = (2.0 if condition == "rain" else -18.0) - 14.0 * zenith
        temp = np.where(sky, sky_temp, temp)
        # Atmospheric path radiance pulls distant surfaces towards the air temperature.
        path = np.exp(-np.where(sky, 0.0, hit.depth) / (150.0 if condition == "rain" else 600.0))
        temp = np.where(sky, temp, path * temp + (1.0 - path) * air)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    r2 = ((xx - w / 2) / (w / 2)) ** 2 + ((yy - h / 2) / (w / 2)) ** 2
    temp -= 0.8 * r2  # vignetting of the uncooled optics
    raw = celsius_to_raw(temp).astype(np.float32)
    sigma = (0.5 + 1.0 * w / 640) * (1.4 if condition == "rain" else 1.0)
    raw = _blur(raw, sigma)  # the optics blur edges
    raw += rng.normal(0.0, 4.0, raw.shape).astype(np.float32)  # temporal noise
    if fixed_pattern is not None:
        raw += fixed_pattern[None, :].astype(np.float32)
    return np.clip(np.round(raw), 0, THERMAL_SCALE - 1).astype(np.uint16)


# ---------------------------------------------------------------------------------------------
# RGB
# ---------------------------------------------------------------------------------------------


def _sky_colour(elev: np.ndarray, condition: str) -> np.ndarray:
    t = np.clip(elev / 0.5, 0.0, 1.0)[..., None]
    if condition == "rain":
        horizon, zenith = np.array([0.62, 0.64, 0.66]), np.array([0.45, 0.47, 0.5])
    elif condition == "night":
        horizon, zenith = np.array([0.035, 0.03, 0.04]), np.array([0.005, 0.006, 0.015])
    else:
        horizon, zenith = np.array([0.78, 0.84, 0.92]), np.array([0.3, 0.5, 0.85])
    return (1.0 - t) * horizon + t * zenith


def _lamp_light(scene: Scene, hit: Hit, *, power: float, reach: float) -> np.ndarray:
    """(H, W) irradiance from the scene's lamps: inverse-square falloff times Lambert."""
    centre = hit.point[hit.kind != Kind.SKY].mean(0) if (hit.kind != Kind.SKY).any() else 0.0
    # Lamps far from everything in view add (almost) nothing: 1 / (1 + d^2 / reach^2).
    lamps = scene.lamps[np.linalg.norm(scene.lamps - centre, axis=1) < 12.0 * reach + 20.0]
    if len(lamps) == 0:
        return np.zeros(hit.depth.shape, np.float32)
    p = hit.point.reshape(-1, 3)  # (N, 3) float32
    n = hit.normal.reshape(-1, 3)
    to = lamps[None].astype(np.float32) - p[:, None]  # (N, L, 3)
    dist2 = (to**2).sum(-1)
    cos = np.clip((to * n[:, None]).sum(-1) / np.sqrt(dist2 + 1e-9), 0.0, 1.0)
    light = (power * cos / (1.0 + dist2 / reach**2)).sum(1)
    return light.reshape(hit.depth.shape).astype(np.float32)


def _glare(
    img: np.ndarray, cam: Camera, hit: Hit, points: np.ndarray, rng: np.random.Generator
) -> None:
    """Add bright halos where visible light sources project into the image (in place)."""
    h, w = hit.depth.shape
    if len(points) == 0:
        return
    local = (points - cam.origin) @ cam.R  # (L, 3) camera frame
    front = local[:, 2] > 0.5
    local = local[front]
    uv = local[:, :2] / local[:, 2:3] * np.diag(cam.K)[:2] + cam.K[:2, 2]
    colour = np.array([1.0, 0.85, 0.6], np.float32)
    for (u, v), z in zip(uv, local[:, 2], strict=True):
        iu, iv = round(u), round(v)
        if not (0 <= iu < w and 0 <= iv < h) or hit.depth[iv, iu] < z - 1.0:
            continue  # outside the view or behind something
        radius = max(0.8, 0.12 * cam.K[0, 0] / z) * float(rng.uniform(0.8, 1.3))
        reach = int(np.ceil(3 * 2.5 * radius))  # the halo is negligible beyond 3 sigma
        v0, v1, u0, u1 = (
            max(iv - reach, 0),
            min(iv + reach + 1, h),
            max(iu - reach, 0),
            min(iu + reach + 1, w),
        )
        yy, xx = np.mgrid[v0:v1, u0:u1].astype(np.float32)
        r2 = (xx - u) ** 2 + (yy - v) ** 2
        halo = 0.5 * np.exp(-r2 / (2 * (2.5 * radius) ** 2)) + 2.0 * np.exp(-r2 / (2 * radius**2))
        img[v0:v1, u0:u1] += halo[..., None] * colour


def _headlights(scene: Scene) -> np.ndarray:
    """(2V, 3) headlight positions of oncoming vehicles (their near face, at bonnet height)."""
    moving = (scene.box_vel[:, 2] < 0) & (scene.kind[: scene.n_box] == Kind.VEHICLE)
    lo, hi = scene.box_lo[moving], scene.box_hi[moving]
    pts = []
    for a, b in zip(lo, hi, strict=True):
        for x in (a[0] + 0.3, b[0] - 0.3):
            pts.append((x, a[1] + 0.35 * (b[1] - a[1]), a[2] - 0.05))
    return np.array(pts, float).reshape(-1, 3)


def rgb_image(
    scene: Scene,
    hit: Hit,
    cam: Camera,
    rng: np.random.Generator,
    *,
    condition: str,
    frame: int = 0,
    windscreen: bool = False,
) -> np.ndarray:
    """(H, W, 3) uint8 RGB image of an ordinary camera.

    Args:
        condition: day, night, rain (outdoor) or bright, dark (indoor).
        frame: the index in the sequence (drives the wiper).
        windscreen: the camera looks through a windscreen (MS2 RGB): rain adds droplets and a
            wiper sweep.
    """
    sky = hit.kind == Kind.SKY
    tex = _texture(hit, 1.5)
    albedo = scene.albedo.astype(np.float32)[np.maximum(hit.prim, 0)] * (1 + 0.22 * tex)[..., None]
    windows = _windows(hit)
    night = condition in ("night", "dark")
    if scene.outdoor:
        elev = hit.elevation
        sun = np.clip(hit.normal @ _SUN, 0.0, 1.0)
        if condition == "day":
            light = 0.3 + 0.9 * sun
        elif condition == "rain":
            light = 0.32 + 0.15 * sun
        else:
            light = 0.012 + _lamp_light(scene, hit, power=1.2, reach=4.0)
        img = albedo * light[..., None]
        lit = (np.sin(hit.prim * 12.9898) * 43758.5453) % 1.0 > 0.55  # a stable half lit
        window_rgb = (
            np.array([0.9, 0.75, 0.4]) * (lit & windows)[..., None]
            if night
            else np.array([0.25, 0.32, 0.4]) * (1 + 0.3 * tex)[..., None]
        )
        img = np.where(windows[..., None], window_rgb, img)
        haze = 1.0 - np.exp(
            -np.where(sky, 0.0, hit.depth) / (120.0 if condition == "rain" else 400.0)
        )
        sky_rgb = _sky_colour(elev, condition)
        img = np.where(
            sky[..., None], sky_rgb, (1 - haze[..., None]) * img + haze[..., None] * sky_rgb
        )
        if night:
            _glare(img, cam, hit, np.concatenate([scene.lamps, _headlights(scene)]), rng)
    else:
        lamps = _lamp_light(scene, hit, power=0.9, reach=2.5)
        light = 0.25 + lamps if condition == "bright" else 0.004 + 0.02 * lamps
        img = albedo * light[..., None]
        glow = (hit.kind == Kind.WARM) * (0.15 if night else 0.0)  # monitors glow in the dark
        img = img + glow[..., None] * np.array([0.4, 0.5, 0.9])
    if condition == "rain":
        grey = img.mean(-1, keepdims=True)
        img = 0.8 * (0.5 * img + 0.5 * grey)  # wet, overcast: desaturated and dull
        _rain(img, rng, frame=frame, windscreen=windscreen)
    noise = 0.045 if night else 0.01
    shot = 0.05 * np.sqrt(np.clip(img, 0, 1)) * night
    img = img + rng.standard_normal(img.shape, dtype=np.float32) * (noise + shot)
    img = np.clip(img, 0.0, 1.0) ** (1 / 2.2)  # display gamma
    return np.round(img * 255).astype(np.uint8)


def nir_image(
    scene: Scene,
    hit: Hit,
    cam: Camera,
    rng: np.random.Generator,
    *,
    condition: str,
    frame: int = 0,
    windscreen: bool = False,
) -> np.ndarray:
    """(H, W) uint8 near-infrared image, MS2's NIR format (one 8-bit channel).

    The visible-light rendering of ``rgb_image`` weighted towards red (a silicon sensor behind
    a long-pass filter): the same lighting, glare and rain, without colour.
    """
    rgb = rgb_image(scene, hit, cam, rng, condition=condition, frame=frame, windscreen=windscreen)
    grey = rgb.astype(np.float32) @ np.array([0.55, 0.33, 0.12], np.float32)  # (H, W)
    return np.clip(np.round(grey), 0, 255).astype(np.uint8)


def _rain(img: np.ndarray, rng: np.random.Generator, *, frame: int, windscreen: bool) -> None:
    """Rain on the image (in place): streaks everywhere; droplets and a wiper on a windscreen."""
    h, w = img.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    if windscreen:
        blurred = _blur(img.astype(np.float32), 0.025 * w)
        mask = np.zeros((h, w), np.float32)
        for _ in range(int(rng.integers(8, 18))):
            cx, cy = rng.uniform(0, w), rng.uniform(0, h)
            r = rng.uniform(0.015, 0.05) * w
            mask = np.maximum(mask, ((xx - cx) ** 2 + (yy - cy) ** 2 < r * r).astype(np.float32))
        img[:] = np.where(mask[..., None] > 0, 1.08 * blurred, img)
    streaks = np.zeros((h, w), np.float32)
    slant = rng.uniform(-0.3, 0.3)
    for _ in range(int(rng.integers(40, 90))):
        x0, y0 = rng.uniform(-0.1 * w, 1.1 * w), rng.uniform(-0.1 * h, h)
        length = rng.uniform(0.05, 0.18) * h
        p0 = (int(x0), int(y0))
        p1 = (int(x0 + slant * length), int(y0 + length))
        cv2.line(streaks, p0, p1, float(rng.uniform(0.15, 0.4)), thickness=1)
    img[:] = img + streaks[..., None] * (0.85 - img)
    if windscreen:
        # The wiper pivots below the bottom-left corner and sweeps with the frame index.
        angle = np.pi / 2 * (0.5 + 0.5 * np.sin(0.7 * frame))
        px, py = -0.1 * w, 1.1 * h
        dx, dy = np.cos(angle), -np.sin(angle)
        along = (xx - px) * dx + (yy - py) * dy
        across = np.abs((xx - px) * dy - (yy - py) * dx)
        blade = (across < max(1.5, 0.03 * w)) & (along > 0) & (along < 1.6 * w)
        img[blade] = 0.04


# ---------------------------------------------------------------------------------------------
# depth sensors
# ---------------------------------------------------------------------------------------------


def lidar_sweep(
    hit: Hit,
    cam: Camera,
    rng: np.random.Generator,
    *,
    condition: str,
    beams: int = 32,
    elevation_deg: tuple[float, float] = (-15.0, 10.0),
    azimuth_res_deg: float = 0.2,
    max_range: float = 100.0,
    native_width: int | None = None,
) -> np.ndarray:
    """(H, W) float32 metres: one sweep of a spinning LiDAR at the camera, 0 = no return.

    Each beam traces the image curve of constant elevation; along it one return is kept per
    azimuth step (at least two pixels apart). Returns drop out at random (rain: more, and most
    far ground returns off the wet road), and rain adds a few spurious near returns from drops.

    Args:
        native_width: the width of the camera's real geometry (MS2 thermal 640). A smaller
            image gets the sweep as projected at the native size and then nearest-neighbour
            downsampled, as when a real sparse map is resized: the point density per pixel
            stays that of the real data at every image size.
    """
    h, w = hit.depth.shape
    s = min(1.0, w / native_width) if native_width else 1.0
    # Native intrinsics for a grid whose pixel (i, j) centres map to the small grid's
    # centres as j_small + 0.5 = s (j_native + 0.5).
    fx, fy = cam.K[0, 0] / s, cam.K[1, 1] / s
    cx, cy = (cam.K[0, 2] + 0.5) / s - 0.5, (cam.K[1, 2] + 0.5) / s - 0.5
    # The native columns that nearest-neighbour downsampling samples, one per small column.
    cols = np.arange(w)
    native_cols = np.floor((cols + 0.5) / s).astype(np.int64)  # (W,)
    x = (native_cols - cx) / fx
    step = max(azimuth_res_deg, 2.0 * np.rad2deg(np.arctan(1.0 / fx)))
    native_w = int(np.floor(w / s))
    all_az = np.rad2deg(np.arctan((np.arange(native_w) - cx) / fx))
    _, first = np.unique(np.floor(all_az / step), return_index=True)
    fires = np.zeros(native_w + 1, bool)
    fires[first] = True  # native columns that carry a return
    column = fires[np.minimum(native_cols, native_w)]
    theta = np.deg2rad(np.linspace(*elevation_deg, beams))  # (B,)
    v_native = np.round(cy - fy * np.tan(theta)[:, None] * np.sqrt(x * x + 1.0)[None])  # (B, W)
    rows_small = np.floor((v_native + 0.5) * s).astype(np.int64)
    sampled = np.floor((rows_small + 0.5) / s) == v_native  # that native row is the one kept
    ok = sampled & (rows_small >= 0) & (rows_small < h) & column[None]
    rows = rows_small[ok]
    cols = np.broadcast_to(cols[None], v_native.shape)[ok]
    depth = hit.depth[rows, cols].astype(np.float64)
    keep = np.isfinite(depth) & (depth > 0.5) & (depth < max_range)
    rain = condition == "rain"
    keep &= rng.random(depth.shape) >= (0.3 if rain else 0.08)
    if rain:
        far_ground = (hit.kind[rows, cols] == Kind.GROUND) & (depth > 20.0)
        keep &= ~(far_ground & (rng.random(depth.shape) < 0.6))
    noisy = depth * (1.0 + 0.002 * rng.standard_normal(depth.shape))
    noisy += 0.02 * rng.standard_normal(depth.shape)
    out = np.zeros((h, w), np.float32)
    out[rows[keep], cols[keep]] = noisy[keep]
    if rain and len(rows):  # a few returns from rain drops close to the sensor
        n_fake = max(1, int(0.015 * keep.sum()))
        pick = rng.integers(0, len(rows), n_fake)
        out[rows[pick], cols[pick]] = rng.uniform(1.0, 6.0, n_fake)
    return out


def _depth_edges(depth: np.ndarray, *, rel: float, radius: int) -> np.ndarray:
    """(H, W) bool: pixels within ``radius`` of a relative depth jump larger than ``rel``."""
    d = np.where(np.isfinite(depth), depth, 1e4).astype(np.float32)
    jump = np.zeros(d.shape, bool)
    for axis in (0, 1):
        a, b = np.swapaxes(d, 0, axis)[1:], np.swapaxes(d, 0, axis)[:-1]
        step = np.abs(a - b) / np.minimum(a, b) > rel
        j = np.swapaxes(jump, 0, axis)
        j[1:] |= step
        j[:-1] |= step
    if radius > 0:
        kernel = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
        jump = cv2.dilate(jump.astype(np.uint8), kernel) > 0
    return jump


def accumulated_gt(
    hit: Hit,
    cam: Camera,
    sweep: np.ndarray,
    rng: np.random.Generator,
    *,
    condition: str,
    max_range: float = 80.0,
    top_elevation_deg: float = 12.0,
) -> np.ndarray:
    """(H, W) float32 metres, like MS2 ``depth_filtered``: semi-dense accumulated LiDAR.

    Density falls with distance and comes in row-like stripes (the accumulated beams); nothing
    in the sky, above the top beam or beyond ``max_range``; points at depth edges are filtered
    out (unreliable after accumulation). Rain removes large blobs and lowers the density.
    """
    h, w = hit.depth.shape
    depth = hit.depth
    elev = np.rad2deg(hit.elevation)
    cand = np.isfinite(depth) & (depth <= max_range) & (elev <= top_elevation_deg)
    with np.errstate(divide="ignore", invalid="ignore"):
        p = np.clip(0.9 * (10.0 / depth) ** 0.7, 0.12, 0.9)
    period = max(2.0, h / 40.0)
    stripes = 0.7 + 0.3 * np.cos(2 * np.pi * np.arange(h) / period)[:, None]
    p = p * stripes
    if condition == "rain":
        p = p * 0.55
        holes = smooth_field(rng, (h, w), cells=6) > 0.3  # large missing blobs
        cand &= ~holes
        far_ground = (hit.kind == Kind.GROUND) & (depth > 25.0)
        cand &= ~(far_ground & (rng.random((h, w)) < 0.7))
    cand &= ~_depth_edges(depth, rel=0.05, radius=max(1, round(w / 320)))
    keep = cand & (rng.random((h, w)) < p)
    gt = np.where(keep, depth * (1.0 + 0.001 * rng.standard_normal((h, w))), 0.0)
    # The current sweep is part of the accumulation (its spurious returns are filtered out).
    clean = (sweep > 0) & cand & (np.abs(sweep - np.where(cand, depth, 0)) < 0.02 * depth + 0.1)
    gt = np.where(clean & (gt == 0), sweep, gt)
    return gt.astype(np.float32)


def structured_light_gt(
    hit: Hit,
    rng: np.random.Generator,
    *,
    max_range: float = 10.0,
    min_range: float = 0.4,
) -> np.ndarray:
    """(H, W) float32 metres, like ViViD's depth: dense in range, holes at edges and blobs."""
    h, w = hit.depth.shape
    depth = hit.depth
    valid = np.isfinite(depth) & (depth >= min_range) & (depth <= max_range)
    valid &= ~_depth_edges(depth, rel=0.04, radius=max(1, round(w / 200)))  # edge shadows
    valid &= ~(smooth_field(rng, (h, w), cells=5) > 0.6)  # dark or shiny surfaces
    valid &= rng.random((h, w)) >= 0.03  # speckle dropout
    return np.where(valid, depth, 0.0).astype(np.float32)


def pseudo_depth(hit: Hit, rng: np.random.Generator, *, max_depth: float) -> np.ndarray:
    """(H, W) float32 metres: a foundation model's metric depth from the thermal image.

    Dense, with the sky at ``max_depth`` (a metric head saturates there) and every value
    capped at it; boundaries are sharp (no blur). Its errors: one scale factor per image
    (log-normal, ~8%), a smooth low-frequency distortion (+-8%), and thin structures (poles,
    legs) replaced by what lies behind them.
    """
    h, w = hit.depth.shape
    thin = np.isin(hit.kind, THIN_KINDS)
    base = np.where(thin, hit.depth_solid, hit.depth)
    scale = float(np.exp(0.08 * rng.standard_normal()))
    distortion = 1.0 + 0.08 * smooth_field(rng, (h, w), cells=3)
    with np.errstate(invalid="ignore"):
        pseudo = np.where(np.isfinite(base), base * scale * distortion, max_depth)
    return np.clip(pseudo, 0.05, max_depth).astype(np.float32)
