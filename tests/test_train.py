"""The student: metrics against hand computations, model shapes, overfitting, offline weights, CLI."""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import urllib.error
from pathlib import Path

import numpy as np
import pytest

from avsim.config import ConfigError, DatasetError
from avsim.train.metrics import average_precision, detection_metrics, iou_3d, rate_above

torch = pytest.importorskip("torch")
# one thread: on a shared 2-core machine a second OpenMP thread mostly spin-waits (≈30× slower)
torch.set_num_threads(1)

TINY_GEN = ["--set", "camera.width_px=96", "--set", "camera.height_px=54", "--set", "camera.fps=10",
            "--set", "mics.fs_hz=16000", "--set", "lidar.enabled=false", "--set", "samples.sensors=samples"]
TINY_MODEL = ["--spec-size", "32", "--image-size", "64", "--seg-size", "32", "--backbone", "resnet18",
              "--backbone-weights", "none", "--kernels", "4", "--feature-dim", "64", "--threads", "1"]


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "avsim", *args], check=False, capture_output=True, text=True)


@pytest.fixture(scope="module")
def student_data(tmp_path_factory) -> Path:
    """One person walking 30 s: ~29 kept samples (24 train, 5 val), 96x54 camera, 16 kHz audio."""
    out = tmp_path_factory.mktemp("student") / "ds"
    proc = subprocess.run([sys.executable, "-m", "avsim", "generate", "--people", "1", "--minutes", "0.5",
                           "--seed", "5", "--out", str(out), "--quiet", *TINY_GEN],
                          check=False, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return out


# --- IoU ---------------------------------------------------------------------------------------

def test_iou_identical_is_one_and_disjoint_zero():
    a = [1.0, -0.5, 0.2, 0.8, 0.6, 1.7, 0.7]
    assert iou_3d(a, a) == pytest.approx(1.0, abs=1e-12)
    far = [4.0, -0.5, 0.2, 0.8, 0.6, 1.7, 0.7]
    assert iou_3d(a, far) == 0.0
    above = [1.0, -0.5, 2.0, 0.8, 0.6, 1.7, 0.7]  # same footprint, no vertical overlap
    assert iou_3d(a, above) == 0.0


def test_rotated_overlap_matches_hand_computation():
    # Two 2x2 squares about the same centre, one turned 45°: the overlap is a regular octagon of
    # inradius 1, area 8 tan(pi/8) = 8(sqrt2 - 1); with equal heights IoU = A / (8 - A) = sqrt2 / 2.
    a = [0, 0, 0, 2, 2, 1, 0]
    b = [0, 0, 0, 2, 2, 1, math.pi / 4]
    area = 8 * (math.sqrt(2) - 1)
    assert iou_3d(a, b) == pytest.approx(area / (8 - area), rel=1e-9)
    assert iou_3d(a, b) == pytest.approx(math.sqrt(2) / 2, rel=1e-9)
    # half the height overlapping: intersection A·0.5, union 2·(4·1) - A·0.5
    c = [0, 0, 0.5, 2, 2, 1, math.pi / 4]
    assert iou_3d(a, c) == pytest.approx(0.5 * area / (8 - 0.5 * area), rel=1e-9)
    # a box turned by 90° about a corner-offset centre: a 1x1 overlap of two 2x2 footprints
    d = [1, 1, 0, 2, 2, 1, math.pi / 2]
    assert iou_3d(a, d) == pytest.approx(1 / 7, rel=1e-9)


def test_iou_matches_monte_carlo_on_random_boxes():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-2, 2, size=(200_000, 3))

    def inside(box):
        x, y, z, l, w, h, yaw = box
        dx, dy = pts[:, 0] - x, pts[:, 1] - y
        u = dx * math.cos(yaw) + dy * math.sin(yaw)
        v = -dx * math.sin(yaw) + dy * math.cos(yaw)
        return (abs(u) <= l / 2) & (abs(v) <= w / 2) & (abs(pts[:, 2] - z) <= h / 2)

    for _ in range(4):
        a = np.concatenate([rng.uniform(-0.3, 0.3, 3), rng.uniform(0.6, 1.4, 3), rng.uniform(-3, 3, 1)])
        b = np.concatenate([a[:3] + rng.uniform(-0.4, 0.4, 3), rng.uniform(0.6, 1.4, 3), rng.uniform(-3, 3, 1)])
        ia, ib = inside(a), inside(b)
        mc = (ia & ib).sum() / (ia | ib).sum()
        assert iou_3d(a, b) == pytest.approx(mc, abs=0.01)


# --- AP ----------------------------------------------------------------------------------------

def test_ap_perfect_is_one_and_reversed_confidences_lower():
    scores = np.linspace(1, 0, 6)
    assert average_precision(scores, np.ones(6, bool)) == pytest.approx(1.0)
    tp = np.array([1, 1, 1, 0, 0, 0], bool)
    # hits first: recall 0.5 at precision 1 → AP 0.5; hits last: precision 1/4, 2/5, 1/2 → envelope
    # 0.5 over recall 0 … 0.5 → AP 0.25
    assert average_precision(scores, tp) == pytest.approx(0.5)
    assert average_precision(scores[::-1].copy(), tp) == pytest.approx(0.25)
    assert rate_above(np.array([0.1, 0.31, 0.5, 0.3]), 0.3) == pytest.approx(0.5)


def test_detection_metrics_centre_errors_and_ap():
    gt = np.array([[1.0, 2.0, 0, 0.7, 0.6, 1.7, 0.0]] * 4)
    pred = gt.copy()
    pred[:, 0] += [0.0, 0.1, 0.2, 2.0]
    pred[:, 1] -= [0.0, 0.3, 0.0, 0.0]
    m = detection_metrics(pred, gt, scores=np.array([0.9, 0.8, 0.7, 0.6]))
    assert m["Dx"] == pytest.approx(np.mean([0, 0.1, 0.2, 2.0]))
    assert m["Dy"] == pytest.approx(0.3 / 4)
    assert m["AP@0.20"] == pytest.approx(0.75)  # the far box is the only miss and ranks last
    assert 0 < m["AP@avg"] <= m["AP@0.20"]


