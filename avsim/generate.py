"""One dataset, top to bottom: plan sessions → sample each world → sense → label → write.

Each session is written into a hidden temporary folder and renamed into place only when complete, so
an interrupted run leaves finished sessions intact and ``--resume`` redoes only the unfinished ones.
Every session's random streams derive from (root seed, session index), so the files do not depend on
the number of workers or the order in which sessions finish.
"""

from __future__ import annotations

import contextlib
import importlib
import math
import os
import shutil
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Self

import numpy as np

from . import __version__
from .config import ConfigError, SceneConfig, SceneSpec, load_scene
from .dataset import MANIFEST, META
from .geometry import mic_positions
from .io.files import output_lock, sha256, write_csv, write_json
from .rng import draw_root_seed, stream
from .samples import FORMATS as SAMPLE_FORMATS
from .samples import covering_scans, nearest_frames, sample_columns, sample_times
from .tables import footstep_columns, footstep_formats, trajectory_columns
from .world import World, build_world, draw_individual

SCHEMA_VERSION = 2  # 2: compact LIDAR scans (lidar/NNNNNN.npz); 1: structured .npy scans
RUN_FILE = ".avsim-run.json"
LOCK_FILE = ".avsim-lock"  # one writer per output folder (avsim.io.files.output_lock)
TMP_DIR = ".partial"
# (meta.json key, module, writer) for each sensor: the writers of avsim.sensors, each returning a SensorOutput
SENSORS = (("audio", "avsim.sensors.acoustics", "write_audio"),
           ("camera", "avsim.sensors.camera", "write_camera"),
           ("lidar", "avsim.sensors.lidar", "write_lidar"))


@dataclass(frozen=True)
class Request:
    """What the user asked for (validated)."""

    out: Path
    people: int
    minutes: float
    seed: int
    scene: SceneSpec
    concurrent: int = 1
    workers: int = 1
    ray: str | None = None  # a Ray cluster address, or "local" for a Ray instance on this machine

    @property
    def duration_s(self) -> float:
        return self.minutes * 60.0

    @property
    def sessions(self) -> list[list[int]]:
        """Person ids walking in each session."""
        k = self.concurrent
        return [list(range(i, min(i + k, self.people))) for i in range(0, self.people, k)]

    def identity(self) -> dict:
        """What must match for ``--resume`` to continue a run."""
        return {"avsim_version": __version__, "schema_version": SCHEMA_VERSION, "seed": self.seed,
                "people": self.people, "minutes": self.minutes, "concurrent": self.concurrent,
                "scene": self.scene.name, "scene_spec": self.scene.sections}


def session_name(i: int) -> str:
    return f"session_{i:03d}"


def make_request(out: str | Path, people: int, minutes: float, seed: int | None = None,
                 scene: str | Path | SceneSpec = "pedaware-lab", sets: list[str] | tuple[str, ...] = (), concurrent: int = 1,
                 workers: int = 1, ray: str | None = None, *, flags: bool = False) -> Request:
    """Validate arguments; raise :class:`ConfigError` naming the bad one: the parameter, or with ``flags``
    (the command line) its flag. ``scene``: a preset name, a TOML path or a :class:`SceneSpec`; ``sets``:
    ``--set`` strings applied to it."""
    def name(param: str) -> str:
        return f"--{param}" if flags else param

    if isinstance(people, bool) or not isinstance(people, int) or people < 1:
        raise ConfigError(f"{name('people')}: {people!r} must be a whole number >= 1")
    if isinstance(minutes, bool) or not isinstance(minutes, (int, float)) or not math.isfinite(minutes) \
            or minutes <= 0:
        raise ConfigError(f"{name('minutes')}: {minutes!r} must be a number > 0")
    if minutes * 60 < 2.0:
        raise ConfigError(f"{name('minutes')}: {minutes!r} is shorter than the 2 s minimum session")
    if minutes > 24 * 60:
        raise ConfigError(f"{name('minutes')}: {minutes!r} exceeds the 1440-minute maximum per session")
    if isinstance(concurrent, bool) or not isinstance(concurrent, int) or not 1 <= concurrent <= 8:
        raise ConfigError(f"{name('concurrent')}: {concurrent!r} must be a whole number in [1, 8]")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"{name('workers')}: {workers!r} must be a whole number >= 1")
    if seed is None:
        seed = draw_root_seed()
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
        raise ConfigError(f"{name('seed')}: {seed!r} must be a whole number in [0, 2**63)")
    if isinstance(scene, SceneSpec):
        spec = scene.with_overrides(list(sets)) if sets else scene
    else:
        spec = load_scene(str(scene), list(sets))
    # every session's config must build before anything is written
    for i in range(math.ceil(people / concurrent)):
        session_config(spec, seed, i)
    if ray is not None:
        try:
            import ray as _ray  # noqa: F401
        except ImportError:
            raise ConfigError(f"{name('ray')}: Ray is not installed; pip install 'avsim[ray]'") from None
    return Request(Path(out), people, float(minutes), seed, spec, concurrent, workers, ray)


