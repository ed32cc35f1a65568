"""The value-of-simulation report: curves, comparisons and verdicts from the evaluations of
:mod:`avsim.train.experiments.value_of_sim` (its ``results.json`` and per-sample scores), and the markdown.

Verdicts follow :mod:`avsim.train.stats`: a difference "holds" only when its interval excludes zero.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

# Rows of the report: run id -> (label, what it is)
RUNS = {"target": ("(a) target alone", "target sessions, teacher labels"),
        "lab": ("(b) pedaware-lab sim alone", "simulated lab, exact labels"),
        "rand+target": ("(c) randomized sim → fine-tune on target", "pretrained on `rand`, then (a)'s data and epochs"),
        "rand": ("ref: randomized sim alone", "the pretrained model of (c), not fine-tuned"),
        "target-exact": ("ref: target alone, exact labels", "as (a) with the simulator's labels (oracle)"),
        "twin+target": ("(d) fitted twin sim → fine-tune on target", "pretrained on `twin`, then (a)'s data and epochs"),
        "lab+target": ("(e) pedaware-lab sim → fine-tune on target", "the model of (b), then (a)'s data and epochs"),
        "twin": ("ref: fitted twin sim alone", "the pretrained model of (d), not fine-tuned")}
CONDITIONS = (("light", "all (light)"), ("light in view", "in view"), ("light out of view", "out of view"),
              ("dark", "dark"))


def _load_runs(evals_dir: Path, rid: str, seeds, cond: str, label: str = "pedestrian"):
    from avsim.train import scores

    return scores.condition([scores.load(evals_dir / f"{rid}-s{s}.npz") for s in seeds], label, cond)


def curve_results(evals_dir: Path, ids: dict[float, dict[str, str]], seeds, cond: str = "light",
                  n_boot: int = 1000) -> dict:
    """Per point (minutes → {arm: run id}): AP@avg, Dx, Dy of each arm over seeds with intervals, and
    (c) − (a); the headline: the fewest target minutes with which (c) reaches (a)'s AP at the most minutes,
    with the interval of that difference."""
    from avsim.train.stats import compare, summarize

    points = {}
    for m, arms in ids.items():
        row = {}
        for arm, rid in arms.items():
            runs, sel, cl = _load_runs(evals_dir, rid, seeds, cond)
            row[arm] = {k: summarize(runs, sel, cl, k, n_boot=n_boot) for k in ("AP@avg", "Dx", "Dy")}
        row["difference"] = compare_runs(evals_dir, arms["rand+target"], arms["target"], seeds, cond=cond,
                                         n_boot=n_boot)["AP@avg"]
        points[f"{m:g}"] = row
    top = max(ids)
    ref = points[f"{top:g}"]["target"]["AP@avg"]["mean"]
    reach = None if not ref > 0 else next(
        (m for m in ids if points[f"{m:g}"]["rand+target"]["AP@avg"]["mean"] >= ref), None)
    head = {"reference_minutes": top, "reference_ap": ref, "minutes": reach}
    if reach is not None:
        ra, sa, ca = _load_runs(evals_dir, ids[reach]["rand+target"], seeds, cond)
        rb = _load_runs(evals_dir, ids[top]["target"], seeds, cond)[0]
        head["difference"] = compare(ra, rb, sa, ca, "AP@avg", n_boot=n_boot)
        head["saving"] = top / reach
    return {"condition": cond, "points": points, "headline": head}


def curve_headline(curve: dict) -> str:
    """The data-saving sentence of the report."""
    h = curve["headline"]
    ref = f"the target-only model's {h['reference_minutes']:g}-minute AP@avg ({100 * h['reference_ap']:.1f} %)"
    if not h["reference_ap"] > 0:
        return f"No headline: {ref} is zero, so there is nothing to reach."
    if h["minutes"] is None:
        return f"Pretraining on randomized simulation does not reach {ref} at any measured amount of target data."
    d = h["difference"]
    return (f"Pretraining on randomized simulation reaches {ref} with {h['minutes']:g} minutes of target data "
            f"(a {h['saving']:g}× saving; (c) at {h['minutes']:g} min − (a) at {h['reference_minutes']:g} min = "
            f"{100 * d['diff']:+.1f} points [{100 * d['lo']:+.1f}, {100 * d['hi']:+.1f}], by means over seeds).")


def plot_curve(curve: dict, path: Path) -> None:
    """AP@avg against target minutes (log scale), with and without pretraining, 95 % intervals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mins = [float(m) for m in curve["points"]]
    fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
    for arm, label in (("target", "(a) target alone"), ("rand+target", "(c) randomized sim → target")):
        m = [curve["points"][f"{x:g}"][arm]["AP@avg"] for x in mins]
        mean = np.array([v["mean"] for v in m]) * 100
        err = np.array([[v["mean"] - v["lo"], v["hi"] - v["mean"]] for v in m]).T * 100
        ax.errorbar(mins, mean, yerr=err, marker="o", capsize=3, label=label)
    ax.set_xscale("log", base=2)
    ax.set_xticks(mins, [f"{x:g}" for x in mins])
    ax.set_xlabel("target training data (minutes, teacher labels)")
    ax.set_ylabel(f"AP@avg % ({curve['condition']}, held-out target)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def compare_runs(evals_dir: Path, a: str, b: str, seeds, cond: str = "light", label: str = "pedestrian",
                 n_boot: int = 1000) -> dict:
    """{key: :func:`avsim.train.stats.compare` of run ``a`` against run ``b``} on the held-out target
    (their seeds' per-sample scores, paired samples), for AP@avg, AP@0.30, Dx and Dy."""
    from avsim.train.stats import compare

    ga, sel, cl = _load_runs(evals_dir, a, seeds, cond, label)
    gb = _load_runs(evals_dir, b, seeds, cond, label)[0]
    return {k: compare(ga, gb, sel, cl, k, n_boot=n_boot) for k in ("AP@avg", "AP@0.30", "Dx", "Dy")}


