"""OpenCV StereoSGBM on a chi fisheye dataset through cv2.fisheye rectification of the central
field of view, scored with `chi eval`'s definitions inside the rectified field.

chi's fisheye pairs share one camera and have parallel optical axes (calibration.json: R = I,
T = (-baseline, 0, 0)), so rectification needs no rotation: both views are remapped with
`cv2.fisheye.initUndistortRectifyMap(K, D, I, P)` to a pinhole pair with the same principal
axis, `--fov` degrees across (default 120) at `--scale` times the fisheye's focal length in
pixels (default 1: the same size as the fisheye image). SGBM (the parameters of sgbm.py) gives
the rectified disparity d, depth z = f' B / d, and every master fisheye pixel whose ray lies
inside the rectified field reads the depth of its rectified pixel (nearest): range = z |ray| /
ray_z, the fisheye depth kind. Outside the rectified field there is no prediction.

Rows: `valid` (pixels inside the rectified field where SGBM answers; density = their share of
the evaluated ground-truth pixels inside the image circle) and `filled` (the rectified
disparity hole-filled by sgbm.py's background rule, over every ground-truth pixel inside the
rectified field; the share of the circle it covers is reported). The filled range is written
as OUT/<frame id>.exr with 0 outside the rectified field; `chi eval --predictions` scores
pixels without a prediction as its minimum depth, so compare rows over the same pixels.

usage: python3 experiments/baselines/sgbm_fisheye.py DATA OUT [--fov 120] [--cap 80] [--near 0.5]
"""
import argparse
import json
import math
import os

import cv2
import numpy as np

from sgbm import (BLOCK, default_pair, depth_metrics, fill_background, mean, read_exr, sgbm_disparity,
                  write_exr)


def rectification(cal, fov_deg, scale):
    K = np.array(cal["k1"], dtype=np.float64)
    D = np.array(cal["d1"], dtype=np.float64).reshape(4, 1)
    w, h = cal["image_size"]
    f = K[0, 0] * scale
    # width covering fov_deg at focal length f, rounded to a multiple of 16 for SGBM
    half = math.tan(math.radians(fov_deg) / 2)
    rw = max(32, 16 * round(2 * f * half / 16))
    rh = max(16, 16 * round(rw * h / w / 16))
    P = np.array([[f, 0, (rw - 1) / 2], [0, f, (rh - 1) / 2], [0, 0, 1]], dtype=np.float64)
    maps = cv2.fisheye.initUndistortRectifyMap(K, D, np.eye(3), P, (rw, rh), cv2.CV_32FC1)
    return K, D, P, (rw, rh), maps


