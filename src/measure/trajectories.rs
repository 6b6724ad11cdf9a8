//! Tracer trajectories: for each experimental tracer, the simulated wall-adjacent sphere
//! nearest to its start at t = 0, followed through the frames; with a measured path, the
//! distance between measured and simulated positions at the measured times.
//!
//! Tracers file: CSV with header `id,t,x,y` (tracer id; s; m; m). The row with t = 0 gives a
//! tracer's start position (exactly one per tracer); further rows, optional, its measured path.

use super::curve::{interpolate, Outside};
use super::frames::{frame_at, list_frames, read_frame, Frame};
use super::velocity::WallFilter;
use crate::error::{Error, Result};
use crate::io;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One experimental tracer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Tracer {
    /// Tracer id from the file.
    pub id: u32,
    /// Position (x, y) at t = 0 (m).
    pub start: [f64; 2],
    /// Measured path after the start: (t in s, (x, y) in m), sorted by time.
    pub path: Vec<(f64, [f64; 2])>,
    /// Measurement standard deviation of a position component (m): the RMS of the `sigma`
    /// column over the tracer's rows, when the file has one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma: Option<f64>,
    /// Line in its file of each path point (empty when not read from one).
    #[serde(skip)]
    pub lines: Vec<usize>,
}

/// The columns of a tracers file.
pub const TRACER_COLUMNS: [&str; 4] = ["id", "t", "x", "y"];

/// Parses a tracers CSV (see the module documentation); tracers sorted by id.
pub fn parse_tracers(file: &Path, text: &str) -> Result<Vec<Tracer>> {
    let table = io::parse_table(file, text, &TRACER_COLUMNS, &["sigma"])?;
    let cs = table.column("sigma");
    let mut sigma_sums: BTreeMap<u32, (f64, usize)> = BTreeMap::new();
    let col: Vec<usize> = TRACER_COLUMNS
        .iter()
        .map(|c| table.column(c).expect("required"))
        .collect();
    // Per id: (first line, start with its line, path rows with their lines).
    type Rows = (
        usize,
        Option<([f64; 2], usize)>,
        Vec<(f64, [f64; 2], usize)>,
    );
    let mut by_id: BTreeMap<u32, Rows> = BTreeMap::new();
    for (line, v) in &table.rows {
        let id = table.integer_id(*line, "id", v[col[0]])?;
        let (t, p) = (v[col[1]], [v[col[2]], v[col[3]]]);
        if t < 0.0 {
            return Err(table.error(*line, "t", format!("time {t} s must be >= 0")));
        }
        if let Some(c) = cs {
            super::front::check_sigma(&table, *line, Some(v[c]), "m")?;
            let e = sigma_sums.entry(id).or_default();
            e.0 += v[c] * v[c];
            e.1 += 1;
        }
        let entry = by_id.entry(id).or_insert((*line, None, Vec::new()));
        if t == 0.0 {
            if let Some((_, first)) = entry.1 {
                return Err(table.error(
                    *line,
                    "t",
                    format!(
                        "tracer {id} has a second start row (t = 0); the first is on line {first}"
                    ),
                ));
            }
            entry.1 = Some((p, *line));
        } else {
            if let Some(&(_, _, first)) = entry.2.iter().find(|r| r.0 == t) {
                return Err(table.error(
                    *line,
                    "t",
                    format!("tracer {id} has two rows at t = {t} s (the first on line {first})"),
                ));
            }
            entry.2.push((t, p, *line));
        }
    }
    if by_id.is_empty() {
        return Err(Error::input(
            file,
            0,
            "rows",
            "no data rows after the header `id,t,x,y`",
        ));
    }
    let mut out = Vec::with_capacity(by_id.len());
    for (id, (first_line, start, mut path)) in by_id {
        let (start, _) = start.ok_or_else(|| {
            table.error(
                first_line,
                "t",
                format!("tracer {id} has no start row with t = 0"),
            )
        })?;
        path.sort_by(|a, b| a.0.total_cmp(&b.0));
        out.push(Tracer {
            id,
            start,
            lines: path.iter().map(|r| r.2).collect(),
            path: path.into_iter().map(|(t, p, _)| (t, p)).collect(),
            sigma: sigma_sums.get(&id).map(|&(sum, n)| (sum / n as f64).sqrt()),
        });
    }
    out.sort_by_key(|t| t.id);
    Ok(out)
}

