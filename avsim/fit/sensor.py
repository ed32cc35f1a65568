"""The camera sensor's noise from the frames: the photon-transfer curve (EMVA 1288), fitted through the renderer.

A still pixel's value in two frames differs by the sensor's temporal noise alone: half the variance of the
difference, against the pair's mean level, is the photon-transfer curve. For the simulator's linear sensor
(:class:`avsim.sensors.camera_sensor.Exposure`) it is a line, variance = K · mean + (K σ_read)², with K =
gain · 255 / full well the DN per electron: the slope is the shot noise, the intercept the read noise.
:func:`photon_transfer` measures it on pairs of consecutive frames, per bin of the pair's mean level, of the
pixels unclipped in both; the walkers' moving edges are cut at 4 σ of the noise the line predicts, and a
bin still off the line (a level seen on moving edges only) is dropped, iterated.

:func:`combine_noise` fits ``camera.full_well_e`` to the lit frames' noise (at the base's ``normal_gain``) and
``dark_gain`` to the dark frames'. Recorded frames are usually JPEG, which smooths the noise and bends the
curve (the simulator's own JPEG at quality 90 keeps a quarter to a half of the variance), so the values are
found through short renders of the twin so far, written in the recording's format, size and rate: a secant
search until the twin's noise power at the recording's levels is the recording's. For lossless frames the
slope alone would do (PNG lab sessions: 2–3 % under K). The JPEG quality stays the twin's
(``camera.jpeg_quality``); a recording's own quality is not read, and the read noise is not fitted (a tenth
of a DN in lit frames).
"""

from __future__ import annotations

import math

import numpy as np

#: Consecutive frame pairs a session is read at, spread over it.
PAIRS = 8
#: Bins of the pair's mean level (8-bit DN); a bin counts with at least this many pixels.
BIN_DN = 2.0
MIN_PIXELS = 2000
#: The clip that keeps moving edges out of a bin's variance (in the noise σ the line predicts), iterated from
#: ±FIRST_CUT_DN.
CUT_SIGMA = 4.0
FIRST_CUT_DN = 32.0
CUT_ITERATIONS = 5
#: Motion between a pair's frames: the local mean difference over this square, above this many times its median.
MOTION_BOX_PX = 5
MOTION_FACTOR = 2.0
#: A bin counts this many noise σ away from 0 and 255.
CLEAR_SIGMA = 3.0
#: A line needs at least this many bins spanning at least this many DN.
MIN_BINS = 3
MIN_SPAN_DN = 6.0


def pair_ids(frames: np.ndarray, pairs: int = PAIRS) -> list[tuple[int, int]]:
    """``pairs`` pairs of consecutive frame ids (f, f + 1 in the session's order), spread over ``frames``."""
    from avsim.dataset import spread_over

    ids = np.asarray(frames, int)
    return [(int(ids[i]), int(ids[i + 1])) for i in spread_over(np.arange(len(ids) - 1), pairs)]


