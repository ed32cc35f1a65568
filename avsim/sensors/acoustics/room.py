"""The room the engine is built from: :class:`RoomSpec`, plain data (hashable, so engines are cached), and
:func:`room_spec`, which reads it from a scene."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

WALL_NAMES = ("west", "east", "south", "north", "floor", "ceiling")  # x0, x1, y0, y1, z0, z1


@dataclass(frozen=True)
class RoomSpec:
    """Plain-data room description the engine is built from (hashable, so engines are cached).

    size_m : (3,) float, room extent along x, y, z; origin_m : (3,) float, world position of the room
    corner (xmin, ymin, 0); materials : 6 pyroomacoustics material names, flat energy absorptions or
    ((centre Hz, absorption), ...) octave-band tables (west, east, south, north, floor, ceiling).
    """

    size_m: tuple
    origin_m: tuple
    materials: tuple
    fs_hz: int
    c_mps: float = 343.0
    order: int = 3
    air_absorption: bool = True
    late_tail: bool = True
    split_s: float = 0.1
    tail_max_s: float = 4.0
    tail_floor_db: float = -80.0
    n_realizations: int = 16
    mic_positions_m: tuple = ()  # (M, 3) nominal positions, world frame: the tail's coherence
    tail_seed: int = 0
    source_height_m: float = 0.005  # typical source height (footsteps): sets the tail's floor coherence
    calibration_sources: int = 6  # footstep spots the late tail is calibrated on (one mic each)
    walk_annulus_m: tuple = (0.9, 0.55)  # where footsteps are: rig keep-out radius, walkers' wall margin
    calib_max_s: float = 1.2  # longest time the tail's exact image sum runs to (then extrapolated)
    calib_stop_db: float = 40.0  # ... or until every band is this far below its peak


def room_spec(cfg, positions_m: np.ndarray | None = None, **over) -> RoomSpec:
    """The :class:`RoomSpec` of a :class:`~avsim.config.SceneConfig` (keyword overrides win)."""
    from avsim.geometry import mic_positions

    r, a = cfg.room, cfg.audio
    (x0, y0, _), _ = r.bounds_m
    mats = (r.wall_material,) * 4 + (r.floor_material, r.ceiling_material)
    if r.sabine_rt60_s > 0:  # one flat absorption everywhere (pyroomacoustics takes a number as a material)
        mats = (round(r.sabine_absorption(float(a.speed_of_sound_mps)), 12),) * 6
    elif any(r.band_absorption):
        from avsim.config.room import BAND_ABSORPTION_HZ

        # the last band's value again an octave up: pyroomacoustics would extrapolate the slope
        mats = (tuple(zip((*BAND_ABSORPTION_HZ, 2 * BAND_ABSORPTION_HZ[-1]),
                          (*r.band_absorption, r.band_absorption[-1]))),) * 6
    pos = mic_positions(cfg) if positions_m is None else positions_m
    kw: dict = dict(size_m=(r.length_x_m, r.width_y_m, r.height_z_m), origin_m=(x0, y0, 0.0), materials=mats,
              fs_hz=int(cfg.mics.fs_hz), c_mps=float(a.speed_of_sound_mps), order=int(a.ism_order),
              air_absorption=bool(a.air_absorption), late_tail=bool(a.late_tail),
              split_s=float(a.tail_split_s), tail_max_s=float(a.tail_max_s),
              mic_positions_m=tuple(map(tuple, np.round(np.asarray(pos, float), 9))),
              source_height_m=float(a.footstep_source_height_m),
              walk_annulus_m=(float(cfg.walkers.rig_keepout_radius_m), float(cfg.walkers.wall_margin_m)))
    kw.update(over)
    return RoomSpec(**kw)
