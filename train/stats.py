"""Error bars for the student's tables: seeds × a cluster bootstrap over evaluation samples, and the rule
that decides whether a claimed difference "holds".

numpy only. A run's predictions are reduced once to per-sample arrays (:func:`per_sample`): the 3D IoU of
the predicted with the true box, the score that ranks predictions for AP, and the centre errors. Every
metric of a table row is then a function of an index set, so a bootstrap draw costs a few sorts.

The bootstrap is hierarchical: each draw resamples the training seeds (with replacement) and the
evaluation clusters (with replacement; a cluster = one session's ``cluster_s`` stretch, since neighbouring
0.4 s segments of one walk are not independent), and evaluates the metric on the drawn samples, averaged
over the drawn seeds. All draws are scored at once (:func:`weighted`: each draw as sample weights). A comparison of two rows draws the *same* clusters for both (paired), and its seeds
independently per row.

Rule (:func:`verdict`): a claimed "A > B" **holds** when the 95 % interval of mean(A) − mean(B) lies above
zero, is **contradicted** when it lies below, and is otherwise **not shown** — whatever the means say.
"""

from __future__ import annotations

import numpy as np

from avsim.rng import substream

from .metrics import IOU_THRESHOLDS, iou_3d_pairs

CLUSTER_S = 10.0   # default bootstrap cluster: one session's 10 s of samples
N_BOOT = 1000
LEVEL = 0.95


def per_sample(pred, gt, score) -> dict[str, np.ndarray]:
    """(N,) arrays of one run on one evaluation set: iou, score, dx, dy (absolute centre errors, m)."""
    pred = np.asarray(pred, float).reshape(-1, 7)
    gt = np.asarray(gt, float).reshape(-1, 7)
    return {"iou": iou_3d_pairs(pred, gt), "score": np.asarray(score, float).reshape(-1),
            "dx": np.abs(pred[:, 0] - gt[:, 0]), "dy": np.abs(pred[:, 1] - gt[:, 1])}


def metric(arrays: dict[str, np.ndarray], idx: np.ndarray, key: str) -> float:
    """One metric on the samples ``idx`` (repeats allowed): "AP@avg", "AP@0.30" …, "Dx", "Dy"."""
    if len(idx) == 0:
        return float("nan")
    counts = np.bincount(np.asarray(idx, int), minlength=len(arrays["iou"]))
    return float(weighted(arrays, counts[None], key)[0])


def clusters_of(session: np.ndarray, t_s: np.ndarray, cluster_s: float = CLUSTER_S) -> np.ndarray:
    """(N,) cluster id per sample: (session, floor(t / cluster_s)) numbered 0 … K−1."""
    key = np.c_[np.asarray(session, int), np.floor(np.asarray(t_s, float) / cluster_s).astype(int)]
    return np.unique(key, axis=0, return_inverse=True)[1].reshape(-1)


def weighted(arrays: dict[str, np.ndarray], w: np.ndarray, key: str) -> np.ndarray:
    """:func:`metric` for many resamples at once: ``w`` (B, N) holds how often each sample is drawn in
    each resample (the expanded index sets' metrics, without expanding). AP ranks the samples once by
    score; a sample drawn k times is k consecutive equal predictions, whose precision envelope is the one
    at the last of them, so the AP of a draw is Σ w·hit·envelope / Σ w. Returns (B,) values."""
    w = np.asarray(w, float)
    n = w.sum(1)
    if key in ("Dx", "Dy"):
        return (w @ arrays[key.lower()]) / np.maximum(n, 1e-12)
    order = np.argsort(-np.asarray(arrays["score"], float), kind="stable")
    wr, iou = w[:, order], np.asarray(arrays["iou"], float)[order]
    cnt = np.cumsum(wr, axis=1)
    if key == "AP@avg":
        thresholds = IOU_THRESHOLDS
    elif key.startswith("AP@"):
        thresholds = (float(key[3:]),)
    else:
        raise KeyError(f"metric: {key!r} is not AP@avg, AP@<iou>, Dx or Dy")
    aps = []
    for t in thresholds:
        wh = wr * (iou >= t)
        ctp = np.cumsum(wh, axis=1)
        prec = np.divide(ctp, cnt, out=np.zeros_like(ctp), where=cnt > 0)
        env = np.maximum.accumulate(prec[:, ::-1], axis=1)[:, ::-1]
        aps.append((wh * env).sum(1) / np.maximum(n, 1e-12))
    return np.mean(aps, axis=0)