/// Reads a tracers CSV (see [`parse_tracers`]).
pub fn read_tracers(path: &Path) -> Result<Vec<Tracer>> {
    parse_tracers(path, &io::read_text(path)?)
}

/// How trajectories are followed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrajectorySettings {
    /// Follow the spheres up to this time (s).
    pub until: f64,
    /// Which spheres may be matched to tracers (those the camera sees).
    pub wall: WallFilter,
    /// Largest difference between t = 0 and the first frame's time (s).
    pub frame_tolerance: f64,
}

impl Default for TrajectorySettings {
    /// Up to 0.45 s, wall-adjacent spheres within one diameter of z = 0.
    fn default() -> Self {
        TrajectorySettings {
            until: 0.45,
            wall: WallFilter::default(),
            frame_tolerance: 1e-6,
        }
    }
}

/// A tracer's simulated trajectory and, with a measured path, its errors.
#[derive(Debug, Clone, PartialEq)]
pub struct TracerTrack {
    /// Tracer id.
    pub tracer: u32,
    /// Id of the simulated sphere matched to it.
    pub sphere_id: u32,
    /// Simulated path: (t in s, (x, y) in m); ends early if the sphere leaves the frames.
    pub path: Vec<(f64, [f64; 2])>,
    /// (t in s, distance in m) between measured and simulated positions, at t = 0 and each
    /// measured time; empty without a measured path.
    pub errors: Vec<(f64, f64)>,
    /// Measured times outside the simulated path's time span (not compared).
    pub skipped: usize,
}

/// Matches tracers to spheres in `frames[0]` (the t = 0 frame, taken from `file` for error
/// messages) and follows them through `frames` (in time order).
pub fn follow_in_frames(
    file: &Path,
    frames: &[Frame],
    tracers: &[Tracer],
    wall: &WallFilter,
) -> Result<Vec<TracerTrack>> {
    let first = frames
        .first()
        .ok_or_else(|| Error::input(file, 0, "frames", "no frames to follow tracers in"))?;
    let mut tracks = start_tracks(file, first, tracers, wall)?;
    for w in frames.windows(2) {
        extend_tracks(&mut tracks, &w[1], w[0].time);
    }
    finish(&mut tracks, tracers);
    Ok(tracks)
}

/// Follows `tracers` through the frames of `frames_dir` from t = 0 to `settings.until`.
pub fn follow_tracers(
    frames_dir: &Path,
    tracers: &[Tracer],
    settings: &TrajectorySettings,
) -> Result<Vec<TracerTrack>> {
    if settings.until.is_nan() || settings.until < 0.0 {
        return Err(Error::config(
            "until",
            format!("{} s must be >= 0", settings.until),
        ));
    }
    let first = frame_at(frames_dir, 0.0, settings.frame_tolerance)?;
    let mut tracks = start_tracks(frames_dir, &first, tracers, &settings.wall)?;
    let mut previous = first.time;
    for (t, path) in list_frames(frames_dir)? {
        if t > first.time && t <= settings.until + settings.frame_tolerance {
            extend_tracks(&mut tracks, &read_frame(&path)?, previous);
            previous = t;
        }
    }
    finish(&mut tracks, tracers);
    Ok(tracks)
}

/// The id of the sphere matched to each tracer in `first` (the t = 0 frame, taken from
/// `file` for error messages): the wall-adjacent sphere nearest to the tracer's start.
pub fn match_tracers(
    file: &Path,
    first: &Frame,
    tracers: &[Tracer],
    wall: &WallFilter,
) -> Result<Vec<u32>> {
    Ok(start_tracks(file, first, tracers, wall)?
        .into_iter()
        .map(|t| t.sphere_id)
        .collect())
}