# --- models --------------------------------------------------------------------------------------

def _tiny_cfg(name, **kw):
    from avsim.train.models import paper_defaults

    base = {"spec_size": (32, 24), "image_size": (64, 64), "seg_size": 32, "backbone": "resnet18",
                "backbone_weights": "none", "kernels": 4, "feature_dim": 32}
    if name != "spectrogramnet":  # the paper's 4 mics; left empty, training fills in the data's mics
        base["mics"] = (0, 1, 2, 3)
    base.update(kw)
    return paper_defaults(name, **base)


@pytest.mark.parametrize("name", ["avpedaware", "visualnet", "audionet", "spectrogramnet", "vssdl"])
def test_every_model_output_shapes(name):
    from avsim.train.models import build_model

    cfg = _tiny_cfg(name)
    model = build_model(cfg).eval()
    batch = {"spec": torch.randn(3, len(cfg.mics), 32, 24), "image": torch.randn(3, 3, 64, 64)}
    out = model(batch)
    assert out["box"].shape == (3, 7)
    assert out["score_logit"].shape == (3,)
    assert (out["d_logit"] is not None) == (name in ("avpedaware", "visualnet"))
    if out["d_logit"] is not None:
        assert out["d_logit"].shape == (3,)
    assert (out["seg"] is not None) == (name in ("avpedaware", "vssdl"))
    if out["seg"] is not None:
        assert out["seg"].shape == (3, 2, 32, 32)
    from avsim.train.models import paper_defaults

    assert paper_defaults(name).mics == ((0,) if name == "spectrogramnet" else ())  # () = the data's mics


def test_ablation_flags_and_seg_resolution():
    from avsim.train.models import build_model

    m = build_model(_tiny_cfg("avpedaware", attention=False, seg=False, seg_size=48, seg_upsample="bilinear"))
    out = m.eval()({"spec": torch.randn(2, 4, 32, 24), "feat": torch.randn(2, 512, 2, 2)})
    assert out["seg"] is None and out["box"].shape == (2, 7)
    m = build_model(_tiny_cfg("avpedaware", seg_size=48, seg_upsample="bilinear")).eval()
    assert m({"spec": torch.randn(2, 4, 32, 24), "feat": torch.randn(2, 512, 2, 2)})["seg"].shape == (2, 2, 48, 48)
    # attention: D̂ = 1 makes the fused feature the visual one, so the audio input stops mattering
    m = build_model(_tiny_cfg("avpedaware", dropout=0.0)).eval()
    with torch.no_grad():
        m.detect[-1].weight.zero_()
        m.detect[-1].bias.fill_(60.0)
        feat = torch.randn(2, 512, 2, 2)
        b1 = m({"spec": torch.randn(2, 4, 32, 24), "feat": feat})["box"]
        b2 = m({"spec": torch.randn(2, 4, 32, 24), "feat": feat})["box"]
    assert torch.allclose(b1, b2, atol=1e-5)


def test_frozen_backbone_has_no_trainable_parameters():
    from avsim.train.models import build_model, trainable_parameters

    frozen = build_model(_tiny_cfg("avpedaware"))
    tuned = build_model(_tiny_cfg("avpedaware", finetune_backbone=True))
    n_back = sum(p.numel() for p in tuned.visual.backbone.parameters())
    assert sum(p.numel() for p in trainable_parameters(tuned)) - \
        sum(p.numel() for p in trainable_parameters(frozen)) == n_back


def test_pretrained_weights_offline_give_a_clear_error(monkeypatch, tmp_path):
    from avsim.config import ConfigError
    from avsim.train.models import Backbone

    def offline(*a, **k):
        raise urllib.error.URLError("Temporary failure in name resolution")

    monkeypatch.setattr(torch.hub, "load_state_dict_from_url", offline)
    with pytest.raises(ConfigError) as err:
        Backbone("resnet50", "imagenet")
    msg = str(err.value)
    assert "offline" in msg and "--backbone-weights none" in msg and "--backbone resnet18" in msg
    assert "--weights PATH" in msg
    # a file given by path is read with weights_only
    import torchvision

    path = tmp_path / "r18.pt"
    net = torchvision.models.resnet18(weights=None)
    torch.save(net.state_dict(), path)
    b = Backbone("resnet18", str(path))
    assert torch.equal(b.body[0].weight, net.conv1.weight)
    with pytest.raises(ConfigError, match="not a file"):
        Backbone("resnet18", str(tmp_path / "missing.pt"))


# --- data and training ------------------------------------------------------------------------------