def dataset_summary(path: Path) -> dict:
    """Sessions, minutes, kept samples per split and the in-view share of a dataset."""
    from avsim import open as open_dataset

    ds = open_dataset(path)
    allk = ds.samples(kept_only=True)
    out = {"path": str(path), "sessions": len(ds.sessions),
           "minutes": round(sum(s.duration_s for s in ds.sessions) / 60, 2),
           "kept_train": int(np.sum(allk.get("split", np.array([])) == "train")),
           "kept_val": int(np.sum(allk.get("split", np.array([])) == "val")),
           "in_view": float(np.mean(allk["in_fov"])) if len(allk.get("in_fov", [])) else None}
    rt = [s.meta.get("room", {}).get("rt60_s") for s in ds.sessions]
    rt = [r for r in rt if isinstance(r, (int, float))]
    if rt:
        out["rt60_s"] = [round(min(rt), 2), round(max(rt), 2)]
    return out


# --- the report -------------------------------------------------------------------------------------

def mean_metric(per_seed: dict, cond: str, key: str) -> tuple[float | None, float | None]:
    """(mean, spread = max - min) of one metric over seeds; None where absent."""
    vals = [r.get(cond, {}).get(key) for r in per_seed.values()]
    vals = [v for v in vals if v is not None and np.isfinite(v)]
    if not vals:
        return None, None
    return float(np.mean(vals)), float(np.max(vals) - np.min(vals))


def fmt(v: float | None, key: str, spread: float | None = None) -> str:
    if v is None:
        return "–"
    pct = key.startswith(("AP", "rate", "D_acc"))
    text = f"{100 * v:.1f}%" if pct else f"{v:.2f}"
    if spread:  # shown with several seeds
        text += f" ±{100 * spread / 2:.1f}" if pct else f" ±{spread / 2:.2f}"
    return text


def verdict(res: dict, cond: str = "light", key: str = "AP@avg") -> str:
    """Plain sentences by the significance rule (:func:`avsim.train.stats.verdict`): does (c) beat (a) on
    the held-out target? "not shown" unless the 95 % interval of the difference excludes zero."""
    runs = res["runs"]
    if "rand+target" not in runs or "target" not in runs:
        return "Not run: (a) and (c) are both needed for a verdict."
    comp = res.get("comparison")
    if not comp or key not in comp:
        return "No verdict: these results carry no per-sample scores (written before intervals were kept)."
    pct = key.startswith("AP")
    scale = 100 if pct else 1

    def diff(k):
        c, (sc, unit) = comp[k], (100, " points") if k.startswith("AP") else (1, " m")
        return f"{sc * c['diff']:+.2f}{unit} [{sc * c['lo']:+.2f}, {sc * c['hi']:+.2f}]"

    c, a = mean_metric(runs["rand+target"], cond, key)[0], mean_metric(runs["target"], cond, key)[0]
    head = {"holds": "Pretraining on randomised simulation helped",
            "contradicted": "Pretraining on randomised simulation hurt",
            "not shown": "A benefit of pretraining on randomised simulation is not shown"}[comp[key]["verdict"]]
    text = (f"{head} in {key} on the held-out target ({cond}): (c) − (a) = {diff(key)} "
            f"(95 % interval over seeds {res['seeds']} and 10 s sample clusters)")
    if a is not None and c is not None:
        text += f"; {scale * c:.1f} vs {scale * a:.1f}{'%' if pct else ' m'}"
    errs = [f"{k} {diff(k)} → {comp[k]['verdict']}" for k in ("Dx", "Dy") if k in comp]
    if errs:
        text += ". Centre error (c) − (a): " + ", ".join(errs)
    return text + "."


