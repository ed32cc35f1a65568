"""How dark must a room be before the camera is blind? The same held-out sessions rendered at several
darknesses, each a held-out set of a ``paper_tables`` folder, and the runs compared at each of them.

    python -m avsim.train.experiments.darkness --level "1 lux=DIR:held-out" \\
        --level "0.01 lux=DIR2:held-out, darker dark" --runs avpedaware,audionet,visualnet --out REPORT.md

For every level, each run's AP@avg in one condition (default the dark samples in view; mean over seeds
[95 % bootstrap interval over seeds and 10 s clusters]) and every pair of runs' difference, paired (the
same samples and clusters drawn for both): "holds" (the first better), "contradicted" or "not shown" by
:func:`avsim.train.stats.verdict`. The same training seeds are used for every run. The JSON beside the
report holds every number.
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

from avsim.config import ConfigError
from avsim.io.files import write_json, write_text

from .paper_tables import _load_arrays, _scored
from .paper_tables_report import diff_cell, seeds_cell


def parse_level(text: str) -> tuple[str, Path, str]:
    """``NAME=DIR:SET`` → (name, folder, held-out set)."""
    name, sep, rest = text.partition("=")
    folder, sep2, set_name = rest.partition(":")
    if not (sep and sep2 and name and set_name) or not Path(folder).is_dir():
        raise ConfigError(f"--level {text!r}: expected NAME=DIR:SET with DIR a paper_tables output folder and SET "
                          "one of its held-out sets (e.g. 'held-out, darker dark')")
    return name, Path(folder), set_name


def analyse(levels: list[tuple[str, Path, str]], runs: list[str], seeds, *, condition: str = "dark in view",
            label: str = "pedestrian", n_boot: int = 1000) -> dict:
    from avsim.train.stats import compare, summarize

    out: dict = {"condition": condition, "label": label, "seeds": list(seeds), "runs": runs, "levels": []}
    for name, folder, set_name in levels:
        arrays = {}
        for run in runs:
            a = _load_arrays(folder, run, seeds)
            if not a or len(a) != len(seeds):
                raise ConfigError(f"{folder}: run {run!r} has no eval.npz for every seed {list(seeds)}")
            if not any(k.startswith(f"{set_name}|") for k in a[0]):
                raise ConfigError(f"{folder}: run {run!r} was not scored on the set {set_name!r}")
            arrays[run] = _scored(a, set_name, label, condition)
        level: dict = {"name": name, "dir": str(folder), "set": set_name, "runs": {}, "pairs": {}}
        for run, (rs, sel, cl) in arrays.items():
            level["runs"][run] = summarize(rs, sel, cl, "AP@avg", n_boot=n_boot)
        for first, second in itertools.combinations(runs, 2):
            ra, sel, cl = arrays[first]
            level["pairs"][f"{first} − {second}"] = compare(ra, arrays[second][0], sel, cl, "AP@avg", n_boot=n_boot)
        out["levels"].append(level)
    return out


def report(res: dict, notes: str = "") -> str:
    runs, pairs = res["runs"], [f"{a} − {b}" for a, b in itertools.combinations(res["runs"], 2)]
    lines = ["# How dark before the camera is blind", "",
             f"Condition: {res['condition']}; label: {res['label']}; seeds {res['seeds']}. AP@avg in %, mean over "
             "seeds [95 % bootstrap interval over seeds and 10 s sample clusters] (per seed); differences paired, "
             "and one holds only when its interval excludes zero.", ""]
    for lv in res["levels"]:
        lines.append(f"- **{lv['name']}**: `{lv['dir']}`, set \"{lv['set']}\" (n = {lv['runs'][runs[0]]['n']})")
    lines += ["", "| level | " + " | ".join(runs) + " | " + " | ".join(pairs) + " |",
              "|" + "---|" * (1 + len(runs) + len(pairs))]
    for lv in res["levels"]:
        cells = [seeds_cell(lv["runs"][run]) for run in runs] + [diff_cell(lv["pairs"][p]) for p in pairs]
        lines.append(f"| {lv['name']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n" + (f"\n{notes.strip()}\n" if notes.strip() else "")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--level", action="append", required=True, metavar="NAME=DIR:SET",
                    help="a darkness: its name, the paper_tables folder and the held-out set scored at it (repeatable)")
    ap.add_argument("--runs", default="avpedaware,audionet,visualnet", help="comma-separated run ids")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--condition", default="dark in view",
                    help="the samples compared (a condition of avsim.train.scores, default: dark in view)")
    ap.add_argument("--bootstrap", type=int, default=1000)
    ap.add_argument("--out", required=True, help="report .md (the JSON is written beside it)")
    ap.add_argument("--notes", default=None, help="a markdown file appended to the report (the reading of it)")
    args = ap.parse_args(argv)
    try:
        from avsim.train.scores import CONDITIONS

        if args.condition not in CONDITIONS:
            raise ConfigError(f"--condition: {args.condition!r} is not one of {', '.join(CONDITIONS)}")
        runs = [r.strip() for r in args.runs.split(",") if r.strip()]
        if not runs:
            raise ConfigError("--runs: name at least one run id")
        res = analyse([parse_level(t) for t in args.level], runs, tuple(int(s) for s in args.seeds.split(",")),
                      condition=args.condition, n_boot=args.bootstrap)
    except (ConfigError, ValueError) as exc:
        print(f"darkness: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    write_json(out.with_suffix(".json"), res)
    write_text(out, report(res, Path(args.notes).read_text() if args.notes else ""))
    print(f"wrote {out} and {out.with_suffix('.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
