//! The lab's observables beyond A(t) as a calibration run measures them: PTV depth
//! profiles, tracer paths and the front, computed in memory at the measured times and
//! places (no frames written) and compared with the measurements.
//!
//! Each observable is a flat list of measured values, each available from a time on: a
//! profile point u at t + Delta_T/2 (the second frame of its PTV pair), a tracer point's x
//! and y at its time, a front position at its time. A [`Recorder`] fills the simulated value
//! of each as the run passes that time, so the sum of squared residuals only grows with
//! simulated time (early stopping stays exact).

use super::frames::Frame;
use super::front::{front_position, FrontPoint};
use super::profiles::{profiles_from_frames, MeasuredPoint};
use super::trajectories::{match_tracers, Tracer};
use super::velocity::WallFilter;
use crate::error::Result;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::PathBuf;

/// An observable the objective compares with the lab.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Observable {
    /// A(t)/A0 of the reservoir (-).
    Area,
    /// PTV downstream velocity u at (t, x, y) (m/s).
    Profiles,
    /// Tracer positions x and y at the measured times (m).
    Tracers,
    /// Front position x_front(t) (m).
    Front,
}

impl Observable {
    /// The observables beyond A(t), in the order the objective sums them.
    pub const EXTRA: [Observable; 3] =
        [Observable::Profiles, Observable::Tracers, Observable::Front];

    /// Its name in configs and reports.
    pub fn name(self) -> &'static str {
        match self {
            Observable::Area => "area",
            Observable::Profiles => "profiles",
            Observable::Tracers => "tracers",
            Observable::Front => "front",
        }
    }

    /// The unit of its values.
    pub fn unit(self) -> &'static str {
        match self {
            Observable::Area => "-",
            Observable::Profiles => "m/s",
            Observable::Tracers | Observable::Front => "m",
        }
    }
}

/// The measurements of one angle beyond A(t), and how a run measures them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Observations {
    /// Measured profile points (file order).
    pub profiles: Vec<MeasuredPoint>,
    /// Measured tracers (by id): their start positions pick the simulated spheres.
    pub tracers: Vec<Tracer>,
    /// Measured front positions (time order).
    pub front: Vec<FrontPoint>,
    /// The files they came from (profiles, tracers, front), for messages.
    pub files: [Option<PathBuf>; 3],
    /// PTV interval Delta_T between the two frames of a pair (s).
    pub ptv_interval: f64,
    /// Nominal sphere diameter D (m): profile boxes of side 2D shifted by D.
    pub diameter: f64,
    /// Which spheres the camera sees (profiles and tracers).
    pub wall: WallFilter,
    /// x of the gate (m): the front starts there.
    pub gate_x: f64,
}

impl Default for Observations {
    fn default() -> Self {
        Observations {
            profiles: Vec::new(),
            tracers: Vec::new(),
            front: Vec::new(),
            files: [None, None, None],
            ptv_interval: crate::simulate::DEFAULT_PTV_INTERVAL,
            diameter: 0.016,
            wall: WallFilter::default(),
            gate_x: 0.0,
        }
    }
}

/// Simulated values at the measured points of each observable, in the order of
/// [`Observations::measured`]; `None` where the run has not got there (stopped early).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Simulated {
    /// u at each measured profile point (m/s).
    pub profiles: Vec<Option<f64>>,
    /// x, y of each measured tracer point in turn (m).
    pub tracers: Vec<Option<f64>>,
    /// x_front at each measured time (m).
    pub front: Vec<Option<f64>>,
}

impl Simulated {
    /// The values of `kind` (empty for [`Observable::Area`], kept elsewhere).
    pub fn of(&self, kind: Observable) -> &[Option<f64>] {
        match kind {
            Observable::Area => &[],
            Observable::Profiles => &self.profiles,
            Observable::Tracers => &self.tracers,
            Observable::Front => &self.front,
        }
    }

    /// True when nothing is held.
    pub fn is_empty(&self) -> bool {
        self.profiles.is_empty() && self.tracers.is_empty() && self.front.is_empty()
    }

