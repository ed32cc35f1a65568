"""The label tables a session writes from its World beside ``samples.csv`` (:mod:`avsim.samples`):
``trajectory.csv`` (every walker's box, pelvis and gait state on a fixed clock) and ``footsteps.csv`` (each
foot contact with its direct-path arrival at every mic). DATASET.md lists their columns."""

from __future__ import annotations

import math

import numpy as np

from .geometry import arrival_times, mic_positions
from .samples import BOX_COLUMNS
from .world import World


def trajectory_columns(world: World) -> dict[str, np.ndarray]:
    """Boxes of every walker at ``walkers.trajectory_rate_hz`` (world frame), plus the pelvis ground
    point (the walker's smooth position) and whether it is walking."""
    rate = world.cfg.walkers.trajectory_rate_hz
    t = np.arange(int(math.floor(world.duration_s * rate + 1e-9)) + 1) / rate
    names = ("walker", "t_s", *BOX_COLUMNS, "pelvis_x", "pelvis_y", "walking")
    cols: dict[str, list] = {k: [] for k in names}
    for w in world.walkers:
        box = w.box(t)
        pelvis = w.pelvis(t)[0]
        cols["pelvis_x"].append(pelvis[:, 0])
        cols["pelvis_y"].append(pelvis[:, 1])
        cols["walker"].append(np.full(len(t), w.index))
        cols["t_s"].append(t)
        for j, name in enumerate(BOX_COLUMNS):
            cols[name].append(box[:, j])
        cols["walking"].append(np.interp(t, w.track.t_s, w.track.walking.astype(float)) > 0.5)
    return {k: np.concatenate(v) for k, v in cols.items()}


def footstep_columns(world: World) -> dict[str, np.ndarray]:
    """Foot contacts with their geometric direct-path arrival time at each mic."""
    fs = world.footsteps()
    mics = mic_positions(world.cfg)
    c = world.cfg.audio.speed_of_sound_mps
    cols = {"walker": fs["walker"], "foot": fs["foot"], "kind": fs["kind"], "t_s": fs["t_s"],
            "x": fs["pos_m"][:, 0], "y": fs["pos_m"][:, 1], "z": fs["pos_m"][:, 2]}
    arrival = arrival_times(fs["t_s"], fs["pos_m"], mics, c)
    for m in range(len(mics)):
        cols[f"t_arrival_mic{m}"] = arrival[:, m]
    cols["level_db"] = fs["level_db"]
    return cols


def footstep_formats(columns) -> dict[str, str]:
    """footsteps.csv's number formats: times to the nanosecond (``t_s`` and every mic's arrival)."""
    return {name: "%.9f" for name in columns if name == "t_s" or name.startswith("t_arrival_mic")}
