"""The rig's ROS messages both ways: topic and frame names, rosbags type stores, building and serialising
each message (:class:`Messages`), the Ouster point layout, and decoding clouds, raw images and the tf tree
back into avsim arrays. The bag layout is described in :mod:`avsim.io.ros`."""

from __future__ import annotations

import logging

import numpy as np

from ...config import ConfigError, DatasetError
from ...geometry import matrix_from_quat, quat_from_matrix

log = logging.getLogger(__name__)

#: Default time origin of exported bags: 2023-11-14T22:13:20Z (a fixed epoch, so bags are reproducible).
EPOCH_NS = 1_700_000_000 * 10**9

TOPICS = {
    "audio": "/audio/audio_stamped",
    "audio_info": "/audio/audio_info",
    "image": "/camera/color/image_raw",
    "compressed": "/camera/color/image_raw/compressed",
    "camera_info": "/camera/color/camera_info",
    "points": "/ouster/points",
    "tf_static": "/tf_static",
    "tf": "/tf",
    "meta": "/avsim/session_meta",
}
FRAMES = {"world": "world", "lidar": "lidar", "camera": "camera_color_optical_frame",
          "mic_array": "mic_array"}
MIC_FRAME = "mic_{}"

AUDIO_MSGS = {
    "audio_common_msgs/msg/AudioData": "uint8[] data\n",
    "audio_common_msgs/msg/AudioDataStamped": "std_msgs/Header header\naudio_common_msgs/AudioData audio\n",
    "audio_common_msgs/msg/AudioInfo": (
        "# Number of channels\nuint8 channels\n# Sampling rate [Hz]\nuint32 sample_rate\n"
        "# Audio format (e.g. S16LE)\nstring sample_format\n# Amount of audio data per second [bits/s]\n"
        "uint32 bitrate\n# Audio coding format (e.g. WAVE, MP3)\nstring coding_format\n"),
}
#: Not in rosbags' Noetic store (tf2_msgs is a separate package there).
TF_MSGS = {"tf2_msgs/msg/TFMessage": "geometry_msgs/TransformStamped[] transforms\n"}

#: The Ouster driver's point (ouster_ros::Point): 48 bytes, PCL-aligned.
OUSTER_FIELDS = (("x", 0, "<f4"), ("y", 4, "<f4"), ("z", 8, "<f4"), ("intensity", 16, "<f4"),
                 ("t", 20, "<u4"), ("reflectivity", 24, "<u2"), ("ring", 26, "<u2"),
                 ("ambient", 28, "<u2"), ("range", 32, "<u4"))
OUSTER_POINT_STEP = 48
OUSTER_DTYPE = np.dtype({"names": [f[0] for f in OUSTER_FIELDS], "formats": [f[2] for f in OUSTER_FIELDS],
                         "offsets": [f[1] for f in OUSTER_FIELDS], "itemsize": OUSTER_POINT_STEP})
#: sensor_msgs/PointField datatypes.
POINTFIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
_POINTFIELD_CODE = {"<f4": 7, "<u4": 6, "<u2": 4}
#: reflectivity = round(REFLECTIVITY_SCALE · remission): Ouster's calibrated reflectivity puts a white
#: Lambertian target at 100.
REFLECTIVITY_SCALE = 100.0


