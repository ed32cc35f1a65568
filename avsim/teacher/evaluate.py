"""The teacher's labels measured against the exact simulated ones (``avsim label --evaluate``)."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from ..config import ConfigError, DatasetError
from ..io.files import safe_join
from ..samples import BOX_COLUMNS
from .session import greedy_pairs

log = logging.getLogger(__name__)


def _read_mask(path: Path) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as im:
        return np.asarray(im)


def evaluate_teacher(dataset_dir: str | Path, thresholds=None) -> dict:
    """The teacher's labels (``teacher.csv``, from :func:`label_dataset`) against the exact ones.

    Boxes: every (sample, walker) row of samples.csv is a ground truth; teacher rows are matched per
    sample greedily by score at each IoU threshold; AP is the precision–recall AP over all teacher
    detections (``avsim.train.metrics.average_precision``, misses and false alarms counted). Dx, Dy,
    mean IoU: over ground truths matched to a detection (BEV centre within 1 m). D accuracy: per ground
    truth, its matched detection's in_fov (0 if none) against the exact in_fov. Mask IoU: per sample
    frame, the union of teacher masks against the union of exact walker masks (frames where either is
    non-empty: ``mask_iou``; of those, the samples with a walker in view: ``mask_iou_in_view``).
    Returns a flat dict of numbers.
    """
    from .. import dataset as ds
    from ..io.files import read_csv
    from ..train import metrics

    tally = _Tally(metrics.IOU_THRESHOLDS if thresholds is None else tuple(thresholds))
    for session in ds.open(dataset_dir).sessions:
        path = session.dir / "teacher.csv"
        if not path.is_file():
            raise ConfigError(f"{path}: missing; run label_dataset (avsim label) first")
        T = read_csv(path)
        S = session.samples
        if "x" not in S:
            raise ConfigError(f"{session.dir}/samples.csv: no exact labels (x..yaw) to evaluate against")
        s_sample, t_sample = np.asarray(S["sample"], int), np.asarray(T["sample"], int)
        t_det = np.asarray(T["det"], int) >= 0
        for sid in np.unique(s_sample):
            g = np.flatnonzero(s_sample == sid)
            rows = np.flatnonzero(t_sample == sid)
            r = rows[t_det[rows]]
            gt = np.stack([S[c][g] for c in BOX_COLUMNS], axis=1).astype(float)
            pred = np.stack([T[c][r] for c in BOX_COLUMNS], axis=1).astype(float)
            tally.boxes(pred, gt, np.asarray(T["score"][r], float))
            # the sample's D without a box: a teacher row with det = -1
            alone = int(T["in_fov"][rows[0]]) if len(rows) and T["det"][rows[0]] < 0 else 0
            tally.centres(pred, gt, np.asarray(T["in_fov"][r], int), np.asarray(S["in_fov"][g], int), alone)
            frame = int(S["frame"][g[0]]) if "frame" in S else -1
            if frame >= 0 and len(rows):
                try:
                    exact = session.mask(frame) > 0
                except (KeyError, OSError) as exc:
                    log.warning("%s: frame %d's exact mask is unreadable (%s); its mask IoU is left out",
                                session.dir, frame, exc)
                    continue
                rel = str(T["mask_file"][rows[0]])
                mine = _read_mask(safe_join(session.dir, rel, f"{session.dir / 'teacher.csv'}: mask_file",
                                            DatasetError)) > 0
                tally.mask(exact, mine, bool(np.any(np.asarray(S["in_fov"])[g] > 0)))
    return tally.summary()


class _Tally:
    """What :func:`evaluate_teacher` accumulates over the samples: ranked hits per IoU threshold, centre-matched
    pairs and D labels, mask IoUs."""

    def __init__(self, thresholds: tuple):
        self.thresholds = thresholds
        self.scores: list[float] = []
        self.n_gt = 0
        self.tp: dict[float, list] = {t: [] for t in thresholds}
        self.pairs_pred: list = []
        self.pairs_gt: list = []
        self.d_true: list[int] = []
        self.d_pred: list[int] = []
        self.mask_iou: list[float] = []
        self.mask_in_view: list[bool] = []

    def boxes(self, pred: np.ndarray, gt: np.ndarray, sc: np.ndarray) -> None:
        """One sample's detections, in score order, matched greedily to its truths at each IoU threshold."""
        from ..train import metrics

        self.n_gt += len(gt)
        iou = np.array([[metrics.iou_3d(pb, gb) for gb in gt] for pb in pred]).reshape(len(pred), len(gt))
        order = np.argsort(-sc, kind="stable")
        self.scores.extend(sc[order])
        for t in self.thresholds:
            free = np.ones(len(gt), bool)
            for i in order:
                cand = np.where(free, iou[i], -1.0)
                j = int(np.argmax(cand)) if len(gt) else -1
                hit = j >= 0 and cand[j] >= t
                if hit:
                    free[j] = False
                self.tp[t].append(hit)

    def centres(self, pred: np.ndarray, gt: np.ndarray, d_det: np.ndarray, d_gt: np.ndarray, d_alone: int) -> None:
        """Truths matched to detections by BEV centre (nearest pairs first, within 1 m); each truth's D label
        against its detection's (``d_alone``, the sample's box-less D, when it has none)."""
        dist = np.linalg.norm(pred[:, None, :2] - gt[None, :, :2], axis=2) if len(pred) else np.zeros((0, len(gt)))
        matched = np.full(len(gt), -1)
        for i, j in greedy_pairs(dist, 1.0):
            matched[j] = i
        for j in range(len(gt)):
            self.d_true.append(int(d_gt[j]))
            if matched[j] >= 0:
                self.pairs_pred.append(pred[matched[j]])
                self.pairs_gt.append(gt[j])
                self.d_pred.append(int(d_det[matched[j]]))
            else:
                self.d_pred.append(d_alone)

    def mask(self, exact: np.ndarray, mine: np.ndarray, in_view: bool) -> None:
        union = np.count_nonzero(exact | mine)
        if union:
            self.mask_iou.append(np.count_nonzero(exact & mine) / union)
            self.mask_in_view.append(in_view)

    def summary(self) -> dict:
        from ..train import metrics

        n_gt = self.n_gt
        out: dict = {"n_gt": int(n_gt), "n_det": len(self.scores)}
        aps = []
        for t in self.thresholds:
            ap = (metrics.average_precision(np.asarray(self.scores), np.asarray(self.tp[t], bool), n_gt) if n_gt
                  else float("nan"))
            out[f"AP@{t:.2f}"] = ap
            aps.append(ap)
        out["AP@0.3"] = out.get("AP@0.30", float("nan"))
        out["AP@avg"] = float(np.mean(aps)) if aps else float("nan")
        out["recall@1m"] = len(self.pairs_gt) / n_gt if n_gt else float("nan")
        if self.pairs_gt:
            pp, gg = np.array(self.pairs_pred), np.array(self.pairs_gt)
            m = metrics.detection_metrics(pp, gg, thresholds=self.thresholds)
            out["Dx"], out["Dy"], out["mean_iou_matched"] = m["Dx"], m["Dy"], m["mean_iou"]
            out["centre_err_median_m"] = float(np.median(np.hypot(*(pp[:, :2] - gg[:, :2]).T)))
            out["height_err_mean_m"] = float(np.mean(np.abs(pp[:, 5] - gg[:, 5])))
        out["D_accuracy"] = float(np.mean(np.array(self.d_true) == np.array(self.d_pred))) if self.d_true \
            else float("nan")
        out["mask_iou"] = float(np.mean(self.mask_iou)) if self.mask_iou else float("nan")
        out["mask_frames"] = len(self.mask_iou)
        iv = np.asarray(self.mask_in_view, bool)
        out["mask_iou_in_view"] = float(np.mean(np.asarray(self.mask_iou)[iv])) if iv.any() else float("nan")
        out["mask_frames_in_view"] = int(iv.sum())
        return out