def report(res: dict) -> str:
    """Markdown: settings, datasets, teacher quality, the comparison table, per-condition tables, verdict."""
    L = ["# The value of simulation, measured (held-out target domain)", ""]
    L += [f"Target domain: scene `{res['target_scene']}` — labelled only by the LIDAR teacher for training; "
          f"scored on its held-out sessions (other people, other seed) against the simulator's exact labels "
          f"(`avsim eval --split all`, kept samples).", "",
          f"Student: AV-PedAware, settings **{res['settings']}** — `avsim train {' '.join(res['train_flags'])}`, "
          f"λ1 = λ2 = 0.3, one torch thread; simulation runs {res['sim_epochs']} epochs, target runs "
          f"(and the fine-tune) {res['target_epochs']} epochs; the target-side runs use each seed of {res['seeds']}; "
          + pretraining_sentence(res),
          f"Generation: `--set {' --set '.join(res['gen_sets'])}` (sim and target-test: LIDAR off); data seed "
          f"{res['data_seed']} (+1 target-train, +2 target-test, +3 lab, +4 randomized, +5 twin).",
          f"Dark: {res.get('dark_source', '–')}.", "", "## Datasets", "",
          "| dataset | sessions | minutes | kept train | kept val | in view | RT60 s |", "|---|---|---|---|---|---|---|"]
    for name, d in res["datasets"].items():
        rt = d.get("rt60_s")
        L.append(f"| {name} | {d['sessions']} | {d['minutes']:g} | {d['kept_train']} | {d['kept_val']} | "
                 f"{fmt(d['in_view'], 'AP')} | {'–' if not rt else f'{rt[0]:.2f}–{rt[1]:.2f}'} |")
    t, cc = res["teacher"], res["teacher_copy"]
    L += ["", f"Teacher on target-train vs exact labels (`avsim label --evaluate`): AP@0.3 {fmt(t.get('AP@0.3'), 'AP')}, "
          f"mean AP {fmt(t.get('AP@avg'), 'AP')}, Dx {fmt(t.get('Dx'), 'Dx')} m, Dy {fmt(t.get('Dy'), 'Dy')} m, "
          f"D accuracy {fmt(t.get('D_accuracy'), 'D_acc')}, mask IoU {fmt(t.get('mask_iou'), 'AP')}; "
          f"samples kept for training {cc['kept_teacher']} of {cc['kept_exact']} (no teacher box: dropped).", ""]
    L += ["## Held-out target, all light samples", "",
          "| run | trained on | AP@0.3 | mean AP | Dx m | Dy m | D acc |", "|---|---|---|---|---|---|---|"]
    for rid, (label, what) in RUNS.items():
        r = res["runs"].get(rid)
        if r is None:
            continue
        cells = [fmt(*_ms(r, "light", k), ) for k in ("AP@0.3", "AP@avg", "Dx", "Dy", "D_acc")]
        L.append(f"| {label} | {what} | " + " | ".join(cells) + " |")
    L += ["", "## By condition (mean AP · Dx · Dy)", "",
          "| run | " + " | ".join(title for _, title in CONDITIONS) + " |",
          "|---|" + "---|" * len(CONDITIONS)]
    for rid, (label, _) in RUNS.items():
        r = res["runs"].get(rid)
        if r is None:
            continue
        cells = []
        for cond, _ in CONDITIONS:
            n = _ms(r, cond, "n")[0]
            cells.append(" · ".join(fmt(*_ms(r, cond, k)) for k in ("AP@avg", "Dx", "Dy"))
                         + (f" (n {n:.0f})" if n is not None else ""))
        L.append(f"| {label} | " + " | ".join(cells) + " |")
    L += ["", "AP: precision–recall AP over predictions ranked by the score head, 3D rotated-box IoU; mean AP over "
          "IoU 0.20 … 0.50 step 0.05; Dx, Dy: mean absolute centre error (m), LIDAR frame.", "",
          "## Verdict", "", verdict(res), "", verdict(res, key="AP@0.30"), ""]
    if res.get("twin_comparison"):
        L += twin_section(res)
    curve = res.get("curve")
    if curve:
        L += ["## How much target data pretraining saves", "", curve_headline(curve), "",
              f"Held-out target, {curve['condition']} samples; mean over seeds [95 % interval]; each point trains (a) "
              "and (c) on that many minutes of teacher-labelled target data (the first sessions of target-train). "
              "Plot: `curve.png`.", "",
              "| target minutes | (a) AP@avg % | (c) AP@avg % | (c) − (a) points | (a) Dx / Dy m | (c) Dx / Dy m |",
              "|---|---|---|---|---|---|"]
        for m, row in curve["points"].items():
            def ap(arm, row=row):
                v = row[arm]["AP@avg"]
                return f"{100 * v['mean']:.1f} [{100 * v['lo']:.1f}, {100 * v['hi']:.1f}]"

            def dxy(arm, row=row):
                return f"{row[arm]['Dx']['mean']:.2f} / {row[arm]['Dy']['mean']:.2f}"

            d = row["difference"]
            L.append(f"| {m} | {ap('target')} | {ap('rand+target')} | {100 * d['diff']:+.1f} "
                     f"[{100 * d['lo']:+.1f}, {100 * d['hi']:+.1f}] → {d['verdict']} | {dxy('target')} | "
                     f"{dxy('rand+target')} |")
        L.append("")
    if res.get("timings_s"):
        L += ["## Wall time", "", " · ".join(f"{k} {v / 60:.1f} min" for k, v in res["timings_s"].items())
              + f" (train and eval summed over the runs, {res.get('jobs', 1)} at a time; total: wall)", ""]
    return "\n".join(L)


