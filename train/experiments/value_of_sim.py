"""The value of simulation, measured: does pretraining on randomised simulation help on a held-out domain?

    python -m avsim.train.experiments.value_of_sim --out DIR [--settings cpu|tiny] [--seeds 0,1,2]
    python -m avsim.train.experiments.value_of_sim --out DIR --target-train 16x0.5 --curve 0.5,1,2,4,8 --jobs 2

A held-out **target domain** (``scenes/holdout-hall.toml``: another room, materials, noise, footwear,
rig pose and lighting) stands in for a real recording: its training sessions are labelled only by the
LIDAR teacher (``avsim label``), and a teacher-labelled copy of them
(:func:`avsim.teacher.teacher_copy`: boxes, D and masks from ``teacher.csv``, no exact label left) is
what the student sees. Its test sessions (other people, other seed) are scored against their **exact**
labels. Compared, all AV-PedAware at one setting:

* (a) ``target`` — trained on the target's teacher-labelled sessions alone;
* (b) ``lab`` — trained on ``pedaware-lab`` simulation alone (exact labels), never sees the target;
* (c) ``rand+target`` — pretrained on ``randomized`` simulation, fine-tuned on the target
  (``avsim train --init``) with (a)'s budget;
* references: ``rand`` (the pretrained model as it is) and ``target-exact`` (as (a) but with the
  target's exact labels: what the teacher's label noise costs).

``--twin`` adds the fitted twin (issue: ``avsim fit``): the target's training sessions, as the teacher
labelled them, are fitted (``avsim fit``: what a rig records, never the simulator's config) into
``OUT/twin.toml``; a simulated dataset of that twin, as large as the others, pretrains

* (d) ``twin+target`` — pretrained on the fitted twin, fine-tuned on the target with (a)'s budget;
* (e) ``lab+target`` — pretrained on ``pedaware-lab`` (the model of (b)), fine-tuned likewise;
* reference: ``twin`` (the twin's pretrained model as it is),

and the report compares (d) with (c) and with (e) on the held-out target, with intervals. The simulation
runs train once, at the first seed, unless ``--pretrain-each-seed`` pretrains at every seed and fine-tunes each
seed from its own pretrained model (the intervals then cover the pretraining too).

``--curve`` adds the data-saving curve: (a) and (c) again at each amount of target data (the first
sessions of target-train, at least ``min_steps`` optimiser steps each), AP@avg with intervals per point,
a plot (``curve.png``) and the headline "pretraining reaches the target-only model's largest-amount AP with
N minutes". Verdicts follow :mod:`avsim.train.stats`: a difference "holds" only outside its interval.

Everything goes through the ``avsim`` CLI in subprocesses (generate, label, train, eval), and is
resumable: a dataset, checkpoint or evaluation already in ``--out`` is reused. Writes
``OUT/results.json`` and ``OUT/report.md`` (``--report`` also copies it elsewhere).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from functools import partial
from pathlib import Path
from typing import TypedDict

import numpy as np

from avsim.config import ConfigError
from avsim.dataset import MANIFEST
from avsim.io.files import write_json, write_text
from avsim.teacher import TEACHER_COPY_MARKER, teacher_copy

from .value_of_sim_report import compare_runs, curve_results, dataset_summary, plot_curve, report, verdict


# Student settings (flags of `avsim train`): AV-PedAware at `avsim train --settings cpu` (a small CNN
# trained from scratch, cosine schedule, corner loss, the visual branch at 1e-4, batch 16) with GCC-PHAT
# channels and its 16 epochs, every curve point at least 300 steps (the 2026-12-16 curve ran the `cpu` of its
# day at batch 32 × 12 epochs); "tiny" is a smoke test of the script. The generation settings are shared
# with the stress suites.
class Setting(TypedDict):
    """The training flags, epochs (simulation, target), the fewest steps a curve point trains for, and the
    ``avsim generate --set`` overrides of a setting."""

    train: list[str]
    sim_epochs: int
    target_epochs: int
    min_steps: int
    gen: list[str]


SETTINGS: dict[str, Setting] = {
    "cpu": {"train": ["--settings", "cpu", "--gcc"], "sim_epochs": 16, "target_epochs": 16, "min_steps": 300,
            "gen": ["samples.sensors=samples", "camera.width_px=320", "camera.height_px=180"]},
    "tiny": {"train": ["--settings", "tiny", "--gcc"], "sim_epochs": 1, "target_epochs": 1, "min_steps": 2,
             "gen": ["samples.sensors=samples", "camera.width_px=96", "camera.height_px=54", "camera.fps=10",
                     "lidar.columns=512", "mics.fs_hz=16000"]},
}


def parse_sessions(text: str, what: str) -> tuple[int, float]:
    """'4x2' -> (4 people/sessions, 2.0 minutes each); a ConfigError names ``what`` otherwise."""
    people, sep, minutes = str(text).lower().partition("x")
    try:
        n, m = int(people), float(minutes)
    except ValueError:
        raise ConfigError(f"{what}: {text!r} is not SESSIONSxMINUTES, e.g. 4x2") from None
    if not sep or n < 1 or not m > 0:
        raise ConfigError(f"{what}: {text!r} needs at least 1 session of more than 0 minutes (e.g. 4x2)")
    return n, m


def check_scenes(names) -> None:
    """Every scene preset (or .toml path) loads; a missing one is a ConfigError naming it."""
    from avsim.config import load_scene

    for name in names:
        load_scene(name)


def parse_minutes(text: str) -> list[float]:
    try:
        out = [float(v) for v in str(text).split(",") if v.strip()]
    except ValueError:
        raise ConfigError(f"--curve: {text!r} is not a comma-separated list of minutes") from None
    if not out or min(out) <= 0:
        raise ConfigError(f"--curve: {text!r} needs positive minutes, e.g. 0.5,1,2,4,8")
    return out


def parse_seeds(text: str) -> list[int]:
    try:
        seeds = [int(s) for s in str(text).split(",") if s.strip()]
    except ValueError:
        raise ConfigError(f"--seeds: {text!r} is not a comma-separated list of integers") from None
    if not seeds:
        raise ConfigError("--seeds: at least one seed is needed")
    return seeds


# --- the avsim CLI in subprocesses ------------------------------------------------------------------

def avsim(*args: object, log=print, capture: bool = False) -> str:
    """Run ``python -m avsim ARGS`` (torch at one thread); raise ConfigError when it fails."""
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "avsim", *map(str, args)]
    log("$ avsim " + " ".join(map(str, args)))
    res = subprocess.run(cmd, env=env, check=False, text=True,
                         stdout=subprocess.PIPE if capture else None)
    if res.returncode != 0:
        raise ConfigError(f"`avsim {args[0]}` failed (exit {res.returncode}); see its output above")
    return res.stdout or ""


def generate(out: Path, scene: str, sessions: tuple[int, float], seed: int, sets: list[str], *,
             concurrent: int = 1, workers: int = 1, log=print) -> Path:
    """``avsim generate`` into ``out`` (kept when already complete, continued when interrupted)."""
    if (out / MANIFEST).is_file():  # written last: the run is complete
        try:
            done = json.loads((out / MANIFEST).read_text())
            if len(done.get("sessions", [])) * concurrent >= sessions[0]:
                log(f"{out.name}: generated already")
                return out
        except ValueError:
            pass
    people, minutes = sessions
    args = ["generate", "--scene", scene, "--people", people, "--minutes", minutes, "--seed", seed,
            "--out", out, "--workers", workers, "--quiet"]
    if concurrent > 1:
        args += ["--concurrent", concurrent]
    if out.exists():
        args.append("--resume")
    for s in sets:
        args += ["--set", s]
    avsim(*args, log=log)
    return out


def train(data: Path, out: Path, flags: list[str], epochs: int, seed: int, *, init: Path | None = None,
          cache_dir: Path | None = None, extra: list | None = None, log=print) -> Path:
    """``avsim train`` (AV-PedAware); a finished run (``last.pt`` at ``epochs``, started from ``init``) is kept."""
    last = out / "last.pt"
    state = out / "done.json"
    want = {"epochs": epochs, "init": None if init is None else str(init)}
    if last.is_file() and state.is_file():
        done = json.loads(state.read_text())
        if {k: done.get(k) for k in want} == want:
            log(f"{out.name}: trained already")
            return last
    if out.exists():
        shutil.rmtree(out)
    args = ["train", "--data", data, "--out", out, "--model", "avpedaware", "--epochs", epochs, "--seed", seed,
            "--threads", 1, "--quiet", *flags, *(extra or [])]
    if cache_dir is not None:
        args += ["--cache-dir", cache_dir]
    if init is not None:
        args += ["--init", init]
    t0 = time.perf_counter()
    avsim(*args, log=log)
    write_text(state, json.dumps({**want, "train_s": time.perf_counter() - t0}) + "\n")
    return last


def evaluate(checkpoint: Path, data: Path, out_json: Path, *, cache_dir: Path | None = None,
             split: str = "all", log=print) -> dict:
    """``avsim eval --json`` on ``data`` (its exact labels), with its per-sample scores beside ``out_json``
    (``<stem>.npz``, :mod:`avsim.train.scores`); kept when both are newer than the checkpoint."""
    npz = out_json.with_suffix(".npz")
    if (out_json.is_file() and npz.is_file()
            and min(out_json.stat().st_mtime, npz.stat().st_mtime) >= checkpoint.stat().st_mtime):
        return json.loads(out_json.read_text())
    out_json.parent.mkdir(parents=True, exist_ok=True)
    args = ["eval", "--checkpoint", checkpoint, "--data", f"{out_json.stem}={data}", "--split", split,
            "--threads", 1, "--json", out_json, "--scores", out_json.parent]
    if cache_dir is not None:
        args += ["--cache-dir", cache_dir]
    avsim(*args, log=log)
    return json.loads(out_json.read_text())


# --- the experiment ---------------------------------------------------------------------------------

def run(out: Path, settings: str = "cpu", *, target_scene: str = "holdout-hall", target_train: str = "4x2",
        target_test: str = "2x2", sim: str = "8x2", seeds: list[int] | None = None, sim_epochs: int | None = None,
        target_epochs: int | None = None, workers: int = 1, data_seed: int = 2026,
        curve: list[float] | None = None, jobs: int = 1, twin: bool = False, pretrain_each_seed: bool = False,
        log=print) -> dict:
    """Generate, label, train and evaluate everything; write ``out/results.json`` and ``out/report.md``.

    ``curve``: target-data minutes (e.g. 0.5, 1, 2, 4, 8) at which (a) and (c) are also trained on the
    first sessions of target-train only (each a whole number of its sessions; at least ``min_steps``
    optimiser steps, so that a small set is not also a short schedule): the data-saving curve.
    ``jobs``: training runs (each ``avsim train --threads 1``, then its evaluation) at a time; the
    simulation runs go first, then every target-side run. ``twin``: also fit the target's teacher-labelled
    training sessions and pretrain on their twin, arms (d) and (e). ``pretrain_each_seed``: pretrain on
    each simulated dataset at every seed, and fine-tune each seed from its own pretrained model, so that the
    intervals cover the pretraining's variance too (else every fine-tune starts from the first seed's)."""
    if settings not in SETTINGS:
        raise ConfigError(f"--settings: {settings!r} is not one of {', '.join(SETTINGS)}")
    s = SETTINGS[settings]
    check_scenes([target_scene, "pedaware-lab", "randomized"])
    seeds = seeds or [0]
    pre_seeds = seeds if pretrain_each_seed else seeds[:1]
    sim_epochs = int(sim_epochs or s["sim_epochs"])
    target_epochs = int(target_epochs or s["target_epochs"])
    sizes = {"target-train": parse_sessions(target_train, "--target-train"),
             "target-test": parse_sessions(target_test, "--target-test"), "sim": parse_sessions(sim, "--sim")}
    curve_sessions = curve_points(curve or [], *sizes["target-train"])
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    lock = threading.Lock()  # results, timings and results.json, shared by the concurrent runs

    def timed(name, fn, *a, **kw):
        t0 = time.perf_counter()
        r = fn(*a, **kw)
        with lock:
            timings[name] = timings.get(name, 0.0) + time.perf_counter() - t0
        return r

    tt, te, lab, rnd, tcopy = _datasets(out, s, sizes, target_scene, data_seed, workers, timed, log)
    twin_data = _twin_dataset(out, s, sizes, tt, data_seed, workers, timed, log) if twin else None
    teacher = json.loads((out / "teacher_eval.json").read_text())
    copy_counts = json.loads((out / "teacher_copy.json").read_text())

    cache = out / "feature-cache"
    flags = s["train"]
    runs_dir, evals_dir = out / "runs", out / "evals"
    evals_dir.mkdir(exist_ok=True)
    results: dict = {"settings": settings, "train_flags": flags, "sim_epochs": sim_epochs,
                     "target_epochs": target_epochs, "seeds": seeds, "pretrain_seeds": pre_seeds, "jobs": jobs,
                     "target_scene": target_scene,
                     "sizes": {k: list(v) for k, v in sizes.items()}, "gen_sets": s["gen"], "data_seed": data_seed,
                     "teacher": teacher, "teacher_copy": copy_counts, "datasets": {}, "runs": {}}
    named = [("target-train", tt), ("target-test", te), ("sim-lab", lab), ("sim-randomized", rnd)]
    for name, path in named + ([("sim-twin", twin_data)] if twin_data else []):
        results["datasets"][name] = dataset_summary(path)
    if twin_data:
        results["twin_fit"] = _fit_summary(out)

    def one(run_id, seed, data, epochs, init=None, extra=None):
        ck = timed("train", train, data, runs_dir / f"{run_id}-s{seed}", flags, epochs, seed, init=init,
                   cache_dir=cache, extra=extra, log=log)
        ev = timed("eval", evaluate, ck, te, evals_dir / f"{run_id}-s{seed}.json", cache_dir=cache, log=log)
        with lock:
            results["runs"].setdefault(run_id, {})[str(seed)] = ev["conditions"]
            results["dark_source"] = ev.get("dark_source")
            write_json(out / "results.json", results)
        return ck

    # the simulation runs at pre_seeds; the target-side runs at every seed, each fine-tune from its seed's
    # pretrained model (else the first seed's)
    sim_data = {"lab": lab, "rand": rnd, **({"twin": twin_data} if twin_data else {})}
    sims = [(name, seed) for seed in pre_seeds for name in sim_data]
    done = concurrently(jobs, [partial(one, name, seed, sim_data[name], sim_epochs) for name, seed in sims])
    pre = {key: ck for key, ck in zip(sims, done)}

    def pretrained(name, seed):
        return pre[(name, seed if pretrain_each_seed else seeds[0])]

    tasks = []
    for seed in seeds:
        tasks += [partial(one, "rand+target", seed, tcopy, target_epochs, init=pretrained("rand", seed)),
                  partial(one, "target", seed, tcopy, target_epochs),
                  partial(one, "target-exact", seed, tt, target_epochs)]
        if twin_data:
            tasks += [partial(one, "twin+target", seed, tcopy, target_epochs, init=pretrained("twin", seed)),
                      partial(one, "lab+target", seed, tcopy, target_epochs, init=pretrained("lab", seed))]
    ids = _curve_tasks(tasks, one, curve_sessions, sizes, s, flags, tcopy, target_epochs, seeds,
                       partial(pretrained, "rand"))
    concurrently(jobs, tasks)
    results["comparison"] = compare_runs(evals_dir, "rand+target", "target", seeds)
    if twin_data:
        results["twin_comparison"] = {f"{a} vs {b}": compare_runs(evals_dir, a, b, seeds) for a, b in TWIN_PAIRS}
        # the pretrained models as they are (with one pretraining seed the interval is the samples' only)
        results["twin_comparison"]["twin vs rand, not fine-tuned"] = compare_runs(evals_dir, "twin", "rand",
                                                                                 pre_seeds)
    if ids:
        results["curve"] = curve_results(evals_dir, ids, seeds)
        plot_curve(results["curve"], out / "curve.png")
    results["timings_s"] = {**timings, "total": time.perf_counter() - t_start}
    write_json(out / "results.json", results)
    write_text(out / "report.md", report(results))
    return results


def _datasets(out: Path, s: Setting, sizes: dict, target_scene: str, data_seed: int, workers: int, timed, log):
    """Generate (or finish) the four datasets, label target-train with the teacher (``teacher_eval.json``)
    and copy it with the teacher's boxes as labels (``teacher_copy.json``): (target-train, target-test,
    sim-lab, sim-randomized, the teacher-labelled copy)."""
    d = out / "data"
    no_lidar = ["lidar.enabled=false"]
    tt = timed("generate", generate, d / "target-train", target_scene, sizes["target-train"], data_seed + 1,
               s["gen"], workers=workers, log=log)
    te = timed("generate", generate, d / "target-test", target_scene, sizes["target-test"], data_seed + 2,
               s["gen"] + no_lidar, workers=workers, log=log)
    lab = timed("generate", generate, d / "sim-lab", "pedaware-lab", sizes["sim"], data_seed + 3,
                s["gen"] + no_lidar, workers=workers, log=log)
    rnd = timed("generate", generate, d / "sim-randomized", "randomized", sizes["sim"], data_seed + 4,
                s["gen"] + no_lidar, workers=workers, log=log)
    teacher_json = out / "teacher_eval.json"
    if not teacher_json.is_file():
        text = timed("label", avsim, "label", tt, "--evaluate", log=log, capture=True)
        write_text(teacher_json, text[text.index("{"):])
    tcopy = d / "target-train-teacher"
    if not (tcopy / TEACHER_COPY_MARKER).is_file():
        write_text(out / "teacher_copy.json", json.dumps(teacher_copy(tt, tcopy)) + "\n")
    return tt, te, lab, rnd, tcopy


#: The twin's comparisons on the held-out target: (d) against (c), (d) against (e), (d) against (a).
TWIN_PAIRS = (("twin+target", "rand+target"), ("twin+target", "lab+target"), ("twin+target", "target"))


def _twin_dataset(out: Path, s: Setting, sizes: dict, tt: Path, data_seed: int, workers: int, timed, log) -> Path:
    """``avsim fit`` of target-train (its teacher.csv, as :func:`_datasets` labelled it) into ``twin.toml``
    (report in ``fit-report/``), then the twin's simulated dataset, as large as the other two (LIDAR off)."""
    scene = out / "twin.toml"
    if not scene.is_file():
        timed("fit", avsim, "fit", tt, "--out", scene, "--report", out / "fit-report", "--quiet", log=log)
    return timed("generate", generate, out / "data" / "sim-twin", str(scene), sizes["sim"], data_seed + 5,
                 s["gen"] + ["lidar.enabled=false"], workers=workers, log=log)


