#!/usr/bin/env bash
# Scores one checkpoint and the reference rows on the held-out test scenes of
# experiments/stereo (seeds 31, 32 of each kind): `chi eval` of the checkpoint (depth and the
# cross-attention at the ground-truth matches), OpenCV SGBM and the constant training-median
# depth on the same frames, each through `chi eval --predictions`.
# Usage: experiments/stereo/evaluate.sh "CHI" PYTHON CHECKPOINT...   (e.g. "target/release/chi --threads 1")
# With CAMERA=fisheye: the fisheye family (data/stereo-fisheye, SGBM through cv2.fisheye
# rectification of the central field, experiments/baselines/sgbm_fisheye.py; CAMERA=fisheye220
# the same for data/stereo-fisheye220); with
# CAMERA=rotated: data/stereo-rotated (SGBM after cv2.stereoRectify, experiments/baselines/sgbm.py).
set -euo pipefail
chi=$1 python=$2
shift 2
cd "$(dirname "$0")/../.."
suffix=${CAMERA:+-$CAMERA}
data=data/stereo$suffix ref=runs/stereo-reference$suffix
case ${CAMERA:-} in
  fisheye*) sgbm=experiments/baselines/sgbm_fisheye.py ;;
  *) sgbm=experiments/baselines/sgbm.py ;;
esac
train=$(ls -d $data/{room,clutter,street}-1[1-4])
for t in room-31 room-32 clutter-31 clutter-32 street-31 street-32; do
  for ckpt in "$@"; do
    $chi eval --checkpoint "$ckpt" --data $data/$t --out "$ckpt/eval-$t" > /dev/null
  done
  [ -f $ref/sgbm-$t/eval/eval.json ] || {
    $python $sgbm $data/$t $ref/sgbm-$t > /dev/null
    $chi eval --data $data/$t --predictions $ref/sgbm-$t --out $ref/sgbm-$t/eval > /dev/null
  }
  [ -f $ref/constant-$t/eval/eval.json ] || {
    $python experiments/baselines/constant.py $data/$t $ref/constant-$t $train > /dev/null
    $chi eval --data $data/$t --predictions $ref/constant-$t --out $ref/constant-$t/eval > /dev/null
  }
done
