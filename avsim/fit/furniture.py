"""Static furniture from the LIDAR's empty room: what stands between the walls, as occluder boxes.

The empty room's points (:func:`avsim.fit.room.background_points`, the per-pixel median over the scans)
are turned into the room's axes; those at least :data:`WALL_CLEAR_M` inside every wall, above the floor
and below the ceiling, and :data:`RIG_CLEAR_M` away from the rig's axis belong to something standing in the
room. They are binned on a :data:`CELL_M` floor grid; the grid's 8-connected groups of cells (bridged
across one empty cell) with at least :data:`MIN_POINTS` points are one object each. An object's footprint
is the smallest rectangle around its points (over the convex hull's edge directions), at least
:data:`MIN_SIDE_M` a side; its height is the top of its points.

A LIDAR sees only the faces that look at it and, from a 45° vertical field of view, only a band of
heights at each distance (at 1 m from a sensor 1.4 m up: 1.0-1.8 m). So a footprint is the visible
faces' (a box seen face-on is a thin slab), and a height is *at least* the highest point: where the
points reach the top of the beams' band, ``top_seen`` is False. Each object is written as a ``box`` from
the floor up, which is what the rig can tell apart: a table's legs or a shelf's open front are not.
"""

from __future__ import annotations

import math

import numpy as np

WALL_CLEAR_M = 0.12
RIG_CLEAR_M = 0.35
FLOOR_CLEAR_M = 0.05
CELL_M = 0.05
MIN_POINTS = 25
MIN_SIDE_M = 0.05
#: A height this close to the upper beam's reach there is the band's edge, not the object's top.
TOP_MARGIN_M = 0.05
#: Objects of two sessions closer than this (centre to centre) are the same piece of furniture.
SAME_M = 0.3


def _rect(xy: np.ndarray) -> tuple[float, float, float, float, float]:
    """(cx, cy, yaw_deg, length, width) of the smallest rectangle around ``xy`` (length >= width)."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        hull = xy[ConvexHull(xy).vertices]
        edges = np.diff(np.vstack([hull, hull[:1]]), axis=0)
        angles = np.unique(np.mod(np.arctan2(edges[:, 1], edges[:, 0]), np.pi / 2))
    except (QhullError, ValueError):  # collinear points: a face seen edge-on
        d = xy - xy.mean(0)
        angles = np.array([math.atan2(*np.linalg.svd(d, full_matrices=False)[2][0][::-1])])

    def along(a: float) -> tuple[np.ndarray, np.ndarray]:
        c, s = math.cos(a), math.sin(a)
        return xy @ np.array([c, s]), xy @ np.array([-s, c])

    a = float(min(angles, key=lambda a: float(np.prod([np.ptp(w) + 1e-6 for w in along(a)]))))
    u, v = along(a)
    cu, cv = (u.max() + u.min()) / 2, (v.max() + v.min()) / 2
    c, s = math.cos(a), math.sin(a)
    lu, lv = max(np.ptp(u), MIN_SIDE_M), max(np.ptp(v), MIN_SIDE_M)
    yaw = math.degrees(a)
    if lv > lu:
        lu, lv, yaw = lv, lu, yaw + 90.0
    yaw = (yaw + 90.0) % 180.0 - 90.0
    return float(cu * c - cv * s), float(cu * s + cv * c), yaw, float(lu), float(lv)


def find_furniture(points: np.ndarray, room, floor_below_m: float, vfov_up_deg: float) -> list[dict]:
    """Objects standing in the room: {x_m, y_m (room axes, from the LIDAR), yaw_deg, length_m, width_m,
    height_m (above the floor), top_seen, points}. ``points``: empty-room points, LIDAR frame; ``room``: its
    :class:`avsim.fit.room.RoomFit`; ``floor_below_m``: the floor's depth below the LIDAR;
    ``vfov_up_deg``: the highest beam's elevation."""
    from scipy import ndimage

    from .room import _rotate

    pts = np.asarray(points, float)
    xy = _rotate(pts[:, :2], math.radians(room.yaw_deg))
    z = pts[:, 2] + floor_below_m
    top = (room.ceiling_m + floor_below_m - WALL_CLEAR_M) if room.ceiling_m is not None else np.inf
    keep = ((xy[:, 0] > room.x_min_m + WALL_CLEAR_M) & (xy[:, 0] < room.x_max_m - WALL_CLEAR_M)
            & (xy[:, 1] > room.y_min_m + WALL_CLEAR_M) & (xy[:, 1] < room.y_max_m - WALL_CLEAR_M)
            & (z > FLOOR_CLEAR_M) & (z < top) & (np.linalg.norm(xy, axis=1) > RIG_CLEAR_M))
    xy, z = xy[keep], z[keep]
    if len(xy) < MIN_POINTS:
        return []
    lo = xy.min(0)
    ij = np.floor((xy - lo) / CELL_M).astype(int)
    grid = np.zeros(ij.max(0) + 1, bool)
    grid[ij[:, 0], ij[:, 1]] = True
    labels, _ = ndimage.label(ndimage.binary_dilation(grid), structure=np.ones((3, 3)))
    lab = labels[ij[:, 0], ij[:, 1]]
    out = []
    for k in np.unique(lab):
        sel = lab == k
        if sel.sum() < MIN_POINTS:
            continue
        cx, cy, yaw, length, width = _rect(xy[sel])
        h = float(np.max(z[sel]))
        dist = float(np.min(np.linalg.norm(xy[sel], axis=1)))
        reach = floor_below_m + dist * math.tan(math.radians(vfov_up_deg))
        out.append({"x_m": cx, "y_m": cy, "yaw_deg": yaw, "length_m": length, "width_m": width, "height_m": h,
                    "top_seen": bool(h < reach - TOP_MARGIN_M), "points": int(sel.sum())})
    return out


