"""How well ``avsim fit`` recovers a simulated room: the fit of a rig-like copy (an exported bag without
``/avsim/session_meta``, ingested) against the simulation's own truth (its meta.json and trajectory).

The truth is read here only, after fitting; :mod:`avsim.fit.twin` never sees it.
"""

from __future__ import annotations

import numpy as np

from .decay import BANDS_HZ
from .people import heel_cadence, link_speeds, walking
from .steps import footstep_truth, quiet_level

#: (quantity, tolerance, unit): the issue's recovery goals.
TOLERANCES = {"room length (m)": 0.05, "room width (m)": 0.05, "room centre x (m)": 0.05,
              "room centre y (m)": 0.05, "room height (m)": 0.05, "LIDAR height (m)": 0.02,
              "LIDAR yaw (deg)": 1.0, "noise level (dB SPL)": 2.0, "mains (Hz)": 0.0,
              "mic gain, worst mic (dB)": 1.0, "faulty mic": 0.0, "walking speed (m/s, share)": 0.10,
              "cadence (steps/s, share)": 0.05, "footstep level at 1 m (dB SPL)": 3.0, "SNR (dB)": 3.0,
              "footwear on floor": 0.0, "camera pitch (deg)": 0.1, "camera field of view (deg)": 0.1,
              "cruise speed (m/s, share)": 0.10, "walker height (m)": 0.05, "furniture (objects missed or extra)": 0,
              "furniture centre, worst (m)": 0.10, "furniture height, worst top seen (m)": 0.05,
              "camera DN per electron (share)": 0.15,
              **{f"T30 {b:g} Hz (share)": 0.15 for b in BANDS_HZ}, "T30 broadband (share)": 0.10}


def truth(sim_session) -> dict:
    """The values a fit should find, from a simulated session (an ``avsim.dataset.Session``)."""
    m = sim_session.meta
    cfg = m["config"]
    (x0, y0, z0), (x1, y1, z1) = m["room"]["bounds_m"]
    return {"length_x_m": x1 - x0, "width_y_m": y1 - y0, "centre_xy_m": [(x0 + x1) / 2, (y0 + y1) / 2],
            "height_z_m": z1 - z0, "lidar_height_m": float(cfg["lidar"]["height_m"]),
            "lidar_yaw_deg": float(cfg["lidar"]["yaw_deg"]), "furniture": _furniture(cfg),
            "camera_pitch_deg": float(cfg["camera"]["pitch_deg"]), "camera_hfov_deg": float(cfg["camera"]["hfov_deg"]),
            **_audio(m.get("audio")), "walking_speed_mps": _pelvis_speed(sim_session),
            "cruise_mps": _walkers_median(m, "speed_mps"), "height_m": _walkers_median(m, "height_m"),
            "cadence_sps": heel_cadence(sim_session.footsteps), "lighting": cfg["camera"]["lighting"],
            "dn_per_electron": _dn_per_electron((m.get("camera") or {}).get("sensor")),
            **_reverb((m.get("audio") or {}).get("rt60_s")),
            **_footsteps(sim_session),
            "preset": " ".join(sorted({str(w.get("footwear")) for w in m.get("walkers", [])})) + " on "
                      + str(cfg["room"]["floor_surface"])}


def _reverb(rt: dict | None) -> dict:
    """The engine's band and broadband T30 of meta.json's ``audio.rt60_s`` (None: no audio)."""
    if not rt:
        return {"t30_s": {}, "broadband_t30_s": None}
    return {"t30_s": {float(b): t for b, t in zip(rt["bands_hz"], rt["t30_s"]) if t is not None},
            "broadband_t30_s": rt.get("broadband_t30_s")}


def _dn_per_electron(sensor: dict | None) -> float | None:
    """The sensor's gain x 255 / full well of meta.json's ``camera.sensor`` (the slope of its photon transfer)."""
    return None if not sensor else float(sensor["gain"]) * 255 / float(sensor["full_well_e"])


def _audio(a: dict | None) -> dict:
    """The quiet level, the hum, the mics' relative gains and the fault of meta.json's ``audio`` (None: no audio)."""
    if not a:
        return {"noise_level_db_spl": None, "mains_hz": None, "gain_db": [], "fault": {"kind": "none"}}
    noise = a.get("noise", {})
    amb = noise.get("ambient_level_db_spl")
    self_db = noise.get("self_noise_db_spl")
    g = np.asarray(a["mic_errors"]["gain_db"], float)
    fault = a.get("mic_fault", {"kind": "none"})
    healthy = [i for i in range(len(g)) if not (fault["kind"] != "none" and i == fault.get("mic"))]
    rel = g - g[healthy].mean()
    machines = noise.get("machines") or []
    return {"noise_level_db_spl": quiet_level(amb, self_db) if amb is not None and self_db is not None else None,
            "mains_hz": int(machines[0]["mains_hz"]) if machines else None,
            "gain_db": [float(rel[i]) if i in healthy else None for i in range(len(g))],
            "fault": {"kind": fault["kind"], "mic": fault.get("mic")}}


