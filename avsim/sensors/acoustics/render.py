"""One session's ``audio.wav``: footsteps through the room engine, ambient noise, the microphone model.

Time convention: sample ``k`` of ``audio.wav`` is at ``k / fs`` seconds from the session start. The
engine's fixed fractional-delay offset (``filter_delay_samples``, 40 at pyroomacoustics' default 81 taps)
is compensated when contacts are placed, and each contact's sub-sample emission time goes into its
fractional delays, so a footstep's direct sound arrives at exactly ``t_s + |pos - mic| / c`` (+ the
mic's clock offset, and computed from the mic's *true* position, which differs from the nominal one
in meta.json by the drawn position error).

The level windows and the SNR are in :mod:`.levels`; the microphone model (errors, fault, int16 mix,
calibration) in :mod:`.mic`.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ...config import ConfigError
from .. import SensorOutput
from .engine import _pra, engine_for
from .footsteps import P_REF, bank_contact, individual_preset, load_bank, load_preset, synth_contacts
from .levels import BAND_MARGIN_S, OCTAVES_HZ, band_energies, energy_bands, noise_gain, window_energy
from .mic import draw_mic_errors, draw_mic_fault, fault_energies, full_scale_pa, mix
from .noise import Tiled, diffuse_loops, draw_machines, loop_lengths, render_machines, self_noise_loops
from .room import WALL_NAMES, room_spec

BATCH = 16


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


def _excitation(sounds, i0: np.ndarray, n: int) -> np.ndarray:
    """(n,) float32: every contact's sound added at its start sample (what the shared late part hears)."""
    x = np.zeros(n, np.float32)
    for k, snd in zip(i0, sounds):
        if k < n:
            x[k: k + len(snd)] += snd[: n - k]
    return x


def _contacts_early(eng, sounds, pos, t_s, i0_all, mics, clock, win_start, win, rng, n_out, n_total,
                    bands, progress):
    """Every contact through its own RIR head, added at its start sample ``i0_all`` (floor(t_s fs)):
    ((M, n_out) float32, sig_e (n_ev, M), sig_b (n_ev, M, B)) for the M ``mics``.

    Output index j is time (j - delay_samples) / fs. sig_e is each contact's own energy in its level
    window at each mic; sig_b the same in each of :func:`energy_bands`' ``bands``.
    """
    import scipy.fft as sfft

    fs, d0 = eng.fs, eng.delay_samples
    mg = int(round(BAND_MARGIN_S * fs))
    n_ev = len(t_s)
    real = rng.integers(0, 1 << 30, n_ev)
    sym = rng.integers(0, len(eng.symmetries), n_ev)
    out = np.zeros((len(mics), n_out), np.float32)
    sig_e = np.zeros((n_ev, len(mics)))
    sig_b = np.zeros((n_ev, len(mics), len(bands)))
    for b0 in range(0, n_ev, BATCH):
        idx = np.arange(b0, min(n_ev, b0 + BATCH))
        i0 = i0_all[idx]
        extra = (t_s[idx] * fs - i0)[:, None] / fs + clock[None]
        heads = eng.heads(pos[idx], mics, extra, real[idx], sym[idx])  # (K, M, n_head)
        ls = max(len(sounds[i]) for i in idx)
        n_fft = sfft.next_fast_len(eng.n_head + ls - 1, real=True)
        src = np.zeros((len(idx), ls), np.float32)
        for j, i in enumerate(idx):
            src[j, : len(sounds[i])] = sounds[i]
        y = sfft.irfft(sfft.rfft(heads, n_fft, axis=-1, workers=-1)
                       * sfft.rfft(src, n_fft, axis=-1, workers=-1)[:, None], n_fft, axis=-1,
                       workers=-1)[..., : eng.n_head + ls - 1]
        # Signal energy in each level window, from this contact's own rendering (local index q of y is
        # output index i0 + q).
        q0 = np.clip(win_start[idx] + d0 - i0[:, None], 0, y.shape[-1])
        q1 = np.minimum(q0 + win, y.shape[-1])
        # The band energies of every window at once: a contact's own rendering is zero outside y, so each
        # window with its context is a slice of y zero-padded by the margin (then win + margin after).
        ext = np.take_along_axis(np.pad(y, ((0, 0), (0, 0), (mg, mg + win))),
                                 q0[..., None] + np.arange(win + 2 * mg), axis=-1)
        sig_b[idx] = band_energies(ext.reshape(-1, ext.shape[-1]), fs, bands, (mg, mg + win)).reshape(
            len(idx), len(mics), -1)
        for j, i in enumerate(idx):
            for m in range(len(mics)):
                w = y[j, m, q0[j, m]: q1[j, m]].astype(np.float64)
                sig_e[i, m] = np.dot(w, w)
            if i0[j] < n_total:
                e = min(n_out, i0[j] + y.shape[-1])
                out[:, i0[j]: e] += y[j][:, : e - i0[j]]
        if progress is not None:
            progress(min(n_ev, b0 + BATCH), n_ev + 1)
    return out, sig_e, sig_b


