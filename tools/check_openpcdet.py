"""Read avsim's KITTI and OpenPCDet-custom exports with OpenPCDet's own dataset classes, unmodified.

    python tools/check_openpcdet.py --openpcdet CHECKOUT --data AVSIM_DATASET [--work DIR]

CHECKOUT is a clone of github.com/open-mmlab/OpenPCDet (nothing of it is copied here, nor built: its
CUDA ops and SharedArray are only imported by modules these readers never call, so they are given empty
stand-ins). The script exports ``--data`` with ``avsim export kitti`` and ``avsim export openpcdet`` into
``--work``, builds OpenPCDet's ``KittiDataset`` and ``CustomDataset`` from its own
``tools/cfgs/dataset_configs/*.yaml`` (data path set to the export, ground-truth sampling off: it needs
database files made by CUDA code), and for every listed frame runs ``get_infos`` (KITTI with
``count_inside_pts``: its own point-in-box count) and ``__getitem__`` (the loader's data pipeline).
Each box OpenPCDet reads is compared with avsim's ``boxes.csv``. Prints a table and writes
``--work/report.json``; exit 1 when a check fails.

Needs, besides avsim's environment: pyyaml, easydict and scikit-image (OpenPCDet's requirements).
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import types
from pathlib import Path

import numpy as np


def _stub(name: str, **attrs) -> None:
    mod = types.ModuleType(name)
    mod.__dict__.update(attrs)
    sys.modules[name] = mod


def import_pcdet(checkout: Path):
    """OpenPCDet's KITTI and custom dataset modules, imported from the checkout without building it."""
    root = checkout / "pcdet"
    if not (root / "datasets" / "kitti" / "kitti_dataset.py").is_file():
        raise SystemExit(f"--openpcdet: {checkout} is not an OpenPCDet checkout (no pcdet/datasets/kitti)")
    # packages whose __init__ imports every dataset (nuscenes, waymo, ...) or builds models: plain paths
    for pkg in ("pcdet", "pcdet.datasets", "pcdet.ops", "pcdet.models"):
        _stub(pkg, __path__=[str(root.joinpath(*pkg.split(".")[1:]))])
    _stub("pcdet.version", __version__="checkout")
    # compiled parts the readers import but never call here
    _stub("pcdet.ops.roiaware_pool3d.roiaware_pool3d_cuda")
    _stub("pcdet.ops.iou3d_nms.iou3d_nms_cuda")
    _stub("SharedArray")
    sys.path.insert(0, str(checkout))
    from pcdet.datasets.custom.custom_dataset import CustomDataset
    from pcdet.datasets.kitti.kitti_dataset import KittiDataset

    return KittiDataset, CustomDataset


def _config(checkout: Path, name: str, data_path: Path):
    import yaml
    from easydict import EasyDict

    cfg = EasyDict(yaml.safe_load((checkout / "tools" / "cfgs" / "dataset_configs" / name).read_text()))
    cfg.DATA_PATH = str(data_path)
    cfg.DATA_AUGMENTOR.AUG_CONFIG_LIST = []
    # keep the point masking and shuffling; voxelisation needs spconv's C++ (cumm), not a reader's concern
    cfg.DATA_PROCESSOR = [p for p in cfg.DATA_PROCESSOR if p.NAME != "transform_points_to_voxels"]
    return cfg


def _boxes(path: Path) -> dict[str, list[np.ndarray]]:
    """avsim boxes.csv: frame id → LIDAR-frame boxes (x, y, z centre, l, w, h, yaw) as OpenPCDet holds them."""
    out: dict[str, list[np.ndarray]] = {}
    with open(path) as fh:
        for r in csv.DictReader(fh):
            out.setdefault(r["frame"], []).append(
                np.array([float(r[k]) for k in ("x", "y", "z", "l", "w", "h", "yaw")]))
    return out


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _compare(got: np.ndarray, want: list[np.ndarray]) -> float:
    """Worst difference (m or rad) between OpenPCDet's boxes and avsim's, matched in order."""
    if len(got) != len(want):
        return float("inf")
    if not len(want):
        return 0.0
    w = np.stack(want)
    d = np.abs(got[:, :6] - w[:, :6]).max()
    return float(max(d, np.abs(_wrap(got[:, 6] - w[:, 6])).max()))


