//! Search strategies: what to evaluate next.
//!
//! A [`Strategy`] asks an [`Evaluator`] for batches of friction sets and reads back their
//! objectives; the evaluator (the calibration, or a plain function in tests) runs them, stores
//! them and keeps the budget. Three strategies sit behind the trait, each in its own file:
//! - [`grid::GridScreening`]: a grid over the bounds in fixed batches with exact early
//!   stopping;
//! - [`nelder_mead::NelderMeadRefinement`]: argmin's Nelder-Mead from the best grid points;
//! - [`bayes::BayesianSearch`]: a Gaussian-process surrogate, a Latin hypercube start and
//!   batches of expected improvement.
//!
//! `grid-nm` (the paper's method) is the first two in turn ([`GridThenNelderMead`]).

pub mod bayes;
pub mod grid;
pub mod nelder_mead;

use super::Stage;
use crate::error::Result;
use serde::{Deserialize, Serialize};

/// The search strategy of a calibration (`[search] strategy`, `calibrate --strategy`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum StrategyKind {
    /// Grid screening, then Nelder-Mead (the paper's method).
    #[default]
    GridNm,
    /// Bayesian optimisation on a Gaussian-process surrogate, with a posterior.
    Bayes,
}

impl StrategyKind {
    /// The name as configs write it.
    pub fn name(self) -> &'static str {
        match self {
            StrategyKind::GridNm => "grid-nm",
            StrategyKind::Bayes => "bayes",
        }
    }
}

/// One evaluated friction set on the common packing, as a strategy sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trial {
    /// (f_ss, f_sb, f_sw).
    pub friction: [f64; 3],
    /// Objective (a lower bound when stopped early; the penalty when failed).
    pub objective: f64,
    /// The run was stopped early: its objective is a lower bound.
    pub stopped_early: bool,
    /// The run blew up.
    pub failed: bool,
}

impl Trial {
    /// A finished, successful trial (its objective is exact).
    pub fn complete(&self) -> bool {
        !self.stopped_early && !self.failed
    }
}

/// What a strategy needs from the calibration.
pub trait Evaluator {
    /// Search bounds [low, high] of (f_ss, f_sb, f_sw); low = high holds one fixed.
    fn bounds(&self) -> [[f64; 2]; 3];
    /// Evaluations the strategy may still ask for.
    fn budget_left(&self) -> usize;
    /// Evaluations per batch: the configured batch size, or the runner's parallel slots.
    fn batch_size(&self) -> usize;
    /// Evaluates friction sets on the common packing (at most `budget_left`); a run whose
    /// partial objective exceeds `stop_above` may stop early.
    fn evaluate(
        &mut self,
        points: &[[f64; 3]],
        stage: Stage,
        stop_above: f64,
    ) -> Result<Vec<Trial>>;
    /// Every trial so far on the common packing, in order of evaluation.
    fn trials(&self) -> Vec<Trial>;

    /// The best complete trial (ties: the earliest).
    fn best(&self) -> Option<Trial> {
        self.trials()
            .into_iter()
            .filter(Trial::complete)
            .min_by(|a, b| a.objective.total_cmp(&b.objective))
    }
}

/// A way of choosing what to evaluate.
pub trait Strategy {
    /// Runs until the strategy is done or the budget is spent.
    fn run(&mut self, evaluator: &mut dyn Evaluator) -> Result<()>;
}

/// The paper's method: grid screening, then Nelder-Mead from the best grid points.
#[derive(Debug, Clone)]
pub struct GridThenNelderMead {
    /// Stage 1.
    pub grid: grid::GridScreening,
    /// Stage 2.
    pub refinement: nelder_mead::NelderMeadRefinement,
}

impl Strategy for GridThenNelderMead {
    fn run(&mut self, evaluator: &mut dyn Evaluator) -> Result<()> {
        self.grid.run(evaluator)?;
        self.refinement.run(evaluator)
    }
}

/// An evaluator over a plain function (no DEM): for testing strategies on known problems
/// and comparing them.
pub struct FunctionEvaluator<'a> {
    /// Search bounds.
    pub bounds: [[f64; 2]; 3],
    /// Evaluation budget.
    pub max_evaluations: usize,
    /// Batch size.
    pub batch: usize,
    /// The objective.
    pub function: &'a dyn Fn([f64; 3]) -> f64,
    /// Trials so far, with the stage that asked for each.
    pub record: Vec<(Stage, Trial)>,
}

impl<'a> FunctionEvaluator<'a> {
    /// An evaluator of `function` over `bounds` with a budget and batch size.
    pub fn new(
        function: &'a dyn Fn([f64; 3]) -> f64,
        bounds: [[f64; 2]; 3],
        max_evaluations: usize,
        batch: usize,
    ) -> Self {
        FunctionEvaluator {
            bounds,
            max_evaluations,
            batch,
            function,
            record: Vec::new(),
        }
    }
}

impl Evaluator for FunctionEvaluator<'_> {
    fn bounds(&self) -> [[f64; 2]; 3] {
        self.bounds
    }
    fn budget_left(&self) -> usize {
        self.max_evaluations.saturating_sub(self.record.len())
    }
    fn batch_size(&self) -> usize {
        self.batch
    }
    fn evaluate(
        &mut self,
        points: &[[f64; 3]],
        stage: Stage,
        _stop_above: f64,
    ) -> Result<Vec<Trial>> {
        let n = points.len().min(self.budget_left());
        let out: Vec<Trial> = points[..n]
            .iter()
            .map(|&friction| Trial {
                friction,
                objective: (self.function)(friction),
                stopped_early: false,
                failed: false,
            })
            .collect();
        self.record.extend(out.iter().map(|t| (stage, *t)));
        Ok(out)
    }
    fn trials(&self) -> Vec<Trial> {
        self.record.iter().map(|r| r.1).collect()
    }
}
