"""TDOA ground truth in memory, for the unit tests of someone else's estimator.

    from avsim.features import gcc_phat_tdoa
    from avsim.testing import assert_tdoa_close, footstep_clip

    clip = footstep_clip(seconds=5, seed=1, snr_db=20)
    est = gcc_phat_tdoa(clip.signals, clip.fs_hz, clip.mic_positions_m, onsets_s=clip.onsets_s)
    assert_tdoa_close(est, clip, tol_samples=1.0, min_fraction=0.9)

Two kinds of :class:`Clip`, both rendered by the engine and the mix ``avsim generate`` uses, no files:

* :func:`footstep_clip` — people walking: session 0 of ``avsim generate --people N --concurrent N
  --minutes seconds/60 --seed S``. Its ``int16`` equals that session's ``audio.wav`` sample for sample
  and its events hold that session's ``footsteps.csv`` columns.
* :func:`source_clip` — a controlled source: an impulse, a noise burst, a chirp, a footstep preset or
  your own signal, emitted at given times from a point or along a path, anechoic or in the scene's room
  (or one of a given RT60), with or without the scene's ambient noise.

The truth is what the signals hold. A sound emitted at ``t`` from ``p`` reaches mic ``m`` along the
direct path at ``t + |p - m_true| / c + clock_m``: ``m_true`` is the mic's *true* position (nominal + the
drawn ``mics.position_sd_m`` error) and ``clock_m`` its drawn clock offset, both in
``clip.meta["mic_errors"]``. :attr:`Clip.arrival_s`, :attr:`Clip.tdoa_s` and :attr:`Clip.onsets_s` come
from those; ``footsteps.csv``'s ``t_arrival_mic*`` (also in ``clip.events``) use the nominal positions a
calibration gives, and differ from them by up to ~|error| / c (2 mm ≈ 0.3 samples at 48 kHz). Set
``mics__position_sd_m=0`` for a perfectly known array.

TDOA of pair (i, j) is ``t_i - t_j`` (positive when the sound reaches mic i later), pairs ``i < j`` in
the order of :func:`avsim.features.mic_pairs` — the convention of :func:`avsim.features.gcc_phat_tdoa`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import cached_property
from typing import Any

import numpy as np

from .config import ConfigError, load_scene
from .features import mic_pairs
from .geometry import arrival_times, mic_positions

SIGNALS = ("impulse", "noise", "chirp")


@dataclass(frozen=True, eq=False)
class Clip:
    """N microphones' signals and the truth about every sound in them.

    int16 : (n, M) int16, what ``audio.wav`` holds (sample k at k / fs_hz s).
    fs_hz : sampling rate; c_mps : speed of sound.
    mic_positions_m : (M, 3) nominal mic positions, world frame (meta.json ``mics.positions_m``).
    events : one row per sound (a foot contact, or an emission of a controlled source), columns as arrays:
        ``t_s`` emission time, ``x, y, z`` where (m, world), ``kind``, ``t_arrival_mic{m}`` (nominal
        geometry, as footsteps.csv), ``snr_db_mic{m}`` (the event's SNR at each mic, in its level window),
        and for footsteps ``walker, foot, level_db``.
    meta : the audio meta dict ``avsim generate`` writes to meta.json's ``audio`` (mic errors, noise, engine).
    """

    int16: np.ndarray
    fs_hz: int
    c_mps: float
    mic_positions_m: np.ndarray
    events: dict
    meta: dict

    @cached_property
    def signals(self) -> np.ndarray:
        """(M, n) float32, pascal at each mic (int16 × the calibration's pa_per_lsb)."""
        return _frozen((self.int16.T * np.float32(self.meta["calibration"]["pa_per_lsb"])).astype(np.float32))

    @property
    def n_mics(self) -> int:
        return self.int16.shape[1]

    @property
    def pairs(self) -> tuple[tuple[int, int], ...]:
        return mic_pairs(self.n_mics)

    @property
    def true_mic_positions_m(self) -> np.ndarray:
        return np.asarray(self.meta["mic_errors"]["true_positions_m"], float)

    @cached_property
    def arrival_s(self) -> np.ndarray:
        """(E, M) s: each event's direct sound at each mic, as it is in the signals."""
        pos = np.c_[self.events["x"], self.events["y"], self.events["z"]]
        clock = np.asarray(self.meta["mic_errors"]["clock_offset_s"], float)
        return _frozen(arrival_times(self.events["t_s"], pos, self.true_mic_positions_m, self.c_mps) + clock)

    @cached_property
    def tdoa_s(self) -> np.ndarray:
        """(E, P) s: ``t_i - t_j`` for each pair of :attr:`pairs`."""
        a = self.arrival_s
        return _frozen(np.stack([a[:, i] - a[:, j] for i, j in self.pairs], axis=1))

    @property
    def tdoa_samples(self) -> np.ndarray:
        """(E, P) :attr:`tdoa_s` in samples."""
        return self.tdoa_s * self.fs_hz

    @property
    def onsets_s(self) -> np.ndarray:
        """(E,) s: each event's first direct arrival at any mic (where an analysis window should start)."""
        return self.arrival_s.min(axis=1)

    @property
    def snr_db(self) -> np.ndarray:
        """(E, M) dB: each event's SNR at each mic (inf without noise)."""
        return np.stack([self.events[f"snr_db_mic{m}"] for m in range(self.n_mics)], axis=1)

    def only(self, keep) -> Clip:
        """The same signals with only the events where ``keep`` (E,) bool is true, e.g.
        ``clip.only(clip.events["kind"] == "heel")`` or ``clip.only(clip.snr_db.min(axis=1) > 10)``."""
        keep = np.asarray(keep, bool)
        if keep.shape != (len(self.events["t_s"]),):
            raise ValueError(f"keep: shape {keep.shape} is not one bool per event ({len(self.events['t_s'])},)")
        return replace(self, events={k: _frozen(v[keep]) for k, v in self.events.items()})

    def table(self) -> dict[str, np.ndarray]:
        """The events with the truth added: ``t_direct_mic{m}`` and ``tdoa_s_{i}{j}`` / ``tdoa_samples_{i}{j}``."""
        out = dict(self.events)
        for m in range(self.n_mics):
            out[f"t_direct_mic{m}"] = self.arrival_s[:, m]
        for p, (i, j) in enumerate(self.pairs):
            out[f"tdoa_s_{i}{j}"] = self.tdoa_s[:, p]
            out[f"tdoa_samples_{i}{j}"] = self.tdoa_samples[:, p]
        return out


def _frozen(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


def _values(scene_values: dict | None, overrides: dict, *, snr_db, rt60_s, anechoic: bool) -> dict:
    """The scene overrides of a clip: ``sets`` ({"section.field": value}), ``section__field=value``
    keyword arguments, and the named shortcuts."""
    values = dict(scene_values or {})
    for key, value in overrides.items():
        section, sep, name = key.partition("__")
        if not sep or not name:
            raise ConfigError(f"{key}: unknown argument; scene fields are given as section__field=value "
                              f"(e.g. mics__radius_m=0.3) or in sets={{'section.field': value}}")
        values[f"{section}.{name}"] = value
    if snr_db is not None:
        _number("snr_db", snr_db)
        values.update({"audio.noise_enabled": True, "audio.noise_mode": "snr", "audio.snr_db": float(snr_db)})
    if rt60_s is not None:
        _number("rt60_s", rt60_s)
        values["room.sabine_rt60_s"] = float(rt60_s)
    if anechoic:
        values.update({"audio.ism_order": 0, "audio.late_tail": False})
    return values


def _number(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{name}: {value!r} must be a finite number")
    return float(value)


def _config(scene: str, values: dict, seed):
    from .generate import session_config

    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
        raise ConfigError(f"seed: {seed!r} must be a whole number in [0, 2**63)")
    return session_config(load_scene(scene).with_values(values), seed, 0)


def footstep_clip(scene: str = "pedaware-lab", seconds: float = 5.0, seed: int = 1, *, people: int = 1,
                  snr_db: float | None = None, rt60_s: float | None = None, anechoic: bool = False,
                  sets: dict[str, Any] | None = None, **overrides) -> Clip:
    """People walking in ``scene`` for ``seconds``: the audio of ``avsim generate``'s session 0, in memory.

    Equal to ``avsim generate --scene SCENE --people PEOPLE --concurrent PEOPLE --minutes SECONDS/60
    --seed SEED`` with the same ``--set`` values: ``int16`` is its ``session_000/audio.wav``, and
    ``events`` holds its ``footsteps.csv`` columns (one row per heel and forefoot contact).

    snr_db : the median per-event SNR (``audio.snr_db``; noise on); None keeps the scene's.
    rt60_s : one flat absorption from Sabine's formula (``room.sabine_rt60_s``); None keeps the materials.
    anechoic : the direct path only (``audio.ism_order=0``, no late tail).
    sets / overrides : any scene field, as ``sets={"mics.radius_m": 0.3}`` or ``mics__radius_m=0.3``.
    Bad input raises :class:`~avsim.config.ConfigError` naming the argument or field.
    """
    from .generate import _rng_for
    from .rng import stream
    from .sensors.acoustics import render_session
    from .tables import footstep_columns
    from .world import build_world, draw_individual

    seconds = _number("seconds", seconds)
    if seconds < 2.0:
        raise ConfigError(f"seconds: {seconds!r} must be at least 2 s (the shortest session)")
    if isinstance(people, bool) or not isinstance(people, int) or not 1 <= people <= 8:
        raise ConfigError(f"people: {people!r} must be a whole number in [1, 8] (walking at once)")
    cfg = _config(scene, _values(sets, overrides, snr_db=snr_db, rt60_s=rt60_s, anechoic=anechoic), seed)
    persons = [draw_individual(p, cfg.walkers, stream(seed, "person", p, "body")) for p in range(people)]
    world = build_world(cfg, seed, 0, persons, seconds)
    q, out = render_session(world, _rng_for(seed, 0))
    return _clip(cfg, q, out.meta, {**footstep_columns(world), **out.footstep_columns})


def _clip(cfg, q: np.ndarray, meta: dict, events: dict) -> Clip:
    return Clip(_frozen(q), int(cfg.mics.fs_hz), float(cfg.audio.speed_of_sound_mps),
                _frozen(mic_positions(cfg)), {k: _frozen(np.asarray(v)) for k, v in events.items()}, meta)


@dataclass
class _Emissions:
    """What :func:`~avsim.sensors.acoustics.render_session` needs of a world: its config, its length
    and its contacts (here the pieces of a controlled source's emissions)."""

    cfg: Any
    duration_s: float
    steps: dict

    def footsteps(self) -> dict:
        return self.steps


def source_clip(position=None, *, path=None, signal="impulse", times_s=(0.1,), seconds: float = 1.0,
                level_db: float = 70.0, duration_s: float = 0.05, scene: str = "pedaware-lab",
                anechoic: bool = True, rt60_s: float | None = None, snr_db: float | None = None,
                seed: int = 0, segment_s: float = 0.01, sets: dict[str, Any] | None = None,
                **overrides) -> Clip:
    """A controlled source heard by the scene's microphones.

    position : (3,) m, world frame — a static source; or ``path`` : (K, 4) rows ``(t_s, x, y, z)``, a
        moving source (linear between the rows, held before the first and after the last).
    signal : "impulse" (one sample), "noise" (white, ``duration_s``), "chirp" (linear 100 Hz →
        0.45 fs over ``duration_s``), a footstep preset ("sneaker", or "sneaker_wood"; the floor defaults
        to the scene's), or a 1-D array of your own (pascal at 1 m, used as it is).
    times_s : each emission's start (s). level_db : SPL at 1 m, rms over ``audio.level_window_s``.
    anechoic : direct path only (default); False: the scene's room (``rt60_s`` sets a flat absorption).
    snr_db : None = no noise at all; else the scene's ambient noise and mic self-noise at this median SNR.
    segment_s : a moving source's emission is rendered as overlapping Hann-windowed pieces this long,
        each from where the source is at the piece's centre (the truth is from where it is at the onset).
    One event per emission; the same seed gives the same clip.
    """
    from .generate import _rng_for
    from .rng import stream
    from .sensors.acoustics import render_session

    seconds = _number("seconds", seconds)
    if seconds <= 0:
        raise ConfigError(f"seconds: {seconds!r} must be > 0")
    level_db = _number("level_db", level_db)
    duration_s = _number("duration_s", duration_s)
    segment_s = _number("segment_s", segment_s)
    values = _values(sets, overrides, snr_db=snr_db, rt60_s=rt60_s, anechoic=anechoic)
    if snr_db is None:
        values["audio.noise_enabled"] = False
    cfg = _config(scene, values, seed)
    fs = int(cfg.mics.fs_hz)
    times = np.atleast_1d(np.asarray(times_s, float))
    if times.ndim != 1 or len(times) == 0 or not np.all(np.isfinite(times)) or times.min() < 0 \
            or times.max() >= seconds:
        raise ConfigError(f"times_s: {times_s!r} must be one or more emission times in [0, seconds={seconds:g})")
    where = _trajectory(position, path)
    x = _source_signal(signal, cfg, fs, level_db, duration_s, stream(seed, "session", 0, "testing.source"))
    hop = max(1, round(segment_s * fs / 2))
    pieces = [(0, 0, x)] if path is None or len(x) <= 2 * hop else _pieces(x, hop)
    starts: list[float] = []
    centre: list[float] = []
    sounds: list = []
    firsts: list[int] = []
    for t in times:
        firsts.append(len(starts))
        for k0, kc, piece in pieces:
            starts.append(t + k0 / fs)
            centre.append(t + kc / fs)
            sounds.append(piece)
    t_s = np.asarray(starts)
    pos = where(np.asarray(centre))
    _check_inside("path" if path is not None else "position", pos, cfg)
    n = len(t_s)
    steps = {"t_s": t_s, "pos_m": pos, "walker": np.zeros(n, int), "foot": np.full(n, "-"),
             "kind": np.full(n, "source"), "level_db": np.full(n, level_db)}
    q, out = render_session(_Emissions(cfg, seconds, steps), _rng_for(seed, 0), sounds=sounds)
    first = np.asarray(firsts)
    p0 = where(times)
    arrival = arrival_times(times, p0, mic_positions(cfg), float(cfg.audio.speed_of_sound_mps))
    events = {"t_s": times, "x": p0[:, 0], "y": p0[:, 1], "z": p0[:, 2],
              "kind": np.full(len(times), signal if isinstance(signal, str) else "array"),
              **{f"t_arrival_mic{m}": arrival[:, m] for m in range(arrival.shape[1])},
              **{k: np.asarray(v)[first] for k, v in out.footstep_columns.items()}}
    return _clip(cfg, q, out.meta, events)


def _trajectory(position, path):
    """Where the source is at given times: a function (T,) s -> (T, 3) m."""
    if (position is None) == (path is None):
        raise ConfigError("position / path: give exactly one (a static point or a moving path)")
    if path is None:
        p = np.asarray(position, float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ConfigError(f"position: {position!r} must be three finite numbers (x, y, z) in metres")
        return lambda t: np.broadcast_to(p, (len(np.atleast_1d(t)), 3)).copy()
    rows = np.asarray(path, float)
    if rows.ndim != 2 or rows.shape[1] != 4 or len(rows) < 1 or not np.all(np.isfinite(rows)):
        raise ConfigError("path: must be rows of four finite numbers (t_s, x, y, z)")
    if np.any(np.diff(rows[:, 0]) <= 0):
        raise ConfigError("path: its times (first column) must increase")
    return lambda t: np.stack([np.interp(np.atleast_1d(t), rows[:, 0], rows[:, k]) for k in (1, 2, 3)], axis=1)


def _check_inside(name: str, pos: np.ndarray, cfg) -> None:
    (x0, y0, z0), (x1, y1, z1) = cfg.room.bounds_m
    bad = ~((pos[:, 0] > x0) & (pos[:, 0] < x1) & (pos[:, 1] > y0) & (pos[:, 1] < y1)
            & (pos[:, 2] > z0) & (pos[:, 2] < z1))
    if bad.any():
        raise ConfigError(f"{name}: {pos[bad][0].round(3).tolist()} m is outside the room x in ({x0:g}, {x1:g}), "
                          f"y in ({y0:g}, {y1:g}), z in ({z0:g}, {z1:g})")
    near = np.linalg.norm(pos[:, None] - mic_positions(cfg)[None], axis=-1).min(axis=1) < 0.01
    if near.any():
        raise ConfigError(f"{name}: {pos[near][0].round(3).tolist()} m is closer than 1 cm to a microphone")


def _source_signal(signal, cfg, fs: int, level_db: float, duration_s: float, rng) -> np.ndarray:
    """(n,) float: the emitted sound, pascal at 1 m."""
    from .sensors.acoustics.footsteps import FLOORS, FOOTWEARS, calibrate, load_preset, synth_contacts

    win = float(cfg.audio.level_window_s)
    if not isinstance(signal, str):
        x = np.asarray(signal, float)
        if x.ndim != 1 or len(x) == 0 or not np.all(np.isfinite(x)) or not np.any(x):
            raise ConfigError("signal: an array must be 1-D, finite and not all zero (pascal at 1 m)")
        return x
    if signal in ("noise", "chirp"):
        if not duration_s > 0:
            raise ConfigError(f"duration_s: {duration_s!r} must be > 0 for a {signal}")
        n = max(1, round(duration_s * fs))
        if signal == "noise":
            x = rng.standard_normal(n)
        else:
            from scipy.signal import chirp

            x = chirp(np.arange(n) / fs, 100.0, duration_s, 0.45 * fs, method="linear")
        return calibrate(x, level_db, fs, min(win, n / fs))
    if signal == "impulse":
        return calibrate(np.ones(1), level_db, fs, win) / math.sqrt(max(1, round(win * fs)))
    footwear, _, floor = signal.partition("_")
    floor = floor or cfg.room.floor_surface
    if footwear not in FOOTWEARS or floor not in FLOORS:
        raise ConfigError(f"signal: {signal!r} is not one of {', '.join(SIGNALS)}, a footstep preset "
                          f"({', '.join(FOOTWEARS)}, optionally _{'/_'.join(FLOORS)}) or a 1-D array")
    return synth_contacts(load_preset(footwear, floor), np.array(["heel"]), np.array([level_db]), fs, rng, win)[0]


def _pieces(x: np.ndarray, hop: int) -> list[tuple[int, int, np.ndarray]]:
    """x as overlapping periodic-Hann pieces 2·hop long at hop steps, which sum back to x:
    (first sample, centre sample, piece) with the samples counted in x."""
    w = np.hanning(2 * hop + 1)[:-1]
    xp = np.concatenate([np.zeros(hop), x, np.zeros(2 * hop)])
    out = []
    for c in range(0, len(x) + hop, hop):  # the piece centred on x[c] covers x[c - hop: c + hop]
        k0 = max(0, c - hop)
        out.append((k0, c, (xp[c: c + 2 * hop] * w)[k0 - (c - hop):]))
    return out


def assert_tdoa_close(estimate, truth, *, tol_samples: float = 1.0, min_fraction: float = 1.0,
                      fs_hz: float | None = None, show: int = 5) -> np.ndarray:
    """Assert that TDOA estimates are within ``tol_samples`` of the truth; return the errors (samples).

    estimate : (E, P) or (P,) seconds, ``t_i - t_j`` per pair (NaN counts as wrong).
    truth : a :class:`Clip` (its :attr:`~Clip.tdoa_s`, ``fs_hz`` and events name the failures), or an
        (E, P) array in seconds with ``fs_hz``.
    min_fraction : the share of (event, pair) estimates that must be within tolerance (1.0 = all).
    On failure the AssertionError lists how many are off, per pair, and the ``show`` worst.
    """
    clip = truth if isinstance(truth, Clip) else None
    true = np.asarray(clip.tdoa_s if clip is not None else truth, float)
    fs = float(clip.fs_hz if clip is not None else fs_hz or 0)
    if not fs > 0:
        raise ValueError("fs_hz: give the sampling rate when the truth is an array")
    est = np.asarray(estimate, float)
    if est.ndim == 1 and true.ndim == 2 and len(true) == 1:
        est = est[None]
    if est.shape != true.shape:
        raise ValueError(f"estimate: shape {est.shape} does not match the truth's {true.shape} (events, pairs)")
    err = np.abs(est - true) * fs
    bad = ~(err <= tol_samples)
    if np.mean(~bad) >= min_fraction:
        return err
    pairs = clip.pairs if clip is not None else tuple(f"pair {p}" for p in range(true.shape[-1]))
    err2 = np.atleast_2d(np.where(np.isfinite(err), err, np.inf))
    lines = [(f"TDOA: {int(bad.sum())} of {bad.size} estimates ({100 * bad.mean():.1f} %) are more than "
              f"{tol_samples:g} samples off; at most {100 * (1 - min_fraction):.1f} % may be"),
             "  off per pair: " + ", ".join(f"{p}: {int(n)}" for p, n in zip(pairs, np.atleast_2d(bad).sum(0)))]
    for flat in np.argsort(err2, axis=None)[::-1][:show]:
        e, p = np.unravel_index(flat, err2.shape)
        what = ""
        if clip is not None:
            ev = clip.events
            what = f" (t = {ev['t_s'][e]:.4f} s, {ev['kind'][e]}"
            what += f", walker {ev['walker'][e]})" if "walker" in ev and ev["kind"][e] != "source" else ")"
        est_e, true_e = np.atleast_2d(est)[e, p] * fs, np.atleast_2d(true)[e, p] * fs
        lines.append(f"  event {e}{what} pair {pairs[p]}: estimate {est_e:+.3f}, truth {true_e:+.3f} samples, "
                     f"off by {err2[e, p]:.3f}")
    raise AssertionError("\n".join(lines))
