"""What a fit has found so far: each value with its evidence and spread, the scene it makes, and the small
helpers every part of the fit shares."""

from __future__ import annotations

import dataclasses

import numpy as np

from ..rng import fixed

BASE_PRESET = "pedaware-lab"


def median_or_none(values) -> float | None:
    v = [float(x) for x in values if x is not None]
    return float(np.median(v)) if v else None


#: The smallest half-width ``--spread`` gives a value, by what it is (about twice the worst error of the
#: recovery table, bench/results/fit_recovery_2026-12-23.md): metres, degrees, dB.
SPREAD_FLOOR = {"m": 0.01, "deg": 0.1, "db": 0.1}


def spread(values, kind: str) -> float:
    """Half-width of a value's range: twice the sessions' standard deviation, at least its floor."""
    v = [float(x) for x in values if x is not None]
    sd = float(np.std(v, ddof=1)) if len(v) >= 2 else 0.0
    return round(max(SPREAD_FLOOR[kind], 2 * sd), 3)


class Fitted:
    """The fitted values as they are found: each with the measurement behind it and its spread."""

    def __init__(self) -> None:
        self.scene: dict[str, dict] = {}
        self.why: dict[str, str] = {}
        self.unc: dict[str, float | list] = {}  # a number's half-width, or a category's alternatives
        self.missing: list[str] = []
        #: values the later calibrations simulate with but the scene does not state ("section.field": value)
        self.calibration: dict = {}

    def put(self, section: str, field: str, value, text: str, spread: float | list | None = None) -> None:
        self.scene.setdefault(section, {})[field] = value
        self.why[f"{section}.{field}"] = text
        if spread is not None:
            self.unc[f"{section}.{field}"] = spread


def twin_so_far(fit: Fitted, extra: dict | None = None):
    """The base preset with every value fitted so far (and ``extra``, and the values only calibrations use,
    :attr:`Fitted.calibration`): the scene the engine calibrates in."""
    from avsim.config import load_scene

    return load_scene(BASE_PRESET).with_values(
        {**fit.calibration, **{f"{sec}.{k}": v for sec, fields in fit.scene.items() for k, v in fields.items()},
         **(extra or {})})


def twin_config(fit: Fitted, extra: dict | None = None):
    """:func:`twin_so_far`'s drawn config (the draw no fit varies)."""
    return twin_so_far(fit, extra).draw(fixed("fit.base"))


def field_bounds(config_class) -> dict[str, tuple]:
    """{field: (lo, hi)} of a config dataclass's ranged fields (:func:`avsim.config.core.param`)."""
    return {f.name: (f.metadata.get("lo"), f.metadata.get("hi")) for f in dataclasses.fields(config_class)}


def base_config():
    """The base preset's drawn config (the draw no fit varies)."""
    return twin_config(Fitted())
