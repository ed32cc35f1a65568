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
    ("camera.k1=-0.4", ["camera.k1", "k1 = -0.4", "cannot be inverted", "camera.hfov_deg = 90"]),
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


@pytest.mark.parametrize("k1", [-0.4, -0.3, -0.2, -0.1, -0.06, 0.06, 0.2, 0.5])
def test_lens_check_refuses_exactly_what_the_renderer_cannot_invert(k1):
    """The config check (a 33 × 33 pixel grid) and the renderer's remap (every pixel) agree."""
    from avsim.geometry import camera_matrix, distortion_coeffs
    from avsim.sensors.camera_sensor import lens_map

    spec = load_scene("pedaware-lab", ["camera.width_px=320", "camera.height_px=180"])
    cfg = spec.draw(np.random.default_rng(0))
    cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, k1=k1))
    try:
        lens_map(camera_matrix(cfg), 320, 180, distortion_coeffs(cfg.camera))
        renderer_ok = True
    except ValueError:
        renderer_ok = False
    from avsim.config.checks import check_lens

    try:
        check_lens(cfg)
        check_ok = True
    except ConfigError:
        check_ok = False
    assert check_ok == renderer_ok


def test_a_random_draw_that_cannot_be_simulated_is_drawn_again():
    """k1 ~ U(-0.45, 0): at 90° most of that range folds rays over (the renderer cannot invert it), so
    those draws are redrawn; every returned config passes the lens check; the same generator state
    gives the same config; a distribution with nothing simulable left is an error naming the scene."""
    from avsim.config import MAX_REDRAWS
    from avsim.config.checks import check_lens

    spec = load_scene("pedaware-lab", ["camera.k1={uniform=[-0.45, 0.0]}"])
    k1 = []
    for i in range(40):
        cfg = spec.draw(np.random.default_rng(i))
        check_lens(cfg)
        k1.append(cfg.camera.k1)
        assert cfg == spec.draw(np.random.default_rng(i))
    first = [np.random.default_rng(i).uniform(-0.45, 0.0) for i in range(40)]
    assert min(first) < -0.3 and min(k1) > -0.3  # the folding part of the range was drawn, then replaced
    kept = [a for a, b in zip(first, k1) if a == b]
    assert kept and all(a > -0.3 for a in kept)  # a first draw that passes is what the session gets
    with pytest.raises(ConfigError, match=f"none of {MAX_REDRAWS + 1} draws"):
        load_scene("pedaware-lab", ["camera.k1={uniform=[-0.5, -0.45]}"]).draw(np.random.default_rng(0))


def test_a_footstep_bank_without_wavs_is_refused_before_anything_runs(tmp_path):
    from conftest import run_cli

    (tmp_path / "bank").mkdir()
    (tmp_path / "bank" / "notes.txt").write_text("not audio")
    with pytest.raises(ConfigError, match="audio.footstep_bank_dir"):
        load_scene("pedaware-lab", [f"audio.footstep_bank_dir='{tmp_path / 'bank'}'"]).draw(np.random.default_rng(0))
    proc = run_cli("generate", "--people", "1", "--minutes", "0.05", "--out", str(tmp_path / "out"), "--quiet",
                   "--set", f"audio.footstep_bank_dir='{tmp_path / 'bank'}'", check=False)
    assert proc.returncode == 2 and "audio.footstep_bank_dir" in proc.stderr
    assert not (tmp_path / "out").exists()
    proc = run_cli("generate", "--people", "1", "--minutes", "0.05", "--out", str(tmp_path / "out"), "--quiet",
                   "--set", "camera.k1=-0.4", check=False)
    assert proc.returncode == 2 and "cannot be inverted" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "out").exists()


def test_a_plain_checkout_that_is_not_installed_loads_its_scenes_and_footsteps(tmp_path):
    """Without the installed package mapping (no site: no editable finder), the checkout's scenes/ and
    footsteps/ are used; without those folders the error says to install the project."""
    import os
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    site = os.path.dirname(os.path.dirname(np.__file__))  # numpy's site-packages, without its .pth finders
    code = ("import sys; sys.path[:0] = [sys.argv[1], sys.argv[2]]; import numpy as np, avsim; "
            "from avsim.config import load_scene, list_presets; "
            "from avsim.sensors.acoustics.footsteps import load_preset; "
            "print(avsim.__file__); print(len(list_presets())); "
            "print(load_scene('pedaware-lab').draw(np.random.default_rng(0)).room.length_x_m); "
            "print(load_preset('sneaker', 'concrete').duration_s)")
    plain = tmp_path / "checkout"
    for name in ("avsim", "scenes", "footsteps"):
        shutil.copytree(root / name, plain / name, ignore=shutil.ignore_patterns("__pycache__"))
    out = subprocess.run([sys.executable, "-S", "-c", code, str(plain), site], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.split()
    assert lines[0] == str(plain / "avsim" / "__init__.py") and int(lines[1]) == len(list_presets())
    assert float(lines[2]) == 4.5 and float(lines[3]) > 0
    # the command line too, the student's commands (avsim.train, from train/) included
    shutil.copytree(root / "train", plain / "train", ignore=shutil.ignore_patterns("__pycache__"))
    cli = "import sys; sys.path[:0] = [sys.argv[1], sys.argv[2]]; sys.argv[1:] = ['train', '--help']; " \
          "from avsim.cli import main; main()"
    out = subprocess.run([sys.executable, "-S", "-c", cli, str(plain), site], capture_output=True, text=True)
    assert out.returncode == 0 and "--settings" in out.stdout, out.stderr
    shutil.rmtree(plain / "scenes")
    out = subprocess.run([sys.executable, "-S", "-c", code, str(plain), site], capture_output=True, text=True)
    assert out.returncode != 0 and "install the project" in out.stderr


def test_the_varied_dark_lab_changes_only_the_dark_sessions_frames(tmp_path):
    """pedaware-lab-varied-dark draws the dark camera per session and nothing else: with the same seed its light
    sessions, every session's sounds and samples are the lab's bytes, and its dark frames differ."""
    import json

    from conftest import tiny

    for scene in ("pedaware-lab", "pedaware-lab-varied-dark"):
        tiny(tmp_path / scene, "--scene", scene, "--set", "camera.lighting=random", "--set", "lidar.enabled=false",
             people="4", minutes="0.05")
    lab, varied = tmp_path / "pedaware-lab", tmp_path / "pedaware-lab-varied-dark"
    kinds = set()
    for s in sorted(lab.glob("session_*")):
        v = varied / s.name
        dark = json.loads((v / "meta.json").read_text())["camera"]["lighting"] == "dark"
        kinds.add(dark)
        for name in ("audio.wav", "samples.csv", "trajectory.csv", "footsteps.csv"):
            assert (s / name).read_bytes() == (v / name).read_bytes(), (s.name, name)
        frames = sorted(p.name for p in (s / "camera").glob("*.jpg"))
        same = [(s / "camera" / f).read_bytes() == (v / "camera" / f).read_bytes() for f in frames]
        assert frames and (not any(same) if dark else all(same)), (s.name, dark)
    assert kinds == {True, False}  # light and dark sessions both drawn
