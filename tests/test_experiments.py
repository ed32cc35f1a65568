"""The experiment scripts of train/experiments (value of simulation, stress suites): argument checks, the
teacher-labelled copy and the report writers — seconds, no training."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

pytest.importorskip("torch")

from avsim import dataset, teacher
from avsim.config import ConfigError
from avsim.io.files import read_csv
from avsim.samples import BOX_COLUMNS
from avsim.train.experiments import stress_suites, value_of_sim, value_of_sim_report
from conftest import run_cli


def test_sessions_and_seeds_parse_or_name_the_flag():
    assert value_of_sim.parse_sessions("4x2", "--sim") == (4, 2.0)
    assert value_of_sim.parse_sessions("2X0.5", "--sim") == (2, 0.5)
    for bad in ("4", "0x2", "4x0", "ax2", "4x-1"):
        with pytest.raises(ConfigError, match="--target-train"):
            value_of_sim.parse_sessions(bad, "--target-train")
    assert value_of_sim.parse_seeds("0,1, 2") == [0, 1, 2]
    with pytest.raises(ConfigError, match="--seeds"):
        value_of_sim.parse_seeds("0,x")


def test_suites_always_start_with_the_baseline_once():
    assert stress_suites.parse_suites("stress-dark,pedaware-lab,stress-dark") == ["pedaware-lab", "stress-dark"]
    with pytest.raises(ConfigError, match="--suites"):
        stress_suites.parse_suites(" , ")
    assert stress_suites.parse_concurrent(["stress-occluded=2"]) == {"stress-crowd": 3, "stress-occluded": 2}
    for bad in ("stress-crowd", "=2", "stress-crowd=0", "stress-crowd=x"):
        with pytest.raises(ConfigError, match="--concurrent"):
            stress_suites.parse_concurrent([bad])


def test_a_missing_suite_is_an_error_before_anything_runs(tmp_path, capsys):
    ck = tmp_path / "last.pt"
    ck.write_bytes(b"")
    out = tmp_path / "out"
    rc = stress_suites.main(["--checkpoint", str(ck), "--out", str(out), "--suites", "stress-dark,stress-nope"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "stress-nope" in err and "unknown scene" in err
    assert not out.exists()


def test_a_missing_target_scene_is_an_error_before_anything_runs(tmp_path, capsys):
    out = tmp_path / "out"
    assert value_of_sim.main(["--out", str(out), "--target-scene", "holdout-nope"]) == 2
    assert "holdout-nope" in capsys.readouterr().err
    assert not out.exists()


def test_bad_epochs_and_settings_are_errors(tmp_path, capsys):
    assert value_of_sim.main(["--out", str(tmp_path / "o"), "--target-epochs", "0"]) == 2
    assert "--target-epochs" in capsys.readouterr().err
    assert value_of_sim.main(["--out", str(tmp_path / "o"), "--settings", "gpu9"]) == 2
    assert "--settings" in capsys.readouterr().err
    assert value_of_sim.main(["--out", str(tmp_path / "o"), "--jobs", "0"]) == 2
    assert "--jobs" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_concurrent_runs_keep_order_and_finish_every_run_before_a_failure_is_raised():
    import threading
    import time

    done, lock, active, most = [], threading.Lock(), [0], [0]

    def task(i):
        with lock:
            active[0] += 1
            most[0] = max(most[0], active[0])
        time.sleep(0.05)
        with lock:
            active[0] -= 1
            done.append(i)
        if i == 1:
            raise ConfigError("run 1 failed")
        return i * 10

    assert value_of_sim.concurrently(2, [lambda i=i: task(i) for i in (0, 2, 3)]) == [0, 20, 30]
    assert most[0] == 2  # two at a time, never more
    done.clear()
    with pytest.raises(ConfigError, match="run 1 failed"):
        value_of_sim.concurrently(2, [lambda i=i: task(i) for i in range(5)])
    assert sorted(done) == [0, 1, 2, 3, 4]  # the runs after the failure still finished


def _cond(ap, dx=0.5, dy=0.6, n=100):
    return {"n": n, "AP@0.3": ap + 0.05, "AP@avg": ap, "Dx": dx, "Dy": dy}


def _fake(c_aps, a_aps, b_ap=0.01):
    def runs(aps, dx):
        return {str(i): {"light": _cond(ap, dx), "light in view": _cond(ap, dx, n=40),
                         "light out of view": _cond(0.0, dx, n=60), "dark": _cond(ap / 2, dx)}
                for i, ap in enumerate(aps)}

    return {"settings": "cpu", "train_flags": ["--backbone", "resnet18"], "sim_epochs": 15, "target_epochs": 15,
            "seeds": list(range(len(c_aps))), "target_scene": "holdout-hall", "gen_sets": ["lidar.enabled=false"],
            "data_seed": 2026, "dark_source": "synthetic",
            "datasets": {"target-train": {"sessions": 4, "minutes": 8, "kept_train": 300, "kept_val": 80,
                                          "in_view": 0.4, "rt60_s": [1.4, 1.5]}},
            "teacher": {"AP@0.3": 0.99, "AP@avg": 0.9, "Dx": 0.05, "Dy": 0.04, "D_accuracy": 0.98,
                        "mask_iou": 0.5},
            "teacher_copy": {"samples": 1200, "kept_exact": 400, "kept_teacher": 390},
            "runs": {"target": runs(a_aps, 0.8), "rand+target": runs(c_aps, 0.4), "lab": runs([b_ap], 0.9)}}


def _scores(rng, n, hit_rate):
    """A run's per-sample scores in avsim.train.scores' layout (pedestrian box, light group)."""
    hit = rng.uniform(size=n) < hit_rate
    return {"pedestrian|L|iou": np.where(hit, 0.6, 0.05), "pedestrian|L|score": hit + 0.3 * rng.standard_normal(n),
            "pedestrian|L|dx": np.where(hit, 0.1, 1.0), "pedestrian|L|dy": np.where(hit, 0.1, 1.0),
            "pedestrian|L|in_fov": np.zeros(n, bool), "pedestrian|L|sel": np.ones(n, bool),
            "pedestrian|L|session": np.repeat(np.arange(4), n // 4), "pedestrian|L|t_s": np.tile(np.arange(n // 4) * 0.4, 4)}


def _save_runs(folder, hit_rates: dict[str, float], name: str, seed: int) -> None:
    """Two seeds' fake scores per run id, saved as ``name.format(run=…, i=…)``.npz."""
    from avsim.train import scores

    rng = np.random.default_rng(seed)
    for i in (0, 1):
        for run, rate in hit_rates.items():
            scores.save(folder / (name.format(run=run, i=i) + ".npz"), _scores(rng, 400, rate))


