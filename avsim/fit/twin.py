"""Fit a scene preset to a recording: each session measured, the sessions combined, the preset written.

Only what a rig records is read: the LIDAR's points, the audio samples, the camera frames, the TF tree
(as ingest put it in meta.json: ``lidar.world_from_lidar``, ``mics.positions_m``,
``camera.world_from_camera``) and the LIDAR teacher's boxes (``teacher.csv``, or the teacher run in
memory). A simulated dataset's ``config`` and ``audio`` truths are never looked at; the recovery table
(:mod:`avsim.fit.recovery`) compares with them afterwards. Where a measurement is not yet the simulator's
number, the simulator calibrates it in the twin so far (:mod:`avsim.fit.fitted`): short simulated sessions
for the footstep levels, the preset and the noise slope (:mod:`avsim.fit.steps`), one walker of known gait
for the cruise speed, height and step length (:mod:`avsim.fit.people`), renders for the exposure and the
surfaces' colours (:mod:`avsim.fit.camera`, :mod:`avsim.fit.look`) and the sensor's noise
(:mod:`avsim.fit.sensor`), the engine's impulse response for the
absorption of a measured T30 (:mod:`avsim.fit.reverb`) or, without one, the materials whose engine rings as
the recorded steps do (:mod:`avsim.fit.decay`). The furniture is read off the LIDAR's empty room
(:mod:`avsim.fit.furniture`).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from avsim.config import ConfigError
from avsim.io.files import read_csv

from .audio import fit_audio
from .camera import combine_exposure, combine_lens, combine_look
from .camera import lens as camera_lens
from .fitted import (
    BASE_PRESET,
    Fitted,
    base_config,
    field_bounds,
    median_or_none,
    spread,
    twin_config,
    twin_so_far,
)
from .furniture import combine_furniture, find_furniture
from .look import median_image
from .people import combine_gait, combine_pauses, fit_lighting, fit_people
from .room import background_points, fit_room
from .sensor import combine_noise, session_noise
from .steps import measure_session


def _yaw_deg(T: np.ndarray) -> float:
    T = np.asarray(T, float)
    return float(np.degrees(math.atan2(T[1, 0], T[0, 0])))


def fit_session(session, *, full_scale_db_spl: float = 110.0, run_teacher: bool = True, workers: int = 1) -> dict:
    """One session's measurements; ``notes`` says what could not be measured and why. ``workers``: processes
    for the teacher's scans."""
    meta = session.meta
    out: dict = {"session": session.id, "duration_s": session.duration_s, "notes": []}
    lid = meta.get("lidar") or {}
    if lid.get("world_from_lidar") is not None and len(session.scans.get("scan", [])):
        try:
            pts, n = background_points(session)
            room = fit_room(pts, n)
            out["room"] = {"yaw_deg": room.yaw_deg, "length_x_m": room.length_x_m, "width_y_m": room.width_y_m,
                           "centre_from_lidar_m": list(room.centre_xy_m), "floor_below_lidar_m": room.floor_m,
                           "ceiling_above_lidar_m": room.ceiling_m, "height_z_m": room.height_z_m,
                           "walls_m": [room.x_min_m, room.x_max_m, room.y_min_m, room.y_max_m],
                           "wall_points": list(room.wall_points), "wall_rms_m": list(room.wall_rms_m),
                           "floor_points": room.floor_points, "ceiling_points": room.ceiling_points,
                           "scans_used": room.scans_used}
            out["background_xy"] = pts[::7, :2].tolist()  # for the report's picture only
            floor = room.floor_m if room.floor_m is not None else float(np.asarray(lid["world_from_lidar"])[2, 3])
            alt = lid.get("beam_altitude_deg")
            up = float(np.nanmax(alt)) if isinstance(alt, list) and alt else 22.5
            out["furniture"] = find_furniture(pts, room, floor, up)
        except ValueError as exc:
            out["notes"].append(f"room: not fitted ({exc})")
    else:
        out["notes"].append("room: not fitted (no LIDAR scans)")
    audio_file = session.dir / "audio.wav"
    if audio_file.is_file():
        x, fs = session.audio()
        try:
            out["audio"] = fit_audio(x, fs, full_scale_db_spl)
        except ValueError as exc:
            out["notes"].append(f"audio: not fitted ({exc})")
    else:
        out["notes"].append("audio: not fitted (no audio.wav)")
    teacher_csv = session.dir / "teacher.csv"
    cols = None
    if teacher_csv.is_file():
        cols, out["people_source"] = read_csv(teacher_csv), "teacher.csv"
    elif run_teacher and "room" in out and session.samples:
        from avsim.teacher import label_session

        cols, _ = label_session(session, workers=workers)
        out["people_source"] = "the LIDAR teacher, run by fit"
    if cols is not None:
        out["people"] = fit_people(cols)
        if "audio" in out:
            t_det, xy_det = _teacher_world_xy(session, cols)
            out["steps"] = measure_session(x, fs, out["audio"], t_det, xy_det, np.asarray(meta["mics"]["positions_m"]))
            if out["steps"]["level_db"] is None:
                out["notes"].append(f"footsteps: too few steps with a teacher track ({out['steps']['steps']})")
            out["decay"] = _decay(x, fs, out["audio"], t_det, xy_det, meta)
    else:
        out["notes"].append("people: not fitted (no teacher labels and no LIDAR samples to label)")
    if len(session.frames.get("frame", [])):
        out["camera"] = {**fit_lighting(session), "noise": session_noise(session)}
        if out["camera"]["lighting"] == "normal":
            out["camera"]["median_image"] = median_image(session)
    else:
        out["notes"].append("camera: lighting not fitted (no frames)")
    out["tf"] = _tf(meta)
    lens = camera_lens(meta)
    if lens is not None:
        out["lens"] = lens
    else:
        out["notes"].append("camera: no CameraInfo (K) in the session meta: field of view and lens not fitted")
    return out


