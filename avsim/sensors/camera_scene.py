"""The camera's MuJoCo scene, built in code with ``MjSpec`` from the plain-data scene description.

Room surfaces (textured boxes just outside ``cfg.room.bounds_m``), the rig and the occluders
(``avsim.world.static``), ceiling lamps or the dark room's door spill, the camera, and every walker part
as a world-body geom whose pose is written into ``MjData.geom_xpos`` / ``geom_xmat`` each frame
(MuJoCo's visualiser reads those arrays, so no kinematics is needed per frame). Rig and occluder geoms
are in geom group 0, walker geoms in group 1, room surfaces in group 2. Import this module only where
MuJoCo is wanted.
"""

from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass, field

import numpy as np

from ..config import SceneConfig
from ..geometry import quat_from_matrix, world_from_camera
from ..world.static import static_parts

RIG_GROUP, WALKER_GROUP, ROOM_GROUP = 0, 1, 2  # room surfaces can never hide a walker
KINDS = ("capsule", "sphere", "box")


@dataclass
class WalkerShape:
    """The parts of one walker (sizes that do not change with time) and their colours (RGB 0..1)."""

    capsule_names: list
    capsule_radius: np.ndarray  # (C,) m
    sphere_names: list
    sphere_radius: np.ndarray   # (S,) m
    box_names: list
    box_half: np.ndarray        # (B, 3) m
    colors: dict = field(default_factory=dict)  # part name -> (r, g, b)


@dataclass
class SceneIndex:
    """Geom ids of the compiled model: ``walker_geoms[k][kind]`` (array of ids, in part order)."""

    walker_geoms: list
    geom_walker: np.ndarray       # (ngeom,) int: walker index + 1, 0 for the static scene
    geom_part: list               # (ngeom,) part name or static name
    render_width: int
    render_height: int
    fovy_deg: float
    lights: list                  # [{name, pos, dir, diffuse, kind}] as placed
    rig_parts: tuple = ()         # names of the rig's and occluders' geoms (static parts that hide walkers)


def hsv_rgb(hue_deg: float, sat: float, val: float) -> tuple[float, float, float]:
    return colorsys.hsv_to_rgb((hue_deg % 360.0) / 360.0, sat, val)


def color_temperature_rgb(kelvin: float) -> tuple[float, float, float]:
    """Approximate RGB (max component 1) of a black body at ``kelvin`` (Tanner Helland's fit)."""
    t = kelvin / 100.0
    r = 255.0 if t <= 66 else 329.698727446 * (t - 60) ** -0.1332047592
    g = 99.4708025861 * math.log(t) - 161.1195681661 if t <= 66 else 288.1221695283 * (t - 60) ** -0.0755148492
    b = 255.0 if t >= 66 else (0.0 if t <= 19 else 138.5177312231 * math.log(t - 10) - 305.0447927307)
    rgb = np.clip([r, g, b], 0, 255) / 255.0
    r, g, b = (float(c) for c in rgb / rgb.max())
    return r, g, b


def _texture(spec, name: str, kind: str, rgb: tuple, contrast: float, tile_m: float):
    """A material for a room surface; ``None`` for flat colour (the geom's rgba is used)."""
    import mujoco
    if kind == "flat":
        return None
    rgb1 = np.clip(np.asarray(rgb) * (1 + contrast / 2), 0, 1).tolist()
    rgb2 = np.clip(np.asarray(rgb) * (1 - contrast / 2), 0, 1).tolist()
    tex = spec.add_texture()
    tex.name = f"tex_{name}"
    tex.type = mujoco.mjtTexture.mjTEXTURE_2D
    tex.width = tex.height = 256
    tex.rgb1, tex.rgb2 = rgb1, rgb2
    if kind == "checker":
        tex.builtin = mujoco.mjtBuiltin.mjBUILTIN_CHECKER
    elif kind == "gradient":
        tex.builtin = mujoco.mjtBuiltin.mjBUILTIN_GRADIENT
    elif kind == "grid":
        tex.builtin = mujoco.mjtBuiltin.mjBUILTIN_FLAT
        tex.rgb2 = rgb1
        tex.mark = mujoco.mjtMark.mjMARK_EDGE
        tex.markrgb = rgb2
    elif kind == "noise":
        tex.builtin = mujoco.mjtBuiltin.mjBUILTIN_FLAT
        tex.rgb1 = tex.rgb2 = list(rgb)
        tex.mark = mujoco.mjtMark.mjMARK_RANDOM
        tex.random = 0.25
        tex.markrgb = rgb2
    else:
        raise ValueError(f"camera texture {kind!r}: unknown")
    mat = spec.add_material()
    mat.name = f"mat_{name}"
    textures = [""] * len(mat.textures)
    textures[int(mujoco.mjtTextureRole.mjTEXROLE_RGB)] = tex.name
    mat.textures = textures
    mat.texuniform = True
    # texrepeat with texuniform is repetitions per metre; checker/grid draw 2 cells per repeat.
    rep = 1.0 / tile_m / (2.0 if kind == "checker" else 1.0)
    mat.texrepeat = [rep, rep]
    mat.specular = 0.1
    mat.shininess = 0.1
    return mat.name


