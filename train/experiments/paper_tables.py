"""The paper's Tables I–III on simulated data: five methods, the ablation rows and the paper's input
beside ours, each trained with several seeds and scored with intervals, beside the paper's own numbers.

    python -m avsim.train.experiments.paper_tables --data TRAIN_DIR --heldout TEST_DIR --out REPORT_DIR \\
        [--heldout-darker DIR] [--settings cpu|paper|tiny] [--seeds 0,1,2] [--jobs N | --part K/N] [--report-only]

Settings (:mod:`avsim.train.settings`, stated in the report): ``cpu`` — a small CNN trained from scratch
(no ImageNet weights can be had offline; simulation is the backbone's pretraining), 96 × 160 images,
64 × 64 spectrograms, the corner loss, cosine schedule (the visual branch at a tenth of the rate), batch 16,
16 epochs, for a 2-core machine; ``paper`` — ResNet50 ImageNet
frozen, 256 px, 50 epochs, for a GPU; ``tiny`` — a smoke test of the script.

Audio input: the cpu and tiny settings give every model with more than one microphone the opt-in
GCC-PHAT channels of its mic pairs (``--gcc``; chosen by measurement: on log-mels alone the audio branch
sits at the mean predictor for 4+ epochs, see the report) and keep the paper's log-mel-only input as two
extra rows (``audionet-logmel``, ``avpedaware-logmel``); ``--no-gcc`` trains every row on log-mels.
Every run learns the pedestrian box and is scored against both boxes; ``--tight-row`` adds
``avpedaware-tight``, trained on the tight box; ``--darker-aug-row`` adds ``avpedaware-darkaug``, trained
with random darkening down to :data:`DARKER_AUG_MIN` (pitch black) instead of the setting's ``dark_min``.

Scoring: every run is evaluated on two sets — **held-out sessions** (``--heldout``: other walkers, other
seed; all its samples) and the **val blocks** of the training sessions (the same walkers) — against both
label boxes. A row is the mean over seeds with the seeds' spread and a 95 % hierarchical bootstrap
interval (seeds × 10 s clusters of samples, :mod:`avsim.train.stats`); a finding "holds" only when the
interval of its difference excludes zero. ``--heldout-darker DIR`` scores a third set: the held-out sessions
generated again with a darker dark (e.g. ``--set camera.dark_lux=0.1``): how much a camera sees in how much dark.

Resumable and splittable: each (run, seed) is trained into ``OUT/runs/RUN/seedS`` (a finished one is
skipped, an interrupted one resumed) and its per-sample scores are saved beside it (``eval.npz``);
``--jobs N`` runs N such processes itself, then the report, and writes the wall time to ``timing.json``.
``--part K/N`` takes every N-th job from the K-th (N processes side by side), and every process writes
``OUT/results.json`` and ``OUT/report.md`` from all the jobs finished so far.
"""

from __future__ import annotations

import argparse
import functools
import json
import operator
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from avsim.config import ConfigError
from avsim.io.files import write_text
from avsim.train.scores import CONDITIONS, LABELS
from avsim.train.settings import WEIGHTS

from .paper_tables_report import report


def audio_baselines(data, max_samples: int | None = None, lam: float = 30.0) -> dict:
    """Sanity rows for the audio branch: Dx, Dy (m) on the val split of the training-set mean and of a
    ridge regression (``lam`` on standardised features) from each mic's log-mel levels averaged over
    the segment's frames (mean and standard deviation per mel row) to the box centre x, y."""
    import numpy as np

    from avsim.train.data import AVSamples, DataConfig

    out = {}
    splits = {}
    for split in ("train", "val"):
        ds = AVSamples(data, split, DataConfig(), need_image=False, need_mask=False, max_samples=max_samples)
        feats, xy, fov = [], [], []
        for i in range(len(ds)):  # one item at a time: only its features and box centre are kept
            r, it = ds.raw_spec(i), ds[i]
            feats.append(np.concatenate([r.mean(-1).ravel(), r.std(-1).ravel()]))
            xy.append(it["box"][:2].numpy())
            fov.append(bool(it["in_fov"]))
        splits[split] = (np.stack(feats), np.stack(xy), np.array(fov))
    (xt, yt, _), (xv, yv, fv) = splits["train"], splits["val"]
    mu, sd = xt.mean(0), xt.std(0) + 1e-6
    a, b = (xt - mu) / sd, (xv - mu) / sd
    w = np.linalg.solve(a.T @ a + lam * np.eye(a.shape[1]), a.T @ (yt - yt.mean(0)))
    for name, pred in (("mean", np.broadcast_to(yt.mean(0), yv.shape)), ("ridge", b @ w + yt.mean(0))):
        err = np.abs(pred - yv)
        out[name] = {"all": {"Dx": float(err[:, 0].mean()), "Dy": float(err[:, 1].mean())},
                     "in view": {"Dx": float(err[fv, 0].mean()), "Dy": float(err[fv, 1].mean())}
                     if fv.any() else {}}
    return out


