"""Level windows: the footsteps' and the noise's energy in each contact's level window, per band, and the
ambient gain that meets the scene's SNR.

A contact's level window at a mic is ``audio.level_window_s`` long from its direct arrival there. Energies
are measured in the SNR band (``audio.snr_band_hz``; the whole band when it is (0, 0)) and in each octave
of :data:`OCTAVES_HZ`: footsteps.csv's ``snr_db_mic{m}`` and ``snr_db_oct{f}``.
"""

from __future__ import annotations

import math

import numpy as np

from .footsteps import P_REF
from .noise import repeat_period_s

OCTAVES_HZ = (125, 250, 500, 1000, 2000, 4000, 8000)  # footsteps.csv snr_db_oct{f}: per octave band


def energy_bands(cfg) -> list:
    """The bands the level-window energies are measured in: first the SNR band (``audio.snr_band_hz``;
    None for the whole band, measured as the plain sum of squares), then each octave of
    :data:`OCTAVES_HZ` (f / √2 … f √2, cut at fs / 2: empty where it lies above fs / 2)."""
    lo, hi = cfg.audio.snr_band_hz
    return [None if (lo, hi) == (0.0, 0.0) else (float(lo), float(hi))] + octave_bands(OCTAVES_HZ, cfg.mics.fs_hz)


def octave_bands(centres_hz, fs: float) -> list[tuple[float, float]]:
    """[lo, hi) Hz of each octave band f / √2 … f √2, cut at fs / 2 (empty where it lies above)."""
    nyq = fs / 2
    return [(min(f / math.sqrt(2), nyq), min(f * math.sqrt(2), nyq)) for f in centres_hz]


BAND_MARGIN_S = 0.025  # signal either side of a level window that the band filter sees (then tapered)


def band_energies(seg: np.ndarray, fs: float, bands: list, core: tuple[int, int] | None = None) -> np.ndarray:
    """(k, B) float64: the energy of rows ``seg`` (k, n) in each band [lo, hi) Hz over ``core`` = (a, b), the
    level window inside the segment (default: all of it). The segment — the window with up to
    :data:`BAND_MARGIN_S` of signal either side, tapered there with half Hann windows — is brick-wall
    filtered in the frequency domain and its energy summed over the window: so a window's sharp edges do
    not leak a footstep's low-frequency thump into the higher bands. A None band: the plain sum of squares."""
    seg = np.atleast_2d(np.asarray(seg, np.float64))
    n = seg.shape[-1]
    a, b = (0, n) if core is None else core
    out = np.zeros((len(seg), len(bands)))
    if b <= a:
        return out
    taper = np.ones(n)
    if a > 0:
        taper[:a] = 0.5 - 0.5 * np.cos(np.pi * (np.arange(a) + 0.5) / a)
    if n > b:
        taper[b:] = (0.5 - 0.5 * np.cos(np.pi * (np.arange(n - b) + 0.5) / (n - b)))[::-1]
    n_fft = 2 * n  # zero-padded: a band's ringing runs into the padding instead of wrapping onto the window
    spec = np.fft.rfft(seg * taper, n_fft, axis=-1)
    f = np.fft.rfftfreq(n_fft, 1.0 / fs)
    for j, band in enumerate(bands):
        if band is None:
            y = seg[:, a:b]
        else:
            keep = (f >= band[0]) & (f < band[1])
            if not keep.any():
                continue
            y = np.fft.irfft(np.where(keep, spec, 0), n_fft, axis=-1)[:, a:b]
        out[:, j] = np.einsum("kw,kw->k", y, y)
    return out