def _fake_training(monkeypatch):
    """value_of_sim's `avsim train` as a fake that writes last.pt; returns the list of runs it trained."""
    trained = []

    def fake(*args, log=print, capture=False):
        if args[0] == "train":
            out = args[args.index("--out") + 1]
            init = args[args.index("--init") + 1] if "--init" in args else None
            trained.append((out.name, None if init is None else init.parent.name))
            out.mkdir(parents=True)
            (out / "last.pt").write_bytes(b"")
        return ""

    monkeypatch.setattr(value_of_sim, "avsim", fake)
    return trained


def test_a_finished_run_is_kept_only_when_it_started_from_the_same_model(tmp_path, monkeypatch):
    trained = _fake_training(monkeypatch)
    run, a, b = tmp_path / "runs" / "c-s1", tmp_path / "a" / "last.pt", tmp_path / "b" / "last.pt"
    for _ in range(2):
        value_of_sim.train(tmp_path, run, [], 16, 1, init=a, log=lambda m: None)
    assert trained == [("c-s1", "a")]                        # the second call kept it
    value_of_sim.train(tmp_path, run, [], 16, 1, init=b, log=lambda m: None)
    value_of_sim.train(tmp_path, run, [], 12, 1, init=b, log=lambda m: None)
    assert trained[1:] == [("c-s1", "b"), ("c-s1", "b")]     # another start, then other epochs: trained again
    (run / "done.json").write_text('{"epochs": 12}')           # written before the start was recorded
    value_of_sim.train(tmp_path, run, [], 12, 1, init=b, log=lambda m: None)
    assert len(trained) == 4


