"""Independent check of a chi dataset's labels (normal.exr, instance.png, class.png, boxes.json)
with OpenCV, OpenEXR and numpy (not chi's code).

For every view (EXR files read with OpenEXR, PNG files with cv2.imread): normals are unit inside the mask, zero outside, and agree with the cross
product of central differences of the point map (rays from cv2.undistortPoints /
cv2.fisheye.undistortPoints of calibration.json, times range.exr) wherever the 3x3
neighbourhood is one instance and planar; ids stay inside the manifest's tables, hit pixels
have an instance; boxes.json equals the extent and pixel count of each id in instance.png.
Datasets rendered with --flow: each valid pixel's point moved with the manifest's two poses
and projected with cv2.projectPoints / cv2.fisheye.projectPoints gives flow.exr to 1e-4 px and
scene_flow.exr to 1e-5 m; the next frame's range at the flow target agrees with the point's
distance (median within 1 %, bilinear) where flow_valid.png says visible, and is mostly nearer
where it says occluded.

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


def exr_vectors(path, names):
    ch = OpenEXR.File(path).parts[0].channels
    key = "".join(names)
    return ch[key].pixels if key in ch else np.stack([ch[k].pixels for k in names], -1)


def bilinear(img, x, y):
    x0 = np.clip(np.floor(x).astype(int), 0, img.shape[1] - 2)
    y0 = np.clip(np.floor(y).astype(int), 0, img.shape[0] - 2)
    fx, fy = x - x0, y - y0
    return ((1 - fx) * (1 - fy) * img[y0, x0] + fx * (1 - fy) * img[y0, x0 + 1]
            + (1 - fx) * fy * img[y0 + 1, x0] + fx * fy * img[y0 + 1, x0 + 1])


def views_of(cal):
    """Every camera's name and its calibration in the top-level fields' names (k1, d1,
    opencv_model, image_size): calibration.json's "cameras", or a version-1 file's left and
    right."""
    if "cameras" not in cal:
        return {"left": cal, "right": cal}
    return {c["name"]: {"k1": c["k"], "d1": c["d"], "opencv_model": c["opencv_model"],
                        "image_size": c["image_size"]} for c in cal["cameras"]}


def check_flow(man, cal, root, view):
    """Returns (pixels checked, worst flow error px, visible range agreement, occluded share
    nearer) of one camera's views."""
    K, D = np.array(cal["k1"]), np.array(cal["d1"], dtype=np.float64)
    fisheye = cal["opencv_model"] == "fisheye"
    w, h = cal["image_size"]
    rays = rays_of(cal, w, h)
    worst, count, vis_err, occ_nearer = 0.0, 0, [], []
    frames = man["frames"]
    for a, b in zip(frames, frames[1:]):
        d0 = os.path.join(root, "frames", a["id"], view)
        d1 = os.path.join(root, "frames", b["id"], view)
        rng = OpenEXR.File(os.path.join(d0, "range.exr")).parts[0].channels["Y"].pixels
        rng1 = OpenEXR.File(os.path.join(d1, "range.exr")).parts[0].channels["Y"].pixels
        mask = cv2.imread(os.path.join(d0, "mask.png"), cv2.IMREAD_UNCHANGED) == 255
        flow = exr_vectors(os.path.join(d0, "flow.exr"), "RG")
        sflow = exr_vectors(os.path.join(d0, "scene_flow.exr"), "RGB")
        vis = cv2.imread(os.path.join(d0, "flow_valid.png"), cv2.IMREAD_UNCHANGED) == 255
        T0 = np.array(a["views"][view]["camera_to_world"])
        T1 = np.array(b["views"][view]["camera_to_world"])
        M = np.linalg.inv(T1) @ T0
        ok = mask & np.isfinite(rays).all(-1)
        ys, xs = np.nonzero(ok)
        p = rays[ys, xs] * rng[ys, xs][:, None]
        q = p @ M[:3, :3].T + M[:3, 3]
        assert np.abs(sflow[ys, xs] - (q - p)).max() < 1e-5, (d0, np.abs(sflow[ys, xs] - (q - p)).max())
        # cv2 projects only points in front (pinhole) or below 85 deg here (fisheye)
        front = q[:, 2] > 0.05
        if fisheye:
            front &= np.arccos(np.clip(q[:, 2] / np.linalg.norm(q, axis=1), -1, 1)) < np.radians(85)
        q, xs, ys = q[front], xs[front], ys[front]
        rvec, tvec = np.zeros(3), np.zeros(3)
        if fisheye:
            uv = cv2.fisheye.projectPoints(q.reshape(-1, 1, 3), rvec, tvec, K, D)[0].reshape(-1, 2)
        else:
            uv = cv2.projectPoints(q.reshape(-1, 1, 3), rvec, tvec, K, np.zeros(5))[0].reshape(-1, 2)
        err = np.linalg.norm(flow[ys, xs] - (uv - np.stack([xs, ys], 1)), axis=1)
        # f32 flow: an absolute 1e-4 px, or a few ulps of a long flow (a drive passes
        # points a few centimetres in front of the camera: flows of thousands of pixels)
        err = err / np.maximum(1.0, np.linalg.norm(uv - np.stack([xs, ys], 1), axis=1) / 1000.0)
        worst, count = max(worst, float(err.max(initial=0))), count + len(err)
        inside = (uv[:, 0] > 0) & (uv[:, 1] > 0) & (uv[:, 0] < w - 1) & (uv[:, 1] < h - 1)
        seen = bilinear(rng1, uv[:, 0], uv[:, 1])
        dist = np.linalg.norm(q, axis=1)
        v = vis[ys, xs] & inside
        vis_err.extend(np.abs(seen[v] - dist[v]) / dist[v])
        o = ~vis[ys, xs] & inside
        occ_nearer.extend(seen[o] < 0.99 * dist[o])
    assert worst < 1e-4, (root, worst)
    # bilinear range between pixel centres: exact only on planes seen head-on
    assert np.median(vis_err) < 1e-2, (root, np.median(vis_err))
    assert not occ_nearer or np.mean(occ_nearer) > 0.5, (root, np.mean(occ_nearer))
    return count, worst, float(np.median(vis_err)), float(np.mean(occ_nearer)) if occ_nearer else None


for root in sys.argv[1:]:
    man = json.load(open(os.path.join(root, "dataset.json")))
    cal = json.load(open(os.path.join(root, "calibration.json")))
    worst, pixels, valid, boxes = 0.0, 0, 0, 0
    views = views_of(cal)
    for frame in man["frames"]:
        for view, view_cal in views.items():
            k, m, e, b = check_view(man, view_cal, os.path.join(root, "frames", frame["id"], view))
            worst, pixels, valid, boxes = max(worst, e), pixels + k, valid + m, boxes + b
    # curved or finely tessellated surfaces leave few planar 3x3 neighbourhoods, but never none
    assert pixels >= 0.02 * valid, f"{root}: only {pixels} of {valid} pixels could be checked"
    print(f"{root}: labels agree: {pixels} pixels' normals within {worst:.1e} of finite "
          f"differences, {boxes} boxes, ids inside the manifest's tables")
    if "flow.exr" in man["view_files"]:
        for view, view_cal in views.items():
            n, e, v, o = check_flow(man, view_cal, root, view)
            print(f"{root} {view}: flow of {n} pixels within {e:.1e} px of OpenCV's projection; next range "
                  f"at the target agrees to {v:.1e} (median) where visible; occluded points see nearer "
                  f"surface: {'-' if o is None else f'{100 * o:.0f} %'}")
