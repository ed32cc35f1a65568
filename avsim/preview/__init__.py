"""Pictures of a generated dataset (``avsim preview``): a top-down map per session (room, rig, camera wedge,
occluders, walks, steps) here; camera contact sheets with the label boxes (:mod:`.camera`), LIDAR bird's-eye
views (:mod:`.lidar`) and the one-page HTML report (:mod:`.report`, ``--html``)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..dataset import MANIFEST, META
from ..io.files import read_csv, read_json


def _sessions(path: Path) -> list[Path]:
    """The session folders of a dataset, or a session folder itself (:func:`avsim.dataset.session_dirs`)."""
    from ..dataset import session_dirs

    return [d for _, d, _ in session_dirs(path, session_ok=True)]


def map_png(session_dir: Path, out_png: Path) -> Path:
    """Top-down map of one session: room, rig, camera field of view, trajectories, footsteps by foot."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Polygon, Rectangle, Wedge

    from ..config.occluders import Occluder

    meta = read_json(session_dir / META)
    traj = read_csv(session_dir / "trajectory.csv")
    steps = read_csv(session_dir / "footsteps.csv")
    (x0, y0, _), (x1, y1, _) = meta["room"]["bounds_m"]
    fig, ax = plt.subplots(figsize=(9, 9 * (y1 - y0) / (x1 - x0) + 0.8), dpi=110)
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, lw=2, color="0.2"))
    cam = np.array(meta["camera"]["world_from_camera"])
    K = np.array(meta["camera"]["K"])
    hfov = 2 * math.degrees(math.atan((meta["camera"]["width"] / 2) / K[0, 0]))
    axis = cam[:3, 2]
    yaw = math.degrees(math.atan2(axis[1], axis[0]))
    reach = math.hypot(x1 - x0, y1 - y0)
    ax.add_patch(Wedge((float(cam[0, 3]), float(cam[1, 3])), reach, yaw - hfov / 2, yaw + hfov / 2, color="gold", alpha=0.18,
                       label=f"camera view ({hfov:.0f}°)"))
    keep = meta["config"]["walkers"]["rig_keepout_radius_m"]
    ax.add_patch(Circle((0, 0), keep, fill=False, ls=":", color="0.5", label="rig keep-out"))
    mics = np.array(meta["mics"]["positions_m"])
    gap = min((np.linalg.norm(a[:2] - b[:2]) for i, a in enumerate(mics) for b in mics[i + 1:]), default=1.0)
    if gap >= 0.15:  # a label per mic where they do not overlap at this scale
        ax.plot(mics[:, 0], mics[:, 1], "ks", ms=6, label="microphones")
        for i, m in enumerate(mics):
            ax.annotate(f"mic{i}", m[:2], textcoords="offset points", xytext=(4, 4), fontsize=8)
    else:  # a compact array: its capsules as dots, one label
        reach = float(np.max(np.hypot(mics[:, 0], mics[:, 1])))
        ax.plot(mics[:, 0], mics[:, 1], "k.", ms=3, label=f"{len(mics)} microphones (within {reach * 100:.0f} cm)")
    lid = np.array(meta["lidar"]["world_from_lidar"])
    ax.plot(*lid[:2, 3], "o", color="purple", ms=8, label="LIDAR")
    ax.plot(*cam[:2, 3], "^", color="darkorange", ms=9, label="camera")
    occ = meta["config"].get("occluders", {})
    for i, d in enumerate(list(occ.get("placed", [])) + list(occ.get("drawn", []))):
        o = Occluder(**{**d, "rgb": tuple(d["rgb"])})
        ax.add_patch(Polygon(o.corners(), closed=True, facecolor=o.rgb, edgecolor="0.15", lw=1.2, alpha=0.85,
                             label="occluders (kind, height)" if i == 0 else None))
        ax.annotate(f"{o.kind} {o.height_m:.2f} m", (o.x_m, o.y_m), ha="center", va="center", fontsize=6,
                    color="white" if sum(o.rgb) < 1.5 else "black")
    colors = plt.get_cmap("tab10")
    for k in np.unique(traj["walker"]).astype(int):
        sel = traj["walker"] == k
        ax.plot(traj["x"][sel], traj["y"][sel], "-", lw=0.8, color=colors(k % 10), alpha=0.55,
                label=f"walker {k} path")
        paused = sel & (traj["walking"] < 0.5)
        ax.plot(traj["x"][paused], traj["y"][paused], ".", ms=3, color=colors(k % 10), alpha=0.6)
    heel = steps["kind"] == "heel"
    for foot, color in (("L", "tab:blue"), ("R", "tab:red")):
        sel = heel & (steps["foot"] == foot)
        ax.plot(steps["x"][sel], steps["y"][sel], "o", ms=2.5, color=color, alpha=0.7,
                label=f"{'left' if foot == 'L' else 'right'} heel strikes")
    dur = meta["duration_s"]
    ax.set_title(f"{session_dir.name}: {len(np.unique(traj['walker']))} walker(s), {dur:.0f} s, "
                 f"{int(heel.sum())} steps — top view (x forward, y left)")
    ax.set_xlim(x0 - 0.2, x1 + 0.2)
    ax.set_ylim(y0 - 0.2, y1 + 0.2)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="upper left", fontsize=7, ncol=2, framealpha=0.85)
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png)
    plt.close(fig)
    return out_png


def preview(path: Path, out: Path | None = None) -> list[Path]:
    """Write the preview PNGs for a dataset or session folder; returns their paths."""
    path = Path(path)
    sessions = _sessions(path)
    out = Path(out) if out else (path / "preview" if (path / MANIFEST).is_file()
                                 else path.parent / "preview")
    return [map_png(s, out / f"{s.name}_map.png") for s in sessions]
