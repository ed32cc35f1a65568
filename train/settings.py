"""Named training settings (``avsim train --settings NAME``, the experiments' ``--settings``).

Each is a dict of :class:`avsim.train.models.ModelConfig` fields (``model``), :class:`TrainConfig`
fields (``train``) and :class:`avsim.train.data.DataConfig` fields (``data``); flags given on the
command line override them.

* ``cpu`` — learns on a 2-core machine in minutes per run: the backbone (``smallcnn``, or ResNet18 with
  ``--backbone resnet18``) trains from scratch on 96 × 160 images (the 320 × 180 frames of a cheap
  sample-mode dataset, aspect kept within 7 %), spectrograms 64 × 64, segmentation at 32 px, Adam 1e-3
  with a half-epoch warm-up and cosine decay, batch 16, 16 epochs, continuous random darkening (no
  feature cache: the backbone learns). Chosen by measurement (``train/experiments/cpu_settings_*.md``):
  for AV-PedAware batch 16 costs what batch 32 costs per sample here and gives twice the steps.
* ``paper`` — the paper's: ResNet50 with ImageNet weights, frozen (cached features), 256 × 256 images
  and spectrograms, segmentation at 256 px, Adam 1e-4 constant, batch 16, 50 epochs. For a GPU (mixed
  precision there, DataLoader workers).
* ``tiny`` — a smoke test of the pipeline (seconds on a CPU), not an experiment.
* ``cpu-scaled`` — ``cpu`` with ``--box-loss scaled`` (standardised box regression); worse than ``cpu``
  (``train/experiments/box_loss_2026-12-23.md``), kept so that experiment can be rerun.
* ``cpu-corners`` — ``cpu`` with ``--box-loss corners`` (the boxes' corner distance in metres, disentangled,
  the yaw's reverse allowed): AV-PedAware out of view 16 → 34 % AP@avg and AudioNet better in every condition
  against ``cpu`` (``train/experiments/box_loss_2026-12-24.md``, 5 seeds); VisualNet not yet measured, so
  ``cpu`` keeps the paper's MSE (the five-method tables' setting) until it is.
"""

from __future__ import annotations

from avsim.config import ConfigError

#: Learning-rate schedules (:func:`avsim.train.loop.lr_factor`) and backbones (:mod:`avsim.train.models`),
#: named here so that the command line can list them without importing torch.
SCHEDULES = ("constant", "cosine")
#: Box regression losses (:func:`avsim.train.losses.student_loss`): the paper's MSE, the released code's L1,
#: the MSE of standardised values (``scaled``) and the mean squared corner distance (``corners``).
BOX_LOSSES = ("mse", "l1", "scaled", "corners")
BACKBONE_NAMES = ("resnet50", "resnet18", "smallcnn")
#: Which of a checkpoint's weights a model is built from: ``auto`` — the moving average when the run kept
#: one (``--ema``), else the trained weights; ``live`` — the trained weights; ``ema`` — the average.
WEIGHTS = ("auto", "live", "ema")

SETTINGS: dict[str, dict[str, dict]] = {
    "cpu": {
        "model": {"backbone": "smallcnn", "backbone_weights": "none", "finetune_backbone": True,
                  "image_size": (96, 160), "spec_size": (64, 64), "seg_size": 32, "seg_upsample": "nearest"},
        "train": {"epochs": 16, "lr": 1e-3, "schedule": "cosine", "warmup_epochs": 0.5, "batch_size": 16},
        "data": {},
    },
    "paper": {
        "model": {"backbone": "resnet50", "backbone_weights": "imagenet", "finetune_backbone": False,
                  "image_size": (256, 256), "spec_size": (256, 256), "seg_size": 256, "seg_upsample": "nearest"},
        "train": {"epochs": 50, "lr": 1e-4, "schedule": "constant", "warmup_epochs": 0.0, "batch_size": 16,
                  "amp": True},
        "data": {},
    },
    "tiny": {
        "model": {"backbone": "smallcnn", "backbone_weights": "none", "finetune_backbone": True,
                  "image_size": (32, 64), "spec_size": (32, 32), "seg_size": 16, "seg_upsample": "nearest",
                  "kernels": 4, "feature_dim": 32},
        "train": {"epochs": 1, "lr": 1e-3, "schedule": "cosine", "warmup_epochs": 0.0, "batch_size": 16},
        "data": {},
    },
}

# the ``cpu`` setting with standardised box regression (``--box-loss scaled``): the experiment of
# train/experiments/box_loss_2026-12-23.md, where it is worse than the paper's MSE (kept to reproduce it)
SETTINGS["cpu-scaled"] = {**SETTINGS["cpu"], "train": {**SETTINGS["cpu"]["train"], "box_loss": "scaled"}}
# the ``cpu`` setting with the corner loss (``--box-loss corners``): train/experiments/box_loss_2026-12-24.md
SETTINGS["cpu-corners"] = {**SETTINGS["cpu"], "train": {**SETTINGS["cpu"]["train"], "box_loss": "corners"}}
# cpu-corners with the visual branch and D̂ head at 1e-4 (--visual-lr): train/experiments/visual_lr_*.md
SETTINGS["cpu-corners-vlr"] = {**SETTINGS["cpu"], "train": {**SETTINGS["cpu-corners"]["train"], "visual_lr": 1e-4}}


def settings(name: str) -> dict[str, dict]:
    """A copy of the named setting's three dicts."""
    if name not in SETTINGS:
        raise ConfigError(f"--settings: {name!r} is not one of {', '.join(SETTINGS)}")
    return {k: dict(v) for k, v in SETTINGS[name].items()}
