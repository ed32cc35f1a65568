"""Organised LIDAR scans on disk: the compact lossless ``.npz`` layout, the old ``.npy`` one, one reader.

A scan is a (beams, columns) array of :data:`SCAN_DTYPE`. Of its fields only three carry information:
the range (on the sensor's ``range_quantum_m`` grid), the intensity (on a grid of 1/65535) and the
instance. x, y, z follow from the range and the beam table (:class:`ScanLayout`), ring from the row and
t_offset from the column. So a scan file holds those three, each as byte planes (plane k = byte k of
every little-endian value, which deflate compresses better than interleaved bytes), in a standard numpy
``.npz`` (a zip archive of ``.npy`` members, deflate level 1; ``np.load(path)`` opens it, no pickle):

* ``range_lo``, ``range_hi`` (B, W) uint8: ``code = lo | hi << 8``, range = float32(code) · float32(q),
  0 = no return; the low byte is range noise that deflate cannot shrink, so it is stored as it is (where
  the sensor has no quantum, ``range`` (4, B, W) uint8: the float32 bytes' planes);
* ``intensity_code`` (2, B, W) uint8: intensity = float32(code) · float32(1 / 65535);
* ``instance`` (B, W) uint8: 0 = background or no return, walker index + 1.

:func:`read_scan` returns the same structured array the writer had: x, y, z, range, intensity, ring,
t_offset and instance bit for bit (a test decodes every scan of a session against the cast).
Datasets of ``schema_version`` 1 (one ``.npy`` of the structured array per scan) read the same way.

A recorded scan (``avsim ingest``) has x, y, z that no beam table gives back, so :func:`encode_points` keeps
every field, each as its byte planes (``x`` … ``instance``, (itemsize, B, W) uint8), in the same kind of
``.npz`` (:data:`POINTS_FORMAT`): lossless, and the reader needs no meta.json to decode it.
"""

from __future__ import annotations

import io
import math
import zipfile
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..config import DatasetError

#: One point of an organised scan. x, y, z: metres, LIDAR frame; range: metres (Ouster convention:
#: origin-to-beam-origin + distance along the beam; 0 = no return); intensity: 0..1 on a 1/65535 grid;
#: ring: beam index, 0 = top; t_offset: seconds from the scan's start (the column's firing time);
#: instance: 0 = background (or no return), walker index + 1.
SCAN_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("range", "<f4"), ("intensity", "<f4"),
                       ("ring", "<u2"), ("t_offset", "<f4"), ("instance", "<u2")])
INTENSITY_LEVELS = 65535
SUFFIX = ".npz"
FORMAT = "avsim-scan-npz-1"
POINTS_FORMAT = "avsim-scan-npz-points-1"
#: The fields a points-layout file holds, one member each.
SCAN_FIELDS: tuple[str, ...] = tuple(SCAN_DTYPE.names or ())


def intensity_code(x: np.ndarray) -> np.ndarray:
    """uint16 grid code of intensities in [0, 1]."""
    return np.rint(np.clip(x, 0.0, 1.0) * INTENSITY_LEVELS).astype(np.uint16)


def intensity_value(code: np.ndarray) -> np.ndarray:
    """float32 intensity of a grid code (the value every scan holds)."""
    return code.astype(np.float32) * np.float32(1.0 / INTENSITY_LEVELS)


