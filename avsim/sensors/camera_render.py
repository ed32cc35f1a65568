"""The camera's renderer: world → RGB frames, instance masks, depth and 2D labels, rendered with MuJoCo
(:class:`CameraRenderer`; :mod:`avsim.sensors.camera` writes a session's files with it).

The scene is compiled once per session (``camera_scene.build_model``); each frame writes every walker
part's world pose into ``MjData.geom_xpos`` / ``geom_xmat`` and renders through ``mjr_render`` +
``mjr_readPixels`` on an offscreen buffer (EGL, or OSMesa where EGL is missing):

1. the RGB pass (with depth when asked) — lit, textured; no shadows or MSAA on the fast path;
2. the segmentation pass — walkers and rig in flat id colours (room surfaces, which can hide no one,
   left out), mapped to walker index + 1;
3. only for walkers that something may hide (their mask touches the rig, or another walker's
   projected box overlaps theirs), an unoccluded-silhouette pass (static scene hidden, other walkers
   moved away) at ``1 / visibility_downsample`` resolution, for the visible fraction.

Frames in which no walker's projected 3D box meets the image skip 2 and 3 and reuse one render of the
empty room (the renderer is deterministic, so the pixels are those a fresh render would give); the
sensor noise is still drawn per frame. The sensor model and the encoders run on two writer threads.

The render is a pinhole image with the focal length of ``camera_matrix(cfg)`` (padded when the lens
distorts, then remapped), treated as relative radiance by the sensor model (``camera_sensor``).

Pixel convention: OpenCV's (pixel centres at integers, u right, v down); ``world_from_camera`` maps
the OpenCV camera frame (x right, y down, z forward) to the world.
"""

from __future__ import annotations

import logging
import math
import os
import subprocess
import sys
from collections.abc import Callable

import numpy as np

from ..config import SceneConfig
from ..geometry import (
    MIN_DEPTH_M,
    box_corners,
    box_points,
    camera_matrix,
    clip_box_near,
    distortion_coeffs,
    in_image,
    to_frame,
    world_from_camera,
)
from .camera_sensor import Exposure, Sensor, lens_map, remap_bilinear, remap_nearest

_GL_BACKEND: str | None = None
log = logging.getLogger(__name__)


def gl_backend() -> str:
    """Choose MuJoCo's headless GL backend before MuJoCo is imported: ``MUJOCO_GL`` if set, else EGL
    when it can make a context (probed once, in a subprocess), else OSMesa."""
    global _GL_BACKEND
    if _GL_BACKEND is None:
        if "MUJOCO_GL" not in os.environ and "mujoco" not in sys.modules:
            probe = "import mujoco; c = mujoco.GLContext(8, 8); c.make_current(); c.free()"
            env = dict(os.environ, MUJOCO_GL="egl")
            try:
                ok = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True,
                                    timeout=60, check=False).returncode == 0
            except (OSError, subprocess.TimeoutExpired):
                ok = False
            os.environ["MUJOCO_GL"] = "egl" if ok else "osmesa"
            if not ok:
                log.warning("camera: EGL cannot make a GL context here; rendering with OSMesa (slower; set "
                            "MUJOCO_GL to choose)")
        elif "MUJOCO_GL" not in os.environ:
            raise RuntimeError("camera: mujoco was imported before MUJOCO_GL was set, so it cannot "
                               "render headless; set MUJOCO_GL=egl (or osmesa), or import "
                               "avsim.sensors.camera first")
        _GL_BACKEND = os.environ["MUJOCO_GL"]
    return _GL_BACKEND


gl_backend()  # before anything imports mujoco: it picks its GL platform on import


def _bodies_api():
    from ..world.bodies import PART_COLOR, pose_bodies
    return pose_bodies, PART_COLOR


