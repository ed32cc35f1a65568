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
  the six room planes in closed form (exact), the rig's parts (boxes and cylinders, less the LIDAR's own
  housing) as trimesh meshes through embree (``trimesh.ray.ray_pyembree``).
* The walkers' capsules, spheres and boxes are intersected **analytically** in vectorised numpy, each
  column's rays against the body posed at that column's own firing time (so a moving walker is skewed as
  by a real rotating sensor), after culling each walker to the columns it can occupy (its posed parts'
  bounding circle at knots every few columns, grown by the motion between knots and a margin).

Intensity is a range-independent remission in 0..1: ``reflectivity · |cos(incidence)|``.
"""

from __future__ import annotations

import csv
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..config import ConfigError, SceneConfig
from ..config.core import to_dict
from ..geometry import world_from_lidar

#: One point of an organised scan; the .npy files hold arrays of shape (beams, columns) of this dtype.
#: x, y, z: metres, LIDAR frame; range: metres (Ouster convention, above; 0 = no return); intensity: 0..1;
#: ring: beam index, 0 = top; t_offset: seconds from the scan's start (the column's firing time);
#: instance: 0 = background (or no return), walker index + 1.
SCAN_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("range", "<f4"), ("intensity", "<f4"),
                       ("ring", "<u2"), ("t_offset", "<f4"), ("instance", "<u2")])

#: Columns per culling knot: a walker's bounds are evaluated every KNOT_COLUMNS columns.
KNOT_COLUMNS = 16
#: Extra radius (m) around a walker's posed parts when culling columns: a foot in swing (≤ 6 m/s)
#: moves < 1 cm between knots (16 columns of a 1024 × 10 Hz scan = 1.6 ms); 3 cm is a safety factor.
CULL_MARGIN_M = 0.03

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
    return int(math.floor(duration_s * rate_hz + 1e-9))


# ---------------------------------------------------------------------------------------------------
# Analytic ray-primitive intersection (vectorised over flat (ray, primitive) pairs)
# ---------------------------------------------------------------------------------------------------
def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot product of (m, 3) arrays."""
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


