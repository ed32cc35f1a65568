"""Footstep sounds: a procedural shoe × floor synthesiser, or a user's folder of recorded clips.

Every contact sound is a dry source signal in **pascal at 1 m** (free field), sample 0 at the contact
time (the onset), scaled so that its rms over the first ``level_window_s`` seconds is the contact's
``level_db`` (dB SPL re 20 µPa). The room engine then applies 1/d spreading, reflections and the tail.

Synthesis (one contact, heel or toe)
------------------------------------
The ground-reaction force rises in ``rise_s`` (raised cosine; toes ``toe_rise_scale`` slower) and relaxes
exponentially; it drives

* a *thump*: a damped resonance of the floor / leg at ``thump_hz`` (decay ``thump_decay_s``, < 500 Hz),
* a *click*: the sole's impact, band noise ``click_lo_hz``–``click_hi_hz`` decaying in ``click_decay_s``,
* a *scuff*: sole friction, band noise ``scuff_lo_hz``–``scuff_hi_hz`` decaying in ``scuff_decay_s``,
* for heels a *roll*: low-passed noise over ``roll_s`` as the foot rolls to flat.

Component levels (``*_db``) are relative, then the sum is calibrated to ``level_db``. Presets live in
``avsim/footsteps/<footwear>_<floor>.toml``; each individual perturbs them once (``timbre_seed``: centre
frequencies ±12 %, decays ±15 %, levels ±2 dB) and every contact again a little (±4 %, ±1 dB).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, fields, replace
from functools import cache, lru_cache
from pathlib import Path

import numpy as np

from ...config import ConfigError
from ...resources import data_dir
from ...rng import substream
from .diffuse import gaussian_spectrum

P_REF = 20e-6  # Pa

FOOTWEARS = ("hard", "sneaker", "soft")
FLOORS = ("concrete", "wood", "carpet")


@dataclass(frozen=True)
class FootstepPreset:
    footwear: str
    floor: str
    rise_s: float
    thump_hz: float
    thump_decay_s: float
    thump_db: float
    click_db: float
    click_lo_hz: float
    click_hi_hz: float
    click_decay_s: float
    scuff_db: float
    scuff_lo_hz: float
    scuff_hi_hz: float
    scuff_decay_s: float
    roll_db: float
    roll_s: float
    toe_rise_scale: float
    toe_tilt_db: float
    duration_s: float


@cache
def load_preset(footwear: str, floor: str) -> FootstepPreset:
    """The packaged preset ``footsteps/<footwear>_<floor>.toml``."""
    entry = data_dir("avsim.footsteps", "footsteps") / f"{footwear}_{floor}.toml"
    if not entry.is_file():
        raise ValueError(f"footwear {footwear!r} on floor {floor!r}: no preset; footwear is one of "
                         f"{FOOTWEARS}, room.floor_surface one of {FLOORS}")
    data = tomllib.loads(entry.read_text())
    names = {f.name for f in fields(FootstepPreset)}
    return FootstepPreset(**{k: v for k, v in data.items() if k in names})


def individual_preset(preset: FootstepPreset, timbre_seed: int) -> FootstepPreset:
    """The preset as one individual's shoes sound on it (fixed by ``timbre_seed``)."""
    rng = substream(timbre_seed, 0xF007)
    f = lambda: float(np.exp(rng.normal(0, 0.12)))
    d = lambda: float(np.exp(rng.normal(0, 0.15)))
    g = lambda: float(rng.normal(0, 2.0))
    return replace(preset, thump_hz=preset.thump_hz * f(), thump_decay_s=preset.thump_decay_s * d(),
                   click_lo_hz=preset.click_lo_hz * f(), click_hi_hz=preset.click_hi_hz * f(),
                   click_decay_s=preset.click_decay_s * d(), click_db=preset.click_db + g(),
                   scuff_lo_hz=preset.scuff_lo_hz * f(), scuff_hi_hz=preset.scuff_hi_hz * f(),
                   scuff_decay_s=preset.scuff_decay_s * d(), scuff_db=preset.scuff_db + g(),
                   roll_db=preset.roll_db + g())


