#!/usr/bin/env bash
# The wide-baseline CPU runs end to end (docs/results.md, "Wide baseline"), resumable stage by stage:
#   experiments/wide/run.sh "CHI" [STAGE...]
# STAGE: render (the CPU ablation's seven scenes as 192x64 pinhole pairs at B = 0.4 m into
# data/wide, through experiments/cpu/render.sh), train (the four rows, two side by side with
# --threads 1; ~25 min each in release), evaluate (chi eval on the two test scenes, and chi
# focus of the stereo rows and of an untrained P+LEG on room-3); default: all three. CHI is the
# chi command (e.g. "target/release/chi"). Environment: DATA (default data/wide, which the configs read: change it only
# to try the render stage elsewhere, as CI does), FRAMES (300).
set -euo pipefail
chi=$1
shift
stages=${*:-render train evaluate}
cd "$(dirname "$0")/../.."
data=${DATA:-data/wide}
pairs=("p-leg mono" "p-leg-supervised mono-supervised")
train() { # row: resumes (a finished run stops at once) or starts it
  local run=runs/wide-$1 resume=()
  [ -f "$run/last/state.json" ] && resume=(--resume "$run")
  $chi --threads 1 train --config "experiments/wide/$1.toml" --rerun off "${resume[@]}"
}
for stage in $stages; do
  case $stage in
    render) DATA=$data CAMERAS=pinhole BASELINE=0.4 experiments/cpu/render.sh "$chi --threads 2" ;;
    train)
      for pair in "${pairs[@]}"; do
        for e in $pair; do train "$e" & done
        wait
      done ;;
    evaluate)
      for pair in "${pairs[@]}"; do
        for e in $pair; do
          for t in room-3 street-2; do
            $chi --threads 2 eval --checkpoint "runs/wide-$e/best" --data "$data/pinhole-$t" \
              --out "runs/wide-$e/best/eval-$t"
          done
        done
      done
      for e in p-leg p-leg-supervised; do
        $chi --threads 2 focus --checkpoint "runs/wide-$e/last" --data "$data/pinhole-room-3" --frames 64
      done
      $chi --threads 2 focus --checkpoint runs/wide-p-leg/last --data "$data/pinhole-room-3" --frames 64 --untrained 1 ;;
    *) echo "unknown stage $stage (render, train, evaluate)" >&2; exit 2 ;;
  esac
done
