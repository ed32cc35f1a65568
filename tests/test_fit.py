"""avsim fit: the room from LIDAR points, the audio's noise, hum, gains and faults, walking speeds, and the
recovery of a hidden simulated room from a bag that holds only what a real rig records."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib

import numpy as np
import pytest

from avsim.fit.audio import cadence, find_fault, fit_audio, mains
from avsim.fit.people import link_speeds, pause_calibration, pause_episodes, track_speeds, tracks, walking
from avsim.fit.room import fit_room


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "avsim", *args], check=False, capture_output=True, text=True)


def _box_returns(half_x, half_y, centre, floor, ceiling, yaw_deg, rng, noise_m=0.01, boards=()):
    """LIDAR-frame points of a shoebox room: rays of a 64 x 1024 ±22.5° scanner from the origin, each
    cut by the nearest of the six planes (slab method, room axes) or of the horizontal ``boards``
    ((z, x0, x1, y0, y1) rectangles, e.g. a shelf's), then turned into the LIDAR's axes."""
    el = np.deg2rad(np.linspace(-22.5, 22.5, 64))[:, None]
    az = np.linspace(0, 2 * np.pi, 1024, endpoint=False)[None]
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el) * np.ones_like(az)], -1)
    d = d.reshape(-1, 3)
    lo = np.array([centre[0] - half_x, centre[1] - half_y, -floor])
    hi = np.array([centre[0] + half_x, centre[1] + half_y, ceiling])
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(d > 0, hi / d, np.where(d < 0, lo / d, np.inf))
    t = t.min(axis=1)
    for z, bx0, bx1, by0, by1 in boards:
        with np.errstate(divide="ignore", invalid="ignore"):
            tb = z / d[:, 2]
        hx, hy = d[:, 0] * tb, d[:, 1] * tb
        on = (tb > 0) & (tb < t) & (hx >= bx0) & (hx <= bx1) & (hy >= by0) & (hy <= by1)
        t = np.where(on, tb, t)
    r = t + rng.normal(0, noise_m, len(d))
    p = d * r[:, None]
    a = -np.deg2rad(yaw_deg)  # room → LIDAR axes
    c, s = np.cos(a), np.sin(a)
    return np.stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1], p[:, 2]], 1)


@pytest.mark.parametrize("yaw", [0.0, 7.3, -12.0])
def test_room_walls_floor_and_yaw_from_points(yaw):
    rng = np.random.default_rng(1)
    # a hall: the ±22.5° beams reach the floor (1.5 m down) beyond 3.6 m and the ceiling (1.6 m up) beyond 3.9 m
    pts = _box_returns(4.5, 2.7, (0.4, -0.25), 1.5, 1.6, yaw, rng)
    room = fit_room(pts)
    assert room.yaw_deg == pytest.approx(yaw, abs=0.1)
    assert room.length_x_m == pytest.approx(9.0, abs=0.01) and room.width_y_m == pytest.approx(5.4, abs=0.01)
    assert room.centre_xy_m == pytest.approx((0.4, -0.25), abs=0.01)
    assert room.floor_m == pytest.approx(1.5, abs=0.01) and room.ceiling_m == pytest.approx(1.6, abs=0.01)
    assert room.height_z_m == pytest.approx(3.1, abs=0.02)


def test_a_small_room_hides_its_floor_and_ceiling():
    """The AV-PedAware lab: ±22.5° beams from 1.4 m end on the walls, so neither plane is claimed, not
    even where two shelves' boards 0.8 m up catch hundreds of downward rays."""
    boards = [(-0.6, 1.2, 2.1, -1.6, -1.2), (-0.6, -2.1, -1.3, 0.9, 1.6)]
    pts = _box_returns(2.25, 1.75, (0.0, 0.0), 1.4, 1.6, 0.0, np.random.default_rng(2), noise_m=0.02,
                       boards=boards)
    assert np.sum(np.abs(pts[:, 2] + 0.6) < 0.05) > 400  # the boards are there
    room = fit_room(pts)
    assert room.floor_m is None and room.ceiling_m is None and room.height_z_m is None
    assert room.length_x_m == pytest.approx(4.5, abs=0.01) and room.width_y_m == pytest.approx(3.5, abs=0.01)


def _noise(n, m, rng, gains_db=None):
    x = rng.standard_normal((n, m)) * 0.002
    if gains_db is not None:
        x *= 10 ** (np.asarray(gains_db) / 20)
    return x


def test_mains_series_found_and_absent():
    rng = np.random.default_rng(3)
    fs = 16000
    t = np.arange(40 * fs) / fs
    x = _noise(len(t), 2, rng)
    hum = sum(a * np.sin(2 * np.pi * 60 * k * t) for k, a in ((1, 3e-4), (2, 5e-4), (3, 2e-4), (4, 1e-4)))
    assert mains(x + hum[:, None], fs)["mains_hz"] == 60
    assert mains(x, fs)["mains_hz"] is None


def test_the_hum_heights_at_the_rig_rate_are_the_full_rate_spectrum():
    """At 48 kHz the samples are low-passed and decimated before the spectrum: each harmonic's height over
    its 3-10 Hz neighbours must be the full-rate Welch spectrum's (computed here without decimating)."""
    from scipy.signal import welch

    rng = np.random.default_rng(5)
    fs = 48000
    t = np.arange(70 * fs) / fs
    hum = sum(a * np.sin(2 * np.pi * 50 * k * t + k) for k, a in ((1, 2e-4), (2, 4e-4), (3, 3e-4), (5, 1e-4)))
    x = (_noise(len(t), 2, rng) + hum[:, None]).astype(np.float32)
    f, p = welch(x, fs=fs, nperseg=30 * fs, axis=0, average="median")
    p = p.mean(axis=1)
    full = {}
    for base in (50, 60):
        heights = [10 * np.log10(p[np.argmin(np.abs(f - base * k))] / np.median(
            p[(np.abs(f - base * k) >= 3) & (np.abs(f - base * k) <= 10)])) for k in range(1, 7)]
        full[str(base)] = float(np.median(heights))
    got = mains(x, fs)
    assert got["mains_hz"] == 50
    for base, v in full.items():
        assert abs(got["prominence_db"][base] - v) < 0.05, (base, got["prominence_db"], full)

def test_gains_and_faults_from_the_samples():
    rng = np.random.default_rng(4)
    fs = 16000
    gains = np.array([0.8, -0.3, 0.1, -0.6])
    x = _noise(20 * fs, 4, rng, gains)
    q = np.round(x * 32767).astype(np.int16)
    res = fit_audio(q, fs)
    assert res["fault"]["kind"] == "none"
    assert np.allclose(res["gain_db"], gains - gains.mean(), atol=0.1)
    assert res["noise_level_db_spl"] == pytest.approx(110 + 20 * np.log10(0.002), abs=1.0)
    clipped = q.copy()
    clipped[:, 1] = np.clip(clipped[:, 1], -30, 30)
    assert find_fault(clipped, np.zeros(4))["kind"] == "clipped" and find_fault(clipped, np.zeros(4))["mic"] == 1
    dead = x.copy()
    dead[:, 2] *= 0.05
    res = fit_audio(np.round(dead * 32767).astype(np.int16), fs)
    assert res["fault"] == {"kind": "dead", "mic": 2, "evidence": res["fault"]["evidence"]}
    assert res["gain_db"][2] is None and np.allclose([res["gain_db"][i] for i in (0, 1, 3)],
                                                     gains[[0, 1, 3]] - gains[[0, 1, 3]].mean(), atol=0.1)
    noisy = x.copy()
    noisy[:, 3] *= 4
    assert fit_audio(np.round(noisy * 32767).astype(np.int16), fs)["fault"]["mic"] == 3


def test_cadence_from_heel_and_toe_bursts():
    """Steps every 0.62 s ± 2 %, each a heel burst and a forefoot burst 6 dB lower 0.14 s later, with a 4 s
    pause: 1 / 0.62 steps per second within 1 %; plain noise has no cadence."""
    rng = np.random.default_rng(5)
    fs = 16000
    x = _noise(40 * fs, 4, rng)
    t, heels = 0.5, []
    while t < 38:
        heels.append(t)
        t += 0.62 * (1 + rng.normal(0, 0.02)) + (4.0 if 15 < t < 15.7 else 0.0)
    n = int(0.03 * fs)
    burst = rng.standard_normal(n) * np.exp(-np.arange(n) / (0.006 * fs))
    for h in heels:
        for dt, a in ((0.0, 0.2), (0.14, 0.1)):
            i = int((h + dt) * fs)
            x[i: i + n] += a * burst[:, None]
    got = cadence(x, fs)
    assert got["cadence_sps"] == pytest.approx(1 / 0.62, rel=0.01)
    assert abs(got["steps"] - len(heels)) <= 2
    assert cadence(_noise(20 * fs, 4, rng), fs)["cadence_sps"] is None


def test_walking_speed_from_linked_detections():
    """Two walkers 2 m apart at 1.2 and 0.8 m/s, seen every 0.4 s; one stands for the first 4 s."""
    t = np.arange(0, 12, 0.4)
    a = np.stack([1.2 * t, np.zeros_like(t)], 1)
    b = np.stack([np.zeros_like(t), 2.0 + np.where(t < 4, 0.0, 0.8 * (t - 4))], 1)
    tt, xy = np.concatenate([t, t]), np.concatenate([a, b])
    found = tracks(tt, xy)
    assert sorted(len(tr) for tr in found) == [len(t), len(t)]
    assert all(np.all(np.diff(tt[tr]) > 0) for tr in found)
    s = link_speeds(tt, xy)
    assert len(s) == 2 * (len(t) - 2)  # over two samples
    w = walking(s)
    assert w["walking_speed_mps"] == pytest.approx(1.0, abs=0.21)  # the median of 1.2s and 0.8s
    assert np.all(np.isclose(s, 0) | np.isclose(s, 0.8) | np.isclose(s, 1.2) | np.isclose(s, 0.4))
    assert w["pause_share"] == pytest.approx(10 / 56, abs=0.02)  # 9 standing + 1 starting


def test_pauses_between_walking_counted_and_cut_or_short_ones_not():
    """Seen every 0.1 s: standing 2 s (cut by the track's start), walking 5 s, standing 3 s with the teacher's
    0.03 m jitter, walking 4 s, stopping 0.6 s (too short), walking 3 s, standing 2 s, walking 2 s, standing
    to the end (cut)."""
    legs = [(2, 0.0), (5, 1.0), (3, 0.0), (4, 1.0), (0.6, 0.0), (3, 1.0), (2, 0.0), (2, 1.0), (2, 0.0)]
    v = np.concatenate([np.full(round(d / 0.1), s) for d, s in legs])
    t = np.arange(len(v)) * 0.1
    x = np.concatenate([[0.0], np.cumsum(v[:-1] * 0.1)]) + np.random.default_rng(0).normal(0, 0.03, len(v))
    xy = np.stack([x, np.zeros_like(x)], 1)
    pauses, walking_s = pause_episodes(t, track_speeds(t, xy))
    assert len(pauses) == 2
    assert pauses == pytest.approx([3.0, 2.0], abs=0.25)  # the two-sample baseline blurs each end by a sample
    assert walking_s == pytest.approx(5 + 4 + 0.6 + 3 + 2, abs=0.6)


@pytest.mark.parametrize("p", [0.0, 0.4])
def test_pause_probability_is_the_pause_rate_over_a_walker_who_pauses_at_every_goal(p):
    """The lab's walker pausing at a share ``p`` of its goals, 15 minutes of its motion read at 0.1 s: its
    pauses per walking second over the calibration's give ``p`` (no pass-through goal reads as a pause)."""
    from avsim.config import load_scene
    from avsim.rng import fixed
    from avsim.world.individuals import draw_individual
    from avsim.world.motion import simulate_tracks

    spec = load_scene("pedaware-lab")
    cfg = spec.with_values({"walkers.pause_probability": p}).draw(fixed("test"))
    track = simulate_tracks(cfg, [draw_individual(0, cfg.walkers, np.random.default_rng(3))], 900.0,
                            np.random.default_rng(4))[0]
    t = np.arange(0, track.t_s[-1], 0.1)
    xy = np.stack([np.interp(t, track.t_s, track.xy_m[:, j]) for j in range(2)], 1)
    pauses, walking_s = pause_episodes(t, track_speeds(t, xy))
    cal = pause_calibration(spec, 0.1)
    assert cal["pauses"] > 50 and 0.5 < cal["overhead_s"] < 3.0  # slowing and starting: 2.4 s here, 1.2 s in the hall
    if p == 0:
        assert pauses == []
    else:
        assert len(pauses) / walking_s / cal["pauses_per_walking_s"] == pytest.approx(p, abs=0.1)


@pytest.fixture(scope="module")
def hidden_room(tmp_path_factory):
    """A lab turned and moved (LIDAR yaw 4°, room 0.3 m off the rig, 60 Hz mains, a noisy mic 2, the camera
    tilted down 4° with a 80° barrel lens, exposed 15 ms on a sensor of twice the lab's full well, flat blue walls and a darker floor; a noise spectrum 4 dB/octave steeper than the
    lab's), 30 s, exported without the simulator's meta topic and ingested."""
    d = tmp_path_factory.mktemp("fit")
    sets = ["camera.width_px=160", "camera.height_px=90", "camera.pitch_deg=-4", "camera.hfov_deg=80",
            "camera.normal_exposure_ms=15", "camera.full_well_e=12000", "camera.wall_hue_deg=200", "camera.wall_saturation=0.3",
            "camera.wall_texture=flat",
            "camera.floor_value=0.35", "audio.diffuse_slope_db_per_oct=-8", "audio.machine_slope_db_per_oct=-9",
            "camera.k1=-0.05", "lidar.yaw_deg=4.0", "room.center_x_m=0.3",
            "audio.mains_hz=60", "mics.fault_kind=noisy", "mics.fault_mic=2", "lidar.columns=512"]
    p = _cli("generate", "--people", "1", "--minutes", "0.5", "--seed", "9", "--out", str(d / "sim"), "--quiet",
             *[a for s in sets for a in ("--set", s)])
    assert p.returncode == 0, p.stderr
    p = _cli("export", "rosbag", str(d / "sim"), str(d / "bag"), "--no-session-meta", "--quiet")
    assert p.returncode == 0, p.stderr
    p = _cli("ingest", str(d / "bag" / "session_000"), str(d / "ing"))
    assert p.returncode == 0, p.stderr
    p = _cli("fit", str(d / "ing"), "--out", str(d / "twin.toml"), "--report", str(d / "rep"), "--quiet",
             "--workers", "2")
    assert p.returncode == 0, p.stderr
    return d


def test_fit_recovers_a_hidden_room_from_a_rig_like_bag(hidden_room):
    import avsim
    from avsim.fit.recovery import compare, truth

    d = hidden_room
    from rosbags.highlevel import AnyReader

    with AnyReader([d / "bag" / "session_000"]) as r:
        assert "/avsim/session_meta" not in {c.topic for c in r.connections}
    assert "config" not in json.loads((d / "ing" / "session_000" / "meta.json").read_text())
    fit = json.loads((d / "rep" / "fit.json").read_text())
    rows = {r["quantity"]: r for r in compare(fit["per_session"][0], truth(avsim.open(d / "sim").sessions[0]))}
    for q in ("room length (m)", "room width (m)", "room centre x (m)", "room centre y (m)", "LIDAR yaw (deg)",
              "mains (Hz)", "mic gain, worst mic (dB)", "faulty mic", "noise level (dB SPL)",
              "cadence (steps/s, share)", "footstep level at 1 m (dB SPL)", "SNR (dB)", "footwear on floor",
              "camera pitch (deg)", "camera field of view (deg)", "camera DN per electron (share)"):
        assert rows[q]["ok"], rows[q]
    # the teacher's path speed: within 15 % of the pelvis's here (the goal, 10 %, is missed on some sessions)
    assert rows["walking speed (m/s, share)"]["error"] < 0.15
    # the simulator's own gait numbers, through the calibration walker: cruise speed and height
    assert rows["cruise speed (m/s, share)"]["error"] < 0.15 and rows["walker height (m)"]["ok"], rows
    assert rows["LIDAR height (m)"]["ok"] is None  # the lab's floor is out of the LIDAR's view: not claimed
    scene = tomllib.loads((d / "twin.toml").read_text())
    assert scene["extends"] == "pedaware-lab"
    assert scene["audio"]["mains_hz"] == 60 and scene["mics"]["fault_kind"] == "noisy"
    assert scene["mics"]["fault_mic"] == 2
    assert scene["audio"]["noise_mode"] == "level"
    # the quiet spectrum's slope: both noise sources tilted steeper than the lab's (-4, -5 dB/octave)
    assert scene["audio"]["diffuse_slope_db_per_oct"] < -4.5 and scene["audio"]["machine_slope_db_per_oct"] < -5.5
    lo, hi = scene["walkers"]["level_range_db"]  # the heels' true level within 3 dB of the twin's range
    heel = rows["footstep level at 1 m (dB SPL)"]["truth"]
    assert lo - 3 < heel < hi + 3 and hi - lo > 3.9
    walker = avsim.open(d / "sim").sessions[0].meta["walkers"][0]
    lo, hi = scene["walkers"]["speed_range_mps"]
    assert lo * 0.9 < walker["speed_mps"] < hi * 1.1 and hi - lo >= 0.099
    lo, hi = scene["walkers"]["height_range_m"]
    assert lo - 0.05 < walker["height_m"] < hi + 0.05
    lo, hi = scene["walkers"]["step_length_factor_range"]
    assert 0.9 * lo < walker["step_length_m"] / walker["height_m"] < 1.1 * hi
    assert scene["lidar"]["yaw_deg"] == pytest.approx(4.0, abs=0.5)
    assert scene["occluders"]["placed"] == []  # an empty lab: no furniture, and the rig is not one
    # the camera from the bag's TF and CameraInfo: its tilt, its field of view and its lens
    cam = scene["camera"]
    assert cam["pitch_deg"] == pytest.approx(-4.0, abs=0.01) and cam["hfov_deg"] == pytest.approx(80.0, abs=0.01)
    assert cam["k1"] == pytest.approx(-0.05) and cam["k2"] == cam["p1"] == 0.0
    # flat walls over the lab's checker floor: told apart by their detail against the twin's, flat and textured
    assert cam["wall_texture"] == "flat" and cam["floor_texture"] == "checker"
    # the sensor's full well from the frames' still pixels' noise, through the twin's JPEG (-3.5 … +2.7 % on four sensors)
    assert cam["full_well_e"] == pytest.approx(12000, rel=0.15)
    # the surfaces' colours through the renderer: the walls' hue and saturation, the floor's brightness
    # against the walls'; an image holds albedo x exposure / full well only, so it is that product that comes back
    assert cam["wall_hue_deg"] == pytest.approx(200.0, abs=10) and cam["wall_saturation"] == pytest.approx(0.3, abs=0.06)
    assert cam["floor_value"] / cam["wall_value"] == pytest.approx(0.35 / 0.82, abs=0.06)
    product = cam["normal_exposure_ms"] / cam["full_well_e"] * (cam["wall_value"] + cam["floor_value"]) / 2
    assert product == pytest.approx(15.0 / 12000 * (0.82 + 0.35) / 2, rel=0.1)
    assert (d / "rep" / "fit.md").is_file() and (d / "rep" / "room_session_000.png").is_file()
    # the twin is a scene like any other, and its quiet spectrum slopes as the recording's (the sources'
    # slopes themselves are not identifiable: the quiet frames hold the steps' brighter tails too)
    p = _cli("generate", "--scene", str(d / "twin.toml"), "--people", "1", "--minutes", "0.3", "--seed", "1",
             "--out", str(d / "twin"), "--quiet", "--set", "lidar.enabled=false", "--set", "camera.enabled=false")
    assert p.returncode == 0, p.stderr
    x, fs = avsim.open(d / "twin").sessions[0].audio()
    twin_slope = fit_audio(x, fs)["noise_slope_db_per_oct"]
    assert twin_slope == pytest.approx(fit["per_session"][0]["audio"]["noise_slope_db_per_oct"], abs=0.75)


def test_the_fit_in_one_process_is_the_fit_in_two(hidden_room, tmp_path):
    d = hidden_room
    p = _cli("fit", str(d / "ing"), "--out", str(tmp_path / "twin.toml"), "--report", str(tmp_path / "rep"),
             "--quiet", "--workers", "1")
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "twin.toml").read_text() == (d / "twin.toml").read_text()
    assert json.loads((tmp_path / "rep" / "fit.json").read_text()) == json.loads((d / "rep" / "fit.json").read_text())


