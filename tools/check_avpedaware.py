"""Run the released AV-PedAware code (github.com/yizhuoyang/AV-PedAware), unmodified, on ``avsim export avpedaware``.

    avsim export avpedaware DATASET EXPORT --clip-s 0.2
    python tools/check_avpedaware.py --avpedaware CHECKOUT --export EXPORT [--work DIR]

Nothing of the released code is copied here; it is imported from CHECKOUT and its own functions run:

1. ``AVpedLoader`` (training mode with its dark augmentation, and ``testing=1``, which also returns the
   LIDAR cloud) on the first samples of the export's training list, and its batches through a
   ``DataLoader`` (the ``testing=1`` batch stacks the clouds, so every cloud must have one size);
2. ``FusionNet`` with random weights on one batch (its constructor asks torchvision for ResNet50 ImageNet
   weights; no weights can be downloaded here, so that one call returns a randomly initialised ResNet50's
   weights instead, and the script says so);
3. one epoch of ``train.py``'s ``train_model`` on a few samples (Adam, its ``regression_loss`` and the
   cross-entropies with its weights, as its ``main`` builds them);
4. ``utils.evaluate.evaluate`` (what ``evaluation.py`` calls) on a few validation samples: Dx, Dy, mAP@0.3.

Two process-level stand-ins, for a headless machine: ``matplotlib.use`` ignores the code's request for the
Tk backend (Agg is used), and (2) above. EXPORT is an ``avsim export avpedaware`` folder (``--clip-s 0.2``:
the released data's 0.2 s clips; an 8-mic array for FusionNet, e.g. ``--scene lab-8mic-ring``). Prints a
table, writes ``--work/report.json``; exit 1 when a step fails.

Needs the released code's requirements, not avsim's, in the running Python: torch, torchvision,
torchaudio, opencv, librosa, matplotlib, scipy, tqdm and open3d (imported by its evaluation), e.g. a
scratch venv (torchaudio: torch 2.9.1 is the newest pair on this machine kind's disk).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import traceback
from pathlib import Path


def _prepare(checkout: Path) -> list[str]:
    """Import-time stand-ins; returns what was changed, for the report."""
    import matplotlib
    import torchvision

    notes = []
    real_use = matplotlib.use

    def use(backend, *a, **k):
        if str(backend).lower().startswith("tk"):
            return None
        return real_use(backend, *a, **k)

    matplotlib.use("Agg")
    matplotlib.use = use
    notes.append("matplotlib.use('TKAgg') ignored (headless): Agg")
    weights = torchvision.models.ResNet50_Weights.IMAGENET1K_V1
    original = torchvision.models._api.WeightsEnum.get_state_dict

    def get_state_dict(self, *a, **k):
        if self is weights:
            return torchvision.models.resnet50(weights=None).state_dict()
        return original(self, *a, **k)

    torchvision.models._api.WeightsEnum.get_state_dict = get_state_dict
    notes.append("ResNet50_Weights.IMAGENET1K_V1: a randomly initialised ResNet50's weights (offline)")
    sys.path.insert(0, str(checkout))
    os.chdir(checkout)
    return notes


def run(checkout: Path, export: Path, n: int = 8) -> dict:
    if not (export / "annotation" / "anotation_train_all" / "trainval.txt").is_file():
        raise SystemExit(f"--export: {export} is not an avsim export avpedaware folder")
    notes = _prepare(checkout)
    import torch

    torch.manual_seed(0)
    paths = {k: str(export / v) for k, v in (("audio", "npy_data"), ("image", "image"), ("detect", "image_detection"),
                                             ("seg", "image_semantic"), ("gt", "gt"), ("lidar", "lidar"))}
    train_lines = (export / "annotation/anotation_train_all/trainval.txt").read_text().splitlines(keepends=True)
    val_lines = (export / "annotation/anotation_test_all/trainval.txt").read_text().splitlines(keepends=True)
    rows = []

    def step(name, fn):
        t0 = time.perf_counter()
        try:
            detail = fn()
            rows.append({"step": name, "ok": True, "detail": detail, "s": round(time.perf_counter() - t0, 1)})
        except Exception as exc:
            rows.append({"step": name, "ok": False, "detail": f"{type(exc).__name__}: {exc}",
                         "trace": traceback.format_exc(limit=4), "s": round(time.perf_counter() - t0, 1)})

    state: dict = {}

    def loader():
        from dataloader.avped_dataloader import AVpedLoader

        ds = AVpedLoader(train_lines[:n], paths["audio"], paths["image"], paths["detect"], paths["seg"], paths["gt"],
                         paths["lidar"], dark_aug=1, testing=0)
        spec, image, gt, detect, segment = ds[0]
        test = AVpedLoader(train_lines[:n], paths["audio"], paths["image"], paths["detect"], paths["seg"],
                           paths["gt"], paths["lidar"], dark_aug=0, testing=1)
        batch = next(iter(torch.utils.data.DataLoader(test, 4)))
        state["train_ds"] = ds
        return (f"{len(train_lines)} train / {len(val_lines)} val lines; spec {tuple(spec.shape)}, image "
                f"{tuple(image.shape)}, gt {tuple(gt.shape)}, detect {int(detect)}, segment {tuple(segment.shape)}; "
                f"testing=1 batch of 4: lidar {tuple(batch[5].shape)}")

    def model():
        from network.avped import FusionNet

        net = FusionNet(0.6)
        batch = next(iter(torch.utils.data.DataLoader(state["train_ds"], 4)))
        p, d, s = net(batch[0], batch[1])
        state["model"] = net
        return f"FusionNet(0.6): p {tuple(p.shape)}, d {tuple(d.shape)}, s {tuple(s.shape)}"

    def train_step():
        from utils.loss import regression_loss

        import train as released_train

        net = state["model"]
        dl = torch.utils.data.DataLoader(state["train_ds"], 4, shuffle=True, drop_last=True)
        opt = torch.optim.Adam(net.parameters(), lr=0.0001, betas=(0.9, 0.999))
        ce = torch.nn.CrossEntropyLoss(torch.tensor([1.0, 1.0]))
        ce2 = torch.nn.CrossEntropyLoss(torch.tensor([1.0, 3.0]))
        loss = released_train.train_model(net, dl, opt, regression_loss, ce, ce2, "cpu")
        return f"train_model: {len(dl)} batches of 4, mean loss {loss:.4f}"

    def evaluation():
        from utils.evaluate import evaluate

        net = state["model"].eval()
        dx, dy, m = evaluate(net, val_lines[:n], paths["audio"], paths["image"], paths["lidar"], paths["gt"], "cpu", 0)
        return f"evaluate on {min(n, len(val_lines))} val samples: Dx {float(dx):.3f} m, Dy {float(dy):.3f} m, mAP@0.3 {float(m):.3f}"

    step("AVpedLoader (train, dark_aug=1; testing=1)", loader)
    if rows[-1]["ok"]:
        step("FusionNet, random weights, one batch", model)
    if len(rows) == 2 and rows[-1]["ok"]:
        step("train.py train_model, one epoch", train_step)
        step("utils.evaluate.evaluate (evaluation.py)", evaluation)
    return {"avpedaware": str(checkout), "export": str(export), "stand_ins": notes, "rows": rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--avpedaware", required=True, type=Path, help="a checkout of the released code")
    ap.add_argument("--export", required=True, type=Path, help="an avsim export avpedaware folder (8 mics)")
    ap.add_argument("--work", type=Path, default=Path("avpedaware-check"), help="where report.json goes")
    ap.add_argument("--samples", type=int, default=8, help="samples per step")
    args = ap.parse_args(argv)
    checkout = args.avpedaware.resolve()
    if not (checkout / "network" / "avped.py").is_file():
        raise SystemExit(f"--avpedaware: {checkout} is not a checkout of the released code (no network/avped.py)")
    work = args.work.resolve()
    work.mkdir(parents=True, exist_ok=True)
    res = run(checkout, args.export.resolve(), args.samples)
    (work / "report.json").write_text(json.dumps(res, indent=1) + "\n")
    print("stand-ins: " + "; ".join(res["stand_ins"]))
    print("| step | ok | s | detail |\n|---|---|---|---|")
    for r in res["rows"]:
        print(f"| {r['step']} | {'ok' if r['ok'] else 'FAIL'} | {r['s']} | {r['detail']} |")
    return 0 if all(r["ok"] for r in res["rows"]) and len(res["rows"]) == 4 else 1


if __name__ == "__main__":
    sys.exit(main())
