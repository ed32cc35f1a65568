"""Any microphone array: the layouts' geometry, their checks, the physics in the written audio, the tail's
relabellings, and the student and the exports following the array's mic count."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import soundfile as sf

from avsim.config import ConfigError, load_scene
from avsim.features import gcc_phat_tdoa, mic_pairs
from avsim.geometry import mic_positions, mic_reach_m
from avsim.sensors.acoustics.diffuse import array_symmetries
from avsim.testing import assert_tdoa_close, source_clip
from conftest import impulse_peak, run_cli

IDEAL_MICS = {"mics.position_sd_m": 0.0, "mics.gain_sd_db": 0.0}


def _cfg(*sets: str, scene: str = "pedaware-lab"):
    return load_scene(scene, list(sets)).draw(np.random.default_rng(0))


# --- geometry ------------------------------------------------------------------------------------

def test_the_default_cross_is_the_papers():
    p = mic_positions(_cfg())
    np.testing.assert_allclose(p, [[0.5, 0, 1], [0, 0.5, 1], [-0.5, 0, 1], [0, -0.5, 1]], atol=1e-15)
    assert mic_reach_m(_cfg()) == 0.5


def test_circle_ring_spacing_and_centre_mic():
    p = mic_positions(_cfg("mics.layout=circle", "mics.count=8", "mics.radius_m=0.3", "mics.yaw_deg=10"))
    assert p.shape == (8, 3)
    np.testing.assert_allclose(np.hypot(p[:, 0], p[:, 1]), 0.3, atol=1e-12)
    az = np.degrees(np.arctan2(p[:, 1], p[:, 0]))
    np.testing.assert_allclose((az - 10 - 45 * np.arange(8) + 180) % 360 - 180, 0, atol=1e-9)
    # neighbours on a ring of 8: chord 2 r sin(22.5°)
    np.testing.assert_allclose(np.linalg.norm(p - np.roll(p, -1, 0), axis=1), 0.6 * math.sin(math.pi / 8))
    c = mic_positions(_cfg("mics.layout=circle", "mics.count=7", "mics.centre_mic=true", "mics.radius_m=0.043"))
    np.testing.assert_allclose(c[0], [0, 0, 1.0])
    np.testing.assert_allclose(np.hypot(c[1:, 0], c[1:, 1]), 0.043)
    np.testing.assert_allclose(c[1, :2], [0.043, 0], atol=1e-15)  # mic 1 at azimuth yaw


def test_line_is_centred_along_yaw_with_its_spacing():
    p = mic_positions(_cfg("mics.layout=line", "mics.count=4", "mics.spacing_m=0.02", "mics.yaw_deg=90"))
    np.testing.assert_allclose(p[:, 0], 0, atol=1e-15)
    np.testing.assert_allclose(p[:, 1], [-0.03, -0.01, 0.01, 0.03], atol=1e-15)
    assert mic_reach_m(_cfg("mics.layout=line", "mics.count=4", "mics.spacing_m=0.02")) == pytest.approx(0.03)


def test_explicit_positions_turn_with_yaw_about_the_rig_axis():
    pts = "[[0.1, 0.0, 0.0], [0.0, 0.2, 0.05], [-0.1, -0.1, -0.02]]"
    p = mic_positions(_cfg("mics.layout=positions", "mics.count=3", f"mics.positions_m={pts}", "mics.yaw_deg=90",
                           "mics.height_m=1.2"))
    np.testing.assert_allclose(p, [[0, 0.1, 1.2], [-0.2, 0, 1.25], [0.1, -0.1, 1.18]], atol=1e-12)


@pytest.mark.parametrize("sets, message", [
    (["mics.count=8"], "mics.count: 8 with mics.layout = 'cross'"),
    (["mics.layout=positions"], "mics.positions_m: mics.layout = 'positions' needs"),
    (["mics.layout=positions", "mics.count=2", "mics.positions_m=[[0, 0, 0]]"], "mics.count: 2, but mics.positions_m lists 1"),
    (["mics.layout=circle", "mics.positions_m=[[0, 0, 0]]"], "mics.positions_m: only used with"),
    (["mics.centre_mic=true"], "mics.centre_mic: only used with mics.layout = 'circle'"),
    (["mics.fault_mic=5"], "mics.fault_mic: 5 is not a mic of this 4-mic array"),
    (["mics.layout=positions", "mics.count=2", "mics.positions_m=[[0, 0, 0], [0.001, 0, 0]]"],
     "mics 0 and 1 are 1.0 mm apart"),
    (["mics.layout=positions", "mics.count=1", "mics.positions_m=[[0, 0]]"], "mics.positions_m[0]: expected [x, y, z]"),
    (["mics.layout=line", "mics.count=16", "mics.spacing_m=0.2"], "walkers.rig_keepout_radius_m: 0.9 must exceed"),
    (["mics.layout=ring"], "mics.layout: 'ring' is not allowed"),
])
def test_bad_arrays_name_the_field(sets, message):
    with pytest.raises(ConfigError) as err:
        _cfg(*sets)
    assert message in str(err.value)


def test_tail_relabellings_keep_every_distance():
    cases = {"cross": ([], 8), "ring8": (["mics.layout=circle", "mics.count=8"], 16),
             "line": (["mics.layout=line", "mics.count=5"], 2), "uma8": ([], 1)}
    for name, (sets, n) in cases.items():
        p = mic_positions(_cfg(*sets, scene="lab-uma8" if name == "uma8" else "pedaware-lab"))
        perms = array_symmetries(p)
        assert len(perms) == n, name
        d = np.linalg.norm(p[:, None] - p[None], axis=-1)
        for perm in perms:
            np.testing.assert_allclose(d[perm][:, perm], d, atol=1e-9)
        assert perms[0].tolist() == list(range(len(p)))  # the identity first


# --- physics in the signals ----------------------------------------------------------------------

@pytest.mark.parametrize("scene, n", [("lab-8mic-ring", 8), ("lab-uma8", 7), ("lab-pseye", 4)])
def test_each_mic_hears_the_impulse_at_distance_over_c(scene, n):
    p = np.array([1.3, -0.6, 0.8])
    clip = source_clip(p, signal="impulse", level_db=90, times_s=[0.2], scene=scene,
                       sets={**IDEAL_MICS, "audio.air_absorption": False})
    assert clip.n_mics == n and clip.int16.shape[1] == n
    expect = 0.2 + np.linalg.norm(clip.mic_positions_m - p, axis=1) / 343.0
    x = clip.signals.astype(float)
    for m in range(n):
        assert abs(impulse_peak(x[m], expect[m] * clip.fs_hz) - expect[m] * clip.fs_hz) < 0.1, (scene, m)


def test_gcc_phat_over_all_28_pairs_of_8_mics_in_the_room():
    clip = source_clip((1.4, -0.9, 0.3), signal="noise", times_s=[0.1, 0.5], scene="lab-8mic-ring",
                       anechoic=False, snr_db=30)
    assert len(clip.pairs) == 28 == len(mic_pairs(8))
    est = gcc_phat_tdoa(clip.signals, clip.fs_hz, clip.mic_positions_m, onsets_s=clip.onsets_s)
    assert est.shape == (2, 28)
    assert_tdoa_close(est, clip, tol_samples=0.5)


def test_generate_writes_one_channel_per_mic_and_a_fault_on_mic_6(tmp_path):
    out = tmp_path / "ds"
    run_cli("generate", "--scene", "lab-8mic-ring", "--people", "1", "--minutes", "0.1", "--seed", "2",
            "--out", str(out), "--quiet", "--set", "lidar.enabled=false", "--set", "camera.width_px=160",
            "--set", "camera.height_px=90", "--set", "mics.fault_kind=dead", "--set", "mics.fault_mic=6")
    s = out / "session_000"
    x, _ = sf.read(s / "audio.wav", dtype="int16", always_2d=True)
    meta = json.loads((s / "meta.json").read_text())
    assert x.shape[1] == 8 == len(meta["mics"]["positions_m"]) == meta["audio"]["channels"]
    assert meta["audio"]["mic_fault"]["mic"] == 6
    rms = np.sqrt(np.mean(x.astype(float) ** 2, axis=0))
    assert rms[6] < 0.2 * np.median(rms)  # the dead mic holds only its self-noise
    lines = (s / "footsteps.csv").read_text().splitlines()
    header, first = lines[0].split(","), dict(zip(lines[0].split(","), lines[1].split(",")))
    assert all(len(first[f"t_arrival_mic{m}"].split(".")[1]) == 9 for m in range(8))  # ns, every mic
    assert [f"t_arrival_mic{m}" for m in range(8)] == [h for h in header if h.startswith("t_arrival")]
    assert [f"snr_db_mic{m}" for m in range(8)] == [h for h in header if h.startswith("snr_db_mic")]
    assert "intact" in run_cli("verify", str(out)).stdout


# --- the student and the exports follow the array ------------------------------------------------

@pytest.fixture(scope="module")
def ring8(tmp_path_factory):
    """One person, 30 s, the 8-mic ring, 16 kHz audio, a 96x54 camera, samples only."""
    out = tmp_path_factory.mktemp("ring8") / "ds"
    run_cli("generate", "--scene", "lab-8mic-ring", "--people", "1", "--minutes", "0.5", "--seed", "4",
            "--out", str(out), "--quiet", "--set", "camera.width_px=96", "--set", "camera.height_px=54",
            "--set", "camera.fps=10", "--set", "mics.fs_hz=16000", "--set", "lidar.enabled=false",
            "--set", "samples.sensors=samples")
    return out


def test_the_student_reads_every_mic_of_the_array_and_trains(ring8, tmp_path):
    torch = pytest.importorskip("torch")
    from avsim.train.data import AVSamples, DataConfig

    ds = AVSamples(ring8, "train", DataConfig(gcc=True, spec_size=(32, 24)), need_image=False, need_mask=False)
    assert ds.cfg.mics == tuple(range(8))  # () resolved to the dataset's 8 mics
    assert ds.raw_spec(0).shape[0] == 8 + 28  # a log-mel per mic, a GCC-PHAT map per pair
    with pytest.raises(ConfigError, match=r"mics: \[8\] are not microphone indices 0 … 7"):
        AVSamples(ring8, "train", DataConfig(mics=(0, 8)))
    run = tmp_path / "run"
    p = run_cli("train", "--data", str(ring8), "--settings", "tiny", "--model", "audionet", "--gcc",
                "--epochs", "1", "--out", str(run), "--quiet", "--threads", "1")
    ck = torch.load(run / "last.pt", weights_only=True)
    assert tuple(ck["model_config"]["mics"]) == tuple(range(8)) == tuple(ck["data_config"]["mics"])
    first = next(v for k, v in ck["state_dict"].items() if v.ndim == 4)  # the first conv's weights
    assert first.shape[1] == 36, p.stdout
    ev = run_cli("eval", "--checkpoint", str(run / "last.pt"), "--data", str(ring8)).stdout
    assert "AP@avg" in ev


def test_bags_and_the_avpedaware_export_carry_every_channel(ring8, tmp_path):
    pytest.importorskip("rosbags")
    from rosbags.highlevel import AnyReader

    bag = tmp_path / "bag"
    run_cli("export", "rosbag", str(ring8), str(bag), "--format", "ros2", "--quiet")
    x, _ = sf.read(ring8 / "session_000" / "audio.wav", dtype="int16", always_2d=True)
    msgs: dict = {}
    with AnyReader([bag / "session_000"]) as r:
        for c, _, raw in r.messages():
            msgs.setdefault(c.topic, []).append(r.deserialize(raw, c.msgtype))
    info = msgs["/audio/audio_info"]
    pcm = b"".join(bytes(m.audio.data) for m in msgs["/audio/audio_stamped"])
    frames = {t.child_frame_id for m in msgs["/tf_static"] for t in m.transforms}
    assert info[0].channels == 8
    assert np.array_equal(np.frombuffer(pcm, "<i2").reshape(-1, 8), x)
    assert {f"mic_{m}" for m in range(8)} <= frames
    out = tmp_path / "avp"
    run_cli("export", "avpedaware", str(ring8), str(out), "--quiet")
    clip = np.load(min((out / "npy_data").rglob("*.npy")), allow_pickle=False)
    assert clip.ndim == 2 and clip.shape[1] == 8


@pytest.mark.parametrize("sets", [["--scene", "lab-8mic-ring"],
                                  ["--set", "mics.layout=circle", "--set", "mics.count=6",
                                   "--set", "mics.radius_m=0.0463"]],  # ReSpeaker 6-mic (ODAS: R = 46.3 mm)
                         ids=["8-mic ring", "6-mic ReSpeaker"])
def test_generated_gcc_phat_matches_distance_over_c_on_every_pair(tmp_path, sets):
    out = tmp_path / "ds"
    run_cli("generate", *sets, "--people", "1", "--minutes", "0.3", "--seed", "6", "--out", str(out), "--quiet",
            "--set", "camera.enabled=false", "--set", "lidar.enabled=false", "--set", "audio.snr_db=30",
            "--set", "mics.position_sd_m=0")  # footsteps.csv's nominal arrivals are then the true ones
    assert "intact" in run_cli("verify", str(out)).stdout
    s = out / "session_000"
    meta = json.loads((s / "meta.json").read_text())
    x, fs = sf.read(s / "audio.wav", always_2d=True)
    from avsim.io.files import read_csv

    steps = read_csv(s / "footsteps.csv")
    heel = np.flatnonzero(steps["kind"] == "heel")
    mics = np.asarray(meta["mics"]["positions_m"])
    arr = np.stack([steps[f"t_arrival_mic{m}"][heel] for m in range(len(mics))], 1)
    truth = np.stack([arr[:, i] - arr[:, j] for i, j in mic_pairs(len(mics))], 1)
    est = gcc_phat_tdoa(x.T, fs, mics, onsets_s=arr.min(1), band_hz=(200, 12000))
    err = np.abs(est - truth) * fs
    assert est.shape[1] == len(mics) * (len(mics) - 1) // 2
    per_pair = np.median(err, axis=0)  # every pair: most heels within a fraction of a sample (the room's
    assert per_pair.max() < 0.6, per_pair  # reflections spoil some heels on some pairs)
