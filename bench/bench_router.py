"""Walker routing on a room without occluders: the rig's keep-out disc routed by its tangents (what avsim uses
there) against the grid router it uses with occluders (:class:`avsim.world.motion.Navigator`) forced onto the
same room, in the same run.

    .venv/bin/python bench/bench_router.py [--scene pedaware-lab] [--minutes 6] [--people 1,3] [--seeds 0,1,2]

Per router: CPU seconds to simulate the tracks (one core) and what the tracks are: walking speed, the centre's
closest approach to the keep-out disc, stops (pauses at a goal) per walking minute, and metres walked per stop. One walker is the main job's sessions (``concurrent = 1``); three at once is
the crowd suite. The tracks of both routers start from the same draws, so the differences are the router's.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse
import time

import numpy as np

from avsim.config import load_scene
from avsim.rng import stream
from avsim.world import draw_individual, motion


def tracks(cfg, people: int, minutes: float, seed: int, grid: bool):
    """(tracks, CPU seconds) with the tangent router, or with ``grid`` the Navigator on the same room."""
    walkers = [draw_individual(k, cfg.walkers, stream(seed, "person", k, "body")) for k in range(people)]
    original = motion.walker_obstacles
    if grid:  # an empty obstacle list that is still "true": the Navigator routes, with the keep-out only
        class _Forced(list):
            def __bool__(self) -> bool:
                return True
        motion.walker_obstacles = lambda c: _Forced()  # type: ignore[assignment]
    try:
        t0 = time.process_time()
        out = motion.simulate_tracks(cfg, walkers, minutes * 60, stream(seed, "session", 0, "walk"))
        return out, time.process_time() - t0
    finally:
        motion.walker_obstacles = original


def describe(trs, cfg) -> dict:
    r_keep = cfg.walkers.rig_keepout_radius_m
    speed, gap, moving_s, path = [], [], 0.0, 0.0
    for tr in trs:
        v = np.hypot(*np.diff(tr.xy_m, axis=0).T) / np.diff(tr.t_s)
        speed.append(v[tr.walking[1:]])
        gap.append(float(np.min(np.hypot(*tr.xy_m.T)) - r_keep))
        moving_s += float(np.sum(np.diff(tr.t_s)[tr.walking[1:]]))
        path += float(np.sum(np.hypot(*np.diff(tr.xy_m, axis=0).T)))
    stops = sum(int(np.sum(np.diff(tr.walking.astype(int)) == -1)) for tr in trs)
    return {"speed": float(np.mean(np.concatenate(speed))), "gap": min(gap),
            "stops_per_min": stops / (moving_s / 60), "m_per_stop": path / max(stops, 1)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scene", default="pedaware-lab")
    ap.add_argument("--minutes", type=float, default=6.0)
    ap.add_argument("--people", default="1,3")
    ap.add_argument("--seeds", default="0,1,2")
    a = ap.parse_args()
    cfg = load_scene(a.scene).draw(np.random.default_rng(0))
    print(f"{a.scene}, {a.minutes:g} min per run, seeds {a.seeds}; CPU s on one core")
    print("walkers | router  | CPU s | ratio | walking m/s | closest to keep-out m | stops/min walking | m per stop")
    for people in (int(p) for p in a.people.split(",")):
        rows = {}
        for grid in (False, True):
            runs = [tracks(cfg, people, a.minutes, int(s), grid) for s in a.seeds.split(",")]
            d = [describe(t, cfg) for t, _ in runs]
            rows[grid] = (sum(c for _, c in runs), {k: float(np.mean([x[k] for x in d])) for k in d[0]})
        base = rows[False][0]
        for grid, (cpu, d) in rows.items():
            print(f"{people:7d} | {'grid' if grid else 'tangent':7s} | {cpu:5.1f} | {cpu / base:5.2f} | "
                  f"{d['speed']:11.3f} | {d['gap']:21.3f} | {d['stops_per_min']:17.2f} | {d['m_per_stop']:.2f}")


if __name__ == "__main__":
    main()