fn start_tracks(
    file: &Path,
    first: &Frame,
    tracers: &[Tracer],
    wall: &WallFilter,
) -> Result<Vec<TracerTrack>> {
    let candidates: Vec<(u32, [f64; 3])> = first
        .ids
        .iter()
        .zip(&first.centres)
        .filter(|(_, c)| wall.is_adjacent(**c))
        .map(|(&id, &c)| (id, c))
        .collect();
    tracers
        .iter()
        .map(|tr| {
            let nearest = candidates.iter().min_by(|a, b| {
                let da = (a.1[0] - tr.start[0]).hypot(a.1[1] - tr.start[1]);
                let db = (b.1[0] - tr.start[0]).hypot(b.1[1] - tr.start[1]);
                da.total_cmp(&db)
            });
            let &(id, c) = nearest.ok_or_else(|| {
                Error::input(
                    file,
                    0,
                    "frames",
                    format!(
                        "no sphere within {} m of the wall z = {} m in the frame at t = {} s to match tracers to",
                        wall.max_distance, wall.wall_z, first.time
                    ),
                )
            })?;
            Ok(TracerTrack {
                tracer: tr.id,
                sphere_id: id,
                path: vec![(first.time, [c[0], c[1]])],
                errors: Vec::new(),
                skipped: 0,
            })
        })
        .collect()
}

/// Appends each track's sphere position in `frame`; a track whose sphere was missing from
/// an earlier frame (last point before `previous` s) has ended and is not continued.
fn extend_tracks(tracks: &mut [TracerTrack], frame: &Frame, previous: f64) {
    let index: BTreeMap<u32, usize> = frame
        .ids
        .iter()
        .enumerate()
        .map(|(i, &id)| (id, i))
        .collect();
    for tr in tracks.iter_mut() {
        let alive = tr.path.last().is_some_and(|p| p.0 == previous);
        let centre = index.get(&tr.sphere_id).and_then(|&i| frame.centres.get(i));
        if let (true, Some(c)) = (alive, centre) {
            tr.path.push((frame.time, [c[0], c[1]]));
        }
    }
}

fn finish(tracks: &mut [TracerTrack], tracers: &[Tracer]) {
    for (track, tracer) in tracks.iter_mut().zip(tracers) {
        if tracer.path.is_empty() {
            continue;
        }
        let xs: Vec<(f64, f64)> = track.path.iter().map(|p| (p.0, p.1[0])).collect();
        let ys: Vec<(f64, f64)> = track.path.iter().map(|p| (p.0, p.1[1])).collect();
        let measured = std::iter::once((0.0, tracer.start)).chain(tracer.path.iter().copied());
        for (t, m) in measured {
            match (
                interpolate(&xs, t, Outside::Nothing),
                interpolate(&ys, t, Outside::Nothing),
            ) {
                (Some(x), Some(y)) => track.errors.push((t, (x - m[0]).hypot(y - m[1]))),
                _ => track.skipped += 1,
            }
        }
    }
}

