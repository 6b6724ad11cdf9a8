//! Measured A(t)/A0 curves: CSV `t,area_ratio[,sigma]` (s from the gate opening; -; the
//! measurement standard deviation of A/A0, optional), the input of the calibration.

use crate::error::{Error, Result};
use crate::io;
use std::path::{Path, PathBuf};

/// Largest area ratio accepted (a little above 1 for a packing that dilates at release).
pub const MAX_AREA_RATIO: f64 = 1.05;
/// Fewest points a curve must have.
pub const MIN_POINTS: usize = 3;

/// A measured curve: strictly increasing times with their area ratios.
#[derive(Debug, Clone, PartialEq)]
pub struct AreaCurve {
    /// The file it came from.
    pub file: PathBuf,
    /// Times (s), strictly increasing, >= 0.
    pub times: Vec<f64>,
    /// A/A0 at those times (-), in [0, 1.05].
    pub ratios: Vec<f64>,
    /// Measurement standard deviation of each ratio (-), when the file has a `sigma` column.
    pub sigmas: Option<Vec<f64>>,
}

impl AreaCurve {
    /// The last measured time (s): a calibration run simulates up to here.
    pub fn end_time(&self) -> f64 {
        self.times.last().copied().unwrap_or(0.0)
    }

    /// Root mean square of the `sigma` column, if any: the measurement sigma of the curve.
    pub fn measurement_sigma(&self) -> Option<f64> {
        let s = self.sigmas.as_ref()?;
        Some((s.iter().map(|v| v * v).sum::<f64>() / s.len().max(1) as f64).sqrt())
    }

    /// The (t, ratio) points.
    pub fn points(&self) -> Vec<(f64, f64)> {
        self.times
            .iter()
            .copied()
            .zip(self.ratios.iter().copied())
            .collect()
    }
}

/// Parses a curve; errors name the file, the line and the column.
pub fn parse_area_curve(file: &Path, text: &str) -> Result<AreaCurve> {
    let table = io::parse_table(file, text, &["t", "area_ratio"], &["sigma"])?;
    let (ct, ca) = (
        table.column("t").unwrap_or(0),
        table.column("area_ratio").unwrap_or(1),
    );
    let cs = table.column("sigma");
    let mut curve = AreaCurve {
        file: file.to_path_buf(),
        times: Vec::new(),
        ratios: Vec::new(),
        sigmas: cs.map(|_| Vec::new()),
    };
    let mut previous: Option<(usize, f64)> = None;
    for (line, row) in &table.rows {
        let (t, a) = (row[ct], row[ca]);
        if t < 0.0 {
            return Err(Error::input(
                file,
                *line,
                "t",
                format!("time {t} s is before the gate opened (t must be >= 0)"),
            ));
        }
        if let Some((pl, pt)) = previous {
            if t == pt {
                return Err(Error::input(
                    file,
                    *line,
                    "t",
                    format!("time {t} s repeats line {pl}; times must be strictly increasing"),
                ));
            }
            if t < pt {
                return Err(Error::input(file, *line, "t", format!("time {t} s comes after {pt} s on line {pl}; times must be sorted increasing")));
            }
        }
        if !(0.0..=MAX_AREA_RATIO).contains(&a) {
            return Err(Error::input(
                file,
                *line,
                "area_ratio",
                format!("{a} is outside [0, {MAX_AREA_RATIO}]; the column is A(t)/A0, not an area"),
            ));
        }
        if let (Some(c), Some(sigmas)) = (cs, curve.sigmas.as_mut()) {
            let sigma = row[c];
            if !(0.0..=1.0).contains(&sigma) {
                return Err(Error::input(
                    file,
                    *line,
                    "sigma",
                    format!("{sigma} is not a standard deviation of A/A0 in [0, 1]"),
                ));
            }
            sigmas.push(sigma);
        }
        previous = Some((*line, t));
        curve.times.push(t);
        curve.ratios.push(a);
    }
    if curve.times.len() < MIN_POINTS {
        return Err(Error::input(
            file,
            0,
            "t",
            format!(
                "{} data points; a curve needs at least {MIN_POINTS}",
                curve.times.len()
            ),
        ));
    }
    Ok(curve)
}

