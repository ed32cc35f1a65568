"""Features: GCC-PHAT TDOA against exact fractional delays, log-mel against known tones."""

from __future__ import annotations

import numpy as np
import pytest

from avsim.features import PAIRS, gcc_phat_tdoa, log_mel, mel_filterbank


def delayed_copies(rng, delays_s, fs, n=8192):
    """(M, n) band-limited noise, row i delayed by delays_s[i] exactly (FFT phase shift)."""
    s = rng.standard_normal(n)
    f = np.fft.rfftfreq(n, 1 / fs)
    S = np.fft.rfft(s)
    return np.stack([np.fft.irfft(S * np.exp(-2j * np.pi * f * d), n) for d in delays_s])


def test_fractional_delays_recovered():
    fs = 48000
    rng = np.random.default_rng(0)
    pos = np.array([[0.5, 0, 1], [0, 0.5, 1], [-0.5, 0, 1], [0, -0.5, 1]])
    for _ in range(5):
        delays = rng.uniform(0, 2.0e-3, 4)
        x = delayed_copies(rng, delays, fs)
        est = gcc_phat_tdoa(x, fs, pos)
        truth = np.array([delays[i] - delays[j] for i, j in PAIRS])
        assert np.abs(est - truth).max() * fs < 0.02


def test_lag_is_limited_to_the_geometry():
    fs = 16000
    rng = np.random.default_rng(1)
    x = delayed_copies(rng, [0.0, 5e-3], fs)  # 5 ms: impossible for mics 0.1 m apart
    pos = np.array([[0, 0, 0], [0.1, 0, 0]])
    est = gcc_phat_tdoa(x, fs, pos)
    assert abs(est[0]) <= 0.1 / 343 + 1e-12


def test_onset_windows_and_band_limits():
    """Two events with different TDOAs; each window sees only its own event."""
    fs = 48000
    rng = np.random.default_rng(2)
    n = 48000
    x = np.zeros((2, n))
    truth = []
    for on, tau in ((0.2, 3.1e-4), (0.6, -5.3e-4)):
        burst = delayed_copies(rng, [tau, 0.0], fs, 1024) * np.hanning(1024)
        k = int(on * fs)
        x[:, k: k + 1024] += burst
        truth.append(tau)
    x += 0.01 * rng.standard_normal(x.shape)
    est, peak = gcc_phat_tdoa(x, fs, max_tau_s=1e-3, onsets_s=[0.2, 0.6], window_s=(0.0, 0.0213),
                              band_hz=(300, 12000), return_peak=True)
    assert est.shape == (2, 1)
    assert np.allclose(est[:, 0], truth, atol=0.05 / fs)
    assert np.all(peak > 0.3)
    with pytest.raises(ValueError, match="mic_positions_m or max_tau_s"):
        gcc_phat_tdoa(x, fs)


def test_log_mel_shape_and_tone_band():
    fs = 48000
    t = np.arange(int(0.4 * fs)) / fs
    x = np.stack([np.sin(2 * np.pi * 1000 * t), np.sin(2 * np.pi * 5000 * t)])
    m = log_mel(x, fs, n_mels=64)
    assert m.shape == (2, 64, 1 + len(t) // 1024)
    fb = mel_filterbank(fs, 2048, 64)
    f = np.fft.rfftfreq(2048, 1 / fs)
    centers = (fb * f).sum(1) / fb.sum(1)
    for row, f0 in zip(m, (1000, 5000)):
        band = int(np.argmax(row[:, 5:-5].mean(1)))
        assert abs(centers[band] - f0) < 0.1 * f0
    # Slaney normalisation: every triangle has unit area (in Hz), checked where it spans many bins.
    df = f[1] - f[0]
    wide = (fb > 0).sum(1) > 20
    assert wide.sum() > 20
    assert np.allclose(fb[wide].sum(1) * df, 1.0, atol=0.03)
    # Power scales: doubling the amplitude adds 6.02 dB.
    assert np.allclose(log_mel(2 * x, fs, floor=1e-300) - log_mel(x, fs, floor=1e-300), 20 * np.log10(2), atol=1e-6)
