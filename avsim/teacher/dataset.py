"""A dataset labelled (``teacher.csv`` and ``teacher_masks/`` in every session, checksums refreshed), and a
copy of it whose labels are the teacher's only (``teacher_copy``)."""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..config import ConfigError, DatasetError
from ..dataset import MANIFEST
from ..samples import BOX_COLUMNS
from .detect import BoxDetector, Detector, TeacherParams
from .session import TEACHER_FORMATS, label_session


def _write_png(path: Path, mask: np.ndarray) -> None:
    from PIL import Image

    from ..io.files import atomic_path

    with atomic_path(path) as tmp:
        Image.fromarray(np.ascontiguousarray(mask, np.uint8)).save(tmp, format="PNG", compress_level=1)


def refresh_checksums(dataset_dir: str | Path, paths: list[str] | None = None) -> dict:
    """Bring ``dataset.json``'s ``files`` up to date after files were added, changed or removed.

    paths : dataset-relative paths (files or folders) to re-hash; a listed path that no longer exists
    is dropped from the manifest. None: every session folder. Writes the manifest atomically and
    returns its new ``files`` mapping.
    """
    from ..dataset import read_manifest, session_dirs
    from ..io.files import safe_join, sha256, write_json

    root = Path(dataset_dir).resolve()
    manifest_path = root / MANIFEST
    manifest = read_manifest(root)
    files = dict(manifest.get("files", {}))
    if paths is None:
        paths = [path.name for _, path, _ in session_dirs(root, manifest)]
    for rel in paths:
        rel = Path(rel).as_posix().rstrip("/")
        target = safe_join(root, rel, f"{manifest_path}: path to re-hash", DatasetError)
        stale = [k for k in files if k == rel or k.startswith(rel + "/")]
        for k in stale:
            if not (root / k).is_file():
                del files[k]
        if target.is_file():
            files[rel] = sha256(target)
        elif target.is_dir():
            for f in sorted(q for q in target.rglob("*") if q.is_file() and not q.name.startswith(".")):
                files[f.relative_to(root).as_posix()] = sha256(f)
    manifest["files"] = dict(sorted(files.items()))
    write_json(manifest_path, manifest)
    return manifest["files"]


def label_dataset(dataset_dir: str | Path, detector: Detector | None = None,
                  params: TeacherParams = TeacherParams(),
                  progress: Callable[[int, int], None] | None = None,
                  box_detector: BoxDetector | None = None, workers: int = 1) -> dict:
    """Write teacher labels into every session of a dataset (generated or ingested).

    Per session: ``teacher.csv`` (:data:`TEACHER_COLUMNS`) and ``teacher_masks/NNNNNN.png`` (NNNNNN =
    sample id; uint8, 0 = background, det + 1 = that teacher row's person; 1 = person when a detector
    supplied S), written atomically; old masks not rewritten are removed; then ``dataset.json``'s
    checksums are refreshed. ``detector(image (H, W, 3) uint8 RGB) -> (in_view, mask (H, W) bool)``
    replaces the LIDAR teacher's D and S (the boxes stay the LIDAR's).
    ``box_detector(points (N, 4) float32 x, y, z, intensity) -> (boxes (n, 7), scores (n,))`` replaces
    the geometric boxes (e.g. OpenPCDet's PointRCNN trained on the KITTI export of simulated data); D and
    S then come from its boxes (S refined by the foreground points inside each box). ``workers``: processes
    that read and cluster each session's scans (the same labels whatever the number).
    Returns {session id: {"samples": n, "detections": n}}.
    """
    from .. import dataset as ds
    from ..io.files import write_csv

    data = ds.open(dataset_dir)
    summary, touched = {}, []
    for n, session in enumerate(data.sessions):
        cols, masks = label_session(session, detector, params, box_detector=box_detector, workers=workers)
        mdir = session.dir / "teacher_masks"
        mdir.mkdir(exist_ok=True)
        for sid, m in masks.items():
            _write_png(mdir / f"{sid:06d}.png", m)
        wanted = {f"{sid:06d}.png" for sid in masks}
        for old in mdir.glob("*.png"):
            if old.name not in wanted:
                old.unlink()
        write_csv(session.dir / "teacher.csv", cols, TEACHER_FORMATS)
        rel = session.dir.relative_to(data.root).as_posix()
        touched += [f"{rel}/teacher.csv", f"{rel}/teacher_masks"]
        summary[session.id] = {"samples": len(masks), "detections": int(np.sum(cols["det"] >= 0))}
        if progress:
            progress(n + 1, len(data.sessions))
    refresh_checksums(data.root, touched)
    return summary


#: The marker file of a teacher-labelled copy.
TEACHER_COPY_MARKER = ".teacher-copy"


def _link_tree(src: Path, dst: Path, skip) -> list[Path]:
    """Hard-link (else copy) every file of ``src`` into ``dst`` except those ``skip(rel)`` names;
    returns the skipped files (relative to ``src``)."""
    skipped = []
    for f in sorted(src.rglob("*")):
        rel = f.relative_to(src)
        if f.is_dir():
            continue
        if skip(rel):
            skipped.append(rel)
            continue
        (dst / rel).parent.mkdir(parents=True, exist_ok=True)
        try:
            os.link(f, dst / rel)
        except OSError:
            shutil.copy2(f, dst / rel)
    return skipped