def _teacher_world_xy(session, cols: dict) -> tuple[np.ndarray, np.ndarray]:
    """The teacher's detections: their sample times and floor positions, turned from the LIDAR frame into the
    world's with the bag's TF."""
    from avsim.geometry import transform

    det = np.asarray(cols["det"], int) >= 0
    xyz = np.stack([np.asarray(cols[k], float)[det] for k in ("x", "y", "z")], 1)
    world = transform(np.asarray(session.meta["lidar"]["world_from_lidar"], float), xyz)
    return np.asarray(cols["t_center_s"], float)[det], world[:, :2]


def _decay(x: np.ndarray, fs: int, audio_fit: dict, t_det, xy_det, meta: dict) -> dict:
    """The step envelope (:func:`avsim.fit.decay.step_envelopes`) at the array's step peaks with a teacher
    track, over the healthy mics, and those mics' places."""
    from .decay import step_envelopes
    from .steps import track_xy

    t = np.asarray(audio_fit["step_times_s"], float)
    healthy = [i for i, g in enumerate(audio_fit["gain_db"]) if g is not None]
    out = step_envelopes(x, fs, t, track_xy(t_det, xy_det, t), healthy)
    out["mics_m"] = np.asarray(meta["mics"]["positions_m"], float)[healthy].tolist()
    return out


def _tf(meta: dict) -> dict:
    """The sensors' heights and yaws in the bag's world frame (TF), relative to the LIDAR's."""
    out: dict = {}
    lid = (meta.get("lidar") or {}).get("world_from_lidar")
    if lid is None:
        return out
    L = np.asarray(lid, float)
    out["lidar_z_m"] = float(L[2, 3])
    out["lidar_xy_m"] = [float(L[0, 3]), float(L[1, 3])]
    out["lidar_yaw_deg"] = _yaw_deg(L)
    mics = (meta.get("mics") or {}).get("positions_m")
    if mics:
        P = np.asarray(mics, float)
        out["mics_z_m"] = float(P[:, 2].mean())
        if len(P) >= 2:  # the array's yaw: mic 0's bearing from the array's centre (the base preset's cross)
            d = P[0, :2] - P[:, :2].mean(0)
            out["mics_yaw_deg"] = float(np.degrees(math.atan2(d[1], d[0])))
    cam = (meta.get("camera") or {}).get("world_from_camera")
    if cam is not None:
        C = np.asarray(cam, float)
        out["camera_z_m"] = float(C[2, 3])
        out["camera_xy_m"] = [float(C[0, 3]), float(C[1, 3])]
        fwd = C[:3, 2]  # the optical axis (OpenCV z)
        out["camera_yaw_deg"] = float(np.degrees(math.atan2(fwd[1], fwd[0])))
        up = L[:3, :3].T @ fwd  # its elevation above the LIDAR's horizontal plane (the fitted floor's)
        out["camera_pitch_deg"] = float(np.degrees(math.asin(np.clip(up[2], -1.0, 1.0))))
    return out


