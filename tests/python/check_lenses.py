"""Independent check of a chi dataset of any lens model, with OpenCV where it has the model.

The lens formulas are written here from the papers (not chi's code): Kannala-Brandt through
cv2.fisheye, the unified model (Mei) through cv2.omnidir, and the equisolid, stereographic,
orthographic, double-sphere (Usenko et al. 2018) and extended-unified (Khomutenko et al. 2016)
models in numpy. For the unified model the numpy unprojection is first checked against
cv2.omnidir.projectPoints (rays -> pixels -> rays).

For every valid master pixel of the default pair (calibration.json's first "pairs" entry; left and
right in a version-1 dataset): unproject, scale by the stored range, move into the reference
camera with calibration.json's R, T, project, and compare the reference view's stored range there
(bilinear, where it has no depth edge) with the point's distance: the median relative error
must be below 3e-4 (about twice what a right lens gives; render with a wide baseline, e.g.
0.8 m, so that a wrong lens shows: at 0.8 m a double-sphere alpha off by 0.01 gives 4e-4).
mask.png must lie inside the lens's field of view, and calibration.json's Basalt/Kalibr
parameters must describe the same lens.

usage: pip install opencv-contrib-python-headless OpenEXR numpy
       python3 tests/python/check_lenses.py DATASET [DATASET ...]
"""
import json
import os
import sys

import cv2
import numpy as np
import OpenEXR


def read_exr(path):
    return OpenEXR.File(path).parts[0].channels["Y"].pixels


def radius(lens, theta):
    """Normalised radius of rays at theta (before the unified model's distortion)."""
    s, c = np.sin(theta), np.cos(theta)
    m = lens["model"]
    if m == "equidistant":
        return theta
    if m == "kannala_brandt":
        k = lens["k"]
        t2 = theta * theta
        return theta * (1 + k[0] * t2 + k[1] * t2**2 + k[2] * t2**3 + k[3] * t2**4)
    if m == "equisolid":
        return 2 * np.sin(theta / 2)
    if m == "stereographic":
        return 2 * np.tan(theta / 2)
    if m == "orthographic":
        return s
    if m == "double_sphere":
        xi, a = lens["xi"], lens["alpha"]
        return s / (a * np.sqrt(s * s + (xi + c) ** 2) + (1 - a) * (xi + c))
    if m == "unified":
        return s / (lens["xi"] + c)
    if m == "extended_unified":
        a, b = lens["alpha"], lens["beta"]
        return s / (a * np.sqrt(b * s * s + c * c) + (1 - a) * c)
    raise SystemExit(f"unknown lens model {m}")


def distort(lens, m):
    if lens["model"] != "unified":
        return m
    (k1, k2), (p1, p2) = lens["k"], lens["p"]
    x, y = m[:, 0], m[:, 1]
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 * r2
    return np.stack([x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                     y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y], 1)


def project(lens, K, pts):
    rho = np.hypot(pts[:, 0], pts[:, 1])
    theta = np.arctan2(rho, pts[:, 2])
    r = radius(lens, theta)
    scale = np.where(rho > 0, r / np.maximum(rho, 1e-300), 0.0)
    m = distort(lens, pts[:, :2] * scale[:, None])
    return np.stack([K[0, 0] * m[:, 0] + K[0, 2], K[1, 1] * m[:, 1] + K[1, 2]], 1), theta


def unproject(lens, K, px, max_theta):
    """Unit rays of pixels: undistort by fixed-point iteration, then invert the radius by
    bisection on theta up to a little beyond the field of view (the radius increases there)."""
    md = np.stack([(px[:, 0] - K[0, 2]) / K[0, 0], (px[:, 1] - K[1, 2]) / K[1, 1]], 1)
    m = md.copy()
    if lens["model"] == "unified":
        for _ in range(200):
            m = m + (md - distort(lens, m))
    r = np.linalg.norm(m, axis=1)
    top = max_theta + 0.02 if lens["model"] != "orthographic" else np.pi / 2
    lo, hi = np.zeros_like(r), np.full_like(r, top)
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        with np.errstate(invalid="ignore", divide="ignore"):
            rm = radius(lens, mid)
        below = np.where(np.isfinite(rm) & (rm > 0) | (mid == 0), rm < r, False)
        lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
    theta = 0.5 * (lo + hi)
    phi = np.arctan2(m[:, 1], m[:, 0])
    return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], 1), theta


def check_against_opencv(lens, K, D, xi, max_theta):
    """The numpy lens agrees with OpenCV's implementation on rays across the field of view."""
    rng = np.random.default_rng(0)
    # cv2.fisheye works on x / z: rays in front of the camera only (below 85 degrees)
    top = max_theta if lens["model"] == "unified" else min(max_theta, np.radians(85.0))
    theta = rng.uniform(0, top, 2000)
    phi = rng.uniform(-np.pi, np.pi, 2000)
    rays = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], 1)
    ours, _ = project(lens, K, rays)
    obj = rays.reshape(1, -1, 3).astype(np.float64)
    rvec, tvec = np.zeros((3, 1)), np.zeros((3, 1))
    if lens["model"] == "unified":
        theirs = cv2.omnidir.projectPoints(obj, rvec, tvec, K, xi, D.reshape(1, 4))[0].reshape(-1, 2)
    elif lens["model"] in ("equidistant", "kannala_brandt"):
        theirs = cv2.fisheye.projectPoints(obj, rvec, tvec, K, D)[0].reshape(-1, 2)
    else:
        return None
    err = np.abs(ours - theirs).max()
    assert err < 1e-6, f"numpy {lens['model']} disagrees with OpenCV by {err} px"
    back, _ = unproject(lens, K, ours, max_theta)
    ray_err = np.abs(back - rays).max()
    assert ray_err < 1e-6, f"unprojection round trip off by {ray_err}"
    return err


