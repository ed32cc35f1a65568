"""Training: config → data → model → loop → checkpoints that carry their configs.

``train(TrainConfig(...))`` reads top to bottom: devices and seeds, configs (from a checkpoint when
resuming), datasets and the spectrogram standardisation, model (``init`` weights), the frozen-backbone
feature cache, Adam, the epoch loop with a progress bar, a checkpoint after every epoch.
Multi-GPU: run under ``torchrun --nproc-per-node N -m avsim train …``; each rank trains a shard
(DistributedSampler) of the data with DistributedDataParallel, rank 0 writes checkpoints.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from avsim.config import ConfigError, DatasetError

from .data import AVSamples, DataConfig, FeatureCache
from .losses import student_loss
from .models import ModelConfig, build_model, trainable_parameters
from .settings import BOX_LOSSES, SCHEDULES, WEIGHTS

CHECKPOINT_VERSION = 1


@dataclass
class TrainConfig:
    """A training run (paper defaults: Adam 1e-4, batch 16, 50 epochs, λ1 = λ2 = 0.3)."""

    data: str = ""
    out: str = "runs/avpedaware"
    epochs: int = 50
    batch_size: int = 16
    lr: float = 1e-4
    visual_lr: float | None = None       # peak learning rate of the visual branch and the D̂ head (None: lr)
    schedule: str = "constant"           # "constant" (the paper's) | "cosine": linear warm-up, cosine decay
    warmup_epochs: float = 0.0           # cosine: epochs of linear warm-up from lr / 10
    weight_decay: float = 0.0            # AdamW's decoupled weight decay (0: plain Adam, the paper's)
    ema: float = 0.0                     # decay per step of an exponential moving average of the weights
                                         # (0: none); evaluation then uses the averaged weights
    amp: bool = False                    # bfloat16 autocast on a GPU (ignored on a CPU)
    lambda_det: float = 0.3
    lambda_seg: float = 0.3
    box_loss: str = "mse"                # "mse" (the paper's) | "l1" (the released code's) | "scaled":
                                         # standardised box values (their spread over the training targets)
                                         # | "corners": mean squared corner distance (m², disentangled)
    seg_class_weights: tuple[float, float] | None = None
    seed: int = 0
    cache: bool = True                   # cache frozen-backbone features (when the backbone is frozen)
    cache_dir: str | None = None         # default: <data>/.cache/train-features
    eval_dark_factor: float = 0.02       # synthetic darkness for evaluation (also cached)
    max_samples: int | None = None
    sessions: int | None = None          # train and validate on the dataset's first N sessions only
    val: bool = True                     # validation loss after each epoch
    workers: int = 0
    device: str = "auto"
    resume: bool = False
    init: str | None = None              # checkpoint whose weights start this run (fine-tuning)
    threads: int | None = None
    model: ModelConfig = field(default_factory=ModelConfig)
    data_cfg: DataConfig = field(default_factory=DataConfig)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _tuplify(d: dict) -> dict:
    return {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}


def data_config_from(d: dict) -> DataConfig:
    names = {f.name for f in dataclasses.fields(DataConfig)}
    d = {"label": "tight", **d}  # checkpoints from before pedestrian boxes were trained on the tight box
    return DataConfig(**{k: v for k, v in _tuplify(d).items() if k in names})


def lr_factor(schedule: str, step: int, total: int, warmup: int = 0) -> float:
    """The learning rate at optimiser step ``step`` of ``total``, as a share of the peak rate.

    ``cosine``: linear from 0.1 to 1 over ``warmup`` steps, then half a cosine down to 0.01 at ``total``.
    A pure function of the step, so a resumed run continues on the same curve."""
    if schedule == "constant":
        return 1.0
    if schedule != "cosine":
        raise ConfigError(f"schedule: {schedule!r} is not one of {', '.join(SCHEDULES)}")
    if step < warmup:
        return 0.1 + 0.9 * step / warmup
    frac = min(1.0, (step - warmup) / max(1, total - warmup))
    return 0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * frac))


def parameter_groups(model, lr: float, visual_lr: float | None = None) -> list[dict]:
    """Adam's parameter groups, each with its ``peak_lr`` (the schedule scales it): the trainable parameters
    at ``lr``, or with ``visual_lr`` the visual branch (backbone included) and the D̂ head at ``visual_lr``
    and the rest at ``lr``. A backbone trained from scratch at 1e-3 stalls for epochs before it tells
    images apart (its D̂ at the in-view prior), at 1e-4 it starts at once, while the audio branch and the
    box head learn fastest at 1e-3 (``train/experiments/visual_lr_*.md``)."""
    params = trainable_parameters(model)
    if visual_lr is None or model.visual is None:
        return [{"params": params, "peak_lr": lr}]
    visual = {id(p) for m in (model.visual, model.detect) for p in m.parameters()}
    return [{"params": [p for p in params if id(p) not in visual], "peak_lr": lr},
            {"params": [p for p in params if id(p) in visual], "peak_lr": visual_lr}]


def pick_device(name: str = "auto") -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        return torch.device(name)
    except RuntimeError as exc:
        raise ConfigError(f"--device: {exc}") from None


def load_checkpoint(path: str | Path) -> dict:
    """A checkpoint dict (weights_only: nothing but tensors and plain data is unpickled)."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"checkpoint: {path} is not a file")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        first = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
        raise DatasetError(f"checkpoint: cannot read {path} ({first})") from None
    if not isinstance(ck, dict) or "model_config" not in ck or "state_dict" not in ck:
        raise DatasetError(f"checkpoint: {path} is not an avsim.train checkpoint")
    return ck


