//! Repeated experiments: the lab runs each experiment several times (the paper's profiles
//! are the mean of three). The calibration compares the simulation with the repeats' mean,
//! and the scatter between the repeats is the lab's own estimate of its noise: measurement
//! plus the packing variation of one experiment to the next.
//!
//! The scatter is pooled over the points of an observable rather than kept per point: with
//! three repeats a per-point variance has 2 degrees of freedom (a 10 % chance of coming out
//! below a tenth of the true one), and a likelihood weighted by such variances trusts a few
//! points far too much. Pooled over n points it has n (R - 1) degrees of freedom, and it
//! matches the likelihood's one sigma per observable.

use super::curve::{read_area_curve, AreaCurve};
use super::front::{read_front, FrontPoint};
use super::profiles::{read_measured_profiles, MeasuredPoint};
use super::trajectories::{read_tracers, Tracer};
use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The lab's scatter between repeated experiments of one observable.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LabScatter {
    /// Number of repeats (at least 2).
    pub repeats: usize,
    /// Standard deviation of one repeat about the repeats' mean, pooled over the points
    /// (the observable's unit): sqrt(sum_i sum_r (v_ri - mean_i)^2 / (n (R - 1))).
    pub sigma: f64,
}

impl LabScatter {
    /// Standard deviation of the repeats' mean (sigma / sqrt(R)).
    pub fn sigma_of_mean(&self) -> f64 {
        self.sigma / (self.repeats as f64).sqrt()
    }
}

/// One repeat's measured points, each with the coordinates that must match across repeats
/// (time, station, ...) and its values.
#[derive(Debug, Clone)]
pub struct RepeatPoints {
    /// The file.
    pub file: PathBuf,
    /// Per point: its line in the file, where it is (time, place), what was measured.
    pub points: Vec<(usize, Vec<f64>, Vec<f64>)>,
}

/// Equality of coordinates read from different files (relative 1e-9).
fn same(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * (1.0 + a.abs().max(b.abs()))
}

/// The mean of the repeats' values point by point, and their pooled scatter (`None` for a
/// single repeat). `what` names the coordinates for messages (e.g. "t, x, y"). Repeats must
/// list the same points in the same order: a mismatch is an error naming both files and
/// the line.
pub fn mean_and_scatter(
    repeats: &[RepeatPoints],
    what: &str,
) -> Result<(Vec<Vec<f64>>, Option<LabScatter>)> {
    let Some(first) = repeats.first() else {
        return Ok((Vec::new(), None));
    };
    for other in &repeats[1..] {
        check_same_points(first, other, what)?;
    }
    let r = repeats.len() as f64;
    let mut means = Vec::with_capacity(first.points.len());
    let (mut squares, mut values) = (0.0, 0usize);
    for (i, (_, _, v0)) in first.points.iter().enumerate() {
        let mean: Vec<f64> = (0..v0.len())
            .map(|c| repeats.iter().map(|p| p.points[i].2[c]).sum::<f64>() / r)
            .collect();
        for p in repeats {
            squares += p.points[i]
                .2
                .iter()
                .zip(&mean)
                .map(|(v, m)| (v - m).powi(2))
                .sum::<f64>();
        }
        values += v0.len();
        means.push(mean);
    }
    let scatter = (repeats.len() >= 2 && values > 0).then(|| LabScatter {
        repeats: repeats.len(),
        sigma: (squares / (values as f64 * (r - 1.0))).sqrt(),
    });
    Ok((means, scatter))
}

/// Checks that `other` lists the points of `first`, in order.
fn check_same_points(first: &RepeatPoints, other: &RepeatPoints, what: &str) -> Result<()> {
    let name = |p: &Path| p.display().to_string();
    if first.points.len() != other.points.len() {
        return Err(Error::input(
            &other.file,
            0,
            what,
            format!(
                "this repeat has {} points where the repeat {} has {}: repeated experiments must be measured at the same {what}",
                other.points.len(),
                name(&first.file),
                first.points.len()
            ),
        ));
    }
    for ((_, a, va), (line, b, vb)) in first.points.iter().zip(&other.points) {
        if a.len() != b.len() || a.iter().zip(b).any(|(x, y)| !same(*x, *y)) || va.len() != vb.len()
        {
            return Err(Error::input(
                &other.file,
                *line,
                what,
                format!(
                    "({}) here is not where the repeat {} measured its point of the same rank ({}): repeated experiments must be measured at the same {what}, in the same order",
                    join(b),
                    name(&first.file),
                    join(a)
                ),
            ));
        }
    }
    Ok(())
}

