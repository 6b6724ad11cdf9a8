#!/usr/bin/env bash
# Times the LAMMPS peer (pair gran/hooke/history, one MPI rank, one OpenMP thread) and
# flumecal's `cargo bench --bench lammps` (one thread, then two) on the same scene, back to
# back, and prints the ratios of particle-steps per second: ours / LAMMPS, and ours on two
# threads / ours on one. Then PAIRS (default 3; 0 skips them) pairs of whole one- and
# two-thread runs, alternated, give the spread of the two-thread ratio (it flips between fast
# and slow spells from one run to the next on a shared machine; every two-thread run also
# prints the core-to-core round trip of a cache line, measured before and after it, which
# tells the spells apart). Then it runs one thread and
# two side by side in one process, in turns of 1000 steps (FLUMECAL_INTERLEAVE=2), for a
# two-thread ratio that a noisy machine moves less; set INTERLEAVED=no to skip that run.
# Last, it runs LAMMPS and our one-thread bench at the same time, one on each of the first
# two CPUs the script may use, twice with the two swapped (our bench repeated while LAMMPS
# runs; only our runs that end before LAMMPS does count), so that both sides see the same
# spells; set CONCURRENT=no to skip that (it needs two CPUs and taskset; on a machine with
# hyperthreads, pick two cores yourself with taskset on the whole script).
#
# usage: benches/compare_lammps.sh [VENV_DIR]
#   VENV_DIR   venv holding bin/lmp (default $LAMMPS_VENV or /tmp/lmp); LAMMPS is installed
#              there with pip if missing (about a minute, about 400 MB)
# env: FLUMECAL_LAMMPS_DIR (peer folder, default benches/lammps-peer: a copy of the LAMMPS inputs),
#      TEND (simulated seconds, default 0.2), PAIRS (see above), FLUMECAL_LAMMPS_SKIN (our
#      Verlet skin as a fraction of D; default the engine's 0.05, the LAMMPS input's is 0.1),
#      CARGO_TARGET_DIR (passed to cargo as usual)
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
venv=${1:-${LAMMPS_VENV:-/tmp/lmp}}
peer=${FLUMECAL_LAMMPS_DIR:-$root/benches/lammps-peer}
tend=${TEND:-0.2}

if [ ! -x "$venv/bin/lmp" ]; then
    echo "installing LAMMPS into $venv ..."
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet "lammps[mpi]==2025.7.22.4.0"
fi

tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
cp -r "$peer"/. "$tmp"/

# build first so that compilation is not timed next to LAMMPS
(cd "$root" && cargo bench --bench lammps --no-run >/dev/null 2>&1)

echo "== LAMMPS (legacy gran/hooke/history, 1 proc, tend $tend s)"
(cd "$tmp" && OMP_NUM_THREADS=1 "$venv/bin/lmp" -in in.avalanche -var model legacy \
    -var tend "$tend" -var dump no -log lammps.log >lammps.out 2>&1) || {
    tail -20 "$tmp/lammps.out"; exit 1; }
loop=$(grep -m1 '^Loop time of' "$tmp/lammps.out")
echo "$loop"
read -r l_time l_procs l_steps l_atoms < <(echo "$loop" | awk '{print $4, $6, $9, $12}')
# fraction in the reservoir from LAMMPS's thermo output (step, t, atoms, nres, fres, ...)
awk '$1 == 50000 || $1 == 100000 { printf "LAMMPS legacy: t = %.1f s, fraction in reservoir %.3f\n", $2, $5 }' \
    "$tmp/lammps.out"

echo "== flumecal (benches/lammps.rs, 1 thread)"
ours_out=$(cd "$root" && FLUMECAL_LAMMPS_DIR="$tmp" FLUMECAL_LAMMPS_TEND="$tend" FLUMECAL_THREADS=1 \
    cargo bench --bench lammps 2>/dev/null)
echo "$ours_out"
ours=$(echo "$ours_out" | sed -n 's/.*particle_steps_per_s=\([0-9.eE+-]*\).*/\1/p')

echo "== flumecal (benches/lammps.rs, 2 threads)"
ours2_out=$(cd "$root" && FLUMECAL_LAMMPS_DIR="$tmp" FLUMECAL_LAMMPS_TEND="$tend" FLUMECAL_THREADS=2 \
    cargo bench --bench lammps 2>/dev/null)
echo "$ours2_out" | grep 'round trip' || true
echo "$ours2_out" | tail -1
ours2=$(echo "$ours2_out" | sed -n 's/.*particle_steps_per_s=\([0-9.eE+-]*\).*/\1/p')

awk -v t="$l_time" -v p="$l_procs" -v n="$l_steps" -v m="$l_atoms" -v ours="$ours" -v ours2="$ours2" 'BEGIN {
    lammps = m * n / t
    printf "LAMMPS   : %d atoms x %d steps / %.2f s loop time = %.3e particle-steps/s (%d proc)\n", m, n, t, lammps, p
    printf "flumecal : %.3e particle-steps/s (1 thread)\n", ours
    printf "ratio flumecal / LAMMPS = %.2f\n", ours / lammps
    printf "flumecal 2 threads: %.3e particle-steps/s = %.2fx our 1 thread, %.2fx LAMMPS 1 proc\n", ours2, ours2 / ours, ours2 / lammps
}'

