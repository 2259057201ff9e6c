#!/usr/bin/env bash
# Wall time of `chi render` of the fisheye pair blender_compare.sh renders (street-1, 320x320
# equidistant fisheye 190 deg, 4 spp, one frame, every output written), for several chi builds
# in alternating rounds; prints each build's times (docs/performance.md, "Texture bytes, one
# shadow start, parallel writing").
# Usage: experiments/render/chi_rounds.sh THREADS ROUNDS CHI... (from the repository root;
# writes under ${WORK:-/tmp/chi-rounds})
set -e
threads=$1
rounds=$2
shift 2
work=${WORK:-/tmp/chi-rounds}
for round in $(seq "$rounds"); do
  for chi in "$@"; do
    rm -rf "$work"
    s=$(date +%s.%N)
    "$chi" --threads "$threads" render --scene scenes/street-1.glb --camera fisheye --fov 190 \
      --size 320x320 --spp 4 --frames 1 --seed 1 --out "$work" > /dev/null 2>&1
    e=$(date +%s.%N)
    echo "$chi $(echo "$e - $s" | bc)"
  done
done | awk '{t[$1] = t[$1] " " $2} END {for (c in t) print c ":" t[c]}'
