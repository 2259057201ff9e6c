#!/usr/bin/env python3
"""The shapes of a checkpoint's learned GPCA curves (issue 14), per DCR block.

Each query's curve is q = v . (1, dx, dy, dx dy, dx^2, dy^2) in key offsets (patches), read as
bowl_spines.py reads it (offsets from the mode's base). Counts, over every query of the grid
(inside and outside a fisheye's circle):
- zero-free bowls: the Hessian of q or -q is positive definite and its floor is above 0, so
  q = 0 has no solution; the conic score -|tau| q^2 then holds the attention around the floor
  (chi eval measures their curve error by the spine, as for the one-sided bowls); under the
  quadratic score -|tau| q a bowl of q is a blob around its floor, elongated along its valley
  (chi eval measures the distance to that whole line);
- bowls with a ring: definite, with the floor below 0, so q = 0 is a small ellipse;
- others: saddles (q = 0 is a hyperbola) and degenerate (semi-definite) Hessians.

Usage: curve_shapes.py CHECKPOINT...   (folders with config.json and model.safetensors)
"""
import argparse

import numpy as np

from bowl_spines import curves


def shape(v):
    """'zero-free bowl', 'bowl with a ring' or 'other' for one curve v (6,)."""
    hessian = np.array([[2 * v[4], v[3]], [v[3], 2 * v[5]]])
    low, high = np.linalg.eigvalsh(hessian)
    if low <= 1e-12 and high >= -1e-12:
        return "other"
    centre = -np.linalg.solve(hessian, v[1:3])
    x, y = centre
    floor = v[0] + v[1] * x + v[2] * y + v[3] * x * y + v[4] * x * x + v[5] * y * y
    return "zero-free bowl" if np.sign(low) * floor > 0 else "bowl with a ring"


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoints", nargs="+")
    args = parser.parse_args()
    rows = []
    for checkpoint in args.checkpoints:
        block = 0
        while True:
            try:
                v = curves(checkpoint, block)
            except SystemExit:  # no such block (or, for block 0, no learned curves: re-raised)
                if block == 0:
                    raise
                break
            kinds = [shape(w) for w in v]
            counts = [kinds.count(k) for k in ("zero-free bowl", "bowl with a ring", "other")]
            rows.append(f"| {checkpoint} | {block} | {len(v)} | " + " | ".join(map(str, counts)) + " |")
            block += 1
    print("| checkpoint | DCR block | queries | zero-free bowls | bowls with a ring | others |")
    print("|---|---|---|---|---|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