#: The simulator keeps walkers this far from the walls' margin and the rig's keep-out (config/checks.py).
MIN_CORRIDOR_M = 0.3


def _walker_corridor(room: dict, put, unc: dict) -> None:
    """Narrow the base preset's wall margin when the measured room (at the near end of its spread, with
    ``--spread``) leaves walkers less than the simulator's corridor around the rig (the AV-PedAware lab
    itself is exactly at the limit)."""

    w = base_config().walkers

    def u(f):
        return unc.get(f"room.{f}", 0.0)

    nearest = min((room["length_x_m"] - u("length_x_m")) / 2 - abs(room["center_x_m"]) - u("center_x_m"),
                  (room["width_y_m"] - u("width_y_m")) / 2 - abs(room["center_y_m"]) - u("center_y_m"))
    if nearest - w.wall_margin_m - w.rig_keepout_radius_m >= MIN_CORRIDOR_M:
        return
    margin = math.floor((nearest - w.rig_keepout_radius_m - MIN_CORRIDOR_M) * 1000) / 1000
    if margin >= 0.2:
        put("walkers", "wall_margin_m", margin, f"narrowed from {w.wall_margin_m} m so that walkers can circle "
            f"the rig in the measured room (its nearest wall {nearest:.3f} m from the rig axis)")


def combine(sessions: list[dict], t30: dict[float, float] | None = None, workers: int = 1) -> dict:
    """The scene's values from every session's measurements (and the room's measured ``t30``, {band Hz: s};
    ``workers``: processes for the calibrations that run apart):
    {"scene": {section: {field: value}}, "evidence": {"section.field": text}, "spread": {"section.field":
    half-width}, "not_fitted": [text]}."""
    fit = Fitted()
    _combine_geometry(fit, sessions)
    combine_lens(fit, sessions)
    _combine_audio(fit, sessions)
    _combine_people(fit, sessions)
    if t30:
        _combine_t30(fit, t30)
    _combine_presets(fit, sessions, workers)
    if not t30:
        _combine_decay(fit, sessions)  # its model's heels are the fitted footwear's
    _combine_levels(fit, sessions)
    combine_exposure(fit, sessions)  # first at the base's look, so that the look's renders are exposed alike
    combine_look(fit, sessions)
    combine_exposure(fit, sessions)  # then the level of the twin with its surfaces' colours
    combine_noise(fit, sessions)  # the noise of those colours at that level (JPEG mixes the channels)
    return {"sessions": len(sessions), "scene": fit.scene, "evidence": fit.why, "spread": fit.unc,
            "not_fitted": fit.missing}