def check(checkout: Path, data: Path, work: Path) -> dict:
    import logging

    kitti_out, custom_out = work / "kitti", work / "openpcdet"
    for fmt, out in (("kitti", kitti_out), ("openpcdet", custom_out)):
        if not out.is_dir():
            p = subprocess.run([sys.executable, "-m", "avsim", "export", fmt, str(data), str(out), "--quiet"],
                               capture_output=True, text=True)
            if p.returncode != 0:
                raise SystemExit(f"avsim export {fmt} failed:\n{p.stderr}")
    KittiDataset, CustomDataset = import_pcdet(checkout)
    log = logging.getLogger("openpcdet")
    rows = []
    for name, cls, cfg_name, out in (("KittiDataset", KittiDataset, "kitti_dataset.yaml", kitti_out),
                                     ("CustomDataset", CustomDataset, "custom_dataset.yaml", custom_out)):
        cfg = _config(checkout, cfg_name, out)
        boxes = _boxes(out / "boxes.csv")
        for split in ("train", "val"):
            ids = [s.strip() for s in (out / "ImageSets" / f"{split}.txt").read_text().split()]
            ds = cls(dataset_cfg=cfg, class_names=["Pedestrian"], training=False, root_path=out, logger=log)
            ds.set_split(split) if split != ds.split else None
            try:
                if name == "KittiDataset":
                    infos = ds.get_infos(num_workers=1, has_label=True, count_inside_pts=True, sample_id_list=ids)
                else:
                    infos = ds.get_infos(["Pedestrian"], num_workers=1, has_label=True, sample_id_list=ids)
                worst = max((_compare(i["annos"]["gt_boxes_lidar"], boxes.get(i["point_cloud"]["lidar_idx"], []))
                             for i in infos), default=0.0)
                inside = [int(n) for i in infos for n in i["annos"].get("num_points_in_gt", [])]
                # the loader's pipeline on the infos just made (kept in memory: no pickle files are read)
                if name == "KittiDataset":
                    ds.kitti_infos = infos
                else:
                    ds.custom_infos = infos
                first = ds[0] if len(infos) else {}
                rows.append({"reader": name, "split": split, "frames": len(ids), "infos": len(infos),
                             "worst_box_difference": worst,
                             "min_points_in_a_box": min(inside) if inside else None,
                             "median_points_in_a_box": float(np.median(inside)) if inside else None,
                             "getitem_keys": sorted(first)[:12], "points_shape": list(first["points"].shape)
                             if "points" in first else None,
                             "ok": bool(worst < 1e-4 and len(infos) == len(ids) and "points" in first)})
            except Exception as exc:  # a reader that fails is the finding, not a crash of the check
                rows.append({"reader": name, "split": split, "frames": len(ids), "ok": False,
                             "error": f"{type(exc).__name__}: {exc}"})
    return {"openpcdet": str(checkout), "data": str(data), "rows": rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--openpcdet", required=True, type=Path, help="an OpenPCDet checkout")
    ap.add_argument("--data", required=True, type=Path, help="an avsim dataset with LIDAR scans")
    ap.add_argument("--work", type=Path, default=Path("openpcdet-check"), help="exports and report.json")
    args = ap.parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    res = check(args.openpcdet.resolve(), args.data.resolve(), args.work.resolve())
    (args.work / "report.json").write_text(json.dumps(res, indent=1, default=str) + "\n")
    print("| reader | split | frames | infos | worst box difference | points in a box (min / median) | "
          "__getitem__ points | ok |")
    print("|---|---|---|---|---|---|---|---|")
    for r in res["rows"]:
        if "error" in r:
            print(f"| {r['reader']} | {r['split']} | {r['frames']} | — | {r['error']} | | | FAIL |")
            continue
        print(f"| {r['reader']} | {r['split']} | {r['frames']} | {r['infos']} | {r['worst_box_difference']:.2g} | "
              f"{r['min_points_in_a_box']} / {r['median_points_in_a_box']} | {r['points_shape']} | "
              f"{'ok' if r['ok'] else 'FAIL'} |")
    return 0 if all(r["ok"] for r in res["rows"]) else 1


if __name__ == "__main__":
    sys.exit(main())
