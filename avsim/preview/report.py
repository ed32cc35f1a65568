"""``avsim preview DIR --html``: one self-contained page per dataset.

Per session: the map with trajectories and footsteps, a contact sheet of camera frames with projected
3D boxes and mask outlines, a LIDAR bird's-eye view, the spectrogram of mic 0 with the footsteps'
arrival times marked, and GCC-PHAT TDOA against the ground truth from ``footsteps.csv``.
"""

from __future__ import annotations

import base64
import html
import io
import tempfile
from pathlib import Path

import numpy as np

from ..dataset import MANIFEST, META
from ..io.files import read_csv, read_json, write_text
from . import _sessions, map_png


def _png_b64(path: Path) -> str:
    return base64.b64encode(Path(path).read_bytes()).decode()


def _fig_b64(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode()


def spectrogram_b64(session_dir: Path, seconds: float = 12.0) -> str | None:
    """Log-mel spectrogram of mic 0 (first ``seconds``), footstep direct-sound arrivals marked."""
    if not (session_dir / "audio.wav").is_file():
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import soundfile

    from ..features import log_mel

    x, fs = soundfile.read(session_dir / "audio.wav", dtype="float32", always_2d=True,
                           frames=int(seconds * soundfile.info(str(session_dir / "audio.wav")).samplerate))
    n_fft, hop = 2048 * fs // 48000, 1024 * fs // 48000
    spec = log_mel(x[:, 0], fs, n_fft=n_fft, hop=hop, n_mels=64)
    steps = read_csv(session_dir / "footsteps.csv")
    fig, ax = plt.subplots(figsize=(11, 3.2), dpi=100)
    ax.imshow(spec, origin="lower", aspect="auto", cmap="magma",
              extent=(0, len(x) / fs, 0, spec.shape[0]))
    sel = steps["t_arrival_mic0"] < len(x) / fs
    for t, kind in zip(steps["t_arrival_mic0"][sel], steps["kind"][sel]):
        ax.axvline(t, color="cyan" if kind == "heel" else "lime", lw=0.7, alpha=0.8)
    ax.set_xlabel("time (s)  — cyan: heel strike arrivals, green: forefoot contacts (mic 0)")
    ax.set_ylabel("mel band")
    ax.set_title(f"{session_dir.name}: log-mel spectrogram, mic 0 (window {n_fft}, hop {hop})")
    fig.tight_layout()
    return _fig_b64(fig)


def tdoa_b64(session_dir: Path, max_events: int = 300) -> tuple[str | None, dict]:
    """Scatter of GCC-PHAT TDOA (onset window) against the geometric truth, all 6 pairs."""
    if not (session_dir / "audio.wav").is_file():
        return None, {}
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import soundfile

    from ..features import (
        gcc_phat_tdoa,
        mic_pairs,
    )

    meta = read_json(session_dir / META)
    x, fs = soundfile.read(session_dir / "audio.wav", dtype="float32", always_2d=True)
    steps = read_csv(session_dir / "footsteps.csv")
    heel = np.flatnonzero(steps["kind"] == "heel")[:max_events]
    mics = np.array(meta["mics"]["positions_m"])
    arr = np.stack([steps[f"t_arrival_mic{m}"][heel] for m in range(len(mics))], axis=1)
    pairs = mic_pairs(len(mics))
    est = gcc_phat_tdoa(x.T, fs, mics, c_mps=meta["speed_of_sound_mps"], onsets_s=arr.min(axis=1),
                        band_hz=(200.0, min(8000.0, fs / 2 - 1)))
    truth = np.stack([arr[:, i] - arr[:, j] for i, j in pairs], axis=1)
    err = np.abs(est - truth) * fs
    fig, ax = plt.subplots(figsize=(5.5, 5.2), dpi=100)
    lim = np.abs(truth).max() * 1e3 * 1.1
    ax.plot([-lim, lim], [-lim, lim], "k-", lw=0.6)
    for p, (i, j) in enumerate(pairs):
        ax.plot(truth[:, p] * 1e3, est[:, p] * 1e3, ".", ms=3, label=f"mics {i}-{j}")
    ax.set_xlabel("ground-truth TDOA (ms)")
    ax.set_ylabel("GCC-PHAT TDOA (ms)")
    ax.set_title(f"median |error| {np.median(err):.2f} samples")
    ax.legend(fontsize=7)
    ax.set_aspect("equal")
    fig.tight_layout()
    stats = {"events": len(heel), "median_error_samples": float(np.median(err)),
             "share_over_100us": float(np.mean(err / fs > 100e-6))}
    return _fig_b64(fig), stats


def _lidar_scan_with_walker(session_dir: Path) -> int | None:
    if not (session_dir / "lidar.csv").is_file():
        return None
    scans = read_csv(session_dir / "lidar.csv")
    counts = [v for k, v in scans.items() if k.startswith("points_walker_")]
    if not len(scans.get("scan", [])):
        return None
    best = int(np.argmax(np.sum(counts, axis=0))) if counts else 0
    return int(scans["scan"][best])


def html_report(dataset_dir: Path, out_html: Path | None = None) -> Path:
    """Write the self-contained HTML page (images inlined) and return its path."""
    dataset_dir = Path(dataset_dir)
    sessions = _sessions(dataset_dir)
    out_html = Path(out_html) if out_html else dataset_dir / "preview" / "report.html"
    parts = [f"<h1>avsim dataset: {html.escape(str(dataset_dir))}</h1>"]
    manifest = dataset_dir / MANIFEST
    if manifest.is_file():
        data = read_json(manifest)
        parts.append(f"<p>{len(sessions)} sessions, seed {data.get('seed')}, scene "
                     f"{html.escape(str(data.get('scene')))}, avsim {data.get('avsim_version')}; "
                     f"command <code>{html.escape(str(data.get('command')))}</code></p>")
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        for s in sessions:
            meta = read_json(s / META)
            walkers = ", ".join(f"person {w['person']} ({w['height_m']:.2f} m, {w['footwear']}, "
                                f"{w['speed_mps']:.2f} m/s)" for w in meta["walkers"])
            rt60 = meta["room"].get("rt60_s")
            parts.append(f"<h2>{html.escape(s.name)}</h2><p>{meta['duration_s']:.0f} s; {walkers}"
                         + (f"; RT60 (T30) {rt60:.2f} s" if rt60 else "") + "</p>")
            figs = [("map", _png_b64(map_png(s, tmp / f"{s.name}_map.png")))]
            if (s / "camera.csv").is_file():
                from .camera import contact_sheet

                figs.append(("camera frames with projected 3D boxes and mask outlines",
                             _png_b64(contact_sheet(s, tmp / f"{s.name}_sheet.png"))))
            scan = _lidar_scan_with_walker(s)
            if scan is not None:
                from .lidar import bev_png

                figs.append((f"LIDAR scan {scan}, bird's-eye view by instance",
                             _png_b64(bev_png(s, scan, tmp / f"{s.name}_bev.png"))))
            spec = spectrogram_b64(s)
            if spec:
                figs.append(("spectrogram with footstep arrivals", spec))
            tdoa, stats = tdoa_b64(s)
            if tdoa:
                figs.append((f"GCC-PHAT TDOA vs ground truth ({stats['events']} heel strikes, "
                             f"{100 * stats['share_over_100us']:.0f} % over 100 µs)", tdoa))
            for title, b64 in figs:
                parts.append(f"<figure><img alt='{html.escape(title)}' src='data:image/png;base64,{b64}'>"
                             f"<figcaption>{html.escape(title)}</figcaption></figure>")
    page = ("<!doctype html><html><head><meta charset='utf-8'><title>avsim preview</title><style>"
            "body{font-family:sans-serif;margin:24px;max-width:1400px}img{max-width:100%;"
            "border:1px solid #ccc}figure{margin:12px 0}figcaption{color:#444;font-size:90%}"
            "</style></head><body>" + "\n".join(parts) + "</body></html>\n")
    write_text(out_html, page)
    return out_html
