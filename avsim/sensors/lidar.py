"""The rotating LIDAR: world → organised scans with exact per-point instance labels.

Sensor model (Ouster OS1 conventions, see ``avsim.config.lidar``):

* ``beams`` rings (ring 0 = top beam) × ``columns`` columns per scan, ``rate_hz`` scans per second.
* Column ``c`` fires at encoder angle ``θ_c = 2π·(1 − c / columns)`` (column 0 looks along +x, the head
  turns clockwise seen from above) and at time ``t = scan / rate_hz + c / (columns · rate_hz)``;
  all beams of a column fire at the column's time.
* Beam ``b`` leaves from the beam origin ``n·(cos θ_c, sin θ_c, 0)`` (``n`` = lidar_origin_to_beam_origin)
  along azimuth ``θ_c − azimuth_b`` and altitude ``altitude_b``; the reported range is Ouster's:
  ``range = n + distance along the beam`` so that ``x = (range − n)·cos(θ_c − az_b)·cos(alt_b) + n·cos θ_c``
  (and likewise y, z = (range − n)·sin(alt_b)).

Geometry, cast against the same parts the camera renders (:mod:`avsim.world.static`):

* The static scene does not move, so its hits are cast **once per session** per (beam, column) ray:
  the six room planes in closed form (exact), the rig's and the occluders' parts (boxes and cylinders,
  less the LIDAR's own housing) as trimesh meshes through embree (``trimesh.ray.ray_pyembree``).
* The walkers' capsules, spheres and boxes are intersected **analytically** in vectorised numpy, each
  column's rays against the body posed at that column's own firing time (so a moving walker is skewed as
  by a real rotating sensor), after culling each walker to the columns it can occupy (the azimuth windows
  of its posed parts at knots every KNOT_COLUMNS columns) and each (column, part) to the beams whose
  altitude can reach the part.

Intensity is a range-independent remission in 0..1: ``reflectivity · |cos(incidence)|``.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..config import ConfigError, SceneConfig
from ..config.core import to_dict
from ..geometry import world_from_lidar
from ..io.files import write_rows
from ..io.scans import SCAN_DTYPE, ScanLayout, encode_scan, intensity_code, intensity_value
from ..rng import substream
from . import SensorOutput

#: Columns per culling knot: a walker's parts are posed at knots this many columns apart (6.25 ms at
#: 1024 × 10 Hz) and each column between two knots is tested against the union of both knots' azimuth
#: windows. A part moving along a straight path stays inside that union (to within the change of
#: asin(r / distance) over the path, < 1 mm here), so the margin below only has to cover the path's
#: curvature (a swinging foot at ~50 m/s² deviates < 1 mm over a knot interval).
KNOT_COLUMNS = 64
#: Extra radius (m) around every part when culling columns (a safety factor well above that deviation).
CULL_MARGIN_M = 0.05
#: Scans cast together by :func:`write_lidar` (fewer, larger numpy calls).
BATCH_SCANS = 8

PoseFn = Callable[[Any, np.ndarray], Any]


# ---------------------------------------------------------------------------------------------------
# Beam tables
# ---------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BeamModel:
    """The beam tables of one sensor.

    altitude_deg : (beams,) float, degrees above the horizon, ring order (ring 0 = top)
    azimuth_deg : (beams,) float, Ouster's beam_azimuth_angles (degrees; the beam points at θ_c − az)
    origin_offset_m : float, lidar_origin_to_beam_origin (metres)
    columns, rate_hz : scan layout
    """

    altitude_deg: np.ndarray
    azimuth_deg: np.ndarray
    origin_offset_m: float
    columns: int
    rate_hz: float

    @property
    def beams(self) -> int:
        return len(self.altitude_deg)

    def encoder_rad(self) -> np.ndarray:
        """(columns,) encoder angle of each column, radians: 2π·(1 − c/columns), wrapped to [0, 2π)."""
        c = np.arange(self.columns)
        return np.mod(2 * np.pi * (1.0 - c / self.columns), 2 * np.pi)

    def column_offsets_s(self) -> np.ndarray:
        """(columns,) firing time of each column from the scan's start, seconds."""
        return np.arange(self.columns) / (self.columns * self.rate_hz)


def load_ouster_metadata(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, float]:
    """(altitude_deg, azimuth_deg, origin_offset_mm) from an Ouster sensor metadata JSON.

    Accepts both layouts: the keys at the top level (firmware 1.x / ouster_ros ≤ 0.x) or under
    ``beam_intrinsics`` (firmware ≥ 2.0). Raises :class:`ConfigError` naming ``lidar.metadata_json``.
    """
    name = "lidar.metadata_json"
    try:
        data = json.loads(Path(path).read_text())
    except OSError as exc:
        raise ConfigError(f"{name}: cannot read {str(path)!r}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{name}: {str(path)!r} is not valid JSON: {exc}") from None
    src = data.get("beam_intrinsics", data) if isinstance(data, dict) else {}
    if "beam_altitude_angles" not in src:
        raise ConfigError(f"{name}: {str(path)!r} has no beam_altitude_angles (top level or under "
                          "beam_intrinsics)")
    alt = np.asarray(src["beam_altitude_angles"], dtype=float)
    az = np.asarray(src.get("beam_azimuth_angles", np.zeros(len(alt))), dtype=float)
    if alt.ndim != 1 or not 1 <= len(alt) <= 256 or az.shape != alt.shape:
        raise ConfigError(f"{name}: beam_altitude_angles and beam_azimuth_angles must be lists of the "
                          f"same length (1..256), got {alt.shape} and {az.shape}")
    if not (np.all(np.isfinite(alt)) and np.all(np.abs(alt) < 90) and np.all(np.isfinite(az))):
        raise ConfigError(f"{name}: beam angles must be finite degrees with |altitude| < 90")
    offset = float(src.get("lidar_origin_to_beam_origin_mm", 0.0))
    if not 0.0 <= offset <= 100.0:
        raise ConfigError(f"{name}: lidar_origin_to_beam_origin_mm {offset} is out of range [0, 100]")
    return alt, az, offset


