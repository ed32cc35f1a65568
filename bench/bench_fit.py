"""Wall time of `avsim fit` on one recording, in one process against several (``--workers``).

    python bench/bench_fit.py [--data DIR] [--workers 2] [--rounds 2] [--json OUT.json]

Without ``--data`` it first simulates a 6-minute session of one walker in the lab (the issue's case). Each
round runs the real command line twice, ``--workers 1`` and ``--workers N``, alternating (this machine's
speed drifts by up to 1.4x over a day), and checks that both wrote the same twin. Prints each run, the
medians and their ratio, and the CPU.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def fit(data: Path, out: Path, workers: int) -> float:
    cmd = [sys.executable, "-m", "avsim", "fit", str(data), "--out", str(out), "--name", "twin", "--quiet",
           "--overwrite", "--workers", str(workers)]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    return time.perf_counter() - t0


def cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", type=Path, default=None, help="a dataset to fit (default: simulate one)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--json", type=Path, default=None, help="also write the runs here")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        data = args.data
        if data is None:
            data = tmp / "rec"
            subprocess.run([sys.executable, "-m", "avsim", "generate", "--people", "1", "--minutes", "6", "--seed",
                            "3", "--out", str(data), "--quiet"], check=True)
        runs: dict[int, list[float]] = {1: [], args.workers: []}
        twins = {}
        for _ in range(args.rounds):
            for w in runs:
                runs[w].append(fit(data, tmp / f"twin{w}.toml", w))
                twins[w] = (tmp / f"twin{w}.toml").read_text()
        same = len(set(twins.values())) == 1
    med = {w: statistics.median(v) for w, v in runs.items()}
    print(f"avsim fit {data} on {cpu()} ({len(runs)} settings x {args.rounds} rounds, alternating):")
    for w, v in runs.items():
        print(f"  --workers {w}: " + ", ".join(f"{t:.1f} s" for t in v) + f"  (median {med[w]:.1f} s)")
    print(f"  one process / {args.workers}: x{med[1] / med[args.workers]:.2f}; the same twin: {same}")
    if args.json:
        args.json.write_text(json.dumps({"data": str(data), "cpu": cpu(), "runs_s": {str(w): v for w, v in runs.items()},
                                         "median_s": {str(w): m for w, m in med.items()}, "same_twin": same},
                                        indent=1))
    if not same:
        sys.exit("the twins differ")


if __name__ == "__main__":
    main()