def check_tool_parameters(cal, lens, K):
    """Basalt's and Kalibr's descriptions are the same lens as chi's."""
    b, kal = cal.get("basalt"), cal.get("kalibr")
    m = lens["model"]
    if m == "double_sphere":
        assert b["camera_type"] == "ds" and b["intrinsics"]["xi"] == lens["xi"] and b["intrinsics"]["alpha"] == lens["alpha"]
        assert kal["intrinsics"] == [lens["xi"], lens["alpha"], K[0, 0], K[1, 1], K[0, 2], K[1, 2]]
    if m == "extended_unified":
        assert b["camera_type"] == "eucm" and b["intrinsics"]["beta"] == lens["beta"]
        assert kal["camera_model"] == "eucm"
    if m == "unified":
        assert cal["opencv_model"] == "omnidir" and cal["xi"] == lens["xi"]
        assert kal["camera_model"] == "omni" and kal["distortion_coeffs"] == lens["k"] + lens["p"]
        if b is not None:  # Basalt's ucm: u = f' x / (alpha d + (1 - alpha) z)
            a, f = b["intrinsics"]["alpha"], b["intrinsics"]["fx"]
            assert abs(a - lens["xi"] / (1 + lens["xi"])) < 1e-12 and abs(f - K[0, 0] / (1 + lens["xi"])) < 1e-9


def check(root):
    cal = json.load(open(os.path.join(root, "calibration.json")))
    man = json.load(open(os.path.join(root, "dataset.json")))
    lens = cal.get("lens") or {"model": {"fisheye": "kannala_brandt"}.get(cal["opencv_model"], cal["opencv_model"])}
    if lens["model"] == "kannala_brandt" and "k" not in lens:
        lens["k"] = cal["d1"]
    if lens["model"] == "pinhole":
        raise SystemExit(f"{root}: pinhole; use tests/python/check_opencv.py")
    K, D = np.array(cal["k1"]), np.array(cal["d1"], dtype=np.float64)
    R, T = np.array(cal["r"]), np.array(cal["t"])
    max_theta = np.radians(cal["max_theta_deg"])
    opencv_err = check_against_opencv(lens, K, D, cal.get("xi"), max_theta)
    check_tool_parameters(cal, lens, K)
    master, reference = ((cal["pairs"][0]["master"], cal["pairs"][0]["reference"]) if "pairs" in cal
                         else ("left", "right"))
    worst_agree, checked = [], 0
    for frame in man["frames"]:
        d = os.path.join(root, "frames", frame["id"])
        rng_l = read_exr(os.path.join(d, master, "range.exr"))
        rng_r = read_exr(os.path.join(d, reference, "range.exr"))
        mask = cv2.imread(os.path.join(d, master, "mask.png"), cv2.IMREAD_UNCHANGED)
        ys, xs = np.nonzero(mask)
        px = np.stack([xs, ys], 1).astype(np.float64)
        rays, theta = unproject(lens, K, px, max_theta)
        assert theta.max() <= max_theta + 1e-6, f"mask.png has pixels beyond the field of view ({np.degrees(theta.max())} deg)"
        # every in-circle pixel of the mask reprojects onto itself
        again, _ = project(lens, K, rays)
        assert np.abs(again - px).max() < 1e-4
        pts = rays * rng_l[ys, xs][:, None]
        pr = pts @ R.T + T
        proj, th_r = project(lens, K, pr)
        # bilinear lookup of the right range where its 2x2 neighbourhood is smooth (no depth
        # edge): there a correct lens agrees to interpolation error, a wrong one does not
        x0, y0 = np.floor(proj[:, 0]).astype(int), np.floor(proj[:, 1]).astype(int)
        keep = (th_r < max_theta) & (x0 >= 0) & (y0 >= 0) & (x0 + 1 < rng_r.shape[1]) & (y0 + 1 < rng_r.shape[0])
        x0, y0, fx, fy = x0[keep], y0[keep], proj[keep, 0] - x0[keep], proj[keep, 1] - y0[keep]
        corners = np.stack([rng_r[y0, x0], rng_r[y0, x0 + 1], rng_r[y0 + 1, x0], rng_r[y0 + 1, x0 + 1]], 1)
        smooth = (corners.min(1) > 0) & (corners.max(1) < 1.01 * corners.min(1))
        seen = ((1 - fx) * (1 - fy) * corners[:, 0] + fx * (1 - fy) * corners[:, 1]
                + (1 - fx) * fy * corners[:, 2] + fx * fy * corners[:, 3])[smooth]
        expect = np.linalg.norm(pr[keep][smooth], axis=1)
        rel = np.abs(seen - expect) / expect
        worst_agree.append(np.median(rel))
        checked += len(rel)
    against = "OpenCV" if opencv_err is not None else "the papers' formulas"
    print(f"{root}: {lens['model']}, pair {master}/{reference}, {checked} points, median relative error of the {reference} view's "
          f"range: worst frame {max(worst_agree):.2e} (lens checked against {against})")
    assert max(worst_agree) < 3e-4, f"{root}: geometry disagrees"


for root in sys.argv[1:] or [None]:
    if root is None:
        raise SystemExit(__doc__)
    check(root)
