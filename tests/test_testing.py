"""avsim.testing and its pytest plugin: in-memory clips whose truth is the physics in their signals."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from avsim.config import ConfigError
from avsim.features import gcc_phat_tdoa
from avsim.io.files import write_csv
from avsim.tables import footstep_formats
from avsim.testing import _pieces, assert_tdoa_close, footstep_clip, source_clip
from conftest import impulse_peak, run_cli

ROOT = Path(__file__).resolve().parents[1]
IDEAL_MICS = {"mics.position_sd_m": 0.0, "mics.gain_sd_db": 0.0}


def test_footstep_clip_is_the_generated_session(tmp_path):
    """Same seed and settings: the clip's int16 is audio.wav sample for sample, its events footsteps.csv."""
    out = tmp_path / "ds"
    run_cli("generate", "--people", "2", "--concurrent", "2", "--minutes", "0.1", "--seed", "3", "--out", str(out),
            "--quiet", "--set", "camera.enabled=false", "--set", "lidar.enabled=false",
            "--set", "audio.snr_db=12", "--set", "mics.radius_m=0.4")
    clip = footstep_clip(seconds=6, seed=3, people=2, snr_db=12, mics__radius_m=0.4)
    wav, fs = sf.read(out / "session_000" / "audio.wav", dtype="int16", always_2d=True)
    assert fs == clip.fs_hz and wav.dtype == clip.int16.dtype
    assert np.array_equal(wav, clip.int16)
    write_csv(tmp_path / "footsteps.csv", clip.events, footstep_formats(clip.events))  # as generate writes it
    assert (tmp_path / "footsteps.csv").read_bytes() == (out / "session_000" / "footsteps.csv").read_bytes()
    assert len(clip.events["t_s"]) > 10
    assert set(clip.events["walker"].tolist()) == {0, 1}


def test_truth_is_the_direct_path_in_the_signals():
    """Anechoic impulse, ideal mics: each channel's peak is at t + |p - m| / c and its area ∝ 1 / r."""
    p = np.array([1.3, -0.6, 0.8])
    clip = source_clip(p, signal="impulse", level_db=90, times_s=[0.2],
                       sets={**IDEAL_MICS, "audio.air_absorption": False})
    r = np.linalg.norm(clip.mic_positions_m - p, axis=1)
    expect = 0.2 + r / 343.0
    np.testing.assert_allclose(clip.arrival_s[0], expect, rtol=0, atol=1e-12)
    x = clip.signals.astype(float)
    for m in range(4):
        assert abs(impulse_peak(x[m], expect[m] * clip.fs_hz) - expect[m] * clip.fs_hz) < 0.1, m
    area = x.sum(axis=1)  # a fractional delay keeps the DC gain (its energy varies with the fraction)
    np.testing.assert_allclose(area / area[0], r[0] / r, rtol=0.005)


def test_gcc_phat_meets_the_anechoic_truth_within_005_samples():
    clip = source_clip((1.4, -0.9, 0.3), signal="noise", times_s=[0.1, 0.5])
    assert clip.meta["mic_errors"]["position_error_m"] != [[0.0] * 3] * 4  # the truth includes them
    est = gcc_phat_tdoa(clip.signals, clip.fs_hz, clip.mic_positions_m, onsets_s=clip.onsets_s)
    err = assert_tdoa_close(est, clip, tol_samples=0.05)
    assert err.shape == (2, 6) and err.max() < 0.05
    nominal = np.stack([clip.events[f"t_arrival_mic{i}"] - clip.events[f"t_arrival_mic{j}"]
                        for i, j in clip.pairs], axis=1)
    assert np.abs(nominal - clip.tdoa_s).max() * clip.fs_hz > 0.05  # the nominal geometry is not the truth


def test_helper_fails_an_estimator_one_sample_off_on_one_channel():
    clip = source_clip((1.4, -0.9, 0.3), signal="chirp", times_s=[0.1, 0.4])
    x = np.array(clip.signals)
    x[2] = np.roll(x[2], 1)  # mic 2 one sample late
    est = gcc_phat_tdoa(x, clip.fs_hz, clip.mic_positions_m, onsets_s=clip.onsets_s)
    with pytest.raises(AssertionError) as info:
        assert_tdoa_close(est, clip, tol_samples=0.5)
    text = str(info.value)
    assert "6 of 12 estimates" in text
    assert "(0, 2): 2, (0, 3): 0, (1, 2): 2, (1, 3): 0, (2, 3): 2" in text
    assert re.search(r"event [01] \(t = 0\.[14]000 s, chirp\) pair \([012], 2\): estimate .* off by (0\.9|1\.0)", text)
    truth_as_array = assert_tdoa_close(clip.tdoa_s, clip.tdoa_s, fs_hz=clip.fs_hz, tol_samples=1e-9)
    assert truth_as_array.max() == 0
    with pytest.raises(ValueError, match="estimate: shape"):
        assert_tdoa_close(est[:1], clip)
    with pytest.raises(ValueError, match="fs_hz"):
        assert_tdoa_close(est, clip.tdoa_s)
    assert_tdoa_close(est, clip, tol_samples=0.5, min_fraction=0.5)  # half of the pairs are right