KEYS = ("AP@avg", "AP@0.30", "Dx", "Dy")
EVAL_SETS = ("held-out", "held-out, darker dark", "same walkers")

#: The darkest random darkening factor of the ``avpedaware-darkaug`` row: a normal frame × 0.002 is under
#: one 8-bit step almost everywhere, as dark as the ``camera.dark_lux = 0.1`` held-out sessions' frames.
DARKER_AUG_MIN = 0.002


def runs(gcc: bool = True, tight: bool = False, darker_aug: bool = False) -> list[tuple[str, str, dict, dict]]:
    """(run id, model name, model overrides, data overrides): the five methods, the three other ablation
    rows, (with ``gcc``) the paper's log-mel-only input for AudioNet and AV-PedAware, (with ``tight``)
    AV-PedAware trained on the tight box and (with ``darker_aug``) AV-PedAware trained with darkening down to
    pitch black. Models with one microphone (SpectrogramNet) have no mic pair, so no GCC. Every run is
    scored against both boxes whichever it learned."""
    g = {"gcc": True} if gcc else {}
    out: list[tuple[str, str, dict, dict]] = [("avpedaware", "avpedaware", dict(g), {}), ("visualnet", "visualnet", {}, {}),
           ("audionet", "audionet", dict(g), {}), ("spectrogramnet", "spectrogramnet", {}, {}),
           ("avpedaware-noattn-noseg", "avpedaware", {**g, "attention": False, "seg": False}, {}),
           ("avpedaware-noattn", "avpedaware", {**g, "attention": False}, {}),
           ("avpedaware-noseg", "avpedaware", {**g, "seg": False}, {})]
    if gcc:
        out += [("audionet-logmel", "audionet", {}, {}), ("avpedaware-logmel", "avpedaware", {}, {})]
    out += [("vssdl", "vssdl", dict(g), {})]
    if tight:
        out.insert(-1, ("avpedaware-tight", "avpedaware", dict(g), {"label": "tight"}))
    if darker_aug:
        out.append(("avpedaware-darkaug", "avpedaware", dict(g), {"dark_min": DARKER_AUG_MIN}))
    return out


def jobs(run_list, seeds) -> list[tuple[int, tuple]]:
    """(seed, run) in the order they are trained: all runs of the first seed, then the next seed's."""
    return [(s, r) for s in seeds for r in run_list]


def _train_config(data: Path, out: Path, setting: str, name: str, mover: dict, dover: dict, seed: int,
                  threads, epochs, max_samples, cache_dir: Path, workers: int = 0, device: str = "auto",
                  ema: float | None = None):
    from avsim.train.data import DataConfig
    from avsim.train.loop import TrainConfig
    from avsim.train.models import paper_defaults
    from avsim.train.settings import settings

    s = settings(setting)
    mcfg = paper_defaults(name, **{**s["model"], **mover})
    tkw = dict(s["train"])
    if epochs:
        tkw["epochs"] = int(epochs)
    if ema is not None:
        tkw["ema"] = float(ema)
    return TrainConfig(data=str(data), out=str(out), seed=seed, threads=threads, max_samples=max_samples,
                       workers=workers, device=device,
                       cache_dir=str(cache_dir), model=mcfg,
                       data_cfg=DataConfig(**{**s["data"], **dover}), **tkw)


