# The blueprint of the close-up in docs/rerun.md: the queries view and one view per query (reference
# image, last DCR block combined attention of mode 0, curves), side panels collapsed.
# Usage: blueprint.py OUT.rbl ROW,COL [ROW,COL ...]
import sys, rerun.blueprint as rrb
out, queries = sys.argv[1], sys.argv[2:]
views = [rrb.Spatial2DView(name="queries", origin="/world/left/image",
                           contents=["+ $origin/rgb", "+ $origin/queries"])]
for q in queries:
    r, c = q.split(",")
    views.append(rrb.Spatial2DView(name=f"({r},{c}) attention, curves", origin="/world/right/image",
        contents=["+ $origin/rgb", f"+ /world/right/image/attention/q{r}_{c}/dcr1/combined/mode0",
                  f"+ /world/right/image/epipolar/q{r}_{c}/**"]))
rrb.Blueprint(rrb.Grid(*views, grid_columns=2), collapse_panels=True).save("chi-inspect", out)
