"""The ``avsim`` command: a thin layer over the package's functions."""

from __future__ import annotations

import argparse
import contextlib
import os
import shlex
import sys
from pathlib import Path

from .config import ConfigError, list_presets
from .dataset import MANIFEST


def _generate(args: argparse.Namespace) -> int:
    from .generate import generate, make_request

    req = make_request(args.out, args.people, args.minutes, args.seed, args.scene, args.set,
                       args.concurrent, args.workers, args.ray, flags=True)
    command = "avsim " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    data = generate(req, overwrite=args.overwrite, resume=args.resume, command=command,
                    progress=not args.quiet)
    total = sum(s["duration_s"] for s in data["sessions"])
    print(f"wrote {len(data['sessions'])} sessions ({total:.0f} s simulated) to {req.out} "
          f"(seed {req.seed})")
    return 0


def _add_generate(sub) -> None:
    g = sub.add_parser("generate", help="simulate sessions and write a dataset")
    g.add_argument("--people", type=int, default=9, help="distinct individuals (default 9)")
    g.add_argument("--minutes", type=float, default=6.0, help="minutes per session (default 6)")
    g.add_argument("--out", default="out", help="output folder (default ./out)")
    g.add_argument("--seed", type=int, default=None, help="root seed (drawn and recorded if omitted)")
    g.add_argument("--scene", default="pedaware-lab",
                   help="preset name (see `avsim scenes`) or a path to a .toml scene")
    g.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="override one config field (repeatable)")
    g.add_argument("--workers", type=int, default=1, help="parallel local processes")
    g.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="run sessions on a Ray cluster (or 'local'); the output folder must be shared")
    g.add_argument("--concurrent", type=int, default=1,
                   help="people walking at once in each session (default 1, as in the paper)")
    g.add_argument("--overwrite", action="store_true", help="replace an existing output")
    g.add_argument("--resume", action="store_true", help="continue an interrupted run")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.set_defaults(func=_generate)


def _preview(args: argparse.Namespace) -> int:
    from .preview import preview

    out = Path(args.out) if args.out else None
    for path in preview(Path(args.dir), out):
        print(path)
    if args.html:
        from .preview.report import html_report

        print(html_report(Path(args.dir), out / "report.html" if out else None))
    return 0


def _add_preview(sub) -> None:
    v = sub.add_parser("preview", help="draw pictures of a generated dataset")
    v.add_argument("dir", help="dataset folder (or one session folder)")
    v.add_argument("--out", default=None, help="where the PNGs go (default DIR/preview)")
    v.add_argument("--html", action="store_true",
                   help="also write one self-contained HTML page (maps, frames, scans, audio, TDOA)")
    v.set_defaults(func=_preview)


def _footsteps(args: argparse.Namespace) -> int:
    from .sensors.acoustics.gallery import write_gallery

    summary = write_gallery(Path(args.out), args.preset or None, level_db=args.level_db, seed=args.seed,
                            overwrite=args.overwrite)
    for name, p in summary["presets"].items():
        print(f"{args.out}/{p['file']}  heel {p['level_db_spl']['heel']:.1f} dB SPL at 1 m, "
              f"forefoot {p['level_db_spl']['toe']:.1f}")
    print(f"{args.out}/spectra.png, {args.out}/footsteps.json")
    return 0


@contextlib.contextmanager
def _bar(label: str, unit: str, enabled: bool):
    """A rich progress bar with its ETA, as a ``progress(done, total)`` callback (None when disabled)."""
    if not enabled:
        yield None
        return
    from .progress import rich_bar

    with rich_bar(unit) as bar:
        task = bar.add_task(label, total=0)
        yield lambda done, total: bar.update(task, completed=done, total=total)
        bar.update(task, completed=bar.tasks[0].total)  # finished: the last item ends before the total


def _add_footsteps(sub) -> None:
    f = sub.add_parser("footsteps", help="the footstep gallery: each preset's dry steps as WAV, its octave spectra")
    f.add_argument("--out", required=True, help="output folder")
    f.add_argument("--preset", action="append", default=[], metavar="FOOTWEAR_FLOOR",
                   help="e.g. sneaker_wood (repeatable; default: all nine)")
    f.add_argument("--level-db", type=float, default=62.0, help="heel level, dB SPL at 1 m (default 62)")
    f.add_argument("--seed", type=int, default=0)
    f.add_argument("--overwrite", action="store_true", help="replace an earlier gallery in --out")
    f.set_defaults(func=_footsteps)


