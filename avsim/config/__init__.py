"""Scene configuration: frozen dataclasses per subsystem, TOML presets, ``--set`` overrides.

A *preset* (``scenes/<name>.toml``) is a :class:`SceneSpec`: per section, each field either a value or a
distribution (``{uniform = [lo, hi]}``, ``{normal = [mean, sd]}``, ``{loguniform = [lo, hi]}``,
``{choice = [a, b, ...]}``, ``{randint = [lo, hi]}``) that is drawn once per session. Drawing gives a
:class:`SceneConfig`, every value checked against its field's allowed range.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..rng import fixed
from .audio import AudioConfig, MicArrayConfig
from .camera import CameraConfig
from .core import ConfigError, DatasetError, build, check_value, to_dict
from .lidar import LidarConfig
from .occluders import OccluderConfig, draw_occluders
from .room import RoomConfig
from .samples import SamplesConfig
from .walkers import WalkerConfig

__all__ = ["AudioConfig", "CameraConfig", "ConfigError", "DatasetError", "LidarConfig", "MicArrayConfig",
           "OccluderConfig", "RoomConfig", "SamplesConfig", "SceneConfig", "SceneSpec", "WalkerConfig",
           "list_presets", "load_scene"]

DEFAULT_SCENE = "pedaware-lab"
DISTRIBUTIONS = ("uniform", "normal", "loguniform", "choice", "randint")


@dataclass(frozen=True)
class SceneConfig:
    """Everything one session is simulated from (after any random draws)."""

    room: RoomConfig = field(default_factory=RoomConfig)
    mics: MicArrayConfig = field(default_factory=MicArrayConfig)
    audio: AudioConfig = field(default_factory=AudioConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    walkers: WalkerConfig = field(default_factory=WalkerConfig)
    samples: SamplesConfig = field(default_factory=SamplesConfig)
    occluders: OccluderConfig = field(default_factory=OccluderConfig)

    def to_dict(self) -> dict:
        return to_dict(self)


SECTIONS: dict[str, type] = {f.name: f.default_factory for f in dataclasses.fields(SceneConfig)}  # type: ignore[misc]


def _fields(section: str) -> dict[str, dataclasses.Field]:
    return {f.name: f for f in dataclasses.fields(SECTIONS[section])}


def _check_distribution(name: str, f: dataclasses.Field, dist: dict) -> None:
    if len(dist) != 1 or next(iter(dist)) not in DISTRIBUTIONS:
        raise ConfigError(f"{name}: a distribution is one of {{{', '.join(DISTRIBUTIONS)}}} = [...],"
                          f" got {dist!r}")
    kind, args = next(iter(dist.items()))
    if not isinstance(args, list) or not args:
        raise ConfigError(f"{name}: {kind} needs a list of parameters, got {args!r}")
    if kind == "choice":
        for v in args:
            check_value(name, f, v)
        return
    if len(args) != 2 or not all(isinstance(a, (int, float)) and not isinstance(a, bool)
                                 for a in args):
        raise ConfigError(f"{name}: {kind} needs two numbers, got {args!r}")
    if kind == "normal":
        if args[1] < 0:
            raise ConfigError(f"{name}: normal needs sd >= 0, got {args[1]}")
        check_value(name, f, args[0])  # the mean must be allowed; draws are clipped to the range
        return
    if args[0] > args[1]:
        raise ConfigError(f"{name}: {kind} needs low <= high, got {args!r}")
    if kind == "loguniform" and args[0] <= 0:
        raise ConfigError(f"{name}: loguniform needs low > 0, got {args!r}")
    for a in args:  # both ends must be allowed values, so every draw is
        check_value(name, f, int(a) if kind == "randint" else a)


def _draw(f: dataclasses.Field, dist: dict, rng: np.random.Generator) -> Any:
    kind, args = next(iter(dist.items()))
    if kind == "choice":
        return copy.deepcopy(args[int(rng.integers(len(args)))])
    if kind == "uniform":
        return float(rng.uniform(args[0], args[1]))
    if kind == "loguniform":
        return float(math.exp(rng.uniform(math.log(args[0]), math.log(args[1]))))
    if kind == "randint":
        return int(rng.integers(int(args[0]), int(args[1]) + 1))
    value = float(rng.normal(args[0], args[1]))
    lo, hi = f.metadata.get("lo"), f.metadata.get("hi")
    return float(np.clip(value, -np.inf if lo is None else lo, np.inf if hi is None else hi))


def parse_override(text: str) -> tuple[str, str, Any]:
    """``section.field=value`` → (section, field, value); the value is read as TOML, else a string."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not raw.strip():
        raise ConfigError(f"--set {text!r}: expected section.field=value")
    section, dot, name = key.partition(".")
    if not dot or section not in SECTIONS:
        raise ConfigError(f"--set {key}: unknown section {section!r}; sections are "
                          + ", ".join(SECTIONS))
    if name not in _fields(section):
        raise ConfigError(f"--set {key}: unknown field; known fields of [{section}] are "
                          + ", ".join(sorted(_fields(section))))
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return section, name, value


#: Random draws of a scene that fail its checks are drawn again, at most this many times.
MAX_REDRAWS = 20