@dataclass(frozen=True)
class ScanLayout:
    """What turns a scan's ranges back into points: the beam directions, the beam-origin offset, the
    column firing times and the range grid. Built from the beam tables (the caster) or from meta.json's
    ``lidar`` (a reader) by the same arithmetic, so both give the same float32 bits."""

    dirs32: tuple            # 3 × (B, W) float32: unit beam directions, LIDAR frame
    origins32: tuple         # 3 × (1, W) float32: beam origins (the origin offset rotated per column)
    offset_m: float          # lidar_origin_to_beam_origin, metres
    t_offset: np.ndarray     # (W,) float64: column firing time from the scan's start
    range_quantum_m: float   # 0 = ranges are not quantised

    @classmethod
    def from_tables(cls, altitude_deg, azimuth_deg, offset_m: float, columns: int, rate_hz: float,
                    range_quantum_m: float) -> ScanLayout:
        return _layout(tuple(map(float, altitude_deg)), tuple(map(float, azimuth_deg)), float(offset_m),
                       int(columns), float(rate_hz), float(range_quantum_m))

    @classmethod
    def _build(cls, altitude_deg, azimuth_deg, offset_m, columns, rate_hz, range_quantum_m) -> ScanLayout:
        c = np.arange(columns)
        enc = np.mod(2 * np.pi * (1.0 - c / columns), 2 * np.pi)                         # (W,) encoder
        az = enc[None, :] - np.deg2rad(np.asarray(azimuth_deg, float))[:, None]         # (B, W)
        alt = np.deg2rad(np.asarray(altitude_deg, float))[:, None]
        dirs = np.stack([np.cos(alt) * np.cos(az), np.cos(alt) * np.sin(az),
                         np.broadcast_to(np.sin(alt), az.shape)], axis=-1)
        origins = offset_m * np.stack([np.cos(enc), np.sin(enc), np.zeros_like(enc)], axis=-1)
        return cls(tuple(np.ascontiguousarray(dirs[..., i], dtype=np.float32) for i in range(3)),
                   tuple(origins[None, :, i].astype(np.float32) for i in range(3)), float(offset_m),
                   c / (columns * rate_hz), float(range_quantum_m))

    @classmethod
    def from_meta(cls, lidar: dict) -> ScanLayout:
        """From meta.json's ``lidar`` (its ``scan_format`` block holds the exact offset and quantum)."""
        fmt = lidar.get("scan_format") or {}
        alt = lidar["beam_altitude_deg"]
        return cls.from_tables(alt, lidar.get("beam_azimuth_deg", [0.0] * len(alt)),
                               float(fmt.get("origin_offset_m", lidar.get("lidar_origin_to_beam_origin_mm", 0.0)
                                             / 1000.0)),
                               int(lidar["columns"]), float(lidar["rate_hz"]),
                               float(fmt.get("range_quantum_m", lidar.get("range_quantum_m", 0.0))))

    @property
    def shape(self) -> tuple[int, int]:
        return self.dirs32[0].shape

    def template(self) -> np.ndarray:
        """A (B, W) scan with ring and t_offset set and no returns."""
        out = np.zeros(self.shape, dtype=SCAN_DTYPE)
        out["ring"] = np.arange(self.shape[0], dtype=np.uint16)[:, None]
        out["t_offset"] = self.t_offset[None, :]
        return out

    def fill(self, out: np.ndarray, r: np.ndarray, keep: np.ndarray) -> None:
        """Set ``out``'s x, y, z and range from ranges ``r`` (B, W) float32 where ``keep`` (returns)."""
        n = self.offset_m
        along = np.where(keep, r - np.float32(n), np.float32(0.0))
        for i, name in enumerate("xyz"):
            np.multiply(along, self.dirs32[i], out=out[name])
            if n:
                out[name] += self.origins32[i] * keep
        np.multiply(r, keep, out=out["range"], where=keep)

    def meta(self) -> dict:
        return {"format": FORMAT, "file": "lidar/{scan:06d}.npz", "range_quantum_m": self.range_quantum_m,
                "origin_offset_m": self.offset_m, "intensity_levels": INTENSITY_LEVELS,
                "members": {"range_lo, range_hi": "(B, W) uint8 bytes of uint16 codes, range = code * q",
                            "intensity_code": "(2, B, W) uint8 byte planes, intensity = code / 65535",
                            "instance": "(B, W) uint8"}}


@lru_cache(maxsize=8)
def _layout(*tables) -> ScanLayout:
    """One layout per beam table (readers decode many scans of one sensor)."""
    return ScanLayout._build(*tables)


def _planes(a: np.ndarray) -> np.ndarray:
    """(itemsize, ...) uint8: byte k of every little-endian value of ``a``."""
    a = np.ascontiguousarray(a.astype(a.dtype.newbyteorder("<")))
    return np.moveaxis(a.view(np.uint8).reshape(*a.shape, a.dtype.itemsize), -1, 0)


def _unplanes(p: np.ndarray, dtype) -> np.ndarray:
    return np.ascontiguousarray(np.moveaxis(p, 0, -1)).view(np.dtype(dtype).newbyteorder("<"))[..., 0]


def encode_scan(scan: np.ndarray, layout: ScanLayout) -> bytes:
    """The ``.npz`` bytes of ``scan``; ValueError if it does not lie on the layout's grids (nothing lost)."""
    q = layout.range_quantum_m
    members, stored = {}, set()
    code = None
    if q > 0 and math.isfinite(q):
        code64 = np.rint(scan["range"].astype(np.float64) / q)
        if code64.max(initial=0) <= 65535:
            code = code64.astype(np.uint16)
    if code is not None and np.array_equal(code.astype(np.float32) * np.float32(q), scan["range"]):
        members["range_lo"], members["range_hi"] = _planes(code)
        stored.add("range_lo")
    else:
        members["range"] = _planes(scan["range"].astype(np.float32))
    icode = intensity_code(scan["intensity"])
    if not np.array_equal(intensity_value(icode), scan["intensity"]):
        raise DatasetError("encode_scan: intensities are not on the 1/65535 grid")
    members["intensity_code"] = _planes(icode)
    if scan["instance"].max(initial=0) > 255:
        raise DatasetError("encode_scan: more than 255 instances do not fit the uint8 instance plane")
    members["instance"] = scan["instance"].astype(np.uint8)
    return _npz(members, stored)


def encode_points(scan: np.ndarray) -> bytes:
    """The ``.npz`` bytes of a (B, W) :data:`SCAN_DTYPE` scan with every field kept (:data:`POINTS_FORMAT`:
    a recorded scan, whose points no beam table rebuilds)."""
    if scan.dtype != SCAN_DTYPE or scan.ndim != 2:
        raise DatasetError(f"encode_points: expected a (beams, columns) scan of {SCAN_DTYPE}, got {scan.dtype} "
                           f"{scan.shape}")
    return _npz({name: _planes(scan[name]) for name in SCAN_FIELDS}, set())


