"""The reverberation from the recorded steps (avsim.fit.decay): the image-energy model against Eyring's decay,
the step mix's search, and the materials of a simulated room found from its footsteps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from avsim.fit import decay


def test_image_energy_decays_as_eyring_in_a_uniform_room():
    """Every surface absorbing a little (α = 0.02): the images' summed 1 / d² per frame, each weighted (1 - α)
    per reflection, falls by c S ln(1 - α) / (4 V) nepers a second after the first reflections (the mean free
    path 4 V / S; with more absorption a shoebox's images decay slower than Eyring late, along its axes), and
    the first frame holds the direct sound and the floor's image of a source on the floor."""
    size, alpha, c = np.array([6.0, 5.0, 3.0]), 0.02, 343.0
    h = decay.image_energy(size, np.zeros(3), c, np.array([[2.0, 2.5, 0.0]]), np.array([[4.0, 2.5, 1.2]]))
    w = (1 - alpha) ** np.arange(h.shape[1])
    ceil = (1 - alpha) ** np.arange(h.shape[2])
    floor = (1 - alpha) ** np.maximum(np.arange(h.shape[2])[:, None] + np.arange(3)[None] - 1, 0)
    e = np.einsum("twce,w,c,ce->t", h, w, ceil, floor)
    d0 = math.hypot(2.0, 1.2)
    assert e[0] == pytest.approx((1 + (1 - alpha)) / d0**2, rel=1e-6)  # the direct sound and its floor image (float32)
    t = np.arange(len(e)) * decay.FRAME_S
    late = (t > 0.05) & (t < 1.0)
    slope = np.polyfit(t[late], np.log(e[late]), 1)[0]
    volume, surface = size.prod(), 2 * (size[0] * size[1] + size[0] * size[2] + size[1] * size[2])
    assert slope == pytest.approx(c * surface * math.log(1 - alpha) / (4 * volume), rel=0.05)


def _shifted(x: np.ndarray, d: int) -> np.ndarray:
    out = np.zeros_like(x)
    if d >= 0:
        out[d:] = x[: len(x) - d]
    else:
        out[:d] = x[-d:]
    return out


def test_score_finds_the_mix_of_heel_forefoot_and_noise():
    """An envelope made of a heel's decay with the neighbouring steps 0.6 s either side (give or take two
    frames), the forefoot's 20-24 frames later at 0.3 of the heel, and a floor: the score finds the delay and
    the weights, and misfits nothing."""
    ne, n_after = decay._frames()
    t = np.arange(ne) * decay.FRAME_S
    start = t >= decay.PRE_FRAMES * decay.FRAME_S
    heel, toe = np.where(start, np.exp(-t * 12.0), 0.0), np.where(start, np.exp(-t * 20.0), 0.0)
    shifts = np.zeros(2 * n_after + 1)
    shifts[n_after + 120] = shifts[n_after - 120] = 1.0
    w = [1 / 9, 2 / 9, 3 / 9, 2 / 9, 1 / 9]

    def with_neighbours(x):
        return x + sum(w[o + 2] * _shifted(x, d + o) for d in (120, -120) for o in range(-2, 3))

    later = sum(w[k] * _shifted(with_neighbours(toe), 20 + k) for k in range(5))
    env = 2.0 * with_neighbours(heel) + 0.6 * later + 1e-3
    err, how = decay.score(np.stack([heel, toe]), env, shifts)
    assert err < 1e-8
    assert how["toe_frames"] == 20
    assert how["weights"] == pytest.approx([2.0, 0.6, 1e-3], rel=1e-5)


def test_the_batched_non_negative_least_squares_is_scipys():
    """Three-column systems like the score's (a decay, a later one, a constant; rows weighted as the score
    weights them) and random ones with columns of very different scale: the batch solution is
    scipy.optimize.nnls's (its active-set algorithm), solution and residual, whichever columns end up at zero."""
    from scipy.optimize import nnls

    rng = np.random.default_rng(7)
    t = np.arange(91) * decay.FRAME_S
    systems = []
    for _ in range(300):
        a = np.stack([np.exp(-t * rng.uniform(5, 40)), np.exp(-np.maximum(t - rng.uniform(0, 0.2), 0) * 30.0)
                      * (t > 0.1), np.ones_like(t)], 1)
        target = a @ rng.uniform(-0.5, 1.5, 3) + rng.normal(0, 0.05, len(t))
        w_row = 1 / np.maximum(np.abs(target), 1e-3)
        systems.append((a * w_row[:, None], target * w_row))
        systems.append((np.abs(rng.normal(size=(91, 3))) * [1.0, 1e-3, 1e3], rng.normal(size=91)))
    m = np.stack([a for a, _ in systems])
    y = np.stack([b for _, b in systems])
    got = decay.nnls3(m, y)
    zeros = 0
    for (a, b), w in zip(systems, got):
        want, r = nnls(a, b)
        assert np.all(w >= 0)
        assert np.linalg.norm(a @ w - b) == pytest.approx(r, rel=1e-9, abs=1e-12)
        assert w == pytest.approx(want, rel=1e-6, abs=1e-9)
        zeros += int(np.sum(want == 0))
    assert zeros > 100  # the constraint was active in many of them


def test_the_step_groups_pool_to_the_envelope_and_rank_rooms_paired():
    """Two sessions' step envelopes (every GROUPS-th step in its group): their pooled groups, weighted by their
    pairs, average to the pooled envelope. A room whose decay is the recording's beats one decaying 1.5x faster
    in every group (a gap many standard errors wide); against itself the gap is nil."""
    ne, n_after = decay._frames()
    t = np.arange(ne) * decay.FRAME_S
    start = t >= decay.PRE_FRAMES * decay.FRAME_S

    def room(rate):
        return np.where(start, np.exp(-t * rate), 0.0)

    rng = np.random.default_rng(3)
    parts = []
    for n_steps in (11, 7):
        groups = {b: [room(12.0) * rng.uniform(0.9, 1.1, ne) + 1e-3 for _ in range(decay.GROUPS)]
                  for b in decay.BANDS_HZ}
        gp = [len(range(g, n_steps, decay.GROUPS)) * 4 for g in range(decay.GROUPS)]
        env = {b: sum(np.asarray(v) * k for v, k in zip(groups[b], gp)) / sum(gp) for b in decay.BANDS_HZ}
        parts.append({"envelope": env, "groups": groups, "group_pairs": gp, "pairs": sum(gp), "steps": n_steps,
                      "shifts": np.zeros(2 * n_after + 1), "positions_xy": np.zeros((n_steps, 2))})
    meas = decay.pooled(parts)
    gp = np.sum([p["group_pairs"] for p in parts], 0)
    for b in decay.BANDS_HZ:
        assert np.average(meas["groups"][b], axis=0, weights=gp) == pytest.approx(meas["envelope"][b], rel=1e-12)
    toe = room(30.0)
    right = {b: np.stack([room(12.0), toe]) for b in decay.BANDS_HZ}
    fast = {b: np.stack([room(18.0), toe]) for b in decay.BANDS_HZ}
    use = list(decay.BANDS_HZ)
    gap, se = decay.misfit_gap(fast, right, meas, use, meas["shifts"])
    assert gap > 0 and gap > 5 * se
    assert decay.misfit_gap(right, right, meas, use, meas["shifts"]) == (0.0, 0.0)


def _recorded_steps(minutes: float, seed: int, values: dict) -> dict:
    """One walker in the lab (camera and LIDAR off) with ``values``: the step envelope at the walker's own
    track, what the fit is given, and the simulation's truth."""
    import tempfile
    from pathlib import Path

    import avsim
    from avsim.fit.audio import fit_audio
    from avsim.fit.steps import track_xy

    with tempfile.TemporaryDirectory() as tmp:
        avsim.generate_dataset(Path(tmp) / "d", people=1, minutes=minutes, seed=seed, scene="pedaware-lab",
                               values={"camera.enabled": False, "lidar.enabled": False, **values})
        s = avsim.open(Path(tmp) / "d").sessions[0]
        x, fs = s.audio()
        steps = np.asarray(fit_audio(x, fs)["step_times_s"], float)
        tr = s.trajectory
        xy = track_xy(np.asarray(tr["t_s"], float), np.stack([tr["pelvis_x"], tr["pelvis_y"]], 1), steps)
        meas = decay.pooled([decay.step_envelopes(x.astype(float), fs, steps, xy, range(x.shape[1]))])
        rt = s.meta["audio"]["rt60_s"]
        return {"meas": meas, "fs": fs, "mics": np.asarray(s.meta["mics"]["positions_m"], float),
                "t30": dict(zip(rt["bands_hz"], rt["t30_s"])), "broadband_t30": rt["broadband_t30_s"],
                "footwear": s.meta["walkers"][0]["footwear"], "surface": s.meta["config"]["room"]["floor_surface"]}


def _fit_preferring_a_wrong_floor(rec: dict) -> tuple[dict, str]:
    """fit_materials in the lab's base config (the materials unknown) with the walker's footwear on every
    floor, preferring the first floor that is not the recording's (a wrong octave-profile pick)."""
    from avsim.config import load_scene
    from avsim.rng import fixed
    from avsim.sensors.acoustics.footsteps import FLOORS

    assert rec["meas"]["steps"] >= decay.MIN_STEPS
    cfg = load_scene("pedaware-lab").draw(fixed("test"))
    sounds = {fl: decay.step_sounds(rec["footwear"], fl, rec["fs"]) for fl in FLOORS}
    wrong = next(fl for fl in FLOORS if fl != rec["surface"])
    return decay.fit_materials(rec["meas"], cfg, rec["mics"], sounds, [rec["footwear"]], prefer=wrong), wrong


def test_the_materials_of_a_room_from_its_footsteps():
    """A 4.5 x 3.5 x 3 m room of wood, an audience floor and fissured ceiling tiles (the held-out hall's) and
    one walker, a minute of audio: the step envelope at the walker's own track finds materials whose engine
    T30 is the room's within 15 % per octave 250 Hz – 4 kHz and 10 % broadband, and the walls' wood; a room
    ringing 1.4x longer or shorter matches clearly worse. The room rings far longer than a contact lasts, so
    the steps do not tell the floor under them: the wrong floor preferred is not ruled out and stands."""
    rec = _recorded_steps(1.0, 5, {"room.wall_material": "wood_16mm", "room.floor_material": "audience_floor",
                                   "room.ceiling_material": "ceiling_fissured_tile"})
    got, wrong = _fit_preferring_a_wrong_floor(rec)
    for b in decay.BANDS_HZ:
        assert got["t30_s"][b] == pytest.approx(rec["t30"][b], rel=0.15), (b, got)
    assert got["broadband_t30_s"] == pytest.approx(rec["broadband_t30"], rel=0.10)
    assert min(got["sensitivity"].values()) >= decay.MIN_SENSITIVITY
    assert got["materials"][0] == "wood_16mm"
    gap = got["floor_gaps_db2"].get(wrong)
    assert gap is None or gap[0] < 2 * gap[1]
    assert got["floor_surface"] == wrong


def test_the_floor_under_the_steps_from_their_decay_in_a_treated_room():
    """The lab itself (perforated gypsum walls: its early decay about as short as a wooden floor's thump), six
    minutes of one walker in sneakers: with the wrong floor preferred (as the octave profile picked on two
    6-minute lab sessions), the contacts' decay rules it out by more than 2 standard errors and finds the lab's
    wood. The model's crowd of shoes then favours a room ringing up to 1.5x long (at 500 Hz-1 kHz); heard with
    single individuals' shoes, rooms that ring as the lab does are not ruled out, so the fit says its T30 is
    uncertain, and the span it states holds the lab's T30 in every band (bench/results/fit_decay_lab_2026-12-25b.md)."""
    rec = _recorded_steps(6.0, 12, {})
    got, wrong = _fit_preferring_a_wrong_floor(rec)
    assert got["floor_surface"] == rec["surface"] == "wood"
    gap = got["floor_gaps_db2"][wrong]
    assert gap[0] > 2 * gap[1]
    assert got["t30_uncertain"] and any(r["individual"] is not None for r in got["rivals"])
    for b, (lo, hi) in got["t30_span_s"].items():
        assert lo * 0.99 <= rec["t30"][b] <= hi * 1.01, (b, got["t30_span_s"], rec["t30"])


def test_too_few_bands_for_a_t30_still_give_the_early_decay_a_level_calibration_needs():
    """A dead room's steps (acoustical plaster, carpet, perforated gypsum ceiling) read in the engine, over a
    noise floor that leaves only the 2 and 4 kHz octaves 10 dB of decay: no materials and no T30 (too few
    bands), but the best match's early decay: its step envelope in those bands misfits the truth's by a small
    fraction of what the lab's own materials do (the footstep level is calibrated in a room that rings like
    the recording's, not in the lab)."""
    from avsim.config import load_scene
    from avsim.rng import fixed
    from avsim.sensors.acoustics.engine import engine_for
    from avsim.sensors.acoustics.room import room_spec

    cfg = load_scene("pedaware-lab").draw(fixed("test"))
    fs = int(cfg.mics.fs_hz)
    r = 1.4
    places = np.array([[r * math.cos(a), r * math.sin(a)] for a in np.linspace(0, 2 * math.pi, 8, endpoint=False)])
    mics = np.array([[0.5, 0.0, 1.0], [0.0, 0.5, 1.0], [-0.5, 0.0, 1.0], [0.0, -0.5, 1.0]])
    sounds = decay.step_sounds("sneaker", "wood", fs)
    dead = ("acoustical_plaster_25mm", "carpet_cotton", "ceiling_perforated_gypsum_board")

    def envelope(materials):
        eng = engine_for(room_spec(cfg, materials=(materials[0],) * 4 + (materials[1], materials[2])))
        return decay.exact_envelope(eng, sounds, places, mics)

    truth = envelope(dead)
    rise = {250.0: 4.0, 500.0: 4.0, 1000.0: 6.0, 2000.0: 14.0, 4000.0: 14.0}  # dB of heel over the floor
    env = {b: truth[b][0] + truth[b][0].max() * 10 ** (-rise[b] / 10) for b in decay.BANDS_HZ}
    ne, n_after = decay._frames()
    meas = {"envelope": env, "groups": {b: np.stack([env[b]] * decay.GROUPS) for b in decay.BANDS_HZ},
            "shifts": np.zeros(2 * n_after + 1), "positions_xy": places, "pairs": 32, "steps": 60}
    got = decay.fit_materials(meas, cfg, mics, {"wood": sounds}, ["sneaker"])
    assert got["materials"] is None and "in 2 octave band(s)" in got["why"]
    match = envelope(got["early_match"])
    shifts = meas["shifts"]

    def misfit(model):
        return sum(decay.score(model[b], env[b], shifts)[0] for b in (2000.0, 4000.0))

    assert misfit(match) < 0.2 * misfit(envelope(("gypsum_board", "stage_floor", "ceiling_plasterboard")))


def test_steps_buried_in_noise_leave_the_reverberation_unfitted_and_say_why():
    """Step envelopes peaking 6 dB over their floor in every band: no materials, and the reason names the bands."""
    from avsim.config import load_scene
    from avsim.rng import fixed

    ne, n_after = decay._frames()
    t = np.arange(ne) * decay.FRAME_S
    env = {b: 1.0 + 3.0 * np.exp(-t * 10.0) for b in decay.BANDS_HZ}
    meas = {"envelope": env, "shifts": np.zeros(2 * n_after + 1), "positions_xy": np.array([[1.0, 1.0]] * 8),
            "pairs": 32, "steps": 60}
    got = decay.fit_materials(meas, load_scene("pedaware-lab").draw(fixed("test")), np.zeros((4, 3)), {}, ["sneaker"])
    assert got["materials"] is None
    assert "0 octave band(s), at least 3 needed" in got["why"]
    assert all(5.5 < r < 6.5 for r in got["range_db"].values())