/// Reads a curve from a file (see [`parse_area_curve`]).
pub fn read_area_curve(path: &Path) -> Result<AreaCurve> {
    parse_area_curve(path, &io::read_text(path)?)
}

/// What [`interpolate`] gives outside its table's range.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outside {
    /// The nearest end's value (a curve that has stopped stays where it stopped).
    Clamp,
    /// None (a profile has no value above the flow's surface).
    Nothing,
}

/// Linear interpolation in a table of (x, y) sorted by x, at `at`; outside the range as
/// `outside` says. Repeated x take the later y.
pub fn interpolate(table: &[(f64, f64)], at: f64, outside: Outside) -> Option<f64> {
    let (first, last) = (table.first()?, table.last()?);
    if at < first.0 || at > last.0 {
        return match outside {
            Outside::Clamp => Some(if at < first.0 { first.1 } else { last.1 }),
            Outside::Nothing => None,
        };
    }
    let k = table.partition_point(|p| p.0 < at);
    if k == 0 {
        return Some(first.1);
    }
    let (a, b) = (table[k - 1], table[k]);
    if b.0 <= a.0 {
        return Some(b.1);
    }
    Some(a.1 + (b.1 - a.1) * (at - a.0) / (b.0 - a.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<AreaCurve> {
        parse_area_curve(Path::new("a.csv"), text)
    }

    #[test]
    fn accepts_a_good_curve() {
        let c = parse("t,area_ratio\n0,1\n0.1,0.9\n0.2,0.7\n").unwrap();
        assert_eq!(c.end_time(), 0.2);
        assert_eq!(c.measurement_sigma(), None);
    }

    #[test]
    fn a_sigma_column_gives_the_measurement_sigma_and_is_checked() {
        let c = parse("t,area_ratio,sigma\n0,1,0.003\n0.1,0.9,0.004\n0.2,0.7,0.0\n").unwrap();
        // the root mean square: sqrt((9 + 16 + 0) / 3) 1e-3
        let want = (25.0f64 / 3.0).sqrt() * 1e-3;
        assert!((c.measurement_sigma().unwrap() - want).abs() < 1e-15);
        let e = parse("t,area_ratio,sigma\n0,1,0.003\n0.1,0.9,-1\n0.2,0.7,0.0\n").unwrap_err();
        assert!(e.to_string().contains("a.csv:3: field `sigma`"), "{e}");
    }

    #[test]
    fn rejects_bad_curves_with_line_and_column() {
        let cases = [
            (
                "t,area_ratio\n0,1\n0.2,0.9\n0.1,0.7\n",
                "a.csv:4: field `t`",
            ),
            ("t,area_ratio\n0,1\n0.1,0.9\n0.1,0.7\n", "repeats line 3"),
            (
                "t,area_ratio\n0,1\n0.1,NaN\n0.2,0.7\n",
                "a.csv:3: field `area_ratio`",
            ),
            ("t,area_ratio\n0,1\n0.1,1.2\n0.2,0.7\n", "outside [0, 1.05]"),
            ("t,area_ratio\n0,1\n0.1,0.9\n", "at least 3"),
            (
                "t,area_ratio\n-0.1,1\n0.1,0.9\n0.2,0.8\n",
                "before the gate",
            ),
        ];
        for (text, expect) in cases {
            let e = parse(text).unwrap_err().to_string();
            assert!(e.contains(expect), "{e} should contain {expect}");
        }
    }

    #[test]
    fn interpolates_linearly_and_clamps() {
        let s = [(0.0, 1.0), (1.0, 0.0)];
        assert_eq!(interpolate(&s, 0.25, Outside::Clamp), Some(0.75));
        assert_eq!(interpolate(&s, -1.0, Outside::Clamp), Some(1.0));
        assert_eq!(interpolate(&s, -1.0, Outside::Nothing), None);
        assert_eq!(interpolate(&s, 2.0, Outside::Clamp), Some(0.0));
        assert_eq!(interpolate(&s, 2.0, Outside::Nothing), None);
    }
}
