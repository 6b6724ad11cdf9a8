//! Velocity depth profiles from a run's frames, the measured-profiles file, and their
//! comparison (RMS difference of the downstream bulk velocity per profile).
//!
//! A profile at (t, x) uses PTV between the frames at t - Delta_T/2 and t + Delta_T/2
//! (central difference), the spheres adjacent to the sidewall, and averaging boxes of side
//! 2D shifted by D along y ([`depth_profile`]).

use super::curve::{interpolate, Outside};
use super::frames::{frame_at, ptv_frame_velocities, Frame};
use super::velocity::{depth_profile, WallFilter};
use crate::error::{Error, Result};
use crate::io;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Which profiles to compute and how.
#[derive(Debug, Clone, PartialEq)]
pub struct ProfileSettings {
    /// Stations along the base (m).
    pub xs: Vec<f64>,
    /// Times of the profiles (s).
    pub times: Vec<f64>,
    /// PTV time between the two frames (s).
    pub delta_t: f64,
    /// Nominal sphere diameter D (m): box side 2D, box shift D.
    pub diameter: f64,
    /// Which spheres count as seen through the sidewall.
    pub wall: WallFilter,
    /// Largest difference between a wanted time and a frame's time (s).
    pub frame_tolerance: f64,
}

impl Default for ProfileSettings {
    /// x = 0.08, 0.16, 0.24 m; t = 0.1, 0.2, 0.3 s; Delta_T = 2 ms; D = 0.016 m.
    fn default() -> Self {
        ProfileSettings {
            xs: vec![0.08, 0.16, 0.24],
            times: vec![0.1, 0.2, 0.3],
            delta_t: 0.002,
            diameter: 0.016,
            wall: WallFilter::default(),
            frame_tolerance: 1e-6,
        }
    }
}

impl ProfileSettings {
    /// These settings with every (t, x) of `measured` added to `times` and `xs`.
    pub fn including(mut self, measured: &[MeasuredPoint]) -> Self {
        for p in measured {
            if !self.times.iter().any(|&t| same(t, p.t)) {
                self.times.push(p.t);
            }
            if !self.xs.iter().any(|&x| same(x, p.x)) {
                self.xs.push(p.x);
            }
        }
        self
    }

    fn check(&self) -> Result<()> {
        if !(self.delta_t > 0.0 && self.delta_t.is_finite()) {
            return Err(Error::config(
                "delta_t",
                format!("{} s must be > 0", self.delta_t),
            ));
        }
        if !(self.diameter > 0.0 && self.diameter.is_finite()) {
            return Err(Error::config(
                "diameter",
                format!("{} m must be > 0", self.diameter),
            ));
        }
        if let Some(x) = self.xs.iter().find(|x| !x.is_finite()) {
            return Err(Error::config("x", format!("{x} is not a finite position")));
        }
        if let Some(t) = self.times.iter().find(|t| !t.is_finite()) {
            return Err(Error::config("t", format!("{t} is not a finite time")));
        }
        Ok(())
    }
}

/// One simulated profile point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProfileRow {
    /// Time (s).
    pub t: f64,
    /// Station along the base (m).
    pub x: f64,
    /// Height of the box centre (m).
    pub y: f64,
    /// Downstream bulk velocity (m/s).
    pub u_x: f64,
    /// Bulk velocity normal to the base (m/s).
    pub u_y: f64,
    /// Disc area in the box (m^2).
    pub area: f64,
}

/// Depth profiles at time `t` (s) for each of `xs` (m) from two frames around it.
pub fn profiles_from_frames(
    before: &Frame,
    after: &Frame,
    t: f64,
    xs: &[f64],
    diameter: f64,
    wall: &WallFilter,
) -> Result<Vec<ProfileRow>> {
    let radius: std::collections::HashMap<u32, f64> = before
        .ids
        .iter()
        .zip(&before.diameters)
        .map(|(&id, &d)| (id, 0.5 * d))
        .collect();
    let (mut c, mut r, mut v) = (Vec::new(), Vec::new(), Vec::new());
    for (id, mid, vel) in ptv_frame_velocities(before, after)? {
        if let (true, Some(&radius)) = (wall.is_adjacent(mid), radius.get(&id)) {
            c.push([mid[0], mid[1]]);
            r.push(radius);
            v.push([vel[0], vel[1]]);
        }
    }
    let mut rows = Vec::new();
    for &x in xs {
        rows.extend(
            depth_profile(&c, &r, &v, x, diameter)
                .into_iter()
                .map(|p| ProfileRow {
                    t,
                    x,
                    y: p.y,
                    u_x: p.u_x,
                    u_y: p.u_y,
                    area: p.area,
                }),
        );
    }
    Ok(rows)
}

