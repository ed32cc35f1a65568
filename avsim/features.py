"""Audio features for simulated *and* real recordings: GCC-PHAT TDOA and log-mel spectrograms.

Both take plain arrays, so the same code runs on ``audio.wav`` from avsim and on a real rig's
recording (e.g. decoded from a ROS bag): ``x, fs = soundfile.read(path, always_2d=True); x = x.T``.

Conventions
-----------
* signals : (M, n) float, channel i = mic i; any unit (PHAT discards the magnitude).
* TDOA of pair (i, j) is ``t_i - t_j`` in seconds: positive when the sound reaches mic i later.
  The pairs of an M-mic array are every i < j in :func:`itertools.combinations` order (:func:`mic_pairs`):
  for 4 mics ``(0,1), (0,2), (0,3), (1,2), (1,3), (2,3)`` (:data:`PAIRS`); M (M - 1) / 2 in all.
  With avsim's labels, the ground truth is ``t_arrival_mic{i} - t_arrival_mic{j}`` from footsteps.csv.
"""

from __future__ import annotations

import itertools
import math

import numpy as np


def mic_pairs(n_mics: int) -> tuple[tuple[int, int], ...]:
    """Every mic pair (i, j), i < j, of an ``n_mics``-mic array, in :func:`itertools.combinations` order."""
    return tuple(itertools.combinations(range(int(n_mics)), 2))


PAIRS = mic_pairs(4)  # the paper's 4-mic cross


