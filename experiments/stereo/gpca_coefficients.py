"""How far a checkpoint's learned GPCA coefficients moved from their start: the offsets
`dcr.{j}.ca.gpca.coeffs` (one row per query token, columns dx, dy, dx dy, dx^2, dy^2, and the
constant first with `learn_constant`) are what training added to the starting curve (zero for the
rectilinear and zero starts; for a calibrated start compare two checkpoints' offsets instead).
Prints per block the RMS and largest offset and the mean |offset| per column.

usage: python3 experiments/stereo/gpca_coefficients.py CHECKPOINT_DIR...  (numpy)
"""
import json
import struct
import sys

import numpy as np


def tensors(path):
    """(name, array) of the f32 tensors of a safetensors file whose name holds `coeffs`."""
    raw = open(path, "rb").read()
    n = struct.unpack("<Q", raw[:8])[0]
    header = json.loads(raw[8:8 + n])
    for name, meta in sorted(header.items()):
        if "coeffs" not in name:
            continue
        if meta["dtype"] != "F32":
            sys.exit(f"{path}: {name} is {meta['dtype']}, expected F32")
        start, end = meta["data_offsets"]
        yield name, np.frombuffer(raw[8 + n + start:8 + n + end], dtype=np.float32).reshape(meta["shape"])


for ckpt in sys.argv[1:] or sys.exit(__doc__):
    for name, a in tensors(f"{ckpt}/model.safetensors"):
        cols = " ".join(f"{v:.3f}" for v in np.abs(a).mean(0))
        print(f"{ckpt} {name} {list(a.shape)}: rms {np.sqrt((a ** 2).mean()):.3f}, "
              f"max {np.abs(a).max():.3f}, mean |offset| per column {cols}")
