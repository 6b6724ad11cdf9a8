#!/usr/bin/env bash
# Regenerates the synthetic reference curves and packings in data/ (see data/README.md).
# The curves are made from packing seed 101, which the calibration presets do not use, so a
# calibration never starts from the very packing its "measurement" came from.
# About 30 minutes on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/.."
B=${FLUMECAL:-target/release/flumecal}
TRUE_FRICTION=0.25,0.2,0.1   # f_ss, f_sb, f_sw
export RAYON_NUM_THREADS=1   # one process per core
curve() {
  local angle=$1
  [ -f data/packings/a${angle}_s101.csv ] || $B fill --angle $angle --seed 101 --out data/packings/a${angle}_s101.csv --quiet
  rm -rf target/data-runs/a$angle
  $B simulate --angle $angle --packing data/packings/a${angle}_s101.csv --friction $TRUE_FRICTION \
    --until 1.0 --no-early-stop --no-frames --quiet --out target/data-runs/a$angle
  # every 4th sample (20 ms) is the "measured" curve
  awk -F, 'NR==1{print "t,area_ratio"; next} (NR-2)%4==0{printf "%.4f,%s\n", $1, $2}' target/data-runs/a$angle/area.csv > data/area_$angle.csv
}
packing() {
  [ -f data/packings/a$1_s$2.csv ] || $B fill --angle $1 --seed $2 --out data/packings/a$1_s$2.csv --quiet
}
# packings of the calibration presets (common packing seed 1, repeats 2 and 3)
packing 19 1 & packing 19 2 & wait
curve 19 & curve 24 & wait
curve 29 & packing 19 3 & wait
