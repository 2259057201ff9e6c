#!/usr/bin/env bash
# Data of the CPU-scale ablation (experiments/cpu/): the bundled scenes room-1, clutter-1 and
# street-1 plus generated room-2 (train), clutter-2 (validation), room-3 and street-2 (test),
# each as a 192x64 pinhole and a 128x128 fisheye dataset of 300 frames at B = 0.12 m, into
# DATA (default data/cpu; its own folder, so the full-size datasets of experiments/README.md
# "Datasets" never collide with it). Re-running resumes.
# Usage: experiments/cpu/render.sh ["CHI"]      (e.g. "target/release/chi --threads 2")
# Environment: DATA, FRAMES (default 300), CAMERAS (default "pinhole fisheye"), BASELINE
# (metres, default 0.12; experiments/wide/run.sh renders the same scenes at 0.4 into data/wide).
set -euo pipefail
chi=${1:-chi}
cd "$(dirname "$0")/../.."
data=${DATA:-data/cpu}
frames=${FRAMES:-300}
cameras=${CAMERAS:-pinhole fisheye}
baseline=${BASELINE:-0.12}
mkdir -p "$data/scenes"
for kind_seed in room-2 clutter-2 room-3 street-2; do
  [ -f "$data/scenes/$kind_seed.glb" ] ||
    $chi scene gen --kind "${kind_seed%-*}" --seed "${kind_seed#*-}" --out "$data/scenes/$kind_seed.glb"
done
for s in scenes/room-1 scenes/clutter-1 scenes/street-1 "$data/scenes/room-2" \
         "$data/scenes/clutter-2" "$data/scenes/room-3" "$data/scenes/street-2"; do
  n=$(basename "$s")
  for camera in $cameras; do
    case $camera in
      pinhole) lens=(--camera pinhole --hfov 90 --size 192x64) ;;
      fisheye) lens=(--camera fisheye --fov 190 --size 128x128) ;;
      *) echo "unknown camera $camera" >&2; exit 2 ;;
    esac
    $chi render --scene "$s.glb" "${lens[@]}" --baseline "$baseline" --frames "$frames" --spp 4 \
      --seed 1 --out "$data/$camera-$n"
  done
done