def typestore(fmt: str):
    """The rosbags typestore for ``fmt`` ("ros1": Noetic, "ros2": Humble) with audio_common_msgs."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    if fmt not in ("ros1", "ros2"):
        raise ConfigError(f"format: {fmt!r} must be 'ros1' or 'ros2'")
    ts = get_typestore(Stores.ROS1_NOETIC if fmt == "ros1" else Stores.ROS2_HUMBLE)
    types: dict = {}
    for name, text in {**AUDIO_MSGS, **TF_MSGS}.items():
        if name not in ts.types:
            types.update(get_types_from_msg(text, name))
    ts.register(types)
    return ts


class Messages:
    """Builds and serialises the rig's messages for one format."""

    def __init__(self, fmt: str):
        self.fmt = fmt
        self.ts = typestore(fmt)
        self.T = self.ts.types
        self.seq: dict[str, int] = {}

    def serialize(self, msg, msgtype: str) -> bytes:
        if self.fmt == "ros1":
            return bytes(self.ts.serialize_ros1(msg, msgtype))
        return bytes(self.ts.serialize_cdr(msg, msgtype))

    def time(self, ns: int):
        return self.T["builtin_interfaces/msg/Time"](sec=int(ns // 10**9), nanosec=int(ns % 10**9))

    def header(self, ns: int, frame: str, stream: str):
        if self.fmt == "ros1":
            seq = self.seq.get(stream, 0)
            self.seq[stream] = seq + 1
            return self.T["std_msgs/msg/Header"](seq=seq, stamp=self.time(ns), frame_id=frame)
        return self.T["std_msgs/msg/Header"](stamp=self.time(ns), frame_id=frame)

    def audio(self, ns: int, pcm: bytes):
        data = self.T["audio_common_msgs/msg/AudioData"](data=np.frombuffer(pcm, np.uint8))
        return self.T["audio_common_msgs/msg/AudioDataStamped"](
            header=self.header(ns, FRAMES["mic_array"], "audio"), audio=data)

    def audio_info(self, channels: int, fs: int):
        return self.T["audio_common_msgs/msg/AudioInfo"](
            channels=channels, sample_rate=fs, sample_format="S16LE", bitrate=fs * channels * 16,
            coding_format="wave")

    def image(self, ns: int, rgb: np.ndarray):
        h, w = rgb.shape[:2]
        return self.T["sensor_msgs/msg/Image"](
            header=self.header(ns, FRAMES["camera"], "image"), height=h, width=w, encoding="rgb8",
            is_bigendian=0, step=3 * w, data=np.ascontiguousarray(rgb, np.uint8).reshape(-1))

    def compressed(self, ns: int, data: bytes, kind: str):
        return self.T["sensor_msgs/msg/CompressedImage"](
            header=self.header(ns, FRAMES["camera"], "compressed"),
            format=f"rgb8; {kind} compressed bgr8", data=np.frombuffer(data, np.uint8))

    def camera_info(self, ns: int, width: int, height: int, K: np.ndarray, D: np.ndarray):
        P = np.c_[K, np.zeros(3)]
        roi = self.T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                         do_rectify=False)
        mats = {"D": np.asarray(D, float), "K": K.reshape(-1), "R": np.eye(3).reshape(-1), "P": P.reshape(-1)}
        if self.fmt == "ros2":
            mats = {k.lower(): v for k, v in mats.items()}
        return self.T["sensor_msgs/msg/CameraInfo"](
            header=self.header(ns, FRAMES["camera"], "camera_info"), height=height, width=width,
            distortion_model="plumb_bob", binning_x=0, binning_y=0, roi=roi, **mats)

    def points(self, ns: int, cloud: np.ndarray, frame: str = FRAMES["lidar"]):
        h, w = cloud.shape
        fields = [self.T["sensor_msgs/msg/PointField"](name=n, offset=o, datatype=_POINTFIELD_CODE[d], count=1)
                  for n, o, d in OUSTER_FIELDS]
        return self.T["sensor_msgs/msg/PointCloud2"](
            header=self.header(ns, frame, "points"), height=h, width=w, fields=fields,
            is_bigendian=False, point_step=OUSTER_POINT_STEP, row_step=OUSTER_POINT_STEP * w,
            data=np.frombuffer(np.ascontiguousarray(cloud).tobytes(), np.uint8), is_dense=False)

    def tf(self, ns: int, poses: dict[str, np.ndarray], stream: str):
        out = []
        for child, T in poses.items():
            q = quat_from_matrix(T[:3, :3])
            tr = self.T["geometry_msgs/msg/Transform"](
                translation=self.T["geometry_msgs/msg/Vector3"](x=float(T[0, 3]), y=float(T[1, 3]),
                                                                z=float(T[2, 3])),
                rotation=self.T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]))
            out.append(self.T["geometry_msgs/msg/TransformStamped"](
                header=self.header(ns, FRAMES["world"], stream), child_frame_id=child, transform=tr))
        return self.T["tf2_msgs/msg/TFMessage"](transforms=out)

    def string(self, text: str):
        return self.T["std_msgs/msg/String"](data=text)


def ouster_cloud(scan: np.ndarray) -> np.ndarray:
    """avsim organised scan (beams, columns) → Ouster driver points (beams, columns) of OUSTER_DTYPE.

    t = round(t_offset · 1e9) ns; range = round(range · 1000) mm; reflectivity = round(100 · intensity)
    (clipped to uint16); ambient = 0.
    """
    out = np.zeros(scan.shape, OUSTER_DTYPE)
    for name in ("x", "y", "z", "intensity"):
        out[name] = scan[name]
    t = np.asarray(scan["t_offset"], dtype=np.float64)
    if not np.issubdtype(scan.dtype["t_offset"], np.integer):
        t = t * 1e9
    out["t"] = np.clip(np.rint(t), 0, 2**32 - 1).astype(np.uint32)
    out["reflectivity"] = np.clip(np.rint(np.asarray(scan["intensity"], np.float64) * REFLECTIVITY_SCALE),
                                  0, 65535).astype(np.uint16)
    out["ring"] = scan["ring"]
    out["range"] = np.clip(np.rint(np.asarray(scan["range"], np.float64) * 1000.0), 0, 2**32 - 1).astype(np.uint32)
    return out



