"""The footstep gallery (``avsim footsteps``): each shoe × floor preset's dry sounds to listen to and its
octave-band spectrum to look at.

For each preset: ``<footwear>_<floor>.wav`` — eight heel-and-forefoot steps of one walker at a walking
rhythm (heel every 0.55 s, forefoot ``HEEL_TO_TOE_S`` later, ``toe_level_offset_db`` quieter), dry (no room),
mono 48 kHz PCM_16, scaled so its loudest sample is −3 dBFS (the scale is in the JSON); ``spectra.png`` —
every preset's heel and forefoot octave-band levels (dB SPL at 1 m over the level window, mean power over
the draws) side by side; ``footsteps.json`` — those levels, each sound's broadband level and the scale.

No reference curves are drawn: ``footsteps/REFERENCES.md`` found no published octave-band spectra or
levels at 1 m of airborne footstep sound to compare with (only the qualitative two-band picture of Ekimov
& Sabatier 2006).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ...config import ConfigError
from ...io.files import check_output_dir, staged_dir, write_json
from ...rng import stream
from .footsteps import FLOORS, FOOTWEARS, P_REF, load_preset, synth_contacts
from .levels import OCTAVES_HZ as SNR_OCTAVES_HZ
from .levels import band_energies, octave_bands

OCTAVES_HZ = (63, *SNR_OCTAVES_HZ)  # footsteps.csv's octaves and the thump's 63 Hz
HEEL_TO_TOE_S = 0.14
STEP_S = 0.55
STEPS = 8


def presets(names: list[str] | None) -> list[tuple[str, str]]:
    """(footwear, floor) of each ``footwear_floor`` name; None: all nine."""
    every = [(fw, fl) for fw in FOOTWEARS for fl in FLOORS]
    if not names:
        return every
    out = []
    for name in names:
        fw, _, fl = name.partition("_")
        if (fw, fl) not in every:
            raise ConfigError(f"--preset {name!r}: not a preset; presets are "
                              + ", ".join(f"{a}_{b}" for a, b in every))
        out.append((fw, fl))
    return out


def octave_levels(x: np.ndarray, fs: int, window_s: float) -> np.ndarray:
    """(k, len(OCTAVES_HZ)) dB SPL: each row's octave-band rms level over its first ``window_s``
    (:func:`~.levels.band_energies`, the sound before its onset being silence)."""
    n = max(1, int(round(window_s * fs)))
    e = band_energies(np.atleast_2d(x)[:, :n], fs, octave_bands(OCTAVES_HZ, fs))
    with np.errstate(divide="ignore"):
        return 10 * np.log10(e / n / P_REF**2)


def write_gallery(out_dir: str | Path, names: list[str] | None = None, *, level_db: float = 62.0,
                  toe_offset_db: float = -8.0, fs: int = 48000, seed: int = 0, window_s: float = 0.05,
                  overwrite: bool = False) -> dict:
    """Write the gallery of ``names`` (default every preset) into ``out_dir``; returns footsteps.json's dict."""
    import soundfile as sf

    if not 20.0 <= level_db <= 120.0:
        raise ConfigError(f"--level-db: {level_db} is outside [20, 120] dB SPL at 1 m")
    chosen = presets(names)
    out = Path(out_dir)
    check_output_dir(out, overwrite, "footsteps.json", "a footstep gallery")
    summary: dict = {"level_db": level_db, "toe_offset_db": toe_offset_db, "fs_hz": fs, "seed": seed,
                     "window_s": window_s, "octaves_hz": list(OCTAVES_HZ), "presets": {}}
    rng = stream(seed, "gallery", 0, "footsteps")
    with staged_dir(out) as tmp:
        for fw, fl in chosen:
            preset = load_preset(fw, fl)
            kinds = ["heel", "toe"] * STEPS
            levels = [level_db, level_db + toe_offset_db] * STEPS
            sounds = synth_contacts(preset, kinds, levels, fs, rng, window_s)
            n = int(math.ceil((STEPS * STEP_S + HEEL_TO_TOE_S) * fs)) + sounds.shape[1]
            track = np.zeros(n)
            for i, s in enumerate(sounds):
                k = int(round(((i // 2) * STEP_S + (i % 2) * HEEL_TO_TOE_S) * fs))
                track[k:k + len(s)] += s
            scale = 10 ** (-3 / 20) / float(np.max(np.abs(track)))
            name = f"{fw}_{fl}"
            sf.write(tmp / f"{name}.wav", np.round(track * scale * 32767).astype(np.int16), fs, subtype="PCM_16")
            bands = {}
            for kind in ("heel", "toe"):
                lv = octave_levels(sounds[[k == kind for k in kinds]], fs, window_s)
                bands[kind] = (10 * np.log10(np.mean(10 ** (lv / 10), axis=0))).tolist()
            w = max(1, int(round(window_s * fs)))
            broad = 10 * np.log10(np.mean(sounds[:, :w] ** 2, axis=1) / P_REF**2)
            summary["presets"][name] = {
                "file": f"{name}.wav", "pascal_per_unit": 1.0 / (scale * 32767),
                "octave_db_spl": bands,
                "level_db_spl": {"heel": float(np.mean(broad[0::2])), "toe": float(np.mean(broad[1::2]))}}
        _plot(summary, tmp / "spectra.png")
        write_json(tmp / "footsteps.json", summary)
    return summary


def _plot(summary: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(summary["presets"])
    cols = min(3, len(names))
    rows = -(-len(names) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.0 * rows), dpi=100, squeeze=False,
                             sharey=True)
    x = np.arange(len(OCTAVES_HZ))
    for ax, name in zip(axes.ravel(), names):
        b = summary["presets"][name]["octave_db_spl"]
        ax.bar(x - 0.2, b["heel"], 0.4, label="heel", color="tab:blue")
        ax.bar(x + 0.2, b["toe"], 0.4, label="forefoot", color="tab:orange")
        ax.set_xticks(x, [f"{f}" if f < 1000 else f"{f // 1000}k" for f in OCTAVES_HZ], fontsize=8)
        ax.set_title(name, fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    for ax in axes.ravel()[len(names):]:
        ax.axis("off")
    axes[0, 0].set_ylabel("dB SPL at 1 m")
    axes[0, 0].legend(fontsize=8)
    lo = min(min(v["octave_db_spl"]["toe"]) for v in summary["presets"].values())
    axes[0, 0].set_ylim(max(lo - 5, 0), summary["level_db"] + 5)
    fig.suptitle(f"Dry footsteps, octave bands over the first {summary['window_s'] * 1e3:.0f} ms "
                 f"(heel {summary['level_db']:.0f} dB SPL at 1 m; no published reference spectra to overlay)",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
