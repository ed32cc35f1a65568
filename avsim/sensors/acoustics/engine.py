"""The fast room engine: exact shoebox image sources to order N plus a late tail from the ISM's own decay.

Frames and units
----------------
Positions are metres in the **world frame** (see :mod:`avsim.geometry`); internally the room frame has its
origin at the room corner ``(xmin, ymin, 0)``. Pressures follow pyroomacoustics' convention: an image at
distance ``d`` contributes amplitude ``1 / d`` (so a source signal in pascal *at 1 m* gives pascal at the
microphone).

Time axis of an engine RIR
--------------------------
Sample ``k`` of an RIR returned by :meth:`RoomEngine.rir` is at ``(k - delay_samples) / fs`` seconds after
emission, where ``delay_samples = (frac_delay_length - 1) // 2`` (40 with pyroomacoustics' default 81-tap
fractional-delay filter), exactly as pyroomacoustics' ``compute_rir``. :func:`write_audio` compensates it,
so sample ``k`` of ``audio.wav`` is at ``k / fs`` seconds from session start.

How it is built
---------------
*Early part* (image order ``<= N``): the closed-form shoebox image lattice (positions, per-wall reflection
counts), octave-band reflection amplitudes ``prod sqrt(1 - alpha)``, air absorption ``exp(-m d / 2)``,
pyroomacoustics' own ``libroom.rir_builder`` (windowed-sinc fractional delays with its LUT) per band and its
Antoni octave filter bank (zero-phase, ``G_b^2`` on the same FFT grid), so it equals pyroomacoustics'
order-N ISM RIR (``rir_hpf_enable`` off) to float32 rounding.

*Late part* (order ``> N``): calibrated once per room on the full-order ISM itself. For a few footstep
spots where walkers walk (:meth:`RoomEngine.calibration_sources`, each with one mic), every image of
order > N is summed into octave-band impulse trains (:meth:`RoomEngine.late_image_trains`), each band
filtered by its own filter ``G_b^2`` (and pyroomacoustics' 10 Hz high-pass, which removes the ISM's DC
build-up) and squared: the band energy of pyroomacoustics' full-order ISM RIR, *coherent sum included*
(at low frequency images along weakly absorbing axes add in phase, so the shoebox rings longer than
the ray limit; between absorbing walls only the layers without a reflection on them survive). The sum
runs in time shells until every band is 40 dB below its peak (at most ``calib_max_s``), then each band
continues with its fitted exponential. The tail is 4-channel noise with the diffuse-field coherence
``sinc(2 pi f d / c)`` between microphones, split by the same octave filters and scaled per sample so
its band energy equals that calibrated energy. Per contact and microphone it is gated to
start at that microphone's first order-``N+1`` image arrival. The first ``split_s`` seconds of tail use one
of ``n_realizations`` pre-drawn realisations per contact (times the 8 distance-preserving permutations of
the square array); the rest (``t >= split_s``, far below the direct sound) is one fixed realisation per
room, so a session convolves it once for all contacts (``RoomEngine.late``).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from ...parallel import side_by_side
from ...rng import substream
from .diffuse import array_symmetries, diffuse_mixing
from .room import RoomSpec


def _pra():
    try:
        import pyroomacoustics as pra
    except ImportError as exc:  # pragma: no cover
        raise ImportError("audio needs pyroomacoustics: pip install 'avsim[audio]'") from exc
    return pra


def band_absorption(material, bank) -> np.ndarray:
    """A material's energy absorption at each band of pyroomacoustics' octave ``bank``: a database name, a flat
    absorption or ((centre Hz, absorption), ...)."""
    pra = _pra()
    if isinstance(material, tuple):
        material = {"center_freqs": [f for f, _ in material], "coeffs": [a for _, a in material]}
    mat = pra.Material(material)
    mat.resample(bank)
    return np.asarray(mat.absorption_coeffs if hasattr(mat, "absorption_coeffs")
                      else mat.energy_absorption["coeffs"], float)


def axis_images(src: float, mic: float, length: float, reach: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Along one axis of a shoebox [0, ``length``] (room frame): every image of the source coordinate ``src``
    within ``reach`` of the mic's ``mic`` (and a few beyond) as its offset from the mic, with its reflection
    counts on the wall at 0 and on the wall at ``length``."""
    k = np.arange(-int(reach / (2 * length)) - 2, int(reach / (2 * length)) + 3)
    offset = np.concatenate([2 * k * length + src, 2 * k * length - src]) - mic
    at_0 = np.concatenate([np.abs(k), np.abs(k - 1)])
    at_l = np.concatenate([np.abs(k), np.abs(k)])
    return offset, at_0, at_l