def _cluster_weights(sel: np.ndarray, clusters: np.ndarray, n_boot: int, rng: np.random.Generator) -> np.ndarray:
    """(n_boot, n_sel): how often each selected sample is drawn when its clusters are drawn with replacement."""
    _, cl = np.unique(clusters[sel], return_inverse=True)
    k = int(cl.max()) + 1 if len(cl) else 0
    counts = np.zeros((n_boot, k))
    if k:
        draws = rng.integers(0, k, (n_boot, k))
        np.add.at(counts, (np.repeat(np.arange(n_boot), k), draws.ravel()), 1)
    return counts[:, cl.reshape(-1)]


def _boot_means(runs: list[dict], sel: np.ndarray, w: np.ndarray, key: str, rng: np.random.Generator) -> np.ndarray:
    """(B,) resampled row metric: each draw's samples (``w``) scored per seed, averaged over seeds drawn
    with replacement."""
    per_seed = np.stack([weighted({k: v[sel] for k, v in r.items()}, w, key) for r in runs])  # (S, B)
    pick = rng.integers(0, len(runs), (w.shape[0], len(runs)))
    return per_seed[pick, np.arange(w.shape[0])[:, None]].mean(1)


def summarize(runs: list[dict], sel: np.ndarray, clusters: np.ndarray, key: str, *, n_boot: int = N_BOOT,
              level: float = LEVEL, seed: int = 0) -> dict:
    """A row's metric over seeds: {"mean", "seeds" (per seed), "sd" (over seeds), "lo", "hi" (interval)}.

    runs : one :func:`per_sample` dict per training seed (same evaluation samples); sel : (N,) bool, the
    condition's samples; clusters : (N,) ids (:func:`clusters_of`)."""
    sel = np.asarray(sel, bool)
    per_seed = [metric(r, np.flatnonzero(sel), key) for r in runs]
    out = {"mean": float(np.mean(per_seed)), "seeds": per_seed,
           "sd": float(np.std(per_seed, ddof=1)) if len(per_seed) > 1 else 0.0, "n": int(sel.sum())}
    rng = substream(seed)
    boots = _boot_means(runs, sel, _cluster_weights(sel, clusters, n_boot, rng), key, rng) if sel.any() \
        else np.full(n_boot, np.nan)
    out["lo"], out["hi"] = _interval(boots, level)
    return out


def compare(a: list[dict], b: list[dict], sel: np.ndarray, clusters: np.ndarray, key: str, *,
            sel_b: np.ndarray | None = None, clusters_b: np.ndarray | None = None,
            higher_is_better: bool | None = None, n_boot: int = N_BOOT, level: float = LEVEL,
            seed: int = 0) -> dict:
    """mean(A) − mean(B) of ``key`` with its bootstrap interval and :func:`verdict` for "A better than B"
    (higher AP, lower Dx/Dy unless ``higher_is_better`` says otherwise).

    Paired (the same clusters drawn for both) when both are scored on the same samples ``sel``; with
    ``sel_b`` (and ``clusters_b``), B is scored on other samples (e.g. one model in light vs in the dark)
    and its clusters are drawn independently. Seeds are drawn independently per row."""
    sel = np.asarray(sel, bool)
    paired = sel_b is None
    sel_b = sel if paired else np.asarray(sel_b, bool)
    clusters_b = clusters if clusters_b is None else clusters_b

    def mean(runs, s):
        return float(np.mean([metric(r, np.flatnonzero(s), key) for r in runs]))

    diff = mean(a, sel) - mean(b, sel_b)
    rng = substream(seed)
    if sel.any() and sel_b.any():
        wa = _cluster_weights(sel, clusters, n_boot, rng)
        wb = wa if paired else _cluster_weights(sel_b, clusters_b, n_boot, rng)
        boots = _boot_means(a, sel, wa, key, rng) - _boot_means(b, sel_b, wb, key, rng)
    else:
        boots = np.full(n_boot, np.nan)
    lo, hi = _interval(boots, level)
    hib = key.startswith("AP") if higher_is_better is None else higher_is_better
    return {"key": key, "diff": float(diff), "lo": lo, "hi": hi, "n": int(sel.sum()), "n_b": int(sel_b.sum()),
            "paired": paired, "verdict": verdict(lo, hi, hib)}


def verdict(lo: float, hi: float, higher_is_better: bool = True) -> str:
    """"holds" when the interval of A − B lies wholly on A's better side of zero, "contradicted" when
    wholly on the other, "not shown" when it contains zero (or is undefined)."""
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return "not shown"
    if not higher_is_better:
        lo, hi = -hi, -lo
    if lo > 0:
        return "holds"
    if hi < 0:
        return "contradicted"
    return "not shown"


def _interval(boots: np.ndarray, level: float) -> tuple[float, float]:
    b = boots[np.isfinite(boots)]
    if not len(b):
        return float("nan"), float("nan")
    q = (1 - level) / 2
    return float(np.quantile(b, q)), float(np.quantile(b, 1 - q))