@pytest.mark.parametrize("each", [False, True])
def test_each_fine_tune_starts_from_its_seeds_pretrained_model_when_pretraining_every_seed(tmp_path, monkeypatch,
                                                                                           each):
    trained = _fake_training(monkeypatch)
    data = {n: tmp_path / "data" / n for n in ("tt", "te", "lab", "rnd", "tcopy", "twin")}
    monkeypatch.setattr(value_of_sim, "_datasets", lambda *a: tuple(data[n] for n in ("tt", "te", "lab", "rnd", "tcopy")))
    monkeypatch.setattr(value_of_sim, "_twin_dataset", lambda *a: data["twin"])
    monkeypatch.setattr(value_of_sim, "dataset_summary", lambda p: {})
    monkeypatch.setattr(value_of_sim, "_fit_summary", lambda out: {})
    monkeypatch.setattr(value_of_sim, "evaluate", lambda *a, **k: {"conditions": {}})
    compared = []
    monkeypatch.setattr(value_of_sim, "compare_runs", lambda ev, a, b, seeds: compared.append((a, b, seeds)) or {})
    monkeypatch.setattr(value_of_sim, "report", lambda res: "")
    for name in ("teacher_eval.json", "teacher_copy.json"):
        (tmp_path / name).write_text("{}")
    res = value_of_sim.run(tmp_path, seeds=[0, 1, 2], twin=True, pretrain_each_seed=each, log=lambda m: None)
    starts = dict(trained)
    pre = [0, 1, 2] if each else [0]
    assert sorted(r for r, init in trained if init is None and not r.startswith("target")) == sorted(
        f"{n}-s{s}" for n in ("lab", "rand", "twin") for s in pre)
    for seed in (0, 1, 2):
        own = seed if each else 0
        assert starts[f"rand+target-s{seed}"] == f"rand-s{own}"
        assert starts[f"twin+target-s{seed}"] == f"twin-s{own}"
        assert starts[f"lab+target-s{seed}"] == f"lab-s{own}"
        assert starts[f"target-s{seed}"] is None
    assert res["pretrain_seeds"] == pre
    assert ("twin", "rand", pre) in compared                   # the pretrained models, at their seeds


def test_value_of_sim_verdict_follows_the_significance_rule(tmp_path):
    _save_runs(tmp_path, {"rand+target": 0.7, "target": 0.2, "same": 0.2}, "{run}-s{i}", 0)
    res = _fake([0.30, 0.34], [0.10, 0.12])
    res["comparison"] = value_of_sim_report.compare_runs(tmp_path, "rand+target", "target", [0, 1], n_boot=200)
    v = value_of_sim_report.verdict(res)
    assert v.startswith("Pretraining on randomised simulation helped in AP@avg"), v
    assert res["comparison"]["Dx"]["verdict"] == "holds" and "32.0 vs 11.0%" in v
    centre = v.split("Centre error")[1]  # metres, whatever the headline's key
    dx = res["comparison"]["Dx"]
    assert f"Dx {dx['diff']:+.2f} m [{dx['lo']:+.2f}, {dx['hi']:+.2f}]" in centre and "points" not in centre
    res["comparison"] = value_of_sim_report.compare_runs(tmp_path, "same", "target", [0, 1], n_boot=200)
    assert value_of_sim_report.verdict(res).startswith("A benefit of pretraining on randomised simulation is not shown")
    res["comparison"] = value_of_sim_report.compare_runs(tmp_path, "target", "rand+target", [0, 1], n_boot=200)
    assert value_of_sim_report.verdict(res).startswith("Pretraining on randomised simulation hurt")
    del res["comparison"]
    assert value_of_sim_report.verdict(res).startswith("No verdict")


def test_twin_section_compares_the_twin_with_each_pretraining_and_says_what_was_fitted(tmp_path):
    _save_runs(tmp_path, {"twin+target": 0.7, "rand+target": 0.2, "lab+target": 0.7, "target": 0.2}, "{run}-s{i}", 1)
    res = _fake([0.30, 0.34], [0.10, 0.12])
    res["runs"]["twin+target"] = res["runs"]["rand+target"]
    res["twin_fit"] = {"scene": {"room": {"length_x_m": 7.5}, "camera": {"pitch_deg": -5.0}},
                       "not_fitted": ["room.band_absorption: no T30"]}
    res["twin_comparison"] = {f"{a} vs {b}": value_of_sim_report.compare_runs(tmp_path, a, b, [0, 1], n_boot=200)
                              for a, b in value_of_sim.TWIN_PAIRS}
    text = value_of_sim_report.report(res)
    lines = {line.split(" | ")[0]: line for line in text.splitlines() if " vs " in line and line.startswith("|")}
    assert "→ holds" in lines["| twin+target vs rand+target"].split(" | ")[1]   # AP@avg: 0.7 against 0.2
    assert "→ not shown" in lines["| twin+target vs lab+target"].split(" | ")[1]  # the same hit rate
    assert "- `room`: length_x_m = 7.5" in text and "- room.band_absorption: no T30" in text
    assert "| (d) fitted twin sim → fine-tune on target |" in text


