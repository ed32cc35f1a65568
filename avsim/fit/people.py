"""The people and the light, from the LIDAR teacher's boxes and the camera's frames.

Walking speed: the teacher's detections of consecutive samples are linked into tracks (nearest within
:data:`GATE_M`, each detection used once); a speed is the centre's horizontal displacement over
:data:`BASELINE` samples divided by their time apart. Speeds above :data:`MOVING_MPS` are walking, the
rest standing, starting or stopping; the walking speed is the walking speeds' median and the pause share
the others' share. A pause is a run of slow links at least :data:`PAUSE_MIN_S` long with walking on both sides
(:func:`pause_episodes`); the walkers' pause probability is the recording's pauses per walking second times
the walking seconds per goal of a walker who pauses at every goal, simulated in the twin so far (its motion
alone: :func:`pause_calibration`).

This is the walkers' *path* speed as a rig sees it, turns and starts included, and the teacher's centre
sits on the visible side of a walker (nearer the rig): on simulated sessions it reads 5–13 % below the
pelvis's path speed by the same rule, and both are 10–25 % below the simulator's nominal
``walkers.speed_range_mps`` (the cruise speed). The teacher's box height is likewise not the walker's
height. So :func:`gait_calibration` walks one walker of a known cruise speed, height and step length
through a short simulated session of the twin so far and reads it the same way (the teacher's path speed
and box height, the heels' cadence): the ratios turn the recording's readings into the simulator's
numbers (:func:`avsim.fit.twin.combine`).
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np

GATE_M = 1.0
#: Faster is walking; slower is standing, starting or stopping (the teacher's centre jitters by ~0.1 m).
MOVING_MPS = 0.5
BASELINE = 2
#: A track's own speed and height need this many walking links (about 2 s of walking at 10 Hz samples).
TRACK_LINKS = 8
GAIT_MINUTES = 1.0
GAIT_SEED = 0
#: A pause: the links at or below MOVING_MPS for at least this long, with walking links on both sides.
PAUSE_MIN_S = 1.0
#: ... and walking this short between two slow runs is the teacher's centre jitter, not a restart.
JITTER_S = 0.5
#: The pause calibration walks one walker this long (motion only: about 76 goals at the lab's defaults).
PAUSE_MINUTES = 10.0
#: Fewer complete pauses than this in the recording leave the pauses at the base's values.
MIN_PAUSES = 8
#: A frame whose mean 8-bit level is below this is dark (simulated dark frames average ≈ 2, lit ≈ 60-120).
DARK_LEVEL = 20.0


def tracks(t_s: np.ndarray, xy: np.ndarray) -> list[np.ndarray]:
    """Detections linked into tracks by the teacher's own linker (:func:`avsim.teacher.link_tracks`:
    greedy nearest pairs of consecutive samples within :data:`GATE_M`): index arrays in time order.

    t_s : (n,) each detection's sample time; xy : (n, 2) its centre."""
    from avsim.teacher import link_tracks

    t_s, xy = np.asarray(t_s, float), np.asarray(xy, float)
    times = np.unique(t_s)
    rows = [np.flatnonzero(t_s == tk) for tk in times]
    ids = link_tracks([xy[r] for r in rows], times, GATE_M)
    idx, tid = np.concatenate(rows), np.concatenate(ids)
    return [idx[tid == k] for k in np.unique(tid)]


def track_speeds(t_s: np.ndarray, xy: np.ndarray, baseline: int = BASELINE) -> list[tuple[np.ndarray, np.ndarray]]:
    """(the track's detections, the speeds along it) for each track longer than ``baseline``: the centre's
    horizontal displacement over ``baseline`` samples divided by their time apart (over two samples the
    teacher's centre jitter counts half)."""
    t_s, xy = np.asarray(t_s, float), np.asarray(xy, float)
    out = []
    for tr in tracks(t_s, xy):
        if len(tr) > baseline:
            d = np.linalg.norm(xy[tr[baseline:]] - xy[tr[:-baseline]], axis=1)
            out.append((tr, d / (t_s[tr[baseline:]] - t_s[tr[:-baseline]])))
    return out


