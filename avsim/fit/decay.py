"""The room's reverberation from the recorded footsteps: the walls', floor's and ceiling's materials whose
engine rings as the steps do, and the engine's T30 there.

After a step's peak, 15–25 dB of decay stand above the noise in an octave band, so the decay read from
footsteps is not T30 itself (the engine's rooms differ by up to 6× between their early and late decay:
:mod:`avsim.fit.reverb`). Instead the whole heel-aligned envelope is matched through the engine:

* **Measured** (:func:`step_envelopes`): at each of the array's step peaks with a teacher track, each healthy
  mic's band energy in :data:`FRAME_S` frames (:data:`BANDS_HZ`, 4th-order Butterworth octaves), aligned at
  the frame of its largest 200 Hz – 8 kHz energy within :data:`SEARCH_S` of the peak, averaged over steps and
  mics: the *step envelope*, :data:`SPAN_S` long. With it, where the steps were and the other steps'
  times relative to each (their tails and heads fall into the envelope too).
* **Modelled** (:func:`exact_envelope`): the engine's RIR from those places (the walker's centre on the floor)
  to the mics, convolved with heels and forefoot contacts of the fitted footwear (several individuals' shoes),
  read exactly as the recording was. The recording is then matched over its first :data:`FIT_S` by a
  positive mix, per band, of the steps (:func:`score`): the heels with the neighbouring steps', the forefeet a
  delay later (searched; give or take a few frames), and the noise floor; the misfit is the mean squared
  difference in dB (least squares in dB, by Gauss-Newton from the relative ones).
* **Searched** (:func:`fit_materials`): every wall × floor × ceiling material the config allows, with the
  fitted footwear's steps on each floor surface (a wooden floor's thump rings 2-3x longer than concrete's,
  which in a treated room shapes the envelope as much as the room does), through a fast incoherent
  image-energy model of the same envelope (:func:`image_energy`) that the exact engine model corrects frame by
  frame at the current best (up to :data:`ITERATIONS` engine builds), then scores exactly :data:`RIVALS` more
  of the fast model's best and each floor surface's best. The floor surface the caller prefers (the octave
  profile's) stands unless the steps rule it out (2 standard errors, below); the search is then run again on
  that surface alone. The twin takes the best combination's materials; its T30 is the engine's at the
  reference point. The batched fast scores (:func:`scores`, :func:`nnls3`) make the three surfaces' search
  cost what one did.
* **Uncertain, and said so** when a rival the steps do not rule out rings differently: the step envelope of
  every :data:`GROUPS`-th step gives the misfit's difference to the best a standard error (paired over the
  groups, :func:`misfit_gap`); a rival less than 2 of them worse whose T30 differs by more than
  :data:`T30_AGREE` makes the fit state the rivals and the T30 range they span. Steps on the floor see the
  floor's and the ceiling's absorption nearly as their product, and a hard-floored room's late flutter, which
  sets its T30, lies under the noise. The model's contacts are a crowd's (:data:`MODEL_STEPS` individuals'
  shoes), the recording's one person's, whose shoes can favour another room by far more than the steps'
  scatter: so the :data:`SHOE_ROOMS` best rooms that ring otherwise are heard again with each of
  :data:`SHOE_POOLS` single individuals' shoes (:func:`individual_pools`), chosen and rival alike, and one
  less than 2 standard errors worse with some individual's is a rival too.
* **Said so** when the recording does not tell: fewer than :data:`MIN_BANDS` octaves whose steps stand
  :data:`MIN_RANGE_DB` over the floor (a noisy recording), a best match off by more than
  :data:`MAX_MISFIT_DB2`, or a room with every absorption × 0.7 or × 1.4 matching nearly as well
  (:data:`MIN_SENSITIVITY`: a room much deader than the contacts are long, where their own sound shapes the
  envelope).

Measured on the held-out hall (heels 10–20 dB above the noise): from 8 minutes of one walker, wood walls, a
hard floor and an absorbing ceiling (the hall's own: wood, audience floor, fissured tiles), T30 within 0.5 %
of the hall's at 250 Hz–4 kHz (measured before the floors were searched); from its recovery bag's single
minute, within 3.2 % (broadband 4.6 %). Over the recovery bench's 11 one-minute rooms
(bench/results/fit_recovery_2026-12-25f.md): 25 of 36 T30 rows within tolerance where fitted, and all 11 missed
in rooms the fit said uncertain (the lab's own materials with one walker: the turned lab 41, stress-mic-fault
31, stress-occluded 51); before the single-shoes test, 31's four were not. Five rooms are said undetermined. On
six-minute recordings of one walker in the lab (bench/results/fit_decay_lab_2026-12-25b.md) the floor under the
steps is found in 5 of 6 whichever floor is preferred, T30 is within 15 % in 2 of 6, and 11 of the 12 fits say
uncertain (the exact ones too); one is off by more than 15 % without saying so (3 before the single-shoes test).
In that room the walls take the early decay and the floor–ceiling flutter under the noise carries T30, and the
walker's own shoes, which the model does not know, shape the envelope as much as a change of ceiling.
"""

from __future__ import annotations

import numpy as np

from ..parallel import side_by_side

