"""Furniture and boxes standing in the room: static occluders for the camera and the LIDAR.

Each occluder is a footprint rectangle on the floor (centre, yaw, length × width) with a height and a
kind that sets its shape (``avsim.world.static``): a solid ``box`` or ``cabinet``, a ``table`` (a top on
four legs) or an open ``shelf`` (two sides and boards). ``count`` occluders are drawn per session (the
draw is part of the session's config draw and lands in ``drawn``, so meta.json records every one);
``placed`` lists fixed ones. Walkers keep their centre ``walker_clearance_m`` from every footprint.

Where they may stand (``region``): ``near_rig`` — between the rig and the walkers, wholly inside the
walkers' keep-out disc (walkers never come near); ``walking`` — in the walking area, leaving walkers a
corridor of ``passage_m`` to the keep-out and to every other occluder; ``any`` — either.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .core import ConfigError, _check_scalar, param

KINDS = ("box", "table", "cabinet", "shelf")
REGIONS = ("walking", "near_rig", "any")


@dataclass(frozen=True)
class Occluder:
    """One occluder, world frame: footprint centre, yaw of its length axis (0 = along +x), sizes (m)."""

    kind: str
    x_m: float
    y_m: float
    yaw_deg: float
    length_m: float
    width_m: float
    height_m: float
    rgb: tuple = (0.5, 0.4, 0.3)
    reflectivity: float = 0.3

    def corners(self) -> np.ndarray:
        """(4, 2) footprint corners, counter-clockwise."""
        c, s = math.cos(math.radians(self.yaw_deg)), math.sin(math.radians(self.yaw_deg))
        hl, hw = self.length_m / 2, self.width_m / 2
        local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
        return local @ np.array([[c, s], [-s, c]]) + (self.x_m, self.y_m)

    def nearest(self, xy) -> np.ndarray:
        """The footprint's nearest point to each of ``xy`` (..., 2) (the point itself when inside)."""
        xy = np.asarray(xy, float)
        c, s = math.cos(math.radians(self.yaw_deg)), math.sin(math.radians(self.yaw_deg))
        d = xy - (self.x_m, self.y_m)
        u = np.clip(d[..., 0] * c + d[..., 1] * s, -self.length_m / 2, self.length_m / 2)
        v = np.clip(-d[..., 0] * s + d[..., 1] * c, -self.width_m / 2, self.width_m / 2)
        return np.stack([self.x_m + u * c - v * s, self.y_m + u * s + v * c], -1)

    def distance(self, xy) -> np.ndarray:
        """Distance (...,) from ``xy`` (..., 2) to the footprint (0 inside)."""
        return np.linalg.norm(np.asarray(xy, float) - self.nearest(xy), axis=-1)


_RANGES = {"length_m": (0.05, 5.0), "width_m": (0.05, 5.0), "height_m": (0.05, 10.0),
           "x_m": (-30.0, 30.0), "y_m": (-30.0, 30.0), "yaw_deg": (-360.0, 360.0),
           "reflectivity": (0.01, 1.0)}


def check_placed(name: str, value) -> tuple:
    """``occluders.placed``: a list of tables {kind, x_m, y_m, yaw_deg, length_m, width_m, height_m,
    rgb = [r, g, b] (optional, 0..1), reflectivity (optional, 0..1)}."""
    if not isinstance(value, (list, tuple)):
        raise ConfigError(f"{name}: expected a list of tables {{kind = ..., x_m = ..., ...}}, got {value!r}")
    out = []
    for i, item in enumerate(value):
        at = f"{name}[{i}]"
        if isinstance(item, Occluder):
            out.append(item)
            continue
        if not isinstance(item, dict):
            raise ConfigError(f"{at}: expected a table {{kind = ..., x_m = ..., ...}}, got {item!r}")
        known = set(_RANGES) | {"kind", "rgb"}
        unknown = sorted(set(item) - known)
        if unknown:
            raise ConfigError(f"{at}.{unknown[0]}: unknown key; keys are " + ", ".join(sorted(known)))
        missing = sorted({"kind", "x_m", "y_m", "length_m", "width_m", "height_m"} - set(item))
        if missing:
            raise ConfigError(f"{at}: missing {', '.join(missing)}")
        kind = _check_scalar(f"{at}.kind", item["kind"], str, {"choices": KINDS})
        defaults = {"yaw_deg": 0.0, "reflectivity": 0.3}
        vals = {key: _check_scalar(f"{at}.{key}", item.get(key, defaults.get(key)), float, {"lo": lo, "hi": hi})
                for key, (lo, hi) in _RANGES.items()}
        rgb = item.get("rgb", (0.5, 0.4, 0.3))
        if not isinstance(rgb, (list, tuple)) or len(rgb) != 3 or not all(
                isinstance(c, (int, float)) and not isinstance(c, bool) and 0 <= c <= 1 for c in rgb):
            raise ConfigError(f"{at}.rgb: expected three numbers in [0, 1], got {rgb!r}")
        out.append(Occluder(kind, rgb=tuple(float(c) for c in rgb), **vals))
    return tuple(out)


