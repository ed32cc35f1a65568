"""Evaluation of a checkpoint: AP (precision–recall, confidence-ranked), the released code's rate of
frames above IoU, Dx, Dy — for light and dark, in view and out of view.

Dark: samples of dark sessions (``camera.lighting = dark``) when the dataset has any; otherwise the
light samples again with every image scaled by ``dark_factor`` (synthetic darkness, labelled so).
Audio-only models give the same numbers in both (their input does not change).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import torch

from .data import AVSamples
from .loop import (
    TrainConfig,
    load_checkpoint,
    make_cache,
    model_from_checkpoint,
    pick_device,
    to_device,
    weights_used,
)
from .metrics import IOU_THRESHOLDS, detection_metrics
from .scores import CONDITIONS, condition_mask


@torch.no_grad()
def predict(model, ds: AVSamples, device, batch_size: int = 32) -> dict[str, np.ndarray]:
    """Per-sample arrays: pred (N, 7), gt (N, 7), score (N,), d_prob (N,) or NaN, in_fov, dark (N,) bool,
    session (N,) int (index into the dataset's sessions), row (N,) its samples.csv row, t_s (N,) segment
    centre time."""
    model.eval().to(device)
    loader = torch.utils.data.DataLoader(ds, batch_size=batch_size, shuffle=False)
    parts: dict[str, list] = {k: [] for k in ("pred", "gt", "score", "d_prob", "in_fov", "dark")}
    for batch in loader:
        batch = to_device(batch, device)
        out = model(batch)
        parts["pred"].append(out["box"].float().cpu().numpy())
        parts["gt"].append(batch["box"].cpu().numpy())
        parts["score"].append(torch.sigmoid(out["score_logit"]).float().cpu().numpy())
        dp = torch.sigmoid(out["d_logit"]) if out["d_logit"] is not None else torch.full_like(
            out["score_logit"], float("nan"))
        parts["d_prob"].append(dp.float().cpu().numpy())
        parts["in_fov"].append(batch["in_fov"].cpu().numpy())
        parts["dark"].append(batch["dark"].cpu().numpy())
    out = {k: np.concatenate(v) for k, v in parts.items()}
    out["session"] = np.array([si for si, _ in ds.rows], int)
    out["row"] = np.array([r for _, r in ds.rows], int)
    out["t_s"] = np.array([ds.ds.sessions[si].samples["t_center_s"][r] for si, r in ds.rows], float)
    return out


def _metrics(p: dict, sel: np.ndarray) -> dict:
    m = detection_metrics(p["pred"][sel], p["gt"][sel], p["score"][sel])
    d = p["d_prob"][sel]
    if len(d) and np.isfinite(d).all():
        m["D_acc"] = float(np.mean((d > 0.5) == p["in_fov"][sel].astype(bool)))
    return m


def evaluate(checkpoint: str | Path, data: str | Path, *, split: str | None = "val", dark_factor: float = 0.02,
             batch_size: int = 32, cache: bool = True, cache_dir: str | None = None,
             max_samples: int | None = None, device: str = "auto", progress=None, label: str | None = None,
             keep_predictions: bool = False, weights: str = "auto") -> dict:
    """Metrics per condition: {"conditions": {name: metrics}, "dark_source", "checkpoint", "model",
    "label"}; ``label`` scores against that box ("pedestrian" / "tight"; default: the one trained on);
    ``keep_predictions`` adds "predictions": {"light": per-sample arrays (:func:`predict`),
    "dark": the same for the dark condition's samples, "dark_sel": which of those are dark}; ``weights``
    picks the checkpoint's trained weights or their moving average (:data:`avsim.train.settings.WEIGHTS`)."""
    ck = load_checkpoint(checkpoint)
    model, mcfg, dcfg = model_from_checkpoint(ck, weights)
    if label is not None:
        dcfg = dataclasses.replace(dcfg, label=label)
    dev = pick_device(device)
    need_img, need_mask = mcfg.uses_image, False
    base = AVSamples(data, split, dcfg, need_image=need_img, need_mask=need_mask, max_samples=max_samples)
    tc = TrainConfig(data=str(data), cache=cache, cache_dir=cache_dir,
                     seed=int(ck.get("train_config", {}).get("seed", 0)))
    fc = make_cache(tc, mcfg, Path(data), model.visual.backbone if mcfg.uses_image else None)
    dark_sessions = np.array([base.session_dark(si) for si, _ in base.rows])
    synthetic = not dark_sessions.any()
    if fc is not None:
        from .features import fill_cache

        levels = [1.0, dark_factor] if synthetic else [1.0]
        fill_cache([base], model.visual.backbone, fc, levels, device=dev, progress=progress)
        base.cache = fc
    p = predict(model, base, dev, batch_size)
    if synthetic:
        if need_img:
            dark_ds = AVSamples(base.ds, split, dcfg, need_image=True, need_mask=False,
                                fixed_factor=dark_factor, cache=fc, max_samples=max_samples)
            q = predict(model, dark_ds, dev, batch_size)
        else:
            q = p
        dsel = np.ones(len(q["gt"]), bool)
        source = f"synthetic: the light samples with images x {dark_factor:g}"
    else:
        q, dsel = p, dark_sessions
        source = "dark sessions (camera.lighting = dark)"
    light = ~dark_sessions
    conds = {}
    for name in CONDITIONS:
        arrays, sel = (q, dsel) if name.startswith("dark") else (p, light)
        conds[name] = _metrics(arrays, condition_mask(name, sel, arrays["in_fov"]))
    res = {"checkpoint": str(checkpoint), "weights": weights_used(ck, weights),
           "data": str(data), "split": split, "model": mcfg.to_dict(),
           "label": dcfg.label, "dark_source": source, "iou_thresholds": list(IOU_THRESHOLDS), "conditions": conds}
    if keep_predictions:
        res["predictions"] = {"light": {**p, "light_sel": light}, "dark": {**q, "dark_sel": dsel}}
    return res


COLUMNS = (("n", "N", "{:d}"), ("Dx", "Dx m", "{:.3f}"), ("Dy", "Dy m", "{:.3f}"),
           ("AP@0.3", "AP@0.3", "{:.1%}"), ("AP@avg", "AP@avg", "{:.1%}"),
           ("rate@0.3", "rate>0.3*", "{:.1%}"), ("rate@avg", "rate avg*", "{:.1%}"),
           ("D_acc", "D acc", "{:.1%}"))


def format_table(result: dict) -> str:
    """A plain-text table of :func:`evaluate`'s result."""
    head = f"{'condition':18s}" + "".join(f"{h:>11s}" for _, h, _ in COLUMNS)
    lines = [f"model {result['model']['name']}  checkpoint {result['checkpoint']}  split {result['split']}",
             head, "-" * len(head)]
    for name, m in result["conditions"].items():
        cells = []
        for key, _, fmt in COLUMNS:
            v = m.get(key)
            cells.append(f"{'-' if v is None or (isinstance(v, float) and not np.isfinite(v)) else fmt.format(v):>11s}")
        lines.append(f"{name:18s}" + "".join(cells))
    lines.append("AP: precision-recall AP over predictions ranked by the score head, 3D rotated-box IoU; "
                 "AP@avg = mean over IoU 0.20 ... 0.50 step 0.05.")
    lines.append("* rate: the released code's 'mAP' = share of samples with IoU > threshold (not an AP).")
    lines.append(f"dark: {result['dark_source']}")
    return "\n".join(lines)


def to_json(result: dict) -> str:
    def clean(x):
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        if isinstance(x, float) and not np.isfinite(x):
            return None
        return x

    return json.dumps(clean(result), indent=1)

