"""The rotating LIDAR: geometry against independent closed forms and brute force, labels, noise, files.

Ray origins and directions are rebuilt here from Ouster's published formulas (encoder angle
2π(1 − c/W), beam azimuth offsets, beam-origin offset), not taken from the sensor module.
"""

from __future__ import annotations

import csv
import json
import math
import zlib
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
import pytest

from avsim.config import ConfigError, load_scene
from avsim.geometry import transform, world_from_lidar
from avsim.io.scans import ScanLayout, decode_scan
from avsim.sensors import lidar as L

NOISE_OFF = ["lidar.range_noise_std_m=0.0", "lidar.range_quantum_m=0.0", "lidar.dropout_probability=0.0"]


def make_cfg(*overrides: str):
    return load_scene("pedaware-lab", list(overrides)).draw(np.random.default_rng(0))


def rng_for(name: str) -> np.random.Generator:
    return np.random.default_rng(zlib.crc32(name.encode()))


# --------------------------------------------------------------------------------------------------
# A stand-in walker: rigid primitives in a local frame, moving at constant velocity and yaw rate
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FakeBodies:
    capsule_p0: np.ndarray
    capsule_p1: np.ndarray
    capsule_radius: np.ndarray
    sphere_center: np.ndarray
    sphere_radius: np.ndarray
    box_center: np.ndarray
    box_rot: np.ndarray
    box_half: np.ndarray
    capsule_names: tuple = ()
    sphere_names: tuple = ()
    box_names: tuple = ()