    fn of_mut(&mut self, kind: Observable) -> &mut Vec<Option<f64>> {
        match kind {
            Observable::Area | Observable::Profiles => &mut self.profiles,
            Observable::Tracers => &mut self.tracers,
            Observable::Front => &mut self.front,
        }
    }
}

/// Equality of times read from different files and event times (relative 1e-9).
fn same(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * (1.0 + a.abs().max(b.abs()))
}

impl Observations {
    /// True when there is nothing beyond A(t).
    pub fn is_empty(&self) -> bool {
        self.profiles.is_empty() && self.tracers.is_empty() && self.front.is_empty()
    }

    /// The observables present, in [`Observable::EXTRA`] order.
    pub fn kinds(&self) -> Vec<Observable> {
        Observable::EXTRA
            .into_iter()
            .filter(|&k| !self.measured(k).is_empty())
            .collect()
    }

    /// The measured values of `kind`, each with the time (s) from which a run knows its
    /// simulated counterpart.
    pub fn measured(&self, kind: Observable) -> Vec<(f64, f64)> {
        match kind {
            Observable::Area => Vec::new(),
            Observable::Profiles => self
                .profiles
                .iter()
                .map(|p| (p.t + 0.5 * self.ptv_interval, p.u))
                .collect(),
            Observable::Tracers => self
                .tracers
                .iter()
                .flat_map(|tr| tr.path.iter().flat_map(|&(t, p)| [(t, p[0]), (t, p[1])]))
                .collect(),
            Observable::Front => self.front.iter().map(|f| (f.t, f.x_front)).collect(),
        }
    }

    /// The file's measurement standard deviation of `kind` (RMS of its `sigma` column), when
    /// every measured point has one.
    pub fn file_sigma(&self, kind: Observable) -> Option<f64> {
        let s: Vec<Option<f64>> = match kind {
            Observable::Area => return None,
            Observable::Profiles => self.profiles.iter().map(|p| p.sigma).collect(),
            Observable::Tracers => self.tracers.iter().map(|t| t.sigma).collect(),
            Observable::Front => self.front.iter().map(|f| f.sigma).collect(),
        };
        let s: Option<Vec<f64>> = s.into_iter().collect();
        let s = s.filter(|s| !s.is_empty())?;
        Some((s.iter().map(|v| v * v).sum::<f64>() / s.len() as f64).sqrt())
    }

    /// These observations without their measured values: what a run computes depends on
    /// this alone (the identity of a stored run).
    pub fn plan(&self) -> Observations {
        let mut p = self.clone();
        for m in &mut p.profiles {
            m.u = 0.0;
            m.sigma = None;
        }
        for t in &mut p.tracers {
            for q in &mut t.path {
                q.1 = [0.0, 0.0];
            }
            t.sigma = None;
        }
        for f in &mut p.front {
            f.x_front = 0.0;
            f.sigma = None;
        }
        p.files = [None, None, None];
        p
    }

    /// Distinct profile times, in order of first appearance.
    fn profile_times(&self) -> Vec<f64> {
        let mut out: Vec<f64> = Vec::new();
        for p in &self.profiles {
            if !out.iter().any(|&t| same(t, p.t)) {
                out.push(p.t);
            }
        }
        out
    }

    /// The times (s, sorted) at which a run must look: PTV pairs, tracer start and path
    /// times, front times.
    pub fn events(&self) -> Vec<f64> {
        let h = 0.5 * self.ptv_interval;
        let mut t: Vec<f64> = self
            .profile_times()
            .into_iter()
            .flat_map(|p| [p - h, p + h])
            .collect();
        if !self.tracers.is_empty() {
            t.push(0.0);
            t.extend(
                self.tracers
                    .iter()
                    .flat_map(|tr| tr.path.iter().map(|p| p.0)),
            );
        }
        t.extend(self.front.iter().map(|f| f.t));
        t.sort_by(f64::total_cmp);
        t.dedup_by(|a, b| same(*a, *b));
        t
    }

    /// The last event time (s), 0 without events.
    pub fn end_time(&self) -> f64 {
        self.events().last().copied().unwrap_or(0.0)
    }