def cloud_to_scan(msg, where: str) -> tuple[np.ndarray, np.ndarray]:
    """PointCloud2 (organised) → (avsim scan (height, width) of SCAN_DTYPE (instance 0), the cloud's own
    points as a structured array of its fields)."""
    from ...sensors.lidar import SCAN_DTYPE

    fields = {f.name: f for f in msg.fields}
    if not {"x", "y", "z"} <= set(fields):
        raise DatasetError(f"{where}: PointCloud2 without x, y, z fields ({', '.join(fields)})")
    h, w, step = int(msg.height), int(msg.width), int(msg.point_step)
    if h < 2:
        raise DatasetError(f"{where}: the point cloud is not organised (height {h}); ingest needs the "
                           "driver's organised (beams × columns) cloud")
    end = "<" if not msg.is_bigendian else ">"
    names, formats, offsets = [], [], []
    for f in msg.fields:
        if f.datatype not in POINTFIELD_TYPES or int(f.count) != 1:
            continue
        names.append(f.name)
        formats.append(end + POINTFIELD_TYPES[f.datatype])
        offsets.append(int(f.offset))
    data = np.asarray(msg.data, np.uint8)
    if data.size < h * w * step:
        raise DatasetError(f"{where}: PointCloud2 holds {data.size} bytes, expected {h}×{w}×{step}")
    pts = np.frombuffer(data.tobytes()[:h * w * step], np.dtype(
        {"names": names, "formats": formats, "offsets": offsets, "itemsize": step})).reshape(h, w)
    out = np.zeros((h, w), SCAN_DTYPE)
    xyz = np.stack([pts[c].astype(np.float64) for c in "xyz"], axis=-1)
    bad = ~np.isfinite(xyz).all(axis=-1)
    xyz[bad] = 0.0
    for i, c in enumerate("xyz"):
        out[c] = xyz[..., i] if bad.any() or pts[c].dtype != np.float32 else pts[c]
    if "range" in fields:
        rng = pts["range"].astype(np.float64)
        out["range"] = rng / 1000.0 if np.issubdtype(pts["range"].dtype, np.integer) else rng
    else:
        out["range"] = np.linalg.norm(xyz, axis=-1)
    out["range"][bad] = 0.0
    out["ring"] = pts["ring"] if "ring" in fields else np.arange(h)[:, None]
    tname = "t" if "t" in fields else "time" if "time" in fields else None
    if tname is not None:
        t = pts[tname]
        out["t_offset"] = (t.astype(np.float64) * 1e-9 if np.issubdtype(t.dtype, np.integer)
                           else t.astype(np.float64))
    return out, pts


def decode_raw_image(msg, where: str) -> np.ndarray:
    enc = str(msg.encoding).lower()
    ch = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1, "8uc1": 1}.get(enc)
    if ch is None:
        raise DatasetError(f"{where}: image encoding {msg.encoding!r} is not supported (rgb8, bgr8, rgba8, "
                           "bgra8, mono8)")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, np.uint8)
    if data.size < h * step or step < w * ch:
        raise DatasetError(f"{where}: image data holds {data.size} bytes, expected {h}×{step}")
    img = data[:h * step].reshape(h, step)[:, :w * ch].reshape(h, w, ch)
    if enc in ("bgr8", "bgra8"):
        img = img[..., [2, 1, 0]]
    elif ch == 4:
        img = img[..., :3]
    elif ch == 1:
        img = np.repeat(img, 3, axis=-1)
    return np.ascontiguousarray(img)


def tf_edges(reader, conns: dict) -> dict[tuple[str, str], np.ndarray]:
    """(parent, child) → parent_from_child (4, 4), from /tf_static and the first of each on /tf."""
    edges: dict[tuple[str, str], np.ndarray] = {}
    for role in ("tf_static", "tf"):
        if role not in conns:
            continue
        for conn, _, raw in reader.messages(connections=conns[role]):
            msg = reader.deserialize(raw, conn.msgtype)
            for tfm in msg.transforms:
                key = (str(tfm.header.frame_id).lstrip("/"), str(tfm.child_frame_id).lstrip("/"))
                if key in edges:
                    continue
                tr, q = tfm.transform.translation, tfm.transform.rotation
                T = np.eye(4)
                try:
                    T[:3, :3] = matrix_from_quat(q.x, q.y, q.z, q.w)
                except ValueError as exc:
                    log.warning("%s: transform %s -> %s skipped (%s)", conn.topic, key[0], key[1], exc)
                    continue
                T[:3, 3] = (tr.x, tr.y, tr.z)
                edges[key] = T
    return edges


def tf_pose(edges: dict, root: str, frame: str) -> np.ndarray | None:
    """root_from_frame through the tf tree (edges walked either way), or None when not connected."""
    frame, root = frame.lstrip("/"), root.lstrip("/")
    if frame == root:
        return np.eye(4)
    adj: dict[str, list[tuple[str, np.ndarray]]] = {}
    for (p, c), T in edges.items():
        adj.setdefault(p, []).append((c, T))
        adj.setdefault(c, []).append((p, np.linalg.inv(T)))
    seen = {root: np.eye(4)}
    todo = [root]
    while todo:
        a = todo.pop(0)
        for b, T in adj.get(a, []):
            if b not in seen:
                seen[b] = seen[a] @ T
                if b == frame:
                    return seen[b]
                todo.append(b)
    return None
