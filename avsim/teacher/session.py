"""A session labelled: detections in each sample's scan, linked into tracks for the heading, boxes moved to
the sample's time, D and S; the rows of ``teacher.csv``."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from ..config import ConfigError
from ..dataset import spread_over
from ..samples import BOX_COLUMNS
from .camera import Calibration, box_in_view, person_mask
from .detect import (
    BoxDetector,
    Cluster,
    Detector,
    TeacherParams,
    background_model,
    detect_clusters,
    fit_box,
    foreground,
    points_in_box,
)

#: Columns of ``teacher.csv`` (one row per detection per sample; a sample without one gets det = -1).
TEACHER_COLUMNS = ("sample", "det", "scan", "frame", "t_center_s", *BOX_COLUMNS, "score", "points", "in_fov",
                   "mask_file")
TEACHER_FORMATS = {"t_center_s": "%.4f", "score": "%.4f"}


def _ranges(session, ids) -> np.ndarray:
    """(n, beams, columns) ranges of the scans ``ids``."""
    return np.stack([session.scan(int(j))["range"] for j in ids])


def _session_background(session, params: TeacherParams, pool=None, max_scans: int = 400) -> np.ndarray:
    scans = session.scans
    ids = np.asarray(scans.get("scan", []), int)
    if len(ids) == 0:
        raise ConfigError(f"{session.dir}: lidar.csv lists no scans; the teacher needs the LIDAR")
    pick = [int(j) for j in spread_over(ids, max_scans)]
    if pool is None:
        ranges = _ranges(session, pick)
    else:
        ranges = np.concatenate(list(pool.map(_worker_ranges, _chunks(pick))))
    return background_model(ranges, params.percentile)


#: Scans per task of the teacher's worker processes.
CHUNK_SCANS = 40


def _chunks(ids: list[int]) -> list[list[int]]:
    return [ids[i:i + CHUNK_SCANS] for i in range(0, len(ids), CHUNK_SCANS)]


_WORKER: dict = {}


def _worker_init(session, params: TeacherParams, floor_z: float) -> None:
    _WORKER.update(session=session, params=params, floor_z=floor_z)


def _worker_ranges(ids: list[int]) -> np.ndarray:
    return _ranges(_WORKER["session"], ids)


def _worker_clusters(task: tuple[list[int], np.ndarray]) -> list[list[Cluster]]:
    ids, background = task
    scans = _Scans(_WORKER["session"], _WORKER["params"], _WORKER["floor_z"], background)
    return [scans.clusters(j) for j in ids]


def _provisional_centre(points: np.ndarray, p: TeacherParams) -> np.ndarray:
    """BEV centre guess (for tracking): the points' centroid pushed a torso's half depth away."""
    c = points[:, :2].mean(axis=0)
    return c + p.track_push_m * c / max(float(np.linalg.norm(c)), 1e-6)


def greedy_pairs(dist: np.ndarray, gate: float) -> list[tuple[int, int]]:
    """(row, column) pairs of a distance matrix, the nearest first, each row and column used once, up to
    ``gate``."""
    d = np.array(dist, float)
    out = []
    for _ in range(min(d.shape)):
        i, j = (int(v) for v in np.unravel_index(np.argmin(d), d.shape))
        if d[i, j] > gate:
            break
        out.append((i, j))
        d[i, :] = np.inf
        d[:, j] = np.inf
    return out


def link_tracks(centres: list[np.ndarray], times: np.ndarray, gate_m: float) -> list[np.ndarray]:
    """Greedy nearest-neighbour track ids per detection, sample after sample."""
    ids, next_id, prev = [], 0, np.zeros((0, 2))
    prev_ids = np.zeros(0, int)
    prev_t = -np.inf
    for t, c in zip(times, centres):
        cur = np.full(len(c), -1)
        if len(c) and len(prev) and t - prev_t < 1.5:
            d = np.linalg.norm(c[:, None, :] - prev[None, :, :], axis=2)
            for i, j in greedy_pairs(d, gate_m * max(1.0, (t - prev_t) / 0.4)):
                cur[i] = prev_ids[j]
        for i in range(len(c)):
            if cur[i] < 0:
                cur[i] = next_id
                next_id += 1
        ids.append(cur)
        if len(c):
            prev, prev_ids, prev_t = c, cur, t
    return ids


class _Scans:
    """A session's scans as the teacher sees them: the clusters of each (computed once), their tracking
    centres and firing times, and each cluster's velocity from the neighbouring scans."""

    def __init__(self, session, p: TeacherParams, floor_z: float, background: np.ndarray | None = None,
                 pool=None):
        self.session, self.p, self.floor_z = session, p, floor_z
        self.rate = float(session.meta["lidar"].get("rate_hz", 10.0))
        self.t0 = dict(zip(np.asarray(session.scans.get("scan", []), int),
                           np.asarray(session.scans.get("t_s", []), float)))
        self.background = _session_background(session, p, pool) if background is None else background
        self._clusters: dict[int, list[Cluster]] = {}

    def prefetch(self, ids, pool) -> None:
        """The clusters of the scans ``ids`` (and their neighbours, for the velocities), computed in ``pool``'s
        worker processes: each scan's clusters depend on that scan and the background alone, so they are the
        ones :meth:`clusters` gives."""
        want = {j + d for j in ids for d in (-1, 0, 1)}
        todo = [j for j in sorted(want) if j in self.t0 and j not in self._clusters]
        chunks = _chunks(todo)
        for chunk, found in zip(chunks, pool.map(_worker_clusters, [(c, self.background) for c in chunks])):
            self._clusters.update(zip(chunk, found))

    def clusters(self, j: int) -> list[Cluster]:
        if j not in self._clusters:
            self._clusters[j] = detect_clusters(self.session.scan(int(j)), self.background, self.floor_z, self.p,
                                                period_s=1.0 / self.rate) if j in self.t0 else []
        return self._clusters[j]

    def centres_times(self, j: int) -> tuple[np.ndarray, np.ndarray]:
        """(n, 2) provisional centres and (n,) firing times of scan j's clusters (none when j is no scan)."""
        if j not in self.t0:
            return np.zeros((0, 2)), np.zeros(0)
        cl = self.clusters(j)
        return (np.array([_provisional_centre(c.points, self.p) for c in cl]).reshape(-1, 2),
                np.array([self.t0.get(j, j / self.rate) + c.t_offset_s for c in cl]))

    def near_velocity(self, j: int, c: np.ndarray, t: np.ndarray) -> np.ndarray:
        """(n, 2) velocity of scan j's clusters from the nearest cluster within the scan gate in scans j − 1
        and j + 1 (the cluster itself where a neighbour has none); NaN where the recording has neither."""
        vn = np.full((len(c), 2), np.nan)
        if not len(c) or (j - 1 not in self.t0 and j + 1 not in self.t0):
            return vn
        ends = [self.centres_times(jj) for jj in (j - 1, j + 1)]
        for i in range(len(c)):
            got = []
            for cc, tt in ends:
                if len(cc):
                    d = np.linalg.norm(cc - c[i], axis=1)
                    n = int(np.argmin(d))
                    if d[n] < self.p.scan_gate_m:
                        got.append((cc[n], tt[n]))
                        continue
                got.append((c[i], t[i]))
            (a, ta), (b, tb) = got
            if tb - ta > 1e-3:
                vn[i] = (b - a) / (tb - ta)
        return vn