def session_config(spec: SceneSpec, seed: int, session: int) -> SceneConfig:
    return spec.draw(stream(seed, "session", session, "config"))


def _rng_for(seed: int, session: int):
    return lambda name: stream(seed, "session", session, name)


def session_meta(world: World, persons: list[int]) -> dict:
    """meta.json before the sensors add theirs: the session, the room, and each sensor's calibration."""
    from .sensors import camera, lidar

    cfg = world.cfg
    return {
        "session": world.session, "seed": world.seed, "duration_s": world.duration_s,
        "avsim_version": __version__, "schema_version": SCHEMA_VERSION,
        "room": {"bounds_m": [list(b) for b in cfg.room.bounds_m],
                 "materials": {"walls": cfg.room.wall_material, "floor": cfg.room.floor_material,
                               "ceiling": cfg.room.ceiling_material},
                 "floor_surface": cfg.room.floor_surface, "rt60_s": None},
        "speed_of_sound_mps": cfg.audio.speed_of_sound_mps,
        "mics": {"positions_m": mic_positions(cfg).tolist(), "fs_hz": cfg.mics.fs_hz},
        "camera": camera.calibration(cfg),
        "lidar": lidar.calibration(cfg),
        "walkers": [{"walker": w.index, "person": persons[w.index], **w.individual.to_dict(),
                     "body": {k: v for k, v in vars(w.dims).items()}} for w in world.walkers],
        "config": cfg.to_dict(),
    }


def run_session(req: Request, index: int, report=None) -> dict:
    """Simulate and write session ``index`` (into a temporary folder, then renamed into place).

    ``report(index, sensor, fraction)``, if given, hears how far each sensor has come (0..1)."""
    persons = req.sessions[index]
    cfg = session_config(req.scene, req.seed, index)
    people = [draw_individual(p, cfg.walkers, stream(req.seed, "person", p, "body")) for p in persons]
    world = build_world(cfg, req.seed, index, people, req.duration_s)
    name = session_name(index)
    tmp = req.out / TMP_DIR / name
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    meta = session_meta(world, persons)
    write_csv(tmp / "trajectory.csv", trajectory_columns(world), {"t_s": "%.4f"})
    steps = footstep_columns(world)
    _, centres = sample_times(cfg, world.duration_s)
    only_samples = cfg.samples.sensors == "samples"
    selection = {"audio": {},
                 "camera": {"select": np.unique(nearest_frames(centres, cfg.camera.fps,
                                                               world.duration_s))} if only_samples else {},
                 "lidar": {"select": np.unique(covering_scans(centres, cfg.lidar.rate_hz,
                                                              world.duration_s))} if only_samples else {}}
    for key, module, func in SENSORS:
        if not getattr(cfg, key).enabled:
            continue
        writer = getattr(importlib.import_module(module), func)
        progress = (lambda done, total, key=key: report(index, key, done / max(total, 1))) if report else None
        out = writer(world, tmp, _rng_for(req.seed, index), progress=progress, **selection[key])
        steps.update(out.footstep_columns)
        meta["room"].update(out.room)
        meta[key] = {**meta.get(key, {}), **out.meta}  # after the calibration (camera, lidar)
    write_csv(tmp / "footsteps.csv", steps, footstep_formats(steps))
    audio = None
    if (tmp / "audio.wav").is_file():
        import soundfile

        audio, _ = soundfile.read(tmp / "audio.wav", dtype="int16", always_2d=True)
    write_csv(tmp / "samples.csv", sample_columns(world, audio, cfg.mics.fs_hz,
                                                  stream(req.seed, "session", index, "split")),
              SAMPLE_FORMATS)
    write_json(tmp / META, meta)
    final = req.out / name
    os.replace(tmp, final)
    # Hashed here, in the worker, while the files are still in the page cache (a 6-minute session is
    # ~7 GB: hashing every session at the end re-read them from disk, one after another).
    return {"id": name, "dir": name, "walkers": len(persons), "persons": persons,
            "duration_s": req.duration_s, "files": session_files(req.out, name)}


