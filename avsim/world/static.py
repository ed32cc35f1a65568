"""The static scene as plain data: the rig's parts (room surfaces come from ``cfg.room.bounds_m``).

Camera and LIDAR build their geometry from these same parts, so both sensors see one rig.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..config import SceneConfig
from ..geometry import mic_positions


@dataclass(frozen=True)
class StaticPart:
    """A box or an upright cylinder, world frame.

    ``kind`` "box": ``half_m`` (3,) half extents along the box axes, rotated by ``yaw_rad`` about z.
    ``kind`` "cylinder": axis along z; ``half_m`` = (radius, radius, half height).
    """

    name: str
    kind: str
    center_m: tuple[float, float, float]
    half_m: tuple[float, float, float]
    yaw_rad: float = 0.0
    rgb: tuple[float, float, float] = (0.2, 0.2, 0.2)
    reflectivity: float = 0.1  # diffuse reflectance at the LIDAR's wavelength, 0..1


def rig_parts(cfg: SceneConfig) -> list[StaticPart]:
    """The rig: a mast from the floor to the LIDAR, the four mic arms with capsules, camera, LIDAR."""
    mics = mic_positions(cfg)
    lid, cam = cfg.lidar, cfg.camera
    top = lid.height_m - 0.04
    parts = [StaticPart("mast", "cylinder", (lid.x_m, lid.y_m, top / 2), (0.02, 0.02, top / 2),
                        rgb=(0.15, 0.15, 0.16), reflectivity=0.08)]
    for i, m in enumerate(mics):
        r = math.hypot(m[0] - lid.x_m, m[1] - lid.y_m)
        yaw = math.atan2(m[1] - lid.y_m, m[0] - lid.x_m)
        mid = ((m[0] + lid.x_m) / 2, (m[1] + lid.y_m) / 2, m[2] - 0.02)
        parts.append(StaticPart(f"mic_arm_{i}", "box", mid, (r / 2, 0.01, 0.01), yaw,
                                rgb=(0.55, 0.55, 0.58), reflectivity=0.3))
        parts.append(StaticPart(f"mic_{i}", "cylinder", tuple(m), (0.011, 0.011, 0.015),
                                rgb=(0.05, 0.05, 0.05), reflectivity=0.05))
    if cam.height_m < top:  # a short arm from the mast to the camera
        parts.append(StaticPart("camera_body", "box", (cam.x_m - 0.013, cam.y_m, cam.height_m),
                                (0.013, 0.062, 0.013), math.radians(cam.yaw_deg),
                                rgb=(0.1, 0.1, 0.1), reflectivity=0.1))
    parts.append(StaticPart("lidar_body", "cylinder", (lid.x_m, lid.y_m, lid.height_m - 0.02),
                            (0.043, 0.043, 0.037), rgb=(0.25, 0.25, 0.27), reflectivity=0.2))
    return parts


def room_planes(cfg: SceneConfig) -> list[tuple[str, np.ndarray, float]]:
    """The six room surfaces as (name, inward unit normal n, offset d) with n·x = d on the surface."""
    (x0, y0, z0), (x1, y1, z1) = cfg.room.bounds_m
    return [("floor", np.array([0, 0, 1.0]), z0), ("ceiling", np.array([0, 0, -1.0]), -z1),
            ("wall_x_min", np.array([1.0, 0, 0]), x0), ("wall_x_max", np.array([-1.0, 0, 0]), -x1),
            ("wall_y_min", np.array([0, 1.0, 0]), y0), ("wall_y_max", np.array([0, -1.0, 0]), -y1)]
