//! Frame snapshots: the files the simulator writes and the measurements read.
//!
//! One CSV file per saved time, header `id,x,y,z,d` (sphere id; centre, m; diameter, m),
//! named `frame_t{time in microseconds, 10 digits zero-padded}us.csv`, e.g.
//! `frame_t0000100000us.csv` for t = 0.1 s.

use super::velocity::ptv_velocity;
use crate::error::{Error, Result};
use crate::io;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// The columns of a frame file, in order.
pub const FRAME_COLUMNS: [&str; 5] = ["id", "x", "y", "z", "d"];

/// The spheres at one saved time.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Frame {
    /// Simulated time (s).
    pub time: f64,
    /// Sphere ids, stable over a run.
    pub ids: Vec<u32>,
    /// Sphere centres (m).
    pub centres: Vec<[f64; 3]>,
    /// Sphere diameters (m).
    pub diameters: Vec<f64>,
}

/// File name of the frame at `time` (s), or an error if the time is negative or not finite.
pub fn frame_file_name(time: f64) -> Result<String> {
    let us = (time * 1e6).round();
    if !(0.0..1e10).contains(&us) {
        return Err(Error::config(
            "time",
            format!("frame time {time} s must be finite, >= 0 and below 10^4 s"),
        ));
    }
    Ok(format!("frame_t{:010}us.csv", us as u64))
}

/// Time (s) encoded in a frame file name, if the name is one.
pub fn parse_frame_file_name(name: &str) -> Option<f64> {
    let digits = name.strip_prefix("frame_t")?.strip_suffix("us.csv")?;
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse::<u64>().ok().map(|us| us as f64 / 1e6)
}

/// Writes `frame` into `dir` (created if needed) atomically; returns the file's path.
pub fn write_frame(dir: &Path, frame: &Frame) -> Result<PathBuf> {
    let n = frame.ids.len();
    if frame.centres.len() != n || frame.diameters.len() != n {
        return Err(Error::config(
            "frame",
            format!(
                "{} ids, {} centres and {} diameters; they must be equally many",
                n,
                frame.centres.len(),
                frame.diameters.len()
            ),
        ));
    }
    let path = dir.join(frame_file_name(frame.time)?);
    let rows = (0..n).map(|i| {
        let c = frame.centres[i];
        vec![frame.ids[i] as f64, c[0], c[1], c[2], frame.diameters[i]]
    });
    io::write_atomic(&path, io::format_csv(&FRAME_COLUMNS, rows).as_bytes())?;
    Ok(path)
}

/// Reads a frame file: the time from its name, ids non-negative integers (each once), d > 0.
pub fn read_frame(path: &Path) -> Result<Frame> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let time = parse_frame_file_name(&name).ok_or_else(|| {
        Error::input(
            path,
            0,
            "file name",
            "a frame file must be named frame_t<time in microseconds, 10 digits>us.csv",
        )
    })?;
    let table = io::read_table(path, &FRAME_COLUMNS, &[])?;
    let col: Vec<usize> = FRAME_COLUMNS
        .iter()
        .map(|c| table.column(c).expect("required"))
        .collect();
    let mut frame = Frame {
        time,
        ..Frame::default()
    };
    let mut seen: HashMap<u32, usize> = HashMap::with_capacity(table.rows.len());
    for (line, v) in &table.rows {
        let id = table.integer_id(*line, "id", v[col[0]])?;
        if let Some(first) = seen.insert(id, *line) {
            return Err(table.error(
                *line,
                "id",
                format!("id {id} appears twice (first on line {first})"),
            ));
        }
        let d = v[col[4]];
        if d <= 0.0 {
            return Err(table.error(*line, "d", format!("diameter {d} m must be > 0")));
        }
        frame.ids.push(id);
        frame.centres.push([v[col[1]], v[col[2]], v[col[3]]]);
        frame.diameters.push(d);
    }
    Ok(frame)
}