def test_dataset_items_and_darkening(student_data):
    from avsim.train.data import AVSamples, DataConfig

    cfg = DataConfig(spec_size=(32, 24), image_size=(64, 64), seg_size=32, dark_prob=1.0, dark_min=0.05)
    ds = AVSamples(student_data, "train", cfg, augment=True, seed=1)
    plain = AVSamples(ds.ds, "train", cfg)
    it, ref = ds[0], plain[0]
    assert it["spec"].shape == (4, 32, 24) and it["image"].shape == (3, 64, 64)
    assert it["box"].shape == (7,) and it["mask"].shape == (32, 32)
    f = ds.factor(0)
    assert 0.05 <= f < 1
    # darkening scales the [0, 1] image before ImageNet normalisation
    from avsim.train.data import IMAGENET_MEAN, IMAGENET_STD

    m, s = torch.tensor(IMAGENET_MEAN)[:, None, None], torch.tensor(IMAGENET_STD)[:, None, None]
    assert torch.allclose(it["image"] * s + m, (ref["image"] * s + m) * f, atol=1e-5)
    for i in range(len(ds)):
        item = plain[i]
        if not item["in_fov"]:
            assert item["mask"].sum() == 0
    assert any(plain[i]["mask"].sum() > 0 for i in range(len(ds)) if plain[i]["in_fov"])
    ds.set_epoch(1)
    assert ds.factor(0) != f  # a new draw each epoch
    # per-(mic, mel row) standardisation: every row of the standardised raw spectrograms has mean 0, std 1
    row = AVSamples(ds.ds, "train", DataConfig(spec_norm="row"), need_image=False, need_mask=False)
    row.cfg.spec_size = row.raw_spec(0).shape[1:]  # no resizing
    mean, std = row.spec_stats()
    assert np.asarray(mean).shape == (4, 64)
    raw = np.stack([row.raw_spec(i) for i in range(len(row))])
    z = (raw - np.asarray(mean)[None, :, :, None]) / np.asarray(std)[None, :, :, None]
    assert np.allclose(z.mean(axis=(0, 3)), 0, atol=1e-3) and np.allclose(z.std(axis=(0, 3)), 1, atol=1e-3)
    row.cfg.spec_mean_db, row.cfg.spec_std_db = mean, std
    assert torch.allclose(row[0]["spec"], torch.from_numpy(z[0]).float(), atol=1e-4)
    # the cache key of an image is its sha256: the manifest's checksum equals hashing the file
    from avsim.train.data import file_key

    si, rel = ds.image_key(0)
    sess = ds.ds.sessions[si]
    assert file_key(sess, rel, ds.files) == file_key(sess, rel, None)
    assert f"{sess.dir.name}/{rel}" in ds.files
    with pytest.raises(DatasetError, match="camera.csv: file: '../../outside.png' leaves"):
        file_key(sess, "../../outside.png", None)  # a crafted camera.csv: refused, nothing opened


def test_visible_d_target_is_zero_on_dark_images_and_the_in_view_label_elsewhere(student_data):
    """d_target "visible": D = in view and not dark (factor below dark_threshold); "in-view": D = in_fov
    whatever the darkening; the box and the darkening draws are the same under both."""
    from avsim.config import ConfigError
    from avsim.train.data import AVSamples, DataConfig

    base = dict(spec_size=(16, 16), image_size=(16, 16), seg_size=8, dark_prob=0.5, dark_min=0.02)
    geo = AVSamples(student_data, "train", DataConfig(**base), augment=True, seed=3, need_mask=False)
    vis = AVSamples(geo.ds, "train", DataConfig(**base, d_target="visible"), augment=True, seed=3, need_mask=False)
    seen = {"dark in view": 0, "lit in view": 0}
    for i in range(len(geo)):
        a, b = geo[i], vis[i]
        assert vis.factor(i) == geo.factor(i) and torch.equal(a["box"], b["box"])
        assert float(a["d"]) == float(a["in_fov"])
        dark = geo.factor(i) < 0.25
        assert bool(b["dark"]) == dark
        assert float(b["d"]) == float(bool(a["in_fov"]) and not dark)
        if a["in_fov"]:
            seen["dark in view" if dark else "lit in view"] += 1
    assert min(seen.values()) > 0, seen  # both cases were checked
    with pytest.raises(ConfigError, match="d_target"):
        AVSamples(geo.ds, "train", DataConfig(**base, d_target="yolo"))


def test_gcc_phat_frames_peak_at_the_delay():
    from avsim.train.data import gcc_phat_frames, max_lag_samples

    rng = np.random.default_rng(3)
    s = rng.standard_normal(6400 + 40)
    delays = [0, 5, -3, 0]  # mic i hears s delayed by delays[i] samples
    x = np.stack([s[20 - d: 20 - d + 6400] for d in delays])
    g = gcc_phat_frames(x, 16000, max_lag=20, rows=41)  # 41 rows = lags -20 … 20, no pooling
    assert g.shape == (6, 41, 1 + 6400 // 1024)
    lag = g.mean(-1).argmax(1) - 20
    # pair (i, j): peak at delays[i] - delays[j]; pairs in combinations order
    assert lag.tolist() == [-5, 3, 0, 8, 5, -3]
    pooled = gcc_phat_frames(x, 16000, max_lag=20, rows=11)  # bins of ~3.7 lags keep the peak's bin
    edges = np.linspace(-20, 21, 12)
    for p, want in enumerate([-5, 3, 0, 8, 5, -3]):
        b = int(pooled[p].mean(-1).argmax())
        assert edges[b] - 1 <= want <= edges[b + 1]
    # the lag limit: the largest mic distance / c in samples (+1)
    meta = {"mics": {"positions_m": [[0, 0, 0], [0.343, 0, 0]], "fs_hz": 1000}, "speed_of_sound_mps": 343.0}
    assert max_lag_samples(meta, (0, 1)) == 2


def test_tiny_model_overfits_eight_samples(student_data):
    from avsim.train.data import AVSamples, DataConfig
    from avsim.train.models import build_model

    torch.manual_seed(0)
    cfg = _tiny_cfg("avpedaware", dropout=0.0, seg_size=32, seg_channels=(8, 16, 16))
    dcfg = DataConfig(spec_size=(32, 24), image_size=(64, 64), seg_size=32)
    ds = AVSamples(student_data, "train", dcfg, max_samples=8)
    m, s = ds.spec_stats()
    ds.cfg.spec_mean_db, ds.cfg.spec_std_db = m, s
    batch = {k: torch.stack([ds[i][k] for i in range(8)]) for k in ("spec", "image", "box", "d", "mask")}
    model = build_model(cfg)
    with torch.no_grad():
        batch["feat"] = model.visual.backbone.eval()(batch.pop("image"))
    before, after = _overfit(model, batch, 2e-3, 200)
    assert after <= 0.1 * before, (before, after)


def _overfit(model, batch, lr: float, steps: int) -> tuple[float, float]:
    """(paper loss before, after) ``steps`` Adam steps on one batch, both in eval mode."""
    from avsim.train.losses import student_loss

    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=lr)

    def paper_loss():
        model.eval()
        with torch.no_grad():
            return float(student_loss(model(batch), batch)["paper"])

    before = paper_loss()
    for _ in range(steps):
        model.train()
        loss = student_loss(model(batch), batch)
        opt.zero_grad()
        loss["total"].backward()
        opt.step()
    return before, paper_loss()


