#!/usr/bin/env python3
"""GrainLearning 2.0.5 driver for the reduced-scene twin problem of benches/compare_grainlearning.sh.

GrainLearning's iterative Bayesian filter (BayesianCalibration + IterativeBayesianFilter: SMC
weights whose likelihood width sigma is tuned to a target effective sample size, then a
Bayesian Gaussian mixture trained on the weighted ensemble proposes the next iteration's
samples) calibrates (f_ss, f_sb, f_sw) against one measured A(t)/A0 curve. Every sample is one
`flumecal simulate` run in its own output folder. The first iteration is GrainLearning's
unscrambled Halton sequence over the bounds; it stops at its own criterion (sigma below
sigma_tol), after num_iter iterations, or when another iteration would not fit the time budget.

With scale_cov_with_max the likelihood's covariance is sigma * max(obs)^2 = sigma (A/A0 starts
at 1), so sigma is the per-point variance of A/A0 and the weights follow the mean square misfit.
The default sigma_tol is 1e-4 (a per-point spread of 0.01 in A/A0, about the packing-to-packing
scatter); the 0.01 of GrainLearning's examples is met by the first (Halton) iteration already,
and the summary also says what that tolerance would have returned (--alt-sigma-tol).

Writes a JSON summary (--summary) with: every run (iteration, friction, mean square of A/A0,
wall seconds), the best run, the final iteration's posterior weights and the weighted 5 %/95 %
quantiles of its samples (the same quantile rule as flumecal's posterior: the first sorted
sample whose cumulative weight reaches q), sigma per iteration and why it stopped.

Only numpy and grainlearning (and its dependencies) are needed; run it with the venv's python.
"""
import argparse
import concurrent.futures as cf
import csv
import json
import math
import os
import shutil
import subprocess
import sys
import time

import numpy as np
from grainlearning import SMC, BayesianCalibration, DynamicSystem

NAMES = ["f_ss", "f_sb", "f_sw"]


