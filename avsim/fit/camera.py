"""The camera's part of a fit: the lens and size from CameraInfo, the exposure and the room's look from the
frames, each through renders of the twin so far (:mod:`avsim.fit.look`, :func:`avsim.fit.people.twin_frames`)."""

from __future__ import annotations

import math

import numpy as np

from .fitted import Fitted, base_config, field_bounds, twin_config, twin_so_far

#: CameraInfo's Brown–Conrady coefficients, as the simulator's camera names them.
LENS_TERMS = ("k1", "k2", "p1", "p2", "k3")


def lens(meta: dict) -> dict | None:
    """The camera's horizontal field of view (from CameraInfo's K and width) and its distortion terms."""
    cam = meta.get("camera") or {}
    if cam.get("K") is None or not cam.get("width"):
        return None
    fx = float(np.asarray(cam["K"], float)[0, 0])
    if not fx > 0:
        return None
    dist = cam.get("distortion") or {}
    return {"hfov_deg": float(np.degrees(2 * math.atan(float(cam["width"]) / (2 * fx)))),
            "width_px": int(cam["width"]), "height_px": int(cam.get("height") or 0),
            **{k: float(dist.get(k) or 0.0) for k in LENS_TERMS}}


def combine_lens(fit: Fitted, sessions: list[dict]) -> None:
    """The camera's field of view and lens distortion from CameraInfo (the first session that has it)."""
    info = next((s["lens"] for s in sessions if s.get("lens")), None)
    if info is None:
        fit.missing.append("camera.hfov_deg, camera.k1 ... k3: no session had a CameraInfo")
        return
    from avsim.config.camera import CameraConfig

    allowed = field_bounds(CameraConfig)
    src = f"CameraInfo ({info['width_px']} x {info['height_px']} px)"
    for k, v, how in (("width_px", info["width_px"], "its width"), ("height_px", info["height_px"], "its height"),
                      ("hfov_deg", round(info["hfov_deg"], 3), "2 atan(width / 2 fx)"),
                      *((k, info[k], f"D, the Brown–Conrady {k}") for k in LENS_TERMS)):
        lo, hi = allowed[k]
        if lo <= v <= hi:
            fit.put("camera", k, v, f"{src}: {how}")
        else:
            fit.missing.append(f"camera.{k}: {src} gives {v:g}, outside the simulator's {lo:g} … {hi:g}")


def combine_exposure(fit: Fitted, sessions: list[dict]) -> None:
    """``camera.normal_exposure_ms`` (lit sessions) and ``dark_exposure_ms`` (dark ones) at which the twin's
    frames are as bright as the recording's on average: the sensor is linear below saturation, so the
    exposure scales by the ratio of the levels, and once more where the first step saturated.
    The surfaces' colours are :func:`combine_look`'s, the sensor's noise :func:`avsim.fit.sensor.combine_noise`'s
    (which moves the exposure with the full well); the textures and the lamps stay the base's."""
    from avsim.config.camera import CameraConfig

    from .people import EXPOSURE_WIDTH_PX, twin_frames

    base, bounds = base_config().camera, field_bounds(CameraConfig)
    for lighting, field in (("normal", "normal_exposure_ms"), ("dark", "dark_exposure_ms")):
        levels = [s["camera"]["mean_level"] for s in sessions if s.get("camera", {}).get("lighting") == lighting]
        if not levels:
            continue
        goal = float(np.median(levels))
        exposure, (lo, hi) = float(getattr(base, field)), bounds[field]
        spec, size = twin_so_far(fit), render_size(fit, EXPOSURE_WIDTH_PX)
        for attempt in range(3):
            got = twin_frames(spec, {"camera.lighting": lighting, f"camera.{field}": exposure, **size})["mean_level"]
            if not got > 0 or abs(got / goal - 1) <= 0.03 or attempt == 2:
                break
            exposure = float(np.clip(exposure * goal / got, lo, hi))
        if not got > 0:
            fit.missing.append(f"camera.{field}: the twin's {lighting} frames are black at any exposure")
            continue
        fit.put("camera", field, round(exposure, 3), f"{lighting} frames' mean level {goal:.1f} (median of "
                f"{len(levels)} session(s)); the twin's frames {got:.1f} at this exposure")


def render_size(fit: Fitted, width: int) -> dict:
    """``camera.width_px`` / ``height_px`` of a calibration render: at most ``width`` wide, the twin's aspect."""
    cam = twin_config(fit).camera
    w = min(width, cam.width_px)
    return {"camera.width_px": w, "camera.height_px": max(16, round(w * cam.height_px / cam.width_px))}


