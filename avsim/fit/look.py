"""The room's look from the camera: the floor's, the walls' and the ceiling's colour, fitted through the renderer.

Each recorded session keeps the per-pixel median of :data:`FRAMES` lit frames spread over it, shrunk to
:data:`SIZE_PX` (:func:`median_image`; walkers move, the room stays). With the fitted room and camera (the
twin so far), every pixel's ray is followed to the surface it meets (:func:`surface_labels`: the room is a
box, so the nearest of its six planes), away from the surfaces' edges and corners. A surface's colour is the
median of its pixels. The renderer's pixel is the surface's albedo times the light that reaches it, so the
twin's albedo per colour channel is scaled by the recording's colour over the twin's own in a short render
(:func:`avsim.fit.people.twin_frames`), twice, and written back as hue, saturation and value.
The per-channel scale also takes in the lamps' colour, as the room's surfaces show it.

Whether the floor and the walls are textured or flat: a surface's detail (:func:`surface_detail`, the
median image less its blur, relative to its level) in the recording against the twin's with the base's
textures and with flat surfaces, over the pixels where the flat twin shows the bare surface (:func:`plain`:
no door, furniture, walker or edge); the nearer stands. It matters beyond the look: the frames' JPEG keeps
more of the sensor's noise on a textured surface than on a flat one, so the sensor-noise fit
(:mod:`avsim.fit.sensor`) reads a recording of flat walls through lab panels as a larger full well (the
held-out hall: 22 % low in DN per electron with the lab's textures, 7 % with the hall's own, 10 % with the
fitted flat ones). On the recovery bench (bench/results/fit_recovery_2026-12-25f.md) the walls come out flat or
textured as they are in 9 of 10 rooms, the floors in 5 of 8 (a thin grid reads as flat at this size), and the
DN per electron within 15 % in all 10 lit rooms (8 before). The texture's kind (checker, grid, noise,
gradient), its tile and its contrast, the lamps' colour and the door keep the base preset's look.
"""

from __future__ import annotations

import colorsys

import numpy as np

FRAMES = 12
SIZE_PX = (160, 90)
#: A pixel counts for a surface when its ray meets it this far from the surface's edges.
EDGE_CLEAR_M = 0.25
SURFACES = ("floor", "walls", "ceiling")
#: Too few pixels of a surface in view to read its colour.
MIN_PIXELS = 40
#: The blur (px at :data:`SIZE_PX`) whose residual is a surface's detail, and the detail of a surface that
#: shows none (a flat wall's, from the frames' noise and the median's rounding).
DETAIL_BLUR_PX = 2.0
FLAT_DETAIL = 0.005
#: A flat render's pixel is plain within this many noise sigmas of its surface's detail, this far from the rest.
PLAIN_SIGMA = 3.0
PLAIN_GROW_PX = 2


def median_image(session, frames: int = FRAMES) -> np.ndarray | None:
    """(H, W, 3) float32: the per-pixel median of ``frames`` frames spread over the session, at :data:`SIZE_PX`."""
    from PIL import Image

    from avsim.dataset import spread_over

    pick = spread_over(np.asarray(session.frames.get("frame", []), int), frames)
    if len(pick) == 0:
        return None
    stack = [np.asarray(Image.fromarray(session.image(int(f))).resize(SIZE_PX, Image.Resampling.BILINEAR), np.float32)
             for f in pick]
    return np.median(np.stack(stack), axis=0).astype(np.float32)


def surface_labels(cfg, width: int, height: int) -> np.ndarray:
    """(height, width) int: the surface index (:data:`SURFACES`) each pixel of ``cfg``'s camera (shrunk to
    ``width`` x ``height``) sees in the empty room, -1 near an edge or where the lens folds over."""
    from avsim.geometry import camera_matrix, distortion_coeffs, pixel_rays, world_from_camera

    K = camera_matrix(cfg).copy()
    sx, sy = width / cfg.camera.width_px, height / cfg.camera.height_px
    K[0] *= sx
    K[1] *= sy
    K[0, 2], K[1, 2] = (width - 1) / 2, (height - 1) / 2
    u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    xy = pixel_rays(K, u, v, distortion_coeffs(cfg.camera))
    if xy is None:
        xy = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]], -1)
    T = world_from_camera(cfg)
    d = np.concatenate([xy, np.ones((*xy.shape[:2], 1))], -1) @ T[:3, :3].T
    o = T[:3, 3]
    (x0, y0, z0), (x1, y1, z1) = cfg.room.bounds_m
    lo, hi = np.array([x0, y0, z0]), np.array([x1, y1, z1])
    with np.errstate(divide="ignore", invalid="ignore"):
        t_axis = np.where(d > 0, (hi - o) / d, np.where(d < 0, (lo - o) / d, np.inf))
    axis = np.argmin(t_axis, -1)
    t = np.take_along_axis(t_axis, axis[..., None], -1)[..., 0]
    p = o + d * t[..., None]
    label = np.where(axis == 2, np.where(d[..., 2] < 0, 0, 2), 1)
    clear = np.ones(label.shape, bool)
    for k in range(3):  # every other coordinate of the hit point away from the box's faces
        other = np.minimum(p[..., k] - lo[k], hi[k] - p[..., k])
        clear &= (axis == k) | (other > EDGE_CLEAR_M)
    return np.where(clear & np.isfinite(t), label, -1)


