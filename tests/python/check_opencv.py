"""Independent check of a chi dataset with OpenCV (not chi's code).

For every valid left pixel: unproject with cv2.fisheye.undistortPoints (or the pinhole K), scale
by the stored range, move into the right camera with calibration.json's R, T, project with
cv2.fisheye.projectPoints / cv2.projectPoints, and compare the right view's stored range at
that pixel with the point's distance. Also checks the poses in dataset.json against R, T.

usage: pip install opencv-python-headless OpenEXR numpy
       python3 tests/python/check_opencv.py data/demo/room-fisheye
"""
import json
import os
import sys

import cv2
import numpy as np
import OpenEXR


def read_exr(path):
    return OpenEXR.File(path).parts[0].channels["Y"].pixels


root = sys.argv[1]
cal = json.load(open(os.path.join(root, "calibration.json")))
man = json.load(open(os.path.join(root, "dataset.json")))
K, D = np.array(cal["k1"]), np.array(cal["d1"], dtype=np.float64)
R, T = np.array(cal["r"]), np.array(cal["t"])
fisheye = cal["opencv_model"] == "fisheye"
worst_agree, checked = [], 0
for frame in man["frames"]:
    L = np.array(frame["views"]["left"]["camera_to_world"])
    Rt = np.array(frame["views"]["right"]["camera_to_world"])
    # Extrinsics agree with the poses: right_to_world^-1 * left_to_world = [R | T].
    rel = np.linalg.inv(Rt) @ L
    assert np.allclose(rel[:3, :3], R, atol=1e-9) and np.allclose(rel[:3, 3], T, atol=1e-9), rel
    d = os.path.join(root, "frames", frame["id"])
    rng_l = read_exr(os.path.join(d, "left", "range.exr"))
    rng_r = read_exr(os.path.join(d, "right", "range.exr"))
    mask = cv2.imread(os.path.join(d, "left", "mask.png"), cv2.IMREAD_UNCHANGED)
    ys, xs = np.nonzero(mask)
    px = np.stack([xs, ys], 1).astype(np.float64).reshape(-1, 1, 2)
    if fisheye:
        # undistortPoints returns the normalised point tan(theta) (cos phi, sin phi): below 90 deg only.
        norm = cv2.fisheye.undistortPoints(px, K, D).reshape(-1, 2)
        r = np.linalg.norm(norm, axis=1)
        theta = np.arctan(r)
        keep = theta < np.radians(85)
        sin_over_r = np.where(r > 0, np.sin(theta) / np.maximum(r, 1e-12), 1.0)
        rays = np.stack([norm[:, 0] * sin_over_r, norm[:, 1] * sin_over_r, np.cos(theta)], 1)
    else:
        norm = cv2.undistortPoints(px, K, np.zeros(5)).reshape(-1, 2)
        rays = np.concatenate([norm, np.ones((len(norm), 1))], 1)
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        keep = np.ones(len(rays), bool)
    pts = rays * rng_l[ys, xs][:, None]
    pr = pts @ R.T + T
    keep &= pr[:, 2] > 0.05
    rvec = cv2.Rodrigues(np.eye(3))[0]
    proj = (cv2.fisheye.projectPoints(pr[keep].reshape(-1, 1, 3), rvec, np.zeros(3), K, D) if fisheye
            else cv2.projectPoints(pr[keep].reshape(-1, 1, 3), rvec, np.zeros(3), K, np.zeros(5)))[0].reshape(-1, 2)
    qi, qj = np.round(proj[:, 0]).astype(int), np.round(proj[:, 1]).astype(int)
    inside = (qi >= 0) & (qj >= 0) & (qi < rng_r.shape[1]) & (qj < rng_r.shape[0])
    seen = rng_r[qj[inside], qi[inside]]
    expect = np.linalg.norm(pr[keep][inside], axis=1)
    rel = np.abs(seen - expect) / expect
    # Unoccluded points agree to the size of one pixel's footprint (nearest-pixel lookup).
    agree = np.mean(rel < 0.02)
    worst_agree.append(agree)
    checked += len(rel)
print(f"{root}: {checked} points, share with right range within 2 %: min over frames {min(worst_agree):.3f}")
assert min(worst_agree) > 0.85, "geometry disagrees with OpenCV"