@dataclass(frozen=True)
class SceneSpec:
    """A preset with its overrides: per section, values or distributions (plain data)."""

    name: str
    sections: dict
    description: str = ""

    @property
    def is_random(self) -> bool:
        return any(isinstance(v, dict) for sec in self.sections.values() for v in sec.values())

    def with_overrides(self, overrides: list[str]) -> SceneSpec:
        """The spec with ``--set section.field=value`` overrides (values read as TOML)."""
        values = {}
        for text in overrides:
            section, name, value = parse_override(text)
            values[f"{section}.{name}"] = value
        return self.with_values(values)

    def with_values(self, values: dict[str, Any]) -> SceneSpec:
        """The spec with ``{"section.field": value}`` set (Python values: a number, a string, a list, or a
        distribution table); a ConfigError names an unknown or bad one."""
        sections = copy.deepcopy(self.sections)
        for key, value in values.items():
            section, dot, name = str(key).partition(".")
            if not dot or not name:
                raise ConfigError(f"{key}: expected section.field, e.g. audio.snr_db")
            sections.setdefault(section, {})[name] = value
        spec = SceneSpec(self.name, sections, self.description)
        spec.validate()
        return spec

    def validate(self) -> None:
        """Check every value and distribution; a fixed spec is also drawn and cross-checked."""
        for section, values in self.sections.items():
            if section not in SECTIONS:
                raise ConfigError(f"[{section}]: unknown section; sections are " + ", ".join(SECTIONS))
            fields = _fields(section)
            for name, value in values.items():
                if name not in fields:
                    raise ConfigError(f"{section}.{name}: unknown field; known fields of [{section}]"
                                      " are " + ", ".join(sorted(fields)))
                if isinstance(value, dict):
                    _check_distribution(f"{section}.{name}", fields[name], value)
                else:
                    check_value(f"{section}.{name}", fields[name], value)
        if not self.is_random:
            self.draw(fixed("validate"))

    def draw(self, rng: np.random.Generator) -> SceneConfig:
        """One session's config: each distribution drawn in a fixed (sorted) order. A random draw that
        cannot be simulated (:func:`avsim.config.checks.check_scene`: e.g. a lens that folds rays over at
        a wide field of view) is drawn again from the same generator, up to :data:`MAX_REDRAWS` times:
        the distributions are truncated to what can be simulated; a fixed scene fails at once."""
        from .checks import check_scene

        for attempt in range(MAX_REDRAWS + 1):
            parts = {}
            for section, cls in SECTIONS.items():
                fields = _fields(section)
                values = {}
                for name in sorted(self.sections.get(section, {})):
                    value = self.sections[section][name]
                    values[name] = _draw(fields[name], value, rng) if isinstance(value, dict) else value
                parts[section] = build(cls, values, section)
            cfg = SceneConfig(**parts)
            try:
                check_scene(cfg)
                break
            except ConfigError as exc:
                if not self.is_random:
                    raise
                if attempt == MAX_REDRAWS:
                    raise ConfigError(f"{self.name}: none of {MAX_REDRAWS + 1} draws can be simulated; "
                                      f"the last: {exc}") from None
        if cfg.occluders.count:  # the session's occluders, from a child of the config stream
            drawn = draw_occluders(cfg, rng.spawn(1)[0])
            # (each drawn one already passed occluder_conflict against the placed and earlier drawn ones)
            cfg = dataclasses.replace(cfg, occluders=dataclasses.replace(cfg.occluders, drawn=drawn))
        return cfg


def _preset_dir():
    from ..resources import data_dir

    return data_dir("avsim.scenes", "scenes")


def list_presets() -> list[str]:
    return sorted(p.name[:-5] for p in _preset_dir().iterdir() if p.name.endswith(".toml"))


def _read_preset(name: str, seen: tuple = ()) -> dict:
    if name in seen:
        raise ConfigError(f"scene {name!r}: 'extends' forms a cycle: {' -> '.join(seen + (name,))}")
    path = Path(name)
    if name.endswith(".toml") and path.is_file():
        text = path.read_text()
    else:
        entry = _preset_dir() / f"{name}.toml"
        if "/" in name or not entry.is_file():
            raise ConfigError(f"scene {name!r}: unknown scene; presets are "
                              + ", ".join(list_presets()) + " (or give a path to a .toml file)")
        text = entry.read_text()
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"scene {name!r}: not valid TOML: {exc}") from None
    base = data.pop("extends", None)
    merged: dict = {}
    if base is not None:
        if not isinstance(base, str):
            raise ConfigError(f"scene {name!r}: extends must be a preset name")
        merged = _read_preset(base, seen + (name,))
    for key, value in data.items():
        if key in ("name", "description"):
            merged[key] = value
        elif isinstance(value, dict):
            merged.setdefault(key, {}).update(value)
        else:
            raise ConfigError(f"scene {name!r}: {key!r} must be a [section]; sections are "
                              + ", ".join(SECTIONS))
    return merged


def load_scene(name: str = DEFAULT_SCENE, overrides: list[str] | tuple[str, ...] = ()) -> SceneSpec:
    """Read a preset by name (or a path to a TOML file) and apply ``--set`` overrides."""
    data = _read_preset(name)
    description = str(data.pop("description", ""))
    data.pop("name", None)
    spec = SceneSpec(Path(name).stem if name.endswith(".toml") else name, data, description)
    spec.validate()
    return spec.with_overrides(list(overrides)) if overrides else spec
