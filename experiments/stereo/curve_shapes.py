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

Usage: curve_shapes.py [--blocks N] CHECKPOINT...   (folders with config.json and
       model.safetensors)
"""
import argparse

from bowl_spines import curves, spine


def shape(v):
    """'zero-free bowl', 'bowl with a ring' or 'other' for one curve v (6,): a bowl is v or -v
    with a positive definite Hessian (bowl_spines.spine), its floor the q at the centre."""
    for w in (v, -v):
        bowl = spine(w)
        if bowl is not None:
            return "zero-free bowl" if bowl[2] > 0 else "bowl with a ring"
    return "other"


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoints", nargs="+")
    parser.add_argument("--blocks", type=int, default=2, help="DCR blocks (default 2)")
    args = parser.parse_args()
    rows = []
    for checkpoint in args.checkpoints:
        for block in range(args.blocks):
            kinds = [shape(w) for w in curves(checkpoint, block)]
            counts = [kinds.count(k) for k in ("zero-free bowl", "bowl with a ring", "other")]
            rows.append(f"| {checkpoint} | {block} | {len(kinds)} | " + " | ".join(map(str, counts)) + " |")
    print("| checkpoint | DCR block | queries | zero-free bowls | bowls with a ring | others |")
    print("|---|---|---|---|---|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
