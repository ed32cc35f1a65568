"""A torch ``Dataset`` over avsim samples (generated or ingested), with optional cached backbone features.

One item per ``samples.csv`` row (by default only ``kept`` rows of one split):

* ``spec``  : (M, F, T) float32 — the selected mics' log-mel spectrograms (:func:`avsim.features.log_mel`,
  window 2048, hop 1024, ``n_mels`` rows, dB), standardised with one dataset-wide (mean, std) so that
  level differences between mics and samples survive, then bilinearly resized to ``spec_size``.
  With ``gcc`` on (opt-in, not the paper's input): P more channels after them, one per mic pair
  (:func:`gcc_phat_frames`), standardised with their own (mean, std).
* ``image`` : (3, H, W) float32 — RGB resized to ``image_size``, scaled by the darkening factor,
  ImageNet-normalised; or ``feat`` : (C, h, w) float32 — the frozen backbone's output for that image at
  that darkening level, read from a :class:`FeatureCache`.
* ``box``   : (7,) float32 — x, y, z (m, LIDAR frame), l, w, h (m), yaw (rad): the walker's box at the
  segment centre — the *pedestrian* box (``ped_*`` columns: pelvis-centred, slowly changing size) or,
  with ``label = "tight"``, the tight box around the body (``x … yaw``).
* ``d``     : () float32 — the in-view label D: 1 when the walker's centre is in the camera's view
  (``d_target = "in-view"``, samples.csv's ``in_fov``); with ``d_target = "visible"`` also 0 when the image
  is dark (the ``dark`` below) — what the paper's pseudo-label gives, a person detector run on the image
  (YOLOv4, §III-B), which finds no one in a black frame.
* ``mask``  : (S, S) int64 — the person mask S (1 where the instance mask shows this walker), nearest-
  resized; zeros when out of view.
* ``dark``  : () bool — the image is dark (a dark session, or darkened below ``dark_threshold``).
* ``in_fov``: () bool, ``index`` : () int64 (position in this dataset).

Random darkening (paper §IV-B): with probability ``dark_prob`` an image is scaled by a factor drawn
log-uniformly in [``dark_min``, 1] (with a feature cache: one of the cached ``dark_levels``). Every draw
comes from a numpy Generator seeded by ``seed``, the epoch and the item index (:meth:`set_epoch`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

import avsim
from avsim.config import ConfigError, DatasetError
from avsim.features import log_mel, mic_pairs, stft_frames
from avsim.io.files import atomic_path, safe_join
from avsim.rng import substream
from avsim.samples import LABEL_BOXES

from .settings import D_TARGETS


class _Memo:
    """Arrays shared by every AVSamples of this process, up to ``max_bytes`` (then new ones are computed
    each time and not kept), so that several runs over one dataset compute each once."""

    def __init__(self, max_bytes: int):
        self.max_bytes, self.bytes = max_bytes, 0
        self.items: dict[tuple, np.ndarray] = {}

    def get(self, key: tuple, make) -> np.ndarray:
        v = self.items.get(key)
        if v is None:
            v = make()
            if self.bytes + v.nbytes <= self.max_bytes:
                self.items[key] = v
                self.bytes += v.nbytes
        return v


# Raw log-mels: (session folder, row, mics, n_mels) → (M, n_mels, frames) float32; the same key + ("gcc",)
# → the GCC-PHAT maps (P, n_mels, frames).
_SPEC_MEMO = _Memo(1 << 30)
# Decoded, resized images (uint8) and person masks, so that a backbone trained from scratch does not
# decode every JPEG again each epoch: (session folder, frame, size) → array. Per process (DataLoader
# workers each hold their own).
_IMAGE_MEMO = _Memo(2 << 30)


IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)


@dataclass
class DataConfig:
    """How samples become tensors (stored in checkpoints)."""

    mics: tuple[int, ...] = ()  # the mics used, in order; () = every mic of the dataset (resolved on opening)
    # the box a sample is labelled with: "pedestrian" (samples.csv ped_*) or "tight" (x … yaw)
    label: str = "pedestrian"
    n_mels: int = 64
    spec_size: tuple[int, int] = (256, 256)
    image_size: tuple[int, int] = (256, 256)
    seg_size: int = 256
    # Standardisation, computed on the training set: "row" — one (mean, std) per mic and mel row
    # (nested lists (M, n_mels)), so that the small level differences between mics stand out against
    # the large spectral tilt; "global" — one (mean, std) for everything.
    spec_norm: str = "global"
    spec_mean_db: float | list | None = None
    spec_std_db: float | list | None = None
    # Opt-in (not in the paper): GCC-PHAT channels of every pair of the selected mics (log-mel keeps no
    # inter-mic phase, so the TDOA cue is otherwise lost); their own (mean, std) from the training set.
    gcc: bool = False
    gcc_mean: float | None = None
    gcc_std: float | None = None
    dark_prob: float = 0.5
    dark_min: float = 0.02
    dark_levels: tuple[float, ...] = (0.5, 0.2, 0.05, 0.02)   # darkening factors stored in the cache
    dark_threshold: float = 0.25          # a darkened image counts as "dark" below this factor
    d_target: str = "in-view"             # the D label: "in-view" (geometry) or "visible" (0 in the dark too)


def gcc_phat_frames(signals: np.ndarray, fs_hz: float, max_lag: int, rows: int, *, n_fft: int = 2048,
                    hop: int = 1024) -> np.ndarray:
    """Per-frame GCC-PHAT of every mic pair: (M, n) → (P, rows, frames) float32.

    The frames are the log-mel's (Hann window ``n_fft``, ``hop``, centred with reflect padding), so the
    channels line up with the spectrograms. Each pair (i, j) (i < j, :func:`itertools.combinations`
    order) gives the PHAT-weighted cross-correlation at integer lags −max_lag … max_lag (peak at lag
    k when mic i hears the sound k samples later than mic j), max-pooled to ``rows`` bins.
    """
    x = np.asarray(signals, float)
    spec = np.fft.rfft(stft_frames(x, n_fft, hop), 2 * n_fft, axis=-1)  # (M, T, F)
    n_frames = spec.shape[1]
    lags = np.arange(-max_lag, max_lag + 1) % (2 * n_fft)
    out = []
    for i, j in mic_pairs(len(x)):
        r = spec[i] * np.conj(spec[j])
        cc = np.fft.irfft(r / np.maximum(np.abs(r), 1e-20), 2 * n_fft, axis=-1)[:, lags]  # (T, lags)
        out.append(cc.T)
    if not out:
        return np.zeros((0, rows, n_frames), np.float32)
    stack = torch.from_numpy(np.stack(out).astype(np.float32))  # (P, lags, T)
    return F.adaptive_max_pool2d(stack, (rows, n_frames)).numpy()


def max_lag_samples(meta: dict, mics) -> int:
    """The largest physically possible TDOA between the selected mics, in samples (+1 of margin)."""
    try:
        pos = np.asarray(meta["mics"]["positions_m"], float)[list(mics)]
        fs = float(meta["mics"]["fs_hz"])
    except (KeyError, TypeError, IndexError):
        raise ConfigError("gcc: the session's meta.json has no mics.positions_m / mics.fs_hz") from None
    c = float(meta.get("speed_of_sound_mps", 343.0))
    d = max((np.linalg.norm(a - b) for a in pos for b in pos), default=0.0)
    return int(math.ceil(d / c * fs)) + 1


def _rows(ds, split: str | None, kept_only: bool, sessions: int | None = None) -> list[tuple[int, int]]:
    out = []
    for si, s in enumerate(ds.sessions[:sessions]):
        t = s.samples
        if not t:
            continue
        keep = np.ones(len(t["sample"]), bool)
        if kept_only and "kept" in t:
            keep &= t["kept"] > 0.5
        if split is not None and "split" in t:
            keep &= t["split"] == split
        out += [(si, int(r)) for r in np.flatnonzero(keep)]
    return out


def file_key(session, rel: str, manifest_files: dict | None = None) -> str:
    """sha256 of a session file: from the manifest's checksum list (``dataset.json`` ``files``) when
    present, else hashed."""
    key = (manifest_files or {}).get(f"{session.dir.name}/{rel}")
    if key:
        return key
    h = hashlib.sha256()
    with open(safe_join(session.dir, rel, f"{session.dir / 'camera.csv'}: file", DatasetError), "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


class FeatureCache:
    """Frozen-backbone outputs, one ``.npy`` (float16, (C, h, w)) per image file hash and darkening level.

    Stored under ``root/<backbone>-<weights tag>-<H>x<W>/<sha256[:40]>-<level>.npy``; a file is written
    atomically, so an interrupted fill is simply continued.
    """

    def __init__(self, root: str | Path, backbone: str, weights_tag: str, image_size):
        self.dir = Path(root) / f"{backbone}-{weights_tag}-{image_size[0]}x{image_size[1]}"
        self.dir.mkdir(parents=True, exist_ok=True)

    def path(self, key: str, level: float) -> Path:
        return self.dir / f"{key[:40]}-{level:.4f}.npy"

    def has(self, key: str, level: float) -> bool:
        return self.path(key, level).is_file()

    def load(self, key: str, level: float) -> np.ndarray:
        return np.load(self.path(key, level)).astype(np.float32)

    def save(self, key: str, level: float, feat: np.ndarray) -> None:
        with atomic_path(self.path(key, level)) as tmp, open(tmp, "wb") as fh:
            np.save(fh, feat.astype(np.float16))


def resize_image(img: np.ndarray, size) -> np.ndarray:
    """(H0, W0, 3) uint8 → (H, W, 3) uint8, bilinear."""
    from PIL import Image

    h, w = size
    return np.asarray(Image.fromarray(img).resize((w, h), Image.Resampling.BILINEAR))


def image_tensor(img: np.ndarray, size, factor: float = 1.0, *, resized: bool = False) -> torch.Tensor:
    """(H0, W0, 3) uint8 → (3, H, W) float32: bilinear resize (unless ``resized``), × factor (darkening),
    ImageNet-normalised."""
    im = img if resized else resize_image(img, size)
    x = np.asarray(im, np.float32) / 255.0 * float(factor)
    x = (x - IMAGENET_MEAN) / IMAGENET_STD
    return torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1)))


def resolve_mics(ds, mics) -> tuple[int, ...]:
    """The mic indices a model reads from dataset ``ds``: ``mics`` checked against every session's array,
    or (``mics`` empty) every mic, which needs one mic count in all the sessions."""
    counts = sorted({s.n_mics for s in ds.sessions})
    if not counts:
        raise ConfigError(f"{ds.root}: no sessions")
    if not mics:
        if len(counts) > 1:
            raise ConfigError(f"mics: the sessions of {ds.root} have {' and '.join(map(str, counts))} mics; "
                              f"choose the mics to use (e.g. --mics 0,1,2,3)")
        return tuple(range(counts[0]))
    bad = [m for m in mics if not 0 <= m < counts[0]]
    if len(set(mics)) != len(mics):
        raise ConfigError(f"mics: {list(mics)} names a mic twice")
    if bad:
        raise ConfigError(f"mics: {bad} are not microphone indices 0 … {counts[0] - 1} "
                          f"(the dataset's {counts[0]}-mic array)")
    return tuple(int(m) for m in mics)


class AVSamples(torch.utils.data.Dataset):
    """Samples of an avsim dataset as tensors (see the module docstring for the item layout).

    data : a dataset folder or an opened :class:`avsim.dataset.Dataset`.
    split : "train" / "val" / None (all); kept_only : drop the low-energy segments (the paper does).
    cfg : :class:`DataConfig`. need_image / need_mask : skip reading images / masks a model does not use.
    augment : random darkening on (training). fixed_factor : every image darkened by this factor
        (evaluation in synthetic darkness). cache : a :class:`FeatureCache` (then items carry ``feat``).
    max_samples : keep an evenly spaced subset of at most this many rows (small experiments, tests).
    sessions : use only the dataset's first N sessions (e.g. N minutes of a recording split into 1-minute
        sessions: how much target data a model needs).
    """

    def __init__(self, data, split: str | None = "train", cfg: DataConfig | None = None, *,
                 kept_only: bool = True, need_image: bool = True, need_mask: bool = True,
                 augment: bool = False, fixed_factor: float | None = None, cache: FeatureCache | None = None,
                 seed: int = 0, max_samples: int | None = None, sessions: int | None = None):
        self.ds = avsim.open(data) if isinstance(data, (str, Path)) else data
        self.files = self.ds.manifest.get("files", {})  # relative path → sha256
        self.cfg = cfg or DataConfig()
        if sessions is not None and not 1 <= sessions <= len(self.ds.sessions):
            raise ConfigError(f"sessions: {sessions} is outside 1 … {len(self.ds.sessions)} (the dataset's sessions)")
        self.rows = _rows(self.ds, split, kept_only, sessions)
        if max_samples is not None and len(self.rows) > max_samples:
            pick = np.linspace(0, len(self.rows) - 1, int(max_samples)).round().astype(int)
            self.rows = [self.rows[i] for i in pick]
        if not self.rows:
            raise ConfigError(f"{self.ds.root}: no {'kept ' if kept_only else ''}samples in split {split!r}")
        self.split = split
        self.need_image, self.need_mask = need_image, need_mask
        self.augment, self.fixed_factor = augment, fixed_factor
        self.cache = cache
        self.seed, self.epoch = int(seed), 0
        self._spec: dict[int, np.ndarray] = {}
        if self.cfg.label not in LABEL_BOXES:
            raise ConfigError(f"label: {self.cfg.label!r} is not one of {', '.join(LABEL_BOXES)}")
        self.box_columns = LABEL_BOXES[self.cfg.label]
        if self.cfg.d_target not in D_TARGETS:
            raise ConfigError(f"d_target: {self.cfg.d_target!r} is not one of {', '.join(D_TARGETS)}")
        for s in self.ds.sessions:
            if s.samples and not set(self.box_columns) <= set(s.samples):
                hint = ("label it first (avsim label)" if self.cfg.label == "tight" else
                        "it was written before pedestrian boxes (ped_x … ped_yaw) existed: "
                        "regenerate it or use --label tight")
                raise ConfigError(f"{s.dir}: samples.csv has no {self.cfg.label} box columns "
                                  f"({self.box_columns[0]} … {self.box_columns[-1]}); {hint}")
        self.cfg = dataclasses.replace(self.cfg, mics=resolve_mics(self.ds, self.cfg.mics))

    def __len__(self) -> int:
        return len(self.rows)

    def set_epoch(self, epoch: int) -> None:
        """New darkening draws each epoch (reproducible from seed, epoch and index)."""
        self.epoch = int(epoch)

    # --- per-row pieces ---------------------------------------------------------------------------
    def session_dark(self, si: int) -> bool:
        cam = self.ds.sessions[si].meta.get("camera", {})
        return isinstance(cam, dict) and cam.get("lighting") == "dark"

    def raw_spec(self, i: int) -> np.ndarray:
        """(M, n_mels, frames) float32 log-mel (dB) of item i, before standardisation and resizing;
        with ``gcc``, (M + P, n_mels, frames): the pairs' GCC-PHAT channels after the log-mels."""
        if i not in self._spec:
            si, r = self.rows[i]
            s = self.ds.sessions[si]
            c = self.cfg
            key = (str(s.dir.resolve()), r, tuple(c.mics), int(c.n_mels))
            fs = float(s.meta["mics"]["fs_hz"])
            seg: list[np.ndarray] = []  # the audio segment (M, n) in [-1, 1), read once when first needed

            def memo(k, make):
                # Log-mels and GCC maps are memoised apart: runs with and without gcc share the log-mels.
                def compute():
                    if not seg:
                        seg.append(s.audio_segment(r).T[list(c.mics)])
                    return make(seg[0])
                return _SPEC_MEMO.get(k, compute)

            spec = memo(key, lambda x: log_mel(x, fs, n_fft=2048, hop=1024, n_mels=c.n_mels).astype(np.float32))
            if c.gcc:
                g = memo(key + ("gcc",),
                         lambda x: gcc_phat_frames(x, fs, max_lag_samples(s.meta, c.mics), c.n_mels))
                spec = np.concatenate([spec, g], 0)
            self._spec[i] = spec
        return self._spec[i]

    def spec_stats(self, limit: int = 2000, mode: str | None = None):
        """(mean, std) in dB over (up to ``limit`` evenly spaced) items' raw spectrograms: floats
        ("global") or (M, n_mels) nested lists ("row", over items and frames)."""
        mode = mode or self.cfg.spec_norm
        vals = self._stat_channels(limit, slice(None, len(self.cfg.mics)))  # (N, M, F, T)
        if mode == "global":
            return float(vals.mean()), float(max(vals.std(), 1e-3))
        if mode != "row":
            raise ConfigError(f"spec_norm: {mode!r} is not row or global")
        return vals.mean(axis=(0, 3)).tolist(), np.maximum(vals.std(axis=(0, 3)), 1e-3).tolist()

    def box_stats(self) -> tuple[list[float], list[float]]:
        """(mean, spread) of the 7 box values over every item: mean and standard deviation of x … h; the
        yaw's circular mean and the standard deviation of its wrapped difference from it."""
        boxes = np.array([[self.ds.sessions[si].samples[k][r] for k in self.box_columns] for si, r in self.rows],
                         float)
        yaw = boxes[:, 6]
        mean = boxes.mean(0)
        mean[6] = math.atan2(np.sin(yaw).mean(), np.cos(yaw).mean())
        spread = boxes.std(0)
        spread[6] = np.angle(np.exp(1j * (yaw - mean[6]))).std()
        return mean.tolist(), np.maximum(spread, 1e-3).tolist()

    def gcc_stats(self, limit: int = 2000) -> tuple[float, float]:
        """(mean, std) of the GCC-PHAT channels over (up to ``limit``) items (``gcc`` on)."""
        vals = self._stat_channels(limit, slice(len(self.cfg.mics), None))
        return float(vals.mean()), float(max(vals.std(), 1e-6))

    def _stat_channels(self, limit: int, channels: slice) -> np.ndarray:
        """(N, C, F, T): those channels of the raw spectrograms of up to ``limit`` evenly spaced items."""
        idx = np.unique(np.linspace(0, len(self) - 1, min(limit, len(self))).round().astype(int))
        return np.stack([self.raw_spec(int(i))[channels] for i in idx])

    def image_key(self, i: int) -> tuple[int, str]:
        si, r = self.rows[i]
        s = self.ds.sessions[si]
        frame = int(s.samples["frame"][r])
        return si, str(s.frames["file"][s._frame_row(frame)])

    def factor(self, i: int) -> float:
        """This item's darkening factor (1 = unchanged) for the current epoch."""
        if self.fixed_factor is not None:
            return float(self.fixed_factor)
        if not self.augment:
            return 1.0
        rng = substream(self.seed, self.epoch, i)
        if rng.uniform() >= self.cfg.dark_prob:
            return 1.0
        if self.cache is not None:
            return float(rng.choice(np.asarray(self.cfg.dark_levels, float)))
        return float(math.exp(rng.uniform(math.log(self.cfg.dark_min), 0.0)))

    def __getitem__(self, i: int) -> dict:
        si, r = self.rows[i]
        s = self.ds.sessions[si]
        t = s.samples
        c = self.cfg
        raw = torch.from_numpy(self.raw_spec(i))
        spec, gcc = raw[:len(c.mics)], raw[len(c.mics):]
        if c.spec_mean_db is not None:
            mean = torch.as_tensor(c.spec_mean_db, dtype=torch.float32)
            std = torch.as_tensor(c.spec_std_db, dtype=torch.float32)
            if mean.ndim == 2:  # per (mic, mel row)
                mean, std = mean[:, :, None], std[:, :, None]
            spec = (spec - mean) / std
        if len(gcc):
            if c.gcc_mean is not None and c.gcc_std is not None:
                gcc = (gcc - c.gcc_mean) / c.gcc_std
            spec = torch.cat([spec, gcc], 0)
        spec = F.interpolate(spec[None], size=tuple(c.spec_size), mode="bilinear", align_corners=False)[0]
        in_fov = bool(t["in_fov"][r] > 0.5) if "in_fov" in t else False
        box = np.array([t[k][r] for k in self.box_columns], np.float32)
        factor = self.factor(i)
        dark = self.session_dark(si) or factor < c.dark_threshold
        seen = in_fov and not (dark and c.d_target == "visible")
        item = {"spec": spec, "box": torch.from_numpy(box), "d": torch.tensor(float(seen)),
                "in_fov": torch.tensor(in_fov), "index": torch.tensor(i), "dark": torch.tensor(dark)}
        if self.need_image:
            if self.cache is not None:
                _, rel = self.image_key(i)
                key = file_key(s, rel, self.files)
                level = 1.0 if factor == 1.0 else factor
                if not self.cache.has(key, level):
                    raise ConfigError(f"feature cache: {rel} at level {level} is not cached; "
                                      f"fill the cache first (avsim.train.features.fill_cache)")
                item["feat"] = torch.from_numpy(self.cache.load(key, level))
            else:
                frame = int(t["frame"][r])
                img = _IMAGE_MEMO.get((str(s.dir), frame, tuple(c.image_size)),
                                   lambda: resize_image(s.image(frame), c.image_size))
                item["image"] = image_tensor(img, c.image_size, factor, resized=True)
        if self.need_mask:
            item["mask"] = self.mask(i)
        return item

    def mask(self, i: int) -> torch.Tensor:
        """(S, S) int64 person mask of item i (zeros when the walker is out of view)."""
        from PIL import Image

        si, r = self.rows[i]
        s = self.ds.sessions[si]
        t = s.samples
        S = int(self.cfg.seg_size)
        in_fov = "in_fov" in t and t["in_fov"][r] > 0.5
        if not in_fov or "mask_file" not in s.frames:
            return torch.zeros((S, S), dtype=torch.int64)
        frame, walker = int(t["frame"][r]), int(t["walker"][r])

        def make():
            m = (s.mask(frame) == walker + 1).astype(np.uint8)
            return np.asarray(Image.fromarray(m).resize((S, S), Image.NEAREST))

        return torch.from_numpy(_IMAGE_MEMO.get((str(s.dir), frame, S, "mask", walker), make).astype(np.int64))