def _furniture(cfg: dict) -> list:
    """Every occluder of the session (placed and drawn) as an :class:`avsim.config.occluders.Occluder`."""
    from avsim.config.occluders import Occluder

    occ = cfg.get("occluders") or {}
    return [Occluder(**{**o, "rgb": tuple(o.get("rgb", (0.5, 0.4, 0.3)))})
            for o in list(occ.get("placed") or []) + list(occ.get("drawn") or [])]


def _walkers_median(meta: dict, key: str) -> float | None:
    """The median of one of the walkers' drawn values (meta.json's ``walkers``)."""
    v = [float(w[key]) for w in meta.get("walkers", []) if w.get(key) is not None]
    return float(np.median(v)) if v else None


def _footsteps(session) -> dict:
    """The heels' level at 1 m and the SNR as the simulator defines them (:func:`avsim.fit.steps.footstep_truth`)."""
    if not session.footsteps or "audio" not in session.meta:
        return {"footstep_level_db": None, "snr_db": None}
    t = footstep_truth(session.footsteps)
    return {"footstep_level_db": t["level_db"], "snr_db": t["snr_db"]}


def _pelvis_speed(session) -> float | None:
    """Median walking speed of the pelvis at the sample centres, by the teacher's rule
    (:func:`avsim.fit.people.link_speeds` along each walker's own track)."""
    tr, S = session.trajectory, session.samples
    if not tr or not S:
        return None
    t = np.unique(np.asarray(S["t_center_s"], float))
    speeds = []
    for w in np.unique(np.asarray(tr["walker"], int)):
        sel = np.asarray(tr["walker"], int) == w
        tt = np.asarray(tr["t_s"], float)[sel]
        xy = np.stack([np.interp(t, tt, np.asarray(tr[k], float)[sel]) for k in ("pelvis_x", "pelvis_y")], 1)
        speeds.append(link_speeds(t, xy))
    return walking(np.concatenate(speeds))["walking_speed_mps"] if speeds else None


