"""One session's ``audio.wav``: footsteps through the room engine, ambient noise, the microphone model.

Time convention: sample ``k`` of ``audio.wav`` is at ``k / fs`` seconds from the session start. The
engine's fixed fractional-delay offset (``filter_delay_samples``, 40 at pyroomacoustics' default 81 taps)
is compensated when contacts are placed, and each contact's sub-sample emission time goes into its
fractional delays, so a footstep's direct sound arrives at exactly ``t_s + |pos - mic| / c`` (+ the
mic's clock offset, and computed from the mic's *true* position, which differs from the nominal one
in meta.json by the drawn position error).

Calibration: an int16 sample of 32767 is ``full_scale_db_spl`` dB SPL (peak): pascal = value / 32767 ·
20e-6 · 10^(full_scale_db_spl / 20).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .engine import engine_for, room_spec
from .footsteps import P_REF, bank_contact, individual_preset, load_bank, load_preset, synth_contacts
from .noise import (
    add_tiled,
    diffuse_loops,
    draw_machines,
    loop_lengths,
    render_machines,
    repeat_period_s,
    self_noise_loops,
)

BATCH = 16


def full_scale_pa(cfg) -> float:
    """Pascal of an int16 full-scale sample (32767)."""
    return P_REF * 10 ** (cfg.audio.full_scale_db_spl / 20)


def draw_mic_errors(cfg, rng: np.random.Generator) -> dict:
    """Gain (dB), position error (m, world) and clock offset (s) of each of the 4 mics."""
    m = cfg.mics
    return {"gain_db": rng.normal(0, m.gain_sd_db, 4) if m.gain_sd_db > 0 else np.zeros(4),
            "position_error_m": rng.normal(0, m.position_sd_m, (4, 3)) if m.position_sd_m > 0
            else np.zeros((4, 3)),
            "clock_offset_s": rng.normal(0, m.clock_offset_sd_s, 4) if m.clock_offset_sd_s > 0
            else np.zeros(4)}


def draw_mic_fault(cfg, rng: np.random.Generator) -> dict:
    """The session's faulty microphone: kind (none|dead|clipped|noisy), which mic and its level."""
    m = cfg.mics
    if m.fault_kind == "none":
        return {"kind": "none"}
    mic = int(rng.integers(0, 4)) if m.fault_mic < 0 else int(m.fault_mic)
    out = {"kind": m.fault_kind, "mic": mic, "mic_drawn": m.fault_mic < 0}
    if m.fault_kind == "clipped":
        out["clip_dbfs"] = float(m.fault_clip_dbfs)
        out["clip_level_lsb"] = int(round(32767 * 10 ** (m.fault_clip_dbfs / 20)))
    elif m.fault_kind == "noisy":
        out["noise_db_spl"] = float(m.fault_noise_db_spl)
    elif m.fault_kind == "dead":
        out["note"] = "no acoustic signal: only the mic's own self-noise (zeros when noise is off)"
    return out


def _contact_sounds(world, fs: int, rng: np.random.Generator) -> list[np.ndarray]:
    cfg = world.cfg
    steps = world.footsteps()
    n = len(steps["t_s"])
    win = cfg.audio.level_window_s
    if cfg.audio.footstep_bank_dir:
        clips = load_bank(cfg.audio.footstep_bank_dir, fs)
        return [bank_contact(clips, float(steps["level_db"][i]), fs, rng, win) for i in range(n)]
    out: list = [None] * n
    walkers = np.asarray(steps["walker"])
    kinds = np.asarray(steps["kind"]).astype(str)
    for k in sorted(set(walkers.tolist())):
        ind = world.walkers[k].individual
        preset = individual_preset(load_preset(ind.footwear, cfg.room.floor_surface), int(ind.timbre_seed))
        sel = np.nonzero(walkers == k)[0]
        for j0 in range(0, len(sel), 256):  # bounded memory
            part = sel[j0: j0 + 256]
            xs = synth_contacts(preset, kinds[part], np.asarray(steps["level_db"])[part], fs, rng, win)
            for i, x in zip(part, xs):
                out[i] = x
    return out


