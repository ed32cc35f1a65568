"""A contact sheet of camera frames with each walker's projected 3D box and mask outline drawn on.

Reads only a written session: ``meta.json`` (camera K, world_from_camera, distortion),
``camera.csv`` (frames, files, 2D labels), the frame and mask files, and ``trajectory.csv`` (3D boxes,
world frame; interpolated to each frame's time).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..config import DatasetError
from ..dataset import META
from ..io.files import read_json, read_rows, safe_join
from ..io.scan_labels import Trajectories

COLORS = ((255, 64, 64), (64, 200, 255), (255, 210, 0), (120, 255, 90), (255, 90, 255), (255, 150, 40))


def _box_edges_2d(box: np.ndarray, K: np.ndarray, T: np.ndarray, dist: np.ndarray) -> list:
    """Pixel segments of the box's 12 edges, clipped to the camera's near plane (z > 5 cm)."""
    from ..geometry import BOX_EDGES, box_corners, distort, to_frame
    pc = to_frame(T, box_corners(box))
    segs = []
    for i, j in BOX_EDGES:
        a, b = pc[i].copy(), pc[j].copy()
        near = 0.05
        if a[2] < near and b[2] < near:
            continue
        if a[2] < near:
            a = a + (near - a[2]) / (b[2] - a[2]) * (b - a)
        if b[2] < near:
            b = b + (near - b[2]) / (a[2] - b[2]) * (a - b)
        pts = np.linspace(a, b, 24)  # sampled, so that distortion bends the edge
        xy = pts[:, :2] / pts[:, 2:3]
        # the lens polynomial holds near the image only (far outside it folds rays back in): draw the
        # parts of the edge within 1.5 × the image's half-extent in the pinhole
        near_image = np.all(np.abs(xy) <= 1.5 * K[:2, 2] / np.diag(K)[:2], axis=1)
        if np.any(dist):
            xy = distort(xy, dist)
        uv = xy * np.diag(K)[:2] + K[:2, 2]
        runs = np.split(np.arange(len(uv)), np.flatnonzero(np.diff(near_image.astype(int))) + 1)
        segs += [[tuple(p) for p in uv[r]] for r in runs if near_image[r[0]] and len(r) > 1]
    return segs


def _outline(mask: np.ndarray, label: int) -> np.ndarray:
    m = mask == label
    edge = np.zeros_like(m)
    edge[1:, :] |= m[1:, :] != m[:-1, :]
    edge[:, 1:] |= m[:, 1:] != m[:, :-1]
    return edge & m


def contact_sheet(session_dir, out_png, n: int = 12, columns: int = 4, thumb_width: int = 400) -> Path:
    """Write a grid of ``n`` frames spread over the session (frames with a walker in view first) with
    mask outlines and projected 3D boxes per walker (colour = walker), and a caption per frame
    (frame, time, lighting; per walker: visible fraction, in-view flag). Dark sessions are shown with a
    display gain, stated in the caption. Returns the PNG's path."""
    from PIL import Image, ImageDraw

    session_dir, out_png = Path(session_dir), Path(out_png)
    meta = read_json(session_dir / META)
    cam = meta["camera"]
    K, T = np.array(cam["K"]), np.array(cam["world_from_camera"])
    dist = np.array(cam.get("distortion", {}).get("coeffs", [0.0] * 5))
    rows = read_rows(session_dir / "camera.csv")
    traj_path = session_dir / "trajectory.csv"
    traj = Trajectories.read(traj_path) if traj_path.exists() else None
    if not rows:
        raise DatasetError(f"{session_dir / 'camera.csv'}: no frames")
    n_w = sum(1 for c in rows[0] if c.endswith("_in_view"))
    seen = [i for i, r in enumerate(rows) if any(int(r[f"w{k}_pixels"]) > 0 for k in range(n_w))]
    pool = seen if len(seen) >= n else list(range(len(rows)))
    pick = sorted(set(np.linspace(0, len(pool) - 1, min(n, len(pool))).round().astype(int)))
    chosen = [rows[pool[i]] for i in pick]
    tiles = []
    for r in chosen:
        img = np.asarray(Image.open(safe_join(session_dir, r["file"], "camera.csv file")).convert("RGB"))
        mask = np.asarray(Image.open(safe_join(session_dir, r["mask_file"], "camera.csv mask_file")))
        gain = 1.0
        if img.mean() < 25:  # a dark frame: stretch for display only
            gain = float(min(32.0, 100.0 / max(img.mean(), 0.5)))
            img = np.clip(img.astype(float) * gain, 0, 255).astype(np.uint8)
        scale = thumb_width / img.shape[1]
        size = (thumb_width, max(1, round(img.shape[0] * scale)))
        pil = Image.fromarray(img).resize(size, Image.Resampling.BILINEAR)
        small = np.asarray(Image.fromarray(mask).resize(size, Image.Resampling.NEAREST))
        arr = np.asarray(pil).copy()
        for k in range(n_w):  # mask outlines, drawn at the thumbnail's resolution
            arr[_outline(small, k + 1)] = COLORS[k % len(COLORS)]
        pil = Image.fromarray(arr)
        draw = ImageDraw.Draw(pil)
        boxes = {k: traj.at(k, float(r["t_s"])) for k in traj.t} if traj else {}
        for k, box in boxes.items():
            for seg in _box_edges_2d(box, K, T, dist):
                draw.line([(u * scale, v * scale) for u, v in seg], fill=COLORS[k % len(COLORS)], width=1)
        caption = f"#{r['frame']} t={float(r['t_s']):.2f}s {cam.get('lighting', '')}"
        if gain != 1.0:
            caption += f" (display x{gain:.0f})"
        labels = " ".join(f"w{k}:{float(r[f'w{k}_visible']):.2f}{'*' if r[f'w{k}_in_view'] == '1' else ''}"
                          for k in range(n_w))
        tile = Image.new("RGB", (thumb_width, pil.height + 30), (20, 20, 20))
        tile.paste(pil, (0, 0))
        td = ImageDraw.Draw(tile)
        td.text((4, pil.height + 2), caption, fill=(230, 230, 230))
        td.text((4, pil.height + 15), labels + "  (visible fraction, * = in view)", fill=(180, 180, 180))
        tiles.append(tile)
    cols = min(columns, len(tiles))
    rows_n = math.ceil(len(tiles) / cols)
    th = max(t.height for t in tiles)
    sheet = Image.new("RGB", (cols * thumb_width + (cols - 1) * 4, rows_n * th + (rows_n - 1) * 4), (0, 0, 0))
    for i, tile in enumerate(tiles):
        sheet.paste(tile, ((i % cols) * (thumb_width + 4), (i // cols) * (th + 4)))
    out_png.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(out_png)
    return out_png
