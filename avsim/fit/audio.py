"""The audio a rig records: its noise floor, the mains hum, the walkers' cadence, each microphone's gain and a
faulty mic.

Everything is read from the samples alone (int16 → full-scale units); levels in dB SPL need the rig's
calibration, the level of a full-scale sine's peak (``full_scale_db_spl``: the simulator's, 110 dB, unless
the user knows their own).

* **Quiet frames**: the 200 ms frames whose power, summed over the healthy mics, is in the lowest
  :data:`QUIET_SHARE` of the recording — between footsteps and their decays. The noise level is their
  mean power. Picking the quietest frames of a fluctuating, drifting noise reads it low: on ten simulated
  rooms by 0.1–1.4 dB (50 ms frames: 0.3–2.0 dB; a larger share lets loud steps in).
* **Mains**: a Welch spectrum of every mic, averaged over the mics, in segments of up to
  :data:`MAINS_SEGMENT_S` (a drifting machine's hum is a line a few hundredths of a hertz wide, and the
  longer the segment the lower the broadband floor under it: at 1 s segments a simulated hum stands 1–2 dB
  out, at 30 s 5–15 dB); median-averaged when there are three segments or more, so footsteps do not count.
  For 50 and 60 Hz, the median over the first six harmonics of each harmonic's height over its neighbours
  (3–10 Hz away). The higher of the two wins when it is at least :data:`MAINS_MIN_DB` up and
  :data:`MAINS_MARGIN_DB` above the other; else no hum. The harmonics end at 360 Hz, so the samples are
  first brought down to about :data:`MAINS_RATE_HZ` (a polyphase low-pass: the heights are the full-rate
  spectrum's to 0.01 dB on a simulated 6-minute session, ten times sooner).
* **Gains**: each mic's quiet power per octave 500 Hz – 4 kHz against the array's mean (low octaves are
  left out: there the room's modes make the level depend on where a mic stands), the median over the
  octaves, then centred on the healthy mics' mean.
* **Cadence**: the level of the array (the mics' median, so a faulty mic does not count) in 10 ms frames
  of 200 Hz – 4 kHz; its peaks at least :data:`STEP_PROMINENCE_DB` above the quietest fifth and the
  surrounding level, at least :data:`MIN_STEP_S` apart (one per step: the heel, which is the louder
  contact), are steps; the cadence is one over the median interval between consecutive steps of
  :data:`MIN_STEP_S` – :data:`MAX_STEP_S` (pauses and missed steps fall outside). One walker at a time:
  with several the intervals mix.
* **Faults**: *clipped* — more than :data:`CLIP_SHARE` of the samples sit at the channel's extreme value;
  *dead* — its quiet level is :data:`DEAD_DB` or more below the other mics' median; *noisy* — it is
  :data:`NOISY_DB` or more above it.
"""

from __future__ import annotations

import numpy as np

FRAME_S = 0.2
QUIET_SHARE = 0.2
MAINS_SEGMENT_S = 30.0
MAINS_RATE_HZ = 2000.0
MAINS_MIN_DB = 3.0
MAINS_MARGIN_DB = 2.0
CLIP_SHARE = 1e-4
DEAD_DB = 10.0
NOISY_DB = 6.0
GAIN_OCTAVES_HZ = (500.0, 1000.0, 2000.0, 4000.0)
STEP_FRAME_S = 0.01
STEP_PROMINENCE_DB = 6.0
MIN_STEP_S = 0.3
MAX_STEP_S = 1.0