def master_lookup(K, D, P, size, w, h):
    """For every fisheye master pixel: its rectified pixel (u, v) and |ray| / ray_z, or -1."""
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    pts = np.stack([xs.ravel(), ys.ravel()], axis=1).reshape(-1, 1, 2)
    norm = cv2.fisheye.undistortPoints(pts, K, D).reshape(-1, 2)
    # undistortPoints maps rays beyond 90 degrees to garbage: keep rays in front, inside P's field
    theta = np.hypot(xs.ravel() - K[0, 2], ys.ravel() - K[1, 2]) / K[0, 0]
    u = P[0, 0] * norm[:, 0] + P[0, 2]
    v = P[1, 1] * norm[:, 1] + P[1, 2]
    inside = (theta < math.pi / 2) & (u > -0.5) & (v > -0.5) & (u < size[0] - 0.5) & (v < size[1] - 0.5)
    stretch = np.sqrt(1 + norm[:, 0] ** 2 + norm[:, 1] ** 2)
    ui = np.where(inside, np.rint(u), -1).astype(np.int64).reshape(h, w)
    vi = np.where(inside, np.rint(v), -1).astype(np.int64).reshape(h, w)
    return ui, vi, stretch.reshape(h, w)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("data")
    ap.add_argument("out")
    ap.add_argument("--fov", type=float, default=120.0, help="rectified field of view, degrees across")
    ap.add_argument("--scale", type=float, default=1.0, help="rectified focal length / fisheye focal length")
    ap.add_argument("--cap", type=float, default=80.0)
    ap.add_argument("--near", type=float, default=0.5)
    args = ap.parse_args()
    man = json.load(open(os.path.join(args.data, "dataset.json")))
    cal = json.load(open(os.path.join(args.data, "calibration.json")))
    if cal["opencv_model"] != "fisheye":
        raise SystemExit(f"{args.data}: a {cal['opencv_model']} dataset; use sgbm.py for pinhole pairs")
    if not np.allclose(np.array(cal["r"]), np.eye(3)):
        raise SystemExit(f"{args.data}: the views are rotated; this script expects parallel axes")
    t = np.array(cal["t"])
    if not (t[0] < 0 and np.allclose(t[1:], 0)):
        raise SystemExit(f"{args.data}: the default pair's reference is not to the master's right "
                         f"(T = {t.tolist()}); this script matches along rows, left to right")
    master, reference = default_pair(cal)
    baseline = float(np.linalg.norm(cal["t"]))
    K, D, P, size, (mx, my) = rectification(cal, args.fov, args.scale)
    w, h = cal["image_size"]
    ui, vi, stretch = master_lookup(K, D, P, size, w, h)
    field = ui >= 0
    f = P[0, 0]
    num_disp = max(16, min(16 * math.ceil(f * baseline / args.near / 16), 16 * ((size[0] - 16) // 16)))
    os.makedirs(args.out, exist_ok=True)
    raw_v, med_v, raw_f, med_f, density, coverage = [], [], [], [], [], []
    for frame in man["frames"]:
        d = os.path.join(args.data, "frames", frame["id"])
        left = cv2.remap(cv2.imread(os.path.join(d, master, "rgb.png")), mx, my, cv2.INTER_LINEAR)
        right = cv2.remap(cv2.imread(os.path.join(d, reference, "rgb.png")), mx, my, cv2.INTER_LINEAR)
        disp = sgbm_disparity(left, right, num_disp)
        ok = disp > 0
        filled = fill_background(disp, ok)
        sample = lambda img: np.where(field, img[np.clip(vi, 0, size[1] - 1), np.clip(ui, 0, size[0] - 1)], 0)
        disp_m, ok_m, filled_m = sample(disp), sample(ok.astype(np.uint8)) > 0, sample(filled)
        with np.errstate(divide="ignore"):
            range_v = np.where(ok_m, f * baseline / np.maximum(disp_m, 1e-6) * stretch, 0.0).astype(np.float32)
            range_f = np.where(field, f * baseline / np.maximum(filled_m, 1e-6) * stretch, 0.0).astype(np.float32)
        gt = read_exr(os.path.join(d, master, "range.exr"))
        mask = cv2.imread(os.path.join(d, master, "mask.png"), cv2.IMREAD_UNCHANGED) == 255
        valid = mask & (gt > 0)
        write_exr(os.path.join(args.out, f"{frame['id']}.exr"), range_f)
        raw_v.append(depth_metrics(range_v, gt, valid & ok_m, args.cap, False))
        med_v.append(depth_metrics(range_v, gt, valid & ok_m, args.cap, True))
        raw_f.append(depth_metrics(range_f, gt, valid & field, args.cap, False))
        med_f.append(depth_metrics(range_f, gt, valid & field, args.cap, True))
        density.append(float((valid & ok_m).sum() / max(valid.sum(), 1)))
        coverage.append(float((valid & field).sum() / max(valid.sum(), 1)))
    keys = ["abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"]
    report = {
        "dataset": args.data, "frames": len(man["frames"]), "cap": args.cap,
        "rectified": {"fov_deg": args.fov, "size": list(size), "focal_px": f},
        "sgbm": {"block_size": BLOCK, "num_disparities": num_disp, "near_m": args.near, "mode": "SGBM_3WAY"},
        "density": float(np.mean(density)), "coverage": float(np.mean(coverage)),
        "valid": {"raw": mean(raw_v, keys), "median_scaled": mean(med_v, keys)},
        "filled": {"raw": mean(raw_f, keys), "median_scaled": mean(med_f, keys)},
    }
    tmp = os.path.join(args.out, "sgbm.json.tmp")
    json.dump(report, open(tmp, "w"), indent=2)
    os.replace(tmp, os.path.join(args.out, "sgbm.json"))
    print(f"| SGBM, fisheye rectified {args.fov:.0f} deg, on {args.data} | AbsRel | med-scaled AbsRel | δ<1.25 | share of the circle |")
    print("|---|---|---|---|---|")
    for name, share in [("valid", report["density"]), ("filled (rectified field)", report["coverage"])]:
        r = report["valid" if name == "valid" else "filled"]
        print(f"| {name} | {r['raw']['abs_rel']:.4f} | {r['median_scaled']['abs_rel']:.4f} | {r['raw']['a1']:.3f} | {100 * share:.1f} % |")


if __name__ == "__main__":
    main()