def _evaluate_run(last: Path, eval_sets: dict, max_samples, cache_dir: Path, device: str = "auto",
                  weights: str = "auto") -> tuple[dict, dict]:
    """(metrics {set: {label: conditions}}, scores {f"{set}|{label}|{group}|{field}": array}): the network
    runs once per set; the other label box is scored on the same predictions (:mod:`avsim.train.scores`)."""
    import avsim
    from avsim.train import scores
    from avsim.train.evaluate import evaluate

    metrics, arrays = {}, {}
    for set_name, (folder, split) in eval_sets.items():
        ev = evaluate(last, folder, split=split, max_samples=max_samples, keep_predictions=True, device=device,
                      cache_dir=str(cache_dir), weights=weights)
        sc = scores.from_evaluation(ev["predictions"], avsim.open(folder).sessions, LABELS)
        arrays.update({f"{set_name}|{k}": v for k, v in sc.items()})
        metrics[set_name] = {label: _conditions(sc, label) for label in LABELS}
    return metrics, arrays


def _conditions(sc: dict, label: str) -> dict:
    """Point metrics per condition from one evaluation's scores (no interval)."""
    from avsim.train import scores
    from avsim.train.stats import metric

    out = {}
    for cond in CONDITIONS:
        (g,), sel, _ = scores.condition([sc], label, cond)
        idx = np.flatnonzero(sel)
        out[cond] = {"n": int(len(idx)), **{k: metric(g, idx, k) for k in KEYS}}
    return out


def run_job(data: Path, eval_sets: dict, out: Path, setting: str, run, seed: int, *, threads=None, epochs=None,
            max_samples=None, workers: int = 0, device: str = "auto", ema: float | None = None,
            weights: str = "auto", progress=True, log=print) -> dict:
    """Train (or resume) one (run, seed) and score it with ``weights`` (the trained ones or, after ``ema``,
    their moving average); returns its record (also ``job.json`` beside it)."""
    from avsim.io.files import write_json
    from avsim.train import scores
    from avsim.train.loop import load_checkpoint, train

    rid, name, mover, dover = run
    job_dir = out / "runs" / rid / f"seed{seed}"
    rec_path = job_dir / "job.json"
    if rec_path.is_file() and (job_dir / "eval.npz").is_file():
        return json.loads(rec_path.read_text())
    cache_dir = out / "feature-cache"  # one frozen-backbone cache for every run of the experiment
    tc = _train_config(data, job_dir, setting, name, mover, dover, seed, threads, epochs, max_samples, cache_dir,
                       workers, device, ema)
    last = job_dir / "last.pt"
    t0 = time.perf_counter()
    if not (last.is_file() and int(load_checkpoint(last)["epoch"]) >= tc.epochs):
        tc.resume = last.is_file()
        log(f"{rid} seed {seed}: training {name} {mover or ''}{dover or ''} for {tc.epochs} epochs")
        train(tc, progress=progress, log=log)
    t_train = time.perf_counter() - t0
    metrics, arrays = _evaluate_run(last, eval_sets, max_samples, cache_dir, device, weights)
    scores.save(job_dir / "eval.npz", arrays)
    hist = load_checkpoint(last).get("history", [])
    rec = {"run": rid, "model": name, "overrides": {**mover, **dover}, "seed": seed, "train_s": t_train,
           "ema": tc.ema, "weights": weights,
           "epochs": tc.epochs, "samples_per_s": [h.get("samples_per_s") for h in hist], "metrics": metrics}
    write_json(rec_path, rec)
    return rec


# ----------------------------------------------------------------------------------------------
# Analysis: rows with intervals, the paper's findings by the significance rule

def _load_arrays(out: Path, rid: str, seeds) -> list[dict] | None:
    from avsim.train import scores

    paths = [out / "runs" / rid / f"seed{s}" / "eval.npz" for s in seeds]
    return [scores.load(p) for p in paths if p.is_file()] or None


def _scored(arrs: list[dict], set_name: str, label: str, cond: str):
    """(each seed's arrays, the condition's samples, clusters) of one run on one set and label."""
    from avsim.train import scores

    return scores.condition(arrs, label, cond, prefix=f"{set_name}|")


def analyse(out: Path, run_list, seeds, *, n_boot: int = 1000) -> dict:
    """{set: {label: {run: {condition: {key: summarize()}}}}} and the findings, from the saved arrays."""
    from avsim.train.stats import summarize

    arrays = {rid: _load_arrays(out, rid, seeds) for rid, *_ in run_list}
    table: dict = {}
    for set_name in EVAL_SETS:
        for label in LABELS:
            for rid, arrs in arrays.items():
                if not arrs or not any(k.startswith(f"{set_name}|") for k in arrs[0]):
                    continue
                row = {}
                for cond in CONDITIONS:
                    rs, sel, cl = _scored(arrs, set_name, label, cond)
                    row[cond] = {k: summarize(rs, sel, cl, k, n_boot=n_boot) for k in KEYS}
                table.setdefault(set_name, {}).setdefault(label, {})[rid] = row
    return {"rows": table, "findings": {s: findings(arrays, s, n_boot=n_boot) for s in EVAL_SETS
                                        if s in table}}


