"""A LIDAR's rays against a walker's posed body (capsules, spheres, oriented boxes), analytically.

Vectorised over flat (ray, part) pairs: :func:`intersect_bodies` culls each column's rays to the parts whose
azimuth and elevation windows they can meet (conservatively) and passes only those pairs to the exact first
hit of each kind of part — the capsule as its mantle and two end spheres, the sphere, the box by the slab
method — written in scalar products, so that each pair costs a few multiplications. Used by
:class:`avsim.sensors.lidar.LidarCaster`, whose rays sweep with the head (each column at its own firing time).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np


def wrap(a: np.ndarray) -> np.ndarray:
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


def box_horizontal_radius(rot: np.ndarray, half: np.ndarray) -> np.ndarray:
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
        return wrap(np.arctan2(v[..., 1], v[..., 0]) - col_az[:, None]), \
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
    rh = box_horizontal_radius(box_rot, box_h)                            # (n, K)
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
