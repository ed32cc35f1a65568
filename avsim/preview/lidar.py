"""Bird's-eye view of one LIDAR scan: points coloured by instance, with the label boxes.

Boxes are the same as the exports' (:mod:`avsim.io.scan_labels`): each walker seen in the scan, its trajectory
box at the median firing time of its points, in the LIDAR frame. Needs matplotlib (the preview extra).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from ..config import ConfigError
from ..dataset import META
from ..geometry import box_corners, to_frame
from ..io.files import read_json, read_rows, safe_join
from ..io.scan_labels import ExportError, Trajectories, scan_labels
from ..io.scans import read_scan

BACKGROUND = (0.62, 0.62, 0.62)


def _color(k: int):
    import matplotlib

    return matplotlib.colormaps["tab10"](k % 10)


def bev_png(session_dir, scan_index: int, out_png, extent_m: float | None = None) -> Path:
    """Draw scan ``scan_index`` of the session in ``session_dir`` from above into ``out_png``.

    x forward (up the page), y left (to the left), LIDAR frame, metres. Points: grey background, one
    colour per walker (instance − 1). Boxes: the label boxes with a line from the centre along the
    heading; the room outline when meta.json has room.bounds_m. Returns the path written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sdir = Path(session_dir)
    rows = [r for r in read_rows(sdir / "lidar.csv", ExportError) if r.get("scan", "").strip() == str(int(scan_index))]
    if not rows:
        raise ConfigError(f"scan_index: scan {scan_index} is not in {sdir / 'lidar.csv'}")
    row = rows[0]
    meta = {}
    if (sdir / META).is_file():
        meta = read_json(sdir / META, ExportError)
    scan = read_scan(safe_join(sdir, row.get("file", ""), f"{sdir / 'lidar.csv'}: file", ExportError), meta.get("lidar"))
    t_s = float(row["t_s"])
    ok = scan["range"] > 0
    x, y, inst = scan["x"][ok], scan["y"][ok], scan["instance"][ok]
    T = np.asarray((meta.get("lidar") or {}).get("world_from_lidar", np.eye(4)), dtype=float)
    boxes = []
    if (sdir / "trajectory.csv").is_file():
        try:
            boxes = scan_labels(scan, t_s, Trajectories.read(sdir / "trajectory.csv"), T)
        except ExportError:
            boxes = []

    fig, ax = plt.subplots(figsize=(7, 7), dpi=110)
    # Page: x forward up, y left to the left → plot (−y, x).
    bg = inst == 0
    ax.scatter(-y[bg], x[bg], s=0.3, c=[BACKGROUND], linewidths=0, rasterized=True)
    for k in np.unique(inst[~bg]):
        m = inst == k
        ax.scatter(-y[m], x[m], s=1.5, color=_color(int(k) - 1), linewidths=0, label=f"walker {int(k) - 1}")
    for k, t_label, n, box, _ in boxes:
        c = box_corners(box)[[0, 1, 2, 3, 0]]           # the bottom face, in order
        ax.plot(-c[:, 1], c[:, 0], color=_color(k), lw=1.2)
        hx, hy = box[0] + 0.5 * box[3] * math.cos(box[6]), box[1] + 0.5 * box[3] * math.sin(box[6])
        ax.plot([-box[1], -hy], [box[0], hx], color=_color(k), lw=1.2)
        ax.annotate(f"{k}: {n} pts", (-box[1], box[0]), fontsize=7, color=_color(k),
                    xytext=(4, 4), textcoords="offset points")
    bounds = (meta.get("room") or {}).get("bounds_m")
    if bounds is not None:
        (x0, y0, _), (x1, y1, _) = bounds
        corners = np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0], [x0, y0, 0]], float)
        local = to_frame(T, corners)
        ax.plot(-local[:, 1], local[:, 0], color="k", lw=0.6, ls=":")
    ax.plot([0], [0], marker="^", color="k", ms=6)
    if extent_m is None:
        extent_m = float(np.max(np.abs(np.r_[x, y]))) * 1.05 if len(x) else 5.0
    ax.set_xlim(-extent_m, extent_m)
    ax.set_ylim(-extent_m, extent_m)
    ax.set_aspect("equal")
    ax.set_xlabel("−y (m, LIDAR frame: left is +y)")
    ax.set_ylabel("x (m, forward)")
    ax.set_title(f"{sdir.name} scan {int(scan_index)} at t = {t_s:.2f} s: {int(ok.sum())} points")
    if (~bg).any():
        ax.legend(loc="upper right", fontsize=7, markerscale=4)
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}.png")
    try:
        fig.savefig(tmp, format="png")
        os.replace(tmp, out)
    finally:
        plt.close(fig)
        if tmp.exists():
            tmp.unlink()
    return out