def rz(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


class FakeWalker:
    """Capsules (p0, p1, r), spheres (c, r), boxes (c, half, R_local) in a local frame (x forward,
    z up); world pose at t: yaw0 + yaw_rate·t about z, then translation pos0 + vel·t."""

    def __init__(self, capsules=(), spheres=(), boxes=(), pos0=(0, 0, 0), vel=(0, 0, 0), yaw0=0.0,
                 yaw_rate=0.0):
        self.caps = [(np.array(a, float), np.array(b, float), float(r)) for a, b, r in capsules]
        self.sph = [(np.array(c, float), float(r)) for c, r in spheres]
        self.boxes = [(np.array(c, float), np.array(h, float), np.asarray(R, float)) for c, h, R in boxes]
        self.pos0, self.vel = np.array(pos0, float), np.array(vel, float)
        self.yaw0, self.yaw_rate = yaw0, yaw_rate
        self.individual = SimpleNamespace(colors={})

    def _frame(self, t):
        t = np.atleast_1d(np.asarray(t, float))
        return rz(self.yaw0 + self.yaw_rate * t), self.pos0 + t[:, None] * self.vel, t

    def pose(self, t) -> FakeBodies:
        R, p, t = self._frame(t)
        T = len(t)

        def w(x):  # local (k, 3) → world (T, k, 3)
            return np.einsum("tij,kj->tki", R, np.reshape(x, (-1, 3))) + p[:, None, :]

        return FakeBodies(
            capsule_p0=w([c[0] for c in self.caps]) if self.caps else np.zeros((T, 0, 3)),
            capsule_p1=w([c[1] for c in self.caps]) if self.caps else np.zeros((T, 0, 3)),
            capsule_radius=np.array([c[2] for c in self.caps]),
            sphere_center=w([s[0] for s in self.sph]) if self.sph else np.zeros((T, 0, 3)),
            sphere_radius=np.array([s[1] for s in self.sph]),
            box_center=w([b[0] for b in self.boxes]) if self.boxes else np.zeros((T, 0, 3)),
            box_rot=(np.einsum("tij,kjl->tkil", R, np.array([b[2] for b in self.boxes]))
                     if self.boxes else np.zeros((T, 0, 3, 3))),
            box_half=np.array([b[1] for b in self.boxes]).reshape(-1, 3))

    def local_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Tight local axis-aligned bounds of all parts."""
        pts = []
        for a, b, r in self.caps:
            pts += [a - r, a + r, b - r, b + r]
        for c, r in self.sph:
            pts += [c - r, c + r]
        signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
        for c, h, R in self.boxes:
            pts += list(c + (signs * h) @ R.T)
        pts = np.array(pts)
        return pts.min(0), pts.max(0)

    def box(self, t) -> np.ndarray:
        """(T, 7) tight world boxes x, y, z, l, w, h, yaw."""
        R, p, t = self._frame(t)
        lo, hi = self.local_bounds()
        c = (lo + hi) / 2
        ctr = np.einsum("tij,j->ti", R, c) + p
        ext = np.broadcast_to(hi - lo, (len(t), 3))
        return np.c_[ctr, ext, self.yaw0 + self.yaw_rate * t]


def fake_pose(walker, t):
    return walker.pose(t)


def person_like(pos0, vel=(0, 0, 0), yaw0=0.0, yaw_rate=0.0) -> FakeWalker:
    """A crude person: legs and arms as capsules, a head sphere, torso and feet as boxes."""
    I3 = np.eye(3)
    return FakeWalker(
        capsules=[((0, 0.1, 0.1), (0.15, 0.1, 0.9), 0.07), ((0, -0.1, 0.1), (-0.15, -0.1, 0.9), 0.07),
                  ((0, 0.25, 1.45), (0.1, 0.3, 0.85), 0.045), ((0, -0.25, 1.45), (-0.1, -0.3, 0.85), 0.045)],
        spheres=[((0, 0, 1.65), 0.1)],
        boxes=[((0, 0, 1.2), (0.11, 0.18, 0.3), I3), ((0.1, 0.1, 0.04), (0.12, 0.05, 0.04), I3),
               ((-0.1, -0.1, 0.04), (0.12, 0.05, 0.04), I3)],
        pos0=pos0, vel=vel, yaw0=yaw0, yaw_rate=yaw_rate)


def fake_world(cfg, walkers, duration_s=0.35):
    return SimpleNamespace(cfg=cfg, duration_s=duration_s, walkers=walkers, seed=0, session=0)


# --------------------------------------------------------------------------------------------------
# Independent ray construction (Ouster's formulas)
# --------------------------------------------------------------------------------------------------
def rays_world(cfg, alt_deg, az_deg, offset_mm):
    """Origins (W, 3) and directions (B, W, 3), world frame."""
    W = cfg.lidar.columns
    enc = 2 * np.pi * (1 - np.arange(W) / W)
    th = enc[None, :] - np.deg2rad(az_deg)[:, None]
    ph = np.deg2rad(alt_deg)[:, None] + 0 * th
    d_l = np.stack([np.cos(th) * np.cos(ph), np.sin(th) * np.cos(ph), np.sin(ph)], -1)
    o_l = offset_mm / 1000 * np.stack([np.cos(enc), np.sin(enc), 0 * enc], -1)
    T = world_from_lidar(cfg)
    return transform(T, o_l), d_l @ T[:3, :3].T


def room_distance(cfg, o, d):
    """Distance along each ray to the room's box, by slabs: (B, W)."""
    lo, hi = map(np.array, cfg.room.bounds_m)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(d > 0, (hi - o) / d, np.where(d < 0, (lo - o) / d, np.inf))
    return t.min(-1)


OUSTER_JSON = {  # altitudes like an OS1-64 (non-uniform), azimuth offsets ±3°, OS1's beam-origin offset
    "beam_intrinsics": {
        "beam_altitude_angles": list(np.round(np.linspace(21.0, -21.5, 64) + 0.2 * np.sin(np.arange(64)), 3)),
        "beam_azimuth_angles": [3.1 if i % 4 == 0 else (1.0 if i % 4 == 1 else (-1.0 if i % 4 == 2 else -3.1))
                                for i in range(64)],
        "lidar_origin_to_beam_origin_mm": 15.806},
    "lidar_mode": "1024x10"}


@pytest.fixture
def ouster_json(tmp_path):
    path = tmp_path / "os1.json"
    path.write_text(json.dumps(OUSTER_JSON))
    return str(path)


@pytest.mark.parametrize("tables", ["uniform", "ouster"])
def test_room_ranges_exact_and_beam_angles(tables, ouster_json):
    extra = [f"lidar.metadata_json={json.dumps(ouster_json)}"] if tables == "ouster" else []
    cfg = make_cfg(*NOISE_OFF, "lidar.columns=512", "lidar.yaw_deg=25", "lidar.x_m=0.3",
                   "lidar.y_m=-0.2", "lidar.min_range_m=0.0", *extra)
    if tables == "ouster":
        bi = OUSTER_JSON["beam_intrinsics"]
        alt, az, off = (np.array(bi["beam_altitude_angles"]), np.array(bi["beam_azimuth_angles"]),
                        bi["lidar_origin_to_beam_origin_mm"])
    else:
        alt, az, off = np.linspace(22.5, -22.5, 64), np.zeros(64), 0.0
    caster = L.LidarCaster(cfg, fake_pose)
    scan = caster.scan(0, [], np.random.default_rng(0))
    assert scan.shape == (len(alt), 512) and scan.dtype == L.SCAN_DTYPE
    np.testing.assert_allclose(L.calibration(cfg)["beam_altitude_deg"], alt)
    o, d = rays_world(cfg, alt, az, off)
    expect = room_distance(cfg, o[None], d)
    assert (scan["range"] > 0).all()  # the rig is out of the beams' reach at the default heights
    # Ouster's range = beam-origin offset + distance along the beam
    err = np.abs(scan["range"] - off / 1000 - expect)
    assert err.max() < 1e-3, err.max()
    # every point lies on a room surface (in the world frame)
    pts = transform(world_from_lidar(cfg), np.stack([scan["x"], scan["y"], scan["z"]], -1).astype(float))
    lo, hi = map(np.array, cfg.room.bounds_m)
    gap = np.minimum(np.abs(pts - lo), np.abs(pts - hi)).min(-1)
    assert gap.max() < 1e-3
    # elevation and azimuth of each point as seen from its beam origin: the configured tables
    W = 512
    enc = 2 * np.pi * (1 - np.arange(W) / W)
    rel = np.stack([scan["x"], scan["y"], scan["z"]], -1) - off / 1000 * np.stack(
        [np.cos(enc), np.sin(enc), 0 * enc], -1)
    elev = np.degrees(np.arctan2(rel[..., 2], np.hypot(rel[..., 0], rel[..., 1])))
    np.testing.assert_allclose(elev, np.broadcast_to(alt[:, None], elev.shape), atol=1e-3)
    azim = np.degrees(np.angle(np.exp(1j * (np.arctan2(rel[..., 1], rel[..., 0]) - enc[None]))))
    np.testing.assert_allclose(azim, np.broadcast_to(-az[:, None], azim.shape), atol=1e-3)
    np.testing.assert_array_equal(scan["ring"], np.broadcast_to(np.arange(len(alt))[:, None], (len(alt), W)))
    # intensity: reflectivity × cos(incidence) of the surface hit
    lc = cfg.lidar
    z_hit = pts[..., 2]
    refl = np.where(np.abs(z_hit) < 1e-3, lc.floor_reflectivity,
                    np.where(np.abs(z_hit - hi[2]) < 1e-3, lc.ceiling_reflectivity, lc.wall_reflectivity))
    axis = np.argmin(np.minimum(np.abs(pts - lo), np.abs(pts - hi)), axis=-1)
    cos = np.abs(np.take_along_axis(d, axis[..., None], -1)[..., 0])
    np.testing.assert_allclose(scan["intensity"], refl * cos, atol=1e-5)


def test_uniform_beams_span_the_configured_fov():
    cfg = make_cfg("lidar.beams=16", "lidar.vfov_deg=30", "lidar.columns=512")
    meta = L.calibration(cfg)
    alt = np.array(meta["beam_altitude_deg"])
    np.testing.assert_allclose(alt, np.linspace(15, -15, 16))
    assert np.all(np.diff(alt) < 0)  # ring 0 is the top beam
    assert meta["world_from_lidar"][2][3] == pytest.approx(cfg.lidar.height_m)


def test_bad_metadata_json_names_the_field(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"beam_intrinsics": {"beam_azimuth_angles": [0]}}')
    for path in (str(bad), str(tmp_path / "missing.json")):
        cfg = make_cfg(f"lidar.metadata_json={json.dumps(path)}")
        with pytest.raises(ConfigError, match="lidar.metadata_json"):
            L.LidarCaster(cfg, fake_pose)


# --------------------------------------------------------------------------------------------------
# Walkers: exactness against brute force, beam counts, labels, column times
# --------------------------------------------------------------------------------------------------
def brute_force_hits(o, d, bodies_at, step=5e-4, t_range=(0.6, 2.8), chunk=64):
    """First hit distance by marching each ray in ``step`` increments over ``t_range`` and testing
    point membership in capsules, spheres and boxes (an independent formulation). o (n, 3), d (n, 3);
    ``bodies_at`` one pose (T = 1). Returns (n,) distance (inf = miss), accurate to ``step``."""
    s = np.arange(t_range[0], t_range[1], step)
    out = np.full(len(o), np.inf)
    for i0 in range(0, len(o), chunk):
        p = o[i0:i0 + chunk, None, :] + s[None, :, None] * d[i0:i0 + chunk, None, :]   # (k, S, 3)
        inside = np.zeros(p.shape[:2], bool)
        for a, b, r in zip(bodies_at.capsule_p0[0], bodies_at.capsule_p1[0], bodies_at.capsule_radius):
            ab = b - a
            u = np.clip((p - a) @ ab / (ab @ ab), 0, 1)
            inside |= np.linalg.norm(p - (a + u[..., None] * ab), axis=-1) <= r
        for c, r in zip(bodies_at.sphere_center[0], bodies_at.sphere_radius):
            inside |= np.linalg.norm(p - c, axis=-1) <= r
        for c, R, h in zip(bodies_at.box_center[0], bodies_at.box_rot[0], bodies_at.box_half):
            inside |= np.all(np.abs((p - c) @ R) <= h, axis=-1)
        first = np.argmax(inside, axis=1)
        out[i0:i0 + chunk] = np.where(inside.any(axis=1), s[first], np.inf)
    return out


@pytest.mark.parametrize("tables", ["uniform", "ouster"])
def test_walker_hits_match_brute_force(tables, ouster_json):
    if tables == "ouster":   # 64 beams with azimuth offsets and a beam-origin offset
        cfg = make_cfg(*NOISE_OFF, "lidar.columns=512", "lidar.min_range_m=0.0",
                       f"lidar.metadata_json={json.dumps(ouster_json)}")
        bi = OUSTER_JSON["beam_intrinsics"]
        alt, az, off = (np.array(bi["beam_altitude_angles"]), np.array(bi["beam_azimuth_angles"]),
                        bi["lidar_origin_to_beam_origin_mm"])
    else:
        cfg = make_cfg(*NOISE_OFF, "lidar.columns=512", "lidar.beams=32", "lidar.min_range_m=0.0")
        alt, az, off = np.linspace(22.5, -22.5, 32), np.zeros(32), 0.0
    nb = len(alt)
    tilted = rx(0.5) @ rz(np.array(0.7))
    w = FakeWalker(capsules=[((0, 0, 0.5), (0.2, 0.3, 1.6), 0.12)], spheres=[((0.1, -0.45, 1.3), 0.14)],
                   boxes=[((-0.05, 0.45, 1.0), (0.1, 0.15, 0.3), tilted)], pos0=(1.6, 0.4, 0), yaw0=0.3)
    caster = L.LidarCaster(cfg, fake_pose)
    t, inten, inst = caster.cast_geometry(0, [w])
    bodies = w.pose(np.zeros(1))
    o, d = rays_world(cfg, alt, az, off)
    cols = np.nonzero((inst == 1).any(0))[0]
    assert len(cols) > 20
    step = 2 if nb == 32 else 4
    cols = np.arange(max(cols.min() - 6, 0), min(cols.max() + 7, 512), step)   # the object and a margin
    bb, cc = np.meshgrid(np.arange(nb), cols, indexing="ij")
    ref = brute_force_hits(np.broadcast_to(o[cc.ravel()], (bb.size, 3)), d[bb.ravel(), cc.ravel()], bodies)
    got = np.where(inst[bb, cc].ravel() == 1, t[bb, cc].ravel(), np.inf)
    both = np.isfinite(ref) & np.isfinite(got)
    assert both.sum() > 100
    assert np.abs(ref[both] - got[both]).max() < 1.5e-3          # marching resolution 0.5 mm
    # disagreements in hit / miss only for grazing rays: the brute force misses slivers < its step
    assert (np.isfinite(ref) & ~np.isfinite(got)).sum() == 0
    assert (~np.isfinite(ref) & np.isfinite(got)).sum() <= 0.01 * both.sum()
    assert (inten[inst == 1] > 0).all() and (inten[inst == 1] <= 1).all()


def test_box_and_sphere_get_the_expected_number_of_beams():
    cfg = make_cfg(*NOISE_OFF, "lidar.columns=512")
    alt = np.deg2rad(np.linspace(22.5, -22.5, 64))
    th = np.angle(np.exp(1j * 2 * np.pi * (1 - np.arange(512) / 512)))
    h = cfg.lidar.height_m
    # an upright box of height 1.8 m standing on the floor, its 0.5 m wide face 2 m ahead along +x
    d, hx, hy, top = 2.0, 0.15, 0.25, 1.8
    box = FakeWalker(boxes=[((0, 0, top / 2), (hx, hy, top / 2), np.eye(3))], pos0=(d, 0, 0))
    scan = L.LidarCaster(cfg, fake_pose).scan(0, [box], np.random.default_rng(0))
    face = d - hx
    cols = (np.cos(th) > 0) & (np.abs(face * np.tan(th)) <= hy)
    zface = h + face * np.tan(alt)[:, None] / np.cos(th)[None, :]
    expect = (cols[None, :] & (zface >= 0) & (zface <= top)).sum()
    assert (scan["instance"] == 1).sum() == expect
    # a sphere at the LIDAR's height: the rays within asin(r / dist) of its centre
    r, dist, phi = 0.3, 1.5, np.deg2rad(-60)
    ball = FakeWalker(spheres=[((0, 0, h), r)], pos0=(dist * np.cos(phi), dist * np.sin(phi), 0))
    scan = L.LidarCaster(cfg, fake_pose).scan(0, [ball], np.random.default_rng(0))
    cosg = np.cos(alt)[:, None] * np.cos(th[None, :] - phi)
    assert (scan["instance"] == 1).sum() == (cosg > np.cos(np.arcsin(r / dist))).sum()


def test_labelled_points_lie_in_their_walkers_box_at_the_column_time():
    sigma, q = 0.02, 0.003
    cfg = make_cfg("lidar.columns=512", f"lidar.range_noise_std_m={sigma}", f"lidar.range_quantum_m={q}")
    walkers = [person_like((1.5, 0.3, 0), vel=(0.2, 1.2, 0), yaw0=1.4, yaw_rate=0.5),
               person_like((-1.2, -0.8, 0), vel=(1.3, 0.0, 0), yaw0=0.0),
               person_like((0.2, 1.3, 0), vel=(-0.9, -0.4, 0), yaw0=3.5, yaw_rate=-1.0)]
    caster = L.LidarCaster(cfg, fake_pose)
    T = world_from_lidar(cfg)
    for j in (0, 3):
        scan = caster.scan(j, walkers, np.random.default_rng(j))
        for k, w in enumerate(walkers):
            m = scan["instance"] == k + 1
            assert m.sum() > 100
            p = transform(T, np.stack([scan["x"][m], scan["y"][m], scan["z"][m]], -1).astype(float))
            box = w.box(j / cfg.lidar.rate_hz + scan["t_offset"][m].astype(float))
            rel = p - box[:, :3]
            c, s = np.cos(box[:, 6]), np.sin(box[:, 6])
            local = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2]], -1)
            grow = 6 * sigma + q
            assert np.all(np.abs(local) <= box[:, 3:6] / 2 + grow)


