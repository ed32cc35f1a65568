"""Unit-testing a TDOA estimator against avsim's ground truth (run: pytest examples/).

Heel strikes in the lab with a short (RT60 0.3 s) and a long (1.0 s) reverberation: GCC-PHAT finds at
least 90 % of the pairs' delays within one sample in both; a plain cross-correlation, whose peak the
footsteps' strong low frequencies and the room's reflections smear and shift, does not in the long one.
The window after each onset is 30 ms: a soft shoe's heel rises over several milliseconds, and a window
that ends ~4.5 ms after the farthest mic's arrival (gcc_phat_tdoa's default) can cut it unequally.
"""

import numpy as np
import pytest

from avsim.features import gcc_phat_tdoa
from avsim.testing import assert_tdoa_close

WINDOW_S = (0.001, 0.03)
ROOMS = [{"seed": 3, "rt60_s": 0.3, "snr_db": 20}, {"seed": 3, "rt60_s": 1.0, "snr_db": 20}]


def plain_cross_correlation(signals, fs_hz, mic_positions_m, onsets_s, c_mps=343.0, window_s=WINDOW_S):
    """TDOA t_i - t_j per pair from the peak of the unweighted cross-correlation of each onset's window."""
    x = np.asarray(signals, float)
    pairs = [(i, j) for i in range(len(x)) for j in range(i + 1, len(x))]
    pre, length = int(window_s[0] * fs_hz), int(sum(window_s) * fs_hz)
    out = np.zeros((len(onsets_s), len(pairs)))
    for e, t in enumerate(onsets_s):
        k = round(t * fs_hz) - pre
        spec = np.fft.rfft(x[:, max(k, 0): k + length], 2 * length)
        for p, (i, j) in enumerate(pairs):
            cc = np.fft.irfft(spec[i] * np.conj(spec[j]), 2 * length)
            lim = int(np.linalg.norm(mic_positions_m[i] - mic_positions_m[j]) / c_mps * fs_hz)
            lags = np.arange(-lim, lim + 1)
            out[e, p] = lags[np.argmax(cc[lags])] / fs_hz
    return out


def heels(clip):
    return clip.only(clip.events["kind"] == "heel")


@pytest.mark.parametrize("avsim_clip", ROOMS, indirect=True)
def test_gcc_phat_within_one_sample(avsim_clip):
    clip = heels(avsim_clip)
    est = gcc_phat_tdoa(clip.signals, clip.fs_hz, clip.mic_positions_m, onsets_s=clip.onsets_s,
                        band_hz=(200, 8000), window_s=WINDOW_S)
    assert_tdoa_close(est, clip, tol_samples=1.0, min_fraction=0.9)


@pytest.mark.parametrize("avsim_clip", ROOMS[1:], indirect=True)
def test_plain_cross_correlation_fails_in_a_reverberant_room(avsim_clip):
    clip = heels(avsim_clip)
    est = plain_cross_correlation(clip.signals, clip.fs_hz, clip.mic_positions_m, clip.onsets_s)
    with pytest.raises(AssertionError, match="samples off"):
        assert_tdoa_close(est, clip, tol_samples=1.0, min_fraction=0.9)


@pytest.mark.parametrize("avsim_source_clip", [{"signal": "noise", "position": (1.4, -0.9, 0.3)}], indirect=True)
def test_gcc_phat_on_an_anechoic_noise_burst(avsim_source_clip):
    clip = avsim_source_clip
    est = gcc_phat_tdoa(clip.signals, clip.fs_hz, clip.mic_positions_m, onsets_s=clip.onsets_s)
    assert_tdoa_close(est, clip, tol_samples=0.05)