def _block_convolve(x: np.ndarray, h: np.ndarray, n_out: int) -> np.ndarray:
    """(M, n_out) float32: single-channel x (n,) convolved with each row of h (M, L), block FFT."""
    import scipy.fft as sfft

    L = h.shape[1]
    nz = np.nonzero(np.any(h != 0, axis=0))[0]
    if len(nz) == 0:
        return np.zeros((len(h), n_out), np.float32)
    lead = int(nz[0])
    h = h[:, lead:]
    L = h.shape[1]
    n_fft = sfft.next_fast_len(max(1 << 18, 4 * L), real=True)
    hop = n_fft - L + 1
    H = sfft.rfft(h, n_fft, axis=1, workers=-1)
    out = np.zeros((len(h), n_out + n_fft), np.float32)
    for s in range(0, len(x), hop):
        seg = x[s: s + hop]
        if not np.any(seg):
            continue
        y = sfft.irfft(sfft.rfft(seg, n_fft, workers=-1)[None] * H, n_fft, axis=1, workers=-1)
        out[:, s + lead: s + lead + n_fft] += y[:, : out.shape[1] - s - lead]
    return out[:, :n_out]


def render_session(world, rng_for, progress=None) -> tuple[np.ndarray, dict]:
    """Render one session: (int16 (n, 4) samples, meta dict). See :func:`write_audio`."""
    import scipy.fft as sfft

    from avsim.geometry import mic_positions

    cfg = world.cfg
    a = cfg.audio
    fs = int(cfg.mics.fs_hz)
    c = float(a.speed_of_sound_mps)
    n_total = int(math.ceil(world.duration_s * fs))
    if n_total <= 0:
        raise ValueError(f"duration_s: {world.duration_s} must be positive")
    nominal = mic_positions(cfg)
    err = draw_mic_errors(cfg, rng_for("audio.mics"))
    mics = nominal + err["position_error_m"]
    clock = err["clock_offset_s"]
    eng = engine_for(room_spec(cfg))
    steps = world.footsteps()
    n_ev = len(steps["t_s"])
    sounds = _contact_sounds(world, fs, rng_for("audio.footsteps"))
    rng_t = rng_for("audio.tail")
    real = rng_t.integers(0, 1 << 30, n_ev)
    sym = rng_t.integers(0, 8, n_ev)
    d0 = eng.delay_samples
    pad = eng.n_head + max((len(s) for s in sounds), default=0) + 8
    out = np.zeros((4, n_total + pad + d0), np.float32)  # index j <-> time (j - d0) / fs
    excite = np.zeros(n_total + d0 + pad, np.float32)
    win = max(1, int(round(a.level_window_s * fs)))
    sig_e = np.zeros((n_ev, 4))
    win_start = np.zeros((n_ev, 4), np.int64)
    pos = np.asarray(steps["pos_m"], float)
    t_s = np.asarray(steps["t_s"], float)
    for b0 in range(0, n_ev, BATCH):
        idx = np.arange(b0, min(n_ev, b0 + BATCH))
        i0 = np.floor(t_s[idx] * fs).astype(np.int64)
        frac = t_s[idx] * fs - i0
        extra = frac[:, None] / fs + clock[None]
        heads = eng.heads(pos[idx], mics, extra, real[idx], sym[idx])  # (K, 4, n_head)
        ls = max(len(sounds[i]) for i in idx)
        n_fft = sfft.next_fast_len(eng.n_head + ls - 1, real=True)
        src = np.zeros((len(idx), ls), np.float32)
        for j, i in enumerate(idx):
            src[j, : len(sounds[i])] = sounds[i]
        y = sfft.irfft(sfft.rfft(heads, n_fft, axis=-1, workers=-1)
                       * sfft.rfft(src, n_fft, axis=-1, workers=-1)[:, None], n_fft, axis=-1,
                       workers=-1)[..., : eng.n_head + ls - 1]
        arr = t_s[idx, None] + np.linalg.norm(pos[idx, None] - mics[None], axis=-1) / c + clock[None]
        ws = np.round(arr * fs).astype(np.int64)  # (K, 4) first sample of each level window
        win_start[idx] = ws
        # Signal energy in each window, from this contact's own rendering (local index = global - i0).
        q0 = np.clip(ws + d0 - i0[:, None], 0, y.shape[-1])
        cum = np.concatenate([np.zeros(y.shape[:2] + (1,)), np.cumsum(y.astype(np.float64) ** 2, -1)], -1)
        q1 = np.clip(q0 + win, 0, y.shape[-1])
        sig_e[idx] = np.take_along_axis(cum, q1[..., None], -1)[..., 0] - np.take_along_axis(
            cum, q0[..., None], -1)[..., 0]
        for j, i in enumerate(idx):
            # Local index q of y is global output index i0 + q, i.e. time (i0 + q - d0) / fs.
            if i0[j] >= n_total:
                continue
            e = min(out.shape[1], i0[j] + y.shape[-1])
            out[:, i0[j]: e] += y[j][:, : e - i0[j]]
            excite[i0[j]: i0[j] + len(sounds[i])] += sounds[i][: len(excite) - i0[j]]
        if progress is not None:
            progress(min(n_ev, b0 + BATCH), n_ev + 1)
    if eng.late is not None and n_ev:
        out[:, : out.shape[1]] += _block_convolve(excite, eng.late, out.shape[1])
    sig = out[:, d0: d0 + n_total]  # now sample k <-> k / fs
    meta_noise = {"enabled": bool(a.noise_enabled)}
    if a.noise_enabled:
        rng_n = rng_for("audio.noise")
        loops = loop_lengths(n_total, fs, a.noise_loop_s)
        machines = draw_machines(cfg, rng_n)
        # Machinery: one full-length buffer (it drifts); the diffuse field and the self-noise stay
        # as loops until the final mix, so the session is touched only a few times.
        mach = (render_machines(eng, machines, mics, clock, n_total, loops, fs, a.machine_slope_db_per_oct,
                                a.drift_db, rng_n) if machines else None)
        dif = diffuse_loops(eng.mics_nominal, loops, fs, c, a.diffuse_slope_db_per_oct, rng_n)
        p_self = P_REF * 10 ** (cfg.mics.self_noise_db_spl / 20)
        selfl = self_noise_loops(4, loops, rng_n)
        p_mach = _power(mach) if mach is not None else 0.0
        s_d = math.sqrt(p_mach * 10 ** (a.diffuse_to_machine_db / 10)) if mach is not None else 1.0
        starts = np.clip(win_start, 0, n_total)
        amb_e = _window_energy([(s_d, x) for x in dif] + ([(1.0, mach)] if mach is not None else []),
                               starts, win, n_total)
        self_e = _window_energy([(p_self, x) for x in selfl], starts, win, n_total)
        p_amb = p_mach + s_d**2 * float(np.mean([np.mean(x.astype(np.float64) ** 2) for x in dif]) * len(dif))
        if a.noise_mode == "snr" and n_ev:
            g = _solve_gain(sig_e, amb_e, self_e, a.snr_db)
        else:
            g = P_REF * 10 ** (a.ambient_level_db / 20) / math.sqrt(p_amb) if p_amb > 0 else 0.0
        noise_e = g * g * amb_e + self_e
        p_amb_final = p_amb * g * g
        if mach is not None:
            mach *= np.float32(g)
            sig += mach
            del mach
        for d_loop, s_loop in zip(dif, selfl):
            add_tiled(sig, d_loop * np.float32(g * s_d) + s_loop * np.float32(p_self))
        meta_noise.update(
            mode=a.noise_mode, snr_db_target=float(a.snr_db), machines=machines,
            ambient_level_db_spl=float(10 * math.log10(p_amb_final / P_REF**2)) if p_amb_final > 0 else None,
            self_noise_db_spl=float(cfg.mics.self_noise_db_spl), diffuse_to_machine_db=float(
                a.diffuse_to_machine_db), loops_samples=list(loops),
            repeat_period_s=repeat_period_s(loops, fs))
        total = sig
    else:
        noise_e = np.zeros((n_ev, 4))
        total = sig
    rng_f = rng_for("audio.mic_fault")
    fault = draw_mic_fault(cfg, rng_f)
    if fault["kind"] == "dead":
        m_f = fault["mic"]
        total[m_f] = 0.0
        sig_e[:, m_f] = 0.0
        if a.noise_enabled:
            for s_loop in selfl:
                add_tiled(total[m_f: m_f + 1], s_loop[m_f: m_f + 1] * np.float32(p_self))
            noise_e[:, m_f] = self_e[:, m_f]
    elif fault["kind"] == "noisy":
        m_f = fault["mic"]
        extra = rng_f.standard_normal(n_total, dtype=np.float32) * np.float32(
            P_REF * 10 ** (fault["noise_db_spl"] / 20))
        total[m_f] += extra
        starts_f = np.clip(win_start[:, m_f: m_f + 1], 0, n_total)
        noise_e[:, m_f] += _window_energy([(1.0, extra[None])], starts_f, win, n_total)[:, 0]
        del extra
    gains = 10 ** (err["gain_db"] / 20)
    fs_pa = full_scale_pa(cfg)
    total *= (gains * 32767.0 / fs_pa).astype(np.float32)[:, None]
    np.rint(total, out=total)
    clipped = [int(np.count_nonzero(total[m] > 32767) + np.count_nonzero(total[m] < -32768)) for m in range(4)]
    np.clip(total, -32768, 32767, out=total)
    if fault["kind"] == "clipped":
        m_f, lvl = fault["mic"], fault["clip_level_lsb"]
        clipped[m_f] = int(np.count_nonzero(np.abs(total[m_f]) > lvl))
        np.clip(total[m_f], -lvl, lvl, out=total[m_f])
    q = np.ascontiguousarray(total.T, dtype=np.int16)  # (n, 4) frames
    with np.errstate(divide="ignore"):
        snr = 10 * np.log10(sig_e / noise_e) if a.noise_enabled else np.full((n_ev, 4), np.inf)
    if a.noise_enabled and n_ev:
        meta_noise["snr_db_median_achieved"] = float(np.median(snr))  # a dead mic's -inf included
    meta = {
        "file": "audio.wav", "channels": 4, "fs_hz": fs, "subtype": "PCM_16", "samples": n_total,
        "time_origin": "sample k is at k / fs seconds from the session start",
        "calibration": {"full_scale_db_spl": float(a.full_scale_db_spl), "full_scale_pa": fs_pa,
                        "pa_per_lsb": fs_pa / 32767.0,
                        "note": "pascal = int16 value / 32767 * full_scale_pa (before the mic gain error)"},
        "clipped_samples": clipped,
        "mic_fault": fault,
        "engine": engine_meta(eng),
        "rt60_s": eng_rt60(eng),
        "materials": {w: m for w, m in zip(("west", "east", "south", "north", "floor", "ceiling"),
                                           eng.spec.materials)},
        "noise": meta_noise,
        "mic_errors": {"gain_db": err["gain_db"].tolist(), "position_error_m": err["position_error_m"].tolist(),
                       "clock_offset_s": clock.tolist(), "true_positions_m": mics.tolist()},
        "filter_delay_samples": int(d0),
        "filter_delay_compensated": True,
        "footstep_source": "bank" if a.footstep_bank_dir else "synth",
        "level_window_s": float(a.level_window_s),
        "footstep_columns": {f"snr_db_mic{m}": snr[:, m] for m in range(4)},
    }
    if progress is not None:
        progress(n_ev + 1, n_ev + 1)
    return q, meta


