"""Export an avsim dataset as ROS bags: one per session, the rig's topics (:mod:`avsim.io.ros`)."""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from ...config import ConfigError, DatasetError
from ...dataset import MANIFEST, META, Session, session_dirs
from ...geometry import pose
from ..files import one_writer, write_json
from ..scans import read_scan
from .messages import EPOCH_NS, FRAMES, MIC_FRAME, TOPICS, Messages, ouster_cloud


def dataset_sessions(dataset_dir: str | Path) -> list[tuple[str, Path]]:
    """(name, folder) of each session of a dataset folder — or of a single session folder."""
    d = Path(dataset_dir)
    out = [(path.name, path) for _, path, _ in session_dirs(d, session_ok=True)]
    if not out:
        raise DatasetError(f"{d / MANIFEST}: sessions: the dataset has no sessions")
    return out


class _Session(Session):
    """What an export needs from one session folder, checked before anything is written: the audio, the
    frames' and scans' files (each inside the folder), and the calibration."""

    def __init__(self, sdir: Path):
        super().__init__(sdir, {})
        self.wav = sdir / "audio.wav" if (sdir / "audio.wav").is_file() else None
        self.frame_files = self.sensor_files("camera.csv", "frame")
        self.scan_files = self.sensor_files("lidar.csv", "scan", (".npy", ".npz"))
        if self.wav is None and not self.frame_files and not self.scan_files:
            raise DatasetError(f"{sdir}: no audio.wav, camera.csv or lidar.csv to export")
        for key in ("mics", "camera", "lidar"):
            if not isinstance(self.meta.get(key), dict):
                raise DatasetError(f"{sdir / META}: {key}: missing")
        if self.frame_files:
            self.matrix("camera", "K", (3, 3))
            self.matrix("camera", "world_from_camera", (4, 4))
        self.matrix("lidar", "world_from_lidar", (4, 4))
        self.matrix("mics", "positions_m", (None, 3))

    def poses(self) -> dict[str, np.ndarray]:
        """world → frame transforms (4, 4) of the rig's frames."""
        out = {FRAMES["lidar"]: self.matrix("lidar", "world_from_lidar", (4, 4))}
        if isinstance(self.meta["camera"].get("world_from_camera"), list):
            out[FRAMES["camera"]] = self.matrix("camera", "world_from_camera", (4, 4))
        mics = self.matrix("mics", "positions_m", (None, 3))
        out[FRAMES["mic_array"]] = pose(np.eye(3), mics.mean(axis=0))
        for i, p in enumerate(mics):
            out[MIC_FRAME.format(i)] = pose(np.eye(3), p)
        return out


def _ns(epoch_ns: int, t_s: float) -> int:
    return int(epoch_ns) + round(float(t_s) * 1e9)



