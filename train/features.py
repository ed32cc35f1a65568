"""Filling the frozen-backbone feature cache: each image goes through the backbone once per darkening
level, not once per epoch (ResNet50 on 2 CPU cores: ~10 images/s at 256 × 256)."""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np
import torch

from .data import AVSamples, FeatureCache, file_key, image_tensor


def fill_cache(datasets: Iterable[AVSamples], backbone: torch.nn.Module, cache: FeatureCache,
               levels: Iterable[float], *, batch_size: int = 16, device: str | torch.device = "cpu",
               progress: Callable[[int, int], None] | None = None) -> int:
    """Compute and store the backbone's output for every image the datasets use, at every level.

    levels : darkening factors (1.0 = the original image). Returns the number of features computed
    (already cached ones are skipped). ``backbone`` maps (B, 3, H, W) → (B, C, h, w) and runs in eval mode.
    """
    todo: dict[tuple[str, float], tuple] = {}
    for ds in datasets:
        for i in range(len(ds)):
            si, rel = ds.image_key(i)
            s = ds.ds.sessions[si]
            key = file_key(s, rel, ds.files)
            frame = int(s.samples["frame"][ds.rows[i][1]])
            for lv in levels:
                if not cache.has(key, float(lv)) and (key, float(lv)) not in todo:
                    todo[(key, float(lv))] = (s, frame, ds.cfg.image_size)
    items = list(todo.items())
    backbone = backbone.to(device).eval()
    done = 0
    for b0 in range(0, len(items), batch_size):
        chunk = items[b0:b0 + batch_size]
        x = torch.stack([image_tensor(s.image(frame), size, lv) for (key, lv), (s, frame, size) in chunk])
        with torch.no_grad():
            y = backbone(x.to(device)).float().cpu().numpy()
        for ((key, lv), _), f in zip(chunk, y):
            cache.save(key, lv, np.asarray(f))
        done += len(chunk)
        if progress:
            progress(done, len(items))
    return done