FRAME_S = 0.005
#: Frames kept before the aligned peak.
PRE_FRAMES = 4
#: The envelope's length after the peak (the steps before it ring into it from this far back).
SPAN_S = 1.2
#: The fit's window: before most next heels (cadence 1.5–2 steps/s).
FIT_S = 0.45
SEARCH_S = 0.1
#: The steps are read in this many interleaved groups too (every GROUPS-th step): the spread of a misfit's
#: difference between two rooms over the groups says whether the steps tell the rooms apart.
GROUPS = 8
BANDS_HZ = (250.0, 500.0, 1000.0, 2000.0, 4000.0)
#: Steps' places (and pairs of shoes) the exact model averages over; the search's engine builds at most.
MODEL_STEPS = 8
ITERATIONS = 3
#: After the first pass, the fast model rescores only its best this many combinations.
SHORTLIST = 60
#: The exact model also scores this many of the fast model's next best: the rivals the steps must rule out.
RIVALS = 4
#: A rival the steps do not rule out (its misfit less than 2 standard errors over the best's, paired over the
#: step groups) whose engine T30 differs by more than this share in a band or broadband makes the fitted T30
#: uncertain (the recovery's tolerance in the bands): the fit says so and how far the rivals ring.
T30_AGREE = 0.15
#: Fewer steps than this (with a track, over every session) leave the reverberation unfitted.
MIN_STEPS = 40
#: A band whose step envelope peaks less than this above its lowest (:func:`decay_range_db`) holds too little
#: decay to tell materials apart; fewer than MIN_BANDS such bands leave the reverberation unfitted.
MIN_RANGE_DB = 10.0
MIN_BANDS = 3
#: ... and so does a best match whose exact misfit, the mean over the bands used, is above this,
MAX_MISFIT_DB2 = 3.0
#: ... or one that the same room with every absorption x 0.7 or x 1.4 (ringing about 1.4x longer or shorter)
#: matches nearly as well: the summed misfit must grow by this share at least (else the steps' own sound, not
#: the room, shapes the envelope, as in rooms much deader than the contacts are long).
MIN_SENSITIVITY = 0.2
#: Gauss-Newton steps that take the mix's relative least squares to least squares in dB (a relative fit
#: would rather undershoot a stretch it cannot follow than overshoot it).
REFINE = 3
#: The model's heel peaks (its direct sound) within this of the RIR's start.
MODEL_PEAK_S = 0.2
#: Single individuals whose shoes a room that rings otherwise is heard with (:func:`fit_materials`), and at
#: most this many such rooms, the best first.
SHOE_POOLS = 4
SHOE_ROOMS = 4
#: The forefoot's delay after the heel, searched in frames.
TOE_FRAMES = range(12, 40, 2)
#: ... give or take a few frames (weights over 0 … 4 frames later: the delay then means the middle one)
TOE_SPREAD = np.array([1.0, 2.0, 3.0, 2.0, 1.0]) / 9


def _frames() -> tuple[int, int]:
    """(frames in the envelope, frames after the aligned one)."""
    n_after = int(round(SPAN_S / FRAME_S))
    return PRE_FRAMES + n_after, n_after


def filters(fs: int) -> tuple:
    """(the 200 Hz – 8 kHz alignment band, {band Hz: its octave}) as second-order sections."""
    from scipy.signal import butter

    top = min(8000.0, 0.45 * fs)
    wide = butter(4, [200.0, top], btype="bandpass", fs=fs, output="sos")
    return wide, {b: butter(4, [b / 2 ** 0.5, min(b * 2 ** 0.5, 0.45 * fs)], btype="bandpass", fs=fs, output="sos")
                  for b in BANDS_HZ}


def _framed(y: np.ndarray, n: int) -> np.ndarray:
    """Mean square over consecutive ``n``-sample frames of the last axis (the last partial frame dropped)."""
    k = y.shape[-1] // n
    return (y[..., : k * n].astype(np.float64) ** 2).reshape(*y.shape[:-1], k, n).mean(-1)


def _aligned(e: np.ndarray, f0: int) -> np.ndarray:
    """The envelope's frames around ``f0`` (:data:`PRE_FRAMES` before), zero beyond ``e``."""
    ne, _ = _frames()
    out = np.zeros(ne)
    a = f0 - PRE_FRAMES
    part = e[max(a, 0): a + ne]
    out[max(-a, 0): max(-a, 0) + len(part)] = part
    return out