/// Writes `trajectories.csv` (tracer,sphere_id,t,x,y) into `dir` and, when some tracer has
/// a measured path, `trajectory_errors.csv` (tracer,t,distance); returns the paths written.
pub fn write_trajectories_csv(dir: &Path, tracks: &[TracerTrack]) -> Result<Vec<PathBuf>> {
    let path = dir.join("trajectories.csv");
    let rows = tracks.iter().flat_map(|tr| {
        tr.path
            .iter()
            .map(|(t, p)| vec![tr.tracer as f64, tr.sphere_id as f64, *t, p[0], p[1]])
    });
    io::write_atomic(
        &path,
        io::format_csv(&["tracer", "sphere_id", "t", "x", "y"], rows).as_bytes(),
    )?;
    let mut written = vec![path];
    if tracks.iter().any(|t| !t.errors.is_empty() || t.skipped > 0) {
        let path = dir.join("trajectory_errors.csv");
        let rows = tracks.iter().flat_map(|tr| {
            tr.errors
                .iter()
                .map(|(t, e)| vec![tr.tracer as f64, *t, *e])
        });
        io::write_atomic(
            &path,
            io::format_csv(&["tracer", "t", "distance"], rows).as_bytes(),
        )?;
        written.push(path);
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::measure::frames::write_frame;

    /// Sphere 1 at the wall moves with u = (1, 0) m/s from (0.1, 0.05); sphere 2 at the wall
    /// sits at (0.2, 0.05) until it leaves after t = 0.01 s; sphere 3 is far from the wall,
    /// at the same start as tracer 0 (must not be matched).
    fn frame(t: f64) -> Frame {
        let mut f = Frame {
            time: t,
            ids: vec![1, 3],
            centres: vec![[0.1 + t, 0.05, 0.008], [0.1, 0.05, 0.05]],
            diameters: vec![0.016; 2],
        };
        if t <= 0.01 + 1e-12 {
            f.ids.push(2);
            f.centres.push([0.2, 0.05, 0.0]);
            f.diameters.push(0.016);
        }
        f
    }

    #[test]
    fn tracers_are_matched_followed_and_compared() {
        let text = "id,t,x,y\n0,0.01,0.111,0.05\n0,0,0.1,0.053\n5,0,0.199,0.05\n5,0.02,0.2,0.05\n0,0.005,0.105,0.05\n";
        let tracers = parse_tracers(Path::new("tr.csv"), text).unwrap();
        assert_eq!(tracers.len(), 2);
        assert_eq!(
            tracers[0].path,
            vec![(0.005, [0.105, 0.05]), (0.01, [0.111, 0.05])]
        );

        let dir = tempfile::tempdir().unwrap();
        for k in 0..=10 {
            write_frame(dir.path(), &frame(k as f64 * 0.005)).unwrap();
        }
        let settings = TrajectorySettings {
            until: 0.03,
            ..TrajectorySettings::default()
        };
        let tracks = follow_tracers(dir.path(), &tracers, &settings).unwrap();
        let (a, b) = (&tracks[0], &tracks[1]);
        assert_eq!((a.tracer, a.sphere_id), (0, 1));
        assert_eq!(a.path.len(), 7, "t = 0 .. 0.03 s every 5 ms");
        assert!((a.path[6].1[0] - 0.13).abs() < 1e-12);
        // Errors (tolerance 1e-9 m): 3 mm at the start, 0 at 5 ms, 1 mm at 10 ms.
        let want = [(0.0, 0.003), (0.005, 0.0), (0.01, 0.001)];
        assert_eq!(a.errors.len(), 3);
        for (e, w) in a.errors.iter().zip(want) {
            assert!(
                (e.0 - w.0).abs() < 1e-12 && (e.1 - w.1).abs() < 1e-9,
                "{:?}",
                a.errors
            );
        }
        // Tracer 5 follows sphere 2, which leaves after 10 ms: its 20 ms point is skipped.
        assert_eq!((b.sphere_id, b.path.len(), b.skipped), (2, 3, 1));
        assert!((b.errors[0].1 - 0.001).abs() < 1e-9);

        let out = tempfile::tempdir().unwrap();
        let written = write_trajectories_csv(out.path(), &tracks).unwrap();
        assert_eq!(written.len(), 2);
        let text = std::fs::read_to_string(&written[0]).unwrap();
        assert!(
            text.starts_with("tracer,sphere_id,t,x,y\n0,1,0,0.1,0.05\n"),
            "{text}"
        );
    }

    #[test]
    fn tracer_file_errors_name_line_and_column() {
        let p = Path::new("tr.csv");
        let cases = [
            ("id,t,x,y\n1,0.1,0,0\n", ":2", "no start row"),
            ("id,t,x,y\n1,0,0,0\n1,0,0,0\n", ":3", "second start"),
            (
                "id,t,x,y\n1,0,0,0\n1,0.1,0,0\n1,0.1,0,0\n",
                ":4",
                "two rows",
            ),
            ("id,t,x,y\n-2,0,0,0\n", ":2", "`id`"),
            ("id,t,x,y\n1,-0.1,0,0\n", ":2", "`t`"),
            ("id,t,x,y\n1,0,zz,0\n", ":2", "`x`"),
            ("id,t,x\n1,0,0\n", ":1", "`y`"),
            ("id,t,x,y\n", ":", "no data"),
        ];
        for (text, line, what) in cases {
            let e = parse_tracers(p, text).unwrap_err().to_string();
            assert!(
                e.contains(&format!("tr.csv{line}")) && e.contains(what),
                "{text:?}: {e}"
            );
        }
    }

    #[test]
    fn no_wall_sphere_is_an_error() {
        let f = Frame {
            time: 0.0,
            ids: vec![1],
            centres: vec![[0.1, 0.05, 0.1]],
            diameters: vec![0.016],
        };
        let tr = [Tracer {
            id: 0,
            start: [0.1, 0.05],
            path: vec![],
            sigma: None,
            lines: vec![],
        }];
        let e =
            follow_in_frames(Path::new("frames"), &[f], &tr, &WallFilter::default()).unwrap_err();
        assert!(e.to_string().contains("no sphere within"), "{e}");
    }
}
