"""LIDAR speed: ms per 64×1024 scan for a whole session, against MuJoCo's mj_multiRay, embree and
trimesh's pure-Python intersector on the same scene, in the same run.

    .venv/bin/python bench/bench_lidar.py [--minutes 6] [--people 3] [--batch 8] [--python-rays 2048]

Runs on one core (BLAS / OpenMP threads pinned to 1 before numpy loads). "ours" is the full sensor:
every column's rays against the walkers posed at that column's own firing time, plus range noise,
quantisation and dropout (``LidarCaster.cast_geometry`` + ``measure``; writing the files is timed
apart: compact .npz against the structured .npy, size, write and read per scan). The other backends see the scene *frozen* at one instant per scan (they cannot pose per column
at a useful speed, FACTS.md), so they do strictly less work; their hits are also compared with ours on
that frozen scene.

trimesh's pure-Python intersector needs ``rtree`` for its broad phase; when rtree is not installed a
numpy stand-in with the same query (triangle AABBs overlapping each ray's AABB) is used, on a random
subset of the rays, and the time is extrapolated to a full scan (said in the output).
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse
import math
import time

import numpy as np

from avsim.config import load_scene
from avsim.rng import stream
from avsim.sensors.lidar import LidarCaster, calibration, scan_rng
from avsim.sensors.lidar_beams import scan_count
from avsim.world import build_world, draw_individual
from avsim.world.bodies import pose_bodies
from avsim.world.static import rig_parts


def timed(fn, reps: int = 1):
    """(wall seconds, CPU seconds) per call, best of ``reps``."""
    best = (math.inf, math.inf)
    for _ in range(reps):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        best = min(best, (time.perf_counter() - w0, time.process_time() - c0))
    return best


def frozen_bodies(world, t: float):
    return [pose_bodies(w, np.array([t])) for w in world.walkers]


# --- MuJoCo --------------------------------------------------------------------------------------
def mujoco_scene(cfg, bodies):
    import mujoco

    spec = mujoco.MjSpec()
    wb = spec.worldbody
    (x0, y0, z0), (x1, y1, z1) = cfg.room.bounds_m
    th = 0.05
    cx, cy, cz = (x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2
    hx, hy, hz = (x1 - x0) / 2 + th, (y1 - y0) / 2 + th, (z1 - z0) / 2 + th
    box = mujoco.mjtGeom.mjGEOM_BOX
    for pos, size in (((cx, cy, z0 - th), (hx, hy, th)), ((cx, cy, z1 + th), (hx, hy, th)),
                      ((x0 - th, cy, cz), (th, hy, hz)), ((x1 + th, cy, cz), (th, hy, hz)),
                      ((cx, y0 - th, cz), (hx, th, hz)), ((cx, y1 + th, cz), (hx, th, hz))):
        wb.add_geom(type=box, pos=pos, size=size)
    for p in rig_parts(cfg):
        if p.name == "lidar_body":
            continue
        quat = np.array([math.cos(p.yaw_rad / 2), 0, 0, math.sin(p.yaw_rad / 2)])
        if p.kind == "box":
            wb.add_geom(type=box, pos=p.center_m, size=p.half_m, quat=quat)
        else:
            wb.add_geom(type=mujoco.mjtGeom.mjGEOM_CYLINDER, pos=p.center_m, size=(p.half_m[0], p.half_m[2], 0))
    for b in bodies:
        for a, c, r in zip(b.capsule_p0[0], b.capsule_p1[0], b.capsule_radius):
            wb.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=np.r_[a, c], size=(r, 0, 0))
        for c, r in zip(b.sphere_center[0], b.sphere_radius):
            wb.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, pos=c, size=(r, 0, 0))
        for c, R, h in zip(b.box_center[0], b.box_rot[0], b.box_half):
            q = np.zeros(4)
            mujoco.mju_mat2Quat(q, np.ascontiguousarray(R).reshape(-1))
            wb.add_geom(type=box, pos=c, size=h, quat=q)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


def mujoco_cast(model, data, origin, dirs):
    import mujoco

    n = len(dirs)
    geomid = np.zeros(n, np.int32)
    dist = np.zeros(n)
    mujoco.mj_multiRay(model, data, np.asarray(origin, float), np.ascontiguousarray(dirs).reshape(-1), None,
                       True, -1, geomid, dist, None, n, 100.0)
    return np.where(dist >= 0, dist, np.inf)


# --- trimesh / embree ----------------------------------------------------------------------------
def trimesh_scene(cfg, bodies):
    import trimesh

    parts = []
    lo, hi = map(np.array, cfg.room.bounds_m)
    room = trimesh.creation.box(extents=hi - lo)
    room.apply_translation((lo + hi) / 2)
    parts.append(room)
    for p in rig_parts(cfg):
        if p.name == "lidar_body":
            continue
        if p.kind == "box":
            m = trimesh.creation.box(extents=2 * np.array(p.half_m))
        else:
            m = trimesh.creation.cylinder(radius=p.half_m[0], height=2 * p.half_m[2], sections=64)
        c, s = math.cos(p.yaw_rad), math.sin(p.yaw_rad)
        m.apply_transform(np.array([[c, -s, 0, p.center_m[0]], [s, c, 0, p.center_m[1]],
                                    [0, 0, 1, p.center_m[2]], [0, 0, 0, 1.0]]))
        parts.append(m)
    for b in bodies:
        for a, c, r in zip(b.capsule_p0[0], b.capsule_p1[0], b.capsule_radius):
            axis = c - a
            length = float(np.linalg.norm(axis))
            m = trimesh.creation.capsule(height=length, radius=float(r), count=[16, 16])
            m.apply_translation(-m.bounds.mean(axis=0))            # centre it
            T = trimesh.geometry.align_vectors([0, 0, 1], axis / max(length, 1e-12))
            T[:3, 3] = (a + c) / 2
            m.apply_transform(T)
            parts.append(m)
        for c, r in zip(b.sphere_center[0], b.sphere_radius):
            m = trimesh.creation.icosphere(subdivisions=2, radius=float(r))
            m.apply_translation(c)
            parts.append(m)
        for c, R, h in zip(b.box_center[0], b.box_rot[0], b.box_half):
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R, c
            parts.append(trimesh.creation.box(extents=2 * h, transform=T))
    return trimesh.util.concatenate(parts)


def embree_cast(mesh, origins, dirs):
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    loc, ray, _ = RayMeshIntersector(mesh).intersects_location(origins, dirs, multiple_hits=False)
    out = np.full(len(dirs), np.inf)
    out[ray] = np.linalg.norm(loc - origins[ray], axis=1)
    return out


class NumpyTree:
    """Stand-in for rtree's index in trimesh's broad phase: the triangles whose AABB overlaps a box."""

    def __init__(self, mesh):
        tri = mesh.triangles
        self.lo, self.hi = tri.min(axis=1), tri.max(axis=1)
        self.bounds = np.r_[self.lo.min(0), self.hi.max(0)]

    def intersection(self, b):
        b = np.asarray(b, float)
        return np.nonzero(np.all(self.lo <= b[3:], axis=1) & np.all(self.hi >= b[:3], axis=1))[0]


def python_cast(mesh, origins, dirs):
    from trimesh.ray import ray_triangle

    try:
        tree, which = mesh.triangles_tree, "rtree"
    except Exception:
        tree, which = NumpyTree(mesh), "numpy stand-in for rtree"
    _, ray, loc = ray_triangle.ray_triangle_id(mesh.triangles, origins, dirs,
                                                 triangles_normal=mesh.face_normals, tree=tree,
                                                 multiple_hits=False)
    out = np.full(len(dirs), np.inf)
    out[ray] = np.linalg.norm(loc - origins[ray], axis=1)
    return out, which


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=6.0)
    ap.add_argument("--people", type=int, default=3)
    ap.add_argument("--batch", type=int, default=8, help="scans cast together (fewer, larger numpy calls)")
    ap.add_argument("--python-rays", type=int, default=2048, help="rays for trimesh's pure-Python run")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()

    cfg = load_scene("pedaware-lab").draw(np.random.default_rng(0))
    people = [draw_individual(i, cfg.walkers, stream(args.seed, "person", i, "individual"))
              for i in range(args.people)]
    t0 = time.perf_counter()
    world = build_world(cfg, args.seed, 0, people, args.minutes * 60)
    print(f"world: {args.people} walkers, {args.minutes:g} min, built in {time.perf_counter() - t0:.1f} s")
    n_scans = scan_count(world.duration_s, cfg.lidar.rate_hz)
    lc = cfg.lidar
    print(f"LIDAR {lc.beams}×{lc.columns} at {lc.rate_hz:g} Hz: {n_scans} scans")

    wall, _ = timed(lambda: LidarCaster(cfg))
    caster = LidarCaster(cfg)
    print(f"static scene (room closed form + rig through embree), once per session: {wall * 1e3:.0f} ms")

    # ours: the whole session
    hits = np.zeros(args.people + 1, np.int64)
    w0, c0 = time.perf_counter(), time.process_time()
    for j in range(0, n_scans, args.batch):
        scans = np.arange(j, min(j + args.batch, n_scans))
        t, inten, inst = caster.cast_geometry(scans, world.walkers)
        for i, s in enumerate(scans):
            scan = caster.measure(t[i], inten[i], inst[i], scan_rng(7, int(s)))
            hits += np.bincount(scan["instance"].ravel(), minlength=args.people + 1)
    ours_wall = (time.perf_counter() - w0) / n_scans
    ours_cpu = (time.process_time() - c0) / n_scans
    print(f"ours, per-column posed walkers + noise: {ours_wall * 1e3:.2f} ms/scan wall, "
          f"{ours_cpu * 1e3:.2f} ms/scan CPU (whole session; batch {args.batch})")
    print(f"  points per scan on walkers: {', '.join(f'{h / n_scans:.0f}' for h in hits[1:])}")

    storage(caster, world, n_scans)

    # the same scene frozen at one instant, for the other backends
    j = n_scans // 2
    t_mid = (j + 0.5) / lc.rate_hz
    bodies = frozen_bodies(world, t_mid)
    posed = {id(w): b for w, b in zip(world.walkers, bodies)}
    frozen = LidarCaster(cfg, pose_fn=lambda w, t: _take(posed[id(w)], len(np.atleast_1d(t))))
    t_ours, _, inst_ours = frozen.cast_geometry(j, world.walkers)
    wall_f, cpu_f = timed(lambda: frozen.cast_geometry(j, world.walkers), reps=5)
    origin = caster.origins_world[0]
    dirs = caster.dirs_world.reshape(-1, 3)
    ref = t_ours.reshape(-1)
    rows = [("ours, frozen scene (geometry only)", wall_f, cpu_f, None)]

    model, data = mujoco_scene(cfg, bodies)
    d_mj = mujoco_cast(model, data, origin, dirs)
    w_mj, c_mj = timed(lambda: mujoco_cast(model, data, origin, dirs), reps=5)
    rows.append(("mujoco.mj_multiRay (1 thread)", w_mj, c_mj, d_mj))

    mesh = trimesh_scene(cfg, bodies)
    origins = np.broadcast_to(origin, dirs.shape).copy()
    d_em = embree_cast(mesh, origins, dirs)
    w_em, c_em = timed(lambda: embree_cast(mesh, origins, dirs), reps=3)
    rows.append((f"trimesh + embree, with hit points ({len(mesh.faces)} triangles, prebuilt)", w_em, c_em,
                 d_em))
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    rmi = RayMeshIntersector(mesh)
    rmi.intersects_first(origins, dirs)
    w_f, c_f = timed(lambda: rmi.intersects_first(origins, dirs), reps=3)
    rows.append(("trimesh + embree, intersects_first (triangle ids only, no distances)", w_f, c_f, None))

    sub = np.random.default_rng(0).choice(len(dirs), size=min(args.python_rays, len(dirs)), replace=False)
    w0, c0 = time.perf_counter(), time.process_time()
    d_py, which = python_cast(mesh, origins[sub], dirs[sub])
    scale = len(dirs) / len(sub)
    w_py, c_py = (time.perf_counter() - w0) * scale, (time.process_time() - c0) * scale
    d_full = np.full(len(dirs), np.nan)
    d_full[sub] = d_py
    rows.append((f"trimesh pure Python ({which}; {len(sub)} rays, ×{scale:.0f} extrapolated)", w_py, c_py,
                 d_full))

    print(f"\nscene frozen at t = {t_mid:.2f} s (scan {j}); per 64×{lc.columns} scan:")
    print(f"{'backend':72s} {'wall ms':>10s} {'CPU ms':>10s} {'× ours':>8s}  agreement with ours (m)")
    for name, w, c, dist in rows:
        agree = ""
        if dist is not None:
            ok = np.isfinite(dist) & np.isfinite(ref)
            e = np.abs(dist[ok] - ref[ok])
            agree = f"median {np.median(e):.1e}, p99 {np.percentile(e, 99):.1e}, n={ok.sum()}"
        print(f"{name:72s} {w * 1e3:10.2f} {c * 1e3:10.2f} {w / ours_wall:8.2f}  {agree}")
    print(f"{'ours, full sensor (per-column posing + noise), session mean':72s} {ours_wall * 1e3:10.2f} "
          f"{ours_cpu * 1e3:10.2f} {1.0:8.2f}")
    print("\nratios (backend / ours, full sensor, wall): " + ", ".join(
        f"{name.split(' (')[0]}: {w / ours_wall:.2f}" for name, w, _, _ in rows[1:]))
    walker_rays = (inst_ours.reshape(-1) > 0).sum()
    print(f"walker rays in the frozen scan: {walker_rays}; goal ≤ 10 ms per scan on one core: "
          f"{'met' if ours_cpu <= 0.010 else 'not met'} in CPU time ({ours_cpu * 1e3:.2f} ms; wall "
          f"{ours_wall * 1e3:.2f} ms with load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")


def storage(caster, world, n_scans: int, n: int = 60) -> None:
    """Compact scans (avsim.io.scans) against the structured .npy (schema 1), same scans, same run:
    bytes, write time (encode + file) and read time (file + decode) per scan."""
    import tempfile
    from pathlib import Path

    from avsim.io.scans import encode_scan, read_scan

    meta = {**calibration(caster.cfg), **caster.meta(), "scan_format": caster.layout.meta()}
    picks = np.linspace(0, n_scans - 1, min(n, n_scans)).astype(int)
    scans = [caster.scan(int(j), world.walkers, scan_rng(7, int(j))) for j in picks]
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        res = {}
        for kind in ("npy", "npz"):
            w0 = time.perf_counter()
            for j, scan in zip(picks, scans):
                if kind == "npy":
                    np.save(d / f"{j:06d}.npy", scan)
                else:
                    (d / f"{j:06d}.npz").write_bytes(encode_scan(scan, caster.layout))
            w = (time.perf_counter() - w0) / len(picks)
            r0 = time.perf_counter()
            back = [read_scan(d / f"{j:06d}.{kind}", meta) for j in picks]
            r = (time.perf_counter() - r0) / len(picks)
            assert all(a.tobytes() == b.tobytes() for a, b in zip(back, scans))
            size = np.mean([(d / f"{j:06d}.{kind}").stat().st_size for j in picks])
            res[kind] = (size, w, r)
    print(f"\nstorage, {len(picks)} scans of the session (bit-exact round trip):")
    for kind, label in (("npy", "structured .npy (schema 1)"), ("npz", "compact .npz (schema 2)")):
        size, w, r = res[kind]
        print(f"  {label:28s} {size / 1e3:8.1f} kB/scan, write {w * 1e3:5.2f} ms, read {r * 1e3:5.2f} ms")
    (s1, w1, r1), (s2, w2, r2) = res["npy"], res["npz"]
    print(f"  ratios npy / npz: size {s1 / s2:.1f}x, write {w1 / w2:.2f}x, read {r1 / r2:.2f}x")


def _take(b, n):
    """A one-instant pose repeated n times (for the frozen-scene comparison)."""
    from dataclasses import replace

    rep = lambda a: np.repeat(a, n, axis=0)
    return replace(b, capsule_p0=rep(b.capsule_p0), capsule_p1=rep(b.capsule_p1),
                   sphere_center=rep(b.sphere_center), box_center=rep(b.box_center), box_rot=rep(b.box_rot))


if __name__ == "__main__":
    main()
