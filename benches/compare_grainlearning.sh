#!/usr/bin/env bash
# Side-by-side calibration benchmark: GrainLearning 2.0.5 (iterative Bayesian filter with
# Gaussian-mixture resampling, PyPI package `grainlearning`) against flumecal's own strategies
# (`calibrate` with strategy "bayes" and "grid-nm", 40 evaluations each) on one twin problem
# from the reduced scene (calib/reduced/scene.toml, 250 spheres, 0.4 s runs):
#   - packings a19_s{101,1,2} are filled (kept when present);
#   - the "measured" curve is a run at the truth friction (0.25, 0.2, 0.1) on packing 101,
#     every 2nd row of its A/A0 (41 points, t = 0..0.4 s every 0.01 s);
#   - bounds f_ss, f_sb in [0.08, 0.48], f_sw in [0.02, 0.3]; objective = mean square of the
#     simulated minus measured A/A0 at the measured times;
#   - GrainLearning (benches/grainlearning_driver.py) runs `flumecal simulate` on packing 1 for
#     each of its samples; flumecal calibrates on packings 1 and 2 (best objective on packing 1);
#   - a markdown table: runs, best objective, best friction, 90 % intervals, truth covered, wall s.
# Everything lives in target/grainlearning/ (git-ignored): the venv (made with pip on the first
# run, about a minute), the packings, the configs, the runs and the reports. The binary used is
# a copy of target/release/flumecal (built with cargo only when that is missing).
# Takes about 5-10 minutes on 2 idle cores (each simulate run is about 1.5 s on one thread);
# more on a busy machine. Rerunning reuses the venv and the packings and redoes the rest.
#
# usage: benches/compare_grainlearning.sh
# env: WORKERS (simulations at a time, both sides; default 2), GL_NUM_SAMPLES (15),
#      GL_NUM_ITER (5), GL_SIGMA_TOL (1e-4), GL_BUDGET_S (600, the cap on GrainLearning's wall
#      time), PYTHON (interpreter for the venv, default python3)
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
W=target/grainlearning
scene=calib/reduced/scene.toml
workers=${WORKERS:-2}
truth=0.25,0.2,0.1
mkdir -p "$W/packings"

if [ ! -x target/release/flumecal ]; then
    echo "== target/release/flumecal is missing: cargo build --release"
    cargo build --release
fi
cp target/release/flumecal "$W/flumecal"
B=$W/flumecal
echo "== using $B ($("$B" --version))"

echo "== packings (reduced scene, 19 degrees; kept when present)"
for s in 101 1 2; do
    p=$W/packings/a19_s$s.csv
    if [ -f "$p" ]; then
        echo "   $p present"
    else
        "$B" fill --scene "$scene" --angle 19 --seed "$s" --out "$p" --quiet
    fi
done

echo "== measured curve: truth friction $truth on packing 101"
rm -rf "$W/truth"
"$B" simulate --scene "$scene" --angle 19 --packing "$W/packings/a19_s101.csv" --friction "$truth" \
    --until 0.4 --no-early-stop --no-frames --quiet --out "$W/truth"
awk -F, 'NR==1{print "t,area_ratio"; next} (NR-2)%2==0{print $1","$2}' "$W/truth/area.csv" > "$W/area_19.csv"
n=$(($(wc -l < "$W/area_19.csv") - 1))
echo "   $W/area_19.csv: $n points"
[ "$n" -eq 41 ] || { echo "expected 41 points in $W/area_19.csv, got $n" >&2; exit 1; }

echo "== reference: truth friction on the calibration packings 1 and 2"
for s in 1 2; do
    rm -rf "$W/ref_s$s"
    "$B" simulate --scene "$scene" --angle 19 --packing "$W/packings/a19_s$s.csv" --friction "$truth" \
        --until 0.4 --no-early-stop --no-frames --quiet --out "$W/ref_s$s"
done

py=$W/venv/bin/python
if [ -x "$py" ] && "$py" -c "import importlib.metadata as m, sys; sys.exit(m.version('grainlearning') != '2.0.5')" 2>/dev/null; then
    echo "== venv $W/venv has grainlearning 2.0.5"
else
    echo "== making the venv $W/venv and installing grainlearning==2.0.5 (about a minute)"
    rm -rf "$W/venv"
    "${PYTHON:-python3}" -m venv "$W/venv"
    "$W/venv/bin/pip" install --quiet grainlearning==2.0.5
fi

echo "== GrainLearning: iterative Bayesian filter on packing 1"
"$py" benches/grainlearning_driver.py --flumecal "$B" --scene "$scene" --angle 19 \
    --packing "$W/packings/a19_s1.csv" --data "$W/area_19.csv" --until 0.4 \
    --runs-dir "$W/gl_runs" --summary "$W/grainlearning.json" --truth "$truth" \
    --bounds "0.08,0.48;0.08,0.48;0.02,0.3" \
    --num-samples "${GL_NUM_SAMPLES:-15}" --num-iter "${GL_NUM_ITER:-5}" \
    --sigma-tol "${GL_SIGMA_TOL:-1e-4}" --alt-sigma-tol 0.01 \
    --workers "$workers" --budget-s "${GL_BUDGET_S:-600}" 2>&1 | grep -v '^$'

