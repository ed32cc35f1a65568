"""The export / ingest / verify subcommands on the real command line."""

from __future__ import annotations

import numpy as np
from conftest import run_cli

import avsim


def test_rosbag_round_trip_through_the_cli(tiny_dataset, tmp_path):
    run_cli("export", "rosbag", str(tiny_dataset), str(tmp_path / "bags"), "--format", "ros2",
            "--images", "compressed")
    run_cli("ingest", str(tmp_path / "bags" / "session_000"), str(tmp_path / "real"))
    assert "intact" in run_cli("verify", str(tmp_path / "real")).stdout
    src, got = avsim.open(tiny_dataset)[0], avsim.open(tmp_path / "real")[0]
    a, _ = src.audio()
    b, _ = got.audio()
    assert np.array_equal(a, b[len(b) - len(a):])  # ingest may pad the start to the first stamp
    assert np.array_equal(src.image(0), got.image(0))


def test_other_exports_and_bad_input(tiny_dataset, tmp_path):
    for fmt in ("kitti", "openpcdet", "avpedaware"):
        run_cli("export", fmt, str(tiny_dataset), str(tmp_path / fmt))
        assert any((tmp_path / fmt).iterdir())
    bad = tmp_path / "foreign.bag"
    bad.write_bytes(b"#ROSBAG V2.0\n" + b"\0" * 64)
    proc = run_cli("ingest", str(bad), str(tmp_path / "x"), check=False)
    assert proc.returncode == 2 and "foreign.bag" in proc.stderr and not (tmp_path / "x").exists()
    proc = run_cli("verify", str(tmp_path / "nothing"), check=False)
    assert proc.returncode == 2 and "dataset.json" in proc.stderr
