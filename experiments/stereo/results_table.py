"""Markdown table of the stereo-regime runs and the reference rows on the held-out test scenes
(after experiments/stereo/evaluate.sh): per row the mean over the six test scenes of raw AbsRel,
median-scaled AbsRel, δ<1.25 and D1-all, and for stereo checkpoints the last DCR block's
attention at the ground-truth match (share of shifted queries preferring the match over the own
position; attention at the match / uniform attention) and the median disparity error of reading it
as a soft argmax within one token of its peak (pixels; "-" in evaluations made before chi measured it),
and for blending checkpoints the raw AbsRel and δ<1.25 of the stereo-only depth and the blend's mean
confidence (`stereo_readout` of eval.json; "-" for other rows).

usage: python3 experiments/stereo/results_table.py CHECKPOINT...
       (CAMERA=fisheye, fisheye220 or rotated in the environment: that family's reference rows;
       for fisheye the filled SGBM row is sgbm_fisheye.py's own, over its rectified field)
"""
import json
import os
import sys

TESTS = ["room-31", "room-32", "clutter-31", "clutter-32", "street-31", "street-32"]
REF = "runs/stereo-reference" + ("-" + os.environ["CAMERA"] if os.environ.get("CAMERA") else "")


def load(path):
    return json.load(open(path)) if os.path.exists(path) else None


def row(name, reports, density=None):
    reports = [r for r in reports if r is not None]
    if len(reports) < len(TESTS):
        return f"| {name} | (missing {len(TESTS) - len(reports)} test scenes) |"
    mean = lambda f: sum(f(r) for r in reports) / len(reports)
    cells = [
        f"{mean(lambda r: r['raw']['abs_rel']):.3f}",
        f"{mean(lambda r: r['median_scaled']['abs_rel']):.3f}",
        f"{mean(lambda r: r['raw']['a1']):.3f}",
        # D1 needs disparities: fisheye reports have none
        f"{100 * mean(lambda r: r['d1']['all']):.1f} %" if all(r.get("d1") for r in reports) else "-",
    ]
    corr = [r.get("correspondence") for r in reports]
    if all(corr):
        last = [c["blocks"][-1] for c in corr]
        pref = sum(b["matching"]["match_preferred"] for b in last) / len(last)
        ratio = sum(b["matching"]["at_match"] / b["uniform"] for b in last) / len(last)
        cells.append(f"{100 * pref:.1f} % / {ratio:.2f}x")
        peak = [b["matching"].get("peak_offset_error_px") for b in last]
        cells.append(f"{sum(peak) / len(peak):.2f}" if all(peak) else "-")
    else:
        cells += ["-", "-"]
    readout = [r.get("stereo_readout") for r in reports]
    if all(readout):
        cells.append(
            f"{mean(lambda r: r['stereo_readout']['raw']['abs_rel']):.3f} / "
            f"{mean(lambda r: r['stereo_readout']['raw']['a1']):.3f} / "
            f"{mean(lambda r: r['stereo_readout']['mean_confidence']):.2f}"
        )
    else:
        cells.append("-")
    cells.append(f"{100 * density:.1f} %" if density is not None else "100 %")
    return f"| {name} | " + " | ".join(cells) + " |"


print("| row | AbsRel | med-scaled AbsRel | δ<1.25 | D1-all | last block: match > own / at match vs uniform | last block: peak disparity error (px) | stereo-only: AbsRel / δ<1.25 / mean confidence | density |")
print("|---|---|---|---|---|---|---|---|---|")
print(row("constant (training median)", [load(f"{REF}/constant-{t}/eval/eval.json") for t in TESTS]))
sgbm = [load(f"{REF}/sgbm-{t}/sgbm.json") for t in TESTS]
if all(sgbm):
    valid = [dict(s["valid"]) for s in sgbm]
    density = sum(s["density"] for s in sgbm) / len(sgbm)
    print(row("OpenCV SGBM, its valid pixels", valid, density))
if os.environ.get("CAMERA", "").startswith("fisheye"):
    # sgbm_fisheye.py predicts only the rectified central field, and `chi eval` scores the rest
    # of the circle as its minimum depth: the filled row is its own, over the rectified field
    if all(sgbm):
        filled = [dict(s["filled"]) for s in sgbm]
        coverage = sum(s["coverage"] for s in sgbm) / len(sgbm)
        print(row("OpenCV SGBM, background-filled, over the rectified field", filled, coverage))
else:
    print(row("OpenCV SGBM, background-filled", [load(f"{REF}/sgbm-{t}/eval/eval.json") for t in TESTS]))
for ckpt in sys.argv[1:]:
    print(row(ckpt, [load(f"{ckpt}/eval-{t}/eval.json") for t in TESTS]))