    /// `start` plus, observable by observable in [`Observable::EXTRA`] order, `weights[k]`
    /// times its squared residuals known so far in `simulated` (observables of weight 0 left
    /// out): the running sum of a calibration run after its A(t) part, one computation for a
    /// run in progress and a stored one.
    pub fn add_weighted_sse(&self, start: f64, simulated: &Simulated, weights: [f64; 3]) -> f64 {
        let mut sse = start;
        for (k, w) in Observable::EXTRA.into_iter().zip(weights) {
            if w != 0.0 {
                sse += w * self.sse(k, simulated.of(k));
            }
        }
        sse
    }

    /// Sum of squared residuals of `kind` over the simulated values known so far.
    pub fn sse(&self, kind: Observable, simulated: &[Option<f64>]) -> f64 {
        self.measured(kind)
            .iter()
            .zip(simulated)
            .filter_map(|((_, m), s)| s.map(|s| (s - m) * (s - m)))
            .sum()
    }

    /// Simulated minus measured of `kind` where known, in the order in which neighbours are
    /// correlated (what the likelihood's autocorrelation reads): file order for profiles
    /// and the front; for each tracer its x path, then its y path.
    pub fn residuals(&self, kind: Observable, simulated: &[Option<f64>]) -> Vec<f64> {
        let measured = self.measured(kind);
        let mut order: Vec<usize> = (0..measured.len()).collect();
        if kind == Observable::Tracers {
            order.clear();
            let mut offset = 0;
            for tr in &self.tracers {
                let n = tr.path.len();
                order.extend((0..n).map(|i| offset + 2 * i));
                order.extend((0..n).map(|i| offset + 2 * i + 1));
                offset += 2 * n;
            }
        }
        order
            .into_iter()
            .filter_map(|i| Some(simulated.get(i).copied()?? - measured[i].1))
            .collect()
    }
}

/// The simulated downstream velocity at height `y` (m) from a station's profile
/// `(y, u)` sorted by y: interpolated inside; the lowest box's value below it; the top box's
/// up to half a box side (D) above it; 0 higher up or with no material at all (no material
/// seen there, no flow).
pub fn profile_value(profile: &[(f64, f64)], y: f64, diameter: f64) -> f64 {
    let (Some(first), Some(last)) = (profile.first(), profile.last()) else {
        return 0.0;
    };
    if y <= first.0 {
        return first.1;
    }
    if y >= last.0 {
        return if y <= last.0 + diameter { last.1 } else { 0.0 };
    }
    super::curve::interpolate(profile, y, super::curve::Outside::Nothing).unwrap_or(0.0)
}

/// Measures [`Observations`] along one run: told of each event frame in time order.
#[derive(Debug)]
pub struct Recorder<'a> {
    obs: &'a Observations,
    events: Vec<f64>,
    profile_times: Vec<f64>,
    /// The first frame of each PTV pair, until its second arrives.
    pending: Vec<(f64, Frame)>,
    /// Sphere matched to each tracer, and its last known position.
    tracer_spheres: Vec<(u32, [f64; 2])>,
    /// The simulated values so far.
    pub simulated: Simulated,
    seen: usize,
}

impl<'a> Recorder<'a> {
    /// A recorder of `obs`, nothing simulated yet.
    pub fn new(obs: &'a Observations) -> Self {
        let none = |k| vec![None; obs.measured(k).len()];
        Recorder {
            events: obs.events(),
            profile_times: obs.profile_times(),
            pending: Vec::new(),
            tracer_spheres: Vec::new(),
            simulated: Simulated {
                profiles: none(Observable::Profiles),
                tracers: none(Observable::Tracers),
                front: none(Observable::Front),
            },
            seen: 0,
            obs,
        }
    }

    /// The event times (s, sorted).
    pub fn events(&self) -> &[f64] {
        &self.events
    }

    /// True when `t` (s) is one of the event times.
    pub fn wants(&self, t: f64) -> bool {
        self.events.iter().any(|&e| same(e, t))
    }

    /// True when every event has been recorded.
    pub fn done(&self) -> bool {
        self.seen == self.events.len()
    }

