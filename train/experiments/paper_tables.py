"""The paper's Tables I–III on simulated data: five methods and the four ablation rows, trained and
evaluated here, written as a markdown report beside the paper's own numbers.

    python -m avsim.train.experiments.paper_tables --data DIR --out REPORT_DIR [--settings cpu|paper]
    python -m avsim.train.experiments.paper_tables --generate --people 9 --minutes 6 --out REPORT_DIR

Settings (stated in the report):

* ``paper`` — the paper's: ResNet50 (ImageNet) frozen, 256 × 256 spectrograms and images, segmentation
  at 256 px, Adam 1e-4, batch 16, 50 epochs. For a GPU.
* ``cpu`` — fits ≤ 1 h on a shared 2-core machine at 1 thread (9 people × 6 min, ~3,200 kept
  segments): ResNet18 frozen with cached features at 128 × 128 px, spectrograms 64 × 64,
  segmentation at 32 px (nearest), 5 epochs, Adam 3e-4 (the paper's 1e-4 leaves the audio branch
  on its plateau at the mean predictor for most of so short a schedule), batch 16, random darkening
  to two cached levels (0.2, 0.02; the paper's continuum costs a backbone pass per level). Without network
  access torchvision's ImageNet weights cannot be had; the backbone is then a *random* frozen
  ResNet18 (``--backbone-weights none``), which the report says — VisualNet is weakest there.

Both settings use the audio branch with BatchNorm after its time/frequency convs (``audio_bn``, see
:class:`avsim.train.models.AudioBranch`). ``--gcc`` adds two opt-in runs that are *not* the paper's
method — AudioNet and AV-PedAware with GCC-PHAT channels of the 6 mic pairs — reported in their own
table. The report also has a sanity row: the training-set mean and a ridge regression on each mic's
time-averaged log-mel levels (mean and spread per mel row), which a working audio network must beat.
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

from avsim.config import ConfigError
from avsim.io.files import write_text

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

SETTINGS = {
    "cpu": {"backbone": "resnet18", "backbone_weights": "imagenet", "image_size": (128, 128), "spec_size": (64, 64),
                "seg_size": 32, "seg_upsample": "nearest", "epochs": 5, "lr": 3e-4, "dark_levels": (0.2, 0.02)},
    "paper": {"backbone": "resnet50", "backbone_weights": "imagenet", "image_size": (256, 256),
                  "spec_size": (256, 256), "seg_size": 256, "seg_upsample": "nearest", "epochs": 50, "lr": 1e-4},
    # a smoke test of the script itself (minutes on a CPU), not an experiment
    "tiny": {"backbone": "resnet18", "backbone_weights": "none", "image_size": (64, 64), "spec_size": (32, 32),
                 "seg_size": 16, "seg_upsample": "nearest", "kernels": 4, "feature_dim": 32, "epochs": 1,
                 "lr": 1e-4},
}


GCC_RUNS = ("audionet-gcc", "avpedaware-gcc")


def runs(gcc: bool = False) -> list[tuple[str, str, dict]]:
    """(run id, model name, overrides): the five methods and the three other ablation rows, the
    slowest (VSSDL's deep conv stack) last so that a time-limited run has the rest first; with
    ``gcc`` the two opt-in GCC-PHAT runs (not the paper's method) before VSSDL."""
    out = [(m, m, {}) for m in ("avpedaware", "visualnet", "audionet", "spectrogramnet")]
    out += [("avpedaware-noattn-noseg", "avpedaware", {"attention": False, "seg": False}),
            ("avpedaware-noattn", "avpedaware", {"attention": False}),
            ("avpedaware-noseg", "avpedaware", {"seg": False})]
    if gcc:
        out += [(rid, rid.removesuffix("-gcc"), {"gcc": True}) for rid in GCC_RUNS]
    out += [("vssdl", "vssdl", {})]
    return out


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


def _weights_available(backbone: str) -> bool:
    from avsim.train.models import WeightsUnavailable, load_backbone_state

    try:
        load_backbone_state(backbone, "imagenet")
        return True
    except WeightsUnavailable:
        return False


def run_all(data: Path, out: Path, settings: str = "cpu", *, epochs: int | None = None,
            backbone_weights: str | None = None, max_samples: int | None = None, threads: int | None = None,
            finetune_visualnet: bool = False, only: list[str] | None = None, seed: int = 0,
            lr: float | None = None, gcc: bool = False, progress: bool = True, log=print) -> dict:
    """Train and evaluate every run; write ``out/report.md`` and ``out/results.json``."""
    import torch
    from avsim.train.data import DataConfig
    from avsim.train.evaluate import evaluate
    from avsim.train.loop import TrainConfig, load_checkpoint, train
    from avsim.train.models import paper_defaults

    if threads:
        torch.set_num_threads(threads)
    s = dict(SETTINGS[settings])
    n_epochs = int(epochs or s.pop("epochs"))
    s.pop("epochs", None)
    lr = float(lr or s.pop("lr"))
    s.pop("lr", None)
    dcfg = DataConfig(**({"dark_levels": tuple(s.pop("dark_levels"))} if "dark_levels" in s else {}))
    if backbone_weights:
        s["backbone_weights"] = backbone_weights
    notes = []
    if s["backbone_weights"] == "imagenet" and not _weights_available(s["backbone"]):
        s["backbone_weights"] = "none"
        notes.append(f"torchvision's ImageNet {s['backbone']} weights could not be had (offline): the frozen "
                     f"backbone is randomly initialised (seed {seed}); visual features are random projections.")
    out.mkdir(parents=True, exist_ok=True)
    results: dict = {"settings": settings, "epochs": n_epochs, "lr": lr, "model_settings": s,
                     "dark_levels": list(dcfg.dark_levels), "notes": notes,
                     "data": str(data), "max_samples": max_samples, "runs": {}}
    cache_dir = out / "feature-cache"
    results["audio_baselines"] = audio_baselines(data, max_samples)
    for run_id, name, over in runs(gcc):
        if only and run_id not in only:
            continue
        mover = dict(s)
        mover.update(over)
        if name == "visualnet" and finetune_visualnet:
            mover["finetune_backbone"] = True
        mcfg = paper_defaults(name, **mover)
        tc = TrainConfig(data=str(data), out=str(out / "runs" / run_id), epochs=n_epochs, seed=seed, lr=lr,
                         cache_dir=str(cache_dir), max_samples=max_samples, threads=threads, model=mcfg,
                         data_cfg=dcfg)
        last = Path(tc.out) / "last.pt"
        t0 = time.perf_counter()
        if last.is_file() and int(load_checkpoint(last)["epoch"]) >= n_epochs:
            log(f"{run_id}: done already ({last})")
        else:
            tc.resume = last.is_file()
            log(f"{run_id}: training {name} {over or ''} for {n_epochs} epochs")
            train(tc, progress=progress, log=log)
        t_train = time.perf_counter() - t0
        ev = evaluate(last, data, split="val", cache_dir=str(cache_dir), max_samples=max_samples)
        hist = load_checkpoint(last).get("history", [])
        results["runs"][run_id] = {"model": name, "overrides": over, "train_s": t_train,
                                   "samples_per_s": [h.get("samples_per_s") for h in hist],
                                   "conditions": ev["conditions"], "dark_source": ev["dark_source"]}
        write_text(out / "results.json", json.dumps(results, indent=1, default=str) + "\n")
    write_text(out / "report.md", report(results))
    return results


def _fmt(m: dict | None, keys=("Dx", "Dy", "AP@0.3", "AP@avg")) -> list[str]:
    cells = []
    for k in keys:
        v = None if m is None else m.get(k)
        if v is None:
            cells.append("–")
        elif k.startswith(("AP", "rate")):
            cells.append(f"{100 * v:.1f}%")
        else:
            cells.append(f"{v:.2f}")
    return cells


def report(res: dict) -> str:
    """Markdown with Tables I–III (simulation | paper) and which of the paper's findings hold."""
    runs_ = res["runs"]
    lines = ["# AV-PedAware's tables on simulated data", "",
             f"Settings: **{res['settings']}** — {json.dumps(res['model_settings'])}, {res['epochs']} epochs, "
             f"Adam {res.get('lr', 1e-4):g}, batch 16, audio BatchNorm, λ1 = λ2 = 0.3, training darkening p 0.5 "
             f"to {res.get('dark_levels')}; data `{res['data']}`"
             + (f", at most {res['max_samples']} samples per split" if res.get("max_samples") else "") + ".",
             ("AP: precision–recall AP over predictions ranked by each model's score head (3D rotated-box IoU),"
             " AP@avg over IoU 0.20 … 0.50 step 0.05; rate: the released code's share of samples above IoU;"
             " Dx, Dy: mean absolute centre error (m), LIDAR frame."), ""]
    lines += [f"Note: {n}" for n in res.get("notes", [])]
    any_run = next(iter(runs_.values()), None)
    if any_run:
        lines.append(f"Dark condition: {any_run['dark_source']}.")
    lines.append("")
    for title, cond, paper in (("Table I — light, in view", "light in view", PAPER_LIGHT),
                               ("Table II — dark, in view", "dark in view", PAPER_DARK)):
        lines += [f"## {title}", "",
                  "| method | Dx | Dy | AP@0.3 | AP@avg | rate@0.3 | paper Dx | paper Dy | paper AP@0.3 | paper AP@avg |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for m in PAPER_LIGHT:
            r = runs_.get(m)
            c = r["conditions"].get(cond) if r else None
            p = paper[m]
            lines.append(f"| {NAMES[m]} | " + " | ".join(_fmt(c) + _fmt(c, ("rate@0.3",)))
                         + f" | {p[0]:.2f} | {p[1]:.2f} | {p[2]:.1f}% | {p[3]:.1f}% |")
        lines.append("")
        if cond == "light in view":
            lines += ["All light samples (in and out of view):", "",
                      "| method | Dx | Dy | AP@0.3 | AP@avg | out-of-view AP@avg |", "|---|---|---|---|---|---|"]
            for m in PAPER_LIGHT:
                r = runs_.get(m)
                c = r["conditions"].get("light") if r else None
                o = r["conditions"].get("light out of view") if r else None
                lines.append(f"| {NAMES[m]} | " + " | ".join(_fmt(c) + _fmt(o, ("AP@avg",))) + " |")
            lines.append("")
    lines += ["## Table III — ablation (light, in view)", "",
              "| attention | segmentation | Dx | Dy | AP@avg | paper Dx | paper Dy | paper AP@avg |",
              "|---|---|---|---|---|---|---|---|"]
    ab_ids = {(False, False): "avpedaware-noattn-noseg", (False, True): "avpedaware-noattn",
              (True, False): "avpedaware-noseg", (True, True): "avpedaware"}
    for key, rid in ab_ids.items():
        r = runs_.get(rid)
        c = r["conditions"].get("light in view") if r else None
        p = PAPER_ABLATION[key]
        lines.append(f"| {'✓' if key[0] else '×'} | {'✓' if key[1] else '×'} | "
                     + " | ".join(_fmt(c, ("Dx", "Dy", "AP@avg")))
                     + f" | {p[0]:.2f} | {p[1]:.2f} | {p[2]:.1f}% |")
    base = res.get("audio_baselines")
    if base:
        lines += ["", "## Sanity rows — no network (val, light and dark: audio only)", "",
                  "| predictor | Dx in view | Dy in view | Dx all | Dy all |", "|---|---|---|---|---|"]
        for name, label in (("mean", "training-set mean"), ("ridge", "ridge on per-mic log-mel levels")):
            b = base[name]
            lines.append(f"| {label} | " + " | ".join(_fmt(b.get("in view"), ("Dx", "Dy")) + _fmt(b["all"], ("Dx", "Dy")))
                         + " |")
    gcc_rows = [(rid, runs_[rid]) for rid in GCC_RUNS if rid in runs_]
    if gcc_rows:
        lines += ["", "## Opt-in GCC-PHAT channels (not the paper's input)", "",
                  "| run | light in view Dx | Dy | AP@avg | dark in view Dx | Dy | AP@avg | all light Dx | Dy |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for rid, r in gcc_rows:
            c = r["conditions"]
            lines.append(f"| {rid} | " + " | ".join(_fmt(c.get("light in view"), ("Dx", "Dy", "AP@avg"))
                                                    + _fmt(c.get("dark in view"), ("Dx", "Dy", "AP@avg"))
                                                    + _fmt(c.get("light"), ("Dx", "Dy"))) + " |")
    lines += ["", "## The paper's findings on simulated data", ""]
    lines += [f"- {f}" for f in findings(res)]
    lines += ["", "## Run times", "", "| run | train s | samples/s (last epoch) |", "|---|---|---|"]
    for rid, r in runs_.items():
        sps = [v for v in r.get("samples_per_s", []) if v]
        lines.append(f"| {rid} | {r['train_s']:.0f} | {sps[-1]:.1f} |" if sps else f"| {rid} | {r['train_s']:.0f} | – |")
    return "\n".join(lines) + "\n"


def findings(res: dict) -> list[str]:
    """Each of the paper's claims, checked on these numbers (AP@avg; light = light in view)."""
    runs_ = res["runs"]

    def ap(rid, cond):
        r = runs_.get(rid)
        return None if r is None else r["conditions"].get(cond, {}).get("AP@avg")

    out = []

    def claim(text, ok):
        out.append(f"{text}: {'holds' if ok else 'does not hold'}" if ok is not None else f"{text}: not run")

    f, v, a = ap("avpedaware", "light in view"), ap("visualnet", "light in view"), ap("audionet", "light in view")
    claim("Fusion beats each single modality in light (AV-PedAware > VisualNet and > AudioNet)",
          None if None in (f, v, a) else (f > v and f > a))
    vd, ad, fd = (ap("visualnet", "dark in view"), ap("audionet", "dark in view"),
                  ap("avpedaware", "dark in view"))
    claim("VisualNet collapses in the dark while audio-based models do not (VisualNet dark AP < half of "
          "its light AP, AudioNet and AV-PedAware dark AP above VisualNet's)",
          None if None in (vd, v, ad, fd) else (vd < 0.5 * v and ad > vd and fd > vd))
    s1 = ap("spectrogramnet", "light")
    a4 = ap("audionet", "light")
    claim("Several microphones beat one (AudioNet > SpectrogramNet, all light samples)",
          None if None in (s1, a4) else a4 > s1)
    na, full = ap("avpedaware-noattn", "light in view"), f
    claim("Attention helps (with segmentation: attention > concatenation)",
          None if None in (na, full) else full > na)
    ns = ap("avpedaware-noseg", "light in view")
    claim("The auxiliary segmentation task helps (with attention: seg > no seg)",
          None if None in (ns, full) else full > ns)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=None, help="an avsim dataset (or --generate)")
    ap.add_argument("--generate", action="store_true", help="generate the dataset into OUT/data first")
    ap.add_argument("--people", type=int, default=9)
    ap.add_argument("--minutes", type=float, default=6.0)
    ap.add_argument("--gen-set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                    help="extra avsim generate --set overrides (default: only the frames samples use, "
                         "camera 640x360, LIDAR off)")
    ap.add_argument("--out", required=True, help="report folder (runs, feature cache, report.md)")
    ap.add_argument("--settings", choices=sorted(SETTINGS), default="cpu")
    ap.add_argument("--epochs", type=int, default=None)
    ap.add_argument("--lr", type=float, default=None, help="Adam learning rate (default per settings; paper 1e-4)")
    ap.add_argument("--gcc", action="store_true", help="also the opt-in GCC-PHAT runs (not the paper's)")
    ap.add_argument("--backbone-weights", default=None, help="imagenet | none | PATH (default per settings)")
    ap.add_argument("--max-samples", type=int, default=None)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--finetune-visualnet", action="store_true")
    ap.add_argument("--only", default=None, help="comma-separated run ids")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    out = Path(args.out)
    try:
        data = Path(args.data) if args.data else None
        if args.generate:
            data = out / "data"
            sets = args.gen_set or ["samples.sensors=samples", "camera.width_px=640", "camera.height_px=360",
                                    "lidar.enabled=false"]
            cmd = [sys.executable, "-m", "avsim", "generate", "--people", str(args.people), "--minutes",
                   str(args.minutes), "--seed", str(args.seed), "--out", str(data),
                   *(["--resume"] if data.exists() else []), *functools.reduce(operator.iadd, (["--set", s] for s in sets), [])]
            if subprocess.run(cmd, check=False).returncode != 0:
                raise ConfigError("dataset generation failed (see above)")
        if data is None:
            raise ConfigError("--data DIR or --generate is required")
        res = run_all(data, out, args.settings, epochs=args.epochs, backbone_weights=args.backbone_weights,
                      max_samples=args.max_samples, threads=args.threads,
                      finetune_visualnet=args.finetune_visualnet,
                      only=args.only.split(",") if args.only else None, seed=args.seed, lr=args.lr, gcc=args.gcc,
                      progress=not args.quiet)
    except ConfigError as exc:
        print(f"paper_tables: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {out / 'report.md'} ({len(res['runs'])} runs)")
    return 0


__all__ = ["findings", "main", "report", "run_all", "runs"]

if __name__ == "__main__":
    sys.exit(main())