def _fit_summary(out: Path) -> dict:
    """What the fit wrote (section → field → value) and what it could not fit, from its report's JSON."""
    fit = json.loads((out / "fit-report" / "fit.json").read_text())
    return {"scene": fit["scene"], "not_fitted": fit["not_fitted"]}


def _curve_tasks(tasks: list, one, curve_sessions: dict, sizes: dict, s: Setting, flags: list, tcopy: Path,
                 target_epochs: int, seeds, pre) -> dict:
    """Append the curve's runs to ``tasks`` (``pre(seed)``: the checkpoint (c) fine-tunes from); return
    {minutes: {arm: run id}} (all of target-train at the usual epochs is the (a) / (c) run itself)."""
    ids: dict = {}
    if curve_sessions:
        batch = settings_batch(flags)
        for minutes, k in curve_sessions.items():
            epochs = max(target_epochs, math.ceil(s["min_steps"] * batch / max(train_samples(tcopy, k), 1)))
            whole = k == sizes["target-train"][0] and epochs == target_epochs
            ids[minutes] = {arm: arm if whole else curve_run(arm, minutes) for arm in ("target", "rand+target")}
            for seed in seeds:
                for arm, init in (("target", None), ("rand+target", pre(seed))):
                    if not whole:
                        tasks.append(partial(one, ids[minutes][arm], seed, tcopy, epochs, init=init,
                                             extra=["--sessions", k]))
    return ids


