#!/usr/bin/env bash
# Data of the stereo-regime experiments (issue 13): many generated scenes, split by scene.
# 192x64 pinhole, 90 deg hfov (f = 96 px), B = 0.4 m: disparity 38.4 / z px, 4.8 tokens of
# small8's 8 px at 1 m, one token at 4.8 m. Seeds: train 11-14 (300 frames each), validation
# 21 and test 31-32 (100 frames each) of each kind (room, clutter, street); none is used by
# any other experiment of this repository.
# Usage: experiments/stereo/render.sh ["CHI"]   (CHI: the chi command, default `chi`, e.g.
#        "target/release/chi --threads 2")
set -euo pipefail
chi=${1:-chi}
cd "$(dirname "$0")/../.."
mkdir -p data/stereo/scenes
render() { # kind seed frames
  local scene=data/stereo/scenes/$1-$2.glb out=data/stereo/$1-$2
  [ -f "$scene" ] || $chi scene gen --kind "$1" --seed "$2" --out "$scene"
  $chi render --scene "$scene" --camera pinhole --hfov 90 --size 192x64 --baseline 0.4 \
    --frames "$3" --spp 2 --seed "$2" --out "$out"
}
for kind in room clutter street; do
  for seed in 11 12 13 14; do render $kind $seed 300; done
  render $kind 21 100
  for seed in 31 32; do render $kind $seed 100; done
done