def walker_shapes(world, pose: Callable, part_color: dict):
    """Per walker, the part sizes (from a pose at t = 0) and their colours."""
    from .camera_scene import WalkerShape
    shapes = []
    for w in world.walkers:
        p = pose(w, np.zeros(1))
        colors = {}
        for name in list(p.capsule_names) + list(p.sphere_names) + list(p.box_names):
            key = part_color.get(name, "top")
            colors[name] = tuple(float(c) for c in w.individual.colors[key])
        shapes.append(WalkerShape(list(p.capsule_names), np.asarray(p.capsule_radius, float),
                                  list(p.sphere_names), np.asarray(p.sphere_radius, float),
                                  list(p.box_names), np.asarray(p.box_half, float), colors))
    return shapes


def _capsule_frames(p0: np.ndarray, p1: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centres (C, 3), rotations (C, 3, 3) with z along p0→p1, half lengths (C,)."""
    d = p1 - p0
    length = np.linalg.norm(d, axis=-1)
    z = d / np.maximum(length, 1e-12)[:, None]
    z[length < 1e-12] = (0.0, 0.0, 1.0)
    a = np.where(np.abs(z[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    x = np.cross(a, z)
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    y = np.cross(z, x)
    return (p0 + p1) / 2, np.stack([x, y, z], axis=-1), length / 2


class CameraRenderer:
    """Renders one session's camera from a world. Use as a context manager, or call :meth:`close`.

    ``lighting``: "normal" | "dark" (resolved; see :func:`avsim.sensors.camera.resolve_lighting`); ``pose`` /
    ``part_color`` default to ``avsim.world.bodies``; ``sensor_rng`` draws the sensor noise.
    """

    def __init__(self, world, lighting: str, sensor_rng: np.random.Generator, pose: Callable | None = None,
                 part_color: dict | None = None, quality: str | None = None):
        gl_backend()
        import mujoco

        from .camera_scene import build_model
        self.mj = mujoco
        self.world = world
        cfg: SceneConfig = world.cfg
        self.cfg = cfg
        cam = cfg.camera
        if pose is None or part_color is None:
            p, c = _bodies_api()
            pose, part_color = pose or p, part_color or c
        self.pose_walker = pose
        self.lighting = lighting
        self.quality = (quality or cam.quality) == "quality"
        self.K = camera_matrix(cfg)
        self.world_from_camera = world_from_camera(cfg)
        self.dist = distortion_coeffs(cam)
        self.width, self.height = cam.width_px, cam.height_px
        self.lens = lens_map(self.K, self.width, self.height, self.dist)
        self.rw, self.rh = self.width + 2 * self.lens.pad_x, self.height + 2 * self.lens.pad_y
        fovy = math.degrees(2 * math.atan((self.rh / 2) / self.K[1, 1]))
        self.shapes = walker_shapes(world, pose, part_color)
        self.model, self.index = build_model(cfg, lighting, self.shapes, self.rw, self.rh, fovy, self.quality)
        self.data = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, self.data)  # static geoms, lights and the camera, once
        self.exposure = Exposure.from_config(cam, lighting)
        self.sensor = Sensor(self.exposure, (self.height, self.width, 3), sensor_rng)
        self.ds = int(cam.visibility_downsample)

        try:
            self.gl = mujoco.GLContext(self.rw, self.rh)
            self.gl.make_current()
        except Exception as exc:
            raise RuntimeError(f"camera: cannot make a headless OpenGL context with MUJOCO_GL="
                               f"{os.environ.get('MUJOCO_GL')!r} ({exc}); install EGL (libegl1) or OSMesa "
                               "(libosmesa6), or set camera.enabled = false") from exc
        self.con = mujoco.MjrContext(self.model, mujoco.mjtFontScale.mjFONTSCALE_50)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self.con)
        self.scn = mujoco.MjvScene(self.model, maxgeom=self.model.ngeom + 16)
        self.scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = int(self.quality)
        self.scn.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = 0
        self.scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        self.opt = mujoco.MjvOption()
        self.opt_sil = mujoco.MjvOption()
        self.opt_sil.geomgroup[0] = 0
        self.opt_sil.geomgroup[2] = 0
        self.opt_seg = mujoco.MjvOption()  # the mask pass: walkers and the rig (the room hides no one)
        self.opt_seg.geomgroup[2] = 0
        self.cam = mujoco.MjvCamera()
        self.cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self.cam.fixedcamid = 0
        self.pert = mujoco.MjvPerturb()
        self.rect = mujoco.MjrRect(0, 0, self.rw, self.rh)
        self.rect_sil = mujoco.MjrRect(0, 0, max(1, self.rw // self.ds), max(1, self.rh // self.ds))
        self._sil = np.empty((self.rect_sil.height, self.rect_sil.width, 3), np.uint8)
        self._luts: dict = {}
        self._parked: dict = {}
        self.n_walkers = len(world.walkers)
        self.renderer_name = gl_backend()
        self.rig_touch = self._rig_touch()
        self._static: dict | None = None

    def _rig_touch(self) -> np.ndarray:
        """Flat render-pixel indices of the silhouette of the static parts (rig and occluders) grown by
        one pixel. Only they can stand between the camera and a walker, and a walker partly hidden by
        one shows visible pixels right next to it (its silhouette is connected), so a walker whose mask
        misses these pixels is not occluded by them."""
        mj = self.mj
        rig = sorted(i for i, nm in enumerate(self.index.geom_part) if nm in self.index.rig_parts)
        self._park_others([])
        mj.mjv_updateScene(self.model, self.data, self.opt, self.pert, self.cam, mj.mjtCatBit.mjCAT_ALL, self.scn)
        seg = np.empty((self.rh, self.rw, 3), np.uint8)
        self._seg_pass(self.rect, seg)
        lut_geom, _ = self._lut("rig")
        hit = np.isin(np.take(lut_geom, self._decode(seg[::-1], self.scn.ngeom)), rig)
        self._unpark()
        grown = hit.copy()
        grown[1:] |= hit[:-1]
        grown[:-1] |= hit[1:]
        g2 = grown.copy()
        g2[:, 1:] |= grown[:, :-1]
        g2[:, :-1] |= grown[:, 1:]
        return np.flatnonzero(g2)

    # --- lifecycle --------------------------------------------------------------------------------
    def close(self) -> None:
        if getattr(self, "gl", None) is not None:
            self.con.free()
            self.gl.free()
            self.gl = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # --- posing -----------------------------------------------------------------------------------
    def pose(self, t: np.ndarray) -> list:
        """The walkers' parts at times ``t`` (T,) s: a list (per walker) of ``pose_bodies`` results."""
        return [self.pose_walker(w, np.asarray(t, float)) for w in self.world.walkers]

    def place(self, posed: list, i: int) -> None:
        """Write frame ``i`` of ``posed`` (from :meth:`pose`) into the geom poses."""
        d, m = self.data, self.model
        for k, p in enumerate(posed):
            ids = self.index.walker_geoms[k]
            if len(ids["capsule"]):
                c, R, half = _capsule_frames(np.asarray(p.capsule_p0[i], float), np.asarray(p.capsule_p1[i], float))
                d.geom_xpos[ids["capsule"]] = c
                d.geom_xmat[ids["capsule"]] = R.reshape(-1, 9)
                m.geom_size[ids["capsule"], 1] = half
                m.geom_rbound[ids["capsule"]] = half + m.geom_size[ids["capsule"], 0]
            if len(ids["sphere"]):
                d.geom_xpos[ids["sphere"]] = p.sphere_center[i]
                d.geom_xmat[ids["sphere"]] = np.eye(3).ravel()
            if len(ids["box"]):
                d.geom_xpos[ids["box"]] = p.box_center[i]
                d.geom_xmat[ids["box"]] = np.asarray(p.box_rot[i], float).reshape(-1, 9)

    # --- rendering --------------------------------------------------------------------------------
    def _lut(self, key: str) -> tuple[np.ndarray, np.ndarray]:
        """segment id colour → (geom id or -1, walker index + 1 or 0) for the current scene."""
        n = self.scn.ngeom
        hit = self._luts.get(key)
        if hit is not None and hit[0] == n:
            return hit[1], hit[2]
        geom = np.full(n + 2, -1, np.int32)
        walker = np.zeros(n + 2, np.uint8)
        for j in range(n):
            g = self.scn.geoms[j]
            if g.segid >= 0 and g.objtype == self.mj.mjtObj.mjOBJ_GEOM:
                geom[g.segid + 1] = g.objid
                walker[g.segid + 1] = self.index.geom_walker[g.objid]
        self._luts[key] = (n, geom, walker)
        return geom, walker

    @staticmethod
    def _decode(buf: np.ndarray, n: int) -> np.ndarray:
        if n < 255:
            return buf[..., 0]
        b = buf.astype(np.int32)
        return b[..., 0] | (b[..., 1] << 8) | (b[..., 2] << 16)

    def _seg_pass(self, rect, buf) -> None:
        f = self.mj.mjtRndFlag
        self.scn.flags[f.mjRND_SEGMENT] = 1
        self.scn.flags[f.mjRND_IDCOLOR] = 1
        self.mj.mjr_render(rect, self.scn, self.con)
        self.mj.mjr_readPixels(buf, None, rect, self.con)
        self.scn.flags[f.mjRND_SEGMENT] = 0
        self.scn.flags[f.mjRND_IDCOLOR] = 0

    def render(self, depth: bool = False, geom_ids: bool = False, visibility: bool = True,
               rects: np.ndarray | None = None) -> dict:
        """Render the current pose (after :meth:`place`), in the padded pinhole render space.

        Returns ``rgb`` (Hr, Wr, 3) uint8 (relative radiance, before the sensor), ``mask`` (Hr, Wr) uint8
        (walker index + 1), ``pixels`` (n_walkers,) mask pixel counts, ``silhouette`` (n_walkers,)
        unoccluded pixel counts (from the reduced-resolution pass, scaled to full resolution; equal to
        ``pixels`` where nothing can occlude the walker; 0 where it is not seen), optionally ``depth``
        (Hr, Wr) float32 metres along the optical axis (inf: nothing) and ``geom`` (Hr, Wr) int32 geom ids
        (-1: none). Rows run top to bottom. ``rects`` (n_walkers, 4): each walker's projected 3D box
        x0, y0, x1, y1 in render pixels (from :meth:`geometry_labels`): only their union is rendered —
        over the empty room, rendered once (the quality path's RGB is whole: shadows reach beyond it) —
        and the silhouette pass is skipped where no occluder can overlap; None renders the whole
        picture, and the silhouette of every seen walker.
        """
        mj = self.mj
        roi = self._roi(rects)
        if roi is None and not geom_ids:
            # No walker can be in the picture: the empty room, rendered once and reused.
            out = dict(self._empty_room(depth))
            out["mask"] = np.zeros((self.rh, self.rw), np.uint8)
            out["pixels"] = np.zeros(self.n_walkers, int)
            out["silhouette"] = np.zeros(self.n_walkers)
            return out
        if geom_ids:
            roi = (0, 0, self.rw - 1, self.rh - 1)
        x0, y0, x1, y1 = roi
        if self.quality:  # shadows: a walker changes pixels outside its rectangle
            out = self._render_rgb(depth)
        else:  # no shadows or reflections: outside the walkers' rectangle the picture is the empty room
            room = self._empty_room(depth)
            out = {k: room[k].copy() for k in (("rgb", "depth") if depth else ("rgb",))}
            for k, v in self._render_rgb(depth, roi).items():
                out[k][y0:y1 + 1, x0:x1 + 1] = v
        if not geom_ids:
            mj.mjv_updateScene(self.model, self.data, self.opt_seg, self.pert, self.cam,
                               mj.mjtCatBit.mjCAT_ALL, self.scn)
        seg = np.empty((y1 - y0 + 1, x1 - x0 + 1, 3), np.uint8)
        self._seg_pass(self._view(roi), seg)
        lut_geom, lut_walker = self._lut("main" if geom_ids else "seg")
        ids = self._decode(seg[::-1], self.scn.ngeom)
        if geom_ids:
            out["geom"] = np.take(lut_geom, ids)
        mask = np.zeros((self.rh, self.rw), np.uint8)
        mask[y0:y1 + 1, x0:x1 + 1] = np.take(lut_walker, ids)
        out["mask"] = mask
        counts = np.array([np.count_nonzero(mask == k + 1) for k in range(self.n_walkers)])
        out["pixels"] = counts
        sil = counts.astype(float)
        seen = np.flatnonzero(counts > 0)
        if visibility and len(seen):
            alone, shared = self._occlusion_groups(seen, rects, mask)
            for grp in [[k] for k in alone] + ([shared] if shared else []):
                self._park_others(grp)
                mj.mjv_updateScene(self.model, self.data, self.opt_sil, self.pert, self.cam,
                                   mj.mjtCatBit.mjCAT_ALL, self.scn)
                self._seg_pass(self.rect_sil, self._sil)
                _, lw = self._lut(f"sil{len(grp)}")
                sm = np.take(lw, self._decode(self._sil, self.scn.ngeom))
                scale = (self.rw * self.rh) / (self.rect_sil.width * self.rect_sil.height)
                for k in grp:
                    sil[k] = max(np.count_nonzero(sm == k + 1) * scale, counts[k])
                self._unpark()
        out["silhouette"] = sil
        return out

    def _empty_room(self, depth: bool) -> dict:
        """The render with every walker parked away (rgb, and depth if asked), made once."""
        if self._static is None or (depth and "depth" not in self._static):
            self._park_others([])
            self._static = self._render_rgb(depth)
            self._unpark()
        return self._static

    def _render_rgb(self, depth: bool, roi: tuple | None = None) -> dict:
        """RGB (and metric depth) of the render pixels ``roi`` (x0, y0, x1, y1; None: all), rows top to
        bottom."""
        mj = self.mj
        mj.mjv_updateScene(self.model, self.data, self.opt, self.pert, self.cam, mj.mjtCatBit.mjCAT_ALL, self.scn)
        rect = self._view(roi)
        mj.mjr_render(rect, self.scn, self.con)
        rgb = np.empty((rect.height, rect.width, 3), np.uint8)  # fresh: a writer thread may hold the last
        buf = np.empty((rect.height, rect.width), np.float32) if depth else None
        mj.mjr_readPixels(rgb, buf, rect, self.con)
        out = {"rgb": rgb[::-1]}
        if buf is not None:
            out["depth"] = self._metric_depth(buf[::-1])
        return out

    def _view(self, roi: tuple | None):
        """The viewport that renders just the render pixels ``roi`` (x0, y0, x1, y1, rows top to bottom;
        None: all) of the full picture: the scene's camera frustum (set by the last ``mjv_updateScene``) is cut to
        their part of the near plane, so they come out as in a full render (up to the rounding of the
        odd pixel whose centre lies on an edge), at the cost of their share of the picture."""
        if roi is None or tuple(roi) == (0, 0, self.rw - 1, self.rh - 1):
            return self.rect
        x0, y0, x1, y1 = roi
        for g in self.scn.camera:  # both eyes of the (mono) scene camera
            top, bottom = g.frustum_top, g.frustum_bottom
            half = g.frustum_width or 0.5 * self.rw / self.rh * (top - bottom)  # 0: from the aspect
            left = g.frustum_center - half
            g.frustum_center = left + half * (x0 + x1 + 1) / self.rw
            g.frustum_width = half * (x1 - x0 + 1) / self.rw
            g.frustum_top = top - (top - bottom) * y0 / self.rh
            g.frustum_bottom = top - (top - bottom) * (y1 + 1) / self.rh
        return self.mj.MjrRect(0, 0, x1 - x0 + 1, y1 - y0 + 1)

    def _roi(self, rects: np.ndarray | None):
        """Integer x0, y0, x1, y1 of the union of the walkers' rects clipped to the render; None when
        no rect meets the render; the whole render when ``rects`` is None."""
        if rects is None:
            return (0, 0, self.rw - 1, self.rh - 1)
        r = np.asarray(rects, float)
        ok = (r[:, 2] >= 0) & (r[:, 0] <= self.rw - 1) & (r[:, 3] >= 0) & (r[:, 1] <= self.rh - 1)
        if not ok.any():
            return None
        r = r[ok]
        return (int(max(0, np.floor(r[:, 0].min()))), int(max(0, np.floor(r[:, 1].min()))),
                int(min(self.rw - 1, np.ceil(r[:, 2].max()))), int(min(self.rh - 1, np.ceil(r[:, 3].max()))))

    def _occlusion_groups(self, seen: np.ndarray, rects: np.ndarray | None,
                          mask: np.ndarray) -> tuple[list, list]:
        """Which seen walkers need an unoccluded pass: alone (another walker's projected box overlaps
        theirs) or together with the others that only the rig may hide (their mask touches the rig).
        Walkers that nothing can hide need none."""
        if rects is None:
            return ([] if len(seen) == 1 else list(seen)), (list(seen) if len(seen) == 1 else [])

        def overlap(a, b) -> bool:
            return a[0] <= b[2] and b[0] <= a[2] and a[1] <= b[3] and b[1] <= a[3]

        alone = [k for k in seen if any(overlap(rects[k], rects[j]) for j in seen if j != k)]
        near_rig = mask.ravel()[self.rig_touch] if len(self.rig_touch) else np.zeros(0, np.uint8)
        shared = [k for k in seen if k not in alone and np.any(near_rig == k + 1)]
        return alone, shared

    def _park_others(self, keep) -> None:
        """Move every walker not in ``keep`` far below the floor (restored by :meth:`_unpark`)."""
        for k in range(self.n_walkers):
            if k in keep:
                continue
            for ids in self.index.walker_geoms[k].values():
                self._parked[tuple(ids)] = self.data.geom_xpos[ids].copy()
                self.data.geom_xpos[ids] = (0.0, 0.0, -1000.0)

    def _unpark(self) -> None:
        for ids, pos in self._parked.items():
            self.data.geom_xpos[list(ids)] = pos
        self._parked = {}

    def _metric_depth(self, buf: np.ndarray) -> np.ndarray:
        """MuJoCo's depth buffer (the default mjDEPTH_ZERONEAR map: 0 at the near plane, 1 at the far)
        → metres along the optical axis; inf where nothing was drawn."""
        extent = self.model.stat.extent
        near = self.model.vis.map.znear * extent
        far = self.model.vis.map.zfar * extent
        d = buf.astype(np.float64)
        with np.errstate(divide="ignore"):
            z = near / (1.0 - d * (1.0 - near / far))
        z[d >= 1.0] = np.inf
        return z.astype(np.float32)

    def finish(self, r: dict, frame: int) -> dict:
        """Sensor model and lens on a :meth:`render` result → output-space ``image``, ``mask``
        (and ``depth``) of the final (distorted) image size."""
        out = {"image": self.finish_image(r["rgb"], frame), "mask": self.finish_mask(r["mask"])}
        if "depth" in r:
            out["depth"] = remap_nearest(r["depth"], self.lens)
        return out

    def finish_image(self, rgb: np.ndarray, frame: int) -> np.ndarray:
        """Lens remap and sensor model: render (Hr, Wr, 3) → image (H, W, 3) uint8. Thread-safe."""
        if not self.lens.identity:
            rgb = remap_bilinear(rgb, self.lens) if self.quality else remap_nearest(rgb, self.lens)
        return self.sensor.apply(rgb, frame)

    def finish_mask(self, mask: np.ndarray) -> np.ndarray:
        """Render-space mask (Hr, Wr) → output mask (H, W) uint8 (nearest pixel through the lens)."""
        return np.ascontiguousarray(remap_nearest(mask, self.lens))

    # --- labels -----------------------------------------------------------------------------------
    def geometry_labels(self, t: np.ndarray) -> dict:
        """Geometric per-walker labels at times ``t`` (T,): ``in_view`` (T, n) bool — the 3D box centre
        is in front of the camera and inside the image; ``truncation`` (T, n) — the share of the 3D
        box's volume (sampled on a 5×5×9 grid) outside the view frustum (0: all inside); ``rect``
        (T, n, 4) — the pinhole-render pixel rectangle x0, y0, x1, y1 around the projected box corners
        (the whole render where a corner is behind the camera)."""
        t = np.asarray(t, float)
        n = self.n_walkers
        in_view = np.zeros((len(t), n), bool)
        trunc = np.ones((len(t), n))
        rect = np.zeros((len(t), n, 4))
        g = np.linspace(-0.5, 0.5, 5)
        gz = np.linspace(-0.5, 0.5, 9)
        grid = np.stack(np.meshgrid(g, g, gz, indexing="ij"), -1).reshape(-1, 3)
        for k, w in enumerate(self.world.walkers):
            b = np.asarray(w.box(t), float)  # (T, 7)
            in_view[:, k] = self.in_image(b[:, :3])
            inside = self.in_image(box_points(b, grid).reshape(-1, 3)).reshape(len(t), -1)
            trunc[:, k] = 1.0 - inside.mean(axis=1)
            rect[:, k] = self._box_rects(box_corners(b))
        return {"in_view": in_view, "truncation": trunc, "rect": rect}

    def _box_rects(self, corners: np.ndarray) -> np.ndarray:
        """(T, 4) render-pixel rects around world box ``corners`` (T, 8, 3) clipped to the near plane
        (z ≥ 1 cm): the projections of the corners in front and of the edges' crossings of the plane.
        Boxes wholly behind get an empty rect (x0 > x1)."""
        pts, ok = clip_box_near(to_frame(self.world_from_camera, corners), MIN_DEPTH_M)  # camera frame
        z = np.where(ok, pts[..., 2], 1.0)
        xy = pts[..., :2] / z[..., None]
        uv = xy * np.diag(self.K)[:2] + self.K[:2, 2] + np.array([self.lens.pad_x, self.lens.pad_y])
        big = 1e9
        lo = np.where(ok[..., None], uv, big).min(axis=1) - 1
        hi = np.where(ok[..., None], uv, -big).max(axis=1) + 1
        lo, hi = np.clip(lo, -big, big), np.clip(hi, -big, big)
        return np.concatenate([lo, hi], axis=1)

    def in_image(self, pts: np.ndarray) -> np.ndarray:
        """(n,) bool: world points in view of this camera (:func:`avsim.geometry.in_image`)."""
        return in_image(self.K, self.world_from_camera, self.dist, self.width, self.height, pts)

    def meta(self) -> dict:
        """What this session's camera did (meta.json's ``camera`` after its :func:`calibration`)."""
        cam = self.cfg.camera
        import mujoco
        return {
            "lighting": self.lighting, "lights": self.index.lights,
            "sensor": {**self.exposure.to_meta(), "signal_vs_normal": (
                self.exposure.electrons_at_white * self.exposure.gain
                / (Exposure.from_config(cam, "normal").electrons_at_white * cam.normal_gain))},
            "renderer": self.renderer_name, "mujoco_version": mujoco.__version__,
            "quality": "quality" if self.quality else "fast",
            "render": {"width": self.rw, "height": self.rh, "pad_x": self.lens.pad_x,
                       "pad_y": self.lens.pad_y, "fovy_deg": self.index.fovy_deg,
                       "shadows": self.quality, "msaa": 4 if self.quality else 0},
            "shutter": "global",
        }