def _combine_geometry(fit: Fitted, sessions: list[dict]) -> None:
    """The room's walls, floor and ceiling, the LIDAR's yaw and height, the other sensors' through the TF."""
    put, missing = fit.put, fit.missing
    rooms = [s["room"] for s in sessions if "room" in s]
    tf: dict = next((s["tf"] for s in sessions if s.get("tf")), {})
    if not rooms:
        missing.append("room, lidar: no session had LIDAR walls to fit")
        return
    for f in ("length_x_m", "width_y_m"):
        put("room", f, round(float(np.median([r[f] for r in rooms])), 3) + 0.0,
            f"LIDAR walls, median of {len(rooms)} session(s)", spread([r[f] for r in rooms], "m"))
    cx = float(np.median([r["centre_from_lidar_m"][0] for r in rooms])) + tf.get("lidar_xy_m", [0, 0])[0]
    cy = float(np.median([r["centre_from_lidar_m"][1] for r in rooms])) + tf.get("lidar_xy_m", [0, 0])[1]
    for f, v, k in (("center_x_m", cx, 0), ("center_y_m", cy, 1)):
        put("room", f, round(v, 3) + 0.0, "LIDAR walls: the room's centre from the rig axis",
            spread([r["centre_from_lidar_m"][k] for r in rooms], "m"))
    _walker_corridor(fit.scene["room"], put, fit.unc)
    combine_furniture(fit, sessions, tf)
    yaw = float(np.median([r["yaw_deg"] for r in rooms]))
    put("lidar", "yaw_deg", round(yaw, 2), "LIDAR walls: the turn that lines them up with the room",
        spread([r["yaw_deg"] for r in rooms], "deg"))
    floor = median_or_none(r["floor_below_lidar_m"] for r in rooms)
    lidar_h: float | None
    if floor is not None:
        put("lidar", "height_m", round(floor, 3), "LIDAR floor returns",
            spread([r["floor_below_lidar_m"] for r in rooms], "m"))
        lidar_h, h_src = floor, "measured"
    else:
        lidar_h, h_src = tf.get("lidar_z_m"), "TF"
        missing.append("lidar.height_m: the floor is not in the LIDAR's view (its beams end on the walls); "
                       "the sensors' heights are the bag's TF")
    height = median_or_none(r["height_z_m"] for r in rooms)
    if height is not None:
        put("room", "height_z_m", round(height, 3), "LIDAR floor and ceiling returns",
            spread([r["height_z_m"] for r in rooms], "m"))
    else:
        missing.append("room.height_z_m: the LIDAR sees the floor and the ceiling only in rooms wider than "
                       "its vertical field of view reaches; the base preset's height is kept")
    if lidar_h is not None and "lidar_z_m" in tf:
        for sec in ("mics", "camera"):
            if f"{sec}_z_m" in tf:
                put(sec, "height_m", round(lidar_h + tf[f"{sec}_z_m"] - tf["lidar_z_m"], 3),
                    ("LIDAR floor" if h_src == "measured" else "the bag's TF") + " + the TF offset from the LIDAR",
                    spread([], "m"))
    for sec in ("mics", "camera"):
        if f"{sec}_yaw_deg" in tf and "lidar_yaw_deg" in tf:
            rel = (tf[f"{sec}_yaw_deg"] - tf["lidar_yaw_deg"] + 180) % 360 - 180
            put(sec, "yaw_deg", round(yaw + rel, 2), "the LIDAR's fitted yaw + the TF turn from the LIDAR",
                spread([r["yaw_deg"] for r in rooms], "deg"))
    if "camera_xy_m" in tf:  # the TF's world is the twin's: the room's centre is placed the same way
        for f, v in zip(("x_m", "y_m"), tf["camera_xy_m"]):
            put("camera", f, round(v, 3) + 0.0, "the TF: the camera's place", spread([], "m"))
    if "camera_pitch_deg" in tf:
        put("camera", "pitch_deg", round(tf["camera_pitch_deg"], 2),
            "the TF: the optical axis' elevation above the LIDAR's horizontal plane", spread([], "deg"))


def _combine_audio(fit: Fitted, sessions: list[dict]) -> None:
    """The mains hum (or none), the faulty mic, the mics' gain spread; what is measured but not mapped."""
    put, missing = fit.put, fit.missing
    audios = [s["audio"] for s in sessions if "audio" in s]
    if audios:
        hz = [a["mains_hz"] for a in audios]
        found = [h for h in hz if h is not None]
        if found:
            put("audio", "mains_hz", int(max(set(found), key=found.count)),
                f"hum harmonics found in {len(found)} of {len(audios)} session(s)")
        else:
            put("audio", "machine_count", 0, "no mains hum in any session's spectrum")
        faults = [a["fault"] for a in audios if a["fault"]["kind"] != "none"]
        if faults:
            f = faults[0]
            put("mics", "fault_kind", f["kind"], f"session evidence: {f['evidence']}")
            put("mics", "fault_mic", int(f["mic"]), f"found in {len(faults)} of {len(audios)} session(s)")
        sd = median_or_none(a["gain_sd_db"] for a in audios)
        if sd is not None:
            put("mics", "gain_sd_db", round(sd, 2), "spread of the mics' gains in quiet frames",
                spread([a["gain_sd_db"] for a in audios], "db"))
    else:
        missing.append("audio, mics: no audio")


