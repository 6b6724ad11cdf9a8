use flumecal::calibrate::strategy::Trial;
use flumecal::calibrate::{gp, posterior, strategy, Report};
fn main() {
    let path = std::env::args().nth(1).unwrap();
    let r: Report = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let p = r.posterior.as_ref().unwrap();
    let bounds = r.config.bounds.as_array();
    let trials: Vec<Trial> = r
        .evaluations
        .iter()
        .filter(|e| !e.stopped_early)
        .map(|e| Trial {
            friction: e.friction.0,
            objective: 1.0
                + p.noise
                    .iter()
                    .enumerate()
                    .map(|(i, m)| m.misfit(e.per_observable[0][i]))
                    .sum::<f64>(),
            stopped_early: false,
            failed: e.failed,
        })
        .collect();
    let (xs, ys) = strategy::bayes::surrogate_data(&trials, bounds);
    let g = gp::Gp::fit(xs, &ys);
    let nodes = posterior::gauss_hermite(12);
    let free = posterior::free_axes(bounds);
    for (name, scale) in [("integrated", 1.0), ("mean only", 0.0)] {
        let lw = |f: [f64; 3]| {
            let (m, s) = g.predict(&posterior::to_unit(f, bounds, &free));
            posterior::log_expected_likelihood(m, scale * s, &nodes)
        };
        let s = posterior::sample(bounds, 16384, &lw);
        let q = posterior::summarise(&s, bounds, 0.9);
        println!(
            "{name}: widths {:?} intervals {:?} ess {:.0}",
            q.relative_widths, q.intervals, q.effective_samples
        );
    }
    println!("lengths {:?} noise {}", g.hyper().lengths, g.noise_std());
}