def pause_episodes(t_s: np.ndarray, parts: list[tuple[np.ndarray, np.ndarray]]) -> tuple[list[float], float]:
    """(the pauses' lengths in s, the walking seconds) along :func:`track_speeds` ``parts``: a pause is a
    maximal run of links at or below :data:`MOVING_MPS` lasting at least :data:`PAUSE_MIN_S`, with walking
    before and after it on the same track (a pause cut by a track's end is not counted); each link lasts the
    sample period, and walking shorter than :data:`JITTER_S` between two slow runs is the teacher's jitter
    (the runs are one pause)."""
    t_s = np.asarray(t_s, float)
    pauses, walking_s = [], 0.0
    for tr, s in parts:
        if len(s) < 2:
            continue
        dt = float(np.median(np.diff(t_s[tr])))
        slow = s <= MOVING_MPS
        walking_s += float(np.sum(~slow)) * dt
        cut = np.flatnonzero(np.diff(slow.astype(np.int8))) + 1
        runs = [[bool(r[0]), len(r)] for r in np.split(slow, cut)]  # [slow?, links], in order
        merged: list[list] = []
        for k, (is_slow, n) in enumerate(runs):
            inner = 0 < k < len(runs) - 1
            if not is_slow and inner and n * dt < JITTER_S:
                is_slow = True
            if merged and merged[-1][0] == is_slow:
                merged[-1][1] += n
            else:
                merged.append([is_slow, n])
        for k in range(1, len(merged) - 1):
            if merged[k][0] and merged[k][1] * dt >= PAUSE_MIN_S - 1e-9:
                pauses.append(round(merged[k][1] * dt, 3))
    return pauses, walking_s


def link_speeds(t_s: np.ndarray, xy: np.ndarray, baseline: int = BASELINE) -> np.ndarray:
    """Every track's speeds (m/s, :func:`track_speeds`), one array."""
    return _joined(track_speeds(t_s, xy, baseline))