/// Reads every repeat of a measurement with `read`, lists each repeat's points with
/// `points`, and returns the first repeat's records with the mean values written back by
/// `set`, and the scatter.
fn combine<T>(
    files: &[PathBuf],
    what: &str,
    mut read: impl FnMut(&Path) -> Result<Vec<T>>,
    points: impl Fn(&[T]) -> Vec<(usize, Vec<f64>, Vec<f64>)>,
    set: impl Fn(&mut [T], &[Vec<f64>]),
) -> Result<(Vec<T>, Option<LabScatter>)> {
    let mut records = Vec::new();
    let mut repeats = Vec::new();
    for f in files {
        let r = read(f)?;
        repeats.push(RepeatPoints {
            file: f.clone(),
            points: points(&r),
        });
        records.push(r);
    }
    let (means, scatter) = mean_and_scatter(&repeats, what)?;
    let mut first = records.swap_remove(0);
    if files.len() > 1 {
        set(&mut first, &means);
    }
    Ok((first, scatter))
}

/// The mean A(t)/A0 curve of repeated experiments (`files`, one per repeat, at the same
/// times) and their scatter; a mean of several has no `sigma` column (the scatter says it).
pub fn mean_curve(files: &[PathBuf]) -> Result<(AreaCurve, Option<LabScatter>)> {
    let (mut curves, scatter) = combine(
        files,
        "t",
        |f| Ok(vec![read_area_curve(f)?]),
        |c| {
            c[0].times
                .iter()
                .zip(&c[0].ratios)
                .map(|(&t, &a)| (0, vec![t], vec![a]))
                .collect()
        },
        |c, means| {
            c[0].ratios = means.iter().map(|m| m[0]).collect();
            c[0].sigmas = None;
        },
    )?;
    Ok((curves.swap_remove(0), scatter))
}

/// The mean PTV profiles of repeated experiments. Their stations (t, x) must be the same,
/// in the same order; the depth bins y of a station may differ (a deeper flow in one repeat
/// fills more bins), and only the bins that every repeat measured enter the mean, so that
/// each mean value averages all repeats.
pub fn mean_profiles(files: &[PathBuf]) -> Result<(Vec<MeasuredPoint>, Option<LabScatter>)> {
    let mut repeats = Vec::with_capacity(files.len());
    for f in files {
        repeats.push(read_measured_profiles(f)?);
    }
    if files.len() > 1 {
        check_same_stations(files, &repeats)?;
        let common = |p: &MeasuredPoint| {
            repeats[1..].iter().all(|r| {
                r.iter()
                    .any(|q| same(q.t, p.t) && same(q.x, p.x) && same(q.y, p.y))
            })
        };
        let keep: Vec<MeasuredPoint> = repeats[0].iter().filter(|p| common(p)).cloned().collect();
        for r in &mut repeats {
            r.retain(|p| {
                keep.iter()
                    .any(|q| same(q.t, p.t) && same(q.x, p.x) && same(q.y, p.y))
            });
        }
    }
    let mut records = repeats.into_iter();
    let mut next = || Ok(records.next().unwrap_or_default());
    combine(
        files,
        "t, x, y",
        |_| next(),
        |p| {
            p.iter()
                .map(|p| (p.line, vec![p.t, p.x, p.y], vec![p.u]))
                .collect()
        },
        |p, means| {
            for (p, m) in p.iter_mut().zip(means) {
                p.u = m[0];
                p.sigma = None;
            }
        },
    )
}

/// The stations (t, x) of a profiles file, in the order they first appear.
fn stations(points: &[MeasuredPoint]) -> Vec<(usize, Vec<f64>, Vec<f64>)> {
    let mut out: Vec<(usize, Vec<f64>, Vec<f64>)> = Vec::new();
    for p in points {
        if !out
            .iter()
            .any(|(_, s, _)| same(s[0], p.t) && same(s[1], p.x))
        {
            out.push((p.line, vec![p.t, p.x], Vec::new()));
        }
    }
    out
}

/// Checks that every repeat of a profiles measurement has the first one's stations.
fn check_same_stations(files: &[PathBuf], repeats: &[Vec<MeasuredPoint>]) -> Result<()> {
    let of = |k: usize| RepeatPoints {
        file: files[k].clone(),
        points: stations(&repeats[k]),
    };
    let first = of(0);
    for k in 1..files.len() {
        check_same_points(&first, &of(k), "stations (t, x)")?;
    }
    Ok(())
}

/// The mean tracer paths of repeated experiments (same ids and times; the start positions
/// and every path point averaged).
pub fn mean_tracers(files: &[PathBuf]) -> Result<(Vec<Tracer>, Option<LabScatter>)> {
    combine(
        files,
        "id, t",
        read_tracers,
        |tracers| {
            let mut out = Vec::new();
            for tr in tracers {
                out.push((0, vec![tr.id as f64, 0.0], tr.start.to_vec()));
                for (k, (t, q)) in tr.path.iter().enumerate() {
                    let line = tr.lines.get(k).copied().unwrap_or(0);
                    out.push((line, vec![tr.id as f64, *t], q.to_vec()));
                }
            }
            out
        },
        |tracers, means| {
            let mut m = means.iter();
            for tr in tracers {
                if let Some(v) = m.next() {
                    tr.start = [v[0], v[1]];
                }
                for q in &mut tr.path {
                    if let Some(v) = m.next() {
                        q.1 = [v[0], v[1]];
                    }
                }
                tr.sigma = None;
            }
        },
    )
}

