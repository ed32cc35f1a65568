"""Samples: the student's unit — 0.4 s audio segments with the frame, scan and labels at their centre."""

from __future__ import annotations

from dataclasses import dataclass

from .core import param


@dataclass(frozen=True)
class SamplesConfig:
    segment_s: float = param(0.4, 0.05, 10.0, doc="segment length (the paper: 0.4 s)")
    split: str = param("blocks", choices=("blocks", "random"),
                       doc="blocks: contiguous time blocks; random: each segment drawn")
    val_fraction: float = param(0.2, 0.0, 0.9, doc="share of segments in the validation split")
    block_s: float = param(30.0, 1.0, 3600.0,
                           doc="blocks: each block's first (1 - val_fraction) is train, the rest val")
    sensors: str = param("native", choices=("native", "samples"),
                         doc="native: every frame and scan; samples: only those the samples use")