def _frame_powers(x: np.ndarray, fs: int, bands) -> np.ndarray:
    """(frames, mics, 1 + len(bands)) mean-square power: the whole band, then each (lo, hi) band."""
    import scipy.fft as sfft

    n = int(round(FRAME_S * fs))
    frames = len(x) // n
    out = np.empty((frames, x.shape[1], 1 + len(bands)))
    f = sfft.rfftfreq(n, 1 / fs)
    sel = [(f >= lo) & (f < hi) for lo, hi in bands]
    step = max(1, 2_000_000 // (n * x.shape[1]))
    for a in range(0, frames, step):
        b = min(frames, a + step)
        seg = x[a * n: b * n].reshape(b - a, n, x.shape[1]).astype(np.float64)
        out[a:b, :, 0] = np.mean(seg ** 2, axis=1)
        spec = np.abs(sfft.rfft(seg, axis=1)) ** 2 * (2.0 / n ** 2)   # Parseval: sum = mean square
        for k, m in enumerate(sel):
            out[a:b, :, 1 + k] = spec[:, m].sum(axis=1)
    return out


def find_fault(x_int: np.ndarray, quiet_db: np.ndarray) -> dict:
    """{"kind": none|dead|clipped|noisy, "mic", "evidence"} from the raw samples and each mic's quiet level."""
    m = x_int.shape[1]
    peak = np.abs(x_int.astype(np.int32)).max(axis=0)
    at_peak = np.array([np.mean(np.abs(x_int[:, i].astype(np.int32)) == peak[i]) for i in range(m)])
    if m >= 2:
        i = int(np.argmax(at_peak))
        if at_peak[i] > CLIP_SHARE and peak[i] > 0:
            return {"kind": "clipped", "mic": i, "evidence": f"{at_peak[i]:.2%} of its samples at ±{peak[i]} "
                    f"(clip level {20 * np.log10(peak[i] / 32767):.1f} dBFS)"}
        others = np.array([np.median(np.delete(quiet_db, j)) for j in range(m)])
        d = quiet_db - others
        if m >= 3:
            lo, hi = int(np.argmin(d)), int(np.argmax(d))
            if d[lo] <= -DEAD_DB:
                return {"kind": "dead", "mic": lo, "evidence": f"quiet level {d[lo]:+.1f} dB against the others"}
            if d[hi] >= NOISY_DB:
                return {"kind": "noisy", "mic": hi, "evidence": f"quiet level {d[hi]:+.1f} dB against the others"}
    return {"kind": "none", "evidence": "no mic clipped, dead or noisy by the rules above"}


def mains(x: np.ndarray, fs: int) -> dict:
    """{"mains_hz": 50 | 60 | None, "prominence_db": {50: dB, 60: dB}}: the hum's harmonic series."""
    from scipy.signal import resample_poly, welch

    q = max(1, int(fs // MAINS_RATE_HZ))
    rate = fs / q
    if q > 1:
        x = resample_poly(x, 1, q, axis=0)
    n = min(len(x), int(MAINS_SEGMENT_S * rate))
    f, p = welch(x, fs=rate, nperseg=n, axis=0, average="median" if len(x) >= 2 * n else "mean")
    p = p.mean(axis=1)
    score = {}
    for base in (50, 60):
        heights = []
        for k in range(1, 7):
            fk = base * k
            at = p[np.argmin(np.abs(f - fk))]
            ring = p[(np.abs(f - fk) >= 3) & (np.abs(f - fk) <= 10)]
            heights.append(10 * np.log10(at / np.median(ring)))
        score[base] = float(np.median(heights))
    best, other = sorted(score, key=lambda b: score[b], reverse=True)
    found = score[best] >= MAINS_MIN_DB and score[best] - score[other] >= MAINS_MARGIN_DB
    return {"mains_hz": best if found else None,
            "prominence_db": {str(k): round(v, 2) for k, v in score.items()}}


def step_times(x: np.ndarray, fs: int, healthy=None) -> np.ndarray:
    """Times (s, the 10 ms frames' starts) of the array level's step peaks (see the module's doc)."""
    from scipy.signal import butter, find_peaks, sosfilt

    from ..parallel import side_by_side

    cols = x if healthy is None else x[:, healthy]
    sos = butter(4, [200.0, min(4000.0, 0.45 * fs)], btype="bandpass", fs=fs, output="sos")
    n = int(round(STEP_FRAME_S * fs))
    k = len(cols) // n

    def power(m: int) -> np.ndarray:  # one mic's band power per frame
        y = sosfilt(sos, cols[:, m].astype(np.float64))
        return np.mean(y[: k * n].reshape(k, n) ** 2, axis=1)

    level = 10 * np.log10(np.median(np.stack(side_by_side(power, range(cols.shape[1])), 1), axis=1) + 1e-30)
    floor = np.percentile(level, 100 * QUIET_SHARE)
    peaks, _ = find_peaks(level, height=floor + STEP_PROMINENCE_DB, distance=int(MIN_STEP_S / STEP_FRAME_S),
                          prominence=STEP_PROMINENCE_DB)
    return peaks * STEP_FRAME_S


def cadence(x: np.ndarray, fs: int, healthy=None) -> dict:
    """{"cadence_sps": steps per second or None (fewer than 5 step intervals), "steps": peaks found}."""
    return _cadence(step_times(x, fs, healthy))


def _cadence(t: np.ndarray) -> dict:
    d = np.diff(t)
    d = d[(d >= MIN_STEP_S - 1e-9) & (d <= MAX_STEP_S + 1e-9)]
    return {"cadence_sps": float(1 / np.median(d)) if len(d) >= 5 else None, "steps": int(len(t))}


def fit_audio(x_int: np.ndarray, fs: int, full_scale_db_spl: float = 110.0) -> dict:
    """The noise floor, mains, per-mic gains and fault of one recording ((n, M) int16)."""
    if x_int.ndim != 2 or len(x_int) < 20 * FRAME_S * fs:
        raise ValueError("audio: need at least 4 s of (samples, mics) audio (20 frames)")
    x = x_int.astype(np.float32) / 32767.0
    octs = [(c / np.sqrt(2), c * np.sqrt(2)) for c in GAIN_OCTAVES_HZ if c * np.sqrt(2) <= fs / 2]
    fp = _frame_powers(x, fs, octs)
    m = x.shape[1]
    with np.errstate(divide="ignore"):
        rough = 10 * np.log10(np.percentile(fp[:, :, 0], 100 * QUIET_SHARE, axis=0))
    fault = find_fault(x_int, rough)
    healthy = np.array([i for i in range(m) if i != fault.get("mic")])
    total = fp[:, healthy, 0].sum(axis=1)
    quiet = total <= np.percentile(total, 100 * QUIET_SHARE)
    qp = fp[quiet].mean(axis=0)                     # (mics, 1 + octaves)
    with np.errstate(divide="ignore"):
        level_db = 10 * np.log10(qp[:, 0]) + full_scale_db_spl
        oct_db = 10 * np.log10(qp[:, 1:])
    rel = oct_db - oct_db[healthy].mean(axis=0)
    gains = np.median(rel, axis=1)
    gains = gains - gains[healthy].mean()
    # slope of the noise spectrum, dB per octave over the gain octaves (healthy mics' mean)
    band_db = 10 * np.log10(qp[healthy, 1:].mean(axis=0) / (np.array([hi - lo for lo, hi in octs])))
    slope = float(np.polyfit(np.log2(np.array(GAIN_OCTAVES_HZ[:len(octs)])), band_db, 1)[0]) if len(octs) > 1 \
        else None
    steps = step_times(x, fs, healthy)
    return {"noise_level_db_spl": float(10 * np.log10(np.mean(10 ** (level_db[healthy] / 10)))),
            "noise_level_per_mic_db_spl": [round(float(v), 2) for v in level_db],
            "quiet_frames": int(quiet.sum()), "frames": int(len(quiet)),
            "noise_slope_db_per_oct": slope,
            "gain_db": [None if i not in healthy else round(float(g), 3) for i, g in enumerate(gains)],
            "gain_sd_db": float(np.std(gains[healthy], ddof=1)) if len(healthy) > 2 else None,
            "fault": fault, **mains(x[:, healthy], fs), **_cadence(steps), "step_times_s": steps.round(3).tolist(),
            "full_scale_db_spl": full_scale_db_spl}
