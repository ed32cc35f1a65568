"""Acoustics: exactness of the written audio, the engine against pyroomacoustics, noise, mic model."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np
import pytest

pytest.importorskip("pyroomacoustics")
sf = pytest.importorskip("soundfile")

from avsim.config import ConfigError, load_scene
from avsim.features import PAIRS, gcc_phat_tdoa
from avsim.geometry import mic_positions
from avsim.rng import stream
from avsim.sensors.acoustics import engine_for, room_spec, write_audio, write_rir
from avsim.sensors.acoustics.footsteps import FLOORS, FOOTWEARS, P_REF, load_preset, synth_contacts
from avsim.sensors.acoustics.room import WALL_NAMES
from conftest import run_cli

QUIET = ["audio.noise_enabled=false", "mics.gain_sd_db=0", "mics.position_sd_m=0",
         "mics.clock_offset_sd_s=0"]
ANECHOIC = QUIET + ["audio.ism_order=0", "audio.late_tail=false"]


@dataclass(frozen=True)
class Ind:
    footwear: str = "hard"
    timbre_seed: int = 3


@dataclass
class Walker:
    individual: Ind


class FakeWorld:
    """The part of avsim.world.World that write_audio reads."""

    def __init__(self, cfg, duration_s, steps, walkers=None, seed=0):
        self.cfg, self.duration_s, self._steps, self.seed, self.session = cfg, duration_s, steps, seed, 0
        self.walkers = walkers or [Walker(Ind())]

    def footsteps(self):
        return self._steps


def scene(*overrides):
    return load_scene("pedaware-lab", list(overrides)).draw(np.random.default_rng(0))


def contacts(cfg, pos_xy, t_s, level_db=70.0, kinds=None):
    n = len(t_s)
    z = cfg.audio.footstep_source_height_m
    return {"t_s": np.asarray(t_s, float), "walker": np.zeros(n, int),
            "foot": np.array(["L", "R"] * n)[:n], "kind": np.array(kinds or ["heel"] * n),
            "pos_m": np.c_[np.asarray(pos_xy, float), np.full(n, z)],
            "level_db": np.full(n, float(level_db))}


def ring_positions(rng, n, r_lo=0.9, r_hi=1.6):
    r = rng.uniform(r_lo, r_hi, n)
    a = rng.uniform(-np.pi, np.pi, n)
    return np.c_[r * np.cos(a), r * np.sin(a)]


def rng_for(seed=1):
    return lambda name: stream(seed, "session", 0, name)


def render(tmp_path, cfg, steps, duration_s, seed=1, walkers=None):
    """(pascal (M, n), fs, the writer's SensorOutput)"""
    out = write_audio(FakeWorld(cfg, duration_s, steps, walkers), tmp_path, rng_for(seed))
    x, fs = sf.read(tmp_path / "audio.wav", dtype="float64", always_2d=True)
    return x.T * (out.meta["calibration"]["full_scale_pa"] * 32768 / 32767), fs, out


def truth_tdoa(cfg, steps):
    mics = mic_positions(cfg)
    c = cfg.audio.speed_of_sound_mps
    arr = steps["t_s"][:, None] + np.linalg.norm(steps["pos_m"][:, None] - mics[None], axis=-1) / c
    return arr, np.stack([arr[:, i] - arr[:, j] for i, j in PAIRS], 1)


def test_anechoic_tdoa_within_005_samples(tmp_path):
    cfg = scene(*ANECHOIC)
    rng = np.random.default_rng(5)
    n = 10
    steps = contacts(cfg, ring_positions(rng, n), 0.1 + 0.25 * np.arange(n) + rng.uniform(0, 1e-3, n))
    x, fs, _ = render(tmp_path, cfg, steps, 0.1 + 0.25 * n + 0.2)
    arr, truth = truth_tdoa(cfg, steps)
    est = gcc_phat_tdoa(x, fs, mic_positions(cfg), onsets_s=arr.min(1), window_s=(0.002, 0.02))
    err = np.abs(est - truth) * fs
    assert err.max() <= 0.05, err.max()


def test_default_room_tdoa_with_onset_window(tmp_path):
    cfg = scene(*QUIET)
    rng = np.random.default_rng(6)
    n = 24
    steps = contacts(cfg, ring_positions(rng, n), 0.1 + 0.3 * np.arange(n) + rng.uniform(0, 1e-3, n),
                     kinds=["heel", "toe"] * (n // 2))
    x, fs, out = render(tmp_path, cfg, steps, 0.1 + 0.3 * n + 0.3)
    arr, truth = truth_tdoa(cfg, steps)
    est = gcc_phat_tdoa(x, fs, mic_positions(cfg), onsets_s=arr.min(1), band_hz=(200, 12000))
    err = np.abs(est - truth) * fs
    assert np.median(err) <= 0.25, np.median(err)
    assert np.mean(err <= 1.0) >= 0.9, np.mean(err <= 1.0)
    # The room really is reverberant (the test is not anechoic in disguise).
    assert out.meta["rt60_s"]["t30_s"][3] > 0.3
    assert out.room == {"rt60_s": out.meta["rt60_s"]["broadband_t30_s"]}


def _delay_by_phase(y, ref, fs, band=(300.0, 8000.0)):
    """Delay (samples) of y relative to ref: the integer peak, then the slope of the residual phase."""
    k = int(np.argmax(np.abs(y)))
    n = 1 << int(np.ceil(np.log2(len(y) + len(ref))))
    y = np.roll(np.pad(y, (0, n - len(y))), -k)  # peak to 0, its leading half wraps to the end
    Y, R = np.fft.rfft(y, n), np.fft.rfft(ref, n)
    f = np.fft.rfftfreq(n, 1 / fs)
    sel = (f > band[0]) & (f < band[1])
    ph = np.unwrap(np.angle(Y[sel] * np.conj(R[sel])))
    w = np.abs(R[sel]) ** 2
    slope = np.sum(w * f[sel] * ph) / np.sum(w * f[sel] ** 2)  # phase = -2 pi f tau, through 0
    return k - slope / (2 * np.pi) * fs


def test_direct_sound_arrives_at_emission_plus_distance(tmp_path):
    """A unit impulse as the footstep clip: its arrival in the WAV is t_s + d / c within 0.1 sample."""
    fs = 48000
    clip = np.zeros(int(0.1 * fs))
    clip[0] = 1.0
    (tmp_path / "bank").mkdir()
    sf.write(tmp_path / "bank" / "impulse.wav", clip, fs, subtype="DOUBLE")
    cfg = scene(*ANECHOIC, f"audio.footstep_bank_dir='{tmp_path / 'bank'}'")
    t = [0.2003217, 0.5000049]
    steps = contacts(cfg, [[1.2, 0.4], [-0.7, -1.1]], t, level_db=70.0)
    x, fs, out = render(tmp_path, cfg, steps, 0.9)
    assert out.meta["clipped_samples"] == [0, 0, 0, 0]
    arr, _ = truth_tdoa(cfg, steps)
    for e in range(2):
        for m in range(4):
            k0 = int(arr[e, m] * fs) - 200
            seg = x[m, k0: k0 + 400]
            ref = np.zeros(400)
            ref[0] = 1.0
            measured = k0 + _delay_by_phase(seg, ref, fs)
            assert abs(measured - arr[e, m] * fs) <= 0.1, (e, m, measured - arr[e, m] * fs)


def test_level_at_one_metre(tmp_path):
    cfg = scene(*ANECHOIC)
    mics = mic_positions(cfg)
    # 1 m from mic 0, straight out along +x at the mic's height minus the source height.
    z = cfg.audio.footstep_source_height_m
    dz = mics[0, 2] - z
    dx = np.sqrt(1.0 - dz**2)
    steps = contacts(cfg, [[mics[0, 0] + dx, 0.0]], [0.1], level_db=72.0)
    x, fs, _ = render(tmp_path, cfg, steps, 0.5)
    arr, _ = truth_tdoa(cfg, steps)
    assert abs(np.linalg.norm(steps["pos_m"][0] - mics[0]) - 1.0) < 1e-9
    k = int(round(arr[0, 0] * fs))
    w = int(round(cfg.audio.level_window_s * fs))
    spl = 10 * np.log10(np.mean(x[0, k: k + w] ** 2) / P_REF**2)
    assert abs(spl - 72.0) <= 1.0, spl


def test_diffuse_noise_coherence_is_sinc(tmp_path):
    from scipy.signal import csd, welch

    cfg = scene("mics.fs_hz=16000", "audio.noise_mode='level'", "audio.machine_count=0",
                "audio.ambient_level_db=60", "mics.self_noise_db_spl=0", "mics.gain_sd_db=0",
                "mics.position_sd_m=0", "audio.noise_loop_s=40")
    x, fs, _ = render(tmp_path, cfg, contacts(cfg, np.zeros((0, 2)), []), 30.0)
    pos = mic_positions(cfg)
    c = cfg.audio.speed_of_sound_mps
    for i, j in PAIRS:
        f, pij = csd(x[i], x[j], fs=fs, nperseg=512)
        _, pii = welch(x[i], fs=fs, nperseg=512)
        _, pjj = welch(x[j], fs=fs, nperseg=512)
        coh = pij.real / np.sqrt(pii * pjj)
        sel = (f >= 100) & (f <= 2000)
        d = np.linalg.norm(pos[i] - pos[j])
        dev = np.abs(coh[sel] - np.sinc(2 * f[sel] * d / c))
        assert dev.max() <= 0.1, (i, j, dev.max())


def test_same_seed_same_bytes(tmp_path):
    cfg = scene("mics.fs_hz=16000", "mics.clock_offset_sd_s=2e-5")
    rng = np.random.default_rng(8)
    steps = contacts(cfg, ring_positions(rng, 4), [0.1, 0.4, 0.7, 1.0])
    digests = []
    for k, seed in enumerate((3, 3, 4)):
        d = tmp_path / str(k)
        d.mkdir()
        write_audio(FakeWorld(cfg, 1.5, steps), d, rng_for(seed))
        digests.append(hashlib.sha256((d / "audio.wav").read_bytes()).hexdigest())
    assert digests[0] == digests[1]
    assert digests[0] != digests[2]


def test_snr_target_and_columns(tmp_path):
    cfg = scene("mics.fs_hz=16000", "audio.snr_db=10")
    rng = np.random.default_rng(9)
    n = 8
    steps = contacts(cfg, ring_positions(rng, n), 0.1 + 0.3 * np.arange(n))
    x, fs, out = render(tmp_path, cfg, steps, 2.8)
    cols, meta = out.footstep_columns, out.meta
    assert list(cols) == [f"snr_db_mic{m}" for m in range(4)] + [f"snr_db_oct{f}" for f in
                                                                   (125, 250, 500, 1000, 2000, 4000, 8000)]
    assert np.isfinite(cols["snr_db_oct8000"]).all()  # 5.7-8 kHz: still below fs/2 = 8 kHz
    snr = np.stack([cols[f"snr_db_mic{m}"] for m in range(4)], 1)
    assert snr.shape == (n, 4)
    assert abs(np.median(snr) - 10.0) < 0.05
    for key in ("rt60_s", "materials", "calibration", "clipped_samples", "noise", "mic_errors",
                "filter_delay_samples"):
        assert key in meta
    assert x.shape == (4, int(np.ceil(2.8 * fs)))


def test_anechoic_snr_follows_spherical_spreading(tmp_path):
    """Direct sound only, spatially uniform noise: SNR_i - SNR_j = 20 log10(d_j / d_i)."""
    cfg = scene("mics.fs_hz=16000", "audio.ism_order=0", "audio.late_tail=false", "audio.machine_count=0",
                "mics.gain_sd_db=0", "mics.position_sd_m=0", "audio.snr_db=15",
                "audio.diffuse_slope_db_per_oct=0")  # white noise: 50 ms windows vary < 0.3 dB
    rng = np.random.default_rng(10)
    n = 8
    steps = contacts(cfg, ring_positions(rng, n, 0.6, 1.6), 0.1 + 0.3 * np.arange(n))
    _, _, out = render(tmp_path, cfg, steps, 2.8)
    snr = np.stack([out.footstep_columns[f"snr_db_mic{m}"] for m in range(4)], 1)
    d = np.linalg.norm(steps["pos_m"][:, None] - mic_positions(cfg)[None], axis=-1)
    pred = -20 * np.log10(d)
    dev = (snr - snr.mean(1, keepdims=True)) - (pred - pred.mean(1, keepdims=True))
    assert np.abs(dev).max() < 1.0, np.abs(dev).max()


def test_engine_early_part_equals_pyroomacoustics_order3():
    import pyroomacoustics as pra

    cfg = scene("mics.fs_hz=16000")
    eng = engine_for(room_spec(cfg, late_tail=False))
    (x0, y0, _), _ = cfg.room.bounds_m
    origin = np.array([x0, y0, 0.0])
    mats = dict(zip(WALL_NAMES, eng.spec.materials))
    old = pra.constants.get("rir_hpf_enable")
    pra.constants.set("rir_hpf_enable", False)
    try:
        src = np.array([1.1, -0.6, 0.03])
        room = pra.ShoeBox(list(eng.size), fs=16000, materials=pra.make_materials(**mats), max_order=3,
                           air_absorption=True)
        room.add_source(src - origin)
        room.add_microphone_array((mic_positions(cfg) - origin).T)
        room.compute_rir()
    finally:
        pra.constants.set("rir_hpf_enable", old)
    ours = eng.early(src, mic_positions(cfg))
    for m in range(4):
        ref = np.asarray(room.rir[m][0])
        diff = np.sum((ours[m, : len(ref)] - ref) ** 2) + np.sum(ours[m, len(ref):] ** 2)
        assert diff <= 1e-4 * np.sum(ref**2)


@pytest.mark.parametrize("materials", [
    ("plasterboard", "concrete_floor", "ceiling_plasterboard"),
    ("gypsum_board", "stage_floor", "ceiling_plasterboard"),  # walls absorbing everything at 500 Hz
])
def test_tail_calibration_equals_pyroomacoustics_ism_band_energy(materials):
    """The tail's calibration sum against pyroomacoustics' own RIR: (order <= 16) - (order <= 3)."""
    import pyroomacoustics as pra

    cfg = scene(f"room.wall_material='{materials[0]}'", f"room.floor_material='{materials[1]}'",
                f"room.ceiling_material='{materials[2]}'")
    eng = engine_for(room_spec(cfg, late_tail=False))
    (x0, y0, _), _ = cfg.room.bounds_m
    origin = np.array([x0, y0, 0.0])
    mats = pra.make_materials(**dict(zip(WALL_NAMES, eng.spec.materials)))
    src, mic = np.array([0.9, 1.1, 0.005]), mic_positions(cfg)[0]
    old = pra.constants.get("rir_hpf_enable")
    pra.constants.set("rir_hpf_enable", False)
    try:
        rirs = []
        for order in (3, 16):
            room = pra.ShoeBox(list(eng.size), fs=eng.fs, materials=mats, max_order=order,
                               air_absorption=True)
            room.add_source(src - origin)
            room.add_microphone_array((mic - origin)[:, None])
            room.compute_rir()
            rirs.append(np.asarray(room.rir[0][0]))
    finally:
        pra.constants.set("rir_hpf_enable", old)
    # Every image arriving before 55 ms has order <= 16 here (|D_x|/L_x + |D_y|/L_y + |D_z|/L_z < 16).
    t_hi = 0.055
    n = int(t_hi * eng.fs)
    late_ref = np.zeros(n + 4096)
    diff = rirs[1] - np.pad(rirs[0], (0, len(rirs[1]) - len(rirs[0])))  # the images of order 4..16
    late_ref[: len(diff) - eng.delay_samples] = diff[eng.delay_samples:][: n + 4096]
    late_ref[n + eng.delay_samples:] = 0.0  # both: the images arriving before t_hi, nothing after
    # Our late RIR as pyroomacoustics composes one: each band's train through its filter, summed.
    trains = eng.late_image_trains(src, mic, t_hi)
    n_fft = 1 << int(np.ceil(np.log2(len(late_ref) + trains.shape[1])))
    ours = np.fft.irfft((np.fft.rfft(trains, n_fft) * eng._g2_grid(n_fft)).sum(0), n_fft)[: len(late_ref)]
    hpf, eng.hpf_sos = eng.hpf_sos, None  # compare without the DC high-pass on both
    ours, ref = (eng.band_energy(np.broadcast_to(x, (len(eng.centers_hz), len(x)))[None])[0]
                 for x in (ours, late_ref))
    eng.hpf_sos = hpf
    for b in (1, 2, 3, 4, 5):  # 250 Hz .. 4 kHz
        for lo, hi in ((0.020, 0.028), (0.028, 0.036), (0.036, 0.042)):  # clear of the cut at 55 ms
            k0, k1 = int(lo * eng.fs), int(hi * eng.fs)
            e_ours, e_ref = ours[b, k0:k1].sum(), ref[b, k0:k1].sum()
            assert abs(e_ours / e_ref - 1) < 0.1, (b, lo, e_ours / e_ref)


def test_band_absorption_reaches_every_surface_per_band():
    """room.band_absorption: each octave band's value on all six surfaces (16 kHz takes 8 kHz's); the same
    value in every band is Sabine's flat room; a more absorbing band rings shorter."""
    flat = load_scene("pedaware-lab", ["room.sabine_rt60_s=0.6"]).draw(np.random.default_rng(0))
    a = flat.room.sabine_absorption(343.0)
    same = load_scene("pedaware-lab", [f"room.band_absorption=[{', '.join([repr(a)] * 7)}]"]).draw(
        np.random.default_rng(0))
    np.testing.assert_allclose(engine_for(room_spec(same)).absorption, engine_for(room_spec(flat)).absorption,
                               rtol=1e-9)
    table = [0.3, 0.2, 0.1, 0.1, 0.05, 0.05, 0.1]
    cfg = load_scene("pedaware-lab", [f"room.band_absorption={table}"]).draw(np.random.default_rng(0))
    eng = engine_for(room_spec(cfg))
    assert eng.centers_hz[:8].tolist() == [125, 250, 500, 1000, 2000, 4000, 8000, 16000]
    np.testing.assert_allclose(eng.absorption[:, :8], np.tile(table + [0.1], (6, 1)), atol=1e-9)
    from avsim.sensors.acoustics.render import eng_rt60

    t30 = dict(zip(eng_rt60(eng)["bands_hz"], eng_rt60(eng)["t30_s"]))
    assert t30[250.0] < 0.6 * t30[2000.0], t30  # α 0.2 against 0.05
    with pytest.raises(ConfigError, match=r"room.band_absorption: .* mixes zeros"):
        load_scene("pedaware-lab", ["room.band_absorption=[0.1, 0, 0, 0, 0, 0, 0]"]).draw(np.random.default_rng(0))
    with pytest.raises(ConfigError, match=r"room.band_absorption and room.sabine_rt60_s"):
        load_scene("pedaware-lab", [f"room.band_absorption={table}", "room.sabine_rt60_s=0.6"]).draw(
            np.random.default_rng(0))
    with pytest.raises(ConfigError, match=r"room.band_absorption: expected 7 values"):
        load_scene("pedaware-lab", ["room.band_absorption=[0.1, 0.1]"])


def test_write_rir(tmp_path):
    cfg = scene("mics.fs_hz=16000")
    src = [1.13, 0.41, cfg.audio.footstep_source_height_m]  # generic: no coincident images
    meta = write_rir(cfg, src, tmp_path / "rir.wav")
    h, fs = sf.read(tmp_path / "rir.wav", always_2d=True)
    assert h.shape[1] == 4 and fs == 16000
    for m in range(4):
        k = int(np.argmax(np.abs(h[:, m])))
        assert abs(k - meta["direct_arrival_s"][m] * fs) <= 1.0
    with pytest.raises(ConfigError, match="outside the room"):
        write_rir(cfg, [10.0, 0.0, 0.03], tmp_path / "bad.wav")
    proc = run_cli("rir", "--source", "10", "0", "0.03", "--out", str(tmp_path / "bad.wav"), check=False)
    assert proc.returncode == 2 and "avsim rir: error: --source" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "bad.wav").exists()


@pytest.mark.parametrize("floor", FLOORS)
def test_footstep_presets_level_and_brightness(floor):
    fs = 48000
    rng = np.random.default_rng(0)
    centroid = {}
    for fw in FOOTWEARS:
        p = load_preset(fw, floor)
        x = synth_contacts(p, ["heel"] * 6 + ["toe"] * 6, [60.0] * 12, fs, rng)
        w = int(0.05 * fs)
        spl = 10 * np.log10(np.mean(x[:, :w] ** 2, axis=1) / P_REF**2)
        assert np.allclose(spl, 60.0, atol=1e-6)
        spec = np.abs(np.fft.rfft(x[:6], axis=1)) ** 2
        f = np.fft.rfftfreq(x.shape[1], 1 / fs)
        centroid[fw] = float(np.mean(spec @ f / spec.sum(1)))
        assert np.all(np.abs(x[:, :1]) < np.max(np.abs(x)) * 0.05)  # starts from rest
    assert centroid["hard"] > centroid["sneaker"] > centroid["soft"]


def test_real_world_session(tmp_path):
    """A generated world (the lead's gait and individuals): labels line up with the written audio."""
    import json

    from avsim.world import build_world, draw_individual

    cfg = scene(*QUIET)
    person = draw_individual(0, cfg.walkers, stream(5, "person", 0, "body"))
    world = build_world(cfg, 5, 0, [person], 12.0)
    steps = world.footsteps()
    out = write_audio(world, tmp_path, rng_for(5))
    meta, cols = out.meta, out.footstep_columns
    json.dumps(meta)  # meta.json-ready
    assert all(len(v) == len(steps["t_s"]) for v in cols.values()) and len(steps["t_s"]) > 10
    x, fs = sf.read(tmp_path / "audio.wav", dtype="float64", always_2d=True)
    assert x.shape == (int(np.ceil(12.0 * fs)), 4)
    arr, truth = truth_tdoa(cfg, steps)
    est = gcc_phat_tdoa(x.T, fs, mic_positions(cfg), onsets_s=arr.min(1), band_hz=(200, 12000))
    err = np.abs(est - truth) * fs
    # Heels only: a toe lands 0.12-0.17 s after its heel, 8 dB quieter, inside the heel's reverberation
    # (T30 ~0.6 s in the default room), which masks its onset -- physics, not an engine error.
    heel = steps["kind"] == "heel"
    assert np.median(err[heel]) <= 0.5, np.median(err[heel])
    # Heel onsets often fall in the previous contacts' reverberation: over 30 s walks (seeds 5-7) the
    # share within 1 sample is 0.68-1.0 in the default room (0.64 for this 12 s walk) with the tail
    # calibrated on the full-order ISM (DRR within 0.15 dB of it); isolated contacts are tested above.
    assert np.mean(err[heel] <= 1.0) >= 0.6


def _fault_pair(tmp_path, *fault, seed=1):
    """(no-fault int16 (n, 4), faulty int16 (n, 4), faulty SensorOutput, steps, cfg): same seed, same
    contacts."""
    base = ["mics.fs_hz=16000", "mics.gain_sd_db=0", "mics.self_noise_db_spl=40", "audio.snr_db=30"]
    out = []
    for k, extra in enumerate(([], list(fault))):
        cfg = scene(*base, *extra)
        rng = np.random.default_rng(12)
        steps = contacts(cfg, ring_positions(rng, 6), 0.1 + 0.3 * np.arange(6), level_db=72.0)
        d = tmp_path / str(k)
        d.mkdir()
        written = write_audio(FakeWorld(cfg, 2.0, steps), d, rng_for(seed))
        x, _ = sf.read(d / "audio.wav", dtype="int16", always_2d=True)
        out.append((x, written))
    return out[0][0], out[1][0], out[1][1], steps, cfg


def test_dead_mic_carries_only_its_self_noise(tmp_path):
    ref, x, out, steps, cfg = _fault_pair(tmp_path, "mics.fault_kind='dead'", "mics.fault_mic=2")
    meta = out.meta
    assert meta["mic_fault"]["kind"] == "dead" and meta["mic_fault"]["mic"] == 2
    keep = [0, 1, 3]
    assert np.array_equal(x[:, keep], ref[:, keep])  # the healthy channels are untouched
    lsb = meta["calibration"]["pa_per_lsb"]
    rms = np.sqrt(np.mean(x[:, 2].astype(float) ** 2)) * lsb
    assert abs(20 * np.log10(rms / P_REF) - 40.0) < 0.5  # 40 dB SPL self-noise (+ quantisation)
    arr, _ = truth_tdoa(cfg, steps)
    fs, w = 16000, int(0.05 * 16000)
    for m, limit in ((2, 1.5), (0, None)):
        e = np.array([np.mean(x[int(t * fs): int(t * fs) + w, m].astype(float) ** 2) for t in arr[:, m]])
        mean = np.mean(x[:, m].astype(float) ** 2)
        if limit:
            assert e.max() < limit * mean, e / mean  # no footstep energy on the dead mic
        else:
            assert e.min() > 2 * mean  # ... where a live mic has plenty
    assert np.all(np.isneginf(out.footstep_columns["snr_db_mic2"]))
    assert np.all(np.isfinite(out.footstep_columns["snr_db_mic0"]))


def test_clipped_mic_saturates_at_its_level(tmp_path):
    ref, x, out, _, _ = _fault_pair(tmp_path, "mics.fault_kind='clipped'", "mics.fault_mic=1",
                                    "mics.fault_clip_dbfs=-50")
    meta = out.meta
    lvl = int(round(32767 * 10 ** (-50 / 20)))
    assert meta["mic_fault"]["clip_level_lsb"] == lvl
    keep = [0, 2, 3]
    assert np.array_equal(x[:, keep], ref[:, keep])
    assert np.array_equal(x[:, 1], np.clip(ref[:, 1], -lvl, lvl))  # exactly the signal, saturated
    n_clip = int(np.count_nonzero(np.abs(ref[:, 1].astype(int)) > lvl))
    assert meta["clipped_samples"][1] == n_clip > 0
    assert np.abs(x[:, 1].astype(int)).max() == lvl


def test_noisy_mic_adds_its_noise_and_lowers_its_snr(tmp_path):
    ref, x, out, _, _ = _fault_pair(tmp_path, "mics.fault_kind='noisy'", "mics.fault_mic=3",
                                    "mics.fault_noise_db_spl=65")
    meta = out.meta
    assert np.array_equal(x[:, :3], ref[:, :3])
    extra = (x[:, 3].astype(float) - ref[:, 3]) * meta["calibration"]["pa_per_lsb"]
    assert abs(20 * np.log10(np.sqrt(np.mean(extra**2)) / P_REF) - 65.0) < 0.2
    cols = out.footstep_columns
    assert np.all(cols["snr_db_mic3"] < cols["snr_db_mic1"] - 5)


def test_mic_fault_drawn_per_session_same_seed_same_bytes(tmp_path):
    cfg = scene("mics.fs_hz=16000", "mics.fault_kind='dead'", "mics.fault_mic=-1")
    steps = contacts(cfg, ring_positions(np.random.default_rng(8), 3), [0.1, 0.4, 0.7])
    digests, mics = [], []
    for k, seed in enumerate((3, 3, 4, 5, 6)):
        d = tmp_path / str(k)
        d.mkdir()
        meta = write_audio(FakeWorld(cfg, 1.0, steps), d, rng_for(seed)).meta
        digests.append(hashlib.sha256((d / "audio.wav").read_bytes()).hexdigest())
        mics.append(meta["mic_fault"]["mic"])
    assert digests[0] == digests[1] and mics[0] == mics[1]
    assert len(set(mics)) > 1  # drawn, not fixed


def test_randomized_rooms_reverberation_range():
    """200 draws of the randomized preset: the engine's own broadband T30 at the extremes lies in 0.15-1 s.

    The extremes are the draws with the largest and smallest volume / (absorption area, 125-500 Hz:
    the broadband Schroeder decay follows the slowest band); each is built at 16 kHz with one
    calibration spot (cheap), and its T30 measured on the engine's RIR (eng_rt60, as in meta.json).
    """
    import pyroomacoustics as pra

    from avsim.sensors.acoustics.render import eng_rt60

    spec = load_scene("randomized")
    rng = np.random.default_rng(21)
    cfgs = [spec.draw(rng) for _ in range(200)]

    def low_alpha(name):
        return float(np.mean(pra.Material(name).energy_absorption["coeffs"][:3]))

    def proxy(c):
        r = c.room
        lx, wy, hz = r.length_x_m, r.width_y_m, r.height_z_m
        area = (2 * (lx + wy) * hz * low_alpha(r.wall_material)
                + lx * wy * (low_alpha(r.floor_material) + low_alpha(r.ceiling_material)))
        return lx * wy * hz / area

    order = np.argsort([proxy(c) for c in cfgs])
    t30 = {}
    for i in (*order[:2], *order[-2:]):
        c = cfgs[i]
        c = load_scene("randomized", [f"room.{k}={getattr(c.room, k)!r}" for k in (
            "length_x_m", "width_y_m", "height_z_m", "wall_material", "floor_material", "ceiling_material")]
            + ["mics.fs_hz=16000"]).draw(np.random.default_rng(0))
        t30[int(i)] = eng_rt60(engine_for(room_spec(c, calibration_sources=1)))["broadband_t30_s"]
    assert all(0.15 <= v <= 1.0 for v in t30.values()), t30
    assert max(t30.values()) > 1.5 * min(t30.values())  # the range is really spanned


def test_level_window_energy_of_loops_and_machinery_equals_the_explicit_sum():
    """window_energy reads loops, drifting machinery and a full-length signal without building the
    session: against the energy of the explicitly tiled sum, windows that wrap a loop and windows cut
    by the session's end included."""
    from avsim.sensors.acoustics.levels import window_energy
    from avsim.sensors.acoustics.noise import Machinery, Tiled

    rng = np.random.default_rng(5)
    n_total, win = 250_000, 700
    loop_a = rng.standard_normal((4, 31_013)).astype(np.float32)
    loop_b = rng.standard_normal((4, 70_001)).astype(np.float32)
    full = rng.standard_normal((4, n_total)).astype(np.float32)
    gain = (1 + 0.5 * np.sin(np.arange(n_total) / 9000.0)).astype(np.float32)
    mach = Machinery([([Tiled(loop_a, n_total), Tiled(loop_b, n_total)], gain)])
    starts = np.concatenate([rng.integers(0, n_total - win, (40, 4)),
                             [[31_000, 62_020, 70_000, 0], [n_total - 5, n_total - win, n_total, n_total - 1]]])
    # bands: the plain sum, and an all-pass band (its context is filtered and tapered, the window not)
    got, got_b = window_energy([(0.5, Tiled(loop_a, n_total)), (2.0, mach), (1.5, Tiled(full, n_total))],
                                starts, win, n_total, [None, (0.0, 1e9)], 16000.0)
    t = np.arange(n_total)
    explicit = (0.5 * loop_a[:, t % loop_a.shape[1]]
                + 2.0 * gain * (loop_a[:, t % loop_a.shape[1]] + loop_b[:, t % loop_b.shape[1]])
                + 1.5 * full).astype(np.float64)
    want = np.array([[np.sum(explicit[m, s: min(s + win, n_total)] ** 2) for m, s in enumerate(row)]
                     for row in starts])
    np.testing.assert_allclose(got, want, rtol=1e-5)
    np.testing.assert_allclose(got_b[..., 0], want, rtol=1e-5)
    np.testing.assert_allclose(got_b[..., 1], want, rtol=1e-5)  # the margins' reads line up with the window
    assert got[-1, 2] == 0.0 and got[-1, 0] > 0  # a window starting at the end is empty


def test_mix_in_threads_equals_one_thread():
    """The final mix's blocks are independent: two threads give the same int16 frames and clip counts."""
    from avsim.sensors.acoustics.mic import mix
    from avsim.sensors.acoustics.noise import Machinery, Tiled

    rng = np.random.default_rng(2)
    n_total = 400_123
    sig = (rng.standard_normal((4, n_total)) * 0.3).astype(np.float32)
    sig[1, 1000:1100] = 40.0  # clips
    loops = [rng.standard_normal((4, 90_001)).astype(np.float32) for _ in range(2)]
    amb = {"s_d": 0.2, "p_self": 0.01, "dif": loops, "selfl": loops[::-1],
           "mach": Machinery([([Tiled(loops[0], n_total)], None)])}
    lsb = np.full(4, 1000.0, np.float32)
    for fault in ({"kind": "none"}, {"kind": "clipped", "mic": 2, "clip_level_lsb": 300}):
        q1, c1 = mix(sig.copy(), amb, 0.7, fault, None, lsb, threads=1)
        q2, c2 = mix(sig.copy(), amb, 0.7, fault, None, lsb, threads=2)
        assert np.array_equal(q1, q2) and c1 == c2
        assert c1[1] == 100 and (fault["kind"] == "none" or c1[2] > 0)
        # Independent sum: footsteps + g machinery + g s_d diffuse + self-noise, each loop tiled.
        t = np.arange(n_total) % 90_001
        a, b = loops[0][0, t].astype(float), loops[1][0, t].astype(float)
        want = np.clip(np.rint(1000 * (sig[0] + 0.7 * a + 0.14 * (a + b) + 0.01 * (b + a))), -32768, 32767)
        assert np.abs(q1[:, 0] - want).max() <= 1


def test_footstep_gallery_sounds_levels_and_bands(tmp_path):
    """avsim footsteps: a WAV per preset peaking at -3 dBFS, and octave levels that add up to the heel's
    calibrated level at 1 m (the bands 44 Hz-11 kHz hold nearly all of a footstep's energy)."""
    from avsim.sensors.acoustics.gallery import OCTAVES_HZ, write_gallery

    out = tmp_path / "gallery"
    summary = write_gallery(out, ["sneaker_wood", "hard_concrete"], level_db=65.0)
    assert sorted(p.name for p in out.iterdir()) == ["footsteps.json", "hard_concrete.wav", "sneaker_wood.wav",
                                                     "spectra.png"]
    for name, p in summary["presets"].items():
        x, fs = sf.read(out / p["file"], dtype="int16")
        assert fs == 48000 and abs(np.abs(x).max() / 32767 - 10 ** (-3 / 20)) < 1e-3
        assert abs(p["level_db_spl"]["heel"] - 65.0) < 0.01 and abs(p["level_db_spl"]["toe"] - 57.0) < 0.01
        heel = np.asarray(p["octave_db_spl"]["heel"])
        assert len(heel) == len(OCTAVES_HZ)
        assert abs(10 * np.log10(np.sum(10 ** (heel / 10))) - 65.0) < 1.0, name
    proc = run_cli("footsteps", "--out", str(tmp_path / "x"), "--preset", "boots_ice", check=False)
    assert proc.returncode == 2 and "not a preset" in proc.stderr and not (tmp_path / "x").exists()
    proc = run_cli("footsteps", "--out", str(out), "--preset", "soft_carpet", check=False)
    assert proc.returncode == 2 and "not empty" in proc.stderr