def findings(arrays: dict, set_name: str, label: str = "pedestrian", *, n_boot: int = 1000) -> list[dict]:
    """The paper's five claims on AP@avg, each from paired bootstrap comparisons (:func:`stats.compare`):
    a claim made of several comparisons holds when every one holds."""
    from avsim.train.stats import compare

    def cmp(a, b, cond, cond_b=None):
        if not arrays.get(a) or not arrays.get(b):
            return None
        ra, sa, ca = _scored(arrays[a], set_name, label, cond)
        rb, sb, cb = _scored(arrays[b], set_name, label, cond_b or cond)
        res = compare(ra, rb, sa, ca, "AP@avg", sel_b=None if cond_b is None else sb,
                      clusters_b=None if cond_b is None else cb, n_boot=n_boot)
        return {"a": a, "b": b, "condition": cond if cond_b is None else f"{cond} vs {cond_b}", **res}

    audio_many = "audionet-logmel" if arrays.get("audionet-logmel") else "audionet"
    inputs = "both on log-mels" if audio_many == "audionet-logmel" else "AudioNet with its GCC-PHAT channels"
    claims = [
        ("Fusion beats each single modality in light (AV-PedAware > VisualNet and > AudioNet, light in view)",
         [cmp("avpedaware", "visualnet", "light in view"), cmp("avpedaware", "audionet", "light in view")]),
        ("VisualNet collapses in the dark while audio-based models do not (VisualNet light > dark in view; "
         "AudioNet and AV-PedAware > VisualNet dark in view)",
         [cmp("visualnet", "visualnet", "light in view", "dark in view"),
          cmp("audionet", "visualnet", "dark in view"), cmp("avpedaware", "visualnet", "dark in view")]),
        (f"Several microphones beat one ({audio_many} > SpectrogramNet, all light samples, {inputs})",
         [cmp(audio_many, "spectrogramnet", "light")]),
        ("Attention helps (with segmentation: attention > concatenation, light in view)",
         [cmp("avpedaware", "avpedaware-noattn", "light in view")]),
        ("The auxiliary segmentation task helps (with attention: seg > no seg, light in view)",
         [cmp("avpedaware", "avpedaware-noseg", "light in view")]),
    ]
    out = []
    for text, parts in claims:
        if any(p is None for p in parts):
            out.append({"claim": text, "verdict": "not run", "parts": [p for p in parts if p]})
            continue
        verdicts = {p["verdict"] for p in parts}
        v = "holds" if verdicts == {"holds"} else "contradicted" if "contradicted" in verdicts else "not shown"
        out.append({"claim": text, "verdict": v, "parts": parts})
    return out


# ----------------------------------------------------------------------------------------------
# The whole experiment

def run_all(data: Path, out: Path, settings: str = "cpu", *, heldout: Path | None = None,
            heldout_darker: Path | None = None, seeds=(0, 1, 2),
            epochs: int | None = None, max_samples: int | None = None, threads: int | None = None,
            only: list[str] | None = None, gcc: bool = True, tight: bool = False, darker_aug: bool = False,
            part: tuple[int, int] = (0, 1),
            report_only: bool = False, n_boot: int = 1000, workers: int = 0, device: str = "auto",
            ema: float | None = None, weights: str = "auto", progress: bool = True, log=print) -> dict:
    """Train and score this process's share of the jobs, then write ``out/results.json`` and
    ``out/report.md`` from every job finished so far."""
    import torch

    from avsim.train.settings import settings as get_settings

    if threads:
        torch.set_num_threads(threads)
    s = get_settings(settings)
    run_list = [r for r in runs(gcc, tight, darker_aug) if not only or r[0] in only]
    if not run_list:
        raise ConfigError(f"--only: none of {only} is a run id ({', '.join(r[0] for r in runs(gcc, True, True))})")
    eval_sets: dict[str, tuple[Path, str | None]] = {"same walkers": (data, "val")}
    if heldout_darker is not None:
        eval_sets = {"held-out, darker dark": (heldout_darker, None), **eval_sets}
    if heldout is not None:
        eval_sets = {"held-out": (heldout, None), **eval_sets}
    out.mkdir(parents=True, exist_ok=True)
    k, n = part
    if not report_only:
        for j, (seed, run) in enumerate(jobs(run_list, seeds)):
            if j % n == k:
                run_job(data, eval_sets, out, settings, run, seed, threads=threads, epochs=epochs,
                        max_samples=max_samples, workers=workers, device=device, ema=ema, weights=weights,
                        progress=progress, log=log)
    records: dict[str, list[dict]] = {}
    for seed, (rid, *_rest) in jobs(run_list, seeds):
        p = out / "runs" / rid / f"seed{seed}" / "job.json"
        if p.is_file():
            records.setdefault(rid, []).append(json.loads(p.read_text()))
    results = {"settings": settings, "setting": s, "seeds": list(seeds), "gcc": gcc, "data": str(data),
               "heldout": str(heldout) if heldout else None,
               "heldout_darker": str(heldout_darker) if heldout_darker else None, "max_samples": max_samples,
               "runs": records, "audio_baselines": audio_baselines(data, max_samples)}
    results.update(analyse(out, [r for r in run_list if r[0] in records], seeds, n_boot=n_boot))
    write_text(out / "results.json", json.dumps(results, indent=1, default=str) + "\n")
    write_text(out / "report.md", report(results))
    return results