def _track_velocities(prov: list[np.ndarray], pt_time: list[np.ndarray], v_near: list[np.ndarray],
                      t_c: np.ndarray, p: TeacherParams) -> list[np.ndarray]:
    """Each detection's velocity (n, 2) per sample: along its sample-to-sample track (centres
    differentiated over their firing times, smoothed) where the neighbouring scans gave none, and the
    heading held through pauses (NaN: a track that never moves)."""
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
    return vel


def _boxes_from_clusters(cl: list[Cluster], vel: np.ndarray, pt_time: np.ndarray, t_c: float, floor_z: float,
                         p: TeacherParams) -> list[tuple]:
    """(box, score, points, the points moved to the sample's time) per cluster: the box fitted with the
    track's heading and speed, moved along the velocity from the firing time to ``t_c``."""
    items = []
    for i, c in enumerate(cl):
        vx, vy = vel[i]
        speed = math.hypot(vx, vy) if np.isfinite(vx) else None
        yaw = math.atan2(vy, vx) if np.isfinite(vx) else None
        box = fit_box(c.points, floor_z, yaw, speed, p)
        pts = c.points
        if np.isfinite(vx):  # the points were fired before / after the sample's centre time
            dt = t_c - pt_time[i]
            box[0] += vx * dt
            box[1] += vy * dt
            pts = pts + np.array([vx * dt, vy * dt, 0.0])
        c.box = box
        items.append((box, c.score, len(c.points), pts))
    return items


