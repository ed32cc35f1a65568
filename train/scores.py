"""Per-sample scores of one evaluation, kept so that tables can carry intervals (:mod:`avsim.train.stats`).

An evaluation (:func:`avsim.train.evaluate.evaluate` with ``keep_predictions``) becomes flat numpy arrays
keyed ``"LABEL|GROUP|FIELD"``: LABEL the box scored against (``pedestrian`` / ``tight``: the network ran
once, the other box reuses its predictions), GROUP ``L`` (the light condition's predictions) or ``D``
(the dark condition's: the same arrays for real dark sessions, re-run on darkened images otherwise), FIELD
one of :func:`avsim.train.stats.per_sample`'s (iou, score, dx, dy) or in_fov, sel (in that condition),
session, t_s. ``avsim eval --scores PATH`` writes them as ``.npz``; the experiments read them back.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .stats import clusters_of, per_sample

LABELS = ("pedestrian", "tight")
CONDITIONS = ("light", "light in view", "light out of view", "dark", "dark in view", "dark out of view")


def condition_mask(cond: str, sel: np.ndarray, in_fov: np.ndarray) -> np.ndarray:
    """The samples of condition ``cond`` (one of :data:`CONDITIONS`): ``sel`` marks the light (or, for a
    dark condition, the dark) samples; "in view" / "out of view" keep those with the walker in / out of
    the camera's view."""
    if cond not in CONDITIONS:
        raise ValueError(f"condition: {cond!r} is not one of {', '.join(CONDITIONS)}")
    sel, fov = np.asarray(sel, bool), np.asarray(in_fov, bool)
    if cond.endswith("out of view"):
        return sel & ~fov
    if cond.endswith("in view"):
        return sel & fov
    return sel


def from_evaluation(predictions: dict, sessions, labels=LABELS) -> dict[str, np.ndarray]:
    """The flat arrays of an ``evaluate(..., keep_predictions=True)`` result's ``predictions``;
    ``sessions``: the evaluated dataset's sessions (their samples.csv gives each label's boxes)."""
    from avsim.samples import LABEL_BOXES

    out = {}
    for label in labels:
        for group, p in (("L", predictions["light"]), ("D", predictions["dark"])):
            gt = np.array([[sessions[si].samples[c][r] for c in LABEL_BOXES[label]]
                           for si, r in zip(p["session"], p["row"])], float).reshape(-1, 7)
            sel = p["light_sel"] if group == "L" else p["dark_sel"]
            for k, v in {**per_sample(p["pred"], gt, p["score"]), "in_fov": p["in_fov"], "sel": sel,
                         "session": p["session"], "t_s": p["t_s"]}.items():
                out[f"{label}|{group}|{k}"] = np.asarray(v)
    return out


def save(path: str | Path, arrays: dict[str, np.ndarray]) -> None:
    """Write ``arrays`` as a compressed ``.npz`` (atomically: a finished file or none)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as fh:
        np.savez_compressed(fh, **arrays)  # type: ignore[arg-type]  # numpy stubs: allow_pickle is keyword-only
    tmp.replace(path)


def load(path: str | Path) -> dict[str, np.ndarray]:
    """The arrays of a scores file (no pickles: plain numeric and string arrays only)."""
    with np.load(Path(path), allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def group(arrays: dict[str, np.ndarray], prefix: str) -> dict[str, np.ndarray]:
    """The fields under ``prefix`` (e.g. ``"pedestrian|L|"``), the prefix removed."""
    return {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)}


def condition(runs: list[dict], label: str, cond: str, prefix: str = "") -> tuple[list[dict], np.ndarray, np.ndarray]:
    """(each run's arrays of the condition's group — dark conditions: group D — the condition's samples,
    their bootstrap clusters), for runs scored on the same samples; keys under ``prefix``."""
    grouped = [group(a, f"{prefix}{label}|{'D' if cond.startswith('dark') else 'L'}|") for a in runs]
    first = grouped[0]
    sel = condition_mask(cond, first["sel"], first["in_fov"])
    return grouped, sel, clusters_of(first["session"], first["t_s"])