def _part(text: str) -> tuple[int, int]:
    try:
        k, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise ConfigError(f"--part: {text!r} is not K/N (e.g. 0/2)") from None
    if not 0 <= k < n:
        raise ConfigError(f"--part: {text!r} needs 0 <= K < N")
    return k, n


def _side_by_side(argv: list[str], n: int, data: Path, heldout: Path | None, out: Path) -> None:
    """Run this command's jobs in ``n`` processes (``--part k/n``) and wait for all; a failed one is raised
    after the others have finished (their runs are kept for a resume). Writes ``out/timing.json``."""
    drop = {"--jobs": 1, "--part": 1, "--generate": 0, "--data": 1, "--heldout": 1, "--report-only": 0}
    rest, i = [], 0
    while i < len(argv):
        key = argv[i].split("=", 1)[0]
        if key in drop:
            i += 1 + (drop[key] if "=" not in argv[i] else 0)
            continue
        rest.append(argv[i])
        i += 1
    rest += ["--data", str(data)] + (["--heldout", str(heldout)] if heldout else [])
    if not any(a.split("=", 1)[0] == "--threads" for a in rest):
        rest += ["--threads", "1"]
    t0 = time.time()
    procs = [subprocess.Popen([sys.executable, "-m", "avsim.train.experiments.paper_tables", *rest,
                               "--part", f"{k}/{n}"]) for k in range(n)]
    codes = [p.wait() for p in procs]
    wall = time.time() - t0
    write_text(out / "timing.json", json.dumps({"jobs": n, "wall_s": round(wall, 1), "exit_codes": codes,
                                                "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t0)),
                                                "command": rest}, indent=1) + "\n")
    if any(codes):
        raise ConfigError(f"--jobs: part(s) {[k for k, c in enumerate(codes) if c]} of {n} failed (see above); "
                          "run the command again to resume")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=None, help="the training dataset (or --generate)")
    ap.add_argument("--heldout", default=None, help="a dataset of other walkers (other seed), scored on all its samples")
    ap.add_argument("--heldout-darker", default=None,
                    help="the held-out sessions generated again with a darker dark (e.g. --set camera.dark_lux=0.1)")
    ap.add_argument("--generate", action="store_true", help="generate the datasets into OUT/data, OUT/heldout first")
    # 36 walkers x 1 min rather than 12 x 3 (the same samples and steps): with more walkers the fusion holds
    # in a pitch-dark room (walker_diversity_2026-12-20.md)
    ap.add_argument("--people", type=int, default=36, help="training walkers, one session each (default 36)")
    ap.add_argument("--heldout-people", type=int, default=6)
    ap.add_argument("--minutes", type=float, default=1.0, help="minutes per training session (default 1)")
    ap.add_argument("--heldout-minutes", type=float, default=3.0, help="minutes per held-out session (default 3)")
    ap.add_argument("--gen-set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                    help="avsim generate --set overrides (default: only the frames samples use, camera "
                         "320x180, random lighting, LIDAR off)")
    ap.add_argument("--out", required=True, help="report folder (runs, report.md, results.json)")
    ap.add_argument("--settings", default="cpu", help="cpu | paper | tiny")
    ap.add_argument("--seeds", default="0,1,2", help="training seeds, comma-separated")
    ap.add_argument("--epochs", type=int, default=None, help="override the setting's epochs")
    ap.add_argument("--ema", type=float, default=None, metavar="DECAY",
                    help="train with a moving average of the weights (avsim train --ema)")
    ap.add_argument("--weights", choices=WEIGHTS, default="auto",
                    help="score the trained weights (live) or their moving average (ema); auto: the average "
                         "when a run kept one. A finished run is not retrained: score one folder's "
                         "checkpoints both ways by linking them into a second --out")
    ap.add_argument("--no-gcc", action="store_true", help="every model on log-mels only (the paper's input)")
    ap.add_argument("--tight-row", action="store_true", help="also AV-PedAware trained on the tight box")
    ap.add_argument("--darker-aug-row", action="store_true",
                    help=f"also AV-PedAware trained with random darkening down to x{DARKER_AUG_MIN:g} (pitch black)")
    ap.add_argument("--max-samples", type=int, default=None)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--workers", type=int, default=0, help="DataLoader worker processes per training run")
    ap.add_argument("--device", default="auto", help="auto (a GPU when present), cpu, cuda …")
    ap.add_argument("--only", default=None, help="comma-separated run ids")
    ap.add_argument("--part", default="0/1", help="K/N: this process trains every N-th job from the K-th")
    ap.add_argument("--jobs", type=int, default=1,
                    help="N processes side by side (each --part K/N, --threads 1 unless given), then the report; "
                         "the wall time goes to OUT/timing.json")
    ap.add_argument("--report-only", action="store_true", help="write the report from the finished jobs")
    ap.add_argument("--bootstrap", type=int, default=1000, help="bootstrap draws per interval")
    ap.add_argument("--seed", type=int, default=2026, help="the generated training data's seed (--generate)")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    out = Path(args.out)
    try:
        seeds = tuple(int(v) for v in args.seeds.split(",") if v.strip())
        if not seeds:
            raise ConfigError("--seeds: give at least one seed")
        data = Path(args.data) if args.data else None
        heldout = Path(args.heldout) if args.heldout else None
        heldout_darker = Path(args.heldout_darker) if args.heldout_darker else None
        if args.generate:
            sets = args.gen_set or ["samples.sensors=samples", "camera.width_px=320", "camera.height_px=180",
                                    "camera.lighting=random", "lidar.enabled=false"]
            data, heldout = out / "data", out / "heldout"
            for folder, people, minutes, seed in ((data, args.people, args.minutes, args.seed),
                                                  (heldout, args.heldout_people, args.heldout_minutes, args.seed + 1)):
                cmd = [sys.executable, "-m", "avsim", "generate", "--people", str(people), "--minutes",
                       str(minutes), "--seed", str(seed), "--out", str(folder),
                       *(["--resume"] if folder.exists() else []),
                       *functools.reduce(operator.iadd, (["--set", s] for s in sets), [])]
                if subprocess.run(cmd, check=False).returncode != 0:
                    raise ConfigError("dataset generation failed (see above)")
        if data is None:
            raise ConfigError("--data DIR or --generate is required")
        if args.jobs < 1:
            raise ConfigError(f"--jobs: {args.jobs} must be a whole number >= 1")
        if args.jobs > 1 and not args.report_only:
            _side_by_side(list(sys.argv[1:] if argv is None else argv), args.jobs, data, heldout, out)
            args.report_only = True
        res = run_all(data, out, args.settings, heldout=heldout, heldout_darker=heldout_darker, seeds=seeds, epochs=args.epochs,
                      max_samples=args.max_samples, threads=args.threads,
                      only=args.only.split(",") if args.only else None, gcc=not args.no_gcc, tight=args.tight_row,
                      darker_aug=args.darker_aug_row,
                      part=_part(args.part), report_only=args.report_only, n_boot=args.bootstrap,
                      workers=args.workers, device=args.device, ema=args.ema, weights=args.weights,
                      progress=not args.quiet)
    except (ConfigError, ValueError) as exc:
        print(f"paper_tables: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {out / 'report.md'} ({sum(len(v) for v in res['runs'].values())} jobs)")
    return 0


__all__ = ["analyse", "findings", "jobs", "main", "report", "run_all", "run_job", "runs"]

if __name__ == "__main__":
    sys.exit(main())