def _session_events(s: _Session, epoch_ns: int, chunk_s: float, images: str, m: Messages,
                    avsim_meta: bool = True) -> Iterator[tuple[int, str, str, Callable[[], Any]]]:
    """(stamp ns, topic, msgtype, build message) for one session, unsorted within a kind."""
    from PIL import Image

    poses = s.poses()
    yield epoch_ns, TOPICS["tf_static"], "tf2_msgs/msg/TFMessage", lambda: m.tf(epoch_ns, poses, "tf_static")
    if avsim_meta:
        yield epoch_ns, TOPICS["meta"], "std_msgs/msg/String", lambda: m.string(json.dumps(s.meta))
    duration = float(s.meta.get("duration_s", 0.0))
    for k in range(max(math.ceil(duration - 1e-9), 1)):
        ns = epoch_ns + k * 10**9
        yield ns, TOPICS["tf"], "tf2_msgs/msg/TFMessage", partial(m.tf, ns, poses, "tf")
    if s.wav is not None:
        import soundfile as sf

        info = sf.info(str(s.wav))
        if info.subtype != "PCM_16":
            raise DatasetError(f"{s.wav}: {info.subtype}; the audio topics carry S16LE, expected PCM_16")
        fs, ch = int(info.samplerate), int(info.channels)
        pcm, _ = sf.read(str(s.wav), dtype="int16", always_2d=True)
        yield epoch_ns, TOPICS["audio_info"], "audio_common_msgs/msg/AudioInfo", lambda: m.audio_info(ch, fs)
        n = max(round(chunk_s * fs), 1)
        for i0 in range(0, len(pcm), n):
            ns = epoch_ns + (i0 * 10**9 + fs // 2) // fs
            def chunk(ns=ns, i0=i0):  # the bytes are made when the message is written
                return m.audio(ns, pcm[i0:i0 + n].astype("<i2").tobytes())
            yield ns, TOPICS["audio"], "audio_common_msgs/msg/AudioDataStamped", chunk
    if s.frame_files:
        cam = s.meta["camera"]
        K = np.asarray(cam["K"], float)
        dist = cam.get("distortion") or {}
        D = np.asarray(dist.get("coeffs", [0.0] * 5), float)
        for i, t, path in s.frame_files:
            ns = _ns(epoch_ns, t)
            kind = "png" if path.suffix.lower() == ".png" else "jpeg"

            def info_msg(ns=ns, path=path):
                w, h = int(cam.get("width", 0)), int(cam.get("height", 0))
                return m.camera_info(ns, w, h, K, D)

            yield ns, TOPICS["camera_info"], "sensor_msgs/msg/CameraInfo", info_msg
            if images in ("both", "compressed"):
                def compressed(ns=ns, path=path, kind=kind):
                    return m.compressed(ns, path.read_bytes(), kind)
                yield ns, TOPICS["compressed"], "sensor_msgs/msg/CompressedImage", compressed
            if images in ("both", "raw"):
                def raw(ns=ns, path=path):
                    with Image.open(path) as im:
                        return m.image(ns, np.asarray(im.convert("RGB")))
                yield ns, TOPICS["image"], "sensor_msgs/msg/Image", raw
    for j, t, path in s.scan_files:
        ns = _ns(epoch_ns, t)

        def cloud(ns=ns, path=path):
            try:
                scan = read_scan(path, s.meta.get("lidar"))
            except (OSError, ValueError, KeyError) as exc:
                raise DatasetError(f"{path}: cannot read the scan ({exc})") from None
            names = scan.dtype.names or ()
            if scan.ndim != 2 or not {"x", "y", "z", "range", "intensity", "ring", "t_offset"} <= set(names):
                raise DatasetError(f"{path}: expected an organised (beams, columns) scan with fields x y z "
                                   f"range intensity ring t_offset, got {scan.shape} {names}")
            return m.points(ns, ouster_cloud(scan))
        yield ns, TOPICS["points"], "sensor_msgs/msg/PointCloud2", cloud


_LATCHED = {TOPICS["tf_static"], TOPICS["audio_info"], TOPICS["meta"]}


#: rosbag2 metadata version per ROS 2 distro (``--distro``), from rosbag2's own decoders (rosbag2_storage
#: ``metadata_io.cpp`` on the humble branch, ``yaml.hpp`` on jazzy). Humble's (0.15, writes version 5)
#: reads the fields up to version 5 of any version and each topic's ``offered_qos_profiles`` as a string
#: (``.as<std::string>()``), with integer policies (rosbag2_transport ``qos.cpp``): version 8, the last with
#: QoS as such a string, reads there. Its MCAP plugin takes QoS from the channels' metadata and ignores
#: the file's "rosbag2" record. Jazzy (0.26, writes version 9) reads versions 4 … 9 — QoS as a list from 9
#: on — and the MCAP's "rosbag2" record; version 9 is what it writes itself. Humble rejects a version 9
#: file ("yaml-cpp: bad conversion").
ROS2_DISTROS = {"humble": 8, "jazzy": 9}
DEFAULT_DISTRO = "humble"


def _write_bag(s: _Session, path: Path, fmt: str, epoch_ns: int, chunk_s: float, images: str,
               avsim_meta: bool, progress=None, distro: str | None = None) -> dict:
    m = Messages(fmt)
    events = sorted(_session_events(s, epoch_ns, chunk_s, images, m, avsim_meta), key=lambda e: e[0])
    counts: dict[str, int] = {}
    writer: Any
    if fmt == "ros1":
        from rosbags.rosbag1 import Writer as Writer1

        writer = Writer1(path)
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        assert distro is not None  # resolved by export_rosbag
        writer = Writer(path, version=ROS2_DISTROS[distro],  # type: ignore[arg-type]
                        storage_plugin=StoragePlugin.MCAP)
    conns: dict[str, Any] = {}
    with writer:
        for ns, topic, msgtype, build in events:
            if topic not in conns:
                kw: dict[str, Any] = {"latching": 1} if fmt == "ros1" and topic in _LATCHED else {}
                if fmt == "ros2" and topic in _LATCHED:
                    kw = {"offered_qos_profiles": [_latched_qos()]}
                conns[topic] = writer.add_connection(topic, msgtype, typestore=m.ts, **kw)
            writer.write(conns[topic], ns, m.serialize(build(), msgtype))
            counts[topic] = counts.get(topic, 0) + 1
            if progress is not None:
                progress((ns - epoch_ns) / 1e9)
    return {"topics": counts, "start_ns": events[0][0] if events else None,
            "end_ns": events[-1][0] if events else None}


def _latched_qos():
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    return Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL,
               QosTime(0, 0), QosTime(0, 0), QosLiveliness.AUTOMATIC, QosTime(0, 0), False)


