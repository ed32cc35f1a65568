"""What limits a trained student's AP: each part of its predicted boxes replaced by the truth, one at a time.

    python -m avsim.train.experiments.error_budget --runs DIR --run avpedaware --seeds 0,1,2,3,4 \\
        --heldout DATA --out REPORT.md

DIR is a ``paper_tables`` output folder (``runs/RUN/seedS/last.pt``); every seed's trained weights predict the
held-out sessions once (all samples, the box the run was trained on). For each condition, AP@avg (IoU 0.20 …
0.50) is computed for the predictions as they are and with the true centre (x, y), height of the centre (z),
size (l, w, h), yaw, or all but the centre put in; also with every score equal (AP without the ranking head),
and each box value's mean error (bias) and mean absolute error. A part whose truth lifts AP most is what
limits it. For models with a visual branch also the mean in-view confidence D̂: the same in view as out of
view means the visual branch has stopped telling images apart. The JSON beside the report holds every number.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from avsim.config import ConfigError
from avsim.io.files import write_json, write_text
from avsim.samples import BOX_COLUMNS as VALUES

#: (name, box columns taken from the truth).
SWAPS = (("as predicted", ()), ("true x, y", (0, 1)), ("true z", (2,)), ("true l, w, h", (3, 4, 5)),
         ("true yaw", (6,)), ("true z, l, w, h, yaw", (2, 3, 4, 5, 6)))
CONDITIONS = ("light in view", "light out of view")


def budget(pred: np.ndarray, gt: np.ndarray, score: np.ndarray, d_prob: np.ndarray | None = None) -> dict:
    """AP@avg per swap, AP@avg with equal scores, per-value bias and mean absolute error (yaw wrapped) and,
    when ``d_prob`` is finite, the mean D̂."""
    from avsim.train.metrics import detection_metrics

    out: dict = {"n": len(gt), "AP@avg": {}}
    for name, cols in SWAPS:
        q = pred.copy()
        q[:, list(cols)] = gt[:, list(cols)]
        out["AP@avg"][name] = float(detection_metrics(q, gt, score)["AP@avg"])
    out["AP@avg"]["equal scores"] = float(detection_metrics(pred, gt, np.ones(len(gt)))["AP@avg"])
    err = pred - gt
    err[:, 6] = np.angle(np.exp(1j * err[:, 6]))
    out["bias"] = dict(zip(VALUES, err.mean(0).round(4).tolist()))
    out["mae"] = dict(zip(VALUES, np.abs(err).mean(0).round(4).tolist()))
    out["truth_mean"] = dict(zip(VALUES, gt.mean(0).round(4).tolist()))
    if d_prob is not None and len(d_prob) and np.isfinite(d_prob).all():
        out["d_mean"] = round(float(d_prob.mean()), 4)
    return out


def run(folder: Path, run_id: str, seeds: list[int], heldout: Path, weights: str = "live") -> dict:
    from avsim.train.evaluate import evaluate
    from avsim.train.scores import condition_mask

    res: dict = {"folder": str(folder), "run": run_id, "heldout": str(heldout), "weights": weights, "seeds": {}}
    for s in seeds:
        ck = folder / "runs" / run_id / f"seed{s}" / "last.pt"
        if not ck.is_file():
            raise ConfigError(f"{ck}: no checkpoint (train the run first)")
        ev = evaluate(ck, heldout, split=None, weights=weights, keep_predictions=True, device="cpu")
        p = ev["predictions"]["light"]
        res["label"] = ev["label"]
        res["seeds"][s] = {c: budget(p["pred"][m], p["gt"][m], p["score"][m], p["d_prob"][m])
                           for c in CONDITIONS if (m := condition_mask(c, p["light_sel"], p["in_fov"])).any()}
    return res


def report(res: dict) -> str:
    seeds = list(res["seeds"])
    lines = [f"# Error budget: {res['run']} ({res['folder']})", "",
             f"Held-out sessions `{res['heldout']}` (all samples), label: {res['label']}; weights: {res['weights']}; "
             f"seeds {seeds}. AP@avg in % (IoU 0.20 … 0.50): as predicted, and with one part of each predicted "
             "box replaced by the truth. Per seed, then the mean.", ""]
    for cond in CONDITIONS:
        rows = [res["seeds"][s][cond] for s in seeds if cond in res["seeds"][s]]
        if not rows:
            continue
        names = list(rows[0]["AP@avg"])
        lines += [f"## {cond} (n = {rows[0]['n']})", "", "| box | " + " | ".join(f"seed {s}" for s in seeds) +
                  " | mean |", "|---|" + "---|" * (len(seeds) + 1)]
        for name in names:
            v = [r["AP@avg"][name] * 100 for r in rows]
            lines.append(f"| {name} | " + " | ".join(f"{x:.1f}" for x in v) + f" | **{np.mean(v):.1f}** |")
        if all("d_mean" in r for r in rows):
            lines += ["", "Mean D̂ (in-view confidence): " + ", ".join(f"{r['d_mean']:.2f}" for r in rows) +
                      f" (mean **{np.mean([r['d_mean'] for r in rows]):.2f}**)."]
        lines += ["", "| value | truth mean | bias (mean error) | mean absolute error |", "|---|---|---|---|"]
        for k in VALUES:
            b = np.mean([r["bias"][k] for r in rows])
            a = np.mean([r["mae"][k] for r in rows])
            unit = "rad" if k == "yaw" else "m"
            lines.append(f"| {k} | {rows[0]['truth_mean'][k]:+.3f} {unit} | {b:+.3f} {unit} | {a:.3f} {unit} |")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", required=True, help="a paper_tables output folder")
    ap.add_argument("--run", default="avpedaware", help="the run id in it")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--heldout", required=True, help="held-out dataset, scored on all its samples")
    ap.add_argument("--weights", choices=("auto", "live", "ema"), default="live")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--out", required=True, help="report .md (the JSON is written beside it)")
    ap.add_argument("--notes", default=None, help="a markdown file appended to the report (the reading of it)")
    args = ap.parse_args(argv)
    try:
        import torch

        if args.threads:
            torch.set_num_threads(args.threads)
        res = run(Path(args.runs), args.run, [int(s) for s in args.seeds.split(",")], Path(args.heldout), args.weights)
    except ConfigError as exc:
        print(f"error_budget: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    write_json(out.with_suffix(".json"), res)
    text = report(res)
    if args.notes:
        text += "\n" + Path(args.notes).read_text()
    write_text(out, text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
