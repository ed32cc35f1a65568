"""The geometric LIDAR teacher against exact simulated labels (and on synthetic primitives)."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest

from avsim import dataset, teacher
from avsim.io.files import read_csv
from avsim.io.verify import verify
from avsim.train import metrics
from conftest import run_cli

# One walker for 30 s in the lab, every sample with its scan and frame; a 160x90 camera (masks) and the
# full 64 x 1024 LIDAR. The teacher's defaults were tuned on other seeds (1, 2, 5): this one is held out.
GEN = ["--people", "1", "--minutes", "0.5", "--seed", "7", "--quiet",
       "--set", "samples.sensors=samples", "--set", "camera.width_px=160", "--set", "camera.height_px=90",
       "--set", "mics.fs_hz=16000", "--set", "walkers.view_goal_fraction=0.8"]  # in view often: S is tested


@pytest.fixture(scope="module")
def labelled(tmp_path_factory):
    out = tmp_path_factory.mktemp("teacher") / "ds"
    run_cli("generate", "--out", str(out), *GEN)
    summary = teacher.label_dataset(out)
    return out, summary


def _pairs(root):
    """(teacher box, exact box) per sample with a detection nearest the exact centre."""
    pred, gt = [], []
    for s in dataset.open(root):
        T, S = read_csv(s.dir / "teacher.csv"), s.samples
        for k in range(len(S["sample"])):
            r = np.flatnonzero((T["sample"] == S["sample"][k]) & (T["det"] >= 0))
            if not len(r):
                continue
            g = np.array([S[c][k] for c in ("x", "y", "z", "l", "w", "h", "yaw")])
            p = np.stack([T[c][r] for c in ("x", "y", "z", "l", "w", "h", "yaw")], axis=1)
            pred.append(p[np.argmin(np.hypot(p[:, 0] - g[0], p[:, 1] - g[1]))])
            gt.append(g)
    return np.array(pred), np.array(gt)


# --- unit tests on synthetic data ----------------------------------------------------------------

def test_background_model_ignores_a_walker_in_a_minority_of_scans():
    rng = np.random.default_rng(0)
    room = rng.uniform(1.5, 4.0, (8, 32)).astype(np.float32)
    ranges = room + rng.normal(0, 0.02, (60, 8, 32)).astype(np.float32)
    walker = rng.uniform(size=(60, 8, 32)) < 0.3           # 30 % of scans occluded per pixel
    ranges[walker] = rng.uniform(0.6, 1.2, walker.sum())
    ranges[rng.uniform(size=ranges.shape) < 0.05] = 0.0    # dropouts
    ranges[:, 0, 0] = 0.0                                   # a pixel that never returns
    bg = teacher.background_model(ranges, 90.0)
    assert bg.shape == (8, 32) and bg[0, 0] == 0.0
    err = np.abs(bg - room)[1:]
    # the 90th percentile of N(room, 2 cm) sits 1.28 sigma up; allow for sampling scatter
    assert np.all(err < 0.08) and abs(np.median(bg[1:] - room[1:]) - 1.28 * 0.02) < 0.01
    fg = teacher.foreground(ranges[0], bg, 0.25)
    np.testing.assert_array_equal(fg[1:], walker[0][1:] & (ranges[0][1:] > 0))


def test_clusters_split_two_people_and_keep_one_body_whole():
    rng = np.random.default_rng(1)
    a = rng.normal((2.0, 0.0), 0.08, (300, 2))
    b = rng.normal((2.0, 1.2), 0.08, (200, 2))
    speck = np.array([[0.0, -2.0], [0.05, -2.0]])
    labels = teacher.cluster_points(np.vstack([a, b, speck]), 0.2, 8)
    assert set(labels[:300]) == {0} and set(labels[300:500]) == {1} and set(labels[500:]) == {-1}


def test_box_fit_pushes_the_centre_behind_the_visible_side():
    # the sensor-facing half of a 0.2 m-radius cylinder (a torso) 2 m away at 30°, 0.4-1.7 m tall
    rng = np.random.default_rng(2)
    c = 2.0 * np.array([math.cos(0.5236), math.sin(0.5236)])
    phi = 0.5236 + math.pi + rng.uniform(-1.4, 1.4, 800)
    z = rng.uniform(0.4, 1.7, 800) - 1.4
    pts = np.stack([c[0] + 0.2 * np.cos(phi), c[1] + 0.2 * np.sin(phi), z], axis=1)
    box = teacher.fit_box(pts, floor_z=-1.4, yaw=0.3, speed_mps=1.0)
    centroid_err = np.linalg.norm(pts[:, :2].mean(axis=0) - c)
    assert np.linalg.norm(box[:2] - c) < 0.6 * centroid_err          # the push moves it toward the truth
    assert np.linalg.norm(box[:2]) > np.linalg.norm(pts[:, :2].mean(axis=0))
    assert abs(box[5] - (1.7 + 0.02)) < 0.01 and abs(box[2] - (-1.4 + box[5] / 2)) < 1e-9   # on the floor
    assert box[6] == pytest.approx(0.3)


def test_refresh_checksums_adds_updates_and_drops(tmp_path):
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "a.txt").write_text("a")
    (tmp_path / "dataset.json").write_text(json.dumps({"sessions": [{"dir": "s"}],
                                                        "files": {"s/a.txt": "0", "s/gone.txt": "0"}}))
    (tmp_path / "s" / "new").mkdir()
    (tmp_path / "s" / "new" / "b.png").write_bytes(b"b")
    files = teacher.refresh_checksums(tmp_path, ["s/a.txt", "s/gone.txt", "s/new"])
    import hashlib

    assert files == {"s/a.txt": hashlib.sha256(b"a").hexdigest(),
                     "s/new/b.png": hashlib.sha256(b"b").hexdigest()}


# --- against the simulator's exact labels -----------------------------------------------------------

def test_background_model_recovers_the_room_from_scans_with_a_walker(labelled):
    root, _ = labelled
    s = dataset.open(root)[0]
    scans = np.stack([s.scan(int(j)) for j in s.scans["scan"]])
    bg = teacher.background_model(scans["range"])
    room = np.where((scans["instance"] == 0) & (scans["range"] > 0), scans["range"], np.nan)
    truth = np.nanmedian(room, axis=0)                       # exact labels: the room's own returns
    ok = np.isfinite(truth)
    crossed = ok & np.any(scans["instance"] > 0, axis=0)     # pixels the walker covered at least once
    assert crossed.sum() > 1000
    err = np.abs(bg - truth)
    # range noise 2 cm: the 90th percentile is ~2.6 cm above the median; a walker pixel leaking in would
    # be off by metres
    assert np.mean(err[ok] < 0.06) > 0.995 and np.mean(err[crossed] < 0.06) > 0.99


def test_boxes_are_recovered_within_tolerance(labelled):
    root, _ = labelled
    pred, gt = _pairs(root)
    n = len(dataset.open(root)[0].samples["sample"])
    assert len(pred) >= 0.97 * n                              # a detection for nearly every sample
    centre = np.hypot(pred[:, 0] - gt[:, 0], pred[:, 1] - gt[:, 1])
    # tolerances: one side seen, the length (stride) a prior — median centre error < 15 cm, 90 % < 25 cm;
    # height from the top return and the floor within 4 cm; width (prior) within 10 cm
    assert np.median(centre) < 0.15 and np.percentile(centre, 90) < 0.25, np.percentile(centre, [50, 90])
    assert np.mean(np.abs(pred[:, 5] - gt[:, 5])) < 0.04
    assert np.abs(pred[:, 2] - pred[:, 5] / 2 - (gt[:, 2] - gt[:, 5] / 2)).max() < 0.02   # floor
    assert np.median(np.abs(pred[:, 4] - gt[:, 4])) < 0.10


def test_d_and_s_agree_with_the_exact_labels(labelled):
    root, _ = labelled
    m = teacher.evaluate_teacher(root)
    # D is the exact rule applied to the teacher's centre: only walkers at the view's edge can differ
    assert m["D_accuracy"] >= 0.95
    # S is coarse (a box silhouette cut by LIDAR columns); measured 0.62-0.70 on the development sets
    assert m["mask_frames"] >= 10 and m["mask_iou"] >= 0.5


def test_teacher_ap_at_0_3(labelled):
    root, _ = labelled
    m = teacher.evaluate_teacher(root)
    # Same-sized boxes reach IoU 0.3 up to ~0.24 m apart along the length (0.45 m) and ~0.36 m along the
    # width (0.67 m); with a median centre error near 7 cm nearly every box passes. 0.8 leaves room for
    # the heading errors of 0.4 s-spaced samples (measured 0.95-1.0 on other seeds).
    assert m["AP@0.3"] >= 0.8 and m["AP@avg"] >= 0.6
    assert m["Dx"] < 0.12 and m["Dy"] < 0.12
    # the AP really is the colleague's: recompute it from teacher.csv for the one-walker case
    pred, gt = _pairs(root)
    ref = metrics.detection_metrics(pred, gt)
    assert ref["Dx"] == pytest.approx(m["Dx"], abs=0.02)


def test_label_dataset_keeps_the_manifest_intact_and_columns(labelled):
    root, summary = labelled
    assert verify(root) == []
    s = dataset.open(root)[0]
    T = read_csv(s.dir / "teacher.csv")
    assert list(T) == list(teacher.TEACHER_COLUMNS)
    assert set(np.unique(T["sample"]).astype(int)) == set(np.unique(s.samples["sample"]).astype(int))
    assert summary[s.id]["samples"] == len(np.unique(T["sample"]))
    from PIL import Image

    mask = np.asarray(Image.open(s.dir / str(T["mask_file"][0])))
    assert mask.shape == (s.meta["camera"]["height"], s.meta["camera"]["width"]) and mask.dtype == np.uint8


def test_a_detector_replaces_d_and_s(labelled, tmp_path):
    root, _ = labelled
    copy = tmp_path / "ds"
    shutil.copytree(root, copy)
    calls = []

    def detector(image):
        calls.append(image.shape)
        m = np.zeros(image.shape[:2], bool)
        m[10:20, 30:40] = True
        return True, m

    teacher.label_dataset(copy, detector=detector)
    s = dataset.open(copy)[0]
    T = read_csv(s.dir / "teacher.csv")
    assert len(calls) == len(np.unique(T["sample"])) and calls[0] == (90, 160, 3)
    assert np.all(T["in_fov"] == 1)
    from PIL import Image
    mask = np.asarray(Image.open(s.dir / str(T["mask_file"][0])))
    assert mask.sum() == 100 and mask[10:20, 30:40].all()
    assert np.isfinite(T["x"][T["det"] >= 0]).all()          # the boxes stay the LIDAR's
    assert verify(copy) == []


def test_a_box_detector_replaces_the_boxes_and_d_follows_the_exact_rule(labelled, tmp_path):
    """An oracle box detector (the exact boxes, as a perfect PointRCNN would give): the teacher's D must
    then equal the exact in_fov everywhere (same rule, same calibration); S is still the coarse mask."""
    root, _ = labelled
    copy = tmp_path / "ds"
    shutil.copytree(root, copy)
    S = dataset.open(copy)[0].samples
    order = iter(np.unique(S["sample"]).astype(int))

    def oracle(points):
        assert points.ndim == 2 and points.shape[1] == 4 and points.dtype == np.float32
        sid = next(order)
        rows = np.flatnonzero(S["sample"] == sid)
        boxes = np.stack([S[c][rows] for c in ("x", "y", "z", "l", "w", "h", "yaw")], axis=1)
        return boxes, np.ones(len(rows))

    teacher.label_dataset(copy, box_detector=oracle)
    T = read_csv(dataset.open(copy)[0].dir / "teacher.csv")
    np.testing.assert_allclose(T["x"], S["x"], atol=1e-6)
    m = teacher.evaluate_teacher(copy)
    assert m["D_accuracy"] == 1.0 and m["AP@0.50"] == 1.0
    assert m["mask_iou"] >= 0.5


def test_label_dataset_takes_a_relative_path(labelled, monkeypatch):
    root, _ = labelled
    before = {p: p.read_bytes() for p in sorted(root.glob("*/teacher.csv"))}
    monkeypatch.chdir(root.parent)
    teacher.label_dataset(root.name)  # `avsim label ds` from the dataset's parent folder
    assert {p: p.read_bytes() for p in sorted(root.glob("*/teacher.csv"))} == before


def test_an_unreadable_exact_mask_is_left_out_of_the_mask_iou_with_a_warning(labelled, tmp_path, caplog):
    """evaluate_teacher scores the other frames' masks and logs which frame's exact mask it could not read;
    the boxes and D are scored as before."""
    root, _ = labelled
    copy = tmp_path / "ds"
    shutil.copytree(root, copy)
    before = teacher.evaluate_teacher(copy)
    sess = dataset.open(copy)[0]
    S = sess.samples
    frame = int(S["frame"][np.flatnonzero(S["in_fov"] > 0.5)[0]])
    (sess.dir / "camera" / f"{frame:06d}_mask.png").unlink()
    with caplog.at_level("WARNING", logger="avsim.teacher.evaluate"):
        after = teacher.evaluate_teacher(copy)
    assert f"frame {frame}'s exact mask is unreadable" in caplog.text
    assert after["AP@avg"] == before["AP@avg"] and after["D_accuracy"] == before["D_accuracy"]


def test_paths_in_a_crafted_teacher_csv_or_manifest_are_refused_without_opening_them(labelled, tmp_path):
    """teacher.csv's mask_file and the paths refresh_checksums re-hashes come from a dataset made
    elsewhere: one that leaves the session (or dataset) folder is an error naming the field, and the file
    it points at is never read."""
    from avsim.config import DatasetError

    root, _ = labelled
    copy = tmp_path / "ds"
    shutil.copytree(root, copy)
    secret = tmp_path / "outside.png"
    secret.write_bytes(b"not a mask")
    sess = dataset.open(copy)[0]
    csv_path = sess.dir / "teacher.csv"
    lines = csv_path.read_text().splitlines()
    col = lines[0].split(",").index("mask_file")
    rows = [r.split(",") for r in lines[1:]]
    for r in rows:
        r[col] = "../../outside.png"
    csv_path.write_text("\n".join([lines[0]] + [",".join(r) for r in rows]) + "\n")
    with pytest.raises(DatasetError, match="teacher.csv: mask_file: '../../outside.png' leaves"):
        teacher.evaluate_teacher(copy)
    with pytest.raises(DatasetError, match="path to re-hash: '../outside.png' leaves"):
        teacher.refresh_checksums(copy, ["../outside.png"])
    assert "../outside.png" not in json.loads((copy / "dataset.json").read_text())["files"]


def test_labels_from_worker_processes_are_the_labels_of_one(labelled):
    s = dataset.open(labelled[0])[0]
    one, masks_one = teacher.label_session(s)
    two, masks_two = teacher.label_session(s, workers=2)
    assert list(one) == list(two) and np.sum(one["det"] >= 0) > 0
    for k in one:
        np.testing.assert_array_equal(one[k], two[k], err_msg=k)
    assert masks_one.keys() == masks_two.keys()
    assert all(np.array_equal(masks_one[k], masks_two[k]) for k in masks_one)
