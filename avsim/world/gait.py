"""Gait: foot contacts from a track, and each foot's pose at any time.

Walking happens in bouts (between pauses). In a bout the gait phase advances at a cadence tied to the
current speed; each heel strike lands where the pelvis will be at mid-stance, half a hip-width to its
side, so the step lengths add up to the distance walked. A closing step brings the feet side by side at
the end of a bout. Each contact is a stance: heel strike (foot pitched toe-up, pivoting on the heel) →
forefoot contact (foot flat) → heel off (pivoting on the toe tip) → toe off → swing to the next contact.
The foot is exactly still on the floor from forefoot contact to heel off.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .individuals import Individual
from .motion import Track

HEEL_PITCH_RAD = np.deg2rad(18.0)   # toe-up angle at heel strike
TOE_PITCH_RAD = np.deg2rad(35.0)    # heel-up angle at toe off
SWING_SHARE = 0.8                   # swing time / step time (swing = 40 % of the stride)
HEEL_OFF_SHARE = 0.4                # heel off → toe off, in step times
CLEARANCE_M = 0.06                  # extra lift of the heel at mid-swing
STEP_TIME_S = (1 / 2.05, 1 / 1.45)  # bounds on one step's duration


@dataclass(frozen=True)
class Contacts:
    """One foot's stances, in time order (the first is the standing foot at the session start).

    heel_m: (n, 2) heel point on the floor; yaw_rad: (n,); times (n,) each: t_heel (heel strike),
    t_flat (forefoot contact), t_heel_off, t_toe_off (inf for the last); real: (n,) False for the
    initial standing contact that has no heel-strike event.
    """

    heel_m: np.ndarray
    yaw_rad: np.ndarray
    t_heel: np.ndarray
    t_flat: np.ndarray
    t_heel_off: np.ndarray
    t_toe_off: np.ndarray
    real: np.ndarray


def _lateral(yaw: float) -> np.ndarray:
    return np.array([-np.sin(yaw), np.cos(yaw)])


def _forward(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw), np.sin(yaw)])


def plan_steps(track: Track, person: Individual, foot_length_m: float, rng: np.random.Generator,
               walls: tuple[float, float, float, float] | None = None,
               rig_clearance_m: float = 0.0) -> dict[str, Contacts]:
    """Foot contacts for both feet ("L", "R") along ``track``.

    ``walls`` (xmin, xmax, ymin, ymax) and ``rig_clearance_m`` bound where a foot's centre may land:
    a step that would land closer is moved (radially from the rig axis, or away from the wall).
    """
    place = _Placer(track, person, foot_length_m, walls, rig_clearance_m)
    # per foot: (t_heel, heel_xy, yaw, real, step_time); first where it stands at the start
    steps: dict[str, list] = {f: [(-1.0, *place(0, f), False, 1 / person.cadence_sps)] for f in "LR"}
    for i0, i1 in _walking_bouts(track.walking):
        _bout_steps(track, person, place, i0, i1, rng, steps)
    return {f: _contacts(rows, person) for f, rows in steps.items()}


class _Placer:
    """Where a foot lands when the pelvis is at track sample ``i``: the heel behind the pelvis by a quarter
    of the foot, half the step width to its side, the foot's centre kept off the rig and inside the walls."""

    def __init__(self, track: Track, person: Individual, foot_length_m: float,
                 walls: tuple[float, float, float, float] | None, rig_clearance_m: float):
        self.xy, self.yaw = track.xy_m, track.heading_rad
        self.foot_length_m, self.half_w = foot_length_m, person.step_width_m / 2
        self.walls, self.rig_clearance_m = walls, rig_clearance_m

    def __call__(self, i: int, foot: str) -> tuple[np.ndarray, float]:
        """(heel xy, yaw) of ``foot`` placed at sample ``i``."""
        fwd = _forward(self.yaw[i])
        back = 0.25 * self.foot_length_m  # heel behind the point the pelvis passes over at mid-stance
        heel = self.xy[i] - back * fwd + (1.0 if foot == "L" else -1.0) * self.half_w * _lateral(self.yaw[i])
        centre = heel + self.foot_length_m / 2 * fwd
        r = float(np.hypot(*centre))
        if r < self.rig_clearance_m:
            centre = centre * self.rig_clearance_m / max(r, 1e-9)
        if self.walls is not None:
            w = self.walls
            centre = np.clip(centre, [w[0], w[2]], [w[1], w[3]])
        return centre - self.foot_length_m / 2 * fwd, float(self.yaw[i])


