"""Does the student learn more from more walkers (or any other change)? Paper-tables runs trained on other
data, or scored another way, compared with a baseline run on the same held-out sessions (paired: the same
samples and clusters drawn for both); ``--title`` names the comparison.

    python -m avsim.train.experiments.walker_diversity --baseline "12 walkers x 3 min=DIR" \\
        --variant "36 walkers x 1 min=DIR2" [--variant ...] --runs avpedaware,visualnet --out REPORT.md

Each DIR is a ``paper_tables`` output folder (``runs/RUN/seedS/eval.npz``); the same training seeds are
used for every folder. For each run, condition and held-out set the report gives every folder's AP@avg
(mean over seeds [95 % bootstrap interval over seeds and 10 s clusters]) and each variant's difference
from the baseline with its interval: "holds" (better), "contradicted" (worse) or "not shown" by
:func:`avsim.train.stats.verdict`. The JSON beside the report holds every number.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from avsim.config import ConfigError
from avsim.dataset import MANIFEST
from avsim.io.files import write_json, write_text

from .paper_tables import _load_arrays, _scored
from .paper_tables_report import diff_cell, seeds_cell

#: (held-out set, its conditions): the darker-dark set differs from the held-out one only in its dark samples.
SETS = (("held-out", ("light in view", "dark in view", "light out of view")),
        ("held-out, darker dark", ("dark in view",)))


def _named(text: str) -> tuple[str, Path]:
    name, sep, path = text.rpartition("=")
    if not sep or not name or not Path(path).is_dir():
        raise ConfigError(f"{text!r}: expected NAME=DIR with DIR a paper_tables output folder")
    return name, Path(path)


def _data_command(folder: Path) -> str | None:
    """The training data's ``avsim generate`` command, from the folder's results.json."""
    try:
        data = json.loads((folder / "results.json").read_text())["data"]
        return json.loads((Path(data) / MANIFEST).read_text())["command"]
    except (OSError, KeyError, ValueError, TypeError):
        return None


def analyse(baseline: tuple[str, Path], variants: list[tuple[str, Path]], runs: list[str], seeds, *,
            label: str = "pedestrian", n_boot: int = 1000) -> dict:
    from avsim.train.stats import compare, summarize

    folders = [baseline, *variants]
    out: dict = {"label": label, "seeds": list(seeds), "folders": [
        {"name": n, "dir": str(d), "data_command": _data_command(d)} for n, d in folders], "rows": []}
    for run in runs:
        found = {n: _load_arrays(d, run, seeds) for n, d in folders}
        arrays = {n: a for n, a in found.items() if a and len(a) == len(seeds)}
        missing = [n for n in found if n not in arrays]
        if missing:
            raise ConfigError(f"run {run!r}: no eval.npz for every seed {list(seeds)} in {', '.join(missing)}")
        for set_name, conditions in SETS:
            if not all(any(k.startswith(f"{set_name}|") for k in a[0]) for a in arrays.values()):
                continue
            for cond in conditions:
                row: dict = {"run": run, "set": set_name, "condition": cond, "folders": {}, "vs_baseline": {}}
                base = _scored(arrays[baseline[0]], set_name, label, cond)
                for name, _ in folders:
                    rs, sel, cl = _scored(arrays[name], set_name, label, cond)
                    row["folders"][name] = summarize(rs, sel, cl, "AP@avg", n_boot=n_boot)
                    if name != baseline[0]:
                        row["vs_baseline"][name] = compare(rs, base[0], sel, cl, "AP@avg", n_boot=n_boot)
                out["rows"].append(row)
    return out


TITLE = "Walker diversity: the student trained on other data, scored on the same held-out walkers"


def report(res: dict, notes: str = "", title: str = TITLE) -> str:
    names = [f["name"] for f in res["folders"]]
    base = names[0]
    lines = [f"# {title}", "",
             f"Label: {res['label']}; seeds {res['seeds']}; AP@avg in %, mean over seeds [95 % bootstrap "
             "interval over seeds and 10 s sample clusters]. Differences are paired (the same held-out samples "
             "and clusters drawn for both folders); a difference holds only when its interval excludes zero.", ""]
    for f in res["folders"]:
        lines.append(f"- **{f['name']}**: `{f['dir']}`" + (f"; data: `{f['data_command']}`" if f["data_command"]
                                                            else ""))
    lines += ["", "| run | set | condition | " + " | ".join(names) + " | " +
              " | ".join(f"{n} − {base}" for n in names[1:]) + " |",
              "|" + "---|" * (3 + 2 * len(names) - 1)]
    for r in res["rows"]:
        cells = [seeds_cell(r["folders"][n]) for n in names] + [diff_cell(r["vs_baseline"][n]) for n in names[1:]]
        lines.append(f"| {r['run']} | {r['set']} | {r['condition']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n" + (f"\n{notes.strip()}\n" if notes.strip() else "")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--baseline", required=True, help="NAME=DIR: the paper_tables folder compared against")
    ap.add_argument("--variant", action="append", required=True, help="NAME=DIR (repeatable)")
    ap.add_argument("--runs", default="avpedaware,visualnet", help="comma-separated run ids")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--bootstrap", type=int, default=1000)
    ap.add_argument("--out", required=True, help="report .md (the JSON is written beside it)")
    ap.add_argument("--notes", default=None, help="a markdown file appended to the report (the reading of it)")
    ap.add_argument("--title", default=TITLE, help="the report's heading (the comparison it makes)")
    args = ap.parse_args(argv)
    try:
        seeds = tuple(int(s) for s in args.seeds.split(","))
        res = analyse(_named(args.baseline), [_named(v) for v in args.variant],
                      [r.strip() for r in args.runs.split(",") if r.strip()], seeds, n_boot=args.bootstrap)
    except (ConfigError, ValueError) as exc:
        print(f"walker_diversity: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    write_json(out.with_suffix(".json"), res)
    write_text(out, report(res, Path(args.notes).read_text() if args.notes else "", args.title))
    print(f"wrote {out} and {out.with_suffix('.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