def check_copy_target(src: str | Path, dst: str | Path, overwrite: bool = False) -> None:
    """Refuse a teacher-copy target inside (or around) the labelled dataset, or one that is not empty
    and not an earlier teacher copy (unless ``overwrite``)."""
    from ..io.files import check_output_dir

    src, final = Path(src).resolve(), Path(dst).resolve()
    if final.is_relative_to(src) or src.is_relative_to(final):
        raise ConfigError(f"--copy-to {final}: must lie outside the labelled dataset {src}")
    check_output_dir(final, overwrite, TEACHER_COPY_MARKER, "a teacher-labelled copy")


def teacher_copy(src: str | Path, dst: str | Path, overwrite: bool = False) -> dict:
    """A copy of a teacher-labelled dataset (``avsim label`` run on it) whose labels are the teacher's,
    for ``avsim train`` (``avsim label DIR --copy-to OUT``): how real recordings become training data.

    Per session: ``samples.csv`` gets the box, in_fov and walker (= the detection) of each sample's
    highest-scoring teacher detection; samples without one are no longer ``kept`` (nothing to learn
    from); ``camera.csv`` keeps frame, t_s, file and points ``mask_file`` at the sample's teacher mask
    (so the person mask S is the teacher's); the exact masks, ``trajectory.csv``, ``footsteps.csv`` and
    the per-walker camera columns are left out. Files are hard links where possible. Returns counts.
    """
    from ..dataset import open as open_dataset
    from ..io.files import staged_dir

    data = open_dataset(src)
    check_copy_target(data.root, dst, overwrite)
    with staged_dir(Path(dst).resolve()) as tmp:
        return _write_teacher_copy(data, tmp)


def _write_teacher_copy(data, dst: Path) -> dict:
    """:func:`teacher_copy`'s files, written into the staging folder ``dst``."""
    from ..io.files import read_csv, sha256, write_csv, write_json
    from ..samples import FORMATS, PED_COLUMNS, SAMPLE_COLUMNS

    src = data.root
    counts = {"samples": 0, "kept_exact": 0, "kept_teacher": 0}
    exact_only = {"samples.csv", "camera.csv", "trajectory.csv", "footsteps.csv"}
    # The linked files keep the source manifest's checksums; what is left out is dropped from it and
    # the two rewritten tables are re-hashed.
    files = dict(data.manifest.get("files", {}))
    for s in data.sessions:
        rel = s.dir.relative_to(src)
        if not (s.dir / "teacher.csv").is_file():
            raise ConfigError(f"{s.dir}: no teacher.csv; run `avsim label {src}` first")
        out = dst / rel
        skipped = _link_tree(s.dir, out, lambda r: str(r) in exact_only or r.name.endswith("_mask.png"))
        for f in skipped:
            files.pop((rel / f).as_posix(), None)
        S, T, C = s.samples, read_csv(s.dir / "teacher.csv"), s.frames
        first = np.unique(S["sample"], return_index=True)[1]  # one row per sample (the student's unit)
        S = {k: v[first] for k, v in S.items()}
        n = len(S["sample"])
        box = np.full((n, 7), np.nan)
        walker, in_fov, has = np.zeros(n, int), np.zeros(n, int), np.zeros(n, bool)
        mask_of: dict[int, str] = {}
        t_sample = T["sample"].astype(int)
        for i, sid in enumerate(S["sample"].astype(int)):
            rows = np.flatnonzero(t_sample == sid)
            if not len(rows):
                continue
            mask_of.setdefault(int(S["frame"][i]), str(T["mask_file"][rows[0]]))
            dets = rows[T["det"][rows] >= 0]
            if len(dets):
                best = dets[np.argmax(T["score"][dets])]
                box[i] = [T[c][best] for c in BOX_COLUMNS]
                walker[i], in_fov[i], has[i] = int(T["det"][best]), int(T["in_fov"][best]), True
            else:
                in_fov[i] = int(T["in_fov"][rows[0]])
        kept = (S["kept"] > 0.5) & has
        counts["samples"] += n
        counts["kept_exact"] += int(np.sum(S["kept"] > 0.5))
        counts["kept_teacher"] += int(kept.sum())
        new = {**S, "sample": S["sample"].astype(int), "walker": walker, "kept": kept.astype(int),
               "frame": S["frame"].astype(int), "scan": S["scan"].astype(int), "in_fov": in_fov,
               **{c: box[:, j] for j, c in enumerate(BOX_COLUMNS)},
               # the teacher's box is a pedestrian box (size prior, the track's heading): both labels
               **{c: box[:, j] for j, c in enumerate(PED_COLUMNS)}}
        new = {c: new[c] for c in SAMPLE_COLUMNS}
        write_csv(out / "samples.csv", new, FORMATS)
        frames = C["frame"].astype(int)
        use = np.array([f in mask_of for f in frames], bool)
        write_csv(out / "camera.csv", {"frame": frames[use], "t_s": C["t_s"][use], "file": C["file"][use],
                                       "mask_file": np.array([mask_of[f] for f in frames[use]], str)})
        for name in ("samples.csv", "camera.csv"):
            files[(rel / name).as_posix()] = sha256(out / name)
    manifest = dict(data.manifest)
    manifest["labels"] = {"source": "teacher", "teacher_copy_of": str(src)}
    manifest["files"] = dict(sorted(files.items()))
    write_json(dst / MANIFEST, manifest)
    (dst / TEACHER_COPY_MARKER).write_text(str(src) + "\n")
    return counts
