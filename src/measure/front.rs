//! The front of the avalanche: how far down the flume the flowing material has got, and the
//! measured-front file `t,x_front[,sigma]` (s; m along the base from the reservoir's back
//! wall, as every x here; the measurement standard deviation of x_front, m).
//!
//! The simulated front is the leading edge x + r of the spheres past the gate, after
//! discarding the farthest [`FRONT_STRAYS`] of them: a few spheres saltate ahead of the
//! flow, and an observer marking the front on a film ignores them too.

use crate::error::{Error, Result};
use crate::io;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Share of the spheres past the gate discarded as strays ahead of the front (-).
pub const FRONT_STRAYS: f64 = 0.01;

/// The front position (m): the leading edge x + r of the spheres whose centre is past
/// `gate_x` (m), the farthest [`FRONT_STRAYS`] of them left out; `gate_x` while none is past.
pub fn front_position(centres: &[[f64; 3]], radii: &[f64], gate_x: f64) -> f64 {
    let mut edges: Vec<f64> = centres
        .iter()
        .zip(radii)
        .filter(|(c, _)| c[0] > gate_x)
        .map(|(c, r)| c[0] + r)
        .collect();
    if edges.is_empty() {
        return gate_x;
    }
    edges.sort_by(f64::total_cmp);
    let strays = (FRONT_STRAYS * edges.len() as f64).floor() as usize;
    edges[edges.len() - 1 - strays]
}

/// One measured front position.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FrontPoint {
    /// Time (s).
    pub t: f64,
    /// Front position along the base (m).
    pub x_front: f64,
    /// Its measurement standard deviation (m), when the file gives one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma: Option<f64>,
    /// Line in its file (0 when not read from one).
    #[serde(skip)]
    pub line: usize,
}

/// Parses a measured-front CSV (`t,x_front[,sigma]`): times strictly increasing and >= 0,
/// positions finite, sigma > 0.
pub fn parse_front(file: &Path, text: &str) -> Result<Vec<FrontPoint>> {
    let table = io::parse_table(file, text, &["t", "x_front"], &["sigma"])?;
    let (ct, cx, cs) = (
        table.column("t").unwrap_or(0),
        table.column("x_front").unwrap_or(1),
        table.column("sigma"),
    );
    let mut out: Vec<FrontPoint> = Vec::with_capacity(table.rows.len());
    let mut previous: Option<(usize, f64)> = None;
    for (line, v) in &table.rows {
        let t = v[ct];
        if t < 0.0 {
            return Err(table.error(*line, "t", format!("time {t} s must be >= 0")));
        }
        if let Some((pl, pt)) = previous.filter(|&(_, pt)| t <= pt) {
            return Err(table.error(
                *line,
                "t",
                format!("time {t} s is not after {pt} s on line {pl}; times must be strictly increasing"),
            ));
        }
        let sigma = cs.map(|c| v[c]);
        check_sigma(&table, *line, sigma, "m")?;
        previous = Some((*line, t));
        out.push(FrontPoint {
            t,
            x_front: v[cx],
            sigma,
            line: *line,
        });
    }
    if out.is_empty() {
        return Err(Error::input(
            file,
            0,
            "rows",
            "no data rows after the header `t,x_front`",
        ));
    }
    Ok(out)
}

/// Reads a measured-front CSV (see [`parse_front`]).
pub fn read_front(path: &Path) -> Result<Vec<FrontPoint>> {
    parse_front(path, &io::read_text(path)?)
}

/// Checks an optional `sigma` value of a measurement file: it must be > 0 (`unit` for the
/// message).
pub(crate) fn check_sigma(
    table: &io::Table,
    line: usize,
    sigma: Option<f64>,
    unit: &str,
) -> Result<()> {
    match sigma {
        Some(s) if s <= 0.0 => Err(table.error(
            line,
            "sigma",
            format!("{s} {unit} is not a standard deviation (it must be > 0)"),
        )),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn front_leaves_out_the_farthest_strays() {
        // 200 spheres past the gate at x = 0.3 .. 0.499 m, radius 0.008: 2 strays dropped.
        let centres: Vec<[f64; 3]> = (0..200)
            .map(|i| [0.3 + i as f64 * 0.001, 0.0, 0.0])
            .chain([[0.1, 0.0, 0.0]])
            .collect();
        let radii = vec![0.008; centres.len()];
        let x = front_position(&centres, &radii, 0.2);
        assert!((x - (0.497 + 0.008)).abs() < 1e-12, "{x}");
        // none past the gate: the gate itself
        assert_eq!(front_position(&centres[200..], &radii[200..], 0.2), 0.2);
        // one past: no stray dropped
        assert_eq!(front_position(&[[0.25, 0.0, 0.0]], &[0.008], 0.2), 0.258);
    }

    #[test]
    fn front_file_errors_name_line_and_field() {
        let p = Path::new("front.csv");
        let ok = parse_front(p, "t,x_front,sigma\n0.1,0.3,0.002\n0.2,0.4,0.002\n").unwrap();
        assert_eq!(ok.len(), 2);
        assert_eq!(ok[1].sigma, Some(0.002));
        let e = parse_front(p, "t,x_front\n0.2,0.3\n0.1,0.4\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("front.csv:3") && e.contains("`t`"), "{e}");
        let e = parse_front(p, "t,x_front,sigma\n0.1,0.3,0\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("front.csv:2") && e.contains("`sigma`"), "{e}");
        let e = parse_front(p, "t,x_front\n0.1,nan\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("front.csv:2") && e.contains("`x_front`"), "{e}");
        assert!(parse_front(p, "t,x_front\n").is_err());
    }
}