def test_small_cnn_trains_from_scratch_and_its_loss_falls(student_data):
    """The cpu setting's path: a from-scratch small CNN, trained end to end on images (no cache), overfits
    eight samples, and its backbone's weights move."""
    from avsim.train.data import AVSamples, DataConfig
    from avsim.train.models import build_model

    torch.manual_seed(0)
    cfg = _tiny_cfg("visualnet", backbone="smallcnn", finetune_backbone=True, image_size=(64, 96), dropout=0.0)
    ds = AVSamples(student_data, "train", DataConfig(spec_size=(32, 24), image_size=(64, 96), seg_size=32),
                   max_samples=8, need_mask=False)
    m, s = ds.spec_stats()
    ds.cfg.spec_mean_db, ds.cfg.spec_std_db = m, s
    batch = {k: torch.stack([ds[i][k] for i in range(8)]) for k in ("spec", "image", "box", "d")}
    model = build_model(cfg)
    assert all(p.requires_grad for p in model.visual.backbone.parameters())
    w0 = model.visual.backbone.body[0].weight.detach().clone()
    before, after = _overfit(model, batch, 1e-3, 150)
    assert after <= 0.2 * before, (before, after)
    assert not torch.allclose(model.visual.backbone.body[0].weight, w0)


def test_first_sessions_only(student_data):
    from avsim.config import ConfigError
    from avsim.train.data import AVSamples, DataConfig

    every = AVSamples(student_data, None, DataConfig(), need_image=False, need_mask=False)
    first = AVSamples(student_data, None, DataConfig(), need_image=False, need_mask=False, sessions=1)
    assert first.rows == [r for r in every.rows if r[0] == 0] and first.rows
    with pytest.raises(ConfigError, match="sessions: 2 is outside 1"):
        AVSamples(student_data, None, DataConfig(), need_image=False, need_mask=False, sessions=2)


def test_lr_schedule_warms_up_and_decays():
    from avsim.config import ConfigError
    from avsim.train.loop import lr_factor

    assert lr_factor("constant", 7, 10) == 1.0
    assert lr_factor("cosine", 0, 100, 10) == pytest.approx(0.1)
    assert lr_factor("cosine", 5, 100, 10) == pytest.approx(0.55)
    assert lr_factor("cosine", 10, 100, 10) == pytest.approx(1.0)
    assert lr_factor("cosine", 55, 100, 10) == pytest.approx(0.01 + 0.99 * 0.5)
    assert lr_factor("cosine", 100, 100, 10) == pytest.approx(0.01)
    steps = [lr_factor("cosine", k, 100, 10) for k in range(10, 101)]
    assert all(b <= a for a, b in zip(steps, steps[1:]))
    with pytest.raises(ConfigError, match="schedule"):
        lr_factor("linear", 0, 10)


def test_cli_cpu_settings_and_flags_over_them(student_data, tmp_path):
    """--settings gives the defaults, flags given override them; the label box is stored and used."""
    from avsim.train.cli import add_train_arguments, config_from_args

    ap = argparse.ArgumentParser()
    add_train_arguments(ap)
    tc = config_from_args(ap.parse_args(["--data", str(student_data), "--settings", "cpu"]))
    assert tc.model.backbone == "smallcnn" and tc.model.finetune_backbone and tc.schedule == "cosine"
    assert tc.model.image_size == (96, 160) and tc.epochs == 16 and tc.batch_size == 16
    assert tc.data_cfg.label == "pedestrian"
    assert (tc.box_loss, tc.lr, tc.visual_lr) == ("corners", 1e-3, 1e-4)
    old = config_from_args(ap.parse_args(["--data", str(student_data), "--settings", "cpu-mse"]))
    assert (old.box_loss, old.lr, old.visual_lr) == ("mse", 1e-3, None) and old.model == tc.model
    assert tc.data_cfg.d_target == "in-view"
    vis = config_from_args(ap.parse_args(["--data", str(student_data), "--settings", "cpu-dvisible"]))
    assert vis.data_cfg.d_target == "visible" and (vis.model, vis.box_loss) == (tc.model, tc.box_loss)
    assert config_from_args(ap.parse_args(["--data", str(student_data), "--settings", "cpu-dvisible",
                                           "--d-target", "in-view"])).data_cfg.d_target == "in-view"
    tc = config_from_args(ap.parse_args(["--data", str(student_data), "--settings", "cpu", "--epochs", "3",
                                         "--freeze-backbone", "--label", "tight", "--image-size", "64"]))
    assert tc.epochs == 3 and not tc.model.finetune_backbone and tc.data_cfg.label == "tight"
    assert tc.model.image_size == (64, 64)
    tc = config_from_args(ap.parse_args(["--data", str(student_data)]))  # the paper's, as before
    assert tc.model.backbone == "resnet50" and tc.epochs == 50 and tc.lr == 1e-4 and tc.schedule == "constant"
    p = _cli("train", "--data", str(student_data), "--settings", "gpu")
    assert p.returncode == 2 and "--settings" in p.stderr
    p = _cli("train", "--data", str(student_data), "--backbone", "smallcnn", "--backbone-weights", "imagenet",
             "--epochs", "1", "--out", str(tmp_path / "x"), "--quiet")
    assert p.returncode == 2 and "smallcnn has no ImageNet weights" in p.stderr
    # tiny: trains end to end from the command line, and eval scores either box
    run = tmp_path / "tiny"
    p = _cli("train", "--data", str(student_data), "--settings", "tiny", "--model", "avpedaware", "--out", str(run),
             "--quiet", "--threads", "1")
    assert p.returncode == 0, p.stderr
    ck = torch.load(run / "last.pt", weights_only=True)
    assert ck["data_config"]["label"] == "pedestrian" and ck["model_config"]["backbone"] == "smallcnn"
    from avsim.train.evaluate import evaluate

    ped = evaluate(run / "last.pt", student_data, split="val")
    tight = evaluate(run / "last.pt", student_data, split="val", label="tight")
    assert ped["label"] == "pedestrian" and tight["label"] == "tight"
    assert ped["conditions"]["light"]["Dx"] != tight["conditions"]["light"]["Dx"]