def _combine_presets(fit: Fitted, sessions: list[dict], workers: int = 1) -> None:
    """The floor (the room's) and the footwear (each session's walker) whose simulated steps' octave profile
    is nearest the recorded one (:func:`avsim.fit.steps.preset_profiles`)."""
    from avsim.config.walkers import FOOTWEAR

    from .steps import FIRST_OFFSET_DB, nearest_preset, preset_profiles

    found = [s for s in sessions if s.get("steps", {}).get("profile_db") is not None]
    if not found:
        fit.missing.append("room.floor_surface, walkers.footwear: no session had footsteps on a teacher track")
        return
    level = float(np.median([s["steps"]["level_db"] for s in found])) + FIRST_OFFSET_DB
    noise = float(np.median([s["audio"]["noise_level_db_spl"] for s in found]))
    refs = preset_profiles(twin_so_far(fit, {"audio.noise_mode": "level", "audio.ambient_level_db": _ambient(noise)}),
                           round(level, 2), workers=workers)
    for s in found:
        s["steps"]["preset"], s["steps"]["preset_rms_db"] = nearest_preset(s["steps"]["profile_db"], refs)
    picks = [s["steps"]["preset"].split("_") for s in found]
    floors = [fl for _, fl in picks]
    floor = max(set(floors), key=floors.count)
    wear = [fw for fw in FOOTWEAR if any(p[0] == fw for p in picks)]
    fit.put("room", "floor_surface", floor, f"the steps' octave profile nearest the engine's for this floor in "
            f"{floors.count(floor)} of {len(found)} session(s)")
    fit.put("walkers", "footwear", wear, "the steps' octave profile nearest the engine's for this footwear "
            f"(per session: {', '.join(p[0] for p in picks)})")


def _ambient(noise_db: float) -> float:
    """The machinery and diffuse field at the mics: a quiet level (dB SPL) less the mics' self-noise."""

    self_db = float(base_config().mics.self_noise_db_spl)
    return round(10 * math.log10(max(10 ** (noise_db / 10) - 10 ** (self_db / 10), 10 ** ((noise_db - 20) / 10))), 2)


def _combine_levels(fit: Fitted, sessions: list[dict]) -> None:
    """The ambient level (``audio.noise_mode = "level"``) and the walkers' footstep level, calibrated through
    the engine in the twin so far (:mod:`avsim.fit.steps`); the SNR they give, as measured, in the evidence."""
    from .steps import FIRST_OFFSET_DB, LEVEL_HALF_WIDTH_DB, calibration

    audios = [s["audio"] for s in sessions if "audio" in s]
    if not audios:
        return
    noise = float(np.median([a["noise_level_db_spl"] for a in audios]))
    why = f"quiet frames: {noise:.2f} dB SPL at the mics (median of {len(audios)} session(s))"
    apparent = [s["steps"] for s in sessions if s.get("steps", {}).get("level_db") is not None]
    cal = None
    if apparent:
        spec = twin_so_far(fit, {"audio.noise_mode": "level", "audio.ambient_level_db": _ambient(noise)})
        measured = float(np.median([a["level_db"] for a in apparent]))
        used = measured + FIRST_OFFSET_DB
        for _ in range(2):  # again at the fitted level when the guess was more than 1 dB off
            again = calibration(spec, round(used, 2))
            if again["apparent"]["level_db"] is None:  # too few steps heard: keep the pass before, if any
                break
            cal = again
            fitted = measured + cal["level_db"] - cal["apparent"]["level_db"]
            if abs(fitted - used) <= 1.0:
                break
            used = fitted
    if cal is not None:
        _noise_slopes(fit, audios, cal)
        d_noise = cal["noise_db"] - cal["apparent_noise_db"]
        why += f", {d_noise:+.2f} dB as the engine's twin session needs"
        noise += d_noise
        for a in audios:
            a["fitted_noise_level_db_spl"] = round(a["noise_level_db_spl"] + d_noise, 2)
    fit.put("audio", "noise_mode", "level", "the ambient level is measured (below)")
    fit.put("audio", "ambient_level_db", _ambient(noise), f"{why}, less the mics' self-noise",
            spread([a["noise_level_db_spl"] for a in audios], "db"))
    if cal is None:
        fit.missing.append("walkers.level_range_db: " + (
            "the engine's twin session had too few steps above its noise to calibrate the level" if apparent else
            "no session had enough footsteps on a teacher track (the footstep level and SNR need both the audio "
            "and the LIDAR)"))
        return
    d_level = cal["level_db"] - cal["apparent"]["level_db"]
    d_snr = cal["snr_db"] - cal["apparent"]["snr_db"]
    for s in sessions:
        if s.get("steps", {}).get("level_db") is not None:
            s["steps"].update(fitted_level_db=round(s["steps"]["level_db"] + d_level, 2),
                              fitted_snr_db=round(s["steps"]["snr_db"] + d_snr, 2))
    levels = [a["fitted_level_db"] for a in apparent]
    level, snr = float(np.median(levels)), float(np.median([a["fitted_snr_db"] for a in apparent]))
    half = max(LEVEL_HALF_WIDTH_DB, spread(levels, "db"))
    fit.put("walkers", "level_range_db", [round(level - half, 1), round(level + half, 1)],
            f"heel level at 1 m {level:.1f} dB SPL (median of {len(levels)} session(s)) ± {half:g} dB: the steps' "
            f"level at the mics at the teacher's track, {d_level:+.1f} dB as the engine's twin session needs; the "
            f"footsteps' SNR {snr:.1f} dB ({d_snr:+.1f} dB likewise)" + (
                f"; that session rang with {' / '.join(str(v) for v in fit.calibration.values())}, the materials "
                "whose early decay matches the steps'" if fit.calibration else ""))


