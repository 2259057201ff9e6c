"""Does a stereo checkpoint read depth from the second view? Shifts only the reference image
of one frame by S px to the left (right'(x) = right(x + S): every match moves S px further,
a larger disparity) and prints the median predicted depth of `chi infer` for each shift; a
model that uses the reference view predicts nearer depth as S grows.

usage: python3 experiments/stereo/shift_check.py "CHI" CHECKPOINT FRAME_DIR [SHIFT...]
       (FRAME_DIR: a dataset's frames/<id>; default shifts 0 4 8 16)
"""
import json
import os
import subprocess
import sys
import tempfile

import cv2
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "../baselines"))
from sgbm import default_pair, read_exr  # noqa: E402

chi, checkpoint, frame = sys.argv[1], sys.argv[2], sys.argv[3]
shifts = [int(s) for s in sys.argv[4:]] or [0, 4, 8, 16]
# the dataset of the frame (FRAME_DIR is <dataset>/frames/<id>) and its default pair's
# cameras, whose geometry `chi infer --rig` reads
dataset = os.path.dirname(os.path.dirname(os.path.abspath(frame)))
master, reference = default_pair(json.load(open(os.path.join(dataset, "calibration.json"))))
right = cv2.imread(os.path.join(frame, reference, "rgb.png"))
out = tempfile.mkdtemp()
medians = {}
for s in shifts:
    shifted = np.concatenate([right[:, s:], np.repeat(right[:, -1:], s, axis=1)], axis=1) if s else right
    cv2.imwrite(os.path.join(out, f"right-{s}.png"), shifted)
    depth = os.path.join(out, f"depth-{s}.exr")
    subprocess.run(chi.split() + ["infer", "--checkpoint", checkpoint,
                                  "--left", os.path.join(frame, master, "rgb.png"),
                                  "--right", os.path.join(out, f"right-{s}.png"),
                                  "--rig", dataset,
                                  "--out", depth],
                   check=True, capture_output=True)
    medians[s] = float(np.median(read_exr(depth)))
print(checkpoint, frame, " ".join(f"shift {s} px: {m:.3f} m" for s, m in medians.items()))
