#!/usr/bin/env bash
# Regenerates the synthetic reference curves in data/ (see data/README.md).
# The curves are made from packing seed 101, which the calibration presets do not use,
# so a calibration never starts from the very packing the "measurement" came from.
set -euo pipefail
cd "$(dirname "$0")/.."
B=${FLUMECAL:-target/release/flumecal}
TRUE_FRICTION=0.25,0.2,0.1   # f_ss, f_sb, f_sw
for angle in 19 24 29; do
  [ -f data/packings/a${angle}_s101.csv ] || $B fill --angle $angle --seed 101 --out data/packings/a${angle}_s101.csv --quiet
  $B simulate --angle $angle --packing data/packings/a${angle}_s101.csv --friction $TRUE_FRICTION \
    --until 1.0 --no-early-stop --no-frames --quiet --out target/data-runs/a$angle
  # keep every 4th sample (20 ms) as the "measured" curve
  awk -F, 'NR==1{print "t,area_ratio"; next} (NR-2)%4==0{print $1","$2}' target/data-runs/a$angle/area.csv > data/area_$angle.csv
done
# packings for the calibration presets (common packing seed 1, repeat seed 2) at 19 degrees
for seed in 1 2; do
  [ -f data/packings/a19_s$seed.csv ] || $B fill --angle 19 --seed $seed --out data/packings/a19_s$seed.csv --quiet
done
