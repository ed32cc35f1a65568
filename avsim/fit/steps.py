"""The footsteps' level at 1 m and their SNR, read where the steps are, calibrated through the engine.

:func:`measure` takes the array's step peaks (:func:`avsim.fit.audio.step_times`) and, at each, the walker's
place on the floor (the LIDAR teacher's track, interpolated to the step; one walker at a time) and every
healthy mic's strongest :data:`WINDOW_S` window within :data:`SEARCH_S` of the peak (the simulator's level
window): its power less the mic's quiet power is the step's, divided by the mic's fitted gain; the level at
1 m adds 20 log10 of the distance from the step to the mic, the SNR is the step's power over the quiet
power. Each is the median over steps and mics: the *apparent* level and SNR.

They are not yet the simulator's numbers: a window 50 ms long at the mic holds the early reflections too,
the walker's centre is not the striking foot, the peaks are mostly heels but not only, and the simulator's
SNR is the median over every contact, toe-offs included. So :func:`calibration` simulates the twin so far
(its room, rig and noise level) with walkers at the apparent level, measures the same way with the
simulated walker's own track, and the differences between the simulator's truths there and the apparent
values are the offsets the fit adds to the recording's (:func:`avsim.fit.twin.combine`); the quiet level,
which the quietest frames read low, gets its offset from the same session.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

WINDOW_S = 0.05
SEARCH_S = 0.1
#: Interpolate a track's position to a step only between detections at most this far apart.
MAX_GAP_S = 1.0
MIN_STEPS = 10
#: Octave bands of a step's spectrum profile (the preset match).
PROFILE_HZ = (125, 250, 500, 1000, 2000, 4000, 8000)
#: The twin's walkers draw their heel level from the fitted one ± this (at least; more where sessions differ).
LEVEL_HALF_WIDTH_DB = 2.0
#: The calibration's walkers start at the apparent level plus this (the floor's image and the early
#: reflections add 6.5-9.6 dB on four simulated rooms), and run again at the fitted level when that is more
#: than 1 dB away (louder steps than the recording's would leak into the quiet frames).
FIRST_OFFSET_DB = -7.5
CALIBRATION_MINUTES = 1.0
PRESET_MINUTES = 0.3
CALIBRATION_SEED = 0


def track_xy(t_s: np.ndarray, xy: np.ndarray, at: np.ndarray) -> np.ndarray:
    """(len(at), 2) position at each time of ``at`` from detections (t_s, xy) of one walker at a time:
    linear between consecutive sample times at most :data:`MAX_GAP_S` apart with exactly one detection each,
    NaN elsewhere."""
    t_s, xy, at = np.asarray(t_s, float), np.asarray(xy, float), np.asarray(at, float)
    times, counts = np.unique(t_s, return_counts=True)
    keep = np.isin(t_s, times[counts == 1])
    order = np.argsort(t_s[keep])
    tt, pp = t_s[keep][order], xy[keep][order]
    out = np.full((len(at), 2), np.nan)
    if len(tt) < 2:
        return out
    k = np.clip(np.searchsorted(tt, at), 1, len(tt) - 1)   # tt[k - 1] <= at <= tt[k]
    ok = (at >= tt[0]) & (at <= tt[-1]) & (tt[k] - tt[k - 1] <= MAX_GAP_S)
    for j in range(2):
        out[ok, j] = np.interp(at[ok], tt, pp[:, j])
    return out


def measure(x_int: np.ndarray, fs: int, steps_t: np.ndarray, steps_xy: np.ndarray, mics_m: np.ndarray,
            quiet_db_spl, gain_db, full_scale_db_spl: float) -> dict:
    """{"level_db", "snr_db", "profile_db", "steps"}: the apparent level at 1 m (dB SPL) and SNR (dB), and
    the window's octave-band levels (:data:`PROFILE_HZ`) against its total, medians over the steps with a
    position and the healthy mics (``gain_db`` None for a faulty one); ``quiet_db_spl`` each mic's quiet level,
    ``steps_xy`` (n, 2) world positions on the floor (NaN: unknown), ``mics_m`` (M, 3) world."""
    from avsim.sensors.acoustics.levels import BAND_MARGIN_S, band_energies, octave_bands

    w = int(round(WINDOW_S * fs))
    h = max(1, w // 10)
    margin = int(round(BAND_MARGIN_S * fs))
    bands = octave_bands(PROFILE_HZ, fs)
    levels, snrs, profiles = [], [], []
    use = [i for i, g in enumerate(gain_db) if g is not None]
    quiet = {i: 10 ** ((quiet_db_spl[i] - full_scale_db_spl) / 10) for i in use}
    mics = np.asarray(mics_m, float)
    for t, p in zip(steps_t, steps_xy):
        if not np.all(np.isfinite(p)):
            continue
        a, b = int((t - SEARCH_S) * fs), int((t + SEARCH_S) * fs) + w
        if a - margin < 0 or b + margin > len(x_int):
            continue
        src = np.array([p[0], p[1], 0.0])
        for i in use:
            seg = x_int[a:b, i].astype(np.float64) / 32767.0
            c = np.concatenate([[0.0], np.cumsum(seg ** 2)])
            sums = c[w::h] - c[:-w:h][: len(c[w::h])]
            k = int(np.argmax(sums))
            step = sums[k] / w - quiet[i]
            if step <= 0:
                continue
            d = float(np.linalg.norm(mics[i] - src))
            levels.append(10 * np.log10(step / 10 ** (gain_db[i] / 10)) + full_scale_db_spl + 20 * np.log10(d))
            snrs.append(10 * np.log10(step / quiet[i]))
            at = a + k * h
            e = band_energies(x_int[at - margin: at + w + margin, i].astype(np.float64) / 32767.0, fs, bands,
                              core=(margin, margin + w))[0]
            profiles.append(10 * np.log10(np.maximum(e, 1e-30) / e.sum()))
    n = len(levels) // max(1, len(use))
    if n < MIN_STEPS:
        return {"level_db": None, "snr_db": None, "profile_db": None, "steps": n}
    return {"level_db": float(np.median(levels)), "snr_db": float(np.median(snrs)),
            "profile_db": np.round(np.median(profiles, axis=0), 2).tolist(), "steps": n}


def measure_session(x_int, fs, audio_fit: dict, t_s, xy_world, mics_m) -> dict:
    """:func:`measure` for one session: the step peaks and quiet levels, gains and full scale its fitted audio
    found (:func:`avsim.fit.audio.fit_audio`) and the walker's track (t_s, xy_world)."""
    t = np.asarray(audio_fit["step_times_s"], float)
    return measure(x_int, fs, t, track_xy(t_s, xy_world, t), mics_m, audio_fit["noise_level_per_mic_db_spl"],
                   audio_fit["gain_db"], audio_fit["full_scale_db_spl"])