def checkpoint_weights(ck: dict, weights: str = "auto") -> dict:
    """The state dict of ``weights`` (:data:`WEIGHTS`) in a checkpoint."""
    if weights not in WEIGHTS:
        raise ConfigError(f"--weights: {weights!r} is not one of {', '.join(WEIGHTS)}")
    if weights == "ema" and "ema_state_dict" not in ck:
        raise DatasetError("--weights ema: the checkpoint holds no moving average (trained without --ema)")
    return ck["state_dict"] if weights_used(ck, weights) == "live" else _averaged_weights(ck["ema_state_dict"])


def weights_used(ck: dict, weights: str = "auto") -> str:
    """"live" or "ema": what ``weights`` means for this checkpoint (auto: the average when it has one)."""
    return "ema" if weights != "live" and "ema_state_dict" in ck else "live"


def model_from_checkpoint(ck: dict, weights: str = "auto"):
    """(model with the checkpoint's ``weights``, ModelConfig, DataConfig). No weights are downloaded."""
    state = checkpoint_weights(ck, weights)
    mcfg = ModelConfig.from_dict(dict(ck["model_config"], backbone_weights="none"))
    model = build_model(mcfg)
    model.load_state_dict(state)
    return model, mcfg, data_config_from(ck["data_config"])


def _averaged_weights(ema_state: dict) -> dict:
    """The model's state dict inside an ``AveragedModel``'s (its ``module.`` entries)."""
    return {k[len("module."):]: v for k, v in ema_state.items() if k.startswith("module.")}


def moving_average(model, decay: float):
    """An exponential moving average of ``model``'s parameters and buffers (batch-norm statistics
    included), updated by ``.update_parameters(model)`` after each optimiser step."""
    from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

    if not 0.0 < decay < 1.0:
        raise ConfigError(f"--ema: {decay} is not a decay in (0, 1) (e.g. 0.998)")
    return AveragedModel(model, multi_avg_fn=get_ema_multi_avg_fn(decay), use_buffers=True)


def data_config_for(mcfg: ModelConfig, base: DataConfig) -> DataConfig:
    return dataclasses.replace(base, mics=mcfg.mics, gcc=mcfg.gcc, spec_size=mcfg.spec_size, image_size=mcfg.image_size,
                               seg_size=mcfg.seg_size)