def test_scaled_box_loss_standardises_each_value_and_wraps_the_yaw():
    """box_loss "scaled": the mean of ((pred - gt) / scale)² over the 7 values, the yaw's error taken the
    short way round (a 2π - 0.1 rad difference counts as 0.1 rad)."""
    from avsim.train.losses import student_loss

    scale = torch.tensor([0.5, 0.5, 0.1, 0.1, 0.05, 0.1, 1.5])
    gt = torch.tensor([[1.0, -0.5, -0.5, 0.6, 0.6, 1.7, 3.1]])
    pred = gt + torch.tensor([[0.25, 0.0, 0.0, 0.0, 0.05, 0.0, 0.0]])
    pred[0, 6] = 3.1 - (2 * math.pi - 0.1)  # 0.1 rad from the truth, across ±π
    out = {"box": pred, "d_logit": None, "score_logit": torch.zeros(1)}
    got = float(student_loss(out, {"box": gt}, box_loss="scaled", box_scale=scale)["box"])
    want = ((0.25 / 0.5) ** 2 + (0.05 / 0.05) ** 2 + (0.1 / 1.5) ** 2) / 7
    assert got == pytest.approx(want, rel=1e-5)
    assert float(student_loss(out, {"box": gt})["box"]) > 5  # the paper's MSE: the raw 6.2 rad yaw error
    with pytest.raises(ValueError, match="box_scale"):
        student_loss(out, {"box": gt}, box_loss="scaled")


def test_corner_loss_is_the_corners_mean_squared_distance_in_metres():
    """box_loss "corners", against the geometry of a box: a centre moved by d costs |d|²; a height off by
    δ moves the top and bottom faces by δ/2 (δ²/4); a yaw off by Δ moves every corner along a chord of
    2·r·sin(Δ/2), r = ½√(l² + w²), so (l² + w²)·sin²(Δ/2) — or its reverse's cos²(Δ/2), whichever is
    smaller (a box turned by π has the same corners); errors in several groups add (disentangled), so a
    smaller box does not lower the loss of a wrong yaw; and the torch corners are the geometry's."""
    from avsim.geometry import box_corners as corners_np
    from avsim.train.losses import box_corners, student_loss

    gt = torch.tensor([[1.0, -0.5, -0.5, 0.6, 0.4, 1.7, 3.0]], dtype=torch.float64)

    def loss(delta):
        out = {"box": gt + torch.tensor([delta], dtype=torch.float64), "d_logit": None,
               "score_logit": torch.zeros(1, dtype=torch.float64)}
        return float(student_loss(out, {"box": gt}, box_loss="corners")["box"])

    assert loss([0.3, -0.4, 0.0, 0, 0, 0, 0]) == pytest.approx(0.25, rel=1e-9)
    assert loss([0, 0, 0, 0, 0, 0.2, 0]) == pytest.approx(0.01, rel=1e-9)
    for dyaw in (0.3, 1.2, 2.0, math.pi, -2.9):
        want = (0.6 ** 2 + 0.4 ** 2) * min(math.sin(dyaw / 2) ** 2, math.cos(dyaw / 2) ** 2)
        assert loss([0, 0, 0, 0, 0, 0, dyaw]) == pytest.approx(want, abs=1e-12)
    both = loss([0.3, -0.4, 0.0, 0, 0, 0.2, 1.2])
    assert both == pytest.approx(0.25 + 0.01 + 0.52 * math.sin(0.6) ** 2, rel=1e-9)
    assert loss([0, 0, 0, -0.3, -0.2, 0, 1.2]) > loss([0, 0, 0, 0, 0, 0, 1.2])  # shrinking does not pay
    boxes = torch.tensor(np.random.default_rng(3).uniform(-2, 2, (5, 7)))
    assert np.allclose(box_corners(boxes).numpy(), corners_np(boxes.numpy()), atol=1e-12)


def test_scaled_box_regression_starts_at_the_targets_mean_and_is_kept_in_the_checkpoint(student_data, tmp_path):
    """The spread and mean come from the training targets (the yaw's circular); the box head predicts
    standardised values, so a head that outputs zeros predicts the mean box; training with --box-loss scaled
    stores both in the checkpoint's model config, and the rebuilt model predicts what the trained one did."""
    from avsim.train.data import AVSamples, DataConfig
    from avsim.train.loop import load_checkpoint, model_from_checkpoint
    from avsim.train.models import build_model

    ds = AVSamples(student_data, "train", DataConfig(spec_size=(32, 24), image_size=(64, 64), seg_size=32),
                   need_image=False, need_mask=False)
    mean, spread = ds.box_stats()
    boxes = np.array([ds[i]["box"].numpy() for i in range(len(ds))], float)
    assert np.allclose(mean[:6], boxes[:, :6].mean(0), atol=1e-5)
    assert np.allclose(spread[:6], np.maximum(boxes[:, :6].std(0), 1e-3), atol=1e-5)
    yaw = boxes[:, 6]
    assert np.cos(mean[6] - yaw).mean() == pytest.approx(np.hypot(np.cos(yaw).mean(), np.sin(yaw).mean()),
                                                         abs=1e-6)  # the direction of the mean unit vector
    model = build_model(_tiny_cfg("audionet", box_mean=tuple(mean), box_scale=tuple(spread)))
    torch.nn.init.zeros_(model.box[-1].weight)
    torch.nn.init.zeros_(model.box[-1].bias)
    model.eval()
    batch = {k: torch.stack([ds[i][k] for i in range(4)]) for k in ("spec", "box")}
    assert torch.allclose(model(batch)["box"], torch.tensor(mean, dtype=torch.float32).expand(4, 7), atol=1e-6)
    with pytest.raises(ConfigError, match="box_scale"):
        _tiny_cfg("audionet", box_mean=tuple(mean), box_scale=(0.0,) * 7)

    run = tmp_path / "scaled"
    p = _cli("train", "--data", str(student_data), "--settings", "tiny", "--model", "audionet", "--box-loss",
             "scaled", "--out", str(run), "--quiet", "--threads", "1", "--epochs", "2")
    assert p.returncode == 0, p.stderr
    ck = load_checkpoint(run / "last.pt")
    assert ck["train_config"]["box_loss"] == "scaled"
    assert np.allclose(ck["model_config"]["box_mean"], mean, atol=1e-5)
    rebuilt, mcfg, dcfg = model_from_checkpoint(ck)
    assert mcfg.box_scale == tuple(ck["model_config"]["box_scale"])
    ds.cfg = dcfg
    batch = {k: torch.stack([ds[i][k] for i in range(4)]) for k in ("spec", "box")}
    with torch.no_grad():
        a = rebuilt.eval()(batch)["box"]
        rebuilt.box_scale = None  # without its scale the same weights predict other boxes
        b = rebuilt(batch)["box"]
    assert not torch.allclose(a, b)
    assert (a[:, 5] > 1.0).all()  # heights near the targets' 1.7 m from the first steps, not near 0


