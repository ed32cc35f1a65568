"""Stress-suite tables: one checkpoint evaluated on a short dataset of each stress preset and the lab.

    python -m avsim.train.experiments.stress_suites --checkpoint CK --out DIR \
        [--suites stress-dark,stress-noisy,...] [--sessions 2x1]

For each suite (a scene preset, or a .toml path) the script generates ``--sessions`` (sessions x
minutes, through ``avsim generate`` with only the frames the samples use and no LIDAR — the student does
not read it), evaluates the checkpoint on all its kept samples with ``avsim eval --split all --json``
and writes ``DIR/report.md``: a summary row per suite and a table per suite (AP@0.3, mean AP, Dx, Dy in
light / dark, in / out of view). ``pedaware-lab`` is always evaluated as the baseline. A suite that is
not a known preset is an error before anything runs (never skipped). ``stress-crowd`` runs with
``--concurrent 3`` (its description: the number of walkers at once is a request of the run);
``--concurrent SUITE=N`` sets it for any suite. Datasets and evaluations already in DIR are reused.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from avsim.config import ConfigError
from avsim.io.files import write_json, write_text

from .value_of_sim import SETTINGS, check_scenes, evaluate, fmt, generate, parse_sessions

BASELINE = "pedaware-lab"
SUITES = ("stress-dark", "stress-noisy", "stress-crowd", "stress-out-of-view", "stress-occluded",
          "stress-mic-fault")
CONCURRENT = {"stress-crowd": 3}
CONDITIONS = ("light", "light in view", "light out of view", "dark", "dark in view", "dark out of view")
METRICS = (("AP@0.3", "AP@0.3"), ("AP@avg", "mean AP"), ("Dx", "Dx m"), ("Dy", "Dy m"))


def parse_suites(text: str) -> list[str]:
    """Comma-separated suite names, the baseline first and no duplicates."""
    names = [s.strip() for s in str(text).split(",") if s.strip()]
    if not names:
        raise ConfigError("--suites: at least one suite is needed")
    out = [BASELINE]
    for n in names:
        if n not in out:
            out.append(n)
    return out


def parse_concurrent(items: list[str]) -> dict[str, int]:
    out = dict(CONCURRENT)
    for text in items:
        name, sep, n = text.partition("=")
        try:
            k = int(n)
        except ValueError:
            k = 0
        if not sep or not name or k < 1:
            raise ConfigError(f"--concurrent: {text!r} is not SUITE=N with N >= 1 (e.g. stress-crowd=3)")
        out[name] = k
    return out


def main_condition(conds: dict) -> str:
    """The condition that stands for a whole suite: its light samples, or its dark sessions when the
    suite has only dark ones (then 'dark' holds real dark sessions, not synthetic darkening)."""
    light = conds.get("light") or {}
    return "light" if (light.get("n") or 0) > 0 else "dark"


def run(checkpoint: Path, out: Path, suites: list[str], *, sessions: str = "2x1", seed: int = 7,
        concurrent: dict[str, int] | None = None, workers: int = 1, gen_settings: str = "cpu",
        log=print) -> dict:
    """Generate and evaluate every suite; write ``out/results.json`` and ``out/report.md``."""
    checkpoint = Path(checkpoint).resolve()
    if not checkpoint.is_file():
        raise ConfigError(f"--checkpoint: {checkpoint} is not a file")
    check_scenes(suites)  # every suite exists before anything runs
    n, minutes = parse_sessions(sessions, "--sessions")
    concurrent = dict(CONCURRENT if concurrent is None else concurrent)
    sets = SETTINGS[gen_settings]["gen"] + ["lidar.enabled=false"]
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    res: dict = {"checkpoint": str(checkpoint), "sessions": [n, minutes], "seed": seed, "gen_sets": sets,
                 "suites": {}}
    t0 = time.perf_counter()
    for suite in suites:
        k = int(concurrent.get(suite, 1))
        tag = Path(suite).stem if suite.endswith(".toml") else suite
        data = generate(out / "data" / tag, suite, (n * k, minutes), seed, sets, concurrent=k, workers=workers,
                        log=log)
        ev = evaluate(checkpoint, data, out / "evals" / f"{tag}.json", log=log)
        res["suites"][tag] = {"scene": suite, "concurrent": k, "conditions": ev["conditions"],
                              "dark_source": ev.get("dark_source")}
        write_json(out / "results.json", res)
    res["wall_s"] = time.perf_counter() - t0
    write_json(out / "results.json", res)
    write_text(out / "report.md", report(res))
    return res


def report(res: dict) -> str:
    """Markdown: a summary row per suite, then one table per suite (condition rows)."""
    n, minutes = res["sessions"]
    L = ["# Stress suites", "",
         f"Checkpoint `{res['checkpoint']}`, evaluated on {n} session(s) × {minutes:g} min of each suite "
         f"(data seed {res['seed']}; `--set {' --set '.join(res['gen_sets'])}`), all kept samples "
         "(`avsim eval --split all`), exact labels.", "",
         "| suite | walkers at once | condition | n | " + " | ".join(h for _, h in METRICS) + " |",
         "|---|---|---|---|" + "---|" * len(METRICS)]
    for tag, s in res["suites"].items():
        c = main_condition(s["conditions"])
        m = s["conditions"].get(c, {})
        L.append(f"| {tag} | {s['concurrent']} | {c} | {m.get('n', 0)} | "
                 + " | ".join(fmt(m.get(k), k) for k, _ in METRICS) + " |")
    base = res["suites"].get(BASELINE)
    L += ["", "Condition: the suite's light samples, or its dark sessions where it has only dark ones.", ""]
    for tag, s in res["suites"].items():
        L += [f"## {tag}" + (" (baseline)" if s is base else ""), "",
              f"Scene `{s['scene']}`" + (f", `--concurrent {s['concurrent']}`" if s["concurrent"] > 1 else "")
              + f"; dark: {s.get('dark_source') or '–'}.", "",
              "| condition | n | " + " | ".join(h for _, h in METRICS) + " |", "|---|---|" + "---|" * len(METRICS)]
        for cond in CONDITIONS:
            m = s["conditions"].get(cond)
            if not m or not m.get("n"):
                continue
            L.append(f"| {cond} | {m['n']} | " + " | ".join(fmt(m.get(k), k) for k, _ in METRICS) + " |")
        L.append("")
    L += ["AP: precision–recall AP over predictions ranked by the score head, 3D rotated-box IoU; mean AP over "
          "IoU 0.20 … 0.50 step 0.05; Dx, Dy: mean absolute centre error (m), LIDAR frame. With several walkers "
          "at once each walker of a sample is a ground truth and the student predicts one box per sample."]
    if res.get("wall_s"):
        L += ["", f"Wall time {res['wall_s'] / 60:.1f} min (generation and evaluation)."]
    return "\n".join(L) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", required=True, help="a student checkpoint (last.pt), e.g. trained on pedaware-lab")
    ap.add_argument("--out", required=True, help="folder for the suites' datasets, evaluations and report.md")
    ap.add_argument("--suites", default=",".join(SUITES),
                    help=f"comma-separated presets or .toml paths (default {','.join(SUITES)}); "
                         f"{BASELINE} is always added as the baseline")
    ap.add_argument("--sessions", default="2x1", help="sessions x minutes per suite (default 2x1)")
    ap.add_argument("--concurrent", action="append", default=[], metavar="SUITE=N",
                    help="walkers at once for a suite (default stress-crowd=3)")
    ap.add_argument("--seed", type=int, default=7, help="data seed of every suite (default 7)")
    ap.add_argument("--workers", type=int, default=1, help="avsim generate --workers")
    ap.add_argument("--gen-settings", default="cpu", choices=sorted(SETTINGS),
                    help="generation settings of value_of_sim (camera size, frames the samples use)")
    ap.add_argument("--report", default=None, help="also copy report.md here")
    args = ap.parse_args(argv)
    try:
        res = run(Path(args.checkpoint), Path(args.out), parse_suites(args.suites), sessions=args.sessions,
                  seed=args.seed, concurrent=parse_concurrent(args.concurrent), workers=args.workers,
                  gen_settings=args.gen_settings)
    except ConfigError as exc:
        print(f"stress_suites: error: {exc}", file=sys.stderr)
        return 2
    if args.report:
        write_text(Path(args.report), report(res))
    print(f"wrote {Path(args.out) / 'report.md'} ({len(res['suites'])} suites)")
    return 0


__all__ = ["main", "parse_suites", "report", "run"]

if __name__ == "__main__":
    sys.exit(main())
