"""Reading a dataset: ``avsim.open(DIR)`` → sessions, samples and arrays (numpy only; no torch).

Works on generated datasets and on ingested real recordings (whose label columns may be absent).
Paths read from the dataset's own files are resolved inside the session folder and refused otherwise.
"""

from __future__ import annotations

import re
from functools import cached_property
from pathlib import Path

import numpy as np

from .config import DatasetError
from .io.files import read_csv, read_json, safe_join

#: The file names of the layout (DATASET.md): the dataset's manifest and each session's metadata.
MANIFEST = "dataset.json"
META = "meta.json"


def _inside(root: Path, rel: str) -> Path:
    return safe_join(root, rel, f"{root}: path")


def read_manifest(root: str | Path, error: type[Exception] = DatasetError) -> dict:
    """``root/dataset.json`` as a dict, or ``error`` naming the file."""
    path = Path(root) / MANIFEST
    if not path.is_file():
        raise error(f"{Path(root)}: not an avsim dataset (dataset.json missing)")
    return read_json(path, error)


def session_dirs(root: str | Path, manifest: dict | None = None, *, error: type[Exception] = DatasetError,
                 session_ok: bool = False) -> list[tuple[str, Path, dict]]:
    """(id, folder, manifest entry) of every session ``dataset.json`` lists — the one reading of a dataset's
    sessions. Each entry must be an object whose ``dir`` (or ``id``) is a plain folder name inside ``root``
    holding ``meta.json``; ``id`` defaults to the folder's name. With ``session_ok`` a session folder itself
    (meta.json, no dataset.json) is a dataset of one. Anything else raises ``error`` naming the entry."""
    root = Path(root)
    if session_ok and (root / META).is_file() and not (root / MANIFEST).is_file():
        return [(root.resolve().name, root.resolve(), {})]
    if not root.is_dir():
        raise error(f"{root}: not a folder")
    if manifest is None:
        if session_ok and not (root / MANIFEST).is_file():
            raise error(f"{root}: neither an avsim dataset (dataset.json) nor a session (meta.json)")
        manifest = read_manifest(root, error)
    where = root / MANIFEST
    sessions = manifest.get("sessions")
    if not isinstance(sessions, list):
        raise error(f"{where}: sessions: expected a list")
    out = []
    for i, s in enumerate(sessions):
        if not isinstance(s, dict):
            raise error(f"{where}: sessions[{i}]: expected an object")
        rel = s.get("dir", s.get("id"))
        path = safe_join(root, rel, f"{where}: sessions[{i}].dir", error)
        if not re.fullmatch(r"[A-Za-z0-9_.-]+", path.name) or path.name.startswith("."):
            raise error(f"{where}: sessions[{i}].dir: {rel!r} is not a plain folder name")
        if not (path / META).is_file():
            raise error(f"{where}: sessions[{i}].dir: {rel!r} is not a session folder (no meta.json)")
        out.append((str(s.get("id", path.name)), path, s))
    return out