def make_cache(tc: TrainConfig, mcfg: ModelConfig, root: Path, backbone=None) -> FeatureCache | None:
    """The feature cache for a frozen backbone (None when the backbone trains or caching is off).

    Keyed by backbone, weights and a fingerprint of the backbone's actual tensors, so different
    weights never share features."""
    if not (tc.cache and mcfg.uses_image and not mcfg.finetune_backbone):
        return None
    tag = mcfg.backbone_weights if mcfg.backbone_weights in ("imagenet", "none") else "file"
    if backbone is not None:
        tag += "-" + backbone.fingerprint()
    return FeatureCache(Path(tc.cache_dir) if tc.cache_dir else root / ".cache" / "train-features",
                        mcfg.backbone, tag, mcfg.image_size)


def _progress_bar(enabled: bool):
    if not enabled:
        return None
    from avsim.progress import rich_bar

    return rich_bar("", info=True)


def to_device(batch: dict, device) -> dict:
    return {k: v.to(device, non_blocking=True) if torch.is_tensor(v) else v for k, v in batch.items()}


@dataclass
class _Start:
    """Where a run starts: its configs and the checkpoint it continues (``resumed``: its own configs, epoch and
    history) or starts its weights from (``init``)."""

    mcfg: ModelConfig
    dcfg: DataConfig
    epoch: int = 0
    history: list = field(default_factory=list)
    resumed: dict | None = None
    init: dict | None = None


def _start(tc: TrainConfig, last: Path) -> _Start:
    """The configs: a resumed run's own, else the config's; an ``init`` checkpoint's spectrogram (and, with
    the same input, GCC) standardisation unless the config has its own."""
    if tc.box_loss not in BOX_LOSSES:
        raise ConfigError(f"box_loss: {tc.box_loss!r} is not one of {', '.join(BOX_LOSSES)}")
    if tc.resume:
        if not last.is_file():
            raise ConfigError(f"--resume: {last} does not exist")
        ck = load_checkpoint(last)
        return _Start(ModelConfig.from_dict(ck["model_config"]), data_config_from(ck["data_config"]),
                      int(ck["epoch"]), list(ck.get("history", [])), resumed=ck)
    start = _Start(tc.model, data_config_for(tc.model, tc.data_cfg))
    if tc.init:
        start.init = load_checkpoint(tc.init)
        if start.dcfg.spec_mean_db is None:
            src, own = data_config_from(start.init["data_config"]), start.dcfg
            same = src.gcc == own.gcc
            start.dcfg = dataclasses.replace(own, spec_mean_db=src.spec_mean_db, spec_std_db=src.spec_std_db,
                                             gcc_mean=src.gcc_mean if same else None,
                                             gcc_std=src.gcc_std if same else None)
    return start


def _datasets(tc: TrainConfig, start: _Start) -> tuple[AVSamples, AVSamples | None, ModelConfig, DataConfig]:
    """(train set, val set or None, model config, data config), the configs completed from the training data:
    its mics, the spectrogram and GCC standardisation, the box standardisation (``box_loss="scaled"``, or the
    ``init`` checkpoint's, whose box head needs it)."""
    mcfg, dcfg = start.mcfg, start.dcfg
    need_img, need_mask = mcfg.uses_image, mcfg.uses_seg
    train_ds = AVSamples(Path(tc.data), "train", dcfg, need_image=need_img, need_mask=need_mask, augment=True,
                         seed=tc.seed, max_samples=tc.max_samples, sessions=tc.sessions)
    dcfg = train_ds.cfg  # the mics resolved against the data: () becomes every mic of the array
    mcfg = dataclasses.replace(mcfg, mics=dcfg.mics)
    if dcfg.spec_mean_db is None:
        m, s = train_ds.spec_stats()
        dcfg = dataclasses.replace(dcfg, spec_mean_db=m, spec_std_db=s)
        train_ds.cfg = dcfg
    src = ModelConfig.from_dict(start.init["model_config"]) if start.init is not None else None
    if src is not None and src.box_scale and not mcfg.box_scale:
        mcfg = dataclasses.replace(mcfg, box_mean=src.box_mean, box_scale=src.box_scale)
    if tc.box_loss == "scaled" and not mcfg.box_scale:
        bm, bs = train_ds.box_stats()
        mcfg = dataclasses.replace(mcfg, box_mean=tuple(bm), box_scale=tuple(bs))
    if dcfg.gcc and dcfg.gcc_mean is None:
        gm, gs = train_ds.gcc_stats()
        dcfg = dataclasses.replace(dcfg, gcc_mean=gm, gcc_std=gs)
        train_ds.cfg = dcfg
    val_ds = None
    if tc.val:
        try:
            val_ds = AVSamples(train_ds.ds, "val", dcfg, need_image=need_img, need_mask=need_mask,
                               max_samples=tc.max_samples, sessions=tc.sessions)
        except ConfigError:
            val_ds = None
    return train_ds, val_ds, mcfg, dcfg


