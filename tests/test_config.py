"""Configuration: presets, overrides, ranges, randomized draws, cross-field checks."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from avsim.config import SECTIONS, ConfigError, SceneConfig, list_presets, load_scene
from avsim.rng import stream


def test_default_preset_is_the_papers_rig(lab_cfg):
    c = lab_cfg
    assert (c.room.length_x_m, c.room.width_y_m, c.room.height_z_m) == (4.5, 3.5, 3.0)
    assert c.room.bounds_m == ((-2.25, -1.75, 0.0), (2.25, 1.75, 3.0))
    assert (c.mics.radius_m, c.mics.fs_hz) == (0.5, 48000)
    assert (c.camera.width_px, c.camera.height_px, c.camera.fps, c.camera.hfov_deg) == (1280, 720, 20, 90)
    assert (c.lidar.beams, c.lidar.vfov_deg, c.lidar.rate_hz) == (64, 45.0, 10.0)


def test_every_field_declares_what_is_allowed():
    """Numbers have a [lo, hi] range; strings are free only where they are paths or names; structured
    values (lists of tables) have a check."""
    for section, cls in SECTIONS.items():
        for f in dataclasses.fields(cls):
            meta = f.metadata
            ok = isinstance(f.default, (bool, str)) or meta.get("choices") is not None or (
                meta.get("lo") is not None and meta.get("hi") is not None) or meta.get("check") is not None
            assert ok, f"{section}.{f.name} has no range or choices"


@pytest.mark.parametrize("text, words", [
    ("room.nonsense=1", ["room.nonsense", "unknown field", "length_x_m"]),
    ("nosection.x=1", ["unknown section", "room"]),
    ("room.length_x_m=0.5", ["room.length_x_m", "out of range", "[1.5, 30.0]"]),
    ("mics.fs_hz=12345", ["mics.fs_hz", "choose one of"]),
    ("room.height_z_m=\"tall\"", ["room.height_z_m", "expected a number"]),
    ("walkers.speed_range_mps=[1.4, 1.0]", ["walkers.speed_range_mps", "low <= high"]),
    ("mics.radius_m=1.9", ["mic 1", "outside the room"]),
    ("camera.height_m=3.5", ["camera", "outside the room"]),
    ("room.width_y_m=2.2", ["too small to walk around the rig"]),
])
def test_bad_overrides_name_the_field(text, words):
    with pytest.raises(ConfigError) as err:
        load_scene("pedaware-lab", [text])
    for w in words:
        assert w in str(err.value)


def test_override_applies_and_parses_toml_values():
    cfg = load_scene("pedaware-lab", ["room.length_x_m=5", "room.wall_material=brickwork",
                                      "walkers.footwear=['hard']"]).draw(np.random.default_rng(0))
    assert cfg.room.length_x_m == 5.0 and isinstance(cfg.room.length_x_m, float)
    assert cfg.room.wall_material == "brickwork"
    assert cfg.walkers.footwear == ("hard",)


def test_unknown_scene_lists_presets():
    with pytest.raises(ConfigError) as err:
        load_scene("no-such-room")
    assert "pedaware-lab" in str(err.value) and "randomized" in str(err.value)


def test_presets_all_load():
    assert {"pedaware-lab", "randomized"} <= set(list_presets())
    for name in list_presets():
        load_scene(name).draw(np.random.default_rng(0))


def test_randomized_draws_stay_in_range_and_vary():
    spec = load_scene("randomized")
    assert spec.is_random
    cfgs = [spec.draw(stream(3, "session", i, "config")) for i in range(300)]
    assert all(isinstance(c, SceneConfig) for c in cfgs)  # each draw was built and validated
    for section, values in spec.sections.items():
        for name, value in values.items():
            if not isinstance(value, dict):
                continue
            drawn = [getattr(getattr(c, section), name) for c in cfgs]
            assert len({repr(d) for d in drawn}) > 1, f"{section}.{name} never varies"
            kind, args = next(iter(value.items()))
            if kind in ("uniform", "loguniform", "randint"):
                assert min(drawn) >= args[0] and max(drawn) <= args[1], f"{section}.{name}"
            if kind == "choice":
                assert {repr(d) for d in drawn} <= {repr(a) if not isinstance(a, list) else
                                                   repr(tuple(a)) for a in args}


def test_same_stream_same_draws_and_streams_are_independent():
    a = stream(5, "session", 2, "walk").standard_normal(4)
    b = stream(5, "session", 2, "walk").standard_normal(4)
    c = stream(5, "session", 2, "gait/0").standard_normal(4)
    d = stream(5, "session", 3, "walk").standard_normal(4)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c) and not np.allclose(a, d)