def read_curve(path):
    """t and area_ratio columns of a CSV with a header row."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    t = np.array([float(r["t"]) for r in rows])
    a = np.array([float(r["area_ratio"]) for r in rows])
    return t, a


def at_times(t_sim, a_sim, t_obs):
    """Simulated A/A0 at the measured times: the row at the same time (within 1e-6) where
    there is one, linear interpolation otherwise (held constant past the end)."""
    out = np.interp(t_obs, t_sim, a_sim)
    for i, t in enumerate(t_obs):
        j = int(np.argmin(np.abs(t_sim - t)))
        if abs(t_sim[j] - t) <= 1e-6:
            out[i] = a_sim[j]
    return out


def weighted_quantile(v, w, q):
    """First sorted value whose cumulative weight reaches q (flumecal's rule)."""
    idx = np.argsort(v, kind="stable")
    cum = 0.0
    for i in idx:
        cum += w[i]
        if cum >= q:
            return float(v[i])
    return float(v[idx[-1]])


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--flumecal", required=True, help="flumecal binary")
    p.add_argument("--scene", required=True)
    p.add_argument("--angle", type=float, default=19.0)
    p.add_argument("--packing", required=True)
    p.add_argument("--data", required=True, help="measured curve t,area_ratio")
    p.add_argument("--until", type=float, default=0.4)
    p.add_argument("--runs-dir", required=True, help="one output folder per simulate run goes here")
    p.add_argument("--summary", required=True, help="JSON summary to write")
    p.add_argument("--bounds", default="0.08,0.48;0.08,0.48;0.02,0.3", help="lo,hi;lo,hi;lo,hi")
    p.add_argument("--truth", default="0.25,0.2,0.1")
    p.add_argument("--num-samples", type=int, default=15)
    p.add_argument("--num-iter", type=int, default=5)
    p.add_argument("--sigma-tol", type=float, default=1e-4,
                   help="GrainLearning's stop on sigma (here the per-point variance of A/A0)")
    p.add_argument("--alt-sigma-tol", type=float, default=0.01,
                   help="also report where this tolerance would have stopped it (0: skip)")
    p.add_argument("--ess-target", type=float, default=0.3)
    p.add_argument("--max-components", type=int, default=2)
    p.add_argument("--random-state", type=int, default=0)
    p.add_argument("--workers", type=int, default=2, help="simulate runs at a time")
    p.add_argument("--budget-s", type=float, default=600.0,
                   help="no new iteration starts when it would end past this many seconds")
    a = p.parse_args()

    bounds = [[float(x) for x in b.split(",")] for b in a.bounds.split(";")]
    lo = [b[0] for b in bounds]
    hi = [b[1] for b in bounds]
    truth = [float(x) for x in a.truth.split(",")]
    t_obs, y_obs = read_curve(a.data)

    if os.path.exists(a.runs_dir):
        shutil.rmtree(a.runs_dir)
    os.makedirs(a.runs_dir)

    runs = []  # every simulate run, in order

    def simulate(it, j, params):
        out = os.path.join(a.runs_dir, f"iter{it}_s{j:02d}")
        cmd = [a.flumecal, "simulate", "--scene", a.scene, "--angle", f"{a.angle}",
               "--packing", a.packing, "--friction", ",".join(f"{x:.10g}" for x in params),
               "--until", f"{a.until}", "--no-early-stop", "--no-frames", "--quiet",
               "--threads", "1", "--out", out]
        t0 = time.monotonic()
        r = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.monotonic() - t0
        if r.returncode != 0:
            sys.stderr.write(f"  simulate failed ({' '.join(cmd)}):\n{r.stderr}\n")
            return None, wall
        t_sim, a_sim = read_curve(os.path.join(out, "area.csv"))
        return at_times(t_sim, a_sim, t_obs), wall

    def run_sim(calib):
        """GrainLearning's callback: run every sample of this iteration, hand back the curves."""
        system = calib.system
        it = calib.curr_iter
        params = np.array(system.param_data)
        with cf.ThreadPoolExecutor(max_workers=max(1, a.workers)) as pool:
            results = list(pool.map(lambda jp: simulate(it, jp[0], jp[1]), enumerate(params)))
        data = []
        for j, (curve, wall) in enumerate(results):
            failed = curve is None
            if failed:  # a curve far from the data: weight ~ 0, and counted
                curve = np.zeros_like(y_obs)
            mse = float(np.mean((curve - y_obs) ** 2))
            runs.append({"iteration": it, "sample": j, "friction": [float(x) for x in params[j]],
                         "objective": None if failed else mse, "failed": failed, "wall_seconds": wall})
            data.append(np.array(curve, ndmin=2))  # (num_obs = 1, num_steps)
        system.set_sim_data(data)  # (num_samples, 1, num_steps)
        best = min((r["objective"] for r in runs if r["iteration"] == it and not r["failed"]), default=float("nan"))
        print(f"  iteration {it}: {len(params)} runs, best mean square {best:.3e}", flush=True)

    calibration = BayesianCalibration.from_dict({
        "curr_iter": 0,
        "num_iter": a.num_iter,
        "callback": run_sim,
        "system": {
            "system_type": DynamicSystem,
            "param_min": lo,
            "param_max": hi,
            "param_names": NAMES,
            "num_samples": a.num_samples,
            "obs_data": y_obs,
            "obs_names": ["area_ratio"],
            "ctrl_data": t_obs,
            "ctrl_name": "t",
            "sim_name": "flumecal",
            "sigma_tol": a.sigma_tol,
        },
        "inference": {
            # scale_cov_with_max: covariance sigma * max(obs)^2 (= sigma, A/A0 starts at 1), so
            # the weights follow the absolute mean square of A/A0, the same misfit flumecal uses.
            "Bayes_filter": {"ess_target": a.ess_target, "scale_cov_with_max": True},
            "sampling": {
                "max_num_components": a.max_components,
                "covariance_type": "full",
                "n_init": 1,
                "random_state": a.random_state,
            },
            "initial_sampling": "halton",
        },
        "save_fig": -1,
        "threads": 1,
    })

    # BayesianCalibration.run(), with a wall-clock cap between iterations.
    t_start = time.monotonic()
    stopped_by = f"num_iter ({a.num_iter})"
    iters = []  # per iteration: sigma, samples, weights, simulated curves
    iter_times = []
    for k in range(a.num_iter):
        t_iter = time.monotonic()
        print(f"GrainLearning iteration {calibration.curr_iter} ...", flush=True)
        done = calibration.run_one_iteration()
        iter_times.append(time.monotonic() - t_iter)
        # The iteration just solved: its samples (system.param_data) and their weights.
        iters.append({
            "sigma": float(np.asarray(calibration.system.sigma_max).ravel()[0]),
            "samples": np.array(calibration.system.param_data),
            "weights": np.array(calibration.inference.posterior),
            "sim_data": np.array(calibration.system.sim_data),
        })
        if done:
            stopped_by = f"sigma {iters[-1]['sigma']:.3g} < sigma_tol {a.sigma_tol:g}"
            break
        elapsed = time.monotonic() - t_start
        if k + 1 < a.num_iter and elapsed + max(iter_times) > a.budget_s:
            stopped_by = f"time budget ({a.budget_s:.0f} s; {elapsed:.0f} s used)"
            break
    wall = time.monotonic() - t_start

    def result(last, weights, stop):
        """Summary of a calibration that ran iterations 0..last and ends with these weights."""
        samples = iters[last]["samples"]
        weights = weights / weights.sum()
        intervals = [[weighted_quantile(samples[:, k], weights, 0.05),
                      weighted_quantile(samples[:, k], weights, 0.95)] for k in range(3)]
        ok = [r for r in runs if not r["failed"] and r["iteration"] <= last]
        n = sum(1 for r in runs if r["iteration"] <= last)
        best = min(ok, key=lambda r: r["objective"])
        return {
            "runs": n,
            "failed": n - len(ok),
            "iterations": last + 1,
            "stopped_by": stop,
            "sigma_per_iteration": [it["sigma"] for it in iters[:last + 1]],
            "ess_per_iteration": [float(1.0 / np.sum((it["weights"] / it["weights"].sum()) ** 2))
                                  for it in iters[:last + 1]],
            "best": {"objective": best["objective"], "friction": best["friction"],
                     "iteration": best["iteration"]},
            "most_probable": [float(x) for x in samples[int(np.argmax(weights))]],
            "posterior_mean": [float(x) for x in weights @ samples],
            "posterior_ess": float(1.0 / np.sum(weights ** 2)),
            "intervals": intervals,
            "truth": truth,
            "truth_covered": [bool(iv[0] <= t <= iv[1]) for iv, t in zip(intervals, truth)],
            "final_samples": samples.tolist(),
            "final_weights": weights.tolist(),
        }

    summary = result(len(iters) - 1, iters[-1]["weights"], stopped_by)
    summary["wall_seconds"] = wall
    summary["method"] = "GrainLearning 2.0.5 iterative Bayesian filter"
    summary["settings"] = {
        "num_samples": a.num_samples, "num_iter": a.num_iter, "sigma_tol": a.sigma_tol,
        "ess_target": a.ess_target, "scale_cov_with_max": True,
        "gmm": {"max_num_components": a.max_components, "covariance_type": "full",
                "n_init": 1, "random_state": a.random_state},
        "initial_sampling": "halton", "workers": a.workers, "budget_s": a.budget_s,
    }

    # What GrainLearning would have returned with another sigma_tol (its examples' 0.01): the
    # sigma trajectory does not depend on sigma_tol, so it stops at the first iteration whose
    # sigma is below it, and weighs that iteration's samples at sigma_tol itself (as
    # IterativeBayesianFilter.run_inference does when sigma falls below the tolerance).
    if a.alt_sigma_tol > 0:
        hit = [k for k, it in enumerate(iters) if it["sigma"] < a.alt_sigma_tol]
        if hit:
            k = hit[0]
            system = DynamicSystem(obs_data=y_obs, num_samples=len(iters[k]["samples"]),
                                   param_min=lo, param_max=hi, ctrl_data=t_obs,
                                   param_data=iters[k]["samples"], sim_data=iters[k]["sim_data"])
            smc = SMC(ess_target=a.ess_target, scale_cov_with_max=True)
            smc.data_assimilation_loop(max(a.alt_sigma_tol, iters[k]["sigma"]), system)
            alt = result(k, np.array(smc.get_posterior_at_time(-1)),
                         f"sigma {iters[k]['sigma']:.3g} < sigma_tol {a.alt_sigma_tol:g}")
        else:
            alt = {"note": f"sigma never fell below {a.alt_sigma_tol:g} in {len(iters)} iterations"}
        alt["sigma_tol"] = a.alt_sigma_tol
        summary["alt_sigma_tol"] = alt

    summary["all_runs"] = runs
    with open(a.summary, "w") as f:
        json.dump(summary, f, indent=1)
    b = summary["best"]
    print(f"GrainLearning: {summary['runs']} runs in {summary['iterations']} iterations, {wall:.0f} s, "
          f"stopped by {stopped_by}; best mean square {b['objective']:.3e} at "
          f"({', '.join(f'{x:.3f}' for x in b['friction'])})", flush=True)


if __name__ == "__main__":
    main()