def concurrently(jobs: int, tasks: list) -> list:
    """Call each of ``tasks`` (no arguments), ``jobs`` at a time; their results in order. Every task runs to
    its end (a finished run is kept for the resume); the first failure is raised after all of them."""
    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        futures = [pool.submit(t) for t in tasks]
    return [f.result() for f in futures]


def curve_points(minutes: list[float], n_sessions: int, session_min: float) -> dict[float, int]:
    """{minutes: first sessions of target-train that hold them}; each a whole number of sessions."""
    out = {}
    for m in minutes:
        k = m / session_min
        if not (abs(k - round(k)) < 1e-9 and 1 <= round(k) <= n_sessions):
            raise ConfigError(f"--curve: {m:g} min is not a whole number of the {n_sessions} target-train "
                              f"sessions of {session_min:g} min (e.g. --target-train 16x0.5 for 0.5 … 8)")
        out[float(m)] = round(k)
    return dict(sorted(out.items()))


def curve_run(arm: str, minutes: float) -> str:
    return f"curve-{arm}-{minutes:g}min"


def settings_batch(flags: list[str]) -> int:
    """The batch size the ``avsim train`` flags give (--batch-size, else their --settings' default)."""
    from avsim.train.settings import settings

    if "--batch-size" in flags:
        return int(flags[flags.index("--batch-size") + 1])
    name = flags[flags.index("--settings") + 1] if "--settings" in flags else "paper"
    return int(settings(name)["train"]["batch_size"])


