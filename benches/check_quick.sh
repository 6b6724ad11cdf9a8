#!/usr/bin/env bash
# Runs the README's main job (the quick preset) into runs/quick-check and compares its report
# with the committed reference, calib/quick/report.json: the same evaluations (friction and
# objective, bit for bit), the same best, noise floor and posterior. A difference is printed
# and the script exits 1. About 2 minutes on 2 cores.
#
# usage: benches/check_quick.sh
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --quiet
rm -rf runs/quick-check
target/release/flumecal calibrate --config calib/quick.toml --out runs/quick-check --quiet >/dev/null
python3 - calib/quick/report.json runs/quick-check/report.json <<'PY'
import json, sys
ref, new = (json.load(open(p)) for p in sys.argv[1:3])
def rows(r):
    return [(e["stage"], e["seed"], e["friction"], e["objective"], e["stopped_early"]) for e in r["evaluations"]]
problems = []
if ref["version"] != new["version"]:
    problems.append(f"version {ref['version']} -> {new['version']} (regenerate the reference if the engine changed on purpose)")
# the best evaluated run is `best_evaluation` since 0.6.0's headline (`best` before)
for r in (ref, new):
    r.setdefault("best_evaluation", r.get("best"))
for key in ["best_evaluation", "headline", "noise_floor", "posterior"]:
    if ref.get(key) != new.get(key):
        problems.append(f"{key} differs:\n  reference {ref.get(key)}\n  this run  {new.get(key)}")
a, b = rows(ref), rows(new)
if a != b:
    first = next((i for i, (x, y) in enumerate(zip(a, b)) if x != y), min(len(a), len(b)))
    problems.append(f"evaluations differ from number {first + 1} on ({len(a)} in the reference, {len(b)} now)")
if problems:
    print("the main job's report differs from calib/quick/report.json:")
    print("\n".join(problems))
    sys.exit(1)
print(f"the main job matches calib/quick/report.json: {len(b)} evaluations, best {new['best_evaluation']['friction']}, "
      f"wall {new['wall_seconds']:.1f} s (reference {ref['wall_seconds']:.1f} s)")
PY