def step_envelopes(x: np.ndarray, fs: int, steps_t: np.ndarray, steps_xy: np.ndarray, healthy) -> dict:
    """{"envelope": {band: (frames,)} the mean step envelope, "groups": {band: (GROUPS, frames)} the same of
    every GROUPS-th step (with "group_pairs": each group's steps × mics), "pairs": steps × mics
    averaged, "positions_xy": (n, 2) the steps' places, "shifts": (2 n_after + 1,) the other steps per step at
    each frame offset, "steps"} for one session: ``x`` (samples, mics) float, the array's step peaks
    ``steps_t`` with the track's ``steps_xy`` (NaN: unknown, skipped), ``healthy`` the mics to read."""
    from scipy.signal import sosfilt

    ne, n_after = _frames()
    n = int(round(FRAME_S * fs))
    wide, bands = filters(fs)
    steps_t, steps_xy = np.asarray(steps_t, float), np.asarray(steps_xy, float)
    k_total = len(x) // n
    keep = [i for i, (t, p) in enumerate(zip(steps_t, steps_xy))
            if np.all(np.isfinite(p)) and (t - SEARCH_S) / FRAME_S >= PRE_FRAMES
            and (t + SEARCH_S) / FRAME_S + n_after < k_total]

    def mic(m: int) -> dict:
        """{band: (GROUPS, frames)} mic ``m``'s step envelopes summed per group."""
        xm = np.asarray(x[:, m], np.float64)
        bb = _framed(sosfilt(wide, xm), n)
        peaks = []
        for i in keep:
            a = int((steps_t[i] - SEARCH_S) / FRAME_S)
            peaks.append(a + int(np.argmax(bb[a: int((steps_t[i] + SEARCH_S) / FRAME_S)])))
        out = {b: np.zeros((GROUPS, ne)) for b in BANDS_HZ}
        for b, sos in bands.items():
            e = _framed(sosfilt(sos, xm), n)
            for j, f0 in enumerate(peaks):
                out[b][j % GROUPS] += _aligned(e, f0)
        return out

    acc = {b: np.zeros((GROUPS, ne)) for b in BANDS_HZ}
    for part in side_by_side(mic, healthy):  # summed in the mics' order, whatever the threads
        for b in BANDS_HZ:
            acc[b] += part[b]
    pairs = len(keep) * len(healthy)
    shifts = np.zeros(2 * n_after + 1)
    for i in keep:
        d = np.round((steps_t - steps_t[i]) / FRAME_S).astype(int)
        d = d[(np.abs(d) <= n_after) & (np.arange(len(steps_t)) != i)]
        np.add.at(shifts, d + n_after, 1.0)
    group_pairs = np.array([len(keep[g::GROUPS]) for g in range(GROUPS)]) * len(healthy)
    return {"envelope": {b: (v.sum(0) / max(pairs, 1)).tolist() for b, v in acc.items()},
            "groups": {b: (v / np.maximum(group_pairs, 1)[:, None]).tolist() for b, v in acc.items()},
            "group_pairs": group_pairs.tolist(), "pairs": pairs,
            "positions_xy": steps_xy[keep].tolist(), "shifts": (shifts / max(len(keep), 1)).tolist(),
            "steps": len(keep)}


def pooled(parts: list[dict]) -> dict | None:
    """The sessions' :func:`step_envelopes` as one: envelopes, groups and shifts weighted by their pairs and
    steps, every place kept. None when no session has a step."""
    parts = [p for p in parts if p and p["steps"]]
    if not parts:
        return None
    pairs = sum(p["pairs"] for p in parts)
    steps = sum(p["steps"] for p in parts)
    group_pairs = np.sum([p["group_pairs"] for p in parts], 0)
    return {"envelope": {b: sum(np.asarray(p["envelope"][b]) * p["pairs"] for p in parts) / pairs for b in BANDS_HZ},
            "groups": {b: sum(np.asarray(p["groups"][b]) * np.asarray(p["group_pairs"])[:, None] for p in parts)
                       / np.maximum(group_pairs, 1)[:, None] for b in BANDS_HZ},
            "shifts": sum(np.asarray(p["shifts"]) * p["steps"] for p in parts) / steps,
            "positions_xy": np.concatenate([np.asarray(p["positions_xy"], float) for p in parts]),
            "pairs": pairs, "steps": steps}