def _ambient(cfg, eng, mics, clock, n_total: int, win_start, win: int, bands, rng) -> dict:
    """Machinery, diffuse-field and self-noise loops, their powers and their level-window energies."""
    a = cfg.audio
    fs, c = eng.fs, eng.c
    loops = loop_lengths(n_total, fs, a.noise_loop_s)
    machines = draw_machines(cfg, rng)
    # Every part stays a loop (machinery: loops times a slow drift gain) until the final mix.
    mach = (render_machines(eng, machines, mics, clock, n_total, loops, fs, a.machine_slope_db_per_oct,
                            a.drift_db, rng) if machines else None)
    dif = diffuse_loops(eng.mics_nominal, loops, fs, c, a.diffuse_slope_db_per_oct, rng)
    p_self = P_REF * 10 ** (cfg.mics.self_noise_db_spl / 20)
    selfl = self_noise_loops(len(mics), loops, rng)
    p_mach = mach.power(n_total) if mach is not None else 0.0
    s_d = math.sqrt(p_mach * 10 ** (a.diffuse_to_machine_db / 10)) if mach is not None else 1.0
    amb_e, amb_b = window_energy([(s_d, Tiled(x, n_total)) for x in dif] + ([(1.0, mach)] if mach is not None
                                                                            else []),
                                  win_start, win, n_total, bands, fs)
    self_e, self_b = window_energy([(p_self, Tiled(x, n_total)) for x in selfl], win_start, win, n_total,
                                    bands, fs)
    p_amb = p_mach + s_d**2 * float(np.mean([np.mean(np.square(x), dtype=np.float64) for x in dif]) * len(dif))
    return dict(loops=loops, machines=machines, mach=mach, dif=dif, selfl=selfl, p_self=p_self, s_d=s_d,
                amb_e=amb_e, self_e=self_e, amb_b=amb_b, self_b=self_b, p_amb=p_amb)


