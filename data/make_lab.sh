#!/usr/bin/env bash
# The bundled synthetic lab data set data/lab/ (see data/README.md, "The lab data set"):
# three repeated experiments per angle at the true friction (0.25, 0.2, 0.1), each on its own
# packing (seeds 101, 102, 103, which no calibration uses), measured as a lab does and with
# seeded measurement noise added:
#   A(t)/A0 at 19, 24, 29 degrees every 20 ms to 1 s          noise sd 0.005
#   PTV profiles at 19 and 29 degrees, x = 8, 16, 24 cm,
#     t = 0.1, 0.2, 0.3 s                                      noise sd 0.03 m/s
#   tracers (9, every 0.05 s to 0.4 s) and front (every 20 ms
#     to 0.4 s) at 19 degrees                                  noise sd 0.003 m
# and the calibration packings at 24 and 29 degrees (seeds 1, 2) in data/packings.
# About 40 minutes on 2 cores (10 fills, 9 runs with frames to 1 s).
#   data/make_lab.sh
set -euo pipefail
cd "$(dirname "$0")/.."
B=${FLUMECAL:-target/release/flumecal}
export FLUMECAL="$B" RAYON_NUM_THREADS=1 # one process per core
mkdir -p data/lab data/packings
fill() { [ -f data/packings/a$1_s$2.csv ] || $B fill --angle $1 --seed $2 --out data/packings/a$1_s$2.csv --quiet; }
# seeded Gaussian noise (Box-Muller) of sd SIGMA on the columns COLS (1-based), clamped below
# at LOW; the header passes through
noise() { # FILE SEED SIGMA COLS LOW
  awk -F, -v OFS=, -v seed="$2" -v sd="$3" -v cols="$4" -v low="$5" '
    BEGIN { srand(seed); n = split(cols, c, " ") }
    NR == 1 { print; next }
    { for (k = 1; k <= n; k++) {
        u = 1 - rand(); v = rand(); z = sqrt(-2 * log(u)) * cos(6.283185307179586 * v)
        x = $c[k] + sd * z; if (low != "" && x < low) x = low; $c[k] = sprintf("%.5f", x) }
      print }' "$1" > "$1.tmp" && mv "$1.tmp" "$1"
}
# an experiment whose every file exists is kept (the script resumes where it stopped)
done_already() { # ANGLE REPEAT
  [ -f data/lab/area_$1_r$2.csv ] || return 1
  [ "$1" = 24 ] || [ -f data/lab/profiles_$1_r$2.csv ] || return 1
  [ "$1" != 19 ] || [ -f data/lab/front_$1_r$2.csv ]
}
experiment() { # ANGLE REPEAT
  local a=$1 r=$2 seed=$((100 + $2)) p=data/lab/tmp_a$1_r$2
  done_already "$a" "$r" && return 0
  PROFILE_TIMES=0.1,0.2,0.3 AREA_END=1.0 data/make_observables.sh "$a" data/packings/a${a}_s$seed.csv \
    0.08,0.16,0.24 "$p" > /dev/null
  mv "${p}_area.csv" data/lab/area_${a}_r$r.csv
  noise data/lab/area_${a}_r$r.csv $((1000 * a + r)) 0.005 "2" 0
  if [ "$a" != 24 ]; then
    mv "${p}_profiles.csv" data/lab/profiles_${a}_r$r.csv
    noise data/lab/profiles_${a}_r$r.csv $((1000 * a + 10 + r)) 0.03 "4" ""
  fi
  if [ "$a" = 19 ]; then
    mv "${p}_tracers.csv" data/lab/tracers_${a}_r$r.csv
    mv "${p}_front.csv" data/lab/front_${a}_r$r.csv
    noise data/lab/tracers_${a}_r$r.csv $((1000 * a + 20 + r)) 0.003 "3 4" ""
    noise data/lab/front_${a}_r$r.csv $((1000 * a + 30 + r)) 0.003 "2" ""
  fi
  rm -f "${p}"_*.csv
}
# packings: the repeats' (101 exists for every angle), then the calibration's at 24 and 29
fill 19 102 & fill 19 103 & wait
fill 24 102 & fill 24 103 & wait
fill 29 102 & fill 29 103 & wait
fill 24 1 & fill 24 2 & wait
fill 29 1 & fill 29 2 & wait
for a in 19 24 29; do
  experiment $a 1 & experiment $a 2 & wait
  experiment $a 3
done
echo "wrote data/lab/"