def same_furniture(per_session: list[list[dict]]) -> list[dict]:
    """The objects found in at least half the sessions (matched within :data:`SAME_M`), each the median of
    its sightings, with ``sessions``: in how many."""
    groups: list[list[dict]] = []
    for found in per_session:
        for obj in found:
            g = next((g for g in groups if math.dist((g[0]["x_m"], g[0]["y_m"]), (obj["x_m"], obj["y_m"])) < SAME_M),
                     None)
            if g is None:
                g = []
                groups.append(g)
            g.append(obj)
    out = []
    for g in groups:
        if 2 * len(g) < len(per_session):
            continue
        med = {k: float(np.median([o[k] for o in g])) for k in ("x_m", "y_m", "length_m", "width_m", "height_m")}
        ref = g[0]["yaw_deg"]  # yaws mod 180 around the first sighting's
        med["yaw_deg"] = float(np.median([(o["yaw_deg"] - ref + 90) % 180 - 90 + ref for o in g]))
        out.append({**med, "top_seen": any(o["top_seen"] for o in g), "sessions": len(g)})
    return out


def combine_furniture(fit, sessions: list[dict], tf: dict) -> None:
    """``occluders.placed``: the objects the LIDAR's empty room shows in at least half the sessions
    (:mod:`avsim.fit.furniture`), as boxes from the floor up, in the world frame (the room's axes, the TF's
    LIDAR place); ``count = 0``, so that no furniture is drawn besides."""
    seen = [s["furniture"] for s in sessions if "furniture" in s]
    if not seen:
        return
    found = same_furniture(seen)
    lx, ly = tf.get("lidar_xy_m", [0.0, 0.0])
    placed = [{"kind": "box", "x_m": round(o["x_m"] + lx, 3), "y_m": round(o["y_m"] + ly, 3),
               "yaw_deg": round(o["yaw_deg"], 1), "length_m": round(o["length_m"], 3),
               "width_m": round(o["width_m"], 3), "height_m": round(o["height_m"], 3)} for o in found]
    moved = sum(len(f) for f in seen) - sum(o["sessions"] for o in found)
    text = (f"the LIDAR's empty room: {len(placed)} object(s) standing between the walls in at least half of "
            f"{len(seen)} session(s), each a box over its visible faces (a face seen head-on is a thin slab)")
    low = [i for i, o in enumerate(found) if not o["top_seen"]]
    if low:
        text += f"; object(s) {', '.join(map(str, low))} reach the top of the beams: at least that tall"
    fit.put("occluders", "count", 0, "no furniture is drawn besides the placed")
    _fit_walkers_around(fit, placed)
    fit.put("occluders", "placed", placed, text)
    if moved:
        fit.missing.append(f"occluders: {moved} sighting(s) of objects in fewer than half the sessions (moved "
                           "between sessions, or a person standing still) are not placed")


#: Where the recorded furniture leaves the walkers less room than the simulator's rules want, the twin's walkers
#: may pass it this close (the rules' smallest values), before an object is left out.
RELAXED = {"occluders.walker_clearance_m": 0.2, "occluders.passage_m": 0.1}


def _fit_walkers_around(fit, placed: list[dict]) -> None:
    """Make ``placed`` a valid part of the twin (:func:`avsim.config.checks.check_occluders`): where an object
    blocks the walkers under the base's clearances, relax them to :data:`RELAXED`; an object that still
    cannot stand is left out of ``placed`` (in place), with a note."""
    import re

    from avsim.config import ConfigError

    from .fitted import twin_config

    relaxed = False
    while placed:
        try:
            twin_config(fit, {"occluders.placed": placed, "occluders.count": 0})
            return
        except ConfigError as exc:
            m = re.match(r"occluders\.placed\[(\d+)\]", str(exc))
            if m is None:
                raise
            if not relaxed:
                relaxed = True
                for key, v in RELAXED.items():
                    sec, field = key.split(".")
                    fit.put(sec, field, v, f"relaxed so that the recorded furniture can stand ({exc})")
                continue
            obj = placed.pop(int(m.group(1)))
            fit.missing.append(f"occluders: the object at ({obj['x_m']:.2f}, {obj['y_m']:.2f}) m is left out: {exc}")