def still(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(H, W, C) bool: the pixels away from motion between ``a`` and ``b``: the difference's magnitude,
    averaged over the channels and a :data:`MOTION_BOX_PX` square, stays under :data:`MOTION_FACTOR` times
    its median over the image (noise averages down there; a moving edge does not), grown by the box."""
    from scipy.ndimage import maximum_filter, uniform_filter

    d = uniform_filter(np.abs(np.asarray(a, np.float32) - np.asarray(b, np.float32)).mean(axis=2), MOTION_BOX_PX)
    moving = maximum_filter(d > MOTION_FACTOR * max(float(np.median(d)), 0.25), MOTION_BOX_PX)
    return np.broadcast_to(~moving[..., None], a.shape)


def photon_transfer(pairs) -> dict | None:
    """{"slope": DN² per DN, "intercept": DN², "bins": [[mean DN, variance DN², pixels]], "pairs"} of
    ``pairs`` of same-sized uint8 images, or None when too few levels are seen for a line. The variance is
    half the pair difference's, less the 8-bit step's 1/12 (Sheppard's correction)."""
    n_bins = int(math.ceil(256 / BIN_DN))
    # the differences are integers in -255 … 255: one histogram per level bin holds every pixel
    hist = np.zeros((n_bins, 511), np.int64)
    used = 0
    for a, b in pairs:
        a, b = np.asarray(a, np.int16), np.asarray(b, np.int16)
        keep = (a > 0) & (a < 255) & (b > 0) & (b < 255) & still(a, b)
        level = ((a + b)[keep] / (2 * BIN_DN)).astype(np.int64)
        hist += np.bincount(level * 511 + (a - b)[keep] + 255, minlength=n_bins * 511).reshape(n_bins, 511)
        used += 1
    if not used:
        return None
    diff = np.abs(np.arange(-255, 256, dtype=np.float64))
    mean = (np.arange(n_bins) + 0.5) * BIN_DN
    cut = np.full(n_bins, FIRST_CUT_DN)
    for _ in range(CUT_ITERATIONS):
        inside = hist * (diff[None, :] <= cut[:, None])
        n = inside.sum(axis=1)
        var = (inside * diff ** 2).sum(axis=1) / np.maximum(n, 1) / 2 - 1 / 12
        ok = np.flatnonzero(n >= MIN_PIXELS)
        if not _a_line(mean[ok]) or not _a_line(mean[ok := _line_bins(mean, var, n, ok)]):
            return None
        slope, intercept = np.polyfit(mean[ok], var[ok], 1, w=np.sqrt(n[ok]))
        # each bin cut at CUT_SIGMA of the difference's noise the line predicts there
        cut = np.maximum(CUT_SIGMA * np.sqrt(2 * np.maximum(slope * mean + intercept, 1 / 12)), 1.5)
    bins = [[float(mean[i]), float(var[i]), int(n[i])] for i in ok]
    return {"slope": float(slope), "intercept": float(intercept), "pairs": used,
            "bins": [[round(x, 1), round(y, 4), z] for x, y, z in bins]}


def _a_line(levels: np.ndarray) -> bool:
    return len(levels) >= MIN_BINS and levels[-1] - levels[0] >= MIN_SPAN_DN


def _line_bins(mean, var, n, ok, tolerance: float = 0.5) -> np.ndarray:
    """The bins of ``ok`` on one line: a fit weighted by the pixels, refitted without its worst bin until
    every bin is within ``tolerance`` (relative) of it (a level seen only on moving edges is far off) and
    :data:`CLEAR_SIGMA` of the noise from 0 and 255 (clipped on one side, a bin reads low)."""
    keep = np.asarray(ok)
    while len(keep) >= MIN_BINS:
        slope, intercept = np.polyfit(mean[keep], var[keep], 1, w=np.sqrt(n[keep]))
        pred = np.maximum(slope * mean[keep] + intercept, 1 / 12)
        sd = np.sqrt(pred)
        off = np.abs(var[keep] - pred) / pred
        off[(mean[keep] < CLEAR_SIGMA * sd) | (mean[keep] > 255 - CLEAR_SIGMA * sd)] = np.inf
        if off.max() <= tolerance:
            break
        keep = np.delete(keep, int(np.argmax(off)))
    return keep


def session_noise(session, pairs: int = PAIRS) -> dict | None:
    """:func:`photon_transfer` of ``pairs`` pairs of a session's consecutive frames, with the frames' format,
    rate (a pair's walkers move by one frame interval) and size (JPEG smooths the noise of a scene the
    more, the more pixels it has)."""
    ids = pair_ids(session.frames.get("frame", []), pairs)
    out = photon_transfer((session.image(a), session.image(b)) for a, b in ids)
    if out is not None:
        cam = session.meta.get("camera") or {}
        height, width = session.image(ids[0][0]).shape[:2]
        out.update(image_format=cam.get("image_format"), fps=cam.get("fps"), size_px=[int(width), int(height)])
    return out


#: Renders of the twin per lighting in the noise's secant search, each this long (at the recording's size
#: and rate: PAIRS pairs need PAIRS + 1 frames at least). Flat walls in small JPEG frames keep so little of
#: the noise that its power follows the full well slowly: 3 renders left a 160 x 90 test room's 14 % off, 4 10 %.
RENDERS = 4
RENDER_SECONDS = 2.0  # the simulator's shortest session
#: The twin's noise power within this of the recording's ends the search.
POWER_TOLERANCE = 0.03


def noise_power(rec_bins, twin_bins=None) -> float | None:
    """The pixel-weighted mean noise variance (DN²) at the recording's levels (``rec_bins``, [[mean, var,
    pixels]]): the recording's own, or ``twin_bins``' interpolated at them (where the twin has those levels)."""
    r = np.asarray(rec_bins, float)
    if twin_bins is None:
        return float(np.average(r[:, 1], weights=r[:, 2]))
    t = np.asarray(twin_bins, float)
    inside = (r[:, 0] >= t[0, 0]) & (r[:, 0] <= t[-1, 0])
    if not inside.any():
        return None
    return float(np.average(np.interp(r[inside, 0], t[:, 0], t[:, 1]), weights=r[inside, 2]))


def combine_noise(fit, sessions: list[dict]) -> None:
    """``camera.full_well_e`` (the lit sessions' noise, at the base's ``normal_gain``) and ``dark_gain`` (the
    dark ones', at that full well; with no lit session the dark noise sets the full well at the base's
    ``dark_gain``): each the value at which a short render of the twin so far, in the recording's image
    format, frame rate and size, is as noisy as the recording at the recording's levels (:func:`noise_power`),
    found by a secant search in log value over :data:`RENDERS` renders (:func:`avsim.fit.people.twin_frames`;
    their exposure keeps the twin's fitted level). The variance goes as 1 / full well and as the gain for a
    linear sensor, less fast through JPEG, whose smoothing depends on the scene (its size, colours and
    textures): so the twin has the recording's colours and level first (:func:`avsim.fit.camera.combine_look`,
    ``combine_exposure``)."""
    from avsim.config.camera import CameraConfig
    from avsim.sensors.camera_sensor import Exposure

    from .fitted import field_bounds, twin_config, twin_so_far
    from .people import twin_frames

    rec: dict[str, dict] = {}
    for lighting in ("normal", "dark"):
        ptc = [s["camera"]["noise"] for s in sessions
               if s.get("camera", {}).get("lighting") == lighting and s["camera"].get("noise")]
        if ptc:
            bins = sorted(b for p in ptc for b in p["bins"])
            rec[lighting] = {"bins": bins, "power": noise_power(bins), "sessions": len(ptc),
                             "image_format": ptc[0].get("image_format"), "fps": ptc[0].get("fps"),
                             "size_px": ptc[0].get("size_px"),
                             "slope": float(np.median([p["slope"] for p in ptc]))}
    if not rec:
        fit.missing.append("camera.full_well_e, dark_gain: no session's frames showed enough still levels for "
                           "a photon-transfer curve")
        return
    # the twin so far is exposed as the recording (combine_exposure); its renders keep that level
    before, bounds = twin_config(fit).camera, field_bounds(CameraConfig)
    cam = before                                                # the twin's camera as fitted so far
    for lighting, r in rec.items():
        field = "full_well_e" if lighting == "normal" or "normal" not in rec else "dark_gain"
        sign = -1.0 if field == "full_well_e" else 1.0          # the noise falls with the full well
        exp_field, gain_field = (("normal_exposure_ms", "normal_gain") if lighting == "normal"
                                 else ("dark_exposure_ms", "dark_gain"))
        tried: list[tuple[float, float]] = []                   # (log value, log power)
        value = float(getattr(cam, field))
        for _ in range(RENDERS):
            sensor = {"full_well_e": cam.full_well_e, gain_field: getattr(cam, gain_field), field: value}
            exposure = getattr(before, exp_field) * _level_keeping(before, sensor["full_well_e"], gain_field,
                                                                   sensor[gain_field])
            size = {"camera.width_px": r["size_px"][0], "camera.height_px": r["size_px"][1]} if r["size_px"] else {}
            values = {"camera.lighting": lighting, f"camera.{field}": value, **size,
                      f"camera.{exp_field}": float(np.clip(exposure, *bounds[exp_field])),
                      **({"camera.image_format": r["image_format"]} if r["image_format"] else {}),
                      **({"camera.fps": float(r["fps"])} if r["fps"] else {})}
            noise = twin_frames(twin_so_far(fit), values, seconds=RENDER_SECONDS)["noise"]
            power = noise_power(r["bins"], noise["bins"]) if noise else None
            if not power or power <= 0:
                break
            tried.append((math.log(value), math.log(power)))
            if abs(power / r["power"] - 1) <= POWER_TOLERANCE:
                break
            goal = math.log(r["power"])
            if len(tried) == 1:
                step = sign * (goal - tried[0][1])               # a linear sensor's slope, in log
            else:
                (u0, p0), (u1, p1) = tried[-2], tried[-1]
                slope = (p1 - p0) / (u1 - u0) if u1 != u0 else 0.0
                step = (goal - p1) / slope if slope * sign > 0.05 else sign * (goal - p1)
            value = float(np.clip(math.exp(tried[-1][0] + step), *bounds[field]))
        if not tried:
            fit.missing.append(f"camera.{field}: the twin's {lighting} frames showed no noise to compare")
            continue
        u, p = min(tried, key=lambda t: abs(t[1] - math.log(r["power"])))
        fit.put("camera", field, round(math.exp(u), 3 if field == "dark_gain" else 0),
                f"the {lighting} frames' noise {r['power']:.3g} DN² at their levels ({r['sessions']} session(s) "
                f"pooled, {r['image_format'] or 'frames'}; photon-transfer slope {r['slope']:.3g}); the twin's "
                f"{math.exp(p):.3g} DN² at this value ({len(tried)} render(s))")
        cam = twin_config(fit).camera
        k = Exposure.from_config(cam, lighting).dn_per_electron
        for s in sessions:  # the sensor's DN per electron each session's lighting now has (the recovery's row)
            if s.get("camera", {}).get("lighting") == lighting and s["camera"].get("noise"):
                s["camera"]["noise"]["fitted_dn_per_e"] = k
    # the level is exposure x gain / full well: each fitted exposure follows the sensor exactly (to saturation)
    for exp_field, gain_field in (("normal_exposure_ms", "normal_gain"), ("dark_exposure_ms", "dark_gain")):
        if exp_field in fit.scene.get("camera", {}):
            scale = _level_keeping(before, cam.full_well_e, gain_field, getattr(cam, gain_field))
            if abs(scale - 1) > 1e-9:
                exposure = float(np.clip(getattr(before, exp_field) * scale, *bounds[exp_field]))
                fit.put("camera", exp_field, round(exposure, 3), fit.why[f"camera.{exp_field}"] + f"; then x "
                        f"{scale:.3f} with the fitted sensor (the level is exposure x gain / full well)")
    fit.missing.append("camera.read_noise_e: not fitted (under a DN in lit frames; JPEG hides it in dark ones)")
    if "dark" not in rec:
        fit.missing.append("camera.dark_gain: no dark session with a photon-transfer curve")
    elif "normal" not in rec:
        fit.missing.append("camera.dark_gain: no lit session to tell it from the full well (the dark frames set "
                           "the full well at the base's dark gain)")


def _level_keeping(before, full_well_e: float, gain_field: str, gain: float) -> float:
    """The factor on ``before``'s exposure that keeps its image level at this full well and gain (DN =
    electrons x gain x 255 / full well, electrons in proportion to the exposure)."""
    return full_well_e / before.full_well_e * getattr(before, gain_field) / gain
