"""Where the walkers go: goal-directed social-force walking with pauses, around the rig.

Each walker heads for goals drawn over the room (a set share inside the camera's view wedge), routes
around the rig's keep-out disc by its tangents, slows to a stop before a pause, and is pushed away from
walls, the rig and the other walkers. Accelerations are bounded; speeds are exactly zero while paused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..config import SceneConfig
from .individuals import Individual

TAU_S = 0.5            # relaxation time toward the desired velocity
ARRIVE_M = 0.35        # a pass-through goal counts as reached inside this radius
ROUTE_EXTRA_M = 0.2    # routing circle = keep-out + this
STUCK_S = 25.0         # a goal not reached in this time is dropped
MIN_GAP_M = 0.6        # closest approach of two walkers' centres
BRAKE = 0.6            # share of the acceleration bound used to brake before walls and the rig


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


def _draw_goal(cfg: SceneConfig, pos: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A goal in the walkable area outside the keep-out: in the camera wedge with the configured share."""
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
    w = cfg.walkers
    dt = 1.0 / w.trajectory_rate_hz
    n = int(round(duration_s * w.trajectory_rate_hz)) + 1
    k = len(people)
    xa, xb, ya, yb = _walkable(cfg)
    r_keep = w.rig_keepout_radius_m
    r_route = r_keep + ROUTE_EXTRA_M
    a_max = w.max_accel_mps2

    pos = np.zeros((k, 2))
    for i in range(k):  # start positions: spread out, outside the keep-out
        for _ in range(200):
            p = np.array([rng.uniform(xa, xb), rng.uniform(ya, yb)])
            if np.hypot(*p) > r_route and all(np.hypot(*(p - pos[j])) > 1.0 for j in range(i)):
                break
        pos[i] = p
    vel = np.zeros((k, 2))
    heading = rng.uniform(-math.pi, math.pi, size=k)
    paused = np.ones(k, dtype=bool)
    pause_until = rng.uniform(0.5, 1.5, size=k)
    goal = pos.copy()
    stop_at_goal = np.zeros(k, dtype=bool)
    goal_since = np.zeros(k)
    v_pref = np.array([p.speed_mps for p in people])
    v_max = np.minimum(2.0, 1.3 * v_pref)

    def _brake(vec: np.ndarray, p: np.ndarray, i: int) -> np.ndarray:
        """Limit the velocity toward each wall, the rig and the other walkers so that a bounded
        deceleration stops walker ``i`` in time."""
        rho = float(np.hypot(*p))
        obstacles = [(np.array([1.0, 0.0]), p[0] - xa), (np.array([-1.0, 0.0]), xb - p[0]),
                     (np.array([0.0, 1.0]), p[1] - ya), (np.array([0.0, -1.0]), yb - p[1]),
                     (p / max(rho, 1e-9), rho - r_keep)]
        for j in range(k):
            if j != i:
                d = p - pos[j]
                dn = float(np.hypot(*d))
                if dn < 2.0:
                    # each of the two walkers brakes for half of the gap
                    obstacles.append((d / max(dn, 1e-9), (dn - MIN_GAP_M) / 2))
        for normal, off in obstacles:
            limit = math.sqrt(2 * BRAKE * a_max * max(off, 0.0))
            toward = -float(vec @ normal)
            if toward > limit:
                vec = vec + (toward - limit) * normal
        return vec

    xy = np.empty((k, n, 2))
    hd = np.empty((k, n))
    walking = np.empty((k, n), dtype=bool)
    for step in range(n):
        t = step * dt
        xy[:, step], hd[:, step], walking[:, step] = pos, heading, ~paused
        if step == n - 1:
            break
        for i in range(k):
            if paused[i]:
                if t >= pause_until[i]:
                    paused[i] = False
                    goal[i] = _draw_goal(cfg, pos[i], rng)
                    stop_at_goal[i] = rng.uniform() < w.pause_probability
                    goal_since[i] = t
                continue
            p, v = pos[i], vel[i]
            dist = float(np.hypot(*(goal[i] - p)))
            speed_d = v_pref[i]
            if stop_at_goal[i]:
                speed_d = min(speed_d, math.sqrt(2 * BRAKE * a_max * dist))
            force = (_brake(_route(p, goal[i], r_route) * speed_d, p, i) - v) / TAU_S
            for j in range(k):  # other walkers
                if j != i:
                    d = p - pos[j]
                    dn = float(np.hypot(*d))
                    if dn < 2.5:
                        force += 2.5 * math.exp((0.6 - dn) / (0.3 * w.personal_space_m)) * d / max(dn, 1e-9)
            fn = float(np.hypot(*force))
            if fn > a_max:
                force *= a_max / fn
            v = v + force * dt
            vn = float(np.hypot(*v))
            if vn > v_max[i]:
                v *= v_max[i] / vn
            v = _brake(v, p, i)
            p = p + v * dt
            # hard limits (rarely active: the pushes above keep walkers inside)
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
            pos[i], vel[i] = p, v
            vn = float(np.hypot(*v))
            if vn > 0.05:  # turn toward the direction of motion at a bounded rate
                err = (math.atan2(v[1], v[0]) - heading[i] + math.pi) % (2 * math.pi) - math.pi
                heading[i] += float(np.clip(err, -4.0 * dt, 4.0 * dt))
            dist = float(np.hypot(*(goal[i] - p)))
            if stop_at_goal[i] and vn <= a_max * dt and dist < 0.3:
                vel[i] = 0.0
                paused[i] = True
                pause_until[i] = t + dt + rng.uniform(*w.pause_range_s)
            elif (not stop_at_goal[i] and dist < ARRIVE_M) or t - goal_since[i] > STUCK_S:
                goal[i] = _draw_goal(cfg, p, rng)
                stop_at_goal[i] = rng.uniform() < w.pause_probability
                goal_since[i] = t
    t_s = np.arange(n) * dt
    return [Track(t_s, xy[i], np.unwrap(hd[i]), walking[i]) for i in range(k)]