def _npz(members: dict[str, np.ndarray], stored: set[str]) -> bytes:
    """A standard ``.npz`` of ``members`` (deflate level 1, ``stored`` ones uncompressed), the same bytes every run."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
        for name, arr in members.items():
            member = io.BytesIO()
            np.lib.format.write_array(member, arr, allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            zf.writestr(info, member.getvalue(), compresslevel=1,
                        compress_type=zipfile.ZIP_STORED if name in stored else zipfile.ZIP_DEFLATED)
    return buf.getvalue()


def decode_points(source) -> np.ndarray:
    """The (B, W) :data:`SCAN_DTYPE` scan of :func:`encode_points`' bytes or a path."""
    with np.load(io.BytesIO(source) if isinstance(source, bytes) else source, allow_pickle=False) as z:
        missing = [n for n in SCAN_FIELDS if n not in z.files]
        if missing:
            raise DatasetError(f"not an avsim points scan: no {', '.join(missing)} member")
        fields = {n: _unplanes(z[n], SCAN_DTYPE[n]) for n in SCAN_FIELDS}
    shape = fields["x"].shape
    if len(shape) != 2 or any(f.shape != shape for f in fields.values()):
        raise DatasetError(f"points scan: the fields' shapes differ ({sorted({f.shape for f in fields.values()})})")
    out = np.empty(shape, SCAN_DTYPE)
    for n, f in fields.items():
        out[n] = f
    return out


def decode_scan(source, layout: ScanLayout) -> np.ndarray:
    """The (B, W) :data:`SCAN_DTYPE` scan of ``.npz`` bytes or a path (see the module docstring)."""
    with np.load(io.BytesIO(source) if isinstance(source, bytes) else source, allow_pickle=False) as z:
        names = set(z.files)
        if "range_lo" in names:
            code = _unplanes(np.stack([z["range_lo"], z["range_hi"]]), np.uint16)
            r = code.astype(np.float32) * np.float32(layout.range_quantum_m)
        elif "range" in names:
            r = _unplanes(z["range"], np.float32)
        else:
            raise DatasetError("not an avsim scan: no range_lo / range_hi or range member")
        icode = _unplanes(z["intensity_code"], np.uint16)
        inst = z["instance"]
    if r.shape != layout.shape or icode.shape != r.shape or inst.shape != r.shape:
        raise DatasetError(f"scan of shape {r.shape}, expected {layout.shape} (beams, columns) from meta.json")
    out = layout.template()
    keep = r > 0
    layout.fill(out, r, keep)
    out["intensity"] = intensity_value(icode)
    out["instance"] = inst
    return out


def layout_problem(path: Path, shape: tuple[int, int]) -> str | None:
    """What is wrong with a scan file's layout for a (beams, columns) ``shape``, without decoding it (None: nothing)."""
    if path.suffix == SUFFIX:
        with np.load(path, allow_pickle=False) as z:
            members = set(z.files)
            if "x" in members:  # the points layout: every field's byte planes (itemsize, B, W)
                need = set(SCAN_FIELDS)
                ok = need <= members and all(z[k].shape[1:] == shape for k in need)
            else:
                need = {"intensity_code", "instance"} | ({"range_lo", "range_hi"} if "range_lo" in members
                                                          else {"range"})
                ok = need <= members and z["instance"].shape == shape
        return None if ok else f"members {sorted(members)}; expected {sorted(need)} of shape {shape}"
    arr = np.load(path, mmap_mode="r", allow_pickle=False)
    if arr.shape != shape or arr.dtype.names is None or "instance" not in arr.dtype.names:
        return (f"shape {arr.shape}, fields {arr.dtype.names}; "
                f"expected {shape} with x y z range intensity ring t_offset instance")
    return None


def read_scan(path: str | Path, lidar_meta: dict | None = None) -> np.ndarray:
    """One organised scan from its file: ``.npz`` (compact, needs meta.json's ``lidar``) or ``.npy``
    (schema_version 1 and ingested bags: the structured array itself). :class:`DatasetError` says what is wrong."""
    path = Path(path)
    if path.suffix == SUFFIX:
        try:
            if (lidar_meta or {}).get("scan_file_format") == POINTS_FORMAT:
                return decode_points(path)
            if not lidar_meta:
                raise DatasetError("a compact scan needs meta.json's lidar block to decode")
            return decode_scan(path, ScanLayout.from_meta(lidar_meta))
        except DatasetError as exc:
            raise DatasetError(f"{path}: {exc}") from None
        except (zipfile.BadZipFile, KeyError, ValueError, EOFError) as exc:
            raise DatasetError(f"{path}: not a readable avsim scan ({type(exc).__name__}: {exc})") from None
    if path.suffix == ".npy":
        scan = np.load(path, allow_pickle=False)
        if scan.dtype.names is None or scan.ndim != 2:
            raise DatasetError(f"{path}: not an organised (beams, columns) structured scan")
        return scan
    raise DatasetError(f"{path}: a scan file is .npz (compact) or .npy, not {path.suffix!r}")
