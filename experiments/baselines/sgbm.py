"""OpenCV StereoSGBM on a chi pinhole dataset, scored with `chi eval`'s definitions.

For every frame: SGBM disparity of the left (master) view from the rectified pair
(chi's pinhole pairs are rectified: identical cameras, baseline along x), depth
z = fx * baseline / d (a rig whose right camera is turned, `chi render --toe-in/--roll`, is
first rectified by cv2.stereoRectify with alpha = 1, see Rectification; it has no D1), and the metrics of `chi eval` (crates/chi-train/src/metrics.rs):
per image over the pixels with mask.png = 255 and ground truth > 0, ground truth and
prediction clamped to [0.001, cap], median scaling by median(gt) / median(pred), KITTI's
per-image means, D1 (disparity error > 3 px and > 5 %) with the fg/bg split of
foreground.png. Two rows:

- valid: over the pixels where SGBM gives a disparity (its density is reported: the share of
  the evaluated ground-truth pixels it covers);
- filled: every evaluated pixel, the holes filled by KITTI's background interpolation (each
  hole of a row takes the smaller of the nearest valid disparities left and right of it; a
  row without one keeps the frame's smallest valid disparity).

The filled depth is written as `OUT/<frame id>.exr` (float32, channel Y, metres), which
`chi eval --data DATA --predictions OUT` scores to the same numbers (tested in .ci/run).

SGBM parameters (OpenCV's recommended form, mode SGBM_3WAY): block size 5, P1 = 8 * 3 * 5^2,
P2 = 32 * 3 * 5^2, disp12MaxDiff 1, uniquenessRatio 10, speckleWindowSize 100,
speckleRange 2, minDisparity 0, numDisparities the smallest multiple of 16 covering
fx * baseline / --near (default 0.5 m), at most the image width minus 16.

usage: pip install opencv-python-headless OpenEXR numpy
       python3 experiments/baselines/sgbm.py DATA OUT [--cap 80] [--near 0.5]
writes OUT/<frame id>.exr, OUT/sgbm.json and prints a markdown table.
"""
import argparse
import json
import math
import os

import cv2
import numpy as np
import OpenEXR

MIN_DEPTH = 1e-3


def default_pair(cal):
    """The camera names (view folders) of a dataset's default pair: calibration.json's first
    pair, left/right in a version-1 dataset. Its calibration is the file's top-level fields."""
    if "pairs" in cal:
        return cal["pairs"][0]["master"], cal["pairs"][0]["reference"]
    return "left", "right"


def read_exr(path):
    return np.asarray(OpenEXR.File(path).parts[0].channels["Y"].pixels, dtype=np.float32)


def write_exr(path, values):
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    tmp = path + ".tmp"
    OpenEXR.File(header, {"Y": np.ascontiguousarray(values, dtype=np.float32)}).write(tmp)
    os.replace(tmp, path)


def depth_metrics(pred, gt, valid, cap, median_scaling):
    """chi_train::metrics::depth_metrics of one image (f64, as chi computes it)."""
    keep = valid & (gt > 0)
    p = pred[keep].astype(np.float64)
    g = np.clip(gt[keep].astype(np.float64), MIN_DEPTH, max(cap, MIN_DEPTH))
    if p.size == 0:
        return None
    scale = np.median(g) / max(np.median(p), MIN_DEPTH) if median_scaling else 1.0
    # chi clamps with max/min, which map NaN to the lower bound
    p = np.nan_to_num(p * scale, nan=MIN_DEPTH)
    p = np.minimum(np.maximum(p, MIN_DEPTH), max(cap, MIN_DEPTH))
    ratio = np.maximum(g / p, p / g)
    return {
        "abs_rel": float(np.mean(np.abs(g - p) / g)),
        "sq_rel": float(np.mean((g - p) ** 2 / g)),
        "rmse": float(np.sqrt(np.mean((g - p) ** 2))),
        "rmse_log": float(np.sqrt(np.mean((np.log(g) - np.log(p)) ** 2))),
        "a1": float(np.mean(ratio < 1.25)),
        "a2": float(np.mean(ratio < 1.25**2)),
        "a3": float(np.mean(ratio < 1.25**3)),
        "pixels": int(p.size),
    }