def _verify(args: argparse.Namespace) -> int:
    from .io.verify import verify

    if not (Path(args.dir) / MANIFEST).is_file():
        raise ConfigError(f"{args.dir}: not an avsim dataset (no dataset.json)")
    with _bar("verify", "files", not args.quiet) as progress:
        problems = verify(Path(args.dir), progress)
    for p in problems:
        print(f"FAIL {p}", file=sys.stderr)
    if problems:
        print(f"avsim verify: {len(problems)} problem(s) in {args.dir}", file=sys.stderr)
        return 1
    print(f"avsim verify: {args.dir} is intact")
    return 0


def _add_verify(sub) -> None:
    c = sub.add_parser("verify", help="check a dataset's files, checksums, shapes and cross-references")
    c.add_argument("dir")
    c.add_argument("--quiet", action="store_true", help="no progress bar")
    c.set_defaults(func=_verify)


def _export(args: argparse.Namespace) -> int:
    import importlib

    module, func = EXPORTERS[args.format]
    exporter = getattr(importlib.import_module(module), func)
    kwargs = {}
    if args.format == "rosbag":
        kwargs = {"fmt": args.bag_format, "images": args.images, "overwrite": args.overwrite,
                  "avsim_meta": not args.no_session_meta, "distro": args.distro}
    elif args.format == "avpedaware":
        kwargs = {"overwrite": args.overwrite, "label": args.label, "clip_s": args.clip_s, "clouds": args.clouds}
    else:
        kwargs = {"enclose_returns": not args.tight_boxes}
    with _bar(f"export {args.format}", "simulated s", not args.quiet) as progress:
        exporter(Path(args.dir), Path(args.out), progress=progress, **kwargs)
    print(f"exported {args.dir} as {args.format} to {args.out}")
    return 0


EXPORTERS = {"kitti": ("avsim.io.kitti", "export_kitti"),
             "openpcdet": ("avsim.io.openpcdet", "export_openpcdet"),
             "rosbag": ("avsim.io.ros", "export_rosbag"),
             "avpedaware": ("avsim.io.avpedaware", "export_avpedaware")}


def _add_export(sub) -> None:
    from .io.ros.export import ROS2_DISTROS

    e = sub.add_parser("export", help="write a dataset in another layout")
    e.add_argument("format", choices=sorted(EXPORTERS))
    e.add_argument("dir", help="avsim dataset folder")
    e.add_argument("out", help="output folder")
    e.add_argument("--format", dest="bag_format", choices=("ros1", "ros2"), default="ros2",
                   help="rosbag only: ROS 1 .bag or ROS 2 MCAP (default ros2)")
    e.add_argument("--distro", choices=tuple(ROS2_DISTROS), default=None,
                   help="rosbag --format ros2 only: the oldest ROS 2 distro whose rosbag2 must read the bags: humble "
                        "(default; metadata version 8, read by Humble and later) or jazzy (version 9, Jazzy's own)")
    e.add_argument("--images", choices=("both", "raw", "compressed"), default="both",
                   help="rosbag only: sensor_msgs/Image, CompressedImage (the JPEG bytes), or both")
    e.add_argument("--overwrite", action="store_true", help="replace an existing output")
    e.add_argument("--no-session-meta", action="store_true",
                   help="rosbag only: leave out /avsim/session_meta (the simulator's config and truth), so the "
                        "bag holds only what a real rig records (for avsim fit's recovery check)")
    e.add_argument("--tight-boxes", action="store_true",
                   help="kitti/openpcdet: label the trajectory's tight boxes (default: each grown just enough "
                        "to hold its walker's returns; boxes.csv keeps both)")
    e.add_argument("--label", choices=("pedestrian", "tight"), default="pedestrian",
                   help="avpedaware only: the box in gt/ — pedestrian (pelvis-centred, slowly changing size; "
                        "what avsim train learns) or tight (the body's instantaneous box)")
    e.add_argument("--clip-s", type=float, default=None,
                   help="avpedaware only: audio clip length, centred on each sample (default: the whole 0.4 s "
                        "segment; 0.2 = the released data's clips)")
    e.add_argument("--clouds", choices=("grid", "returns"), default="grid",
                   help="avpedaware only: LIDAR .bin files hold the whole organised scan, no returns as zeros "
                        "(grid: one size, as the released data), or the returns only")
    e.add_argument("--quiet", action="store_true", help="no progress bar")
    e.set_defaults(func=_export)


