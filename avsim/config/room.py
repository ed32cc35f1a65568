"""The room: a shoebox around the rig (world frame: origin on the floor below the rig centre)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from .core import param

# Materials are pyroomacoustics' database names (octave-band absorption); see DATASET.md.
WALL_MATERIALS = ("plasterboard", "gypsum_board", "brickwork", "rough_concrete", "unpainted_concrete",
                  "smooth_brickwork_flush_pointing", "ceramic_tiles", "wooden_lining", "wood_16mm",
                  "glass_window", "double_glazing_inside", "panel_fabric_covered_6pcf",
                  "acoustical_plaster_25mm", "curtains_cotton_0.5", "hard_surface")
FLOOR_MATERIALS = ("concrete_floor", "marble_floor", "linoleum_on_concrete", "stage_floor",
                   "audience_floor", "carpet_thin", "carpet_cotton", "carpet_tufted_9.5mm",
                   "carpet_soft_10mm", "hard_surface")
CEILING_MATERIALS = ("ceiling_plasterboard", "ceiling_fibre_absorber", "ceiling_fissured_tile",
                     "ceiling_perforated_gypsum_board", "ceiling_metal_panel", "plasterboard",
                     "rough_concrete", "hard_surface")

#: The octave centres of ``room.band_absorption``.
BAND_ABSORPTION_HZ = (125.0, 250.0, 500.0, 1000.0, 2000.0, 4000.0, 8000.0)


@dataclass(frozen=True)
class RoomConfig:
    length_x_m: float = param(4.5, 1.5, 30.0, doc="extent along world x")
    width_y_m: float = param(3.5, 1.5, 30.0, doc="extent along world y")
    height_z_m: float = param(3.0, 2.0, 10.0, doc="floor to ceiling")
    center_x_m: float = param(0.0, -15.0, 15.0, doc="room centre minus rig centre, world x")
    center_y_m: float = param(0.0, -15.0, 15.0, doc="room centre minus rig centre, world y")
    wall_material: str = param("gypsum_board", choices=WALL_MATERIALS)
    floor_material: str = param("stage_floor", choices=FLOOR_MATERIALS)
    ceiling_material: str = param("ceiling_plasterboard", choices=CEILING_MATERIALS)
    floor_surface: str = param("wood", choices=("concrete", "wood", "carpet"),
                               doc="what footsteps strike (footstep timbre)")
    sabine_rt60_s: float = param(0.0, 0.0, 10.0,
                                 doc="> 0: every surface gets one flat absorption, from Sabine's formula for "
                                     "this reverberation time, instead of the materials; 0 = the materials")
    band_absorption: tuple = param((0.0,) * 7, 0.0, 0.99, length=7,
                                   doc="every surface's energy absorption in the octave bands "
                                       f"{', '.join(f'{f:g}' for f in BAND_ABSORPTION_HZ)} Hz (higher bands take "
                                       "the last), instead of the materials, e.g. as `avsim fit` finds it; all 0 "
                                       "= the materials")

    @property
    def bounds_m(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """((xmin, ymin, zmin), (xmax, ymax, zmax)) in the world frame."""
        hx, hy = self.length_x_m / 2, self.width_y_m / 2
        return ((self.center_x_m - hx, self.center_y_m - hy, 0.0),
                (self.center_x_m + hx, self.center_y_m + hy, self.height_z_m))

    def sabine_absorption(self, c_mps: float) -> float:
        """The flat energy absorption α giving ``sabine_rt60_s`` by Sabine: RT60 = 24 ln(10) V / (c S α)."""
        lx, ly, lz = self.length_x_m, self.width_y_m, self.height_z_m
        volume, surface = lx * ly * lz, 2 * (lx * ly + lx * lz + ly * lz)
        return 24 * math.log(10) * volume / (c_mps * surface * self.sabine_rt60_s)
