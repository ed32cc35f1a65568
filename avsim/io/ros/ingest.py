"""Ingest a rig bag — real, or exported by avsim — into a one-session avsim dataset (:mod:`avsim.io.ros`)."""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ... import __version__
from ...config import ConfigError, DatasetError
from ...dataset import MANIFEST, META
from ..files import check_output_dir, sha256, staged_dir, write_csv, write_json
from ..scans import POINTS_FORMAT, encode_points
from .messages import (
    FRAMES,
    REFLECTIVITY_SCALE,
    TOPICS,
    cloud_to_scan,
    decode_raw_image,
    tf_edges,
    tf_pose,
    typestore,
)

_TYPES = {
    "audio": ("audio_common_msgs/msg/AudioDataStamped", "audio_common_msgs/msg/AudioData"),
    "audio_info": ("audio_common_msgs/msg/AudioInfo",),
    "compressed": ("sensor_msgs/msg/CompressedImage",),
    "image": ("sensor_msgs/msg/Image",),
    "camera_info": ("sensor_msgs/msg/CameraInfo",),
    "points": ("sensor_msgs/msg/PointCloud2",),
    "tf_static": ("tf2_msgs/msg/TFMessage",),
    "tf": ("tf2_msgs/msg/TFMessage",),
    "meta": ("std_msgs/msg/String",),
}
#: What each required stream needs.
_STREAMS = {"audio": ("audio", "audio_info"), "camera": ("camera_info",), "lidar": ("points",)}


def _open_reader(bag: Path):
    from rosbags.highlevel import AnyReader

    if not bag.exists():
        raise DatasetError(f"{bag}: no such bag")
    fmt = "ros2" if bag.is_dir() else "ros1"
    if fmt == "ros1" and bag.suffix == ".mcap":
        raise ConfigError(f"{bag}: give the ROS 2 bag's folder (with metadata.yaml), not the .mcap file")
    try:
        reader = AnyReader([bag], default_typestore=typestore(fmt))
        reader.open()
    except Exception as exc:
        raise DatasetError(f"{bag}: not a readable ROS bag — truncated, unindexed or not a bag "
                           f"({type(exc).__name__}: {exc})") from None
    return reader, fmt


def _choose_topics(reader, bag: Path, topics: dict | None) -> dict[str, list]:
    """role → connections. Default: the rig's topic name, else the only topic of the role's type."""
    topics = dict(topics or {})
    unknown = sorted(set(topics) - set(_TYPES))
    if unknown:
        raise ConfigError(f"topics: unknown role(s) {', '.join(unknown)}; roles are {', '.join(_TYPES)}")
    by_topic: dict[str, list] = {}
    for c in reader.connections:
        by_topic.setdefault(c.topic, []).append(c)
    out: dict[str, list] = {}
    for role, types in _TYPES.items():
        name = topics.get(role)
        if name is not None:
            if name not in by_topic:
                raise ConfigError(f"{bag}: topic {name!r} (topics[{role!r}]) is not in the bag; it has "
                                  f"{', '.join(sorted(by_topic)) or 'no topics'}")
            conns = by_topic[name]
            if conns[0].msgtype not in types:
                raise ConfigError(f"{bag}: topic {name!r} is {conns[0].msgtype}; {role} needs {' or '.join(types)}")
            out[role] = conns
            continue
        default = TOPICS[role]
        if default in by_topic and by_topic[default][0].msgtype in types:
            out[role] = by_topic[default]
            continue
        if role in ("tf", "tf_static", "meta"):
            continue
        cands = sorted(t for t, cs in by_topic.items() if cs[0].msgtype in types)
        if role in ("image", "compressed", "camera_info"):   # the colour camera, not depth / infrared
            cands = [t for t in cands if "depth" not in t and "infra" not in t]
        if len(cands) == 1:
            out[role] = by_topic[cands[0]]
        elif len(cands) > 1:
            raise ConfigError(f"{bag}: several {types[0]} topics ({', '.join(cands)}); choose one with "
                              f"topics={{{role!r}: ...}}")
    return out