/// The mean front of repeated experiments (same times).
pub fn mean_front(files: &[PathBuf]) -> Result<(Vec<FrontPoint>, Option<LabScatter>)> {
    combine(
        files,
        "t",
        read_front,
        |f| {
            f.iter()
                .map(|p| (p.line, vec![p.t], vec![p.x_front]))
                .collect()
        },
        |f, means| {
            for (p, m) in f.iter_mut().zip(means) {
                p.x_front = m[0];
                p.sigma = None;
            }
        },
    )
}

fn join(v: &[f64]) -> String {
    v.iter()
        .map(|x| x.to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn repeat(name: &str, values: &[f64]) -> RepeatPoints {
        RepeatPoints {
            file: PathBuf::from(name),
            points: values
                .iter()
                .enumerate()
                .map(|(i, &v)| (i + 2, vec![0.01 * i as f64], vec![v]))
                .collect(),
        }
    }

    #[test]
    fn the_mean_and_the_pooled_scatter_of_three_repeats() {
        // points 1, 2 with repeats (1, 2, 3) and (4, 4, 4): squares 2 + 0 over n (R-1) = 4
        let r = [
            repeat("a", &[1.0, 4.0]),
            repeat("b", &[2.0, 4.0]),
            repeat("c", &[3.0, 4.0]),
        ];
        let (mean, s) = mean_and_scatter(&r, "t").unwrap();
        assert_eq!(mean, vec![vec![2.0], vec![4.0]]);
        let s = s.unwrap();
        assert_eq!(s.repeats, 3);
        assert!((s.sigma - 0.5f64.sqrt()).abs() < 1e-15);
        assert!((s.sigma_of_mean() - (0.5f64 / 3.0).sqrt()).abs() < 1e-15);
        // one repeat: its values, no scatter
        let (mean, s) = mean_and_scatter(&r[..1], "t").unwrap();
        assert_eq!((mean, s), (vec![vec![1.0], vec![4.0]], None));
    }

    #[test]
    fn the_pooled_scatter_estimates_the_noise_of_one_repeat() {
        // 3 repeats of 400 points with Gaussian noise of sd 0.02: the pooled sd within 5 %
        let mut rng = crate::rng::SplitMix64::new(11);
        let r: Vec<RepeatPoints> = (0..3)
            .map(|k| {
                let v: Vec<f64> = (0..400).map(|i| i as f64 + 0.02 * rng.normal()).collect();
                repeat(&format!("r{k}"), &v)
            })
            .collect();
        let s = mean_and_scatter(&r, "t").unwrap().1.unwrap();
        assert!((s.sigma / 0.02 - 1.0).abs() < 0.05, "{}", s.sigma);
    }

    #[test]
    fn repeats_at_other_points_name_both_files() {
        let a = repeat("a.csv", &[1.0, 2.0, 3.0]);
        let short = repeat("b.csv", &[1.0, 2.0]);
        let e = mean_and_scatter(&[a.clone(), short], "t")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("b.csv") && e.contains("a.csv") && e.contains("2 points"),
            "{e}"
        );
        let mut moved = repeat("c.csv", &[1.0, 2.0, 3.0]);
        moved.points[1].1 = vec![0.5];
        let e = mean_and_scatter(&[a, moved], "t").unwrap_err().to_string();
        assert!(e.contains("c.csv:3") && e.contains("a.csv"), "{e}");
    }

    #[test]
    fn profiles_keep_the_depth_bins_every_repeat_measured() {
        let dir = std::env::temp_dir().join(format!("flumecal-repeats-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let a = dir.join("p1.csv");
        let b = dir.join("p2.csv");
        std::fs::write(&a, "t,x,y,u\n0.1,0.08,0.01,1.0\n0.1,0.08,0.02,2.0\n").unwrap();
        // a deeper flow: one more bin, which the mean leaves out
        std::fs::write(
            &b,
            "t,x,y,u\n0.1,0.08,0.01,1.2\n0.1,0.08,0.02,2.2\n0.1,0.08,0.03,9.0\n",
        )
        .unwrap();
        let (mean, s) = mean_profiles(&[a.clone(), b.clone()]).unwrap();
        let u: Vec<f64> = mean.iter().map(|p| p.u).collect();
        assert_eq!(mean.len(), 2);
        assert!(
            (u[0] - 1.1).abs() < 1e-12 && (u[1] - 2.1).abs() < 1e-12,
            "{u:?}"
        );
        // squares 4 x 0.1^2 over 2 points x (2 - 1)
        assert!((s.unwrap().sigma - 0.02f64.sqrt()).abs() < 1e-12);
        // another station is an error naming both files
        std::fs::write(&b, "t,x,y,u\n0.1,0.16,0.01,1.2\n").unwrap();
        let e = mean_profiles(&[a.clone(), b.clone()])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(&b.display().to_string()) && e.contains(&a.display().to_string()),
            "{e}"
        );
    }
}