def _lattice(order: int):
    """Shoebox images up to ``order``: image = sign * src + offset (room frame, per axis in units of L).

    Returns sign (n, 3), offset_units (n, 3) (multiples of 2 L_a), counts (n, 6) reflections per wall
    (x0, x1, y0, y1, z0, z1) and the total order (n,).
    """
    rows = []
    for n in range(-order - 1, order + 2):
        for q in (0, 1):
            lo, hi = abs(n - q), abs(n)
            if lo + hi <= order:
                rows.append((1 - 2 * q, 2 * n, lo, hi))
    axis = np.array(rows)
    ia, ib, ic = (g.ravel() for g in np.meshgrid(*(np.arange(len(axis)),) * 3, indexing="ij"))
    tot = axis[ia, 2] + axis[ia, 3] + axis[ib, 2] + axis[ib, 3] + axis[ic, 2] + axis[ic, 3]
    keep = tot <= order
    ia, ib, ic, tot = ia[keep], ib[keep], ic[keep], tot[keep]
    sign = np.stack([axis[ia, 0], axis[ib, 0], axis[ic, 0]], 1).astype(float)
    off = np.stack([axis[ia, 1], axis[ib, 1], axis[ic, 1]], 1).astype(float)
    counts = np.stack([axis[ia, 2], axis[ia, 3], axis[ib, 2], axis[ib, 3], axis[ic, 2], axis[ic, 3]], 1)
    return sign, off, counts, tot