def test_column_times_follow_the_rotation_and_a_fast_walker_is_skewed():
    cfg = make_cfg(*NOISE_OFF, "lidar.columns=512")
    W, rate = 512, cfg.lidar.rate_hz
    h, r, v = cfg.lidar.height_m, 0.25, np.array([6.0, 0.0, 0.0])   # 6 m/s along +x, 1.6 m to the right
    c0 = np.array([-1.4, -1.6, h])
    ball = FakeWalker(spheres=[((0, 0, 0), r)], pos0=c0, vel=v)
    scan = L.LidarCaster(cfg, fake_pose).scan(2, [ball], np.random.default_rng(0))
    t_scan = 2 / rate
    np.testing.assert_allclose(scan["t_offset"], np.broadcast_to(np.arange(W) / (W * rate), (64, W)),
                               rtol=0, atol=1e-8)
    m = scan["instance"] == 1
    p = transform(world_from_lidar(cfg), np.stack([scan["x"][m], scan["y"][m], scan["z"][m]], -1).astype(float))
    t_col = t_scan + scan["t_offset"][m].astype(float)
    on_sphere = np.linalg.norm(p - (c0 + t_col[:, None] * v), axis=1) - r
    assert np.abs(on_sphere).max() < 1e-5                    # posed at each column's own time
    t_mid = t_scan + 0.5 / rate
    frozen = np.linalg.norm(p - (c0 + t_mid * v), axis=1) - r
    assert np.abs(frozen).max() > 0.05                        # a scan frozen at mid-scan would not fit
    # where the ball is seen: the column whose azimuth meets the ball's azimuth at that column's time
    cols = np.arange(W)
    tc = t_scan + cols / (W * rate)
    ctr = c0 + tc[:, None] * v
    th = 2 * np.pi * (1 - cols / W)
    gap = np.abs(np.angle(np.exp(1j * (th - np.arctan2(ctr[:, 1], ctr[:, 0])))))
    predicted = cols[np.argmin(gap)]
    seen = np.nonzero(m.any(0))[0]
    assert abs(0.5 * (seen.min() + seen.max()) - predicted) <= 1.0
    # and the skew: the frozen-at-mid-scan ball would be seen elsewhere
    cm = c0 + t_mid * v
    frozen_col = cols[np.argmin(np.abs(np.angle(np.exp(1j * (th - math.atan2(cm[1], cm[0]))))))]
    assert abs(frozen_col - predicted) >= 5


