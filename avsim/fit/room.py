"""The room and the LIDAR's place in it, from the LIDAR's own scans.

The empty room is the per-pixel median range over a session's scans (a walker covers a pixel in a few
scans only; the teacher's background model at the median, whose noise bias is zero where the teacher's
90th percentile is biased up by about 1.3 σ). Each pixel's direction comes from its returns, so nothing
but the recorded points is used: no beam table, no TF.

In the LIDAR frame the room's walls are four vertical planes turned by the LIDAR's yaw. The yaw is the
turn that makes the wall points' x and y histograms sharpest (a wall is a spike in the coordinate
across it), searched over [-45°, 45°): a LIDAR turned more than 45° from the room's x axis is read as
the nearest quarter turn. Each wall is the median coordinate of the points within 5 cm of its spike; the
floor and the ceiling are the median height of the points between the walls below and above the sensor,
when the beams reach them (in the AV-PedAware lab a ±22.5° LIDAR 1.4 m up sees neither).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from avsim.dataset import spread_over
from avsim.geometry import rot_z
from avsim.teacher import background_model

#: A histogram bin of the wall search (m) and the band around a wall's spike that belongs to it.
BIN_M = 0.01
WALL_BAND_M = 0.05
#: Points this far inside every wall belong to the floor or ceiling, not to a wall's foot or top.
INSIDE_M = 0.15
#: A floor or ceiling needs this many points, else it is reported as not seen.
MIN_PLANE_POINTS = 200
MIN_PLANE_SHARE = 0.5


@dataclass
class RoomFit:
    """The room in the LIDAR's world-aligned frame (origin at the LIDAR, x along the room's length)."""

    yaw_deg: float                  # the LIDAR's yaw in the room (room axes = R(yaw) · LIDAR axes)
    x_min_m: float
    x_max_m: float
    y_min_m: float
    y_max_m: float
    floor_m: float | None           # floor height below the LIDAR (positive), None: not seen
    ceiling_m: float | None         # ceiling height above the LIDAR, None: not seen
    wall_points: tuple[int, int, int, int]   # points on the x_min, x_max, y_min, y_max walls
    wall_rms_m: tuple[float, float, float, float]
    floor_points: int
    ceiling_points: int
    scans_used: int

    @property
    def length_x_m(self) -> float:
        return self.x_max_m - self.x_min_m

    @property
    def width_y_m(self) -> float:
        return self.y_max_m - self.y_min_m

    @property
    def centre_xy_m(self) -> tuple[float, float]:
        """The room's centre relative to the LIDAR, room axes."""
        return (self.x_max_m + self.x_min_m) / 2, (self.y_max_m + self.y_min_m) / 2

    @property
    def height_z_m(self) -> float | None:
        return None if self.floor_m is None or self.ceiling_m is None else self.floor_m + self.ceiling_m


def background_points(session, max_scans: int = 200) -> tuple[np.ndarray, int]:
    """(N, 3) LIDAR-frame points of the empty room and the number of scans they come from."""
    ids = np.asarray(session.scans.get("scan", []), int)
    if len(ids) == 0:
        raise ValueError("no LIDAR scans")
    pick = spread_over(ids, max_scans)
    scans = [session.scan(int(j)) for j in pick]
    ranges = np.stack([s["range"] for s in scans]).astype(np.float32)
    bg = background_model(ranges, percentile=50.0)
    # each pixel's unit direction: the mean of its returns' directions
    d = np.zeros((*bg.shape, 3))
    n = np.zeros(bg.shape)
    for s in scans:
        r = s["range"].astype(float)
        ok = r > 0
        xyz = np.stack([s["x"], s["y"], s["z"]], -1).astype(float)
        d[ok] += xyz[ok] / r[ok, None]
        n += ok
    ok = (bg > 0) & (n > 0)
    u = d[ok] / np.linalg.norm(d[ok], axis=1, keepdims=True)
    return u * bg[ok, None].astype(float), len(scans)


def _rotate(xy: np.ndarray, yaw: float) -> np.ndarray:
    return xy @ rot_z(yaw)[:2, :2].T


def _sharpness(xy: np.ndarray, yaw: float) -> float:
    r = _rotate(xy, yaw)
    total = 0.0
    for k in (0, 1):
        h = np.bincount(np.floor((r[:, k] - r[:, k].min()) / BIN_M).astype(int))
        total += float(np.sum(h.astype(float) ** 2))
    return total