def _model(tc: TrainConfig, start: _Start, mcfg: ModelConfig, device, log):
    """(model on ``device``, its moving average or None): the resumed run's weights, or the ``init``
    checkpoint's tensors that fit, or a new model (``mcfg``'s backbone weights)."""
    reuse = start.resumed is not None or start.init is not None
    model = build_model(dataclasses.replace(mcfg, backbone_weights="none") if reuse else mcfg)
    if start.resumed is not None:
        model.load_state_dict(start.resumed["state_dict"])
    elif start.init is not None:
        own = model.state_dict()
        src = {k: v for k, v in checkpoint_weights(start.init).items() if k in own and own[k].shape == v.shape}
        model.load_state_dict(src, strict=False)
        log(f"--init: {len(src)}/{len(own)} tensors from {tc.init}")
    model.to(device)
    ema = moving_average(model, tc.ema) if tc.ema else None
    if ema is not None and start.resumed is not None and "ema_state_dict" in start.resumed:
        ema.load_state_dict(start.resumed["ema_state_dict"])
    return model, ema


def _fill_features(tc: TrainConfig, mcfg: ModelConfig, model, train_ds: AVSamples, val_ds: AVSamples | None,
                   device, show: bool, rank: int, ddp: bool) -> None:
    """A frozen backbone's outputs cached for every training image at each darkening level (and the val images
    light and at the evaluation's darkness), and both datasets reading them; nothing for a trained backbone."""
    cache = make_cache(tc, mcfg, Path(tc.data), model.visual.backbone if mcfg.uses_image else None)
    if cache is None:
        return
    from .features import fill_cache

    train_ds.cache = cache
    levels = sorted({1.0, *map(float, train_ds.cfg.dark_levels)}, reverse=True)
    bar = _progress_bar(show)
    task = None
    if bar:
        bar.start()
        task = bar.add_task("backbone features", total=0, info="")
    cb = (lambda d, n: bar.update(task, completed=d, total=n)) if bar else None
    if rank == 0:
        fill_cache([train_ds], model.visual.backbone, cache, levels, device=device, progress=cb)
        if val_ds is not None:
            fill_cache([val_ds], model.visual.backbone, cache, [1.0, tc.eval_dark_factor], device=device, progress=cb)
    if bar:
        bar.stop()
    if ddp:
        torch.distributed.barrier()
    if val_ds is not None:
        val_ds.cache = cache


def _optimizer(tc: TrainConfig, model, resumed: dict | None, last: Path):
    """Adam (AdamW with weight decay) over :func:`parameter_groups`; a resumed run's state put back."""
    groups = parameter_groups(model, tc.lr, tc.visual_lr)
    opt = (torch.optim.AdamW(groups, lr=tc.lr, weight_decay=tc.weight_decay) if tc.weight_decay > 0
           else torch.optim.Adam(groups, lr=tc.lr))
    if resumed is not None and "optimizer" in resumed:
        if len(resumed["optimizer"]["param_groups"]) != len(groups):
            raise ConfigError(f"--resume: {last} was trained with{'out' if len(groups) > 1 else ''} --visual-lr; "
                              "resume it with the flags it was started with")
        opt.load_state_dict(resumed["optimizer"])
        for group, mine in zip(opt.param_groups, groups):  # a checkpoint from before peak_lr has none
            group["peak_lr"] = mine["peak_lr"]
    return opt


