#!/usr/bin/env bash
# The stereo-regime family end to end (issue 13), resumable stage by stage:
#   experiments/stereo/run.sh "CHI" PYTHON [STAGE...]
# STAGE: render (experiments/stereo/render.sh), train (the lr 1e-3 rows, two side by side with
# --threads 1), evaluate (experiments/stereo/evaluate.sh and the table); default: all three.
# CAMERA=fisheye runs the fisheye family (190 deg equidistant) instead.
# CHI is the chi command (e.g. "target/release/chi"), PYTHON one with opencv-python-headless,
# OpenEXR and numpy (experiments/README.md, "Stereo regime"). A stage that finished is skipped
# or resumed: renders keep finished frames, a finished training is not started again.
set -euo pipefail
chi=$1 python=$2
shift 2
stages=${*:-render train evaluate}
cd "$(dirname "$0")/../.."
# CONFIG@SEED trains CONFIG with --seed SEED (run folder NAME-seedSEED)
pairs=("mono-supervised-lr1e-3 p-leg-supervised-lr1e-3" "p-leg-correspondence-0.1 p-leg-correspondence-1.0"
       "p-leg-correspondence-offset-0.1 p-leg-correspondence-offset-1.0"
       "p-leg-correspondence-offset-1.0@2 mono-supervised-lr1e-3@2")
# CAMERA=fisheye: the fisheye family (render.sh and evaluate.sh read CAMERA too)
[ "${CAMERA:-}" = fisheye ] && pairs=("fisheye-mono-supervised-lr1e-3 fisheye-p-leg-correspondence-offset-1.0")
config() { echo "experiments/stereo/${1%@*}.toml"; }
seed_args() { case $1 in *@*) echo "--seed ${1#*@}" ;; esac; }
run_name() {
  local name
  name=$(sed -n 's/^name = "\(.*\)"/\1/p' "$(config "$1")")
  case $1 in *@*) echo "$name-seed${1#*@}" ;; *) echo "$name" ;; esac
}
for stage in $stages; do
  case $stage in
    render) experiments/stereo/render.sh "$chi --threads 2" ;;
    train)
      for pair in "${pairs[@]}"; do
        for e in $pair; do
          run=runs/$(run_name "$e")
          if [ -f "$run/last/state.json" ]; then resume=(--resume "$run"); else resume=(); fi
          # shellcheck disable=SC2046 # the seed option splits into words
          $chi --threads 1 train --config "$(config "$e")" $(seed_args "$e") --rerun off "${resume[@]}" &
        done
        wait
      done ;;
    evaluate)
      best=()
      for pair in "${pairs[@]}"; do for e in $pair; do best+=("runs/$(run_name "$e")/best"); done; done
      experiments/stereo/evaluate.sh "$chi --threads 2" "$python" "${best[@]}"
      "$python" experiments/stereo/results_table.py "${best[@]}" ;;
    *) echo "unknown stage $stage (render, train, evaluate)" >&2; exit 2 ;;
  esac
done
