#!/usr/bin/env python3
"""Is the self-supervised objective right on chi's rectified pinhole data?

For every frame of the given datasets (192x64 rectified pinhole pairs of
experiments/stereo/render.sh) this warps the right image into the left with a disparity map and
measures the paper's photometric error, kappa (1 - SSIM) / 2 + (1 - kappa) |L1| (3x3 SSIM with
replicated edges, kappa = 0.85, as chi_train::losses::photometric_error), over the pixels whose
match lies inside the right image (the loss's validity mask). Disparity maps compared:

  truth     the renderer's disparity.exr (exact);
  constant  each frame's median true disparity everywhere;
  DIR       depth EXRs written by `chi infer --data` (disparity = f B / depth), one per --pred.

For each --pred it also reports the gross outliers (pixels predicted more than 2x too far):
their share of the pixels, the share of the AbsRel they carry, the share of them whose true
match lies outside the right image (x < disparity: the left border strip), and the 99th
percentile of the prediction. It also runs a winner-take-all search of the same error over integer disparities 0..MAX per
pixel and reports how often its minimum lies within 1 px of the truth (how well the
photometric error itself locates the match, before any network) and the share of pixels whose
match leaves the image (which the loss does not see).

Usage:
  photometric_check.py DATASET... [--pred NAME=DIR ...]
DIR holds one subfolder per dataset name with NNNNNN.exr (chi infer --data D --out DIR/NAME).
"""
import argparse
import json
import pathlib
import sys

import numpy as np

try:
    import cv2
    import OpenEXR
except ImportError as e:  # pragma: no cover
    sys.exit(f"photometric_check.py needs opencv-python and OpenEXR: {e}")

KAPPA = 0.85


def read_exr(path):
    channels = OpenEXR.File(str(path)).channels()
    return next(iter(channels.values())).pixels.astype(np.float64)


def box3(x):
    return cv2.blur(x, (3, 3), borderType=cv2.BORDER_REPLICATE)


def photometric_error(a, b):
    """Per-pixel error (H, W) of two (H, W, 3) images in [0, 1]."""
    c1, c2 = 0.01**2, 0.03**2
    ma, mb = box3(a), box3(b)
    sa = box3(a * a) - ma * ma
    sb = box3(b * b) - mb * mb
    sab = box3(a * b) - ma * mb
    ssim = ((2 * ma * mb + c1) * (2 * sab + c2)) / ((ma * ma + mb * mb + c1) * (sa + sb + c2))
    dssim = np.clip((1 - ssim) / 2, 0, 1).mean(axis=2)
    return KAPPA * dssim + (1 - KAPPA) * np.abs(a - b).mean(axis=2)


def warp_right_into_left(right, disparity):
    """Right image sampled at (x - d, y), bilinear; valid where the sample is inside."""
    h, w = disparity.shape
    xs = np.arange(w)[None, :] - disparity
    ys = np.repeat(np.arange(h)[:, None], w, axis=1).astype(np.float32)
    warped = cv2.remap(right.astype(np.float32), xs.astype(np.float32), ys, cv2.INTER_LINEAR,
                       borderMode=cv2.BORDER_REPLICATE).astype(np.float64)
    valid = (xs >= 0) & (xs <= w - 1)
    return warped, valid


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("datasets", nargs="+", type=pathlib.Path)
    ap.add_argument("--pred", action="append", default=[], help="NAME=DIR of chi infer output")
    ap.add_argument("--max-disparity", type=int, default=64)
    ap.add_argument("--frames", type=int, default=0, help="at most this many frames a dataset")
    args = ap.parse_args()
    preds = [p.split("=", 1) for p in args.pred]
    rows = {}
    wta = {"within_1px": [], "out_of_image": []}
    for data in args.datasets:
        # the default pair's f B (calibration.json reads the same in format versions 1 and 2)
        cal = json.loads((data / "calibration.json").read_text())
        fb = cal["k1"][0][0] * float(np.linalg.norm(cal["t"]))
        frames = sorted((data / "frames").iterdir())
        if args.frames:
            frames = frames[: args.frames]
        for frame in frames:
            left = cv2.imread(str(frame / "left/rgb.png"))[:, :, ::-1] / 255.0
            right = cv2.imread(str(frame / "right/rgb.png"))[:, :, ::-1] / 255.0
            truth = read_exr(frame / "left/disparity.exr")
            known = np.isfinite(truth) & (truth > 0)
            maps = {"truth": np.where(known, truth, 0.0),
                    "constant": np.full_like(truth, np.median(truth[known]))}
            for name, folder in preds:
                depth = read_exr(pathlib.Path(folder) / data.name / f"{frame.name}.exr")
                maps[name] = fb / np.maximum(depth, 1e-6)
            for name, disparity in maps.items():
                warped, valid = warp_right_into_left(right, disparity)
                err = photometric_error(left, warped)
                row = rows.setdefault(name, {"error": [], "valid": [], "abs_rel": [], "far": [],
                                             "far_rel": [], "rel": [], "far_border": [], "pred": []})
                row["error"].append(err[valid].mean())
                row["valid"].append(valid.mean())
                depth_rel = np.abs(fb / np.maximum(disparity, 1e-6) - fb / truth)[known] / (fb / truth[known])
                row["abs_rel"].append(depth_rel.mean())
                far = disparity[known] < 0.5 * truth[known]
                border = (np.arange(truth.shape[1])[None, :] < truth)[known]
                row["far"].append(far.sum())
                row["far_rel"].append(depth_rel[far].sum())
                row["rel"].append(depth_rel.sum())
                row["far_border"].append((far & border).sum())
                row["pred"].append(fb / np.maximum(disparity[known], 1e-6))
            volume = np.stack([photometric_error(left, warp_right_into_left(right, np.full_like(truth, d))[0])
                               for d in range(args.max_disparity + 1)])
            best = volume.argmin(axis=0)
            inside = known & (np.arange(truth.shape[1])[None, :] - truth >= 0)
            wta["within_1px"].append((np.abs(best - truth)[inside] <= 1).mean())
            wta["out_of_image"].append(1 - inside[known].mean())
    print("| disparity map | photometric error (valid px) | valid share | AbsRel vs truth |")
    print("|---|---:|---:|---:|")
    for name, row in rows.items():
        print(f"| {name} | {np.mean(row['error']):.4f} | {np.mean(row['valid']):.3f} | "
              f"{np.mean(row['abs_rel']):.3f} |")
    print()
    print("| disparity map | > 2x too far | their share of the AbsRel | of them, match outside the right image | prediction p99 (m) |")
    print("|---|---:|---:|---:|---:|")
    for name, row in rows.items():
        if name in ("truth", "constant"):
            continue
        far, pixels = np.sum(row["far"]), sum(len(p) for p in row["pred"])
        print(f"| {name} | {100 * far / pixels:.1f} % | {100 * np.sum(row['far_rel']) / np.sum(row['rel']):.0f} % | "
              f"{100 * np.sum(row['far_border']) / max(far, 1):.0f} % | {np.percentile(np.concatenate(row['pred']), 99):.1f} |")
    print()
    print(f"winner-take-all over 0..{args.max_disparity} px: within 1 px of the truth on "
          f"{100 * np.mean(wta['within_1px']):.1f} % of the pixels whose match is inside the image; "
          f"{100 * np.mean(wta['out_of_image']):.1f} % of the pixels match outside it")


if __name__ == "__main__":
    main()
