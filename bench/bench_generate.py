"""Real-time factor of `avsim generate` (wall time / simulated time) and which stage dominates.

    python bench/bench_generate.py [--minutes 6] [--people 2]

Runs the real command line in this process's interpreter: (1) every sensor at native rates with
--workers 2; (2) the same rendering only the frames and scans the samples need; (3) one session per
stage alone (walk labels only, +audio, +camera, +lidar) to show where the time goes.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

OFF = {"audio": "audio.enabled=false", "camera": "camera.enabled=false", "lidar": "lidar.enabled=false"}


def run(out: Path, people: int, minutes: float, workers: int, sets: list[str]) -> float:
    cmd = [sys.executable, "-m", "avsim", "generate", "--people", str(people), "--minutes", str(minutes),
           "--seed", "1", "--out", str(out), "--quiet", "--workers", str(workers)]
    for s in sets:
        cmd += ["--set", s]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=6.0)
    ap.add_argument("--people", type=int, default=2)
    args = ap.parse_args()
    sim = args.people * args.minutes * 60
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        native = run(tmp / "native", args.people, args.minutes, 2, [])
        samples = run(tmp / "samples", args.people, args.minutes, 2, ["samples.sensors=samples"])
        print(f"{args.people} sessions x {args.minutes} min, --workers 2, this machine:")
        print(f"  native rates (camera 20 fps 1280x720, LIDAR 10 Hz 64x1024, audio 48 kHz): "
              f"{native:.1f} s wall -> real-time factor {native / sim:.3f}")
        print(f"  sample frames/scans only:                                        "
              f"{samples:.1f} s wall -> real-time factor {samples / sim:.3f}")
        one = args.minutes * 60
        base = run(tmp / "walk", 1, args.minutes, 1, list(OFF.values()))
        stages = {"walk + labels + samples": base}
        for name in OFF:
            sets = [v for k, v in OFF.items() if k != name]
            stages[name] = run(tmp / name, 1, args.minutes, 1, sets) - base
        print(f"one {one:.0f} s session on one process, per stage (seconds, real-time factor):")
        for name, sec in sorted(stages.items(), key=lambda kv: -kv[1]):
            print(f"  {name:26s} {sec:7.1f} s   RTF {sec / one:.3f}")
        print(f"dominant stage: {max(stages, key=stages.get)}")


if __name__ == "__main__":
    main()
