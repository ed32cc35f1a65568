"""Individuals: who walks — body, gait, footstep sound and clothing, drawn per person."""

from __future__ import annotations

import colorsys
from dataclasses import asdict, dataclass

import numpy as np

from ..config import WalkerConfig

# Skin tones (linear-ish RGB, 0..1) from light to dark; hair from blond to black.
SKIN_TONES = ((0.96, 0.80, 0.69), (0.92, 0.72, 0.58), (0.80, 0.60, 0.45), (0.65, 0.46, 0.32),
              (0.47, 0.32, 0.22), (0.33, 0.22, 0.15))
HAIR_TONES = ((0.85, 0.73, 0.45), (0.55, 0.35, 0.18), (0.30, 0.18, 0.10), (0.08, 0.07, 0.06),
              (0.55, 0.55, 0.55))


@dataclass(frozen=True)
class Individual:
    """One person. Lengths in metres; the body's segments scale with ``height_m`` (Winter's ratios)."""

    id: int
    height_m: float
    girth: float                 # body width factor
    speed_mps: float             # preferred walking speed
    cadence_sps: float           # preferred cadence, steps per second
    stride_cv: float             # coefficient of variation of step time
    asymmetry: float             # left steps last (1 + a), right steps (1 - a)
    heel_to_toe_s: float         # heel strike to forefoot contact
    step_width_m: float          # lateral distance between left and right foot lines
    level_db: float              # heel-strike level, dB SPL at 1 m
    footwear: str                # "hard" | "sneaker" | "soft"
    timbre_seed: int             # seeds this person's footstep timbre (the audio subsystem's draw)
    colors: dict                 # "skin", "hair", "top", "bottom", "shoes" -> (r, g, b) in 0..1

    @property
    def step_length_m(self) -> float:
        return self.speed_mps / self.cadence_sps

    def to_dict(self) -> dict:
        d = asdict(self)
        d["colors"] = {k: list(v) for k, v in self.colors.items()}
        d["step_length_m"] = self.step_length_m
        return d


def _cloth(rng: np.random.Generator) -> tuple[float, float, float]:
    h, s, v = rng.uniform(0, 1), rng.uniform(0.05, 0.8), rng.uniform(0.12, 0.9)
    r, g, b = (round(float(c), 4) for c in colorsys.hsv_to_rgb(h, s, v))
    return r, g, b


def draw_individual(person: int, cfg: WalkerConfig, rng: np.random.Generator) -> Individual:
    """Draw person ``person`` from the population in ``cfg`` using ``rng`` only."""
    u = lambda pair: float(rng.uniform(*pair))
    height = u(cfg.height_range_m)
    speed = u(cfg.speed_range_mps)
    step = u(cfg.step_length_factor_range) * height
    # Cadence = speed / step length, kept within what people do (90–120 steps/min, FACTS.md).
    cadence = float(np.clip(speed / step, 1.5, 2.0))
    return Individual(
        id=person, height_m=height, girth=u(cfg.girth_range), speed_mps=speed, cadence_sps=cadence,
        stride_cv=u(cfg.stride_cv_range), asymmetry=u(cfg.asymmetry_range),
        heel_to_toe_s=u(cfg.heel_to_toe_range_s), step_width_m=float(rng.uniform(0.08, 0.14)),
        level_db=u(cfg.level_range_db), footwear=str(cfg.footwear[int(rng.integers(len(cfg.footwear)))]),
        timbre_seed=int(rng.integers(2**31)),
        colors={"skin": SKIN_TONES[int(rng.integers(len(SKIN_TONES)))],
                "hair": HAIR_TONES[int(rng.integers(len(HAIR_TONES)))],
                "top": _cloth(rng), "bottom": _cloth(rng), "shoes": _cloth(rng)})
