"""The rotating 64-beam LIDAR (Ouster-style).

Frame: x forward, y left, z up, origin at the optical centre (``world_from_lidar`` in
:mod:`avsim.geometry`). Column c of a scan fires at encoder angle 2π·(1 − c/columns) (Ouster's
convention: column 0 looks along +x, the head turns clockwise seen from above) and at time
``scan / rate_hz + c / (columns · rate_hz)``. Ring 0 is the top beam.
"""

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
    # Beam tables.
    metadata_json: str = param("", doc="path to an Ouster metadata JSON; when set, its "
                               "beam_altitude_angles, beam_azimuth_angles and "
                               "lidar_origin_to_beam_origin_mm replace beams / vfov_deg / "
                               "beam_origin_offset_mm ('' = uniform beams)")
    beam_origin_offset_mm: float = param(0.0, 0.0, 100.0,
                                         doc="Ouster lidar_origin_to_beam_origin_mm (OS1: 15.806)")
    # Range measurement.
    range_noise_std_m: float = param(0.02, 0.0, 0.2, doc="1-sigma Gaussian range noise (OS1: 1.5-3 cm)")
    range_quantum_m: float = param(0.003, 0.0, 0.05, doc="range resolution (Ouster: 3 mm); 0 = off")
    min_range_m: float = param(0.5, 0.0, 10.0, doc="closer returns are dropped (range 0)")
    max_range_m: float = param(120.0, 1.0, 1000.0, doc="farther returns are dropped (range 0)")
    dropout_probability: float = param(0.001, 0.0, 0.9, doc="chance that any return is lost")
    dropout_min_intensity: float = param(0.0, 0.0, 1.0,
                                         doc="returns with intensity below this are lost "
                                         "(dark or grazing surfaces)")
    # Surfaces at the LIDAR's wavelength (865 nm): diffuse reflectance 0..1.
    wall_reflectivity: float = param(0.6, 0.01, 1.0)
    floor_reflectivity: float = param(0.3, 0.01, 1.0)
    ceiling_reflectivity: float = param(0.75, 0.01, 1.0)
    walker_reflectivity_range: tuple = param((0.2, 0.6), 0.01, 1.0, pair=True,
                                             doc="a body part's reflectance: low + (high - low) "
                                             "× mean of its colour (dark cloth → low)")
    # Which scans to cast (generate.py passes only the samples' scans when samples.sensors = "samples").
    scan_stride: int = param(1, 1, 1000, doc="when all scans are cast: every n-th scan")