def fit_yaw(xy: np.ndarray) -> float:
    """The turn (rad, [-π/4, π/4)) that lines the wall points up with the axes: coarse 0.5° grid, then 0.02°."""
    coarse = np.deg2rad(np.arange(-45.0, 45.0, 0.5))
    best = coarse[int(np.argmax([_sharpness(xy, a) for a in coarse]))]
    fine = best + np.deg2rad(np.arange(-0.6, 0.6 + 1e-9, 0.02))
    yaw = float(fine[int(np.argmax([_sharpness(xy, a) for a in fine]))])
    return (yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4


def _plane(v: np.ndarray, side: int, min_points: int = 20) -> tuple[float, int, float] | None:
    """(position, points, rms) of the plane on ``side`` (−1: low end, +1: high end) of coordinate ``v``:
    the densest 1 cm bin beyond 30 cm of the sensor on that side, refined to the median of the points
    around it; None when fewer than ``min_points`` lie there."""
    half = v[v * side > 0.3]
    if len(half) < min_points:
        return None
    lo = half.min()
    h = np.bincount(np.floor((half - lo) / BIN_M).astype(int))
    peak = lo + (int(np.argmax(h)) + 0.5) * BIN_M
    near = half[np.abs(half - peak) < WALL_BAND_M]
    if len(near) < min_points:
        return None
    pos = float(np.median(near))
    return pos, int(len(near)), float(np.sqrt(np.mean((near - pos) ** 2)))


def _between(room_xy: np.ndarray, walls: tuple[float, float, float, float]) -> np.ndarray:
    """Which room-axis points lie between the walls, at least :data:`INSIDE_M` from each."""
    x0, x1, y0, y1 = walls
    x, y = room_xy[:, 0], room_xy[:, 1]
    return (x > x0 + INSIDE_M) & (x < x1 - INSIDE_M) & (y > y0 + INSIDE_M) & (y < y1 - INSIDE_M)


def _level(pts: np.ndarray, yaw: float, walls: tuple[float, float, float, float], side: int
           ) -> tuple[float, int, float] | None:
    """The floor (``side`` −1) or ceiling (+1): the outermost 1 cm height spike of at least
    :data:`MIN_PLANE_POINTS` points between the walls that behaves like a plane across the room — of the
    rays that would meet a plane at that height between the walls, at least :data:`MIN_PLANE_SHARE`
    return there (a shelf's board or a cabinet's top holds only the few rays that meet it)."""
    rng = np.linalg.norm(pts, axis=1)
    u = pts / rng[:, None]
    z = pts[_between(_rotate(pts[:, :2], yaw), walls), 2]
    z = z[z * side > 0.3]
    if len(z) < MIN_PLANE_POINTS:
        return None
    lo = z.min()
    counts = np.bincount(np.floor((z - lo) / BIN_M).astype(int))
    order = np.flatnonzero(counts >= MIN_PLANE_POINTS // 4)
    for b in (order if side < 0 else order[::-1]):
        zc = lo + (b + 0.5) * BIN_M
        near = np.abs(z - zc) < WALL_BAND_M / 2
        if near.sum() < MIN_PLANE_POINTS:
            continue
        # the rays that would meet the plane z = zc between the walls, and how many of them do
        down = u[:, 2] * side > 1e-3
        hit = u[down] * (zc / u[down, 2])[:, None]
        reach = _between(_rotate(hit[:, :2], yaw), walls)
        if reach.sum() < MIN_PLANE_POINTS:
            continue
        share = float(np.mean(np.abs(pts[down][reach, 2] - zc) < WALL_BAND_M))
        if share >= MIN_PLANE_SHARE:
            on = z[near]
            pos = float(np.median(on))
            return pos, int(len(on)), float(np.sqrt(np.mean((on - pos) ** 2)))
    return None


def fit_room(points: np.ndarray, scans_used: int = 0) -> RoomFit:
    """The room's walls, floor and ceiling from empty-room points (N, 3), LIDAR frame."""
    pts = np.asarray(points, float)
    xy = pts[:, :2]
    yaw = fit_yaw(xy)
    r = _rotate(xy, yaw)
    walls = [_plane(r[:, 0], -1), _plane(r[:, 0], 1), _plane(r[:, 1], -1), _plane(r[:, 1], 1)]
    missing = [name for name, w in zip(("x_min", "x_max", "y_min", "y_max"), walls) if w is None]
    if missing:
        raise ValueError(f"the LIDAR sees no {', '.join(missing)} wall")
    found = [w for w in walls if w is not None]
    (x0, *_), (x1, *_), (y0, *_), (y1, *_) = found
    floor, ceiling = _level(pts, yaw, (x0, x1, y0, y1), -1), _level(pts, yaw, (x0, x1, y0, y1), 1)
    return RoomFit(float(np.rad2deg(yaw)), x0, x1, y0, y1, None if floor is None else -floor[0],
                   None if ceiling is None else ceiling[0], (found[0][1], found[1][1], found[2][1], found[3][1]),
                   (found[0][2], found[1][2], found[2][2], found[3][2]), 0 if floor is None else floor[1],
                   0 if ceiling is None else ceiling[1], scans_used)