def _ingest(args: argparse.Namespace) -> int:
    from .io.ros import ingest

    topics = {}
    for text in args.topic:
        role, sep, name = text.partition("=")
        if not sep:
            raise ConfigError(f"--topic {text!r}: expected ROLE=NAME (roles: audio, audio_info, image, "
                              "compressed, camera_info, points, tf_static, tf, meta)")
        topics[role] = name
    require = tuple(r for r in args.require.split(",") if r)
    data = ingest(Path(args.bag), Path(args.out), topics=topics or None, require=require,
                  images=args.images, overwrite=args.overwrite)
    print(f"ingested {args.bag} into {args.out} ({len(data.get('sessions', []))} session)")
    return 0


def _add_ingest(sub) -> None:
    i = sub.add_parser("ingest", help="turn a rig bag (real or exported) into an avsim dataset")
    i.add_argument("bag", help="ROS 1 .bag file or ROS 2 bag folder")
    i.add_argument("out", help="output dataset folder")
    i.add_argument("--require", default="audio,camera,lidar",
                   help="streams that must be present (comma-separated; default all three)")
    i.add_argument("--topic", action="append", default=[], metavar="ROLE=NAME",
                   help="topic for a role when it differs from the rig's (repeatable)")
    i.add_argument("--images", choices=("auto", "raw", "compressed"), default="auto")
    i.add_argument("--overwrite", action="store_true")
    i.set_defaults(func=_ingest)


def _rir(args: argparse.Namespace) -> int:
    from .config import load_scene
    from .rng import stream
    from .sensors.acoustics import write_rir

    cfg = load_scene(args.scene, args.set).draw(stream(args.seed, "session", 0, "config"))
    try:
        meta = write_rir(cfg, args.source, Path(args.out))
    except ValueError as exc:  # the source is outside the room
        raise ConfigError(str(exc)) from None
    rt = meta.get("rt60_s", {})
    print(f"wrote {args.out}: 4-channel RIR at {args.source} m"
          + (f", broadband T30 {rt['broadband_t30_s']:.2f} s" if "broadband_t30_s" in rt else ""))
    return 0


def _add_rir(sub) -> None:
    r = sub.add_parser("rir", help="write the engine's room impulse response (one channel per mic) at a point")
    r.add_argument("--scene", default="pedaware-lab")
    r.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE")
    r.add_argument("--seed", type=int, default=0, help="draws a randomized scene (default 0)")
    r.add_argument("--source", type=float, nargs=3, required=True, metavar=("X", "Y", "Z"),
                   help="source position, m, world frame")
    r.add_argument("--out", required=True, help="output WAV (one float channel per mic)")
    r.set_defaults(func=_rir)


def _add_workers(parser, what: str) -> None:
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    parser.add_argument("--workers", type=_positive_int, default=cpus, help=f"{what}; default: the CPUs ({cpus})")