class RoomEngine:
    """Per-room precomputation and per-contact RIRs. Build with :func:`engine_for` (cached)."""

    def __init__(self, spec: RoomSpec):
        pra = _pra()
        self.spec = spec
        self.fs = int(spec.fs_hz)
        self.c = float(spec.c_mps)
        self.size = np.asarray(spec.size_m, float)
        self.origin = np.asarray(spec.origin_m, float)
        self.fdl = int(pra.constants.get("frac_delay_length"))
        self.delay_samples = (self.fdl - 1) // 2
        self.lut = int(pra.constants.get("sinc_lut_granularity"))
        self.bank = pra.acoustics.AntoniOctaveFilterBank(
            base_frequency=float(pra.constants.get("octave_bands_base_freq")), fs=self.fs,
            n_fft=int(pra.constants.get("octave_bands_n_fft")))
        self.centers_hz = np.asarray(self.bank.centers, float)
        nb = len(self.centers_hz)
        alpha = np.zeros((6, nb))
        for i, name in enumerate(spec.materials):
            alpha[i] = band_absorption(name, self.bank)
        self.absorption = alpha
        # The full-order ISM's sum of positive impulses builds up a DC offset that pyroomacoustics removes
        # with its default high-pass; the tail calibration always removes it with that filter (it is not
        # reverberation, and as noise it would ring as a plateau below 200 Hz).
        from pyroomacoustics.utilities import design_highpass_filter_sos

        self.hpf_sos = design_highpass_filter_sos(self.fs, pra.constants.get("rir_hpf_fc"),
                                                  **pra.constants.get("rir_hpf_kwargs"))
        if spec.air_absorption:
            phys = pra.parameters.Physics()
            self.air = np.asarray(self.bank(**phys.get_air_absorption()), float)
        else:
            self.air = np.zeros(nb)
        log_beta = 0.5 * np.log(np.clip(1 - alpha, 1e-12, None))  # (6, B) amplitude per reflection
        sign, off, counts, tot = _lattice(spec.order + 1)
        early = tot <= spec.order
        self.sign, self.off = sign[early], off[early] * self.size
        self.log_fac = (counts[early] @ log_beta).astype(float)  # (n, B)
        # Band amplitudes of the early images are nearly low-rank (smooth across octaves): an
        # orthonormal basis (R, B) from the SVD over the lattice at distances 0.5-32 m, R the smallest
        # rank leaving < 1e-5 of the energy (checked against pyroomacoustics in the bench).
        rows = np.vstack([np.exp(self.log_fac - 0.5 * self.air * dd) for dd in (0.5, 1, 2, 4, 8, 16, 32)])
        _, sv, vt = np.linalg.svd(rows, full_matrices=False)
        resid = 1 - np.cumsum(sv**2) / np.sum(sv**2)
        rank = int(np.argmax(resid < 1e-5)) + 1 if np.any(resid < 1e-5) else len(sv)
        self.band_basis = vt[:rank]
        self.gate_sign, self.gate_off = sign[tot == spec.order + 1], off[tot == spec.order + 1] * self.size
        self._g2: dict[int, np.ndarray] = {}
        self._mix: dict[int, np.ndarray] = {}
        # Longest early arrival anywhere in the room bounds the early buffer and the split time.
        dmax = np.max(np.linalg.norm(np.abs(self.off) + self.size, axis=-1))
        self.early_max_s = dmax / self.c
        self.split_s = max(spec.split_s, self.early_max_s + 0.005)
        self.n_head = self.delay_samples + int(math.ceil(self.split_s * self.fs)) + self.delay_samples + 2
        self.mics_nominal = (np.asarray(spec.mic_positions_m, float) if len(spec.mic_positions_m)
                             else np.zeros((4, 3)))
        self.symmetries = array_symmetries(self.mics_nominal)  # (S, M) relabellings of the tail's mics
        if spec.late_tail:
            self._build_tail()
        else:
            self.n_tail = self.n_head
            self.head_tail = None
            self.late = None

    # -- late tail ---------------------------------------------------------------------------------
    def calibration_sources(self) -> np.ndarray:
        """(S, 3) world: footstep spots the tail is calibrated on (see :meth:`calibration_pairs`).

        Where walkers walk: at azimuths 30 + 360 i / S degrees round the rig (the mics' centre), midway
        between the rig's keep-out radius and the walls less the walkers' wall margin
        (``walk_annulus_m``), so the calibration sees sources near and far from each wall.
        """
        sp = self.spec
        r_in, margin = (float(v) for v in sp.walk_annulus_m)
        rig = self.mics_nominal[:, :2].mean(0)
        lo, hi = self.origin[:2] + margin, self.origin[:2] + self.size[:2] - margin
        out = []
        n = max(1, int(sp.calibration_sources))
        for i in range(n):
            az = math.radians(30 + 360 * i / n)
            u = np.array([math.cos(az), math.sin(az)])
            with np.errstate(divide="ignore"):
                reach = np.where(u > 0, (hi - rig) / u, np.where(u < 0, (lo - rig) / u, np.inf)).min()
            r = 0.5 * (r_in + reach) if reach > r_in else max(reach, 0.0)
            out.append([*(rig + r * u), float(sp.source_height_m)])
        return np.asarray(out)

    def calibration_pairs(self) -> list:
        """[(source (3,), mic (3,))] world: source i with the mic nearest to it (i even) or farthest from
        it (i odd), so the calibration sees receivers near and far from the footstep."""
        srcs, mics = self.calibration_sources(), self.mics_nominal
        d = np.linalg.norm(srcs[:, None] - mics[None], axis=-1)
        return [(srcs[i], mics[int(np.argmax(d[i]) if i % 2 else np.argmin(d[i]))]) for i in range(len(srcs))]

    def late_image_trains(self, src, mic, t_max_s: float, t_min_s: float = 0.0, out=None) -> np.ndarray:
        """(B, n) octave-band impulse trains of every ISM image of order > N arriving in [t_min, t_max).

        One source (3,) and one mic (3,), world frame. Each image of the shoebox lattice is placed with
        its band amplitude ``prod sqrt(1 - alpha) exp(-m d / 2) / d`` at its nearest sample (a phase
        jitter of at most half a sample: coherent power kept ``sinc^2(f / fs)``, 0.98 at 4 kHz).
        :meth:`band_energy` turns trains into the band energy of pyroomacoustics' full-order ISM RIR
        itself, coherent sum included: at low frequency the images of weakly absorbing axes add in
        phase (axial / tangential modes ring longer than the ray limit), and between an absorbing pair
        of walls only the layers without a reflection on them survive. ``out``: add into it (shells).
        """
        from scipy.sparse import csc_matrix

        fs, c, L = self.fs, self.c, self.size
        s = np.asarray(src, float) - self.origin
        m = np.asarray(mic, float) - self.origin
        n_b = len(self.centers_hz)
        lr = 0.5 * np.log(np.clip(1 - self.absorption, 1e-300, None))  # (6, B) log amplitude / reflection
        out = np.zeros((n_b, int(math.ceil(t_max_s * fs)) + 2)) if out is None else out
        n_len = out.shape[-1]
        r_lo, r_hi = c * t_min_s, c * t_max_s
        ax = []
        for a in range(3):
            X, lo, hi = axis_images(s[a], m[a], L[a], r_hi)
            ax.append((X, lo + hi, np.exp(lo[None] * lr[2 * a][:, None] + hi[None] * lr[2 * a + 1][:, None])))
        (X, ox, ax_x), (Y, oy, ay), (Z, oz, az) = ax
        # The (y, z) image columns sorted by their squared distance: for each x layer, the images of the
        # shell [r_lo, r_hi) are one contiguous run (two binary searches, no mask over all columns).
        dyz2 = (Y[:, None] ** 2 + Z[None] ** 2).ravel()
        order = np.argsort(dyz2, kind="stable")
        dyz2 = dyz2[order]
        oyz = (oy[:, None] + oz[None]).ravel()[order]
        # (N, B) float32: 7 significant digits of a reflection amplitude are plenty for band energies.
        ayz = np.ascontiguousarray((ay[:, :, None] * az[:, None, :]).reshape(n_b, -1)[:, order].T, np.float32)
        ax_x = ax_x.astype(np.float32)
        n_ord = self.spec.order
        acc = np.zeros((n_b, n_len))
        chunk = 1 << 19
        buf_i = np.empty(chunk + len(dyz2), np.intp)  # arrival sample of each image
        buf_w = np.empty((chunk + len(dyz2), n_b), np.float32)  # ... and its band reflection amplitudes
        count = 0

        def flush(k):
            # Reflection amplitudes summed per arrival sample: a one-hot (n_len, k) sparse matrix times
            # the (k, B) amplitudes, one pass over the images.
            hot = csc_matrix((np.ones(k, np.float32), buf_i[:k], np.arange(k + 1)), shape=(n_len, k))
            acc[:] += (hot @ buf_w[:k]).T

        for i in np.nonzero(np.abs(X) < r_hi)[0]:
            x2 = X[i] ** 2
            j0, j1 = np.searchsorted(dyz2, (r_lo * r_lo - x2, r_hi * r_hi - x2))
            if j1 <= j0:
                continue
            d2, w = x2 + dyz2[j0:j1], ayz[j0:j1]
            if ox[i] <= n_ord:  # only near the centre: drop the images of order <= N (the exact part)
                late = ox[i] + oyz[j0:j1] > n_ord
                d2, w = d2[late], w[late]
            e = count + len(d2)
            np.multiply(w, ax_x[:, i], out=buf_w[count:e])
            np.rint(np.sqrt(d2, out=d2) * (fs / c), out=d2)
            buf_i[count:e] = d2
            count = e
            if count > chunk:
                flush(count)
                count = 0
        if count:
            flush(count)
        # Spreading and air absorption per arrival sample (their change within a sample is < 0.1 % for
        # the late images).
        d_s = np.maximum(np.arange(n_len) * (c / fs), 1e-3)
        out += acc * (np.exp(-0.5 * self.air[:, None] * d_s[None]) / d_s[None])
        return out

    def band_energy(self, trains: np.ndarray) -> np.ndarray:
        """(P, B, n) squared band signals of :meth:`late_image_trains` trains (P, B, n)."""
        import scipy.fft as sfft

        n = trains.shape[-1]
        n_fft = sfft.next_fast_len(n + 4096, real=True)
        f = np.fft.rfftfreq(n_fft, 1 / self.fs)
        filt = self._g2_grid(n_fft)  # (B, F)
        if self.hpf_sos is not None:  # pyroomacoustics' zero-phase high-pass: |H(f)|^2 (filtfilt)
            from scipy.signal import sosfreqz

            filt = filt * np.abs(sosfreqz(self.hpf_sos, worN=f, fs=self.fs)[1])[None] ** 2
        y = sfft.irfft(sfft.rfft(trains, n_fft, axis=-1, workers=-1) * filt[None], n_fft, axis=-1,
                       workers=-1)[..., :n]
        return y * y

    def calibrated_envelope(self, smooth_s: float = 0.01):
        """(B, n) per-sample late band energy (pair mean, smoothed) on t = k / fs, k < n, and t_end (s).

        Computed on :meth:`calibration_pairs` (nominal mics) in time shells until every
        band is ``calib_stop_db`` below its peak (or ``calib_max_s``); beyond, each band continues with the
        exponential decay fitted to its last 40 %. Its cost is one-off per room (cached engine).
        """
        sp = self.spec
        pairs = self.calibration_pairs()
        t_cap = min(float(sp.calib_max_s), float(sp.tail_max_s))
        n_cap = int(math.ceil(t_cap * self.fs)) + 2
        trains = np.zeros((len(pairs), len(self.centers_hz), n_cap))
        k_s = max(1, int(round(smooth_s * self.fs)))
        t0, t1 = 0.0, min(t_cap, 0.3)
        # imported before the shells' threads import it: two first imports at once can half-load scipy
        import scipy.sparse  # noqa: F401

        def shell(p: int) -> None:  # pair p's images arriving in [t0, t1), into its trains
            src, mic = pairs[p]
            self.late_image_trains(src, mic, t1, t0, out=trains[p])

        while True:
            side_by_side(shell, range(len(pairs)))
            n1 = int(t1 * self.fs)
            e = self.band_energy(trains[..., :n1]).mean(0)  # (B, n1)
            cs = np.concatenate([np.zeros((len(e), 1)), np.cumsum(e, 1)], 1)
            j = np.arange(n1)
            lo_, hi_ = np.maximum(j - k_s // 2, 0), np.minimum(j + k_s // 2 + 1, n1)
            e = (cs[:, hi_] - cs[:, lo_]) / (hi_ - lo_)  # centred moving mean over smooth_s
            peak = e.max(1)
            tail_lvl = e[:, int(0.9 * n1):].mean(1)
            done = np.all(tail_lvl <= peak * 10 ** (-sp.calib_stop_db / 10))
            if done or t1 >= t_cap:
                break
            t0, t1 = t1, min(t_cap, t1 + 0.2)
        return e[:, : max(1, n1 - k_s)], t1

    def _g2_grid(self, n_fft: int) -> np.ndarray:
        if n_fft not in self._g2:
            g, *_ = self.bank._make_window_function(n_fft)
            self._g2[n_fft] = (np.asarray(g) ** 2).astype(np.float64)  # (B, n_fft//2 + 1)
        return self._g2[n_fft]

    def _band_noise(self, rng, n: int) -> np.ndarray:
        """(B, M, n) coherent noise split by the octave filters (G_b^2), white unit variance before."""
        n_fft = 1 << int(math.ceil(math.log2(n)))
        m = len(self.mics_nominal)
        spec = (rng.standard_normal((m, n_fft // 2 + 1)) + 1j * rng.standard_normal((m, n_fft // 2 + 1)))
        spec *= math.sqrt(n_fft / 2)
        if n_fft not in self._mix:
            self._mix[n_fft] = diffuse_mixing(self.mics_nominal, n_fft, self.fs, self.c)
        spec = np.einsum("fij,jf->if", self._mix[n_fft], spec)
        import scipy.fft as sfft

        g2 = self._g2_grid(n_fft)
        return sfft.irfft(spec[None] * g2[:, None], n_fft, axis=-1, workers=-1)[..., :n]

    def _build_tail(self):
        sp = self.spec
        rng = substream(sp.tail_seed, 0x7A11)
        e, self.calib_t_s = self.calibrated_envelope()  # (B, n_cal): band energy per sample, t = k / fs
        n_cal = e.shape[1]
        t_cal = np.arange(n_cal) / self.fs
        slopes, icpts = [], []
        for eb in e:  # continuation: exponential fitted to the last 40 % (where the band is alive)
            fit = (t_cal > 0.6 * t_cal[-1]) & (eb > 0)
            if fit.sum() > 8:
                sl, ic = np.polyfit(t_cal[fit], np.log(eb[fit]), 1)
            else:
                sl, ic = -50.0, np.log(max(float(eb.max()), 1e-300))
            slopes.append(min(sl, -0.5))
            icpts.append(ic)
        peak = float(e.max())
        floor = peak * 10 ** (sp.tail_floor_db / 10)
        t_end = max(float(t_cal[-1]), *[(math.log(floor) - ic) / sl for sl, ic in zip(slopes, icpts)])
        t_end = min(max(t_end, self.split_s + 0.01), sp.tail_max_s)
        self.tail_end_s = float(t_end)
        self.n_tail = self.delay_samples + int(math.ceil(t_end * self.fs))
        t = (np.arange(self.n_tail) - self.delay_samples) / self.fs
        g2 = self._g2_grid(8192)
        var = (2 * np.sum(g2**2, 1) - g2[:, 0] ** 2 - g2[:, -1] ** 2) / 8192  # band noise variance
        env = np.zeros((len(e), self.n_tail))
        k = np.arange(self.n_tail) - self.delay_samples
        inside = (k >= 0) & (k < n_cal)
        for b in range(len(e)):
            env[b, inside] = e[b, k[inside]]
            beyond = k >= n_cal
            env[b, beyond] = np.exp(icpts[b] + slopes[b] * t[beyond])
        env = np.sqrt(env / var[:, None])
        h = self.n_head
        heads = np.empty((sp.n_realizations, len(self.mics_nominal), h), np.float32)
        for p in range(sp.n_realizations):
            noise = self._band_noise(rng, h)
            heads[p] = np.einsum("bmn,bn->mn", noise, env[:, :h])
        self.head_tail = heads
        late = self._band_noise(rng, self.n_tail)
        late = np.einsum("bmn,bn->mn", late, env)
        late[:, :h] = 0.0
        self.late = late.astype(np.float32)  # (M, n_tail), zero before the split

    # -- per contact ---------------------------------------------------------------------------------
    def _frac_taps(self, times_s: np.ndarray):
        """pyroomacoustics' windowed-sinc fractional delays (its LUT and linear interpolation).

        times_s : (..., n) arrival times including the filter delay. Returns first index (..., n) int
        and taps (..., n, fdl) float64: tap k lands at sample ``first + k``.
        """
        fdl, fdl2, gran = self.fdl, self.delay_samples, self.lut
        tables = getattr(self, "_tap_tables", None)
        if tables is None:
            # Per LUT phase g (0..gran): the taps hann * lut[g + gran k] and their slopes towards g + 1.
            # One attribute, set once both exist: the render's threads may get here together (two
            # attributes set one after the other let a second thread see the first without the second).
            lut = np.sinc(-fdl2 - 1 + np.arange((fdl + 2) * gran) / gran)
            hann = 0.5 - 0.5 * np.cos(2 * np.pi * np.arange(fdl) / (fdl - 1))
            pos = np.arange(gran + 1)[:, None] + gran * np.arange(fdl)
            tables = self._tap_tables = (hann * lut[pos], hann * (lut[pos + 1] - lut[pos]))  # (gran + 1, fdl)
        tap_base, tap_slope = tables
        frac = self.fs * times_s
        ip = np.floor(frac)
        fp = frac - ip
        xf = (1.0 - fp) * gran
        lg = np.floor(xf)
        xo = (xf - lg)[..., None]
        g = lg.astype(np.int64)
        taps = tap_base[g] + xo * tap_slope[g]
        return ip.astype(np.int64) - fdl2, taps

    def early(self, src_world, mics_world, extra_delay_s=0.0, n_out: int | None = None,
              pra_length: bool = False):
        """(M, n) float64: the exact order-<=N part (direct sound included), pyroomacoustics' time axis.

        extra_delay_s : scalar or (M,) added to every arrival (sub-sample emission time, clock offset).
        pra_length : return a list of per-mic arrays sized as pyroomacoustics sizes them (for
        bit-level comparisons with ``compute_rir``).
        """
        if not pra_length:
            return self.early_batch(np.asarray(src_world, float)[None], mics_world,
                                    np.asarray(extra_delay_s, float)[None], n_out)[0].astype(float)
        mics = np.atleast_2d(np.asarray(mics_world, float))
        bufs, out_len = self._band_trains(np.asarray(src_world, float)[None], mics,
                                          np.broadcast_to(extra_delay_s, (1, len(mics))), None)
        res = []
        for m in range(len(mics)):
            k = int(out_len[0, m]) - 1
            n_fft = 1 << int(math.ceil(math.log2(2 * k)))
            spec = np.fft.rfft(bufs[0, m, :, :k].astype(np.float64), n_fft, axis=-1)
            res.append(np.fft.irfft((spec * self._g2_grid(n_fft)).sum(0), n_fft)[:k])
        return res

    def _band_trains(self, srcs, mics, extra, n, basis=None):
        """(K, M, R, n) float32 fractional-delay impulse trains, one per band-basis vector (rows of
        ``basis`` (R, B); None = the B bands themselves), and (K, M) pyroomacoustics lengths."""
        s = srcs - self.origin  # (K, 3)
        img = self.sign[None] * s[:, None] + self.off[None] + self.origin  # (K, I, 3)
        d = np.linalg.norm(img[:, None] - mics[None, :, None], axis=-1)  # (K, M, I)
        amp = np.exp(self.log_fac - 0.5 * self.air * d[..., None]) / d[..., None]  # (K, M, I, B)
        times = d / self.c + extra[..., None] + self.delay_samples / self.fs
        if np.any(times <= self.delay_samples / self.fs):
            raise ValueError("an image arrives at or before emission (source at a microphone?)")
        first, taps = self._frac_taps(times)  # (K, M, I), (K, M, I, fdl)
        out_len = np.ceil(times.max(-1) * self.fs + self.delay_samples + 1).astype(int) + 2
        n = int(out_len.max()) if n is None else max(int(n), int(out_len.max()))
        if basis is not None:
            amp = amp @ basis.T  # (K, M, I, R)
        n_k, n_m, n_b = len(srcs), len(mics), amp.shape[-1]
        n_i = first.shape[-1]
        # Per receiver: the (I, n) tap rows in a reused dense buffer, then (B, I) @ (I, n) in BLAS.
        dense = np.zeros((n_i, n), np.float32)
        flat = dense.reshape(-1)
        amp_t = np.ascontiguousarray(np.swapaxes(amp, -1, -2), dtype=np.float32)  # (K, M, B, I)
        cols = (np.arange(n_i) * n)[:, None] + np.arange(self.fdl)
        taps = taps.astype(np.float32)
        bufs = np.empty((n_k, n_m, n_b, n), np.float32)
        for k in range(n_k):
            for m in range(n_m):
                pos = (cols + first[k, m][:, None]).ravel()
                flat[pos] = taps[k, m].ravel()
                np.dot(amp_t[k, m], dense, out=bufs[k, m])
                flat[pos] = 0.0
        return bufs, out_len

    def early_batch(self, srcs, mics_world, extra_delay_s=0.0, n_out: int | None = None):
        """(K, M, n) float32 early parts for K sources (K, 3) at mics (M, 3); extra delays (K, M)."""
        import scipy.fft as sfft

        srcs = np.atleast_2d(np.asarray(srcs, float))
        mics = np.atleast_2d(np.asarray(mics_world, float))
        extra = np.broadcast_to(np.asarray(extra_delay_s, float), (len(srcs), len(mics)))
        bufs, out_len = self._band_trains(srcs, mics, extra, n_out, self.band_basis)
        n = bufs.shape[-1]
        # Zero-phase band filters on an FFT grid with room for their ringing (>= 2048 samples of
        # margin: the lowest band's response has decayed by then) -- see the bench for the match.
        n_fft = sfft.next_fast_len(int(out_len.max()) + max(2048, int(0.045 * self.fs)), real=True)
        k = min(n, n_fft)
        spec = sfft.rfft(bufs[..., :k], n_fft, axis=-1, workers=-1)
        filt = (self.band_basis @ self._g2_grid(n_fft)).astype(np.float32)  # (R, F)
        acc = spec[:, :, 0] * filt[0]
        for r in range(1, len(filt)):
            acc += spec[:, :, r] * filt[r]
        early = sfft.irfft(acc, n_fft, axis=-1, workers=-1)
        out = np.zeros(bufs.shape[:2] + (n,), np.float32)
        out[..., :k] = early[..., :k]
        return out

    def heads(self, srcs, mics_world, extra_delay_s=0.0, realizations=None, symmetries=None):
        """(K, M, n_head) float32: early part + the gated first ``split_s`` of tail, per contact.

        srcs (K, 3) world; mics_world (M, 3) world (actual positions); extra_delay_s (K, M) s;
        realizations, symmetries (K,) int: which pre-drawn tail and which of :attr:`symmetries`.
        """
        srcs = np.atleast_2d(np.asarray(srcs, float))
        mics = np.atleast_2d(np.asarray(mics_world, float))
        extra = np.broadcast_to(np.asarray(extra_delay_s, float), (len(srcs), len(mics)))
        h = self.early_batch(srcs, mics, extra, None)
        if h.shape[-1] < self.n_head:
            h = np.concatenate([h, np.zeros(h.shape[:2] + (self.n_head - h.shape[-1],), h.dtype)], -1)
        h = h[..., : self.n_head]
        if self.head_tail is None:
            return h
        real = np.zeros(len(srcs), int) if realizations is None else np.asarray(realizations) % len(
            self.head_tail)
        sym = np.zeros(len(srcs), int) if symmetries is None else np.asarray(symmetries) % len(self.symmetries)
        perm = self.symmetries[sym]
        s = srcs - self.origin
        img = self.gate_sign[None] * s[:, None] + self.gate_off[None] + self.origin  # (K, G, 3)
        g = np.linalg.norm(img[:, None] - mics[None, :, None], axis=-1).min(-1) / self.c + extra
        k0 = self.delay_samples + g * self.fs  # (K, M)
        ramp = int(0.001 * self.fs) + 1
        # The tail enters with a raised-cosine gate rising over `ramp` samples from k0.
        j0 = np.clip(np.ceil(k0).astype(int), 0, self.n_head)
        j1 = np.clip(np.ceil(k0 + ramp).astype(int), 0, self.n_head)
        for k in range(len(srcs)):
            for m in range(len(mics)):
                tail = self.head_tail[real[k], perm[k, m]]
                a, b = j0[k, m], j1[k, m]
                ramp_up = 0.5 - 0.5 * np.cos(np.pi * (np.arange(a, b) - k0[k, m]) / ramp)
                h[k, m, a:b] += (ramp_up * tail[a:b]).astype(np.float32)
                h[k, m, b:] += tail[b:]
        return h

    def head(self, src_world, mics_world, extra_delay_s=0.0, realization: int = 0, symmetry: int = 0):
        """(M, n_head) float64: one contact's RIR head (see :meth:`heads`)."""
        return self.heads(np.asarray(src_world, float)[None], mics_world,
                          np.asarray(extra_delay_s, float)[None], [realization], [symmetry])[0].astype(float)

    def rir(self, src_world, mics_world, extra_delay_s=0.0, realization: int = 0, symmetry: int = 0):
        """(M, n) float64: the full engine RIR (head + shared late part), pyroomacoustics' time axis."""
        h = self.head(src_world, mics_world, extra_delay_s, realization, symmetry)
        if self.late is None:
            return h
        out = self.late.astype(np.float64)[: len(h)].copy()
        out[:, : h.shape[1]] += h
        return out


@lru_cache(maxsize=8)
def engine_for(spec: RoomSpec) -> RoomEngine:
    """The (cached) :class:`RoomEngine` for a :class:`RoomSpec`."""
    return RoomEngine(spec)
