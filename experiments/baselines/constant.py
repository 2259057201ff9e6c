"""The constant-depth reference row: every pixel of every frame predicted at one depth, the
median ground-truth depth of the training datasets (their valid pixels, every frame), written
as `OUT/<frame id>.exr` for `chi eval --data DATA --predictions OUT`. Its median-scaled
metrics are those of predicting each frame's own median everywhere (any constant scales to it).

usage: python3 experiments/baselines/constant.py DATA OUT TRAIN_DATASET [TRAIN_DATASET ...]
"""
import json
import os
import sys

import cv2
import numpy as np

from sgbm import default_pair, read_exr, write_exr


def target(view_dir, model):
    # chi's depth kind: z-depth for pinhole, range otherwise (chi_geometry::DepthKind)
    name = "depth.exr" if model == "pinhole" else "range.exr"
    depth = read_exr(os.path.join(view_dir, name))
    mask = cv2.imread(os.path.join(view_dir, "mask.png"), cv2.IMREAD_UNCHANGED) == 255
    return depth[mask & (depth > 0)]


data, out, train = sys.argv[1], sys.argv[2], sys.argv[3:]
if not train:
    raise SystemExit(__doc__)
values = []
for d in train:
    man = json.load(open(os.path.join(d, "dataset.json")))
    cal = json.load(open(os.path.join(d, "calibration.json")))
    for f in man["frames"]:
        values.append(target(os.path.join(d, "frames", f["id"], default_pair(cal)[0]), cal["opencv_model"]))
constant = float(np.median(np.concatenate(values)))
man = json.load(open(os.path.join(data, "dataset.json")))
master = default_pair(json.load(open(os.path.join(data, "calibration.json"))))[0]
os.makedirs(out, exist_ok=True)
for f in man["frames"]:
    h, w = cv2.imread(os.path.join(data, "frames", f["id"], master, "mask.png"), cv2.IMREAD_UNCHANGED).shape
    write_exr(os.path.join(out, f"{f['id']}.exr"), np.full((h, w), constant, np.float32))
print(f"constant {constant:.4f} m (median over {len(train)} training datasets) -> {out}")
