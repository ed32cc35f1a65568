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
    t, xy, yaw = track.t_s, track.xy_m, track.heading_rad
    dt = t[1] - t[0]
    speed = np.r_[np.hypot(*np.diff(xy, axis=0).T) / dt, 0.0]
    half_w = person.step_width_m / 2
    back = 0.25 * foot_length_m  # heel behind the point the pelvis passes over at mid-stance
    side = {"L": 1.0, "R": -1.0}
    steps: dict[str, list] = {"L": [], "R": []}  # (t_heel, heel_xy, yaw, real, step_time)

    def place(i: int, foot: str) -> tuple[np.ndarray, float]:
        fwd = _forward(yaw[i])
        heel = xy[i] - back * fwd + side[foot] * half_w * _lateral(yaw[i])
        centre = heel + foot_length_m / 2 * fwd
        r = float(np.hypot(*centre))
        if r < rig_clearance_m:
            centre = centre * rig_clearance_m / max(r, 1e-9)
        if walls is not None:
            centre = np.clip(centre, [walls[0], walls[2]], [walls[1], walls[3]])
        return centre - foot_length_m / 2 * fwd, float(yaw[i])

    for foot in "LR":
        h, y = place(0, foot)
        steps[foot].append((-1.0, h, y, False, 1 / person.cadence_sps))

    walking = track.walking
    edges = np.flatnonzero(np.diff(walking.astype(np.int8)))
    starts = list(edges[~walking[edges]] + 1) + ([0] if walking[0] else [])
    for i0 in sorted(starts):
        i1 = i0 + int(np.argmax(~walking[i0:])) if not walking[i0:].all() else len(t) - 1
        # phase rate (steps per second) tied to speed; people shorten steps more than slow cadence
        rate = person.cadence_sps * np.clip(speed[i0:i1 + 1] / person.speed_mps, 1e-3, None) ** 0.35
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
            h, y = place(j, foot)
            steps[foot].append((th, h, y, True, ts))
            last = (th, foot, ts)
            foot = "R" if foot == "L" else "L"
        # closing steps: bring each foot beside the final stance position
        tc = last[0] if last else t[i0]
        ts = STEP_TIME_S[0]  # quick, so both closing steps end before the pause does
        for f in (foot, "R" if foot == "L" else "L"):
            h, y = place(i1, f)
            if np.hypot(*(steps[f][-1][1] - h)) > 0.05:
                tc += ts
                steps[f].append((tc, h, y, True, ts))

    out = {}
    for f, rows in steps.items():
        n = len(rows)
        t_heel = np.array([r[0] for r in rows])
        step_t = np.array([r[4] for r in rows])
        t_flat = t_heel + person.heel_to_toe_s
        t_toe_off = np.full(n, np.inf)
        t_toe_off[:-1] = t_heel[1:] - SWING_SHARE * step_t[1:]
        t_heel_off = t_toe_off - HEEL_OFF_SHARE * np.r_[step_t[1:], 0.0]
        t_heel_off = np.maximum(t_heel_off, t_flat)
        out[f] = Contacts(np.array([r[1] for r in rows]), np.array([r[2] for r in rows]),
                          t_heel, t_flat, t_heel_off, t_toe_off, np.array([r[3] for r in rows]))
    return out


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
