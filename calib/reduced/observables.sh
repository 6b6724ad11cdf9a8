#!/usr/bin/env bash
# Identifiability with more observables (README, "What more observables determine"): on the
# reduced scene, synthetic lab data at known friction (0.25, 0.2, 0.1) from packing seed 101
# (curves/obs_*: A(t), PTV profiles at x = 5, 10, 15 cm, 9 tracers, the front; made by
# data/make_observables.sh), then Bayesian calibrations from packings 1 and 2 with
#   A(t) alone, A(t) + profiles, A(t) + profiles + tracers, A(t) + profiles + tracers + front,
# at 19 degrees (obs19_*) and at 19, 24 and 29 jointly (obsjoint_*). 40 runs each.
# About 15 minutes on 2 cores.
set -euo pipefail
cd "$(dirname "$0")"
B=${FLUMECAL:-../../target/release/flumecal}
mkdir -p packings curves
for a in 19 24 29; do
  for s in 101 1 2; do
    [ -f packings/a${a}_s$s.csv ] || $B fill --scene scene.toml --angle $a --seed $s --out packings/a${a}_s$s.csv --quiet
  done
  [ -f curves/obs_${a}_area.csv ] || FLUMECAL=$B ../../data/make_observables.sh $a packings/a${a}_s101.csv 0.05,0.1,0.15 curves/obs_$a --scene scene.toml
done
target() { # angle, observables (a, ap, apt, aptf)
  echo "[[targets]]"
  echo "angle = $1.0"
  echo "data = \"curves/obs_$1_area.csv\""
  case $2 in *p*) echo "profiles = \"curves/obs_$1_profiles.csv\"";; esac
  case $2 in *t*) echo "tracers = \"curves/obs_$1_tracers.csv\"";; esac
  case $2 in *f*) echo "front = \"curves/obs_$1_front.csv\"";; esac
  echo
}
for set in a ap apt aptf; do
  for where in 19 joint; do
    name=obs${where}_$set
    {
      echo "# Written by observables.sh: $where, observables $set."
      echo 'packing_seeds = [1, 2]'
      echo 'packing_dir = "packings"'
      echo
      printf '[bounds]\nf_ss = [0.08, 0.48]\nf_sb = [0.08, 0.48]\nf_sw = [0.02, 0.3]\n\n'
      printf '[search]\nstrategy = "bayes"\nbatch_size = 2\nmax_evaluations = 40\n\n'
      if [ $where = 19 ]; then target 19 $set; else for a in 19 24 29; do target $a $set; done; fi
      printf '[scene]\ndownstream_length = 0.3\n\n[scene.reservoir]\nlength = 0.2\nheight = 0.25\nwidth = 0.08\n\n[scene.spheres]\ndiameter = 0.016\ncount = 250\n'
    } > $name.toml
    $B calibrate --config $name.toml --out $name --quiet --force > $name.txt
    echo "$name: $(grep -A3 '^posterior' $name.txt | tail -3 | tr -s ' ' | tr '\n' ';')"
  done
done
