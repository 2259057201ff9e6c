#!/usr/bin/env python3
"""Where training moves the one-sided bowls of gpca.init = "calibrated_segment" (issue 14).

Reads each DCR block's per-query GPCA curves from two checkpoint folders of the same grid, the
start and the trained one: the stored `dcr.J.ca.gpca.coeffs` are offsets from the mode's base
(1, 0, 0, 0, 0, 1), or (1, 0, 0, 0, 0, 0) with gpca.init = "zero", without the constant unless
gpca.learn_constant (chi_model::gpca::Gpca::coefficients), so v = base + offsets with q = v .
(1, dx, dy, dx dy, dx^2, dy^2) in key offsets (patches). It compares the bowls' spines: the line
through the centre along the Hessian's softer eigenvector, inside the rim q = 1 (the curve chi
eval's curve error measures for these bowls). Prints, per block, over the queries whose Hessian
is positive definite in both: the trained/initial spine half-length ratio, how far the centre
moved and how much nearer the query's own position (offset 0) it came, and q at the trained
centre (above 1: the rim is empty, the spine is the centre alone).

Usage: bowl_spines.py START_CHECKPOINT TRAINED_CHECKPOINT   (folders with config.json and
       model.safetensors)
"""
import argparse
import json
import os
import struct

import numpy as np


def tensor(path, key):
    """One float32 tensor of a safetensors file, as float64."""
    with open(path, "rb") as f:
        n = struct.unpack("<Q", f.read(8))[0]
        header = json.loads(f.read(n))
        if key not in header:
            raise SystemExit(f"{path}: no tensor {key} (is it a model with learned GPCA curves?)")
        meta = header[key]
        start, end = meta["data_offsets"]
        f.seek(8 + n + start)
        data = np.frombuffer(f.read(end - start), dtype=np.float32)
        return data.reshape(meta["shape"]).astype(float)


def curves(checkpoint, block):
    """The curves v (N, 6) of one DCR block of a checkpoint folder."""
    with open(os.path.join(checkpoint, "config.json")) as f:
        gpca = json.load(f)["gpca"]
    if gpca["mode"] != "learned":
        raise SystemExit(f"{checkpoint}: gpca.mode is {gpca['mode']!r}, not learned curves")
    offsets = tensor(os.path.join(checkpoint, "model.safetensors"), f"dcr.{block}.ca.gpca.coeffs")
    if offsets.shape[1] == 5:
        offsets = np.concatenate([np.zeros((len(offsets), 1)), offsets], axis=1)
    base = [1.0, 0, 0, 0, 0, 0] if gpca.get("init") == "zero" else [1.0, 0, 0, 0, 0, 1]
    return offsets + np.array(base)


def spine(v):
    """(centre, half-length inside q <= 1, q at the centre), or None without a bowl."""
    hessian = np.array([[2 * v[4], v[3]], [v[3], 2 * v[5]]])
    eigenvalues = np.linalg.eigvalsh(hessian)
    if eigenvalues[0] <= 1e-12:
        return None
    centre = -np.linalg.solve(hessian, v[1:3])
    x, y = centre
    q = v[0] + v[1] * x + v[2] * y + v[3] * x * y + v[4] * x * x + v[5] * y * y
    return centre, np.sqrt(max(0.0, 2 * (1 - q) / eigenvalues[0])), q


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("start", help="checkpoint folder of the start (e.g. a 1-step run)")
    parser.add_argument("trained", help="checkpoint folder of the trained run")
    parser.add_argument("--blocks", type=int, default=2, help="DCR blocks (default 2)")
    args = parser.parse_args()
    for block in range(args.blocks):
        start, trained = curves(args.start, block), curves(args.trained, block)
        if start.shape != trained.shape:
            raise SystemExit(f"block {block}: {start.shape} against {trained.shape}: not the same grid")
        ratio, moved, nearer, q_centre = [], [], [], []
        for v0, v1 in zip(start, trained):
            s0, s1 = spine(v0), spine(v1)
            if s0 is None or s1 is None or s0[1] < 1e-6:
                continue
            ratio.append(s1[1] / s0[1])
            moved.append(np.linalg.norm(s1[0] - s0[0]))
            nearer.append(np.linalg.norm(s0[0]) - np.linalg.norm(s1[0]))
            q_centre.append(s1[2])
        if not ratio:
            print(f"block {block}: no query is a bowl in both checkpoints")
            continue
        p10, p90 = np.percentile(ratio, [10, 90])
        print(
            f"block {block}: {len(ratio)} queries; spine half-length trained/start median "
            f"{np.median(ratio):.2f} (p10 {p10:.2f}, p90 {p90:.2f}); centre moved median "
            f"{np.median(moved):.2f} patches, nearer the query by median {np.median(nearer):.2f}; "
            f"q at the trained centre median {np.median(q_centre):.2f}, above 1 (no rim) for "
            f"{np.mean(np.array(q_centre) > 1):.0%}"
        )


if __name__ == "__main__":
    main()