def _not_settable(name: str, value) -> tuple:
    if value:
        raise ConfigError(f"{name}: is filled by the session's draw (occluders.count); "
                          "list fixed occluders in occluders.placed instead")
    return ()


@dataclass(frozen=True)
class OccluderConfig:
    count: int = param(0, 0, 12, doc="occluders drawn per session (besides any placed ones)")
    kinds: tuple = param(KINDS, choices=KINDS, doc="kinds a drawn occluder chooses from (uniformly)")
    region: str = param("walking", choices=REGIONS,
                        doc="where drawn occluders stand: walking area, between rig and walkers, or either")
    view_fraction: float = param(0.5, 0.0, 1.0,
                                 doc="share of drawn occluders centred inside the camera's view wedge")
    yaw_jitter_deg: float = param(15.0, 0.0, 180.0,
                                  doc="a drawn occluder faces the rig (long side across) ± this")
    box_size_m: tuple = param((0.3, 0.6), 0.05, 3.0, pair=True, doc="box: length and width range")
    box_height_m: tuple = param((0.3, 0.9), 0.05, 3.0, pair=True)
    table_size_m: tuple = param((0.7, 1.2), 0.2, 3.0, pair=True, doc="table: length range")
    table_depth_m: tuple = param((0.5, 0.8), 0.2, 3.0, pair=True, doc="table: width range")
    table_height_m: tuple = param((0.7, 0.78), 0.3, 1.5, pair=True)
    cabinet_size_m: tuple = param((0.4, 0.9), 0.1, 3.0, pair=True, doc="cabinet: length range")
    cabinet_depth_m: tuple = param((0.35, 0.6), 0.1, 3.0, pair=True, doc="cabinet: width range")
    cabinet_height_m: tuple = param((1.0, 2.0), 0.3, 3.0, pair=True)
    shelf_size_m: tuple = param((0.6, 1.2), 0.2, 3.0, pair=True, doc="shelf: length range")
    shelf_depth_m: tuple = param((0.25, 0.4), 0.1, 1.5, pair=True, doc="shelf: width range")
    shelf_height_m: tuple = param((1.0, 2.0), 0.3, 3.0, pair=True)
    hue_range_deg: tuple = param((0.0, 360.0), 0.0, 360.0, pair=True)
    saturation_range: tuple = param((0.05, 0.5), 0.0, 1.0, pair=True)
    value_range: tuple = param((0.2, 0.8), 0.02, 1.0, pair=True)
    reflectivity_range: tuple = param((0.1, 0.6), 0.01, 1.0, pair=True,
                                      doc="diffuse reflectance at the LIDAR's wavelength")
    rig_gap_m: float = param(0.1, 0.0, 5.0, doc="least gap from a footprint to the mic array (horizontal)")
    wall_gap_m: float = param(0.02, 0.0, 5.0, doc="least gap from a footprint to a wall")
    walker_clearance_m: float = param(0.5, 0.2, 2.0,
                                      doc="closest approach of a walker's centre to a footprint")
    passage_m: float = param(0.3, 0.1, 3.0,
                             doc="corridor left for walkers' centres between occluders and the keep-out")
    placed: tuple = param((), check=check_placed,
                          doc="fixed occluders: [{kind, x_m, y_m, yaw_deg, length_m, width_m, height_m, "
                              "rgb, reflectivity}, ...]")
    drawn: tuple = param((), check=_not_settable, doc="the session's drawn occluders (set by the draw)")

    @property
    def all(self) -> tuple:
        """Every occluder of the session: the placed ones, then the drawn ones."""
        return tuple(self.placed) + tuple(self.drawn)