def _boxes_from_detector(scans: _Scans, j: int, box_detector: BoxDetector) -> list[tuple]:
    """(box, score, foreground points inside it, those points) per box of ``box_detector`` on scan j."""
    if j < 0 or j not in scans.t0:
        return []
    scan = scans.session.scan(j)
    flat = scan.reshape(-1)
    flat = flat[flat["range"] > 0]
    boxes, scores = box_detector(np.stack([flat["x"], flat["y"], flat["z"], flat["intensity"]],
                                          axis=1).astype(np.float32))
    fg = scan[foreground(scan, scans.background, scans.p.margin_m)]
    fg_pts = np.stack([fg["x"], fg["y"], fg["z"]], axis=1).astype(float)
    boxes = np.asarray(boxes, float).reshape(-1, 7)
    scores = np.asarray(scores, float).ravel()
    if len(scores) != len(boxes):
        raise ValueError(f"box_detector: {len(boxes)} boxes but {len(scores)} scores")
    items = []
    for box, score in zip(boxes, scores, strict=True):
        inside = points_in_box(fg_pts, box, margin_m=0.1)
        items.append((box, float(score), int(inside.sum()), fg_pts[inside]))
    return items


def label_session(session, detector: Detector | None = None, params: TeacherParams = TeacherParams(),
                  progress: Callable[[int, int], None] | None = None,
                  box_detector: BoxDetector | None = None, workers: int = 1) -> tuple[dict, dict[int, np.ndarray]]:
    """Teacher labels of one session (an ``avsim.dataset.Session``); see :func:`label_dataset`. ``workers`` > 1
    reads and clusters the scans in that many processes (the same labels).

    Returns (columns of teacher.csv, {sample: (H, W) uint8 mask}); the mask holds det + 1 per pixel of
    each detection's S (or 1 = person, from ``detector``).
    """
    p = params
    S = session.samples
    if not S or "scan" not in S:
        raise ConfigError(f"{session.dir}: samples.csv (with a scan column) is needed to label a session")
    calib = Calibration.from_meta(session.meta)
    columns = int(session.meta["lidar"].get("columns", 1024))
    sample_ids, first = np.unique(np.asarray(S["sample"], int), return_index=True)
    t_c = np.asarray(S["t_center_s"], float)[first]
    scan_of = np.asarray(S["scan"], int)[first]
    frame_of = np.asarray(S.get("frame", np.full(len(S["sample"]), -1)), int)[first]
    if workers > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(workers, initializer=_worker_init, initargs=(session, p, calib.floor_z)) as pool:
            scans = _Scans(session, p, calib.floor_z, pool=pool)
            scans.prefetch([int(j) for j in scan_of if j >= 0], pool)
    else:
        scans = _Scans(session, p, calib.floor_z)

    # each sample's clusters, their tracking centres and times, and their velocities from the neighbouring
    # scans when the recording has them (a real rig's 10 Hz stream)
    per_sample, prov, pt_time, v_near = [], [], [], []
    for k, j in enumerate(int(j) for j in scan_of):
        per_sample.append(scans.clusters(j) if j >= 0 else [])
        c, t = scans.centres_times(j)
        prov.append(c)
        pt_time.append(t)
        v_near.append(scans.near_velocity(j, c, t))
        if progress:
            progress(k + 1, 2 * len(scan_of))
    vel = _track_velocities(prov, pt_time, v_near, t_c, p)

    cols: dict[str, list] = {c: [] for c in TEACHER_COLUMNS}
    masks: dict[int, np.ndarray] = {}
    for k, cl in enumerate(per_sample):
        sid = int(sample_ids[k])
        image_d, image_s = None, None
        if detector is not None and frame_of[k] >= 0:
            image_d, image_s = detector(session.image(int(frame_of[k])))
            image_s = np.asarray(image_s, bool)
        items = _boxes_from_detector(scans, int(scan_of[k]), box_detector) if box_detector is not None else \
            _boxes_from_clusters(cl, vel[k], pt_time[k], float(t_c[k]), calib.floor_z, p)
        mask = np.zeros((calib.height, calib.width), np.uint8)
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
            for name, val in (("sample", sid), ("det", i), ("scan", int(scan_of[k])), ("frame", int(frame_of[k])),
                              ("t_center_s", float(t_c[k])), ("score", float(score)), ("points", npts),
                              ("in_fov", int(d)), ("mask_file", f"teacher_masks/{sid:06d}.png"),
                              *zip(BOX_COLUMNS, (float(v) for v in box))):
                cols[name].append(val)
        if progress:
            progress(len(scan_of) + k + 1, 2 * len(scan_of))
    out = {c: np.asarray(v) for c, v in cols.items()}
    for name in ("sample", "det", "scan", "frame", "points", "in_fov"):
        out[name] = out[name].astype(int)
    return out, masks
