# The blueprint of the close-up in docs/rerun.md: the queries view and one view per query (reference
# image, last DCR block combined attention of mode 0, curves), side panels collapsed.
# Usage: blueprint.py OUT.rbl [--block N] ROW,COL [ROW,COL ...]   (N: the last DCR block's index,
# default 1 as in the shipped two-block checkpoints)
import argparse, rerun.blueprint as rrb
ap = argparse.ArgumentParser()
ap.add_argument('out'); ap.add_argument('queries', nargs='+'); ap.add_argument('--block', type=int, default=1)
args = ap.parse_args()
out, queries = args.out, args.queries
views = [rrb.Spatial2DView(name="queries", origin="/world/left/image",
                           contents=["+ $origin/rgb", "+ $origin/queries"])]
for q in queries:
    r, c = q.split(",")
    views.append(rrb.Spatial2DView(name=f"({r},{c}) attention, curves", origin="/world/right/image",
        contents=["+ $origin/rgb", f"+ /world/right/image/attention/q{r}_{c}/dcr{args.block}/combined/mode0",
                  f"+ /world/right/image/epipolar/q{r}_{c}/**"]))
rrb.Blueprint(rrb.Grid(*views, grid_columns=2), collapse_panels=True).save("chi-inspect", out)
