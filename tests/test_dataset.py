"""Samples, the reader, verify, and generation that survives SIGKILL — with every sensor on (tiny rig)."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import avsim
from avsim.geometry import invert, transform
from conftest import TINY, run_cli, tiny


@pytest.fixture()
def full(tiny_dataset):
    return tiny_dataset


def _files(root):
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name != "dataset.json"}


def test_every_sensor_written_and_verified(full):
    s = avsim.open(full)[0]
    assert (s.dir / "audio.wav").is_file() and (s.dir / "camera.csv").is_file()
    assert (s.dir / "lidar.csv").is_file() and (s.dir / "samples.csv").is_file()
    proc = run_cli("verify", str(full))
    assert "intact" in proc.stdout


def test_samples_are_segments_with_labels_at_their_centre(full):
    ds = avsim.open(full)
    s = ds[0]
    smp = s.samples
    seg = s.meta["config"]["samples"]["segment_s"]
    n = int(math.floor(s.duration_s / seg + 1e-9))
    assert np.array_equal(smp["sample"], np.arange(n))
    assert np.allclose(smp["t_center_s"] - smp["t_start_s"], seg / 2)
    fps, rate = s.meta["camera"]["fps"], s.meta["lidar"]["rate_hz"]
    assert (np.abs(smp["frame"] / fps - smp["t_center_s"]) <= 0.5 / fps + 1e-9).all()
    assert ((smp["scan"] / rate <= smp["t_center_s"] + 1e-9)
            & (smp["t_center_s"] < (smp["scan"] + 1) / rate)).all()
    # the label is the trajectory's box at the centre time, moved into the LIDAR frame
    tr = s.trajectory
    T = np.array(s.meta["lidar"]["world_from_lidar"])
    for row in (0, n // 2, n - 1):
        k = np.flatnonzero((tr["walker"] == 0) & np.isclose(tr["t_s"], smp["t_center_s"][row]))[0]
        world = np.array([tr["x"][k], tr["y"][k], tr["z"][k]])
        assert np.allclose(transform(invert(T), world), [smp["x"][row], smp["y"][row], smp["z"][row]],
                           atol=2e-6)
        assert np.isclose(smp["l"][row], tr["l"][k], atol=2e-6)
    # the energy mark: kept = energy at or above the session's mean
    assert np.array_equal(smp["kept"] > 0.5, smp["energy"] >= smp["energy"].mean())
    # in_fov agrees with the camera's own in-view flag for that frame
    fr = s.frames
    for row in range(n):
        j = np.flatnonzero(fr["frame"] == smp["frame"][row])[0]
        if abs(smp["t_center_s"][row] - fr["t_s"][j]) < 1e-9:
            assert bool(smp["in_fov"][row]) == bool(fr["w0_in_view"][j])


def test_reader_gives_arrays(full):
    ds = avsim.open(full)
    s = ds[0]
    row = 1
    assert s.audio_segment(row).shape == (int(0.4 * 16000), 4)
    assert s.image(int(s.samples["frame"][row])).shape == (54, 96, 3)
    assert s.mask(int(s.samples["frame"][row])).shape == (54, 96)
    scan = s.scan(int(s.samples["scan"][row]))
    assert scan.shape == (64, 512) and "instance" in scan.dtype.names
    both = ds.samples(split="train")
    assert set(np.unique(both["session"])) <= {0, 1} and (both["split"] == "train").all()


def test_split_blocks_are_contiguous():
    from avsim.config import load_scene
    from avsim.samples import segment_starts, split_labels

    cfg = load_scene("pedaware-lab").draw(np.random.default_rng(0))
    starts = segment_starts(360.0, 0.4)
    split = split_labels(cfg.samples, starts, np.random.default_rng(0))
    assert abs((split == "val").mean() - 0.2) < 0.01
    changes = np.count_nonzero(split[1:] != split[:-1])
    assert changes == 2 * 12 - 1  # 12 blocks of 30 s: train then val in each


def test_flipped_byte_fails_verify_naming_the_file(full, tmp_path):
    import shutil

    copy = tmp_path / "ds"
    shutil.copytree(full, copy)
    data = json.loads((copy / "dataset.json").read_text())
    for rel in ("session_000/audio.wav", "session_001/camera/000001.jpg", "session_000/samples.csv",
                "session_001/lidar/000000.npz"):
        assert rel in data["files"]
        p = copy / rel
        b = bytearray(p.read_bytes())
        b[len(b) // 2] ^= 0xFF
        p.write_bytes(bytes(b))
        proc = run_cli("verify", str(copy), check=False)
        assert proc.returncode != 0 and rel in proc.stderr
        b[len(b) // 2] ^= 0xFF
        p.write_bytes(bytes(b))
    assert run_cli("verify", str(copy)).returncode == 0


def test_verify_reports_paths_that_leave_the_dataset_without_opening_them(full, tmp_path, monkeypatch):
    import shutil

    from PIL import Image

    from avsim.io.verify import verify

    copy = tmp_path / "ds"
    shutil.copytree(full, copy)
    outside = tmp_path / "outside.png"
    Image.new("RGB", (96, 54)).save(outside)
    cam = copy / "session_000" / "camera.csv"
    lines = cam.read_text().splitlines()
    lines[1] = lines[1].replace(lines[1].split(",")[2], "../../outside.png", 1)
    cam.write_text("\n".join(lines) + "\n")
    data = json.loads((copy / "dataset.json").read_text())
    data["sessions"].append({**data["sessions"][0], "dir": "../.."})
    (copy / "dataset.json").write_text(json.dumps(data))
    opened = []
    real_open = Image.open
    monkeypatch.setattr(Image, "open", lambda p, *a, **k: opened.append(str(p)) or real_open(p, *a, **k))
    problems = verify(copy)
    assert any("session_000/camera.csv file: '../../outside.png' leaves" in p for p in problems), problems
    assert any("dataset.json sessions[2].dir: '../..' leaves" in p for p in problems), problems
    assert opened and not any("outside" in p for p in opened)
    proc = run_cli("verify", str(copy), check=False)
    assert proc.returncode != 0 and "leaves" in proc.stderr


def _kill_after_first_session(cmd: list[str], out) -> None:
    """Start ``cmd`` and SIGKILL its process group as soon as session_000 is complete."""
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and not (out / "session_000" / "meta.json").is_file():
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()


def test_sigkill_then_resume_equals_an_uninterrupted_run(full, tmp_path):
    out = tmp_path / "ds"
    cmd = [sys.executable, "-m", "avsim", "generate", "--people", "2", "--minutes", "0.1", "--seed",
           "3", "--out", str(out), "--quiet", *TINY]
    _kill_after_first_session(cmd, out)
    assert (out / "session_000").is_dir() and not (out / "session_001").exists()
    assert not (out / "dataset.json").exists()
    run_cli(*cmd[3:], "--resume")
    assert run_cli("verify", str(out)).returncode == 0
    assert _files(out) == _files(full)


def test_a_second_writer_is_refused_and_a_killed_run_leaves_no_stuck_lock(full, tmp_path):
    """Killed mid-run (its lock dies with it), then two --resume runs at once: one is refused with exit 2
    and touches nothing, the other completes the same dataset as an uninterrupted run."""
    out = tmp_path / "ds"
    cmd = [sys.executable, "-m", "avsim", "generate", "--people", "2", "--minutes", "0.1", "--seed",
           "3", "--out", str(out), "--quiet", *TINY]
    _kill_after_first_session(cmd, out)
    assert (out / ".avsim-lock").is_file() and not (out / "dataset.json").exists()
    runs = [subprocess.Popen([*cmd, "--resume"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            for _ in range(2)]
    results = sorted((p.wait(), p.stderr.read()) for p in runs)
    assert [rc for rc, _ in results] == [0, 2], results
    assert "another avsim process is writing it" in results[1][1]
    assert run_cli("verify", str(out)).returncode == 0
    assert _files(out) == _files(full)


def test_blas_and_openmp_threads_do_not_change_the_files(tmp_path):
    """Default 48 kHz audio, sessions long enough for BLAS to thread its products: OMP_NUM_THREADS 1, 2
    and 4 and a local Ray instance write the same bytes."""
    cmd = [sys.executable, "-m", "avsim", "generate", "--people", "2", "--minutes", "0.2", "--seed", "9",
           "--quiet", "--set", "camera.enabled=false", "--set", "lidar.enabled=false"]
    outs = []
    for threads in ("1", "2", "4"):
        env = {**os.environ, "OMP_NUM_THREADS": threads, "OPENBLAS_NUM_THREADS": threads}
        outs.append(tmp_path / f"t{threads}")
        subprocess.run([*cmd, "--out", str(outs[-1])], check=True, env=env)
    outs.append(tmp_path / "ray")
    subprocess.run([*cmd, "--out", str(outs[-1]), "--ray", "local", "--workers", "2"], check=True)
    files = [_files(o) for o in outs]
    assert len(files[0]) > 10 and all(f == files[0] for f in files[1:])


def test_a_schema_1_dataset_still_opens_verifies_and_exports(full, tmp_path):
    """The same dataset in the old layout (each scan a structured .npy, schema_version 1): the reader
    returns the same scans, verify passes, and the KITTI export writes the same clouds."""
    import shutil

    from avsim.io import kitti
    from avsim.io.files import sha256

    old = tmp_path / "old"
    shutil.copytree(full, old)
    data = json.loads((old / "dataset.json").read_text())
    for sdir in sorted(old.glob("session_*")):
        csv_path = sdir / "lidar.csv"
        text = csv_path.read_text()
        for npz in sorted((sdir / "lidar").glob("*.npz")):
            np.save(npz.with_suffix(".npy"), avsim.open(full)[int(sdir.name[-3:])].scan(int(npz.stem)))
            npz.unlink()
            rel = npz.relative_to(old).as_posix()
            del data["files"][rel]
            data["files"][rel[:-4] + ".npy"] = sha256(npz.with_suffix(".npy"))
        csv_path.write_text(text.replace(".npz", ".npy"))
        data["files"][csv_path.relative_to(old).as_posix()] = sha256(csv_path)
    data["schema_version"] = 1
    (old / "dataset.json").write_text(json.dumps(data))
    new_s, old_s = avsim.open(full)[1], avsim.open(old)[1]
    for j in new_s.scans["scan"].astype(int):
        assert new_s.scan(j).tobytes() == old_s.scan(j).tobytes()
    assert run_cli("verify", str(old)).returncode == 0
    kitti.export_kitti(full, tmp_path / "k_new")
    kitti.export_kitti(old, tmp_path / "k_old")
    bins = sorted((tmp_path / "k_new" / "training" / "velodyne").glob("*.bin"))
    assert bins and all(b.read_bytes() == (tmp_path / "k_old" / "training" / "velodyne" / b.name).read_bytes()
                        for b in bins)


def test_workers_do_not_change_the_files(full, tmp_path):
    tiny(tmp_path / "w2", "--workers", "2")
    assert _files(tmp_path / "w2") == _files(full)


def test_ray_local_mode_gives_the_same_files(full, tmp_path):
    tiny(tmp_path / "ray", "--ray", "local", "--workers", "2")
    assert _files(tmp_path / "ray") == _files(full)


def test_bad_input_files_are_dataset_errors_naming_the_file(tmp_path):
    """Files from elsewhere that do not parse raise DatasetError (a ConfigError: the CLI's exit 2)."""
    from avsim.config import ConfigError, DatasetError
    from avsim.io.scans import read_scan

    bad = tmp_path / "000001.npz"
    bad.write_bytes(b"PK\x03\x04 not a zip")
    lidar_meta = {"beam_altitude_deg": [1.0, 0.0, -1.0, -2.0], "columns": 8, "rate_hz": 10.0}
    with pytest.raises(DatasetError, match="000001.npz: not a readable avsim scan"):
        read_scan(bad, lidar_meta)
    np.save(tmp_path / "flat.npy", np.zeros(5))
    with pytest.raises(DatasetError, match="flat.npy: not an organised"):
        read_scan(tmp_path / "flat.npy")
    with pytest.raises(DatasetError, match="not an avsim dataset"):
        avsim.open(tmp_path)
    (tmp_path / "dataset.json").write_text("{ nope")
    with pytest.raises(DatasetError, match="dataset.json: not valid JSON"):
        avsim.open(tmp_path)
    assert issubclass(DatasetError, ConfigError)


def test_one_csv_reader_reads_both_dialects_and_names_bad_tables(tmp_path):
    """One writer: write_csv (columns) and write_rows (rows) give the same bytes for the same cells (LF, a
    cell with a comma quoted); read_csv and read_rows parse them and a CRLF file from elsewhere to the same
    cells; a session table that does not parse, lacks a column or names a file outside the session is a
    DatasetError naming the table."""
    from avsim.config import DatasetError
    from avsim.dataset import Session
    from avsim.io.files import read_csv, read_rows, write_csv, write_rows

    write_csv(tmp_path / "a.csv", {"frame": np.array([0, 1]), "t_s": np.array([0.0, 0.05]),
                                   "file": np.array(["camera/0.jpg", "camera/1.jpg"])})
    assert (tmp_path / "a.csv").read_bytes() == b"frame,t_s,file\n0,0.000000,camera/0.jpg\n1,0.050000,camera/1.jpg\n"
    write_rows(tmp_path / "b.csv", ["frame", "t_s", "file"], [[0, "0.000000", "camera/0.jpg"],
                                                               [1, "0.050000", "camera/a,b.jpg"]])
    assert (tmp_path / "b.csv").read_bytes().endswith(b'1,0.050000,"camera/a,b.jpg"\n')
    (tmp_path / "c.csv").write_bytes((tmp_path / "b.csv").read_bytes().replace(b"\n", b"\r\n"))
    a, b, c = (read_csv(tmp_path / f"{k}.csv") for k in "abc")
    np.testing.assert_array_equal(a["t_s"], b["t_s"])
    assert list(b["file"]) == list(c["file"]) == ["camera/0.jpg", "camera/a,b.jpg"]
    assert read_rows(tmp_path / "c.csv")[1] == {"frame": "1", "t_s": "0.050000", "file": "camera/a,b.jpg"}

    s = Session(tmp_path, {})
    (tmp_path / "camera").mkdir()
    (tmp_path / "camera" / "0.jpg").write_bytes(b"x")
    (tmp_path / "camera.csv").write_text("frame,t_s,file\n0,0.0,camera/0.jpg\n")
    assert s.sensor_files("camera.csv", "frame") == [(0, 0.0, (tmp_path / "camera" / "0.jpg").resolve())]
    (tmp_path / "camera.csv").write_text("frame,t_s\n0,0.0\n")
    with pytest.raises(DatasetError, match="camera.csv: missing column"):
        s.sensor_files("camera.csv", "frame")
    (tmp_path / "camera.csv").write_text("frame,t_s,file\n0,0.0\n")
    with pytest.raises(DatasetError, match="camera.csv: unreadable"):
        s.sensor_files("camera.csv", "frame")
    (tmp_path / "camera.csv").write_text("frame,t_s,file\n0,0.0,../outside.jpg\n")
    with pytest.raises(DatasetError, match="camera.csv: file"):
        s.sensor_files("camera.csv", "frame")


def test_spread_over_takes_evenly_spaced_items_first_and_last_included():
    from avsim.dataset import spread_over

    assert spread_over(np.arange(10, 20), 4).tolist() == [10, 13, 16, 19]
    assert spread_over(np.arange(3), 8).tolist() == [0, 1, 2]  # never more than there are, none twice
    assert len(spread_over(np.zeros(0, int), 5)) == 0