def test_moving_source_truth_follows_its_path():
    path = [[0.0, 1.6, -1.2, 0.3], [2.0, -1.6, 1.2, 0.3]]
    times = np.arange(0.1, 1.9, 0.3)
    clip = source_clip(path=path, signal="chirp", duration_s=0.03, times_s=times, seconds=2.0)
    along = np.array(path[0][1:]) + (times[:, None] / 2.0) * (np.array(path[1][1:]) - np.array(path[0][1:]))
    np.testing.assert_allclose(np.c_[clip.events["x"], clip.events["y"], clip.events["z"]], along, atol=1e-12)
    assert np.ptp(clip.tdoa_samples[:, 0]) > 50  # it really moves
    est = gcc_phat_tdoa(clip.signals, clip.fs_hz, clip.mic_positions_m, onsets_s=clip.onsets_s,
                        window_s=(0.001, 0.01))
    assert_tdoa_close(est, clip, tol_samples=0.1)


def test_pieces_of_a_moving_emission_sum_back_to_it():
    x = np.random.default_rng(0).standard_normal(1000)
    y = np.zeros(1200)
    for k0, centre, piece in _pieces(x, 60):
        assert k0 <= centre < k0 + len(piece) + 60
        y[k0: k0 + len(piece)] += piece
    np.testing.assert_allclose(y[:1000], x, atol=1e-12)
    assert not y[1000:].any()


def test_rt60_sets_a_flat_absorption_the_engine_rings_at():
    for rt60 in (0.6, 1.0):
        clip = source_clip((1.0, 1.0, 1.0), anechoic=False, rt60_s=rt60)
        t30 = dict(zip(clip.meta["rt60_s"]["bands_hz"], clip.meta["rt60_s"]["t30_s"]))
        assert abs(t30[1000.0] / rt60 - 1) < 0.15, (rt60, t30)
        assert len(set(clip.meta["materials"].values())) == 1
    with pytest.raises(ConfigError, match=r"room.sabine_rt60_s: 0.05 s is shorter"):
        source_clip((1.0, 1.0, 1.0), anechoic=False, rt60_s=0.05)


def test_noise_snr_and_determinism():
    a = source_clip((1.0, -1.0, 0.5), signal="sneaker", snr_db=10, seed=4, times_s=[0.1, 0.3, 0.5, 0.7])
    b = source_clip((1.0, -1.0, 0.5), signal="sneaker", snr_db=10, seed=4, times_s=[0.1, 0.3, 0.5, 0.7])
    c = source_clip((1.0, -1.0, 0.5), signal="sneaker", snr_db=10, seed=5, times_s=[0.1, 0.3, 0.5, 0.7])
    assert np.array_equal(a.int16, b.int16) and not np.array_equal(a.int16, c.int16)
    assert abs(np.median(a.snr_db) - 10) < 0.5
    quiet = source_clip((1.0, -1.0, 0.5), signal="sneaker", seed=4)
    assert np.isinf(quiet.snr_db).all() and not quiet.meta["noise"]["enabled"]
    heels = footstep_clip(seconds=3, seed=2)
    only = heels.only(heels.events["kind"] == "heel")
    assert set(only.events["kind"]) == {"heel"} and only.tdoa_s.shape == (len(only.events["t_s"]), 6)
    assert only.int16 is heels.int16


@pytest.mark.parametrize("call, message", [
    (lambda: source_clip((9.0, 0.0, 1.0)), r"position: \[9.0, 0.0, 1.0\] m is outside the room"),
    (lambda: source_clip((0.5, 0.0, 1.0)), "position: .* closer than 1 cm to a microphone"),
    (lambda: source_clip(path=[[0, 1, 1, 1], [1, 1, 9, 1]]), "path: .* outside the room"),
    (lambda: source_clip(path=[[1, 1, 1, 1], [0, 1, 1, 1]]), "path: its times .* must increase"),
    (lambda: source_clip((1, 1, 1), path=[[0, 1, 1, 1]]), "position / path: give exactly one"),
    (lambda: source_clip((1, 1, 1), signal="clogs"), "signal: 'clogs' is not one of impulse, noise, chirp"),
    (lambda: source_clip((1, 1, 1), signal=np.zeros(10)), "signal: an array must be"),
    (lambda: source_clip((1, 1, 1), seconds=0), "seconds: 0.0 must be > 0"),
    (lambda: source_clip((1, 1, 1), times_s=[1.5]), r"times_s: \[1.5\] must be"),
    (lambda: footstep_clip(seconds=0), "seconds: 0.0 must be at least 2 s"),
    (lambda: footstep_clip(people=0), r"people: 0 must be a whole number in \[1, 8\]"),
    (lambda: footstep_clip(audio__nope=1), "audio.nope: unknown field"),
    (lambda: footstep_clip(loud=1), "loud: unknown argument"),
    (lambda: footstep_clip(snr_db="high"), "snr_db: .high. must be a finite number"),
    (lambda: footstep_clip(scene="no-such-room"), "no-such-room"),
])
def test_bad_input_names_what_is_wrong(call, message):
    with pytest.raises(ConfigError, match=message):
        call()


def test_plugin_fixtures_and_the_examples_run_under_pytest():
    """The installed pytest11 entry point gives the examples their fixtures; GCC-PHAT passes there and a
    plain cross-correlation is shown failing in the 1 s room."""
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(ROOT / "examples")],
                          check=False, capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "4 passed" in proc.stdout


def test_the_audio_meta_says_where_the_footstep_sounds_came_from():
    """A generated session's footsteps are synthesised; a controlled source's sounds are given (the meta said
    "given" for both before)."""
    from avsim.testing import footstep_clip, source_clip

    assert footstep_clip(seconds=2.0, seed=3).meta["footstep_source"] == "synth"
    assert source_clip((1.0, 0.5, 1.0), seconds=0.5).meta["footstep_source"] == "given"
