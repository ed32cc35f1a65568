"""Frames, rig poses and the camera model (pinhole K + Brown–Conrady lens), in numpy only.

World frame: metres, z up, origin on the floor below the rig centre, x forward (camera's optical axis
at zero yaw), y left. Camera frame: OpenCV (x right, y down, z forward). LIDAR frame: x forward, y left,
z up. Points are rows: ``(n, 3)``.

Pixels follow OpenCV: centres at integer coordinates, ``u`` right, ``v`` down. The lens acts on
normalised coordinates ``(x, y) = (X/Z, Y/Z)`` of the camera frame, as OpenCV's:
``x_d = x (1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y + p2 (r² + 2 x²)``,
``y_d = y (1 + k1 r² + k2 r⁴ + k3 r⁶) + p1 (r² + 2 y²) + 2 p2 x y``.
A world point is **in view** (:func:`in_image`; the label D of samples.csv, camera.csv and the teacher)
when it is at least :data:`MIN_DEPTH_M` in front of the camera, its distorted pixel lies inside the image
(within half a pixel of the border centres), and that pixel really shows it: undistorting the pixel gives
back its ray (a strong lens folds rays from far outside the field of view back into the image).
"""

from __future__ import annotations

import math

import numpy as np

from .config import CameraConfig, SceneConfig

MIN_DEPTH_M = 0.01  # a point nearer the camera plane than this is not in view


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