def _positive_int(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number >= 1")
    return n


def _label(args: argparse.Namespace) -> int:
    from .teacher import check_copy_target, evaluate_teacher, label_dataset, teacher_copy

    if args.copy_to:  # check the target before the (long) labelling
        check_copy_target(Path(args.dir), Path(args.copy_to), args.overwrite)
    label_dataset(Path(args.dir), workers=args.workers)
    print(f"teacher labels written into {args.dir} (teacher.csv, teacher_masks/ per session)")
    if args.copy_to:
        counts = teacher_copy(Path(args.dir), Path(args.copy_to), overwrite=args.overwrite)
        print(f"teacher-labelled copy for avsim train in {args.copy_to}: {counts['kept_teacher']} samples "
              "with a teacher box")
    if args.evaluate:
        import json

        print(json.dumps(evaluate_teacher(Path(args.dir)), indent=1))
    return 0


def _add_label(sub) -> None:
    lb = sub.add_parser("label", help="LIDAR-teacher labels (box, in-view D, mask S) for a dataset")
    lb.add_argument("dir", help="dataset folder (ingested real data, or generated)")
    lb.add_argument("--evaluate", action="store_true",
                    help="also compare the teacher with the exact labels (simulated data)")
    lb.add_argument("--copy-to", default=None, metavar="OUT",
                    help="also write a copy (hard links) whose samples carry the teacher's labels, for avsim train")
    lb.add_argument("--overwrite", action="store_true", help="replace an earlier --copy-to folder")
    _add_workers(lb, "processes that read and cluster the scans (the same labels whatever the number)")
    lb.set_defaults(func=_label)


def _fit(args: argparse.Namespace) -> int:
    from .fit.report import write_report
    from .fit.reverb import parse_t30
    from .fit.twin import fit_dataset, scene_toml
    from .io.files import write_text

    out = Path(args.out)
    if out.suffix != ".toml":
        raise ConfigError(f"--out: {out} must be a .toml file (the scene preset)")
    if out.exists() and not args.overwrite:
        raise ConfigError(f"--out: {out} exists; pass --overwrite to replace it")
    if not 60.0 <= args.full_scale_db_spl <= 160.0:
        raise ConfigError(f"--full-scale-db-spl: {args.full_scale_db_spl} is outside 60 … 160")
    t30 = parse_t30(args.t30) if args.t30 is not None else None
    with _bar("fit", "sessions", not args.quiet) as progress:
        fit = fit_dataset(Path(args.dir), full_scale_db_spl=args.full_scale_db_spl,
                          run_teacher=not args.no_teacher, t30=t30, progress=progress, workers=args.workers)
    text = scene_toml(fit, args.name or out.stem, str(args.dir), spread=args.spread)
    from .config import load_scene

    tmp = out.with_name(f".{out.stem}.fitting.toml")
    try:
        write_text(tmp, text)
        load_scene(str(tmp))  # the preset must load as any other before it replaces --out
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    print(f"wrote {out}: {sum(len(v) for v in fit['scene'].values())} fitted values from {fit['sessions']} "
          f"session(s); not fitted: {len(fit['not_fitted'])} (see the file's header)")
    if args.report:
        written = write_report(fit, Path(args.report), text)
        print(f"report: {written[0]}")
    return 0


def _add_fit(sub) -> None:
    ft = sub.add_parser("fit", help="write a scene preset that imitates a recorded room (LIDAR, audio, camera)")
    ft.add_argument("dir", help="dataset folder: an ingested recording (or a simulated one)")
    ft.add_argument("--out", required=True, help="the scene preset to write (.toml; extends pedaware-lab)")
    ft.add_argument("--report", default=None, metavar="DIR", help="also write fit.md, fit.json and pictures here")
    ft.add_argument("--name", default=None, help="the preset's name (default: --out's file name)")
    ft.add_argument("--full-scale-db-spl", type=float, default=110.0,
                    help="the level of the audio's full scale, dB SPL (the simulator's 110 unless the rig is "
                         "calibrated otherwise)")
    ft.add_argument("--no-teacher", action="store_true",
                    help="do not run the LIDAR teacher when a session has no teacher.csv (no walking speeds)")
    ft.add_argument("--spread", action="store_true",
                    help="write each measured number as a range around it (twice the sessions' spread, at least "
                         "about twice the fit's worst error on simulated rooms), so each generated session is "
                         "another twin")
    ft.add_argument("--t30", default=None, metavar="BAND=S,...",
                    help="the room's measured reverberation time per octave band (e.g. 250=0.62,1000=0.55,"
                         "4000=0.48; bands 125 … 8000 Hz): the twin's room.band_absorption makes the engine ring "
                         "as long in the fitted room")
    ft.add_argument("--overwrite", action="store_true", help="replace --out")
    ft.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_workers(ft, "processes for the parts of the fit that run apart (the same fit whatever the number)")
    ft.set_defaults(func=_fit)


def _scenes(args: argparse.Namespace) -> int:
    from .config import load_scene

    for name in list_presets():
        spec = load_scene(name)
        first = spec.description.strip().splitlines()[0] if spec.description.strip() else ""
        print(f"{name:20s} {'(randomized) ' if spec.is_random else ''}{first}")
    return 0


def _add_scenes(sub) -> None:
    s = sub.add_parser("scenes", help="list the scene presets")
    s.set_defaults(func=_scenes)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="avsim", description="Simulate the AV-PedAware rig (a 4-mic cross or any mic array, RGB camera, 64-beam LIDAR) watching people walk; write exact labels; train and evaluate the audio-visual student.")
    from . import __version__

    p.add_argument("--version", action="version", version=f"avsim {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    from .train.cli import add_parsers as add_train_parsers

    for add in (_add_generate, _add_preview, _add_verify, _add_export, _add_ingest, _add_fit, _add_rir, _add_label,
                add_train_parsers, _add_footsteps, _add_scenes):  # each command's flags beside its handler
        add(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"avsim {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"avsim {args.command}: interrupted{_KEPT if args.command == 'generate' else ''}", file=sys.stderr)
        return 130
    except OSError as exc:  # e.g. the disk filled up: what finished is kept, the rest is redone on --resume
        print(f"avsim {args.command}: error: {exc.strerror or exc} ({exc.filename or 'output'})"
              f"{_KEPT if args.command == 'generate' else ''}", file=sys.stderr)
        return 1


#: What an interrupted or failed ``avsim generate`` keeps.
_KEPT = "; finished sessions are kept (generate --resume continues)"


if __name__ == "__main__":
    sys.exit(main())
