"""The room's reverberation from the recorded footsteps: the walls', floor's and ceiling's materials whose
engine rings as the steps do, and the engine's T30 there.

After a step's peak, 15–25 dB of decay stand above the noise in an octave band, so the decay read from
footsteps is not T30 itself (the engine's rooms differ by up to 6× between their early and late decay:
:mod:`avsim.fit.reverb`). Instead the whole heel-aligned envelope is matched through the engine:

* **Measured** (:func:`step_envelopes`): at each of the array's step peaks with a teacher track, each healthy
  mic's band energy in :data:`FRAME_S` frames (:data:`BANDS_HZ`, 4th-order Butterworth octaves), aligned at
  the frame of its largest 200 Hz – 8 kHz energy within :data:`SEARCH_S` of the peak, averaged over steps and
  mics: the *step envelope*, :data:`SPAN_S` long. With it, where the steps were and the other steps'
  times relative to each (their tails and heads fall into the envelope too).
* **Modelled** (:func:`exact_envelope`): the engine's RIR from those places (the walker's centre on the floor)
  to the mics, convolved with a heel of the base preset's footwear, read exactly as the recording was. The
  recording is then matched over its first :data:`FIT_S` by a positive mix, per band, of the steps
  (:func:`score`): the heel's envelope with the neighbours', the forefoot's a delay later (the delay searched),
  and the noise floor; the misfit is the mean squared difference in dB.
* **Searched** (:func:`fit_materials`): every wall × floor × ceiling material the config allows, through a
  fast incoherent image-energy model of the same envelope (:func:`image_energy`) that the exact engine
  model corrects frame by frame at the current best (:data:`ITERATIONS` engine builds). The twin takes the
  best combination's materials; its T30 is the engine's at the reference point.

Measured on the held-out hall's 8 minutes of one walker (heels 13–27 dB above the noise): wood walls, a hard
floor and an absorbing ceiling (the hall's own: wood, audience floor, fissured tiles), T30 1.57, 1.70, 1.67,
1.45, 1.44 s at 250 Hz–4 kHz against its true 1.56, 1.69, 1.73, 1.50, 1.50 s.
"""

from __future__ import annotations

import numpy as np

FRAME_S = 0.005
#: Frames kept before the aligned peak.
PRE_FRAMES = 4
SPAN_S = 1.2
FIT_S = 0.6
SEARCH_S = 0.1
BANDS_HZ = (250.0, 500.0, 1000.0, 2000.0, 4000.0)
#: Steps' places the exact model averages over, and the search's engine builds.
MODEL_STEPS = 8
ITERATIONS = 3
#: Fewer steps than this (with a track, over every session) leave the reverberation unfitted.
MIN_STEPS = 40
#: The forefoot's delay after the heel, searched in frames.
TOE_FRAMES = range(14, 40, 2)


def _frames() -> tuple[int, int]:
    """(frames in the envelope, frames after the aligned one)."""
    n_after = int(round(SPAN_S / FRAME_S))
    return PRE_FRAMES + n_after, n_after


def filters(fs: int) -> tuple:
    """(the 200 Hz – 8 kHz alignment band, {band Hz: its octave}) as second-order sections."""
    from scipy.signal import butter

    top = min(8000.0, 0.45 * fs)
    wide = butter(4, [200.0, top], btype="bandpass", fs=fs, output="sos")
    return wide, {b: butter(4, [b / 2 ** 0.5, min(b * 2 ** 0.5, 0.45 * fs)], btype="bandpass", fs=fs, output="sos")
                  for b in BANDS_HZ}


def _framed(y: np.ndarray, n: int) -> np.ndarray:
    """Mean square over consecutive ``n``-sample frames (the last partial frame dropped)."""
    k = len(y) // n
    return (y[: k * n].astype(np.float64) ** 2).reshape(k, n).mean(1)


def _aligned(e: np.ndarray, f0: int) -> np.ndarray:
    """The envelope's frames around ``f0`` (:data:`PRE_FRAMES` before), zero beyond ``e``."""
    ne, _ = _frames()
    out = np.zeros(ne)
    a = f0 - PRE_FRAMES
    part = e[max(a, 0): a + ne]
    out[max(-a, 0): max(-a, 0) + len(part)] = part
    return out


