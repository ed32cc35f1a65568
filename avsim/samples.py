"""Samples (SPEC §7): 0.4 s audio segments, the frame and scan nearest each centre, labels at the centre.

A segment's label is the walker's box at the segment's centre time, in the LIDAR frame (what a LIDAR
teacher such as PointRCNN outputs), and whether the walker is in the camera's view then. Segments whose
audio energy is below the session's mean are marked ``kept = 0`` (the paper drops them). The split is by
contiguous time blocks by default, so that train and validation segments are not neighbours in time.
"""

from __future__ import annotations

import math

import numpy as np

from .config import SamplesConfig, SceneConfig
from .geometry import boxes_to_frame, in_view, world_from_lidar

#: A 3D box's columns (centre x, y, z; size l, w, h; yaw) in samples.csv, teacher.csv and trajectory.csv.
BOX_COLUMNS = ("x", "y", "z", "l", "w", "h", "yaw")
#: The pedestrian box's columns (:meth:`avsim.world.Walker.pedestrian_box`), beside the tight box.
PED_COLUMNS = tuple(f"ped_{c}" for c in BOX_COLUMNS)
#: The label boxes a student can train on: name → samples.csv columns.
LABEL_BOXES = {"tight": BOX_COLUMNS, "pedestrian": PED_COLUMNS}
#: samples.csv's columns, in order.
SAMPLE_COLUMNS = ("sample", "walker", "t_start_s", "t_center_s", "energy", "kept", "split", "frame", "scan",
                  "in_fov", *BOX_COLUMNS, *PED_COLUMNS)


def segment_starts(duration_s: float, segment_s: float) -> np.ndarray:
    """(n,) start times of the whole segments [j·L, (j+1)·L) inside the session."""
    return np.arange(int(math.floor(duration_s / segment_s + 1e-9))) * segment_s


def nearest_frames(t_s: np.ndarray, fps: float, duration_s: float) -> np.ndarray:
    """Camera frame (exposed at i / fps) nearest each time."""
    n = int(math.floor(duration_s * fps + 1e-9))
    return np.clip(np.rint(np.asarray(t_s) * fps), 0, max(n - 1, 0)).astype(int)


def covering_scans(t_s: np.ndarray, rate_hz: float, duration_s: float) -> np.ndarray:
    """LIDAR scan (sweeping [j / rate, (j + 1) / rate)) during which each time falls."""
    n = int(math.floor(duration_s * rate_hz + 1e-9))
    return np.clip(np.floor(np.asarray(t_s) * rate_hz + 1e-9), 0, max(n - 1, 0)).astype(int)


def sample_times(cfg: SceneConfig, duration_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(starts, centres) of the session's segments."""
    starts = segment_starts(duration_s, cfg.samples.segment_s)
    return starts, starts + cfg.samples.segment_s / 2


def segment_energy(audio: np.ndarray | None, fs: int, starts: np.ndarray, segment_s: float) -> np.ndarray:
    """Mean square of the full-scale-normalised signal over each segment, averaged over channels."""
    if audio is None:
        return np.full(len(starts), np.nan)
    n = int(round(segment_s * fs))
    x = audio.astype(np.float64) / 32768.0 if audio.dtype == np.int16 else audio.astype(np.float64)
    idx = np.rint(starts * fs).astype(int)
    out = np.empty(len(starts))
    for j, i0 in enumerate(idx):
        seg = x[i0:i0 + n]
        out[j] = float(np.mean(seg * seg)) if len(seg) else np.nan
    return out


def split_labels(s: SamplesConfig, starts: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """"train" / "val" per segment (``s``: the scene's ``samples`` section)."""
    if s.split == "random":
        val = rng.uniform(size=len(starts)) < s.val_fraction
    else:
        phase = (starts + s.segment_s / 2) % s.block_s / s.block_s
        val = phase >= 1 - s.val_fraction
    return np.where(val, "val", "train")


def segments(s: SamplesConfig, duration_s: float, audio: np.ndarray | None, fs: int,
             rng: np.random.Generator) -> dict[str, np.ndarray]:
    """The segment columns of ``samples.csv``: t_start_s, t_center_s, energy, kept (energy at least the
    session's mean; all kept without audio) and split — the same rules for simulated and ingested sessions."""
    starts = segment_starts(duration_s, s.segment_s)
    energy = segment_energy(audio, fs, starts, s.segment_s)
    kept = energy >= np.nanmean(energy) if np.isfinite(energy).any() else np.ones(len(starts), bool)
    return {"t_start_s": starts, "t_center_s": starts + s.segment_s / 2, "energy": energy, "kept": kept,
            "split": split_labels(s, starts, rng)}


def nearest_stamped(stamps_s: np.ndarray, ids: np.ndarray, t_s: np.ndarray) -> np.ndarray:
    """The id of the recorded frame whose stamp is nearest each time (earlier on a tie): :func:`nearest_frames`
    for a recording's stamps, which need not be regular."""
    stamps_s = np.asarray(stamps_s, float)
    k = np.clip(np.searchsorted(stamps_s, t_s), 1, max(len(stamps_s) - 1, 1))
    lo = np.clip(k - 1, 0, len(stamps_s) - 1)
    hi = np.clip(k, 0, len(stamps_s) - 1)
    return np.asarray(ids)[np.where(np.abs(stamps_s[hi] - t_s) < np.abs(t_s - stamps_s[lo]), hi, lo)]


def covering_stamped(starts_s: np.ndarray, ids: np.ndarray, t_s: np.ndarray) -> np.ndarray:
    """The id of the recorded scan that started last at or before each time (the first one before it):
    :func:`covering_scans` for a recording's scan start stamps."""
    k = np.searchsorted(np.asarray(starts_s, float), t_s, side="right") - 1
    return np.asarray(ids)[np.clip(k, 0, len(starts_s) - 1)]


def sample_columns(world, audio: np.ndarray | None, fs: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Rows of ``samples.csv``: one per segment and walker (sample ids repeat when several walk)."""
    cfg = world.cfg
    seg = segments(cfg.samples, world.duration_s, audio, fs, rng)
    starts, centres, energy, kept, split = (seg[k] for k in ("t_start_s", "t_center_s", "energy", "kept", "split"))
    frames = nearest_frames(centres, cfg.camera.fps, world.duration_s)
    scans = covering_scans(centres, cfg.lidar.rate_hz, world.duration_s)
    wfl = world_from_lidar(cfg)
    cols: dict[str, list] = {k: [] for k in SAMPLE_COLUMNS}
    n = len(starts)

    for w in world.walkers:
        box = w.box(centres) if n else np.zeros((0, 7))
        ped = w.pedestrian_box(centres) if n else np.zeros((0, 7))
        for name, v in (("sample", np.arange(n)), ("walker", np.full(n, w.index)), ("t_start_s", starts),
                        ("t_center_s", centres), ("energy", energy), ("kept", kept), ("split", split),
                        ("frame", frames), ("scan", scans), ("in_fov", in_view(cfg, box[:, :3])),
                        *zip(BOX_COLUMNS, boxes_to_frame(wfl, box).T),
                        *zip(PED_COLUMNS, boxes_to_frame(wfl, ped).T)):
            cols[name].append(v)
    out = {k: np.concatenate(v) if v else np.zeros(0) for k, v in cols.items()}
    order = np.lexsort((out["walker"], out["sample"]))
    return {k: v[order] for k, v in out.items()}


FORMATS = {"t_start_s": "%.4f", "t_center_s": "%.4f", "energy": "%.6e"}