def _taper(n: int, edge: int) -> np.ndarray:
    w = np.ones(n)
    edge = min(edge, n // 2)
    if edge > 0:
        r = 0.5 - 0.5 * np.cos(np.pi * (np.arange(edge) + 0.5) / edge)
        w[:edge] = r
        w[n - edge:] = r[::-1]
    return w


def gcc_phat_tdoa(signals, fs_hz: float, mic_positions_m=None, *, max_tau_s=None, c_mps: float = 343.0,
                  pairs=None, band_hz=None, onsets_s=None, window_s=None, upsample: int = 16,
                  taper_s: float = 0.0005, return_peak: bool = False):
    """GCC-PHAT time differences of arrival for microphone pairs, with sub-sample peak interpolation.

    Parameters
    ----------
    signals : (M, n) float
        One row per microphone, sample k at k / fs_hz.
    fs_hz : float
        Sampling rate.
    mic_positions_m : (M, 3) float, optional
        Mic positions (metres, any common frame); the lag of pair (i, j) is limited to
        ``±|p_i - p_j| / c_mps`` (physically possible delays only).
    max_tau_s : float or (P,) float, optional
        Explicit lag limit(s) instead of (or tighter than) the geometry. One of the two is required.
    pairs : sequence of (i, j), optional
        Default: every pair i < j (6 for 4 mics).
    band_hz : (lo, hi), optional
        Only frequencies in [lo, hi] enter the PHAT-weighted cross-spectrum (e.g. (200, 8000) to skip
        hum and the array's spatially aliased band; footsteps carry most phase information above ~300 Hz).
    onsets_s : (E,) float, optional
        Analyse one short window per event: samples from ``onset - window_s[0]`` to
        ``onset + window_s[1]``. Use the direct sound's first arrival (e.g. min over mics of
        ``t_arrival_mic*`` in footsteps.csv, or an onset detector on real data): a window that ends
        before the strong reflections keeps the direct path's peak on top. Without onsets the whole
        signal is one window.
    window_s : (pre, post), optional
        Default ``(0.001, max_tau + 0.0045)``: 1 ms before the onset, then the largest possible TDOA
        plus 4.5 ms after it.
    upsample : int
        The cross-correlation is evaluated on a grid ``upsample`` times finer than the samples (zero-
        padded spectrum = band-limited interpolation); a parabola through the top three points gives
        the final sub-sample peak.
    taper_s : float
        Raised-cosine ramps at both window ends (limits leakage).
    return_peak : bool
        Also return the PHAT peak heights (0..1, a confidence).

    Returns
    -------
    tdoa : (P,) or (E, P) float, seconds, ``t_i - t_j`` per pair.
    peak : same shape (only if ``return_peak``).
    """
    x = np.atleast_2d(np.asarray(signals, dtype=float))
    pairs = mic_pairs(len(x)) if pairs is None else tuple(map(tuple, pairs))
    lim = _lag_limits(pairs, mic_positions_m, max_tau_s, c_mps)
    if onsets_s is None:
        segs = x[None]
    else:
        pre, post = window_s if window_s is not None else (0.001, float(lim.max()) + 0.0045)
        segs = _event_windows(x, np.atleast_1d(np.asarray(onsets_s, float)), pre, post, fs_hz)
    L = segs.shape[-1]
    segs = segs * _taper(L, int(round(taper_s * fs_hz)))
    n_fft = 1 << int(math.ceil(math.log2(2 * L)))
    spec = np.fft.rfft(segs, n_fft, axis=-1)  # (E, M, F)
    f = np.fft.rfftfreq(n_fft, 1 / fs_hz)
    mask = np.ones(len(f))
    if band_hz is not None:
        mask = ((f >= band_hz[0]) & (f <= band_hz[1])).astype(float)
    n_up = n_fft * upsample
    out = np.zeros((len(segs), len(pairs)))
    peak = np.zeros_like(out)
    for p, (i, j) in enumerate(pairs):
        r = spec[:, i] * np.conj(spec[:, j])
        r = r / np.maximum(np.abs(r), 1e-30) * mask
        cc = np.fft.irfft(r, n_up, axis=-1) * (n_up / max(mask.sum() * 2, 1))
        k_max = int(math.floor(lim[p] * fs_hz * upsample))
        lags = np.arange(-k_max, k_max + 1)
        best, shift, peak[:, p] = _parabolic_peak(cc[:, lags % n_up])  # (E, 2k+1) lags of each event
        out[:, p] = (lags[best] + shift) / (fs_hz * upsample)
    if onsets_s is None:
        out, peak = out[0], peak[0]
    return (out, peak) if return_peak else out


def _lag_limits(pairs, mic_positions_m, max_tau_s, c_mps: float) -> np.ndarray:
    """(P,) s: each pair's largest possible lag, ``|p_i − p_j| / c`` and/or ``max_tau_s``, whichever is less."""
    lim = np.full(len(pairs), np.inf)
    if mic_positions_m is not None:
        pos = np.asarray(mic_positions_m, float)
        lim = np.array([np.linalg.norm(pos[i] - pos[j]) / c_mps for i, j in pairs])
    if max_tau_s is not None:
        lim = np.minimum(lim, np.broadcast_to(np.asarray(max_tau_s, float), lim.shape))
    if not np.all(np.isfinite(lim)):
        raise ValueError("gcc_phat_tdoa: give mic_positions_m or max_tau_s to limit the lag")
    return lim


def _event_windows(x: np.ndarray, onsets_s: np.ndarray, pre_s: float, post_s: float, fs_hz: float) -> np.ndarray:
    """(E, M, L): the samples from ``onset − pre_s`` to ``onset + post_s`` of every mic, zeros past the ends."""
    n = x.shape[1]
    a = int(round(pre_s * fs_hz))
    L = a + int(round(post_s * fs_hz))
    segs = np.zeros((len(onsets_s), len(x), L))
    for e, k in enumerate(np.round(onsets_s * fs_hz).astype(int)):
        s0 = k - a
        lo, hi = max(0, s0), min(n, s0 + L)
        if hi > lo:
            segs[e, :, lo - s0: hi - s0] = x[:, lo:hi]
    return segs


def _parabolic_peak(vals: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each row's maximum: its index, the sub-index shift of the parabola through the top three points (0 at
    the row's ends) and its height."""
    best = np.argmax(vals, axis=1)
    shift = np.zeros(len(vals))
    hits = np.nonzero((best > 0) & (best < vals.shape[1] - 1))[0]
    y0, y1, y2 = vals[hits, best[hits] - 1], vals[hits, best[hits]], vals[hits, best[hits] + 1]
    den = y0 - 2 * y1 + y2
    shift[hits] = np.where(np.abs(den) > 0, 0.5 * (y0 - y2) / np.where(den == 0, 1, den), 0.0)
    return best, shift, vals[np.arange(len(vals)), best]


def mel_filterbank(fs_hz: float, n_fft: int, n_mels: int, fmin_hz: float = 0.0,
                   fmax_hz: float | None = None) -> np.ndarray:
    """(n_mels, n_fft // 2 + 1) triangular filters on the Slaney mel scale, area-normalised
    (the same as librosa's default ``htk=False, norm='slaney'``)."""
    fmax_hz = fs_hz / 2 if fmax_hz is None else fmax_hz

    def hz_to_mel(f):
        f = np.asarray(f, float)
        lin = f / (200.0 / 3)
        log = 15.0 + np.log(np.maximum(f, 1e-10) / 1000.0) / (np.log(6.4) / 27.0)
        return np.where(f >= 1000.0, log, lin)

    def mel_to_hz(m):
        m = np.asarray(m, float)
        lin = m * (200.0 / 3)
        log = 1000.0 * np.exp((np.log(6.4) / 27.0) * (m - 15.0))
        return np.where(m >= 15.0, log, lin)

    pts = mel_to_hz(np.linspace(hz_to_mel(fmin_hz), hz_to_mel(fmax_hz), n_mels + 2))
    f = np.fft.rfftfreq(n_fft, 1 / fs_hz)
    lower = (f[None] - pts[:-2, None]) / (pts[1:-1] - pts[:-2])[:, None]
    upper = (pts[2:, None] - f[None]) / (pts[2:] - pts[1:-1])[:, None]
    w = np.maximum(0, np.minimum(lower, upper))
    return w * (2.0 / (pts[2:] - pts[:-2]))[:, None]


def stft_frames(signals, n_fft: int, hop: int, center: bool = True) -> np.ndarray:
    """(..., frames, n_fft): periodic-Hann-windowed frames of signals (..., n), hop ``hop``.

    ``center`` pads n_fft / 2 on each side (reflect, or zeros when the signal is too short to reflect);
    a signal still shorter than n_fft is zero-padded to one frame.
    """
    x = np.asarray(signals, dtype=float)
    if center:
        pad = [(0, 0)] * (x.ndim - 1) + [(n_fft // 2, n_fft // 2)]
        x = np.pad(x, pad, mode="reflect" if x.shape[-1] > n_fft // 2 else "constant")
    if x.shape[-1] < n_fft:
        x = np.pad(x, [(0, 0)] * (x.ndim - 1) + [(0, n_fft - x.shape[-1])])
    n_frames = 1 + (x.shape[-1] - n_fft) // hop
    idx = np.arange(n_fft)[None] + hop * np.arange(n_frames)[:, None]
    return x[..., idx] * np.hanning(n_fft + 1)[:-1]


def log_mel(signals, fs_hz: float = 48000, *, n_fft: int = 2048, hop: int = 1024, n_mels: int = 64,
            fmin_hz: float = 0.0, fmax_hz: float | None = None, power: float = 2.0,
            log: bool = True, floor: float = 1e-10, center: bool = True) -> np.ndarray:
    """Log-mel spectrogram as in AV-PedAware (window 2048, hop 1024 at 48 kHz).

    signals : (..., n) float — e.g. (4, n) for the four mics, or one segment of 0.4 s.
    Returns (..., n_mels, frames) float: ``10 log10(max(mel power, floor))`` when ``log`` (dB of the
    input's unit squared; pascal from avsim's calibration gives dB re 1 Pa^2), else the mel power.
    Frames: Hann-windowed, centred (reflect padding by n_fft / 2, as librosa's ``center=True``),
    ``1 + n // hop`` of them. The released code used 200 mels, no log and min-max scaling; pass
    ``n_mels=200, log=False`` for that.
    """
    spec = np.abs(np.fft.rfft(stft_frames(signals, n_fft, hop, center), axis=-1)) ** power  # (..., frames, F)
    mel = np.einsum("mf,...tf->...mt", mel_filterbank(fs_hz, n_fft, n_mels, fmin_hz, fmax_hz), spec)
    return 10 * np.log10(np.maximum(mel, floor)) if log else mel