def beam_model(cfg: SceneConfig) -> BeamModel:
    """The beam tables for ``cfg.lidar``: uniform over ``vfov_deg`` or from ``metadata_json``."""
    lc = cfg.lidar
    if lc.metadata_json:
        alt, az, offset_mm = load_ouster_metadata(lc.metadata_json)
    else:
        half = lc.vfov_deg / 2
        alt = np.linspace(half, -half, lc.beams) if lc.beams > 1 else np.zeros(1)
        az = np.zeros(lc.beams)
        offset_mm = lc.beam_origin_offset_mm
    return BeamModel(alt, az, offset_mm / 1000.0, lc.columns, lc.rate_hz)


def scan_count(duration_s: float, rate_hz: float) -> int:
    """Number of complete scans in a session: floor(duration · rate)."""
    return math.floor(duration_s * rate_hz + 1e-9)


# ---------------------------------------------------------------------------------------------------
# Analytic ray-primitive intersection (vectorised over flat (ray, primitive) pairs)
# ---------------------------------------------------------------------------------------------------
def _wrap(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-π, π)."""
    return np.remainder(a + np.pi, 2 * np.pi) - np.pi


def _capsule_hits(bard, rdoa, baba, baoa, oaoa, r2):
    """First hits with capsules, one (ray, capsule) pair per element, from scalar products.

    With d the unit ray direction, o its origin, capsule segment p0 → p1 (ba = p1 − p0, oa = o − p0) and
    radius r: bard = ba·d, rdoa = oa·d, baba = |ba|², baoa = ba·oa, oaoa = |oa|², r2 = r² (all (m,)).
    The capsule is the union of its side (the finite cylinder's mantle) and its two end spheres, so its
    first hit is the least of those three first hits. Returns t (m,) (inf = miss) and |cos incidence|.
    """
    a = baba - bard * bard
    b = baba * rdoa - baoa * bard
    c = baba * oaoa - baoa * baoa - r2 * baba
    h = b * b - a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        t_side = (-b - np.sqrt(h)) / a
        y = baoa + t_side * bard
        side = (h >= 0) & (a > 1e-12 * baba) & (t_side > 0) & (y > 0) & (y < baba)
        # end spheres: (o − p0)·d = rdoa; (o − p1)·d = rdoa − bard; |o − p1|² = |oa|² − 2 ba·oa + |ba|²
        h0 = rdoa * rdoa - (oaoa - r2)
        t0 = -rdoa - np.sqrt(h0)
        b1 = rdoa - bard
        h1 = b1 * b1 - (oaoa - 2 * baoa + baba - r2)
        t1 = -b1 - np.sqrt(h1)
    t = np.where(side, t_side, np.inf)
    np.minimum(t, np.where((h0 >= 0) & (t0 > 0), t0, np.inf), out=t)
    np.minimum(t, np.where((h1 >= 0) & (t1 > 0), t1, np.inf), out=t)
    hit = t < np.inf
    tt = np.where(hit, t, 0.0)
    # the normal: from the segment's nearest point q = p0 + s·ba to the hit point p = o + t·d
    s = np.clip((baoa + tt * bard) / np.maximum(baba, 1e-30), 0.0, 1.0)
    nd = rdoa + tt - s * bard                                         # (p − q)·d
    nn = oaoa + tt * tt + s * s * baba + 2 * tt * rdoa - 2 * s * baoa - 2 * s * tt * bard   # |p − q|²
    cos = np.where(hit, np.abs(nd) / np.sqrt(np.maximum(nn, 1e-30)), 0.0)
    return t, np.minimum(cos, 1.0)


def _sphere_hits(b, cc, r):
    """First hits with spheres from b = (o − c)·d, cc = |o − c|² − r², radius r, each (m,)."""
    h = b * b - cc
    with np.errstate(invalid="ignore"):
        sq = np.sqrt(h)
    t = -b - sq
    ok = (h >= 0) & (t > 0)
    return np.where(ok, t, np.inf), np.where(ok, np.minimum(sq / r, 1.0), 0.0)


def _box_hits(ol, dl, half):
    """First hits with oriented boxes by the slab method, from the ray in the box's frame: origins ol
    and directions dl (3 arrays (m,) each, per box axis) and half extents (3 arrays (m,)). A ray that
    starts inside a box does not hit it. Returns t (m,) (inf = miss) and |cos incidence|."""
    tn = np.full(ol[0].shape, -np.inf)
    tf = np.full(ol[0].shape, np.inf)
    cos = np.zeros(ol[0].shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        for o_j, d_j, h_j in zip(ol, dl, half):
            inv = 1.0 / d_j
            ta = (-h_j - o_j) * inv
            tb = (h_j - o_j) * inv
            near = np.minimum(ta, tb)
            np.minimum(tf, np.maximum(ta, tb), out=tf)
            entry = near > tn
            tn = np.where(entry, near, tn)
            cos = np.where(entry, np.abs(d_j), cos)
    ok = (tn <= tf) & (tn > 0)
    return np.where(ok, tn, np.inf), np.where(ok, cos, 0.0)


def _box_horizontal_radius(rot: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Radius of a circle about an oriented box's centre holding its horizontal projection.

    rot : (..., K, 3, 3) (columns = box axes), half : (K, 3). The projection lies in the x-y bounds
    ±Σ_j |R[i, j]|·h_j; their half diagonal bounds every corner's distance. Returns (..., K).
    """
    ex = (np.abs(rot[..., 0, :]) * half).sum(-1)
    ey = (np.abs(rot[..., 1, :]) * half).sum(-1)
    return np.hypot(ex, ey)


def _windows_from(az_rel_lo, az_rel_hi, zmin, zmax, dmin, dmax):
    """Elevation window from the part's height range [zmin, zmax] (relative to the origin) and its
    horizontal distance range [dmin, dmax]; passes the azimuth window through."""
    dmin = np.maximum(dmin, 1e-9)
    el_lo = np.arctan2(zmin, np.where(zmin < 0, dmin, dmax))
    el_hi = np.arctan2(zmax, np.where(zmax > 0, dmin, dmax))
    return az_rel_lo, az_rel_hi, el_lo - 1e-9, el_hi + 1e-9


def _part_windows(o, col_az, cap_p0, cap_p1, cap_r, sph_c, sph_r, box_c, box_rot, box_h):
    """Conservative azimuth and elevation windows of every part, per column.

    o : (n, 3) beam origins; col_az : (n,); parts as in :func:`intersect_bodies`.
    Returns, for capsules, spheres and boxes in turn, (az_lo, az_hi, el_lo, el_hi): azimuth window
    relative to col_az and elevation window, radians, each (n, parts of that kind).
    A part within reach of the origin's vertical axis gets the full circle. The azimuth of a segment's
    points lies between its end points' (it does not pass the axis), and any point within r of a point
    at horizontal distance ≥ d is within asin(r / d) of it in azimuth.
    """
    full = np.pi

    def rel_az(p):  # (n, k, 3) → azimuth relative to the column, and horizontal distance
        v = p - o[:, None, :]
        return _wrap(np.arctan2(v[..., 1], v[..., 0]) - col_az[:, None]), \
            np.hypot(v[..., 0], v[..., 1]), v[..., 2]

    out = []
    # capsules
    a0, d0, z0 = rel_az(cap_p0)
    a1, d1, z1 = rel_az(cap_p1)
    v0 = (cap_p0 - o[:, None, :])[..., :2]
    ab = (cap_p1 - cap_p0)[..., :2]
    s = np.clip(-(v0 * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-30), 0.0, 1.0)
    dseg = np.linalg.norm(v0 + s[..., None] * ab, axis=-1)
    r = cap_r[None, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.arcsin(np.minimum(r / dseg, 1.0))
    wraps = (dseg <= r) | (np.abs(a1 - a0) > np.pi / 2) | (np.abs(a0) > np.pi / 2) | (np.abs(a1) > np.pi / 2)
    lo = np.where(wraps, -full, np.minimum(a0, a1) - w)
    hi = np.where(wraps, full, np.maximum(a0, a1) + w)
    out.append(_windows_from(lo, hi, np.minimum(z0, z1) - r, np.maximum(z0, z1) + r, dseg - r,
                             np.maximum(d0, d1) + r))
    # spheres
    a, dh, z = rel_az(sph_c)
    r = sph_r[None, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.where(dh > r, np.arcsin(np.minimum(r / dh, 1.0)), full)
    out.append(_windows_from(a - w, a + w, z - r, z + r, dh - r, dh + r))
    # boxes: horizontal radius (half diagonal of the box's projected x-y bounds) and vertical half extent
    a, dh, z = rel_az(box_c)
    rh = _box_horizontal_radius(box_rot, box_h)                            # (n, K)
    vz = np.einsum("nkj,kj->nk", np.abs(box_rot[..., 2, :]), box_h)         # (n, K)
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.where(dh > rh, np.arcsin(np.minimum(rh / dh, 1.0)), full)
    out.append(_windows_from(a - w, a + w, z - vz, z + vz, dh - rh, dh + rh))
    return out


def intersect_bodies(o: np.ndarray, col_az: np.ndarray, alt_rad: np.ndarray, az_rad: np.ndarray,
                     bodies: Any, reflectivity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rays against one walker's posed body, exactly.

    o : (n, 3) world ray origin per column; col_az : (n,) world azimuth θ of each column (radians);
    alt_rad, az_rad : (B,) beam altitudes φ and azimuth offsets β: beam b of a column points along
    d = (cos φ cos(θ − β), cos φ sin(θ − β), sin φ) in the world (the LIDAR's z axis is the world's);
    ``bodies`` from ``pose_bodies(walker, t)`` with leading dimension n (the columns' firing times);
    reflectivity : (C + S + K,) per part in the order capsules, spheres, boxes.
    Returns (t, intensity): (n, B) distance along the ray (inf = miss) and reflectivity · |cos incidence|.

    Culling is conservative and costs O(n · parts): a part can only meet the column's rays if the
    column's azimuth lies in the part's azimuth window, and only the beams whose altitude lies in its
    elevation window (:func:`_part_windows`). Those (ray, part) pairs go through the exact test, written
    in scalar products: for any vector v, d·v = cos φ cos β (v·h) + cos φ sin β (v·q) + sin φ v_z with
    h = (cos θ, sin θ, 0) and q = (sin θ, −cos θ, 0), so every per-(column, part) quantity is computed
    once and each pair costs a few multiplications.
    """
    n, nb = len(o), len(alt_rad)
    parts = _PartArrays(bodies, n)
    t = np.full((n, nb), np.inf)
    inten = np.zeros((n, nb))
    windows = _part_windows(o, col_az, parts.cap_p0, parts.cap_p1, parts.cap_r, parts.sph_c, parts.sph_r,
                            parts.box_c, parts.box_rot, parts.box_h)
    order = np.argsort(alt_rad, kind="stable")
    alt_sorted = alt_rad[order]
    coef = np.stack([np.cos(alt_rad) * np.cos(az_rad), np.cos(alt_rad) * np.sin(az_rad),
                     np.sin(alt_rad)])[:, order]                                    # (3, B), sorted
    ch, sh = np.cos(col_az)[:, None], np.sin(col_az)[:, None]
    spread = float(np.max(np.abs(az_rad))) if len(az_rad) else 0.0   # beams point at θ − β

    def proj(v):  # (n, k, 3) → (v·h, v·q, v_z), each (n, k)
        return v[..., 0] * ch + v[..., 1] * sh, v[..., 0] * sh - v[..., 1] * ch, v[..., 2]

    rays, ts, coss = [], [], []
    for kind, (az_lo, az_hi, el_lo, el_hi) in zip(("capsule", "sphere", "box"), windows):
        sel_c, sel_p = np.nonzero((az_lo <= spread) & (az_hi >= -spread))
        if not len(sel_c):
            continue
        lo = np.searchsorted(alt_sorted, el_lo[sel_c, sel_p], side="left")
        cnt = np.searchsorted(alt_sorted, el_hi[sel_c, sel_p], side="right") - lo
        total = int(cnt.sum())
        if not total:
            continue
        group = np.repeat(np.arange(len(cnt)), cnt)
        idx = lo[group] + np.arange(total) - (np.cumsum(cnt) - cnt)[group]   # beam, in sorted order
        ca, cb, cz = coef[0, idx], coef[1, idx], coef[2, idx]

        def rep(x, shape=az_lo.shape, sel_c=sel_c, sel_p=sel_p, cnt=cnt):  # per (column, part) → per pair
            return np.repeat(np.broadcast_to(x, shape)[sel_c, sel_p], cnt)

        def dot(u, ca=ca, cb=cb, cz=cz, rep=rep):  # d·v per pair from v's projections u = proj(v)
            return ca * rep(u[0]) + cb * rep(u[1]) + cz * rep(u[2])

        tk, ck = parts.hits(kind, o, proj, dot, rep)
        ck *= rep(reflectivity[parts.slices[kind]])
        rays.append(np.repeat(sel_c, cnt) * nb + order[idx])
        ts.append(tk)
        coss.append(ck)
    if rays:
        ray, t_pair, cos_pair = np.concatenate(rays), np.concatenate(ts), np.concatenate(coss)
        tf = t.reshape(-1)
        np.minimum.at(tf, ray, t_pair)
        win = (t_pair < np.inf) & (t_pair == tf[ray])
        inten.reshape(-1)[ray[win]] = cos_pair[win]
    return t, inten


class _PartArrays:
    """A posed body's parts as arrays over n columns (capsules, spheres, boxes), and the exact ray test
    of each kind written in the projections of :func:`intersect_bodies`."""

    def __init__(self, bodies: Any, n: int):
        self.cap_p0 = np.asarray(bodies.capsule_p0, float).reshape(n, -1, 3)
        self.cap_p1 = np.asarray(bodies.capsule_p1, float).reshape(n, -1, 3)
        self.cap_r = np.asarray(bodies.capsule_radius, float).reshape(-1)
        self.sph_c = np.asarray(bodies.sphere_center, float).reshape(n, -1, 3)
        self.sph_r = np.asarray(bodies.sphere_radius, float).reshape(-1)
        self.box_c = np.asarray(bodies.box_center, float).reshape(n, -1, 3)
        self.box_rot = np.asarray(bodies.box_rot, float).reshape(n, -1, 3, 3)
        self.box_h = np.asarray(bodies.box_half, float).reshape(-1, 3)
        nc, ns = len(self.cap_r), len(self.sph_r)
        #: each kind's parts in the reflectivity array (capsules, spheres, boxes)
        self.slices = {"capsule": slice(0, nc), "sphere": slice(nc, nc + ns), "box": slice(nc + ns, None)}

    def hits(self, kind: str, o: np.ndarray, proj: Callable, dot: Callable, rep: Callable):
        """(t, |cos incidence|) per (ray, part) pair of ``kind``; ``rep`` spreads a per-(column, part)
        array over the pairs, ``dot(proj(v))`` is d·v per pair."""
        if kind == "capsule":
            ba = self.cap_p1 - self.cap_p0
            oa = o[:, None, :] - self.cap_p0
            baba, baoa, oaoa = (ba * ba).sum(-1), (ba * oa).sum(-1), (oa * oa).sum(-1)
            return _capsule_hits(dot(proj(ba)), dot(proj(oa)), rep(baba), rep(baoa), rep(oaoa),
                                 rep(self.cap_r ** 2))
        if kind == "sphere":
            oc = o[:, None, :] - self.sph_c
            return _sphere_hits(dot(proj(oc)), rep((oc * oc).sum(-1) - self.sph_r ** 2), rep(self.sph_r))
        oc = o[:, None, :] - self.box_c
        ol = [rep((oc * self.box_rot[..., :, j]).sum(-1)) for j in range(3)]
        dl = [dot(proj(self.box_rot[..., :, j])) for j in range(3)]
        return _box_hits(ol, dl, [rep(self.box_h[:, j]) for j in range(3)])


# ---------------------------------------------------------------------------------------------------
# The static scene (cast once per session)
# ---------------------------------------------------------------------------------------------------
def _room_hits(cfg: SceneConfig, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form first hit with the room's six planes. o (W, 3), d (B, W, 3) world.
    Returns (t (B, W), intensity (B, W))."""
    from ..world.static import room_planes

    lc = cfg.lidar
    refl = {"floor": lc.floor_reflectivity, "ceiling": lc.ceiling_reflectivity}
    t_best = np.full(d.shape[:2], np.inf)
    inten = np.zeros(d.shape[:2])
    for name, normal, offset in room_planes(cfg):
        den = d @ normal                                          # (B, W)
        num = offset - o @ normal                                 # (W,)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(den < 0, num[None, :] / den, np.inf)
        t = np.where(t > 0, t, np.inf)
        closer = t < t_best
        t_best = np.where(closer, t, t_best)
        inten = np.where(closer, refl.get(name, lc.wall_reflectivity) * -den, inten)
    return t_best, inten


def _rig_meshes(cfg: SceneConfig):
    """The rig's and the occluders' parts (less the LIDAR's own housing, which the beams leave from) as
    one trimesh mesh, with a per-face reflectivity. None when there is nothing to hit."""
    import trimesh

    from ..world.static import static_parts

    meshes, refl = [], []
    for part in static_parts(cfg):
        if part.name == "lidar_body":
            continue
        hx, hy, hz = part.half_m
        if part.kind == "box":
            mesh = trimesh.creation.box(extents=(2 * hx, 2 * hy, 2 * hz))
        elif part.kind == "cylinder":
            mesh = trimesh.creation.cylinder(radius=hx, height=2 * hz, sections=64)
        else:
            raise ValueError(f"rig part {part.name!r}: unknown kind {part.kind!r}")
        c, s = math.cos(part.yaw_rad), math.sin(part.yaw_rad)
        mesh.apply_transform(np.array([[c, -s, 0, part.center_m[0]], [s, c, 0, part.center_m[1]],
                                       [0, 0, 1, part.center_m[2]], [0, 0, 0, 1.0]]))
        meshes.append(mesh)
        refl.append(np.full(len(mesh.faces), part.reflectivity))
    if not meshes:
        return None, None
    return trimesh.util.concatenate(meshes), np.concatenate(refl)


def _rig_hits(cfg: SceneConfig, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First hit with the rig and the occluders through embree. o (W, 3), d (B, W, 3).
    Returns (t, intensity), (B, W)."""
    nb, nw, _ = d.shape
    t = np.full(nb * nw, np.inf)
    inten = np.zeros(nb * nw)
    mesh, refl = _rig_meshes(cfg)
    if mesh is None:
        return t.reshape(nb, nw), inten.reshape(nb, nw)
    try:
        from trimesh.ray.ray_pyembree import RayMeshIntersector
    except ImportError as exc:  # pragma: no cover - the lidar extra installs it
        raise ImportError("the LIDAR needs embree: pip install 'avsim[lidar]' (trimesh, embreex)") from exc
    origins = np.broadcast_to(o[None], d.shape).reshape(-1, 3)
    dirs = d.reshape(-1, 3)
    loc, ray, tri = RayMeshIntersector(mesh).intersects_location(origins, dirs, multiple_hits=False)
    if len(ray):
        dist = np.einsum("ij,ij->i", loc - origins[ray], dirs[ray])
        keep = dist > 1e-6
        ray, tri, dist = ray[keep], tri[keep], dist[keep]
        t[ray] = dist
        inten[ray] = refl[tri] * np.abs(np.einsum("ij,ij->i", mesh.face_normals[tri], dirs[ray]))
    return t.reshape(nb, nw), inten.reshape(nb, nw)


# ---------------------------------------------------------------------------------------------------
# The caster
# ---------------------------------------------------------------------------------------------------
def part_reflectivity(cfg: SceneConfig, walker: Any, bodies: Any) -> np.ndarray:
    """(C + S + K,) reflectance of each body part (capsules, spheres, boxes): from the part's colour,
    ``lo + (hi − lo) · mean(rgb)`` with ``cfg.lidar.walker_reflectivity_range``; mid-range when the
    walker has no colour for the part."""
    lo, hi = cfg.lidar.walker_reflectivity_range
    try:
        from ..world.bodies import PART_COLOR
    except ImportError:
        PART_COLOR = {}
    colors = getattr(getattr(walker, "individual", None), "colors", None) or {}
    out = []
    for kind, count in (("capsule", len(bodies.capsule_radius)), ("sphere", len(bodies.sphere_radius)),
                        ("box", len(bodies.box_half))):
        names = list(getattr(bodies, f"{kind}_names", ()) or ())
        out += names[:count] + [""] * (count - len(names))
    names, out = out, []
    for name in names:
        rgb = colors.get(PART_COLOR.get(name, ""))
        out.append(lo + (hi - lo) * float(np.mean(rgb)) if rgb is not None else (lo + hi) / 2)
    return np.asarray(out, dtype=float)


def _angular_extent(bodies: Any, R: np.ndarray, p: np.ndarray,
                    margin_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Azimuth interval the posed body covers, seen from the LIDAR's vertical axis.

    R, p : world_from_lidar rotation and translation; margin_m grows every part.
    Returns (centre (T,), lo (T,), hi (T,)) radians in the LIDAR frame, lo/hi relative to the centre;
    lo = -π, hi = π where a part comes within reach of the axis. Conservative: each part's interval is
    that of its end points / centre widened by asin(radius / the part's least horizontal distance).
    """
    pts, rad, dmin = [], [], []

    def local(a):  # world (T, n, 3) → LIDAR horizontal (T, n, 2)
        return (np.asarray(a, float)[..., :2] - p[:2]) @ R[:2, :2]

    if len(bodies.capsule_radius):
        a, b = local(bodies.capsule_p0), local(bodies.capsule_p1)
        ab = b - a
        s = np.clip(-(a * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-30), 0, 1)
        dseg = np.linalg.norm(a + s[..., None] * ab, axis=-1)
        r = np.broadcast_to(np.asarray(bodies.capsule_radius, float), dseg.shape)
        pts += [a, b]
        rad += [r, r]
        dmin += [dseg, dseg]
    if len(bodies.sphere_radius):
        c = local(bodies.sphere_center)
        pts.append(c)
        rad.append(np.broadcast_to(np.asarray(bodies.sphere_radius, float), c.shape[:2]))
        dmin.append(np.linalg.norm(c, axis=-1))
    if len(bodies.box_half):
        c = local(bodies.box_center)
        r = _box_horizontal_radius(np.asarray(bodies.box_rot, float), np.asarray(bodies.box_half, float))
        pts.append(c)
        rad.append(r)
        dmin.append(np.linalg.norm(c, axis=-1))
    xy = np.concatenate(pts, axis=1)                                # (T, P, 2)
    r = np.concatenate(rad, axis=1) + margin_m
    d = np.concatenate(dmin, axis=1)
    mean = xy.mean(axis=1)
    centre = np.arctan2(mean[:, 1], mean[:, 0])
    rel = _wrap(np.arctan2(xy[..., 1], xy[..., 0]) - centre[:, None])
    with np.errstate(invalid="ignore", divide="ignore"):
        half = np.arcsin(np.clip(r / d, 0.0, 1.0))
    near = (r >= d).any(axis=1) | (np.abs(rel) > np.pi / 2).any(axis=1)
    lo = np.where(near, -np.pi, (rel - half).min(axis=1))
    hi = np.where(near, np.pi, (rel + half).max(axis=1))
    return centre, lo, hi


class LidarCaster:
    """Casts scans of one session: the static scene once, then each scan's walkers.

    ``pose(walker, t)`` returns the posed bodies (default :func:`avsim.world.bodies.pose_bodies`).
    """

    def __init__(self, cfg: SceneConfig, pose: PoseFn | None = None):
        self.cfg = cfg
        self.model = beam_model(cfg)
        self.pose_walker = pose
        m = self.model
        self.world_from_lidar = world_from_lidar(cfg)
        R, p = self.world_from_lidar[:3, :3], self.world_from_lidar[:3, 3]
        enc = m.encoder_rad()                                                # (W,)
        az = enc[None, :] - np.deg2rad(m.azimuth_deg)[:, None]               # (B, W)
        alt = np.deg2rad(m.altitude_deg)[:, None]
        self.dirs_lidar = np.stack([np.cos(alt) * np.cos(az), np.cos(alt) * np.sin(az),
                                    np.broadcast_to(np.sin(alt), az.shape)], axis=-1)   # (B, W, 3)
        self.origins_lidar = m.origin_offset_m * np.stack([np.cos(enc), np.sin(enc),
                                                           np.zeros_like(enc)], axis=-1)  # (W, 3)
        self.dirs_world = self.dirs_lidar @ R.T
        self.origins_world = self.origins_lidar @ R.T + p
        self.encoder = enc
        self.column_azimuth = enc + math.atan2(R[1, 0], R[0, 0])              # (W,) world azimuth
        self.alt_rad = np.deg2rad(m.altitude_deg)
        self.az_rad = np.deg2rad(m.azimuth_deg)
        if not np.allclose(R[2], [0, 0, 1]):
            raise ValueError("world_from_lidar: the LIDAR's z axis must be the world's (yaw only)")
        self.az_spread = float(np.max(np.abs(np.deg2rad(m.azimuth_deg)))) if m.beams else 0.0
        self.t_offset = m.column_offsets_s()
        # The static scene, once: room planes in closed form, the rig and occluders through embree.
        t_room, i_room = _room_hits(cfg, self.origins_world, self.dirs_world)
        t_rig, i_rig = _rig_hits(cfg, self.origins_world, self.dirs_world)
        rig = t_rig < t_room
        self.static_t = np.where(rig, t_rig, t_room)
        self.static_intensity = np.where(rig, i_rig, i_room)
        self._refl: dict[int, np.ndarray] = {}
        # what every scan shares (ring, t_offset, float32 beam directions): the layout a reader rebuilds
        # from meta.json to decode the compact files
        self.layout = ScanLayout.from_tables(m.altitude_deg, m.azimuth_deg, m.origin_offset_m, m.columns,
                                             m.rate_hz, cfg.lidar.range_quantum_m)
        self._template_bytes = self.layout.template().view(np.uint8)

    # -- walkers ------------------------------------------------------------------------------------
    def candidate_columns(self, walker: Any, t0) -> tuple[np.ndarray, ...]:
        """(scan position, column) pairs whose rays can meet ``walker``, for scans starting at ``t0``
        (float or (S,) seconds). Sorted by scan position, then column.

        The body is posed at knots every KNOT_COLUMNS columns; between two knots a column is kept when
        its beams' azimuths fall inside the union of both knots' azimuth intervals, each part grown by
        CULL_MARGIN_M and the beam-origin offset.
        """
        m = self.model
        t0 = np.atleast_1d(np.asarray(t0, dtype=float))
        knots = np.unique(np.r_[np.arange(0, m.columns, KNOT_COLUMNS), m.columns - 1])
        nk = len(knots)
        bodies = self._pose(walker, (t0[:, None] + self.t_offset[knots][None, :]).reshape(-1))
        R, p = self.world_from_lidar[:3, :3], self.world_from_lidar[:3, 3]
        centre, lo, hi = (a.reshape(len(t0), nk)
                          for a in _angular_extent(bodies, R, p, CULL_MARGIN_M + m.origin_offset_m))
        # interval k: knots k and k+1, both relative to knot k's centre
        shift = _wrap(centre[:, 1:] - centre[:, :-1])
        lo_k = np.minimum(lo[:, :-1], lo[:, 1:] + shift) - self.az_spread
        hi_k = np.maximum(hi[:, :-1], hi[:, 1:] + shift) + self.az_spread
        seg = np.clip(np.searchsorted(knots, np.arange(m.columns), side="right") - 1, 0, nk - 2)
        rel = _wrap(self.encoder[None, :] - centre[:, seg])
        keep = (hi_k - lo_k >= 2 * np.pi)[:, seg] | ((rel >= lo_k[:, seg]) & (rel <= hi_k[:, seg]))
        return np.nonzero(keep)

    def _pose(self, walker: Any, t: np.ndarray) -> Any:
        if self.pose_walker is None:
            from ..world.bodies import pose_bodies

            self.pose_walker = pose_bodies
        return self.pose_walker(walker, np.asarray(t, dtype=float))

    def cast_geometry(self, scans, walkers: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Noise-free hits of one scan (int) or several (1-D array, cast together: fewer, larger calls).

        Returns distance along the beam from the beam origin (B, W) or (S, B, W) (inf = nothing within
        reach), intensity (same shape) and instance (same shape, uint16: walker index + 1).
        """
        m = self.model
        single = np.ndim(scans) == 0
        scans = np.atleast_1d(np.asarray(scans, dtype=np.int64))
        ns = len(scans)
        t = np.broadcast_to(self.static_t, (ns,) + self.static_t.shape).copy()
        inten = np.broadcast_to(self.static_intensity, t.shape).copy()
        inst = np.zeros(t.shape, dtype=np.uint16)
        t0 = scans / m.rate_hz
        for k, walker in enumerate(walkers):
            s_idx, cols = self.candidate_columns(walker, t0)
            if not len(cols):
                continue
            bodies = self._pose(walker, t0[s_idx] + self.t_offset[cols])
            if k not in self._refl:
                self._refl[k] = part_reflectivity(self.cfg, walker, bodies)
            tk, ik = intersect_bodies(self.origins_world[cols], self.column_azimuth[cols], self.alt_rad,
                                      self.az_rad, bodies, self._refl[k])
            sub = t[s_idx, :, cols]                                           # (n, B)
            closer = tk < sub
            if closer.any():
                t[s_idx, :, cols] = np.where(closer, tk, sub)
                inten[s_idx, :, cols] = np.where(closer, ik, inten[s_idx, :, cols])
                inst[s_idx, :, cols] = np.where(closer, np.uint16(k + 1), inst[s_idx, :, cols])
        if single:
            return t[0], inten[0], inst[0]
        return t, inten, inst

    # -- measurement --------------------------------------------------------------------------------
    def measure(self, t: np.ndarray, inten: np.ndarray, inst: np.ndarray,
                rng: np.random.Generator) -> np.ndarray:
        """Apply range noise, quantisation, range limits and dropout; build the organised scan.

        t, inten, inst : (B, W) from :meth:`cast_geometry`; rng : this scan's Generator.
        Returns a (B, W) array of :data:`SCAN_DTYPE`.
        """
        lc, m = self.cfg.lidar, self.model
        n = m.origin_offset_m
        # float32 throughout (the output's precision: 0.2 µm at 3 m); inf where nothing was hit
        r = t.astype(np.float32)
        if n:
            r += np.float32(n)
        if lc.range_noise_std_m > 0:
            r += np.float32(lc.range_noise_std_m) * rng.standard_normal(t.shape, dtype=np.float32)
        if lc.range_quantum_m > 0:
            r *= np.float32(1.0 / lc.range_quantum_m)
            np.round(r, out=r)
            r *= np.float32(lc.range_quantum_m)
        keep = (r >= lc.min_range_m) & (r <= lc.max_range_m)          # False where r is inf
        if lc.dropout_min_intensity > 0:
            keep &= inten >= lc.dropout_min_intensity
        if lc.dropout_probability > 0:
            keep &= rng.random(t.shape, dtype=np.float32) >= lc.dropout_probability
        out = self._template_bytes.copy().view(SCAN_DTYPE)     # a plain memcpy (fast)
        self.layout.fill(out, r, keep)
        out["intensity"] = intensity_value(intensity_code(inten * keep))  # on the stored 1/65535 grid
        np.multiply(inst, keep, out=out["instance"], casting="unsafe")
        return out

    def scan(self, scan: int, walkers: list, rng: np.random.Generator) -> np.ndarray:
        """One organised scan (B, W) of :data:`SCAN_DTYPE`."""
        return self.measure(*self.cast_geometry(scan, walkers), rng)

    def meta(self) -> dict:
        """Plain-data description of the sensor (meta.json's ``lidar`` after its :func:`calibration`)."""
        lc, m = self.cfg.lidar, self.model
        return {
            "enabled": True,
            "beams": m.beams,
            "beam_azimuth_deg": [float(a) for a in m.azimuth_deg],
            "lidar_origin_to_beam_origin_mm": m.origin_offset_m * 1000.0,
            "metadata_json": lc.metadata_json,
            "encoder_angle": "2*pi*(1 - column/columns) rad; column 0 along +x, clockwise seen from above",
            "column_time": "scan/rate_hz + column/(columns*rate_hz) s",
            "range_convention": "ouster: range = lidar_origin_to_beam_origin + distance along the beam; "
                                "0 = no return",
            "intensity": "reflectivity * |cos(incidence)|, 0..1 (range-independent remission), rounded to "
                         "1/65535",
            "t_offset_unit": "s",
            "fields": {name: SCAN_DTYPE[name].str for name in SCAN_DTYPE.names or ()},
            "range_noise_std_m": lc.range_noise_std_m, "range_quantum_m": lc.range_quantum_m,
            "min_range_m": lc.min_range_m, "max_range_m": lc.max_range_m,
            "dropout_probability": lc.dropout_probability,
            "dropout_min_intensity": lc.dropout_min_intensity,
            "reflectivity": {"wall": lc.wall_reflectivity, "floor": lc.floor_reflectivity,
                             "ceiling": lc.ceiling_reflectivity,
                             "walker_range": list(lc.walker_reflectivity_range)},
            "config": to_dict(lc),
        }


def scan_rng(base_seed: int, scan: int) -> np.random.Generator:
    """The noise Generator of one scan: depends only on the session's LIDAR seed and the scan index, so
    casting a subset of the scans gives the same bytes for those scans."""
    return substream(base_seed, scan)


def calibration(cfg: SceneConfig) -> dict:
    """The LIDAR's calibration for meta.json (written for every session, the LIDAR on or off): the beams'
    elevations (uniform over ``vfov_deg`` or from ``metadata_json``), columns, rate and its pose."""
    m = beam_model(cfg)
    return {"beam_altitude_deg": [float(a) for a in m.altitude_deg], "columns": m.columns, "rate_hz": m.rate_hz,
            "world_from_lidar": world_from_lidar(cfg).tolist()}


def select_scans(cfg: SceneConfig, duration_s: float, scans=None) -> np.ndarray:
    """Scan indices to cast: ``scans`` checked against the session, or every ``scan_stride``-th scan."""
    total = scan_count(duration_s, cfg.lidar.rate_hz)
    if scans is None:
        return np.arange(0, total, cfg.lidar.scan_stride)
    arr = np.asarray(scans)
    if arr.ndim != 1 or (arr.size and not np.issubdtype(arr.dtype, np.integer)):
        raise ValueError(f"write_lidar select: expected a 1-D array of integer scan indices, got {arr.dtype} {arr.shape}")
    arr = np.unique(arr.astype(np.int64))
    if arr.size and (arr[0] < 0 or arr[-1] >= total):
        raise ValueError(f"write_lidar select: scan indices must lie in [0, {total}) (floor(duration_s · rate_hz) complete "
                         f"scans), got {arr[0]}..{arr[-1]}")
    return arr


def flat_points(scan: np.ndarray) -> np.ndarray:
    """KITTI-style flat form of an organised scan: (N, 4) float32 x, y, z (LIDAR frame, m), intensity
    (0..1), the returns only (range > 0), in ring-major order."""
    s = scan.reshape(-1)
    s = s[s["range"] > 0]
    return np.stack([s["x"], s["y"], s["z"], s["intensity"]], axis=1).astype(np.float32)


def write_lidar(world: Any, session_dir: Path, rng_for: Callable[[str], np.random.Generator], *,
                select=None, progress: Callable[[int, int], None] | None = None,
                pose: PoseFn | None = None) -> SensorOutput:
    """Cast and write one session's scans (the writer of :mod:`avsim.sensors`).

    world : has ``cfg``, ``duration_s`` and ``walkers`` (walker k → instance k + 1);
    session_dir : the session's folder; writes ``lidar/NNNNNN.npz`` (NNNNNN = scan index; compact scans
    of shape (beams, columns), :data:`SCAN_DTYPE` once read by :func:`avsim.io.scans.read_scan`) and ``lidar.csv`` (scan, t_s = scan start, t_end_s,
    file, points, then points_walker_k per walker);
    rng_for : named Generators; the LIDAR draws from ``rng_for("lidar")`` once (a per-scan seed base);
    select : scan indices to cast (None: all floor(duration · rate) scans, every ``scan_stride``-th);
    progress : optional ``progress(n_done, n_total)``; pose : posed bodies (default pose_bodies).
    Returns meta.json's ``lidar`` section.
    """
    cfg = world.cfg
    if not cfg.lidar.enabled:
        return SensorOutput({"enabled": False})
    session_dir = Path(session_dir)
    chosen = select_scans(cfg, world.duration_s, select)
    caster = LidarCaster(cfg, pose)
    base = int(rng_for("lidar").integers(0, 2 ** 63 - 1))
    out_dir = session_dir / "lidar"
    out_dir.mkdir(parents=True, exist_ok=True)
    walkers = list(world.walkers)
    rows = []
    for b0 in range(0, len(chosen), BATCH_SCANS):
        batch = chosen[b0:b0 + BATCH_SCANS]
        t, inten, inst = caster.cast_geometry(batch, walkers)
        for i, j in enumerate(batch):
            scan = caster.measure(t[i], inten[i], inst[i], scan_rng(base, int(j)))
            rel = f"lidar/{int(j):06d}.npz"
            (session_dir / rel).write_bytes(encode_scan(scan, caster.layout))
            counts = np.bincount(scan["instance"].ravel(), minlength=len(walkers) + 1)
            rows.append([int(j), f"{j / cfg.lidar.rate_hz:.6f}", f"{(j + 1) / cfg.lidar.rate_hz:.6f}", rel,
                         int((scan["range"] > 0).sum())] + [int(c) for c in counts[1:len(walkers) + 1]])
            if progress is not None:
                progress(b0 + i + 1, len(chosen))
    write_rows(session_dir / "lidar.csv", ["scan", "t_s", "t_end_s", "file", "points"]
               + [f"points_walker_{k}" for k in range(len(walkers))], rows)
    meta = caster.meta()
    meta.update({"scans_total": scan_count(world.duration_s, cfg.lidar.rate_hz),
                 "scans_written": len(chosen), "file_pattern": "lidar/{scan:06d}.npz",
                 "scan_format": caster.layout.meta(),
                 "label_time": "each point is labelled with the body posed at its column's firing time "
                               "(t_s + t_offset)"})
    return SensorOutput(meta)
