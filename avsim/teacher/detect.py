"""One scan: the background range image, the foreground, its clusters and a pedestrian box for each
(steps 1–4 of :mod:`avsim.teacher`), and the teacher's knobs."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

#: image (H, W, 3) uint8 RGB -> (in_view, person mask (H, W) bool), e.g. YOLOv4 + PSPNet
Detector = Callable[[np.ndarray], tuple[bool, np.ndarray]]
#: scan points (N, 4) float32 x, y, z (LIDAR frame, m), intensity -> (boxes (n, 7), scores (n,)), e.g.
#: OpenPCDet's PointRCNN trained on avsim's KITTI / OpenPCDet export
BoxDetector = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class TeacherParams:
    """The teacher's knobs (defaults tuned on simulated ``pedaware-lab`` sessions of seeds 1, 2 and 5;
    measured on others, see the tests and ``evaluate_teacher``).

    Lengths in metres, speeds in m/s.
    """

    percentile: float = 90.0          # background: this percentile of the valid ranges per pixel
    margin_m: float = 0.25            # foreground: at least this much nearer than the background
    cluster_radius_m: float = 0.2     # BEV link distance of the connected components
    min_points: int = 8               # smaller clusters are dropped
    min_top_m: float = 0.9            # a person's highest return is at least this far above the floor
    limb_top_m: float = 1.3           # lower clusters within limb_gate_m of a taller one are its limbs
    limb_gate_m: float = 0.6
    max_extent_m: float = 1.6         # a person's BEV extent is at most this
    width_m: float = 0.60             # size prior: box width across the heading (arms included;
                                      # the default population's mean, 0.49-0.70 per walker)
    length_stand_m: float = 0.30      # size prior: box length along the heading when standing ...
    length_per_speed_s: float = 0.38  # ... growing with the walking speed (the stride)
    length_max_m: float = 0.9
    head_margin_m: float = 0.02       # box top above the highest return (beam spacing on the skull)
    push: float = 0.6                 # centre = nearest visible depth + push · box half-depth along the ray
    track_gate_m: float = 1.0         # link detections of consecutive samples closer than this
    scan_gate_m: float = 0.4          # link detections of neighbouring scans closer than this
    moving_mps: float = 0.25          # slower: the heading is held from the track's moving times
    track_push_m: float = 0.1         # tracking: the centroid of the visible side pushed this far back
    smooth: int = 3                   # velocity: moving average over this many samples (1 = none)


# --- background and foreground ------------------------------------------------------------------------

def background_model(ranges: np.ndarray, percentile: float = 90.0) -> np.ndarray:
    """The empty room's range image.

    ranges : (n_scans, beams, columns) float, metres, Ouster range (0 = no return), from a static rig.
    Returns (beams, columns) float32: the ``percentile`` of each pixel's valid ranges (0 where a pixel
    never returned). A walker shortens a pixel's range in the few scans it covers it, so a high
    percentile is the wall / floor / rig behind (biased up by about 1.3 σ of the range noise).
    """
    r = np.asarray(ranges, dtype=np.float32)
    if r.ndim != 3 or len(r) == 0:
        raise ValueError(f"background_model: expected (n_scans, beams, columns) ranges, got {r.shape}")
    r = np.sort(np.where(r > 0, r, np.inf), axis=0)  # no-returns sort last
    n = np.sum(np.isfinite(r), axis=0)
    # linear interpolation between order statistics (numpy's default percentile) over the valid ones
    pos = np.clip(percentile / 100.0, 0.0, 1.0) * np.maximum(n - 1, 0)
    lo = np.floor(pos).astype(int)
    hi = np.minimum(lo + 1, np.maximum(n - 1, 0))
    a = np.take_along_axis(r, lo[None], axis=0)[0]
    b = np.take_along_axis(r, hi[None], axis=0)[0]
    with np.errstate(invalid="ignore"):  # inf - inf where a pixel never returned
        bg = a + (pos - lo) * np.where(hi > lo, b - a, 0.0)
    return np.where(n > 0, bg, 0.0).astype(np.float32)


def foreground(scan: np.ndarray, background: np.ndarray, margin_m: float = 0.25) -> np.ndarray:
    """(beams, columns) bool: returns at least ``margin_m`` nearer than the background (or where the
    background never returned). ``scan``: an organised scan (structured, with ``range``) or its ranges."""
    r = scan["range"] if scan.dtype.names else scan
    if r.shape != background.shape:
        raise ValueError(f"foreground: scan {r.shape} and background {background.shape} differ")
    return (r > 0) & ((background <= 0) | (r < background - margin_m))


def cluster_points(xy: np.ndarray, radius_m: float = 0.2, min_points: int = 8) -> np.ndarray:
    """Connected components of points closer than ``radius_m`` (single linkage).

    xy : (n, d) float, metres (the BEV x, y of foreground points). Returns (n,) int labels 0..k-1 by
    decreasing size, -1 for points in components smaller than ``min_points``.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    xy = np.asarray(xy, dtype=float)
    n = len(xy)
    if n == 0:
        return np.zeros(0, int)
    # link the occupied cells of a fine grid (a person's ~1000 returns fill ~100 cells of 5 cm): the
    # same components to within one cell size, without the millions of point pairs
    cell = radius_m / 4
    ij = np.floor(xy / cell).astype(np.int64)
    lo = ij.min(axis=0)
    dims = tuple(int(v) for v in ij.max(axis=0) - lo + 1)  # one integer per cell, in the cells' row order:
    code, inverse = np.unique(np.ravel_multi_index((ij - lo).T, dims), return_inverse=True)  # 20x np.unique(axis=0)
    inverse = inverse.reshape(-1)
    keys = np.stack(np.unravel_index(code, dims), axis=1) + lo
    centres = (keys + 0.5) * cell
    m = len(keys)
    pairs = cKDTree(centres).query_pairs(radius_m, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(m, m))
    _, comp_cell = connected_components(graph, directed=False)
    comp = comp_cell[inverse]
    counts = np.bincount(comp)
    order = np.argsort(-counts, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    labels = rank[comp]
    labels[counts[comp] < min_points] = -1
    return labels


# --- the box ------------------------------------------------------------------------------------------

def prior_length(speed_mps: float | None, p: TeacherParams = TeacherParams()) -> float:
    """Box length (m) along the heading for a walking speed (the stride opens the legs and arms)."""
    v = 0.0 if speed_mps is None or not np.isfinite(speed_mps) else float(speed_mps)
    return float(min(p.length_stand_m + p.length_per_speed_s * v, p.length_max_m))


def pca_heading(xy: np.ndarray, centre: np.ndarray) -> float:
    """Heading guess (rad) of a standing person: normal to the main axis of the visible BEV points (the
    shoulder line when seen from the front or back), the sign facing the sensor."""
    d = xy - xy.mean(axis=0)
    if len(d) < 3:
        return float(math.atan2(-centre[1], -centre[0]))
    _, vecs = np.linalg.eigh(d.T @ d)
    major = vecs[:, 1]
    normal = np.array([-major[1], major[0]])
    if normal @ centre > 0:
        normal = -normal
    return float(math.atan2(normal[1], normal[0]))


def fit_box(points: np.ndarray, floor_z: float, yaw: float | None = None, speed_mps: float | None = None,
            params: TeacherParams = TeacherParams()) -> np.ndarray:
    """The pedestrian box of one cluster.

    points : (n, 3) float, metres, LIDAR frame — the cluster's returns (one side of the body);
    floor_z : the floor's height in the LIDAR frame (−mount height for a level rig);
    yaw : heading (rad, LIDAR frame) when known (the track's walking direction), else a PCA guess;
    speed_mps : walking speed, for the length prior.
    Returns (7,) float: x, y, z, l, w, h, yaw — the box in the LIDAR frame (bottom on the floor).
    """
    p = params
    pts = np.asarray(points, dtype=float)
    xy = pts[:, :2]
    c0 = xy.mean(axis=0)
    theta = math.atan2(c0[1], c0[0])
    ray = np.array([math.cos(theta), math.sin(theta)])
    lat = np.array([-ray[1], ray[0]])
    if yaw is None:
        yaw = pca_heading(xy, c0)
    u = np.array([math.cos(yaw), math.sin(yaw)])
    v = np.array([-u[1], u[0]])
    ext_u = float(np.ptp(xy @ u)) if len(xy) > 1 else 0.0
    ext_v = float(np.ptp(xy @ v)) if len(xy) > 1 else 0.0
    length = max(prior_length(speed_mps, p), min(ext_u, p.length_max_m))
    width = max(p.width_m, min(ext_v, 1.0))
    # half-depth of the box along the viewing ray: its support function in that direction
    half_depth = 0.5 * (length * abs(u @ ray) + width * abs(v @ ray))
    depth = xy @ ray
    lateral = xy @ lat
    d_c = float(np.percentile(depth, 5)) + p.push * half_depth
    s_lo, s_hi = np.percentile(lateral, [2, 98])
    centre = d_c * ray + 0.5 * (s_lo + s_hi) * lat
    top = float(np.max(pts[:, 2])) + p.head_margin_m
    h = max(top - floor_z, 0.3)
    return np.array([centre[0], centre[1], floor_z + h / 2, length, width, h,
                     math.atan2(math.sin(yaw), math.cos(yaw))])


def points_in_box(points: np.ndarray, box: np.ndarray, margin_m: float = 0.0) -> np.ndarray:
    """(n,) bool: points (n, 3) inside the box (same frame), grown by ``margin_m`` on every side."""
    x, y, z, l, w, h, yaw = (float(b) for b in box)
    d = np.asarray(points, float) - (x, y, z)
    c, s = math.cos(yaw), math.sin(yaw)
    a = d[:, 0] * c + d[:, 1] * s
    b = -d[:, 0] * s + d[:, 1] * c
    return ((np.abs(a) <= l / 2 + margin_m) & (np.abs(b) <= w / 2 + margin_m)
            & (np.abs(d[:, 2]) <= h / 2 + margin_m))


# --- detections in one scan ---------------------------------------------------------------------------

@dataclass
class Cluster:
    """Foreground points of one candidate person in one scan (LIDAR frame, metres)."""

    points: np.ndarray      # (n, 3)
    t_offset_s: float       # mean firing time of its columns after the scan start
    score: float            # confidence 0..1 (more points, a person's height → higher)
    box: np.ndarray | None = None


def detect_clusters(scan: np.ndarray, background: np.ndarray, floor_z: float,
                    params: TeacherParams = TeacherParams(), period_s: float = 0.1) -> list[Cluster]:
    """Person-like foreground clusters of one organised scan (structured (beams, columns) array);
    ``period_s``: the scan period (1 / rate_hz), for the clusters' mean firing time across the seam."""
    p = params
    fg = foreground(scan, background, p.margin_m)
    s = scan[fg]
    if len(s) == 0:
        return []
    pts = np.stack([s["x"], s["y"], s["z"]], axis=1).astype(float)
    keep = pts[:, 2] > floor_z + 0.05  # floor returns are never a person
    pts, t_off = pts[keep], s["t_offset"][keep].astype(float)
    labels = cluster_points(pts[:, :2], p.cluster_radius_m, p.min_points)
    groups = [np.flatnonzero(labels == k) for k in range(labels.max() + 1 if len(labels) else 0)]
    tops = [float(pts[g, 2].max()) - floor_z for g in groups]
    # a limb seen apart from its body (a trailing leg, the far arm through a gap) is a low cluster right
    # next to a tall one: merge it into that body
    tall = [k for k, t in enumerate(tops) if t >= p.limb_top_m]
    if tall:
        from scipy.spatial import cKDTree

        trees = {k: cKDTree(pts[groups[k], :2]) for k in tall}
        for k, t in enumerate(tops):
            if t >= p.limb_top_m or len(groups[k]) == 0:
                continue
            gaps = {m: float(trees[m].query(pts[groups[k], :2])[0].min()) for m in tall}
            best = min(gaps, key=gaps.__getitem__)
            if gaps[best] < p.limb_gate_m:
                groups[best] = np.concatenate([groups[best], groups[k]])
                groups[k] = groups[k][:0]
    out = []
    for g in groups:
        if len(g) == 0:
            continue
        q = pts[g]
        top = float(q[:, 2].max()) - floor_z
        extent = float(np.hypot(*np.ptp(q[:, :2], axis=0)))
        if top < p.min_top_m or extent > p.max_extent_m:
            continue
        score = (1 - math.exp(-len(q) / 40.0)) * (1.0 if 1.2 <= top <= 2.3 else 0.5)
        # t_offset wraps at the scan seam (column 0 at +x): a circular mean over the scan period
        out.append(Cluster(q, _circular_mean(t_off[g], period_s), score))
    return out


def _circular_mean(t: np.ndarray, period: float | None = None) -> float:
    if len(t) == 0:
        return 0.0
    lo, hi = float(t.min()), float(t.max())
    if period is None or hi - lo < period / 2:
        return float(t.mean())
    a = 2 * np.pi * t / period
    m = math.atan2(np.sin(a).mean(), np.cos(a).mean()) % (2 * np.pi)
    return float(m * period / (2 * np.pi))