def pretraining_sentence(res: dict) -> str:
    """Which seeds the simulation runs used, and so what the intervals of the fine-tuned arms cover."""
    pre = res.get("pretrain_seeds", res["seeds"][:1])
    if len(pre) > 1:
        return (f"the simulation runs use each seed of {pre} too, and each seed's fine-tune starts from that "
                "seed's pretrained model: the intervals cover the pretraining's variance.")
    return (f"the simulation runs use seed {pre[0]}, and every fine-tune starts from that one model: the intervals "
            "cover the fine-tuning seeds and the samples, not the pretraining.")


def twin_section(res: dict) -> list[str]:
    """The fitted twin: what the fit set, and (d) against (c), (e) and (a) with intervals."""
    L = ["## The fitted twin as the pretraining scene", "",
         "`avsim fit` of target-train (the teacher's labels; the simulator's config is never read) wrote "
         "`twin.toml`, which extends `pedaware-lab` with:", ""]
    for section, fields in res["twin_fit"]["scene"].items():
        L.append(f"- `{section}`: " + ", ".join(f"{k} = {v}" for k, v in fields.items()))
    L += ["", "Not fitted (the lab's values stand):", ""] + [f"- {m}" for m in res["twin_fit"]["not_fitted"]]
    L += ["", "Held-out target, light samples; difference of means over seeds [95 % interval over seeds and 10 s "
          "sample clusters]:", "", "| comparison | AP@avg points | AP@0.30 points | Dx m | Dy m |", "|---|---|---|---|---|"]
    for name, comp in res["twin_comparison"].items():
        def cell(k, comp=comp):
            c = comp[k]
            scale = 100 if k.startswith("AP") else 1
            return f"{scale * c['diff']:+.2f} [{scale * c['lo']:+.2f}, {scale * c['hi']:+.2f}] → {c['verdict']}"

        L.append(f"| {name} | " + " | ".join(cell(k) for k in ("AP@avg", "AP@0.30", "Dx", "Dy")) + " |")
    L += ["", "Dx, Dy: the difference of the mean centre errors, metres (negative: the first is closer). \"holds\": "
          "the interval excludes zero in the first run's favour; \"contradicted\": in the second's.", ""]
    return L


def _ms(per_seed: dict, cond: str, key: str):
    m, s = mean_metric(per_seed, cond, key)
    return m, key, s
