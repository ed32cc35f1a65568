"""Ambient noise: machinery point sources through the room, a diffuse field, and mic self-noise.

All signals are pascal at the microphones, shape (4, n), sample k at k / fs seconds.

Stationary noise is built on *loops*: machinery is rendered by circular convolution of a periodic source
signal with the engine RIR folded to the loop length, which is the exact steady-state response to that
periodic source (no edge effects). Broadband parts use two loops of co-prime lengths (``noise_loop_s`` and
about 31/29 of it), so the sum repeats only after their least common multiple (reported as
``repeat_period_s``); sessions shorter than the loop use a single loop of their own length. Tones sit in
the first loop with frequencies on its grid (a resolution of 1 / loop seconds). Machinery levels drift
slowly (a smooth random gain, ``drift_db`` std. dev., periods 5–60 s).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .diffuse import coherent_noise


def _slope(f_hz: np.ndarray, slope_db_per_oct: float) -> np.ndarray:
    """Amplitude spectrum with power slope ``slope_db_per_oct`` re 1 kHz, flat below 50 Hz, 0 below 20 Hz."""
    f = np.maximum(f_hz, 50.0)
    a = (f / 1000.0) ** (slope_db_per_oct / (20 * math.log10(2)))
    return np.where(f_hz < 20.0, 0.0, a)


def loop_lengths(n_total: int, fs: int, loop_s: float) -> tuple[int, ...]:
    """Loop lengths in samples: (n_total,) when the session fits one loop, else two co-prime-ish ones."""
    import scipy.fft as sfft

    n_a = int(round(loop_s * fs))
    if n_total <= n_a:
        return (max(n_total, 2),)
    n_a = sfft.next_fast_len(n_a, real=True)
    # The second loop: a fast FFT length 5-10 % longer whose least common multiple with n_a is largest.
    cands = sorted({sfft.next_fast_len(int(n_a * (1.05 + 0.0025 * i)), real=True) for i in range(20)})
    n_b = max((c for c in cands if c != n_a), key=lambda c: math.lcm(n_a, c))
    return n_a, n_b


def repeat_period_s(loops: tuple[int, ...], fs: int) -> float:
    return float(math.lcm(*loops) / fs)


def draw_machines(cfg, rng: np.random.Generator) -> list[dict]:
    """Machinery sources: position (world, near a wall or the ceiling), tones and relative levels."""
    a, r = cfg.audio, cfg.room
    (x0, y0, _), (x1, y1, z1) = r.bounds_m
    out = []
    for i in range(a.machine_count):
        face = int(rng.integers(5))  # 0..3 walls, 4 ceiling
        inset = 0.25
        pos = [rng.uniform(x0 + inset, x1 - inset), rng.uniform(y0 + inset, y1 - inset),
               rng.uniform(0.3, z1 - inset)]
        if face == 0:
            pos[0] = x0 + inset
        elif face == 1:
            pos[0] = x1 - inset
        elif face == 2:
            pos[1] = y0 + inset
        elif face == 3:
            pos[1] = y1 - inset
        else:
            pos[2] = z1 - inset
        blades = int(rng.integers(3, 10))
        rpm = float(rng.uniform(600, 1800))
        hum_db = (np.array([-6.0, 0.0, -8.0, -12.0, -15.0, -18.0]) + rng.normal(0, 3, 6)).tolist()
        out.append(dict(kind=("fan", "hvac", "machine")[int(rng.integers(3))],
                        position_m=[float(v) for v in pos], mains_hz=int(a.mains_hz), hum_db=hum_db,
                        blades=blades, rpm=rpm, blade_pass_hz=blades * rpm / 60,
                        blade_db=(np.array([-3.0, -9.0, -15.0]) + rng.normal(0, 2, 3)).tolist(),
                        tonal_to_broadband_db=float(rng.uniform(-10, 5)),
                        level_db=float(rng.normal(0, 3)),
                        drift=[(float(rng.uniform(5, 60)), float(rng.uniform(0, 2 * np.pi)), float(rng.normal()))
                               for _ in range(4)]))
    return out


def _machine_spectra(m: dict, loops: tuple[int, ...], fs: int, slope: float, rng) -> list[np.ndarray]:
    """rfft spectra of the machine's source signal per loop (pascal at 1 m before ``level_db``).

    Loop 0 carries the tones (hum harmonics, blade-pass and its harmonics) on its frequency grid, so
    they are periodic in the loop; the broadband part (``slope`` dB/octave) is split over the loops.
    """
    specs = []
    for n in loops:
        f = np.fft.rfftfreq(n, 1 / fs)
        spec = (rng.standard_normal(len(f)) + 1j * rng.standard_normal(len(f))) * _slope(f, slope)
        p = 2 * np.sum(np.abs(spec) ** 2) / n**2  # mean power of irfft(spec, n)
        specs.append(spec / math.sqrt(p * len(loops)))
    n0 = loops[0]
    tones = np.zeros(n0 // 2 + 1, complex)
    grid = fs / n0
    comps = [(m["mains_hz"] * (k + 1), db) for k, db in enumerate(m["hum_db"])]
    comps += [(m["blade_pass_hz"] * (k + 1), db) for k, db in enumerate(m["blade_db"])]
    for f0, db in comps:
        k = int(round(f0 / grid))
        if 0 < k < n0 // 2:
            # A sinusoid of amplitude A is a bin of magnitude A n / 2.
            tones[k] += 10 ** (db / 20) * n0 / 2 * np.exp(1j * rng.uniform(0, 2 * np.pi))
    p_t = 2 * np.sum(np.abs(tones) ** 2) / n0**2
    g = 10 ** (m["tonal_to_broadband_db"] / 20)
    if p_t > 0:
        specs[0] = specs[0] + tones * (g / math.sqrt(p_t))
    norm = math.sqrt(1 + g * g) / 10 ** (m["level_db"] / 20)
    return [sp / norm for sp in specs]


BLOCK = 1 << 16  # samples per block of the block-wise passes over a session (fits the cache)


class Tiled:
    """A loop (M, L) read as its periodic continuation, or (L >= n_total) a signal as long as the session.

    ``block(s, n)`` is samples [s, s + n) of every channel (n <= BLOCK); ``rows(m, starts, win)`` is the
    (k, win) windows of channel m starting at ``starts`` (each inside the session).
    """

    def __init__(self, x: np.ndarray, n_total: int):
        self.L = x.shape[1]
        if self.L >= n_total:
            self.x = x
        else:  # extended by one block, so any block or window is one contiguous slice
            self.x = np.concatenate([x] * (1 + -(-BLOCK // self.L)), axis=1)[:, : self.L + BLOCK]

    def block(self, s: int, n: int) -> np.ndarray:
        o = s % self.L
        return self.x[:, o: o + n]

    def rows(self, m: int, starts: np.ndarray, win: int) -> np.ndarray:
        from numpy.lib.stride_tricks import sliding_window_view

        return sliding_window_view(self.x[m], win)[starts % self.L]


class Machinery:
    """The machines at the mics: per machine, loops (:class:`Tiled`) times its slow drift gain.

    Evaluated block by block where it is used (mix, power, level windows): never a full-length buffer.
    """

    def __init__(self, parts: list):
        self.parts = parts  # [(list of Tiled, gain (n_total,) float32 or None)]

    def _sum(self, loop_part, gain_part) -> np.ndarray:
        out: Any = None
        for loops, gain in self.parts:
            b = sum(loop_part(t) for t in loops)
            if gain is not None:
                b = b * gain_part(gain)
            out = b if out is None else out + b
        assert out is not None, "a machine field has at least one part"
        return out

    def block(self, s: int, n: int) -> np.ndarray:
        return self._sum(lambda t: t.block(s, n), lambda g: g[s: s + n])

    def rows(self, m: int, starts: np.ndarray, win: int) -> np.ndarray:
        from numpy.lib.stride_tricks import sliding_window_view

        return self._sum(lambda t: t.rows(m, starts, win), lambda g: sliding_window_view(g, win)[starts])

    def power(self, n_total: int) -> float:
        """Mean square over the session and the channels."""
        acc, count = 0.0, 0
        for s in range(0, n_total, BLOCK):
            b = self.block(s, min(BLOCK, n_total - s)).ravel()
            acc += float(np.dot(b, b))
            count += b.size
        return acc / count


def drift_gain(drift: list, n_total: int, fs: int, drift_db: float, step: int = 480) -> np.ndarray:
    """(n_total,) float32 slow gain 10^(drift_db z(t) / 20), z a unit-variance sum of sinusoids."""
    tc = np.arange(0, n_total + step, step) / fs
    z = np.asarray(sum(a * np.sin(2 * np.pi * tc / per + ph) for per, ph, a in drift))
    z = z / (math.sqrt(sum(a * a / 2 for _, _, a in drift)) or 1.0)
    gc = (10 ** (drift_db * z / 20)).astype(np.float32)
    ramp = np.arange(step, dtype=np.float32) / step
    g = gc[:-1, None] + (gc[1:] - gc[:-1])[:, None] * ramp[None]
    return g.ravel()[:n_total]


def render_machines(engine, machines: list[dict], mics_world, clock_s, n_total: int,
                    loops: tuple[int, ...], fs: int, slope: float, drift_db: float, rng) -> Machinery:
    """Every machine through the engine's RIR, with slow drift: pascal at the mics (see :class:`Machinery`).

    Each loop is the circular convolution of the periodic source with the RIR folded to the loop
    length: the exact steady-state response.
    """
    import scipy.fft as sfft

    parts = []
    for m in machines:
        specs = _machine_spectra(m, loops, fs, slope, rng)
        h = engine.rir(np.asarray(m["position_m"]), mics_world, np.asarray(clock_s))
        h = np.roll(h, -engine.delay_samples, axis=1)  # sample k at k / fs after emission
        h[:, -engine.delay_samples:] = 0.0
        tiled = []
        for n, X in zip(loops, specs):
            pad = -(-h.shape[1] // n) * n
            hf = np.pad(h, ((0, 0), (0, pad - h.shape[1]))).reshape(len(h), -1, n).sum(1)
            yl = sfft.irfft(sfft.rfft(hf.astype(np.float32), axis=1, workers=-1) * X.astype(np.complex64)[None],
                            n, axis=1, workers=-1)
            tiled.append(Tiled(yl, n_total))
        parts.append((tiled, drift_gain(m["drift"], n_total, fs, drift_db) if drift_db > 0 else None))
    return Machinery(parts)


def diffuse_loops(mics_world, loops: tuple[int, ...], fs: int, c: float, slope: float, rng) -> list:
    """Diffuse-field loops (M, n_i) float32 (coherence sinc(2 pi f d / c)); their sum has unit power."""
    out = []
    for n in loops:
        x = coherent_noise(rng, mics_world, n, fs, c, shape=lambda f: _slope(f, slope))
        out.append(x * np.float32(1 / math.sqrt(np.mean(x * x, dtype=np.float64) * len(loops))))
    return out


def self_noise_loops(n_mics: int, loops: tuple[int, ...], rng) -> list:
    """Independent white loops (M, n_i) float32; their sum has unit power."""
    return [rng.standard_normal((n_mics, n), dtype=np.float32) / np.float32(math.sqrt(len(loops)))
            for n in loops]