def _power(x: np.ndarray) -> float:
    """Mean square of x (any shape), accumulated in float64 without a temporary copy."""
    x = x.reshape(len(x), -1) if x.ndim > 1 else x[None]
    return float(sum(np.dot(r, r) for r in x.astype(np.float32, copy=False))) / x.size


def _window_energy(parts, starts: np.ndarray, win: int, n_total: int, chunk: int = 128) -> np.ndarray:
    """(n_ev, M) energy over [starts[e, m], starts[e, m] + win) within [0, n_total) of a sum of parts.

    parts : list of (scale, x (M, L)); x repeats with period L (a noise loop, or L >= n_total).
    """
    n_ev, n_m = starts.shape
    out = np.zeros((n_ev, n_m))
    for e0 in range(0, n_ev, chunk):
        idx = starts[e0: e0 + chunk, :, None] + np.arange(win)  # (K, M, win)
        valid = idx < n_total
        wrapped = {}
        seg = np.zeros(idx.shape, np.float32)
        for scale, x in parts:
            L = x.shape[1]
            if L not in wrapped:
                wrapped[L] = (idx % L) + (np.arange(n_m) * L)[None, :, None]  # flat (mic, sample)
            seg += np.float32(scale) * np.take(x.reshape(-1), wrapped[L])
        seg *= valid
        out[e0: e0 + chunk] = np.einsum("kmw,kmw->km", seg, seg, dtype=np.float64)
    return out