def d1(pred_disp, gt_disp, valid, fg):
    """chi_train::metrics::d1 of one image."""
    keep = valid & (gt_disp > 0)
    err = np.abs(pred_disp - gt_disp)
    with np.errstate(invalid="ignore"):
        good = (err <= 3.0) | (err <= 0.05 * gt_disp)
    bad = keep & ~good
    share = lambda m: float(bad[m].sum() / m.sum()) if m.sum() > 0 else None
    out = {"all": share(keep) or 0.0, "pixels": int(keep.sum()), "bg": None, "fg": None}
    if fg is not None:
        out["bg"], out["fg"] = share(keep & ~fg), share(keep & fg)
    return out


def mean(rows, keys):
    used = [r for r in rows if r is not None]
    out = {k: float(np.mean([r[k] for r in used])) for k in keys}
    out["pixels"] = int(sum(r["pixels"] for r in used))
    return out


def d1_mean(rows):
    """chi_train::metrics::D1::mean: `all` over images with pixels, bg / fg where present."""
    def avg(values):
        return float(np.mean(values)) if values else None
    return {
        "all": avg([r["all"] for r in rows if r["pixels"] > 0]) or 0.0,
        "bg": avg([r["bg"] for r in rows if r["bg"] is not None]),
        "fg": avg([r["fg"] for r in rows if r["fg"] is not None]),
        "pixels": int(sum(r["pixels"] for r in rows)),
    }


def fill_background(disp, ok):
    """KITTI's background interpolation of the holes (~ok) of each row."""
    out = disp.copy()
    fallback = disp[ok].min() if ok.any() else 0.0
    for y in range(disp.shape[0]):
        xs = np.flatnonzero(ok[y])
        if xs.size == 0:
            out[y] = fallback
            continue
        cols = np.arange(disp.shape[1])
        left = np.searchsorted(xs, cols, side="right") - 1
        right = np.searchsorted(xs, cols, side="left")
        lv = np.where(left >= 0, disp[y, xs[np.clip(left, 0, xs.size - 1)]], np.inf)
        rv = np.where(right < xs.size, disp[y, xs[np.clip(right, 0, xs.size - 1)]], np.inf)
        out[y] = np.where(ok[y], disp[y], np.minimum(lv, rv))
    return out


BLOCK = 5


