"""Diffuse-field noise at an array: multichannel Gaussian noise whose inter-mic coherence is the diffuse
field's ``sinc(2 pi f d / c)``, and the array's distance-preserving relabellings. The late tail, the
ambient's diffuse part and the footsteps' noise bursts are drawn with them."""

from __future__ import annotations

import math

import numpy as np


def diffuse_mixing(positions_m: np.ndarray, n_fft: int, fs_hz: float, c_mps: float,
                   n_grid: int = 4097) -> np.ndarray:
    """(F, M, M) matrices C(f) = Gamma(f)^(1/2) (symmetric root), Gamma_ij = sinc(2 pi f d_ij / c).

    Multiplying independent unit-variance spectra (M, F) by C gives signals with the diffuse-field
    coherence. The root is smooth in f, so it is computed on ``n_grid`` frequencies and interpolated.
    """
    pos = np.asarray(positions_m, float)
    d = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
    f = np.fft.rfftfreq(n_fft, 1 / fs_hz)
    fg = np.linspace(0, fs_hz / 2, min(n_grid, len(f)))
    gamma = np.sinc(2 * fg[:, None, None] * d[None] / c_mps)
    w, v = np.linalg.eigh(gamma)
    root = np.einsum("fik,fk,fjk->fij", v, np.sqrt(np.clip(w, 0, None)), v)
    if len(fg) == len(f):
        return root
    pos_f = f / (fs_hz / 2) * (len(fg) - 1)
    i = np.minimum(pos_f.astype(int), len(fg) - 2)
    t = (pos_f - i)[:, None, None]
    return (1 - t) * root[i] + t * root[i + 1]


def gaussian_spectrum(rng: np.random.Generator, shape: tuple, n: int) -> np.ndarray:
    """(*shape, n // 2 + 1) complex64: the rfft of unit-variance white Gaussian noise of length n, drawn
    directly (complex Gaussian bins of variance n, real at DC and, for even n, at Nyquist)."""
    bins = np.empty((*shape, n // 2 + 1), np.complex64)
    bins.real = rng.standard_normal(bins.shape, dtype=np.float32)
    bins.imag = rng.standard_normal(bins.shape, dtype=np.float32)
    bins *= np.float32(math.sqrt(n / 2))
    bins[..., 0] = bins[..., 0].real * np.float32(math.sqrt(2))
    if n % 2 == 0:
        bins[..., -1] = bins[..., -1].real * np.float32(math.sqrt(2))
    return bins


def coherent_noise(rng: np.random.Generator, positions_m, n: int, fs_hz: float, c_mps: float,
                   shape=None) -> np.ndarray:
    """(M, n) float32 diffuse-field noise, unit variance per channel before ``shape``, circular in n.

    shape : None or callable f_hz (F,) -> amplitude (F,) applied to every channel (spectral colour).
    When the coherence matrices share their eigenvectors at every frequency (any square / cross
    array: they are circulant), the mixing is two fixed 4x4 rotations and per-bin eigenvalue scaling.
    Computed in single precision (complex64 spectra).
    """
    import scipy.fft as sfft

    pos = np.asarray(positions_m, float)
    m = len(pos)
    f = np.fft.rfftfreq(n, 1 / fs_hz)
    spec = gaussian_spectrum(rng, (m,), n)
    gain = np.ones(len(f)) if shape is None else np.asarray(shape(f), float)  # (F,)
    d = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
    probe = np.sinc(2 * np.array([97.0, 613.0, 1877.0])[:, None, None] * d[None] / c_mps)
    _, v = np.linalg.eigh(probe[1] + 0.37 * probe[0])
    off = np.einsum("ji,fjk,kl->fil", v, probe, v)
    if np.abs(off - np.einsum("fii->fi", off)[:, :, None] * np.eye(m)).max() < 1e-9:
        # lam_i(f) = v_i^T Gamma(f) v_i, computed on a grid and interpolated (smooth in f).
        fg = np.linspace(0, fs_hz / 2, 8193)
        gam = np.sinc(2 * fg[:, None, None] * d[None] / c_mps)
        lam = np.clip(np.einsum("ji,fjk,ki->fi", v, gam, v), 0, None)
        root = np.stack([np.interp(f, fg, np.sqrt(lam[:, i])) * gain for i in range(m)])  # (M, F)
        v32 = v.astype(np.float32)
        spec = v32 @ (root.astype(np.float32) * (v32.T @ spec))
    else:
        spec = np.einsum("fij,jf->if", diffuse_mixing(pos, n, fs_hz, c_mps), spec) * gain[None]
    return sfft.irfft(spec.astype(np.complex64, copy=False), n, axis=1, workers=-1)


def array_symmetries(positions_m, tol_m: float = 1e-6) -> np.ndarray:
    """(S, M) int: the index maps ``i -> (r + s i) mod M`` (r = 0 … M-1, s = ±1, in that order) that keep
    every pairwise distance of the array: the 8 rotations and flips of a square, 2 M of a ring, the
    reversal of a line; the identity always. A tail drawn for the nominal array and relabelled by one of
    them keeps its inter-mic coherence, so each contact can take another relabelling of the same draw."""
    p = np.asarray(positions_m, float)
    n = len(p)
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)
    i = np.arange(n)
    out: list[tuple] = []
    for r in range(n):
        for s in (1, -1):
            perm = (r + s * i) % n
            if tuple(perm) not in out and np.all(np.abs(d[perm][:, perm] - d) < tol_m):
                out.append(tuple(perm))
    return np.array(out, int)
