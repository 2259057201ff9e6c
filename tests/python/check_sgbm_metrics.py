"""The SGBM baseline's metrics (experiments/baselines/sgbm.py, numpy) equal `chi eval`'s on the
same prediction files: both read OUT/<frame id>.exr, so any difference is a difference in the
metric definitions.

usage: python3 tests/python/check_sgbm_metrics.py OUT/sgbm.json EVAL_DIR/eval.json
"""
import json
import sys

sgbm = json.load(open(sys.argv[1]))["filled"]
chi = json.load(open(sys.argv[2]))
checked = 0
for part in ["raw", "median_scaled"]:
    for key, value in sgbm[part].items():
        theirs = chi[part][key]
        assert abs(value - theirs) <= 1e-9 * max(1.0, abs(theirs)), (part, key, value, theirs)
        checked += 1
# D1 exists for rectified pinhole pairs only (a rotated rig has none in either)
assert (sgbm["d1"] is None) == (chi.get("d1") is None), ("d1 present in one only", sgbm["d1"], chi.get("d1"))
for key in ["all", "bg", "fg", "pixels"] if sgbm["d1"] is not None else []:
    a, b = sgbm["d1"][key], chi["d1"][key]
    assert (a is None and b is None) or abs(a - b) <= 1e-9, ("d1", key, a, b)
    checked += 1
assert chi["raw"]["pixels"] > 0 and chi["frames"] == json.load(open(sys.argv[1]))["frames"]
print(f"SGBM metrics equal chi eval's ({checked} values, {chi['frames']} frames, "
      f"AbsRel {chi['raw']['abs_rel']:.4f}"
      + (f", D1 {100 * chi['d1']['all']:.2f} %)" if chi.get("d1") else ", no D1: not a rectified pair)"))