def train(tc: TrainConfig, progress: bool = True, log=print) -> dict:
    """Train one student; returns {"checkpoint": path, "history": [per-epoch dicts]}."""
    rank, ddp, device = _processes(tc)
    torch.manual_seed(tc.seed + rank)
    out = Path(tc.out)
    last = out / "last.pt"

    # --- configs (a resumed run continues with its own), data, model, features, optimiser ----------
    start = _start(tc, last)
    start_epoch, history, ck = start.epoch, start.history, start.resumed
    train_ds, val_ds, mcfg, dcfg = _datasets(tc, start)
    model, ema = _model(tc, start, mcfg, device, log)
    _fill_features(tc, mcfg, model, train_ds, val_ds, device, progress and rank == 0, rank, ddp)
    opt = _optimizer(tc, model, ck, last)
    net = model
    if ddp:
        net = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None)
    g = torch.Generator().manual_seed(tc.seed)
    if ck is not None and "rng" in ck:  # the shuffle and dropout continue where the run stopped
        g.set_state(ck["rng"]["loader"])
        torch.set_rng_state(ck["rng"]["torch"])
    sampler: torch.utils.data.distributed.DistributedSampler | None = (
        torch.utils.data.distributed.DistributedSampler(train_ds, seed=tc.seed) if ddp else None)
    loader = torch.utils.data.DataLoader(train_ds, batch_size=tc.batch_size, shuffle=sampler is None,
                                         sampler=sampler, generator=g, num_workers=tc.workers,
                                         drop_last=len(train_ds) > tc.batch_size,
                                         pin_memory=device.type == "cuda")
    loss_kw = {"lambda_det": tc.lambda_det, "lambda_seg": tc.lambda_seg, "box_loss": tc.box_loss,
               "seg_class_weights": tc.seg_class_weights, "box_scale": model.box_scale}

    # --- loop --------------------------------------------------------------------------------------
    bar = _progress_bar(progress and rank == 0)
    if bar:
        bar.start()
    try:
        for epoch in range(start_epoch, tc.epochs):
            train_ds.set_epoch(epoch)
            if sampler is not None:
                sampler.set_epoch(epoch)
            t0 = time.perf_counter()
            sums, n_seen = _epoch(net, model, ema, opt, loader, epoch, tc, device, loss_kw, bar)
            dt = time.perf_counter() - t0
            rec = {"epoch": epoch + 1, "samples_per_s": n_seen / max(dt, 1e-9), "lr": opt.param_groups[0]["lr"],
                   **{f"train_{k}": v / max(n_seen, 1) for k, v in sums.items()}}
            if val_ds is not None and rank == 0:
                rec.update(validate(model if ema is None else ema.module, val_ds, device, tc.batch_size, loss_kw))
            history.append(rec)
            if rank == 0:
                save_checkpoint(out, model, opt, mcfg, dcfg, tc, epoch + 1, history, g, ema)
            if not bar and rank == 0:
                log(json.dumps({k: round(v, 5) if isinstance(v, float) else v for k, v in rec.items()}))
    finally:
        if bar:
            bar.stop()
        if ddp:
            torch.distributed.destroy_process_group()
    if rank == 0 and not last.is_file():
        save_checkpoint(out, model, opt, mcfg, dcfg, tc, start_epoch, history, g, ema)
    return {"checkpoint": str(last), "history": history, "model": model if ema is None else ema.module,
            "data_config": dcfg}


@torch.no_grad()