def test_resumed_training_equals_an_uninterrupted_run(student_data, tmp_path):
    """Stopped after epoch 1 and resumed: the same loss curve, the same weights and the same moving average
    of them, bit for bit (the shuffle generator, the dropout RNG and the average are in the checkpoint)."""
    common = ["--data", str(student_data), "--settings", "tiny", "--model", "avpedaware", "--quiet",
              "--threads", "1", "--ema", "0.9", "--epochs", "3"]
    assert _cli("train", *common, "--out", str(tmp_path / "whole")).returncode == 0
    p = _cli("train", *common[:-1], "1", "--out", str(tmp_path / "part"))
    assert p.returncode == 0, p.stderr
    p = _cli("train", *common, "--out", str(tmp_path / "part"), "--resume")
    assert p.returncode == 0, p.stderr
    whole = torch.load(tmp_path / "whole" / "last.pt", weights_only=True)
    part = torch.load(tmp_path / "part" / "last.pt", weights_only=True)
    drop = ("samples_per_s",)
    assert [{k: v for k, v in h.items() if k not in drop} for h in part["history"]] == \
        [{k: v for k, v in h.items() if k not in drop} for h in whole["history"]]
    assert whole["state_dict"].keys() == part["state_dict"].keys()
    for k, v in whole["state_dict"].items():
        assert torch.equal(v, part["state_dict"][k]), k
    assert whole["ema_state_dict"].keys() == part["ema_state_dict"].keys()
    for k, v in whole["ema_state_dict"].items():
        assert torch.equal(v, part["ema_state_dict"][k]), k
    assert int(whole["ema_state_dict"]["n_averaged"]) >= 3  # one update per optimiser step


def test_visual_lr_puts_the_visual_branch_and_the_detector_in_their_own_group(student_data, tmp_path):
    """--visual-lr: the backbone, the visual branch and the D̂ head (and nothing else) learn at their own peak
    rate; the schedule scales both groups alike (a constant schedule ends each at its peak); a model without a
    visual branch has one group; resuming with the other grouping is refused by name, leaving the run as it was."""
    from avsim.train.loop import parameter_groups
    from avsim.train.models import build_model, trainable_parameters

    model = build_model(_tiny_cfg("avpedaware", finetune_backbone=True))
    rest, visual = parameter_groups(model, 1e-3, 1e-4)
    assert (rest["peak_lr"], visual["peak_lr"]) == (1e-3, 1e-4)

    def ids(params) -> set[int]:
        return {id(q) for q in params}

    want = ids([*model.visual.parameters(), *model.detect.parameters()])
    assert ids(visual["params"]) == want and not ids(rest["params"]) & want
    assert ids(rest["params"]) | want == ids(trainable_parameters(model))
    assert ids(model.visual.backbone.parameters()) <= ids(visual["params"])
    assert not ids(model.audio.parameters()) & ids(visual["params"])
    assert len(parameter_groups(build_model(_tiny_cfg("audionet")), 1e-3, 1e-4)) == 1

    common = ["--data", str(student_data), "--settings", "tiny", "--model", "avpedaware", "--quiet", "--threads", "1",
              "--schedule", "constant", "--lr", "2e-3"]
    p = _cli("train", *common, "--visual-lr", "5e-5", "--epochs", "1", "--out", str(tmp_path / "v"))
    assert p.returncode == 0, p.stderr
    ck = torch.load(tmp_path / "v" / "last.pt", weights_only=True)
    assert [g["lr"] for g in ck["optimizer"]["param_groups"]] == [2e-3, 5e-5]
    assert ck["train_config"]["visual_lr"] == 5e-5
    p = _cli("train", *common, "--epochs", "2", "--resume", "--out", str(tmp_path / "v"))
    assert p.returncode == 2 and "--visual-lr" in p.stderr
    assert torch.load(tmp_path / "v" / "last.pt", weights_only=True)["epoch"] == 1
    p = _cli("train", *common, "--visual-lr", "0", "--out", str(tmp_path / "bad"))
    assert p.returncode == 2 and "--visual-lr" in p.stderr and not (tmp_path / "bad").exists()


