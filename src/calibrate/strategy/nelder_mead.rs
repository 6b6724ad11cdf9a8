//! Nelder-Mead refinement (argmin's solver), bounds enforced by a logistic transformation:
//! stage 2 of grid-nm, started from the best distinct grid points.

use super::{Evaluator, Strategy};
use crate::calibrate::Stage;
use crate::error::{Error, Result};
use argmin::core::{CostFunction, Error as ArgminError, Executor, State};
use argmin::solver::neldermead::NelderMead;
use std::cell::RefCell;

/// Maps an unconstrained value onto [lo, hi] with a logistic function (bounds by
/// transformation: Nelder-Mead itself has none).
pub fn to_bounded(u: f64, [lo, hi]: [f64; 2]) -> f64 {
    lo + (hi - lo) / (1.0 + (-u).exp())
}

/// Inverse of [`to_bounded`], with the fraction kept within [0.05, 0.95] so that points on
/// a bound map to finite values.
pub fn to_unbounded(x: f64, [lo, hi]: [f64; 2]) -> f64 {
    if hi <= lo {
        return 0.0;
    }
    let f = ((x - lo) / (hi - lo)).clamp(0.05, 0.95);
    (f / (1.0 - f)).ln()
}

/// Maps an unconstrained point to bounded friction coefficients.
pub fn point(u: &[f64], bounds: [[f64; 2]; 3]) -> [f64; 3] {
    [0, 1, 2].map(|k| to_bounded(u[k], bounds[k]))
}

/// Step of the initial simplex in unconstrained coordinates (about a fifth of the range at
/// the middle).
pub const SIMPLEX_STEP: f64 = 0.8;

struct Problem<'a> {
    cost: &'a dyn Fn([f64; 3]) -> Option<f64>,
    bounds: [[f64; 2]; 3],
    /// The costs of the initial simplex's vertices, evaluated before argmin starts and
    /// handed to it (once each, in order) when its set-up asks for them.
    first: std::cell::RefCell<std::collections::VecDeque<([f64; 3], f64)>>,
}

impl CostFunction for Problem<'_> {
    type Param = Vec<f64>;
    type Output = f64;

    fn cost(&self, u: &Vec<f64>) -> std::result::Result<f64, ArgminError> {
        let f = point(u, self.bounds);
        let mut first = self.first.borrow_mut();
        if let Some(&(known, cost)) = first.front() {
            if known.map(f64::to_bits) == f.map(f64::to_bits) {
                first.pop_front();
                return Ok(cost);
            }
        }
        // `None` ends the search (evaluation budget spent or interrupted); argmin stops on the
        // error. Failed runs come back as a finite penalty, never NaN or infinity, which
        // argmin's Nelder-Mead cannot handle.
        (self.cost)(f).ok_or_else(|| ArgminError::msg("search stopped"))
    }
}

/// Bounded Nelder-Mead from `start`; `cost` returns `None` to stop. Returns the number of
/// iterations run. The caller records every evaluation itself (so the result of the run
/// is read from its records, also when the run is cut short).
pub fn nelder_mead(
    start: [f64; 3],
    bounds: [[f64; 2]; 3],
    iterations: u64,
    tolerance: f64,
    cost: &dyn Fn([f64; 3]) -> Option<f64>,
) -> u64 {
    let u0: Vec<f64> = (0..3).map(|k| to_unbounded(start[k], bounds[k])).collect();
    let mut simplex = vec![u0.clone()];
    for k in 0..3 {
        let mut v = u0.clone();
        v[k] += if u0[k] > 0.0 {
            -SIMPLEX_STEP
        } else {
            SIMPLEX_STEP
        };
        simplex.push(v);
    }
    // The vertices are evaluated here rather than in argmin's set-up, which panics when a
    // cost fails (as when the search is stopped, by an interrupt or the budget).
    let mut first = std::collections::VecDeque::new();
    for v in &simplex {
        let f = point(v, bounds);
        match cost(f) {
            Some(c) => first.push_back((f, c)),
            None => return 0,
        }
    }
    let Ok(solver) = NelderMead::new(simplex).with_sd_tolerance(tolerance) else {
        return 0;
    };
    let problem = Problem {
        cost,
        bounds,
        first: std::cell::RefCell::new(first),
    };
    match Executor::new(problem, solver)
        .configure(|s| s.max_iters(iterations))
        .run()
    {
        Ok(r) => r.state().get_iter(),
        Err(_) => 0,
    }
}

/// Stage 2 of grid-nm: Nelder-Mead from each of the `starts` best complete trials.
#[derive(Debug, Clone)]
pub struct NelderMeadRefinement {
    /// How many of the best trials start a run.
    pub starts: usize,
    /// Iteration cap per start.
    pub iterations: u64,
    /// Stop when the standard deviation of the simplex's costs falls below this.
    pub tolerance: f64,
}