def test_min_range_max_range_and_dropout():
    h = 1.4
    near = FakeWalker(spheres=[((0, 0, h), 0.1)], pos0=(0.4, 0, 0))      # 0.3 m to its surface
    cfg = make_cfg(*NOISE_OFF, "lidar.columns=512", "lidar.min_range_m=0.5")
    scan = L.LidarCaster(cfg, fake_pose).scan(0, [near], np.random.default_rng(0))
    ok = scan["range"] > 0
    assert (scan["instance"] == 1).sum() == 0 and scan["range"][ok].min() >= 0.5
    assert (~ok).sum() > 0 and np.all(scan["x"][~ok] == 0) and np.all(scan["intensity"][~ok] == 0)
    cfg0 = make_cfg(*NOISE_OFF, "lidar.columns=512", "lidar.min_range_m=0.0")
    assert (L.LidarCaster(cfg0, fake_pose).scan(0, [near], np.random.default_rng(0))["instance"] == 1).sum() > 0
    cfg = make_cfg(*NOISE_OFF, "lidar.columns=512", "lidar.max_range_m=2.0")
    scan = L.LidarCaster(cfg, fake_pose).scan(0, [], np.random.default_rng(0))
    assert scan["range"].max() <= 2.0 and (scan["range"] == 0).mean() > 0.2
    p = 0.3
    cfg = make_cfg("lidar.range_noise_std_m=0.0", "lidar.columns=512", f"lidar.dropout_probability={p}")
    scan = L.LidarCaster(cfg, fake_pose).scan(0, [], np.random.default_rng(1))
    n = scan.size
    lost = (scan["range"] == 0).mean()
    assert abs(lost - p) < 5 * math.sqrt(p * (1 - p) / n)
    cfg = make_cfg(*NOISE_OFF, "lidar.columns=512", "lidar.dropout_min_intensity=0.4")
    scan = L.LidarCaster(cfg, fake_pose).scan(0, [], np.random.default_rng(0))
    kept = scan["range"] > 0
    assert kept.any() and (~kept).any() and scan["intensity"][kept].min() >= 0.4