def step_envelopes(x: np.ndarray, fs: int, steps_t: np.ndarray, steps_xy: np.ndarray, healthy) -> dict:
    """{"envelope": {band: (frames,)} the mean step envelope, "pairs": steps × mics averaged, "positions_xy":
    (n, 2) the steps' places, "shifts": (2 n_after + 1,) the other steps per step at each frame offset,
    "steps"} for one session: ``x`` (samples, mics) float, the array's step peaks ``steps_t`` with the track's
    ``steps_xy`` (NaN: unknown, skipped), ``healthy`` the mics to read."""
    from scipy.signal import sosfilt

    ne, n_after = _frames()
    n = int(round(FRAME_S * fs))
    wide, bands = filters(fs)
    steps_t, steps_xy = np.asarray(steps_t, float), np.asarray(steps_xy, float)
    k_total = len(x) // n
    keep = [i for i, (t, p) in enumerate(zip(steps_t, steps_xy))
            if np.all(np.isfinite(p)) and (t - SEARCH_S) / FRAME_S >= PRE_FRAMES
            and (t + SEARCH_S) / FRAME_S + n_after < k_total]
    acc = {b: np.zeros(ne) for b in BANDS_HZ}
    for m in healthy:
        xm = np.asarray(x[:, m], np.float64)
        bb = _framed(sosfilt(wide, xm), n)
        peaks = []
        for i in keep:
            a = int((steps_t[i] - SEARCH_S) / FRAME_S)
            peaks.append(a + int(np.argmax(bb[a: int((steps_t[i] + SEARCH_S) / FRAME_S)])))
        for b, sos in bands.items():
            e = _framed(sosfilt(sos, xm), n)
            for f0 in peaks:
                acc[b] += _aligned(e, f0)
    pairs = len(keep) * len(healthy)
    shifts = np.zeros(2 * n_after + 1)
    for i in keep:
        d = np.round((steps_t - steps_t[i]) / FRAME_S).astype(int)
        d = d[(np.abs(d) <= n_after) & (np.arange(len(steps_t)) != i)]
        np.add.at(shifts, d + n_after, 1.0)
    return {"envelope": {b: (v / max(pairs, 1)).tolist() for b, v in acc.items()}, "pairs": pairs,
            "positions_xy": steps_xy[keep].tolist(), "shifts": (shifts / max(len(keep), 1)).tolist(),
            "steps": len(keep)}


def pooled(parts: list[dict]) -> dict | None:
    """The sessions' :func:`step_envelopes` as one: envelopes and shifts weighted by their pairs and steps,
    every place kept. None when no session has a step."""
    parts = [p for p in parts if p and p["steps"]]
    if not parts:
        return None
    pairs = sum(p["pairs"] for p in parts)
    steps = sum(p["steps"] for p in parts)
    return {"envelope": {b: sum(np.asarray(p["envelope"][b]) * p["pairs"] for p in parts) / pairs for b in BANDS_HZ},
            "shifts": sum(np.asarray(p["shifts"]) * p["steps"] for p in parts) / steps,
            "positions_xy": np.concatenate([np.asarray(p["positions_xy"], float) for p in parts]),
            "pairs": pairs, "steps": steps}


def heel_sound(footwear: str, floor: str, fs: int) -> np.ndarray:
    """A dry heel strike of the footwear on the floor (the model's source; its level does not matter)."""
    from avsim.rng import fixed
    from avsim.sensors.acoustics.footsteps import load_preset, synth_contact

    return synth_contact(load_preset(footwear, floor), "heel", 60.0, fs, fixed("fit.decay.heel"))


def exact_envelope(eng, heel: np.ndarray, positions_xy: np.ndarray, mics_m: np.ndarray) -> dict:
    """{band: (frames,)} the engine ``eng``'s step envelope: its RIR from each place (on the floor, at the
    engine's source height) to each mic, convolved with ``heel`` and read as :func:`step_envelopes` reads a
    recording (each place a different tail realisation)."""
    from scipy.signal import fftconvolve, sosfilt

    fs = eng.fs
    n = int(round(FRAME_S * fs))
    wide, bands = filters(fs)
    mics = np.asarray(mics_m, float)
    acc = {b: 0.0 for b in BANDS_HZ}
    for j, (px, py) in enumerate(positions_xy):
        h = eng.rir([px, py, float(eng.spec.source_height_m)], mics, realization=j, symmetry=j)
        y = fftconvolve(h, heel[None], axes=1)
        for m in range(len(mics)):
            f0 = int(np.argmax(_framed(sosfilt(wide, y[m]), n)))
            for b, sos in bands.items():
                acc[b] = acc[b] + _aligned(_framed(sosfilt(sos, y[m]), n), f0)
    return {b: np.asarray(v) / (len(positions_xy) * len(mics)) for b, v in acc.items()}


def hit_bins(size_m, c: float) -> tuple[int, int]:
    """(wall, ceiling) reflection counts an image arriving within :data:`SPAN_S` can have, plus a margin."""
    reach = c * SPAN_S + float(np.linalg.norm(size_m))
    return (int(reach / size_m[0] + reach / size_m[1]) + 6, int(reach / (2 * size_m[2])) + 3)