def combine_look(fit: Fitted, sessions: list[dict]) -> None:
    """The floor's, walls' and ceiling's colour (``camera.floor_*``, ``wall_*``, ``ceiling_value``) at which
    the twin's lit frames show the recording's (:mod:`avsim.fit.look`): two renders of the twin so far, and
    between them one of flat surfaces for the textures (:func:`_textures`)."""
    from .look import SIZE_PX, SURFACES, albedo_rgb, look_values, surface_colours, surface_labels
    from .people import EXPOSURE_WIDTH_PX, twin_frames

    imgs = [s["camera"]["median_image"] for s in sessions if s.get("camera", {}).get("median_image") is not None]
    if not imgs or "room" not in fit.scene:
        fit.missing.append("camera.floor_*, wall_*, ceiling_value: " + (
            "no lit frames" if not imgs else "no fitted room to tell the surfaces apart"))
        return
    cfg = twin_config(fit)
    labels = surface_labels(cfg, *SIZE_PX)
    per = [surface_colours(np.asarray(im, np.float32), labels) for im in imgs]
    rec = {k: np.median([p[k] for p in per if p[k] is not None], axis=0) if any(p[k] is not None for p in per)
           else None for k in SURFACES}
    albedo = albedo_rgb(cfg.camera)
    size = render_size(fit, EXPOSURE_WIDTH_PX)
    got: dict = {}
    for attempt in range(2):
        img = twin_frames(twin_so_far(fit, look_values(albedo)), {"camera.lighting": "normal", **size})["median_image"]
        if img is None:
            break
        got = surface_colours(img, labels)
        for k in SURFACES:
            if rec[k] is not None and got[k] is not None:
                albedo[k] = albedo[k] * np.asarray(rec[k]) / np.maximum(np.asarray(got[k]), 1.0)
        if attempt == 0:  # the base's textures rendered: against flat surfaces, the nearer detail stands
            _textures(fit, imgs, labels, img, look_values(albedo), size)
    # an image holds albedo x exposure only: the base's mean surface brightness stays, the exposure
    # (fitted after this) carries the overall level
    fitted = [k for k in SURFACES if rec[k] is not None and got.get(k) is not None]
    base = albedo_rgb(cfg.camera)
    scale = float(np.mean([base[k].max() for k in fitted]) / max(np.mean([albedo[k].max() for k in fitted]), 1e-6)) \
        if fitted else 1.0
    values = look_values({k: a * scale for k, a in albedo.items()})

    def rgb(c) -> str:
        return "—" if c is None else str([int(round(float(x))) for x in c])

    for key, v in values.items():
        surface = "ceiling" if "ceiling" in key else "floor" if "floor" in key else "walls"
        if rec[surface] is not None:
            whose = {"floor": "floor's", "walls": "walls'", "ceiling": "ceiling's"}[surface]
            fit.put("camera", key.split(".")[1], v, f"the {whose} median colour in {len(imgs)} lit session(s) "
                    f"RGB {rgb(rec[surface])}; the twin's, one render before this value, {rgb(got.get(surface))}; "
                    f"the surfaces' albedo then x {scale:.3f} to the base's mean brightness, the exposure carrying "
                    "the level")
    missing = [k for k in SURFACES if rec[k] is None]
    if missing:
        fit.missing.append(f"camera look: the {', '.join(missing)} not in the camera's view; the base's colour stands")


def _textures(fit: Fitted, imgs: list, labels: np.ndarray, textured: np.ndarray, look: dict, size: dict) -> None:
    """``camera.floor_texture`` and ``wall_texture``: the base's or flat, whichever twin's detail
    (:func:`avsim.fit.look.surface_detail`, in log ratio) is nearer the recording's, over the pixels where a
    render of flat surfaces shows the bare surface (not fitted where the recording shows more than twice
    either's), put in ``fit`` so that the later renders have them; ``textured``: the twin's median image with
    the base's textures."""
    from .look import FLAT_DETAIL, plain, surface_detail
    from .people import twin_frames

    base = base_config().camera
    flat = {"camera.floor_texture": "flat", "camera.wall_texture": "flat"}
    img = twin_frames(twin_so_far(fit, {**look, **flat}), {"camera.lighting": "normal", **size})["median_image"]
    if img is None:
        return
    keep = plain(img, labels)
    flat_detail, base_detail = surface_detail(img, labels, keep), surface_detail(textured, labels, keep)
    per = [surface_detail(np.asarray(im, np.float32), labels, keep) for im in imgs]
    for surface, field in (("floor", "floor_texture"), ("walls", "wall_texture")):
        rec = [v for p in per if (v := p[surface]) is not None]
        f_d, b_d = flat_detail[surface], base_detail[surface]
        if not rec or f_d is None or b_d is None:
            continue
        r = float(np.median(rec))

        def off(d: float) -> float:
            return abs(math.log((r + FLAT_DETAIL) / (d + FLAT_DETAIL)))

        whose = "floor's" if surface == "floor" else "walls'"
        why = (f"the {whose} detail in {len(rec)} lit session(s) {r:.4f} (the median image less its blur, over its "
               f"level, where the flat twin shows the bare surface); the twin's {f_d:.4f} flat and {b_d:.4f} with the "
               f"base's {getattr(base, field)}")
        if r > 2 * max(f_d, b_d):
            fit.missing.append(f"camera.{field}: {why}: the recording shows more there than either twin (objects or "
                               "light the twin lacks); the base's stands")
            continue
        pick = "flat" if off(f_d) < off(b_d) else getattr(base, field)
        fit.put("camera", field, pick, why + " (the texture's kind, tile and contrast are the base's)")