def session_files(out: Path, name: str) -> dict[str, str]:
    """sha256 of every file of session folder ``out / name``, keyed by its path in the dataset, sorted."""
    root = out / name
    paths = sorted(p for p in root.rglob("*") if p.is_file())
    return {p.relative_to(out).as_posix(): sha256(p) for p in paths}


# Bytes per pixel of a frame's files, a little above what the default scene writes (JPEG q90 ≈ 0.09,
# mask ≈ 0.011); only used to refuse a run that cannot fit on the disk.
_BYTES_PER_PX = {"jpg": 0.12, "png": 1.6, "mask": 0.02, "depth": 1.2}
_FILE_OVERHEAD = 1000  # headers of a small image file


def estimate_bytes(cfg: SceneConfig, duration_s: float) -> int:
    """Upper estimate of one session's files (audio, frames, masks, depth, scans; CSVs are small)."""
    total = 0.0
    _, centres = sample_times(cfg, duration_s)
    only_samples = cfg.samples.sensors == "samples"
    if cfg.audio.enabled:
        total += 2 * len(mic_positions(cfg)) * cfg.mics.fs_hz * duration_s  # int16 per mic
    cam = cfg.camera
    if cam.enabled:
        frames = (len(np.unique(nearest_frames(centres, cam.fps, duration_s))) if only_samples
                  else math.floor(duration_s * cam.fps + 1e-9))
        per_px = _BYTES_PER_PX[cam.image_format] + _BYTES_PER_PX["mask"]
        per_px += _BYTES_PER_PX["depth"] if cam.depth else 0.0
        files = 3 if cam.depth else 2
        total += frames * (cam.width_px * cam.height_px * per_px + files * _FILE_OVERHEAD)
    lid = cfg.lidar
    if lid.enabled:
        scans = (len(np.unique(covering_scans(centres, lid.rate_hz, duration_s))) if only_samples
                 else math.floor(duration_s * lid.rate_hz + 1e-9))
        # compact scans (avsim.io.scans): ≈ 1.5 bytes per beam and column with the default 2 cm range
        # noise (measured 97 kB per 64 × 1024 scan); the 2.2 here is an upper estimate
        total += scans * (lid.beams * lid.columns * 2.2 + 700)
    return int(total)


def check_free_space(req: Request, todo: list[int], overwrite: bool) -> None:
    """Refuse to start a run whose files would not fit on the output disk (with --overwrite, the old
    output's files count as free)."""
    need = sum(estimate_bytes(session_config(req.scene, req.seed, i), req.duration_s) for i in todo)
    parent = req.out
    while not parent.exists():
        parent = parent.parent
    free = shutil.disk_usage(parent).free
    if overwrite and req.out.is_dir():
        free += sum(p.stat().st_size for p in req.out.rglob("*") if p.is_file())
    if need > free:
        raise ConfigError(f"--out {req.out}: the run needs about {need / 1e9:.1f} GB and {parent} has "
                          f"{free / 1e9:.1f} GB free; free some space, write elsewhere, or write only "
                          "what the samples use (--set samples.sensors=samples)")