def _stamp_ns(msg, t_bag: int) -> int:
    h = getattr(msg, "header", None)
    if h is not None:
        ns = int(h.stamp.sec) * 10**9 + int(h.stamp.nanosec)
        if ns > 0:
            return ns
    return int(t_bag)



def _indices(t_s: np.ndarray, rate: float | None) -> tuple[np.ndarray, float | None]:
    """Frame/scan indices round(t · rate) (rate: given, else 1 / median interval); sequential when
    that would not be strictly increasing."""
    if len(t_s) == 0:
        return np.zeros(0, int), rate
    if not rate and len(t_s) > 1:
        dt = float(np.median(np.diff(t_s)))
        rate = 1.0 / dt if dt > 0 else None
    if rate:
        idx = np.rint(np.asarray(t_s) * rate).astype(int)
        if np.all(np.diff(idx) > 0) and idx[0] >= 0:
            return idx, rate
    return np.arange(len(t_s)), rate


def ingest(bag_path: str | Path, out_dir: str | Path, *, topics: dict[str, str] | None = None,
           require: tuple[str, ...] = ("audio", "camera", "lidar"), images: str = "auto",
           intensity: str = "auto", overwrite: bool = False) -> dict:
    """Turn a rig bag (ROS 1 ``.bag`` file or ROS 2 bag folder) into a one-session avsim dataset.

    topics : role → topic name overrides; roles: audio, audio_info, image, compressed, camera_info,
        points, tf_static, tf, meta (defaults: :data:`TOPICS`, else the only topic of the role's type);
    require : streams that must be in the bag ("audio", "camera", "lidar"); the others are ingested when
        present;
    images : "auto" (CompressedImage bytes carried through when present, else raw Image → PNG),
        "compressed" or "raw";
    intensity : the scan's 0..1 intensity from "auto" (avsim bags: the float ``intensity`` field; other
        bags: ``reflectivity`` / 100 clipped to 1 when present, else ``intensity``), "intensity" or
        "reflectivity";
    overwrite : replace an existing non-empty ``out_dir`` (only one that holds a dataset.json).
    Returns the dataset.json dict.
    """
    bag = Path(bag_path)
    out = Path(out_dir)
    if images not in ("auto", "compressed", "raw"):
        raise ConfigError(f"images: {images!r} must be 'auto', 'compressed' or 'raw'")
    if intensity not in ("auto", "intensity", "reflectivity"):
        raise ConfigError(f"intensity: {intensity!r} must be 'auto', 'intensity' or 'reflectivity'")
    bad = sorted(set(require) - set(_STREAMS))
    if bad:
        raise ConfigError(f"require: unknown stream(s) {', '.join(bad)}; streams are audio, camera, lidar")
    check_output_dir(out, overwrite, MANIFEST, "an avsim dataset")
    reader, fmt = _open_reader(bag)
    try:
        with staged_dir(out) as tmp:
            try:
                manifest = _ingest(reader, bag, fmt, tmp, topics, tuple(require), images, intensity)
            finally:
                reader.close()
    except ConfigError:
        raise
    except Exception as exc:
        raise DatasetError(f"{bag}: cannot be ingested — truncated or malformed "
                           f"({type(exc).__name__}: {exc})") from None
    return manifest