def calibration(spec, level_db: float, minutes: float = CALIBRATION_MINUTES, values: dict | None = None) -> dict:
    """{"apparent": measure_session() on a simulated audio-only session of ``spec`` with walkers at
    ``level_db`` (and ``values``, e.g. a footstep preset), **footstep_truth() there, "apparent_noise_db" and
    "apparent_slope_db_per_oct": its quiet level and spectral slope as :func:`avsim.fit.audio.fit_audio`
    reads them, "noise_db": the truth}."""
    import avsim

    from .audio import fit_audio

    with tempfile.TemporaryDirectory(prefix="avsim-fit-") as tmp:
        avsim.generate_dataset(Path(tmp) / "d", people=1, minutes=minutes, seed=CALIBRATION_SEED, scene=spec,
                               values={"camera.enabled": False, "lidar.enabled": False,
                                       "walkers.level_range_db": [level_db, level_db], **(values or {})})
        s = avsim.open(Path(tmp) / "d").sessions[0]
        x, fs = s.audio()
        au = fit_audio(x, fs, float(s.meta["config"]["audio"]["full_scale_db_spl"]))
        tr = s.trajectory
        xy = np.stack([np.asarray(tr["pelvis_x"], float), np.asarray(tr["pelvis_y"], float)], 1)
        app = measure_session(x, fs, au, np.asarray(tr["t_s"], float), xy, np.asarray(s.meta["mics"]["positions_m"]))
        noise = s.meta["audio"]["noise"]
        return {"apparent": app, **footstep_truth(s.footsteps), "apparent_noise_db": au["noise_level_db_spl"],
                "apparent_slope_db_per_oct": au["noise_slope_db_per_oct"],
                "noise_db": quiet_level(noise["ambient_level_db_spl"], noise["self_noise_db_spl"])}


def footstep_truth(footsteps: dict) -> dict:
    """{"level_db": the heels' median level at 1 m, "snr_db": the median SNR over contacts and mics}, as the
    simulator defines them (footsteps.csv's columns)."""
    heel = np.asarray(footsteps["kind"]).astype(str) == "heel"
    snr = np.concatenate([np.asarray(footsteps[k], float) for k in footsteps if k.startswith("snr_db_mic")])
    return {"level_db": float(np.median(np.asarray(footsteps["level_db"], float)[heel])),
            "snr_db": float(np.median(snr))}


def quiet_level(ambient_db_spl: float, self_noise_db_spl: float) -> float:
    """The level a mic hears between footsteps: the ambient field and its own self-noise, in power."""
    return float(10 * np.log10(10 ** (ambient_db_spl / 10) + 10 ** (self_noise_db_spl / 10)))


def preset_profiles(spec, level_db: float, minutes: float = PRESET_MINUTES, workers: int = 1) -> dict[str, list[float]]:
    """{"FOOTWEAR_FLOOR": octave profile}: each footwear × floor's steps as :func:`measure` reads them in a
    simulated session of the twin so far with one walker at ``level_db``; ``workers`` processes simulate them."""
    from concurrent.futures import ProcessPoolExecutor
    from functools import partial

    from avsim.config.walkers import FOOTWEAR
    from avsim.sensors.acoustics.footsteps import FLOORS

    keys = [(fw, fl) for fw in FOOTWEAR for fl in FLOORS]
    values = [{"walkers.footwear": [fw], "room.floor_surface": fl} for fw, fl in keys]
    run = partial(calibration, spec, level_db, minutes)
    if workers > 1:
        with ProcessPoolExecutor(min(workers, len(keys))) as pool:
            cals = list(pool.map(run, values))
    else:
        cals = [run(v) for v in values]
    return {f"{fw}_{fl}": c["apparent"]["profile_db"] for (fw, fl), c in zip(keys, cals)
            if c["apparent"]["profile_db"] is not None}


def nearest_preset(profile_db, references: dict[str, list[float]]) -> tuple[str, dict[str, float]]:
    """(the nearest "FOOTWEAR_FLOOR", {preset: rms dB}): rms difference of the octave profiles."""
    rms = {k: round(float(np.sqrt(np.mean((np.asarray(v) - np.asarray(profile_db)) ** 2))), 2)
           for k, v in references.items()}
    return min(rms, key=lambda k: rms[k]), rms