def _emissive(spec, name: str, rgb, emission: float) -> str:
    """A plain material that glows with ``emission`` × its colour (lamp panels, the lit doorway)."""
    mat = spec.add_material()
    mat.name = f"mat_{name}"
    mat.rgba = [*rgb, 1.0]
    mat.emission = float(emission)
    mat.specular = 0.0
    return mat.name


def build_model(cfg: SceneConfig, lighting: str, shapes: list[WalkerShape], render_width: int,
                render_height: int, fovy_deg: float, quality: bool):
    """Compile the scene. Returns ``(MjModel, SceneIndex)``.

    ``render_width`` × ``render_height`` is the pinhole render (the output image plus any lens padding)
    with vertical field of view ``fovy_deg``; the camera sits at ``world_from_camera(cfg)``.
    """
    b = _SceneBuilder(cfg, lighting == "dark", quality)
    b.visual(render_width, render_height)
    b.room()
    b.door()
    b.rig()
    b.lamps()
    if b.dark:
        b.door_spill()
    b.camera(fovy_deg)
    walker_geoms = b.walkers(shapes)
    model = b.spec.compile()
    if model.ngeom != len(b.names):
        raise RuntimeError("camera scene: geom count changed in compilation")
    for i, nm in enumerate(b.names):  # compiled order equals insertion order for world geoms
        if model.geom(i).name != nm:
            raise RuntimeError(f"camera scene: geom {i} is {model.geom(i).name!r}, expected {nm!r}")
    index = SceneIndex(walker_geoms, np.array(b.owner, dtype=np.int32), b.names, int(render_width),
                       int(render_height), float(fovy_deg), b.lights, b.rig_names)
    return model, index


