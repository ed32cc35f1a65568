"""The paper's loss L = Lr + λ1·Ld + λ2·Ls (eqs. 1–4), plus the ranking-score head's own loss.

* Lr — box regression, mean squared error over the 7 values (paper eq. 1; ``box_loss="l1"`` for the
  released code's L1), raw metres / radians; ``box_loss="scaled"``: the mean squared error of each value
  in units of its spread over the training targets (the model's ``box_scale``), the yaw's error wrapped
  to (−π, π] — so that no value's units decide its weight (raw, the yaw's ~3 rad² outweighs the centre's
  ~0.1 m²); ``box_loss="corners"``: the mean squared distance (m²) between the predicted and the true
  box's 8 corners, disentangled (:func:`corner_loss`) — every value in metres, the yaw (or its reverse:
  a box turned by π has the same corners) weighed by how far it moves the corners.
* Ld — binary cross-entropy of D̂ against the in-view label D (models with a visual branch).
* Ls — pixel cross-entropy of the 2-class segmentation against the person mask S (optional class
  weights; the released code used [1, 3]).
* score — BCE of the score head against ``exp(-d²/(2σ²))`` with d the detached horizontal centre error
  (m), σ = ``score_sigma_m``. The head sees a detached feature, so this term trains only the head and
  leaves the paper's network unchanged; it gives AP a per-prediction confidence to rank by.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from avsim.geometry import CORNER_SIGNS

from .settings import BOX_LOSSES


def box_corners(box: torch.Tensor) -> torch.Tensor:
    """Corners ``(B, 8, 3)`` of boxes ``(B, 7)`` (x, y, z, l, w, h, yaw), differentiable: the torch twin of
    :func:`avsim.geometry.box_corners` (same order, :data:`avsim.geometry.CORNER_SIGNS`)."""
    local = torch.as_tensor(CORNER_SIGNS, dtype=box.dtype, device=box.device) * box[:, None, 3:6]
    c, s = torch.cos(box[:, 6:7]), torch.sin(box[:, 6:7])
    return torch.stack([box[:, 0:1] + c * local[..., 0] - s * local[..., 1],
                        box[:, 1:2] + s * local[..., 0] + c * local[..., 1],
                        box[:, 2:3] + local[..., 2]], -1)


def corner_loss(pred: torch.Tensor, true: torch.Tensor) -> torch.Tensor:
    """``box_loss="corners"``: the boxes' mean squared corner distance (m²), disentangled (MonoDIS, Simonelli
    et al. 2019): three times, each with one group of predicted values — the centre, the size, the yaw (or
    its reverse, whichever is nearer) — and the truth for the others, summed; the mean over boxes.
    Disentangled, a yaw the inputs do not show cannot pull the predicted size smaller (which lowers the
    entangled loss: the corners of a smaller box move less when it turns)."""
    target = box_corners(true)

    def part(values: torch.Tensor, cols: slice) -> torch.Tensor:
        mixed = torch.cat([true[:, :cols.start], values[:, cols], true[:, cols.stop:]], 1)
        return ((box_corners(mixed) - target) ** 2).sum(-1).mean(-1)

    yaw = slice(6, 7)
    reverse = torch.cat([pred[:, :6], pred[:, 6:] + torch.pi], 1)
    return (part(pred, slice(0, 3)) + part(pred, slice(3, 6))
            + torch.minimum(part(pred, yaw), part(reverse, yaw))).mean()


def box_regression(pred: torch.Tensor, true: torch.Tensor, box_loss: str = "mse",
                   box_scale: torch.Tensor | None = None) -> torch.Tensor:
    """Lr of boxes ``(B, 7)``: ``box_loss`` is one of :data:`avsim.train.settings.BOX_LOSSES`."""
    if box_loss == "mse":
        return F.mse_loss(pred, true)
    if box_loss == "l1":
        return F.l1_loss(pred, true)
    if box_loss == "scaled":
        if box_scale is None:
            raise ValueError("box_loss 'scaled' needs the model's box_scale")
        err = pred - true
        err = torch.cat([err[:, :6], torch.atan2(torch.sin(err[:, 6:]), torch.cos(err[:, 6:]))], 1)
        return ((err / box_scale) ** 2).mean()
    if box_loss == "corners":
        return corner_loss(pred, true)
    raise ValueError(f"box_loss: {box_loss!r} is not one of {', '.join(BOX_LOSSES)}")


def student_loss(out: dict, batch: dict, *, lambda_det: float = 0.3, lambda_seg: float = 0.3,
                 box_loss: str = "mse", seg_class_weights=None, score_sigma_m: float = 0.3,
                 box_scale: torch.Tensor | None = None) -> dict:
    """Returns {"total": the tensor to back-propagate, "paper": Lt, "box", "det", "seg", "score"};
    ``box_scale`` (7,): the spreads ``box_loss="scaled"`` divides by."""
    box = batch["box"]
    lr = box_regression(out["box"], box, box_loss, box_scale)
    zero = lr.new_zeros(())
    ld = (F.binary_cross_entropy_with_logits(out["d_logit"], batch["d"].float())
          if out.get("d_logit") is not None else zero)
    ls = zero
    if out.get("seg") is not None and "mask" in batch:
        w = (torch.as_tensor(seg_class_weights, dtype=out["seg"].dtype, device=out["seg"].device)
             if seg_class_weights is not None else None)
        ls = F.cross_entropy(out["seg"], batch["mask"], weight=w)
    paper = lr + lambda_det * ld + lambda_seg * ls
    with torch.no_grad():
        err2 = ((out["box"][:, :2] - box[:, :2]) ** 2).sum(1)
        target = torch.exp(-err2 / (2 * score_sigma_m ** 2))
    lsc = F.binary_cross_entropy_with_logits(out["score_logit"], target)
    return {"total": paper + lsc, "paper": paper, "box": lr, "det": ld, "seg": ls, "score": lsc}
