"""Independent check of a chi dataset with OpenCV (not chi's code).

For every stereo pair of the rig (calibration.json's "pairs", each camera's K and D from its
"cameras"; a version-1 dataset's one pair left/right from k1, d1, r, t) and every valid master
pixel: unproject with cv2.fisheye.undistortPoints (or the pinhole K), scale by the stored range,
move into the reference camera with the pair's R, T, project with cv2.fisheye.projectPoints /
cv2.projectPoints, and compare the reference view's stored range at that pixel with the point's
distance. Also checks the poses in dataset.json against R, T, and each camera's camera_to_rig
against the poses.

usage: ... check_opencv.py DATASET [MIN_AGREEMENT]   (default 0.85: the share of points that
agree, the rest being occluded in the reference view; rigs whose cameras stand metres apart
occlude more)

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
min_agreement = float(sys.argv[2]) if len(sys.argv) > 2 else 0.85
cal = json.load(open(os.path.join(root, "calibration.json")))
man = json.load(open(os.path.join(root, "dataset.json")))
if "cameras" in cal:
    cameras = {c["name"]: c for c in cal["cameras"]}
    pairs = cal["pairs"]
else:  # version 1: one pair
    cameras = {
        "left": {"k": cal["k1"], "d": cal["d1"], "opencv_model": cal["opencv_model"]},
        "right": {"k": cal["k2"], "d": cal["d2"], "opencv_model": cal["opencv_model"]},
    }
    pairs = [{"master": "left", "reference": "right", "r": cal["r"], "t": cal["t"]}]


def pose(frame, name):
    return np.array(frame["views"][name]["camera_to_world"])


# every camera's pose is the rig's pose times its camera_to_rig
for name, c in cameras.items():
    if "camera_to_rig" not in c:
        continue
    for frame in man["frames"]:
        expected = np.array(frame["rig_to_world"]) @ np.array(c["camera_to_rig"])
        assert np.allclose(pose(frame, name), expected, atol=1e-9), (name, frame["id"])


def rays_of(cam, px):
    """Unit rays of pixels px (N, 1, 2) through OpenCV, and which of them to use."""
    K, D = np.array(cam["k"]), np.array(cam["d"], dtype=np.float64)
    if cam["opencv_model"] == "fisheye":
        # undistortPoints returns the normalised point tan(theta) (cos phi, sin phi): below 90 deg only.
        norm = cv2.fisheye.undistortPoints(px, K, D).reshape(-1, 2)
        r = np.linalg.norm(norm, axis=1)
        theta = np.arctan(r)
        keep = theta < np.radians(85)
        sin_over_r = np.where(r > 0, np.sin(theta) / np.maximum(r, 1e-12), 1.0)
        rays = np.stack([norm[:, 0] * sin_over_r, norm[:, 1] * sin_over_r, np.cos(theta)], 1)
        return rays, keep
    assert cam["opencv_model"] == "pinhole", cam["opencv_model"]
    norm = cv2.undistortPoints(px, K, np.zeros(5)).reshape(-1, 2)
    rays = np.concatenate([norm, np.ones((len(norm), 1))], 1)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    return rays, np.ones(len(rays), bool)


def project(cam, points):
    K, D = np.array(cam["k"]), np.array(cam["d"], dtype=np.float64)
    rvec = cv2.Rodrigues(np.eye(3))[0]
    pts = points.reshape(-1, 1, 3)
    if cam["opencv_model"] == "fisheye":
        return cv2.fisheye.projectPoints(pts, rvec, np.zeros(3), K, D)[0].reshape(-1, 2)
    return cv2.projectPoints(pts, rvec, np.zeros(3), K, np.zeros(5))[0].reshape(-1, 2)


for pair in pairs:
    m, r_name = pair["master"], pair["reference"]
    R, T = np.array(pair["r"]), np.array(pair["t"])
    worst_agree, checked = [], 0
    for frame in man["frames"]:
        # Extrinsics agree with the poses: reference_to_world^-1 * master_to_world = [R | T].
        rel = np.linalg.inv(pose(frame, r_name)) @ pose(frame, m)
        assert np.allclose(rel[:3, :3], R, atol=1e-9) and np.allclose(rel[:3, 3], T, atol=1e-9), rel
        d = os.path.join(root, "frames", frame["id"])
        rng_m = read_exr(os.path.join(d, m, "range.exr"))
        rng_r = read_exr(os.path.join(d, r_name, "range.exr"))
        mask = cv2.imread(os.path.join(d, m, "mask.png"), cv2.IMREAD_UNCHANGED)
        ys, xs = np.nonzero(mask)
        px = np.stack([xs, ys], 1).astype(np.float64).reshape(-1, 1, 2)
        rays, keep = rays_of(cameras[m], px)
        pts = rays * rng_m[ys, xs][:, None]
        pr = pts @ R.T + T
        # in front of the reference, and (fisheye) within cv2.fisheye's 90 degrees
        dist = np.linalg.norm(pr, axis=1)
        keep &= pr[:, 2] > 0.05 * dist
        proj = project(cameras[r_name], pr[keep])
        qi, qj = np.round(proj[:, 0]).astype(int), np.round(proj[:, 1]).astype(int)
        inside = (qi >= 0) & (qj >= 0) & (qi < rng_r.shape[1]) & (qj < rng_r.shape[0])
        seen = rng_r[qj[inside], qi[inside]]
        expect = dist[keep][inside]
        rel = np.abs(seen - expect) / expect
        if len(rel) < 50:
            continue  # the views barely overlap in this frame
        # Unoccluded points agree to the size of one pixel's footprint (nearest-pixel lookup).
        worst_agree.append(np.mean(rel < 0.02))
        checked += len(rel)
    assert worst_agree, f"{root}: pair {m}/{r_name} never overlaps"
    print(f"{root}: pair {m}/{r_name}: {checked} points, share with the {r_name} range within 2 %: "
          f"min over frames {min(worst_agree):.3f}")
    assert min(worst_agree) > min_agreement, f"pair {m}/{r_name}: geometry disagrees with OpenCV"