def test_range_noise_and_quantisation():
    sigma, q = 0.02, 0.003
    cfg = make_cfg("lidar.columns=512", "lidar.dropout_probability=0.0", f"lidar.range_noise_std_m={sigma}",
                   f"lidar.range_quantum_m={q}")
    scan = L.LidarCaster(cfg, fake_pose).scan(0, [], np.random.default_rng(3))
    o, d = rays_world(cfg, np.linspace(22.5, -22.5, 64), np.zeros(64), 0.0)
    resid = scan["range"].astype(float) - room_distance(cfg, o[None], d)
    assert abs(resid.mean()) < 1e-3
    assert math.sqrt(sigma ** 2 + q ** 2 / 12) * 0.97 < resid.std() < math.sqrt(sigma ** 2 + q ** 2 / 12) * 1.03
    steps = scan["range"].astype(float) / q
    assert np.abs(steps - np.round(steps)).max() < 1e-3
    # the point moves with its range, along its beam
    np.testing.assert_allclose(np.sqrt(scan["x"].astype(float) ** 2 + scan["y"] ** 2 + scan["z"] ** 2),
                               scan["range"], rtol=1e-5)


# --------------------------------------------------------------------------------------------------
# Files and the real world
# --------------------------------------------------------------------------------------------------
def test_write_lidar_files_and_scan_selection(tmp_path):
    cfg = make_cfg("lidar.columns=512", "lidar.beams=16")
    walkers = [person_like((1.5, 0.3, 0), vel=(0.2, 1.2, 0)), person_like((-1.2, -0.8, 0), vel=(1.3, 0, 0))]
    world = fake_world(cfg, walkers, duration_s=0.35)
    calls = []
    meta = L.write_lidar(world, tmp_path / "a", rng_for, progress=lambda i, n: calls.append((i, n)),
                         pose=fake_pose).meta
    assert calls[-1] == (3, 3) and meta["scans_written"] == 3 == meta["scans_total"]
    with open(tmp_path / "a" / "lidar.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["scan"]) for r in rows] == [0, 1, 2]
    assert float(rows[1]["t_s"]) == pytest.approx(0.1)
    layout = ScanLayout.from_meta({**L.calibration(cfg), **meta})  # as meta.json holds it
    for r in rows:
        s = decode_scan((tmp_path / "a" / r["file"]).read_bytes(), layout)
        assert s.shape == (16, 512) and s.dtype == L.SCAN_DTYPE
        assert int(r["points"]) == (s["range"] > 0).sum()
        assert int(r["points_walker_1"]) == (s["instance"] == 2).sum() > 0
    json.dumps(meta)  # plain data
    assert "beam_azimuth_deg" in meta and "scan_format" in meta
    assert not set(L.calibration(cfg)) & set(meta)  # the calibration is written once, from the config
    # a subset gives the same bytes for the scans it casts
    L.write_lidar(world, tmp_path / "b", rng_for, select=np.array([2]), pose=fake_pose)
    assert (tmp_path / "b" / "lidar" / "000002.npz").read_bytes() == \
        (tmp_path / "a" / "lidar" / "000002.npz").read_bytes()
    assert not (tmp_path / "b" / "lidar" / "000000.npz").exists()
    with pytest.raises(ValueError, match="scans"):
        L.write_lidar(world, tmp_path / "c", rng_for, select=np.array([3]), pose=fake_pose)
    flat = L.flat_points(decode_scan((tmp_path / "a" / "lidar" / "000000.npz").read_bytes(), layout))
    assert flat.dtype == np.float32 and flat.shape == (int(rows[0]["points"]), 4)


def test_real_world_labels_and_culling_loses_nothing():
    from avsim.rng import stream
    from avsim.world import build_world, draw_individual

    cfg = make_cfg("lidar.columns=512", "lidar.beams=32", "lidar.range_noise_std_m=0.02")
    people = [draw_individual(i, cfg.walkers, stream(7, "person", i, "individual")) for i in range(2)]
    world = build_world(cfg, 7, 0, people, 1.5)
    caster = L.LidarCaster(cfg)
    scans = np.array([0, 3, 7, 11, 14])
    t, inten, inst = caster.cast_geometry(scans, world.walkers)
    # the same with no culling at all (every column of every scan for every walker)
    full = L.LidarCaster(cfg)
    full.candidate_columns = lambda w, t0: np.nonzero(np.ones((len(np.atleast_1d(t0)), 512), bool))
    t2, _, inst2 = full.cast_geometry(scans, world.walkers)
    np.testing.assert_array_equal(inst, inst2)
    np.testing.assert_array_equal(t, t2)
    T = world_from_lidar(cfg)
    for i, j in enumerate(scans):
        scan = caster.measure(t[i], inten[i], inst[i], np.random.default_rng(0))
        for k, w in enumerate(world.walkers):
            m = scan["instance"] == k + 1
            assert m.sum() > 30
            p = transform(T, np.stack([scan["x"][m], scan["y"][m], scan["z"][m]], -1).astype(float))
            box = w.box(j / cfg.lidar.rate_hz + scan["t_offset"][m].astype(float))
            rel = p - box[:, :3]
            c, s = np.cos(box[:, 6]), np.sin(box[:, 6])
            local = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2]], -1)
            assert np.all(np.abs(local) <= box[:, 3:6] / 2 + 6 * 0.02 + 0.003)