def test_moving_average_of_the_weights_follows_its_recursion():
    """avg_1 = w_1, avg_k = d avg_(k-1) + (1 - d) w_k, for parameters and batch-norm statistics alike."""
    from avsim.train.loop import moving_average

    net = torch.nn.Sequential(torch.nn.Linear(3, 2), torch.nn.BatchNorm1d(2))
    d = 0.75
    avg = moving_average(net, d)
    seen = []
    for k in range(4):
        with torch.no_grad():
            for t in [*net.parameters(), net[1].running_mean]:
                t.copy_(torch.full_like(t, float(k + 1) ** 2))
        avg.update_parameters(net)
        seen.append(float(k + 1) ** 2)
    expect = seen[0]
    for w in seen[1:]:
        expect = d * expect + (1 - d) * w
    for t in [*avg.module.parameters(), avg.module[1].running_mean]:
        assert torch.allclose(t, torch.full_like(t, expect)), (t, expect)
    with pytest.raises(ConfigError, match="--ema"):
        moving_average(net, 1.0)


def test_checkpoint_weights_live_average_and_auto(student_data, tmp_path):
    """A run with --ema keeps both: auto and ema give the average, live the trained weights; --weights ema
    on a run without an average is refused by name."""
    from avsim.train.loop import checkpoint_weights, load_checkpoint

    common = ["--data", str(student_data), "--settings", "tiny", "--model", "audionet", "--quiet", "--threads", "1",
              "--epochs", "3", "--batch-size", "8"]
    assert _cli("train", *common, "--ema", "0.5", "--out", str(tmp_path / "ema")).returncode == 0
    ck = load_checkpoint(tmp_path / "ema" / "last.pt")
    live, avg = checkpoint_weights(ck, "live"), checkpoint_weights(ck, "ema")
    assert live.keys() == avg.keys() and checkpoint_weights(ck) is not live
    assert any(not torch.equal(live[k], avg[k]) for k in live if live[k].is_floating_point())
    evals = {w: json.loads(_cli("eval", "--checkpoint", str(tmp_path / "ema" / "last.pt"), "--data",
                                str(student_data), "--json", "--weights", w, "--threads", "1").stdout)
             for w in ("live", "ema", "auto")}
    assert evals["auto"]["weights"] == evals["ema"]["weights"] == "ema" and evals["live"]["weights"] == "live"
    assert evals["auto"]["conditions"] == evals["ema"]["conditions"] != evals["live"]["conditions"]
    assert _cli("train", *common, "--out", str(tmp_path / "plain")).returncode == 0
    p = _cli("eval", "--checkpoint", str(tmp_path / "plain" / "last.pt"), "--data", str(student_data),
             "--weights", "ema")
    assert p.returncode == 2 and "no moving average" in p.stderr
    p = _cli("train", *common, "--ema", "1.5", "--out", str(tmp_path / "bad"))
    assert p.returncode == 2 and "--ema" in p.stderr and not (tmp_path / "bad").exists()


def test_cli_train_resume_eval_smoke(student_data, tmp_path):
    run = tmp_path / "run"
    cache = tmp_path / "cache"
    common = ["--data", str(student_data), "--out", str(run), "--cache-dir", str(cache), "--quiet",
              "--batch-size", "8", *TINY_MODEL]
    p = _cli("train", "--model", "avpedaware", "--epochs", "1", *common)
    assert p.returncode == 0, p.stderr
    hist = [json.loads(line) for line in p.stdout.splitlines() if line.startswith("{")]
    assert hist[0]["epoch"] == 1 and hist[0]["samples_per_s"] > 0
    assert any(cache.rglob("*.npy"))  # the frozen backbone's features were cached
    p = _cli("train", "--model", "avpedaware", "--epochs", "2", "--resume", *common)
    assert p.returncode == 0, p.stderr
    ck = torch.load(run / "last.pt", weights_only=True)
    assert ck["epoch"] == 2 and ck["model_config"]["name"] == "avpedaware"
    assert ck["model_config"]["seg_size"] == 32 and ck["data_config"]["spec_mean_db"] is not None
    p = _cli("eval", "--checkpoint", str(run / "last.pt"), "--data", str(student_data), "--json",
             "--cache-dir", str(cache), "--threads", "1")
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout)
    light = res["conditions"]["light"]
    assert light["n"] == res["conditions"]["light in view"]["n"] + res["conditions"]["light out of view"]["n"]
    for key in ("AP@0.3", "AP@avg", "rate@0.3", "Dx", "Dy"):
        assert key in light
    assert "synthetic" in res["dark_source"]
    p = _cli("eval", "--checkpoint", str(run / "last.pt"), "--data", str(student_data),
             "--cache-dir", str(cache), "--threads", "1")
    assert "AP@0.3" in p.stdout and "rate" in p.stdout
    # several suites: one table each, JSON keyed by suite (NAME=DIR, else the dataset's scene)
    p = _cli("eval", "--checkpoint", str(run / "last.pt"), "--data", f"mine={student_data}", "--data",
             str(student_data), "--json", "--cache-dir", str(cache), "--threads", "1", "--max-samples", "4")
    assert p.returncode == 0, p.stderr
    multi = json.loads(p.stdout)
    assert set(multi) == {"mine", "pedaware-lab"}
    assert multi["mine"]["conditions"]["light"]["n"] == multi["pedaware-lab"]["conditions"]["light"]["n"] == 4
    p = _cli("eval", "--checkpoint", str(run / "last.pt"), "--data", f"a={student_data}", "--data",
             f"a={student_data}")
    assert p.returncode == 2 and "used twice" in p.stderr
    # fine-tuning from the checkpoint: an audio-only baseline takes the audio weights it shares
    p = _cli("train", "--model", "audionet", "--epochs", "1", "--init", str(run / "last.pt"),
             "--data", str(student_data), "--out", str(tmp_path / "ft"), "--quiet", *TINY_MODEL)
    assert p.returncode == 0, p.stderr
    assert "--init:" in p.stdout


def test_cli_bad_input_exits_2(student_data, tmp_path):
    p = _cli("train", "--data", str(tmp_path / "nope"), "--epochs", "1")
    assert p.returncode == 2 and "--data" in p.stderr
    p = _cli("eval", "--checkpoint", str(tmp_path / "none.pt"), "--data", str(student_data))
    assert p.returncode == 2 and "checkpoint" in p.stderr


