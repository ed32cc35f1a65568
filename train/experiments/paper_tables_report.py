"""The report of :mod:`avsim.train.experiments.paper_tables`: Tables I–III per evaluation set beside the
paper's own numbers, the paper's findings by the significance rule of :mod:`avsim.train.stats`, the issue's
goals, the sanity rows and the run times, as markdown from the experiment's ``results.json``."""

from __future__ import annotations

import json

import numpy as np

# The paper's numbers: (Dx m, Dy m, AP@0.3 %, AP@avg %).
PAPER_LIGHT = {"visualnet": (0.42, 0.55, 38.6, 37.1), "audionet": (0.58, 0.60, 29.0, 24.8),
               "spectrogramnet": (0.49, 0.64, 38.0, 33.5), "vssdl": (0.62, 0.68, 28.0, 24.8),
               "avpedaware": (0.40, 0.41, 49.8, 42.7)}
PAPER_DARK = {"visualnet": (1.63, 1.49, 0.0, 0.0), "audionet": (0.58, 0.60, 29.0, 24.8),
              "spectrogramnet": (0.83, 0.83, 15.1, 12.9), "vssdl": (0.84, 0.84, 3.4, 2.3),
              "avpedaware": (0.51, 0.48, 27.0, 27.7)}
# (attention, segmentation): (Dx, Dy, AP@avg %)
PAPER_ABLATION = {(False, False): (0.67, 0.74, 34.8), (False, True): (0.45, 0.46, 35.5),
                  (True, False): (0.41, 0.41, 41.6), (True, True): (0.40, 0.41, 42.7)}
NAMES = {"visualnet": "VisualNet", "audionet": "AudioNet", "spectrogramnet": "SpectrogramNet",
         "vssdl": "VSSDL", "avpedaware": "AV-PedAware"}

#: The issue's targets on simulated data: (row, condition, AP@avg at least / below).
GOALS = (("avpedaware", "light in view", ">=", 0.45), ("visualnet", "light in view", ">=", 0.35),
         ("visualnet", "dark in view", "<", 0.05), ("avpedaware", "dark in view", ">=", 0.25),
         ("audionet", "light out of view", ">=", 0.15))


def seeds_cell(s: dict) -> str:
    """An AP summary (:func:`avsim.train.stats.summarize`) in %: mean [interval] (each seed's)."""
    seeds = "/".join(f"{100 * v:.1f}" for v in s["seeds"])
    return f"{100 * s['mean']:.1f} [{100 * s['lo']:.1f}, {100 * s['hi']:.1f}] ({seeds})"


def diff_cell(c: dict) -> str:
    """An AP difference (:func:`avsim.train.stats.compare`) in points: diff [interval] → verdict."""
    return f"{100 * c['diff']:+.1f} [{100 * c['lo']:+.1f}, {100 * c['hi']:+.1f}] → {c['verdict']}"


def _cell(row: dict | None, key: str) -> str:
    """mean ± seeds' sd [interval] of one metric, or "–"."""
    if not row or key not in row or not np.isfinite(row[key]["mean"]):
        return "–"
    m = row[key]
    if key.startswith("AP"):
        return f"{100 * m['mean']:.1f} ± {100 * m['sd']:.1f} [{100 * m['lo']:.1f}, {100 * m['hi']:.1f}]"
    return f"{m['mean']:.2f} ± {m['sd']:.2f}"