def test_rig_parts_are_hit_through_embree():
    from avsim.world.static import rig_parts

    # a wide vertical field of view so that the beams reach the mast and the microphone arms
    cfg = make_cfg(*NOISE_OFF, "lidar.columns=512", "lidar.vfov_deg=120", "lidar.min_range_m=0.0")
    scan = L.LidarCaster(cfg, fake_pose).scan(0, [], np.random.default_rng(0))
    alt = np.linspace(60, -60, 64)
    o, d = rays_world(cfg, alt, np.zeros(64), 0.0)
    room = room_distance(cfg, o[None], d)
    near = (scan["range"] > 0) & (scan["range"] < room - 1e-3)
    assert near.sum() > 50
    p = transform(world_from_lidar(cfg), np.stack([scan["x"][near], scan["y"][near], scan["z"][near]], -1)
                  .astype(float))
    gap = np.full(len(p), np.inf)
    for part in rig_parts(cfg):
        if part.name == "lidar_body":
            continue
        rel = p - part.center_m
        c, s = math.cos(part.yaw_rad), math.sin(part.yaw_rad)
        loc = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2]], -1)
        h = np.array(part.half_m)
        if part.kind == "box":
            g = np.abs(np.max(np.abs(loc) - h, axis=1))
        else:
            rad = np.hypot(loc[:, 0], loc[:, 1])
            side = np.where(np.abs(loc[:, 2]) <= h[2] + 1e-3, np.abs(rad - h[0]), np.inf)
            cap = np.where(rad <= h[0] + 1e-3, np.abs(np.abs(loc[:, 2]) - h[2]), np.inf)
            g = np.minimum(side, cap)
        gap = np.minimum(gap, g)
    assert gap.max() < 1e-3
    assert (scan["instance"][near] == 0).all()


