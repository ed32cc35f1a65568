"""Checks across fields: the rig inside the room, room enough to walk around it, where occluders may stand."""

from __future__ import annotations

import math
from pathlib import Path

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
    check_mics(m)
    from ..geometry import mic_positions, mic_reach_m

    for i, p in enumerate(mic_positions(cfg)):
        inside(f"mics (mic {i}; mics.layout = {m.layout!r}, mics.height_m)", *p)
    inside("camera (camera.x_m / y_m / height_m)", cfg.camera.x_m, cfg.camera.y_m, cfg.camera.height_m)
    inside("lidar (lidar.x_m / y_m / height_m)", cfg.lidar.x_m, cfg.lidar.y_m, cfg.lidar.height_m)
    w = cfg.walkers
    reach = mic_reach_m(cfg)
    if w.rig_keepout_radius_m <= reach:
        raise ConfigError(f"walkers.rig_keepout_radius_m: {w.rig_keepout_radius_m} must exceed the mic "
                          f"array's reach ({reach:.3f} m from the rig axis; mics.layout = {m.layout!r}) so "
                          f"walkers stay clear of the microphones")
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
    rt60 = cfg.room.sabine_rt60_s
    if rt60 > 0 and cfg.room.sabine_absorption(cfg.audio.speed_of_sound_mps) >= 1.0:
        shortest = rt60 * cfg.room.sabine_absorption(cfg.audio.speed_of_sound_mps)
        raise ConfigError(f"room.sabine_rt60_s: {rt60} s is shorter than this room can ring (Sabine needs an "
                          f"absorption above 1); use at least {shortest:.3f} s, or 0 for the materials")
    band = cfg.room.band_absorption
    if any(band) and not all(band):
        raise ConfigError(f"room.band_absorption: {list(band)} mixes zeros and absorptions; give every band a "
                          "value in (0, 0.99], or all 0 for the materials")
    if any(band) and rt60 > 0:
        raise ConfigError("room.band_absorption and room.sabine_rt60_s are both set; keep one (the other 0)")
    lo, hi = cfg.audio.snr_band_hz
    if (lo, hi) != (0.0, 0.0) and not (hi > lo and hi <= cfg.mics.fs_hz / 2):
        raise ConfigError(f"audio.snr_band_hz: [{lo}, {hi}] must have low < high <= fs/2 = "
                          f"{cfg.mics.fs_hz / 2:g} Hz (mics.fs_hz), or be [0, 0] for the whole band")
    bank = cfg.audio.footstep_bank_dir
    if bank and not any(Path(bank).expanduser().glob("*.wav")):
        raise ConfigError(f"audio.footstep_bank_dir: {bank!r} is not a folder holding *.wav files")
    check_lens(cfg)
    check_occluders(cfg)


MIN_MIC_GAP_M = 0.005  # two capsules closer than this would overlap


def check_mics(m) -> None:
    """The array's fields agree: the count fits the layout, the fields a layout uses are the ones set,
    the faulty mic exists and no two capsules overlap."""
    import numpy as np

    n = m.count
    if m.layout == "cross" and m.count != 4:
        raise ConfigError(f"mics.count: {m.count} with mics.layout = 'cross', which has 4 mics; "
                          f"use mics.layout = 'circle' for {m.count} mics on a circle")
    if m.layout == "positions":
        if not m.positions_m:
            raise ConfigError("mics.positions_m: mics.layout = 'positions' needs a list of [x, y, z] offsets")
        if len(m.positions_m) != n:
            raise ConfigError(f"mics.count: {n}, but mics.positions_m lists {len(m.positions_m)} mics; "
                              "set them equal")
    elif m.positions_m:
        raise ConfigError(f"mics.positions_m: only used with mics.layout = 'positions' (it is {m.layout!r})")
    if m.centre_mic and m.layout != "circle":
        raise ConfigError(f"mics.centre_mic: only used with mics.layout = 'circle' (it is {m.layout!r})")
    ring = m.count - int(m.centre_mic)
    if m.layout == "circle" and ring < 2:
        raise ConfigError(f"mics.count: {m.count} leaves {ring} mic on the circle; a circle needs 2 or more")
    if m.fault_mic >= n:
        raise ConfigError(f"mics.fault_mic: {m.fault_mic} is not a mic of this {n}-mic array (0 … {n - 1}, "
                          f"or -1 to draw one)")
    if m.layout == "positions":
        p = np.asarray(m.positions_m, float)
        d = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(n) * 1e9
        i, j = np.unravel_index(int(np.argmin(d)), d.shape)
        if d[i, j] < MIN_MIC_GAP_M:
            raise ConfigError(f"mics.positions_m: mics {min(i, j)} and {max(i, j)} are {d[i, j] * 1000:.1f} mm "
                              f"apart; capsules need at least {MIN_MIC_GAP_M * 1000:.0f} mm")
    elif m.layout == "circle" and 2 * m.radius_m * math.sin(math.pi / ring) < MIN_MIC_GAP_M:
        raise ConfigError(f"mics.radius_m: {m.radius_m} m puts {ring} ring mics closer than "
                          f"{MIN_MIC_GAP_M * 1000:.0f} mm apart")