def _ingest(reader, bag: Path, fmt: str, tmp: Path, topics, require, images, intensity_mode) -> dict:
    """The steps of :func:`ingest`, writing into the staging folder ``tmp``."""
    conns = _choose_topics(reader, bag, topics)
    _check_required(reader, bag, conns, require)
    src_meta = _avsim_meta(reader, conns)
    edges = tf_edges(reader, conns)
    image_role = _image_role(reader, bag, conns, images)
    session = tmp / "session_000"
    session.mkdir()
    rec = _Streams(bag, session, intensity_mode, from_avsim=bool(src_meta))
    rec.read(reader, conns, image_role)
    rec.check(conns, require, image_role)
    t0 = min(rec.firsts.values())

    meta_audio = _write_audio(session, bag, conns, rec, t0) if "audio" in rec.firsts else None
    frames_in_tf = {f for e in edges for f in e}
    root = FRAMES["world"] if FRAMES["world"] in frames_in_tf else (rec.lidar_frame or rec.cam_frame or "")

    def pose(frame):
        T = tf_pose(edges, root, frame) if frame is not None else None
        return T.tolist() if T is not None else None

    mic_frames = sorted((f for f in frames_in_tf if re.fullmatch(r"mic_?(\d+)", f)),
                        key=lambda f: int(re.sub(r"\D", "", f)))
    mic_pos = [(T[:3, 3].tolist() if (T := tf_pose(edges, root, f)) is not None else None) for f in mic_frames]
    cam_rows, meta_camera = _write_camera(session, conns[image_role][0].topic, rec, t0, src_meta,
                                          pose(rec.cam_frame)) if rec.frames and image_role else (None, None)
    scan_rows, meta_lidar = _write_lidar(session, conns, rec, t0, src_meta, pose(rec.lidar_frame)) \
        if rec.scans else (None, None)

    fs = meta_audio["fs_hz"] if meta_audio else None
    if meta_audio:
        duration = meta_audio["samples"] / fs
    else:
        ends = [0.0]
        if cam_rows is not None and meta_camera is not None:
            ends.append(float(cam_rows["t_s"][-1]) + (1.0 / meta_camera["fps"] if meta_camera["fps"] else 0.0))
        if scan_rows is not None:
            ends.append(float(scan_rows["t_end_s"][-1]))
        duration = max(ends)
    src_sess = {k: src_meta.get(k) for k in ("session", "seed", "duration_s", "avsim_version")} if src_meta else None
    meta = {"session": 0, "seed": None, "duration_s": duration, "avsim_version": __version__,
            "schema_version": 1, "labels": False,
            "source": {"kind": "rosbag", "bag": str(bag), "format": fmt, "t0_ns": int(t0),
                       "topics": {r: cs[0].topic for r, cs in conns.items()}, "world_frame": root or None,
                       "avsim_session": src_sess},
            "room": src_meta.get("room"), "speed_of_sound_mps": src_meta.get("speed_of_sound_mps"),
            "mics": {"positions_m": mic_pos if mic_pos else None, "frames": mic_frames, "fs_hz": fs,
                     "frame_id": rec.audio_frame},
            "camera": meta_camera, "lidar": meta_lidar, "audio": meta_audio, "walkers": []}
    if isinstance(src_meta.get("config"), dict):
        meta["config"] = src_meta["config"]
    return _write_session(tmp, session, meta, cam_rows, scan_rows)


def _check_required(reader, bag: Path, conns: dict, require) -> None:
    """Every required stream has its topics (a camera: CameraInfo and compressed or raw images)."""
    have = set(conns)
    for stream in require:
        need = _STREAMS[stream]
        if stream == "camera":
            need = need + (("compressed",) if "compressed" in have else ("image",))
        missing = [r for r in need if r not in have]
        if missing:
            raise DatasetError(f"{bag}: missing topic for {stream}: "
                               + ", ".join(f"{TOPICS[r]} ({_TYPES[r][0]})" for r in missing)
                               + f"; the bag has {_topic_list(reader)}")


def _topic_list(reader) -> str:
    return ", ".join(sorted(c.topic for c in reader.connections)) or "no topics"


def _avsim_meta(reader, conns: dict) -> dict:
    """The first /avsim/session_meta message's JSON object ({} when absent or not an object)."""
    if "meta" not in conns:  # (connections=[] would read every topic)
        return {}
    for conn, _, raw in reader.messages(connections=conns["meta"]):
        try:
            meta = json.loads(reader.deserialize(raw, conn.msgtype).data)
        except ValueError:
            return {}
        return meta if isinstance(meta, dict) else {}
    return {}


