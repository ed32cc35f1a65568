"""Exports of the LIDAR scans for 3D detectors: KITTI object format and OpenPCDet's custom format.

Both read a dataset folder (``dataset.json`` → sessions, each with ``meta.json``, ``trajectory.csv``,
``lidar.csv`` and ``lidar/NNNNNN.npz`` or ``.npy``) and number the scans of all sessions 000000, 000001, … in
session order; ``frames.csv`` maps a frame back to (session, scan) and ``boxes.csv`` lists every label box
in the LIDAR frame with the time it was taken at.

Label time: a walker's box is the trajectory's box interpolated (linearly; yaw unwrapped) at the *median
firing time of the columns where that walker was seen* in the scan (scan start + median t_offset of its
points), so the box sits on its points even for a fast walker in a rotating scan; walkers with fewer than
``min_points`` points in a scan get no label in it.

KITTI (``OUT/training/{velodyne,label_2,calib,image_2}`` + ``OUT/ImageSets/{train,val}.txt``):

* ``velodyne/NNNNNN.bin``: float32 x, y, z (LIDAR frame, m), intensity (0..1), N × 4, returns only.
* ``label_2/NNNNNN.txt``: 15 columns per box, ``Pedestrian truncated occluded alpha x1 y1 x2 y2 h w l
  x y z rotation_y`` with (x, y, z) the bottom centre in the rectified camera frame.
* ``calib/NNNNNN.txt``: P0–P3 (3 × 4, the rig camera's K [I | 0]), R0_rect (identity), Tr_velo_to_cam
  (3 × 4), Tr_imu_to_velo (identity). Tr_velo_to_cam is the rig's camera-from-LIDAR transform when its
  rotation is KITTI's axis permutation (camera looking along the LIDAR's x axis, the default rig);
  otherwise a virtual camera at the LIDAR origin with that rotation (``export.json`` says which), so that
  OpenPCDet's conversion heading = −(π/2 + rotation_y) holds exactly.
* ``image_2/NNNNNN.png``: blank placeholders of the camera's size (OpenPCDet reads image shapes from
  them). 2D boxes are the projected 3D box clipped to the image; boxes not in front of the camera get
  bbox 0 0 0 0 and truncated 1 (KITTI's evaluation then ignores them; train and evaluate 360° with the
  custom format instead).

OpenPCDet custom (``OUT/points/NNNNNN.npy`` N × 4 float32, ``OUT/labels/NNNNNN.txt`` lines
``x y z dx dy dz heading_angle Pedestrian`` with the box centre in the LIDAR frame, ``OUT/ImageSets``) plus
``OUT/avsim_custom_dataset.yaml``, the dataset settings for a 360° indoor rig (see docs/openpcdet.md).

Every path read from the dataset (session folders, scan files) is untrusted: it must resolve inside the
dataset folder (resp. the session folder) or the export stops with an error naming the file and field.
Outputs are written under a temporary name and renamed.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import DatasetError
from ..geometry import box_corners
from .files import one_writer, read_json, safe_join
from .scans import read_scan

CLASS = "Pedestrian"
#: KITTI's camera-from-LIDAR rotation: camera x = −LIDAR y, camera y = −LIDAR z, camera z = LIDAR x.
KITTI_CAM_FROM_LIDAR = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
DEFAULT_K = np.array([[640.0, 0.0, 639.5], [0.0, 640.0, 359.5], [0.0, 0.0, 1.0]])


class ExportError(DatasetError):
    """The dataset cannot be exported; the message names the file and field."""


# ---------------------------------------------------------------------------------------------------
# Safe reading
# ---------------------------------------------------------------------------------------------------
def _inside(root: Path, rel: str, what: str) -> Path:
    return safe_join(root, rel, what, ExportError)


def _read_csv(path: Path) -> list[dict]:
    try:
        with open(path, newline="") as fh:
            return list(csv.DictReader(fh))
    except OSError as exc:
        raise ExportError(f"{path}: cannot read: {exc.strerror}") from None


@dataclass
class Trajectories:
    """Per walker: times (n,) and world boxes (n, 7) x, y, z, l, w, h, yaw, sorted by time."""

    t: dict[int, np.ndarray]
    box: dict[int, np.ndarray]

    @classmethod
    def read(cls, path: Path) -> Trajectories:
        rows = _read_csv(path)
        cols = ("walker", "t_s", "x", "y", "z", "l", "w", "h", "yaw")
        if rows and not all(c in rows[0] for c in cols):
            raise ExportError(f"{path}: expected columns {', '.join(cols)}")
        try:
            arr = np.array([[float(r[c]) for c in cols] for r in rows], dtype=float).reshape(-1, 9)
        except ValueError as exc:
            raise ExportError(f"{path}: {exc}") from None
        t, box = {}, {}
        for k in np.unique(arr[:, 0]).astype(int):
            a = arr[arr[:, 0] == k]
            a = a[np.argsort(a[:, 1], kind="stable")]
            t[int(k)] = a[:, 1]
            b = a[:, 2:].copy()
            b[:, 6] = np.unwrap(b[:, 6])
            box[int(k)] = b
        return cls(t, box)

    def at(self, walker: int, t: float) -> np.ndarray:
        """(7,) world box of ``walker`` at time ``t`` (linear interpolation, clamped at the ends)."""
        if walker not in self.t:
            raise ExportError(f"trajectory.csv: no rows for walker {walker}")
        tt, bb = self.t[walker], self.box[walker]
        out = np.array([np.interp(t, tt, bb[:, i]) for i in range(7)])
        out[6] = math.remainder(out[6], 2 * math.pi)
        return out


def world_box_to_lidar(box: np.ndarray, world_from_lidar: np.ndarray) -> np.ndarray:
    """(7,) world box → LIDAR frame (x, y, z centre; l, w, h; yaw about the LIDAR's z)."""
    T = np.asarray(world_from_lidar, float)
    R, p = T[:3, :3], T[:3, 3]
    c = R.T @ (box[:3] - p)
    head = R.T @ np.array([math.cos(box[6]), math.sin(box[6]), 0.0])
    return np.r_[c, box[3:6], math.atan2(head[1], head[0])]


@dataclass
class Frame:
    """One scan to export: points (N, 4) float32 and its label boxes in the LIDAR frame."""

    session: str
    scan: int
    t_s: float
    points: np.ndarray
    boxes: list[tuple]   # (walker, label time s, points on it, label box (7,), tight box (7,))
    meta: dict


@dataclass
class Written:
    """What the sidecar files need of a frame once its files are written (its points are not kept, so
    an export holds one scan at a time): the point count and the points' (2, 3) x, y, z bounds."""

    session: str
    scan: int
    t_s: float
    n_points: int
    bounds: np.ndarray
    boxes: list[tuple]
    meta: dict


def session_dirs(dataset_dir: Path) -> list[tuple[str, Path]]:
    """(id, folder) of every session of the dataset (:func:`avsim.dataset.session_dirs`)."""
    from ..dataset import session_dirs as listed

    return [(sid, path) for sid, path, _ in listed(dataset_dir, error=ExportError)]


def scan_labels(scan: np.ndarray, t_scan: float, traj: Trajectories, world_from_lidar,
                min_points: int = 1, enclose_returns: bool = False) -> list[tuple[int, float, int, np.ndarray, np.ndarray]]:
    """Label boxes of one organised scan: per walker seen with ≥ ``min_points`` points, (walker, label
    time = t_scan + median t_offset of its points, number of points, LIDAR-frame box (7,), tight box (7,)).

    The tight box is the trajectory's. With ``enclose_returns`` the label box is it grown, with its yaw
    kept, just enough to hold every return of the walker: range noise puts some returns outside the tight
    box, and a detector's ground-truth sampling cuts a walker out of a scan by its box."""
    inst = scan["instance"].reshape(-1)
    ok = scan["range"].reshape(-1) > 0
    counts = np.bincount(inst[ok], minlength=1)
    out = []
    for k in range(1, len(counts)):
        if counts[k] < max(min_points, 1):
            continue
        t_off = np.asarray(scan["t_offset"], dtype=float).reshape(-1)[ok & (inst == k)]
        if np.issubdtype(scan.dtype["t_offset"], np.integer):  # uint32 ns, Ouster-style
            t_off = t_off * 1e-9
        t_label = t_scan + float(np.median(t_off))
        tight = world_box_to_lidar(traj.at(k - 1, t_label), world_from_lidar)
        box = tight
        if enclose_returns:
            pts = np.stack([scan[a].reshape(-1)[ok & (inst == k)] for a in "xyz"], axis=1).astype(float)
            box = enclosing_box(tight, pts)
        out.append((k - 1, t_label, int(counts[k]), box, tight))
    return out


def enclosing_box(box: np.ndarray, points: np.ndarray) -> np.ndarray:
    """The smallest box with ``box``'s yaw that holds ``box`` and ``points`` (n, 3), LIDAR frame."""
    c, s = math.cos(box[6]), math.sin(box[6])
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    local = (np.asarray(points, float) - box[:3]) @ R  # box axes
    half = np.asarray(box[3:6], float) / 2
    lo = np.minimum(-half, local.min(axis=0)) if len(local) else -half
    hi = np.maximum(half, local.max(axis=0)) if len(local) else half
    return np.r_[box[:3] + R @ ((lo + hi) / 2), hi - lo, box[6]]


def iter_frames(dataset_dir: Path, min_points: int = 1, progress=None,
                enclose_returns: bool = False) -> Iterator[Frame]:
    """Every scan of every session, with its points and labels; ``progress(simulated_s_done,
    simulated_s_total)`` after each."""
    from ..sensors.lidar import flat_points

    sessions = [(sid, sdir, read_json(sdir / "meta.json", ExportError)) for sid, sdir in session_dirs(dataset_dir)]
    total_s = sum(float(m.get("duration_s", 0.0)) for _, _, m in sessions)
    done_s = 0.0
    for sid, sdir, meta in sessions:
        try:
            T = np.asarray(meta["lidar"]["world_from_lidar"], dtype=float)
        except (KeyError, TypeError, ValueError):
            raise ExportError(f"{sdir / 'meta.json'}: lidar.world_from_lidar: expected a 4×4 matrix") from None
        if T.shape != (4, 4):
            raise ExportError(f"{sdir / 'meta.json'}: lidar.world_from_lidar: expected 4×4, got {T.shape}")
        traj = Trajectories.read(sdir / "trajectory.csv")
        for row in _read_csv(sdir / "lidar.csv"):
            try:
                scan_idx, t_s = int(row["scan"]), float(row["t_s"])
            except (KeyError, ValueError):
                raise ExportError(f"{sdir / 'lidar.csv'}: scan, t_s: expected numbers, got {row}") from None
            path = _inside(sdir, row.get("file", ""), f"{sdir / 'lidar.csv'}: file")
            if path.suffix not in (".npy", ".npz"):
                raise ExportError(f"{sdir / 'lidar.csv'}: file: {row['file']!r} is not a scan (.npz, .npy)")
            try:
                scan = read_scan(path, meta.get("lidar"))
            except (OSError, ValueError, KeyError) as exc:
                raise ExportError(f"{path}: cannot read the scan: {exc}") from None
            yield Frame(sid, scan_idx, t_s, flat_points(scan),
                        scan_labels(scan, t_s, traj, T, min_points, enclose_returns), meta)
            if progress is not None:
                progress(done_s + t_s, total_s)
        done_s += float(meta.get("duration_s", 0.0))


def _splits(dataset_dir: Path, frames: list[tuple[str, int]], val_fraction: float) -> list[str]:
    """'train' / 'val' per frame: from the session's samples.csv (scan → split, majority) when it has
    them, else the last ``val_fraction`` of each session's scans (contiguous time blocks)."""
    out = []
    by_session: dict[str, list[int]] = {}
    for i, (sid, _) in enumerate(frames):
        by_session.setdefault(sid, []).append(i)
    dirs = dict(session_dirs(dataset_dir))
    out = ["train"] * len(frames)
    for sid, idx in by_session.items():
        votes: dict[int, list[str]] = {}
        samples = dirs[sid] / "samples.csv"
        if samples.is_file():
            for r in _read_csv(samples):
                try:
                    votes.setdefault(int(r["scan"]), []).append(str(r["split"]))
                except (KeyError, ValueError):
                    votes = {}
                    break
        scans = [frames[i][1] for i in idx]
        if votes and all(s in votes for s in scans):
            for i, s in zip(idx, scans):
                v = votes[s]
                out[i] = "val" if v.count("val") > v.count("train") else "train"
        else:
            order = np.argsort(scans, kind="stable")
            n_val = round(val_fraction * len(idx))
            for j in order[len(idx) - n_val:]:
                out[idx[j]] = "val"
    return out


# ---------------------------------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------------------------------
def _write_atomic(path: Path, data: bytes | str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data.encode() if isinstance(data, str) else data)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _fmt(values) -> str:
    return " ".join(f"{float(v):.12e}" for v in np.ravel(values))


def kitti_calib(meta: dict, world_from_lidar: np.ndarray) -> tuple[np.ndarray, np.ndarray, str]:
    """(P2 (3, 4), Tr_velo_to_cam (3, 4), which) for a session: 'rig' when the rig camera's rotation
    relative to the LIDAR is KITTI's axis permutation, else 'virtual' (that rotation, at the LIDAR)."""
    cam = meta.get("camera") or {}
    K = np.asarray(cam.get("K", DEFAULT_K), dtype=float)
    if K.shape != (3, 3):
        K = DEFAULT_K
    Tr = np.c_[KITTI_CAM_FROM_LIDAR, np.zeros(3)]
    which = "virtual"
    wfc = cam.get("world_from_camera")
    if wfc is not None:
        wfc = np.asarray(wfc, dtype=float)
        if wfc.shape == (4, 4):
            R, t = wfc[:3, :3], wfc[:3, 3]
            cam_from_world = np.c_[R.T, -R.T @ t]
            cfl = cam_from_world @ np.vstack([np.asarray(world_from_lidar)[:3], [0, 0, 0, 1]])
            if np.allclose(cfl[:, :3], KITTI_CAM_FROM_LIDAR, atol=1e-6):
                Tr, which = cfl, "rig"
    return np.c_[K, np.zeros(3)], Tr, which


def kitti_label_line(box: np.ndarray, Tr: np.ndarray, P2: np.ndarray, image_wh: tuple[int, int]) -> str:
    """One KITTI label line (15 columns) for a LIDAR-frame box."""
    x, y, z, l, w, h, yaw = (float(v) for v in box)
    R = Tr[:, :3]
    loc = Tr @ np.array([x, y, z - h / 2, 1.0])
    head = R @ np.array([math.cos(yaw), math.sin(yaw), 0.0])
    ry = math.remainder(math.atan2(-head[2], head[0]), 2 * math.pi)
    alpha = math.remainder(ry - math.atan2(loc[0], loc[2]), 2 * math.pi)
    corners = (np.c_[box_corners(box), np.ones(8)] @ Tr.T)              # camera frame (8, 3)
    W, H = image_wh
    bbox, trunc, occl = (0.0, 0.0, 0.0, 0.0), 1.0, 3
    if np.all(corners[:, 2] > 0.1):
        uvw = corners @ P2[:, :3].T + P2[:, 3]
        uv = uvw[:, :2] / uvw[:, 2:3]
        x1, y1 = uv.min(0)
        x2, y2 = uv.max(0)
        cx1, cy1, cx2, cy2 = max(x1, 0.0), max(y1, 0.0), min(x2, W - 1.0), min(y2, H - 1.0)
        if cx2 > cx1 and cy2 > cy1:
            full = (x2 - x1) * (y2 - y1)
            trunc = float(np.clip(1 - (cx2 - cx1) * (cy2 - cy1) / max(full, 1e-12), 0, 1))
            bbox, occl = (cx1, cy1, cx2, cy2), 0
    return (f"{CLASS} {trunc:.2f} {occl:d} {alpha:.4f} {bbox[0]:.2f} {bbox[1]:.2f} {bbox[2]:.2f} "
            f"{bbox[3]:.2f} {h:.4f} {w:.4f} {l:.4f} {loc[0]:.4f} {loc[1]:.4f} {loc[2]:.4f} {ry:.4f}")


def read_kitti_calib(path: Path) -> dict[str, np.ndarray]:
    """KITTI calib file → {name: array}: P0..P3 (3, 4), R0_rect (3, 3), Tr_* (3, 4)."""
    out = {}
    for line in Path(path).read_text().splitlines():
        if ":" not in line:
            continue
        key, vals = line.split(":", 1)
        v = np.array([float(x) for x in vals.split()])
        out[key.strip()] = v.reshape(3, 3) if key.strip() == "R0_rect" else v.reshape(3, 4)
    return out


def kitti_label_to_lidar(fields: list[str], calib: dict[str, np.ndarray]) -> np.ndarray:
    """One parsed KITTI label line (15 fields) → LIDAR-frame box (7,), inverting R0_rect and Tr."""
    h, w, l = (float(v) for v in fields[8:11])
    loc = np.array([float(v) for v in fields[11:14]])
    ry = float(fields[14])
    R0, Tr = calib["R0_rect"], calib["Tr_velo_to_cam"]
    cam = np.linalg.solve(R0, loc)
    R, t = Tr[:, :3], Tr[:, 3]
    p = np.linalg.solve(R, cam - t)
    head = np.linalg.solve(R, np.linalg.solve(R0, np.array([math.cos(ry), 0.0, -math.sin(ry)])))
    return np.array([p[0], p[1], p[2] + h / 2, l, w, h, math.atan2(head[1], head[0])])


def _png_placeholder(width: int, height: int) -> bytes:
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.new("L", (int(width), int(height))).save(buf, format="PNG", optimize=True)
    return buf.getvalue()


def _sidecars(out: Path, frames: list[Written], splits: list[str]) -> None:
    """frames.csv, boxes.csv and ImageSets. A frame without a label box is written but listed in no
    ImageSet (frames.csv split "-"): real KITTI label files are never empty, and OpenPCDet's KITTI and
    custom readers fail on one (``need at least one array to concatenate``, ``too many indices``)."""
    splits = [sp if f.boxes else "-" for f, sp in zip(frames, splits)]
    lines = ["frame,session,scan,t_s,points,labels,split"]
    boxes = ["frame,walker,t_label_s,points,x,y,z,l,w,h,yaw," + ",".join(f"tight_{c}" for c in "xyzlwh")
             + ",tight_yaw"]
    for i, (f, sp) in enumerate(zip(frames, splits)):
        lines.append(f"{i:06d},{f.session},{f.scan},{f.t_s:.6f},{f.n_points},{len(f.boxes)},{sp}")
        for k, t, n, b, tight in f.boxes:
            boxes.append(f"{i:06d},{k},{t:.6f},{n}," + ",".join(f"{v:.6f}" for v in (*b, *tight)))
    _write_atomic(out / "frames.csv", "\n".join(lines) + "\n")
    _write_atomic(out / "boxes.csv", "\n".join(boxes) + "\n")
    for name in ("train", "val"):
        ids = [f"{i:06d}" for i, sp in enumerate(splits) if sp == name]
        _write_atomic(out / "ImageSets" / f"{name}.txt", "".join(f"{s}\n" for s in ids))


def _box_growth(frames: list[Written], enclose_returns: bool) -> dict:
    """What the label boxes are, and by how much (m, l / w / h) they exceed the tight boxes."""
    grow = np.array([b[3:6] - t[3:6] for f in frames for _, _, _, b, t in f.boxes]).reshape(-1, 3)
    return {"label_box": "grown to enclose the walker's returns" if enclose_returns else "tight (trajectory)",
            "growth_m": {"mean": grow.mean(0).round(4).tolist() if len(grow) else [0.0] * 3,
                         "max": grow.max(0).round(4).tolist() if len(grow) else [0.0] * 3}}


def _split_counts(frames: list[Written], splits: list[str]) -> dict[str, int]:
    """Frames listed per ImageSet, and those in none (no label box)."""
    listed = [sp for f, sp in zip(frames, splits) if f.boxes]
    return {"train": listed.count("train"), "val": listed.count("val"), "unlisted_no_labels": len(frames) - len(listed)}


def _export_frames(dataset_dir, min_points, val_fraction, progress, enclose_returns,
                   write) -> tuple[list[Written], list[str]]:
    """``write(i, frame)`` for every frame in turn, one scan in memory at a time; returns what the
    sidecars need of each and the frames' splits."""
    dataset_dir = Path(dataset_dir)
    done = []
    for i, f in enumerate(iter_frames(dataset_dir, min_points, progress, enclose_returns)):
        write(i, f)
        xyz = f.points[:, :3]
        bounds = np.stack([xyz.min(0), xyz.max(0)]) if len(xyz) else np.zeros((0, 3), np.float32)
        done.append(Written(f.session, f.scan, f.t_s, len(f.points), bounds, f.boxes, f.meta))
    return done, _splits(dataset_dir, [(f.session, f.scan) for f in done], val_fraction)


@one_writer
def export_kitti(dataset_dir, out_dir, min_points: int = 1, val_fraction: float = 0.2, progress=None,
                 enclose_returns: bool = True) -> dict:
    """Write the KITTI object layout for every scan of the dataset into ``out_dir`` (see the module
    docstring). Returns a summary (frames, labels, calib kinds) that is also written to export.json.
    ``enclose_returns``: label boxes grown to hold each walker's returns (:func:`scan_labels`)."""
    out = Path(out_dir)
    tr = out / "training"
    png_cache: dict[tuple[int, int], bytes] = {}
    kinds = {}

    def write(i: int, f: Frame) -> None:
        name = f"{i:06d}"
        T = np.asarray(f.meta["lidar"]["world_from_lidar"], float)
        P2, Tr, which = kitti_calib(f.meta, T)
        kinds[f.session] = which
        cam = f.meta.get("camera") or {}
        wh = (int(cam.get("width", 1280)), int(cam.get("height", 720)))
        _write_atomic(tr / "velodyne" / f"{name}.bin", np.ascontiguousarray(f.points, "<f4").tobytes())
        _write_atomic(tr / "label_2" / f"{name}.txt",
                      "".join(kitti_label_line(b, Tr, P2, wh) + "\n" for _, _, _, b, _ in f.boxes))
        calib = [f"P{j}: {_fmt(P2)}" for j in range(4)]
        calib += [f"R0_rect: {_fmt(np.eye(3))}", f"Tr_velo_to_cam: {_fmt(Tr)}",
                  f"Tr_imu_to_velo: {_fmt(np.c_[np.eye(3), np.zeros(3)])}"]
        _write_atomic(tr / "calib" / f"{name}.txt", "\n".join(calib) + "\n")
        if wh not in png_cache:
            png_cache[wh] = _png_placeholder(*wh)
        _write_atomic(tr / "image_2" / f"{name}.png", png_cache[wh])

    frames, splits = _export_frames(dataset_dir, min_points, val_fraction, progress, enclose_returns, write)
    _sidecars(out, frames, splits)
    summary = {"format": "kitti", "frames": len(frames), "labels": sum(len(f.boxes) for f in frames), "class": CLASS,
               "calib_camera": kinds, "min_points": min_points, **_box_growth(frames, enclose_returns),
               "label_time": "median firing time of the walker's points in the scan",
               "splits": _split_counts(frames, splits)}
    _write_atomic(out / "export.json", json.dumps(summary, indent=1) + "\n")
    return summary


def openpcdet_yaml(frames: list[Written], voxel_xy: float = 0.05, voxel_z: float = 0.1) -> str:
    """OpenPCDet custom-dataset settings for these scans: a point-cloud range that holds every point,
    label box and (when meta.json gives room.bounds_m) the whole room around the LIDAR (x, y symmetric,
    2·X / voxel_xy a multiple of 16; z spanning 40 voxels from just under the floor)."""
    pts = [f.bounds for f in frames] + [np.zeros((1, 3))]
    for f in frames:   # the label boxes and, when meta.json has them, the room's corners (floor included)
        pts += [box_corners(b) for _, _, _, b, _ in f.boxes]
        bounds = (f.meta.get("room") or {}).get("bounds_m")
        if bounds is not None:
            T = np.asarray(f.meta["lidar"]["world_from_lidar"], float)
            c = np.array([[x, y, z] for x in (bounds[0][0], bounds[1][0]) for y in (bounds[0][1], bounds[1][1])
                          for z in (bounds[0][2], bounds[1][2])], float)
            pts.append((c - T[:3, 3]) @ T[:3, :3])
    every = np.concatenate(pts)
    # x, y: symmetric (360°), 2·X / voxel_xy a multiple of 16 → X a multiple of 8 voxels
    unit = 8 * voxel_xy
    half = max(math.ceil(float(np.max(np.abs(every[:, :2]))) / unit), 1) * unit
    # z: 40 voxels, from just under the floor; a coarser voxel where the room is taller than that
    zlo = math.floor(float(every[:, 2].min()) / voxel_z) * voxel_z
    span = float(every[:, 2].max()) - zlo
    if span > 40 * voxel_z:
        voxel_z = math.ceil(span / 40 / 0.05) * 0.05
    zhi = zlo + 40 * voxel_z
    return f"""# OpenPCDet custom dataset settings written by avsim for a 360° indoor rig (docs/openpcdet.md)
DATASET: 'CustomDataset'
DATA_PATH: '../data/custom'
POINT_CLOUD_RANGE: [{-half:.2f}, {-half:.2f}, {zlo:.2f}, {half:.2f}, {half:.2f}, {zhi:.2f}]
# voxel-based models: VOXEL_SIZE [{voxel_xy}, {voxel_xy}, {voxel_z}] (PointRCNN uses points, no voxels)
MAP_CLASS_TO_KITTI: {{'Pedestrian': 'Pedestrian'}}
DATA_SPLIT: {{'train': train, 'test': val}}
INFO_PATH: {{'train': [custom_infos_train.pkl], 'test': [custom_infos_val.pkl]}}
POINT_FEATURE_ENCODING: {{
    encoding_type: absolute_coordinates_encoding,
    used_feature_list: ['x', 'y', 'z', 'intensity'],
    src_feature_list: ['x', 'y', 'z', 'intensity'],
}}
DATA_AUGMENTOR:
    DISABLE_AUG_LIST: ['placeholder']
    AUG_CONFIG_LIST:
        - NAME: gt_sampling
          USE_ROAD_PLANE: False
          DB_INFO_PATH: [custom_dbinfos_train.pkl]
          PREPARE: {{filter_by_min_points: ['Pedestrian:10']}}
          SAMPLE_GROUPS: ['Pedestrian:2']
          NUM_POINT_FEATURES: 4
          DATABASE_WITH_FAKELIDAR: False
          REMOVE_EXTRA_WIDTH: [0.0, 0.0, 0.0]
          LIMIT_WHOLE_SCENE: True
        - NAME: random_world_flip
          ALONG_AXIS_LIST: ['x', 'y']
        - NAME: random_world_rotation
          WORLD_ROT_ANGLE: [-3.14159265, 3.14159265]
        - NAME: random_world_scaling
          WORLD_SCALE_RANGE: [0.95, 1.05]
DATA_PROCESSOR:
    - NAME: mask_points_and_boxes_outside_range
      REMOVE_OUTSIDE_BOXES: True
    - NAME: sample_points
      NUM_POINTS: {{'train': 16384, 'test': 16384}}
    - NAME: shuffle_points
      SHUFFLE_ENABLED: {{'train': True, 'test': False}}
"""


@one_writer
def export_openpcdet(dataset_dir, out_dir, min_points: int = 1, val_fraction: float = 0.2,
                     progress=None, enclose_returns: bool = True) -> dict:
    """Write OpenPCDet's custom-dataset layout (points/*.npy, labels/*.txt, ImageSets/) and
    ``avsim_custom_dataset.yaml`` into ``out_dir``. Returns a summary, also written to export.json.
    ``enclose_returns``: label boxes grown to hold each walker's returns (:func:`scan_labels`)."""
    import io

    out = Path(out_dir)

    def write(i: int, f: Frame) -> None:
        name = f"{i:06d}"
        buf = io.BytesIO()
        np.save(buf, np.ascontiguousarray(f.points, "<f4"))
        _write_atomic(out / "points" / f"{name}.npy", buf.getvalue())
        _write_atomic(out / "labels" / f"{name}.txt",
                      "".join(" ".join(f"{v:.4f}" for v in b) + f" {CLASS}\n" for _, _, _, b, _ in f.boxes))

    frames, splits = _export_frames(dataset_dir, min_points, val_fraction, progress, enclose_returns, write)
    n_labels = sum(len(f.boxes) for f in frames)
    _sidecars(out, frames, splits)
    _write_atomic(out / "avsim_custom_dataset.yaml", openpcdet_yaml(frames))
    summary = {"format": "openpcdet-custom", "frames": len(frames), "labels": n_labels, "class": CLASS,
               "min_points": min_points, **_box_growth(frames, enclose_returns),
               "label_time": "median firing time of the walker's points in the scan",
               "splits": _split_counts(frames, splits)}
    _write_atomic(out / "export.json", json.dumps(summary, indent=1) + "\n")
    return summary
