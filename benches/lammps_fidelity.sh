#!/usr/bin/env bash
# Fidelity guard: flumecal against LAMMPS on the peer's packing (benches/lammps-peer/settled.data,
# k_n = 1.05515e7 N/m for every kind, k_t = 2/7 k_n, e = 0.9, mu = 0.3, dt = 2e-6 s).
# For each tangential dashpot ratio xgt (gamma_t / gamma_n; default 0 and 0.5) it runs LAMMPS's
# `pair granular` (hooke, linear_history, damping coeff_restitution) and its legacy
# `gran/hooke/history` (pairs and walls), the legacy pair style with the granular walls
# (`model legacypairs`, an addition to the peer's input in benches/lammps-peer/in.model),
# flumecal on the same packing (`cargo bench --bench lammps`), and flumecal on SEEDS packings perturbed by up to PERTURB m per axis (the chaos spread: how far the fraction
# moves when nothing but round-off-sized details change), and prints the fraction of spheres
# behind the gate (centres at x < 0.35 m) at t = 0.1 ... TEND s:
#
#   xgt  t    granular  legacy  legacy-pairs  flumecal  flumecal-granular  chaos
#
# where chaos is the largest |perturbed - flumecal| over the seeds. The guard holds when
# |flumecal - granular| <= 0.01 at every time. Exit status 1 if it does not.
#
# usage: benches/lammps_fidelity.sh [VENV_DIR]
#   VENV_DIR   venv holding bin/lmp (default $LAMMPS_VENV or /tmp/lmp); LAMMPS is installed
#              there with pip if missing (about a minute, about 400 MB)
# env: TEND (default 0.4), XGTS (default "0 0.5"), SEEDS (default 2), PERTURB (default 1e-6 m),
#      JOBS (runs at a time, default 2), OUT (folder for the runs' output, default
#      target/lammps-fidelity; LAMMPS runs found there are reused, delete it to rerun them),
#      FLUMECAL_BENCH (a built bench binary to use instead of `cargo bench --bench lammps`).
# Run time on 2 cores: about 4 minutes with nothing reused (LAMMPS granular, about 60 s a run,
# is the slowest).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
venv=${1:-${LAMMPS_VENV:-/tmp/lmp}}
tend=${TEND:-0.4}
xgts=${XGTS:-"0 0.5"}
seeds=${SEEDS:-2}
perturb=${PERTURB:-1e-6}
jobs=${JOBS:-2}
out=${OUT:-$root/target/lammps-fidelity}
mkdir -p "$out"

if [ ! -x "$venv/bin/lmp" ]; then
    echo "installing LAMMPS into $venv ..."
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet "lammps[mpi]==2025.7.22.4.0"
fi
bench=${FLUMECAL_BENCH:-}
if [ -z "$bench" ]; then
    bench=$(cd "$root" && cargo bench --bench lammps --no-run 2>&1 |
        sed -n 's/.*Executable benches\/lammps.rs (\(.*\))/\1/p')
    bench="$root/$bench"
fi
[ -x "$bench" ] || { echo "no bench binary: $bench" >&2; exit 2; }

# one command per run, JOBS at a time; each writes $out/<name>.out
runs=()
for xgt in $xgts; do
    for model in granular legacy legacypairs; do
        name="lammps_${model}_xgt${xgt}_t${tend}"
        [ -s "$out/$name.out" ] && grep -q AVALANCHE_DONE "$out/$name.out" && continue
        runs+=("mkdir -p '$out/$name.d' && cp -r '$root/benches/lammps-peer/.' '$out/$name.d/' &&
            cd '$out/$name.d' && OMP_NUM_THREADS=1 '$venv/bin/lmp' -in in.avalanche -var model $model \
            -var xgt $xgt -var tend $tend -var dump no -log none > '$out/$name.out' 2>&1")
    done
    runs+=("FLUMECAL_LAMMPS_DIR='$root/benches/lammps-peer' FLUMECAL_LAMMPS_TEND=$tend FLUMECAL_THREADS=1 \
        FLUMECAL_LAMMPS_XGT=$xgt '$bench' > '$out/flumecal_xgt$xgt.out' 2>&1")
    for seed in $(seq 1 "$seeds"); do
        runs+=("FLUMECAL_LAMMPS_DIR='$root/benches/lammps-peer' FLUMECAL_LAMMPS_TEND=$tend FLUMECAL_THREADS=1 \
            FLUMECAL_LAMMPS_XGT=$xgt FLUMECAL_LAMMPS_PERTURB=$perturb FLUMECAL_LAMMPS_SEED=$seed \
            '$bench' > '$out/flumecal_xgt${xgt}_seed$seed.out' 2>&1")
    done
done
echo "running ${#runs[@]} runs, $jobs at a time, output in $out ..."
printf '%s\0' "${runs[@]}" | xargs -0 -P "$jobs" -I{} bash -c '{}' || {
    echo "a run failed: see $out" >&2; exit 2; }

# fraction behind the gate at time t from LAMMPS's thermo (step t atoms nres fres ...)
lammps_at() { awk -v t="$2" '$1 ~ /^[0-9]+$/ && NF >= 5 && ($2 - t)^2 < 1e-12 { f = $5 } END { print f }' "$1"; }
ours_at() { sed -n "s/^FLUMECAL_LAMMPS_FRACTION t=$2 f=\(.*\)/\1/p" "$1"; }

status=0
printf '%-4s %-4s %9s %7s %13s %9s %18s %6s\n' xgt t granular legacy legacy-pairs flumecal flumecal-granular chaos
for xgt in $xgts; do
    for t in $(awk -v e="$tend" 'BEGIN { for (t = 0.1; t <= e + 1e-9; t += 0.1) printf "%.1f ", t }'); do
        g=$(lammps_at "$out/lammps_granular_xgt${xgt}_t${tend}.out" "$t")
        l=$(lammps_at "$out/lammps_legacy_xgt${xgt}_t${tend}.out" "$t")
        lp=$(lammps_at "$out/lammps_legacypairs_xgt${xgt}_t${tend}.out" "$t")
        f=$(ours_at "$out/flumecal_xgt$xgt.out" "$t")
        chaos=0
        for seed in $(seq 1 "$seeds"); do
            p=$(ours_at "$out/flumecal_xgt${xgt}_seed$seed.out" "$t")
            chaos=$(awk -v a="$p" -v b="$f" -v c="$chaos" 'BEGIN { d = a - b; if (d < 0) d = -d; print (d > c ? d : c) }')
        done
        line=$(awk -v x="$xgt" -v t="$t" -v g="$g" -v l="$l" -v lp="$lp" -v f="$f" -v c="$chaos" \
            'BEGIN { printf "%-4s %-4s %9.3f %7.3f %13.3f %9.3f %+18.3f %6.3f", x, t, g, l, lp, f, f - g, c }')
        echo "$line"
        awk -v g="$g" -v f="$f" 'BEGIN { d = f - g; if (d < 0) d = -d; exit !(d > 0.01) }' && status=1
    done
done
[ $status -eq 0 ] && echo "guard holds: flumecal within 0.01 of LAMMPS pair granular" ||
    echo "guard FAILS: flumecal differs from LAMMPS pair granular by more than 0.01"
exit $status
