"""Export in the released AV-PedAware code's layout, so its loaders and training scripts read avsim data.

The released code (``AVpedLoader``, ``train.py``) reads, for each annotation line ``seq/idx.npy``
— read with ``readlines()``, so every line must end with a newline: it strips the last four characters
(``npy\\n``) and appends each modality's extension:

=============================  ==========================================================================
file                           content
=============================  ==========================================================================
``npy_data/seq/idx.npy``       the sample's audio clip: float32 (n, M) = int16 / 32768, channel i = mic i;
                               the whole 0.4 s segment, or with ``clip_s`` (0.2 as in the released data:
                               (9600, 8) at 48 kHz) that much centred on the sample's centre. The loader
                               stacks clips idx, idx−2, …, idx−8 (``make_seq_audio``, with *unpadded*
                               integer names), so every sample's clip is written
``image/seq/idx.png``          the camera frame nearest the sample's centre, RGB PNG (H, W, 3)
``gt/seq/idx.npy``             float32 (walkers, 7): row r = walker r's box x, y, z, l, w, h, yaw in the
                               LIDAR frame (m, rad) at the centre time — row 0 is what the loader uses;
                               the pedestrian box (samples.csv ``ped_*``, what ``avsim train`` learns by
                               default) or, with ``label="tight"``, the body's tight box (``x … yaw``)
``image_detection/seq/idx.npy`` int64 (walkers,): 1 when the walker's box centre is in the camera's view
                               (samples.csv ``in_fov``) — element 0 is what the loader uses
``image_semantic/seq/idx.npy`` uint8 (H, W): the frame's segmentation target, 1 = any walker, 0 = else
``lidar/seq/idx.bin``          float32 (N, 4) x, y, z (LIDAR frame, m), intensity (0..1) of the scan
                               covering the centre (``np.fromfile(...).reshape(-1, 4)``): with ``clouds``
                               "grid" (default) the whole organised scan, beams × columns points in
                               ring-major order, no-return points all zeros — one size for every file,
                               as the released data's 64 × 1024 = 65536 (its ``testing=1`` path stacks
                               them); "returns": the returns only
``annotation/anotation_train_all/trainval.txt``  the train samples, one ``seq/idx.npy`` per line
``annotation/anotation_test_all/trainval.txt``   the validation samples (the released defaults' names)
``index.csv``                  seq, idx, session, sample, t_center_s, frame, scan, split, kept, listed
``export.json``                a summary
=============================  ==========================================================================

``seq`` is the session's folder name, ``idx`` the sample index in the session. Annotation lines list the
samples that are kept (energy at least the session mean, as the paper does; ``kept_only``), whose
history clips idx−2 … idx−2·``history`` exist (idx ≥ 2·``history``), with a rendered frame (and scan,
when the session has LIDAR). Everything is written into a hidden folder beside ``out_dir`` and renamed
onto it when complete. Errors raise :class:`avsim.config.ConfigError` naming the file or field.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..config import ConfigError
from ..dataset import META
from ..samples import LABEL_BOXES
from .files import check_output_dir, staged_dir, write_csv, write_json

TRAIN_LIST = "annotation/anotation_train_all/trainval.txt"
VAL_LIST = "annotation/anotation_test_all/trainval.txt"


def _save_npy(path: Path, arr: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    np.save(path, arr, allow_pickle=False)


CLOUDS = ("grid", "returns")


def export_avpedaware(dataset_dir: str | Path, out_dir: str | Path, *, kept_only: bool = True,
                      history: int = 4, label: str = "pedestrian", clip_s: float | None = None,
                      clouds: str = "grid", overwrite: bool = False, progress=None) -> dict:
    """Write ``dataset_dir`` (an avsim dataset with audio, camera and samples.csv) in the released
    AV-PedAware code's layout into ``out_dir`` (see the module docstring).

    kept_only : list only samples marked ``kept`` in the annotation files (all clips are written);
    history : the loader's audio history (clips idx − 2k, k = 1..history); earlier samples are unlisted;
    label : the box in gt/: "pedestrian" (samples.csv ped_*) or "tight" (x … yaw);
    clip_s : audio clip length (s), at most the samples' segment; None = the whole segment;
    clouds : "grid" (every point of the organised scan, fixed size) or "returns" (returns only);
    overwrite : replace an existing ``out_dir`` that holds a previous export (export.json);
    progress : optional ``progress(simulated_s_done, simulated_s_total)``.
    Returns the summary also written to ``out_dir/export.json``.
    """
    from PIL import Image

    from ..dataset import open as open_dataset

    if isinstance(history, bool) or not isinstance(history, int) or not 0 <= history <= 100:
        raise ConfigError(f"history: {history!r} must be a whole number in [0, 100]")
    if label not in LABEL_BOXES:
        raise ConfigError(f"label: {label!r} is not one of {', '.join(LABEL_BOXES)}")
    if clouds not in CLOUDS:
        raise ConfigError(f"clouds: {clouds!r} is not one of {', '.join(CLOUDS)}")
    if clip_s is not None and (isinstance(clip_s, bool) or not isinstance(clip_s, (int, float))
                               or not 0.01 <= clip_s <= 10):
        raise ConfigError(f"clip_s: {clip_s!r} must be a number of seconds in [0.01, 10]")
    box_columns = LABEL_BOXES[label]  # the columns every session must have
    src = Path(dataset_dir)
    if not src.is_dir():
        raise ConfigError(f"{src}: not a folder")
    out = Path(out_dir)
    check_output_dir(out, overwrite, "export.json", "an AV-PedAware export")
    ds = open_dataset(src)
    if not ds.sessions:
        raise ConfigError(f"{src / 'dataset.json'}: sessions: the dataset has no sessions")
    # check every session before writing anything
    for s in ds.sessions:
        where = s.dir
        if not (where / META).is_file():
            raise ConfigError(f"{where}: meta.json missing")
        for name, why in (("samples.csv", "the samples"), ("audio.wav", "the audio clips"),
                          ("camera.csv", "the images (camera disabled?)")):
            if not (where / name).is_file():
                raise ConfigError(f"{where / name}: missing; AV-PedAware needs {why}")
        smp = s.samples
        need = ("sample", "t_start_s", "t_center_s", "kept", "split", "frame", "in_fov", *box_columns)
        missing = [c for c in need if c not in smp]
        if missing:
            raise ConfigError(f"{where / 'samples.csv'}: missing column(s) {', '.join(missing)}")
        if "file" not in s.frames or "mask_file" not in s.frames:
            raise ConfigError(f"{where / 'camera.csv'}: needs the file and mask_file columns")
        seg = (s.meta.get("config") or {}).get("samples", {}).get("segment_s")
        if not isinstance(seg, (int, float)):
            raise ConfigError(f"{where / 'meta.json'}: config.samples.segment_s: missing")
        if clip_s is not None and clip_s > seg + 1e-9:
            raise ConfigError(f"clip_s: {clip_s} s is longer than the samples' {seg} s segments "
                              f"({where / 'meta.json'} config.samples.segment_s)")

    try:
        with staged_dir(out) as tmp:
            summary = _write(ds, tmp, kept_only, history, label, clip_s, clouds, Image, progress)
    except (OSError, KeyError, ValueError) as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(f"{src}: cannot be exported ({type(exc).__name__}: {exc})") from None
    return summary


def _cloud(scan: np.ndarray, clouds: str) -> np.ndarray:
    """(N, 4) float32 x, y, z, intensity of an organised scan: every point ("grid"; a no-return point is
    all zeros) or the returns only, ring-major."""
    if clouds == "returns":
        from ..sensors.lidar import flat_points

        return flat_points(scan)
    s = scan.reshape(-1)
    out = np.stack([s["x"], s["y"], s["z"], s["intensity"]], axis=1).astype(np.float32)
    out[s["range"] <= 0] = 0.0
    return out


INDEX_COLUMNS = ("seq", "idx", "session", "sample", "t_center_s", "frame", "scan", "split", "kept", "listed")


def _write(ds, tmp: Path, kept_only: bool, history: int, label: str, clip_s, clouds: str, Image,
           progress) -> dict:
    lists: dict[str, list[str]] = {"train": [], "val": []}
    index: dict[str, list] = {k: [] for k in INDEX_COLUMNS}
    n_clips = 0
    total_s, done_s = sum(s.duration_s for s in ds.sessions), 0.0
    for s in ds.sessions:
        files = _SessionFiles(s, tmp, LABEL_BOXES[label], clip_s, clouds, Image)
        for k in np.unique(files.ids):
            row = files.write(int(k))
            n_clips += 1
            listed = (row["kept"] or not kept_only) and k >= 2 * history and row["complete"]
            if listed:
                lists["val" if row["split"] == "val" else "train"].append(f"{s.dir.name}/{int(k)}.npy")
            if progress is not None:
                progress(done_s + row["t_center_s"], total_s)
            for key, v in (("seq", s.dir.name), ("idx", int(k)), ("session", s.id), ("sample", int(k)),
                           ("t_center_s", row["t_center_s"]), ("frame", row["frame"]), ("scan", row["scan"]),
                           ("split", row["split"]), ("kept", int(row["kept"])), ("listed", int(listed))):
                index[key].append(v)
        done_s += s.duration_s
    for rel, lines in ((TRAIN_LIST, lists["train"]), (VAL_LIST, lists["val"])):
        path = tmp / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("".join(f"{line}\n" for line in lines))
    write_csv(tmp / "index.csv", {k: np.asarray(v) for k, v in index.items()}, {"t_center_s": "%.4f"})
    summary = {"format": "avpedaware", "sessions": len(ds.sessions), "clips": n_clips,
               "train": len(lists["train"]), "val": len(lists["val"]), "kept_only": kept_only, "history": history,
               "lists": {"train": TRAIN_LIST, "val": VAL_LIST},
               "clip_s": clip_s, "clouds": clouds,
               "audio": "float32 (n, M) = int16 / 32768, one clip per sample, channel i = mic i",
               "gt": "float32 (walkers, 7) x y z l w h yaw, LIDAR frame; row 0 = walker 0", "label": label,
               "image_detection": "int64 (walkers,), 1 = box centre in the camera's view",
               "image_semantic": "uint8 (H, W), 1 = any walker",
               "lidar": "float32 (N, 4) x y z intensity, LIDAR frame, " + (
                   "every point of the organised scan (no return: zeros)" if clouds == "grid" else "returns only")}
    write_json(tmp / "export.json", summary)
    return summary


class _SessionFiles:
    """One session's samples as the released code's files, ``<kind>/<session>/<sample>.<ext>``: the audio
    clip, the image and its person mask, the boxes, the in-view labels and the LIDAR cloud (the last
    image and cloud kept, as consecutive samples share them)."""

    def __init__(self, s, tmp: Path, box_columns, clip_s, clouds: str, Image):
        self.s, self.tmp, self.box_columns, self.clouds, self.Image = s, tmp, box_columns, clouds, Image
        self.audio, self.fs = s.audio()
        self.seg_n = round(float(s.meta["config"]["samples"]["segment_s"]) * self.fs)
        self.clip_n = self.seg_n if clip_s is None else round(float(clip_s) * self.fs)
        self.has_lidar = "file" in s.scans and len(s.scans["file"]) > 0
        self.frames_ok = set(s.frames["frame"].astype(int).tolist())
        self.scans_ok = set(s.scans["scan"].astype(int).tolist()) if self.has_lidar else set()
        smp = s.samples
        self.walker = smp["walker"].astype(int) if "walker" in smp else np.zeros(len(smp["sample"]), int)
        self.ids = smp["sample"].astype(int)
        self.last_image: dict[int, tuple] = {}
        self.last_cloud: dict[int, np.ndarray] = {}

    def write(self, k: int) -> dict:
        """Write sample ``k``'s files; returns what the lists and index.csv need of it."""
        s, smp, tmp = self.s, self.s.samples, self.tmp
        rows = np.flatnonzero(self.ids == k)
        rows = rows[np.argsort(self.walker[rows], kind="stable")]
        r0 = int(rows[0])
        i0 = round(float(smp["t_start_s"][r0]) * self.fs) + (self.seg_n - self.clip_n) // 2
        clip = self.audio[i0:i0 + self.clip_n]
        if len(clip) < self.clip_n:
            raise ConfigError(f"{s.dir / 'samples.csv'}: sample {k} runs past the end of audio.wav")
        name = f"{s.dir.name}/{k}"
        _save_npy(tmp / "npy_data" / f"{name}.npy", clip.astype(np.float32) / 32768.0)
        frame = int(smp["frame"][r0])
        scan = int(smp["scan"][r0]) if "scan" in smp else -1
        if frame in self.frames_ok:
            if frame not in self.last_image:
                self.last_image = {frame: (s.image(frame), s.mask(frame))}
            rgb, mask = self.last_image[frame]
            path = tmp / "image" / f"{name}.png"
            path.parent.mkdir(parents=True, exist_ok=True)
            self.Image.fromarray(rgb).save(path, compress_level=1)
            _save_npy(tmp / "image_semantic" / f"{name}.npy", (mask > 0).astype(np.uint8))
        gt = np.array([[float(smp[c][r]) for c in self.box_columns] for r in rows], np.float32)
        _save_npy(tmp / "gt" / f"{name}.npy", gt)
        _save_npy(tmp / "image_detection" / f"{name}.npy",
                  np.array([int(smp["in_fov"][r] > 0.5) for r in rows], np.int64))
        if self.has_lidar and scan in self.scans_ok:
            if scan not in self.last_cloud:
                self.last_cloud = {scan: _cloud(s.scan(scan), self.clouds)}
            path = tmp / "lidar" / f"{name}.bin"
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(np.ascontiguousarray(self.last_cloud[scan], "<f4").tobytes())
        return {"frame": frame, "scan": scan, "kept": bool(smp["kept"][r0] > 0.5), "split": str(smp["split"][r0]),
                "t_center_s": float(smp["t_center_s"][r0]),
                "complete": frame in self.frames_ok and (not self.has_lidar or scan in self.scans_ok)}
