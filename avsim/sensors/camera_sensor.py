"""The camera's lens map and image sensor, in numpy only: the remap from the distorted output image
to a padded pinhole render, and a photon-counting sensor (exposure, gain, shot and read noise, 8-bit
quantisation). The lens model itself (distortion, projection, what is in view) is in
:mod:`avsim.geometry`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..config import CameraConfig
from ..geometry import has_distortion, pixel_rays
from ..rng import substream

# --- lens map ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class LensMap:
    """Where each output (distorted) pixel samples the padded pinhole render.

    The render has the same focal length as K and ``pad`` extra pixels on each side, so that every
    output pixel maps inside it. ``u``, ``v`` (H, W) float32 are render pixel coordinates.
    """

    pad_x: int
    pad_y: int
    u: np.ndarray | None
    v: np.ndarray | None

    @property
    def identity(self) -> bool:
        return self.u is None


def lens_map(K: np.ndarray, width: int, height: int, dist: np.ndarray) -> LensMap:
    """The remap from the output image to a padded pinhole render (identity without distortion)."""
    if not has_distortion(dist):
        return LensMap(0, 0, None, None)
    u_px, v_px = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    xy = pixel_rays(K, u_px, v_px, dist)
    if xy is None:
        raise ValueError("camera.k1..k3, p1, p2: the distortion cannot be inverted over the image "
                         "(too strong for this field of view)")
    u = xy[..., 0] * K[0, 0] + K[0, 2]
    v = xy[..., 1] * K[1, 1] + K[1, 2]
    pad_x = math.ceil(max(0.0, -u.min(), u.max() - (width - 1))) + 2
    pad_y = math.ceil(max(0.0, -v.min(), v.max() - (height - 1))) + 2
    return LensMap(pad_x, pad_y, (u + pad_x).astype(np.float32), (v + pad_y).astype(np.float32))


def remap_nearest(img: np.ndarray, lm: LensMap) -> np.ndarray:
    """Sample ``img`` (Hr, Wr[, C]) at the nearest render pixel of each output pixel."""
    if lm.u is None or lm.v is None:  # the identity
        return img
    ui = np.clip(np.rint(lm.u).astype(np.intp), 0, img.shape[1] - 1)
    vi = np.clip(np.rint(lm.v).astype(np.intp), 0, img.shape[0] - 1)
    return img[vi, ui]


def remap_bilinear(img: np.ndarray, lm: LensMap) -> np.ndarray:
    """Bilinear sampling of ``img`` (Hr, Wr, C) uint8 → (H, W, C) uint8."""
    if lm.u is None or lm.v is None:  # the identity
        return img
    u0 = np.clip(np.floor(lm.u).astype(np.intp), 0, img.shape[1] - 2)
    v0 = np.clip(np.floor(lm.v).astype(np.intp), 0, img.shape[0] - 2)
    fu = (lm.u - u0)[..., None]
    fv = (lm.v - v0)[..., None]
    f = img.astype(np.float32)
    top = f[v0, u0] * (1 - fu) + f[v0, u0 + 1] * fu
    bot = f[v0 + 1, u0] * (1 - fu) + f[v0 + 1, u0 + 1] * fu
    return np.clip(top * (1 - fv) + bot * fv + 0.5, 0, 255).astype(np.uint8)


# --- sensor -----------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Exposure:
    """The sensor settings of one lighting condition."""

    lighting: str            # "normal" | "dark"
    illuminance_lux: float
    exposure_ms: float
    gain: float
    sensitivity_e_per_lux_ms: float
    full_well_e: float
    read_noise_e: float
    shot_noise: bool

    @classmethod
    def from_config(cls, cam: CameraConfig, lighting: str) -> Exposure:
        if lighting not in ("normal", "dark"):
            raise ValueError(f"camera.lighting: resolved lighting must be normal or dark, got {lighting!r}")
        dark = lighting == "dark"
        return cls(lighting, cam.dark_lux if dark else cam.normal_lux,
                   cam.dark_exposure_ms if dark else cam.normal_exposure_ms,
                   cam.dark_gain if dark else cam.normal_gain, cam.sensitivity_e_per_lux_ms,
                   cam.full_well_e, cam.read_noise_e, cam.shot_noise)

    @property
    def electrons_at_white(self) -> float:
        """Charge (e⁻) collected from a render value of 1.0, before saturation."""
        return self.illuminance_lux * self.exposure_ms * self.sensitivity_e_per_lux_ms

    @property
    def dn_per_electron(self) -> float:
        return self.gain * 255.0 / self.full_well_e

    def luts(self) -> tuple[np.ndarray, np.ndarray]:
        """Per render value 0..255: mean output DN (+0.5, for rounding by truncation) and noise σ (DN)."""
        v = np.arange(256) / 255.0
        signal = np.minimum(v * self.electrons_at_white, self.full_well_e)
        var = (signal if self.shot_noise else 0.0) + self.read_noise_e ** 2
        mean = signal * self.dn_per_electron + 0.5
        sigma = np.sqrt(var) * self.dn_per_electron
        sigma = np.where(signal >= self.full_well_e, 0.0, sigma)  # a saturated pixel reads full scale
        return mean.astype(np.float32), sigma.astype(np.float32)

    def to_meta(self) -> dict:
        return {"lighting": self.lighting, "illuminance_lux": self.illuminance_lux,
                "exposure_ms": self.exposure_ms, "gain": self.gain,
                "sensitivity_e_per_lux_ms": self.sensitivity_e_per_lux_ms,
                "full_well_e": self.full_well_e, "read_noise_e": self.read_noise_e,
                "shot_noise": self.shot_noise, "response": "linear", "bits": 8,
                "electrons_at_white": self.electrons_at_white}


class Sensor:
    """Turns renders (relative radiance, uint8) into noisy 8-bit sensor images.

    The output of a pixel depends only on its render value ``v`` and the noise, so the sensor is a
    table: ``table[v, q]`` is the output DN at the noise quantile ``(q + 0.5) / 256`` of the Gaussian
    N(mean(v), σ(v)²) (shot + read noise, clipped, rounded), i.e. the exact output distribution sampled at
    256 quantiles (tails beyond ±2.9 σ are cut). Each pixel draws ``q`` uniformly from a bank of uniform
    bytes twice the image size, drawn once per session; each frame reads the bank at an offset drawn from
    a stream keyed by the frame index, so a frame's noise does not depend on which other frames are
    rendered.
    """

    def __init__(self, exposure: Exposure, shape: tuple[int, int, int], rng: np.random.Generator):
        from statistics import NormalDist
        self.exposure = exposure
        self.mean_lut, self.sigma_lut = exposure.luts()
        self.size = int(np.prod(shape))
        self.shape = shape
        z = np.array([NormalDist().inv_cdf((q + 0.5) / 256) for q in range(256)])
        table = self.mean_lut[:, None].astype(float) + self.sigma_lut[:, None] * z[None, :]
        self.table = np.clip(np.floor(table), 0, 255).astype(np.uint8).ravel()
        # a noisy sensor's uniform noise indices (None for a noiseless one)
        self.bank = rng.integers(0, 256, 2 * self.size, dtype=np.uint8) if self.sigma_lut.max() > 0 else None
        self.base_seed = int(rng.integers(2**63 - 1))

    def offset(self, frame: int) -> int:
        return int(substream(self.base_seed, frame).integers(self.size))

    def apply(self, render: np.ndarray, frame: int) -> np.ndarray:
        """``render`` (H, W, 3) uint8 (any strides) → sensor image (H, W, 3) uint8 for frame ``frame``.

        Worked in blocks of rows so that the table indices (16-bit: half the memory traffic of
        native ints, ~1.5x faster) stay in cache."""
        if render.shape != self.shape:
            raise ValueError(f"sensor: render shape {render.shape} != {self.shape}")
        out = np.empty(self.shape, np.uint8)
        z = None
        if self.bank is not None:
            o = self.offset(frame)
            z = self.bank[o:o + self.size].reshape(self.shape)
        rows = max(1, 200_000 // (self.shape[1] * self.shape[2]))
        buf = np.empty((rows,) + self.shape[1:], np.uint16)
        for r0 in range(0, self.shape[0], rows):
            r1 = min(r0 + rows, self.shape[0])
            b = buf[:r1 - r0]
            np.left_shift(render[r0:r1], 8, out=b, dtype=np.uint16)
            if z is not None:
                b |= z[r0:r1]
            else:
                b |= 128
            np.take(self.table, b, out=out[r0:r1])
        return out