def sgbm_disparity(left, right, num_disp):
    """SGBM disparity of the left view of a rectified pair with the parameters above, pixels
    (0 or negative where SGBM gives none)."""
    sgbm = cv2.StereoSGBM_create(
        minDisparity=0, numDisparities=num_disp, blockSize=BLOCK,
        P1=8 * 3 * BLOCK**2, P2=32 * 3 * BLOCK**2, disp12MaxDiff=1,
        uniquenessRatio=10, speckleWindowSize=100, speckleRange=2,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    return sgbm.compute(left, right).astype(np.float32) / 16.0


class Rectification:
    """A pair whose right camera is turned (calibration.json's R is not I): cv2.stereoRectify
    turns both views to a common rectified frame, SGBM runs there, and each left pixel reads
    the disparity at its rectified position (nearest pixel): z_rect = f' |T| / d, the point
    z_rect (u' - cx', v' - cy', f') / f' in the rectified frame, its z in the left camera
    (R1^T) is the depth. alpha = 1 keeps every left pixel inside the rectified image (which is
    shrunk to hold them); one that still falls outside has no SGBM disparity (filled: the
    frame's smallest valid disparity)."""

    def __init__(self, K, R, T, size):
        w, h = size
        D = np.zeros(5)
        R1, R2, P1, P2, _, _, _ = cv2.stereoRectify(
            K, D, K, D, (w, h), R, T.reshape(3, 1), flags=cv2.CALIB_ZERO_DISPARITY, alpha=1)
        self.maps = [cv2.initUndistortRectifyMap(K, D, Ri, Pi, (w, h), cv2.CV_32FC1)
                     for Ri, Pi in [(R1, P1), (R2, P2)]]
        self.f, self.cx, self.cy = P1[0, 0], P1[0, 2], P1[1, 2]
        self.fb = -P2[0, 3]  # f' times the rectified baseline (|T|)
        # every left pixel's position in the rectified left image
        ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
        pts = np.stack([xs.ravel(), ys.ravel()], 1).reshape(-1, 1, 2)
        rect = cv2.undistortPoints(pts, K, D, R=R1, P=P1).reshape(h, w, 2)
        self.u, self.v = rect[..., 0].astype(np.float32), rect[..., 1].astype(np.float32)
        ray = np.stack([(self.u - self.cx) / self.f, (self.v - self.cy) / self.f, np.ones_like(self.u)], -1)
        self.z_per_z_rect = (ray @ R1)[..., 2]  # (R1^T ray).z
        self.inside = (self.u >= 0) & (self.v >= 0) & (self.u <= w - 1) & (self.v <= h - 1)

    def disparity(self, left, right, num_disp):
        """The rectified disparity at every left pixel, where it is valid, and the filled one."""
        rl, rr = (cv2.remap(img, mx, my, cv2.INTER_LINEAR) for img, (mx, my) in zip([left, right], self.maps))
        disp = sgbm_disparity(rl, rr, num_disp)
        filled = fill_background(disp, disp > 0)
        at = lambda img: cv2.remap(img, self.u, self.v, cv2.INTER_NEAREST, borderValue=0)
        d, f = at(disp), at(filled)
        ok = self.inside & (d > 0)
        f = np.where(self.inside & (f > 0), f, filled[filled > 0].min() if (filled > 0).any() else 1.0)
        return d, ok, f

    def z_depth(self, disp):
        """Left z-depth of the rectified disparities read at each left pixel."""
        return self.fb / np.maximum(disp, 1e-6) * self.z_per_z_rect


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("data")
    ap.add_argument("out")
    ap.add_argument("--cap", type=float, default=80.0, help="depth cap, metres (as chi eval --cap)")
    ap.add_argument("--near", type=float, default=0.5, help="nearest depth SGBM searches, metres")
    args = ap.parse_args()
    man = json.load(open(os.path.join(args.data, "dataset.json")))
    cal = json.load(open(os.path.join(args.data, "calibration.json")))
    if cal["opencv_model"] != "pinhole":
        raise SystemExit(f"{args.data}: a {cal['opencv_model']} dataset; this script runs on pinhole (rectified) pairs")
    K = np.array(cal["k1"])
    R, T = np.array(cal["r"]), np.array(cal["t"], dtype=np.float64)
    if not (T[0] < 0 and abs(T[0]) >= abs(T[1])):
        raise SystemExit(f"{args.data}: the default pair's reference is not to the master's right "
                         f"(T = {T.tolist()}); this script matches along rows, left to right")
    master, reference = default_pair(cal)
    aligned = np.allclose(R, np.eye(3), atol=1e-12) and np.allclose(T[1:], 0, atol=1e-12)
    rectify = None if aligned else Rectification(K, R, T, cal["image_size"])
    fx, baseline = K[0, 0], float(np.linalg.norm(cal["t"]))
    os.makedirs(args.out, exist_ok=True)
    # the search range covers --near in the image SGBM sees (the rectified one for a turned rig)
    fb_seen = rectify.fb if rectify is not None else fx * baseline
    num_disp = 16 * math.ceil(fb_seen / args.near / 16)
    frames, raw_v, med_v, raw_f, med_f, d1_v, d1_f, density = [], [], [], [], [], [], [], []
    for frame in man["frames"]:
        d = os.path.join(args.data, "frames", frame["id"])
        left = cv2.imread(os.path.join(d, master, "rgb.png"))
        right = cv2.imread(os.path.join(d, reference, "rgb.png"))
        h, w = left.shape[:2]
        nd = max(16, min(num_disp, 16 * ((w - 16) // 16)))
        if rectify is not None:
            disp, ok, filled = rectify.disparity(left, right, nd)
        else:
            disp = sgbm_disparity(left, right, nd)
            ok = disp > 0
            filled = fill_background(disp, ok)
        gt = read_exr(os.path.join(d, master, "depth.exr"))
        mask = cv2.imread(os.path.join(d, master, "mask.png"), cv2.IMREAD_UNCHANGED) == 255
        fg_path = os.path.join(d, master, "foreground.png")
        fg = cv2.imread(fg_path, cv2.IMREAD_UNCHANGED) == 255 if os.path.exists(fg_path) else None
        valid = mask & (gt > 0)
        with np.errstate(divide="ignore"):
            if rectify is not None:
                depth_v = np.where(ok, rectify.z_depth(disp), 0.0).astype(np.float32)
                depth_f = rectify.z_depth(filled).astype(np.float32)
            else:
                depth_v = np.where(ok, fx * baseline / np.maximum(disp, 1e-6), 0.0).astype(np.float32)
                depth_f = (fx * baseline / np.maximum(filled, 1e-6)).astype(np.float32)
            # f32 as chi eval computes it: (fx * baseline) as f32 / z
            gt_disp = np.where(gt > 0, np.float32(fx * baseline) / gt, 0.0).astype(np.float32)
        write_exr(os.path.join(args.out, f"{frame['id']}.exr"), depth_f)
        # disparity of the written depth, as chi eval computes it (fb / z in f32)
        disp_f = (np.float32(fx * baseline) / depth_f).astype(np.float32)
        raw_v.append(depth_metrics(depth_v, gt, valid & ok, args.cap, False))
        med_v.append(depth_metrics(depth_v, gt, valid & ok, args.cap, True))
        raw_f.append(depth_metrics(depth_f, gt, valid, args.cap, False))
        med_f.append(depth_metrics(depth_f, gt, valid, args.cap, True))
        if rectify is None:  # D1 is defined on a rectified pair's disparities
            d1_v.append(d1(disp, gt_disp, valid & ok, fg))
            d1_f.append(d1(disp_f, gt_disp, valid, fg))
        density.append(float((valid & ok).sum() / max(valid.sum(), 1)))
        frames.append(frame["id"])
    keys = ["abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"]
    report = {
        "dataset": args.data, "frames": len(frames), "cap": args.cap,
        "sgbm": {"block_size": BLOCK, "num_disparities": num_disp, "near_m": args.near, "mode": "SGBM_3WAY"},
        "density": float(np.mean(density)),
        "rectified_by_opencv": rectify is not None,
        "valid": {"raw": mean(raw_v, keys), "median_scaled": mean(med_v, keys), "d1": d1_mean(d1_v) if d1_v else None},
        "filled": {"raw": mean(raw_f, keys), "median_scaled": mean(med_f, keys), "d1": d1_mean(d1_f) if d1_f else None},
    }
    tmp = os.path.join(args.out, "sgbm.json.tmp")
    json.dump(report, open(tmp, "w"), indent=2)
    os.replace(tmp, os.path.join(args.out, "sgbm.json"))
    print(f"| SGBM on {args.data} ({len(frames)} frames) | AbsRel | med-scaled AbsRel | δ<1.25 | D1-all | density |")
    print("|---|---|---|---|---|---|")
    for name in ["valid", "filled"]:
        r = report[name]
        print(f"| {name} | {r['raw']['abs_rel']:.4f} | {r['median_scaled']['abs_rel']:.4f} | "
              f"{r['raw']['a1']:.3f} | {'-' if r['d1'] is None else format(100 * r['d1']['all'], '.2f') + ' %'} | "
              f"{100 * (report['density'] if name == 'valid' else 1.0):.1f} % |")


if __name__ == "__main__":
    main()
