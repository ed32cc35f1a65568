"""KITTI and OpenPCDet exports: files parse as their formats and the boxes round-trip."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
from test_lidar import fake_pose, fake_world, make_cfg, person_like, rng_for

from avsim.config import ConfigError
from avsim.geometry import box_corners, world_from_lidar
from avsim.io import kitti as K
from avsim.io import openpcdet as O
from avsim.io import scan_labels as S
from avsim.sensors import camera as C
from avsim.sensors import lidar as L
from avsim.sensors.lidar import write_lidar
from conftest import load_scan


def _write_session(sdir, cfg, walkers, duration_s):
    lidar = write_lidar(fake_world(cfg, walkers, duration_s), sdir, rng_for, pose=fake_pose).meta
    meta = {"duration_s": duration_s, "lidar": {**L.calibration(cfg), **lidar}, "camera": C.calibration(cfg)}
    (sdir / "meta.json").write_text(json.dumps(meta))
    t = np.arange(0, duration_s + 1e-9, 0.01)
    with open(sdir / "trajectory.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["walker", "t_s", "x", "y", "z", "l", "w", "h", "yaw"])
        for k, wk in enumerate(walkers):
            for ti, b in zip(t, wk.box(t)):
                w.writerow([k, f"{ti:.6f}"] + [f"{v:.9f}" for v in b])


WALKERS = [{"pos0": (1.5, 0.3, 0), "vel": (0.2, 1.2, 0), "yaw0": 1.4, "yaw_rate": 0.5},
           {"pos0": (-1.2, -0.8, 0), "vel": (1.3, 0.0, 0), "yaw0": 0.0},
           {"pos0": (0.2, 1.3, 0), "vel": (-0.9, -0.4, 0), "yaw0": 3.5, "yaw_rate": -1.0}]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds")
    cfg = make_cfg("lidar.columns=512", "lidar.beams=32")
    sessions = []
    for i, ws in enumerate((WALKERS, WALKERS[:1])):
        sdir = root / f"session_{i:03d}"
        sdir.mkdir()
        walkers = [person_like(**w) for w in ws]
        _write_session(sdir, cfg, walkers, 0.5)
        sessions.append({"id": f"session_{i:03d}", "dir": f"session_{i:03d}", "walkers": len(ws),
                         "duration_s": 0.5})
    (root / "dataset.json").write_text(json.dumps({"schema_version": 1, "sessions": sessions}))
    return root, cfg, {0: [person_like(**w) for w in WALKERS], 1: [person_like(**WALKERS[0])]}


def _expected_boxes(root, cfg, walkers, session, scan, sdir=None):
    """Independently: the walker's box at the median firing time of its points, in the LIDAR frame."""
    sdir = sdir or root / f"session_{session:03d}"
    s = load_scan(sdir / "lidar" / f"{scan:06d}.npz")
    T = world_from_lidar(cfg)
    out = {}
    for k, w in enumerate(walkers):
        m = (s["instance"] == k + 1) & (s["range"] > 0)
        if not m.any():
            continue
        t = scan / cfg.lidar.rate_hz + float(np.median(s["t_offset"][m].astype(float)))
        b = w.box(np.array([t]))[0]
        c = T[:3, :3].T @ (b[:3] - T[:3, 3])
        out[k] = np.r_[c, b[3:6], math.remainder(b[6] - math.radians(cfg.lidar.yaw_deg), 2 * math.pi)]
    return out, s


def _box_err(a, b):
    d = np.abs(np.asarray(a[:6]) - np.asarray(b[:6])).max()
    return max(d, abs(math.remainder(a[6] - b[6], 2 * math.pi)))