# two threads have fast and slow spells (docs/results.md, Performance): on a VM they follow how far
# apart the host puts the two virtual CPUs, which the bench measures as the round trip of a
# cache line between two threads before and after each two-thread run. Whole runs of one and
# two threads alternated, each pair's ratio with those round trips, the median and the best
pairs=${PAIRS:-3}
if [ "$pairs" -gt 0 ]; then
    echo "== flumecal (benches/lammps.rs), 1 and 2 threads alternated, whole runs, $pairs pairs"
    ratios=()
    for ((k = 1; k <= pairs; k++)); do
        r=()
        trip=
        for threads in 1 2; do
            out=$(cd "$root" && FLUMECAL_LAMMPS_DIR="$tmp" FLUMECAL_LAMMPS_TEND="$tend" \
                FLUMECAL_THREADS=$threads cargo bench --bench lammps 2>/dev/null | tail -1)
            r+=("$(echo "$out" | sed -n 's/.*wall_s=\([0-9.]*\).*/\1/p')")
            trip=$(echo "$out" | sed -n 's/.*round_trip_ns=\([0-9,]*\).*/\1/p')
        done
        ratio=$(awk -v a="${r[0]}" -v b="${r[1]}" 'BEGIN { printf "%.2f", a / b }')
        echo "pair $k: 1 thread ${r[0]} s, 2 threads ${r[1]} s: ${ratio}x (core-to-core round trip before,after the 2-thread run: ${trip:-?} ns)"
        ratios+=("$ratio")
    done
    printf '%s\n' "${ratios[@]}" | sort -n | awk '{ v[NR] = $1 } END {
        m = (NR % 2) ? v[(NR + 1) / 2] : (v[NR / 2] + v[NR / 2 + 1]) / 2
        printf "2 threads over 1, %d pairs: median %.2fx, best %.2fx, worst %.2fx\n", NR, m, v[NR], v[1]
    }'
fi

if [ "${INTERLEAVED:-yes}" != no ]; then
    echo "== flumecal (benches/lammps.rs, 1 and 2 threads in turns of 1000 steps, one process)"
    if (cd "$root" && FLUMECAL_LAMMPS_DIR="$tmp" FLUMECAL_LAMMPS_TEND="$tend" FLUMECAL_INTERLEAVE=2 \
        cargo bench --bench lammps >"$tmp/interleaved.out" 2>&1); then
        grep '^interleaved\|round trip' "$tmp/interleaved.out"
    else
        echo "the interleaved run failed:"; tail -20 "$tmp/interleaved.out"; exit 1
    fi
fi

# two CPUs this script may use (the first two of its allowed list)
cpus=()
if command -v taskset >/dev/null; then
    allowed=$(awk '/^Cpus_allowed_list/ {print $2}' /proc/self/status)
    for range in ${allowed//,/ }; do
        for ((c = ${range%-*}; c <= ${range#*-}; c++)); do cpus+=("$c"); done
    done
fi
if [ "${CONCURRENT:-yes}" != no ] && [ "${#cpus[@]}" -ge 2 ]; then
    echo "== LAMMPS and flumecal (1 thread) at the same time, one per CPU (${cpus[0]}, ${cpus[1]})"
    lmp_pid=
    trap '[ -n "$lmp_pid" ] && kill "$lmp_pid" 2>/dev/null; rm -rf "$tmp"' EXIT
    for cores in "${cpus[0]} ${cpus[1]}" "${cpus[1]} ${cpus[0]}"; do
        read -r l_core o_core <<<"$cores"
        (cd "$tmp" && OMP_NUM_THREADS=1 taskset -c "$l_core" "$venv/bin/lmp" -in in.avalanche \
            -var model legacy -var tend "$tend" -var dump no -log concurrent.log \
            >concurrent.out 2>&1) &
        lmp_pid=$!
        rates=()
        while kill -0 "$lmp_pid" 2>/dev/null; do
            if ! (cd "$root" && FLUMECAL_LAMMPS_DIR="$tmp" FLUMECAL_LAMMPS_TEND="$tend" \
                FLUMECAL_THREADS=1 taskset -c "$o_core" cargo bench --bench lammps \
                >"$tmp/ours.out" 2>&1); then
                echo "our bench failed:"; tail -20 "$tmp/ours.out"; exit 1
            fi
            r=$(sed -n 's/.*particle_steps_per_s=\([0-9.eE+-]*\).*/\1/p' "$tmp/ours.out")
            if [ -n "$r" ] && kill -0 "$lmp_pid" 2>/dev/null; then rates+=("$r"); fi
        done
        wait "$lmp_pid" || { tail -20 "$tmp/concurrent.out"; exit 1; }
        lmp_pid=
        c_loop=$(grep -m1 '^Loop time of' "$tmp/concurrent.out")
        if [ "${#rates[@]}" -eq 0 ]; then
            echo "LAMMPS on CPU $l_core ended before a run of ours did: no ratio"
            continue
        fi
        echo "$c_loop" | awk -v rates="${rates[*]}" -v lc="$l_core" -v oc="$o_core" '{
            lammps = $12 * $9 / $4
            n = split(rates, r, " "); sum = 0
            for (k = 1; k <= n; k++) sum += r[k]
            ours = sum / n
            printf "LAMMPS on CPU %d: %.3e particle-steps/s (%.2f s loop); flumecal on CPU %d: %.3e (mean of %d runs): ratio %.2f\n", lc, lammps, $4, oc, ours, n, ours / lammps
        }'
    done
fi