def check_lens(cfg) -> None:
    """The camera's lens must be invertible over its image (each pixel sees one ray): checked on a
    33 × 33 grid of pixels, border included, with the rule the renderer's remap uses."""
    import numpy as np

    from ..geometry import camera_matrix, distortion_coeffs, has_distortion, pixel_rays

    cam = cfg.camera
    dist = distortion_coeffs(cam)
    if not cam.enabled or not has_distortion(dist):
        return
    grid = np.meshgrid(np.linspace(0, cam.width_px - 1, 33), np.linspace(0, cam.height_px - 1, 33))
    if pixel_rays(camera_matrix(cfg), *grid, dist) is None:
        lens = ", ".join(f"{k} = {getattr(cam, k):g}" for k in ("k1", "k2", "k3", "p1", "p2"))
        raise ConfigError(f"camera.k1 … k3, p1, p2: the lens ({lens}) cannot be inverted over the image at "
                          f"camera.hfov_deg = {cam.hfov_deg:g} (rays fold over): use smaller coefficients or a "
                          f"narrower field of view")


def occluder_conflict(cfg, occ, others=()) -> str | None:
    """Why occluder ``occ`` cannot stand where it is (None when it can), next to the accepted ``others``.

    It must stand inside the room (``occluders.wall_gap_m`` from the walls, below the ceiling), clear of
    the rig (``occluders.rig_gap_m`` beyond the mic circle), and either wholly inside the walkers' keep-out
    (footprint + ``walker_clearance_m`` within ``walkers.rig_keepout_radius_m``: walkers never come near)
    or out in the walking area leaving walkers' centres a corridor of ``passage_m`` between its clearance
    (footprint + ``walker_clearance_m``) and the keep-out, and between it and every other such occluder's.
    """
    (x0, y0, _), (x1, y1, z1) = cfg.room.bounds_m
    oc, w = cfg.occluders, cfg.walkers
    gap = oc.wall_gap_m
    corners = occ.corners()
    if (corners[:, 0].min() < x0 + gap or corners[:, 0].max() > x1 - gap
            or corners[:, 1].min() < y0 + gap or corners[:, 1].max() > y1 - gap):
        return f"its footprint is not inside the room with occluders.wall_gap_m = {gap} m from the walls"
    if occ.height_m > z1 - 0.05:
        return f"it is {occ.height_m} m tall in a {z1} m high room"
    from ..geometry import mic_reach_m

    near = float(occ.distance((0.0, 0.0)))
    if near < mic_reach_m(cfg) + oc.rig_gap_m:
        return (f"its footprint comes within {near:.2f} m of the rig axis; at least the mic array's reach + "
                f"occluders.rig_gap_m = {mic_reach_m(cfg) + oc.rig_gap_m:.2f} m is needed")
    inner = occluder_is_inner(cfg, occ)
    if not inner and near < w.rig_keepout_radius_m + oc.walker_clearance_m + oc.passage_m:
        return (f"it blocks the walkers: its footprint is {near:.2f} m from the rig axis, which leaves less "
                f"than occluders.passage_m = {oc.passage_m} m between the keep-out "
                f"(walkers.rig_keepout_radius_m = {w.rig_keepout_radius_m} m) and its clearance "
                f"(occluders.walker_clearance_m = {oc.walker_clearance_m} m), yet it does not fit inside "
                "the keep-out")
    for o in others:
        both_out = not inner and not occluder_is_inner(cfg, o)
        need = 2 * oc.walker_clearance_m + oc.passage_m if both_out else 0.02
        if footprint_gap(occ, o) < need:
            return (f"it stands within {need:.2f} m of the {o.kind} at ({o.x_m:.2f}, {o.y_m:.2f}) m"
                    + (" (2 x occluders.walker_clearance_m + occluders.passage_m, so walkers pass between)"
                       if both_out else ""))
    return None


def footprint_gap(a, b) -> float:
    """Least distance between two occluders' footprints (0 where they overlap), to about 5 mm."""
    import numpy as np

    def edge_points(o):
        c = o.corners()
        t = np.linspace(0.0, 1.0, max(2, int(2 * max(o.length_m, o.width_m) / 0.01)))[:, None]
        return np.concatenate([c[k] + t * (c[(k + 1) % 4] - c[k]) for k in range(4)] + [[[o.x_m, o.y_m]]])

    return float(min(b.distance(edge_points(a)).min(), a.distance(edge_points(b)).min()))


def occluder_is_inner(cfg, occ) -> bool:
    """True when the occluder and its walker clearance lie wholly inside the walkers' keep-out disc."""
    import numpy as np

    far = float(np.linalg.norm(occ.corners(), axis=1).max())
    return far + cfg.occluders.walker_clearance_m <= cfg.walkers.rig_keepout_radius_m


def check_occluders(cfg) -> None:
    """Every occluder of the session must stand where :func:`occluder_conflict` allows."""
    oc = cfg.occluders
    every = oc.all
    for i, occ in enumerate(every):
        why = occluder_conflict(cfg, occ, every[:i])
        if why:
            n = len(oc.placed)
            name = f"occluders.placed[{i}]" if i < n else f"occluders.drawn[{i - n}]"
            raise ConfigError(f"{name}: the {occ.kind} at ({occ.x_m:.2f}, {occ.y_m:.2f}) m cannot stand "
                              f"there: {why}")