def to_frame(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``points`` (..., 3) given in the outer frame of 4×4 ``T`` (``T`` maps its frame → the outer frame),
    expressed in ``T``'s frame: :func:`transform` by :func:`invert` ``(T)``, without forming the inverse."""
    return (points - T[:3, 3]) @ T[:3, :3]


def invert(T: np.ndarray) -> np.ndarray:
    R, t = T[:3, :3], T[:3, 3]
    return pose(R.T, -R.T @ t)


def boxes_to_frame(T: np.ndarray, boxes) -> np.ndarray:
    """Boxes ``(..., 7)`` (see :func:`box_corners`) given in the outer frame of ``T`` → in ``T``'s frame
    (for example world → LIDAR with ``T`` = world_from_lidar): the centre by :func:`to_frame`, the size kept,
    the yaw that of the box's heading seen in ``T``'s frame, in (−π, π]. Exact for a ``T`` that turns
    about z; for a tilted one the yaw is the heading's projection on ``T``'s x-y plane."""
    b, T = np.asarray(boxes, float), np.asarray(T, float)
    head = np.stack([np.cos(b[..., 6]), np.sin(b[..., 6]), np.zeros_like(b[..., 6])], axis=-1) @ T[:3, :3]
    return np.concatenate([to_frame(T, b[..., :3]), b[..., 3:6],
                           np.arctan2(head[..., 1], head[..., 0])[..., None]], axis=-1)


def quat_from_matrix(R: np.ndarray) -> tuple[float, float, float, float]:
    """Rotation matrix (3, 3) → unit quaternion (x, y, z, w) with w ≥ 0 (ROS's order; MuJoCo's is w first)."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(np.asarray(R, float)).as_quat(canonical=True)
    return float(q[0]), float(q[1]), float(q[2]), float(q[3])


def matrix_from_quat(x: float, y: float, z: float, w: float) -> np.ndarray:
    """Quaternion (x, y, z, w) → rotation matrix (3, 3), normalised first; a zero or non-finite one is a
    ValueError saying so."""
    from scipy.spatial.transform import Rotation

    q = np.array([x, y, z, w], float)
    if not np.all(np.isfinite(q)) or not np.any(q):
        raise ValueError("zero quaternion" if np.all(np.isfinite(q)) else "non-finite quaternion")
    return Rotation.from_quat(q).as_matrix()


#: A box's corners in OpenPCDet's order (``boxes_to_corners_3d``) in box units: the bottom face 0–3 (+x+y,
#: +x−y, −x−y, −x+y in the box's own axes, clockwise seen from above), then the top face 4–7, corner k + 4
#: above k.
CORNER_SIGNS = np.array([[1, 1, -1], [1, -1, -1], [-1, -1, -1], [-1, 1, -1],
                         [1, 1, 1], [1, -1, 1], [-1, -1, 1], [-1, 1, 1]], float) / 2
#: The 12 edges of a box as pairs of :func:`box_corners` indices: bottom face, top face, uprights.
BOX_EDGES = np.array([(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4),
                      (0, 4), (1, 5), (2, 6), (3, 7)])


def box_corners(boxes) -> np.ndarray:
    """Corners of boxes ``(..., 7)`` — centre x, y, z, size l, w, h (along the box's x, y, z), yaw about
    z — in the boxes' frame: ``(..., 8, 3)``, in the order of :data:`CORNER_SIGNS` (OpenPCDet's)."""
    return box_points(boxes, CORNER_SIGNS)


def box_points(boxes, unit: np.ndarray) -> np.ndarray:
    """Points given in box units (``unit`` (K, 3), the box spanning −0.5 … 0.5 on each axis) placed in
    each of boxes ``(..., 7)`` (see :func:`box_corners`): ``(..., K, 3)`` in the boxes' frame."""
    b = np.asarray(boxes, float)
    local = np.asarray(unit, float) * b[..., None, 3:6]
    c, s = np.cos(b[..., 6:7]), np.sin(b[..., 6:7])
    return np.stack([b[..., 0:1] + c * local[..., 0] - s * local[..., 1],
                     b[..., 1:2] + s * local[..., 0] + c * local[..., 1],
                     b[..., 2:3] + local[..., 2]], axis=-1)


def clip_box_near(corners_cam: np.ndarray, near_m: float) -> tuple[np.ndarray, np.ndarray]:
    """A box clipped by the camera's near plane: its camera-frame corners ``(..., 8, 3)`` →
    (points ``(..., 20, 3)``, valid ``(..., 20)`` bool): the 8 corners, valid at least ``near_m`` in front,
    then the 12 :data:`BOX_EDGES`' crossings of the plane z = ``near_m``, valid where the edge crosses it.
    The valid points span the part of the box in front of the plane (their hull is its image region)."""
    pc = np.asarray(corners_cam, float)
    a, b = pc[..., BOX_EDGES[:, 0], :], pc[..., BOX_EDGES[:, 1], :]
    za, zb = a[..., 2], b[..., 2]
    crosses = (za - near_m) * (zb - near_m) < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        f = np.where(crosses, (near_m - za) / (zb - za), 0.0)
    cross = a + f[..., None] * (b - a)
    return np.concatenate([pc, cross], axis=-2), np.concatenate([pc[..., 2] >= near_m, crosses], axis=-1)


def mic_positions(cfg: SceneConfig) -> np.ndarray:
    """(M, 3) float, metres, world frame: row i is mic i (channel i of audio.wav), by ``mics.layout``:

    * ``cross`` / ``circle``: on a circle of ``radius_m`` about the rig axis, mic i at azimuth
      ``yaw + i · 360° / M`` (the cross: M = 4, +90° steps); with ``centre_mic`` mic 0 sits at the centre
      and mics 1 … M-1 are the ring, mic 1 at azimuth ``yaw``;
    * ``line``: ``spacing_m`` apart along azimuth ``yaw``, centred on the rig axis, mic 0 at the negative end;
    * ``positions``: ``positions_m`` (offsets from the array centre) turned by ``yaw`` about the rig axis.

    Every layout's centre is on the rig axis at ``height_m``.
    """
    m = cfg.mics
    yaw = np.deg2rad(m.yaw_deg)
    if m.layout == "positions":
        local = np.asarray(m.positions_m, float).reshape(-1, 3)
        xy = local[:, :2] @ rot_z(float(yaw))[:2, :2].T
        return np.column_stack([xy, m.height_m + local[:, 2]])
    if m.layout == "line":
        s = (np.arange(m.count) - (m.count - 1) / 2) * m.spacing_m
        return np.stack([s * np.cos(yaw), s * np.sin(yaw), np.full(m.count, m.height_m)], axis=1)
    ring = 4 if m.layout == "cross" else m.count - int(m.centre_mic)
    az = yaw + np.arange(ring) * (2 * np.pi / ring)
    out = np.stack([m.radius_m * np.cos(az), m.radius_m * np.sin(az), np.full(ring, m.height_m)], axis=1)
    if m.layout == "circle" and m.centre_mic:
        out = np.vstack([[0.0, 0.0, m.height_m], out])
    return out


def mic_reach_m(cfg: SceneConfig) -> float:
    """The largest horizontal distance of a mic from the rig axis (the array's footprint radius):
    ``radius_m`` for a cross or circle, exactly."""
    m = cfg.mics
    if m.layout in ("cross", "circle"):
        return float(m.radius_m)
    return float(np.max(np.hypot(*mic_positions(cfg)[:, :2].T)))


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
    """(n,) bool: world ``points`` (n, 3) in view of the scene's camera, lens included (:func:`in_image`)."""
    c = cfg.camera
    return in_image(camera_matrix(cfg), world_from_camera(cfg), distortion_coeffs(c), c.width_px, c.height_px,
                    points)


# --- the lens ------------------------------------------------------------------------------------------

def distortion_coeffs(cam: CameraConfig) -> np.ndarray:
    """(5,) float: OpenCV order k1, k2, p1, p2, k3."""
    return np.array([cam.k1, cam.k2, cam.p1, cam.p2, cam.k3], dtype=float)


def has_distortion(dist: np.ndarray) -> bool:
    return bool(np.any(np.asarray(dist) != 0.0))


def distort(xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Distort normalised coordinates ``xy`` (..., 2) → (..., 2)."""
    k1, k2, p1, p2, k3 = dist
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([xd, yd], axis=-1)


def undistort(xy_d: np.ndarray, dist: np.ndarray, iterations: int = 20) -> np.ndarray:
    """Invert :func:`distort` by fixed-point iteration (OpenCV's ``undistortPoints`` scheme)."""
    k1, k2, p1, p2, k3 = dist
    xy = np.array(xy_d, dtype=float, copy=True)
    for _ in range(iterations):
        x, y = xy[..., 0], xy[..., 1]
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        xy = np.stack([(xy_d[..., 0] - dx) / radial, (xy_d[..., 1] - dy) / radial], axis=-1)
    return xy


def pixel_rays(K: np.ndarray, u: np.ndarray, v: np.ndarray, dist: np.ndarray) -> np.ndarray | None:
    """Undistorted normalised coordinates (..., 2) of pixels ``u``, ``v`` of the distorted image, or None
    where the lens cannot be inverted there (rays fold over: the iteration diverges or does not come
    back to the pixel within 1e-3)."""
    xy_d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]], axis=-1)
    with np.errstate(all="ignore"):
        xy = undistort(xy_d, dist)
        if not np.all(np.isfinite(xy)) or np.abs(distort(xy, dist) - xy_d).max() > 1e-3:
            return None
    return xy


