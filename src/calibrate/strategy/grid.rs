//! Grid screening: evenly spaced points over the bounds, in batches of fixed size, each batch
//! stopping its runs early against the best of the batches before it (exact: the running sum
//! of squares only grows, and thresholds come from finished batches only, so the record is
//! the same on any machine).

use super::{Evaluator, Strategy};
use crate::calibrate::Stage;
use crate::error::Result;

/// Grid points: `levels[k]` evenly spaced values over `bounds[k]` (the middle when 1).
pub fn grid(bounds: [[f64; 2]; 3], levels: [usize; 3]) -> Vec<[f64; 3]> {
    let axis = |k: usize| -> Vec<f64> {
        let [lo, hi] = bounds[k];
        match levels[k] {
            0 | 1 => vec![0.5 * (lo + hi)],
            n => (0..n)
                .map(|i| lo + (hi - lo) * i as f64 / (n - 1) as f64)
                .collect(),
        }
    };
    let (a, b, c) = (axis(0), axis(1), axis(2));
    let mut out = Vec::with_capacity(a.len() * b.len() * c.len());
    for &x in &a {
        for &y in &b {
            for &z in &c {
                out.push([x, y, z]);
            }
        }
    }
    out
}

/// Stage 1 of grid-nm.
#[derive(Debug, Clone)]
pub struct GridScreening {
    /// Levels per coefficient.
    pub levels: [usize; 3],
    /// Stop runs early once they cannot beat the best of the earlier batches.
    pub early_stopping: bool,
}

impl Strategy for GridScreening {
    fn run(&mut self, ev: &mut dyn Evaluator) -> Result<()> {
        let points = grid(ev.bounds(), self.levels);
        let batch = ev.batch_size().max(1);
        for chunk in points.chunks(batch) {
            let n = chunk.len().min(ev.budget_left());
            if n == 0 {
                break;
            }
            let threshold = match ev.best() {
                Some(b) if self.early_stopping => b.objective,
                _ => f64::INFINITY,
            };
            ev.evaluate(&chunk[..n], Stage::Grid, threshold)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::super::FunctionEvaluator;
    use super::*;

    #[test]
    fn grid_covers_bounds() {
        let g = grid([[0.1, 0.5], [0.2, 0.2], [0.0, 0.3]], [3, 1, 2]);
        assert_eq!(g.len(), 6);
        assert_eq!(g[0], [0.1, 0.2, 0.0]);
        assert_eq!(g[5], [0.5, 0.2, 0.3]);
    }

    #[test]
    fn screening_evaluates_the_grid_within_the_budget() {
        let f = |x: [f64; 3]| x[0] + x[1] + x[2];
        let mut ev = FunctionEvaluator::new(&f, [[0.0, 1.0]; 3], 5, 2);
        GridScreening {
            levels: [2, 2, 2],
            early_stopping: true,
        }
        .run(&mut ev)
        .unwrap();
        // 8 grid points, a budget of 5: the first 5 in grid order
        assert_eq!(ev.record.len(), 5);
        assert_eq!(ev.record[4].1.friction, [1.0, 0.0, 0.0]);
        assert!(ev.record.iter().all(|r| r.0 == Stage::Grid));
    }
}