def test_report_tables_hold_every_run_and_condition():
    text = value_of_sim_report.report(_fake([0.30, 0.34], [0.10, 0.12]))
    row = next(line for line in text.splitlines() if line.startswith("| (c)"))
    assert "37.0% ±2.0" in row and "32.0% ±2.0" in row and "0.40" in row  # AP@0.3, mean AP, Dx
    assert "| (a) target alone |" in text and "| (b) pedaware-lab sim alone |" in text
    assert "(n 40)" in text and "(n 60)" in text
    assert "390 of 400" in text


def test_stress_report_uses_dark_sessions_when_a_suite_has_no_light_ones():
    dark_only = {"light": {"n": 0}, "dark": _cond(0.2, n=30), "dark in view": _cond(0.3, n=10)}
    res = {"checkpoint": "ck", "sessions": [2, 1.0], "seed": 7, "gen_sets": ["lidar.enabled=false"],
           "suites": {"pedaware-lab": {"scene": "pedaware-lab", "concurrent": 1,
                                       "conditions": {"light": _cond(0.4, n=50), "dark": _cond(0.1, n=50)}},
                      "stress-dark": {"scene": "stress-dark", "concurrent": 1, "conditions": dark_only}}}
    text = stress_suites.report(res)
    assert "| stress-dark | 1 | dark | 30 | – | – | 25.0% | 20.0% | 0.50 | 0.60 |" in text
    assert "| pedaware-lab | 1 | light | 50 | – | – | 45.0% | 40.0% |" in text
    assert "## pedaware-lab (baseline)" in text and "| light | 0 |" not in text


def test_teacher_copy_trains_on_the_teacher_labels_only(tiny_dataset, tmp_path):
    from avsim.train.data import AVSamples, DataConfig

    src = tmp_path / "src"
    shutil.copytree(tiny_dataset, src)
    teacher.label_dataset(src)
    dst = tmp_path / "copy"
    counts = teacher.teacher_copy(src, dst)
    assert (dst / ".teacher-copy").is_file()
    assert not list(dst.rglob("*_mask.png")) and not list(dst.rglob("trajectory.csv"))
    kept_total = 0
    for s_src, s_dst in zip(dataset.open(src), dataset.open(dst), strict=True):
        T, S, C = read_csv(s_src.dir / "teacher.csv"), s_dst.samples, s_dst.frames
        assert set(C) == {"frame", "t_s", "file", "mask_file"}
        for i, sid in enumerate(S["sample"].astype(int)):
            rows = np.flatnonzero((T["sample"] == sid) & (T["det"] >= 0))
            if not len(rows):
                assert S["kept"][i] == 0
                continue
            best = rows[np.argmax(T["score"][rows])]
            np.testing.assert_allclose([S[c][i] for c in BOX_COLUMNS],
                                       [T[c][best] for c in BOX_COLUMNS], atol=1e-5)
            # the teacher's box is a pedestrian box: both label columns carry it
            np.testing.assert_allclose([S[f"ped_{c}"][i] for c in BOX_COLUMNS],
                                       [T[c][best] for c in BOX_COLUMNS], atol=1e-5)
            assert S["in_fov"][i] == T["in_fov"][best] and S["walker"][i] == T["det"][best]
            kept_total += int(S["kept"][i])
    assert kept_total == counts["kept_teacher"] <= counts["kept_exact"]
    # the student's person mask S is the teacher's mask of that detection
    from PIL import Image

    items = AVSamples(dst, None, DataConfig(seg_size=16), need_image=False, kept_only=False)
    offset, checked = 0, 0
    for s in dataset.open(dst):
        T = read_csv(s.dir / "teacher.csv")
        for i in np.flatnonzero(s.samples["in_fov"] > 0.5):
            m = np.asarray(Image.open(s.dir / str(T["mask_file"][T["sample"] == s.samples["sample"][i]][0])))
            want = np.asarray(Image.fromarray((m == s.samples["walker"][i] + 1).astype(np.uint8))
                              .resize((16, 16), Image.NEAREST))
            np.testing.assert_array_equal(items.mask(offset + int(i)).numpy(), want)
            checked += int(want.any())
        offset += len(s.samples["sample"])
    assert checked > 0
    with pytest.raises(ConfigError, match="outside the labelled dataset"):
        teacher.teacher_copy(src, src / "inside")
    with pytest.raises(ConfigError, match="not empty"):
        teacher.teacher_copy(src, dst)
    before = {p.relative_to(dst): p.read_bytes() for p in dst.rglob("*") if p.is_file()}
    run_cli("label", str(src), "--copy-to", str(dst), "--overwrite")  # the user's command, same copy
    assert {p.relative_to(dst): p.read_bytes() for p in dst.rglob("*") if p.is_file()} == before
    assert not list(tmp_path.glob(".*partial*"))


