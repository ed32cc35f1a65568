"""The world of one session: the scene config, its walkers and their foot contacts (plain data)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..config import SceneConfig
from ..geometry import mic_reach_m
from ..rng import stream
from .bodies import BodyDims, BodyPose, body_dims, enclosing_box, pose_from_parts
from .gait import Contacts, foot_state, plan_steps
from .individuals import Individual, draw_individual
from .motion import Track, simulate_tracks

__all__ = ["Individual", "Walker", "World", "build_world", "draw_individual"]

FOREFOOT = 0.75  # forefoot contact point, as a share of the foot length from the heel
FOOT_WALL_M = 0.3  # closest a foot's centre comes to a wall
FOOT_RIG_M = 0.2   # closest a foot's centre comes to the mic circle, radially
PED_SIZE_SIGMA_S = 0.5  # the pedestrian box's size: the tight box's, Gaussian-smoothed over this time
PED_GRID_HZ = 20.0      # ... on a grid at this rate (fixed origin t = 0: the same t gives the same box)


@dataclass
class Walker:
    """One walker in a session: who (``individual``), where (``track``) and how (``contacts``)."""

    index: int
    individual: Individual
    dims: BodyDims
    track: Track
    contacts: dict[str, Contacts]

    def pelvis(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pelvis ground point (T, 2) and heading (T,) at times ``t``, linearly interpolated."""
        tr = self.track
        xy = np.c_[np.interp(t, tr.t_s, tr.xy_m[:, 0]), np.interp(t, tr.t_s, tr.xy_m[:, 1])]
        return xy, np.interp(t, tr.t_s, tr.heading_rad)

    def body(self, t: np.ndarray) -> BodyPose:
        xy, heading = self.pelvis(t)
        feet = {f: foot_state(self.contacts[f], t, self.dims.foot_len) for f in "LR"}
        return pose_from_parts(self.dims, xy, heading, feet, self.individual.step_length_m)

    def box(self, t) -> np.ndarray:
        """(T, 7) world-frame boxes (x, y, z, l, w, h, yaw), the tightest around the body along its
        heading; yaw in (-pi, pi]."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        out = enclosing_box(self.body(t), self.pelvis(t)[1])
        out[:, 6] = np.angle(np.exp(1j * out[:, 6]))
        return out

    def pedestrian_box(self, t) -> np.ndarray:
        """(T, 7) world-frame *pedestrian* boxes (x, y, z, l, w, h, yaw): centred on the pelvis ground point
        (the track: bounded acceleration, no step-to-step jitter), yaw the heading, size (l, w, h) the
        tight box's Gaussian-smoothed over ``PED_SIZE_SIGMA_S`` (it shrinks slowly when the walker stops,
        not with every stride), bottom on the floor. The tight :meth:`box` follows the swing foot; this one
        is what a detector (or the LIDAR teacher, whose box has a size prior and the track's heading) can
        be expected to output from one frame or 0.4 s of sound."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        out = np.zeros((len(t), 7))
        if not len(t):
            return out
        half = math.ceil(3 * PED_SIZE_SIGMA_S * PED_GRID_HZ)
        k0 = math.floor(t.min() * PED_GRID_HZ) - half
        k1 = math.ceil(t.max() * PED_GRID_HZ) + half
        grid = np.arange(k0, k1 + 1) / PED_GRID_HZ
        size = self.box(grid)[:, 3:6]
        kern = np.exp(-0.5 * (np.arange(-half, half + 1) / (PED_SIZE_SIGMA_S * PED_GRID_HZ)) ** 2)
        kern /= kern.sum()
        smooth = np.stack([np.convolve(size[:, j], kern, mode="same") for j in range(3)], axis=1)
        xy, heading = self.pelvis(t)
        for j in range(3):
            out[:, 3 + j] = np.interp(t, grid, smooth[:, j])
        out[:, :2] = xy
        out[:, 2] = out[:, 5] / 2
        out[:, 6] = np.angle(np.exp(1j * heading))
        return out


@dataclass
class World:
    """One session's scene: ``cfg``, ``walkers`` and the session clock ``duration_s``."""

    cfg: SceneConfig
    seed: int
    session: int
    duration_s: float
    walkers: list[Walker]
    _steps: dict | None = field(default=None, repr=False)

    def footsteps(self) -> dict[str, np.ndarray]:
        """All foot contacts in the session, sorted by time (then walker, foot, kind).

        Keys: t_s (n,), walker (n,) int, foot (n,) 'L'/'R', kind (n,) 'heel'/'toe', pos_m (n, 3) world
        (z = the acoustic source height above the floor), level_db (n,) dB SPL at 1 m.
        """
        if self._steps is None:
            self._steps = _footsteps(self)
        return self._steps


def _footsteps(world: World) -> dict[str, np.ndarray]:
    cfg = world.cfg
    z = cfg.audio.footstep_source_height_m
    rows = []
    for w in world.walkers:
        rng = stream(world.seed, "session", world.session, f"levels/{w.index}")
        for f in "LR":
            c = w.contacts[f]
            keep = c.real & (c.t_heel <= world.duration_s)
            n = int(keep.sum())
            heel_db = w.individual.level_db + cfg.walkers.step_level_jitter_db * rng.standard_normal(n)
            toe_db = (heel_db + cfg.walkers.toe_level_offset_db
                      + cfg.walkers.step_level_jitter_db / 2 * rng.standard_normal(n))
            fwd = np.c_[np.cos(c.yaw_rad[keep]), np.sin(c.yaw_rad[keep])]
            heel = c.heel_m[keep]
            toe = heel + FOREFOOT * w.dims.foot_len * fwd
            for kind, t, pos, lvl in (("heel", c.t_heel[keep], heel, heel_db),
                                      ("toe", c.t_flat[keep], toe, toe_db)):
                ok = t <= world.duration_s
                for i in np.flatnonzero(ok):
                    rows.append((float(t[i]), w.index, f, kind, pos[i, 0], pos[i, 1], float(lvl[i])))
    rows.sort(key=lambda r: (r[0], r[1], r[2], r[3]))
    n = len(rows)
    return {
        "t_s": np.array([r[0] for r in rows], dtype=float).reshape(n),
        "walker": np.array([r[1] for r in rows], dtype=int).reshape(n),
        "foot": np.array([r[2] for r in rows], dtype="<U1").reshape(n),
        "kind": np.array([r[3] for r in rows], dtype="<U4").reshape(n),
        "pos_m": np.array([[r[4], r[5], z] for r in rows], dtype=float).reshape(n, 3),
        "level_db": np.array([r[6] for r in rows], dtype=float).reshape(n),
    }


def build_world(cfg: SceneConfig, seed: int, session: int, people: list[Individual],
                duration_s: float) -> World:
    """Simulate where ``people`` walk together for ``duration_s`` seconds in session ``session``."""
    (x0, y0, _), (x1, y1, _) = cfg.room.bounds_m
    tracks = simulate_tracks(cfg, people, duration_s, stream(seed, "session", session, "walk"))
    walkers = []
    for k, (person, track) in enumerate(zip(people, tracks)):
        dims = body_dims(person.height_m, person.girth)
        contacts = plan_steps(track, person, dims.foot_len,
                              stream(seed, "session", session, f"gait/{k}"),
                              walls=(x0 + FOOT_WALL_M, x1 - FOOT_WALL_M, y0 + FOOT_WALL_M, y1 - FOOT_WALL_M),
                              rig_clearance_m=mic_reach_m(cfg) + FOOT_RIG_M)
        walkers.append(Walker(k, person, dims, track, contacts))
    return World(cfg, seed, session, duration_s, walkers)
