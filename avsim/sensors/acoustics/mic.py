"""The microphone model at the end of the chain: drawn gain, position and clock errors, the session's
faulty mic (dead, clipped or noisy), and the final int16 mix.

Calibration: an int16 sample of 32767 is ``full_scale_db_spl`` dB SPL (peak): pascal = value / 32767 ·
20e-6 · 10^(full_scale_db_spl / 20).
"""

from __future__ import annotations

import numpy as np

from .footsteps import P_REF
from .levels import window_energy
from .noise import BLOCK, Tiled


def full_scale_pa(cfg) -> float:
    """Pascal of an int16 full-scale sample (32767)."""
    return P_REF * 10 ** (cfg.audio.full_scale_db_spl / 20)


def draw_mic_errors(cfg, rng: np.random.Generator, n_mics: int) -> dict:
    """Gain (dB), position error (m, world) and clock offset (s) of each of the ``n_mics`` mics."""
    m, n = cfg.mics, n_mics
    return {"gain_db": rng.normal(0, m.gain_sd_db, n) if m.gain_sd_db > 0 else np.zeros(n),
            "position_error_m": rng.normal(0, m.position_sd_m, (n, 3)) if m.position_sd_m > 0
            else np.zeros((n, 3)),
            "clock_offset_s": rng.normal(0, m.clock_offset_sd_s, n) if m.clock_offset_sd_s > 0
            else np.zeros(n)}


def draw_mic_fault(cfg, rng: np.random.Generator, n_mics: int) -> dict:
    """The session's faulty microphone: kind (none|dead|clipped|noisy), which mic and its level."""
    m = cfg.mics
    if m.fault_kind == "none":
        return {"kind": "none"}
    mic = int(rng.integers(0, n_mics)) if m.fault_mic < 0 else int(m.fault_mic)
    out = {"kind": m.fault_kind, "mic": mic, "mic_drawn": m.fault_mic < 0}
    if m.fault_kind == "clipped":
        out["clip_dbfs"] = float(m.fault_clip_dbfs)
        out["clip_level_lsb"] = int(round(32767 * 10 ** (m.fault_clip_dbfs / 20)))
    elif m.fault_kind == "noisy":
        out["noise_db_spl"] = float(m.fault_noise_db_spl)
    elif m.fault_kind == "dead":
        out["note"] = "no acoustic signal: only the mic's own self-noise (zeros when noise is off)"
    return out


def fault_energies(fault: dict, sig_e, sig_o, noise_e, noise_o, amb, rng_fault, win_start, win: int,
                    n_total: int, bands, fs: int):
    """The mic fault in the window energies (in place): a dead mic hears only its self-noise; a noisy mic's
    extra noise (drawn here and returned, for the mix) adds to its noise. None for other faults."""
    if fault["kind"] == "dead":
        sig_e[:, fault["mic"]] = 0.0
        sig_o[:, fault["mic"]] = 0.0
        if amb is not None:
            noise_e[:, fault["mic"]] = amb["self_e"][:, fault["mic"]]
            noise_o[:, fault["mic"]] = amb["self_b"][:, fault["mic"], 1:]
        return None
    if fault["kind"] != "noisy":
        return None
    m_f = fault["mic"]
    extra = rng_fault.standard_normal(n_total, dtype=np.float32) * np.float32(
        P_REF * 10 ** (fault["noise_db_spl"] / 20))
    noisy = [(1.0, Tiled(extra[None], n_total))]
    e_full, e_b = window_energy(noisy, win_start[:, m_f: m_f + 1], win, n_total, bands, fs)
    noise_e[:, m_f] += e_full[:, 0] if bands[0] is None else e_b[:, 0, 0]
    noise_o[:, m_f] += e_b[:, 0, 1:]
    return extra


def mix(sig, amb, g: float, fault: dict, extra, lsb_per_pa: np.ndarray, threads: int = 2):
    """The final mix, block by block: footsteps + g x ambient + self-noise, the mic fault, the mic gains,
    int16 rounding and clipping. Returns (int16 (n, M) frames, clipped samples per mic).

    The blocks are independent: ``threads`` contiguous runs of them are mixed side by side.
    """
    from concurrent.futures import ThreadPoolExecutor

    n_m, n_total = sig.shape
    q = np.empty((n_total, n_m), np.int16)
    m_f = int(fault.get("mic") or 0)  # the faulty mic (unused when there is none)
    loops: list = []
    self_only: list = []
    if amb is not None:
        sc_d, sc_s = np.float32(g * amb["s_d"]), np.float32(amb["p_self"])
        loops = [Tiled(d * sc_d + s * sc_s, n_total) for d, s in zip(amb["dif"], amb["selfl"])]
        if fault["kind"] == "dead":  # the dead mic keeps only its own self-noise
            self_only = [Tiled(s[m_f: m_f + 1] * sc_s, n_total) for s in amb["selfl"]]

    def run(b0: int, b1: int):
        clipped = np.zeros(n_m, np.int64)
        fault_clipped = 0
        for s in range(b0, b1, BLOCK):
            n = min(BLOCK, n_total - s)
            x = sig[:, s: s + n]  # in place: the footsteps' buffer is not needed after the mix
            if amb is not None:
                if amb["mach"] is not None:
                    x += np.float32(g) * amb["mach"].block(s, n)
                for t in loops:
                    x += t.block(s, n)
            if fault["kind"] == "dead":
                x[m_f] = 0.0
                for t in self_only:
                    x[m_f] += t.block(s, n)[0]
            elif fault["kind"] == "noisy":
                x[m_f] += extra[s: s + n]
            x *= lsb_per_pa[:, None]
            np.rint(x, out=x)
            for m in range(n_m):
                if x[m].max() > 32767 or x[m].min() < -32768:  # (rare: count only then)
                    clipped[m] += np.count_nonzero(x[m] > 32767) + np.count_nonzero(x[m] < -32768)
            np.clip(x, -32768, 32767, out=x)
            if fault["kind"] == "clipped":  # the faulty mic's count is of its own (lower) clip level
                lvl = fault["clip_level_lsb"]
                fault_clipped += int(np.count_nonzero(np.abs(x[m_f]) > lvl))
                np.clip(x[m_f], -lvl, lvl, out=x[m_f])
            for m in range(n_m):  # column by column: faster than one transposed copy
                q[s: s + n, m] = x[m]
        return clipped, fault_clipped

    n_blocks = -(-n_total // BLOCK)
    edges = [BLOCK * (n_blocks * i // threads) for i in range(threads)] + [n_total]
    with ThreadPoolExecutor(max_workers=threads) as pool:
        parts = list(pool.map(run, edges[:-1], edges[1:]))
    clipped = np.asarray(sum(p[0] for p in parts))
    if fault["kind"] == "clipped":
        clipped[m_f] = sum(p[1] for p in parts)
    return q, [int(v) for v in clipped]