def window_energy(parts, starts: np.ndarray, win: int, n_total: int, bands: list, fs: float,
                   chunk: int = 2048) -> tuple[np.ndarray, np.ndarray]:
    """(n_ev, M) energy over [starts[e, m], starts[e, m] + win) within [0, n_total) of a sum of parts, and
    (n_ev, M, B) the same in each of ``bands`` (:func:`band_energies`).

    parts : list of (scale, signal), signal a :class:`~.noise.Tiled` or :class:`~.noise.Machinery`.
    Starts outside the session count from its nearer end (before 0: from 0; at or after n_total: 0).
    """
    starts = np.clip(starts, 0, n_total)
    n_ev, n_m = starts.shape
    mg = int(round(BAND_MARGIN_S * fs))
    out = np.zeros((n_ev, n_m))
    out_b = np.zeros((n_ev, n_m, len(bands)))

    def rows(m, s, n):
        return np.asarray(sum(np.float32(scale) * x.rows(m, s, n) for scale, x in parts))

    for m in range(n_m):
        s_all = np.asarray(starts[:, m], np.int64)
        inside = np.flatnonzero(s_all + win <= n_total)
        for e0 in range(0, len(inside), chunk):
            r = inside[e0: e0 + chunk]
            seg = rows(m, s_all[r], win)
            out[r, m] = np.einsum("kw,kw->k", seg, seg, dtype=np.float64)
            far = (s_all[r] >= mg) & (s_all[r] + win + mg <= n_total)  # margins inside the session
            if far.any():
                out_b[r[far], m] = band_energies(rows(m, s_all[r[far]] - mg, win + 2 * mg), fs, bands,
                                                 (mg, mg + win))
            for e in r[~far]:
                s = int(s_all[e])
                a0, a1 = max(0, s - mg), min(n_total, s + win + mg)
                out_b[e, m] = band_energies(rows(m, np.array([a0]), a1 - a0), fs, bands, (s - a0, s - a0 + win))[0]
        for e in np.flatnonzero((s_all + win > n_total) & (s_all < n_total)):  # cut by the session's end
            s = int(s_all[e])
            seg = np.asarray(sum(np.float32(scale) * x.block(s, n_total - s)[m] for scale, x in parts))
            out[e, m] = np.dot(seg.astype(np.float64), seg)
            a0 = max(0, s - mg)
            ext = np.asarray(sum(np.float32(scale) * x.block(a0, n_total - a0)[m] for scale, x in parts))
            out_b[e, m] = band_energies(ext, fs, bands, (s - a0, n_total - a0))[0]
    return out, out_b


def solve_gain(sig_e, amb_e, self_e, snr_db: float) -> float:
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


def noise_gain(cfg, amb, sig_e, sig_o, bands, n_ev: int, n_mics: int):
    """(g: the ambient's scale, the noise's window energies in the SNR band and per octave, the noise meta):
    g meets ``audio.snr_db`` over the contacts (``noise_mode = "snr"``) or ``audio.ambient_level_db``."""
    a = cfg.audio
    fs = int(cfg.mics.fs_hz)
    meta_noise: dict = {"enabled": bool(a.noise_enabled)}
    if amb is None:
        return 0.0, np.zeros((n_ev, n_mics)), np.zeros_like(sig_o), meta_noise
    if a.noise_mode == "snr" and n_ev:
        g = solve_gain(sig_e, amb["amb_e"], amb["self_e"], a.snr_db)
    else:
        g = P_REF * 10 ** (a.ambient_level_db / 20) / math.sqrt(amb["p_amb"]) if amb["p_amb"] > 0 else 0.0
    noise_e = g * g * amb["amb_e"] + amb["self_e"]
    noise_o = g * g * amb["amb_b"][..., 1:] + amb["self_b"][..., 1:]
    p_amb_final = amb["p_amb"] * g * g
    meta_noise.update(
        mode=a.noise_mode, snr_db_target=float(a.snr_db),
        snr_band_hz=list(bands[0]) if bands[0] is not None else [0.0, fs / 2], machines=amb["machines"],
        ambient_level_db_spl=float(10 * math.log10(p_amb_final / P_REF**2)) if p_amb_final > 0 else None,
        self_noise_db_spl=float(cfg.mics.self_noise_db_spl), diffuse_to_machine_db=float(
            a.diffuse_to_machine_db), loops_samples=list(amb["loops"]),
        repeat_period_s=repeat_period_s(amb["loops"], fs))
    return g, noise_e, noise_o, meta_noise
