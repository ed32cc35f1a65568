"""The walkers' articulated bodies as capsules, a sphere and boxes, posed at any time.

One geometry for every sensor: the camera renders these primitives, the LIDAR intersects them, the
labels enclose them. Segment lengths follow Winter's anthropometric ratios of body height; widths scale
with the individual's girth. The feet come from :mod:`avsim.world.gait`, so a foot's sole is on the
floor exactly at its contacts; the legs reach them by two-bone inverse kinematics (knees forward).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CAPSULES = ("neck", "upper_arm_L", "upper_arm_R", "forearm_L", "forearm_R",
            "thigh_L", "thigh_R", "shin_L", "shin_R")
SPHERES = ("head",)
BOXES = ("torso", "pelvis", "foot_L", "foot_R")
PART_COLOR = {"neck": "skin", "head": "skin", "upper_arm_L": "top", "upper_arm_R": "top",
              "forearm_L": "skin", "forearm_R": "skin", "torso": "top", "pelvis": "bottom",
              "thigh_L": "bottom", "thigh_R": "bottom", "shin_L": "bottom", "shin_R": "bottom",
              "foot_L": "shoes", "foot_R": "shoes"}


@dataclass(frozen=True)
class BodyDims:
    """Segment sizes (metres) of one individual."""

    height: float
    hip_z: float
    hip_half: float
    thigh: float
    shin: float
    ankle_z: float
    foot_len: float
    foot_w: float
    foot_h: float
    shoulder_z: float
    shoulder_half: float
    upper_arm: float
    forearm: float
    head_r: float
    neck_len: float
    r_thigh: float
    r_shin: float
    r_upper_arm: float
    r_forearm: float
    r_neck: float
    torso_half: tuple[float, float]  # (depth, width) half extents
    pelvis_half: tuple[float, float, float]


def body_dims(height_m: float, girth: float) -> BodyDims:
    H, g, s = height_m, girth, height_m / 1.75
    head_r = 0.052 * H
    return BodyDims(
        height=H, hip_z=0.530 * H, hip_half=0.05 * H * g, thigh=0.245 * H, shin=0.246 * H,
        ankle_z=0.039 * H, foot_len=0.152 * H, foot_w=0.055 * H, foot_h=0.045 * H,
        shoulder_z=0.818 * H, shoulder_half=0.118 * H * g, upper_arm=0.186 * H, forearm=0.20 * H,
        head_r=head_r, neck_len=H - 2 * head_r - 0.818 * H, r_thigh=0.068 * s * g,
        r_shin=0.05 * s * g, r_upper_arm=0.043 * s * g, r_forearm=0.035 * s * g, r_neck=0.05 * s,
        torso_half=(0.105 * s * g, 0.16 * s * g), pelvis_half=(0.10 * s * g, 0.15 * s * g, 0.07 * s))


@dataclass(frozen=True)
class BodyPose:
    """Posed primitives at T times, world frame, metres (see the module docstring)."""

    capsule_p0: np.ndarray      # (T, C, 3)
    capsule_p1: np.ndarray      # (T, C, 3)
    capsule_radius: np.ndarray  # (C,)
    sphere_center: np.ndarray   # (T, S, 3)
    sphere_radius: np.ndarray   # (S,)
    box_center: np.ndarray      # (T, B, 3)
    box_rot: np.ndarray         # (T, B, 3, 3), columns = box axes in the world
    box_half: np.ndarray        # (B, 3)
    capsule_names: tuple = CAPSULES
    sphere_names: tuple = SPHERES
    box_names: tuple = BOXES


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _frame(yaw: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    """(T, 3, 3) rotation: columns forward (pitched), lateral (left), up."""
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    fwd = np.stack([cy * cp, sy * cp, sp], axis=-1)
    lat = np.stack([-sy, cy, np.zeros_like(yaw)], axis=-1)
    up = np.cross(fwd, lat)
    return np.stack([fwd, lat, up], axis=-1)


def leg_ik(hip: np.ndarray, ankle: np.ndarray, forward: np.ndarray, a: float, b: float) -> np.ndarray:
    """Knee positions (T, 3) for thigh ``a`` and shin ``b``, bending toward ``forward``.

    If the ankle is out of reach, the leg straightens and both segments stretch to meet it, so the
    foot stays exactly where the gait put it.
    """
    d_vec = ankle - hip
    d = np.linalg.norm(d_vec, axis=-1)
    u = d_vec / np.maximum(d, 1e-12)[:, None]
    scale = np.maximum(d / (a + b), 1.0)
    a_s = a * scale
    b_s = b * scale
    x = (a_s**2 - b_s**2 + d**2) / (2 * np.maximum(d, 1e-12))
    y = np.sqrt(np.maximum(a_s**2 - x**2, 0.0))
    n = forward - (forward * u).sum(-1, keepdims=True) * u
    n = _unit(n)
    return hip + u * x[:, None] + n * y[:, None]


def pose_from_parts(dims: BodyDims, pelvis_xy: np.ndarray, heading: np.ndarray,
                    feet: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]], step_len: float) -> BodyPose:
    """Pose the body from the pelvis track and the feet (heel point, yaw, pitch per foot)."""
    T = len(heading)
    fwd = np.stack([np.cos(heading), np.sin(heading), np.zeros(T)], axis=-1)
    lat = np.stack([-np.sin(heading), np.cos(heading), np.zeros(T)], axis=-1)
    up = np.array([0.0, 0.0, 1.0])
    foot_rot, foot_ctr, ankle = {}, {}, {}
    for f in "LR":
        heel, yaw, pitch = feet[f]
        R = _frame(yaw, pitch)
        foot_rot[f] = R
        foot_ctr[f] = heel + R @ np.array([dims.foot_len / 2, 0.0, dims.foot_h / 2])
        ankle[f] = heel + R @ np.array([0.25 * dims.foot_len, 0.0, dims.ankle_z])
    # pelvis bob: lowest in double support, when the feet are furthest apart
    spread = np.linalg.norm((ankle["L"] - ankle["R"])[:, :2], axis=-1)
    hip_z = dims.hip_z - 0.045 * np.clip(spread / max(step_len, 1e-3), 0.0, 1.2) ** 2
    pelvis = np.c_[pelvis_xy, hip_z]
    side = {"L": 1.0, "R": -1.0}
    hip = {f: pelvis + side[f] * dims.hip_half * lat for f in "LR"}
    knee = {f: leg_ik(hip[f], ankle[f], fwd, dims.thigh, dims.shin) for f in "LR"}
    rise = (hip_z - dims.hip_z)[:, None] * up
    shoulder_c = np.c_[pelvis_xy, np.full(T, dims.shoulder_z)] + rise
    segs = {}
    for f in "LR":
        other = "R" if f == "L" else "L"
        # the arm swings with the opposite leg
        swing = 1.2 * ((ankle[other][:, :2] - pelvis_xy) * fwd[:, :2]).sum(-1)
        swing = np.clip(swing, -0.6, 0.6)
        sh = shoulder_c + side[f] * dims.shoulder_half * lat
        abduct = 0.08
        d_up = _unit(-np.cos(swing)[:, None] * up + np.sin(swing)[:, None] * fwd
                     + side[f] * abduct * lat)
        elbow = sh + dims.upper_arm * d_up
        flex = 0.25 + 0.5 * np.maximum(swing, 0.0)
        d_fo = _unit(-np.cos(swing + flex)[:, None] * up + np.sin(swing + flex)[:, None] * fwd
                     + side[f] * abduct * lat)
        segs[f"upper_arm_{f}"] = (sh, elbow)
        segs[f"forearm_{f}"] = (elbow, elbow + dims.forearm * d_fo)
        segs[f"thigh_{f}"] = (hip[f], knee[f])
        segs[f"shin_{f}"] = (knee[f], ankle[f])
    neck_top = shoulder_c + dims.neck_len * up
    segs["neck"] = (shoulder_c - 0.03 * up, neck_top)
    head = neck_top + dims.head_r * up
    radius = {"neck": dims.r_neck, "upper_arm": dims.r_upper_arm, "forearm": dims.r_forearm,
              "thigh": dims.r_thigh, "shin": dims.r_shin}
    cap_r = np.array([radius[name.rsplit("_", 1)[0] if name != "neck" else "neck"] for name in CAPSULES])
    torso_bottom = hip_z + dims.pelvis_half[2]
    torso_top = shoulder_c[:, 2] + 0.02
    torso_ctr = np.c_[pelvis_xy, (torso_bottom + torso_top) / 2]
    body_R = np.stack([fwd, lat, np.broadcast_to(up, (T, 3))], axis=-1)
    torso_half_h = (dims.shoulder_z + 0.02 - dims.hip_z - dims.pelvis_half[2]) / 2
    box_center = np.stack([torso_ctr, pelvis, foot_ctr["L"], foot_ctr["R"]], axis=1)
    box_rot = np.stack([body_R, body_R, foot_rot["L"], foot_rot["R"]], axis=1)
    box_half = np.array([[dims.torso_half[0], dims.torso_half[1], torso_half_h],
                         list(dims.pelvis_half),
                         [dims.foot_len / 2, dims.foot_w / 2, dims.foot_h / 2],
                         [dims.foot_len / 2, dims.foot_w / 2, dims.foot_h / 2]])
    return BodyPose(
        capsule_p0=np.stack([segs[n][0] for n in CAPSULES], axis=1),
        capsule_p1=np.stack([segs[n][1] for n in CAPSULES], axis=1),
        capsule_radius=cap_r, sphere_center=head[:, None, :], sphere_radius=np.array([dims.head_r]),
        box_center=box_center, box_rot=box_rot, box_half=box_half)


def pose_bodies(walker, t) -> BodyPose:
    """The walker's body at times ``t`` (T,) seconds."""
    return walker.body(np.atleast_1d(np.asarray(t, dtype=float)))


