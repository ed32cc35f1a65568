"""Where the walkers go: goal-directed social-force walking with pauses, around the rig.

Each walker heads for goals drawn over the room (a set share inside the camera's view wedge), routes
around the rig's keep-out disc by its tangents (or, with occluders in the walking area, down the goal's
geodesic distance field on a grid: :class:`Navigator`), slows to a stop before a pause, and is pushed
away from walls, the rig, the occluders and the other walkers; a walker held up by another one for
``BLOCKED_S`` turns back (a new goal on its far side), so walkers meeting head-on beside the rig do not
deadlock. Accelerations are bounded; speeds are
exactly zero while paused.

Why two routers: around the keep-out disc alone the tangent route is the exact shortest way, and the grid
router forced onto that room (``bench/bench_router.py``) is 1.13× slower for one walker and 1.33× for three,
with the same walking speed and stops for one walker (0.770 vs 0.775 m/s) but fewer stops for three (3.4 vs 4.2
a walking minute); it would also change the default scene's bytes. The grid serves any occluder layout. A walker's centre never comes closer than ``occluders.walker_clearance_m``
to an occluder's footprint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..config import SceneConfig
from ..config.checks import occluder_is_inner
from .individuals import Individual

ROUTE_EXTRA_M = 0.2    # walkers keep this much further off the keep-out (and occluders) where they can
TAU_S = 0.5            # relaxation time toward the desired velocity
ARRIVE_M = 0.35        # a pass-through goal counts as reached inside this radius
STUCK_S = 25.0         # a goal not reached in this time is dropped
BLOCKED_S = 1.0        # a walker held below BLOCKED_MPS this long by another one turns away from it
BLOCKED_MPS = 0.25
BLOCKER_M = 1.5        # ... when that walker is this close
MIN_GAP_M = 0.6        # closest approach of two walkers' centres
BRAKE = 0.6            # share of the acceleration bound used to brake before walls and the rig
NAV_CELL_M = 0.1       # grid step of the router for rooms with occluders in the walking area
NAV_COST = 4.0         # the router's extra cost per metre within ROUTE_EXTRA_M of the keep-out / occluders


@dataclass(frozen=True)
class Track:
    """A walker's sampled motion: pelvis ground point, heading, and whether it is walking."""

    t_s: np.ndarray        # (n,)
    xy_m: np.ndarray       # (n, 2) world frame
    heading_rad: np.ndarray  # (n,) facing direction, 0 = +x
    walking: np.ndarray    # (n,) bool; False while paused (speed exactly 0)


def _walkable(cfg: SceneConfig) -> tuple[float, float, float, float]:
    (x0, y0, _), (x1, y1, _) = cfg.room.bounds_m
    m = cfg.walkers.wall_margin_m
    return x0 + m, x1 - m, y0 + m, y1 - m


