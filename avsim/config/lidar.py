"""The rotating 64-beam LIDAR (Ouster-style)."""

from __future__ import annotations

from dataclasses import dataclass

from .core import param


@dataclass(frozen=True)
class LidarConfig:
    enabled: bool = param(True, doc="cast LIDAR scans")
    beams: int = param(64, 1, 256)
    vfov_deg: float = param(45.0, 1.0, 120.0, doc="uniform beam spread, centred on the horizon")
    columns: int = param(1024, choices=(512, 1024, 2048))
    rate_hz: float = param(10.0, choices=(10.0, 20.0))
    x_m: float = param(0.0, -5.0, 5.0)
    y_m: float = param(0.0, -5.0, 5.0)
    height_m: float = param(1.4, 0.05, 5.0, doc="optical centre above the floor")
    yaw_deg: float = param(0.0, -180.0, 180.0)