def render_session(world, rng_for, progress=None, sounds=None) -> tuple[np.ndarray, SensorOutput]:
    """Render one session: (int16 (n, M) samples of the M mics, what :func:`write_audio` returns).

    ``sounds`` : one float array per contact of ``world.footsteps()`` (pascal at 1 m, sample 0 at the
    contact's ``t_s``) instead of the synthesised footsteps: how :mod:`avsim.testing` renders its own
    sources (an impulse, a chirp, a moving source as overlapping pieces) through the same engine and mix.

    Three independent parts run side by side (numpy and the FFTs release the GIL): the contacts' RIR
    heads, the shared late part, and the ambient noise. Each draws from its own random stream and the
    parts are summed in a fixed order, so the bytes do not depend on the threads. BLAS runs on one
    thread: a matrix product's rounding depends on how many threads share it, so with the machine's
    default a 2-core and a 16-core machine (or a Ray node) would write other bytes.
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        return _render(world, rng_for, progress, sounds)


def _render(world, rng_for, progress, sounds) -> tuple[np.ndarray, SensorOutput]:
    from avsim.geometry import mic_positions

    cfg = world.cfg
    a = cfg.audio
    fs = int(cfg.mics.fs_hz)
    source = "given" if sounds is not None else "bank" if a.footstep_bank_dir else "synth"
    n_total = int(math.ceil(world.duration_s * fs))
    if n_total <= 0:
        raise ValueError(f"duration_s: {world.duration_s} must be positive")
    nominal = mic_positions(cfg)
    n_mics = len(nominal)
    err = draw_mic_errors(cfg, rng_for("audio.mics"), n_mics)
    mics = nominal + err["position_error_m"]
    clock = err["clock_offset_s"]
    steps = world.footsteps()
    n_ev = len(steps["t_s"])
    pos = np.asarray(steps["pos_m"], float)
    t_s = np.asarray(steps["t_s"], float)
    win = max(1, int(round(a.level_window_s * fs)))
    # Each contact's level window starts at its direct arrival at each mic.
    arr = t_s[:, None] + np.linalg.norm(pos[:, None] - mics[None], axis=-1) / float(a.speed_of_sound_mps) \
        + clock[None]
    win_start = np.round(arr * fs).astype(np.int64)
    bands = energy_bands(cfg)  # [SNR band (None: the whole band), octaves ...]
    eng, out, sig_e, sig_b, amb = _render_parts(world, rng_for, sounds, mics, clock, pos, t_s, win_start, win,
                                                n_total, bands, progress)
    d0 = eng.delay_samples
    sig = out[:, d0: d0 + n_total]  # now sample k <-> k / fs
    rng_fault = rng_for("audio.mic_fault")
    fault = draw_mic_fault(cfg, rng_fault, n_mics)
    # Energies in the SNR band (the whole band: the plain sums of squares) and per octave (sig_b[..., 1:]).
    if bands[0] is not None:
        sig_e = sig_b[..., 0]
        if amb is not None:
            amb["amb_e"], amb["self_e"] = amb["amb_b"][..., 0], amb["self_b"][..., 0]
    sig_o = sig_b[..., 1:]
    g, noise_e, noise_o, meta_noise = noise_gain(cfg, amb, sig_e, sig_o, bands, n_ev, n_mics)
    extra = fault_energies(fault, sig_e, sig_o, noise_e, noise_o, amb, rng_fault, win_start, win, n_total,
                            bands, fs)
    gains = 10 ** (err["gain_db"] / 20)
    fs_pa = full_scale_pa(cfg)
    q, clipped = mix(sig, amb, g, fault, extra, (gains * 32767.0 / fs_pa).astype(np.float32))
    del out, sig, amb, extra
    with np.errstate(divide="ignore", invalid="ignore"):
        snr = 10 * np.log10(sig_e / noise_e) if a.noise_enabled else np.full((n_ev, n_mics), np.inf)
        # per octave over the whole array (energies summed over the mics); NaN above fs / 2
        snr_o = 10 * np.log10(sig_o.sum(1) / noise_o.sum(1)) if a.noise_enabled else np.full(
            (n_ev, len(OCTAVES_HZ)), np.inf)
        snr_o[:, [b[0] >= b[1] for b in bands[1:]]] = np.nan
    if a.noise_enabled and n_ev:
        meta_noise["snr_db_median_achieved"] = float(np.median(snr))  # a dead mic's -inf included
    rt60 = eng_rt60(eng)
    meta = {
        "file": "audio.wav", "channels": n_mics, "fs_hz": fs, "subtype": "PCM_16", "samples": n_total,
        "time_origin": "sample k is at k / fs seconds from the session start",
        "calibration": {"full_scale_db_spl": float(a.full_scale_db_spl), "full_scale_pa": fs_pa,
                        "pa_per_lsb": fs_pa / 32767.0,
                        "note": "pascal = int16 value / 32767 * full_scale_pa (before the mic gain error)"},
        "clipped_samples": clipped,
        "mic_fault": fault,
        "engine": engine_meta(eng),
        "rt60_s": rt60,
        "materials": dict(zip(WALL_NAMES, eng.spec.materials)),
        "noise": meta_noise,
        "mic_errors": {"gain_db": err["gain_db"].tolist(), "position_error_m": err["position_error_m"].tolist(),
                       "clock_offset_s": clock.tolist(), "true_positions_m": mics.tolist()},
        "filter_delay_samples": int(d0),
        "filter_delay_compensated": True,
        "footstep_source": source,
        "level_window_s": float(a.level_window_s),
    }
    columns = {**{f"snr_db_mic{m}": snr[:, m] for m in range(n_mics)},
               **{f"snr_db_oct{f}": snr_o[:, b] for b, f in enumerate(OCTAVES_HZ)}}
    if progress is not None:
        progress(n_ev + 1, n_ev + 1)
    return q, SensorOutput(meta, columns, {"rt60_s": rt60["broadband_t30_s"]})


def _render_parts(world, rng_for, sounds, mics, clock, pos, t_s, win_start, win: int, n_total: int, bands,
                  progress):
    """The three parts, side by side: the contacts' sounds and their RIR heads, the shared late part, and the
    ambient noise. Returns (engine, the footsteps at the mics before the filter delay is cut, their window
    energies in the SNR band and per band, the ambient parts or None)."""
    from concurrent.futures import ThreadPoolExecutor

    cfg = world.cfg
    fs = int(cfg.mics.fs_hz)
    rng_tail, rng_noise = rng_for("audio.tail"), rng_for("audio.noise")
    # pyroomacoustics (and with it every scipy module the threads use) is imported here, before they
    # start: two threads importing scipy for the first time at once can get a half-initialised module
    # (ImportError: cannot import name 'PytestTester' from partially initialized module ...).
    _pra()
    with ThreadPoolExecutor(max_workers=2) as pool:
        sounds_job = (pool.submit(_contact_sounds, world, fs, rng_for("audio.footsteps")) if sounds is None
                      else pool.submit(lambda: [np.asarray(x, np.float32) for x in sounds]))
        eng = engine_for(room_spec(cfg))
        noise_job = (pool.submit(_ambient, cfg, eng, mics, clock, n_total, win_start, win, bands, rng_noise)
                     if cfg.audio.noise_enabled else None)
        sounds = sounds_job.result()
        n_out = n_total + eng.delay_samples + eng.n_head + max((len(x) for x in sounds), default=0) + 8
        i0 = np.floor(t_s * fs).astype(np.int64)
        late_job = (pool.submit(lambda: _block_convolve(_excitation(sounds, i0, n_out), eng.late, n_out))
                    if eng.late is not None and len(t_s) else None)
        out, sig_e, sig_b = _contacts_early(eng, sounds, pos, t_s, i0, mics, clock, win_start, win, rng_tail,
                                            n_out, n_total, bands, progress)
        if late_job is not None:
            out += late_job.result()
        amb = noise_job.result() if noise_job is not None else None
    return eng, out, sig_e, sig_b, amb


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


def write_audio(world, session_dir, rng_for, *, progress=None) -> SensorOutput:
    """Render ``world`` and write ``session_dir/audio.wav`` (one channel per mic, PCM_16): the writer of
    :mod:`avsim.sensors`.

    Every foot contact of ``world.footsteps()`` is a static source at its ``pos_m`` with its
    ``level_db`` (rms dB SPL at 1 m over ``audio.level_window_s``) and its walker's timbre. The output's
    ``footstep_columns`` are each event's SNR per mic and per octave band (``world.footsteps()`` order);
    its ``room`` the engine's broadband T30.
    """
    import soundfile as sf

    q, out = render_session(world, rng_for, progress)
    path = Path(session_dir) / "audio.wav"
    sf.write(path, q, int(world.cfg.mics.fs_hz), subtype="PCM_16", format="WAV")
    return out


def write_rir(cfg, source_xyz, path) -> dict:
    """Write the engine's RIR (one channel per mic) at ``source_xyz`` (m, world) to ``path`` (float WAV).

    Nominal mic positions, no mic errors; tail realisation 0. The filter delay is removed, so sample k
    is at k / fs seconds after emission; amplitude: pascal at the mic per pascal-at-1-m of source.
    """
    import soundfile as sf

    from avsim.geometry import mic_positions

    src = np.asarray(source_xyz, float)
    (x0, y0, z0), (x1, y1, z1) = cfg.room.bounds_m
    if not (x0 < src[0] < x1 and y0 < src[1] < y1 and z0 < src[2] < z1):
        raise ConfigError(f"--source {src.tolist()}: outside the room x in ({x0}, {x1}), y in ({y0}, {y1}),"
                         f" z in ({z0}, {z1})")
    mics = mic_positions(cfg)
    if np.min(np.linalg.norm(mics - src, axis=1)) < 0.01:
        raise ConfigError("--source: closer than 1 cm to a microphone")
    eng = engine_for(room_spec(cfg))
    h = eng.rir(src, mics)[:, eng.delay_samples:]
    sf.write(Path(path), h.T.astype(np.float32), eng.fs, subtype="FLOAT", format="WAV")
    from .analysis import band_t30

    return {"path": str(path), "fs_hz": eng.fs, "samples": int(h.shape[1]), "channels": len(mics),
            "source_m": src.tolist(), "mic_positions_m": mics.tolist(),
            "time_origin": "sample k is at k / fs seconds after emission",
            "direct_arrival_s": (np.linalg.norm(mics - src, axis=1) / eng.c).tolist(),
            "rt60_s": band_t30(h, eng.fs, eng.bank), "engine": engine_meta(eng)}
