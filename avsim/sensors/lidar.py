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
* The walkers' capsules, spheres and boxes are intersected **analytically** in vectorised numpy
  (:mod:`avsim.sensors.lidar_bodies`), each column's rays against the body posed at that column's own
  firing time (so a moving walker is skewed as by a real rotating sensor), after culling each walker to the columns it can occupy (the azimuth windows
  of its posed parts at knots every KNOT_COLUMNS columns) and each (column, part) to the beams whose
  altitude can reach the part.

Intensity is a range-independent remission in 0..1: ``reflectivity · |cos(incidence)|``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..config import SceneConfig
from ..config.core import to_dict
from ..geometry import world_from_lidar
from ..io.files import write_rows
from ..io.scans import SCAN_DTYPE, ScanLayout, encode_scan, intensity_code, intensity_value
from ..rng import substream
from . import SensorOutput
from .lidar_beams import beam_model, scan_count
from .lidar_bodies import box_horizontal_radius, intersect_bodies, wrap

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
        r = box_horizontal_radius(np.asarray(bodies.box_rot, float), np.asarray(bodies.box_half, float))
        pts.append(c)
        rad.append(r)
        dmin.append(np.linalg.norm(c, axis=-1))
    xy = np.concatenate(pts, axis=1)                                # (T, P, 2)
    r = np.concatenate(rad, axis=1) + margin_m
    d = np.concatenate(dmin, axis=1)
    mean = xy.mean(axis=1)
    centre = np.arctan2(mean[:, 1], mean[:, 0])
    rel = wrap(np.arctan2(xy[..., 1], xy[..., 0]) - centre[:, None])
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
        shift = wrap(centre[:, 1:] - centre[:, :-1])
        lo_k = np.minimum(lo[:, :-1], lo[:, 1:] + shift) - self.az_spread
        hi_k = np.maximum(hi[:, :-1], hi[:, 1:] + shift) + self.az_spread
        seg = np.clip(np.searchsorted(knots, np.arange(m.columns), side="right") - 1, 0, nk - 2)
        rel = wrap(self.encoder[None, :] - centre[:, seg])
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
