"""A rotating LIDAR's beam tables (Ouster OS1 conventions, see :mod:`avsim.sensors.lidar`): uniform over the
vertical field of view or read from an Ouster sensor metadata JSON, and the scan layout."""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import ConfigError, SceneConfig


@dataclass(frozen=True)
class BeamModel:
    """The beam tables of one sensor.

    altitude_deg : (beams,) float, degrees above the horizon, ring order (ring 0 = top)
    azimuth_deg : (beams,) float, Ouster's beam_azimuth_angles (degrees; the beam points at θ_c − az)
    origin_offset_m : float, lidar_origin_to_beam_origin (metres)
    columns, rate_hz : scan layout
    """

    altitude_deg: np.ndarray
    azimuth_deg: np.ndarray
    origin_offset_m: float
    columns: int
    rate_hz: float

    @property
    def beams(self) -> int:
        return len(self.altitude_deg)

    def encoder_rad(self) -> np.ndarray:
        """(columns,) encoder angle of each column, radians: 2π·(1 − c/columns), wrapped to [0, 2π)."""
        c = np.arange(self.columns)
        return np.mod(2 * np.pi * (1.0 - c / self.columns), 2 * np.pi)

    def column_offsets_s(self) -> np.ndarray:
        """(columns,) firing time of each column from the scan's start, seconds."""
        return np.arange(self.columns) / (self.columns * self.rate_hz)


def load_ouster_metadata(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, float]:
    """(altitude_deg, azimuth_deg, origin_offset_mm) from an Ouster sensor metadata JSON.

    Accepts both layouts: the keys at the top level (firmware 1.x / ouster_ros ≤ 0.x) or under
    ``beam_intrinsics`` (firmware ≥ 2.0). Raises :class:`ConfigError` naming ``lidar.metadata_json``.
    """
    name = "lidar.metadata_json"
    try:
        data = json.loads(Path(path).read_text())
    except OSError as exc:
        raise ConfigError(f"{name}: cannot read {str(path)!r}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{name}: {str(path)!r} is not valid JSON: {exc}") from None
    src = data.get("beam_intrinsics", data) if isinstance(data, dict) else {}
    if "beam_altitude_angles" not in src:
        raise ConfigError(f"{name}: {str(path)!r} has no beam_altitude_angles (top level or under "
                          "beam_intrinsics)")
    alt = np.asarray(src["beam_altitude_angles"], dtype=float)
    az = np.asarray(src.get("beam_azimuth_angles", np.zeros(len(alt))), dtype=float)
    if alt.ndim != 1 or not 1 <= len(alt) <= 256 or az.shape != alt.shape:
        raise ConfigError(f"{name}: beam_altitude_angles and beam_azimuth_angles must be lists of the "
                          f"same length (1..256), got {alt.shape} and {az.shape}")
    if not (np.all(np.isfinite(alt)) and np.all(np.abs(alt) < 90) and np.all(np.isfinite(az))):
        raise ConfigError(f"{name}: beam angles must be finite degrees with |altitude| < 90")
    offset = float(src.get("lidar_origin_to_beam_origin_mm", 0.0))
    if not 0.0 <= offset <= 100.0:
        raise ConfigError(f"{name}: lidar_origin_to_beam_origin_mm {offset} is out of range [0, 100]")
    return alt, az, offset


def beam_model(cfg: SceneConfig) -> BeamModel:
    """The beam tables for ``cfg.lidar``: uniform over ``vfov_deg`` or from ``metadata_json``."""
    lc = cfg.lidar
    if lc.metadata_json:
        alt, az, offset_mm = load_ouster_metadata(lc.metadata_json)
    else:
        half = lc.vfov_deg / 2
        alt = np.linspace(half, -half, lc.beams) if lc.beams > 1 else np.zeros(1)
        az = np.zeros(lc.beams)
        offset_mm = lc.beam_origin_offset_mm
    return BeamModel(alt, az, offset_mm / 1000.0, lc.columns, lc.rate_hz)


def scan_count(duration_s: float, rate_hz: float) -> int:
    """Number of complete scans in a session: floor(duration · rate)."""
    return math.floor(duration_s * rate_hz + 1e-9)
