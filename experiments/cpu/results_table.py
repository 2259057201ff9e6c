"""Collects runs/cpu-*/best/eval-*/eval.json (written by `chi eval`) into the tables of docs/results.md.

Run from the repository root: python3 experiments/cpu/results_table.py
"""
import json
import pathlib
rows = [("mono", "monocular (no DCR)"), ("mono-seed2", "monocular, seed 2"), ("p", "P"), ("p-linear", "P+Linear"),
        ("g-leg", "G+LEG"), ("p-leg", "P+LEG"), ("p-leg-seed2", "P+LEG, seed 2"),
        ("p-leg-from-mono", "P+LEG from mono pre-training")]
fish = [("fisheye-mono", "monocular (no DCR)"), ("fisheye-p-leg", "P+LEG, conic")]
def table(rows, kind, tests):
    out = []
    for t in tests:
        out.append(f"\n**Test scene `{kind}-{t}`** (300 frames)\n")
        out.append("| model | AbsRel | SqRel | RMSE | RMSE log | δ<1.25 | δ<1.25² | δ<1.25³ | med-scaled AbsRel | med-scaled δ<1.25 |" + (" D1-all |" if kind == "pinhole" else ""))
        out.append("|---|---|---|---|---|---|---|---|---|---|" + ("---|" if kind == "pinhole" else ""))
        for name, label in rows:
            p = pathlib.Path(f"runs/cpu-{name}/best/eval-{kind}-{t}/eval.json")
            if not p.exists():
                out.append(f"| {label} | not run |")
                continue
            d = json.loads(p.read_text())
            r, m = d["raw"], d["median_scaled"]
            line = f"| {label} | {r['abs_rel']:.3f} | {r['sq_rel']:.3f} | {r['rmse']:.3f} | {r['rmse_log']:.3f} | {r['a1']:.3f} | {r['a2']:.3f} | {r['a3']:.3f} | {m['abs_rel']:.3f} | {m['a1']:.3f} |"
            if kind == "pinhole":
                line += f" {100*d['d1']['all']:.1f} % |"
            out.append(line)
    return "\n".join(out)
print(table(rows, "pinhole", ["room-3", "street-2"]))
print(table(fish, "fisheye", ["room-3", "street-2"]))
