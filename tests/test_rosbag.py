"""ROS bag export and ingest: read back with rosbags, round trips, bad input."""

from __future__ import annotations

import io
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")
sf = pytest.importorskip("soundfile")
from PIL import Image
from rosbags.highlevel import AnyReader

from avsim.config import ConfigError, DatasetError
from avsim.io.files import read_csv
from avsim.io.ros import EPOCH_NS, TOPICS, export_rosbag, ingest
from avsim.io.verify import verify
from conftest import load_scan, run_cli

SMALL = ["--set", "camera.width_px=160", "--set", "camera.height_px=90", "--set", "lidar.columns=512"]


@pytest.fixture(scope="module")
def rig(tmp_path_factory) -> Path:
    """One person, 3 s, every sensor at its native rate (tiny image, 512 columns)."""
    out = tmp_path_factory.mktemp("rig") / "ds"
    run_cli("generate", "--people", "1", "--minutes", "0.05", "--seed", "3", "--out", str(out), "--quiet",
            *SMALL)
    return out


@pytest.fixture(scope="module")
def bags(rig, tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("bags")
    out = {}
    for fmt in ("ros1", "ros2"):
        summary = export_rosbag(rig, root / fmt, fmt)
        assert [b["session"] for b in summary["bags"]] == ["session_000"]
        out[fmt] = root / fmt / ("session_000.bag" if fmt == "ros1" else "session_000")
    summary = export_rosbag(rig, root / "jazzy", "ros2", distro="jazzy")
    assert summary["distro"] == "jazzy" and summary["metadata_version"] == 9
    out["ros2-jazzy"] = root / "jazzy" / "session_000"
    return out


def _read(bag: Path) -> dict[str, list]:
    """topic → [(bag time ns, message)] read back with rosbags' AnyReader."""
    out: dict[str, list] = {}
    with AnyReader([bag]) as r:
        for conn, t, raw in r.messages():
            out.setdefault(conn.topic, []).append((t, r.deserialize(raw, conn.msgtype), conn.msgtype))
    return out


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def _rotate(q, v):
    """Rotate v by the unit quaternion q = (x, y, z, w): v + 2w (u × v) + 2 u × (u × v)."""
    u, w = np.array(q[:3]), q[3]
    return v + 2 * w * np.cross(u, v) + 2 * np.cross(u, np.cross(u, v))


def test_ros2_bag_metadata_is_readable_by_humble(bags):
    """ROS 2 Humble's rosbag2 (0.15) reads metadata.yaml with yaml-cpp: each topic's offered_qos_profiles
    must be a scalar string (``.as<std::string>()``; version 9 writes a list, which Humble rejects with
    "bad conversion"), and playing a bag reads the policies in that string as integers (``.as<int>()``).
    Checked here by applying both rules to the exported file (the default, ``--distro humble``)."""
    import yaml

    info = yaml.safe_load((bags["ros2"] / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert json.loads((bags["ros2"].parent / "export.json").read_text())["distro"] == "humble"
    assert info["version"] == 8 and info["storage_identifier"] == "mcap"
    assert info["files"] and info["relative_file_paths"] == [info["files"][0]["path"]]
    for topic in info["topics_with_message_count"]:
        qos = topic["topic_metadata"]["offered_qos_profiles"]
        assert isinstance(qos, str), topic["topic_metadata"]["name"]
        for profile in yaml.safe_load(qos) or []:
            assert all(isinstance(profile[k], int) for k in ("history", "reliability", "durability", "liveliness"))


def test_ros2_jazzy_bag_metadata_is_jazzys_own(bags):
    """``--distro jazzy`` writes what Jazzy's rosbag2 (0.26) writes: version 9, whose decoder
    (rosbag2_storage ``yaml.hpp``) reads each topic's offered_qos_profiles as a list of QoS maps with named
    policies and durations, and type_description_hash as a string (version ≥ 7); the MCAP file carries the
    same metadata in its "rosbag2" record, which Jazzy's MCAP plugin reads."""
    import yaml

    info = yaml.safe_load((bags["ros2-jazzy"] / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    latched = {TOPICS["tf_static"], TOPICS["audio_info"], TOPICS["meta"]}
    for topic in info["topics_with_message_count"]:
        md = topic["topic_metadata"]
        assert md["type_description_hash"].startswith("RIHS01_"), md["name"]
        qos = md["offered_qos_profiles"]
        assert isinstance(qos, list), md["name"]
        for profile in qos:
            assert isinstance(profile["history"], str) and isinstance(profile["deadline"]["sec"], int)
        if md["name"] in latched:
            assert qos and qos[0]["durability"] == "transient_local", md["name"]
    # the MCAP metadata record: name "rosbag2", then a map whose key "serialized_metadata" holds the YAML (MCAP
    # strings: uint32 little-endian length, then the bytes)
    raw = (bags["ros2-jazzy"] / info["relative_file_paths"][0]).read_bytes()
    key = b"serialized_metadata"
    at = raw.index(key) + len(key)
    assert raw[raw.rindex(b"rosbag2", 0, at) - 4:raw.rindex(b"rosbag2", 0, at)] == (7).to_bytes(4, "little")
    n = int.from_bytes(raw[at:at + 4], "little")
    inner = yaml.safe_load(raw[at + 4:at + 4 + n].decode())
    assert inner["version"] == 9 and len(inner["topics_with_message_count"]) == len(info["topics_with_message_count"])


@pytest.mark.parametrize("fmt", ["ros1", "ros2", "ros2-jazzy"])
def test_export_reads_back(rig, bags, fmt):
    s = rig / "session_000"
    meta = json.loads((s / "meta.json").read_text())
    msgs = _read(bags[fmt])
    assert set(msgs) == set(TOPICS.values())
    # every message's bag time is its header stamp
    for topic, rows in msgs.items():
        for t, m, _ in rows:
            if hasattr(m, "header"):
                assert t == _stamp(m), topic

    # audio: chunks of 0.1 s whose bytes concatenate to the wav's int16 samples, stamped k·0.1 s
    pcm, fs = sf.read(s / "audio.wav", dtype="int16", always_2d=True)
    audio = msgs[TOPICS["audio"]]
    assert len(audio) == math.ceil(len(pcm) / (fs // 10))
    assert [_stamp(m) for _, m, _ in audio] == [EPOCH_NS + k * 10**8 for k in range(len(audio))]
    got = b"".join(np.asarray(m.audio.data, np.uint8).tobytes() for _, m, _ in audio)
    assert got == pcm.astype("<i2").tobytes()
    (_, info, itype), = msgs[TOPICS["audio_info"]]
    assert itype == "audio_common_msgs/msg/AudioInfo"
    assert (info.channels, info.sample_rate, info.sample_format) == (4, fs, "S16LE")
    assert info.bitrate == fs * 4 * 16

    # camera: one Image, CompressedImage and CameraInfo per camera.csv row, at t = frame / fps
    cam = read_csv(s / "camera.csv")
    n = len(cam["frame"])
    for key in ("image", "compressed", "camera_info"):
        rows = msgs[TOPICS[key]]
        assert len(rows) == n
        assert [_stamp(m) for _, m, _ in rows] == [EPOCH_NS + round(f / meta["camera"]["fps"] * 1e9)
                                                   for f in cam["frame"]]
    for i in (0, n - 1):
        jpeg = (s / cam["file"][i]).read_bytes()
        comp = msgs[TOPICS["compressed"]][i][1]
        assert np.asarray(comp.data, np.uint8).tobytes() == jpeg
        assert "jpeg" in comp.format
        raw = msgs[TOPICS["image"]][i][1]
        assert (raw.encoding, raw.height, raw.width, raw.step) == ("rgb8", 90, 160, 480)
        with Image.open(io.BytesIO(jpeg)) as im:
            decoded = np.asarray(im.convert("RGB"))
        assert np.array_equal(np.asarray(raw.data, np.uint8).reshape(90, 160, 3), decoded)
    ci = msgs[TOPICS["camera_info"]][0][1]
    K = np.asarray(ci.K if fmt == "ros1" else ci.k).reshape(3, 3)
    P = np.asarray(ci.P if fmt == "ros1" else ci.p).reshape(3, 4)
    assert np.allclose(K, meta["camera"]["K"]) and np.allclose(P[:, :3], K) and not P[:, 3].any()
    assert ci.distortion_model == "plumb_bob" and len(ci.D if fmt == "ros1" else ci.d) == 5

    # LIDAR: organised Ouster clouds with the driver's 48-byte point layout
    lid = read_csv(s / "lidar.csv")
    pts = msgs[TOPICS["points"]]
    assert len(pts) == len(lid["scan"])
    assert [_stamp(m) for _, m, _ in pts] == [EPOCH_NS + round(j / meta["lidar"]["rate_hz"] * 1e9)
                                              for j in lid["scan"]]
    cloud = pts[3][1]
    assert (cloud.height, cloud.width, cloud.point_step) == (64, 512, 48)
    layout = {f.name: (f.offset, f.datatype) for f in cloud.fields}
    assert layout == {"x": (0, 7), "y": (4, 7), "z": (8, 7), "intensity": (16, 7), "t": (20, 6),
                      "reflectivity": (24, 4), "ring": (26, 4), "ambient": (28, 4), "range": (32, 6)}
    scan = load_scan(s / lid["file"][3])
    data = np.asarray(cloud.data, np.uint8).reshape(64, 512, 48)

    def field(off, dt):
        return np.ascontiguousarray(data[..., off:off + np.dtype(dt).itemsize]).view(dt)[..., 0]

    for name, off in (("x", 0), ("y", 4), ("z", 8), ("intensity", 16)):
        assert np.array_equal(field(off, "<f4"), scan[name]), name
    assert np.array_equal(field(20, "<u4"), np.rint(scan["t_offset"].astype(float) * 1e9))
    assert np.array_equal(field(26, "<u2"), scan["ring"])
    assert np.array_equal(field(32, "<u4"), np.rint(scan["range"].astype(float) * 1000))
    assert np.array_equal(field(24, "<u2"), np.rint(scan["intensity"].astype(float) * 100))

    # tf_static: world → lidar, camera and each mic, as in meta.json
    (_, tfm, _), = msgs[TOPICS["tf_static"]]
    poses = {t.child_frame_id: t for t in tfm.transforms}
    assert {t.header.frame_id for t in tfm.transforms} == {"world"}
    for child, T in (("lidar", meta["lidar"]["world_from_lidar"]),
                     ("camera_color_optical_frame", meta["camera"]["world_from_camera"])):
        T = np.asarray(T)
        tr, q = poses[child].transform.translation, poses[child].transform.rotation
        assert np.allclose([tr.x, tr.y, tr.z], T[:3, 3])
        for axis in range(3):
            assert np.allclose(_rotate((q.x, q.y, q.z, q.w), np.eye(3)[axis]), T[:3, axis], atol=1e-12)
    for i, p in enumerate(meta["mics"]["positions_m"]):
        tr = poses[f"mic_{i}"].transform.translation
        assert np.allclose([tr.x, tr.y, tr.z], p)


@pytest.mark.parametrize("fmt", ["ros1", "ros2", "ros2-jazzy"])
def test_ingest_reproduces_the_source(rig, bags, fmt, tmp_path):
    out = tmp_path / "ingested"
    manifest = ingest(bags[fmt], out)
    assert verify(out) == []
    src, dst = rig / "session_000", out / "session_000"
    assert manifest["sessions"][0]["dir"] == "session_000" and manifest["labels"] is False
    a, fa = sf.read(src / "audio.wav", dtype="int16")
    b, fb = sf.read(dst / "audio.wav", dtype="int16")
    assert fa == fb and np.array_equal(a, b)
    cs, cd = read_csv(src / "camera.csv"), read_csv(dst / "camera.csv")
    assert np.array_equal(cs["frame"], cd["frame"]) and np.allclose(cs["t_s"], cd["t_s"], atol=1e-9)
    for f_src, f_dst in zip(cs["file"], cd["file"]):
        assert (src / f_src).read_bytes() == (dst / f_dst).read_bytes()   # the JPEG bytes carried through
    ls, ld = read_csv(src / "lidar.csv"), read_csv(dst / "lidar.csv")
    assert np.array_equal(ls["scan"], ld["scan"]) and np.array_equal(ls["points"], ld["points"])
    for f_src, f_dst in zip(ls["file"], ld["file"]):
        p, q = load_scan(src / f_src), load_scan(dst / f_dst)
        assert p.dtype == q.dtype and p.shape == q.shape
        for name in ("x", "y", "z", "intensity", "ring"):
            assert np.array_equal(p[name], q[name]), name
        assert np.max(np.abs(p["range"] - q["range"])) <= 5e-7          # mm in the cloud, 3 mm quantised
        assert np.max(np.abs(p["t_offset"] - q["t_offset"])) <= 1e-9    # ns in the cloud
        assert not q["instance"].any()                                  # a bag carries no labels
    ms, md = (json.loads((d / "meta.json").read_text()) for d in (src, dst))
    assert md["duration_s"] == ms["duration_s"] and md["mics"]["fs_hz"] == ms["mics"]["fs_hz"]
    assert np.allclose(md["mics"]["positions_m"], ms["mics"]["positions_m"], atol=1e-12)
    assert np.allclose(md["camera"]["K"], ms["camera"]["K"])
    for key, pose in (("camera", "world_from_camera"), ("lidar", "world_from_lidar")):
        assert np.allclose(md[key][pose], ms[key][pose], atol=1e-12)
    assert md["lidar"]["beam_altitude_deg"] == ms["lidar"]["beam_altitude_deg"]
    assert md["walkers"] == []
    ss, sd = read_csv(src / "samples.csv"), read_csv(dst / "samples.csv")
    for col in ("sample", "t_start_s", "t_center_s", "energy", "kept", "frame", "scan"):
        assert np.array_equal(ss[col], sd[col]), col
    assert list(ss["split"]) == list(sd["split"])
    assert not any(c in sd for c in ("x", "yaw", "in_fov"))


def test_ingest_raw_images_and_a_bag_without_avsim_meta(rig, tmp_path):
    """A bag that looks like a real rig's (no /avsim/session_meta, raw images only): PNG frames equal
    the source's decoded JPEG pixels; fps, scan rate and beam altitudes are estimated from the data;
    intensity comes from the Ouster reflectivity (1/100 steps)."""
    export_rosbag(rig, tmp_path / "bags", "ros2", images="raw", avsim_meta=False)
    out = tmp_path / "ing"
    ingest(tmp_path / "bags" / "session_000", out)
    assert verify(out) == []
    src, dst = rig / "session_000", out / "session_000"
    ms, md = (json.loads((d / "meta.json").read_text()) for d in (src, dst))
    assert md["camera"]["fps"] == pytest.approx(ms["camera"]["fps"], rel=1e-6)
    assert md["lidar"]["rate_hz"] == pytest.approx(ms["lidar"]["rate_hz"], rel=1e-6)
    assert md["source"]["avsim_session"] is None and md["room"] is None
    cs, cd = read_csv(src / "camera.csv"), read_csv(dst / "camera.csv")
    assert np.array_equal(cs["frame"], cd["frame"])
    for i in (0, len(cd["file"]) - 1):
        assert cd["file"][i].endswith(".png")
        with Image.open(src / cs["file"][i]) as a, Image.open(dst / cd["file"][i]) as b:
            assert np.array_equal(np.asarray(a.convert("RGB")), np.asarray(b))
    scan_s, scan_d = load_scan(src / "lidar" / "000004.npz"), load_scan(dst / "lidar" / "000004.npz")
    assert np.max(np.abs(scan_s["intensity"] - scan_d["intensity"])) <= 0.005 + 1e-7
    # the beam table recovered from the points' elevations (beam origins off the axis shift it a little)
    est = np.array([np.nan if a is None else a for a in md["lidar"]["beam_altitude_deg"]])
    seen = np.isfinite(est)
    assert seen.sum() >= 48
    assert np.max(np.abs(est[seen] - np.asarray(ms["lidar"]["beam_altitude_deg"])[seen])) < 0.5


def _write_bag(path: Path, fmt: str, messages: list[tuple[str, str, int, object]]) -> None:
    """Write (topic, msgtype, bag time ns, message) records with rosbags."""
    from avsim.io.ros import typestore

    ts = typestore(fmt)
    if fmt == "ros1":
        from rosbags.rosbag1 import Writer
        w = Writer(path)
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer
        w = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    ser = ts.serialize_ros1 if fmt == "ros1" else ts.serialize_cdr
    conns = {}
    with w:
        for topic, msgtype, t, msg in messages:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=ts)
            w.write(conns[topic], t, ser(msg, msgtype))


def _nothing_left(parent: Path, out: Path) -> None:
    assert not out.exists()
    assert not [p for p in parent.iterdir() if p.name.startswith(f".{out.name}")]


@pytest.mark.parametrize("fmt", ["ros1", "ros2"])
def test_truncated_bag(bags, fmt, tmp_path):
    if fmt == "ros1":
        bag = tmp_path / "cut.bag"
        data = bags[fmt].read_bytes()
        bag.write_bytes(data[:len(data) // 2])
    else:
        bag = tmp_path / "cut"
        shutil.copytree(bags[fmt], bag)
        mcap = next(bag.glob("*.mcap"))
        data = mcap.read_bytes()
        mcap.write_bytes(data[:len(data) // 2])
    with pytest.raises(DatasetError, match="truncated"):
        ingest(bag, tmp_path / "out")
    _nothing_left(tmp_path, tmp_path / "out")


def test_foreign_files(tmp_path):
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"#ROSBAG V2.0\n" + bytes(range(256)) * 8)
    text = tmp_path / "notes.bag"
    text.write_text("hello\n")
    folder = tmp_path / "folder"
    folder.mkdir()
    (folder / "data.db3").write_bytes(b"\0" * 100)
    for bag in (junk, text, folder, tmp_path / "absent.bag"):
        with pytest.raises(ConfigError, match=str(bag.name)):
            ingest(bag, tmp_path / "out")
        _nothing_left(tmp_path, tmp_path / "out")


@pytest.mark.parametrize("fmt", ["ros1", "ros2"])
def test_missing_topic(fmt, tmp_path):
    from avsim.io.ros import typestore

    String = typestore(fmt).types["std_msgs/msg/String"]
    bag = tmp_path / ("chatter.bag" if fmt == "ros1" else "chatter")
    _write_bag(bag, fmt, [("/chatter", "std_msgs/msg/String", EPOCH_NS, String(data="hi"))])
    with pytest.raises(DatasetError, match="missing topic for audio.*/audio/audio_stamped.*/chatter"):
        ingest(bag, tmp_path / "out")
    _nothing_left(tmp_path, tmp_path / "out")


def test_missing_camera_topic_and_require(rig, tmp_path):
    """A bag without the camera fails by default; require=("audio", "lidar") ingests the rest."""
    export_rosbag(rig, tmp_path / "bags", "ros1")
    # rewrite the bag without the camera topics
    src = tmp_path / "bags" / "session_000.bag"
    from rosbags.rosbag1 import Reader, Writer
    dst = tmp_path / "nocam.bag"
    with Reader(src) as r, Writer(dst) as w:
        conns = {}
        for c in r.connections:
            if not c.topic.startswith("/camera"):
                conns[c.id] = w.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data, md5sum=c.digest)
        for c, t, raw in r.messages():
            if c.id in conns:
                w.write(conns[c.id], t, raw)
    with pytest.raises(DatasetError, match="missing topic for camera"):
        ingest(dst, tmp_path / "out")
    _nothing_left(tmp_path, tmp_path / "out")
    ingest(dst, tmp_path / "out", require=("audio", "lidar"))
    assert verify(tmp_path / "out") == []
    assert not (tmp_path / "out" / "session_000" / "camera.csv").exists()
    assert (tmp_path / "out" / "session_000" / "lidar.csv").is_file()


def test_export_bad_input(rig, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ConfigError, match=r"neither an avsim dataset \(dataset.json\) nor a session \(meta.json\)"):
        export_rosbag(empty, tmp_path / "o1", "ros2")
    with pytest.raises(ConfigError, match="format"):
        export_rosbag(rig, tmp_path / "o1", "ros3")
    with pytest.raises(ConfigError, match="--distro: 'iron' is not one of humble, jazzy"):
        export_rosbag(rig, tmp_path / "o1", "ros2", distro="iron")
    with pytest.raises(ConfigError, match="--distro.*ROS 2 bags only"):
        export_rosbag(rig, tmp_path / "o1", "ros1", distro="humble")
    assert not (tmp_path / "o1").exists()
    broken = tmp_path / "broken"
    shutil.copytree(rig, broken)
    (broken / "session_000" / "lidar" / "000005.npz").unlink()
    with pytest.raises(DatasetError, match="000005.npz"):
        export_rosbag(broken, tmp_path / "o2", "ros1")
    assert not (tmp_path / "o2").exists() or not any((tmp_path / "o2").iterdir())
    # an existing bag is not replaced without overwrite
    export_rosbag(rig / "session_000", tmp_path / "o3", "ros1")
    with pytest.raises(ConfigError, match="exists"):
        export_rosbag(rig / "session_000", tmp_path / "o3", "ros1")
    export_rosbag(rig / "session_000", tmp_path / "o3", "ros1", overwrite=True)
    assert sorted(p.name for p in (tmp_path / "o3").iterdir()) == ["export.json", "session_000.bag"]


def test_ingest_refuses_a_non_empty_output(bags, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine\n")
    with pytest.raises(ConfigError, match="not empty"):
        ingest(bags["ros2"], out)
    with pytest.raises(ConfigError, match="refusing"):
        ingest(bags["ros2"], out, overwrite=True)
    assert (out / "keep.txt").read_text() == "mine\n"


@pytest.mark.parametrize("fmt", ["ros1", "ros2"])
def test_ingest_a_rig_style_bag(fmt, tmp_path):
    """A bag as a real rig records it: unstamped AudioData, bgr8 raw images, an Ouster cloud, tf from the
    sensor frame (no 'world'), and frame names that try to climb out of the output folder."""
    from avsim.io.ros.messages import Messages, ouster_cloud
    from avsim.sensors.lidar import SCAN_DTYPE

    m = Messages(fmt)
    T = m.T
    rng = np.random.default_rng(0)
    fs, ch, chunk = 16000, 4, 1600
    pcm = rng.integers(-3000, 3000, size=(8 * chunk, ch)).astype(np.int16)
    t0 = 1_750_000_000 * 10**9 + 123_456_789
    msgs = [("/audio/audio_info", "audio_common_msgs/msg/AudioInfo", t0,
             T["audio_common_msgs/msg/AudioInfo"](channels=ch, sample_rate=fs, sample_format="S16LE",
                                                  bitrate=fs * ch * 16, coding_format="wave"))]
    for k in range(8):   # audio arrives 40 ms after the first camera frame, with a jittered clock
        t = t0 + 40_000_000 + k * 100_000_000 + (int(rng.integers(-2_000_000, 2_000_000)) if k else 0)
        data = T["audio_common_msgs/msg/AudioData"](data=np.frombuffer(pcm[k * chunk:(k + 1) * chunk].tobytes(), np.uint8))
        msgs.append(("/audio/audio", "audio_common_msgs/msg/AudioData", t, data))
    frames = rng.integers(0, 256, size=(4, 6, 8, 3)).astype(np.uint8)   # RGB
    evil = "../../escape"
    for i, rgb in enumerate(frames):
        t = t0 + i * 200_000_000
        img = m.image(t, rgb[..., ::-1])
        img.encoding, img.header.frame_id = "bgr8", evil
        msgs.append(("/camera/color/image_raw", "sensor_msgs/msg/Image", t, img))
        info = m.camera_info(t, 8, 6, np.array([[5.0, 0, 3.5], [0, 5.0, 2.5], [0, 0, 1]]), np.zeros(5))
        info.header.frame_id = evil
        msgs.append(("/camera/color/camera_info", "sensor_msgs/msg/CameraInfo", t, info))
    scan = np.zeros((4, 16), SCAN_DTYPE)
    az = -2 * np.pi * np.arange(16) / 16
    alt = np.radians([10.0, 3.0, -3.0, -10.0])
    scan["range"] = 2.0
    scan["x"] = (2.0 * np.cos(alt)[:, None] * np.cos(az)).astype(np.float32)
    scan["y"] = (2.0 * np.cos(alt)[:, None] * np.sin(az)).astype(np.float32)
    scan["z"] = (2.0 * np.sin(alt)[:, None] * np.ones(16)).astype(np.float32)
    scan["intensity"] = 0.37
    scan["ring"] = np.arange(4)[:, None]
    scan["t_offset"] = np.arange(16) / 16 * 0.1
    cloud = ouster_cloud(scan)
    cloud["intensity"] = 900.0          # a real driver's signal photon count, not a 0..1 remission
    for j in range(3):
        t = t0 + j * 100_000_000
        msgs.append(("/ouster/points", "sensor_msgs/msg/PointCloud2", t, m.points(t, cloud, "os_sensor")))
    cam_pose = np.eye(4)
    cam_pose[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]
    cam_pose[:3, 3] = (0.1, 0.0, -0.3)
    tf = m.tf(t0, {evil: cam_pose}, "tf_static")
    tf.transforms[0].header.frame_id = "os_sensor"
    msgs.append(("/tf_static", "tf2_msgs/msg/TFMessage", t0, tf))
    msgs.sort(key=lambda r: r[2])
    bag = tmp_path / "bags" / ("rig.bag" if fmt == "ros1" else "rig")
    bag.parent.mkdir()
    _write_bag(bag, fmt, msgs)

    out = tmp_path / "work" / "out"
    ingest(bag, out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bags", "work"]
    assert sorted(p.name for p in (tmp_path / "work").iterdir()) == ["out"]
    assert verify(out) == []
    d = out / "session_000"
    meta = json.loads((d / "meta.json").read_text())
    # audio: the chunks in order, after 40 ms of leading zeros (session time 0 = the first frame)
    a, rate = sf.read(d / "audio.wav", dtype="int16", always_2d=True)
    pad = round(0.040 * fs)
    assert rate == fs and meta["audio"]["leading_pad_samples"] == pad
    assert not a[:pad].any() and np.array_equal(a[pad:], pcm)
    assert meta["duration_s"] == pytest.approx(len(a) / fs)
    assert 0 < meta["audio"]["stamp_minus_sample_clock_max_s"] <= 0.004
    # camera: bgr8 → RGB PNG, frames at 5 fps
    cam = read_csv(d / "camera.csv")
    assert list(cam["frame"]) == [0, 1, 2, 3] and np.allclose(cam["t_s"], [0, 0.2, 0.4, 0.6])
    for i, rel in enumerate(cam["file"]):
        with Image.open(d / rel) as im:
            assert np.array_equal(np.asarray(im), frames[i])
    assert meta["camera"]["fps"] == pytest.approx(5.0)
    assert meta["camera"]["frame_id"] == evil        # kept as text, never used as a path
    # no 'world' frame: the LIDAR frame is the world; the camera's pose comes through tf
    assert meta["source"]["world_frame"] == "os_sensor"
    assert np.allclose(meta["lidar"]["world_from_lidar"], np.eye(4))
    assert np.allclose(meta["camera"]["world_from_camera"], cam_pose)
    # LIDAR: organised 4 × 16, intensity from the reflectivity (0.37 → 37 / 100), beam table estimated
    got = load_scan(d / "lidar" / "000002.npz")  # every field kept: the points are the bag's own
    assert got.shape == (4, 16) and np.allclose(got["intensity"], 0.37)
    assert np.allclose(got["range"], 2.0) and np.allclose(got["t_offset"], scan["t_offset"], atol=1e-9)
    assert np.allclose(meta["lidar"]["beam_altitude_deg"], [10, 3, -3, -10], atol=1e-4)
    assert meta["lidar"]["rate_hz"] == pytest.approx(10.0)
    smp = read_csv(d / "samples.csv")
    assert len(smp["sample"]) == int(len(a) / fs / 0.4)


def test_a_real_recording_becomes_training_data(bags, tmp_path):
    """ingest → label --copy-to: the copy carries the teacher's boxes as the samples' labels."""
    ing, copy = tmp_path / "ingested", tmp_path / "teacher"
    ingest(bags["ros2"], ing)
    assert "x" not in read_csv(ing / "session_000" / "samples.csv")  # a bag carries no labels
    run_cli("label", str(ing), "--copy-to", str(copy))
    assert verify(copy) == []
    S = read_csv(copy / "session_000" / "samples.csv")
    T = read_csv(ing / "session_000" / "teacher.csv")
    kept = np.flatnonzero(S["kept"] > 0.5)
    assert len(kept) > 0
    for i in kept:  # a kept sample's box is its best teacher detection
        rows = np.flatnonzero((T["sample"] == S["sample"][i]) & (T["det"] >= 0))
        best = rows[np.argmax(T["score"][rows])]
        assert [S[c][i] for c in "xyz"] == pytest.approx([T[c][best] for c in "xyz"], abs=1e-5)


def test_a_transform_that_is_no_rotation_is_skipped_with_a_warning(caplog):
    """tf_edges keeps the good transforms of a /tf_static message, drops one whose quaternion is zero, and
    says so in the log (topic and frames named)."""
    from types import SimpleNamespace as NS

    from avsim.io.ros.messages import tf_edges

    def tfm(parent, child, q):
        return NS(header=NS(frame_id=parent), child_frame_id=child,
                  transform=NS(translation=NS(x=1.0, y=2.0, z=3.0), rotation=NS(x=q[0], y=q[1], z=q[2], w=q[3])))

    msg = NS(transforms=[tfm("base_link", "os_sensor", (0, 0, 0, 1)), tfm("base_link", "camera", (0, 0, 0, 0))])
    conn = NS(topic="/tf_static", msgtype="tf2_msgs/msg/TFMessage")
    reader = NS(messages=lambda connections: iter([(conn, 0, b"")]), deserialize=lambda raw, msgtype: msg)
    with caplog.at_level("WARNING", logger="avsim.io.ros.messages"):
        edges = tf_edges(reader, {"tf_static": [conn]})
    assert list(edges) == [("base_link", "os_sensor")]
    assert np.allclose(edges[("base_link", "os_sensor")], [[1, 0, 0, 1], [0, 1, 0, 2], [0, 0, 1, 3], [0, 0, 0, 1]])
    assert "/tf_static: transform base_link -> camera skipped (zero quaternion)" in caplog.text