    /// Records what `frame` (the state at event time `t`, s) tells.
    pub fn record(&mut self, t: f64, frame: &Frame) -> Result<()> {
        if !self.wants(t) {
            return Ok(());
        }
        self.seen += 1;
        let obs = self.obs;
        let h = 0.5 * obs.ptv_interval;
        for &pt in &self.profile_times {
            if same(t, pt - h) {
                self.pending.push((pt, frame.clone()));
            }
            if same(t, pt + h) {
                let Some(k) = self.pending.iter().position(|p| same(p.0, pt)) else {
                    continue;
                };
                let (_, before) = self.pending.swap_remove(k);
                let mut xs: Vec<f64> = Vec::new();
                for p in obs.profiles.iter().filter(|p| same(p.t, pt)) {
                    if !xs.iter().any(|&x| same(x, p.x)) {
                        xs.push(p.x);
                    }
                }
                let rows = profiles_from_frames(&before, frame, pt, &xs, obs.diameter, &obs.wall)?;
                for (i, p) in obs.profiles.iter().enumerate() {
                    if !same(p.t, pt) {
                        continue;
                    }
                    let mut station: Vec<(f64, f64)> = rows
                        .iter()
                        .filter(|r| same(r.x, p.x))
                        .map(|r| (r.y, r.u_x))
                        .collect();
                    station.sort_by(|a, b| a.0.total_cmp(&b.0));
                    self.simulated.profiles[i] = Some(profile_value(&station, p.y, obs.diameter));
                }
            }
        }
        if !obs.tracers.is_empty() {
            if same(t, 0.0) && self.tracer_spheres.is_empty() {
                let file = obs.files[1].clone().unwrap_or_else(|| "tracers".into());
                let ids = match_tracers(&file, frame, &obs.tracers, &obs.wall)?;
                self.tracer_spheres = ids
                    .into_iter()
                    .zip(obs.tracers.iter().map(|t| t.start))
                    .collect();
            }
            let index: HashMap<u32, usize> = frame
                .ids
                .iter()
                .enumerate()
                .map(|(i, &id)| (id, i))
                .collect();
            let mut slot = 0;
            for (j, tr) in obs.tracers.iter().enumerate() {
                for &(pt, _) in &tr.path {
                    if same(pt, t) {
                        if let Some((id, last)) = self.tracer_spheres.get_mut(j) {
                            // a sphere that left past the flume's end stays where last seen
                            if let Some(&i) = index.get(id) {
                                *last = [frame.centres[i][0], frame.centres[i][1]];
                            }
                            self.simulated.tracers[slot] = Some(last[0]);
                            self.simulated.tracers[slot + 1] = Some(last[1]);
                        }
                    }
                    slot += 2;
                }
            }
        }
        if obs.front.iter().any(|f| same(f.t, t)) {
            let radii: Vec<f64> = frame.diameters.iter().map(|d| 0.5 * d).collect();
            let x = front_position(&frame.centres, &radii, obs.gate_x);
            for (i, f) in obs.front.iter().enumerate() {
                if same(f.t, t) {
                    self.simulated.of_mut(Observable::Front)[i] = Some(x);
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const D: f64 = 0.016;

    /// Wall spheres (z = D/2) in 6 layers sheared like u_x = 10 y (m/s), aligned at t = 0.1 s;
    /// a row far from the wall (z = 0.05) moving at 1 m/s downstream.
    fn sheared(t: f64) -> Frame {
        let mut f = Frame {
            time: t,
            ..Frame::default()
        };
        let mut id = 0;
        for j in 0..6 {
            for i in 0..12 {
                let y = (j as f64 + 0.5) * D;
                let x = (i as f64 + 0.5) * D;
                f.ids.push(id);
                f.centres.push([x + 10.0 * y * (t - 0.1), y, 0.5 * D]);
                f.diameters.push(D);
                id += 1;
                f.ids.push(id);
                f.centres.push([x + 1.0 * t, y, 0.05]);
                f.diameters.push(D);
                id += 1;
            }
        }
        f
    }

    fn observations() -> Observations {
        let point = |y: f64, u: f64| MeasuredPoint {
            t: 0.1,
            x: 0.08,
            y,
            u,
            sigma: Some(0.02),
            line: 0,
        };
        Observations {
            // u = 10 y at 2D and 3D, measured 0.05 m/s too fast; one point far above the flow
            profiles: vec![
                point(2.0 * D, 0.37),
                point(3.0 * D, 0.53),
                point(20.0 * D, 0.5),
            ],
            tracers: vec![Tracer {
                id: 7,
                // nearest wall sphere: layer 0, column 3 (x = 3.5 D - 0.008 m at t = 0)
                start: [3.5 * D - 0.008 + 0.001, 0.5 * D],
                path: vec![(0.1, [3.5 * D, 0.5 * D + 0.002])],
                sigma: None,
                lines: vec![],
            }],
            front: vec![FrontPoint {
                t: 0.1,
                x_front: 0.3,
                sigma: None,
                line: 0,
            }],
            gate_x: 0.1,
            ..Observations::default()
        }
    }

    #[test]
    fn recorder_measures_profiles_tracers_and_front_in_memory() {
        let obs = observations();
        assert_eq!(obs.events(), vec![0.0, 0.099, 0.1, 0.101]);
        let mut rec = Recorder::new(&obs);
        let mut sse = Vec::new();
        for &t in obs.events().iter() {
            assert!(rec.wants(t) && !rec.done());
            rec.record(t, &sheared(t)).unwrap();
            sse.push(obs.add_weighted_sse(0.0, &rec.simulated, [1.0; 3]));
        }
        assert!(rec.done());
        // the running sum only grows with time (early stopping stays exact)
        assert!(sse.windows(2).all(|w| w[1] >= w[0]), "{sse:?}");
        let u = &rec.simulated.profiles;
        // the linear shear exactly (boxes at D, 2D, ... hold symmetric layers), 1e-9
        assert!((u[0].unwrap() - 0.32).abs() < 1e-9, "{u:?}");
        assert!((u[1].unwrap() - 0.48).abs() < 1e-9, "{u:?}");
        // no material at 20 D: no flow
        assert_eq!(u[2], Some(0.0));
        // tracer residuals come x path then y path: here (x, y) of the one point
        let tr = obs.residuals(Observable::Tracers, &[Some(1.0), Some(2.0)]);
        assert_eq!(tr, vec![1.0 - 3.5 * D, 2.0 - 0.5 * D - 0.002]);
        let r = obs.residuals(Observable::Profiles, u);
        assert!((r[0] + 0.05).abs() < 1e-9 && (r[1] + 0.05).abs() < 1e-9);
        // the tracer's sphere: layer 0, column 3, which moves 10 * D/2 * 0.1 m by t = 0.1 s
        let p = &rec.simulated.tracers;
        assert_eq!(p.len(), 2);
        assert!((p[0].unwrap() - 3.5 * D).abs() < 1e-12, "{p:?}");
        assert!((p[1].unwrap() - 0.5 * D).abs() < 1e-12, "{p:?}");
        // the front at 0.1 s: 108 spheres past the gate at 0.1 m (36 of the sheared layer, all
        // 72 of the moving one, whose leading column stands at 11.5 D + 0.1 m in every row), so
        // one stray left out of the edges x + D/2 still leaves that column: 0.1 m + 12 D
        let front = rec.simulated.front[0].unwrap();
        assert!((front - (0.1 + 12.0 * D)).abs() < 1e-12, "{front}");
        // the plan keeps what the run measures and drops the measured values
        let plan = obs.plan();
        assert_eq!(plan.events(), obs.events());
        assert_eq!(plan.tracers[0].start, obs.tracers[0].start);
        assert_eq!(plan.profiles[0].u, 0.0);
        assert_eq!(obs.file_sigma(Observable::Profiles), Some(0.02));
        assert_eq!(obs.file_sigma(Observable::Front), None);
    }

    #[test]
    fn profile_value_clamps_below_and_is_zero_above_the_flow() {
        let p = [(0.016, 1.0), (0.032, 2.0)];
        assert_eq!(profile_value(&p, 0.005, D), 1.0);
        assert_eq!(profile_value(&p, 0.024, D), 1.5);
        assert_eq!(profile_value(&p, 0.040, D), 2.0);
        assert_eq!(profile_value(&p, 0.049, D), 0.0);
        assert_eq!(profile_value(&[], 0.02, D), 0.0);
    }
}
