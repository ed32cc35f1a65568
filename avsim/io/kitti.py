"""The KITTI object format export of the LIDAR scans (``avsim export kitti``); the scans and their label
boxes come from :mod:`avsim.io.scan_labels`.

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
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..geometry import box_corners, invert
from .files import one_writer, write_bytes, write_text
from .scan_labels import CLASS, Frame, box_growth, export_frames, split_counts, write_sidecars

KITTI_CAM_FROM_LIDAR = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


DEFAULT_K = np.array([[640.0, 0.0, 639.5], [0.0, 640.0, 359.5], [0.0, 0.0, 1.0]])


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
            cfl = (invert(wfc) @ np.vstack([np.asarray(world_from_lidar)[:3], [0, 0, 0, 1]]))[:3]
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
        write_bytes(tr / "velodyne" / f"{name}.bin", np.ascontiguousarray(f.points, "<f4").tobytes())
        write_text(tr / "label_2" / f"{name}.txt",
                      "".join(kitti_label_line(b, Tr, P2, wh) + "\n" for _, _, _, b, _ in f.boxes))
        calib = [f"P{j}: {_fmt(P2)}" for j in range(4)]
        calib += [f"R0_rect: {_fmt(np.eye(3))}", f"Tr_velo_to_cam: {_fmt(Tr)}",
                  f"Tr_imu_to_velo: {_fmt(np.c_[np.eye(3), np.zeros(3)])}"]
        write_text(tr / "calib" / f"{name}.txt", "\n".join(calib) + "\n")
        if wh not in png_cache:
            png_cache[wh] = _png_placeholder(*wh)
        write_bytes(tr / "image_2" / f"{name}.png", png_cache[wh])

    frames, splits = export_frames(dataset_dir, min_points, val_fraction, progress, enclose_returns, write)
    write_sidecars(out, frames, splits)
    summary = {"format": "kitti", "frames": len(frames), "labels": sum(len(f.boxes) for f in frames), "class": CLASS,
               "calib_camera": kinds, "min_points": min_points, **box_growth(frames, enclose_returns),
               "label_time": "median firing time of the walker's points in the scan",
               "splits": split_counts(frames, splits)}
    write_text(out / "export.json", json.dumps(summary, indent=1) + "\n")
    return summary