def prepare_output(req: Request, overwrite: bool, resume: bool) -> None:
    """Check the output folder (nothing is created until every check passes)."""
    out = req.out
    if overwrite and resume:
        raise ConfigError("--overwrite and --resume: choose one")
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a folder")
    parent = out if out.exists() else out.parent
    while not parent.exists():
        parent = parent.parent
    if not os.access(parent, os.W_OK):
        raise ConfigError(f"--out {out}: {parent} is not writable")
    if not out.exists() or not any(p.name != LOCK_FILE for p in out.iterdir()):
        return
    run_file = out / RUN_FILE
    if resume:
        if not run_file.is_file():
            raise ConfigError(f"--resume: {out} holds no avsim run to resume ({RUN_FILE} missing)")
        import json

        try:
            previous = json.loads(run_file.read_text())
        except (OSError, ValueError):
            raise ConfigError(f"--resume: {run_file} is unreadable") from None
        if previous != _jsonable(req.identity()):
            diff = sorted(k for k in req.identity() if previous.get(k) != _jsonable(req.identity()[k]))
            raise ConfigError(f"--resume: {out} was made with other settings ({', '.join(diff)}); "
                              "use the same --seed/--people/--minutes/--scene/--set/--concurrent, "
                              "or --overwrite")
        return
    if not overwrite:
        raise ConfigError(f"--out {out}: exists and is not empty; pass --overwrite to replace it or "
                          "--resume to continue it")
    if not (run_file.is_file() or (out / MANIFEST).is_file()):
        raise ConfigError(f"--overwrite: {out} does not look like an avsim output (no {RUN_FILE} or "
                          "dataset.json); refusing to delete it")


def _jsonable(obj):
    import json

    return json.loads(json.dumps(obj))


def manifest(req: Request, sessions: list[dict], command: str, files: dict[str, str]) -> dict:
    versions = {"python": sys.version.split()[0], "numpy": np.__version__}
    for mod in ("pyroomacoustics", "mujoco", "trimesh", "embreex", "soundfile", "PIL"):
        try:
            versions[mod] = importlib.import_module(mod).__version__
        except Exception:
            pass
    return {"schema_version": SCHEMA_VERSION, "avsim_version": __version__, "versions": versions,
            "seed": req.seed, "command": command, "people": req.people, "minutes": req.minutes,
            "concurrent": req.concurrent, "scene": req.scene.name,
            "scene_spec": req.scene.sections,
            "resolved_config": {s["id"]: session_config(req.scene, req.seed, i).to_dict()
                                for i, s in enumerate(sessions)},
            "sessions": sessions, "files": files}


def generate(req: Request, overwrite: bool = False, resume: bool = False, command: str = "",
             progress: bool = True) -> dict:
    """Write the whole dataset; returns the manifest (also written as ``dataset.json``). One process at
    a time writes a folder: a second one (generate, --resume) is refused with a ConfigError."""
    prepare_output(req, overwrite, resume)
    created = not req.out.exists()
    req.out.mkdir(parents=True, exist_ok=True)
    with output_lock(req.out / LOCK_FILE, f"--out {req.out}"):
        try:
            prepare_output(req, overwrite, resume)  # again, now that no other writer can change the folder
            return _generate(req, overwrite, resume, command, progress)
        except ConfigError:  # refused (e.g. no room on the disk): leave no folder this call made
            if created and [p.name for p in req.out.iterdir()] == [LOCK_FILE]:
                shutil.rmtree(req.out, ignore_errors=True)
            raise


def _generate(req: Request, overwrite: bool, resume: bool, command: str, progress: bool) -> dict:
    out = req.out
    n = len(req.sessions)
    # sessions to write: all of them, or with --resume those without a finished meta.json
    todo = [i for i in range(n) if not (resume and (out / session_name(i) / META).is_file())]
    check_free_space(req, todo, overwrite)
    if overwrite:
        for p in out.iterdir():  # everything but the lock this process holds
            if p.name == LOCK_FILE:
                continue
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
    write_json(out / RUN_FILE, req.identity())
    shutil.rmtree(out / TMP_DIR, ignore_errors=True)
    results: dict[int, dict] = {}
    for i in range(n):
        if i not in todo:
            results[i] = {"id": session_name(i), "dir": session_name(i),
                          "walkers": len(req.sessions[i]), "persons": req.sessions[i],
                          "duration_s": req.duration_s}
    with Progress(progress, req, todo) as bar:
        if req.ray is not None:
            results.update(_run_on_ray(req, todo, bar.finished))
        elif req.workers == 1 or len(todo) <= 1:
            for i in todo:
                results[i] = run_session(req, i, bar.report)
                bar.finished(i)
        else:
            results.update(_run_in_processes(req, todo, bar))
    shutil.rmtree(out / TMP_DIR, ignore_errors=True)
    files: dict[str, str] = {}
    for i in range(n):  # sessions finished by an earlier run (--resume) are hashed now
        files.update(results[i].pop("files", None) or session_files(out, results[i]["dir"]))
    data = manifest(req, [results[i] for i in range(n)], command, files)
    write_json(out / MANIFEST, data)
    return data