def train_samples(data: Path, sessions: int) -> int:
    """Kept training samples in the first ``sessions`` sessions."""
    from avsim import open as open_dataset

    n = 0
    for sess in open_dataset(data).sessions[:sessions]:
        t = sess.samples
        n += int(np.sum((t["kept"] > 0.5) & (t["split"] == "train")))
    return n


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, help="experiment folder (data, runs, evals, report.md)")
    ap.add_argument("--settings", default="cpu", help=f"one of {', '.join(SETTINGS)} (default cpu)")
    ap.add_argument("--target-scene", default="holdout-hall", help="preset or .toml of the target domain")
    ap.add_argument("--target-train", default="4x2", help="target training sessions x minutes (default 4x2)")
    ap.add_argument("--target-test", default="2x2", help="target test sessions x minutes (default 2x2)")
    ap.add_argument("--sim", default="8x2", help="each simulated dataset, sessions x minutes (default 8x2)")
    ap.add_argument("--seeds", default="0,1,2",
                    help="training seeds of the target-side runs, comma-separated; the simulation runs use "
                         "the first (default 0,1,2)")
    ap.add_argument("--sim-epochs", type=int, default=None)
    ap.add_argument("--target-epochs", type=int, default=None)
    ap.add_argument("--workers", type=int, default=1, help="avsim generate --workers")
    ap.add_argument("--jobs", type=int, default=1,
                    help="training runs at a time (each on one torch thread; e.g. the number of cores)")
    ap.add_argument("--data-seed", type=int, default=2026)
    ap.add_argument("--curve", default=None, metavar="MINUTES",
                    help="target-data minutes of the data-saving curve, e.g. 0.5,1,2,4,8 (with --target-train "
                         "16x0.5); each point trains (a) and (c) on that many minutes")
    ap.add_argument("--twin", action="store_true",
                    help="also fit the target's teacher-labelled training sessions (avsim fit) and pretrain on "
                         "the fitted twin: arms (d) twin+target and (e) lab+target")
    ap.add_argument("--pretrain-each-seed", action="store_true",
                    help="pretrain on each simulated dataset at every seed and fine-tune each seed from its own "
                         "pretrained model, so the intervals cover the pretraining too (simulation runs × seeds)")
    ap.add_argument("--report", default=None, help="also copy report.md here")
    args = ap.parse_args(argv)
    try:
        for name in ("sim_epochs", "target_epochs", "jobs"):
            v = getattr(args, name)
            if v is not None and v < 1:
                raise ConfigError(f"--{name.replace('_', '-')}: {v} must be at least 1")
        res = run(Path(args.out), args.settings, target_scene=args.target_scene, target_train=args.target_train,
                  target_test=args.target_test, sim=args.sim, seeds=parse_seeds(args.seeds),
                  sim_epochs=args.sim_epochs, target_epochs=args.target_epochs, workers=args.workers,
                  data_seed=args.data_seed, curve=parse_minutes(args.curve) if args.curve else None,
                  jobs=args.jobs, twin=args.twin, pretrain_each_seed=args.pretrain_each_seed)
    except ConfigError as exc:
        print(f"value_of_sim: error: {exc}", file=sys.stderr)
        return 2
    if args.report:
        write_text(Path(args.report), report(res))
    print(f"wrote {Path(args.out) / 'report.md'}")
    print(verdict(res))
    return 0


__all__ = ["main", "report", "run", "verdict"]

if __name__ == "__main__":
    sys.exit(main())
