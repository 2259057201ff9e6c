#!/usr/bin/env bash
# The CPU-scale ablation end to end (docs/results.md, "CPU-scale ablation"), resumable stage by stage:
#   experiments/cpu/run.sh "CHI" [STAGE...]
# STAGE: render (experiments/cpu/render.sh into data/cpu), train (every row of experiments/cpu,
# two side by side with --threads 1), evaluate (chi eval of each best checkpoint on its test
# scenes, then experiments/cpu/results_table.py); default: all three. CHI is the chi command
# (e.g. "target/release/chi"). A finished training is not started again, an interrupted one
# resumes; a finished render keeps its frames. ~10 min per training run on one core (release).
# Environment: DATA (default data/cpu, which the configs read: change it only to try the render
# stage elsewhere, as CI does), FRAMES (300).
set -euo pipefail
chi=$1
shift
stages=${*:-render train evaluate}
cd "$(dirname "$0")/../.."
data=${DATA:-data/cpu}
pairs=("mono p-leg" "p p-linear" "g-leg p-leg-seed2" "mono-seed2 p-leg-from-mono" "fisheye-p-leg fisheye-mono")
kind() { if [[ $1 == fisheye-* ]]; then echo fisheye; else echo pinhole; fi; }
train() { # row: resumes (a finished run stops at once) or starts it
  local run=runs/cpu-$1 resume=()
  [ -f "$run/last/state.json" ] && resume=(--resume "$run")
  $chi --threads 1 train --config "experiments/cpu/$1.toml" --rerun off "${resume[@]}"
}
for stage in $stages; do
  case $stage in
    render) DATA=$data experiments/cpu/render.sh "$chi --threads 2" ;;
    train)
      for pair in "${pairs[@]}"; do
        for e in $pair; do train "$e" & done
        wait
      done ;;
    evaluate)
      for pair in "${pairs[@]}"; do
        for e in $pair; do
          for t in room-3 street-2; do
            $chi --threads 2 eval --checkpoint "runs/cpu-$e/best" --data "$data/$(kind "$e")-$t" \
              --out "runs/cpu-$e/best/eval-$(kind "$e")-$t" > /dev/null
          done
        done
      done
      python3 experiments/cpu/results_table.py ;;
    *) echo "unknown stage $stage (render, train, evaluate)" >&2; exit 2 ;;
  esac
done