@one_writer
def export_rosbag(dataset_dir: str | Path, out_dir: str | Path, fmt: str = "ros2", *,
                  chunk_s: float = 0.1, images: str = "both", epoch_ns: int = EPOCH_NS,
                  avsim_meta: bool = True, overwrite: bool = False, progress=None, distro: str | None = None) -> dict:
    """Write one bag per session of ``dataset_dir`` (a dataset folder, or one session folder).

    fmt : "ros1" → ``out_dir/<session>.bag``; "ros2" → ``out_dir/<session>/`` (MCAP storage).
    distro : ROS 2 only, the oldest distro whose rosbag2 must read the bags (:data:`ROS2_DISTROS`):
    "humble" (default; metadata version 8, read by Humble and every later distro) or "jazzy" (version 9,
    Jazzy's own; Humble cannot read it).
    chunk_s : audio chunk length (s); images : "both" (Image + CompressedImage), "raw" or "compressed";
    epoch_ns : bag time of session time 0; avsim_meta : also write ``/avsim/session_meta`` (the
    session's meta.json; without it a bag looks like a real rig's); overwrite : replace bags already
    in ``out_dir``; progress : optional ``progress(simulated_s_done, simulated_s_total)``.
    Every session is checked before anything is written; the bags are written into a hidden folder in
    ``out_dir`` and renamed into place at the end. Returns (and writes to ``out_dir/export.json``)
    ``{"format", "epoch_ns", "bags": [{"session", "path", "topics": {topic: messages}, "start_ns",
    "end_ns"}]}``.
    """
    if fmt not in ("ros1", "ros2"):
        raise ConfigError(f"--format: {fmt!r} must be 'ros1' or 'ros2'")
    if distro is not None and fmt != "ros2":
        raise ConfigError(f"--distro: {distro!r} is for ROS 2 bags only (--format ros2)")
    distro = DEFAULT_DISTRO if distro is None and fmt == "ros2" else distro
    if fmt == "ros2" and distro not in ROS2_DISTROS:
        raise ConfigError(f"--distro: {distro!r} is not one of {', '.join(ROS2_DISTROS)}")
    if images not in ("both", "raw", "compressed"):
        raise ConfigError(f"images: {images!r} must be 'both', 'raw' or 'compressed'")
    if not (isinstance(chunk_s, (int, float)) and 0.001 <= chunk_s <= 10.0):
        raise ConfigError(f"chunk_s: {chunk_s!r} must be in [0.001, 10] s")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out}: exists and is not a folder")
    sessions = [(name, _Session(sdir)) for name, sdir in dataset_sessions(dataset_dir)]
    targets = [out / (f"{name}.bag" if fmt == "ros1" else name) for name, _ in sessions]
    clash = [str(t) for t in targets if t.exists()]
    if clash and not overwrite:
        raise ConfigError(f"{clash[0]}: exists; pass overwrite=True (--overwrite) to replace it")
    out.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=".avsim-rosbag-", dir=out))
    bags = []
    total_s, done_s = sum(float(s.meta.get("duration_s", 0.0)) for _, s in sessions), 0.0
    try:
        for (name, s), target in zip(sessions, targets):
            staged = stage / target.name
            cb = (lambda t, d=done_s: progress(d + t, total_s)) if progress is not None else None
            info = _write_bag(s, staged, fmt, int(epoch_ns), float(chunk_s), images, bool(avsim_meta), cb,
                              distro)
            bags.append({"session": name, "path": target.name, **info})
            done_s += float(s.meta.get("duration_s", 0.0))
        for target in targets:
            if target.is_dir():
                shutil.rmtree(target)
            os.replace(stage / target.name, target)
    except ConfigError:
        raise
    except Exception as exc:
        raise ConfigError(f"{out}: writing the {fmt} bag failed ({type(exc).__name__}: {exc})") from exc
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    ros2 = {"distro": distro, "metadata_version": ROS2_DISTROS[distro]} if distro is not None else {}
    summary = {"format": fmt, "storage": "rosbag1" if fmt == "ros1" else "mcap", **ros2, "epoch_ns": int(epoch_ns),
               "chunk_s": float(chunk_s), "images": images, "bags": bags}
    write_json(out / "export.json", summary)
    return summary