/// All profiles of `settings` from the frames in `<run_dir>/frames/`.
pub fn simulated_profiles(run_dir: &Path, settings: &ProfileSettings) -> Result<Vec<ProfileRow>> {
    settings.check()?;
    let dir = run_dir.join("frames");
    let mut rows = Vec::new();
    for &t in &settings.times {
        let h = 0.5 * settings.delta_t;
        // the PTV pair of profile time t is the frames at t -/+ Delta_T/2: say so when one is
        // missing, in the user's own t
        let pair = |e: Error| {
            match e {
            Error::Input { file, line, field, message } => Error::Input {
                file,
                line,
                field,
                message: format!(
                    "the PTV pair of profile time t = {t} s needs frames at {} s and {} s: {message}",
                    ((t - h) * 1e6).round() / 1e6,
                    ((t + h) * 1e6).round() / 1e6
                ),
            },
            other => other,
        }
        };
        let before = frame_at(&dir, t - h, settings.frame_tolerance).map_err(pair)?;
        let after = frame_at(&dir, t + h, settings.frame_tolerance).map_err(pair)?;
        rows.extend(profiles_from_frames(
            &before,
            &after,
            t,
            &settings.xs,
            settings.diameter,
            &settings.wall,
        )?);
    }
    Ok(rows)
}

/// One point of a measured profile.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MeasuredPoint {
    /// Time (s).
    pub t: f64,
    /// Station along the base (m).
    pub x: f64,
    /// Height above the base (m).
    pub y: f64,
    /// Downstream bulk velocity (m/s).
    pub u: f64,
    /// Its measurement standard deviation (m/s), when the file gives one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma: Option<f64>,
    /// Line in its file (0 when not read from one).
    #[serde(skip)]
    pub line: usize,
}

/// The columns of a measured-profiles file.
pub const MEASURED_COLUMNS: [&str; 4] = ["t", "x", "y", "u"];

/// Parses a measured-profiles CSV (`t,x,y,u[,sigma]`; s, m, m, m/s, m/s); rows are kept in
/// file order.
pub fn parse_measured_profiles(file: &Path, text: &str) -> Result<Vec<MeasuredPoint>> {
    let table = io::parse_table(file, text, &MEASURED_COLUMNS, &["sigma"])?;
    let cs = table.column("sigma");
    let col: Vec<usize> = MEASURED_COLUMNS
        .iter()
        .map(|c| table.column(c).expect("required"))
        .collect();
    if table.rows.is_empty() {
        return Err(Error::input(
            file,
            0,
            "rows",
            "no data rows after the header `t,x,y,u`",
        ));
    }
    let mut out = Vec::with_capacity(table.rows.len());
    for (line, v) in &table.rows {
        let p = MeasuredPoint {
            t: v[col[0]],
            x: v[col[1]],
            y: v[col[2]],
            u: v[col[3]],
            sigma: cs.map(|c| v[c]),
            line: *line,
        };
        if p.t < 0.0 {
            return Err(table.error(*line, "t", format!("time {} s must be >= 0", p.t)));
        }
        super::front::check_sigma(&table, *line, p.sigma, "m/s")?;
        out.push(p);
    }
    Ok(out)
}

/// Reads a measured-profiles CSV (see [`parse_measured_profiles`]).
pub fn read_measured_profiles(path: &Path) -> Result<Vec<MeasuredPoint>> {
    parse_measured_profiles(path, &io::read_text(path)?)
}

/// How one measured profile compares with the simulation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProfileComparison {
    /// Time (s).
    pub t: f64,
    /// Station (m).
    pub x: f64,
    /// Measured points compared.
    pub n_points: usize,
    /// Measured points skipped: their y is outside the simulated profile's range.
    pub n_skipped: usize,
    /// RMS of simulated minus measured u (m/s); NaN when no point could be compared.
    pub rms: f64,
}

/// Equality of times and positions read from different files (relative 1e-9).
fn same(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * (1.0 + a.abs().max(b.abs()))
}