def test_ctrl_c_stops_the_fit_and_its_workers_and_writes_nothing(hidden_room, tmp_path):
    import os
    import signal
    import time

    out = tmp_path / "twin.toml"
    p = subprocess.Popen([sys.executable, "-m", "avsim", "fit", str(hidden_room / "ing"), "--out", str(out),
                          "--quiet", "--workers", "2"], stderr=subprocess.PIPE, text=True, start_new_session=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    time.sleep(8)
    assert p.poll() is None, "the fit ended before it was interrupted"
    os.killpg(p.pid, signal.SIGINT)  # Ctrl-C reaches the terminal's whole process group
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130 and "avsim fit: interrupted" in err and "--resume" not in err, err
    time.sleep(1)
    left = subprocess.run(["pgrep", "-g", str(p.pid)], capture_output=True, text=True).stdout.split()
    assert left == [] and list(tmp_path.iterdir()) == []


def test_fit_without_lidar_fits_the_audio_and_says_what_it_could_not(hidden_room, tmp_path):
    import shutil

    src = hidden_room / "ing"
    ds = tmp_path / "audio-only"
    shutil.copytree(src, ds)
    sd = ds / "session_000"
    shutil.rmtree(sd / "lidar")
    (sd / "lidar.csv").write_text("scan,t_s,t_end_s,file,points\n")
    p = _cli("fit", str(ds), "--out", str(tmp_path / "a.toml"), "--report", str(tmp_path / "rep"), "--quiet")
    assert p.returncode == 0, p.stderr
    text = (tmp_path / "a.toml").read_text()
    assert "no session had LIDAR walls" in text and "mains_hz = 60" in text
    # without tracks the steps have no places: no footstep level or preset, said so; the noise level stands
    assert "walkers.level_range_db: no session had enough footsteps" in text and "level_range_db =" not in text
    assert "ambient_level_db =" in text
    fit = json.loads((tmp_path / "rep" / "fit.json").read_text())
    assert any("room: not fitted" in n for n in fit["per_session"][0]["notes"])


def test_fit_without_audio_fits_the_room_and_camera_and_says_what_it_could_not(hidden_room, tmp_path):
    import shutil

    ds = tmp_path / "no-audio"
    shutil.copytree(hidden_room / "ing", ds)
    (ds / "session_000" / "audio.wav").unlink()
    p = _cli("fit", str(ds), "--out", str(tmp_path / "a.toml"), "--report", str(tmp_path / "rep"), "--no-teacher",
             "--quiet")
    assert p.returncode == 0, p.stderr
    scene = tomllib.loads((tmp_path / "a.toml").read_text())
    assert scene["lidar"]["yaw_deg"] == pytest.approx(4.0, abs=0.5) and scene["camera"]["hfov_deg"] == pytest.approx(80)
    assert "audio" not in scene and "level_range_db" not in scene.get("walkers", {})
    fit = json.loads((tmp_path / "rep" / "fit.json").read_text())
    assert "audio: not fitted (no audio.wav)" in fit["per_session"][0]["notes"]
    assert any(m.startswith("audio, mics: no audio") for m in fit["not_fitted"])


def test_fit_bad_input_exits_2_and_writes_nothing(tmp_path):
    p = _cli("fit", str(tmp_path / "nope"), "--out", str(tmp_path / "x.toml"))
    assert p.returncode == 2 and not (tmp_path / "x.toml").exists()
    p = _cli("fit", str(tmp_path), "--out", str(tmp_path / "x.json"))
    assert p.returncode == 2 and "--out" in p.stderr and ".toml" in p.stderr
    (tmp_path / "y.toml").write_text("kept")
    p = _cli("fit", str(tmp_path), "--out", str(tmp_path / "y.toml"))
    assert p.returncode == 2 and "--overwrite" in p.stderr and (tmp_path / "y.toml").read_text() == "kept"
    assert sorted(f.name for f in tmp_path.iterdir()) == ["y.toml"]


def test_spread_writes_ranges_around_the_fit_and_each_session_draws_a_twin(hidden_room, tmp_path):
    d = hidden_room
    p = _cli("fit", str(d / "ing"), "--out", str(tmp_path / "fixed.toml"), "--no-teacher", "--quiet")
    assert p.returncode == 0, p.stderr
    p = _cli("fit", str(d / "ing"), "--out", str(tmp_path / "spread.toml"), "--spread", "--no-teacher", "--quiet")
    assert p.returncode == 0, p.stderr
    fixed = tomllib.loads((tmp_path / "fixed.toml").read_text())
    spread = tomllib.loads((tmp_path / "spread.toml").read_text())
    for sec, field in (("room", "length_x_m"), ("room", "width_y_m"), ("lidar", "yaw_deg"), ("room", "center_x_m")):
        lo, hi = spread[sec][field]["uniform"]
        assert lo < fixed[sec][field] < hi and hi - lo <= 0.21
    assert spread["audio"]["mains_hz"] == fixed["audio"]["mains_hz"] == 60  # categories stay fixed
    p = _cli("generate", "--scene", str(tmp_path / "spread.toml"), "--people", "2", "--minutes", "0.05", "--seed",
             "2", "--out", str(tmp_path / "twins"), "--quiet", "--set", "lidar.enabled=false", "--set",
             "camera.enabled=false", "--set", "audio.enabled=false")
    assert p.returncode == 0, p.stderr
    drawn = [json.loads((tmp_path / "twins" / f"session_{i:03d}" / "meta.json").read_text())["config"]["room"]
             for i in range(2)]
    lo, hi = spread["room"]["length_x_m"]["uniform"]
    assert all(lo <= r["length_x_m"] <= hi for r in drawn) and drawn[0]["length_x_m"] != drawn[1]["length_x_m"]


def test_t30_through_the_engine_and_the_twin_rings_as_measured(hidden_room, tmp_path):
    """--t30: the twin's band absorption makes the engine ring as measured in the fitted room, and a session
    generated from the twin reports those T30s; bad --t30 exits 2 and writes nothing."""
    d = hidden_room
    t30 = {250: 0.5, 1000: 0.8, 4000: 0.4}
    arg = ",".join(f"{f}={t}" for f, t in t30.items())
    p = _cli("fit", str(d / "ing"), "--out", str(tmp_path / "t.toml"), "--t30", arg, "--no-teacher", "--quiet")
    assert p.returncode == 0, p.stderr
    scene = tomllib.loads((tmp_path / "t.toml").read_text())
    assert len(scene["room"]["band_absorption"]) == 7
    p = _cli("generate", "--scene", str(tmp_path / "t.toml"), "--people", "1", "--minutes", "0.05", "--seed", "1",
             "--out", str(tmp_path / "twin"), "--quiet", "--set", "lidar.enabled=false", "--set",
             "camera.enabled=false")
    assert p.returncode == 0, p.stderr
    rt = json.loads((tmp_path / "twin" / "session_000" / "meta.json").read_text())["audio"]["rt60_s"]
    got = dict(zip(rt["bands_hz"], rt["t30_s"]))
    for f, t in t30.items():
        assert abs(got[f] / t - 1) <= 0.03, (f, got[f], t)
    assert got[500.0] > got[4000.0]  # between 0.5 and 0.8 s: interpolated absorption, longer than 4 kHz's
    for bad, says in (("300=0.5", "not an octave band"), ("1000=20", "outside 0.05"), ("1000", "BAND=SECONDS")):
        p = _cli("fit", str(d / "ing"), "--out", str(tmp_path / "bad.toml"), "--t30", bad, "--no-teacher", "--quiet")
        assert p.returncode == 2 and "--t30" in p.stderr and says in p.stderr, p.stderr
        assert not (tmp_path / "bad.toml").exists()


def _sensor_pairs(k_dn_per_e, read_e, electrons_max, rng, pairs=8, shape=(180, 320, 3)):
    """Frame pairs of a grey ramp (0 … electrons_max) through a linear sensor: Poisson charge plus Gaussian read
    noise, K DN per electron, rounded to 8 bits; a dark 'walker' moves 5 px between each pair's frames."""
    e = np.linspace(0, electrons_max, shape[1])[None, :, None] * np.ones(shape)
    out = []
    for i in range(pairs):
        a, b = (np.clip(np.floor((rng.poisson(e) + rng.normal(0, read_e, shape)) * k_dn_per_e + 0.5), 0, 255)
                .astype(np.uint8) for _ in range(2))
        a[60:100, 100 + 5 * i:115 + 5 * i] = 30
        b[60:100, 105 + 5 * i:120 + 5 * i] = 30
        out.append((a, b))
    return out


@pytest.mark.parametrize("k, read_e, electrons_max", [(255 / 6000, 2.5, 6000), (255 / 12000, 10.0, 12000),
                                                      (4 * 255 / 6000, 2.5, 80), (0.5, 3.0, 60)])
def test_photon_transfer_slope_is_the_dn_per_electron_and_the_intercept_the_read_noise(k, read_e, electrons_max):
    from avsim.fit.sensor import noise_power, photon_transfer, still

    ptc = photon_transfer(_sensor_pairs(k, read_e, electrons_max, np.random.default_rng(6)))
    assert ptc["slope"] == pytest.approx(k, rel=0.06)
    if (k * read_e) ** 2 > 0.1:  # over the 8-bit step's 1/12 DN²: measurable
        assert ptc["intercept"] == pytest.approx((k * read_e) ** 2, rel=0.25)
    bins = np.array(ptc["bins"])
    # the noise power at the ramp's levels is the line's there, and a twin's interpolated at them
    assert noise_power(bins) == pytest.approx(np.average(k * bins[:, 0] + (k * read_e) ** 2, weights=bins[:, 2]),
                                              rel=0.08)
    twice = bins.copy()
    twice[:, 1] *= 2
    assert noise_power(bins, twice) == pytest.approx(2 * noise_power(bins))
    assert photon_transfer(_sensor_pairs(k, read_e, 0.0, np.random.default_rng(7))) is None  # one level only
    a, b = _sensor_pairs(k, read_e, electrons_max, np.random.default_rng(8), pairs=1)[0]
    keep = still(a, b)  # the walker's edges that moved are not noise; the ramp away from it is
    assert not keep[60:100, 100:105].any() and not keep[60:100, 115:120].any() and keep[:50].mean() > 0.97


def test_step_level_and_snr_from_spherical_spreading():
    """Free field, no floor: white-noise steps of known level at 1 m, heard at 1/d, over a known noise floor:
    the level at 1 m, the SNR and the +3 dB/octave profile of white noise come back."""
    from avsim.fit.steps import measure

    fs, full_scale = 48000, 110.0
    rng = np.random.default_rng(3)
    mics = np.array([[0.5, 0, 1.0], [0, 0.5, 1.0], [-0.5, 0, 1.0], [0, -0.5, 1.0]])
    n = fs * 20
    noise_rms = 10 ** ((40.0 - full_scale) / 20)          # 40 dB SPL at every mic
    x = rng.normal(0, noise_rms, (n, 4))
    level_1m = 70.0
    steps_t = np.arange(1.0, 19.0, 0.6)
    xy = np.stack([1.5 * np.cos(steps_t), 1.5 * np.sin(steps_t)], 1)
    w = int(0.05 * fs)
    for t, p in zip(steps_t, xy):
        d = np.linalg.norm(mics - np.array([p[0], p[1], 0.0]), axis=1)
        burst = rng.normal(0, 1, w)
        burst *= 10 ** ((level_1m - full_scale) / 20) / np.sqrt(np.mean(burst ** 2))
        a = int(t * fs)
        x[a:a + w] += burst[:, None] / d[None, :]
    x_int = np.round(np.clip(x, -1, 1) * 32767).astype(np.int16)
    got = measure(x_int, fs, steps_t, xy, mics, [40.0] * 4, [0.0] * 4, full_scale)
    assert got["steps"] == len(steps_t)
    assert got["level_db"] == pytest.approx(level_1m, abs=0.3)
    d_all = np.linalg.norm(mics[None] - np.c_[xy, np.zeros(len(xy))][:, None], axis=2)
    snr = np.median(level_1m - 20 * np.log10(d_all) - 40.0)
    assert got["snr_db"] == pytest.approx(snr, abs=0.5)
    steps_db = np.diff(got["profile_db"][1:])  # white: each octave twice the bandwidth of the one below
    assert np.all(np.abs(steps_db - 10 * np.log10(2)) < 0.6), got["profile_db"]
    none = measure(x_int, fs, steps_t[:5], xy[:5], mics, [40.0] * 4, [0.0] * 4, full_scale)
    assert none["level_db"] is None and none["steps"] == 5  # too few steps: not claimed


def test_track_positions_between_detections_only():
    from avsim.fit.steps import track_xy

    t = np.array([0.0, 0.5, 1.0, 1.0, 1.5, 3.0])             # two detections at 1.0 s: ambiguous, not used
    xy = np.array([[0, 0], [1, 0], [5, 5], [6, 6], [2, 0], [3, 0]], float)
    got = track_xy(t, xy, np.array([0.25, 1.0, 1.25, 2.0, -0.1]))
    np.testing.assert_allclose(got[0], [0.5, 0.0])
    np.testing.assert_allclose(got[1:3], [[1.5, 0.0], [1.75, 0.0]])  # from 0.5 s (1 m) to 1.5 s (2 m)
    assert np.isnan(got[3]).all() and np.isnan(got[4]).all()            # a 1.5 s gap; before the first


def test_furniture_from_the_lidar_empty_room_becomes_the_twin_s_placed_boxes(tmp_path):
    """Three pieces of furniture 2.4 m from the rig (the LIDAR sees their tops): each found as a box of its
    footprint, yaw and height, written to the twin as ``occluders.placed`` that a scene loads."""
    import avsim
    from avsim.config import load_scene
    from avsim.config.occluders import Occluder
    from avsim.fit.recovery import compare, truth
    from avsim.fit.twin import fit_dataset, scene_toml

    placed = [{"kind": "cabinet", "x_m": 2.0, "y_m": 1.3, "yaw_deg": 20.0, "length_m": 0.6, "width_m": 0.4,
               "height_m": 1.2},
              {"kind": "box", "x_m": -2.0, "y_m": -1.3, "yaw_deg": 0.0, "length_m": 0.5, "width_m": 0.4, "height_m": 0.8},
              {"kind": "table", "x_m": -2.0, "y_m": 1.3, "yaw_deg": 90.0, "length_m": 0.8, "width_m": 0.5,
               "height_m": 0.75}]
    avsim.generate_dataset(tmp_path / "d", people=1, minutes=0.1, seed=4,
                           values={"camera.enabled": False, "audio.enabled": False, "occluders.placed": placed,
                                   "room.length_x_m": 6.5, "room.width_y_m": 5.0})
    fit = fit_dataset(tmp_path / "d", run_teacher=False)
    found = fit["per_session"][0]["furniture"]
    assert len(found) == 3
    for want in placed:
        got = min(found, key=lambda f: np.hypot(f["x_m"] - want["x_m"], f["y_m"] - want["y_m"]))
        assert np.hypot(got["x_m"] - want["x_m"], got["y_m"] - want["y_m"]) < 0.05, (got, want)
        assert got["length_m"] == pytest.approx(want["length_m"], abs=0.05)
        assert got["width_m"] == pytest.approx(want["width_m"], abs=0.05)
        assert got["height_m"] == pytest.approx(want["height_m"], abs=0.03) and got["top_seen"]
        assert abs((got["yaw_deg"] - want["yaw_deg"] + 90) % 180 - 90) < 2.0
    rows = {r["quantity"]: r for r in compare(fit["per_session"][0], truth(avsim.open(tmp_path / "d").sessions[0]))}
    for q in ("furniture (objects missed or extra)", "furniture centre, worst (m)",
              "furniture height, worst top seen (m)"):
        assert rows[q]["ok"], rows[q]
    (tmp_path / "twin.toml").write_text(scene_toml(fit, "twin", "test"))
    occ = load_scene(str(tmp_path / "twin.toml")).draw(np.random.default_rng(0)).occluders
    assert occ.count == 0 and len(occ.placed) == 3 and all(isinstance(o, Occluder) and o.kind == "box"
                                                            for o in occ.placed)


def test_furniture_that_blocks_the_twin_s_walkers_relaxes_their_clearance_or_is_left_out():
    """A recorded cabinet 1.6 m from the rig leaves the lab's walkers less passage than the simulator's rules
    want: the twin relaxes the clearances; one that stands where no rule allows (on the rig) is left out, said so."""
    from avsim.config import ConfigError
    from avsim.fit.fitted import Fitted, twin_so_far
    from avsim.fit.furniture import _fit_walkers_around

    cabinet = {"kind": "box", "x_m": 1.6, "y_m": 1.0, "yaw_deg": 20.0, "length_m": 0.6, "width_m": 0.4, "height_m": 1.2}
    with pytest.raises(ConfigError, match="blocks the walkers"):
        twin_so_far(Fitted(), {"occluders.placed": [cabinet]}).draw(np.random.default_rng(0))
    fit, placed = Fitted(), [dict(cabinet)]
    _fit_walkers_around(fit, placed)
    assert placed == [cabinet] and fit.scene["occluders"]["walker_clearance_m"] == 0.2
    twin_so_far(fit, {"occluders.placed": placed}).draw(np.random.default_rng(0))  # loads
    on_rig = {**cabinet, "x_m": 0.0, "y_m": 0.0}
    fit, placed = Fitted(), [dict(cabinet), on_rig]
    _fit_walkers_around(fit, placed)
    assert placed == [cabinet] and any("(0.00, 0.00) m is left out" in m for m in fit.missing)


def test_spread_draws_the_materials_among_the_rooms_the_recording_does_not_rule_out(tmp_path):
    """A fit whose walls are certain and whose floor has a rival: with --spread the floor is a choice between
    the two (the walls stay fixed), and the twins drawn from that preset take both floors and only them."""
    from avsim.config import load_scene
    from avsim.fit.fitted import Fitted
    from avsim.fit.twin import scene_toml
    from avsim.rng import fixed

    fit = Fitted()
    fit.put("room", "wall_material", "gypsum_board", "the steps")
    fit.put("room", "floor_material", "stage_floor", "the steps", ["stage_floor", "audience_floor"])
    res = {"sessions": 1, "scene": fit.scene, "evidence": fit.why, "spread": fit.unc, "not_fitted": []}
    (tmp_path / "twin.toml").write_text(scene_toml(res, "twin", "test", spread=True))
    room = tomllib.loads((tmp_path / "twin.toml").read_text())["room"]
    assert room["wall_material"] == "gypsum_board"
    assert room["floor_material"] == {"choice": ["stage_floor", "audience_floor"]}
    scene = load_scene(str(tmp_path / "twin.toml"))
    floors = {scene.draw(fixed(f"draw {i}")).room.floor_material for i in range(40)}
    assert floors == {"stage_floor", "audience_floor"}
    assert tomllib.loads(scene_toml(res, "twin", "test"))["room"]["floor_material"] == "stage_floor"