def test_add_parsers_registers_train_and_eval(tmp_path):
    from avsim.train.cli import add_parsers, config_from_args

    parser = argparse.ArgumentParser()
    add_parsers(parser.add_subparsers(dest="command"))
    a = parser.parse_args(["train", "--data", str(tmp_path), "--no-seg", "--no-attention", "--seg-size", "64"])
    assert a.no_seg and a.no_attention and a.seg_size == 64 and callable(a.func)
    tc = config_from_args(a)  # the paper's settings by default
    assert tc.epochs == 50 and tc.batch_size == 16 and tc.lr == 1e-4 and tc.lambda_det == tc.lambda_seg == 0.3
    assert not tc.model.seg and not tc.model.attention and tc.model.seg_size == 64
    e = parser.parse_args(["eval", "--checkpoint", "c.pt", "--data", "x", "--json"])
    assert e.json == "-" and callable(e.func)


def test_random_backbone_depends_on_its_seed_only_and_keys_the_cache():
    from avsim.train.models import Backbone, build_model

    a = Backbone("resnet18", "none", seed=0)
    torch.manual_seed(123)  # the global RNG does not matter
    assert Backbone("resnet18", "none", seed=0).fingerprint() == a.fingerprint()
    assert Backbone("resnet18", "none", seed=1).fingerprint() != a.fingerprint()
    # different models with the same backbone settings share the backbone (and so the cache)
    v = build_model(_tiny_cfg("visualnet")).visual.backbone
    f = build_model(_tiny_cfg("avpedaware")).visual.backbone
    assert v.fingerprint() == f.fingerprint() == a.fingerprint()


def test_paper_tables_script_runs_at_tiny_settings(student_data, tmp_path):
    from avsim.train.experiments.paper_tables import main

    out = tmp_path / "tables"
    args = ["--data", str(student_data), "--out", str(out), "--settings", "tiny", "--threads", "1", "--quiet",
            "--seeds", "0,1", "--bootstrap", "50", "--heldout-darker", str(student_data),
            "--only", "visualnet,audionet,avpedaware"]
    assert main([*args, "--jobs", "2"]) == 0  # two processes side by side, then the report
    timing = json.loads((out / "timing.json").read_text())
    assert timing["jobs"] == 2 and timing["exit_codes"] == [0, 0] and timing["wall_s"] > 0
    text = (out / "report.md").read_text()
    assert "## held-out, darker dark" in text and "## same walkers" in text
    assert "Table I" in text and "Table II" in text and "Table III" in text
    assert "| AV-PedAware (+GCC) |" in text and "42.7" in text  # ours beside the paper's
    fusion = next(line for line in text.splitlines() if line.startswith("- Fusion beats"))
    assert any(f"**{v}**" in fusion for v in ("holds", "not shown", "contradicted")), fusion
    assert "[" in fusion  # the difference's interval is printed
    res = json.loads((out / "results.json").read_text())
    assert set(res["runs"]) == {"visualnet", "audionet", "avpedaware"}
    assert all(len(v) == 2 for v in res["runs"].values())  # two seeds each
    row = res["rows"]["same walkers"]["pedestrian"]["avpedaware"]["light"]["AP@avg"]
    assert len(row["seeds"]) == 2 and row["lo"] <= row["hi"]
    assert "tight" in res["rows"]["same walkers"]
    assert res["heldout_darker"] == str(student_data) and "held-out, darker dark" in res["findings"]
    # resumable: a second call trains nothing again
    stamp = (out / "runs" / "avpedaware" / "seed1" / "job.json").stat().st_mtime_ns
    assert main(args) == 0
    assert (out / "runs" / "avpedaware" / "seed1" / "job.json").stat().st_mtime_ns == stamp
    assert main([*args[:-2], "--part", "2/2"]) == 2  # K must be < N


def test_optional_table_rows_only_when_asked_and_the_order_of_the_others_kept():
    from avsim.train.experiments.paper_tables import DARKER_AUG_MIN, runs

    base = [r[0] for r in runs()]
    assert "avpedaware-darkaug" not in base and "avpedaware-tight" not in base
    more = runs(tight=True, darker_aug=True)
    assert [r[0] for r in more if r[0] in base] == base
    dark = dict((r[0], r) for r in more)["avpedaware-darkaug"]
    assert dark[1] == "avpedaware" and dark[3] == {"dark_min": DARKER_AUG_MIN} and dark[2] == {"gcc": True}


def test_gpu_script_checks_on_a_cpu_with_tiny_settings(tmp_path):
    script = Path(__file__).resolve().parents[1] / "train" / "experiments" / "gpu_paper_tables.sh"
    p = subprocess.run(["bash", str(script), str(tmp_path / "g"), "tiny", "--only", "audionet,visualnet"],
                       capture_output=True, text=True, env={**os.environ, "PYTHON": sys.executable}, check=False)
    assert p.returncode == 0, p.stderr[-2000:]
    res = json.loads((tmp_path / "g" / "results.json").read_text())
    assert set(res["runs"]) == {"audionet", "visualnet"} and res["heldout"]
    assert "held-out" in res["rows"] and "same walkers" in res["rows"]

def test_process_memos_are_bounded_in_bytes():
    """Past its byte budget a memo still returns every value but keeps no more (the spectrogram memo
    could grow to ~4 GB when it was bounded by a count)."""
    from avsim.train.data import _Memo

    memo = _Memo(10_000)
    calls = []

    def make(i):
        calls.append(i)
        return np.full(1000, i, np.float32)  # 4 kB

    got = [memo.get((i,), lambda i=i: make(i)) for i in range(5)]
    assert [int(g[0]) for g in got] == list(range(5)) and memo.bytes == 8000 and len(memo.items) == 2
    memo.get((0,), lambda: make(0))
    memo.get((4,), lambda: make(4))
    assert calls == [0, 1, 2, 3, 4, 4]  # 0 was kept, 4 (over budget) is made again
