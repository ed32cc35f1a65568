"""The RGB camera (RealSense D455 colour defaults), its lens, its sensor and the room's look and light.

Light model (see ``avsim.sensors.camera_sensor``): the renderer gives each pixel a relative radiance
``v`` in 0..1 (1 = a white surface fully lit by the lamps). The sensor collects
``v · illuminance_lux · exposure_ms · sensitivity_e_per_lux_ms`` electrons (saturating at
``full_well_e``), adds shot noise (Poisson, as a Gaussian of variance = signal) and read noise, applies
the analogue ``gain`` and quantises to 8 bits with a linear response: at gain 1, ``full_well_e``
electrons give 255. "normal" lighting has the ceiling lamps on; "dark" has them off, leaving a dim
spill through a door on one wall and a little ambient light, at ``dark_lux``.
"""

from __future__ import annotations

from dataclasses import dataclass

from .core import param

LIGHTING = ("normal", "dark", "random")
TEXTURES = ("flat", "checker", "grid", "noise", "gradient")
WALL_TEXTURES = TEXTURES + ("panels",)
WALLS = ("x_min", "x_max", "y_min", "y_max")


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

    # Lens: Brown–Conrady (OpenCV convention, on normalised image coordinates; K unchanged).
    k1: float = param(0.0, -0.5, 0.5, doc="radial distortion r^2 term")
    k2: float = param(0.0, -0.5, 0.5, doc="radial distortion r^4 term")
    p1: float = param(0.0, -0.05, 0.05, doc="tangential distortion")
    p2: float = param(0.0, -0.05, 0.05, doc="tangential distortion")
    k3: float = param(0.0, -0.5, 0.5, doc="radial distortion r^6 term")

    # Output.
    image_format: str = param("jpg", choices=("jpg", "png"), doc="RGB frame file format")
    jpeg_quality: int = param(90, 10, 100)
    depth: bool = param(False, doc="also write depth (uint16 PNG, millimetres along the optical axis)")
    quality: str = param("fast", choices=("fast", "quality"),
                         doc="fast: no shadows, no MSAA; quality: shadow map and 4x MSAA")
    visibility_downsample: int = param(2, 1, 8,
                                       doc="resolution divisor of the unoccluded-silhouette pass")

    # Lighting and the sensor.
    lighting: str = param("normal", choices=LIGHTING, doc="random: dark with dark_probability")
    dark_probability: float = param(0.5, 0.0, 1.0, doc="chance of a dark session when lighting = random")
    normal_lux: float = param(300.0, 20.0, 3000.0, doc="illuminance scale with the lamps on")
    dark_lux: float = param(1.0, 0.01, 30.0, doc="illuminance scale with the lamps off")
    normal_exposure_ms: float = param(10.0, 0.05, 100.0)
    normal_gain: float = param(1.0, 1.0, 64.0)
    dark_exposure_ms: float = param(40.0, 0.05, 100.0, doc="at most the frame interval in practice")
    dark_gain: float = param(4.0, 1.0, 64.0)
    sensitivity_e_per_lux_ms: float = param(2.0, 0.01, 100.0,
                                            doc="electrons per lux·ms on a white, fully lit surface")
    full_well_e: float = param(6000.0, 500.0, 100000.0, doc="saturation charge; = 255 DN at gain 1")
    read_noise_e: float = param(2.5, 0.0, 100.0, doc="read noise, electrons rms")
    shot_noise: bool = param(True, doc="Poisson (photon) noise on the collected charge")

    # Lamps (ceiling spot lights) — on in normal lighting, off in dark.
    lamp_count: int = param(2, 1, 4, doc="ceiling lamps, in a row along the room's long axis")
    lamp_spacing_m: float = param(1.6, 0.2, 10.0)
    lamp_offset_x_m: float = param(0.0, -5.0, 5.0, doc="row centre relative to the room centre")
    lamp_offset_y_m: float = param(0.0, -5.0, 5.0, doc="row centre relative to the room centre")
    lamp_drop_m: float = param(0.05, 0.0, 1.0, doc="lamp below the ceiling")
    lamp_intensity: float = param(0.75, 0.05, 1.0, doc="renderer diffuse intensity of each lamp")
    lamp_color_temp_k: float = param(4000.0, 2000.0, 10000.0)
    ambient: float = param(0.22, 0.0, 0.6, doc="renderer ambient light with the lamps on")
    # The dark room's remaining light: a door on one wall lets in a dim corridor light.
    dark_spill_wall: str = param("x_max", choices=WALLS)
    dark_spill_offset_m: float = param(0.8, -10.0, 10.0, doc="door position along its wall")
    dark_spill_color_temp_k: float = param(3000.0, 2000.0, 10000.0)
    dark_ambient: float = param(0.08, 0.0, 0.6, doc="renderer ambient light with the lamps off")

    # Room surfaces: colour as hue / saturation / value and a procedural texture.
    floor_hue_deg: float = param(30.0, 0.0, 360.0)
    floor_saturation: float = param(0.12, 0.0, 1.0)
    floor_value: float = param(0.55, 0.05, 1.0)
    floor_texture: str = param("checker", choices=TEXTURES)
    floor_tile_m: float = param(0.5, 0.05, 5.0, doc="texture repeat length")
    wall_hue_deg: float = param(40.0, 0.0, 360.0)
    wall_saturation: float = param(0.08, 0.0, 1.0)
    wall_value: float = param(0.82, 0.05, 1.0)
    wall_texture: str = param("panels", choices=WALL_TEXTURES,
                              doc="panels: geometric strips + skirting (cheap); others are GL textures")
    wall_tile_m: float = param(0.75, 0.05, 5.0, doc="texture repeat / panel width")
    ceiling_value: float = param(0.9, 0.05, 1.0, doc="the ceiling is a light grey")
    texture_contrast: float = param(0.15, 0.0, 0.8, doc="relative brightness difference within a texture")
