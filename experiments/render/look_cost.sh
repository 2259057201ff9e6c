#!/usr/bin/env bash
# Cost of the look options (docs/performance.md, "Cost of the look options"): end-to-end
# `chi render` of 2 frames of a generated street, 320x320 fisheye 190 deg, 4 spp, 1 thread, in
# alternating rounds: the default look against --materials pbr --environment --sun-angle.
# Usage: experiments/render/look_cost.sh CHI   (run in an empty folder; needs python with
# numpy and OpenEXR for the sky map)
set -e
chi=$1
[ -f s.glb ] || $chi scene gen --kind street --seed 3 --out s.glb > /dev/null
[ -f sky.exr ] || ${PYTHON:-python3} -c "
import numpy as np, OpenEXR
h,w=64,128
v=np.linspace(0,1,h)[:,None,None]*np.ones((h,w,3))
sky=np.where(v<0.5, np.array([1.2,1.3,1.6])*(1.5-v), np.array([0.3,0.28,0.25])).astype('float32')
OpenEXR.File({'type':OpenEXR.scanlineimage,'compression':OpenEXR.ZIP_COMPRESSION},{'RGB':sky}).write('sky.exr')
"
for round in 1 2 3; do
  for look in default pbr; do
    rm -rf out-$look
    extra=""
    [ $look = pbr ] && extra="--materials pbr --environment sky.exr --sun-angle 0.53"
    s=$(date +%s.%N)
    $chi --threads 1 render --scene s.glb --camera fisheye --fov 190 --size 320x320 --spp 4 --frames 2 --seed 1 --out out-$look $extra > /dev/null
    e=$(date +%s.%N)
    echo "$round $look $(echo "$e - $s" | bc)"
  done
done