def calibrate(x: np.ndarray, level_db: float, fs: int, window_s: float) -> np.ndarray:
    """Scale ``x`` (n,) so that its rms over samples [0, window_s·fs) is ``level_db`` dB SPL (pascal)."""
    n = max(1, int(round(window_s * fs)))
    seg = x[:n]
    rms = math.sqrt(float(np.sum(seg * seg)) / n)
    if rms == 0:
        raise ValueError("footstep sound is silent in its level window")
    return x * (P_REF * 10 ** (level_db / 20) / rms)


def _band_mask(lo: float, hi: float, fs: int, n_fft: int) -> np.ndarray:
    """|H(f)| of a 4th-order Butterworth band-pass (applied zero-phase in the FFT domain)."""
    hi = min(hi, 0.45 * fs)
    lo = min(max(lo, 20.0), 0.8 * hi)
    f = np.maximum(np.fft.rfftfreq(n_fft, 1 / fs), 1e-3)
    return 1 / np.sqrt(1 + (lo / f) ** 8) / np.sqrt(1 + (f / hi) ** 8)


def synth_contacts(preset: FootstepPreset, kinds, levels_db, fs: int, rng: np.random.Generator,
                   window_s: float = 0.05) -> np.ndarray:
    """(n_contacts, n) float64 pascal at 1 m: heel / toe contacts of one individual, sample 0 = onset.

    kinds : (n_contacts,) "heel" / "toe"; levels_db : (n_contacts,) dB SPL at 1 m (rms over window_s).
    Noise components are band-limited in the FFT domain *before* the envelopes (which start at 0)
    are applied, so nothing precedes the onset.
    """
    import scipy.fft as sfft

    p = preset
    kinds = np.asarray(kinds)
    levels = np.asarray(levels_db, float)
    k = len(kinds)
    n = int(round(p.duration_s * fs))
    if k == 0:
        return np.zeros((0, n))
    f32 = np.float32  # computed in float32 (the level is set in float64 at the end)
    t = (np.arange(n) / fs).astype(f32)
    toe = (kinds == "toe")[:, None]
    jit = lambda s: np.exp(rng.normal(0, s, (k, 1))).astype(f32)
    rise = (p.rise_s * np.where(toe, p.toe_rise_scale, 1.0)).astype(f32) * jit(0.1)
    n_r = min(n, int(math.ceil(float(rise.max()) * fs)) + 1)  # the rise is over after n_r samples
    env_rise = np.ones((k, n), f32)
    env_rise[:, :n_r] = 0.5 - 0.5 * np.cos(np.pi * np.minimum(t[:n_r] / rise, 1.0))

    after = np.maximum(t - rise, 0)  # time since the rise ended (k, n)

    def decay(tau):
        return env_rise * np.exp(-after / (tau * jit(0.08)))

    tilt = np.where(toe, p.toe_tilt_db, 0.0).astype(f32)
    f0 = p.thump_hz * jit(0.04)
    thump = decay(p.thump_decay_s) * np.sin(2 * np.pi * f0 * t + rng.uniform(-0.3, 0.3, (k, 1)).astype(f32))
    thump += 0.35 * decay(p.thump_decay_s * 0.6) * np.sin(2 * np.pi * 2.3 * f0 * t)
    # White Gaussian noise drawn in the frequency domain, band-limited there, then one inverse FFT.
    n_fft = sfft.next_fast_len(n, real=True)
    noise = gaussian_spectrum(rng, (3, k), n_fft)
    noise[0] *= _band_mask(p.click_lo_hz, p.click_hi_hz, fs, n_fft).astype(f32)
    noise[1] *= _band_mask(p.scuff_lo_hz, p.scuff_hi_hz, fs, n_fft).astype(f32)
    noise[2] *= _band_mask(40.0, 400.0, fs, n_fft).astype(f32)
    click, scuff, roll = sfft.irfft(noise, n_fft, axis=-1, workers=-1)[..., :n]
    click *= decay(p.click_decay_s)
    delay = 0.003 * jit(0.2)
    scuff *= np.clip((t - delay) / 0.005, 0, 1) * np.exp(-np.maximum(t - delay, 0)
                                                          / (p.scuff_decay_s * jit(0.15)))
    roll *= np.where(t < p.roll_s, np.sin(np.pi * np.clip(t / max(p.roll_s, 1e-9), 0, 1)) ** 2, 0.0)
    roll *= ~toe
    parts = [(thump, p.thump_db + rng.normal(0, 1.0, (k, 1))),
             (click, p.click_db + tilt + rng.normal(0, 1.0, (k, 1))),
             (scuff, p.scuff_db + tilt + rng.normal(0, 1.5, (k, 1))),
             (roll, p.roll_db + rng.normal(0, 1.0, (k, 1)))]
    x = np.zeros((k, n), f32)
    for c, db in parts:
        r = np.sqrt(np.mean(c * c, axis=1, keepdims=True, dtype=np.float64))
        x += c * np.divide(10 ** (db / 20), r, out=np.zeros_like(r), where=r > 0).astype(f32)
    m = min(n, int(0.01 * fs))
    x[:, n - m:] *= np.linspace(1, 0, m, dtype=f32)
    x = x.astype(np.float64)
    w = max(1, int(round(window_s * fs)))
    rms = np.sqrt(np.sum(x[:, :w] ** 2, axis=1) / w)
    return x * (P_REF * 10 ** (levels / 20) / rms)[:, None]


