"""The RGB camera (RealSense D455 colour defaults)."""

from __future__ import annotations

from dataclasses import dataclass

from .core import param


@dataclass(frozen=True)
class CameraConfig:
    enabled: bool = param(True, doc="render camera frames")
    width_px: int = param(1280, 16, 4096)
    height_px: int = param(720, 16, 4096)
    fps: float = param(20.0, 0.5, 120.0)
    hfov_deg: float = param(90.0, 20.0, 150.0, doc="horizontal field of view of the pinhole")
    x_m: float = param(0.1, -5.0, 5.0, doc="optical centre, world x")
    y_m: float = param(0.0, -5.0, 5.0, doc="optical centre, world y")
    height_m: float = param(1.1, 0.05, 5.0, doc="optical centre above the floor")
    yaw_deg: float = param(0.0, -180.0, 180.0, doc="optical axis azimuth (0 = +x)")
    pitch_deg: float = param(0.0, -60.0, 60.0, doc="optical axis elevation (+ = up)")