def step_sounds(footwear: str, floor: str, fs: int, n: int = MODEL_STEPS) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` dry (heel strike, forefoot contact) pairs of the footwear on the floor, each another individual's
    shoes (the simulator's timbre spread): the model's sources; their level does not matter."""
    from avsim.rng import fixed
    from avsim.sensors.acoustics.footsteps import individual_preset, load_preset

    rng = fixed("fit.decay.steps")
    base = load_preset(footwear, floor)
    return [_contact_pair(individual_preset(base, int(rng.integers(2**31))), fs, rng) for _ in range(n)]


def individual_pools(footwear, floor: str, fs: int, pools: int = SHOE_POOLS,
                     n: int = MODEL_STEPS) -> list[list[tuple[np.ndarray, np.ndarray]]]:
    """``pools`` lists of ``n`` dry (heel, forefoot) pairs, each list one individual's shoes (the footwear in
    turn, on the floor): the steps as one walker, not a crowd, makes them (:func:`step_sounds`). The same
    individuals on every floor."""
    from avsim.rng import fixed
    from avsim.sensors.acoustics.footsteps import individual_preset, load_preset

    rng = fixed("fit.decay.individuals")
    wear = list(footwear)
    out = []
    for p in range(pools):
        shoes = individual_preset(load_preset(wear[p % len(wear)], floor), int(rng.integers(2**31)))
        out.append([_contact_pair(shoes, fs, rng) for _ in range(n)])
    return out


def _contact_pair(shoes, fs: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """One dry (heel strike, forefoot contact) of ``shoes`` (a footstep preset); the level does not matter."""
    from avsim.sensors.acoustics.footsteps import synth_contact

    return synth_contact(shoes, "heel", 60.0, fs, rng), synth_contact(shoes, "toe", 60.0, fs, rng)


def place_rirs(eng, positions_xy: np.ndarray, mics_m: np.ndarray) -> list[np.ndarray]:
    """The engine ``eng``'s RIR (mics, samples) from each place (on the floor, at the engine's source height) to
    the mics, each place another tail realisation."""
    mics = np.asarray(mics_m, float)
    return [eng.rir([px, py, float(eng.spec.source_height_m)], mics, realization=j, symmetry=j)
            for j, (px, py) in enumerate(positions_xy)]


def rir_envelope(rirs: list[np.ndarray], fs: int, sounds: list[tuple[np.ndarray, np.ndarray]]) -> dict:
    """{band: ((frames,) heel, (frames,) forefoot)}: the step envelopes of RIRs (:func:`place_rirs`), each
    convolved with one of the ``sounds``' heel and its forefoot, read as :func:`step_envelopes` reads a
    recording — both at the heel's peak frame (each place another pair of shoes), which the direct sound puts
    within :data:`MODEL_PEAK_S`: what rings later is not read."""
    from scipy.signal import fftconvolve, sosfilt

    n = int(round(FRAME_S * fs))
    wide, bands = filters(fs)
    ne = _frames()[0]
    keep = (int(MODEL_PEAK_S / FRAME_S) + ne) * n  # the samples the envelopes read (the filters are causal)
    acc = {b: np.zeros((2, ne)) for b in BANDS_HZ}
    for j, h in enumerate(rirs):
        heel, toe = sounds[j % len(sounds)]
        h = h[:, :keep]
        y = np.stack([fftconvolve(h, s[None], axes=1)[:, :keep] for s in (heel, toe)])  # (2, mics, samples)
        f0 = np.argmax(_framed(sosfilt(wide, y[0], axis=-1), n), axis=-1)
        for b, sos in bands.items():
            e = _framed(sosfilt(sos, y, axis=-1), n)
            for m, f in enumerate(f0):
                acc[b][0] += _aligned(e[0, m], int(f))
                acc[b][1] += _aligned(e[1, m], int(f))
    return {b: v / (len(rirs) * rirs[0].shape[0]) for b, v in acc.items()}


def exact_envelope(eng, sounds: list[tuple[np.ndarray, np.ndarray]], positions_xy: np.ndarray,
                   mics_m: np.ndarray) -> dict:
    """{band: ((frames,) heel, (frames,) forefoot)} the engine ``eng``'s step envelopes from each place to each
    mic (:func:`place_rirs`, :func:`rir_envelope`)."""
    return rir_envelope(place_rirs(eng, positions_xy, mics_m), eng.fs, sounds)


def hit_bins(size_m, c: float) -> tuple[int, int]:
    """(wall, ceiling) reflection counts an image arriving within :data:`SPAN_S` can have, plus a margin."""
    reach = c * SPAN_S + float(np.linalg.norm(size_m))
    return (int(reach / size_m[0] + reach / size_m[1]) + 6, int(reach / (2 * size_m[2])) + 3)


def image_energy(size_m, origin_m, c: float, sources_m: np.ndarray, mics_m: np.ndarray) -> np.ndarray:
    """(frames after the direct sound, wall hits, ceiling hits, floor hits - ceiling hits + 1) float32: the
    summed 1 / d² of the shoebox's image sources per frame of their delay after the direct sound, mean over the
    source-mic pairs (``sources_m``, ``mics_m``: (n, 3) world, row by row) — the incoherent ray limit of the
    engine's energy; :func:`hit_bins` wall and ceiling hits. An image meets the floor as often as the ceiling,
    or once more or less, hence the last axis of three."""
    from avsim.sensors.acoustics.engine import axis_images

    _, n_after = _frames()
    size, origin = np.asarray(size_m, float), np.asarray(origin_m, float)
    max_wall, max_flat = hit_bins(size, c)
    out = np.zeros(n_after * max_wall * max_flat * 3)
    sources, mics = np.atleast_2d(np.asarray(sources_m, float)), np.atleast_2d(np.asarray(mics_m, float))
    for src, mic in zip(sources - origin, mics - origin):
        d0 = float(np.linalg.norm(src - mic))
        reach = d0 + c * SPAN_S
        (X, x0, x1), (Y, y0, y1), (Z, z0, z1) = (axis_images(src[a], mic[a], size[a], reach) for a in range(3))
        yz2 = Y[:, None] ** 2 + Z[None, :] ** 2
        flat_yz = (z1 * 3 + z0 - z1 + 1)[None, :]  # ceiling hits and the floor's extra, flattened
        idx_parts: list = []
        w_parts: list = []
        held = 0
        for i in np.flatnonzero(np.abs(X) <= reach):  # one plane of images at a time: bounded memory
            d2 = X[i] ** 2 + yz2
            frame = np.floor(((np.sqrt(d2) - d0) / c + FRAME_S / 2) / FRAME_S).astype(np.int64)
            ok = (frame >= 0) & (frame < n_after)
            walls = x0[i] + x1[i] + (y0 + y1)[:, None]
            idx_parts.append(((frame * max_wall + walls) * (max_flat * 3) + flat_yz)[ok])
            w_parts.append(1.0 / d2[ok])
            held += len(w_parts[-1])
            if held > 1 << 24 or i == len(X) - 1:
                out += np.bincount(np.concatenate(idx_parts), weights=np.concatenate(w_parts), minlength=out.size)
                idx_parts, w_parts, held = [], [], 0
        if idx_parts:
            out += np.bincount(np.concatenate(idx_parts), weights=np.concatenate(w_parts), minlength=out.size)
    return (out / max(len(sources), 1)).astype(np.float32).reshape(n_after, max_wall, max_flat, 3)


def nnls3(m: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Non-negative least squares for a batch of three-column systems: ``m`` (..., n, 3), ``t`` (..., n) ->
    ``w`` (..., 3) >= 0 minimising |m w - t|. The constrained optimum is the unconstrained one on its own
    support, so it is the best of the subsets' unconstrained fits that come out non-negative (normal
    equations on unit-norm columns; a subset whose columns are dependent is left to its smaller ones)."""
    mt = np.swapaxes(m, -1, -2)
    g = mt @ m
    c = (mt @ t[..., None])[..., 0]
    norm = np.sqrt(np.diagonal(g, axis1=-2, axis2=-1))
    norm = np.where(norm > 0, norm, 1.0)
    g = g / (norm[..., :, None] * norm[..., None, :])
    c = c / norm
    tt = np.sum(t * t, axis=-1)
    best_r = tt  # w = 0
    best_w = np.zeros(c.shape)
    for det, w in _subset_solutions(g, c):
        ok = det > 1e-12
        r = tt - np.sum(w * c, axis=-1)  # the residual at a least-squares solution
        better = ok & np.all(w >= 0, axis=-1) & (r < best_r)
        best_r = np.where(better, r, best_r)
        best_w = np.where(better[..., None], w, best_w)
    return best_w / norm


def _subset_solutions(g: np.ndarray, c: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """[(determinant, (..., 3) solution, zero off the subset)] of the normal equations ``g`` w = ``c`` (``g``
    (..., 3, 3) with a unit diagonal) on each column subset, in closed form (the adjugate: for a batch of 3 x 3
    systems 2.4x sooner than LAPACK's batched solve)."""
    a, b, e = g[..., 0, 1], g[..., 0, 2], g[..., 1, 2]
    det = 1 + 2 * a * b * e - a * a - b * b - e * e
    adj = np.stack([np.stack(row, -1) for row in ((1 - e * e, b * e - a, a * e - b), (b * e - a, 1 - b * b, a * b - e),
                                                   (a * e - b, a * b - e, 1 - a * a))], -2)
    out = [(det, (adj @ c[..., None])[..., 0] / np.where(det > 1e-12, det, 1.0)[..., None])]
    for i, j in ((0, 1), (0, 2), (1, 2)):
        gij = g[..., i, j]
        d2 = 1 - gij * gij
        w = np.zeros(c.shape)
        safe = np.where(d2 > 1e-12, d2, 1.0)
        w[..., i], w[..., j] = (c[..., i] - gij * c[..., j]) / safe, (c[..., j] - gij * c[..., i]) / safe
        out.append((d2, w))
    for i in range(3):
        w = np.zeros(c.shape)
        w[..., i] = c[..., i]
        out.append((np.ones(c.shape[:-1]), w))
    return out


def scores(models: np.ndarray, envelope: np.ndarray, shifts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`score` of many models at once: ``models`` (k, 2, frames) against one ``envelope`` (frames,) or
    one each (k, frames) -> ((k,) misfit, inf where no mix fits; (k,) forefoot delay in frames; (k, 3) weights)."""
    from scipy.signal import fftconvolve

    ne, n_after = _frames()
    models = np.asarray(models, float).reshape(-1, 2, ne)
    # shifts[k]: a step k - n_after frames later, per step, give or take (the peaks' own timing)
    others = np.convolve(shifts, TOE_SPREAD)[2: 2 + len(shifts)]
    with_others = models + np.maximum(fftconvolve(others[None, None], models, axes=2)[..., n_after: n_after + ne], 0)
    heels, toes = with_others[:, 0], with_others[:, 1]
    spread = sum(w * np.pad(toes, ((0, 0), (j, 0)))[:, :ne] for j, w in enumerate(TOE_SPREAD))  # the delay varies
    sel = slice(PRE_FRAMES, PRE_FRAMES + int(round(FIT_S / FRAME_S)) + 1)
    e = np.broadcast_to(np.maximum(np.asarray(envelope, float)[..., sel], 1e-30), (len(models), sel.stop - sel.start))
    e = e[:, None, :]  # (k, 1, rows): the same for every delay
    delays = np.asarray(TOE_FRAMES)
    later = np.stack([np.pad(spread, ((0, 0), (d, 0)))[:, :ne] for d in delays], 1)[..., sel]
    a = np.stack([np.broadcast_to(heels[:, None, sel], later.shape), later, np.ones(later.shape)], -1)
    w = nnls3(a / e[..., None], np.ones(a.shape[:-1]))
    fit = (a @ w[..., None])[..., 0]
    ok = np.all(fit > 0, axis=-1)
    for _ in range(REFINE):  # towards the least squares in dB: linearised about the last fit
        safe = np.where(ok[..., None], fit, 1.0)
        w = np.where(ok[..., None], nnls3(a / safe[..., None], 1 + np.log(e / safe)), w)
        fit = (a @ w[..., None])[..., 0]
        ok &= np.all(fit > 0, axis=-1)
    err = np.where(ok, np.mean((10 * np.log10(np.where(ok[..., None], fit, 1.0) / e)) ** 2, axis=-1), np.inf)
    pick = np.argmin(err, axis=1)
    rows = np.arange(len(models))
    return err[rows, pick], delays[pick], w[rows, pick]


def score(model: np.ndarray, envelope: np.ndarray, shifts: np.ndarray) -> tuple[float, dict]:
    """(mean squared dB misfit over the first :data:`FIT_S`, {"toe_frames", "weights"}): the recording's
    step ``envelope`` against the non-negative mix of the ``model``'s heel and forefoot envelopes (2, frames),
    each step's forefoot a delay after its heel (searched over :data:`TOE_FRAMES`), the neighbouring steps
    (``shifts``) likewise, and a constant noise floor."""
    err, toe, w = scores(np.asarray(model, float)[None], envelope, shifts)
    if not np.isfinite(err[0]):
        return float("inf"), {}
    return float(err[0]), {"toe_frames": int(toe[0]), "weights": w[0].tolist()}


def decay_range_db(envelope) -> float:
    """How far the step envelope's peak stands above its lowest (15 ms means) within the fit window: at most
    the steps' height above the noise."""
    e = np.asarray(envelope, float)[: PRE_FRAMES + int(round(FIT_S / FRAME_S)) + 1]
    low = float(np.convolve(e, np.ones(3) / 3, mode="valid").min())
    return float(10 * np.log10(e.max() / low)) if low > 0 else float("inf")


def material_bands(name: str, eng) -> np.ndarray:
    """A pyroomacoustics material's energy absorption at :data:`BANDS_HZ` (the engine's octave bank)."""
    from avsim.sensors.acoustics.engine import band_absorption

    centres = list(eng.centers_hz)
    return band_absorption(name, eng.bank)[[centres.index(b) for b in BANDS_HZ]]


def _kernels(sounds: list[tuple[np.ndarray, np.ndarray]], bands: dict, n: int, fs: int) -> dict:
    """{band: (2, 20)}: the heels' and the forefeet's mean band energy in the 20 frames from the heel's peak,
    relative to it (the fast model's sources)."""
    from scipy.signal import sosfilt

    out = {}
    for b, sos in bands.items():
        e = np.mean([[_framed(sosfilt(sos, np.concatenate([x, np.zeros(fs // 5)])), n)[:60] for x in pair]
                     for pair in sounds], 0)
        k = int(np.argmax(e[0]))
        out[b] = e[:, k: k + 20] / e[0, k]
    return out


def fit_materials(meas: dict, cfg, mics_m: np.ndarray, sounds: dict[str, list[tuple[np.ndarray, np.ndarray]]],
                  footwear, prefer: str | None = None) -> dict:
    """{"materials": (wall, floor, ceiling), "floor_surface": the ``sounds`` key whose steps ring so, "bands_hz":
    the bands matched, "range_db": each band's :func:`decay_range_db`, "score_db2": the exact model's misfit per
    band matched, "by_floor": each key's best exact misfit (mean over the bands), "t30_s" and "broadband_t30_s":
    the engine's T30 with them, "runners_up": the next (materials, key, fast misfit), "rivals": those the steps
    do not rule out (:func:`misfit_gap`) with their T30 ("individual": the :func:`individual_pools` pool whose
    shoes make it fit, or None: the crowd's), "t30_span_s" the T30 range of the chosen and its
    rivals, "t30_uncertain" whether a rival's T30 is off by more than :data:`T30_AGREE`, "builds",
    "sensitivity"}: the materials (those ``room`` config allows) and the steps' sounds ({floor surface: dry
    (heel, forefoot) pairs}) whose engine's step envelope in ``cfg``'s room matches the pooled measurement
    ``meas`` (:func:`pooled`) in the bands whose decay stands at least :data:`MIN_RANGE_DB` above the floor;
    ``footwear``: the walkers' (the single individuals' shoes are of it).
    {"materials": None, "why", "range_db"} when fewer than :data:`MIN_BANDS` do, or the best match misfits by
    more than :data:`MAX_MISFIT_DB2`; with "early_match" (the best match's materials) too where some band stands high enough or that room with every absorption x 0.7 or x 1.4 matches nearly as well
    (its early decay is the recording's; its T30 does not follow)."""
    from avsim.config.room import CEILING_MATERIALS, FLOOR_MATERIALS, WALL_MATERIALS
    from avsim.dataset import spread_over
    from avsim.sensors.acoustics.engine import engine_for
    from avsim.sensors.acoustics.render import eng_rt60
    from avsim.sensors.acoustics.room import room_spec

    ranges = {b: round(decay_range_db(meas["envelope"][b]), 1) for b in BANDS_HZ}
    use = [b for b in BANDS_HZ if ranges[b] >= MIN_RANGE_DB]
    few = None
    if len(use) < MIN_BANDS:
        few = {"materials": None, "range_db": ranges,
               "why": f"the steps' decay stands {MIN_RANGE_DB:g} dB above the noise in {len(use)} octave band(s), "
                      f"at least {MIN_BANDS} needed"}
        if not use:
            return few
    base = engine_for(room_spec(cfg, late_tail=False))  # the room, its bands and air only: no tail to build
    places = meas["positions_xy"][spread_over(np.arange(len(meas["positions_xy"])), MODEL_STEPS)]
    srcs = np.column_stack([places, np.full(len(places), float(base.spec.source_height_m))])
    h = image_energy(base.size, base.origin, base.c, srcs, np.asarray(mics_m, float)[np.arange(len(places)) % len(mics_m)])
    ne, n_after = _frames()
    centres = list(base.centers_hz)
    air = np.exp(-base.air[[centres.index(b) for b in BANDS_HZ]][:, None] * base.c
                 * np.arange(n_after)[None] * FRAME_S)
    _, bands = filters(base.fs)
    alpha = {m: material_bands(m, base) for m in set(WALL_MATERIALS + FLOOR_MATERIALS + CEILING_MATERIALS)}
    hits_w, hits_c = np.arange(h.shape[1]), np.arange(h.shape[2])
    hits_f = np.maximum(hits_c[:, None] + np.arange(3)[None] - 1, 0)  # (ceiling hits, extra): floor hits
    rooms: list[tuple[str, str, str]] = []
    bands_energy = []  # each combination's band energy after the direct sound (incoherent image limit)
    for w in WALL_MATERIALS:
        g = np.einsum("twce,bw->btce", h, (1 - alpha[w])[:, None] ** hits_w[None])
        for f in FLOOR_MATERIALS:
            g2 = np.einsum("btce,bce->btc", g, (1 - alpha[f])[:, None, None] ** hits_f[None])
            for c in CEILING_MATERIALS:
                rooms.append((w, f, c))
                bands_energy.append(np.einsum("btc,bc->bt", g2, (1 - alpha[c])[:, None] ** hits_c[None]) * air)
    energy = np.asarray(bands_energy)  # (rooms, bands, frames after)
    index = {room: i for i, room in enumerate(rooms)}
    fast = {}  # {floor: (rooms, bands, 2, frames)}: the energy through the sounds' kernels
    for fl, snd in sounds.items():
        kernels = _kernels(snd, bands, int(round(FRAME_S * base.fs)), base.fs)
        fast[fl] = np.zeros((len(rooms), len(BANDS_HZ), 2, ne))
        for j, b in enumerate(BANDS_HZ):
            for q, kern in enumerate(kernels[b]):
                fast[fl][:, j, q, PRE_FRAMES:] = sum(v * np.pad(energy[:, j], ((0, 0), (t, 0)))[:, :n_after]
                                                     for t, v in enumerate(kern))
    env, shifts = meas["envelope"], np.asarray(meas["shifts"], float)
    band_at = {b: j for j, b in enumerate(BANDS_HZ)}
    built: dict = {}  # materials -> (engine, its RIRs at the places)
    tried: dict = {}  # (materials, floor) -> {"model", "score"}

    def build(room: tuple) -> tuple:
        eng = engine_for(room_spec(cfg, materials=(room[0],) * 4 + (room[1], room[2])))
        return eng, place_rirs(eng, places, mics_m)

    def hear(k: tuple) -> dict:
        model = rir_envelope(built[k[0]][1], base.fs, sounds[k[1]])
        return {"model": model, "score": {b: score(model[b], env[b], shifts)[0] for b in use}}

    def exact(keys: list) -> None:
        """The exact model at ``keys`` ((materials, floor) not heard yet), the engines side by side."""
        keys = [k for k in dict.fromkeys(keys) if k not in tried]
        new = list(dict.fromkeys(k[0] for k in keys if k[0] not in built))
        built.update(zip(new, side_by_side(build, new)))
        tried.update(zip(keys, side_by_side(hear, keys)))

    def fast_totals(short: dict) -> dict:
        total = {}
        for fl, idx in short.items():
            t = np.sum([scores(fast[fl][idx, band_at[b]] * correction[b], env[b], shifts)[0] for b in use], 0)
            total.update({(rooms[i], fl): float(v) for i, v in zip(idx, t)})
        return total

    correction = {b: np.ones(ne) for b in BANDS_HZ}

    def search(floors) -> dict:
        """The fast model's passes over ``floors``' combinations, the exact model at each pass's best (which
        corrects the fast one) and at the next :data:`RIVALS` (and each floor's best the exact model has not
        heard yet): the last pass's fast misfits."""
        nonlocal correction
        short = {fl: np.arange(len(rooms)) for fl in floors}
        for _ in range(ITERATIONS):
            total = fast_totals(short)
            ranked = sorted(total, key=lambda k: total[k])
            short = {fl: np.array([index[k[0]] for k in ranked if k[1] == fl][:SHORTLIST]) for fl in floors}
            best = ranked[0]  # the rest stay far off under a correction this smooth
            if best in tried:
                break
            exact([best])
            j, r = index[best[0]], fast[best[1]]
            correction = {b: np.divide(tried[best]["model"][b], r[j, band_at[b]], out=np.ones((2, ne)),
                                       where=r[j, band_at[b]] > 0) for b in BANDS_HZ}
        untried = [k for k in ranked if k not in tried]
        unheard = [fl for fl in floors if not any(t[1] == fl for t in tried)]
        exact(untried[:RIVALS] + [next(k for k in untried if k[1] == fl) for fl in unheard])
        return total

    def summed(k) -> float:
        return sum(tried[k]["score"].values())

    def best_on(fl):
        return min((k for k in tried if k[1] == fl), key=summed)

    search(list(sounds))  # every floor's steps; then the floor they point to (or the one preferred), alone
    joint = min(tried, key=summed)
    floor_gaps = {fl: misfit_gap(tried[best_on(fl)]["model"], tried[joint]["model"], meas, use, shifts)
                  for fl in sounds if fl != joint[1]}
    floor = prefer if prefer in floor_gaps and floor_gaps[prefer][0] < 2 * floor_gaps[prefer][1] else joint[1]
    total = search([floor])
    ranked = sorted(total, key=lambda k: total[k])
    chosen = best_on(floor)
    if few is not None:  # too few bands for the T30, enough for the early decay a level calibration rings with
        return {**few, "early_match": chosen[0]}
    misfit = float(np.mean(list(tried[chosen]["score"].values())))
    if misfit > MAX_MISFIT_DB2:
        return {"materials": None, "range_db": ranges,
                "why": f"the engine's steps with the best materials ({' / '.join(chosen[0])}, steps on "
                       f"{chosen[1]}) misfit the recorded ones by {misfit:.1f} dB² (at most {MAX_MISFIT_DB2:g})"}
    eng = built[chosen[0]][0]
    own = summed(chosen)

    def grown(factor: float) -> float:
        tables = tuple(tuple(zip(map(float, eng.centers_hz), np.clip(a * factor, 0.0, 0.99).tolist()))
                       for a in eng.absorption)
        other = exact_envelope(engine_for(room_spec(cfg, materials=tables)), sounds[chosen[1]], places, mics_m)
        return sum(score(other[b], env[b], shifts)[0] for b in use) / own - 1

    growth = dict(zip((0.7, 1.4), side_by_side(grown, (0.7, 1.4))))
    if min(growth.values()) < MIN_SENSITIVITY:
        return {"materials": None, "range_db": ranges, "early_match": chosen[0],
                "why": f"the same room with its absorption x 0.7 or x 1.4 matches the steps nearly as well as "
                       f"{' / '.join(chosen[0])} (misfit {growth[0.7]:+.0%}, {growth[1.4]:+.0%}; at least "
                       f"+{MIN_SENSITIVITY:.0%}): the steps' own sound, not the room, shapes their decay"}
    gaps = {k: misfit_gap(tried[k]["model"], tried[chosen]["model"], meas, use, shifts) for k in tried if k != chosen}
    rivals = [k for k, (g, se) in gaps.items() if g < 2 * se]  # the steps do not rule these out
    rts = {room: eng_rt60(built[room][0]) for room in dict.fromkeys(k[0] for k in tried)}
    # The model's contacts are a crowd's, the recording's one person's, whose shoes can favour a room by more
    # than the steps' scatter: a room that rings otherwise is not ruled out either where, both heard with one
    # individual's shoes (on a room's own floor surface), it is less than 2 standard errors worse than the chosen.
    rings_otherwise = [k for k in gaps if t30_disagreement(rts[k[0]], rts[chosen[0]], use) > T30_AGREE]
    others = sorted((k for k in rings_otherwise if k not in rivals), key=summed)[:SHOE_ROOMS]
    pools = {fl: individual_pools(footwear, fl, base.fs) for fl in dict.fromkeys(k[1] for k in [chosen, *others])}
    by_shoes: dict = {}
    for p in range(SHOE_POOLS if others else 0):
        heard = side_by_side(lambda k, p=p: rir_envelope(built[k[0]][1], base.fs, pools[k[1]][p]), [chosen, *others])
        for k, model in zip(others, heard[1:]):
            g, se = misfit_gap(model, heard[0], meas, use, shifts)
            if g < 2 * se:
                by_shoes[k] = p
                gaps[k] = (g, se)
        others = [k for k in others if k not in by_shoes]
        if not others:
            break
    rivals += list(by_shoes)
    kept = list(dict.fromkeys(k[0] for k in [chosen, *rivals]))
    t30 = {room: dict(zip(rts[room]["bands_hz"], rts[room]["t30_s"])) for room in kept}
    room = chosen[0]
    return {"materials": room, "floor_surface": chosen[1], "bands_hz": use, "range_db": ranges,
            "score_db2": {b: round(v, 3) for b, v in tried[chosen]["score"].items()},
            "by_floor": {fl: round(float(np.mean(list(tried[best_on(fl)]["score"].values()))), 3)
                         for fl in sounds if any(k[1] == fl for k in tried)},
            "floor_gaps_db2": {fl: [round(v, 3) for v in g] for fl, g in floor_gaps.items()},
            "t30_s": {b: round(float(t30[room][b]), 3) for b in use},
            "broadband_t30_s": round(float(rts[room]["broadband_t30_s"]), 3),
            "runners_up": [(k[0], k[1], round(total[k], 3)) for k in ranked[:4] if k != chosen][:3],
            "builds": len(built) + 2,
            "rivals": [{"materials": k[0], "floor_surface": k[1], "misfit_gap_db2": [round(v, 3) for v in gaps[k]],
                        "individual": by_shoes.get(k),
                        "t30_s": {b: round(float(t30[k[0]][b]), 3) for b in use},
                        "broadband_t30_s": round(float(rts[k[0]]["broadband_t30_s"]), 3)} for k in rivals],
            "t30_span_s": {b: [round(min(float(t30[k][b]) for k in kept), 3), round(max(float(t30[k][b]) for k in kept), 3)]
                           for b in use},
            "t30_uncertain": any(k in rings_otherwise for k in rivals),
            "sensitivity": {f: round(g, 3) for f, g in growth.items()}}


def misfit_gap(model: dict, best: dict, meas: dict, use: list, shifts: np.ndarray) -> tuple[float, float]:
    """(mean, standard error) over the step groups of ``model``'s summed misfit less ``best``'s, both scored
    against each group's envelope (:func:`pooled`'s "groups"): paired, so the steps' own scatter cancels."""
    groups = [g for g in range(GROUPS) if all(np.any(np.asarray(meas["groups"][b][g]) > 0) for b in use)]
    if len(groups) < 2:
        return 0.0, float("inf")
    gaps = np.zeros(len(groups))
    for b in use:
        envs = np.asarray(meas["groups"][b], float)[groups]
        pair = np.concatenate([np.repeat(np.asarray(m[b], float)[None], len(groups), 0) for m in (model, best)])
        err = scores(pair, np.concatenate([envs, envs]), shifts)[0]
        gaps += err[: len(groups)] - err[len(groups):]
    return float(np.mean(gaps)), float(np.std(gaps, ddof=1) / np.sqrt(len(gaps)))


def t30_disagreement(rt: dict, ref: dict, use: list) -> float:
    """The largest share by which the engine T30s ``rt`` differ from ``ref`` (:func:`eng_rt60`'s) in the bands
    ``use`` and broadband."""
    a, b = dict(zip(rt["bands_hz"], rt["t30_s"])), dict(zip(ref["bands_hz"], ref["t30_s"]))
    pairs = [(a[f], b[f]) for f in use] + [(rt["broadband_t30_s"], ref["broadband_t30_s"])]
    return max(abs(x / y - 1) for x, y in pairs)