@pytest.mark.parametrize("sets", [(), ("lidar.beam_origin_offset_mm=15.806",), ("lidar.range_quantum_m=0",)])
def test_compact_scans_decode_to_the_cast_scans_bit_for_bit(tmp_path, sets):
    """Every scan of a session: read back through meta.json equals what the caster produced (the old
    layout's array) in every field; x, y, z are r·(beam direction) to 0.1 mm from the beam tables."""
    cfg = make_cfg("lidar.columns=512", "lidar.beams=32", *sets)
    walkers = [person_like((1.5, 0.3, 0), vel=(0.2, 1.2, 0)), person_like((-1.2, -0.8, 0), vel=(1.3, 0, 0))]
    world = fake_world(cfg, walkers, duration_s=1.0)
    written = L.write_lidar(world, tmp_path, rng_for, pose=fake_pose).meta
    meta = json.loads(json.dumps({**L.calibration(cfg), **written}))  # as meta.json holds it
    caster = L.LidarCaster(cfg, fake_pose)
    base = int(rng_for("lidar").integers(0, 2 ** 63 - 1))
    layout = ScanLayout.from_meta(meta)
    alt = np.deg2rad(np.asarray(meta["beam_altitude_deg"]))[:, None]
    enc = 2 * np.pi * (1 - np.arange(meta["columns"]) / meta["columns"])
    n = meta["lidar_origin_to_beam_origin_mm"] / 1000
    for j in range(10):
        want = caster.scan(j, walkers, L.scan_rng(base, j))
        got = decode_scan((tmp_path / "lidar" / f"{j:06d}.npz").read_bytes(), layout)
        assert got.dtype == L.SCAN_DTYPE and got.tobytes() == want.tobytes(), j
        hit = got["range"] > 0
        assert hit.mean() > 0.9 and (got["instance"] > 0).any()
        along = got["range"].astype(float) - n
        expect_x = along * np.cos(alt) * np.cos(enc) + n * np.cos(enc)
        expect_z = along * np.sin(alt) + 0 * enc
        assert np.abs(np.where(hit, got["x"] - expect_x, 0)).max() < 1e-4
        assert np.abs(np.where(hit, got["z"] - expect_z, 0)).max() < 1e-4
        if cfg.lidar.range_quantum_m > 0:  # ranges on the 3 mm grid, exactly
            code = np.rint(got["range"] / 0.003)
            assert np.array_equal(code.astype(np.float32) * np.float32(0.003), got["range"])
        # intensity on its 1/65535 grid: within half a step of the unrounded value
        _, inten, _ = caster.cast_geometry(j, walkers)
        assert np.abs(np.where(hit, got["intensity"] - inten, 0)).max() <= 0.5 / 65535 + 1e-7
    size = np.mean([p.stat().st_size for p in (tmp_path / "lidar").glob("*.npz")])
    assert size < 32 * 512 * 28 / 8  # at least 8x smaller than the 28-byte records


