"""A geometric LIDAR teacher for recordings from a static rig: every label the student needs, no annotation.

The rig does not move, so the empty room is a fixed range image. From a session's scans:

1. :func:`background_model` — a high percentile of the range per (ring, column) over many scans (a
   walker covers any one pixel only in a small share of them);
2. :func:`foreground` — returns clearly nearer than the background;
3. :func:`cluster_points` — connected components of the foreground points in bird's eye view
   (scipy ``cKDTree`` pairs + ``csgraph.connected_components``);
4. :func:`fit_box` — the pedestrian's 7-value box ``(x, y, z, l, w, h, yaw)`` in the LIDAR frame. The LIDAR
   sees one side of a person only, so the box comes from a size prior (l from the walking speed, w fixed)
   or the observed extents where larger, its centre pushed away from the sensor by a share of the box's
   half-depth along the ray, its bottom on the floor (the calibration), its top at the highest return;
   its yaw is the walking direction (from the neighbouring scans when the recording has them, else from a
   track over the session's samples; held through pauses) and the box is moved along that velocity from
   the points' firing time to the sample's centre time;
5. the in-view label D (:func:`box_in_view`: the box centre projects into the image, as the exact label)
   and a coarse person mask S (:func:`person_mask`: the projected box silhouette, kept where the image
   columns hold projected foreground points, from the highest such point down to the box's floor edge).

:func:`label_dataset` writes ``teacher.csv`` and ``teacher_masks/`` into every session of a dataset (an
image ``detector`` — e.g. YOLOv4 + PSPNet with the user's weights — may supply D and S instead) and
refreshes ``dataset.json``'s checksums (:func:`refresh_checksums`); a ``box_detector`` (e.g. OpenPCDet's
PointRCNN trained on the KITTI export) may supply the boxes instead; :func:`evaluate_teacher` measures
the labels against the exact simulated ones (AP at 3D IoU, Dx/Dy, mask IoU, D accuracy) with
``avsim.train.metrics``.

Frames: LIDAR (x forward, y left, z up, metres), world and OpenCV camera as in ``DATASET.md``.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .config import ConfigError
from .geometry import box_corners, clip_box_near, in_image, project_distorted, transform
from .samples import BOX_COLUMNS

#: Columns of ``teacher.csv`` (one row per detection per sample; a sample without one gets det = -1).
TEACHER_COLUMNS = ("sample", "det", "scan", "frame", "t_center_s", *BOX_COLUMNS, "score", "points", "in_fov",
                   "mask_file")
TEACHER_FORMATS = {"t_center_s": "%.4f", "score": "%.4f"}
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
    keys, inverse = np.unique(np.floor(xy / cell).astype(np.int64), axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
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
            best = min(gaps, key=gaps.get)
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


# --- camera labels -----------------------------------------------------------------------------------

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
    cam = (world - calib.world_from_camera[:3, 3]) @ calib.world_from_camera[:3, :3]
    pts, valid = clip_box_near(cam, near_m)
    verts = pts[valid]
    mask = np.zeros((calib.height, calib.width), bool)
    if len(verts) < 3:
        return mask
    world_v = verts @ calib.world_from_camera[:3, :3].T + calib.world_from_camera[:3, 3]
    lidar_v = (world_v - calib.world_from_lidar[:3, 3]) @ calib.world_from_lidar[:3, :3]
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


# --- a session ---------------------------------------------------------------------------------------

def _session_background(session, params: TeacherParams, max_scans: int = 400) -> np.ndarray:
    scans = session.scans
    ids = np.asarray(scans.get("scan", []), int)
    if len(ids) == 0:
        raise ConfigError(f"{session.dir}: lidar.csv lists no scans; the teacher needs the LIDAR")
    pick = ids[np.unique(np.linspace(0, len(ids) - 1, min(max_scans, len(ids))).round().astype(int))]
    ranges = np.stack([session.scan(int(j))["range"] for j in pick])
    return background_model(ranges, params.percentile)


def _provisional_centre(points: np.ndarray, p: TeacherParams) -> np.ndarray:
    """BEV centre guess (for tracking): the points' centroid pushed a torso's half depth away."""
    c = points[:, :2].mean(axis=0)
    return c + p.track_push_m * c / max(float(np.linalg.norm(c)), 1e-6)


def link_tracks(centres: list[np.ndarray], times: np.ndarray, gate_m: float) -> list[np.ndarray]:
    """Greedy nearest-neighbour track ids per detection, sample after sample."""
    ids, next_id, prev = [], 0, np.zeros((0, 2))
    prev_ids = np.zeros(0, int)
    prev_t = -np.inf
    for t, c in zip(times, centres):
        cur = np.full(len(c), -1)
        if len(c) and len(prev) and t - prev_t < 1.5:
            d = np.linalg.norm(c[:, None, :] - prev[None, :, :], axis=2)
            for _ in range(min(d.shape)):
                i, j = np.unravel_index(np.argmin(d), d.shape)
                if d[i, j] > gate_m * max(1.0, (t - prev_t) / 0.4):
                    break
                cur[i] = prev_ids[j]
                d[i, :] = np.inf
                d[:, j] = np.inf
        for i in range(len(c)):
            if cur[i] < 0:
                cur[i] = next_id
                next_id += 1
        ids.append(cur)
        if len(c):
            prev, prev_ids, prev_t = c, cur, t
    return ids


def label_session(session, detector: Detector | None = None, params: TeacherParams = TeacherParams(),
                  progress: Callable[[int, int], None] | None = None,
                  box_detector: BoxDetector | None = None) -> tuple[dict, dict[int, np.ndarray]]:
    """Teacher labels of one session (an ``avsim.dataset.Session``); see :func:`label_dataset`.

    Returns (columns of teacher.csv, {sample: (H, W) uint8 mask}); the mask holds det + 1 per pixel of
    each detection's S (or 1 = person, from ``detector``).
    """
    p = params
    S = session.samples
    if not S or "scan" not in S:
        raise ConfigError(f"{session.dir}: samples.csv (with a scan column) is needed to label a session")
    calib = Calibration.from_meta(session.meta)
    floor_z = calib.floor_z
    rate = float(session.meta["lidar"].get("rate_hz", 10.0))
    columns = int(session.meta["lidar"].get("columns", 1024))
    scan_t0 = dict(zip(np.asarray(session.scans.get("scan", []), int),
                       np.asarray(session.scans.get("t_s", []), float)))
    background = _session_background(session, p)
    sample_ids, first = np.unique(np.asarray(S["sample"], int), return_index=True)
    t_c = np.asarray(S["t_center_s"], float)[first]
    scan_of = np.asarray(S["scan"], int)[first]
    frame_of = np.asarray(S.get("frame", np.full(len(S["sample"]), -1)), int)[first]
    cache: dict[int, list[Cluster]] = {}

    def clusters_of(j: int) -> list[Cluster]:
        if j not in cache:
            cache[j] = detect_clusters(session.scan(int(j)), background, floor_z, p, period_s=1.0 / rate) \
                if j in scan_t0 else []
        return cache[j]

    def centres_times(j: int) -> tuple[np.ndarray, np.ndarray]:
        cl = clusters_of(j)
        return (np.array([_provisional_centre(c.points, p) for c in cl]).reshape(-1, 2),
                np.array([scan_t0.get(j, j / rate) + c.t_offset_s for c in cl]))

    per_sample: list[list[Cluster]] = []
    prov, pt_time, v_near = [], [], []
    for k, j in enumerate(scan_of):
        j = int(j)
        cl = clusters_of(j) if j >= 0 else []
        per_sample.append(cl)
        c, t = centres_times(j) if j >= 0 else (np.zeros((0, 2)), np.zeros(0))
        prov.append(c)
        pt_time.append(t)
        # velocity from the neighbouring scans when the recording has them (a real rig's 10 Hz stream)
        vn = np.full((len(cl), 2), np.nan)
        if len(cl) and (j - 1 in scan_t0 or j + 1 in scan_t0):
            ends = []
            for jj in (j - 1, j + 1):
                cc, tt = centres_times(jj) if jj in scan_t0 else (np.zeros((0, 2)), np.zeros(0))
                ends.append((cc, tt))
            for i in range(len(cl)):
                got = []
                for cc, tt in ends:
                    if len(cc):
                        d = np.linalg.norm(cc - c[i], axis=1)
                        n = int(np.argmin(d))
                        if d[n] < p.scan_gate_m:
                            got.append((cc[n], tt[n]))
                            continue
                    got.append((c[i], t[i]))
                (a, ta), (b, tb) = got
                if tb - ta > 1e-3:
                    vn[i] = (b - a) / (tb - ta)
        v_near.append(vn)
        if progress:
            progress(k + 1, 2 * len(scan_of))
    # sample-to-sample tracks: the velocity where the neighbouring scans are missing, and the heading
    # held through pauses
    tracks = link_tracks(prov, t_c, p.track_gate_m)
    vel = [np.full((len(c), 2), np.nan) for c in prov]
    for tid in np.unique(np.concatenate(tracks)) if tracks and len(np.concatenate(tracks)) else []:
        idx = [(k, int(np.flatnonzero(tr == tid)[0])) for k, tr in enumerate(tracks) if np.any(tr == tid)]
        vn = np.array([v_near[k][i] for k, i in idx])
        if len(idx) >= 2:
            tt = np.array([pt_time[k][i] for k, i in idx])
            cc = np.array([prov[k][i] for k, i in idx])
            v = np.stack([np.gradient(cc[:, 0], tt), np.gradient(cc[:, 1], tt)], axis=1)
            if p.smooth > 1 and len(v) >= p.smooth:
                h = p.smooth // 2
                v = np.stack([np.convolve(np.pad(v[:, a], h, mode="edge"), np.ones(2 * h + 1) / (2 * h + 1),
                                          "valid") for a in range(2)], axis=1)
            v = np.where(np.isfinite(vn), vn, v)
        else:
            v = vn
        speed = np.linalg.norm(v, axis=1)
        heading = np.arctan2(v[:, 1], v[:, 0])
        moving = speed >= p.moving_mps
        if moving.any():  # hold the heading of the nearest moving time while standing
            mi = np.flatnonzero(moving)
            near = mi[np.abs(np.arange(len(v))[:, None] - mi[None, :]).argmin(axis=1)]
            heading = np.where(moving, heading, heading[near])
        else:
            heading[:] = np.nan
        for n, (k, i) in enumerate(idx):
            vel[k][i] = (speed[n] * math.cos(heading[n]), speed[n] * math.sin(heading[n])) \
                if np.isfinite(heading[n]) else (np.nan, np.nan)
    cols: dict[str, list] = {c: [] for c in TEACHER_COLUMNS}
    masks: dict[int, np.ndarray] = {}
    for k, cl in enumerate(per_sample):
        sid = int(sample_ids[k])
        image_d, image_s = None, None
        if detector is not None and frame_of[k] >= 0:
            image_d, image_s = detector(session.image(int(frame_of[k])))
            image_s = np.asarray(image_s, bool)
        mask = np.zeros((calib.height, calib.width), np.uint8)
        items = []  # (box, score, n points, points at the box's time)
        if box_detector is not None:
            j = int(scan_of[k])
            if j >= 0 and j in scan_t0:
                scan = session.scan(j)
                flat = scan.reshape(-1)
                flat = flat[flat["range"] > 0]
                boxes, scores = box_detector(np.stack([flat["x"], flat["y"], flat["z"], flat["intensity"]],
                                                      axis=1).astype(np.float32))
                fg = scan[foreground(scan, background, p.margin_m)]
                fg_pts = np.stack([fg["x"], fg["y"], fg["z"]], axis=1).astype(float)
                boxes = np.asarray(boxes, float).reshape(-1, 7)
                scores = np.asarray(scores, float).ravel()
                if len(scores) != len(boxes):
                    raise ValueError(f"box_detector: {len(boxes)} boxes but {len(scores)} scores")
                for box, score in zip(boxes, scores, strict=True):
                    inside = points_in_box(fg_pts, box, margin_m=0.1)
                    items.append((box, float(score), int(inside.sum()), fg_pts[inside]))
        else:
            for i, c in enumerate(cl):
                vx, vy = vel[k][i]
                speed = math.hypot(vx, vy) if np.isfinite(vx) else None
                yaw = math.atan2(vy, vx) if np.isfinite(vx) else None
                box = fit_box(c.points, floor_z, yaw, speed, p)
                pts = c.points
                if np.isfinite(vx):  # the points were fired before / after the sample's centre time
                    dt = t_c[k] - pt_time[k][i]
                    box[0] += vx * dt
                    box[1] += vy * dt
                    pts = pts + np.array([vx * dt, vy * dt, 0.0])
                c.box = box
                items.append((box, c.score, len(c.points), pts))
        rows = []
        for i, (box, score, npts, pts) in enumerate(items):
            if image_d is None:
                d = box_in_view(box, calib)
                m = person_mask(box, pts, calib, columns)
                mask[m & (mask == 0)] = i + 1
            else:
                d = bool(image_d)
            rows.append((i, box, score, npts, d))
        if image_s is not None:
            if image_s.shape != mask.shape:
                raise ValueError(f"detector: mask shape {image_s.shape}, expected {mask.shape}")
            mask = image_s.astype(np.uint8)
        if not rows:
            rows.append((-1, np.full(7, np.nan), 0.0, 0, bool(image_d) if image_d is not None else False))
        masks[sid] = mask
        for i, box, score, npts, d in rows:
            for name, val in (("sample", sid), ("det", i), ("scan", int(scan_of[k])),
                              ("frame", int(frame_of[k])),
                              ("t_center_s", float(t_c[k])), ("score", float(score)), ("points", npts),
                              ("in_fov", int(d)), ("mask_file", f"teacher_masks/{sid:06d}.png")):
                cols[name].append(val)
            for a, name in enumerate("xyzlwh"):
                cols[name].append(float(box[a]))
            cols["yaw"].append(float(box[6]))
        if progress:
            progress(len(scan_of) + k + 1, 2 * len(scan_of))
    out = {c: np.asarray(v) for c, v in cols.items()}
    for c in ("sample", "det", "scan", "frame", "points", "in_fov"):
        out[c] = out[c].astype(int)
    return out, masks


# --- a dataset ---------------------------------------------------------------------------------------

def _write_png(path: Path, mask: np.ndarray) -> None:
    from PIL import Image

    from .io.files import atomic_path

    with atomic_path(path) as tmp:
        Image.fromarray(np.ascontiguousarray(mask, np.uint8)).save(tmp, format="PNG", compress_level=1)


def refresh_checksums(dataset_dir: str | Path, paths: list[str] | None = None) -> dict:
    """Bring ``dataset.json``'s ``files`` up to date after files were added, changed or removed.

    paths : dataset-relative paths (files or folders) to re-hash; a listed path that no longer exists
    is dropped from the manifest. None: every session folder. Writes the manifest atomically and
    returns its new ``files`` mapping.
    """
    from .io.files import sha256, write_json

    root = Path(dataset_dir)
    manifest_path = root / "dataset.json"
    manifest = json.loads(manifest_path.read_text())
    files = dict(manifest.get("files", {}))
    if paths is None:
        paths = [str(s["dir"]) for s in manifest.get("sessions", [])]
    for rel in paths:
        rel = Path(rel).as_posix().rstrip("/")
        target = root / rel
        stale = [k for k in files if k == rel or k.startswith(rel + "/")]
        for k in stale:
            if not (root / k).is_file():
                del files[k]
        if target.is_file():
            files[rel] = sha256(target)
        elif target.is_dir():
            for f in sorted(q for q in target.rglob("*") if q.is_file() and not q.name.startswith(".")):
                files[f.relative_to(root).as_posix()] = sha256(f)
    manifest["files"] = dict(sorted(files.items()))
    write_json(manifest_path, manifest)
    return manifest["files"]


def label_dataset(dataset_dir: str | Path, detector: Detector | None = None,
                  params: TeacherParams = TeacherParams(),
                  progress: Callable[[int, int], None] | None = None,
                  box_detector: BoxDetector | None = None) -> dict:
    """Write teacher labels into every session of a dataset (generated or ingested).

    Per session: ``teacher.csv`` (:data:`TEACHER_COLUMNS`) and ``teacher_masks/NNNNNN.png`` (NNNNNN =
    sample id; uint8, 0 = background, det + 1 = that teacher row's person; 1 = person when a detector
    supplied S), written atomically; old masks not rewritten are removed; then ``dataset.json``'s
    checksums are refreshed. ``detector(image (H, W, 3) uint8 RGB) -> (in_view, mask (H, W) bool)``
    replaces the LIDAR teacher's D and S (the boxes stay the LIDAR's).
    ``box_detector(points (N, 4) float32 x, y, z, intensity) -> (boxes (n, 7), scores (n,))`` replaces
    the geometric boxes (e.g. OpenPCDet's PointRCNN trained on the KITTI export of simulated data); D and
    S then come from its boxes (S refined by the foreground points inside each box).
    Returns {session id: {"samples": n, "detections": n}}.
    """
    from . import dataset as ds
    from .io.files import write_csv

    data = ds.open(dataset_dir)
    summary, touched = {}, []
    for n, session in enumerate(data.sessions):
        cols, masks = label_session(session, detector, params, box_detector=box_detector)
        mdir = session.dir / "teacher_masks"
        mdir.mkdir(exist_ok=True)
        for sid, m in masks.items():
            _write_png(mdir / f"{sid:06d}.png", m)
        wanted = {f"{sid:06d}.png" for sid in masks}
        for old in mdir.glob("*.png"):
            if old.name not in wanted:
                old.unlink()
        write_csv(session.dir / "teacher.csv", cols, TEACHER_FORMATS)
        rel = session.dir.relative_to(data.root).as_posix()
        touched += [f"{rel}/teacher.csv", f"{rel}/teacher_masks"]
        summary[session.id] = {"samples": len(masks), "detections": int(np.sum(cols["det"] >= 0))}
        if progress:
            progress(n + 1, len(data.sessions))
    refresh_checksums(data.root, touched)
    return summary


#: The marker file of a teacher-labelled copy.
TEACHER_COPY_MARKER = ".teacher-copy"


def _link_tree(src: Path, dst: Path, skip) -> list[Path]:
    """Hard-link (else copy) every file of ``src`` into ``dst`` except those ``skip(rel)`` names;
    returns the skipped files (relative to ``src``)."""
    skipped = []
    for f in sorted(src.rglob("*")):
        rel = f.relative_to(src)
        if f.is_dir():
            continue
        if skip(rel):
            skipped.append(rel)
            continue
        (dst / rel).parent.mkdir(parents=True, exist_ok=True)
        try:
            os.link(f, dst / rel)
        except OSError:
            shutil.copy2(f, dst / rel)
    return skipped


def check_copy_target(src: str | Path, dst: str | Path, overwrite: bool = False) -> None:
    """Refuse a teacher-copy target inside (or around) the labelled dataset, or one that is not empty
    and not an earlier teacher copy (unless ``overwrite``)."""
    from .io.files import check_output_dir

    src, final = Path(src).resolve(), Path(dst).resolve()
    if final.is_relative_to(src) or src.is_relative_to(final):
        raise ConfigError(f"--copy-to {final}: must lie outside the labelled dataset {src}")
    check_output_dir(final, overwrite, TEACHER_COPY_MARKER, "a teacher-labelled copy")


def teacher_copy(src: str | Path, dst: str | Path, overwrite: bool = False) -> dict:
    """A copy of a teacher-labelled dataset (``avsim label`` run on it) whose labels are the teacher's,
    for ``avsim train`` (``avsim label DIR --copy-to OUT``): how real recordings become training data.

    Per session: ``samples.csv`` gets the box, in_fov and walker (= the detection) of each sample's
    highest-scoring teacher detection; samples without one are no longer ``kept`` (nothing to learn
    from); ``camera.csv`` keeps frame, t_s, file and points ``mask_file`` at the sample's teacher mask
    (so the person mask S is the teacher's); the exact masks, ``trajectory.csv``, ``footsteps.csv`` and
    the per-walker camera columns are left out. Files are hard links where possible. Returns counts.
    """
    from .dataset import open as open_dataset
    from .io.files import staged_dir

    data = open_dataset(src)
    check_copy_target(data.root, dst, overwrite)
    with staged_dir(Path(dst).resolve()) as tmp:
        return _write_teacher_copy(data, tmp)


def _write_teacher_copy(data, dst: Path) -> dict:
    """:func:`teacher_copy`'s files, written into the staging folder ``dst``."""
    from .io.files import read_csv, sha256, write_csv, write_json
    from .samples import FORMATS, PED_COLUMNS, SAMPLE_COLUMNS

    src = data.root
    counts = {"samples": 0, "kept_exact": 0, "kept_teacher": 0}
    exact_only = {"samples.csv", "camera.csv", "trajectory.csv", "footsteps.csv"}
    # The linked files keep the source manifest's checksums; what is left out is dropped from it and
    # the two rewritten tables are re-hashed.
    files = dict(data.manifest.get("files", {}))
    for s in data.sessions:
        rel = s.dir.relative_to(src)
        if not (s.dir / "teacher.csv").is_file():
            raise ConfigError(f"{s.dir}: no teacher.csv; run `avsim label {src}` first")
        out = dst / rel
        skipped = _link_tree(s.dir, out, lambda r: str(r) in exact_only or r.name.endswith("_mask.png"))
        for f in skipped:
            files.pop((rel / f).as_posix(), None)
        S, T, C = s.samples, read_csv(s.dir / "teacher.csv"), s.frames
        first = np.unique(S["sample"], return_index=True)[1]  # one row per sample (the student's unit)
        S = {k: v[first] for k, v in S.items()}
        n = len(S["sample"])
        box = np.full((n, 7), np.nan)
        walker, in_fov, has = np.zeros(n, int), np.zeros(n, int), np.zeros(n, bool)
        mask_of = {}
        t_sample = T["sample"].astype(int)
        for i, sid in enumerate(S["sample"].astype(int)):
            rows = np.flatnonzero(t_sample == sid)
            if not len(rows):
                continue
            mask_of.setdefault(int(S["frame"][i]), str(T["mask_file"][rows[0]]))
            dets = rows[T["det"][rows] >= 0]
            if len(dets):
                best = dets[np.argmax(T["score"][dets])]
                box[i] = [T[c][best] for c in BOX_COLUMNS]
                walker[i], in_fov[i], has[i] = int(T["det"][best]), int(T["in_fov"][best]), True
            else:
                in_fov[i] = int(T["in_fov"][rows[0]])
        kept = (S["kept"] > 0.5) & has
        counts["samples"] += n
        counts["kept_exact"] += int(np.sum(S["kept"] > 0.5))
        counts["kept_teacher"] += int(kept.sum())
        new = {**S, "sample": S["sample"].astype(int), "walker": walker, "kept": kept.astype(int),
               "frame": S["frame"].astype(int), "scan": S["scan"].astype(int), "in_fov": in_fov,
               **{c: box[:, j] for j, c in enumerate(BOX_COLUMNS)},
               # the teacher's box is a pedestrian box (size prior, the track's heading): both labels
               **{c: box[:, j] for j, c in enumerate(PED_COLUMNS)}}
        new = {c: new[c] for c in SAMPLE_COLUMNS}
        write_csv(out / "samples.csv", new, FORMATS)
        frames = C["frame"].astype(int)
        use = np.array([f in mask_of for f in frames], bool)
        write_csv(out / "camera.csv", {"frame": frames[use], "t_s": C["t_s"][use], "file": C["file"][use],
                                       "mask_file": np.array([mask_of[f] for f in frames[use]], str)})
        for name in ("samples.csv", "camera.csv"):
            files[(rel / name).as_posix()] = sha256(out / name)
    manifest = dict(data.manifest)
    manifest["labels"] = {"source": "teacher", "teacher_copy_of": str(src)}
    manifest["files"] = dict(sorted(files.items()))
    write_json(dst / "dataset.json", manifest)
    (dst / TEACHER_COPY_MARKER).write_text(str(src) + "\n")
    return counts


def _read_mask(path: Path) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as im:
        return np.asarray(im)


def evaluate_teacher(dataset_dir: str | Path, thresholds=None) -> dict:
    """The teacher's labels (``teacher.csv``, from :func:`label_dataset`) against the exact ones.

    Boxes: every (sample, walker) row of samples.csv is a ground truth; teacher rows are matched per
    sample greedily by score at each IoU threshold; AP is the precision–recall AP over all teacher
    detections (``avsim.train.metrics.average_precision``, misses and false alarms counted). Dx, Dy,
    mean IoU: over ground truths matched to a detection (BEV centre within 1 m). D accuracy: per ground
    truth, its matched detection's in_fov (0 if none) against the exact in_fov. Mask IoU: per sample
    frame, the union of teacher masks against the union of exact walker masks (frames where either is
    non-empty: ``mask_iou``; of those, the samples with a walker in view: ``mask_iou_in_view``).
    Returns a flat dict of numbers.
    """
    from . import dataset as ds
    from .train import metrics

    thresholds = metrics.IOU_THRESHOLDS if thresholds is None else tuple(thresholds)
    data = ds.open(dataset_dir)
    scores, n_gt = [], 0
    tp = {t: [] for t in thresholds}
    pairs_pred, pairs_gt, d_true, d_pred, mask_iou, mask_in_view = [], [], [], [], [], []
    for session in data.sessions:
        path = session.dir / "teacher.csv"
        if not path.is_file():
            raise ConfigError(f"{path}: missing; run label_dataset (avsim label) first")
        from .io.files import read_csv

        T = read_csv(path)
        S = session.samples
        if "x" not in S:
            raise ConfigError(f"{session.dir}/samples.csv: no exact labels (x..yaw) to evaluate against")
        s_sample, t_sample = np.asarray(S["sample"], int), np.asarray(T["sample"], int)
        t_det = np.asarray(T["det"], int) >= 0
        for sid in np.unique(s_sample):
            g = np.flatnonzero(s_sample == sid)
            gt = np.stack([S[c][g] for c in BOX_COLUMNS], axis=1).astype(float)
            r = np.flatnonzero((t_sample == sid) & t_det)
            pred = np.stack([T[c][r] for c in BOX_COLUMNS], axis=1).astype(float)
            sc = np.asarray(T["score"][r], float)
            n_gt += len(g)
            iou = np.array([[metrics.iou_3d(pb, gb) for gb in gt] for pb in pred]).reshape(len(r), len(g))
            order = np.argsort(-sc, kind="stable")
            scores.extend(sc[order])
            for t in thresholds:
                free = np.ones(len(g), bool)
                for i in order:
                    cand = np.where(free, iou[i], -1.0)
                    j = int(np.argmax(cand)) if len(g) else -1
                    hit = j >= 0 and cand[j] >= t
                    if hit:
                        free[j] = False
                    tp[t].append(hit)
            # centre matching (for Dx / Dy and D)
            dist = (np.linalg.norm(pred[:, None, :2] - gt[None, :, :2], axis=2) if len(r)
                    else np.zeros((0, len(g))))
            matched = np.full(len(g), -1)
            dd = dist.copy()
            for _ in range(min(dd.shape)):
                i, j = np.unravel_index(np.argmin(dd), dd.shape)
                if dd[i, j] > 1.0:
                    break
                matched[j] = i
                dd[i, :] = np.inf
                dd[:, j] = np.inf
            for j in range(len(g)):
                d_true.append(int(S["in_fov"][g[j]]))
                if matched[j] >= 0:
                    pairs_pred.append(pred[matched[j]])
                    pairs_gt.append(gt[j])
                    d_pred.append(int(T["in_fov"][r[matched[j]]]))
                else:
                    rows_s = np.flatnonzero(np.asarray(T["sample"], int) == sid)
                    alone = len(rows_s) and T["det"][rows_s[0]] < 0  # the sample's D without a box
                    d_pred.append(int(T["in_fov"][rows_s[0]]) if alone else 0)
            frame = int(S["frame"][g[0]]) if "frame" in S else -1
            mrow = np.flatnonzero(np.asarray(T["sample"], int) == sid)
            if frame >= 0 and len(mrow):
                try:
                    exact = session.mask(frame) > 0
                except (KeyError, OSError):
                    continue
                mine = _read_mask(session.dir / str(T["mask_file"][mrow[0]])) > 0
                union = np.count_nonzero(exact | mine)
                if union:
                    mask_iou.append(np.count_nonzero(exact & mine) / union)
                    mask_in_view.append(bool(np.any(np.asarray(S["in_fov"])[g] > 0)))
    out: dict = {"n_gt": int(n_gt), "n_det": len(scores)}
    aps = []
    for t in thresholds:
        ap = (metrics.average_precision(np.asarray(scores), np.asarray(tp[t], bool), n_gt) if n_gt
              else float("nan"))
        out[f"AP@{t:.2f}"] = ap
        aps.append(ap)
    out["AP@0.3"] = out.get("AP@0.30", float("nan"))
    out["AP@avg"] = float(np.mean(aps)) if aps else float("nan")
    out["recall@1m"] = len(pairs_gt) / n_gt if n_gt else float("nan")
    if pairs_gt:
        m = metrics.detection_metrics(np.array(pairs_pred), np.array(pairs_gt), thresholds=thresholds)
        out["Dx"], out["Dy"], out["mean_iou_matched"] = m["Dx"], m["Dy"], m["mean_iou"]
        pp, gg = np.array(pairs_pred), np.array(pairs_gt)
        out["centre_err_median_m"] = float(np.median(np.hypot(*(pp[:, :2] - gg[:, :2]).T)))
        out["height_err_mean_m"] = float(np.mean(np.abs(pp[:, 5] - gg[:, 5])))
    out["D_accuracy"] = float(np.mean(np.array(d_true) == np.array(d_pred))) if d_true else float("nan")
    out["mask_iou"] = float(np.mean(mask_iou)) if mask_iou else float("nan")
    out["mask_frames"] = len(mask_iou)
    iv = np.asarray(mask_in_view, bool)
    out["mask_iou_in_view"] = float(np.mean(np.asarray(mask_iou)[iv])) if iv.any() else float("nan")
    out["mask_frames_in_view"] = int(iv.sum())
    return out