/// Compares each (t, x) profile of `measured` with the simulated u_x, linearly interpolated
/// at the measured heights; profiles in order of first appearance in `measured`.
pub fn compare_profiles(
    simulated: &[ProfileRow],
    measured: &[MeasuredPoint],
) -> Vec<ProfileComparison> {
    let mut keys: Vec<(f64, f64)> = Vec::new();
    for p in measured {
        if !keys.iter().any(|&(t, x)| same(t, p.t) && same(x, p.x)) {
            keys.push((p.t, p.x));
        }
    }
    keys.into_iter()
        .map(|(t, x)| {
            let mut sim: Vec<(f64, f64)> = simulated
                .iter()
                .filter(|r| same(r.t, t) && same(r.x, x))
                .map(|r| (r.y, r.u_x))
                .collect();
            sim.sort_by(|a, b| a.0.total_cmp(&b.0));
            let (mut n, mut skipped, mut sum) = (0, 0, 0.0);
            for p in measured.iter().filter(|p| same(p.t, t) && same(p.x, x)) {
                match interpolate(&sim, p.y, Outside::Nothing) {
                    Some(u) => {
                        n += 1;
                        sum += (u - p.u) * (u - p.u);
                    }
                    None => skipped += 1,
                }
            }
            ProfileComparison {
                t,
                x,
                n_points: n,
                n_skipped: skipped,
                rms: if n > 0 {
                    (sum / n as f64).sqrt()
                } else {
                    f64::NAN
                },
            }
        })
        .collect()
}

