"""Room-acoustic measures of impulse responses: Schroeder T30 per octave band, DRR.

Works on any RIR, the engine's or pyroomacoustics' (the bench measures both with the same code).
"""

from __future__ import annotations

import numpy as np


def schroeder_t30(h: np.ndarray, fs: float) -> float:
    """T30 (s) of one RIR (n,): line fit of the Schroeder curve between -5 and -35 dB, times 2.

    NaN when the curve never falls 35 dB.
    """
    e = np.cumsum((np.asarray(h, float) ** 2)[::-1])[::-1]
    if e[0] <= 0:
        return float("nan")
    db = 10 * np.log10(np.maximum(e / e[0], 1e-300))
    i5 = int(np.argmax(db <= -5))
    i35 = int(np.argmax(db <= -35))
    if db[-1] > -35 or i35 <= i5:
        return float("nan")
    t = np.arange(i5, i35) / fs
    slope = np.polyfit(t, db[i5:i35], 1)[0]
    return float(-60.0 / slope)


def band_t30(h: np.ndarray, fs: float, bank, bands=None) -> dict:
    """Octave-band and broadband T30 (s), mean over channels of h (M, n).

    bank : a pyroomacoustics octave filter bank (``bank.analysis(x, band=b)``, ``bank.centers``).
    """
    import scipy.fft as sfft

    h = np.atleast_2d(np.asarray(h, float))
    centers = np.asarray(bank.centers, float)
    bands = range(len(centers)) if bands is None else bands
    out: dict = {"bands_hz": [], "t30_s": []}
    # bank.analysis(x, band=b) is x filtered by G_b^2 on an FFT grid of 2^ceil(log2(2 n)) (zero phase);
    # the same computed once for all bands and channels.
    n = h.shape[1]
    n_fft = 1 << int(np.ceil(np.log2(2 * n)))
    g, *_ = bank._make_window_function(n_fft)
    spec = sfft.rfft(h, n_fft, axis=1, workers=-1)
    for b in bands:
        hb = sfft.irfft(spec * (np.asarray(g[b]) ** 2)[None], n_fft, axis=1, workers=-1)[:, :n]
        vals = [schroeder_t30(ch, fs) for ch in hb]
        out["bands_hz"].append(float(centers[b]))
        out["t30_s"].append(float(np.nanmean(vals)) if np.any(np.isfinite(vals)) else None)
    vals = [schroeder_t30(ch, fs) for ch in h]
    out["broadband_t30_s"] = float(np.nanmean(vals)) if np.any(np.isfinite(vals)) else None
    out["method"] = "Schroeder T30 (-5 to -35 dB line fit x2), octave bands by pyroomacoustics' filters"
    return out


def drr_db(h: np.ndarray, direct_index: float, half_width: int = 40) -> float:
    """Direct-to-reverberant ratio (dB) of one RIR: energy within ±half_width samples of the direct peak."""
    h = np.asarray(h, float)
    k = int(round(direct_index))
    lo, hi = max(0, k - half_width), k + half_width + 1
    d = float(np.sum(h[lo:hi] ** 2))
    r = float(np.sum(h**2)) - d
    return 10 * np.log10(d / r)
