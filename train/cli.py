"""``avsim train`` and ``avsim eval``: a thin layer over :func:`avsim.train.loop.train` and
:func:`avsim.train.evaluate.evaluate`. The lead's ``avsim/cli.py`` calls :func:`add_parsers`."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from avsim.config import ConfigError
from avsim.dataset import MANIFEST

from .settings import BACKBONE_NAMES, BOX_LOSSES, D_TARGETS, SCHEDULES, SETTINGS, WEIGHTS, settings

MODEL_NAMES = ("avpedaware", "visualnet", "audionet", "spectrogramnet", "vssdl")


def _size(text: str) -> tuple[int, int]:
    parts = text.lower().replace("x", ",").split(",")
    try:
        vals = tuple(int(p) for p in parts if p.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a size like 256 or 64x32") from None
    if len(vals) == 1:
        vals = vals * 2
    if len(vals) != 2 or min(vals) < 8 or max(vals) > 2048:
        raise argparse.ArgumentTypeError(f"{text!r}: a size needs 1 or 2 values in 8 … 2048")
    return vals


def _floats(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of numbers") from None


def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of integers") from None


def add_train_arguments(t: argparse.ArgumentParser) -> None:
    t.add_argument("--data", required=True, help="avsim dataset folder")
    t.add_argument("--model", default="avpedaware", choices=MODEL_NAMES)
    t.add_argument("--out", default=None, help="run folder for checkpoints (default runs/MODEL)")
    t.add_argument("--settings", default="paper", choices=tuple(SETTINGS),
                   help="defaults for everything below (paper: ResNet50 ImageNet frozen, 256 px, 50 epochs, "
                        "for a GPU; cpu: a small CNN trained from scratch, 96x160 px, batch 16, 16 epochs, cosine "
                        "schedule, for 2 CPU cores; tiny: a smoke test); flags given override them")
    t.add_argument("--label", choices=("pedestrian", "tight"), default="pedestrian",
                   help="the box to learn: pedestrian (pelvis-centred, slowly changing size; samples.csv "
                        "ped_*) or tight (the body's instantaneous tight box, x … yaw)")
    t.add_argument("--epochs", type=int, default=None)
    t.add_argument("--batch-size", type=int, default=None)
    t.add_argument("--lr", type=float, default=None, help="peak learning rate")
    t.add_argument("--visual-lr", type=float, default=None,
                   help="peak learning rate of the visual branch and the D̂ head (default: the setting's, else --lr)")
    t.add_argument("--schedule", choices=SCHEDULES, default=None,
                   help="constant (the paper's) or cosine (linear warm-up, cosine decay)")
    t.add_argument("--warmup-epochs", type=float, default=None)
    t.add_argument("--weight-decay", type=float, default=0.0, help="AdamW weight decay (0: Adam)")
    t.add_argument("--ema", type=float, default=None, metavar="DECAY",
                   help="keep an exponential moving average of the weights with this decay per step (e.g. "
                        "0.998; 0: none); evaluation and --init then use the averaged weights")
    t.add_argument("--amp", action="store_const", const=True, default=None,
                   help="bfloat16 autocast on a GPU (the paper setting's default there)")
    t.add_argument("--lambda-det", type=float, default=0.3, help="λ1, weight of the in-view loss Ld")
    t.add_argument("--lambda-seg", type=float, default=0.3, help="λ2, weight of the segmentation loss Ls")
    t.add_argument("--box-loss", choices=BOX_LOSSES, default=None,
                   help="mse (the paper's), l1 (the released code's), scaled (MSE of standardised box values, "
                        "the yaw's error wrapped) or corners (mean squared distance of the 8 corners, m², centre, "
                        "size and yaw each against the truth for the rest; yaw or its reverse); default: the "
                        "setting's")
    t.add_argument("--seg-class-weights", type=_floats, default=None, metavar="W0,W1",
                   help="segmentation CE class weights (released code: 1,3; default unweighted)")
    t.add_argument("--no-attention", action="store_true", help="fuse by concatenation + FC (ablation)")
    t.add_argument("--no-seg", action="store_true", help="drop the auxiliary segmentation head (ablation)")
    t.add_argument("--mics", type=_ints, default=None,
                   help="microphones used, e.g. 0,1,2,3 (default: 0 for spectrogramnet, else every mic of the data)")
    t.add_argument("--gcc", action="store_true",
                   help="opt-in, not the paper's input: add a GCC-PHAT channel per mic pair (inter-mic delay)")
    t.add_argument("--no-audio-bn", action="store_true",
                   help="no BatchNorm after the audio branch's time/frequency convs (the paper's text has none)")
    t.add_argument("--n-mels", type=int, default=64)
    t.add_argument("--spec-norm", choices=("global", "row"), default="global",
                   help="spectrogram standardisation: one mean/std (global) or per mic and mel row")
    t.add_argument("--spec-size", type=_size, default=None, help="spectrogram input size (paper 256)")
    t.add_argument("--image-size", type=_size, default=None, help="image input size, H or HxW (paper 256)")
    t.add_argument("--seg-size", type=int, default=None, help="segmentation output resolution px (paper 256)")
    t.add_argument("--seg-upsample", choices=("nearest", "bilinear"), default=None)
    t.add_argument("--kernels", type=int, default=None, help="filters per time/frequency kernel scale")
    t.add_argument("--scales", type=_ints, default=(3, 5), help="time/frequency kernel extents (default 3,5)")
    t.add_argument("--feature-dim", type=int, default=None)
    t.add_argument("--backbone", choices=BACKBONE_NAMES, default=None)
    t.add_argument("--backbone-weights", default=None, choices=("imagenet", "none"),
                   help="imagenet: torchvision's ImageNet weights (ResNets); none: random init (train from scratch)")
    t.add_argument("--weights", default=None, metavar="PATH", help="backbone state dict file instead")
    t.add_argument("--finetune-backbone", action="store_const", const=True, default=None,
                   help="train the backbone (paper: frozen; cpu: trained)")
    t.add_argument("--freeze-backbone", dest="finetune_backbone", action="store_const", const=False,
                   help="keep the backbone frozen (cached features)")
    t.add_argument("--no-cache", action="store_true", help="do not cache frozen-backbone features")
    t.add_argument("--cache-dir", default=None, help="feature cache (default DATA/.cache/train-features)")
    t.add_argument("--dark-prob", type=float, default=0.5, help="probability of darkening a training image")
    t.add_argument("--dark-min", type=float, default=0.02, help="darkest factor (uncached: log-uniform to 1)")
    t.add_argument("--dark-levels", type=_floats, default=(0.5, 0.2, 0.05, 0.02),
                   help="darkening factors cached for a frozen backbone")
    t.add_argument("--eval-dark-factor", type=float, default=0.02)
    t.add_argument("--d-target", choices=D_TARGETS, default=None,
                   help="the in-view label D: in-view (the walker is in the camera's view; default) or visible "
                        "(and the image is not dark: the paper's person-detector pseudo-label)")
    t.add_argument("--max-samples", type=int, default=None, help="use at most N samples per split")
    t.add_argument("--sessions", type=int, default=None, metavar="N",
                   help="use only the dataset's first N sessions (e.g. how much target data is needed)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--workers", type=int, default=0, help="DataLoader worker processes")
    t.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    t.add_argument("--device", default="auto", help="auto (GPU when present), cpu, cuda, cuda:1 …")
    t.add_argument("--resume", action="store_true", help="continue OUT/last.pt")
    t.add_argument("--init", default=None, metavar="CHECKPOINT", help="start from these weights (fine-tune)")
    t.add_argument("--quiet", action="store_true", help="no progress bar (one JSON line per epoch)")


def config_from_args(args: argparse.Namespace):
    """A :class:`TrainConfig` from the parsed flags: the ``--settings`` preset, then the flags given."""
    import dataclasses

    from .data import DataConfig
    from .loop import TrainConfig
    from .models import ModelConfig, paper_defaults

    preset = settings(args.settings)

    def pick(names, section: str, config) -> dict:
        """Each field: the flag when given, else the preset's value, else the config class's default."""
        default = {f.name: f.default for f in dataclasses.fields(config)}
        return {k: getattr(args, k) if getattr(args, k) is not None else preset[section].get(k, default[k])
                for k in names}

    over = pick(("spec_size", "image_size", "seg_size", "seg_upsample", "kernels", "feature_dim", "backbone",
                 "backbone_weights", "finetune_backbone"), "model", ModelConfig)
    if args.weights:
        over["backbone_weights"] = args.weights
    train_kw = pick(("epochs", "batch_size", "lr", "visual_lr", "schedule", "warmup_epochs", "amp", "ema", "box_loss"),
                    "train", TrainConfig)
    for name, lo, hi in (("epochs", 1, 100000), ("batch_size", 1, 65536)):
        if not lo <= train_kw[name] <= hi:
            raise ConfigError(f"--{name.replace('_', '-')}: {train_kw[name]} is outside {lo} … {hi}")
    for name, v, lo, hi in (("n_mels", args.n_mels, 8, 512), ("seg_size", over["seg_size"], 8, 1024),
                            ("kernels", over["kernels"], 1, 1024), ("feature_dim", over["feature_dim"], 8, 8192)):
        if not lo <= v <= hi:
            raise ConfigError(f"--{name.replace('_', '-')}: {v} is outside {lo} … {hi}")
    for name in ("lr", "visual_lr"):
        if train_kw[name] is not None and not train_kw[name] > 0:
            raise ConfigError(f"--{name.replace('_', '-')}: {train_kw[name]} must be positive")
    if not 0 <= train_kw["warmup_epochs"] <= train_kw["epochs"]:
        raise ConfigError(f"--warmup-epochs: {train_kw['warmup_epochs']} is outside 0 … --epochs")
    if not (train_kw["ema"] == 0 or 0 < train_kw["ema"] < 1):
        raise ConfigError(f"--ema: {train_kw['ema']} is not 0 (none) or a decay in (0, 1), e.g. 0.998")
    if not args.weight_decay >= 0:
        raise ConfigError(f"--weight-decay: {args.weight_decay} must be ≥ 0")
    if not 0 <= args.dark_prob <= 1:
        raise ConfigError(f"--dark-prob: {args.dark_prob} is outside 0 … 1")
    if not all(0 < v <= 1 for v in (*args.dark_levels, args.dark_min, args.eval_dark_factor)):
        raise ConfigError("--dark-levels / --dark-min / --eval-dark-factor: factors must be in (0, 1]")
    if args.data and not Path(args.data).is_dir():
        raise ConfigError(f"--data: {args.data} is not a folder")
    over.update(attention=not args.no_attention, gcc=args.gcc, audio_bn=not args.no_audio_bn)
    if args.no_seg:
        over["seg"] = False
    if args.mics is not None:
        over["mics"] = args.mics
    mcfg = paper_defaults(args.model, **over)
    dcfg = DataConfig(**{**preset["data"], "label": args.label, "n_mels": args.n_mels, "spec_norm": args.spec_norm,
                         "dark_prob": args.dark_prob, "dark_min": args.dark_min, "dark_levels": args.dark_levels,
                         **pick(("d_target",), "data", DataConfig)})
    return TrainConfig(data=args.data, out=args.out or f"runs/{args.model}", **train_kw,
                       weight_decay=args.weight_decay, lambda_det=args.lambda_det,
                       lambda_seg=args.lambda_seg,
                       seg_class_weights=args.seg_class_weights, seed=args.seed, cache=not args.no_cache,
                       cache_dir=args.cache_dir, eval_dark_factor=args.eval_dark_factor,
                       max_samples=args.max_samples, sessions=args.sessions, workers=args.workers,
                       device=args.device, resume=args.resume, init=args.init, threads=args.threads, model=mcfg, data_cfg=dcfg)


def _need_torch() -> None:
    try:
        import torch  # noqa: F401
        import torchvision  # noqa: F401
    except ImportError as exc:
        raise ConfigError(f"avsim train/eval need torch and torchvision ({exc}); "
                          "install them with: pip install 'avsim[train]'") from None


def _train(args: argparse.Namespace) -> int:
    _need_torch()
    from .loop import train

    tc = config_from_args(args)
    res = train(tc, progress=not args.quiet)
    if int(os.environ.get("RANK", "0")) != 0:  # under torchrun only rank 0 reports
        return 0
    last = res["history"][-1] if res["history"] else {}
    msg = f"checkpoint {res['checkpoint']}"
    if "val_centre_err_m" in last:
        msg += f"  (epoch {last['epoch']}: val loss {last['val_paper']:.4f}, centre error {last['val_centre_err_m']:.3f} m)"
    print(msg)
    return 0


def parse_suites(values: list[str]) -> list[tuple[str | None, Path]]:
    """``--data`` values (``DIR`` or ``NAME=DIR``) → [(name or None, folder)]; a value that is itself an
    existing folder is a folder even when it contains "="."""
    out = []
    for v in values:
        name, path = None, v
        if "=" in v and not Path(v).is_dir():
            name, path = v.split("=", 1)
            if not name.strip():
                raise ConfigError(f"--data: {v!r} has an empty suite name (use NAME=DIR or DIR)")
        if not Path(path).is_dir():
            raise ConfigError(f"--data: {path} is not a folder")
        out.append((name, Path(path)))
    return out


def suite_name(path: Path) -> str:
    """A dataset's suite name: the scene of its ``dataset.json`` (``scene``), else its folder name."""
    import json

    try:
        scene = json.loads((path / MANIFEST).read_text()).get("scene")
    except (OSError, ValueError):
        scene = None
    return str(scene) if scene else path.resolve().name