@dataclass(frozen=True)
class Obstacle:
    """An occluder in the walking area as the walkers see it: its footprint (centre ``center_m``, axes at
    ``yaw_rad``, half sizes ``half_m``) and the least distance ``clearance_m`` of a walker's centre."""

    center_m: tuple[float, float]
    yaw_rad: float
    half_m: tuple[float, float]
    clearance_m: float

    def distance(self, xy: np.ndarray) -> np.ndarray:
        """Distance (...,) from points ``xy`` (..., 2) to the footprint (0 inside)."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        dx, dy = xy[..., 0] - self.center_m[0], xy[..., 1] - self.center_m[1]
        u, v = dx * c + dy * s, -dx * s + dy * c
        return np.hypot(np.maximum(np.abs(u) - self.half_m[0], 0.0),
                        np.maximum(np.abs(v) - self.half_m[1], 0.0))

    def away(self, p: np.ndarray, reach: float = math.inf) -> tuple[np.ndarray, float] | None:
        """(unit vector from the footprint's nearest point toward ``p``, distance), or None when farther
        than ``reach``; in plain floats, as this runs for every walker at every step."""
        dx, dy = float(p[0]) - self.center_m[0], float(p[1]) - self.center_m[1]
        if math.hypot(dx, dy) > reach + self.half_m[0] + self.half_m[1]:
            return None
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        u, v = dx * c + dy * s, -dx * s + dy * c
        eu = u - min(max(u, -self.half_m[0]), self.half_m[0])
        ev = v - min(max(v, -self.half_m[1]), self.half_m[1])
        dist = math.hypot(eu, ev)
        if dist > reach:
            return None
        if dist < 1e-12:
            return np.zeros(2), 0.0
        return np.array([eu * c - ev * s, eu * s + ev * c]) / dist, dist

    def intrudes(self, p: np.ndarray) -> bool:
        """True when ``p`` is closer than the clearance to the footprint."""
        near = self.away(p, self.clearance_m)
        return near is not None and near[1] < self.clearance_m


def walker_obstacles(cfg: SceneConfig) -> list[Obstacle]:
    """The occluders walkers can meet (those wholly inside the rig's keep-out are out of their reach)."""
    oc = cfg.occluders
    return [Obstacle((o.x_m, o.y_m), math.radians(o.yaw_deg), (o.length_m / 2, o.width_m / 2),
                     oc.walker_clearance_m)
            for o in oc.all if not occluder_is_inner(cfg, o)]


class Navigator:
    """Routing for rooms with occluders in the walking area, whatever their layout.

    A grid (NAV_CELL_M) over the walkable rectangle: cells where a walker's centre may not be (inside the
    keep-out or an occluder's clearance) are walls, cells within ROUTE_EXTRA_M of them cost NAV_COST more
    per metre so that ways keep off them. A walker goes straight to its goal while the straight way keeps
    ROUTE_EXTRA_M off every wall, else down the goal's geodesic distance field (8-neighbour shortest
    paths, relaxed with numpy until they settle)."""

    def __init__(self, cfg: SceneConfig, obst: list[Obstacle], walkable: tuple):
        xa, xb, ya, yb = walkable
        h = NAV_CELL_M
        self.x = np.linspace(xa, xb, max(2, int(round((xb - xa) / h)) + 1))
        self.y = np.linspace(ya, yb, max(2, int(round((yb - ya) / h)) + 1))
        self.hx, self.hy = self.x[1] - self.x[0], self.y[1] - self.y[0]
        grid = np.stack(np.meshgrid(self.x, self.y, indexing="ij"), -1)
        gap = np.hypot(grid[..., 0], grid[..., 1]) - cfg.walkers.rig_keepout_radius_m
        for ob in obst:
            gap = np.minimum(gap, ob.distance(grid) - ob.clearance_m)
        self.gap = gap
        self.open = gap >= 0
        self.cost = np.where(gap < ROUTE_EXTRA_M, 1.0 + NAV_COST, 1.0)
        start = np.unravel_index(np.argmax(np.where(self.open, gap, -np.inf)), gap.shape)
        self.main = np.isfinite(self.field_from(start))  # the open cells connected to the most open one

    def _cell(self, p) -> tuple[int, int]:
        i = min(max(int(round((p[0] - self.x[0]) / self.hx)), 0), len(self.x) - 1)
        j = min(max(int(round((p[1] - self.y[0]) / self.hy)), 0), len(self.y) - 1)
        return i, j

    def reachable(self, p) -> bool:
        """True where a goal or a start may be: connected to the rest, ROUTE_EXTRA_M off every wall."""
        c = self._cell(p)
        return bool(self.main[c] and self.gap[c] >= ROUTE_EXTRA_M)

    def field_from(self, cell) -> np.ndarray:
        """Geodesic distance (cost-weighted, m) of every cell from ``cell``; inf where walled off."""
        d = np.full(self.gap.shape, np.inf)
        d[cell] = 0.0
        w = self.cost
        steps = [(1, 0, self.hx), (0, 1, self.hy), (1, 1, math.hypot(self.hx, self.hy)),
                 (1, -1, math.hypot(self.hx, self.hy))]
        edges = []
        for di, dj, length in steps:
            for sgn in (1, -1):
                a, b = _shift_slices(sgn * di, sgn * dj, d.shape)
                edges.append((a, b, (w[a] + w[b]) / 2 * length))
        while True:
            before = d.copy()
            for a, b, cost in edges:  # d[a] <- min(d[a], d[b] + cost)
                np.minimum(d[a], d[b] + cost, out=d[a])
            d[~self.open] = np.inf
            if np.array_equal(d, before):
                return d

    def field(self, goal) -> dict:
        """The goal's geodesic distance field (computed when first needed: a goal seen straight from
        everywhere the walker goes never needs it), and a cache of which cells see the goal straight."""
        return {"goal": np.asarray(goal, float), "d": None, "seen": {}}  # "d": made on first use

    def _sees(self, cell: tuple, goal: np.ndarray) -> bool:
        """The segment from ``cell`` to ``goal`` keeps ROUTE_EXTRA_M off every wall (sampled every half
        cell)."""
        p = np.array([self.x[cell[0]], self.y[cell[1]]])
        n = int(math.hypot(*(goal - p)) / (NAV_CELL_M / 2)) + 2
        pts = p + np.linspace(0.0, 1.0, n)[:, None] * (goal - p)
        i = np.clip(np.rint((pts[:, 0] - self.x[0]) / self.hx).astype(int), 0, len(self.x) - 1)
        j = np.clip(np.rint((pts[:, 1] - self.y[0]) / self.hy).astype(int), 0, len(self.y) - 1)
        return bool(np.all(self.gap[i, j] >= ROUTE_EXTRA_M))

    def direction(self, p: np.ndarray, goal: np.ndarray, field: dict) -> np.ndarray:
        """Unit direction from ``p`` toward ``goal`` (whose :meth:`field` is ``field``)."""
        to_goal = goal - p
        dist = float(np.hypot(*to_goal))
        if dist < 1e-9:
            return np.zeros(2)
        cell = self._cell(p)
        seen = field["seen"].get(cell)
        if seen is None:
            seen = field["seen"][cell] = self._sees(cell, field["goal"])
        if seen:
            return to_goal / dist
        if field["d"] is None:
            field["d"] = self.field_from(self._cell(field["goal"]))
        field = field["d"]
        # descend the field: its gradient over the 2 x 2 cells round p (walls count as the worst + a step)
        fi = min(max(float(p[0] - self.x[0]) / self.hx, 0.0), len(self.x) - 1.001)
        fj = min(max(float(p[1] - self.y[0]) / self.hy, 0.0), len(self.y) - 1.001)
        i0, j0 = int(fi), int(fj)
        tx, ty = fi - i0, fj - j0
        q = field[i0:i0 + 2, j0:j0 + 2].copy()
        if not np.isfinite(q).any():
            return to_goal / dist
        q[~np.isfinite(q)] = q[np.isfinite(q)].max() + 2 * NAV_CELL_M * (1 + NAV_COST)
        gx = ((q[1, 0] - q[0, 0]) * (1 - ty) + (q[1, 1] - q[0, 1]) * ty) / self.hx
        gy = ((q[0, 1] - q[0, 0]) * (1 - tx) + (q[1, 1] - q[1, 0]) * tx) / self.hy
        g = float(np.hypot(gx, gy))
        return np.array([-gx, -gy]) / g if g > 1e-12 else to_goal / dist


def _shift_slices(di: int, dj: int, shape: tuple) -> tuple[tuple, tuple]:
    """Index pairs (a, b) with b = a + (di, dj), both inside an array of ``shape``."""
    def one(k, n):
        return (slice(0, n - k), slice(k, n)) if k >= 0 else (slice(-k, n), slice(0, n + k))
    (ai, bi), (aj, bj) = one(di, shape[0]), one(dj, shape[1])
    return (ai, aj), (bi, bj)


def _draw_goal(cfg: SceneConfig, pos: np.ndarray, rng: np.random.Generator,
               nav: Navigator | None = None, away_from: np.ndarray | None = None) -> np.ndarray:
    """A goal in the walkable area outside the keep-out (and off the occluders): in the camera wedge with
    the configured share; with ``away_from``, on the far side of ``pos`` from that point (a walker
    blocked by another turns back)."""
    xa, xb, ya, yb = _walkable(cfg)
    w = cfg.walkers
    cam_yaw = math.radians(cfg.camera.yaw_deg)
    half = math.radians(cfg.camera.hfov_deg) / 2
    in_view = rng.uniform() < w.view_goal_fraction
    best = None
    for _ in range(30):
        if in_view:
            ang = cam_yaw + rng.uniform(-0.8, 0.8) * half
        else:
            ang = cam_yaw + half + rng.uniform(0.1, 1.0) * (2 * math.pi - 2 * half) * 0.999
        d = np.array([math.cos(ang), math.sin(ang)])
        # distance along d from the rig axis to the walkable rectangle
        with np.errstate(divide="ignore"):
            tx = (xb if d[0] > 0 else xa) / d[0] if abs(d[0]) > 1e-9 else np.inf
            ty = (yb if d[1] > 0 else ya) / d[1] if abs(d[1]) > 1e-9 else np.inf
        r_max = min(tx, ty)
        r_min = w.rig_keepout_radius_m + ROUTE_EXTRA_M + 0.05
        if r_max - 0.1 <= r_min:
            continue
        goal = d * rng.uniform(r_min, r_max - 0.1)
        if nav is not None and not nav.reachable(goal):
            continue
        if away_from is not None and float((goal - pos) @ (pos - away_from)) <= 0.0:
            continue
        if best is None or np.linalg.norm(goal - pos) > np.linalg.norm(best - pos):
            best = goal
        if np.linalg.norm(goal - pos) > 1.0:
            return goal
    return best if best is not None else pos.copy()


def _route(pos: np.ndarray, goal: np.ndarray, r_route: float) -> np.ndarray:
    """Unit direction toward ``goal``, going round the disc of radius ``r_route`` at the origin."""
    to_goal = goal - pos
    dist = float(np.hypot(*to_goal))
    if dist < 1e-9:
        return np.zeros(2)
    # closest approach of the straight segment to the rig axis
    t = float(np.clip(-pos @ to_goal / dist**2, 0.0, 1.0))
    if np.hypot(*(pos + t * to_goal)) >= r_route:
        return to_goal / dist
    rho = float(np.hypot(*pos))
    side = 1.0 if pos[0] * goal[1] - pos[1] * goal[0] >= 0 else -1.0  # counter-clockwise if +
    tangent = side * np.array([-pos[1], pos[0]]) / max(rho, 1e-9)
    if rho <= r_route + 0.05:
        out = pos / max(rho, 1e-9)
        d = tangent + 0.5 * (r_route + 0.05 - rho) / 0.05 * out
        return d / np.hypot(*d)
    beta = math.acos(r_route / rho)
    ang = math.atan2(pos[1], pos[0]) + side * beta
    tp = r_route * np.array([math.cos(ang), math.sin(ang)])
    d = tp - pos
    return d / np.hypot(*d)


def simulate_tracks(cfg: SceneConfig, people: list[Individual], duration_s: float,
                    rng: np.random.Generator) -> list[Track]:
    """Walk ``people`` together for ``duration_s`` seconds; one :class:`Track` each."""
    crowd = _Crowd(cfg, people, rng)
    dt = crowd.dt
    n = int(round(duration_s * cfg.walkers.trajectory_rate_hz)) + 1
    k = len(people)
    xy = np.empty((k, n, 2))
    hd = np.empty((k, n))
    walking = np.empty((k, n), dtype=bool)
    for step in range(n):
        t = step * dt
        xy[:, step], hd[:, step], walking[:, step] = crowd.pos, crowd.heading, ~crowd.paused
        if step == n - 1:
            break
        for i in range(k):
            if crowd.paused[i]:
                if t >= crowd.pause_until[i]:
                    crowd.new_goal(i, crowd.pos[i], t)
                    crowd.paused[i] = False
            else:
                crowd.walk(i, t)
    t_s = np.arange(n) * dt
    return [Track(t_s, xy[i], np.unwrap(hd[i]), walking[i]) for i in range(k)]


class _Crowd:
    """The walkers' state (positions, velocities, headings, goals, pauses) and one time step of each: a social
    force toward the goal's route, pushes away from the others, braking before every wall, the rig's keep-out,
    the occluders and the other walkers, then goals, pauses and detours. Every draw comes from ``rng``, in
    a fixed order."""

    def __init__(self, cfg: SceneConfig, people: list[Individual], rng: np.random.Generator):
        w = self.w = cfg.walkers
        self.cfg, self.rng = cfg, rng
        self.dt = 1.0 / w.trajectory_rate_hz
        self.k = k = len(people)
        self.xa, self.xb, self.ya, self.yb = xa, xb, ya, yb = _walkable(cfg)
        self.r_keep = w.rig_keepout_radius_m
        self.r_route = self.r_keep + ROUTE_EXTRA_M
        self.a_max = w.max_accel_mps2
        self.obst = walker_obstacles(cfg)
        self.nav = Navigator(cfg, self.obst, (xa, xb, ya, yb)) if self.obst else None
        self.fields: list = [None] * k
        pos = self.pos = np.zeros((k, 2))
        for i in range(k):  # start positions: spread out, outside the keep-out (and off the occluders)
            for _ in range(200):
                p = np.array([rng.uniform(xa, xb), rng.uniform(ya, yb)])
                if (np.hypot(*p) > self.r_route and all(np.hypot(*(p - pos[j])) > 1.0 for j in range(i))
                        and (self.nav is None or self.nav.reachable(p))):
                    break
            pos[i] = p
        self.vel = np.zeros((k, 2))
        self.heading = rng.uniform(-math.pi, math.pi, size=k)
        self.paused = np.ones(k, dtype=bool)
        self.pause_until = rng.uniform(0.5, 1.5, size=k)
        self.goal = pos.copy()
        self.stop_at_goal = np.zeros(k, dtype=bool)
        self.goal_since = np.zeros(k)
        self.slow_since = np.full(k, np.inf)  # since when a walking walker is held below BLOCKED_MPS
        self.v_pref = np.array([p.speed_mps for p in people])
        self.v_max = np.minimum(2.0, 1.3 * self.v_pref)

    def new_goal(self, i: int, p: np.ndarray, t: float, away_from: np.ndarray | None = None) -> None:
        """A new goal for walker ``i`` at ``p`` (away from a blocker), and whether to pause on reaching it."""
        self.goal[i] = _draw_goal(self.cfg, p, self.rng, self.nav, away_from=away_from)
        self.fields[i] = self.nav.field(self.goal[i]) if self.nav else None
        self.stop_at_goal[i] = self.rng.uniform() < self.w.pause_probability
        self.goal_since[i] = t

    def limits(self, p: np.ndarray, i: int) -> list:
        """(normal, speed limit) toward each wall, the rig, the occluders and the other walkers: the
        speed at which a bounded deceleration still stops walker ``i`` in time."""
        rho = float(np.hypot(*p))
        obstacles = [(np.array([1.0, 0.0]), p[0] - self.xa), (np.array([-1.0, 0.0]), self.xb - p[0]),
                     (np.array([0.0, 1.0]), p[1] - self.ya), (np.array([0.0, -1.0]), self.yb - p[1]),
                     (p / max(rho, 1e-9), rho - self.r_keep)]
        for ob in self.obst:
            near = ob.away(p, 2.0)
            if near is not None:
                obstacles.append((near[0], near[1] - ob.clearance_m))
        for j in range(self.k):
            if j != i:
                d = p - self.pos[j]
                dn = float(np.hypot(*d))
                if dn < 2.0:
                    # each of the two walkers brakes for half of the gap
                    obstacles.append((d / max(dn, 1e-9), (dn - MIN_GAP_M) / 2))
        return [(normal, math.sqrt(2 * BRAKE * self.a_max * max(off, 0.0))) for normal, off in obstacles]

    @staticmethod
    def brake(vec: np.ndarray, limits: list) -> np.ndarray:
        """``vec`` with its component toward each limit's normal cut to that limit."""
        for normal, limit in limits:
            toward = -float(vec @ normal)
            if toward > limit:
                vec = vec + (toward - limit) * normal
        return vec

    def _velocity(self, i: int) -> np.ndarray:
        """Walker ``i``'s next velocity: toward its goal at its preferred speed (slowing to stop where it will
        pause), pushed away from the others, acceleration and speed capped, braked before every obstacle."""
        p, v, a_max = self.pos[i], self.vel[i], self.a_max
        dist = float(np.hypot(*(self.goal[i] - p)))
        speed_d = self.v_pref[i]
        if self.stop_at_goal[i]:
            speed_d = min(speed_d, math.sqrt(2 * BRAKE * a_max * dist))
        way = self.nav.direction(p, self.goal[i], self.fields[i]) if self.nav else _route(p, self.goal[i], self.r_route)
        limits = self.limits(p, i)
        force = (self.brake(way * speed_d, limits) - v) / TAU_S
        for j in range(self.k):  # other walkers
            if j != i:
                d = p - self.pos[j]
                dn = float(np.hypot(*d))
                if dn < 2.5:
                    force += 2.5 * math.exp((0.6 - dn) / (0.3 * self.w.personal_space_m)) * d / max(dn, 1e-9)
        fn = float(np.hypot(*force))
        if fn > a_max:
            force *= a_max / fn
        v = v + force * self.dt
        vn = float(np.hypot(*v))
        if vn > self.v_max[i]:
            v *= self.v_max[i] / vn
        return self.brake(v, limits)

    def _constrain(self, i: int, p: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The hard limits (rarely active: the pushes keep walkers inside): the walkable area, the rig's
        keep-out, and never into an occluder's clearance (slide along it, else stay)."""
        xa, xb, ya, yb, r_keep = self.xa, self.xb, self.ya, self.yb, self.r_keep
        if not (xa <= p[0] <= xb):
            p[0] = min(max(p[0], xa), xb)
            v[0] = 0.0
        if not (ya <= p[1] <= yb):
            p[1] = min(max(p[1], ya), yb)
            v[1] = 0.0
        rho = float(np.hypot(*p))
        if rho < r_keep:
            out = p / max(rho, 1e-9)
            p = out * r_keep
            v = v - min(0.0, float(v @ out)) * out
        hit = [ob for ob in self.obst if ob.intrudes(p)]
        if hit:
            away = hit[0].away(self.pos[i])  # no reach given: never None
            assert away is not None
            n_out = away[0]
            v = v - min(0.0, float(v @ n_out)) * n_out
            p = self.pos[i] + v * self.dt
            if (any(ob.intrudes(p) for ob in self.obst) or np.hypot(*p) < r_keep
                    or not (xa <= p[0] <= xb and ya <= p[1] <= yb)):
                p, v = self.pos[i].copy(), np.zeros(2)
        return p, v

    def walk(self, i: int, t: float) -> None:
        """One time step of walking walker ``i``: move, turn toward the motion at a bounded rate, then pause at
        the goal, or pick a new goal when it is reached, when the walker is stuck or when another blocks it."""
        dt, a_max = self.dt, self.a_max
        v = self._velocity(i)
        p, v = self._constrain(i, self.pos[i] + v * dt, v)
        self.pos[i], self.vel[i] = p, v
        vn = float(np.hypot(*v))
        if vn > 0.05:
            err = (math.atan2(v[1], v[0]) - self.heading[i] + math.pi) % (2 * math.pi) - math.pi
            self.heading[i] += float(np.clip(err, -4.0 * dt, 4.0 * dt))
        dist = float(np.hypot(*(self.goal[i] - p)))
        if self.stop_at_goal[i] and vn <= a_max * dt and dist < 0.3:
            self.vel[i] = 0.0
            self.paused[i] = True
            self.pause_until[i] = t + dt + self.rng.uniform(*self.w.pause_range_s)
            return
        self.slow_since[i] = min(self.slow_since[i], t) if vn < BLOCKED_MPS and dist > ARRIVE_M else np.inf
        blocker = None
        if self.k > 1 and t - self.slow_since[i] > BLOCKED_S:
            gaps = [float(np.hypot(*(p - self.pos[j]))) if j != i else np.inf for j in range(self.k)]
            j = int(np.argmin(gaps))
            blocker = self.pos[j].copy() if gaps[j] < BLOCKER_M else None
        if ((not self.stop_at_goal[i] and dist < ARRIVE_M) or t - self.goal_since[i] > STUCK_S
                or blocker is not None):
            self.slow_since[i] = np.inf
            self.new_goal(i, p, t, away_from=blocker)
