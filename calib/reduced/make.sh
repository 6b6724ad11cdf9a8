#!/usr/bin/env bash
# Identifiability on the reduced scene: synthetic curves at 19, 24 and 29 degrees made at
# known friction (0.25, 0.2, 0.1) from packing seed 101, then a calibration on the 19-degree
# curve alone and a joint one on all three. About 10 minutes on 2 cores.
set -euo pipefail
cd "$(dirname "$0")"
B=${FLUMECAL:-../../target/release/flumecal}
mkdir -p packings curves
for a in 19 24 29; do
  for s in 101 1 2; do
    [ -f packings/a${a}_s$s.csv ] || $B fill --scene scene.toml --angle $a --seed $s --out packings/a${a}_s$s.csv --quiet
  done
  rm -rf runs/a$a
  $B simulate --scene scene.toml --angle $a --packing packings/a${a}_s101.csv --friction 0.25,0.2,0.1 \
    --until 0.4 --no-early-stop --no-frames --quiet --out runs/a$a
  awk -F, 'NR==1{print "t,area_ratio"; next} (NR-2)%2==0{print $1","$2}' runs/a$a/area.csv > curves/area_$a.csv
done
$B calibrate --config single19.toml --out single19 --quiet
$B calibrate --config joint.toml --out joint --quiet