def _eval(args: argparse.Namespace) -> int:
    _need_torch()
    from .evaluate import evaluate, format_table, to_json

    if args.split not in ("train", "val", "all"):
        raise ConfigError(f"--split: {args.split!r} is not train, val or all")
    if not 0 < args.dark_factor <= 1:
        raise ConfigError(f"--dark-factor: {args.dark_factor} is outside (0, 1]")
    suites = parse_suites(args.data)
    names: list[str] = []
    for given, path in suites:  # scene names, made unique by the folder name, then refused
        name = given or suite_name(path)
        if name in names and not given:
            name = path.resolve().name
        if name in names:
            raise ConfigError(f"--data: suite name {name!r} is used twice; name them with NAME=DIR")
        names.append(name)
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    results = {}
    for name, (_, path) in zip(names, suites):
        res = evaluate(args.checkpoint, path, split=None if args.split == "all" else args.split,
                       dark_factor=args.dark_factor, batch_size=args.batch_size, cache=not args.no_cache,
                       cache_dir=args.cache_dir, max_samples=args.max_samples, device=args.device,
                       label=args.label, keep_predictions=bool(args.scores), weights=args.weights)
        if args.scores:
            import avsim

            from . import scores

            scores.save(Path(args.scores) / f"{name}.npz",
                        scores.from_evaluation(res.pop("predictions"), avsim.open(path).sessions))
        res["suite"] = name
        if res["split"] is None:
            res["split"] = "all"
        results[name] = res
    # one dataset: its result as before; several: {suite name: result}
    text = to_json(results[names[0]] if len(names) == 1 else results)
    tables = "\n\n".join(f"== suite {n} ({results[n]['data']})\n" + format_table(results[n]) for n in names)
    if args.json == "-":
        print(text)
    else:
        if args.json:
            Path(args.json).write_text(text + "\n")
        print(tables)
    return 0