/// The frame files in `dir` as (time in s, path), sorted by time; other files are ignored.
pub fn list_frames(dir: &Path) -> Result<Vec<(f64, PathBuf)>> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))? {
        let entry = entry.map_err(|e| Error::io(dir, e))?;
        if let Some(t) = parse_frame_file_name(&entry.file_name().to_string_lossy()) {
            out.push((t, entry.path()));
        }
    }
    out.sort_by(|a, b| a.0.total_cmp(&b.0));
    Ok(out)
}

/// Reads the frame in `dir` nearest to time `t` (s), which must lie within `tolerance` (s).
///
/// The error names the folder, the time asked for and the nearest available times.
pub fn frame_at(dir: &Path, t: f64, tolerance: f64) -> Result<Frame> {
    let frames = list_frames(dir)?;
    let found = frames
        .iter()
        .min_by(|a, b| (a.0 - t).abs().total_cmp(&(b.0 - t).abs()));
    match found {
        Some((ft, path)) if (ft - t).abs() <= tolerance => read_frame(path),
        _ => Err(Error::input(
            dir,
            0,
            "frames",
            missing_message(&frames, t, tolerance),
        )),
    }
}

/// A time (s) rounded to the microsecond resolution of frame files, for messages.
fn show(t: f64) -> f64 {
    (t * 1e6).round() / 1e6
}

fn missing_message(frames: &[(f64, PathBuf)], t: f64, tolerance: f64) -> String {
    if frames.is_empty() {
        return format!(
            "no frame files (frame_t<microseconds>us.csv) in this folder; t = {} s was asked for",
            show(t)
        );
    }
    let below = frames.iter().rev().find(|f| f.0 <= t).map(|f| f.0);
    let above = frames.iter().find(|f| f.0 >= t).map(|f| f.0);
    let near: Vec<String> = [below, above]
        .iter()
        .flatten()
        .map(|v| format!("{} s", show(*v)))
        .collect();
    format!(
        "no frame within {tolerance} s of t = {} s; nearest available: {} (frames span {} s to {} s); save frames more often or choose other times",
        show(t),
        near.join(" and "),
        frames[0].0,
        frames[frames.len() - 1].0
    )
}

/// One PTV result: sphere id, centre at the mid-time (m), velocity (m/s).
pub type PtvRow = (u32, [f64; 3], [f64; 3]);