#: The quiet spectrum's slope answers a tilt of the noise sources only in part (the quietest frames still
#: hold the steps' tails, whose spectrum is brighter): below this response the slope is not fitted.
MIN_SLOPE_RESPONSE = 0.1


def _noise_slopes(fit: Fitted, audios: list[dict], cal: dict) -> None:
    """``audio.diffuse_slope_db_per_oct`` and ``machine_slope_db_per_oct``: the base's, both tilted until the
    twin's quiet spectrum slope (500 Hz - 4 kHz, :func:`avsim.fit.audio.fit_audio`) is the recording's. The
    calibration session ``cal`` gives the twin's slope untilted, a second one tilted by the difference, and
    the tilt is the difference over the response between the two (one secant step)."""
    from avsim.config.audio import AudioConfig

    from .steps import calibration

    fields = ("diffuse_slope_db_per_oct", "machine_slope_db_per_oct")
    slopes = [a["noise_slope_db_per_oct"] for a in audios if a.get("noise_slope_db_per_oct") is not None]
    if not slopes or cal.get("apparent_slope_db_per_oct") is None:
        fit.missing.append("audio.diffuse_slope_db_per_oct, machine_slope_db_per_oct: no quiet spectrum slope")
        return
    measured, s0 = float(np.median(slopes)), float(cal["apparent_slope_db_per_oct"])
    base = twin_config(fit).audio
    bounds = field_bounds(AudioConfig)

    def tilted(t: float) -> dict:
        return {f"audio.{f}": round(float(np.clip(getattr(base, f) + t, *bounds[f])), 2) for f in fields}

    tilt, how = 0.0, f"the twin reads {s0:+.2f} untilted"
    if abs(measured - s0) > 0.25:
        again = calibration(twin_so_far(fit, tilted(measured - s0)), round(float(cal["level_db"]), 2))
        s1 = again.get("apparent_slope_db_per_oct")
        response = None if s1 is None else (s1 - s0) / (measured - s0)
        if response is None or response < MIN_SLOPE_RESPONSE:
            fit.missing.append(f"audio noise slopes: the twin's quiet spectrum does not follow its sources' tilt "
                               f"(response {response}); the base's slopes stand")
            return
        tilt = (measured - s0) / response
        how = (f"the twin reads {s0:+.2f} untilted and {s1:+.2f} tilted {measured - s0:+.2f} (response "
               f"{response:.2f}): tilted {tilt:+.2f}")
    for key, v in tilted(tilt).items():
        field = key.split(".")[1]
        fit.put("audio", field, v, f"quiet spectrum {measured:+.2f} dB/octave 500 Hz-4 kHz (median of "
                f"{len(slopes)} session(s)); {how} from the base's {getattr(base, field):+.1f}", spread(slopes, "db"))


def _combine_t30(fit: Fitted, t30: dict[float, float]) -> None:
    """``room.band_absorption`` at which the engine rings as long as the measured ``t30`` in the fitted room
    (:mod:`avsim.fit.reverb`)."""
    from .reverb import solve_absorption

    sol = solve_absorption(twin_so_far(fit), t30)
    got = dict(zip(sol["engine"]["bands_hz"], sol["engine"]["t30_s"]))
    fit.put("room", "band_absorption", sol["absorption"],
            "the engine's T30 in the fitted room meets the measured one (--t30): "
            + ", ".join(f"{f:g} Hz {t:g} s → {got[f]:.3f} s" for f, t in sorted(t30.items()))
            + f"; broadband {sol['engine']['broadband_t30_s']:.3f} s ({sol['iterations']} engine builds)")