def image_energy(size_m, origin_m, c: float, positions_xy: np.ndarray, mics_m: np.ndarray,
                 source_z_m: float) -> np.ndarray:
    """(frames after the direct sound, wall hits, ceiling hits, floor hits - ceiling hits + 1) float32: the
    summed 1 / d² of the shoebox's image sources per frame of their delay after the direct sound, mean over the
    places and mics (the incoherent ray limit of the engine's energy); :func:`hit_bins` wall and ceiling hits.
    An image meets the floor as often as the ceiling, or once more or less, hence the last axis of three."""
    _, n_after = _frames()
    size, origin = np.asarray(size_m, float), np.asarray(origin_m, float)
    max_wall, max_flat = hit_bins(size, c)
    out = np.zeros(n_after * max_wall * max_flat * 3)
    pairs = 0
    for px, py in positions_xy:
        s = np.array([px, py, source_z_m]) - origin
        for mic in np.asarray(mics_m, float):
            m = mic - origin
            d0 = float(np.linalg.norm(s - m))
            reach = d0 + c * SPAN_S
            axes = []
            for a in range(3):
                k = np.arange(-int(reach / (2 * size[a])) - 2, int(reach / (2 * size[a])) + 3)
                pos = np.concatenate([2 * k * size[a] + s[a], 2 * k * size[a] - s[a]]) - m[a]
                at_0 = np.concatenate([np.abs(k), np.abs(k - 1)])   # reflections on the plane at 0
                at_l = np.concatenate([np.abs(k), np.abs(k)])        # ... and on the plane at L
                axes.append((pos, at_0, at_l))
            (X, x0, x1), (Y, y0, y1), (Z, z0, z1) = axes
            d2 = X[:, None, None] ** 2 + Y[None, :, None] ** 2 + Z[None, None, :] ** 2
            frame = np.floor(((np.sqrt(d2) - d0) / c + FRAME_S / 2) / FRAME_S).astype(np.int64)
            walls = ((x0 + x1)[:, None] + (y0 + y1)[None, :])[:, :, None]
            ceil = z1[None, None, :]
            extra = (z0 - z1 + 1)[None, None, :]
            ok = (frame >= 0) & (frame < n_after)
            ok &= (walls < max_wall) & (ceil < max_flat)  # (always, by hit_bins' reach)
            idx = ((frame * max_wall + walls) * max_flat + ceil) * 3 + extra
            out += np.bincount(idx[ok], weights=1.0 / d2[ok], minlength=out.size)
            pairs += 1
    return (out / max(pairs, 1)).astype(np.float32).reshape(n_after, max_wall, max_flat, 3)


def score(model: np.ndarray, envelope: np.ndarray, shifts: np.ndarray) -> tuple[float, dict]:
    """(mean squared dB misfit over the first :data:`FIT_S`, {"toe_frames", "weights"}): the recording's
    step ``envelope`` against the non-negative mix of the ``model`` step with its neighbours (``shifts``),
    the same a forefoot delay later (searched over :data:`TOE_FRAMES`) and a constant noise floor."""
    from scipy.optimize import nnls

    ne, n_after = _frames()
    model = np.asarray(model, float)
    with_others = model + np.convolve(shifts, model)[n_after: n_after + ne]  # shifts[k]: a step k - n_after later
    sel = slice(PRE_FRAMES, PRE_FRAMES + int(round(FIT_S / FRAME_S)) + 1)
    e = np.maximum(np.asarray(envelope, float)[sel], 1e-30)
    best: tuple[float, dict] = (np.inf, {})
    for toe in TOE_FRAMES:
        later = np.concatenate([np.zeros(toe), with_others[:-toe]])
        a = np.stack([with_others, later, np.ones(ne)], 1)[sel]
        w, _ = nnls(a / e[:, None], np.ones(len(e)))
        fit = a @ w
        if not np.all(fit > 0):
            continue
        err = float(np.mean((10 * np.log10(fit / e)) ** 2))
        if err < best[0]:
            best = (err, {"toe_frames": toe, "weights": w.tolist()})
    return best


def material_bands(name: str, eng) -> np.ndarray:
    """A pyroomacoustics material's energy absorption at :data:`BANDS_HZ` (the engine's octave bank)."""
    import pyroomacoustics as pra

    mat = pra.Material(name)
    mat.resample(eng.bank)
    coeffs = np.asarray(mat.absorption_coeffs if hasattr(mat, "absorption_coeffs")
                        else mat.energy_absorption["coeffs"], float)
    centres = list(eng.centers_hz)
    return coeffs[[centres.index(b) for b in BANDS_HZ]]