def add_parsers(subparsers) -> None:
    """Register ``train`` and ``eval`` on an argparse subparsers object (each sets ``func``)."""
    t = subparsers.add_parser("train", help="train the audio-visual student (or a baseline)")
    add_train_arguments(t)
    t.set_defaults(func=_train)

    e = subparsers.add_parser("eval", help="evaluate a checkpoint: AP, Dx, Dy in light/dark, in/out of view")
    e.add_argument("--checkpoint", required=True)
    e.add_argument("--data", required=True, action="append", metavar="[NAME=]DIR",
                   help="dataset folder; repeat for several suites (each gets its own table; JSON keyed "
                        "by suite: NAME, else the dataset's scene, else the folder name)")
    e.add_argument("--split", default="val", help="val (default), train or all")
    e.add_argument("--json", nargs="?", const="-", default=None, metavar="PATH",
                   help="print JSON (or write it to PATH and print the table)")
    e.add_argument("--dark-factor", type=float, default=0.02,
                   help="synthetic darkness when the dataset has no dark sessions")
    e.add_argument("--label", choices=("pedestrian", "tight"), default=None,
                   help="score against this box (default: the one the checkpoint learned)")
    e.add_argument("--scores", default=None, metavar="DIR",
                   help="also write each suite's per-sample scores (both label boxes) to DIR/SUITE.npz, "
                        "for intervals (avsim.train.scores, avsim.train.stats)")
    e.add_argument("--weights", choices=WEIGHTS, default="auto",
                   help="the checkpoint's trained weights (live) or their moving average (ema; kept with "
                        "train --ema); auto: the average when there is one")
    e.add_argument("--batch-size", type=int, default=32)
    e.add_argument("--no-cache", action="store_true")
    e.add_argument("--cache-dir", default=None)
    e.add_argument("--max-samples", type=int, default=None)
    e.add_argument("--threads", type=int, default=None)
    e.add_argument("--device", default="auto")
    e.set_defaults(func=_eval)
