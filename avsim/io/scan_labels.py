"""A dataset's LIDAR scans with their label boxes: what the LIDAR exports (:mod:`avsim.io.kitti`,
:mod:`avsim.io.openpcdet`) and ``avsim preview`` write.

Both exports read a dataset folder (``dataset.json`` → sessions, each with ``meta.json``, ``trajectory.csv``,
``lidar.csv`` and ``lidar/NNNNNN.npz`` or ``.npy``) and number the scans of all sessions 000000, 000001, … in
session order; ``frames.csv`` maps a frame back to (session, scan) and ``boxes.csv`` lists every label box
in the LIDAR frame with the time it was taken at.

Label time: a walker's box is the trajectory's box interpolated (linearly; yaw unwrapped) at the *median
firing time of the columns where that walker was seen* in the scan (scan start + median t_offset of its
points), so the box sits on its points even for a fast walker in a rotating scan; walkers with fewer than
``min_points`` points in a scan get no label in it.

Every path read from the dataset (session folders, scan files) is untrusted: it must resolve inside the
dataset folder (resp. the session folder) or the export stops with an error naming the file and field.
Outputs are written under a temporary name and renamed.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import DatasetError
from ..dataset import META
from ..geometry import boxes_to_frame
from .files import read_json, read_rows, safe_join, write_text
from .scans import read_scan

CLASS = "Pedestrian"
#: KITTI's camera-from-LIDAR rotation: camera x = −LIDAR y, camera y = −LIDAR z, camera z = LIDAR x.


class ExportError(DatasetError):
    """The dataset cannot be exported; the message names the file and field."""


@dataclass
class Trajectories:
    """Per walker: times (n,) and world boxes (n, 7) x, y, z, l, w, h, yaw, sorted by time."""

    t: dict[int, np.ndarray]
    box: dict[int, np.ndarray]

    @classmethod
    def read(cls, path: Path) -> Trajectories:
        rows = read_rows(path, ExportError)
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
        tight = boxes_to_frame(world_from_lidar, traj.at(k - 1, t_label))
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

    sessions = [(sid, sdir, read_json(sdir / META, ExportError)) for sid, sdir in session_dirs(dataset_dir)]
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
        for row in read_rows(sdir / "lidar.csv", ExportError):
            try:
                scan_idx, t_s = int(row["scan"]), float(row["t_s"])
            except (KeyError, ValueError):
                raise ExportError(f"{sdir / 'lidar.csv'}: scan, t_s: expected numbers, got {row}") from None
            path = safe_join(sdir, row.get("file", ""), f"{sdir / 'lidar.csv'}: file", ExportError)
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


def frame_splits(dataset_dir: Path, frames: list[tuple[str, int]], val_fraction: float) -> list[str]:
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
            for r in read_rows(samples, ExportError):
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


def write_sidecars(out: Path, frames: list[Written], splits: list[str]) -> None:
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
    write_text(out / "frames.csv", "\n".join(lines) + "\n")
    write_text(out / "boxes.csv", "\n".join(boxes) + "\n")
    for name in ("train", "val"):
        ids = [f"{i:06d}" for i, sp in enumerate(splits) if sp == name]
        write_text(out / "ImageSets" / f"{name}.txt", "".join(f"{s}\n" for s in ids))


def box_growth(frames: list[Written], enclose_returns: bool) -> dict:
    """What the label boxes are, and by how much (m, l / w / h) they exceed the tight boxes."""
    grow = np.array([b[3:6] - t[3:6] for f in frames for _, _, _, b, t in f.boxes]).reshape(-1, 3)
    return {"label_box": "grown to enclose the walker's returns" if enclose_returns else "tight (trajectory)",
            "growth_m": {"mean": grow.mean(0).round(4).tolist() if len(grow) else [0.0] * 3,
                         "max": grow.max(0).round(4).tolist() if len(grow) else [0.0] * 3}}


def split_counts(frames: list[Written], splits: list[str]) -> dict[str, int]:
    """Frames listed per ImageSet, and those in none (no label box)."""
    listed = [sp for f, sp in zip(frames, splits) if f.boxes]
    return {"train": listed.count("train"), "val": listed.count("val"), "unlisted_no_labels": len(frames) - len(listed)}


def export_frames(dataset_dir, min_points, val_fraction, progress, enclose_returns,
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
    return done, frame_splits(dataset_dir, [(f.session, f.scan) for f in done], val_fraction)