class Session:
    """One session folder: its metadata, tables and sensor files."""

    def __init__(self, root: Path, info: dict):
        self.id = str(info.get("id", root.name))
        self.dir = root
        self.info = info

    def __repr__(self) -> str:
        return f"Session({self.id!r}, {self.duration_s:.1f} s, {len(self.samples.get('sample', []))} samples)"

    @cached_property
    def meta(self) -> dict:
        return read_json(self.dir / META)

    @property
    def n_mics(self) -> int:
        """The session's mics: meta.json's positions, or (a recording whose bag had no mic frames, so
        positions are unknown) audio.wav's channels."""
        pos = self.meta.get("mics", {}).get("positions_m")
        if pos:
            return len(pos)
        import soundfile

        return int(soundfile.info(str(self.dir / "audio.wav")).channels)

    @property
    def duration_s(self) -> float:
        return float(self.meta["duration_s"])

    def table(self, name: str, needed: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
        """The columns of the session's CSV ``name`` ({} when it is absent). A file that does not parse, or
        lacks one of the ``needed`` columns, is a DatasetError naming it."""
        path = self.dir / name
        if not path.is_file():
            return {}
        try:
            cols = read_csv(path)
        except (OSError, ValueError) as exc:
            raise DatasetError(f"{path}: unreadable ({exc})") from None
        missing = [c for c in needed if c not in cols]
        if missing:
            raise DatasetError(f"{path}: missing column(s) {', '.join(missing)}")
        return cols

    def sensor_files(self, name: str, key: str, suffixes: tuple[str, ...] = ()) -> list[tuple[int, float, Path]]:
        """(id, t_s, file) of each row of the sensor table ``name`` (``camera.csv`` with ``key`` "frame",
        ``lidar.csv`` with "scan"; [] when absent), every file resolved inside the session folder and present
        (with one of ``suffixes`` when given): a DatasetError naming the table and the file otherwise."""
        cols = self.table(name, (key, "t_s", "file"))
        where, out = f"{self.dir / name}: file", []
        for i, t, f in zip(cols.get(key, ()), cols.get("t_s", ()), cols.get("file", ())):
            path = safe_join(self.dir, str(f), where, DatasetError)
            if not path.is_file() or (suffixes and path.suffix not in suffixes):
                kind = f" or not {', '.join(suffixes)}" if suffixes else ""
                raise DatasetError(f"{where} {f!r} is missing{kind}")
            out.append((int(i), float(t), path))
        return out

    def matrix(self, key: str, field: str, shape: tuple[int | None, ...]) -> np.ndarray:
        """meta.json's ``key.field`` as a float array of ``shape`` (None: any length), or a DatasetError
        naming the field."""
        try:
            m = np.asarray(self.meta[key][field], dtype=float)
        except (KeyError, TypeError, ValueError):
            raise DatasetError(f"{self.dir / META}: {key}.{field}: missing or not numbers") from None
        if m.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, m.shape)):
            raise DatasetError(f"{self.dir / META}: {key}.{field}: shape {m.shape}, expected {shape}")
        return m

    @cached_property
    def samples(self) -> dict[str, np.ndarray]:
        return self.table("samples.csv")

    @cached_property
    def trajectory(self) -> dict[str, np.ndarray]:
        return self.table("trajectory.csv")

    @cached_property
    def footsteps(self) -> dict[str, np.ndarray]:
        return self.table("footsteps.csv")

    @cached_property
    def frames(self) -> dict[str, np.ndarray]:
        return self.table("camera.csv")

    @cached_property
    def scans(self) -> dict[str, np.ndarray]:
        return self.table("lidar.csv")

    @cached_property
    def _audio(self) -> tuple[np.ndarray, int]:
        import soundfile

        data, fs = soundfile.read(self.dir / "audio.wav", dtype="int16", always_2d=True)
        return data, int(fs)

    def audio(self) -> tuple[np.ndarray, int]:
        """(n, M) int16 samples (channel i = mic i of meta.json's mics.positions_m) and the sample rate."""
        return self._audio

    def audio_segment(self, row: int, dtype=np.float32) -> np.ndarray:
        """(n_seg, M) audio of samples.csv row ``row``, scaled to [-1, 1) for float dtypes."""
        data, fs = self._audio
        s = self.samples
        i0 = int(round(s["t_start_s"][row] * fs))
        seg_s = float(self.meta["config"]["samples"]["segment_s"])
        out = data[i0:i0 + int(round(seg_s * fs))]
        return out.astype(dtype) / 32768.0 if np.issubdtype(dtype, np.floating) else out

    def _frame_row(self, frame: int) -> int:
        idx = np.flatnonzero(self.frames.get("frame", np.zeros(0)) == frame)
        if not len(idx):
            raise KeyError(f"{self.id}: camera frame {frame} was not rendered")
        return int(idx[0])

    def image(self, frame: int) -> np.ndarray:
        """(H, W, 3) uint8 RGB of camera frame ``frame``."""
        from PIL import Image

        path = _inside(self.dir, str(self.frames["file"][self._frame_row(frame)]))
        with Image.open(path) as im:
            return np.asarray(im.convert("RGB"))

    def mask(self, frame: int) -> np.ndarray:
        """(H, W) uint8 instance mask: 0 background, walker index + 1."""
        from PIL import Image

        path = _inside(self.dir, str(self.frames["mask_file"][self._frame_row(frame)]))
        with Image.open(path) as im:
            return np.asarray(im)

    def scan(self, scan: int) -> np.ndarray:
        """(beams, columns) structured array of LIDAR scan ``scan`` (see DATASET.md)."""
        idx = np.flatnonzero(self.scans.get("scan", np.zeros(0)) == scan)
        if not len(idx):
            raise KeyError(f"{self.id}: LIDAR scan {scan} was not cast")
        from .io.scans import read_scan

        return read_scan(_inside(self.dir, str(self.scans["file"][int(idx[0])])), self.meta.get("lidar"))


class Dataset:
    """A dataset folder (``dataset.json`` + session folders)."""

    def __init__(self, root: str | Path):
        self.root = Path(root).resolve()  # sessions are resolved too (safe_join): paths relate
        self.manifest = read_manifest(self.root)
        self.sessions = [Session(path, entry) for _, path, entry in session_dirs(self.root, self.manifest)]

    def __repr__(self) -> str:
        return f"Dataset({str(self.root)!r}, {len(self.sessions)} sessions)"

    def __len__(self) -> int:
        return len(self.sessions)

    def __getitem__(self, i: int) -> Session:
        return self.sessions[i]

    def samples(self, kept_only: bool = False, split: str | None = None) -> dict[str, np.ndarray]:
        """All sessions' samples.csv rows, with a ``session`` column (index into ``sessions``)."""
        parts = []
        for i, s in enumerate(self.sessions):
            t = dict(s.samples)
            if not t:
                continue
            t["session"] = np.full(len(t["sample"]), i)
            parts.append(t)
        if not parts:
            return {}
        out = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
        keep = np.ones(len(out["sample"]), bool)
        if kept_only and "kept" in out:
            keep &= out["kept"] > 0.5
        if split is not None and "split" in out:
            keep &= out["split"] == split
        return {k: v[keep] for k, v in out.items()}


def spread_over(ids, k: int) -> np.ndarray:
    """At most ``k`` of ``ids``, evenly spread over them, the first and the last included (a session's frames
    or scans read as a sample of the whole)."""
    ids = np.asarray(ids)
    if len(ids) == 0:
        return ids
    return ids[np.unique(np.linspace(0, len(ids) - 1, min(k, len(ids))).round().astype(int))]


def open(path: str | Path) -> Dataset:
    """Open a dataset folder written by ``avsim generate`` or ``avsim ingest``."""
    return Dataset(path)