def surface_colours(image: np.ndarray, labels: np.ndarray) -> dict[str, list[float] | None]:
    """{surface: median RGB (0-255) of its pixels, None with fewer than :data:`MIN_PIXELS`}."""
    out: dict[str, list[float] | None] = {}
    for k, name in enumerate(SURFACES):
        px = image[labels == k]
        out[name] = np.median(px, axis=0).tolist() if len(px) >= MIN_PIXELS else None
    return out


def detail(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(the grey image less its :data:`DETAIL_BLUR_PX` Gaussian blur, the grey image) of an (H, W, 3) image."""
    from scipy.ndimage import gaussian_filter

    grey = np.asarray(image, np.float32).mean(axis=2)
    return grey - gaussian_filter(grey, DETAIL_BLUR_PX), grey


def plain(image: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """(H, W) bool: the pixels of ``image`` (a render of flat surfaces) whose detail stays within
    :data:`PLAIN_SIGMA` of its surface's noise (robust: 1.4826 median absolute detail), away by
    :data:`PLAIN_GROW_PX` from the rest: where a surface shows nothing but itself (no door, furniture, walker
    or edge)."""
    from scipy.ndimage import maximum_filter

    d, _ = detail(image)
    busy = np.zeros(labels.shape, bool)
    for k in range(len(SURFACES)):
        px = labels == k
        if px.any():
            busy |= px & (np.abs(d) > PLAIN_SIGMA * 1.4826 * float(np.median(np.abs(d[px]))))
    return ~maximum_filter(busy, size=2 * PLAIN_GROW_PX + 1)


def surface_detail(image: np.ndarray, labels: np.ndarray, keep: np.ndarray) -> dict[str, float | None]:
    """{surface: the standard deviation of :func:`detail` over the surface's pixels in ``keep`` (:func:`plain`),
    relative to their mean level; None with fewer than :data:`MIN_PIXELS`}: how much texture a surface shows."""
    d, grey = detail(image)
    out: dict[str, float | None] = {}
    for k, name in enumerate(SURFACES):
        px = (labels == k) & keep
        out[name] = float(d[px].std() / max(float(grey[px].mean()), 1.0)) if px.sum() >= MIN_PIXELS else None
    return out


def albedo_rgb(cam) -> dict[str, np.ndarray]:
    """The base colours the renderer gives each surface (``camera_scene.room``)."""
    return {"floor": np.array(colorsys.hsv_to_rgb((cam.floor_hue_deg % 360) / 360, cam.floor_saturation,
                                                  cam.floor_value)),
            "walls": np.array(colorsys.hsv_to_rgb((cam.wall_hue_deg % 360) / 360, cam.wall_saturation,
                                                  cam.wall_value)),
            "ceiling": np.full(3, cam.ceiling_value)}


def look_values(albedo: dict[str, np.ndarray]) -> dict[str, float]:
    """``camera.*`` values (hue, saturation, value; the ceiling's value) of surface albedos, in range."""
    out: dict[str, float] = {}
    for name, prefix in (("floor", "floor"), ("walls", "wall")):
        h, s, v = colorsys.rgb_to_hsv(*(float(c) for c in np.clip(albedo[name], 0.0, 1.0)))
        out.update({f"camera.{prefix}_hue_deg": round(360 * h, 1), f"camera.{prefix}_saturation": round(s, 3),
                    f"camera.{prefix}_value": round(min(max(v, 0.05), 1.0), 3)})
    out["camera.ceiling_value"] = round(float(np.clip(np.mean(albedo["ceiling"]), 0.05, 1.0)), 3)
    return out