def _run_in_processes(req: Request, todo: list[int], bar: Progress) -> dict[int, dict]:
    """Sessions in worker processes; their sensors' progress comes back through a queue."""
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, wait

    out = {}
    with (mp.Manager() if bar.enabled else contextlib.nullcontext()) as manager, \
            ProcessPoolExecutor(max_workers=min(req.workers, len(todo))) as pool:
        queue = manager.Queue() if manager is not None else None
        futures = {pool.submit(run_session, req, i, _Reporter(queue) if queue else None): i for i in todo}
        pending = set(futures)
        while pending:
            done, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
            while queue is not None and not queue.empty():
                bar.report(*queue.get())
            for fut in done:
                out[futures[fut]] = fut.result()
                bar.finished(futures[fut])
    return out


class _Reporter:
    """A worker's side of the progress queue (picklable; at most four messages a second per sensor)."""

    def __init__(self, queue):
        self.queue, self.last = queue, {}

    def __call__(self, index: int, sensor: str, fraction: float) -> None:
        now = time.monotonic()
        if fraction >= 1.0 or now - self.last.get(sensor, -1.0) >= 0.25:
            self.last[sensor] = now
            self.queue.put((index, sensor, fraction))


def _run_on_ray(req: Request, todo: list[int], advance) -> dict[int, dict]:
    """Run sessions as Ray tasks (one CPU each). Workers write into ``req.out`` directly, so on a
    cluster it must be storage that every node mounts at the same path."""
    import ray

    started = not ray.is_initialized()
    if started:
        if req.ray == "local":
            ray.init(num_cpus=req.workers, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=req.ray, log_to_driver=False)
    try:
        task = ray.remote(num_cpus=1)(run_session)
        pending = {task.remote(req, i): i for i in todo}
        out = {}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            i = pending.pop(done[0])
            out[i] = ray.get(done[0])
            if not (req.out / session_name(i) / META).is_file():
                raise ConfigError(f"--ray: session {i} finished on a node whose {req.out} is not this "
                                  "machine's; the output must be on storage shared by every node")
            advance(i)
        return out
    finally:
        if started:
            ray.shutdown()


class Progress:
    """One rich bar for the whole job, in simulated seconds: each session's duration once per sensor it
    renders, advancing as each sensor of each worker renders (the ETA comes from the measured rate).
    Silent when disabled."""

    def __init__(self, enabled: bool, req: Request, todo: list[int]):
        self.enabled, self.duration = enabled, req.duration_s
        self.sensors = {i: [k for k, _, _ in SENSORS if getattr(session_config(req.scene, req.seed, i), k).enabled]
                        for i in todo}
        self.total = sum(max(1, len(v)) for v in self.sensors.values()) * self.duration
        self.fraction: dict[tuple[int, str], float] = {}
        self.sessions_done, self.n = 0, len(todo)

    def __enter__(self) -> Self:
        if self.enabled:
            from .progress import rich_bar

            self.bar = rich_bar("simulated s")
            self.bar.start()
            self.task = self.bar.add_task(self._label(), total=self.total)
        return self

    def _label(self) -> str:
        return f"sessions {self.sessions_done}/{self.n}"

    def _update(self) -> None:
        if self.enabled:
            done = sum(min(f, 1.0) for f in self.fraction.values()) * self.duration
            self.bar.update(self.task, completed=done, description=self._label())

    def report(self, index: int, sensor: str, fraction: float) -> None:
        self.fraction[(index, sensor)] = max(fraction, self.fraction.get((index, sensor), 0.0))
        self._update()

    def finished(self, index: int) -> None:
        for k in self.sensors.get(index) or ["labels"]:
            self.fraction[(index, k)] = 1.0
        self.sessions_done += 1
        self._update()

    def __exit__(self, *exc):
        if self.enabled:
            self.bar.stop()
        return False