class _SceneBuilder:
    """The MjSpec of one session's camera scene, one part per method; every geom is a world geom, named and
    owned (0: the room, k + 1: walker k) in the order added."""

    def __init__(self, cfg: SceneConfig, dark: bool, quality: bool):
        import mujoco

        self.mj = mujoco
        self.cfg, self.cam, self.dark, self.quality = cfg, cfg.camera, dark, quality
        self.spec = mujoco.MjSpec()
        self.spec.modelname = "avsim_camera"
        self.wb = self.spec.worldbody
        self.names: list[str] = []
        self.owner: list[int] = []
        self.lights: list[dict] = []
        self.rig_names: tuple = ()
        (x0, y0, _), (x1, y1, z1) = cfg.room.bounds_m
        self.x0, self.y0, self.x1, self.y1, self.z1 = x0, y0, x1, y1, z1
        self.cx, self.cy = (x0 + x1) / 2, (y0 + y1) / 2
        self.box = mujoco.mjtGeom.mjGEOM_BOX

    def add_geom(self, name, gtype, size, pos, rgba, quat=None, material=None, group=ROOM_GROUP, walker=0):
        g = self.wb.add_geom()
        g.name = name
        g.type = gtype
        g.size = list(size) + [0.0] * (3 - len(size))
        g.pos = list(pos)
        if quat is not None:
            g.quat = list(quat)
        g.rgba = list(rgba)
        g.group = group
        g.contype = g.conaffinity = 0
        if material:
            g.material = material
        self.names.append(name)
        self.owner.append(walker)
        return g

    def visual(self, render_width: int, render_height: int) -> None:
        """Offscreen size, anti-aliasing, shadows, tessellation, clip planes and the ambient light."""
        spec, cfg, cam, quality = self.spec, self.cfg, self.cam, self.quality
        spec.visual.global_.offwidth = int(render_width)
        spec.visual.global_.offheight = int(render_height)
        spec.visual.quality.offsamples = 4 if quality else 0
        spec.visual.quality.shadowsize = 2048 if quality else 0
        # Capsule / sphere tessellation: 16 slices put a 5 cm limb within 0.6 px of the true circle at 1 m;
        # MuJoCo's defaults (28 × 16) cost ~15 % more frame time on a software rasteriser.
        spec.visual.quality.numslices = 28 if quality else 16
        spec.visual.quality.numstacks = 16 if quality else 8
        (x0, y0, z0), (x1, y1, z1) = cfg.room.bounds_m
        extent = float(math.dist((x0, y0, z0), (x1, y1, z1)))
        spec.stat.extent = extent
        spec.stat.center = [(x0 + x1) / 2, (y0 + y1) / 2, z1 / 2]
        spec.visual.map.znear = 0.01 / extent      # near plane at 1 cm
        spec.visual.map.zfar = 4.0                 # far plane at 4 × the room diagonal
        spec.visual.headlight.active = 1           # used as the scene's ambient light only
        spec.visual.headlight.diffuse = [0, 0, 0]
        spec.visual.headlight.specular = [0, 0, 0]
        amb = cam.dark_ambient if self.dark else cam.ambient
        spec.visual.headlight.ambient = [amb] * 3

    def room(self) -> None:
        """Six slabs 5 cm thick just outside the bounds; walls plain, textured or as panels."""
        cam, spec, box = self.cam, self.spec, self.box
        x0, y0, x1, y1, z1, cx, cy = self.x0, self.y0, self.x1, self.y1, self.z1, self.cx, self.cy
        floor_rgb = hsv_rgb(cam.floor_hue_deg, cam.floor_saturation, cam.floor_value)
        wall_rgb = hsv_rgb(cam.wall_hue_deg, cam.wall_saturation, cam.wall_value)
        ceil_rgb = (cam.ceiling_value,) * 3
        floor_mat = _texture(spec, "floor", cam.floor_texture, floor_rgb, cam.texture_contrast, cam.floor_tile_m)
        panels = cam.wall_texture == "panels"
        wall_mat = None if panels else _texture(spec, "wall", cam.wall_texture, wall_rgb, cam.texture_contrast,
                                                cam.wall_tile_m)
        th = 0.05
        hx, hy, hz = (x1 - x0) / 2, (y1 - y0) / 2, z1 / 2
        white = (1, 1, 1, 1)
        self.add_geom("floor", box, (hx + th, hy + th, th / 2), (cx, cy, -th / 2),
                      white if floor_mat else (*floor_rgb, 1), material=floor_mat)
        self.add_geom("ceiling", box, (hx + th, hy + th, th / 2), (cx, cy, z1 + th / 2), (*ceil_rgb, 1))
        wall_rgba = white if wall_mat else (*wall_rgb, 1)
        walls = {"wall_x_min": ((x0 - th / 2, cy), 1, hy), "wall_x_max": ((x1 + th / 2, cy), 1, hy),
                 "wall_y_min": ((cx, y0 - th / 2), 0, hx), "wall_y_max": ((cx, y1 + th / 2), 0, hx)}
        for wname, ((wx, wy), axis, half) in walls.items():
            if not panels:
                size = (th / 2, half, hz) if axis == 1 else (half, th / 2, hz)
                self.add_geom(wname, box, size, (wx, wy, hz), wall_rgba, material=wall_mat)
                continue
            # Panels: vertical strips of alternating shade and a dark skirting board, all untextured
            # geometry (texture sampling costs ~9 ms a frame on a software rasteriser).
            n = max(1, round(2 * half / cam.wall_tile_m))
            w = 2 * half / n
            for j in range(n):
                c0 = -half + (j + 0.5) * w
                shade = 1 + cam.texture_contrast * (0.5 if j % 2 else -0.5)
                rgb = tuple(float(np.clip(c * shade, 0, 1)) for c in wall_rgb)
                pos = (wx, wy + c0, hz) if axis == 1 else (wx + c0, wy, hz)
                size = (th / 2, w / 2, hz) if axis == 1 else (w / 2, th / 2, hz)
                self.add_geom(f"{wname}_p{j}", box, size, pos, (*rgb, 1))
            inward = (1.0 if wname.endswith("min") else -1.0) * (th / 2 + 0.006)
            pos = (wx + inward, wy, 0.05) if axis == 1 else (wx, wy + inward, 0.05)
            size = (0.006, half, 0.05) if axis == 1 else (half, 0.006, 0.05)
            self.add_geom(f"{wname}_skirting", box, size, pos, (*(np.asarray(wall_rgb) * 0.35), 1))

    def door(self) -> None:
        """The door (always there); in the dark it is open onto a lit corridor, seen as an emissive panel."""
        cam = self.cam
        x0, y0, x1, y1, cx, cy = self.x0, self.y0, self.x1, self.y1, self.cx, self.cy
        door_w, self.door_h = 0.9, 2.0
        wall = cam.dark_spill_wall
        along = cam.dark_spill_offset_m
        if wall in ("x_min", "x_max"):
            along = float(np.clip(cy + along, y0 + door_w / 2 + 0.05, y1 - door_w / 2 - 0.05))
            xw = x0 if wall == "x_min" else x1
            self.inward = np.array([1.0 if wall == "x_min" else -1.0, 0, 0])
            self.door_pos = (xw + self.inward[0] * 0.004, along, self.door_h / 2)
            door_size = (0.004, door_w / 2, self.door_h / 2)
        else:
            along = float(np.clip(cx + along, x0 + door_w / 2 + 0.05, x1 - door_w / 2 - 0.05))
            yw = y0 if wall == "y_min" else y1
            self.inward = np.array([0, 1.0 if wall == "y_min" else -1.0, 0])
            self.door_pos = (along, yw + self.inward[1] * 0.004, self.door_h / 2)
            door_size = (door_w / 2, 0.004, self.door_h / 2)
        self.spill_rgb = color_temperature_rgb(cam.dark_spill_color_temp_k)
        door_rgb = tuple(np.asarray(self.spill_rgb) * 0.9) if self.dark else (0.42, 0.30, 0.2)
        self.add_geom("door", self.box, door_size, self.door_pos, (*door_rgb, 1),
                      material=_emissive(self.spec, "door", door_rgb, 0.9 if self.dark else 0.0))

    def rig(self) -> None:
        """The rig's static parts and the occluders (:func:`avsim.world.static.static_parts`)."""
        cyl = self.mj.mjtGeom.mjGEOM_CYLINDER
        parts = static_parts(self.cfg)
        for part in parts:
            quat = [math.cos(part.yaw_rad / 2), 0, 0, math.sin(part.yaw_rad / 2)]
            if part.kind == "box":
                self.add_geom(part.name, self.box, part.half_m, part.center_m, (*part.rgb, 1), quat=quat,
                              group=RIG_GROUP)
            else:
                self.add_geom(part.name, cyl, (part.half_m[0], part.half_m[2]), part.center_m, (*part.rgb, 1),
                              group=RIG_GROUP)
        self.rig_names = tuple(p.name for p in parts)

    def _spot(self, name: str, pos, direction, cutoff: float, exponent: float, attenuation, diffuse,
              specular: float, kind: str) -> None:
        light = self.wb.add_light()
        light.name = name
        light.type = self.mj.mjtLightType.mjLIGHT_SPOT
        light.pos = list(pos)
        light.dir = list(direction)
        light.cutoff = cutoff
        light.exponent = exponent
        light.attenuation = list(attenuation)
        light.diffuse = list(diffuse)
        light.specular = [specular] * 3
        light.ambient = [0, 0, 0]
        light.castshadow = bool(self.quality)
        self.lights.append({"name": name, "kind": kind, "pos": list(pos), "dir": list(direction),
                            "diffuse": list(diffuse)})

    def lamps(self) -> None:
        """The ceiling lamps in a row along the room's long axis: a fixture each, lit (a spot) unless dark."""
        cam = self.cam
        x0, y0, x1, y1, z1, cx, cy = self.x0, self.y0, self.x1, self.y1, self.z1, self.cx, self.cy
        lamp_rgb = color_temperature_rgb(cam.lamp_color_temp_k)
        along_x = (x1 - x0) >= (y1 - y0)
        n = cam.lamp_count
        fixture_rgba = (1.0, 1.0, 1.0, 1.0) if not self.dark else (0.75, 0.75, 0.75, 1.0)
        for i in range(n):
            s = (i - (n - 1) / 2) * cam.lamp_spacing_m
            lx = float(np.clip(cx + cam.lamp_offset_x_m + (s if along_x else 0.0), x0 + 0.15, x1 - 0.15))
            ly = float(np.clip(cy + cam.lamp_offset_y_m + (0.0 if along_x else s), y0 + 0.15, y1 - 0.15))
            lz = z1 - cam.lamp_drop_m - 0.01
            self.add_geom(f"lamp_{i}", self.box, (0.3, 0.3, 0.01), (lx, ly, lz + 0.005), fixture_rgba,
                          material=_emissive(self.spec, f"lamp_{i}", fixture_rgba[:3], 0.0 if self.dark else 1.0))
            if not self.dark:
                d = float(cam.lamp_intensity)
                self._spot(f"lamp_{i}", [lx, ly, lz - 0.02], [0, 0, -1], 80.0, 2.0, [1.0, 0.0, 0.02],
                           [d * c for c in lamp_rgb], 0.1, "lamp")

    def door_spill(self) -> None:
        """Corridor light through the open door: a spot just inside the door, aimed into the room."""
        pos = np.array(self.door_pos) + self.inward * 0.25
        pos[2] = self.door_h - 0.1
        aim = np.array([self.cx, self.cy, 0.0]) - pos
        aim /= np.linalg.norm(aim)
        self._spot("door_spill", pos.tolist(), aim.tolist(), 70.0, 3.0, [0.3, 0.0, 0.15], list(self.spill_rgb),
                   0.05, "door")

    def camera(self, fovy_deg: float) -> None:
        """MuJoCo's camera looks along its -z with +y up; OpenCV's along +z with +y down."""
        T = world_from_camera(self.cfg)
        c = self.wb.add_camera()
        c.name = "rgb"
        c.pos = T[:3, 3].tolist()
        x, y, z, w = quat_from_matrix(T[:3, :3] @ np.diag([1.0, -1.0, -1.0]))  # OpenCV → MuJoCo's camera axes
        c.quat = [w, x, y, z]
        c.fovy = float(fovy_deg)

    def walkers(self, shapes: list[WalkerShape]) -> list[dict]:
        """Every walker part as a world geom out of sight (placed per frame); {kind: geom ids} per walker."""
        kinds = {"capsule": self.mj.mjtGeom.mjGEOM_CAPSULE, "sphere": self.mj.mjtGeom.mjGEOM_SPHERE,
                 "box": self.mj.mjtGeom.mjGEOM_BOX}
        out = []
        for k, sh in enumerate(shapes):
            ids = {}
            for kind, pnames, sizes in (("capsule", sh.capsule_names, [(r, 0.1) for r in sh.capsule_radius]),
                                        ("sphere", sh.sphere_names, [(r,) for r in sh.sphere_radius]),
                                        ("box", sh.box_names, [tuple(h) for h in sh.box_half])):
                lst = []
                for name, size in zip(pnames, sizes):
                    rgb = sh.colors.get(name, (0.5, 0.5, 0.5))
                    g = self.add_geom(f"w{k}_{name}", kinds[kind], [float(v) for v in size], (0, 0, -10),
                                      (*rgb, 1), group=WALKER_GROUP, walker=k + 1)
                    g.material = ""
                    lst.append(len(self.names) - 1)
                ids[kind] = np.array(lst, dtype=np.intp)
            out.append(ids)
        return out