# flumecal's configs: single19.toml's scene and bounds, the twin curve, packings 1 and 2.
write_config() { # name strategy-lines
    cat > "$W/$1.toml" <<EOF
# Written by benches/compare_grainlearning.sh: reduced scene, the 19-degree twin curve.
packing_seeds = [1, 2]
packing_dir = "packings"

[bounds]
f_ss = [0.08, 0.48]
f_sb = [0.08, 0.48]
f_sw = [0.02, 0.3]

[search]
$2

[[targets]]
angle = 19.0
data = "area_19.csv"

[scene]

downstream_length = 0.3

[scene.reservoir]
length = 0.2
height = 0.25
width = 0.08

[scene.spheres]
diameter = 0.016
count = 250
EOF
}
write_config bayes 'strategy = "bayes"
max_evaluations = 40'
write_config grid-nm 'strategy = "grid-nm"
grid_levels = [3, 3, 3]
batch_size = 2
nelder_mead_starts = 1
nelder_mead_iterations = 20
max_evaluations = 40'

for c in bayes grid-nm; do
    echo "== flumecal calibrate, strategy $c (40 evaluations, packings 1 and 2)"
    rm -rf "$W/out_$c"
    "$B" calibrate --config "$W/$c.toml" --out "$W/out_$c" --workers "$workers" --quiet > "$W/out_$c.log" 2>&1 \
        || { cat "$W/out_$c.log" >&2; exit 1; }
    echo "   $W/out_$c/report.json"
done

echo
echo "== results (measured curve: truth $truth on packing 101; mean square of A/A0 on packing 1)"
echo
python3 - "$W" "$truth" <<'EOF'
import csv, json, sys

W, truth = sys.argv[1], [float(x) for x in sys.argv[2].split(",")]

def curve(path):
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return [(float(r["t"]), float(r["area_ratio"])) for r in rows]

def mse(sim, obs):
    """Mean square at the measured times: the simulated row within 1e-6 of each, else linear
    interpolation."""
    total = 0.0
    for t, y in obs:
        j = min(range(len(sim)), key=lambda i: abs(sim[i][0] - t))
        if abs(sim[j][0] - t) <= 1e-6:
            v = sim[j][1]
        else:
            k = max(i for i in range(len(sim)) if sim[i][0] <= t) if sim[0][0] <= t else 0
            k = min(k, len(sim) - 2)
            (t0, a0), (t1, a1) = sim[k], sim[k + 1]
            v = a0 + (a1 - a0) * (min(max(t, t0), t1) - t0) / (t1 - t0)
        total += (v - y) ** 2
    return total / len(obs)

def fmt3(v):
    return "(" + ", ".join(f"{x:.3f}" for x in v) + ")"

def ivs(iv):
    return " / ".join(f"[{lo:.3f}, {hi:.3f}]" for lo, hi in iv) if iv else "n/a"

def covered(iv):
    if not iv:
        return "n/a"
    return " ".join("yes" if lo <= t <= hi else "no" for (lo, hi), t in zip(iv, truth))

rows = []
gl = json.load(open(f"{W}/grainlearning.json"))
st = gl["settings"]
rows.append((f"GrainLearning 2.0.5 IBF ({gl['iterations']} it. x {st['num_samples']}, sigma_tol {st['sigma_tol']:g})",
             f"{gl['runs']} ({gl['runs']:.1f})", gl["best"]["objective"], gl["best"]["friction"],
             gl["intervals"], f"{gl['wall_seconds']:.0f}"))
alt = gl.get("alt_sigma_tol", {})
if "runs" in alt:
    rows.append((f"GrainLearning, stopped at sigma_tol {alt['sigma_tol']:g} (after {alt['iterations']} it.)",
                 f"{alt['runs']} ({alt['runs']:.1f})", alt["best"]["objective"], alt["best"]["friction"],
                 alt["intervals"], "(same run)"))
for c in ["bayes", "grid-nm"]:
    r = json.load(open(f"{W}/out_{c}/report.json"))
    post = r.get("posterior") or {}
    rows.append((f"flumecal calibrate, {c}", f"{len(r['evaluations'])} ({r.get('run_equivalents', float('nan')):.1f})",
                 r["best"]["objective"], r["best"]["friction"], post.get("intervals"), f"{r['wall_seconds']:.0f}"))

print("| method | runs (run-equivalents) | best objective (mean square of A/A0) | best friction | 90 % intervals f_ss / f_sb / f_sw | truth covered | wall s |")
print("|---|---|---|---|---|---|---|")
for name, runs, obj, fr, iv, wall in rows:
    print(f"| {name} | {runs} | {obj:.3e} | {fmt3(fr)} | {ivs(iv)} | {covered(iv)} | {wall} |")

obs = curve(f"{W}/area_19.csv")
ref = [mse(curve(f"{W}/ref_s{s}/area.csv"), obs) for s in (1, 2)]
print()
print(f"truth {fmt3(truth)}: mean square {ref[0]:.3e} on packing 1, {ref[1]:.3e} on packing 2 "
      f"(the packing noise floor of this twin).")
print(f"GrainLearning: stopped by {gl['stopped_by']}; sigma per iteration "
      + ", ".join(f"{s:.3g}" for s in gl["sigma_per_iteration"])
      + "; effective sample size per iteration " + ", ".join(f"{e:.1f}" for e in gl["ess_per_iteration"])
      + f" of {st['num_samples']}; posterior mean {fmt3(gl['posterior_mean'])}, most probable {fmt3(gl['most_probable'])}.")
for c in ["bayes", "grid-nm"]:
    r = json.load(open(f"{W}/out_{c}/report.json"))
    log = r.get("search_log") or {}
    extra = f"; search stopped by {log['stopped_by']}" if log.get("stopped_by") else ""
    print(f"flumecal {c}: best mean over packings 1, 2 {r['best']['mean_over_seeds']:.3e}; "
          f"{r['stopped_early']} runs stopped early{extra}.")
EOF