def _image_role(reader, bag: Path, conns: dict, images: str) -> str | None:
    """Which image topic the camera is read from ("compressed" / "image"), None without a camera; raises
    when the bag has no audio, camera or LIDAR at all."""
    have = set(conns)
    use_camera = "camera_info" in have and ("compressed" in have or "image" in have)
    if images == "compressed" and use_camera and "compressed" not in have:
        raise DatasetError(f"{bag}: images='compressed' but the bag has no CompressedImage topic")
    if images == "raw" and use_camera and "image" not in have:
        raise DatasetError(f"{bag}: images='raw' but the bag has no Image topic")
    role = ("compressed" if "compressed" in have and images != "raw" else "image") if use_camera else None
    if role is None and "points" not in have and not {"audio", "audio_info"} <= have:
        raise DatasetError(f"{bag}: no audio, camera or LIDAR topic of the rig's types (topics: {_topic_list(reader)})")
    return role


@dataclass
class _Streams:
    """One pass over the bag's data messages: audio chunks kept in memory, images and scans written under
    temporary names into ``session`` (renamed by index later), the first stamp of each stream."""

    bag: Path
    session: Path
    intensity_mode: str
    from_avsim: bool
    firsts: dict[str, int] = field(default_factory=dict)
    audio_chunks: list[bytes] = field(default_factory=list)
    audio_stamps: list[int] = field(default_factory=list)
    frames: list[tuple[int, str]] = field(default_factory=list)          # (stamp, temporary file)
    scans: list[tuple[int, str, int]] = field(default_factory=list)      # (stamp, temporary file, returns)
    audio_info: Any = None
    cam_info: Any = None
    audio_frame: str | None = None
    cam_frame: str | None = None
    lidar_frame: str | None = None
    scan_shape: tuple | None = None
    elevations: list[np.ndarray] = field(default_factory=list)
    intensity_used: str | None = None

    def read(self, reader, conns: dict, image_role: str | None) -> None:
        use_audio = "audio" in conns and "audio_info" in conns
        roles = (["audio", "audio_info"] if use_audio else []) \
            + ([image_role, "camera_info"] if image_role else []) + (["points"] if "points" in conns else [])
        role_of = {c.topic: r for r in roles for c in conns[r]}
        if not roles:  # (connections=[] would read every topic); check() then says nothing was read
            return
        if image_role:
            (self.session / "camera").mkdir()
        if "points" in conns:
            (self.session / "lidar").mkdir()
        add = {"audio": self.add_audio, "compressed": self.add_compressed, "image": self.add_image,
               "points": self.add_points}
        for conn, t_bag, raw in reader.messages(connections=[c for r in roles for c in conns[r]]):
            role = role_of[conn.topic]
            msg = reader.deserialize(raw, conn.msgtype)
            if role == "audio_info":
                self.audio_info = msg if self.audio_info is None else self.audio_info
                continue
            if role == "camera_info":
                self.cam_info = msg if self.cam_info is None else self.cam_info
                continue
            ns = _stamp_ns(msg, t_bag)
            self.firsts.setdefault(role, ns)
            add[role](msg, ns, f"{self.bag}: {conn.topic}")

    def add_audio(self, msg, ns: int, where: str) -> None:
        data = msg.audio.data if hasattr(msg, "audio") else msg.data
        self.audio_chunks.append(np.asarray(data, np.uint8).tobytes())
        self.audio_stamps.append(ns)
        if self.audio_frame is None and hasattr(msg, "header"):
            self.audio_frame = str(msg.header.frame_id)

    def add_compressed(self, msg, ns: int, where: str) -> None:
        payload = np.asarray(msg.data, np.uint8).tobytes()
        if payload[:3] == b"\xff\xd8\xff":
            ext = "jpg"
        elif payload[:8] == b"\x89PNG\r\n\x1a\n":
            ext = "png"
        else:
            raise DatasetError(f"{where}: compressed image {len(self.frames)} is neither JPEG nor PNG "
                               f"(format {msg.format!r})")
        name = f"camera/.f{len(self.frames):06d}.{ext}"
        (self.session / name).write_bytes(payload)
        self.frames.append((ns, name))
        self.cam_frame = self.cam_frame or str(msg.header.frame_id)

    def add_image(self, msg, ns: int, where: str) -> None:
        from PIL import Image

        name = f"camera/.f{len(self.frames):06d}.png"
        Image.fromarray(decode_raw_image(msg, where)).save(self.session / name, compress_level=1)
        self.frames.append((ns, name))
        self.cam_frame = self.cam_frame or str(msg.header.frame_id)

    def add_points(self, msg, ns: int, where: str) -> None:
        scan, pts = cloud_to_scan(msg, where)
        if self.scan_shape is None:
            self.scan_shape = scan.shape
        elif scan.shape != self.scan_shape:
            raise DatasetError(f"{where}: scan {len(self.scans)} is {scan.shape}, the first was {self.scan_shape}")
        names = pts.dtype.names or ()
        mode = self.intensity_mode
        if mode == "auto":
            mode = "intensity" if self.from_avsim or "reflectivity" not in names else "reflectivity"
        if mode == "reflectivity":
            if "reflectivity" not in names:
                raise DatasetError(f"{where}: intensity='reflectivity' but the cloud has no reflectivity field")
            scan["intensity"] = np.minimum(pts["reflectivity"].astype(np.float64) / REFLECTIVITY_SCALE, 1.0)
        elif "intensity" in names:
            scan["intensity"] = pts["intensity"]
        self.intensity_used = mode
        ok = scan["range"] > 0
        if len(self.elevations) < 20 and ok.any():
            el = np.degrees(np.arctan2(scan["z"], np.hypot(scan["x"], scan["y"])))
            self.elevations.append(np.where(ok, el, np.nan))
        name = f"lidar/.s{len(self.scans):06d}.npz"
        (self.session / name).write_bytes(encode_points(scan))
        self.scans.append((ns, name, int(ok.sum())))
        self.lidar_frame = self.lidar_frame or str(msg.header.frame_id)

    def check(self, conns: dict, require, image_role: str | None) -> None:
        """Info messages for the streams read, messages in every required stream."""
        if "audio" in self.firsts and self.audio_info is None:
            raise DatasetError(f"{self.bag}: {conns['audio_info'][0].topic}: no AudioInfo message")
        if self.frames and self.cam_info is None:
            raise DatasetError(f"{self.bag}: {conns['camera_info'][0].topic}: no CameraInfo message")
        for stream, role in (("audio", "audio"), ("camera", image_role), ("lidar", "points")):
            if stream in require and role not in self.firsts:
                raise DatasetError(f"{self.bag}: the {stream} topic holds no messages")
        if not self.firsts:
            raise DatasetError(f"{self.bag}: the rig's topics hold no messages")


