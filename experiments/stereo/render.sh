#!/usr/bin/env bash
# Data of the stereo-regime experiments (issue 13): many generated scenes, split by scene.
# 192x64 pinhole, 90 deg hfov (f = 96 px), B = 0.4 m: disparity 38.4 / z px, 4.8 tokens of
# small8's 8 px at 1 m, one token at 4.8 m. Seeds: train 11-14 (300 frames each), validation
# 21 and test 31-32 (100 frames each) of each kind (room, clutter, street); none is used by
# any other experiment of this repository. Re-running resumes (finished frames are kept).
# The camera options are in experiments/stereo/render-args (shipped with each checkpoint); with
# CAMERA=fisheye the same scenes go through experiments/stereo/render-args-fisheye (190 deg
# equidistant, 112x112, same baseline) into data/stereo-fisheye, and with CAMERA=rotated through
# experiments/stereo/render-args-rotated (the pinhole rig with the right camera toed in by 4 and
# rolled by 6 degrees: tilted epipolar lines, issue 14) into data/stereo-rotated, and with
# CAMERA=wide through experiments/stereo/render-args-wide (the pinhole rig 64 px wider, 256x64 at
# the same focal length: frames to crop 192x64 windows from, `data.full_frames`) into
# data/stereo-wide, and with CAMERA=fisheye220 through experiments/stereo/render-args-fisheye220
# (the fisheye rig at 220 deg, issue 14) into data/stereo-fisheye220.
# Usage: experiments/stereo/render.sh ["CHI"]   (CHI: the chi command, default `chi`, e.g.
#        "target/release/chi --threads 2")
# Environment: CAMERA (empty, fisheye, rotated, wide or fisheye220), DATA (default data/stereo or data/stereo-fisheye), TRAIN_FRAMES (300), TEST_FRAMES (100),
# TRAIN_SEEDS (the training scenes' seeds of each kind, default "11 12 13 14"; the many-scene
# rows add "41 42 ... 56" at TRAIN_FRAMES=150: `experiments/README.md`, "Many scenes"); CI renders
# one frame of each into a temporary folder to check that the recipe runs.
set -euo pipefail
chi=${1:-chi}
cd "$(dirname "$0")/../.."
suffix=${CAMERA:+-$CAMERA}
data=${DATA:-data/stereo$suffix}
train_frames=${TRAIN_FRAMES:-300}
test_frames=${TEST_FRAMES:-100}
train_seeds=${TRAIN_SEEDS:-11 12 13 14}
render() { # kind seed frames
  local scene=$data/scenes/$1-$2.glb out=$data/$1-$2
  [ -f "$scene" ] || $chi scene gen --kind "$1" --seed "$2" --out "$scene"
  # shellcheck disable=SC2046 # the options split into words
  $chi render --scene "$scene" $(cat "experiments/stereo/render-args$suffix") \
    --frames "$3" --seed "$2" --out "$out"
}
for kind in room clutter street; do
  for seed in $train_seeds; do render $kind "$seed" "$train_frames"; done
  render $kind 21 "$test_frames"
  for seed in 31 32; do render $kind $seed "$test_frames"; done
done
