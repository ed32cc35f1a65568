"""The in-view label D: one camera model (pinhole + lens) for samples.csv, camera.csv and the teacher."""

from __future__ import annotations

import json

import numpy as np
import pytest
from matplotlib.path import Path as Polygon

from avsim.config import load_scene
from avsim.geometry import (
    camera_matrix,
    distort,
    distortion_coeffs,
    in_view,
    undistort,
    world_from_camera,
)
from avsim.io.files import read_csv
from avsim.teacher import Calibration, box_in_view
from conftest import tiny

LENSES = [{"camera.k1": -0.06, "camera.p1": 0.002, "camera.p2": -0.001},
          {"camera.k1": 0.06, "camera.p1": -0.002, "camera.k2": 0.01}]


def _cfg(values: dict):
    return load_scene("pedaware-lab").with_values(values).draw(np.random.default_rng(0))


def _view_polygon(cfg) -> Polygon:
    """The image border, pixel by pixel, undistorted to normalised rays: what the camera sees."""
    w, h = cfg.camera.width_px, cfg.camera.height_px
    u = np.r_[np.linspace(-0.5, w - 0.5, 4 * w), np.full(4 * h, w - 0.5), np.linspace(w - 0.5, -0.5, 4 * w),
              np.full(4 * h, -0.5)]
    v = np.r_[np.full(4 * w, -0.5), np.linspace(-0.5, h - 0.5, 4 * h), np.full(4 * w, h - 0.5),
              np.linspace(h - 0.5, -0.5, 4 * h)]
    K = camera_matrix(cfg)
    xy_d = (np.c_[u, v] - K[:2, 2]) / np.diag(K)[:2]
    return Polygon(undistort(xy_d, distortion_coeffs(cfg.camera), iterations=200))


@pytest.mark.parametrize("lens", LENSES)
def test_in_view_is_the_region_the_lens_shows(lens):
    """Random rays in front of the camera: in view exactly when inside the undistorted image border."""
    cfg = _cfg(lens)
    rng = np.random.default_rng(1)
    xy = np.r_[rng.uniform(-1.5, 1.5, (10000, 2)), rng.uniform(-4, 4, (10000, 2))]  # near the image, and wide
    depth = rng.uniform(0.5, 4, 20000)
    cam_pts = np.c_[xy * depth[:, None], depth]
    T = world_from_camera(cfg)
    world = cam_pts @ T[:3, :3].T + T[:3, 3]
    got = in_view(cfg, world)
    inside = _view_polygon(cfg).contains_points(xy)  # independent of in_view: the border's rays
    border = _view_polygon(cfg)
    near_border = border.contains_points(xy, radius=2e-3) ^ border.contains_points(xy, radius=-2e-3)
    assert np.array_equal(got[~near_border], inside[~near_border])
    assert 0.1 < got.mean() < 0.9 and near_border.mean() < 0.01
    # rays from far outside the field of view that the lens polynomial folds back into the image
    fold = np.hypot(*xy.T) > 3.0
    K = camera_matrix(cfg)
    uv = distort(xy, distortion_coeffs(cfg.camera)) * np.diag(K)[:2] + K[:2, 2]
    lands = (uv[:, 0] > 0) & (uv[:, 0] < cfg.camera.width_px - 1) & (uv[:, 1] > 0) & (uv[:, 1] < cfg.camera.height_px - 1)
    if lens["camera.k1"] < 0:
        assert (fold & lands).sum() > 50  # the naive rule would call these in view
    assert not got[fold].any()


@pytest.mark.parametrize("lens", LENSES)
def test_the_three_labels_agree_with_a_lens(tmp_path, lens):
    """samples.csv in_fov, camera.csv w{k}_in_view at the sample's frame, and the teacher's rule applied to
    the same box all give the same D on every sample, for barrel and pincushion lenses with tangential terms."""
    out = tmp_path / "ds"
    sets = [x for k, v in lens.items() for x in ("--set", f"{k}={v}")]
    tiny(out, "--set", "samples.sensors=samples", *sets, minutes="0.5")
    n = flips = 0
    for s in sorted(out.glob("session_*")):
        S, C = read_csv(s / "samples.csv"), read_csv(s / "camera.csv")
        calib = Calibration.from_meta(json.loads((s / "meta.json").read_text()))
        frame_row = {int(f): i for i, f in enumerate(C["frame"])}
        for i in range(len(S["sample"])):
            k = int(S["walker"][i])
            d_frame = C[f"w{k}_in_view"][frame_row[int(S["frame"][i])]]
            box = np.array([S[c][i] for c in ("x", "y", "z", "l", "w", "h", "yaw")])
            assert S["in_fov"][i] == d_frame == box_in_view(box, calib), (s.name, i)
            n += 1
        flips += int(np.ptp(S["in_fov"]) > 0)
    assert n > 100 and flips >= 1  # walkers both in and out of view
