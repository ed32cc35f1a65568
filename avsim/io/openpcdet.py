"""OpenPCDet's custom-dataset export of the LIDAR scans (``avsim export openpcdet``); the scans and their
label boxes come from :mod:`avsim.io.scan_labels`.

``OUT/points/NNNNNN.npy`` N × 4 float32, ``OUT/labels/NNNNNN.txt`` lines ``x y z dx dy dz heading_angle
Pedestrian`` with the box centre in the LIDAR frame, ``OUT/ImageSets``, plus ``OUT/avsim_custom_dataset.yaml``,
the dataset settings for a 360° indoor rig (see docs/openpcdet.md).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..geometry import box_corners, to_frame
from .files import one_writer, write_bytes, write_text
from .scan_labels import CLASS, Frame, Written, box_growth, export_frames, split_counts, write_sidecars


def openpcdet_yaml(frames: list[Written], voxel_xy: float = 0.05, voxel_z: float = 0.1) -> str:
    """OpenPCDet custom-dataset settings for these scans: a point-cloud range that holds every point,
    label box and (when meta.json gives room.bounds_m) the whole room around the LIDAR (x, y symmetric,
    2·X / voxel_xy a multiple of 16; z spanning 40 voxels from just under the floor)."""
    pts = [f.bounds for f in frames] + [np.zeros((1, 3))]
    for f in frames:   # the label boxes and, when meta.json has them, the room's corners (floor included)
        pts += [box_corners(b) for _, _, _, b, _ in f.boxes]
        bounds = (f.meta.get("room") or {}).get("bounds_m")
        if bounds is not None:
            T = np.asarray(f.meta["lidar"]["world_from_lidar"], float)
            c = np.array([[x, y, z] for x in (bounds[0][0], bounds[1][0]) for y in (bounds[0][1], bounds[1][1])
                          for z in (bounds[0][2], bounds[1][2])], float)
            pts.append(to_frame(T, c))
    every = np.concatenate(pts)
    # x, y: symmetric (360°), 2·X / voxel_xy a multiple of 16 → X a multiple of 8 voxels
    unit = 8 * voxel_xy
    half = max(math.ceil(float(np.max(np.abs(every[:, :2]))) / unit), 1) * unit
    # z: 40 voxels, from just under the floor; a coarser voxel where the room is taller than that
    zlo = math.floor(float(every[:, 2].min()) / voxel_z) * voxel_z
    span = float(every[:, 2].max()) - zlo
    if span > 40 * voxel_z:
        voxel_z = math.ceil(span / 40 / 0.05) * 0.05
    zhi = zlo + 40 * voxel_z
    return f"""# OpenPCDet custom dataset settings written by avsim for a 360° indoor rig (docs/openpcdet.md)
DATASET: 'CustomDataset'
DATA_PATH: '../data/custom'
POINT_CLOUD_RANGE: [{-half:.2f}, {-half:.2f}, {zlo:.2f}, {half:.2f}, {half:.2f}, {zhi:.2f}]
# voxel-based models: VOXEL_SIZE [{voxel_xy}, {voxel_xy}, {voxel_z}] (PointRCNN uses points, no voxels)
MAP_CLASS_TO_KITTI: {{'Pedestrian': 'Pedestrian'}}
DATA_SPLIT: {{'train': train, 'test': val}}
INFO_PATH: {{'train': [custom_infos_train.pkl], 'test': [custom_infos_val.pkl]}}
POINT_FEATURE_ENCODING: {{
    encoding_type: absolute_coordinates_encoding,
    used_feature_list: ['x', 'y', 'z', 'intensity'],
    src_feature_list: ['x', 'y', 'z', 'intensity'],
}}
DATA_AUGMENTOR:
    DISABLE_AUG_LIST: ['placeholder']
    AUG_CONFIG_LIST:
        - NAME: gt_sampling
          USE_ROAD_PLANE: False
          DB_INFO_PATH: [custom_dbinfos_train.pkl]
          PREPARE: {{filter_by_min_points: ['Pedestrian:10']}}
          SAMPLE_GROUPS: ['Pedestrian:2']
          NUM_POINT_FEATURES: 4
          DATABASE_WITH_FAKELIDAR: False
          REMOVE_EXTRA_WIDTH: [0.0, 0.0, 0.0]
          LIMIT_WHOLE_SCENE: True
        - NAME: random_world_flip
          ALONG_AXIS_LIST: ['x', 'y']
        - NAME: random_world_rotation
          WORLD_ROT_ANGLE: [-3.14159265, 3.14159265]
        - NAME: random_world_scaling
          WORLD_SCALE_RANGE: [0.95, 1.05]
DATA_PROCESSOR:
    - NAME: mask_points_and_boxes_outside_range
      REMOVE_OUTSIDE_BOXES: True
    - NAME: sample_points
      NUM_POINTS: {{'train': 16384, 'test': 16384}}
    - NAME: shuffle_points
      SHUFFLE_ENABLED: {{'train': True, 'test': False}}
"""


@one_writer
def export_openpcdet(dataset_dir, out_dir, min_points: int = 1, val_fraction: float = 0.2,
                     progress=None, enclose_returns: bool = True) -> dict:
    """Write OpenPCDet's custom-dataset layout (points/*.npy, labels/*.txt, ImageSets/) and
    ``avsim_custom_dataset.yaml`` into ``out_dir``. Returns a summary, also written to export.json.
    ``enclose_returns``: label boxes grown to hold each walker's returns (:func:`scan_labels`)."""
    import io

    out = Path(out_dir)

    def write(i: int, f: Frame) -> None:
        name = f"{i:06d}"
        buf = io.BytesIO()
        np.save(buf, np.ascontiguousarray(f.points, "<f4"))
        write_bytes(out / "points" / f"{name}.npy", buf.getvalue())
        write_text(out / "labels" / f"{name}.txt",
                      "".join(" ".join(f"{v:.4f}" for v in b) + f" {CLASS}\n" for _, _, _, b, _ in f.boxes))

    frames, splits = export_frames(dataset_dir, min_points, val_fraction, progress, enclose_returns, write)
    n_labels = sum(len(f.boxes) for f in frames)
    write_sidecars(out, frames, splits)
    write_text(out / "avsim_custom_dataset.yaml", openpcdet_yaml(frames))
    summary = {"format": "openpcdet-custom", "frames": len(frames), "labels": n_labels, "class": CLASS,
               "min_points": min_points, **box_growth(frames, enclose_returns),
               "label_time": "median firing time of the walker's points in the scan",
               "splits": split_counts(frames, splits)}
    write_text(out / "export.json", json.dumps(summary, indent=1) + "\n")
    return summary
