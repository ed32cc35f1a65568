"""Checks across fields: the rig inside the room, and room enough to walk around it."""

from __future__ import annotations

import math

from .core import ConfigError


def check_scene(cfg) -> None:
    """Raise :class:`ConfigError` naming the field when the scene cannot be simulated."""
    (x0, y0, _), (x1, y1, z1) = cfg.room.bounds_m

    def inside(name: str, x: float, y: float, z: float) -> None:
        if not (x0 < x < x1 and y0 < y < y1 and 0.0 < z < z1):
            raise ConfigError(f"{name}: position ({x:.3f}, {y:.3f}, {z:.3f}) m is outside the room "
                              f"x in ({x0:.3f}, {x1:.3f}), y in ({y0:.3f}, {y1:.3f}), "
                              f"z in (0, {z1:.3f})")

    m = cfg.mics
    for i in range(4):
        az = math.radians(m.yaw_deg) + i * math.pi / 2
        inside(f"mics (mic {i}; mics.radius_m / mics.height_m)", m.radius_m * math.cos(az),
               m.radius_m * math.sin(az), m.height_m)
    inside("camera (camera.x_m / y_m / height_m)", cfg.camera.x_m, cfg.camera.y_m, cfg.camera.height_m)
    inside("lidar (lidar.x_m / y_m / height_m)", cfg.lidar.x_m, cfg.lidar.y_m, cfg.lidar.height_m)
    w = cfg.walkers
    if w.rig_keepout_radius_m <= m.radius_m:
        raise ConfigError(f"walkers.rig_keepout_radius_m: {w.rig_keepout_radius_m} must exceed "
                          f"mics.radius_m ({m.radius_m}) so walkers stay clear of the microphones")
    # A walker must be able to circle the rig: between keep-out and the walls' margin there must be
    # a corridor on every side.
    corridor = min(-x0, x1, -y0, y1) - w.wall_margin_m - w.rig_keepout_radius_m
    if corridor < 0.3 - 1e-9:
        raise ConfigError(
            f"room (room.length_x_m / width_y_m / center_*): too small to walk around the rig: the "
            f"corridor between walkers.rig_keepout_radius_m ({w.rig_keepout_radius_m}) and "
            f"walkers.wall_margin_m ({w.wall_margin_m}) is {corridor:.2f} m; at least 0.30 m is needed")
    if z1 < w.height_range_m[1] + 0.1:
        raise ConfigError(f"room.height_z_m: {z1} m is too low for walkers up to "
                          f"{w.height_range_m[1]} m tall (walkers.height_range_m)")
