"""Fidelity and speed of avsim's room engine against pyroomacoustics, and a TDOA-error table.

    .venv/bin/python bench/bench_acoustics.py            # fidelity + speed (about 5 minutes)
    .venv/bin/python bench/bench_acoustics.py --table    # also the TDOA error vs RT60 x SNR table
    .venv/bin/python bench/bench_acoustics.py --session  # also time a 6-minute one-walker session

Reference: pyroomacoustics' *full-order image-source method* (``ShoeBox(max_order=K)``, K large enough
that the images cover the measured decay), same octave-band materials, air absorption on, its 10 Hz
high-pass off (``rir_hpf_enable=False``) for both. Timings of pyroomacoustics' hybrid (ISM order 3 +
ray tracing, its defaults) are printed as well; it is *not* the fidelity reference (its ray-traced
noise starts at the direct sound and its band T30 differs from the full ISM's by up to ~25 %).

Per contact includes the convolution with a 0.15 s footstep (4 channels, FFT): pyroomacoustics =
build room + compute_rir + convolve; avsim = ``RoomEngine.rir`` + the same convolution. The room
engine's one-off cost (tail pools, per room) is printed separately.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import pyroomacoustics as pra
from pyroomacoustics.utilities import design_highpass_filter_sos
from scipy.signal import fftconvolve, sosfiltfilt

from avsim.config import load_scene
from avsim.features import PAIRS, gcc_phat_tdoa
from avsim.geometry import mic_positions
from avsim.sensors.acoustics import engine_for, room_spec
from avsim.sensors.acoustics.analysis import band_t30, drr_db
from avsim.sensors.acoustics.footsteps import load_preset, synth_contacts
from avsim.sensors.acoustics.room import WALL_NAMES

ROOMS = {  # (walls, floor, ceiling) of the 4.5 x 3.5 x 3 m lab; full-ISM T30 250 Hz-4 kHz in the comment
    "short": ("acoustical_plaster_25mm", "carpet_soft_10mm", "ceiling_metal_panel"),  # 0.12-0.42 s
    "mid": ("panel_fabric_covered_6pcf", "stage_floor", "ceiling_plasterboard"),  # 0.52-0.73 s
    "lab": None,  # pedaware-lab's own materials: 0.56-0.92 s, strongly position-dependent (flutter)
}
TABLE_ROOMS = {"short": ROOMS["short"], "rt0.4": ("curtains_cotton_0.5", "carpet_thin", "plasterboard"),
               "lab": None}  # engine T30 at 1 kHz about 0.14 / 0.43 / 0.67 s
POSITIONS = [(1.13, 0.41), (-0.92, 1.07), (0.35, -1.38), (-1.5, -0.6), (1.6, -0.9), (0.2, 1.25)]
BANDS = (1, 2, 3, 4, 5)  # 250 Hz .. 4 kHz


def HPF(fs):
    return design_highpass_filter_sos(fs, pra.constants.get("rir_hpf_fc"), **pra.constants.get("rir_hpf_kwargs"))


def scene(name, *extra):
    m = {**ROOMS, **TABLE_ROOMS}[name]
    mats = [] if m is None else [f"room.{k}_material='{v}'" for k, v in zip(("wall", "floor", "ceiling"), m)]
    return load_scene("pedaware-lab", [*mats, *extra]).draw(np.random.default_rng(0))


def pra_room(cfg, eng, order, src, hybrid=False):
    (x0, y0, _), _ = cfg.room.bounds_m
    origin = np.array([x0, y0, 0.0])
    mats = pra.make_materials(**dict(zip(WALL_NAMES, eng.spec.materials)))
    room = pra.ShoeBox(list(eng.size), fs=eng.fs, materials=mats, max_order=order, air_absorption=True,
                       ray_tracing=hybrid)
    room.add_source(np.asarray(src) - origin)
    room.add_microphone_array((mic_positions(cfg) - origin).T)
    return room


def onset_tdoa(y, fs, cfg, src, delay):
    mics = mic_positions(cfg)
    arr = np.linalg.norm(mics - src, axis=1) / cfg.audio.speed_of_sound_mps + delay / fs
    return gcc_phat_tdoa(y, fs, mics, onsets_s=[arr.min()], band_hz=(200, 12000))[0]


def fidelity_and_speed(names, n_timing=2):
    pra.constants.set("rir_hpf_enable", False)
    step = synth_contacts(load_preset("hard", "concrete"), ["heel"], [65.0], 48000,
                          np.random.default_rng(0))[0]
    print("room   pos  early3_diff  T30 err % 250..4k, mics 0+2 | mics 1+3    DRR ref/eng dB   "
          "dTDOA(samp)  ref_order")
    summary, room_means = [], []
    for name in names:
        cfg = scene(name)
        t0 = time.perf_counter()
        eng = engine_for(room_spec(cfg))
        build_s = time.perf_counter() - t0
        eng3 = engine_for(room_spec(cfg, late_tail=False))
        mics = mic_positions(cfg)
        z = cfg.audio.footstep_source_height_m
        t_ism, t_eng, t_hyb, t30s = [], [], [], []
        for p, (x, y) in enumerate(POSITIONS):
            src = np.array([x, y, z])
            # 1) order <= 3 against pyroomacoustics' order-3 ISM.
            room3 = pra_room(cfg, eng, 3, src)
            room3.compute_rir()
            e3 = eng3.early(src, mics)
            diff = max(float((np.sum((e3[m, : len(r)] - r) ** 2) + np.sum(e3[m, len(r):] ** 2)) / np.sum(r**2))
                       for m, r in enumerate(np.asarray(room3.rir[m][0]) for m in range(4)))
            # 2) the full RIR against the full-order ISM.
            t30 = band_t30(eng.rir(src, mics), eng.fs, eng.bank, BANDS)["t30_s"]
            # Full-order reference: images up to ~1.1 T30 (the Schroeder curve is then converged: orders
            # 80 and 110 agree within 1 % in the lab), at most 90.
            order = min(90, int(math.ceil(343 * 1.1 * max(t30) / min(eng.size))))
            t0 = time.perf_counter()
            ref = pra_room(cfg, eng, order, src)
            ref.compute_rir()
            h_ref = [np.asarray(ref.rir[m][0]) for m in range(4)]
            y_ref = [fftconvolve(step, h) for h in h_ref]
            t_ism.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            h_eng = eng.rir(src, mics)
            y_eng = fftconvolve(step[None], h_eng, axes=1)
            t_eng.append(time.perf_counter() - t0)
            # The full-order ISM sums only positive impulses: a DC build-up that dwarfs the lowest band
            # and leaks into 250 Hz. pyroomacoustics removes it with its 10 Hz zero-phase high-pass;
            # apply that same filter to both RIRs before measuring T30, DRR and TDOA.
            h_ref = [sosfiltfilt(HPF(eng.fs), h) for h in h_ref]
            h_eng = sosfiltfilt(HPF(eng.fs), h_eng, axis=1)
            y_ref = [fftconvolve(step, h) for h in h_ref]
            y_eng = fftconvolve(step[None], h_eng, axes=1)
            n = min(len(h) for h in h_ref)
            h_ref4 = np.stack([h[:n] for h in h_ref])
            # T30 per mic pair (0, 2) and (1, 3): the engine's and the reference's at the same mics.
            eng_rt, ref_t30 = [], []
            for sel in ([0, 2], [1, 3]):
                eng_rt.append(band_t30(h_eng[sel], eng.fs, eng.bank, BANDS)["t30_s"])
                ref_t30.append(band_t30(h_ref4[sel], eng.fs, eng.bank, BANDS)["t30_s"])
            eng_rt, ref_t30 = np.array(eng_rt), np.array(ref_t30)
            err = 100 * (eng_rt / ref_t30 - 1)
            d0 = np.linalg.norm(mics - src, axis=1) * eng.fs / eng.c + eng.delay_samples
            drr_r = np.mean([drr_db(h_ref[m], d0[m]) for m in range(4)])
            drr_e = np.mean([drr_db(h_eng[m], d0[m]) for m in range(4)])
            n_y = min(len(v) for v in y_ref)
            tr = onset_tdoa(np.stack([v[:n_y] for v in y_ref]), eng.fs, cfg, src, eng.delay_samples)
            te = onset_tdoa(y_eng[:, :n_y], eng.fs, cfg, src, eng.delay_samples)
            dt = float(np.abs(tr - te).max() * eng.fs)
            print(f"{name:5s}  {p}    {diff:9.2e}   {' '.join(f'{v:+4.0f}' for v in err[0])} | "
                  f"{' '.join(f'{v:+4.0f}' for v in err[1])}   "
                  f"{drr_r:6.2f} / {drr_e:6.2f}    {dt:8.4f}      {order}")
            worst = float(np.abs(100 * (eng_rt / ref_t30 - 1)).max())
            summary.append((name, diff, worst, abs(drr_r - drr_e), dt))
            t30s.append((eng_rt, ref_t30))
            if p < n_timing:
                t0 = time.perf_counter()
                hyb = pra_room(cfg, eng, 3, src, hybrid=True)
                hyb.compute_rir()
                [fftconvolve(step, np.asarray(hyb.rir[m][0])) for m in range(4)]
                t_hyb.append(time.perf_counter() - t0)
        # Warm per-contact timing of the engine (several calls, median).
        reps = []
        for i in range(10):
            x, y = POSITIONS[i % len(POSITIONS)]
            t0 = time.perf_counter()
            fftconvolve(step[None], eng.rir(np.array([x, y, z]), mics), axes=1)
            reps.append(time.perf_counter() - t0)
        te = float(np.median(reps))
        e_all = np.concatenate([a for a, _ in t30s])  # (positions x 2 mic pairs, bands)
        r_all = np.concatenate([b for _, b in t30s])
        e_m, r_m = e_all.mean(0), r_all.mean(0)
        print(f"  {name}: T30 (s) per band 250 Hz-4 kHz, mean over {len(e_all)} (position, mic pair), engine / "
              "reference: " + "  ".join(f"{a:.3f}/{b:.3f}" for a, b in zip(e_m, r_m))
              + "  -> err % " + " ".join(f"{100 * (a / b - 1):+.1f}" for a, b in zip(e_m, r_m)))
        print(f"  {name}: per (position, mic pair): |err| max % " + " ".join(
            f"{v:.0f}" for v in np.abs(100 * (e_all / r_all - 1)).max(0)) + "; share within 10 %: "
            + " ".join(f"{v:.0%}" for v in np.mean(np.abs(e_all / r_all - 1) <= 0.1, 0))
            + "; the reference's own spread (max/min - 1) %: "
            + " ".join(f"{100 * (hi / lo - 1):.0f}" for hi, lo in zip(r_all.max(0), r_all.min(0))))
        room_means.append((name, np.abs(100 * (e_m / r_m - 1)).max()))
        tp = pipeline_per_contact(cfg)
        print(f"  {name}: engine build {build_s:.2f} s (once per room, cached); per contact incl. "
              f"convolution: engine {1e3 * te:.1f} ms, pyroomacoustics full ISM {1e3 * np.median(t_ism):.0f} ms "
              f"({np.median(t_ism) / te:.0f}x), hybrid ISM3+RT {1e3 * np.median(t_hyb):.0f} ms "
              f"({np.median(t_hyb) / te:.0f}x)")
        print(f"  {name}: per contact in the session pipeline (batched heads + FFT convolution + share of "
              f"the shared late-tail convolution, 200 contacts in 60 s): {1e3 * tp:.2f} ms -> "
              f"{np.median(t_hyb) / tp:.0f}x the hybrid, {np.median(t_ism) / tp:.0f}x the full ISM")
    s = np.array([r[1:] for r in summary])
    print(f"worst over rooms and positions: early-3 difference energy {s[:, 0].max():.1e}, |T30 error| "
          f"{s[:, 1].max():.1f} % (room means: " + ", ".join(f"{n} {v:.1f} %" for n, v in room_means)
          + f"), |DRR difference| {s[:, 2].max():.2f} dB, |TDOA difference| {s[:, 3].max():.4f} samples")


def pipeline_per_contact(cfg, n=200, duration_s=60.0):
    """Seconds per contact of render_session (noise off, engine already built), fake world."""
    from dataclasses import replace as dc_replace

    from avsim.rng import stream
    from avsim.sensors.acoustics import render_session

    cfg = dc_replace(cfg, audio=dc_replace(cfg.audio, noise_enabled=False))

    class W:
        walkers = [type("Wk", (), {"individual": type("I", (), {"footwear": "hard", "timbre_seed": 1})()})()]

        def __init__(self):
            rng = np.random.default_rng(0)
            r, a = rng.uniform(0.9, 1.6, n), rng.uniform(-np.pi, np.pi, n)
            self.cfg, self.duration_s = cfg, duration_s
            self.steps = {"t_s": np.sort(rng.uniform(0.1, duration_s - 0.5, n)), "walker": np.zeros(n, int),
                          "foot": np.array(["L"] * n), "kind": np.array(["heel", "toe"] * (n // 2)),
                          "pos_m": np.c_[r * np.cos(a), r * np.sin(a), np.full(n, 0.005)],
                          "level_db": np.full(n, 60.0)}

        def footsteps(self):
            return self.steps

    engine_for(room_spec(cfg))
    t0 = time.perf_counter()
    render_session(W(), lambda name: stream(0, "session", 0, name))
    return (time.perf_counter() - t0) / n


def tdoa_table(minutes=1.0, overrides=()):
    import tempfile

    import soundfile as sf

    from avsim.rng import stream
    from avsim.sensors.acoustics import write_audio
    from avsim.sensors.acoustics.render import eng_rt60
    from avsim.world import build_world, draw_individual

    print("\nGCC-PHAT TDOA error on generated sessions (one walker, %.0f s each; onset window from the "
          "labels: 1 ms before the first arrival to max TDOA + 4.5 ms after; band 200 Hz-12 kHz)" % (60 * minutes))
    print(f"SNR: median over contacts and mics of the energy ratio in each contact's level window "
          f"({scene('lab', *overrides).audio.level_window_s * 1e3:.0f} ms from its direct arrival)"
          + (f"; overrides {list(overrides)}" if overrides else ""))
    print("RT60 (T30 1k, s)  SNR dB   all contacts: median us / >100us    heels: median us / >100us")
    for name in TABLE_ROOMS:
        for snr in (30, 20, 10, 0):
            cfg = scene(name, f"audio.snr_db={snr}", *overrides)
            t30 = eng_rt60(engine_for(room_spec(cfg)))["t30_s"][3]
            errs, kinds = [], []
            for person in range(2):
                ind = draw_individual(person, cfg.walkers, stream(11, "person", person, "body"))
                world = build_world(cfg, 11, person, [ind], 60 * minutes)
                steps = world.footsteps()
                with tempfile.TemporaryDirectory() as d:
                    write_audio(world, Path(d), lambda n, p=person: stream(11, "session", p, n))
                    x, fs = sf.read(Path(d) / "audio.wav", dtype="float64", always_2d=True)
                mics = mic_positions(cfg)
                arr = steps["t_s"][:, None] + np.linalg.norm(steps["pos_m"][:, None] - mics[None], axis=-1) / 343.0
                truth = np.stack([arr[:, i] - arr[:, j] for i, j in PAIRS], 1)
                est = gcc_phat_tdoa(x.T, fs, mics, onsets_s=arr.min(1), band_hz=(200, 12000))
                errs.append(np.abs(est - truth) * 1e6)
                kinds.append(np.repeat(steps["kind"][:, None], 6, 1))
            e, k = np.concatenate(errs), np.concatenate(kinds)
            h = e[k == "heel"]
            print(f"{name} ({t30:.2f})      {snr:3d}      {np.median(e):8.1f} / {100 * np.mean(e > 100):4.0f} %"
                  f"              {np.median(h):8.1f} / {100 * np.mean(h > 100):4.0f} %")


def session_timing():
    import tempfile

    from avsim.rng import stream
    from avsim.sensors.acoustics import write_audio
    from avsim.world import build_world, draw_individual

    cfg = load_scene("pedaware-lab").draw(np.random.default_rng(0))
    ind = draw_individual(0, cfg.walkers, stream(1, "person", 0, "body"))
    world = build_world(cfg, 1, 0, [ind], 360.0)
    n = len(world.footsteps()["t_s"])
    engine_for.cache_clear()
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        write_audio(world, Path(d), lambda name: stream(1, "session", 0, name))
        dt = time.perf_counter() - t0
    print(f"\n6-minute one-walker session (pedaware-lab, {n} contacts, 48 kHz, engine built from cold): "
          f"audio {dt:.1f} s")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--rooms", nargs="*", default=list(ROOMS), help="rooms of the fidelity/speed table (none: skip it)")
    ap.add_argument("--table", action="store_true")
    ap.add_argument("--session", action="store_true")
    ap.add_argument("--minutes", type=float, default=1.0)
    ap.add_argument("--set", nargs="*", default=[], help="scene overrides for the table, e.g. audio.level_window_s=0.006")
    args = ap.parse_args()
    if args.rooms:
        fidelity_and_speed(args.rooms)
    if args.session:
        session_timing()
    if args.table:
        tdoa_table(args.minutes, args.set)
