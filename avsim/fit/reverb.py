"""The twin's reverberation: each octave band's absorption at which the engine rings as long as the user's
room, found through the engine itself.

``avsim fit --t30 250=0.62,1000=0.55,...`` takes the room's T30 per octave band as measured (ISO 3382: a
sweep, a pistol or a balloon). :func:`solve_absorption` gives every surface one energy absorption per band
(``room.band_absorption``) and adjusts it until the engine's own T30 (Schroeder, of its impulse response at
the reference point meta.json reports) is the measured one: starting from Sabine's absorption for the
fitted room, each band's absorption is bracketed and refined until the engine's T30 is within :data:`TOLERANCE`
(a few engine builds of about 3 s each). Bands without a measurement are interpolated in log absorption
from their neighbours; the end bands take the nearest.

Without ``--t30`` the fit reads the reverberation from the recorded footsteps instead, through the engine's
step envelopes (:mod:`avsim.fit.decay`): after a step's peak, 15–25 dB of decay stand above the noise in an
octave band, so a decay read off the footsteps alone is an early-decay time, not T30. In the engine's rooms
the two differ by up to 6× (the AV-PedAware lab: EDT 0.12–0.24 s, T30 0.68–0.77 s at 1–4 kHz, the flutter of
a reflective floor and ceiling between absorbing walls, at 1.4 m), and a calibration with uniform rooms does
not carry over to such a room (tried: −72 … −80 % in every band).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..rng import fixed

TOLERANCE = 0.03
ALPHA_RANGE = (0.002, 0.99)


def parse_t30(text: str, name: str = "--t30") -> dict[float, float]:
    """{band Hz: T30 s} from ``"250=0.62,1000=0.55"``; raises ConfigError naming ``name``."""
    from avsim.config import ConfigError
    from avsim.config.room import BAND_ABSORPTION_HZ

    out: dict[float, float] = {}
    allowed = ", ".join(f"{f:g}" for f in BAND_ABSORPTION_HZ)
    for item in filter(None, (s.strip() for s in text.split(","))):
        band, _, value = item.partition("=")
        try:
            f, t = float(band), float(value)
        except ValueError:
            raise ConfigError(f"{name}: {item!r} is not BAND=SECONDS (e.g. 1000=0.6)") from None
        if f not in BAND_ABSORPTION_HZ:
            raise ConfigError(f"{name}: {band!r} Hz is not an octave band; use one of {allowed}")
        if not 0.05 <= t <= 10.0:
            raise ConfigError(f"{name}: {f:g} Hz = {t:g} s is outside 0.05 … 10 s")
        out[f] = t
    if not out:
        raise ConfigError(f"{name}: give at least one BAND=SECONDS (bands {allowed} Hz)")
    return out


def engine_t30(spec, absorption=None) -> dict:
    """The engine's band and broadband T30 ({"bands_hz", "t30_s", "broadband_t30_s"}) in the scene ``spec``
    (a SceneSpec) with ``room.band_absorption`` = ``absorption`` when given."""
    from avsim.sensors.acoustics.render import eng_rt60, engine_for
    from avsim.sensors.acoustics.room import room_spec

    if absorption is not None:
        spec = spec.with_values({"room.sabine_rt60_s": 0.0, "room.band_absorption": [float(a) for a in absorption]})
    cfg = spec.draw(fixed("fit.reverb"))
    rt = eng_rt60(engine_for(room_spec(cfg)))
    return {"bands_hz": list(rt["bands_hz"]), "t30_s": list(rt["t30_s"]), "broadband_t30_s": rt["broadband_t30_s"]}


def solve_absorption(spec, t30: dict[float, float], *, iterations: int = 10) -> dict:
    """{"absorption": one per ``room.band_absorption`` band, "engine": :func:`engine_t30` there, "iterations"}:
    the absorption at which the engine's T30 in ``spec``'s room is ``t30`` ({band Hz: s}) within
    :data:`TOLERANCE`. Raises ConfigError when a band cannot ring that long or that short in this room.

    The engine's T30 falls with the absorption but not smoothly (a point's modes and the tail's
    realisations move it by several per cent), so each band keeps a bracket [more, less absorbing] around its
    target and steps by false position in log-log inside it (bisection where that stalls), the first step
    from Sabine's absorption."""
    from avsim.config import ConfigError
    from avsim.config.room import BAND_ABSORPTION_HZ

    r = spec.draw(fixed("fit.reverb"))
    lx, ly, lz = r.room.length_x_m, r.room.width_y_m, r.room.height_z_m
    c = float(r.audio.speed_of_sound_mps)
    alpha = {f: float(np.clip(dataclasses.replace(r.room, sabine_rt60_s=t).sabine_absorption(c), 0.01, 0.95))
             for f, t in t30.items()}
    lo = {f: (np.log(ALPHA_RANGE[1]), None) for f in t30}   # (log α, log T) ringing too short ...
    hi = {f: (np.log(ALPHA_RANGE[0]), None) for f in t30}   # ... and too long
    best: dict = {}
    for it in range(1, iterations + 1):
        eng = engine_t30(spec, _fill(alpha, BAND_ABSORPTION_HZ))
        got = dict(zip(eng["bands_hz"], eng["t30_s"]))
        err = {f: abs(got[f] / t - 1) for f, t in t30.items()}
        if not best or max(err.values()) < max(best["err"].values()):
            best = {"alpha": dict(alpha), "eng": eng, "err": err, "it": it}
        if max(err.values()) <= TOLERANCE:
            break
        for f, t in t30.items():
            la, lt, goal = np.log(alpha[f]), np.log(got[f]), np.log(t)
            if lt > goal:
                hi[f] = (la, lt)
            else:
                lo[f] = (la, lt)
            (a0, t0), (a1, t1) = hi[f], lo[f]
            if t0 is None or t1 is None:  # no bracket yet: Sabine's T ∝ 1/α
                nxt = la + lt - goal
            else:
                nxt = a0 + (goal - t0) * (a1 - a0) / (t1 - t0)
                if not min(a0, a1) + 0.1 * abs(a1 - a0) <= nxt <= max(a0, a1) - 0.1 * abs(a1 - a0):
                    nxt = (a0 + a1) / 2
            alpha[f] = float(np.exp(np.clip(nxt, np.log(ALPHA_RANGE[0]), np.log(ALPHA_RANGE[1]))))
    worst = max(best["err"], key=best["err"].get)
    if best["err"][worst] > 2 * TOLERANCE:
        got = dict(zip(best["eng"]["bands_hz"], best["eng"]["t30_s"]))
        raise ConfigError(f"--t30: {worst:g} Hz = {t30[worst]:g} s: the engine rings at best {got[worst]:.3f} s "
                          f"in this {lx:g} x {ly:g} x {lz:g} m room (absorption {ALPHA_RANGE[0]} … {ALPHA_RANGE[1]})")
    return {"absorption": [round(a, 5) for a in _fill(best["alpha"], BAND_ABSORPTION_HZ)], "engine": best["eng"],
            "iterations": it}


def _fill(alpha: dict, bands) -> list[float]:
    """Absorption at every band of ``bands``: the given ones, log-interpolated between them, the nearest
    beyond."""
    f = sorted(alpha)
    return [float(np.exp(np.interp(np.log(b), np.log(f), np.log([alpha[k] for k in f])))) for b in bands]