def test_recorded_scans_keep_every_field_bit_for_bit_in_a_fraction_of_the_space(tmp_path):
    """An ingested scan's points follow no beam table (a real sensor's calibration, its own noise), so the
    points layout keeps every field: decoded equal to the array, with no meta.json needed, and smaller than
    the structured ``.npy``; a damaged file is a DatasetError naming it."""
    from avsim.config import DatasetError
    from avsim.io.scans import POINTS_FORMAT, decode_points, encode_points, read_scan

    rng = np.random.default_rng(5)
    B, W = 64, 1024
    scan = np.zeros((B, W), L.SCAN_DTYPE)
    hit = rng.uniform(size=(B, W)) < 0.9
    r = np.where(hit, rng.uniform(0.5, 6.0, (B, W)), 0).astype(np.float32)
    el = np.deg2rad(np.linspace(22.5, -22.5, B))[:, None] + rng.normal(0, 1e-3, (B, W))  # not a table
    az = 2 * np.pi * (1 - np.arange(W) / W)[None]
    scan["x"], scan["y"], scan["z"] = r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)
    scan["range"], scan["intensity"] = r, np.where(hit, rng.uniform(0, 1, (B, W)), 0)
    scan["ring"] = np.arange(B)[:, None]
    scan["t_offset"] = (np.arange(W) / (W * 10.0))[None]
    data = encode_points(scan)
    assert decode_points(data).tobytes() == scan.tobytes()
    assert encode_points(scan) == data  # the same bytes every time
    path = tmp_path / "000000.npz"
    path.write_bytes(data)
    np.save(tmp_path / "000000.npy", scan)
    assert read_scan(path, {"scan_file_format": POINTS_FORMAT}).tobytes() == scan.tobytes()
    assert path.stat().st_size < 0.75 * (tmp_path / "000000.npy").stat().st_size
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match="000000.npz"):
        read_scan(path, {"scan_file_format": POINTS_FORMAT})
    with pytest.raises(DatasetError, match="expected a"):
        encode_points(scan.reshape(-1))