def test_kitti_files_parse_and_boxes_round_trip(dataset, tmp_path):
    root, cfg, walkers = dataset
    out = tmp_path / "kitti"
    summary = K.export_kitti(root, out, enclose_returns=False)  # the tight boxes, checked independently
    assert summary["frames"] == 10 and summary["calib_camera"] == {"session_000": "rig", "session_001": "rig"}
    with open(out / "frames.csv") as fh:
        frames = list(csv.DictReader(fh))
    assert len(frames) == 10
    n_labels = 0
    for fr in frames:
        name, session, scan = fr["frame"], int(fr["session"][-3:]), int(fr["scan"])
        raw = (out / "training" / "velodyne" / f"{name}.bin").read_bytes()
        assert len(raw) % 16 == 0
        pts = np.frombuffer(raw, dtype="<f4").reshape(-1, 4)
        expect, s = _expected_boxes(root, cfg, walkers[session], session, scan)
        ok = s["range"] > 0
        assert len(pts) == ok.sum()
        np.testing.assert_array_equal(pts[:, 0], s["x"][ok])
        assert pts[:, 3].min() >= 0 and pts[:, 3].max() <= 1
        calib = K.read_kitti_calib(out / "training" / "calib" / f"{name}.txt")
        assert set(calib) == {"P0", "P1", "P2", "P3", "R0_rect", "Tr_velo_to_cam", "Tr_imu_to_velo"}
        # the rig camera at (0.1, 0, 1.1) looking along +x, the LIDAR at (0, 0, 1.4): the LIDAR's origin
        # in KITTI camera axes (x = −y_world, y = −z_world, z = x_world) relative to the camera
        dc = np.array([cfg.lidar.x_m - cfg.camera.x_m, cfg.lidar.y_m - cfg.camera.y_m,
                       cfg.lidar.height_m - cfg.camera.height_m])
        np.testing.assert_allclose(calib["Tr_velo_to_cam"][:, 3], [-dc[1], -dc[2], dc[0]], atol=1e-9)
        lines = (out / "training" / "label_2" / f"{name}.txt").read_text().splitlines()
        assert len(lines) == len(expect)
        got = {}
        for line in lines:
            f = line.split()
            assert len(f) == 15 and f[0] == "Pedestrian"
            box = K.kitti_label_to_lidar(f, calib)
            # OpenPCDet's own conversion of a KITTI label: heading = −(π/2 + rotation_y)
            assert abs(math.remainder(box[6] + math.pi / 2 + float(f[14]), 2 * math.pi)) < 1e-3
            k = min(expect, key=lambda j: _box_err(expect[j], box))
            got[k] = box
            assert _box_err(expect[k], box) < 2e-3
        assert set(got) == set(expect)
        n_labels += len(lines)
        assert (out / "training" / "image_2" / f"{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert n_labels == summary["labels"] == 20   # every walker is seen in every scan
    train = (out / "ImageSets" / "train.txt").read_text().split()
    val = (out / "ImageSets" / "val.txt").read_text().split()
    assert sorted(train + val) == [f["frame"] for f in frames] and len(val) == 2


def test_labels_in_front_of_the_camera_get_a_projected_2d_box(dataset, tmp_path):
    root, _, _ = dataset
    out = tmp_path / "kitti"
    K.export_kitti(root, out)
    seen = 0
    for path in sorted((out / "training" / "label_2").glob("*.txt")):
        calib = K.read_kitti_calib(out / "training" / "calib" / path.name)
        for line in path.read_text().splitlines():
            f = line.split()
            loc = np.array([float(v) for v in f[11:14]])
            x1, y1, x2, y2 = (float(v) for v in f[4:8])
            if loc[2] > 1.0 and float(f[1]) < 0.5:                     # ahead of the camera, in the image
                uvw = calib["P2"] @ np.r_[loc + [0, -float(f[8]) / 2, 0], 1.0]
                u, v = uvw[:2] / uvw[2]
                assert x1 <= u <= x2 and y1 <= v <= y2
                seen += 1
            elif loc[2] < 0:
                assert (x1, y1, x2, y2) == (0, 0, 0, 0) and float(f[1]) == 1.0
    assert seen > 0


def test_openpcdet_custom_format(dataset, tmp_path):
    root, cfg, walkers = dataset
    out = tmp_path / "pcdet"
    summary = O.export_openpcdet(root, out, enclose_returns=False)
    with open(out / "frames.csv") as fh:
        frames = list(csv.DictReader(fh))
    assert summary["frames"] == len(frames) == 10
    for fr in frames:
        name, session, scan = fr["frame"], int(fr["session"][-3:]), int(fr["scan"])
        pts = np.load(out / "points" / f"{name}.npy")
        assert pts.dtype == np.float32 and pts.ndim == 2 and pts.shape[1] == 4
        expect, _ = _expected_boxes(root, cfg, walkers[session], session, scan)
        rows = [line.split() for line in (out / "labels" / f"{name}.txt").read_text().splitlines()]
        assert len(rows) == len(expect)
        for r in rows:
            assert len(r) == 8 and r[7] == "Pedestrian"
            box = np.array([float(v) for v in r[:7]])
            assert min(_box_err(e, box) for e in expect.values()) < 1e-3
    yaml = (out / "avsim_custom_dataset.yaml").read_text()
    rng = [float(v) for v in yaml.split("POINT_CLOUD_RANGE: [")[1].split("]")[0].split(",")]
    all_pts = np.concatenate([np.load(p) for p in sorted((out / "points").glob("*.npy"))])
    assert rng[0] == -rng[3] and rng[1] == -rng[4]
    assert np.all(all_pts[:, 0] >= rng[0]) and np.all(all_pts[:, 2] >= rng[2]) and np.all(all_pts[:, 2] <= rng[5])
    assert round(2 * rng[3] / 0.05) % 16 == 0 and round((rng[5] - rng[2]) / 0.1) == 40


def test_untrusted_paths_never_leave_the_dataset(dataset, tmp_path):
    root, _, _ = dataset
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(root, bad)
    (tmp_path / "outside").mkdir()
    for evil in ("../outside", "/etc", "session_000/../../outside"):
        (bad / "dataset.json").write_text(json.dumps({"sessions": [{"id": "x", "dir": evil}]}))
        with pytest.raises(S.ExportError, match="sessions\\[0\\].dir"):
            K.export_kitti(bad, tmp_path / "o1")
    (bad / "dataset.json").write_text(json.dumps({"sessions": [{"id": "x", "dir": "session_001"}]}))
    rows = (bad / "session_001" / "lidar.csv").read_text().splitlines()
    np.save(tmp_path / "evil.npy", np.zeros(3))
    rows[1] = rows[1].replace("lidar/000000.npz", "../../evil.npy")
    (bad / "session_001" / "lidar.csv").write_text("\n".join(rows) + "\n")
    with pytest.raises(S.ExportError, match="lidar.csv: file"):
        O.export_openpcdet(bad, tmp_path / "o2")
    assert not any((tmp_path / "o1").rglob("*.bin")) if (tmp_path / "o1").exists() else True


def test_bev_preview_draws_the_scan(dataset, tmp_path):
    from PIL import Image

    from avsim.preview.lidar import bev_png

    root, _, _ = dataset
    out = bev_png(root / "session_000", 2, tmp_path / "bev.png")
    img = np.asarray(Image.open(out).convert("RGB")).astype(int)
    assert img.shape[0] > 300 and img.shape[1] > 300
    # walker 0's colour (tab10 blue, 31 119 180) appears: its points and its box are drawn
    blue = (np.abs(img - [31, 119, 180]).sum(-1) < 30).sum()
    assert blue > 50
    with pytest.raises(ValueError, match="scan_index"):
        bev_png(root / "session_000", 99, tmp_path / "x.png")


def test_turned_camera_gets_a_virtual_kitti_camera_and_boxes_still_round_trip(tmp_path):
    cfg = make_cfg("lidar.columns=512", "lidar.beams=32", "lidar.yaw_deg=30", "camera.yaw_deg=-20")
    walkers = [person_like(**w) for w in WALKERS]
    sdir = tmp_path / "ds" / "s0"
    sdir.mkdir(parents=True)
    _write_session(sdir, cfg, walkers, 0.25)
    (tmp_path / "ds" / "dataset.json").write_text(json.dumps({"sessions": [{"id": "s0", "dir": "s0"}]}))
    summary = K.export_kitti(tmp_path / "ds", tmp_path / "k", enclose_returns=False)
    assert summary["calib_camera"] == {"s0": "virtual"}
    for name in ("000000", "000001"):
        calib = K.read_kitti_calib(tmp_path / "k" / "training" / "calib" / f"{name}.txt")
        np.testing.assert_allclose(calib["Tr_velo_to_cam"][:, :3], K.KITTI_CAM_FROM_LIDAR)
        expect, _ = _expected_boxes(tmp_path / "ds", cfg, walkers, None, int(name), sdir)
        lines = (tmp_path / "k" / "training" / "label_2" / f"{name}.txt").read_text().splitlines()
        assert len(lines) == len(expect) == 3
        for line in lines:
            f = line.split()
            box = K.kitti_label_to_lidar(f, calib)
            assert min(_box_err(e, box) for e in expect.values()) < 2e-3
            assert abs(math.remainder(box[6] + math.pi / 2 + float(f[14]), 2 * math.pi)) < 1e-3


@pytest.mark.parametrize("export", ["kitti", "openpcdet"])
def test_frames_without_labels_are_listed_in_no_imageset(dataset, tmp_path, export):
    """With min_points above what some scans hold, their label files are empty: such frames stay out of
    ImageSets (OpenPCDet's readers fail on an empty label file), and every listed one has a label."""
    root, _, _ = dataset
    out = tmp_path / export
    fn = K.export_kitti if export == "kitti" else O.export_openpcdet
    summary = fn(root, out, min_points=400)
    labels = out / "training" / "label_2" if export == "kitti" else out / "labels"
    listed = (out / "ImageSets" / "train.txt").read_text().split() + (out / "ImageSets" / "val.txt").read_text().split()
    empty = [p.stem for p in labels.glob("*.txt") if not p.read_text().strip()]
    assert empty and listed and not set(empty) & set(listed)
    assert all((labels / f"{name}.txt").read_text().strip() for name in listed)
    assert summary["splits"]["unlisted_no_labels"] == len(empty)
    with open(out / "frames.csv") as fh:
        rows = {r["frame"]: r for r in csv.DictReader(fh)}
    assert all(rows[name]["split"] == "-" and rows[name]["labels"] == "0" for name in empty)


def test_export_progress_counts_simulated_seconds(dataset, tmp_path):
    root, _, _ = dataset
    calls = []
    K.export_kitti(root, tmp_path / "k", progress=lambda done, total: calls.append((done, total)))
    totals = {t for _, t in calls}
    durations = sum(json.loads((d / "meta.json").read_text())["duration_s"] for d in sorted(root.glob("session_*")))
    assert totals == {durations} and len(calls) == 10  # one call per scan
    done = [d for d, _ in calls]
    assert done == sorted(done) and done[-1] <= durations and done[-1] > done[0]


def test_an_export_into_a_folder_being_written_is_refused(dataset, tmp_path):
    from avsim.io.files import folder_lock

    root, _, _ = dataset
    out = tmp_path / "k"
    with folder_lock(out):  # another writer holds the folder
        with pytest.raises(ConfigError, match="another avsim process is writing it"):
            K.export_kitti(root, out)
        assert not out.exists()
    K.export_kitti(root, out)  # released: it goes through, and leaves no lock file behind
    assert (out / "export.json").is_file() and not list(tmp_path.glob(".*avsim-lock"))


@pytest.mark.parametrize("export", ["kitti", "openpcdet"])
def test_default_label_boxes_enclose_every_return_of_their_walker(dataset, tmp_path, export):
    """Range noise puts returns outside the tight box; the default label box is the tight one grown (yaw
    kept) to hold them all, and boxes.csv keeps both."""
    root, cfg, _ = dataset
    out = tmp_path / export
    summary = (K.export_kitti if export == "kitti" else O.export_openpcdet)(root, out)
    assert summary["label_box"].startswith("grown") and max(summary["growth_m"]["max"]) > 0
    with open(out / "boxes.csv") as fh:
        rows = list(csv.DictReader(fh))
    with open(out / "frames.csv") as fh:
        frames = {r["frame"]: r for r in csv.DictReader(fh)}
    outside_tight = total = 0
    for r in rows:
        fr = frames[r["frame"]]
        s = load_scan(root / fr["session"] / "lidar" / f"{int(fr['scan']):06d}.npz")
        m = (s["instance"] == int(r["walker"]) + 1) & (s["range"] > 0)
        pts = np.stack([s["x"][m], s["y"][m], s["z"][m]], axis=1).astype(float)
        box = np.array([float(r[c]) for c in ("x", "y", "z", "l", "w", "h", "yaw")])
        tight = np.array([float(r[f"tight_{c}"]) for c in ("x", "y", "z", "l", "w", "h", "yaw")])
        assert _inside_box(pts, box, 1e-5).all()  # every return (CSV rounding: 1e-6 m)
        assert _inside_box(box_corners(tight), box, 1e-5).all() and box[6] == tight[6]
        outside_tight += int((~_inside_box(pts, tight, 0.0)).sum())
        total += len(pts)
    assert total > 1000 and outside_tight > 0  # the tight boxes did miss some


def _inside_box(points: np.ndarray, box: np.ndarray, tol: float) -> np.ndarray:
    c, s = math.cos(box[6]), math.sin(box[6])
    d = points - box[:3]
    local = np.c_[d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c, d[:, 2]]
    return np.all(np.abs(local) <= np.asarray(box[3:6]) / 2 + tol, axis=1)


@pytest.mark.parametrize("export", ["kitti", "openpcdet"])
def test_an_export_holds_one_scan_at_a_time(dataset, tmp_path, export):
    """Peak memory of an export stays that of reading one scan, plus less than half the dataset's points
    (an export that kept every scan's points, as before, would add all of them: ~34 GB for the main job)."""
    import tracemalloc

    root, _, _ = dataset
    tracemalloc.start()
    total = 0
    for f in S.iter_frames(root):  # one frame at a time, nothing kept: the working set of a scan
        total += f.points.nbytes
    _, one_at_a_time = tracemalloc.get_traced_memory()
    tracemalloc.reset_peak()
    (K.export_kitti if export == "kitti" else O.export_openpcdet)(root, tmp_path / export)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert total > 2e6 and peak < one_at_a_time + total / 2, (peak, one_at_a_time, total)