def enclosing_box(p: BodyPose, yaw: np.ndarray) -> np.ndarray:
    """(T, 7) tightest boxes (x, y, z, l, w, h, yaw) around every primitive, axes along ``yaw`` (T,).

    Its bottom is the lowest point of the body (the floor while a foot is down), its top the head.
    """
    T = len(yaw)
    fwd = np.stack([np.cos(yaw), np.sin(yaw)], axis=-1)
    lat = np.stack([-np.sin(yaw), np.cos(yaw)], axis=-1)
    lo = np.full((T, 3), np.inf)
    hi = np.full((T, 3), -np.inf)

    def grow(pts: np.ndarray, rad: np.ndarray) -> None:  # pts (T, n, 3), rad (n,)
        xy = pts[..., :2]
        coords = np.stack([(xy * fwd[:, None]).sum(-1), (xy * lat[:, None]).sum(-1), pts[..., 2]], -1)
        lo[:] = np.minimum(lo, (coords - rad[None, :, None]).min(axis=1))
        hi[:] = np.maximum(hi, (coords + rad[None, :, None]).max(axis=1))

    grow(np.concatenate([p.capsule_p0, p.capsule_p1], axis=1), np.r_[p.capsule_radius, p.capsule_radius])
    grow(p.sphere_center, p.sphere_radius)
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    corners = p.box_center[:, :, None, :] + np.einsum("tbij,bcj->tbci", p.box_rot,
                                                      signs[None, :, :] * p.box_half[:, None, :])
    grow(corners.reshape(T, -1, 3), np.zeros(corners.shape[1] * 8))
    mid = (lo + hi) / 2
    center_xy = mid[:, :1] * fwd + mid[:, 1:2] * lat
    z0 = np.maximum(lo[:, 2], 0.0)
    return np.c_[center_xy, (z0 + hi[:, 2]) / 2, hi[:, 0] - lo[:, 0], hi[:, 1] - lo[:, 1],
                 hi[:, 2] - z0, yaw]
