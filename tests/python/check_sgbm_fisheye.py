"""Round trip of experiments/baselines/sgbm_fisheye.py's geometry on a chi fisheye dataset: the
ground-truth range, carried into the rectified pinhole view as z-depth (through
cv2.fisheye's rectification maps) and back to the fisheye pixels (through the script's lookup
and ray stretch), must give the ground truth again up to nearest-pixel sampling.

usage: python3 tests/python/check_sgbm_fisheye.py DATA
"""
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "../../experiments/baselines"))
from sgbm import read_exr  # noqa: E402
from sgbm_fisheye import master_lookup, rectification  # noqa: E402

data = sys.argv[1]
cal = json.load(open(os.path.join(data, "calibration.json")))
K, D, P, size, (mx, my) = rectification(cal, 120.0, 1.0)
w, h = cal["image_size"]
ui, vi, stretch = master_lookup(K, D, P, size, w, h)
gt = read_exr(os.path.join(data, "frames", "000000", "left", "range.exr"))
# rectified z from the fisheye ground truth at the rectified pixel's source
us, vs = np.meshgrid(np.arange(size[0]), np.arange(size[1]))
ray = np.sqrt(1 + ((us - P[0, 2]) / P[0, 0]) ** 2 + ((vs - P[1, 2]) / P[1, 1]) ** 2)
src = gt[np.clip(np.rint(my), 0, h - 1).astype(int), np.clip(np.rint(mx), 0, w - 1).astype(int)]
z = src / ray
# back to the fisheye master pixels
field = ui >= 0
back = np.where(field, z[np.clip(vi, 0, size[1] - 1), np.clip(ui, 0, size[0] - 1)] * stretch, 0)
keep = field & (gt > 0)
rel = np.abs(back[keep] - gt[keep]) / gt[keep]
print(f"{data}: {keep.sum()} pixels in the rectified field, median relative error {np.median(rel):.2e}")
assert keep.sum() > 0.2 * (gt > 0).sum(), "the rectified field covers too little of the circle"
assert np.median(rel) < 0.01, f"round trip median relative error {np.median(rel)}"