def _joined(parts: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    return np.concatenate([s for _, s in parts]) if parts else np.zeros(0)


def walking(speeds: np.ndarray) -> dict:
    """{"walking_speed_mps": median of the walking speeds, "pause_share", "links"}."""
    s = np.asarray(speeds, float)
    moving = s[s > MOVING_MPS]
    return {"walking_speed_mps": float(np.median(moving)) if len(moving) else None,
            "pause_share": float(np.mean(s <= MOVING_MPS)) if len(s) else None, "links": int(len(s))}


def fit_people(teacher_cols: dict) -> dict:
    """Walking from the teacher's columns (teacher.csv or :func:`avsim.teacher.label_session`); per track with
    at least :data:`TRACK_LINKS` walking links, its median walking speed and box height (one person each)."""
    det = np.asarray(teacher_cols["det"], int) >= 0
    t = np.asarray(teacher_cols["t_center_s"], float)[det]
    xy = np.stack([np.asarray(teacher_cols["x"], float), np.asarray(teacher_cols["y"], float)], 1)[det]
    h = np.asarray(teacher_cols["h"], float)[det]
    parts = track_speeds(t, xy) if len(t) else []
    out = walking(_joined(parts))
    out["pauses_s"], out["walking_s"] = pause_episodes(t, parts)
    speeds, heights = [], []
    for tr, s in parts:
        if np.sum(s > MOVING_MPS) >= TRACK_LINKS:
            speeds.append(float(np.median(s[s > MOVING_MPS])))
            heights.append(float(np.median(h[tr])))
    times = np.unique(np.asarray(teacher_cols["t_center_s"], float))
    out.update(detections=int(det.sum()), samples=int(len(np.unique(np.asarray(teacher_cols["sample"])))),
               sample_dt_s=float(np.median(np.diff(times))) if len(times) > 1 else None,
               box_height_m=float(np.median(h)) if len(h) else None, track_speeds_mps=speeds,
               track_heights_m=heights)
    return out


def heel_cadence(footsteps: dict) -> float | None:
    """One over the median interval between consecutive heel strikes (of either foot) up to 1 s apart, from
    footsteps.csv's columns."""
    if not footsteps:
        return None
    t = np.sort(np.asarray(footsteps["t_s"], float)[np.asarray(footsteps["kind"]).astype(str) == "heel"])
    d = np.diff(t)
    d = d[d <= 1.0]
    return float(1 / np.median(d)) if len(d) else None


def gait_calibration(spec, speed_mps: float, height_m: float, step_factor: float,
                     minutes: float = GAIT_MINUTES) -> dict:
    """{"speed_mps": the teacher's path speed, "height_m": its box height, "cadence_sps": the heels'
    cadence} of one walker at exactly ``speed_mps`` (cruise), ``height_m`` and ``step_factor`` (step length
    / height) in a simulated LIDAR-only session of the twin so far (``spec``), labelled by the teacher."""
    import avsim
    from avsim.teacher import label_session

    one = lambda v: [float(v), float(v)]  # a range that draws exactly v
    with tempfile.TemporaryDirectory(prefix="avsim-fit-") as tmp:
        avsim.generate_dataset(Path(tmp) / "d", people=1, minutes=minutes, seed=GAIT_SEED, scene=spec,
                               values={"camera.enabled": False, "audio.enabled": False, "samples.sensors": "samples",
                                       "walkers.speed_range_mps": one(speed_mps), "walkers.height_range_m": one(height_m),
                                       "walkers.step_length_factor_range": one(step_factor)})
        s = avsim.open(Path(tmp) / "d").sessions[0]
        cols, _ = label_session(s)
        p = fit_people(cols)
        return {"speed_mps": p["walking_speed_mps"], "height_m": p["box_height_m"],
                "cadence_sps": heel_cadence(s.footsteps)}


def pause_calibration(spec, sample_dt_s: float, minutes: float = PAUSE_MINUTES) -> dict:
    """{"pauses_per_walking_s", "overhead_s", "pauses"} of one walker of ``spec`` who pauses at every goal
    (``walkers.pause_probability`` = 1), its motion alone (:func:`avsim.world.motion.simulate_tracks`), its
    pelvis read at the recording's sample period ``sample_dt_s`` by :func:`pause_episodes`: the pauses per
    walking second, and how much longer a read pause is than the simulator's (its slowing and starting)."""
    from avsim.rng import fixed
    from avsim.world.individuals import draw_individual
    from avsim.world.motion import simulate_tracks

    cfg = spec.with_values({"walkers.pause_probability": 1.0}).draw(fixed("fit.pauses"))
    person = draw_individual(0, cfg.walkers, fixed("fit.pauses.person"))
    track = simulate_tracks(cfg, [person], minutes * 60.0, fixed("fit.pauses.walk"))[0]
    t = np.arange(0.0, track.t_s[-1], sample_dt_s)
    xy = np.stack([np.interp(t, track.t_s, track.xy_m[:, j]) for j in range(2)], 1)
    read, walking_s = pause_episodes(t, track_speeds(t, xy))
    w = track.walking.astype(np.int8)
    starts, ends = np.flatnonzero(np.diff(w) == -1), np.flatnonzero(np.diff(w) == 1)
    true = [(e - s) / cfg.walkers.trajectory_rate_hz for s, e in zip(starts, ends[ends > starts[0]])] if len(starts) else []
    if not read or not true or walking_s <= 0:
        return {"pauses_per_walking_s": None, "overhead_s": None, "pauses": len(read)}
    return {"pauses_per_walking_s": len(read) / walking_s, "overhead_s": float(np.mean(read) - np.mean(true)),
            "pauses": len(read)}


def combine_pauses(fit, sessions: list[dict]) -> None:
    """``walkers.pause_probability`` and ``pause_range_s`` from the teacher's tracks' pauses
    (:func:`pause_episodes`), through one walker who pauses at every goal in the twin so far
    (:func:`pause_calibration`): the probability is the recording's pauses per walking second over the
    calibration's, the lengths the recorded ones less the calibration's overhead (mean ± sqrt(3) sd)."""
    from avsim.config.walkers import WalkerConfig

    from .fitted import field_bounds, twin_so_far

    ppl = [s["people"] for s in sessions if s.get("people", {}).get("walking_s")]
    pauses = [d for p in ppl for d in p.get("pauses_s", [])]
    walking_s = float(sum(p["walking_s"] for p in ppl))
    if len(pauses) < MIN_PAUSES:
        fit.missing.append(f"walkers.pause_probability, pause_range_s: {len(pauses)} complete pause(s) in "
                           f"{walking_s / 60:.1f} walking minute(s) of teacher tracks; at least {MIN_PAUSES} needed")
        return
    dts = [p["sample_dt_s"] for p in ppl if p.get("sample_dt_s")]
    cal = pause_calibration(twin_so_far(fit), float(np.median(dts)) if dts else 0.1)
    if not cal["pauses_per_walking_s"]:
        fit.missing.append("walkers.pause_probability: the calibration walker made no pause")
        return
    rate = len(pauses) / walking_s
    p = float(np.clip(rate / cal["pauses_per_walking_s"], 0.0, 1.0))
    fit.put("walkers", "pause_probability", round(p, 3),
            f"{len(pauses)} pause(s) in {walking_s / 60:.1f} walking minute(s) of teacher tracks "
            f"({rate * 60:.2f} a minute) over {cal['pauses_per_walking_s'] * 60:.2f} a minute for a walker who "
            f"pauses at every goal ({cal['pauses']} pauses in {PAUSE_MINUTES:g} min of the twin's motion)",
            round(p * math.sqrt(1 / len(pauses) + 1 / cal["pauses"]), 3))
    lo, hi = field_bounds(WalkerConfig)["pause_range_s"]
    true = np.asarray(pauses) - cal["overhead_s"]
    fit.put("walkers", "pause_range_s", _range(float(np.mean(true)), list(true), 0.1, lo, hi),
            f"the recorded pauses' mean {np.mean(pauses):.2f} s less {cal['overhead_s']:.2f} s, the calibration "
            f"walker's slowing and starting; ± sqrt(3) sd of {len(pauses)} pause(s)")


def fit_lighting(session, frames: int = 24) -> dict:
    """{"lighting": normal | dark | None, "mean_level"}: the mean 8-bit level of frames spread over the session."""
    from avsim.dataset import spread_over

    pick = spread_over(np.asarray(session.frames.get("frame", []), int), frames)
    if len(pick) == 0:
        return {"lighting": None, "mean_level": None}
    level = float(np.mean([session.image(int(f)).mean() for f in pick]))
    return {"lighting": "dark" if level < DARK_LEVEL else "normal", "mean_level": level, "frames_read": int(len(pick))}


#: The camera calibrations render this long a twin session (frames at :data:`EXPOSURE_FPS`), at most this wide.
EXPOSURE_SECONDS = 3.0
EXPOSURE_FPS = 4.0
EXPOSURE_WIDTH_PX = 320


def twin_frames(spec, values: dict, seconds: float = EXPOSURE_SECONDS) -> dict:
    """{"mean_level", "median_image", "noise"} of a ``seconds`` long camera-only simulated session of ``spec``
    with ``values`` (e.g. the lighting and an exposure), read as a recording is (:func:`fit_lighting`,
    :func:`avsim.fit.look.median_image`, :func:`avsim.fit.sensor.session_noise`)."""
    import avsim

    from .look import median_image
    from .sensor import session_noise

    with tempfile.TemporaryDirectory(prefix="avsim-fit-") as tmp:
        avsim.generate_dataset(Path(tmp) / "d", people=1, minutes=seconds / 60, seed=GAIT_SEED, scene=spec,
                               values={"audio.enabled": False, "lidar.enabled": False, "camera.fps": EXPOSURE_FPS,
                                       **values})
        s = avsim.open(Path(tmp) / "d").sessions[0]
        return {"mean_level": float(fit_lighting(s)["mean_level"]), "median_image": median_image(s),
                "noise": session_noise(s)}


#: A walker's value drawn uniformly from [a, b] has standard deviation (b - a) / sqrt(12): the half-width
#: of the range that spreads as the recorded people do is sqrt(3) times their standard deviation.
UNIFORM_HALF_WIDTH = math.sqrt(3.0)
#: The calibration walker's first cruise speed: the path speed over this (the teacher reads 10-25 % low).
PATH_OVER_CRUISE = 0.85


def _range(centre: float, per_person: list[float], floor: float, lo: float, hi: float) -> list[float]:
    """[centre - w, centre + w], w = sqrt(3) sd of the people's values (at least ``floor``), inside [lo, hi]."""
    sd = float(np.std(per_person, ddof=1)) if len(per_person) >= 2 else 0.0
    w = max(floor, UNIFORM_HALF_WIDTH * sd)
    return [round(max(lo, centre - w), 3), round(min(hi, centre + w), 3)]


def combine_gait(fit, sessions: list[dict]) -> None:
    """``walkers.speed_range_mps``, ``height_range_m`` and ``step_length_factor_range`` from the teacher's
    tracks (path speed, box height) and the steps' cadence, turned into the simulator's numbers by one
    walker of known gait in the twin so far (:func:`avsim.fit.people.gait_calibration`)."""
    from avsim.config.walkers import WalkerConfig

    from .fitted import field_bounds, twin_so_far

    bounds = field_bounds(WalkerConfig)
    ppl = [s["people"] for s in sessions if s.get("people", {}).get("walking_speed_mps") is not None]
    v = float(np.median([p["walking_speed_mps"] for p in ppl]))
    h = float(np.median([p["box_height_m"] for p in ppl]))
    cads = [s["audio"]["cadence_sps"] for s in sessions if s.get("audio", {}).get("cadence_sps")]
    cad = float(np.median(cads)) if cads else None
    v0 = float(np.clip(v / PATH_OVER_CRUISE, *bounds["speed_range_mps"]))
    h0 = float(np.clip(h, *bounds["height_range_m"]))
    f0 = float(np.clip(v0 / (cad * h0) if cad else 0.41, *bounds["step_length_factor_range"]))
    cal = gait_calibration(twin_so_far(fit), v0, h0, f0)
    if cal["speed_mps"] is None or cal["height_m"] is None:
        fit.missing.append("walkers.speed_range_mps, height_range_m: the calibration walker was not tracked")
        return
    r_v, r_h = cal["speed_mps"] / v0, cal["height_m"] / h0
    cruise, height = v / r_v, h / r_h
    for s in sessions:
        if s.get("people", {}).get("walking_speed_mps") is not None:
            s["people"].update(fitted_cruise_mps=round(s["people"]["walking_speed_mps"] / r_v, 3),
                               fitted_height_m=round(s["people"]["box_height_m"] / r_h, 3))
    tracks_v = [x / r_v for p in ppl for x in p.get("track_speeds_mps", [])]
    tracks_h = [x / r_h for p in ppl for x in p.get("track_heights_m", [])]
    fit.put("walkers", "speed_range_mps", _range(cruise, tracks_v, 0.05, *bounds["speed_range_mps"]),
            f"cruise {cruise:.3f} m/s: the teacher's path speed {v:.3f} m/s (median of {len(ppl)} session(s)) over "
            f"{r_v:.3f}, the calibration walker's path / cruise; ± sqrt(3) sd of {len(tracks_v)} track(s)")
    fit.put("walkers", "height_range_m", _range(height, tracks_h, 0.03, *bounds["height_range_m"]),
            f"{height:.3f} m: the teacher's box height {h:.3f} m over {r_h:.3f}, the calibration walker's box / "
            f"height; ± sqrt(3) sd of {len(tracks_h)} track(s)")
    if cad is None or cal["cadence_sps"] is None:
        fit.missing.append("walkers.step_length_factor_range: no cadence (no audio steps)")
        return
    r_c = cal["cadence_sps"] * f0 * h0 / v0  # the heels' cadence over cruise / step length
    factor = cruise * r_c / (cad * height)
    per = [s["people"]["fitted_cruise_mps"] * r_c / (s["audio"]["cadence_sps"] * s["people"]["fitted_height_m"])
           for s in sessions if s.get("people", {}).get("fitted_cruise_mps") and s.get("audio", {}).get("cadence_sps")]
    fit.put("walkers", "step_length_factor_range", _range(factor, per, 0.01, *bounds["step_length_factor_range"]),
            f"{factor:.3f}: cruise / (cadence {cad:.3f} steps/s x height), {r_c:.3f} as the calibration walker "
            f"needs; ± sqrt(3) sd of {len(per)} session(s)")