def _solve_gain(sig_e, amb_e, self_e, snr_db: float) -> float:
    """Ambient gain g with median(sig_e / (g^2 amb_e + self_e)) = 10^(snr_db / 10) (0 if unreachable)."""
    target = 10 ** (snr_db / 10)
    ok = (sig_e > 0) & (amb_e > 0)
    if not ok.any():
        return 0.0

    def med(lg):
        g2 = 10 ** (2 * lg)
        return float(np.median(sig_e[ok] / (g2 * amb_e[ok] + self_e[ok])))

    if med(-30) < target:  # self-noise alone is already too loud
        return 0.0
    lo, hi = -30.0, 30.0
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if med(mid) > target else (lo, mid)
    return 10 ** (0.5 * (lo + hi))


def engine_meta(eng) -> dict:
    s = eng.spec
    return {"name": "avsim shoebox ISM + calibrated late tail",
            "ism_order": s.order, "late_tail": s.late_tail,
            "air_absorption": s.air_absorption, "source_height_m": s.source_height_m,
            "split_s": float(eng.split_s), "tail_end_s": float(getattr(eng, "tail_end_s", 0.0)),
            "frac_delay_length": eng.fdl, "octave_centers_hz": eng.centers_hz.tolist(),
            "absorption": eng.absorption.tolist(), "air_absorption_per_m": eng.air.tolist(),
            "tail_realizations": s.n_realizations,
            "tail_calibration": {
                "method": "full-order ISM band energy (coherent image sum), pair mean",
                "pairs_m": [[s_.tolist(), m_.tolist()] for s_, m_ in eng.calibration_pairs()],
                "exact_to_s": float(getattr(eng, "calib_t_s", 0.0))}}


