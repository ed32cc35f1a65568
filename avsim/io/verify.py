"""``avsim verify DIR``: presence, checksums, shapes and cross-references of a dataset."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..config import ConfigError
from ..dataset import MANIFEST, META
from ..io.files import read_csv, safe_join, sha256


def verify(root: str | Path, progress=None) -> list[str]:
    """Every problem found, as a message naming the file (empty when the dataset is intact). Paths the
    dataset names are untrusted: one that leaves its folder is reported, never opened."""
    root = Path(root).resolve()
    problems: list[str] = []
    path = root / MANIFEST
    if not path.is_file():
        return [f"{path}: missing (not an avsim dataset)"]
    try:
        manifest = json.loads(path.read_text())
    except ValueError as exc:
        return [f"{path}: not valid JSON ({exc})"]
    files = manifest.get("files", {})
    for i, (rel, digest) in enumerate(sorted(files.items())):
        target = _inside(root, rel, "dataset.json files", problems)
        if target is None:
            pass
        elif not target.is_file():
            problems.append(f"{rel}: missing")
        elif sha256(target) != digest:
            problems.append(f"{rel}: checksum mismatch (the file changed since it was written)")
        if progress:
            progress(i + 1, len(files))
    for k, s in enumerate(manifest.get("sessions", [])):
        d = _inside(root, s.get("dir") if isinstance(s, dict) else None, f"dataset.json sessions[{k}].dir",
                    problems)
        if d is None:
            continue
        listed = {r for r in files if r.startswith(f"{s.get('dir')}/")}
        if d.is_dir():
            for p in sorted(d.rglob("*")):
                rel = p.relative_to(root).as_posix()
                if p.is_file() and rel not in listed:
                    problems.append(f"{rel}: not in the manifest")
        problems += _check_session(root, d)
    return problems


def _inside(root: Path, rel, what: str, out: list[str]) -> Path | None:
    """``root / rel`` when it stays inside ``root``; else None, with the problem noted (nothing opened)."""
    try:
        return safe_join(root, str(rel) if isinstance(rel, str) else rel, what)  # (numpy str → str)
    except ConfigError as exc:
        out.append(str(exc))
        return None


def _table(d: Path, file: str, name: str, out: list[str]):
    """The CSV's columns, or None (with the problem noted) when it is absent or unreadable."""
    if not (d / file).is_file():
        return None
    try:
        return read_csv(d / file)
    except Exception as exc:
        out.append(f"{name}/{file}: unreadable ({type(exc).__name__})")
        return None


def _check_session(root: Path, d: Path) -> list[str]:
    out: list[str] = []
    name = d.relative_to(root).as_posix()
    try:
        meta = json.loads((d / META).read_text())
    except (OSError, ValueError) as exc:
        return [f"{name}/meta.json: unreadable ({exc})"]
    if (d / "audio.wav").is_file():
        try:
            import soundfile

            info = soundfile.info(str(d / "audio.wav"))
            pos = meta["mics"].get("positions_m")  # unknown (None) in a recording whose bag had no mic TF
            n_mics = len(pos) if pos else info.channels
            if info.channels != n_mics or info.samplerate != meta["mics"]["fs_hz"] or info.subtype != "PCM_16":
                out.append(f"{name}/audio.wav: {info.channels} ch, {info.samplerate} Hz, {info.subtype}; "
                           f"expected {n_mics} ch (one per mic), {meta['mics']['fs_hz']} Hz, PCM_16")
            expect = round(meta["duration_s"] * meta["mics"]["fs_hz"])
            if abs(info.frames - expect) > 1:
                out.append(f"{name}/audio.wav: {info.frames} frames; expected {expect}")
        except Exception as exc:
            out.append(f"{name}/audio.wav: unreadable ({exc})")
    frames = _table(d, "camera.csv", name, out)
    if frames is not None:
        from PIL import Image

        w, h = meta["camera"]["width"], meta["camera"]["height"]
        for col in ("file", "mask_file"):
            for rel in frames.get(col, []):
                p = _inside(d, rel, f"{name}/camera.csv {col}", out)
                if p is None:
                    continue
                try:
                    with Image.open(p) as im:
                        if im.size != (w, h):
                            out.append(f"{name}/{rel}: {im.size[0]}x{im.size[1]}; expected {w}x{h}")
                except Exception:
                    out.append(f"{name}/{rel}: missing or not an image")
    scans = _table(d, "lidar.csv", name, out)
    if scans is not None:
        shape = (len(meta["lidar"]["beam_altitude_deg"]), meta["lidar"]["columns"])
        for rel in scans.get("file", []):
            p = _inside(d, rel, f"{name}/lidar.csv file", out)
            if p is None:
                continue
            try:
                out += _check_scan(p, shape, f"{name}/{rel}")
            except Exception:
                out.append(f"{name}/{rel}: missing or not a scan (.npz compact, or .npy)")
    smp = _table(d, "samples.csv", name, out)
    if smp is not None:
        if frames is not None and len(smp.get("frame", [])):
            missing = np.setdiff1d(smp["frame"], frames["frame"])
            if len(missing):
                out.append(f"{name}/samples.csv: frames {missing[:5].astype(int).tolist()} are not in camera.csv")
        if scans is not None and len(smp.get("scan", [])):
            missing = np.setdiff1d(smp["scan"], scans["scan"])
            if len(missing):
                out.append(f"{name}/samples.csv: scans {missing[:5].astype(int).tolist()} are not in lidar.csv")
    return out


def _check_scan(p: Path, shape: tuple[int, int], name: str) -> list[str]:
    """A scan file's layout without decoding it (the checksum already vouches for its bytes)."""
    from .scans import layout_problem

    problem = layout_problem(p, shape)
    return [] if problem is None else [f"{name}: {problem}"]
