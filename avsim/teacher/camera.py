"""Camera labels from a LIDAR box: the in-view label D and a coarse person mask S (step 5 of
:mod:`avsim.teacher`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..config import ConfigError
from ..geometry import box_corners, clip_box_near, in_image, project_distorted, to_frame, transform


@dataclass(frozen=True)
class Calibration:
    """The rig's calibration as in meta.json: LIDAR → world, camera → world (OpenCV), K, image size."""

    world_from_lidar: np.ndarray
    world_from_camera: np.ndarray
    K: np.ndarray
    width: int
    height: int
    dist: np.ndarray

    @classmethod
    def from_meta(cls, meta: dict) -> Calibration:
        try:
            cam, lid = meta["camera"], meta["lidar"]
            dist = np.asarray((cam.get("distortion") or {}).get("coeffs", [0.0] * 5), float)
            return cls(np.asarray(lid["world_from_lidar"], float),
                       np.asarray(cam["world_from_camera"], float),
                       np.asarray(cam["K"], float), int(cam["width"]), int(cam["height"]), dist)
        except (KeyError, TypeError) as exc:
            raise ConfigError(f"meta.json: calibration field {exc} missing (camera.K, camera.width, "
                              "camera.height, camera.world_from_camera, lidar.world_from_lidar)") from None

    @property
    def floor_z(self) -> float:
        """The floor (world z = 0) in the LIDAR frame, below the sensor (level rig)."""
        T = self.world_from_lidar
        return float(-T[2, 3] / T[2, 2])

    def project_lidar(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (n, 2) and camera depth (n,) of LIDAR-frame points (n, 3), through the lens."""
        return project_distorted(self.K, self.world_from_camera, self.dist, self.world(pts))

    def world(self, pts: np.ndarray) -> np.ndarray:
        """World points of LIDAR-frame points (n, 3)."""
        return transform(self.world_from_lidar, np.asarray(pts, float))


def box_in_view(box: np.ndarray, calib: Calibration) -> bool:
    """D: the box centre is in view, lens included (the exact label's rule, :func:`avsim.geometry.in_image`)."""
    return bool(in_image(calib.K, calib.world_from_camera, calib.dist, calib.width, calib.height,
                         calib.world(np.asarray(box, float)[None, :3]))[0])


def box_silhouette(box: np.ndarray, calib: Calibration, near_m: float = 0.05) -> np.ndarray:
    """(H, W) bool: the image region of the box (its part at least ``near_m`` in front of the camera)."""
    from PIL import Image, ImageDraw
    from scipy.spatial import ConvexHull, QhullError

    world = transform(calib.world_from_lidar, box_corners(box))
    cam = to_frame(calib.world_from_camera, world)
    pts, valid = clip_box_near(cam, near_m)
    verts = pts[valid]
    mask = np.zeros((calib.height, calib.width), bool)
    if len(verts) < 3:
        return mask
    lidar_v = to_frame(calib.world_from_lidar, transform(calib.world_from_camera, verts))
    uv, _ = calib.project_lidar(lidar_v)
    lim = 4.0 * max(calib.width, calib.height)
    uv = np.clip(uv, -lim, lim)
    try:
        hull = uv[ConvexHull(uv).vertices]
    except QhullError:
        return mask
    img = Image.new("1", (calib.width, calib.height), 0)
    ImageDraw.Draw(img).polygon([tuple(q) for q in hull], fill=1)
    return np.asarray(img, dtype=bool)


def person_mask(box: np.ndarray, points: np.ndarray, calib: Calibration, columns: int = 1024) -> np.ndarray:
    """S, coarse: (H, W) bool. The box silhouette, kept in the image columns that hold the cluster's
    projected foreground points (widened by the LIDAR's horizontal spacing), from the highest such point
    in each column down to the silhouette's bottom (legs below the lowest beam are not scanned).
    points : (n, 3) LIDAR frame, at the box's time; columns : the LIDAR's columns per scan."""
    sil = box_silhouette(box, calib)
    if not sil.any() or len(points) == 0:
        return sil if len(points) == 0 else np.zeros_like(sil)
    uv, z = calib.project_lidar(points)
    ok = (z > 0.05) & np.all(np.isfinite(uv), axis=1)
    uv = uv[ok]
    if len(uv) == 0:
        return np.zeros_like(sil)
    H, W = sil.shape
    u = np.rint(uv[:, 0]).astype(int)
    v = np.rint(uv[:, 1]).astype(int)
    inside = (u >= 0) & (u < W)
    u, v = u[inside], v[inside]
    if len(u) == 0:
        return np.zeros_like(sil)
    # neighbouring LIDAR columns land this many pixels apart at most (f · 2π / columns, 1-5 px): fill the
    # gaps between them, then smooth the top profile (a one-column spike of a beam is not the head)
    from scipy.ndimage import maximum_filter1d, minimum_filter1d

    gap = int(np.clip(math.ceil(calib.K[0, 0] * 2 * math.pi / max(columns, 1)), 1, 16))
    top = np.full(W, H, int)
    np.minimum.at(top, u, np.clip(v, 0, H - 1))
    top = minimum_filter1d(top, size=2 * gap + 1, mode="nearest")
    top = maximum_filter1d(top, size=2 * gap + 1, mode="nearest")
    top = minimum_filter1d(top, size=2 * gap + 1, mode="nearest")
    rows = np.arange(H)[:, None]
    return sil & (rows >= top[None, :])
