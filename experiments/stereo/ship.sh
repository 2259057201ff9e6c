#!/usr/bin/env bash
# Copies a trained checkpoint of the stereo regime into the repository (issue 13):
#   experiments/stereo/ship.sh RUN_DIR NAME
# -> experiments/stereo/checkpoints/NAME/{config.json, model.safetensors, render-args, train.toml}
# (the optimiser state stays behind; model.safetensors must be at most 20 MB). render-args holds
# the `chi render` options of the data it was trained on (experiments/stereo/render-args), so
# matching held-out data is one command away:
#   chi render --scene S.glb --frames N --seed K --out D $(cat .../render-args)
# CAMERA=fisheye ships a fisheye-family run (experiments/stereo/render-args-fisheye).
set -euo pipefail
run=$1 name=$2
cd "$(dirname "$0")/../.."
dst=experiments/stereo/checkpoints/$name
size=$(stat -c %s "$run/best/model.safetensors")
[ "$size" -le 20000000 ] || { echo "$run/best/model.safetensors is $size bytes, over 20 MB" >&2; exit 1; }
mkdir -p "$dst"
cp "$run/best/config.json" "$run/best/model.safetensors" "$dst/"
cp "$run/config.toml" "$dst/train.toml"
cp "experiments/stereo/render-args${CAMERA:+-$CAMERA}" "$dst/render-args"
echo "shipped $run/best (step $(grep -m1 -o '"step": *[0-9]*' "$run/best/state.json" | grep -o '[0-9]*$')) to $dst"