def _table(rows: dict, rids, cond: str, paper: dict | None, names: dict) -> list[str]:
    head = "| run | N | Dx m | Dy m | AP@0.3 % | AP@avg % |" + (" paper Dx | Dy | AP@avg |" if paper else "")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for rid in rids:
        row = rows.get(rid, {}).get(cond)
        if row is None:
            continue
        cells = [names.get(rid, rid), str(row["AP@avg"]["n"]), _cell(row, "Dx"), _cell(row, "Dy"),
                 _cell(row, "AP@0.30"), _cell(row, "AP@avg")]
        if paper:
            p = paper.get(rid)
            cells += [f"{p[0]:.2f}", f"{p[1]:.2f}", f"{p[-1]:.1f}"] if p else ["", "", ""]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def report(res: dict) -> str:
    """Markdown: Tables I–III per evaluation set (mean ± seeds' sd [95 % interval]), the paper's findings
    by the significance rule, the issue's goals, both label boxes, the sanity rows and run times."""
    from .paper_tables import DARKER_AUG_MIN, EVAL_SETS

    s = res["setting"]
    lines = ["# AV-PedAware's tables on simulated data", "",
             f"Settings **{res['settings']}**: model {json.dumps(s['model'])}; training {json.dumps(s['train'])}; "
             f"seeds {res['seeds']}; GCC-PHAT channels for multi-mic models: {'yes' if res['gcc'] else 'no'}.",
             f"Training data `{res['data']}` (train split); held-out sessions `{res.get('heldout')}` (all samples)"
             + (f"; the same held-out sessions with a darker dark `{res['heldout_darker']}`"
                if res.get("heldout_darker") else "") + ".",
             "",
             "Cells: mean over seeds ± the seeds' standard deviation [95 % bootstrap interval over seeds and 10 s "
             "clusters of samples]. AP: precision–recall AP over predictions ranked by each model's score head "
             "(3D rotated-box IoU), AP@avg over IoU 0.20 … 0.50 step 0.05. Dx, Dy: mean absolute centre error "
             "(m), LIDAR frame. Label: the pedestrian box unless a table says tight.", ""]
    names = {**NAMES, "audionet": "AudioNet" + (" (+GCC)" if res["gcc"] else ""),
             "avpedaware": "AV-PedAware" + (" (+GCC)" if res["gcc"] else ""),
             "vssdl": "VSSDL" + (" (+GCC)" if res["gcc"] else ""),
             "audionet-logmel": "AudioNet, log-mel only (paper input)",
             "avpedaware-logmel": "AV-PedAware, log-mel only (paper input)",
             "avpedaware-tight": "AV-PedAware trained on the tight box",
             "avpedaware-darkaug": f"AV-PedAware trained with darkening to ×{DARKER_AUG_MIN:g}"}
    for set_name in EVAL_SETS:
        lines += _set_section(res, set_name, names)
    base = res.get("audio_baselines")
    if base:
        lines += ["## Sanity rows — no network (val blocks of the training sessions, light and dark)", "",
                  "| predictor | Dx in view | Dy in view | Dx all | Dy all |", "|---|---|---|---|---|"]
        for name, label in (("mean", "training-set mean"), ("ridge", "ridge on per-mic log-mel levels")):
            b = base[name]
            iv = b.get("in view") or {}
            lines.append(f"| {label} | {iv.get('Dx', float('nan')):.2f} | {iv.get('Dy', float('nan')):.2f} | "
                         f"{b['all']['Dx']:.2f} | {b['all']['Dy']:.2f} |")
        lines.append("")
    lines += ["## Run times", "", "| run | seeds | train s (mean) | samples/s (last epoch, mean) |", "|---|---|---|---|"]
    for rid, recs in res.get("runs", {}).items():
        sps = [r["samples_per_s"][-1] for r in recs if r.get("samples_per_s") and r["samples_per_s"][-1]]
        lines.append(f"| {rid} | {len(recs)} | {np.mean([r['train_s'] for r in recs]):.0f} | "
                     + (f"{np.mean(sps):.1f} |" if sps else "– |"))
    return "\n".join(lines) + "\n"


def _set_section(res: dict, set_name: str, names: dict) -> list[str]:
    """The markdown of one evaluation set: Tables I–III, the tight-box table, the findings and the goals."""
    main_ids = ["visualnet", "audionet", "spectrogramnet", "vssdl", "avpedaware", "audionet-logmel",
                "avpedaware-logmel", "avpedaware-tight", "avpedaware-darkaug"]
    rows = res.get("rows", {}).get(set_name, {}).get("pedestrian")
    if not rows:
        return []
    lines = [f"## {set_name}", ""]
    for title, cond, paper in (("Table I — light, in view", "light in view", PAPER_LIGHT),
                               ("Table II — dark, in view", "dark in view", PAPER_DARK),
                               ("Light, out of view", "light out of view", None),
                               ("All light samples", "light", None)):
        lines += [f"### {title} ({set_name})", ""] + _table(rows, main_ids, cond, paper, names) + [""]
    abl = {"avpedaware-noattn-noseg": (False, False), "avpedaware-noattn": (False, True),
           "avpedaware-noseg": (True, False), "avpedaware": (True, True)}
    lines += [f"### Table III — ablation, light in view ({set_name})", "",
              "| attention | segmentation | Dx m | Dy m | AP@avg % | paper Dx | Dy | AP@avg |", "|---|---|---|---|---|---|---|---|"]
    for rid, key in abl.items():
        row = rows.get(rid, {}).get("light in view")
        if row is None:
            continue
        p = PAPER_ABLATION[key]
        lines.append(f"| {'✓' if key[0] else '×'} | {'✓' if key[1] else '×'} | {_cell(row, 'Dx')} | "
                     f"{_cell(row, 'Dy')} | {_cell(row, 'AP@avg')} | {p[0]:.2f} | {p[1]:.2f} | {p[2]:.1f} |")
    tight = res.get("rows", {}).get(set_name, {}).get("tight")
    if tight:
        lines += ["", f"### The same models scored against the tight box ({set_name}), light in view", ""]
        lines += _table(tight, main_ids, "light in view", None, names)
    lines += ["", f"### The paper's findings ({set_name}; AP@avg, pedestrian box)", ""]
    for f in res.get("findings", {}).get(set_name, []):
        parts = "; ".join(f"{p['a']} − {p['b']} ({p['condition']}): {diff_cell(p)}" for p in f["parts"])
        lines.append(f"- {f['claim']}: **{f['verdict']}** — {parts}")
    lines += ["", f"### Goals ({set_name})", ""]
    for rid, cond, op, thr in GOALS:
        row = rows.get(rid, {}).get(cond)
        if row is None:
            lines.append(f"- {names.get(rid, rid)} {cond} AP@avg {op} {100 * thr:.0f} %: not run")
            continue
        m = row["AP@avg"]
        ok = m["mean"] >= thr if op == ">=" else m["mean"] < thr
        lines.append(f"- {names.get(rid, rid)} {cond} AP@avg {op} {100 * thr:.0f} %: "
                     f"{'met' if ok else 'missed'} ({_cell(row, 'AP@avg')})")
    lines.append("")
    return lines