def sizes(oc: OccluderConfig, kind: str) -> tuple[tuple, tuple, tuple]:
    """(length range, width range, height range) of ``kind``."""
    if kind == "box":
        return oc.box_size_m, oc.box_size_m, oc.box_height_m
    return tuple(getattr(oc, f"{kind}_{k}_m") for k in ("size", "depth", "height"))


PLACE_TRIES = 400  # candidate positions tried per drawn occluder


def draw_occluders(cfg, rng: np.random.Generator) -> tuple:
    """``cfg.occluders.count`` occluders drawn from ``rng``, each where
    :func:`avsim.config.checks.occluder_conflict` allows next to the placed ones and those drawn before.

    Raises :class:`ConfigError` (naming the fields to change) when one cannot be placed.
    """
    import colorsys

    from ..geometry import mic_reach_m
    from .checks import occluder_conflict, occluder_is_inner

    oc, w = cfg.occluders, cfg.walkers
    (x0, y0, _), (x1, y1, _) = cfg.room.bounds_m
    cam_yaw = math.radians(cfg.camera.yaw_deg)
    half_fov = math.radians(cfg.camera.hfov_deg) / 2
    r_rig = mic_reach_m(cfg) + oc.rig_gap_m
    out: list = []
    why: str | None = ""
    for n in range(oc.count):
        for _ in range(PLACE_TRIES):
            kind = oc.kinds[int(rng.integers(len(oc.kinds)))]
            (l0, l1), (w0, w1), (h0, h1) = sizes(oc, kind)
            length, width, height = rng.uniform(l0, l1), rng.uniform(w0, w1), rng.uniform(h0, h1)
            if width > length:
                length, width = width, length
            if rng.uniform() < oc.view_fraction:
                az = cam_yaw + rng.uniform(-0.9, 0.9) * half_fov
            else:
                az = rng.uniform(-math.pi, math.pi)
            d = (math.cos(az), math.sin(az))
            # distance along d from the rig axis to the walls
            far = min((x1 if d[0] > 0 else x0) / d[0] if abs(d[0]) > 1e-9 else math.inf,
                      (y1 if d[1] > 0 else y0) / d[1] if abs(d[1]) > 1e-9 else math.inf)
            lo = r_rig + width / 2
            hi = far - width / 2 - oc.wall_gap_m
            if oc.region == "near_rig":
                hi = min(hi, w.rig_keepout_radius_m - oc.walker_clearance_m - width / 2)
            elif oc.region == "walking":
                lo = max(lo, w.rig_keepout_radius_m + oc.passage_m + oc.walker_clearance_m + width / 2)
            rgb = colorsys.hsv_to_rgb(rng.uniform(*oc.hue_range_deg) / 360.0,
                                      rng.uniform(*oc.saturation_range), rng.uniform(*oc.value_range))
            refl = rng.uniform(*oc.reflectivity_range)
            r = rng.uniform(lo, hi) if hi > lo else lo
            yaw = math.degrees(az) + 90.0 + rng.uniform(-1.0, 1.0) * oc.yaw_jitter_deg
            occ = Occluder(kind, round(r * d[0], 4), round(r * d[1], 4), round(yaw, 3), round(length, 4),
                           round(width, 4), round(height, 4), tuple(round(float(c), 4) for c in rgb),
                           round(float(refl), 4))
            if hi <= lo:
                why = "no distance from the rig fits it"
                continue
            inner = occluder_is_inner(cfg, occ)
            if (oc.region == "near_rig" and not inner) or (oc.region == "walking" and inner):
                why = f"it does not fit region {oc.region!r}"
                continue
            why = occluder_conflict(cfg, occ, tuple(oc.placed) + tuple(out))
            if why is None:
                out.append(occ)
                break
        else:
            raise ConfigError(
                f"occluders.count: could place only {n} of {oc.count} occluders (region {oc.region!r}) in "
                f"{PLACE_TRIES} tries each (last try: {why}); lower occluders.count or the sizes "
                "(occluders.*_size_m / *_depth_m), occluders.walker_clearance_m / passage_m / rig_gap_m, "
                "choose another occluders.region, or enlarge the room (room.length_x_m / width_y_m) or "
                "the keep-out (walkers.rig_keepout_radius_m, for near_rig)")
    return tuple(out)