/// PTV over a pair of frames, matched by id: for every id in both, (id, centre at the
/// mid-time (m), velocity (m/s)), in the order of `before`.
///
/// Errors when `after` is not later than `before`.
pub fn ptv_frame_velocities(before: &Frame, after: &Frame) -> Result<Vec<PtvRow>> {
    let dt = after.time - before.time;
    if dt.is_nan() || dt <= 0.0 {
        return Err(Error::config(
            "delta_t",
            format!(
                "PTV needs a later second frame; got t = {} s then {} s",
                before.time, after.time
            ),
        ));
    }
    let index: HashMap<u32, usize> = after
        .ids
        .iter()
        .enumerate()
        .map(|(i, &id)| (id, i))
        .collect();
    Ok(before
        .ids
        .iter()
        .zip(&before.centres)
        .filter_map(|(id, &b)| {
            let &j = index.get(id)?;
            let a = *after.centres.get(j)?;
            let mid = [
                0.5 * (a[0] + b[0]),
                0.5 * (a[1] + b[1]),
                0.5 * (a[2] + b[2]),
            ];
            Some((*id, mid, ptv_velocity(b, a, dt)))
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(time: f64) -> Frame {
        Frame {
            time,
            ids: vec![3, 1, 7],
            centres: vec![[0.1, 0.02, 0.008], [0.2, 0.04, 0.03], [0.3, 0.1, 0.0]],
            diameters: vec![0.016, 0.015, 0.017],
        }
    }

    #[test]
    fn file_names_encode_microseconds() {
        assert_eq!(frame_file_name(0.1).unwrap(), "frame_t0000100000us.csv");
        assert_eq!(frame_file_name(0.0).unwrap(), "frame_t0000000000us.csv");
        assert!(frame_file_name(-1.0).is_err() && frame_file_name(f64::NAN).is_err());
        assert_eq!(parse_frame_file_name("frame_t0000100000us.csv"), Some(0.1));
        assert_eq!(parse_frame_file_name("frame_t00001x0000us.csv"), None);
        assert_eq!(
            parse_frame_file_name(".frame_t0000100000us.csv.12.tmp"),
            None
        );
    }

    #[test]
    fn round_trip_and_listing() {
        let dir = tempfile::tempdir().unwrap();
        for t in [0.3, 0.1, 0.2] {
            write_frame(dir.path(), &frame(t)).unwrap();
        }
        std::fs::write(dir.path().join("notes.txt"), "x").unwrap();
        let list = list_frames(dir.path()).unwrap();
        let times: Vec<f64> = list.iter().map(|f| f.0).collect();
        assert_eq!(times, vec![0.1, 0.2, 0.3]);
        let back = read_frame(&list[1].1).unwrap();
        assert_eq!(back, frame(0.2));
        assert_eq!(frame_at(dir.path(), 0.2000004, 1e-6).unwrap(), frame(0.2));
        let e = frame_at(dir.path(), 0.25, 1e-3).unwrap_err().to_string();
        assert!(e.contains(&dir.path().display().to_string()), "{e}");
        assert!(e.contains("0.2 s and 0.3 s"), "{e}");
        let empty = tempfile::tempdir().unwrap();
        let e = frame_at(empty.path(), 0.1, 1e-3).unwrap_err().to_string();
        assert!(e.contains("no frame files"), "{e}");
    }

    #[test]
    fn bad_frames_are_rejected_with_line_and_column() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("frame_t0000000000us.csv");
        let cases = [
            ("id,x,y,z,d\n1.5,0,0,0,0.016\n", ":2", "id"),
            ("id,x,y,z,d\n-1,0,0,0,0.016\n", ":2", "id"),
            ("id,x,y,z,d\n1,0,0,0,0.016\n1,0,0,0,0.016\n", ":3", "twice"),
            ("id,x,y,z,d\n1,0,0,0,0\n", ":2", "`d`"),
            ("id,x,y,z\n1,0,0,0\n", ":1", "`d`"),
        ];
        for (text, line, what) in cases {
            std::fs::write(&p, text).unwrap();
            let e = read_frame(&p).unwrap_err().to_string();
            assert!(e.contains(line) && e.contains(what), "{text:?}: {e}");
        }
        let q = dir.path().join("snapshot.csv");
        std::fs::write(&q, "id,x,y,z,d\n").unwrap();
        assert!(read_frame(&q)
            .unwrap_err()
            .to_string()
            .contains("file name"));
    }

    #[test]
    fn ptv_matches_ids_and_uses_the_mid_position() {
        let a = frame(0.099);
        let mut b = frame(0.101);
        // Reorder, move and drop one id in the later frame.
        b.ids = vec![7, 3];
        b.centres = vec![[0.302, 0.1, 0.0], [0.101, 0.021, 0.008]];
        b.diameters.truncate(2);
        let v = ptv_frame_velocities(&a, &b).unwrap();
        assert_eq!(v.len(), 2);
        assert_eq!(v[0].0, 3);
        assert!((v[0].1[0] - 0.1005).abs() < 1e-12);
        assert!(
            (v[0].2[0] - 0.5).abs() < 1e-9 && (v[0].2[1] - 0.5).abs() < 1e-9,
            "{:?}",
            v[0]
        );
        assert_eq!(v[1].0, 7);
        assert!((v[1].2[0] - 1.0).abs() < 1e-9);
        assert!(ptv_frame_velocities(&b, &a).is_err());
    }
}