def _walking_bouts(walking: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) sample of each stretch of walking, in time order (the last sample of the track
    when the walk does not end)."""
    edges = np.flatnonzero(np.diff(walking.astype(np.int8)))
    starts = sorted(list(edges[~walking[edges]] + 1) + ([0] if walking[0] else []))
    return [(i0, i0 + int(np.argmax(~walking[i0:])) if not walking[i0:].all() else len(walking) - 1)
            for i0 in starts]


def _bout_steps(track: Track, person: Individual, place: _Placer, i0: int, i1: int,
                rng: np.random.Generator, steps: dict[str, list]) -> None:
    """Append one walking bout's steps to ``steps``: alternating feet at a phase rate tied to the speed
    (people shorten their steps more than they slow their cadence), each stride jittered, then the closing
    steps that bring each foot beside the final stance."""
    t, xy = track.t_s, track.xy_m
    dt = t[1] - t[0]
    # speed towards the next sample (0 at the track's end)
    speed = np.r_[np.hypot(*np.diff(xy[i0:i1 + 2], axis=0).T) / dt, 0.0][:i1 + 1 - i0]
    rate = person.cadence_sps * np.clip(speed / person.speed_mps, 1e-3, None) ** 0.35
    rate = np.clip(rate, 1 / STEP_TIME_S[1], 1 / STEP_TIME_S[0])
    phase = np.r_[0.0, np.cumsum(rate[:-1] * dt)]
    foot = "L" if rng.uniform() < 0.5 else "R"
    target, last = 0.0, None
    while True:
        scale = 1 + person.stride_cv * rng.standard_normal() + (
            person.asymmetry if foot == "L" else -person.asymmetry)
        target += float(np.clip(scale, 0.85, 1.15))
        if target > phase[-1]:
            break
        th = t[i0] + float(np.interp(target, phase, t[i0:i1 + 1] - t[i0]))
        prev = last[0] if last else t[i0]
        th = float(np.clip(th, prev + STEP_TIME_S[0], prev + STEP_TIME_S[1]))
        if th > t[i1]:
            break
        ts = th - prev
        j = min(int(round((th + ts / 2) / dt)), i1)  # pelvis over the foot at mid-stance
        steps[foot].append((th, *place(j, foot), True, ts))
        last = (th, foot, ts)
        foot = "R" if foot == "L" else "L"
    tc = last[0] if last else t[i0]
    ts = STEP_TIME_S[0]  # quick, so both closing steps end before the pause does
    for f in (foot, "R" if foot == "L" else "L"):
        h, y = place(i1, f)
        if np.hypot(*(steps[f][-1][1] - h)) > 0.05:
            tc += ts
            steps[f].append((tc, h, y, True, ts))


def _contacts(rows: list, person: Individual) -> Contacts:
    """One foot's steps as :class:`Contacts`: flat after ``heel_to_toe_s``, toe-off a swing share before
    the next heel strike, heel-off before that (never before flat); the last step stays down."""
    n = len(rows)
    t_heel = np.array([r[0] for r in rows])
    step_t = np.array([r[4] for r in rows])
    t_flat = t_heel + person.heel_to_toe_s
    t_toe_off = np.full(n, np.inf)
    t_toe_off[:-1] = t_heel[1:] - SWING_SHARE * step_t[1:]
    t_heel_off = t_toe_off - HEEL_OFF_SHARE * np.r_[step_t[1:], 0.0]
    t_heel_off = np.maximum(t_heel_off, t_flat)
    return Contacts(np.array([r[1] for r in rows]), np.array([r[2] for r in rows]),
                    t_heel, t_flat, t_heel_off, t_toe_off, np.array([r[3] for r in rows]))


def _smooth(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return s * s * (3 - 2 * s)


def foot_state(c: Contacts, t: np.ndarray, foot_length_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Heel point (T, 3), yaw (T,) and pitch (T,) of one foot at times ``t`` (T,).

    Pitch > 0 lifts the toe. At heel strike the heel is on the floor; from forefoot contact to heel off
    the sole is flat on the floor; from heel off to toe off the foot pivots on its toe tip.
    """
    t = np.asarray(t, dtype=float)
    L = foot_length_m
    j = np.clip(np.searchsorted(c.t_heel, t, side="right") - 1, 0, len(c.t_heel) - 1)
    heel = np.c_[c.heel_m[j], np.zeros(len(t))]
    yaw = c.yaw_rad[j].copy()
    pitch = np.zeros(len(t))
    # heel strike → flat: toe comes down, pivot on the heel
    s = (t - c.t_heel[j]) / np.maximum(c.t_flat[j] - c.t_heel[j], 1e-9)
    pitch = np.where(c.real[j] & (s < 1), HEEL_PITCH_RAD * (1 - _smooth(s)), pitch)
    # heel off → toe off: heel rises, pivot on the toe tip
    fwd0 = np.c_[np.cos(yaw), np.sin(yaw), np.zeros(len(t))]
    toe = heel + L * fwd0
    with np.errstate(invalid="ignore"):  # inf - inf for the last stance, masked below
        lift = _smooth((t - c.t_heel_off[j]) / np.maximum(c.t_toe_off[j] - c.t_heel_off[j], 1e-9))
    rolling = (t > c.t_heel_off[j]) & (t < c.t_toe_off[j])
    p_roll = -TOE_PITCH_RAD * lift
    heel_roll = toe - L * np.c_[np.cos(p_roll)[:, None] * fwd0[:, :2], np.sin(p_roll)]
    pitch = np.where(rolling, p_roll, pitch)
    heel = np.where(rolling[:, None], heel_roll, heel)
    # swing: from the toe-off pose to the next heel strike
    swing = t >= c.t_toe_off[j]
    if swing.any():
        js = j[swing]
        nxt = np.minimum(js + 1, len(c.t_heel) - 1)
        u = (t[swing] - c.t_toe_off[js]) / (c.t_heel[nxt] - c.t_toe_off[js])
        su = _smooth(u)
        y0, y1 = c.yaw_rad[js], c.yaw_rad[nxt]
        f0 = np.c_[np.cos(y0), np.sin(y0)]
        start = np.c_[c.heel_m[js] + L * f0 - L * np.cos(TOE_PITCH_RAD) * f0,
                      np.full(len(js), L * np.sin(TOE_PITCH_RAD))]
        end = np.c_[c.heel_m[nxt], np.zeros(len(js))]
        h = start + (end - start) * np.c_[su, su, u]
        h[:, 2] += CLEARANCE_M * np.sin(np.pi * u)
        heel[swing] = h
        yaw[swing] = y0 + (y1 - y0) * su
        pitch[swing] = -TOE_PITCH_RAD + (TOE_PITCH_RAD + HEEL_PITCH_RAD) * u
    return heel, yaw, pitch
