"""Cold time of the README's TDOA unit-test recipe (avsim.testing, in memory) against the files route it
replaces (``avsim generate`` a 5 s session, then read audio.wav, footsteps.csv and meta.json), each in a
fresh interpreter as a new user runs them, median of ``--repeat`` runs, in the same process.

    python bench/bench_testing.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import platform
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FILES_ROUTE = """
import csv, json, sys
import numpy as np, soundfile as sf
from avsim.features import gcc_phat_tdoa
d = sys.argv[1] + "/session_000"
x, fs = sf.read(d + "/audio.wav", always_2d=True)
rows = [r for r in csv.DictReader(open(d + "/footsteps.csv")) if r["kind"] == "heel"]
mics = np.array(json.load(open(d + "/meta.json"))["mics"]["positions_m"])
arr = np.array([[float(r[f"t_arrival_mic{m}"]) for m in range(4)] for r in rows])
truth = np.stack([arr[:, i] - arr[:, j] for i, j in [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]], 1)
est = gcc_phat_tdoa(x.T, fs, mics, onsets_s=arr.min(1), band_hz=(200, 8000), window_s=(0.001, 0.03))
assert np.mean(np.abs(est - truth) * fs <= 1.0) >= 0.9
"""


def recipe() -> str:
    """The test of README.md's 'Unit-testing your TDOA estimator' section, as written."""
    text = (ROOT / "README.md").read_text()
    section = text[text.index("## Unit-testing your TDOA estimator"):]
    return re.search(r"```python\n(.*?)```", section, re.DOTALL).group(1)


def cpu_name() -> str:
    info = Path("/proc/cpuinfo")
    names = re.findall(r"model name\s*:\s*(.*)", info.read_text()) if info.exists() else []
    return names[0] if names else platform.processor() or platform.machine()


def timed(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        test = Path(tmp) / "test_my_tdoa.py"
        test.write_text(recipe())
        script = Path(tmp) / "files_route.py"
        script.write_text(FILES_ROUTE)
        mem, files = [], []
        for k in range(args.repeat):
            mem.append(timed([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(test)]))
            out = Path(tmp) / f"ds{k}"
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "avsim", "generate", "--people", "1", "--minutes", str(5 / 60),
                            "--seed", "3", "--out", str(out), "--quiet", "--set", "camera.enabled=false",
                            "--set", "lidar.enabled=false", "--set", "audio.snr_db=20"], check=True,
                           capture_output=True)
            subprocess.run([sys.executable, str(script), str(out)], check=True)
            files.append(time.perf_counter() - t0)
    m, f = statistics.median(mem), statistics.median(files)
    print(f"CPU: {cpu_name()}, {args.repeat} runs each, cold interpreters")
    print(f"README recipe (pytest, in memory):     {m:6.2f} s")
    print(f"files route (generate + read + check): {f:6.2f} s")
    print(f"ratio files / in memory:               {f / m:6.2f}x")


if __name__ == "__main__":
    main()