def synth_contact(preset: FootstepPreset, kind: str, level_db: float, fs: int,
                  rng: np.random.Generator, window_s: float = 0.05) -> np.ndarray:
    """(n,) float64 pascal at 1 m: one heel or toe contact, sample 0 at the contact time."""
    return synth_contacts(preset, [kind], [level_db], fs, rng, window_s)[0]


@lru_cache(maxsize=4)
def load_bank(folder: str, fs: int) -> tuple:
    """Recorded clips of ``folder`` (every *.wav, sorted by name) as mono float64 at ``fs``.

    Each clip is trimmed to start at its first sample above 10 % of its peak (taken as the contact's
    onset) and cut at 0.5 s.
    """
    import soundfile as sf
    from scipy.signal import resample_poly

    paths = sorted(Path(folder).expanduser().glob("*.wav"))
    if not paths:
        raise ConfigError(f"audio.footstep_bank_dir: no *.wav files in {folder!r}")
    clips = []
    for path in paths:
        try:
            x, sr = sf.read(path, dtype="float64", always_2d=True)
        except (sf.LibsndfileError, RuntimeError, OSError) as exc:
            raise ConfigError(f"audio.footstep_bank_dir: {path} cannot be read as audio ({exc})") from None
        x = x.mean(1)
        if sr != fs:
            g = math.gcd(int(sr), int(fs))
            x = resample_poly(x, fs // g, sr // g)
        peak = np.max(np.abs(x))
        if peak == 0:
            continue
        i0 = int(np.argmax(np.abs(x) > 0.1 * peak))
        clips.append(x[i0: i0 + int(0.5 * fs)].copy())
    if not clips:
        raise ConfigError(f"audio.footstep_bank_dir: every clip in {folder!r} is silent")
    return tuple(clips)


def bank_contact(clips: tuple, level_db: float, fs: int, rng: np.random.Generator,
                 window_s: float = 0.05) -> np.ndarray:
    """(n,) pascal at 1 m: a randomly chosen recorded clip calibrated to ``level_db``."""
    x = clips[int(rng.integers(len(clips)))]
    return calibrate(x, level_db, fs, window_s)
