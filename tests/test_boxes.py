"""One box geometry for every user: corners, edges and near-plane clipping (avsim.geometry) against
independent math. The teacher, the camera labels, the KITTI and OpenPCDet exports and the previews all take
their corners from avsim.geometry.box_corners (the only corner construction); the tests below check it, and
the two users that reorder or project it: the metrics' footprint and the camera's 2D rectangle."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from avsim.geometry import BOX_EDGES, box_corners, box_points, clip_box_near

# OpenPCDet's boxes_to_corners_3d template (pcdet/utils/box_utils.py), in units of the box size.
OPENPCDET_TEMPLATE = np.array([[1, 1, -1], [1, -1, -1], [-1, -1, -1], [-1, 1, -1],
                               [1, 1, 1], [1, -1, 1], [-1, -1, 1], [-1, 1, 1]]) / 2


def test_corners_of_an_axis_aligned_box_are_its_extremes():
    c = box_corners([1.0, 2.0, 3.0, 4.0, 2.0, 1.0, 0.0])
    assert c.shape == (8, 3)
    expected = np.array([1.0, 2.0, 3.0]) + OPENPCDET_TEMPLATE * [4.0, 2.0, 1.0]
    np.testing.assert_allclose(c, expected, atol=1e-12)


def test_a_quarter_turn_puts_the_length_along_y():
    c = box_corners([0.0, 0.0, 0.0, 4.0, 2.0, 1.0, math.pi / 2])
    np.testing.assert_allclose(np.ptp(c, axis=0), [2.0, 4.0, 1.0], atol=1e-12)
    # corner 0 is (+l/2, +w/2) in the box's axes: heading +y, the box's +y is world −x
    np.testing.assert_allclose(c[0], [-1.0, 2.0, -0.5], atol=1e-12)


def test_edges_have_the_box_sizes_and_the_top_face_lies_above_the_bottom():
    rng = np.random.default_rng(4)
    for _ in range(20):
        box = np.r_[rng.uniform(-3, 3, 3), rng.uniform(0.2, 2, 3), rng.uniform(-math.pi, math.pi)]
        c = box_corners(box)
        lengths = np.linalg.norm(c[BOX_EDGES[:, 0]] - c[BOX_EDGES[:, 1]], axis=1)
        l, w, h = box[3:6]
        np.testing.assert_allclose(np.sort(lengths), np.sort([l, w] * 4 + [h] * 4), rtol=1e-12)
        np.testing.assert_allclose(c[4:, :2], c[:4, :2], atol=1e-12)  # corner k + 4 above k
        np.testing.assert_allclose(c[4:, 2] - c[:4, 2], h, rtol=1e-12)
        np.testing.assert_allclose(c.mean(axis=0), box[:3], atol=1e-12)
    assert sorted(map(tuple, np.sort(BOX_EDGES, axis=1))) == sorted(
        (i, j) for i, j in itertools.combinations(range(8), 2)
        if np.count_nonzero(OPENPCDET_TEMPLATE[i] != OPENPCDET_TEMPLATE[j]) == 1)


def test_corners_broadcast_over_leading_axes():
    rng = np.random.default_rng(5)
    boxes = np.c_[rng.uniform(-2, 2, (6, 3)), rng.uniform(0.3, 1.5, (6, 3)), rng.uniform(-3, 3, 6)].reshape(2, 3, 7)
    many = box_corners(boxes)
    assert many.shape == (2, 3, 8, 3)
    for i, j in itertools.product(range(2), range(3)):
        np.testing.assert_array_equal(many[i, j], box_corners(boxes[i, j]))
    np.testing.assert_array_equal(box_points(boxes[0, 0], np.zeros((1, 3)))[0], boxes[0, 0, :3])


def test_near_plane_clipping_keeps_the_front_and_adds_the_crossings():
    # a unit cube straddling z = 0.5: corners at z = 0 and 1; the 4 uprights cross the plane at z = 0.5
    cube = box_corners([0.0, 0.0, 0.5, 1.0, 1.0, 1.0, 0.0])
    pts, ok = clip_box_near(cube, 0.5)
    assert pts.shape == (20, 3) and ok.shape == (20,)
    assert ok[:8].tolist() == [False] * 4 + [True] * 4
    assert ok[8:].tolist() == [False] * 8 + [True] * 4
    np.testing.assert_allclose(pts[8:][ok[8:]][:, 2], 0.5)
    np.testing.assert_allclose(pts[8:][ok[8:]][:, :2], cube[:4, :2])
    _, ok_all = clip_box_near(cube, -1.0)
    assert ok_all[:8].all() and not ok_all[8:].any()
    _, ok_none = clip_box_near(cube, 2.0)
    assert not ok_none.any()


def test_metrics_footprint_is_the_bottom_face_counter_clockwise():
    from avsim.train.metrics import box_corners_bev, iou_3d

    box = np.array([1.0, -0.5, 0.2, 1.1, 0.6, 1.7, 0.7])
    bev = box_corners_bev(box)
    np.testing.assert_array_equal(bev, box_corners(box)[[0, 3, 2, 1], :2])
    x, y = bev[:, 0], bev[:, 1]
    area = 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    assert area == pytest.approx(1.1 * 0.6)  # positive: counter-clockwise
    turned = box.copy()
    turned[6] += math.pi  # the same footprint
    assert iou_3d(box, turned) == pytest.approx(1.0)


def test_camera_rect_is_the_hull_of_the_projected_corners(tmp_path):
    """The camera's pixel rect of a box in front of it equals the extremes of its 8 corners projected by
    the pinhole (independent: K applied by hand), ±1 px of margin."""
    from avsim.config import SceneConfig
    from avsim.geometry import camera_matrix, world_from_camera
    from avsim.sensors.camera_render import CameraRenderer

    cfg = SceneConfig()
    cam = CameraRenderer.__new__(CameraRenderer)  # only the geometry the rect needs
    cam.world_from_camera, cam.K = world_from_camera(cfg), camera_matrix(cfg)
    cam.lens = type("Lens", (), {"pad_x": 0, "pad_y": 0})()
    box = np.array([2.5, 0.3, 0.9, 0.5, 0.4, 1.7, 0.4])
    rect = cam._box_rects(box_corners(box)[None])[0]
    T = cam.world_from_camera
    pc = (box_corners(box) - T[:3, 3]) @ T[:3, :3]
    uv = pc[:, :2] / pc[:, 2:3] * np.diag(cam.K)[:2] + cam.K[:2, 2]
    np.testing.assert_allclose(rect, np.r_[uv.min(0) - 1, uv.max(0) + 1], atol=1e-9)


def _random_pose(rng: np.random.Generator, tilt: bool) -> np.ndarray:
    from avsim.geometry import pose, rot_z
    R = rot_z(rng.uniform(-math.pi, math.pi))
    if tilt:
        a = rng.uniform(-0.3, 0.3)
        R = R @ np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    return pose(R, rng.uniform(-2, 2, 3))


def test_to_frame_undoes_transform():
    from avsim.geometry import invert, to_frame, transform
    rng = np.random.default_rng(1)
    for _ in range(20):
        T = _random_pose(rng, tilt=True)
        p = rng.uniform(-5, 5, (7, 3))
        np.testing.assert_allclose(to_frame(T, transform(T, p)), p, atol=1e-12)
        np.testing.assert_allclose(to_frame(T, p), transform(invert(T), p), atol=1e-12)


def test_a_box_moved_into_a_frame_keeps_its_corners():
    """boxes_to_frame's box has the corners of the outer box carried point by point into the frame, in the
    same order (a yaw wrapped by 2π gives the same corners), for any turn about z."""
    from avsim.geometry import boxes_to_frame, to_frame
    rng = np.random.default_rng(2)
    for _ in range(20):
        T = _random_pose(rng, tilt=False)
        boxes = np.c_[rng.uniform(-3, 3, (5, 3)), rng.uniform(0.2, 1.5, (5, 3)), rng.uniform(-9, 9, 5)]
        inner = boxes_to_frame(T, boxes)
        assert np.all(np.abs(inner[:, 6]) <= math.pi)
        np.testing.assert_array_equal(inner[:, 3:6], boxes[:, 3:6])
        np.testing.assert_allclose(box_corners(inner), to_frame(T, box_corners(boxes)), atol=1e-12)


def test_quaternions_match_known_rotations_and_round_trip():
    from avsim.geometry import matrix_from_quat, quat_from_matrix, rot_z
    h = math.sqrt(0.5)
    np.testing.assert_allclose(quat_from_matrix(rot_z(math.pi / 2)), (0, 0, h, h), atol=1e-15)
    np.testing.assert_allclose(quat_from_matrix(np.diag([1.0, -1.0, -1.0])), (1, 0, 0, 0), atol=1e-15)
    assert quat_from_matrix(rot_z(-3.0))[3] >= 0  # w ≥ 0 whatever the turn
    np.testing.assert_allclose(matrix_from_quat(0, 0, 2 * h, 2 * h), rot_z(math.pi / 2), atol=1e-15)
    rng = np.random.default_rng(3)
    for _ in range(20):
        R = _random_pose(rng, tilt=True)[:3, :3]
        np.testing.assert_allclose(matrix_from_quat(*quat_from_matrix(R)), R, atol=1e-12)
    with pytest.raises(ValueError):
        matrix_from_quat(0, 0, 0, 0)