def project_distorted(K: np.ndarray, world_from_cam: np.ndarray, dist: np.ndarray,
                      points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (n, 2) of the *distorted* image and depth (n,) along the optical axis, for world
    ``points`` (n, 3). With zero distortion this equals :func:`project`."""
    R, t = world_from_cam[:3, :3], world_from_cam[:3, 3]
    pc = (np.asarray(points, float) - t) @ R
    z = pc[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = pc[..., :2] / z[..., None]
    if has_distortion(dist):
        xy = distort(xy, dist)
    return xy * np.diag(K)[:2] + K[:2, 2], z


def in_image(K: np.ndarray, world_from_cam: np.ndarray, dist: np.ndarray, width: int, height: int,
             points: np.ndarray) -> np.ndarray:
    """(n,) bool: world ``points`` (n, 3) in view of the camera, lens included (the rule in the module
    docstring)."""
    pc = (np.asarray(points, float) - world_from_cam[:3, 3]) @ world_from_cam[:3, :3]
    z = pc[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = pc[..., :2] / z[..., None]
        xy_d = distort(xy, dist) if has_distortion(dist) else xy
        uv = xy_d * np.diag(K)[:2] + K[:2, 2]
        ok = ((z > MIN_DEPTH_M) & (uv[..., 0] >= -0.5) & (uv[..., 0] <= width - 0.5)
              & (uv[..., 1] >= -0.5) & (uv[..., 1] <= height - 0.5))
    if has_distortion(dist) and ok.any():
        back = undistort(xy_d[ok], dist)
        ok[np.flatnonzero(ok)] = np.max(np.abs(back - xy[ok]), axis=-1) < 1e-3
    return ok
