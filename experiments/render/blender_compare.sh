#!/usr/bin/env bash
# chi against Blender Cycles on the same fisheye stereo pair (docs/performance.md, "chi
# against Blender Cycles"): scenes/street-1.glb (open sky, so the sun and sky light reach it), 320x320 equidistant fisheye 190 deg, 4 spp,
# in alternating rounds: `chi render` of one frame (colour, range, mask, normals, ids, boxes,
# written to disk; scene load and BVH build included) against Blender rendering both views
# with Cycles on the CPU (colour, depth and normal passes; the poses chi wrote), whole
# process and render alone.
# Usage: [SCENE=file.glb] [CHI_FLAGS="--materials pbr"] [BPY_PYTHON=python]
# experiments/render/blender_compare.sh CHI [THREADS] [BOUNCES] (run from the repository root;
# needs `blender` 3.x or later on the PATH, or BPY_PYTHON: a Python with Blender as a module,
# e.g. `python3.11 -m venv v && v/bin/pip install bpy==5.0.1 numpy`, BPY_PYTHON=v/bin/python;
# writes under ${WORK:-/tmp/chi-blender}; SCENE defaults to scenes/street-1.glb)
set -e
chi=$1
threads=${2:-1}
bounces=${3:-0}
work=${WORK:-/tmp/chi-blender}
scene=${SCENE:-scenes/street-1.glb}
mkdir -p "$work"
if [ -n "${BPY_PYTHON:-}" ]; then blender=$BPY_PYTHON; else blender="blender -b --factory-startup -P"; fi
now() { date +%s.%N; }
echo "round tool wall_s cycles_render_s"
for round in 1 2 3; do
  rm -rf "$work/chi"
  s=$(now)
  $chi --threads "$threads" render --scene "$scene" --camera fisheye --fov 190 --size 320x320 \
    --spp 4 --frames 1 --seed 1 --out "$work/chi" ${CHI_FLAGS:-} > /dev/null
  e=$(now)
  echo "$round chi $(echo "$e - $s" | bc) -"
  rm -rf "$work/blender"
  s=$(now)
  cycles=$($blender experiments/render/blender_pair.py -- "$scene" \
    "$work/chi" "$work/blender" "$threads" "$bounces" 2>&1 | awk '/^cycles_render_s/ {print $2}')
  e=$(now)
  [ -n "$cycles" ] || { echo "blender failed (run blender_pair.py by hand to see why)" >&2; exit 1; }
  echo "$round blender $(echo "$e - $s" | bc) $cycles"
done