def test_stress_drop_is_shown_only_outside_its_interval(tmp_path):
    _save_runs(tmp_path, {"pedaware-lab": 0.7, "stress-dark": 0.2, "stress-noisy": 0.7}, "{run}-c{i}", 1)
    light = {"light": _cond(0.4, n=400)}
    res = {"checkpoints": ["a", "b"], "sessions": [2, 1.0], "seed": 7, "gen_sets": ["lidar.enabled=false"],
           "suites": {t: {"scene": t, "concurrent": 1, "conditions": light}
                      for t in ("pedaware-lab", "stress-dark", "stress-noisy")}}
    stress_suites.intervals(res, tmp_path, 2, n_boot=200)
    assert res["suites"]["stress-dark"]["drop"]["verdict"] == "holds"
    assert res["suites"]["stress-noisy"]["drop"]["verdict"] == "not shown"
    text = stress_suites.report(res)
    dark = next(line for line in text.splitlines() if line.startswith("| stress-dark"))
    noisy = next(line for line in text.splitlines() if line.startswith("| stress-noisy"))
    assert "→ shown" in dark and "→ not shown" in noisy and "| baseline |" in text


def test_data_saving_curve_points_headline_and_plot(tmp_path):
    from avsim.train import scores

    assert value_of_sim.curve_points([2, 0.5, 1], 16, 0.5) == {0.5: 1, 1.0: 2, 2.0: 4}
    for bad in ([0.75], [16]):  # not whole sessions; more than target-train holds
        with pytest.raises(ConfigError, match="--curve"):
            value_of_sim.curve_points(bad, 16, 0.5)
    with pytest.raises(ConfigError, match="--curve"):
        value_of_sim.parse_minutes("1,-2")
    rng = np.random.default_rng(2)
    rates = {("target", 1): 0.2, ("target", 2): 0.4, ("target", 4): 0.6,
             ("rand+target", 1): 0.45, ("rand+target", 2): 0.62, ("rand+target", 4): 0.7}
    ids = {}
    for (arm, m), rate in rates.items():
        ids.setdefault(float(m), {})[arm] = value_of_sim.curve_run(arm, m)
        for s in (0, 1):
            scores.save(tmp_path / f"{value_of_sim.curve_run(arm, m)}-s{s}.npz", _scores(rng, 400, rate))
    curve = value_of_sim_report.curve_results(tmp_path, ids, [0, 1], n_boot=100)
    head = curve["headline"]
    assert head["reference_minutes"] == 4 and head["minutes"] == 2 and head["saving"] == 2
    assert curve["points"]["1"]["difference"]["verdict"] == "holds"
    text = value_of_sim_report.curve_headline(curve)
    assert "with 2 minutes of target data (a 2× saving" in text
    value_of_sim_report.plot_curve(curve, tmp_path / "curve.png")
    assert (tmp_path / "curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    report = value_of_sim_report.report({**_fake([0.3], [0.1]), "curve": curve})
    assert "## How much target data pretraining saves" in report and "| 4 |" in report
    # nothing learned: no saving claimed
    zero = {**curve, "headline": {**head, "reference_ap": 0.0, "minutes": None}}
    assert value_of_sim_report.curve_headline(zero).startswith("No headline")


def test_walker_diversity_compares_paired_runs_by_the_significance_rule(tmp_path):
    from avsim.train import scores
    from avsim.train.experiments import walker_diversity

    def folder(name, rate, seed):
        rng = np.random.default_rng(seed)
        for s in (0, 1):
            light = _scores(rng, 400, rate)
            light["pedestrian|L|in_fov"] = np.ones(400, bool)
            arr = {f"held-out|{k}": v for k, v in light.items()}
            arr.update({f"held-out|{k.replace('|L|', '|D|')}": v for k, v in _scores(rng, 400, rate / 2).items()})
            scores.save(tmp_path / name / "runs" / "avpedaware" / f"seed{s}" / "eval.npz", arr)
        return name, tmp_path / name

    base, more, same = folder("base", 0.2, 0), folder("more", 0.7, 1), folder("same", 0.2, 2)
    res = walker_diversity.analyse(base, [more, same], ["avpedaware"], (0, 1), n_boot=200)
    light = next(r for r in res["rows"] if r["condition"] == "light in view")
    assert light["vs_baseline"]["more"]["verdict"] == "holds" and light["vs_baseline"]["more"]["paired"]
    assert light["vs_baseline"]["same"]["verdict"] == "not shown"
    assert {r["condition"] for r in res["rows"]} == {"light in view", "dark in view", "light out of view"}
    text = walker_diversity.report(res, "## Reading\nmore walkers help")
    assert "→ holds" in text and "→ not shown" in text and text.rstrip().endswith("more walkers help")
    with pytest.raises(ConfigError, match="no eval.npz for every seed"):
        walker_diversity.analyse(base, [more], ["avpedaware"], (0, 1, 2), n_boot=50)


def test_error_budget_puts_each_part_of_the_truth_in_and_measures_the_bias():
    """Boxes off by 0.3 m in x only: AP@avg is below 1 as predicted and with the true size or yaw, exactly 1
    with the true centre; the bias is +0.3 m in x and 0 elsewhere, the yaw's error taken the short way."""
    from avsim.train.experiments.error_budget import budget

    rng = np.random.default_rng(0)
    n = 40
    gt = np.c_[rng.uniform(0.5, 3, n), rng.uniform(-2, 2, n), np.full(n, -0.55), np.full(n, 0.6), np.full(n, 0.6),
               np.full(n, 1.7), rng.uniform(-np.pi, np.pi, n)]
    pred = gt.copy()
    pred[:, 0] += 0.3
    pred[:, 6] = gt[:, 6] + 2 * np.pi  # the same heading, one turn on
    b = budget(pred, gt, rng.uniform(size=n))
    assert b["AP@avg"]["true x, y"] == pytest.approx(1.0)
    assert b["AP@avg"]["as predicted"] < 0.9 and b["AP@avg"]["true l, w, h"] == b["AP@avg"]["as predicted"]
    assert b["bias"]["x"] == pytest.approx(0.3) and b["bias"]["y"] == 0 and abs(b["bias"]["yaw"]) < 1e-9
    assert b["mae"]["yaw"] < 1e-9 and b["n"] == n
    assert "d_mean" not in b  # no visual branch, no D̂
    d = rng.uniform(size=n)
    assert budget(pred, gt, np.ones(n), d)["d_mean"] == pytest.approx(d.mean(), abs=1e-4)
    assert "d_mean" not in budget(pred, gt, np.ones(n), np.full(n, np.nan))


def test_error_budget_floor_is_the_median_training_box_and_a_constant_prediction_has_no_spread(tiny_dataset):
    """The floor's box is the median of samples.csv's kept training boxes (read here with the csv module);
    that box scores AP 1 against itself and 0 three metres away; one box for every sample has zero spread."""
    import csv

    from avsim.samples import PED_COLUMNS
    from avsim.train.experiments.error_budget import budget, floor, prior_boxes

    rows = []
    for f in sorted(tiny_dataset.glob("*/samples.csv")):
        with open(f, newline="") as fh:
            rows += [r for r in csv.DictReader(fh) if float(r["kept"]) > 0.5 and r["split"] == "train"]
    want = np.median([[float(r[c]) for c in PED_COLUMNS[:6]] for r in rows], 0)
    want_fov = np.median([[float(r[c]) for c in PED_COLUMNS[:6]] for r in rows if float(r["in_fov"]) > 0.5], 0)
    boxes = prior_boxes(tiny_dataset, "pedestrian")
    assert np.allclose(boxes["median training box"][:6], want, atol=1e-4)
    assert np.allclose(boxes["median in-view training box"][:6], want_fov, atol=1e-4)
    box = np.asarray(boxes["median training box"])
    gt = np.tile(box, (6, 1))
    assert floor(boxes, gt)["median training box"] == pytest.approx(1.0)
    far = gt + [3.0, 0, 0, 0, 0, 0, 0]
    assert floor(boxes, far)["median training box"] == 0.0
    b = budget(gt.copy(), far, np.ones(6))
    assert all(v == 0 for v in b["spread"].values()) and b["bias"]["x"] == pytest.approx(-3.0)


def test_darkness_compares_runs_at_each_level_by_the_significance_rule(tmp_path, capsys):
    """Two levels (two folders, two set names): at the bright one the camera model and the audio model hit
    equally often (not shown), at the dark one the camera misses (the audio model's lead holds); a level
    whose set a run was not scored on is an error naming it."""
    from avsim.train import scores
    from avsim.train.experiments import darkness

    def folder(name, set_name, rates, seed):
        rng = np.random.default_rng(seed)
        for run, rate in rates.items():
            for s in (0, 1):
                dark = {k.replace("|L|", "|D|"): v for k, v in _scores(rng, 400, rate).items()}
                dark["pedestrian|D|in_fov"] = np.ones(400, bool)
                scores.save(tmp_path / name / "runs" / run / f"seed{s}" / "eval.npz",
                            {f"{set_name}|{k}": v for k, v in dark.items()})
        return f"{name}={tmp_path / name}:{set_name}"

    bright = folder("bright", "held-out", {"audionet": 0.5, "visualnet": 0.5}, 0)
    black = folder("black", "held-out, darker dark", {"audionet": 0.5, "visualnet": 0.02}, 1)
    res = darkness.analyse([darkness.parse_level(t) for t in (bright, black)], ["audionet", "visualnet"], (0, 1),
                           n_boot=200)
    lv = {x["name"]: x for x in res["levels"]}
    assert lv["bright"]["pairs"]["audionet − visualnet"]["verdict"] == "not shown"
    assert lv["black"]["pairs"]["audionet − visualnet"]["verdict"] == "holds"
    assert lv["black"]["runs"]["visualnet"]["mean"] < 0.1 < lv["black"]["runs"]["audionet"]["mean"]
    text = darkness.report(res, "## Reading\nblind at the dark level")
    assert "→ holds" in text and "→ not shown" in text and text.rstrip().endswith("blind at the dark level")
    wrong = bright.replace(":held-out", ":held-out, darker dark")
    assert darkness.main(["--level", wrong, "--runs", "audionet", "--seeds", "0,1",
                          "--out", str(tmp_path / "r.md")]) == 2
    assert "not scored on the set 'held-out, darker dark'" in capsys.readouterr().err
    assert not (tmp_path / "r.md").exists()


def test_arms_of_several_experiments_compare_paired_by_the_significance_rule(tmp_path, capsys):
    """Three experiments' evals of one arm each, on the same samples: the arm that hits far more often holds
    against the others, the two alike are not shown apart; a bad --arm names the flag."""
    from avsim.train import scores
    from avsim.train.experiments import compare_arms

    rng = np.random.default_rng(3)
    for name, rate in (("a", 0.7), ("b", 0.2), ("c", 0.2)):
        for i in (0, 1):
            s = _scores(rng, 400, rate)
            s.update({k.replace("|L|", "|D|"): v for k, v in s.items()})
            scores.save(tmp_path / name / "evals" / f"twin+target-s{i}.npz", s)
    out = tmp_path / "cmp.md"
    assert compare_arms.main([*(a for n in "abc" for a in ("--arm", f"{n}={tmp_path / n}:twin+target")),
                              "--out", str(out)]) == 0
    res = __import__("json").loads(out.with_suffix(".json").read_text())
    light = {(p["a"], p["b"]): p for p in res["pairs"] if p["condition"] == "light" and p["key"] == "AP@avg"}
    assert light[("a", "b")]["verdict"] == "holds" and light[("a", "c")]["verdict"] == "holds"
    assert light[("b", "c")]["verdict"] == "not shown"
    assert "| a | b | light |" in out.read_text()
    with pytest.raises(SystemExit, match="--arm"):
        compare_arms.main(["--arm", "x", "--arm", "y=z:w", "--out", str(out)])