def eng_rt60(eng) -> dict:
    """Band and broadband T30 (s) of the engine's RIR at a reference point (see :func:`rt60_of`)."""
    if not hasattr(eng, "_rt60"):
        from .analysis import band_t30

        mics = eng.mics_nominal
        lo, hi = eng.origin, eng.origin + eng.size
        src = lo + np.array([0.27, 0.31, 0.0]) * (hi - lo) + np.array([0, 0, 0.03])
        h = eng.rir(src, mics[:1])  # mic 0 (the tail statistics are the same at every mic)
        eng._rt60 = band_t30(h, eng.fs, eng.bank)
        eng._rt60["source_m"] = src.tolist()
    return eng._rt60


def write_audio(world, session_dir, rng_for, progress=None) -> dict:
    """Render ``world`` and write ``session_dir/audio.wav`` (4 ch, PCM_16); return the meta dict.

    Every foot contact of ``world.footsteps()`` is a static source at its ``pos_m`` with its
    ``level_db`` (rms dB SPL at 1 m over ``audio.level_window_s``) and its walker's timbre. The meta's
    ``footstep_columns`` holds per-event SNR arrays aligned with ``world.footsteps()`` order.
    """
    import soundfile as sf

    q, meta = render_session(world, rng_for, progress)
    path = Path(session_dir) / "audio.wav"
    sf.write(path, q, int(world.cfg.mics.fs_hz), subtype="PCM_16", format="WAV")
    return meta


def write_rir(cfg, source_xyz, path) -> dict:
    """Write the engine's 4-channel RIR at ``source_xyz`` (m, world) to ``path`` (float WAV).

    Nominal mic positions, no mic errors; tail realisation 0. The filter delay is removed, so sample k
    is at k / fs seconds after emission; amplitude: pascal at the mic per pascal-at-1-m of source.
    """
    import soundfile as sf

    from avsim.geometry import mic_positions

    src = np.asarray(source_xyz, float)
    (x0, y0, z0), (x1, y1, z1) = cfg.room.bounds_m
    if not (x0 < src[0] < x1 and y0 < src[1] < y1 and z0 < src[2] < z1):
        raise ValueError(f"--source {src.tolist()}: outside the room x in ({x0}, {x1}), y in ({y0}, {y1}),"
                         f" z in ({z0}, {z1})")
    mics = mic_positions(cfg)
    if np.min(np.linalg.norm(mics - src, axis=1)) < 0.01:
        raise ValueError("--source: closer than 1 cm to a microphone")
    eng = engine_for(room_spec(cfg))
    h = eng.rir(src, mics)[:, eng.delay_samples:]
    sf.write(Path(path), h.T.astype(np.float32), eng.fs, subtype="FLOAT", format="WAV")
    from .analysis import band_t30

    return {"path": str(path), "fs_hz": eng.fs, "samples": int(h.shape[1]), "channels": 4,
            "source_m": src.tolist(), "mic_positions_m": mics.tolist(),
            "time_origin": "sample k is at k / fs seconds after emission",
            "direct_arrival_s": (np.linalg.norm(mics - src, axis=1) / eng.c).tolist(),
            "rt60_s": band_t30(h, eng.fs, eng.bank), "engine": engine_meta(eng)}