def _processes(tc: TrainConfig) -> tuple[int, bool, torch.device]:
    """(rank, distributed?, device): the threads, the device and, under torchrun (WORLD_SIZE > 1), the
    process group (nccl on CUDA, else gloo)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    ddp = world > 1
    if tc.threads:
        torch.set_num_threads(int(tc.threads))
    device = pick_device(tc.device)
    if ddp:
        import torch.distributed as dist

        backend = "nccl" if device.type == "cuda" else "gloo"
        dist.init_process_group(backend)
        if device.type == "cuda":
            device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
            torch.cuda.set_device(device)
    return rank, ddp, device


def _epoch(net, model, ema, opt, loader, epoch: int, tc: TrainConfig, device, loss_kw: dict,
           bar) -> tuple[dict[str, float], int]:
    """One epoch of optimiser steps (the learning rate set per step by the schedule, bf16 autocast on
    CUDA with ``amp``, the weight average updated after each): (sample-weighted loss sums, samples seen)."""
    amp = bool(tc.amp and device.type == "cuda")
    total_steps = tc.epochs * len(loader)
    warmup_steps = round(tc.warmup_epochs * len(loader))
    task = bar.add_task(f"epoch {epoch + 1}/{tc.epochs}", total=len(loader), info="") if bar else None
    net.train()
    sums: dict[str, float] = {}
    n_seen = 0
    for step, batch in enumerate(loader, start=epoch * len(loader)):
        for group in opt.param_groups:
            group["lr"] = group["peak_lr"] * lr_factor(tc.schedule, step, total_steps, warmup_steps)
        batch = to_device(batch, device)
        with torch.autocast("cuda", dtype=torch.bfloat16, enabled=amp):
            outd = net(batch)
        losses = student_loss({k: v.float() if torch.is_tensor(v) else v for k, v in outd.items()},
                              batch, **loss_kw)
        opt.zero_grad(set_to_none=True)
        losses["total"].backward()
        opt.step()
        if ema is not None:
            ema.update_parameters(model)
        b = len(batch["box"])
        n_seen += b
        for k, v in losses.items():
            sums[k] = sums.get(k, 0.0) + float(v.detach()) * b
        if bar:
            bar.update(task, advance=1, info=f"loss {sums['paper'] / n_seen:.4f}")
    return sums, n_seen


@torch.no_grad()
def validate(model, ds: AVSamples, device, batch_size: int, loss_kw: dict) -> dict:
    """Validation losses and the mean horizontal centre error (m), without autograd."""
    model.eval()
    loader = torch.utils.data.DataLoader(ds, batch_size=batch_size, shuffle=False)
    sums: dict[str, float] = {}
    n, err = 0, 0.0
    for batch in loader:
        batch = to_device(batch, device)
        outd = model(batch)
        losses = student_loss(outd, batch, **loss_kw)
        b = len(batch["box"])
        n += b
        for k in ("paper", "box", "det", "seg"):
            sums[k] = sums.get(k, 0.0) + float(losses[k]) * b
        err += float((outd["box"][:, :2] - batch["box"][:, :2]).norm(dim=1).sum())
    return {**{f"val_{k}": v / n for k, v in sums.items()}, "val_centre_err_m": err / n}


def save_checkpoint(out: Path, model, opt, mcfg: ModelConfig, dcfg: DataConfig, tc: TrainConfig,
                    epoch: int, history: list, loader_rng: torch.Generator, ema=None) -> Path:
    """``out/last.pt`` (atomically replaced): weights, optimiser, the three configs, epoch, history, the
    moving average of the weights (``--ema``) and the random states (the loader's shuffle generator, torch's
    global one for dropout), so that ``--resume`` continues exactly as an uninterrupted run would."""
    from avsim import __version__

    out.mkdir(parents=True, exist_ok=True)
    tcd = tc.to_dict()
    tcd.pop("model")
    tcd.pop("data_cfg")
    ck = {"version": CHECKPOINT_VERSION, "avsim_version": __version__, "torch_version": str(torch.__version__),
          "model_config": mcfg.to_dict(), "data_config": dataclasses.asdict(dcfg), "train_config": tcd,
          "epoch": int(epoch), "history": _plain(history), "state_dict": model.state_dict(),
          "optimizer": opt.state_dict(),
          "rng": {"loader": loader_rng.get_state(), "torch": torch.get_rng_state()}}
    if ema is not None:
        ck["ema_state_dict"] = ema.state_dict()
    path = out / "last.pt"
    tmp = out / f".last.pt.{os.getpid()}.tmp"
    torch.save(ck, tmp)
    tmp.replace(path)
    return path


def _plain(x):
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x
