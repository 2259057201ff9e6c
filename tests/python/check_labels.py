"""Independent check of a chi dataset's labels (normal.exr, instance.png, class.png, boxes.json)
with OpenCV, OpenEXR and numpy (not chi's code).

For every view (EXR files read with OpenEXR, PNG files with cv2.imread): normals are unit inside the mask, zero outside, and agree with the cross
product of central differences of the point map (rays from cv2.undistortPoints /
cv2.fisheye.undistortPoints of calibration.json, times range.exr) wherever the 3x3
neighbourhood is one instance and planar; ids stay inside the manifest's tables, hit pixels
have an instance; boxes.json equals the extent and pixel count of each id in instance.png.

usage: python3 tests/python/check_labels.py DATASET...   (pinhole or cv2.fisheye datasets)
"""
import json
import os
import sys

import cv2
import numpy as np
import OpenEXR


def rays_of(cal, w, h):
    """Unit camera-frame rays of every pixel centre (h, w, 3), NaN beyond 85 deg (fisheye)."""
    K, D = np.array(cal["k1"]), np.array(cal["d1"], dtype=np.float64)
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    px = np.stack([xs.ravel(), ys.ravel()], 1).reshape(-1, 1, 2)
    if cal["opencv_model"] == "fisheye":
        norm = cv2.fisheye.undistortPoints(px, K, D).reshape(-1, 2)
    elif cal["opencv_model"] == "pinhole":
        norm = cv2.undistortPoints(px, K, np.zeros(5)).reshape(-1, 2)
    else:
        sys.exit(f"check_labels.py: opencv_model {cal['opencv_model']} is not checked here")
    rays = np.concatenate([norm, np.ones((len(norm), 1))], 1)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    rays[np.arccos(np.clip(rays[:, 2], -1, 1)) > np.radians(85)] = np.nan
    return rays.reshape(h, w, 3)


def check_view(man, cal, d):
    names = man["view_files"]
    n_inst, n_class = len(man["scene"].get("instances", [])), len(man["scene"].get("classes", []))
    rng = OpenEXR.File(os.path.join(d, "range.exr")).parts[0].channels["Y"].pixels
    mask = cv2.imread(os.path.join(d, "mask.png"), cv2.IMREAD_UNCHANGED) == 255
    h, w = mask.shape
    ch = OpenEXR.File(os.path.join(d, "normal.exr")).parts[0].channels
    # the OpenEXR module groups channels R, G, B into one "RGB" array
    n = (ch["RGB"].pixels if "RGB" in ch else np.stack([ch[k].pixels for k in "RGB"], -1))
    n = n.astype(np.float64)
    length = np.linalg.norm(n, axis=-1)
    assert np.abs(length[mask] - 1).max() < 1e-5, (d, np.abs(length[mask] - 1).max())
    assert (n[~mask] == 0).all(), d
    inst = cv2.imread(os.path.join(d, "instance.png"), cv2.IMREAD_UNCHANGED)
    assert inst.dtype == np.uint16 and inst.shape == (h, w), (d, inst.dtype)
    assert inst.max() <= n_inst and (inst[mask] > 0).all() and (inst[~mask] == 0).all(), d
    if "class.png" in names:
        cls = cv2.imread(os.path.join(d, "class.png"), cv2.IMREAD_UNCHANGED)
        assert cls.dtype == np.uint16 and cls.max() <= n_class, d
        table = np.array([0] + [i["class"] for i in man["scene"]["instances"]])
        assert np.array_equal(cls, table[inst]), f"{d}: class.png is not the class of instance.png"
    boxes = json.load(open(os.path.join(d, "boxes.json")))["boxes"]
    ids = [i for i in np.unique(inst) if i > 0]
    assert [b["instance"] for b in boxes] == ids, d
    for b in boxes:
        ys, xs = np.nonzero(inst == b["instance"])
        assert b["x"] == [xs.min(), xs.max()] and b["y"] == [ys.min(), ys.max()], (d, b)
        assert b["pixels"] == len(xs), (d, b)
    # normals against finite differences of the point map
    p = rays_of(cal, w, h) * rng[..., None]
    c = (slice(1, -1), slice(1, -1))
    fd = np.cross(p[1:-1, 2:] - p[1:-1, :-2], p[2:, 1:-1] - p[:-2, 1:-1])
    with np.errstate(invalid="ignore"):
        fd /= np.linalg.norm(fd, axis=-1, keepdims=True)
    fd = np.where((fd * p[c]).sum(-1, keepdims=True) > 0, -fd, fd)
    same = np.ones((h - 2, w - 2), bool)
    planar = np.zeros((h - 2, w - 2))
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            nb = (slice(1 + dy, h - 1 + dy), slice(1 + dx, w - 1 + dx))
            same &= (inst[nb] == inst[c]) & mask[nb]
            planar = np.maximum(planar, np.abs(((p[nb] - p[c]) * fd).sum(-1)))
    ok = same & mask[c] & (planar < 1e-5 * np.linalg.norm(p[c], axis=-1)) & np.isfinite(fd).all(-1)
    err = np.linalg.norm(fd[ok] - n[c][ok], axis=-1)
    assert err.size == 0 or err.max() < 1e-4, (d, err.max())
    return ok.sum(), mask.sum(), err.max(initial=0.0), len(boxes)


for root in sys.argv[1:]:
    man = json.load(open(os.path.join(root, "dataset.json")))
    cal = json.load(open(os.path.join(root, "calibration.json")))
    worst, pixels, valid, boxes = 0.0, 0, 0, 0
    for frame in man["frames"]:
        for view in ("left", "right"):
            k, m, e, b = check_view(man, cal, os.path.join(root, "frames", frame["id"], view))
            worst, pixels, valid, boxes = max(worst, e), pixels + k, valid + m, boxes + b
    # curved or finely tessellated surfaces leave few planar 3x3 neighbourhoods, but never none
    assert pixels >= 0.02 * valid, f"{root}: only {pixels} of {valid} pixels could be checked"
    print(f"{root}: labels agree: {pixels} pixels' normals within {worst:.1e} of finite "
          f"differences, {boxes} boxes, ids inside the manifest's tables")