/// Writes `profiles.csv` (t,x,y,u_sim,v_sim,area) into `dir` and, with a comparison,
/// `comparison.csv` (t,x,n_points,n_skipped,rms_m_per_s); returns the paths written.
pub fn write_profiles_csv(
    dir: &Path,
    simulated: &[ProfileRow],
    comparison: Option<&[ProfileComparison]>,
) -> Result<Vec<PathBuf>> {
    let path = dir.join("profiles.csv");
    let rows = simulated
        .iter()
        .map(|r| vec![r.t, r.x, r.y, r.u_x, r.u_y, r.area]);
    io::write_atomic(
        &path,
        io::format_csv(&["t", "x", "y", "u_sim", "v_sim", "area"], rows).as_bytes(),
    )?;
    let mut written = vec![path];
    if let Some(cmp) = comparison {
        let path = dir.join("comparison.csv");
        let rows = cmp
            .iter()
            .map(|c| vec![c.t, c.x, c.n_points as f64, c.n_skipped as f64, c.rms]);
        io::write_atomic(
            &path,
            io::format_csv(&["t", "x", "n_points", "n_skipped", "rms_m_per_s"], rows).as_bytes(),
        )?;
        written.push(path);
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::measure::frames::write_frame;

    /// A wall layer sheared like u_x = 10 y (m/s), plus spheres far from the wall moving fast.
    /// Positions are aligned across layers at `t_mid`, so each box weighs its layers equally.
    fn sheared(t: f64, t_mid: f64) -> Frame {
        let d = 0.016;
        let mut f = Frame {
            time: t,
            ..Frame::default()
        };
        let mut id = 0;
        for j in 0..6 {
            for i in 0..25 {
                let y = (j as f64 + 0.5) * d;
                let x = (i as f64 + 0.5) * d + 10.0 * y * (t - t_mid);
                for z in [0.008, 0.05] {
                    let x = if z > 0.016 { x + 100.0 * t } else { x };
                    f.ids.push(id);
                    f.centres.push([x, y, z]);
                    f.diameters.push(d);
                    id += 1;
                }
            }
        }
        f
    }

    #[test]
    fn simulated_profiles_of_a_linear_shear() {
        let run = tempfile::tempdir().unwrap();
        let frames = run.path().join("frames");
        for (t, t_mid) in [(0.099, 0.1), (0.101, 0.1), (0.199, 0.2), (0.201, 0.2)] {
            write_frame(&frames, &sheared(t, t_mid)).unwrap();
        }
        let settings = ProfileSettings {
            times: vec![0.1, 0.2],
            ..ProfileSettings::default()
        };
        let rows = simulated_profiles(run.path(), &settings).unwrap();
        // 6 layers: boxes at y = D..6D, for 2 times and 3 stations.
        assert_eq!(rows.len(), 2 * 3 * 6);
        for r in &rows {
            // Interior boxes see symmetric rows: u_x = 10 y exactly (1e-9); the top box sees
            // only the layer below its centre.
            let want = if r.y < 5.5 * 0.016 {
                10.0 * r.y
            } else {
                10.0 * 5.5 * 0.016
            };
            assert!((r.u_x - want).abs() < 1e-9, "{r:?}");
            assert!(r.u_y.abs() < 1e-9 && r.area > 0.0);
        }
        // A time with no frames names the folder and nearby times.
        let e = simulated_profiles(run.path(), &ProfileSettings::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("frames") && e.contains("0.299"), "{e}");
    }

    #[test]
    fn comparison_interpolates_and_counts_skipped_points() {
        let sim: Vec<ProfileRow> = [0.016, 0.032, 0.048]
            .iter()
            .map(|&y| ProfileRow {
                t: 0.1,
                x: 0.08,
                y,
                u_x: 10.0 * y,
                u_y: 0.0,
                area: 1e-4,
            })
            .collect();
        // Out of order; one point above the simulated range; one profile not simulated.
        let text =
            "t,x,y,u\n0.1,0.08,0.04,0.5\n0.2,0.08,0.02,1\n0.1,0.08,0.02,0.1\n0.1,0.08,0.06,1\n";
        let measured = parse_measured_profiles(Path::new("m.csv"), text).unwrap();
        assert_eq!(measured[0].y, 0.04, "file order is kept");
        let cmp = compare_profiles(&sim, &measured);
        assert_eq!(cmp.len(), 2);
        // Differences 0.4 - 0.5 and 0.2 - 0.1: RMS 0.1.
        assert_eq!((cmp[0].n_points, cmp[0].n_skipped), (2, 1));
        assert!((cmp[0].rms - 0.1).abs() < 1e-12, "{:?}", cmp[0]);
        assert_eq!((cmp[1].n_points, cmp[1].n_skipped), (0, 1));
        assert!(cmp[1].rms.is_nan());

        let dir = tempfile::tempdir().unwrap();
        let written = write_profiles_csv(dir.path(), &sim, Some(&cmp)).unwrap();
        assert_eq!(written.len(), 2);
        let text = std::fs::read_to_string(&written[1]).unwrap();
        assert!(
            text.starts_with("t,x,n_points,n_skipped,rms_m_per_s\n0.1,0.08,2,1,"),
            "{text}"
        );
    }

    #[test]
    fn measured_file_errors_name_line_and_column() {
        let p = Path::new("m.csv");
        let e = parse_measured_profiles(p, "t,x,y,u\n0.1,0.08,inf,1\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("m.csv:2") && e.contains("`y`"), "{e}");
        let e = parse_measured_profiles(p, "t,x,y,u\n-0.1,0.08,0.01,1\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("m.csv:2") && e.contains("`t`"), "{e}");
        let e = parse_measured_profiles(p, "t,x,y\n0.1,0.08,0.01\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("`u`"), "{e}");
        assert!(parse_measured_profiles(p, "t,x,y,u\n").is_err());
    }

    #[test]
    fn including_adds_measured_stations() {
        let m = [MeasuredPoint {
            t: 0.15,
            x: 0.08,
            y: 0.01,
            u: 0.0,
            sigma: None,
            line: 0,
        }];
        let s = ProfileSettings::default().including(&m);
        assert_eq!(s.times, vec![0.1, 0.2, 0.3, 0.15]);
        assert_eq!(s.xs, vec![0.08, 0.16, 0.24]);
    }

    #[test]
    fn interpolation_is_linear_inside_and_none_outside() {
        let t = [(0.0, 0.0), (1.0, 2.0), (3.0, 0.0)];
        assert_eq!(interpolate(&t, 0.5, Outside::Nothing), Some(1.0));
        assert_eq!(interpolate(&t, 2.0, Outside::Nothing), Some(1.0));
        assert_eq!(interpolate(&t, 3.0, Outside::Nothing), Some(0.0));
        assert_eq!(interpolate(&t, 0.0, Outside::Nothing), Some(0.0));
        assert_eq!(interpolate(&t, 3.1, Outside::Nothing), None);
        assert_eq!(interpolate(&[], 0.0, Outside::Nothing), None);
    }
}
