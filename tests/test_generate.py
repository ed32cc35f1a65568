"""The real ``avsim generate`` command: layout, determinism, workers, resume, bad input, preview."""

from __future__ import annotations

import ast
import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from avsim.io.files import read_csv, sha256
from conftest import SENSORS_OFF, TINY, run_cli


def _files(root):
    return {p.relative_to(root).as_posix(): p.read_bytes()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _manifest_without_command(root):
    data = json.loads((root / "dataset.json").read_text())
    data.pop("command")
    return data


def gen(out, *extra, seed="5", people="3", minutes="0.5"):
    return run_cli("generate", "--people", people, "--minutes", minutes, "--seed", seed,
                   "--out", str(out), "--quiet", *SENSORS_OFF, *extra)


def test_layout_and_manifest(motion_dataset):
    data = json.loads((motion_dataset / "dataset.json").read_text())
    assert data["seed"] == 7 and data["schema_version"] == 2
    assert [s["id"] for s in data["sessions"]] == ["session_000", "session_001"]
    assert all(s["duration_s"] == 360.0 and s["walkers"] == 1 for s in data["sessions"])
    for rel, digest in data["files"].items():
        assert sha256(motion_dataset / rel) == digest
    meta = json.loads((motion_dataset / "session_000" / "meta.json").read_text())
    assert meta["room"]["bounds_m"] == [[-2.25, -1.75, 0.0], [2.25, 1.75, 3.0]]
    assert np.array(meta["mics"]["positions_m"]).shape == (4, 3)
    assert np.array(meta["camera"]["world_from_camera"]).shape == (4, 4)
    assert len(meta["lidar"]["beam_altitude_deg"]) == 64
    tr = read_csv(motion_dataset / "session_000" / "trajectory.csv")
    assert tr["t_s"][-1] == 360.0 and np.allclose(np.diff(tr["t_s"]), 0.01)
    assert {"walker", "t_s", "x", "y", "z", "l", "w", "h", "yaw"} <= set(tr)
    # each person is distinct
    w0 = meta["walkers"][0]
    w1 = json.loads((motion_dataset / "session_001" / "meta.json").read_text())["walkers"][0]
    assert w0["person"] == 0 and w1["person"] == 1 and w0["height_m"] != w1["height_m"]


def test_another_seed_writes_other_walks(tmp_path):
    """(The same seed writes the same bytes whatever the workers: test_dataset's
    test_workers_do_not_change_the_files, with every sensor on.)"""
    gen(tmp_path / "a")
    fa = _files(tmp_path / "a")
    gen(tmp_path / "c", seed="6")
    fc = _files(tmp_path / "c")
    assert fc["session_000/trajectory.csv"] != fa["session_000/trajectory.csv"]
    assert fc["session_000/footsteps.csv"] != fa["session_000/footsteps.csv"]


def test_concurrent_walkers_share_a_session(crowd_dataset):
    data = json.loads((crowd_dataset / "dataset.json").read_text())
    assert len(data["sessions"]) == 1 and data["sessions"][0]["walkers"] == 3
    tr = read_csv(crowd_dataset / "session_000" / "trajectory.csv")
    assert set(np.unique(tr["walker"])) == {0, 1, 2}


def test_resume_redoes_only_what_is_missing(tmp_path):
    out = tmp_path / "ds"
    gen(out)
    before = _files(out)
    shutil.rmtree(out / "session_001")
    (out / "dataset.json").unlink()
    (out / ".partial" / "session_002").mkdir(parents=True)  # a session killed mid-write
    (out / ".partial" / "session_002" / "junk").write_text("half")
    mtime = (out / "session_000" / "meta.json").stat().st_mtime_ns
    gen(out, "--resume")
    assert (out / "session_000" / "meta.json").stat().st_mtime_ns == mtime  # not redone
    after = _files(out)
    assert after.keys() == before.keys()
    for k in before:
        if k != "dataset.json":
            assert after[k] == before[k], k
    proc = run_cli("generate", "--people", "3", "--minutes", "0.5", "--seed", "9", "--out", str(out),
                   "--resume", "--quiet", *SENSORS_OFF, check=False)
    assert proc.returncode == 2 and "other settings" in proc.stderr and "seed" in proc.stderr


def test_overwrite_replaces(tmp_path):
    out = tmp_path / "ds"
    gen(out)
    gen(out, "--overwrite", seed="8")
    assert json.loads((out / "dataset.json").read_text())["seed"] == 8


@pytest.mark.parametrize("args, words", [
    (["--minutes", "0"], ["--minutes", "> 0"]),
    (["--minutes", "-2"], ["--minutes"]),
    (["--people", "0"], ["--people", ">= 1"]),
    (["--scene", "no-such-room"], ["unknown scene", "pedaware-lab"]),
    (["--set", "room.bogus=3"], ["room.bogus", "unknown field"]),
    (["--set", "mics.radius_m=1.9"], ["outside the room"]),
    (["--set", "camera.x_m=2.4"], ["camera", "outside the room"]),
    (["--set", "room.length_x_m=2.0"], ["too small to walk"]),
    (["--concurrent", "0"], ["--concurrent"]),
])
def test_bad_input_exits_2_and_writes_nothing(tmp_path, args, words):
    out = tmp_path / "never"
    # argparse keeps the last of a repeated option, so the case's values override these
    proc = run_cli("generate", "--out", str(out), "--quiet", "--people", "1", "--minutes", "0.5",
                   *args, check=False)
    assert proc.returncode == 2, proc.stderr
    for w in words:
        assert w in proc.stderr
    assert not out.exists()


def test_existing_output_needs_a_flag(tmp_path):
    out = tmp_path / "ds"
    out.mkdir()
    (out / "mine.txt").write_text("precious")
    proc = run_cli("generate", "--people", "1", "--minutes", "0.5", "--out", str(out), "--quiet",
                   check=False)
    assert proc.returncode == 2 and "--overwrite" in proc.stderr
    proc = run_cli("generate", "--people", "1", "--minutes", "0.5", "--out", str(out), "--quiet",
                   "--overwrite", check=False)
    assert proc.returncode == 2 and "refusing" in proc.stderr  # not an avsim output: never deleted
    assert sorted(p.name for p in out.iterdir()) == ["mine.txt"]


def test_preview_writes_a_map(motion_dataset, tmp_path):
    proc = run_cli("preview", str(motion_dataset), "--out", str(tmp_path / "pv"))
    pngs = sorted((tmp_path / "pv").glob("*.png"))
    assert [p.name for p in pngs] == ["session_000_map.png", "session_001_map.png"]
    from PIL import Image

    with Image.open(pngs[0]) as im:
        assert im.size[0] > 600 and im.size[1] > 400
        colours = np.asarray(im.convert("RGB")).reshape(-1, 3)
    assert len(np.unique(colours, axis=0)) > 50  # a drawing, not a blank canvas
    assert str(pngs[0]) in proc.stdout


def test_space_estimate_covers_what_a_session_writes(tiny_dataset):
    from avsim.config import SceneSpec
    from avsim.generate import estimate_bytes, session_config

    data = json.loads((tiny_dataset / "dataset.json").read_text())
    spec = SceneSpec(data["scene"], data["scene_spec"], "")
    for i, s in enumerate(data["sessions"]):
        root = tiny_dataset / s["dir"]
        written = sum(p.stat().st_size for p in root.rglob("*")
                      if p.suffix in (".wav", ".jpg", ".png", ".npz"))
        est = estimate_bytes(session_config(spec, data["seed"], i), s["duration_s"])
        assert written <= est <= 2 * written


def test_a_run_that_cannot_fit_on_the_disk_is_refused(tmp_path):
    out = tmp_path / "huge"
    # 9 sessions of a day at native rates: ~1.4e13 bytes of LIDAR scans alone
    proc = run_cli("generate", "--people", "9", "--minutes", "1440", "--out", str(out), "--quiet",
                   check=False)
    assert proc.returncode == 2, proc.stderr
    assert "GB free" in proc.stderr and "samples.sensors=samples" in proc.stderr
    assert not out.exists()


# Records every module imported for the first time off the main thread, then runs the real command line.
_IMPORT_WATCH = """
import sys, threading
seen = set()
class Watch:
    def find_spec(self, name, path=None, target=None):
        if threading.current_thread() is not threading.main_thread():
            seen.add(name.split(".")[0])
sys.meta_path.insert(0, Watch())
from avsim.cli import main
rc = main(sys.argv[1:])
print(sorted(seen))
sys.exit(rc)
"""


def test_libraries_are_imported_before_the_sensor_threads_start(tmp_path):
    """Two threads importing scipy for the first time at once can get a half-initialised module
    (ImportError: cannot import name 'PytestTester' from partially initialized module ...): it failed a
    CI run. The audio and camera threads must find every library already imported."""
    proc = subprocess.run([sys.executable, "-c", _IMPORT_WATCH, "generate", "--people", "1", "--minutes",
                           "0.1", "--seed", "3", "--out", str(tmp_path / "ds"), "--quiet", *TINY,
                           "--workers", "1"], capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr
    first_imported_in_threads = ast.literal_eval(proc.stdout.strip().splitlines()[-1])
    assert set(first_imported_in_threads) <= {"avsim"}, first_imported_in_threads


def test_progress_counts_simulated_seconds_of_every_sensor(tmp_path):
    """The bar's total is duration x sensors per session; sensors' fractions move it; a finished session
    counts whole; the run prints the final count."""
    from avsim.generate import Progress, make_request

    req = make_request(tmp_path / "x", 2, 0.1, seed=1, sets=["lidar.enabled=false"])
    bar = Progress(False, req, [0, 1])
    assert bar.total == 2 * 2 * 6.0  # 2 sessions x (audio, camera) x 6 s
    bar.report(0, "audio", 0.5)
    bar.report(0, "audio", 0.25)  # never backwards
    bar.report(1, "camera", 1.0)
    assert sum(bar.fraction.values()) * bar.duration == 0.5 * 6 + 6
    bar.finished(0)
    assert sum(bar.fraction.values()) * bar.duration == 3 * 6.0
    p = run_cli("generate", "--people", "2", "--minutes", "0.1", "--seed", "1", "--out", str(tmp_path / "ds"),
                "--workers", "2", *SENSORS_OFF)
    assert "sessions 2/2" in p.stdout and "12/12 simulated s" in p.stdout  # no sensor: the labels count once


def test_the_python_api_writes_what_the_command_writes(tmp_path):
    """avsim.generate_dataset(out, people=…, values={…}) = avsim generate --people … --set …, byte for byte
    (the manifest's command line apart); its errors name the parameter and write nothing."""
    import avsim
    from avsim.config import ConfigError, load_scene

    gen(tmp_path / "cli", "--set", "audio.snr_db=15", seed="11", people="2", minutes="0.1")
    values = {**{s.split("=")[0]: s.split("=")[1] == "true" for s in SENSORS_OFF[1::2]}, "audio.snr_db": 15}
    manifest = avsim.generate_dataset(tmp_path / "api", people=2, minutes=0.1, seed=11,
                                      scene=load_scene("pedaware-lab"), values=values)
    assert manifest["command"].startswith("avsim.generate_dataset(")
    a, b = _files(tmp_path / "cli"), _files(tmp_path / "api")
    assert a.keys() == b.keys()
    assert [k for k in a if a[k] != b[k]] == ["dataset.json"]
    assert _manifest_without_command(tmp_path / "cli") == _manifest_without_command(tmp_path / "api")
    for kwargs, word in (({"people": 0}, "people"), ({"minutes": -1}, "minutes"), ({"seed": -3}, "seed"),
                         ({"scene": "no-such-room"}, "scene"), ({"values": {"audio.snr_db": "loud"}}, "audio.snr_db")):
        with pytest.raises(ConfigError, match=f"^{word}\\b") as err:  # the parameter, not a command-line flag
            avsim.generate_dataset(tmp_path / "bad", **kwargs)
        assert "--" not in str(err.value)
        assert not (tmp_path / "bad").exists()