def _write_audio(session: Path, bag: Path, conns: dict, rec: _Streams, t0: int) -> dict:
    """audio.wav from the chunks (raw S16LE), padded with zeros before a late first chunk; the audio meta."""
    import soundfile as sf

    info = rec.audio_info
    if str(info.sample_format).upper() != "S16LE" or str(info.coding_format).lower() not in (
            "wave", "wav", "raw", "pcm", ""):
        raise DatasetError(f"{bag}: {conns['audio_info'][0].topic}: sample_format {info.sample_format!r}"
                           f", coding_format {info.coding_format!r}; ingest reads raw S16LE PCM")
    ch, fs = int(info.channels), int(info.sample_rate)
    if ch < 1 or fs < 1:
        raise DatasetError(f"{bag}: AudioInfo: channels {ch}, sample_rate {fs}")
    pcm = b"".join(rec.audio_chunks)
    if len(pcm) % (2 * ch):
        raise DatasetError(f"{bag}: {conns['audio'][0].topic}: {len(pcm)} bytes of audio is not a whole "
                           f"number of {ch}-channel S16LE frames")
    samples = np.frombuffer(pcm, "<i2").reshape(-1, ch)
    pad = round((rec.firsts["audio"] - t0) * fs / 1e9)
    if pad:
        samples = np.concatenate([np.zeros((pad, ch), np.int16), samples])
    sf.write(session / "audio.wav", samples, fs, subtype="PCM_16", format="WAV")
    # stamp vs sample clock: chunk k's stamp against its first sample's time
    starts = np.cumsum([0] + [len(c) // (2 * ch) for c in rec.audio_chunks[:-1]])
    dev = (np.asarray(rec.audio_stamps, np.float64) - rec.firsts["audio"]) / 1e9 - starts / fs
    return {"file": "audio.wav", "channels": ch, "fs_hz": fs, "subtype": "PCM_16",
            "samples": len(samples), "sample_format": "S16LE", "coding_format": str(info.coding_format),
            "chunks": len(rec.audio_chunks), "leading_pad_samples": pad,
            "stamp_minus_sample_clock_max_s": float(np.max(np.abs(dev))) if len(dev) else 0.0,
            "time_origin": "sample k at (k - leading_pad_samples) / fs after the first chunk's stamp",
            "topic": conns["audio"][0].topic}


def _name_by_index(session: Path, temp_names, idx, pattern: str) -> list[str]:
    """Rename the temporary files to ``pattern.format(index, suffix)``; the final names."""
    out = []
    for i, name in zip(idx, temp_names):
        final = pattern.format(int(i), Path(name).suffix)
        os.replace(session / name, session / final)
        out.append(final)
    return out


def _write_camera(session: Path, source_topic: str, rec: _Streams, t0: int, src_meta: dict,
                  world_from_camera) -> tuple[dict, dict]:
    """camera.csv (frames indexed by time · fps) and the camera meta from the first CameraInfo."""
    src_cam = src_meta["camera"] if isinstance(src_meta.get("camera"), dict) else {}
    t_s = np.array([(ns - t0) / 1e9 for ns, _ in rec.frames])
    idx, fps = _indices(t_s, src_cam.get("fps"))
    files = _name_by_index(session, [n for _, n in rec.frames], idx, "camera/{:06d}{}")
    rows = {"frame": idx, "t_s": t_s, "file": np.array(files)}
    write_csv(session / "camera.csv", rows, {"t_s": "%.9f"})
    info = rec.cam_info
    K = np.asarray(info.K if hasattr(info, "K") else info.k, float).reshape(3, 3)
    D = np.asarray(info.D if hasattr(info, "D") else info.d, float)
    d5 = np.zeros(5)
    d5[:min(5, len(D))] = D[:5]
    suffix = Path(files[0]).suffix
    return rows, {"K": K.tolist(), "width": int(info.width), "height": int(info.height),
                  "fps": fps, "world_from_camera": world_from_camera, "frame_id": rec.cam_frame,
                  "distortion": {"model": "brown_conrady_opencv", "ros_model": str(info.distortion_model),
                                 "k1": d5[0], "k2": d5[1], "p1": d5[2], "p2": d5[3], "k3": d5[4],
                                 "coeffs": d5.tolist(), "D": D.tolist()},
                  "n_frames": len(rec.frames), "image_format": suffix[1:],
                  "source": source_topic,
                  "files": {"image": f"camera/NNNNNN{suffix}", "labels": "camera.csv"}}


def _write_lidar(session: Path, conns: dict, rec: _Streams, t0: int, src_meta: dict,
                 world_from_lidar) -> tuple[dict, dict]:
    """lidar.csv (scans indexed by time · rate) and the LIDAR meta; beam altitudes from the session meta
    when the bag has it, else each ring's median elevation over the first scans."""
    src_lidar = src_meta["lidar"] if isinstance(src_meta.get("lidar"), dict) else {}
    t_s = np.array([(ns - t0) / 1e9 for ns, _, _ in rec.scans])
    idx, rate = _indices(t_s, src_lidar.get("rate_hz"))
    files = _name_by_index(session, [n for _, n, _ in rec.scans], idx, "lidar/{:06d}{}")
    period = 1.0 / rate if rate else 0.0
    rows = {"scan": idx, "t_s": t_s, "t_end_s": t_s + period, "file": np.array(files),
            "points": np.array([n for _, _, n in rec.scans])}
    write_csv(session / "lidar.csv", rows, {"t_s": "%.9f", "t_end_s": "%.9f"})
    assert rec.scan_shape is not None  # (scans were read)
    beams, columns = rec.scan_shape
    alt = src_lidar.get("beam_altitude_deg")
    alt_source = "avsim session meta"
    if not (isinstance(alt, list) and len(alt) == beams):
        with np.errstate(all="ignore"):
            el = np.nanmedian(np.concatenate(rec.elevations, axis=1), axis=1) if rec.elevations else \
                np.full(beams, np.nan)
        alt = [None if not np.isfinite(a) else float(a) for a in el]
        alt_source = "estimated: median elevation of each ring's returns"
    return rows, {"beams": beams, "columns": columns, "rate_hz": rate,
                  "beam_altitude_deg": alt, "beam_altitude_source": alt_source,
                  "world_from_lidar": world_from_lidar, "frame_id": rec.lidar_frame,
                  "scans_written": len(rec.scans), "file_pattern": "lidar/{scan:06d}.npz",
                  "scan_file_format": POINTS_FORMAT,
                  "t_offset_unit": "s", "intensity_source": rec.intensity_used,
                  "instance": "0 everywhere (no labels)", "source": conns["points"][0].topic}


def _write_session(tmp: Path, session: Path, meta: dict, cam_rows, scan_rows) -> dict:
    """samples.csv, meta.json and the dataset manifest (every file's hash); the manifest."""
    from ...samples import FORMATS

    write_csv(session / "samples.csv", _samples(session, meta, cam_rows, scan_rows), FORMATS)
    write_json(session / META, meta)
    files = {p.relative_to(tmp).as_posix(): sha256(p) for p in sorted(session.rglob("*")) if p.is_file()}
    manifest = {"schema_version": 1, "avsim_version": __version__, "command": "ingest",
                "source": meta["source"], "labels": False,
                "sessions": [{"id": "session_000", "dir": "session_000", "walkers": 0, "persons": [],
                              "duration_s": meta["duration_s"]}],
                "files": files}
    write_json(tmp / MANIFEST, manifest)
    return manifest


def _samples(session: Path, meta: dict, cam_rows, scan_rows) -> dict:
    """samples.csv columns of an ingested session (no labels): the segment rules of :mod:`avsim.samples`
    (the recorded scene's ``samples`` section when the bag carries it), the frame whose stamp is nearest
    each centre and the scan covering it (-1: none)."""
    from ...config.core import build
    from ...config.samples import SamplesConfig
    from ...rng import stream
    from ...samples import covering_stamped, nearest_stamped, segments

    scfg = SamplesConfig()
    if isinstance((meta.get("config") or {}).get("samples"), dict):
        try:
            scfg = build(SamplesConfig, meta["config"]["samples"], "samples")
        except ConfigError:
            scfg = SamplesConfig()
    audio, fs = None, meta["mics"]["fs_hz"]
    if (session / "audio.wav").is_file():
        import soundfile as sf

        audio, fs = sf.read(session / "audio.wav", dtype="int16", always_2d=True)
    seg = segments(scfg, meta["duration_s"], audio, int(fs or 1), stream(0, "ingest", 0, "split"))
    centres = seg["t_center_s"]
    frame = nearest_stamped(cam_rows["t_s"], cam_rows["frame"], centres) \
        if cam_rows is not None and len(cam_rows["t_s"]) else np.full(len(centres), -1)
    scan = covering_stamped(scan_rows["t_s"], scan_rows["scan"], centres) \
        if scan_rows is not None and len(scan_rows["t_s"]) else np.full(len(centres), -1)
    return {"sample": np.arange(len(centres)), **seg, "frame": np.asarray(frame, int), "scan": np.asarray(scan, int)}