def _combine_decay(fit: Fitted, sessions: list[dict]) -> None:
    """The walls', floor's and ceiling's materials whose engine rings as the recorded steps do, and the floor
    surface under the fitted footwear whose contacts decay as theirs (:mod:`avsim.fit.decay`)."""
    from avsim.sensors.acoustics.footsteps import FLOORS

    from .decay import GROUPS, MIN_STEPS, MODEL_STEPS, fit_materials, pooled, step_sounds

    parts = [s["decay"] for s in sessions if s.get("decay")]
    meas = pooled(parts)
    steps = meas["steps"] if meas else 0
    if meas is None or steps < MIN_STEPS:
        fit.missing.append(f"room materials (the reverberation): {steps} step(s) with a teacher track and audio, "
                           f"at least {MIN_STEPS} needed; or pass --t30 with the room's measured T30 per octave band")
        return
    cfg = twin_config(fit)
    wear = list(cfg.walkers.footwear)
    sounds = {fl: [pair for fw in wear for pair in step_sounds(fw, fl, int(cfg.mics.fs_hz), max(1, MODEL_STEPS // len(wear)))]
              for fl in FLOORS}
    got = fit_materials(meas, cfg, np.asarray(parts[0]["mics_m"], float), sounds, wear, prefer=cfg.room.floor_surface)
    if got["materials"] is None:
        fit.missing.append(f"room materials (the reverberation): {got['why']} (" + ", ".join(
            f"{b:g} Hz {r:.0f} dB" for b, r in got["range_db"].items()) + "); the base's stand, or pass --t30")
        if got.get("early_match"):  # its early decay is the recording's: later calibrations ring so
            fit.calibration.update({f"room.{f}": m for f, m in zip(
                ("wall_material", "floor_material", "ceiling_material"), got["early_match"])})
        return
    span = ", ".join(f"{b:g} Hz {lo:.2f}–{hi:.2f} s" for b, (lo, hi) in got["t30_span_s"].items())
    for s in sessions:
        if s.get("decay"):
            s["decay"].update(fitted_t30_s=got["t30_s"], fitted_broadband_t30_s=got["broadband_t30_s"],
                              t30_span_s=got["t30_span_s"], t30_uncertain=got["t30_uncertain"])
            if got["t30_uncertain"]:
                s["notes"].append(f"reverberation: T30 uncertain, rooms the steps do not rule out ring {span}")
    floor = got["floor_surface"]
    by_floor = ", ".join(f"{fl} {v:.2f}" for fl, v in got["by_floor"].items())
    why = (f"the engine's step envelope with these materials and the {' / '.join(wear)} steps on {floor} matches the "
           f"recorded one ({steps} steps; misfit " + ", ".join(f"{b:g} Hz {got['score_db2'][b]:.2f}" for b in got["bands_hz"])
           + " dB²; decay above the noise " + ", ".join(f"{b:g} Hz {r:.0f} dB" for b, r in got["range_db"].items())
           + "): T30 " + ", ".join(f"{b:g} Hz {got['t30_s'][b]:.2f} s" for b in got["bands_hz"])
           + f", broadband {got['broadband_t30_s']:.2f} s ({got['builds']} engine builds); next by the fast model's "
           + "summed misfit: " + "; ".join(f"{' / '.join(k)} on {fl} ({v:.2f})" for k, fl, v in got["runners_up"]))
    if got["t30_uncertain"]:
        why += ("; T30 UNCERTAIN: the steps do not rule out " + "; ".join(
            f"{' / '.join(r['materials'])} (misfit {r['misfit_gap_db2'][0]:+.2f} ± {r['misfit_gap_db2'][1]:.2f} dB² "
            f"over {GROUPS} groups of the steps" + ("" if r["individual"] is None else ", both heard with one individual's "
                                                    "shoes, not the model's crowd") + ")" for r in got["rivals"])
            + f", which ring {span}: pass --t30 where the room's T30 was measured")
    kept = list(dict.fromkeys([got["materials"], *(tuple(r["materials"]) for r in got["rivals"])]))
    texts = (why, "with the walls' and the ceiling's (room.wall_material)",
             "with the walls' and the floor's (room.wall_material)")
    for i, (field, text) in enumerate(zip(("wall_material", "floor_material", "ceiling_material"), texts)):
        alternatives = list(dict.fromkeys(k[i] for k in kept))  # --spread draws among the rooms not ruled out
        fit.put("room", field, kept[0][i], text, alternatives if len(alternatives) > 1 else None)
    if floor != cfg.room.floor_surface:
        fit.put("room", "floor_surface", floor, f"the steps' decay (room.wall_material): the {' / '.join(wear)} "
                f"contacts ring as the recorded ones on {floor} (best misfit per floor, dB²: {by_floor}), where the "
                f"octave profile was nearest {cfg.room.floor_surface}'s")
        for s in sessions:  # each session's footwear stays the octave profile's
            if s.get("steps", {}).get("preset"):
                s["steps"]["preset"] = f"{s['steps']['preset'].split('_')[0]}_{floor}"


def _combine_people(fit: Fitted, sessions: list[dict]) -> None:
    """The walkers' cruise speed, height and step length (:func:`avsim.fit.people.combine_gait`), their pauses
    (:func:`avsim.fit.people.combine_pauses`) and the lighting."""
    people = [s["people"] for s in sessions if "people" in s and s["people"]["walking_speed_mps"] is not None]
    if people:
        combine_gait(fit, sessions)
        combine_pauses(fit, sessions)
    else:
        fit.missing.append("walkers: no teacher tracks")
    lights = [s["camera"]["lighting"] for s in sessions if s.get("camera", {}).get("lighting")]
    if lights:
        fit.put("camera", "lighting", lights[0] if len(set(lights)) == 1 else "random",
                f"frame brightness: {lights.count('normal')} lit, {lights.count('dark')} dark session(s)")


def _toml_value(v) -> str:
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"no TOML form for {v!r}")


def scene_toml(fit: dict, name: str, source: str, spread: bool = False) -> str:
    """The preset: ``extends`` the base, each fitted value with its evidence as a comment; with ``spread``
    each measured number is a range around it (``{ uniform = [v - s, v + s] }``, s: twice the sessions'
    standard deviation, at least :data:`SPREAD_FLOOR`) and each category with alternatives the recording does
    not rule out (the room's materials) a choice among them, so that every generated session draws a twin."""
    lines = [f"# Fitted by `avsim fit` from {source} ({fit['sessions']} session(s)).",
             "# Not fitted (the base preset's values stand):"]
    lines += [f"#   - {m}" for m in fit["not_fitted"]]
    lines += [f"name = {json.dumps(name)}",
              f"description = {json.dumps(f'A twin of the room recorded in {source}, fitted by avsim fit.')}",
              f'extends = "{BASE_PRESET}"', ""]
    for section, fields in fit["scene"].items():
        lines.append(f"[{section}]")
        for field, value in fields.items():
            key = f"{section}.{field}"
            if spread and isinstance(fit["spread"].get(key), list):
                choice = fit["spread"][key]
                lines.append(f"{field} = {{ choice = {_toml_value(choice)} }}  # {value} or another the recording "
                             f"does not rule out: {fit['evidence'][key]}")
            elif spread and key in fit["spread"]:
                s = fit["spread"][key]
                lo = max(0.0, value - s) if field == "gain_sd_db" else value - s
                text = f"{{ uniform = [{round(lo, 4)!r}, {round(value + s, 4)!r}] }}"
                lines.append(f"{field} = {text}  # {value} ± {s}: {fit['evidence'][key]}")
            else:
                lines.append(f"{field} = {_toml_value(value)}  # {fit['evidence'][key]}")
        lines.append("")
    return "\n".join(lines)


def fit_dataset(path: str | Path, *, full_scale_db_spl: float = 110.0, run_teacher: bool = True,
                t30: dict[float, float] | None = None, progress=None, workers: int = 1) -> dict:
    """{"dataset", "per_session": [fit_session()], **combine()} for a dataset folder; ``t30``: the room's
    measured T30, {octave band Hz: s}; ``workers``: processes for the parts that run apart (the same fit
    whatever the number)."""
    import avsim

    ds = avsim.open(path)
    sessions = []
    for i, s in enumerate(ds.sessions):
        sessions.append(fit_session(s, full_scale_db_spl=full_scale_db_spl, run_teacher=run_teacher, workers=workers))
        if progress is not None:
            progress(i + 1, len(ds.sessions))
    if not sessions:
        raise ConfigError(f"{path}: the dataset has no sessions")
    return {"dataset": str(path), "per_session": sessions, **combine(sessions, t30, workers)}
