"""Frames, rig poses and the pinhole projection.

World frame: metres, z up, origin on the floor below the rig centre, x forward (camera's optical axis
at zero yaw), y left. Camera frame: OpenCV (x right, y down, z forward). LIDAR frame: x forward, y left,
z up. Points are rows: ``(n, 3)``.
"""

from __future__ import annotations

import math

import numpy as np

from .config import SceneConfig


def rot_z(yaw_rad: float) -> np.ndarray:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def pose(rotation: np.ndarray, translation) -> np.ndarray:
    """4×4 homogeneous transform from a 3×3 rotation and a translation."""
    out = np.eye(4)
    out[:3, :3] = rotation
    out[:3, 3] = translation
    return out


def transform(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply 4×4 ``T`` to ``points`` (..., 3)."""
    return points @ T[:3, :3].T + T[:3, 3]


def invert(T: np.ndarray) -> np.ndarray:
    R, t = T[:3, :3], T[:3, 3]
    return pose(R.T, -R.T @ t)


def mic_positions(cfg: SceneConfig) -> np.ndarray:
    """(4, 3) float, metres, world frame: a cross, mic i at azimuth yaw + i·90°."""
    m = cfg.mics
    az = np.deg2rad(m.yaw_deg) + np.arange(4) * (np.pi / 2)
    return np.stack([m.radius_m * np.cos(az), m.radius_m * np.sin(az),
                     np.full(4, m.height_m)], axis=1)


def arrival_times(t_s, sources_m, mics_m, c_mps: float) -> np.ndarray:
    """(E, M) s: when sound emitted at ``t_s`` (E,) from ``sources_m`` (E, 3) reaches each of ``mics_m``
    (M, 3) along the direct path: ``t + |source - mic| / c``."""
    src, mics = np.asarray(sources_m, float), np.asarray(mics_m, float)
    return np.asarray(t_s, float)[:, None] + np.linalg.norm(src[:, None] - mics[None], axis=-1) / c_mps


def world_from_camera(cfg: SceneConfig) -> np.ndarray:
    """4×4: OpenCV camera frame → world."""
    c = cfg.camera
    yaw, pitch = math.radians(c.yaw_deg), math.radians(c.pitch_deg)
    fwd = np.array([math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw), math.sin(pitch)])
    right = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    down = np.cross(fwd, right)
    return pose(np.stack([right, down, fwd], axis=1), [c.x_m, c.y_m, c.height_m])


def world_from_lidar(cfg: SceneConfig) -> np.ndarray:
    """4×4: LIDAR frame (x forward, y left, z up) → world."""
    lc = cfg.lidar
    return pose(rot_z(math.radians(lc.yaw_deg)), [lc.x_m, lc.y_m, lc.height_m])


def camera_matrix(cfg: SceneConfig) -> np.ndarray:
    """3×3 intrinsics K of the ideal pinhole, OpenCV pixel convention (pixel centres at integers).

    fx = fy = (W / 2) / tan(hfov / 2); the principal point is the image centre ((W-1)/2, (H-1)/2).
    """
    c = cfg.camera
    f = (c.width_px / 2) / math.tan(math.radians(c.hfov_deg) / 2)
    return np.array([[f, 0.0, (c.width_px - 1) / 2], [0.0, f, (c.height_px - 1) / 2], [0, 0, 1.0]])


def vfov_deg(cfg: SceneConfig) -> float:
    """Vertical field of view of the pinhole (MuJoCo's ``fovy``)."""
    f = camera_matrix(cfg)[1, 1]
    return math.degrees(2 * math.atan((cfg.camera.height_px / 2) / f))


def project(K: np.ndarray, world_from_cam: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (n, 2) and depth (n,) along the optical axis of world ``points`` (n, 3)."""
    pc = transform(invert(world_from_cam), np.asarray(points, dtype=float))
    z = pc[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (pc[..., :2] / z[..., None]) * np.diag(K)[:2] + K[:2, 2]
    return uv, z


def in_view(cfg: SceneConfig, points: np.ndarray) -> np.ndarray:
    """Whether world ``points`` (n, 3) lie in front of the camera and inside its image (bool, n)."""
    uv, z = project(camera_matrix(cfg), world_from_camera(cfg), points)
    c = cfg.camera
    return ((z > 0) & (uv[..., 0] >= -0.5) & (uv[..., 0] <= c.width_px - 0.5)
            & (uv[..., 1] >= -0.5) & (uv[..., 1] <= c.height_px - 0.5))