impl Strategy for NelderMeadRefinement {
    fn run(&mut self, ev: &mut dyn Evaluator) -> Result<()> {
        let mut starts: Vec<(usize, super::Trial)> = ev
            .trials()
            .into_iter()
            .enumerate()
            .filter(|(_, t)| t.complete())
            .collect();
        starts.sort_by(|a, b| a.1.objective.total_cmp(&b.1.objective).then(a.0.cmp(&b.0)));
        let bounds = ev.bounds();
        for (_, start) in starts.into_iter().take(self.starts) {
            if ev.budget_left() < 4 {
                break; // the initial simplex needs 4 evaluations
            }
            let cell = RefCell::new((&mut *ev, None::<Error>));
            let cost = |f: [f64; 3]| -> Option<f64> {
                let mut guard = cell.borrow_mut();
                let (ev, err) = &mut *guard;
                if ev.budget_left() == 0 || err.is_some() {
                    return None;
                }
                // repeated points are answered by the store without simulating
                match ev.evaluate(&[f], Stage::NelderMead, f64::INFINITY) {
                    Ok(t) => t.first().map(|t| t.objective),
                    Err(e) => {
                        *err = Some(e);
                        None
                    }
                }
            };
            nelder_mead(
                start.friction,
                bounds,
                self.iterations,
                self.tolerance,
                &cost,
            );
            if let (_, Some(e)) = cell.into_inner() {
                return Err(e);
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transformation_round_trips_inside_and_stays_in_bounds() {
        let b = [0.1, 0.5];
        for x in [0.15, 0.3, 0.45] {
            assert!((to_bounded(to_unbounded(x, b), b) - x).abs() < 1e-12);
        }
        for u in [-50.0, -1.0, 0.0, 3.0, 50.0] {
            let x = to_bounded(u, b);
            assert!((0.1..=0.5).contains(&x));
        }
    }

    #[test]
    fn nelder_mead_finds_the_minimum_of_a_bowl_inside_bounds() {
        let target = [0.31, 0.22, 0.12];
        let calls = std::cell::Cell::new(0);
        let cost = |f: [f64; 3]| {
            calls.set(calls.get() + 1);
            Some((0..3).map(|k| (f[k] - target[k]).powi(2)).sum::<f64>())
        };
        let bounds = [[0.1, 0.5], [0.1, 0.5], [0.0, 0.3]];
        nelder_mead([0.2, 0.4, 0.2], bounds, 200, 1e-14, &cost);
        assert!(calls.get() > 10);
        // the bowl's minimum is found to 1e-3 in each coefficient
        let mut best = (f64::INFINITY, [0.0; 3]);
        let record = |f: [f64; 3]| {
            let c = cost(f).unwrap();
            if c < best.0 {
                best = (c, f);
            }
            Some(c)
        };
        let record = std::cell::RefCell::new(record);
        nelder_mead([0.2, 0.4, 0.2], bounds, 200, 1e-14, &|f| {
            (record.borrow_mut())(f)
        });
        for k in 0..3 {
            assert!((best.1[k] - target[k]).abs() < 1e-3, "{:?}", best.1);
        }
    }

    #[test]
    fn stopping_cost_ends_the_search_without_panic() {
        let n = std::cell::Cell::new(0);
        let cost = |_f: [f64; 3]| {
            n.set(n.get() + 1);
            // distinct costs, so the simplex never looks converged
            (n.get() < 6).then_some(1.0 / n.get() as f64)
        };
        nelder_mead([0.2, 0.2, 0.2], [[0.1, 0.5]; 3], 100, 1e-9, &cost);
        assert_eq!(n.get(), 6);
    }

    #[test]
    fn stopping_within_the_first_simplex_ends_the_search_without_panic() {
        // the initial simplex has four vertices; the third evaluation stops the search
        let n = std::cell::Cell::new(0);
        let cost = |_f: [f64; 3]| {
            n.set(n.get() + 1);
            (n.get() < 3).then_some(1.0 / n.get() as f64)
        };
        let iterations = nelder_mead([0.2, 0.2, 0.2], [[0.1, 0.5]; 3], 100, 1e-9, &cost);
        assert_eq!((n.get(), iterations), (3, 0));
    }

    #[test]
    fn the_first_simplex_is_evaluated_once_each_vertex() {
        // every point the search asks for is new: the vertices are not evaluated twice
        let seen = std::cell::RefCell::new(Vec::new());
        let cost = |f: [f64; 3]| {
            let bits = f.map(f64::to_bits);
            assert!(!seen.borrow().contains(&bits), "{f:?} evaluated twice");
            seen.borrow_mut().push(bits);
            Some((0..3).map(|k| (f[k] - 0.3).powi(2)).sum::<f64>())
        };
        nelder_mead([0.2, 0.4, 0.2], [[0.1, 0.5]; 3], 3, 1e-14, &cost);
        assert!(
            seen.borrow().len() >= 5,
            "{} evaluations",
            seen.borrow().len()
        );
    }
}