def fit_materials(meas: dict, cfg, mics_m: np.ndarray, heel: np.ndarray) -> dict:
    """{"materials": (wall, floor, ceiling), "score_db2": the exact model's misfit per band, "t30_s" and
    "broadband_t30_s": the engine's T30 with them, "runners_up": the next combinations with their fast
    misfit, "builds"}: the materials (those ``room`` config allows) whose engine's step envelope in ``cfg``'s
    room matches the pooled measurement ``meas`` (:func:`pooled`)."""
    from avsim.config.room import CEILING_MATERIALS, FLOOR_MATERIALS, WALL_MATERIALS
    from avsim.dataset import spread_over
    from avsim.sensors.acoustics.engine import engine_for
    from avsim.sensors.acoustics.render import eng_rt60
    from avsim.sensors.acoustics.room import room_spec

    base = engine_for(room_spec(cfg))
    places = meas["positions_xy"][spread_over(np.arange(len(meas["positions_xy"])), MODEL_STEPS)]
    h = image_energy(base.size, base.origin, base.c, places, mics_m, float(base.spec.source_height_m))
    _, n_after = _frames()
    centres = list(base.centers_hz)
    air = np.exp(-base.air[[centres.index(b) for b in BANDS_HZ]][:, None] * base.c
                 * np.arange(n_after)[None] * FRAME_S)
    wide, bands = filters(base.fs)
    n = int(round(FRAME_S * base.fs))
    from scipy.signal import sosfilt

    heel_frames = {}
    for b, sos in bands.items():
        e = _framed(sosfilt(sos, np.concatenate([heel, np.zeros(base.fs // 10)])), n)
        k = int(np.argmax(e))
        heel_frames[b] = e[k: k + 20] / e[k]
    alpha = {m: material_bands(m, base) for m in set(WALL_MATERIALS + FLOOR_MATERIALS + CEILING_MATERIALS)}
    hits_w, hits_c = np.arange(h.shape[1]), np.arange(h.shape[2])
    hits_f = np.maximum(hits_c[:, None] + np.arange(3)[None] - 1, 0)  # (ceiling hits, extra): floor hits
    fast: dict = {}
    for w in WALL_MATERIALS:
        g = np.einsum("twce,bw->btce", h, (1 - alpha[w])[:, None] ** hits_w[None])
        for f in FLOOR_MATERIALS:
            g2 = np.einsum("btce,bce->btc", g, (1 - alpha[f])[:, None, None] ** hits_f[None])
            for c in CEILING_MATERIALS:
                e = np.einsum("btc,bc->bt", g2, (1 - alpha[c])[:, None] ** hits_c[None]) * air
                fast[(w, f, c)] = {b: np.concatenate([np.zeros(PRE_FRAMES), np.convolve(e[j], heel_frames[b])[:n_after]])
                                   for j, b in enumerate(BANDS_HZ)}
    env, shifts = meas["envelope"], np.asarray(meas["shifts"], float)
    correction = {b: 1.0 for b in BANDS_HZ}
    tried: dict = {}
    for _ in range(ITERATIONS):
        total = {k: sum(score(v[b] * correction[b], env[b], shifts)[0] for b in BANDS_HZ) for k, v in fast.items()}
        ranked = sorted(total, key=lambda k: total[k])
        best = ranked[0]
        if best in tried:
            break
        spec = room_spec(cfg, materials=(best[0],) * 4 + (best[1], best[2]))
        eng = engine_for(spec)
        exact = exact_envelope(eng, heel, places, mics_m)
        tried[best] = {"eng": eng, "score": {b: score(exact[b], env[b], shifts)[0] for b in BANDS_HZ},
                       "runners_up": [(k, round(total[k], 3)) for k in ranked[1:4]]}
        correction = {b: np.divide(exact[b], fast[best][b], out=np.ones_like(exact[b]), where=fast[best][b] > 0)
                      for b in BANDS_HZ}
    chosen = min(tried, key=lambda k: sum(tried[k]["score"].values()))
    rt = eng_rt60(tried[chosen]["eng"])
    t30 = dict(zip(rt["bands_hz"], rt["t30_s"]))
    return {"materials": chosen, "score_db2": {b: round(v, 3) for b, v in tried[chosen]["score"].items()},
            "t30_s": {b: round(float(t30[b]), 3) for b in BANDS_HZ},
            "broadband_t30_s": round(float(rt["broadband_t30_s"]), 3),
            "runners_up": tried[chosen]["runners_up"], "builds": len(tried)}
