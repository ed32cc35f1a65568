"""Compare one arm of several ``value_of_sim`` experiments that share their target data (the same held-out
target sessions, so the comparison is paired over its samples), e.g. the fitted twin pretrained with three
different reverberations, each against the others and against a common arm.

    python -m avsim.train.experiments.compare_arms --arm "lab reverb=/exp/a:twin+target" \\
        --arm "hall T30=/exp/b:twin+target" --arm "randomized=/exp/a:rand+target" --out report.md

Each ``--arm`` is NAME=FOLDER:RUN (its ``evals/RUN-s<seed>.npz``, every seed found). Writes the markdown table
of each arm's AP@avg and centre errors by condition (mean over seeds, 95 % interval over seeds and 10 s
sample clusters, :mod:`avsim.train.stats`), then every pair's difference with its verdict, and the JSON
beside it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from avsim.io.files import write_json, write_text

from .. import scores as sc
from .. import stats

CONDITIONS = ("light", "light in view", "light out of view", "dark")
KEYS = ("AP@avg", "Dx", "Dy")


def parse_arm(text: str) -> tuple[str, Path, str]:
    name, sep, rest = text.partition("=")
    folder, sep2, run = rest.rpartition(":")
    if not (sep and sep2 and name and folder and run):
        raise SystemExit(f"--arm: {text!r} is not NAME=FOLDER:RUN")
    return name, Path(folder), run


def load_arm(folder: Path, run: str) -> list[dict]:
    files = sorted((folder / "evals").glob(f"{run}-s*.npz"), key=lambda p: int(p.stem.rsplit("-s", 1)[1]))
    if not files:
        raise SystemExit(f"--arm: no {folder / 'evals'}/{run}-s*.npz")
    return [sc.load(f) for f in files]


def compare_arms(arms: dict[str, list[dict]], label: str = "pedestrian") -> dict:
    """{"rows": {arm: {condition: {key: summary}}}, "pairs": [{a, b, condition, key, diff, lo, hi, verdict}]}."""
    rows: dict = {}
    pairs: list = []
    names = list(arms)
    for cond in CONDITIONS:
        grouped = {n: sc.condition(runs, label, cond) for n, runs in arms.items()}
        for n, (runs, sel, clusters) in grouped.items():
            rows.setdefault(n, {})[cond] = {k: stats.summarize(runs, sel, clusters, k) for k in KEYS}
        for i, a in enumerate(names):
            for b in names[i + 1:]:
                (ra, sel, clusters), (rb, _, _) = grouped[a], grouped[b]
                for k in KEYS:
                    c = stats.compare(ra, rb, sel, clusters, k)
                    pairs.append({"a": a, "b": b, "condition": cond, **c})
    return {"rows": rows, "pairs": pairs, "seeds": {n: len(r) for n, r in arms.items()}}


def report(res: dict, sources: dict) -> str:
    pct = lambda s: f"{100 * s['mean']:.1f}% [{100 * s['lo']:.1f}, {100 * s['hi']:.1f}]"
    lines = ["# Arms compared across value_of_sim experiments", "",
             "Held-out target, the same samples for every arm; mean over seeds with the 95 % interval over seeds "
             "and 10 s sample clusters (`avsim.train.stats`).", "",
             "| arm | source | seeds |", "|---|---|---|"]
    lines += [f"| {n} | `{sources[n]}` | {res['seeds'][n]} |" for n in res["rows"]]
    lines += ["", "| arm | " + " | ".join(CONDITIONS) + " |", "|---|" + "---|" * len(CONDITIONS)]
    for n, by in res["rows"].items():
        lines.append(f"| {n} | " + " | ".join(pct(by[c]["AP@avg"]) for c in CONDITIONS) + " |")
    lines += ["", "AP@avg. Differences (A − B; AP in points, Dx/Dy in m, lower is better):", "",
              "| A | B | condition | AP@avg | Dx | Dy |", "|---|---|---|---|---|---|"]
    by_pair: dict = {}
    for p in res["pairs"]:
        by_pair.setdefault((p["a"], p["b"], p["condition"]), {})[p["key"]] = p
    for (a, b, cond), ks in by_pair.items():
        cells = []
        for k in KEYS:
            p = ks[k]
            scale, unit = (100, "") if k.startswith("AP") else (1, " m")
            cells.append(f"{scale * p['diff']:+.2f}{unit} [{scale * p['lo']:+.2f}, {scale * p['hi']:+.2f}] "
                         f"{p['verdict']}")
        lines.append(f"| {a} | {b} | {cond} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--arm", action="append", required=True, help="NAME=FOLDER:RUN (two or more)")
    ap.add_argument("--out", required=True, help="report .md (the JSON is written beside it)")
    args = ap.parse_args(argv)
    parsed = [parse_arm(a) for a in args.arm]
    if len(parsed) < 2:
        raise SystemExit("--arm: give two or more")
    arms = {n: load_arm(f, r) for n, f, r in parsed}
    sizes = {n: len(r[0]["pedestrian|L|iou"]) for n, r in arms.items()}
    if len(set(sizes.values())) != 1:
        raise SystemExit(f"--arm: the arms were scored on different samples ({sizes})")
    res = compare_arms(arms)
    sources = {n: f"{f}:{r}" for n, f, r in parsed}
    out = Path(args.out)
    write_json(out.with_suffix(".json"), {"sources": sources, **res})
    write_text(out, report(res, sources))
    print(out.read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