def hit_spheres(o: np.ndarray, d: np.ndarray, center: np.ndarray,
                radius: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ray-sphere first hits, one sphere per ray.

    o, d : (m, 3) origins and unit directions; center : (m, 3); radius : (m,), metres.
    Returns t (m,) distance along the ray (inf = miss or behind) and |cos incidence| (m,).
    """
    oc = o - center
    b = _dot(d, oc)
    h = b * b - (_dot(oc, oc) - radius * radius)
    with np.errstate(invalid="ignore"):
        t = -b - np.sqrt(h)
    ok = (h >= 0) & (t > 0)
    t = np.where(ok, t, np.inf)
    # cos = |d·(p − c)| / r with p − c = oc + t d → d·oc + t = b + t = −sqrt(h)
    with np.errstate(invalid="ignore"):
        cos = np.where(ok, np.sqrt(np.maximum(h, 0)) / radius, 0.0)
    return t, cos


def hit_capsules(o: np.ndarray, d: np.ndarray, p0: np.ndarray, p1: np.ndarray,
                 radius: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ray-capsule first hits, one capsule (segment p0–p1 swept by a sphere) per ray.

    o, d : (m, 3); p0, p1 : (m, 3); radius : (m,). Returns t (m,) (inf = miss) and |cos incidence|.
    The capsule is the union of its side (the finite cylinder's mantle) and its two end spheres, so its
    first hit is the least of those three first hits.
    """
    ba = p1 - p0
    oa = o - p0
    baba = _dot(ba, ba)
    bard = _dot(ba, d)
    baoa = _dot(ba, oa)
    rdoa = _dot(d, oa)
    oaoa = _dot(oa, oa)
    r2 = radius * radius
    a = baba - bard * bard
    b = baba * rdoa - baoa * bard
    c = baba * oaoa - baoa * baoa - r2 * baba
    h = b * b - a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        t_side = (-b - np.sqrt(h)) / a
        y = baoa + t_side * bard
        side = (h >= 0) & (a > 1e-12 * baba) & (t_side > 0) & (y > 0) & (y < baba)
        # End spheres: d·(o − p0) = rdoa; d·(o − p1) = rdoa − bard; |o − p1|² = |oa|² − 2 ba·oa + |ba|².
        h0 = rdoa * rdoa - (oaoa - r2)
        t0 = -rdoa - np.sqrt(h0)
        b1 = rdoa - bard
        h1 = b1 * b1 - (oaoa - 2 * baoa + baba - r2)
        t1 = -b1 - np.sqrt(h1)
    t0 = np.where((h0 >= 0) & (t0 > 0), t0, np.inf)
    t1 = np.where((h1 >= 0) & (t1 > 0), t1, np.inf)
    t = np.minimum(np.where(side, t_side, np.inf), np.minimum(t0, t1))
    hit = np.isfinite(t)
    tt = np.where(hit, t, 0.0)
    # normal: from the nearest point of the segment to the hit point
    s = np.clip((baoa + tt * bard) / np.maximum(baba, 1e-30), 0.0, 1.0)
    nrm = oa + tt[:, None] * d - s[:, None] * ba
    cos = np.where(hit, np.abs(_dot(nrm, d)) / np.maximum(np.sqrt(_dot(nrm, nrm)), 1e-30), 0.0)
    return t, np.minimum(cos, 1.0)


def hit_boxes(o: np.ndarray, d: np.ndarray, center: np.ndarray, rot: np.ndarray,
              half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ray-box (oriented) first hits by the slab method, one box per ray.

    o, d : (m, 3); center : (m, 3); rot : (m, 3, 3) (columns = box axes, world); half : (m, 3).
    Returns t (m,) (inf = miss, or the ray starts inside) and |cos incidence| (m,).
    """
    ol = np.einsum("mij,mi->mj", rot, o - center)     # Rᵀ (o − c)
    dl = np.einsum("mij,mi->mj", rot, d)              # Rᵀ d
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / dl
        ta = (-half - ol) * inv
        tb = (half - ol) * inv
    near = np.minimum(ta, tb)
    axis = np.argmax(near, axis=1)
    tn = np.take_along_axis(near, axis[:, None], axis=1)[:, 0]
    tf = np.maximum(ta, tb).min(axis=1)
    ok = (tn <= tf) & (tn > 0)
    cos = np.abs(np.take_along_axis(dl, axis[:, None], axis=1)[:, 0])
    return np.where(ok, tn, np.inf), np.where(ok, cos, 0.0)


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
    Returns az_lo, az_hi (relative to col_az, radians), el_lo, el_hi (radians), each (n, C + S + K).
    A part within reach of the origin's vertical axis gets the full circle. The azimuth of a segment's
    points lies between its end points' (it does not pass the axis), and any point within r of a point
    at horizontal distance ≥ d is within asin(r / d) of it in azimuth.
    """
    full = np.pi

    def rel_az(p):  # (n, k, 3) → azimuth relative to the column, and horizontal distance
        v = p - o[:, None, :]
        return np.angle(np.exp(1j * (np.arctan2(v[..., 1], v[..., 0]) - col_az[:, None]))), \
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
    # boxes: horizontal radius (farthest corner, projected) and vertical half extent
    a, dh, z = rel_az(box_c)
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    corner = np.einsum("nkij,ckj->nkci", box_rot[..., :2, :], signs[:, None, :] * box_h[None])
    rh = np.linalg.norm(corner, axis=-1).max(axis=-1)                      # (n, K)
    vz = np.einsum("nkj,kj->nk", np.abs(box_rot[..., 2, :]), box_h)         # (n, K)
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.where(dh > rh, np.arcsin(np.minimum(rh / dh, 1.0)), full)
    out.append(_windows_from(a - w, a + w, z - vz, z + vz, dh - rh, dh + rh))
    return tuple(np.concatenate([part[i] for part in out], axis=1) for i in range(4))


def intersect_bodies(o: np.ndarray, d: np.ndarray, col_az: np.ndarray, alt_rad: np.ndarray, bodies: Any,
                     reflectivity: np.ndarray, az_spread: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Rays against one walker's posed body, exactly.

    o : (n, 3) world ray origin per column; d : (n, B, 3) unit world directions of the column's beams;
    col_az : (n,) world azimuth of the column (radians; beam b points at col_az − its azimuth offset,
    |offset| ≤ az_spread); alt_rad : (B,) beam altitudes; ``bodies`` from ``pose_bodies(walker, t)``
    with leading dimension n (the columns' firing times); reflectivity : (C + S + K,) per part in the
    order capsules, spheres, boxes.
    Returns (t, intensity): (n, B) distance along the ray (inf = miss) and reflectivity · |cos incidence|.

    Culling is conservative and costs O(n · parts): a part can only meet the column's rays if the
    column's azimuth lies in the part's azimuth window, and only the beams whose altitude lies in its
    elevation window (:func:`_part_windows`). Those (ray, part) pairs go through the exact test.
    """
    n, nb, _ = d.shape
    cap_p0 = np.asarray(bodies.capsule_p0, float).reshape(n, -1, 3)
    cap_p1 = np.asarray(bodies.capsule_p1, float).reshape(n, -1, 3)
    cap_r = np.asarray(bodies.capsule_radius, float).reshape(-1)
    sph_c = np.asarray(bodies.sphere_center, float).reshape(n, -1, 3)
    sph_r = np.asarray(bodies.sphere_radius, float).reshape(-1)
    box_c = np.asarray(bodies.box_center, float).reshape(n, -1, 3)
    box_rot = np.asarray(bodies.box_rot, float).reshape(n, -1, 3, 3)
    box_h = np.asarray(bodies.box_half, float).reshape(-1, 3)
    nc, ns, nk = len(cap_r), len(sph_r), len(box_h)
    t = np.full((n, nb), np.inf)
    inten = np.zeros((n, nb))
    # Per (column, part): the azimuth interval (relative to the column's, radians) and the elevation
    # interval the part can occupy, seen from the column's beam origin.
    az_lo, az_hi, el_lo, el_hi = _part_windows(o, col_az, cap_p0, cap_p1, cap_r, sph_c, sph_r,
                                               box_c, box_rot, box_h)
    sel_c, sel_p = np.nonzero((az_lo <= az_spread) & (az_hi >= -az_spread))
    if not len(sel_c):
        return t, inten
    order = np.argsort(alt_rad, kind="stable")
    alt_sorted = alt_rad[order]
    lo = np.searchsorted(alt_sorted, el_lo[sel_c, sel_p], side="left")
    hi = np.searchsorted(alt_sorted, el_hi[sel_c, sel_p], side="right")
    cnt = hi - lo
    total = int(cnt.sum())
    if not total:
        return t, inten
    group = np.repeat(np.arange(len(cnt)), cnt)
    within = np.arange(total) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    beam = order[lo[group] + within]
    col = sel_c[group]
    part = sel_p[group]
    t_pair = np.full(total, np.inf)
    cos_pair = np.zeros(total)
    oo, dd = o[col], d[col, beam]
    m = part < nc
    if m.any():
        k = part[m]
        t_pair[m], cos_pair[m] = hit_capsules(oo[m], dd[m], cap_p0[col[m], k], cap_p1[col[m], k], cap_r[k])
    m = (part >= nc) & (part < nc + ns)
    if m.any():
        k = part[m] - nc
        t_pair[m], cos_pair[m] = hit_spheres(oo[m], dd[m], sph_c[col[m], k], sph_r[k])
    m = part >= nc + ns
    if m.any():
        k = part[m] - nc - ns
        t_pair[m], cos_pair[m] = hit_boxes(oo[m], dd[m], box_c[col[m], k], box_rot[col[m], k], box_h[k])
    ray = col * nb + beam
    tf = t.reshape(-1)
    np.minimum.at(tf, ray, t_pair)
    win = np.isfinite(t_pair) & (t_pair == tf[ray])
    inten.reshape(-1)[ray[win]] = cos_pair[win] * reflectivity[part[win]]
    return t, inten


# ---------------------------------------------------------------------------------------------------
# The static scene (cast once per session)
# ---------------------------------------------------------------------------------------------------
def _room_hits(cfg: SceneConfig, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form first hit with the room's six planes. o (W, 3), d (B, W, 3) world.
    Returns (t (B, W), intensity (B, W))."""
    from ..world.static import room_planes  # noqa: PLC0415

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
    """The rig's parts (less the LIDAR's own housing, which the beams leave from) as one trimesh mesh,
    with a per-face reflectivity. None when there is nothing to hit."""
    import trimesh  # noqa: PLC0415

    from ..world.static import rig_parts  # noqa: PLC0415

    meshes, refl = [], []
    for part in rig_parts(cfg):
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
    """First hit with the rig through embree. o (W, 3), d (B, W, 3). Returns (t, intensity), (B, W)."""
    nb, nw, _ = d.shape
    t = np.full(nb * nw, np.inf)
    inten = np.zeros(nb * nw)
    mesh, refl = _rig_meshes(cfg)
    if mesh is None:
        return t.reshape(nb, nw), inten.reshape(nb, nw)
    try:
        from trimesh.ray.ray_pyembree import RayMeshIntersector  # noqa: PLC0415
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
def _default_pose_fn() -> PoseFn:
    from ..world.bodies import pose_bodies  # noqa: PLC0415

    return pose_bodies


def part_reflectivity(cfg: SceneConfig, walker: Any, bodies: Any) -> np.ndarray:
    """(C + S + K,) reflectance of each body part (capsules, spheres, boxes): from the part's colour,
    ``lo + (hi − lo) · mean(rgb)`` with ``cfg.lidar.walker_reflectivity_range``; mid-range when the
    walker has no colour for the part."""
    lo, hi = cfg.lidar.walker_reflectivity_range
    try:
        from ..world.bodies import PART_COLOR  # noqa: PLC0415
    except ImportError:
        PART_COLOR = {}  # noqa: N806
    colors = getattr(getattr(walker, "individual", None), "colors", None) or {}
    out = []
    for kind, count in (("capsule", len(bodies.capsule_radius)), ("sphere", len(bodies.sphere_radius)),
                        ("box", len(bodies.box_half))):
        names = list(getattr(bodies, f"{kind}_names", ()) or ())
        for name in names[:count] + [""] * (count - len(names)):
            out.append(name)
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
        # horizontal radius of the box: its farthest corner from the centre, projected
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
        rot = np.asarray(bodies.box_rot, float)                         # (T, K, 3, 3)
        corner = np.einsum("tkij,ckj->tkci", rot[..., :2, :],
                           signs[:, None, :] * np.asarray(bodies.box_half, float)[None])
        r = np.linalg.norm(corner, axis=-1).max(axis=-1)                # (T, K)
        pts.append(c)
        rad.append(r)
        dmin.append(np.linalg.norm(c, axis=-1))
    xy = np.concatenate(pts, axis=1)                                # (T, P, 2)
    r = np.concatenate(rad, axis=1) + margin_m
    d = np.concatenate(dmin, axis=1)
    mean = xy.mean(axis=1)
    centre = np.arctan2(mean[:, 1], mean[:, 0])
    rel = np.angle(np.exp(1j * (np.arctan2(xy[..., 1], xy[..., 0]) - centre[:, None])))
    with np.errstate(invalid="ignore", divide="ignore"):
        half = np.arcsin(np.clip(r / d, 0.0, 1.0))
    near = (r >= d).any(axis=1) | (np.abs(rel) > np.pi / 2).any(axis=1)
    lo = np.where(near, -np.pi, (rel - half).min(axis=1))
    hi = np.where(near, np.pi, (rel + half).max(axis=1))
    return centre, lo, hi


class LidarCaster:
    """Casts scans of one session: the static scene once, then each scan's walkers.

    ``pose_fn(walker, t)`` returns the posed bodies (default :func:`avsim.world.bodies.pose_bodies`).
    """

    def __init__(self, cfg: SceneConfig, pose_fn: PoseFn | None = None):
        self.cfg = cfg
        self.model = beam_model(cfg)
        self.pose_fn = pose_fn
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
        self.dirs_by_column = np.ascontiguousarray(self.dirs_world.transpose(1, 0, 2))   # (W, B, 3)
        self.encoder = enc
        self.column_azimuth = enc + math.atan2(R[1, 0], R[0, 0])              # (W,) world azimuth
        self.alt_rad = np.deg2rad(m.altitude_deg)
        self.az_spread = float(np.max(np.abs(np.deg2rad(m.azimuth_deg)))) if m.beams else 0.0
        self.t_offset = m.column_offsets_s()
        # The static scene, once: room planes in closed form, the rig through embree.
        t_room, i_room = _room_hits(cfg, self.origins_world, self.dirs_world)
        t_rig, i_rig = _rig_hits(cfg, self.origins_world, self.dirs_world)
        rig = t_rig < t_room
        self.static_t = np.where(rig, t_rig, t_room)
        self.static_intensity = np.where(rig, i_rig, i_room)
        self._refl: dict[int, np.ndarray] = {}

    # -- walkers ------------------------------------------------------------------------------------
    def candidate_columns(self, walker: Any, t0) -> tuple[np.ndarray, np.ndarray]:
        """(scan position, column) pairs whose rays can meet ``walker``, for scans starting at ``t0``
        (float or (S,) seconds). Sorted by scan position, then column.

        The body is posed at knots every KNOT_COLUMNS columns; between two knots a column is kept when
        its beams' azimuths fall inside the union of both knots' azimuth intervals, each part grown by
        CULL_MARGIN_M (far more than a limb moves between knots) and the beam-origin offset.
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
        shift = np.angle(np.exp(1j * (centre[:, 1:] - centre[:, :-1])))
        lo_k = np.minimum(lo[:, :-1], lo[:, 1:] + shift) - self.az_spread
        hi_k = np.maximum(hi[:, :-1], hi[:, 1:] + shift) + self.az_spread
        seg = np.clip(np.searchsorted(knots, np.arange(m.columns), side="right") - 1, 0, nk - 2)
        rel = np.angle(np.exp(1j * (self.encoder[None, :] - centre[:, seg])))
        keep = (hi_k - lo_k >= 2 * np.pi)[:, seg] | ((rel >= lo_k[:, seg]) & (rel <= hi_k[:, seg]))
        return np.nonzero(keep)

    def _pose(self, walker: Any, t: np.ndarray) -> Any:
        if self.pose_fn is None:
            self.pose_fn = _default_pose_fn()
        return self.pose_fn(walker, np.asarray(t, dtype=float))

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
            tk, ik = intersect_bodies(self.origins_world[cols], self.dirs_by_column[cols],
                                      self.column_azimuth[cols], self.alt_rad, bodies, self._refl[k],
                                      self.az_spread)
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
        hit = np.isfinite(t)
        r = np.where(hit, t, 0.0) + n
        if lc.range_noise_std_m > 0:
            r = r + lc.range_noise_std_m * rng.standard_normal(t.shape, dtype=np.float32)
        if lc.range_quantum_m > 0:
            r = np.round(r / lc.range_quantum_m) * lc.range_quantum_m
        keep = hit & (r >= lc.min_range_m) & (r <= lc.max_range_m) & (inten >= lc.dropout_min_intensity)
        if lc.dropout_probability > 0:
            keep &= rng.random(t.shape, dtype=np.float32) >= lc.dropout_probability
        along = np.where(keep, r - n, 0.0)
        out = np.zeros(t.shape, dtype=SCAN_DTYPE)
        xyz = along[..., None] * self.dirs_lidar + self.origins_lidar[None]
        out["x"] = np.where(keep, xyz[..., 0], 0.0)
        out["y"] = np.where(keep, xyz[..., 1], 0.0)
        out["z"] = np.where(keep, xyz[..., 2], 0.0)
        out["range"] = np.where(keep, r, 0.0)
        out["intensity"] = np.where(keep, inten, 0.0)
        out["ring"] = np.arange(m.beams, dtype=np.uint16)[:, None]
        out["t_offset"] = self.t_offset[None, :]
        out["instance"] = np.where(keep, inst, 0)
        return out

    def scan(self, scan: int, walkers: list, rng: np.random.Generator) -> np.ndarray:
        """One organised scan (B, W) of :data:`SCAN_DTYPE`."""
        return self.measure(*self.cast_geometry(scan, walkers), rng)

    def meta(self) -> dict:
        """Plain-data description of the sensor (for meta.json)."""
        lc, m = self.cfg.lidar, self.model
        return {
            "enabled": True,
            "beams": m.beams, "columns": m.columns, "rate_hz": m.rate_hz,
            "beam_altitude_deg": [float(a) for a in m.altitude_deg],
            "beam_azimuth_deg": [float(a) for a in m.azimuth_deg],
            "lidar_origin_to_beam_origin_mm": m.origin_offset_m * 1000.0,
            "metadata_json": lc.metadata_json,
            "world_from_lidar": self.world_from_lidar.tolist(),
            "encoder_angle": "2*pi*(1 - column/columns) rad; column 0 along +x, clockwise seen from above",
            "column_time": "scan/rate_hz + column/(columns*rate_hz) s",
            "range_convention": "ouster: range = lidar_origin_to_beam_origin + distance along the beam; "
                                "0 = no return",
            "intensity": "reflectivity * |cos(incidence)|, 0..1 (range-independent remission)",
            "t_offset_unit": "s",
            "fields": {name: SCAN_DTYPE[name].str for name in SCAN_DTYPE.names},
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
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(base_seed), int(scan)])))


def select_scans(cfg: SceneConfig, duration_s: float, scans=None) -> np.ndarray:
    """Scan indices to cast: ``scans`` checked against the session, or every ``scan_stride``-th scan."""
    total = scan_count(duration_s, cfg.lidar.rate_hz)
    if scans is None:
        return np.arange(0, total, cfg.lidar.scan_stride)
    arr = np.asarray(scans)
    if arr.ndim != 1 or (arr.size and not np.issubdtype(arr.dtype, np.integer)):
        raise ValueError(f"scans: expected a 1-D array of integer scan indices, got {arr.dtype} {arr.shape}")
    arr = np.unique(arr.astype(np.int64))
    if arr.size and (arr[0] < 0 or arr[-1] >= total):
        raise ValueError(f"scans: indices must lie in [0, {total}) (floor(duration_s · rate_hz) complete "
                         f"scans), got {arr[0]}..{arr[-1]}")
    return arr


def flat_points(scan: np.ndarray) -> np.ndarray:
    """KITTI-style flat form of an organised scan: (N, 4) float32 x, y, z (LIDAR frame, m), intensity
    (0..1), the returns only (range > 0), in ring-major order."""
    s = scan.reshape(-1)
    s = s[s["range"] > 0]
    return np.stack([s["x"], s["y"], s["z"], s["intensity"]], axis=1).astype(np.float32)


def write_lidar(world: Any, session_dir: Path, rng_for: Callable[[str], np.random.Generator],
                scans=None, progress: Callable[[int, int], None] | None = None,
                pose_fn: PoseFn | None = None) -> dict:
    """Cast and write one session's scans.

    world : has ``cfg``, ``duration_s`` and ``walkers`` (walker k → instance k + 1);
    session_dir : the session's folder; writes ``lidar/NNNNNN.npy`` (NNNNNN = scan index; arrays of
    shape (beams, columns), :data:`SCAN_DTYPE`) and ``lidar.csv`` (scan, t_s = scan start, t_end_s,
    file, points, then points_walker_k per walker);
    rng_for : named Generators; the LIDAR draws from ``rng_for("lidar")`` once (a per-scan seed base);
    scans : scan indices to cast (None: all floor(duration · rate) scans, every ``scan_stride``-th);
    progress : optional ``progress(n_done, n_total)``; pose_fn : posed bodies (default pose_bodies).
    Returns the dict for meta.json's ``lidar`` key.
    """
    cfg = world.cfg
    if not cfg.lidar.enabled:
        return {"enabled": False}
    session_dir = Path(session_dir)
    chosen = select_scans(cfg, world.duration_s, scans)
    caster = LidarCaster(cfg, pose_fn)
    base = int(rng_for("lidar").integers(0, 2 ** 63 - 1))
    out_dir = session_dir / "lidar"
    out_dir.mkdir(parents=True, exist_ok=True)
    walkers = list(world.walkers)
    rows = []
    for i, j in enumerate(chosen):
        scan = caster.scan(int(j), walkers, scan_rng(base, int(j)))
        rel = f"lidar/{int(j):06d}.npy"
        np.save(session_dir / rel, scan)
        counts = np.bincount(scan["instance"].ravel(), minlength=len(walkers) + 1)
        rows.append([int(j), f"{j / cfg.lidar.rate_hz:.6f}", f"{(j + 1) / cfg.lidar.rate_hz:.6f}", rel,
                     int((scan["range"] > 0).sum())] + [int(c) for c in counts[1:len(walkers) + 1]])
        if progress is not None:
            progress(i + 1, len(chosen))
    with open(session_dir / "lidar.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["scan", "t_s", "t_end_s", "file", "points"]
                   + [f"points_walker_{k}" for k in range(len(walkers))])
        w.writerows(rows)
    meta = caster.meta()
    meta.update({"scans_total": scan_count(world.duration_s, cfg.lidar.rate_hz),
                 "scans_written": len(chosen), "file_pattern": "lidar/{scan:06d}.npy",
                 "label_time": "each point is labelled with the body posed at its column's firing time "
                               "(t_s + t_offset)"})
    return meta