def compare(session_fit: dict, tr: dict) -> list[dict]:
    """Rows {quantity, fitted, truth, error, tolerance, ok} for one session's fit against its truth
    (``ok`` None where the fit measured nothing: not counted as passing)."""
    rows = []

    def row(q, fitted, true, err=None):
        if err is None and fitted is not None and true is not None:
            err = abs(float(fitted) - float(true))
        tol = TOLERANCES[q]
        rows.append({"quantity": q, "fitted": fitted, "truth": true, "error": err, "tolerance": tol,
                     "ok": None if err is None else bool(err <= tol + 1e-9)})

    room, au, pe = session_fit.get("room"), session_fit.get("audio"), session_fit.get("people")
    tf = session_fit.get("tf", {})
    if room:
        row("room length (m)", room["length_x_m"], tr["length_x_m"])
        row("room width (m)", room["width_y_m"], tr["width_y_m"])
        lx, ly = tf.get("lidar_xy_m", [0.0, 0.0])
        row("room centre x (m)", room["centre_from_lidar_m"][0] + lx, tr["centre_xy_m"][0])
        row("room centre y (m)", room["centre_from_lidar_m"][1] + ly, tr["centre_xy_m"][1])
        row("room height (m)", room["height_z_m"], tr["height_z_m"])
        row("LIDAR height (m)", room["floor_below_lidar_m"], tr["lidar_height_m"])
        row("LIDAR yaw (deg)", room["yaw_deg"], tr["lidar_yaw_deg"])
    if room and "furniture" in session_fit:
        _furniture_rows(row, session_fit["furniture"], tr["furniture"], tf.get("lidar_xy_m", [0.0, 0.0]))
    if "camera_pitch_deg" in tf:
        row("camera pitch (deg)", round(tf["camera_pitch_deg"], 3), tr["camera_pitch_deg"])
    if session_fit.get("lens"):
        row("camera field of view (deg)", round(session_fit["lens"]["hfov_deg"], 3), tr["camera_hfov_deg"])
    if au:
        row("noise level (dB SPL)", au.get("fitted_noise_level_db_spl", au["noise_level_db_spl"]),
            tr["noise_level_db_spl"])
        row("mains (Hz)", au["mains_hz"], tr["mains_hz"],
            err=0.0 if au["mains_hz"] == tr["mains_hz"] else float("inf"))
        pairs = [(f, t) for f, t in zip(au["gain_db"], tr["gain_db"]) if f is not None and t is not None]
        worst = max(abs(f - t) for f, t in pairs) if pairs else None
        row("mic gain, worst mic (dB)", worst, 0.0, err=worst)
        ff, tf_ = au["fault"], tr["fault"]
        same = ff["kind"] == tf_["kind"] and (ff["kind"] == "none" or ff.get("mic") == tf_.get("mic"))
        if au.get("cadence_sps") is not None and tr["cadence_sps"]:
            row("cadence (steps/s, share)", round(au["cadence_sps"], 3), round(tr["cadence_sps"], 3),
                err=abs(au["cadence_sps"] / tr["cadence_sps"] - 1))
        row("faulty mic", f"{ff['kind']} {ff.get('mic', '')}".strip(), f"{tf_['kind']} {tf_.get('mic', '')}".strip()
            if tf_["kind"] != "none" else "none", err=0.0 if same else 1.0)
    st = session_fit.get("steps", {})
    if st.get("fitted_level_db") is not None and tr["footstep_level_db"] is not None:
        row("footstep level at 1 m (dB SPL)", st["fitted_level_db"], round(tr["footstep_level_db"], 2))
        row("SNR (dB)", st["fitted_snr_db"], round(tr["snr_db"], 2))
    if st.get("preset"):
        got = st["preset"].replace("_", " on ")
        row("footwear on floor", got, tr["preset"], err=0.0 if got == tr["preset"] else 1.0)
    if pe and pe.get("walking_speed_mps") is not None and tr["walking_speed_mps"]:
        share = abs(pe["walking_speed_mps"] / tr["walking_speed_mps"] - 1)
        row("walking speed (m/s, share)", round(pe["walking_speed_mps"], 3), round(tr["walking_speed_mps"], 3),
            err=share)
    if pe and pe.get("fitted_cruise_mps") is not None and tr["cruise_mps"]:
        row("cruise speed (m/s, share)", pe["fitted_cruise_mps"], round(tr["cruise_mps"], 3),
            err=abs(pe["fitted_cruise_mps"] / tr["cruise_mps"] - 1))
    if pe and pe.get("fitted_height_m") is not None and tr["height_m"]:
        row("walker height (m)", pe["fitted_height_m"], round(tr["height_m"], 3))
    k = ((session_fit.get("camera") or {}).get("noise") or {}).get("fitted_dn_per_e")
    if k is not None and tr.get("dn_per_electron"):
        row("camera DN per electron (share)", round(k, 5), round(tr["dn_per_electron"], 5),
            err=abs(k / tr["dn_per_electron"] - 1))
    if "decay" in session_fit:  # the steps were measured: a band the fit left undetermined reads "—"
        got = {float(b): t for b, t in (session_fit["decay"].get("fitted_t30_s") or {}).items()}
        for b in BANDS_HZ:
            true = tr["t30_s"].get(b)
            if true:
                t = got.get(b)
                row(f"T30 {b:g} Hz (share)", None if t is None else round(t, 3), round(true, 3),
                    err=None if t is None else abs(t / true - 1))
        bb, true_bb = session_fit["decay"].get("fitted_broadband_t30_s"), tr.get("broadband_t30_s")
        if true_bb:
            row("T30 broadband (share)", bb, round(true_bb, 3), err=None if bb is None else abs(bb / true_bb - 1))
    return rows


def _furniture_rows(row, found: list[dict], true: list, lidar_xy) -> None:
    """Each true occluder matched to the nearest found object whose centre lies within 0.3 m of its footprint:
    the count of the unmatched on either side, the worst centre error, the worst height error where the
    object's top was in the beams."""
    left = list(range(len(found)))
    centre, height = [], []
    xy = [np.array([f["x_m"] + lidar_xy[0], f["y_m"] + lidar_xy[1]]) for f in found]
    for occ in true:
        near = sorted(left, key=lambda i: float(occ.distance(xy[i])))
        if not near or float(occ.distance(xy[near[0]])) > 0.3:
            continue
        i = near[0]
        left.remove(i)
        centre.append(float(np.hypot(xy[i][0] - occ.x_m, xy[i][1] - occ.y_m)))
        if found[i]["top_seen"]:
            height.append(abs(found[i]["height_m"] - occ.height_m))
    missed = len(true) - len(centre)
    row("furniture (objects missed or extra)", len(found), len(true), err=float(missed + len(left)))
    if centre:
        row("furniture centre, worst (m)", round(max(centre), 3), 0.0, err=max(centre))
    if height:
        row("furniture height, worst top seen (m)", round(max(height), 3), 0.0, err=max(height))
