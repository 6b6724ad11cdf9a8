//! Packings: the spheres in the closed reservoir before the gate opens.
//!
//! Made by [`fill`] (random pour, settling under the tilted gravity, levelling), or read from
//! a CSV file `x,y,z,d` (m, the flume frame) that flumecal or another code wrote, or imported
//! from a LAMMPS data file ([`import_lammps`]). A packing made by flumecal has a JSON sidecar
//! `<file>.json` with the seed, the scene and the settling record.

use crate::engine::{Particles, Simulation};
use crate::error::{Error, Result};
use crate::flume::Scene;
use crate::io;
use crate::rng::SplitMix64;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use std::path::{Path, PathBuf};

/// Columns of a packing CSV file, in order.
pub const PACKING_COLUMNS: [&str; 4] = ["x", "y", "z", "d"];
/// Overlap between two spheres of a packing accepted on reading, as a fraction of D (-).
pub const OVERLAP_TOLERANCE: f64 = 0.02;

/// How a packing came about (the JSON sidecar of a packing file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PackingRecord {
    /// Random seed of the pour.
    pub seed: u64,
    /// The scene it was made for.
    pub scene: Scene,
    /// Spheres poured before levelling.
    pub poured: usize,
    /// Simulated settling time (s).
    pub settle_time: f64,
    /// Mean sphere speed at the end of settling (m/s).
    pub final_mean_speed: f64,
    /// Height of the levelled free surface above the base (m).
    pub surface_height: f64,
    /// flumecal version that made it.
    pub version: String,
}

/// Sphere centres (m) and diameters (m) in the flume frame.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Packing {
    /// Centres (m).
    pub centres: Vec<[f64; 3]>,
    /// Diameters (m).
    pub diameters: Vec<f64>,
    /// The 1-based line of each sphere in the file it was read from (for messages).
    pub lines: Vec<usize>,
}

impl Packing {
    /// Checks that this packing, read from `file`, has as many spheres as `scene`.
    pub fn check_count(&self, file: &Path, scene: &Scene) -> Result<()> {
        if self.len() == scene.sphere_count() {
            return Ok(());
        }
        Err(Error::input(
            file,
            0,
            "spheres",
            format!(
                "{} spheres where the scene has {}: a packing of another scene?",
                self.len(),
                scene.sphere_count()
            ),
        ))
    }

    /// Number of spheres.
    pub fn len(&self) -> usize {
        self.centres.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.centres.is_empty()
    }

    /// Particles at rest with ids 0.., density `density` (kg/m^3).
    pub fn particles(&self, density: f64) -> Particles {
        let mut p = Particles::default();
        for (k, (c, d)) in self.centres.iter().zip(&self.diameters).enumerate() {
            p.push(k as u32, *c, 0.5 * d, density);
        }
        p
    }

    /// Checks every sphere lies in the reservoir of `scene` and no two overlap by more than
    /// [`OVERLAP_TOLERANCE`] D; errors name `file` and the line.
    pub fn validate(&self, file: &Path, scene: &Scene) -> Result<()> {
        if self.is_empty() {
            return Err(Error::input(file, 0, "x", "the packing has no spheres"));
        }
        let r = &scene.reservoir;
        let line = |k: usize| self.lines.get(k).copied().unwrap_or(k + 2);
        for (k, (c, d)) in self.centres.iter().zip(&self.diameters).enumerate() {
            let tol = OVERLAP_TOLERANCE * d;
            let rad = 0.5 * d;
            if *d <= 0.0 {
                return Err(Error::input(
                    file,
                    line(k),
                    "d",
                    "diameter must be positive",
                ));
            }
            let checks = [
                (
                    "x",
                    c[0] - rad >= -tol && c[0] + rad <= r.length + tol,
                    format!("0 to {} m (the reservoir length)", r.length),
                ),
                ("y", c[1] - rad >= -tol, "above the base y = 0".to_string()),
                (
                    "z",
                    c[2] - rad >= -tol && c[2] + rad <= r.width + tol,
                    format!("0 to {} m (the reservoir width)", r.width),
                ),
            ];
            for (field, ok, range) in checks {
                if !ok {
                    return Err(Error::input(
                        file,
                        line(k),
                        field,
                        format!("sphere at ({:.4}, {:.4}, {:.4}) m lies outside the reservoir: it must be within {range}", c[0], c[1], c[2]),
                    ));
                }
            }
        }
        if let Some((a, b, overlap)) = worst_overlap(&self.centres, &self.diameters) {
            let d = self.diameters[a].min(self.diameters[b]);
            if overlap > OVERLAP_TOLERANCE * d {
                return Err(Error::input(
                    file,
                    line(b),
                    "x",
                    format!(
                        "sphere overlaps the sphere on line {} by {:.2} % of its diameter (more than {} %)",
                        line(a),
                        100.0 * overlap / d,
                        100.0 * OVERLAP_TOLERANCE
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// The most overlapping pair (a, b, overlap in m), found with a cell grid.
fn worst_overlap(centres: &[[f64; 3]], diameters: &[f64]) -> Option<(usize, usize, f64)> {
    let cell = diameters.iter().copied().fold(0.0, f64::max).max(1e-9);
    let key = |c: &[f64; 3]| c.map(|v| (v / cell).floor() as i64);
    let mut cells: std::collections::BTreeMap<[i64; 3], Vec<usize>> = Default::default();
    for (k, c) in centres.iter().enumerate() {
        cells.entry(key(c)).or_default().push(k);
    }
    let mut worst: Option<(usize, usize, f64)> = None;
    for (k, c) in centres.iter().enumerate() {
        let base = key(c);
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    let Some(list) = cells.get(&[base[0] + dx, base[1] + dy, base[2] + dz]) else {
                        continue;
                    };
                    for &j in list.iter().filter(|&&j| j > k) {
                        let d2: f64 = (0..3).map(|a| (centres[j][a] - c[a]).powi(2)).sum();
                        let overlap = 0.5 * (diameters[k] + diameters[j]) - d2.sqrt();
                        if overlap > worst.map_or(0.0, |w| w.2) {
                            worst = Some((k, j, overlap));
                        }
                    }
                }
            }
        }
    }
    worst
}

/// The file name of a ready packing in a packing folder: `a{angle}_s{seed}.csv` (angle in
/// degrees as written, e.g. `a19_s1.csv`, `a24.5_s2.csv`).
pub fn file_name(angle: f64, seed: u64) -> String {
    format!("a{angle}_s{seed}.csv")
}

/// Path of the JSON sidecar of a packing file.
pub fn record_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(".json");
    path.with_file_name(name)
}

/// Writes a packing as CSV (atomically) and, when given, its record as a JSON sidecar.
pub fn write(path: &Path, packing: &Packing, record: Option<&PackingRecord>) -> Result<()> {
    let rows = packing
        .centres
        .iter()
        .zip(&packing.diameters)
        .map(|(c, d)| vec![c[0], c[1], c[2], *d]);
    io::write_atomic(path, io::format_csv(&PACKING_COLUMNS, rows).as_bytes())?;
    if let Some(r) = record {
        io::write_json(&record_path(path), r)?;
    }
    Ok(())
}

/// Reads a packing CSV (`x,y,z,d`, m) and checks it against `scene`'s reservoir.
pub fn read(path: &Path, scene: &Scene) -> Result<Packing> {
    parse(path, &io::read_text(path)?, scene)
}

/// Parses packing CSV text (see [`read`]); `path` names the source in errors.
pub fn parse(path: &Path, text: &str, scene: &Scene) -> Result<Packing> {
    let table = io::parse_table(path, text, &PACKING_COLUMNS, &["id"])?;
    let col = |name: &str| table.column(name).expect("required column");
    let (x, y, z, d) = (col("x"), col("y"), col("z"), col("d"));
    let mut packing = Packing::default();
    for (line, row) in &table.rows {
        if row[d] <= 0.0 {
            return Err(Error::input(
                path,
                *line,
                "d",
                format!("diameter {} must be positive", row[d]),
            ));
        }
        packing.centres.push([row[x], row[y], row[z]]);
        packing.diameters.push(row[d]);
        packing.lines.push(*line);
    }
    packing.validate(path, scene)?;
    Ok(packing)
}

/// Reads the record sidecar of a packing file, if there is one.
pub fn read_record(path: &Path) -> Result<Option<PackingRecord>> {
    let side = record_path(path);
    if !side.exists() {
        return Ok(None);
    }
    let text = io::read_text(&side)?;
    serde_json::from_str(&text)
        .map(Some)
        .map_err(|e| Error::input(&side, e.line(), "record", e.to_string()))
}

/// Reads the `Atoms # sphere` section of a LAMMPS data file (columns id type diameter density
/// x y z, LAMMPS frame with z up and y across) into the flume frame (x, y = z_lammps,
/// z = y_lammps). Velocities are not imported: the packing starts at rest.
pub fn import_lammps(path: &Path) -> Result<Packing> {
    let text = io::read_text(path)?;
    let mut lines = text.lines().enumerate().map(|(k, l)| (k + 1, l));
    let Some((atoms_line, header)) = lines.find(|(_, l)| l.trim_start().starts_with("Atoms"))
    else {
        return Err(Error::input(
            path,
            0,
            "Atoms",
            "no `Atoms` section in the data file",
        ));
    };
    if header.contains('#') && !header.contains("sphere") {
        return Err(Error::input(
            path,
            atoms_line,
            "Atoms",
            "expected atom style `sphere` (id type diameter density x y z)",
        ));
    }
    let mut packing = Packing::default();
    let mut started = false;
    for (line, l) in lines {
        let l = l.split('#').next().unwrap_or("").trim();
        if l.is_empty() {
            if started {
                break;
            }
            continue;
        }
        if l.chars().next().is_some_and(|c| c.is_alphabetic()) {
            break; // next section
        }
        started = true;
        let fields: Vec<&str> = l.split_whitespace().collect();
        if fields.len() < 7 {
            return Err(Error::input(
                path,
                line,
                "Atoms",
                format!(
                    "{} columns where `id type diameter density x y z` needs 7",
                    fields.len()
                ),
            ));
        }
        let names = ["id", "type", "diameter", "density", "x", "y", "z"];
        let mut v = [0.0; 7];
        for k in 0..7 {
            v[k] = fields[k]
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| {
                    Error::input(
                        path,
                        line,
                        names[k],
                        format!("`{}` is not a finite number", fields[k]),
                    )
                })?;
        }
        if v[2] <= 0.0 {
            return Err(Error::input(path, line, "diameter", "must be positive"));
        }
        packing.centres.push([v[4], v[6], v[5]]);
        packing.diameters.push(v[2]);
        packing.lines.push(line);
    }
    if packing.is_empty() {
        return Err(Error::input(
            path,
            atoms_line,
            "Atoms",
            "the section has no atoms",
        ));
    }
    Ok(packing)
}

/// Random sequential addition of `count` spheres (radius `radius` m) into the box
/// [0, length] x [0, height] x [0, width] (m); `None` if it cannot place them all.
fn random_pour(
    count: usize,
    radius: f64,
    size: [f64; 3],
    rng: &mut SplitMix64,
) -> Option<Vec<[f64; 3]>> {
    let d = 2.0 * radius;
    let dims = size.map(|s| ((s / d).ceil() as usize).max(1));
    let mut cells: Vec<Vec<usize>> = vec![Vec::new(); dims[0] * dims[1] * dims[2]];
    let index = |p: &[f64; 3]| [0, 1, 2].map(|a| ((p[a] / d) as usize).min(dims[a] - 1));
    let flat = |c: [usize; 3]| (c[0] * dims[1] + c[1]) * dims[2] + c[2];
    let mut placed: Vec<[f64; 3]> = Vec::with_capacity(count);
    let mut attempts = 0usize;
    while placed.len() < count {
        attempts += 1;
        if attempts > 2000 * count + 10_000 {
            return None;
        }
        let p = [0, 1, 2].map(|a| radius + rng.uniform() * (size[a] - d));
        let c = index(&p);
        let mut free = true;
        'search: for dx in c[0].saturating_sub(1)..=(c[0] + 1).min(dims[0] - 1) {
            for dy in c[1].saturating_sub(1)..=(c[1] + 1).min(dims[1] - 1) {
                for dz in c[2].saturating_sub(1)..=(c[2] + 1).min(dims[2] - 1) {
                    for &j in &cells[flat([dx, dy, dz])] {
                        let q = placed[j];
                        let d2: f64 = (0..3).map(|a| (q[a] - p[a]).powi(2)).sum();
                        if d2 < d * d * 1.0001 {
                            free = false;
                            break 'search;
                        }
                    }
                }
            }
        }
        if free {
            cells[flat(c)].push(placed.len());
            placed.push(p);
        }
    }
    Some(placed)
}

/// Settles `sim` until the mean speed is below `rest_speed` (m/s) or `max_time` (s) has passed;
/// returns the final mean speed (m/s).
fn settle(
    sim: &mut Simulation,
    rest_speed: f64,
    max_time: f64,
    min_time: f64,
    bar: &indicatif::ProgressBar,
) -> Result<f64> {
    let start = sim.time;
    loop {
        sim.run_until(sim.time + 0.005)?;
        let p = &sim.particles;
        let mean = p
            .velocity
            .iter()
            .map(|v| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt())
            .sum::<f64>()
            / p.len().max(1) as f64;
        bar.set_position((sim.time * 1000.0) as u64);
        bar.set_message(format!("mean speed {mean:.2e} m/s"));
        if (mean < rest_speed && sim.time - start >= min_time) || sim.time - start >= max_time {
            return Ok(mean);
        }
        if crate::io::interrupted() {
            return Err(Error::Interrupted);
        }
    }
}

/// Solid fraction of a settled random packing of equal spheres, for the check that the
/// spheres fit the reservoir (random close packing is about 0.64, loose packing 0.55-0.6).
const SETTLED_FRACTION: f64 = 0.58;

/// Pours the scene's spheres into the closed reservoir (random, seeded), settles them under
/// the tilted gravity, levels the free surface parallel to the base by removing the highest
/// extra spheres, and settles again.
pub fn fill(scene: &Scene, seed: u64, quiet: bool) -> Result<(Packing, PackingRecord)> {
    scene.validate()?;
    let count = scene.sphere_count();
    let poured = count + (count as f64 * scene.settle.level_margin).ceil() as usize;
    let radius = scene.radius();
    let r = &scene.reservoir;
    // the settled spheres must fit below the top of the reservoir's walls
    let settled = count as f64 * 4.0 / 3.0 * PI * radius.powi(3) / SETTLED_FRACTION;
    let room = r.length * r.width * r.height;
    if settled > room {
        let field = match scene.spheres.count {
            Some(_) => "spheres.count",
            None => "spheres.total_mass",
        };
        return Err(Error::config(
            field,
            format!(
                "{count} spheres of {} m take about {settled:.4} m^3 settled (packing \
                 fraction {SETTLED_FRACTION}), but the reservoir holds {room:.4} m^3: use \
                 fewer or smaller spheres, or a larger reservoir",
                2.0 * radius
            ),
        ));
    }
    let volume = poured as f64 * 4.0 / 3.0 * PI * radius.powi(3);
    let column = volume / (r.length * r.width * scene.settle.pour_fraction) + 2.0 * radius;
    let mut rng = SplitMix64::new(seed);
    let centres =
        random_pour(poured, radius, [r.length, column, r.width], &mut rng).ok_or_else(|| {
            Error::config(
                "settle.pour_fraction",
                "could not place the spheres at this packing fraction; lower it",
            )
        })?;
    let wall_height = r.height.max(column + 2.0 * radius);
    let mut particles = Particles::default();
    for (k, c) in centres.iter().enumerate() {
        particles.push(k as u32, *c, radius, scene.materials.sphere.density);
    }
    let mut sim = Simulation::new(
        particles,
        scene.walls(wall_height),
        scene.contact_table(),
        scene.engine_settings(),
    )?;
    let total = scene.settle.max_time * 1.3;
    let bar = crate::progress::bar((total * 1000.0) as u64, quiet, "settling (ms)");
    settle(
        &mut sim,
        scene.settle.rest_speed,
        scene.settle.max_time,
        0.05,
        &bar,
    )?;
    let first_settle = sim.time;
    // level: keep the `count` lowest spheres
    let mut order: Vec<usize> = (0..sim.len()).collect();
    order.sort_by(|&a, &b| {
        sim.particles.position[a][1]
            .total_cmp(&sim.particles.position[b][1])
            .then(a.cmp(&b))
    });
    let mut keep = vec![false; sim.len()];
    for &k in order.iter().take(count) {
        keep[k] = true;
    }
    let surface_height = order
        .get(count.saturating_sub(1))
        .map_or(0.0, |&k| sim.particles.position[k][1] + radius);
    let mut kept = Particles::default();
    for k in 0..sim.len() {
        if keep[k] {
            kept.push(
                kept.len() as u32,
                sim.particles.position[k],
                radius,
                scene.materials.sphere.density,
            );
        }
    }
    let mut sim = Simulation::new(
        kept,
        scene.walls(wall_height),
        scene.contact_table(),
        scene.engine_settings(),
    )?;
    let mean = settle(
        &mut sim,
        scene.settle.rest_speed,
        0.3 * scene.settle.max_time,
        0.02,
        &bar,
    )?;
    bar.finish_and_clear();
    let packing = Packing {
        centres: sim.particles.position.clone(),
        diameters: sim.particles.radius.iter().map(|r| 2.0 * r).collect(),
        lines: Vec::new(),
    };
    if sim.len() != count {
        return Err(Error::Numerical {
            time: sim.time,
            sphere: None,
            what: format!(
                "{} of {count} spheres left the reservoir while settling",
                count - sim.len()
            ),
            advice: "check the scene's walls and time step".into(),
        });
    }
    let record = PackingRecord {
        seed,
        scene: scene.clone(),
        poured,
        settle_time: first_settle + sim.time,
        final_mean_speed: mean,
        surface_height,
        version: env!("CARGO_PKG_VERSION").to_string(),
    };
    Ok((packing, record))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_and_rejects_packings_with_line_and_field() {
        let dir = tempfile::tempdir().unwrap();
        let scene = Scene::default();
        let p = dir.path().join("p.csv");
        std::fs::write(&p, "x,y,z,d\n0.1,0.01,0.05,0.016\n0.2,0.01,0.05,0.016\n").unwrap();
        assert_eq!(read(&p, &scene).unwrap().len(), 2);
        std::fs::write(&p, "x,y,z\n0.1,0.01,0.05\n").unwrap();
        assert!(read(&p, &scene).unwrap_err().to_string().contains("`d`"));
        std::fs::write(&p, "x,y,z,d\n0.1,nan,0.05,0.016\n").unwrap();
        let e = read(&p, &scene).unwrap_err().to_string();
        assert!(e.contains("p.csv:2") && e.contains("`y`"), "{e}");
        std::fs::write(&p, "x,y,z,d\n0.1,0.01,0.05,0.016\n0.105,0.01,0.05,0.016\n").unwrap();
        let e = read(&p, &scene).unwrap_err().to_string();
        assert!(
            e.contains("p.csv:3") && e.contains("overlaps the sphere on line 2"),
            "{e}"
        );
        std::fs::write(&p, "x,y,z,d\n0.5,0.01,0.05,0.016\n").unwrap();
        let e = read(&p, &scene).unwrap_err().to_string();
        assert!(
            e.contains("p.csv:2") && e.contains("outside the reservoir"),
            "{e}"
        );
    }

    #[test]
    fn more_spheres_than_the_reservoir_holds_are_refused_before_pouring() {
        // the paper's reservoir, 0.35 x 0.15 x 0.45 m = 0.0236 m^3, holds about 6400
        // spheres of 1.6 cm at a packing fraction of 0.58
        let mut scene = Scene::default();
        scene.spheres.count = Some(7000);
        let e = fill(&scene, 1, true).unwrap_err().to_string();
        assert!(
            e.contains("spheres.count") && e.contains("reservoir holds"),
            "{e}"
        );
        scene.spheres.count = None;
        scene.spheres.total_mass = 40.0;
        let e = fill(&scene, 1, true).unwrap_err().to_string();
        assert!(e.contains("spheres.total_mass"), "{e}");
    }

    #[test]
    fn random_pour_places_without_overlap() {
        let mut rng = SplitMix64::new(3);
        let c = random_pour(300, 0.008, [0.35, 0.1, 0.15], &mut rng).unwrap();
        let d = vec![0.016; c.len()];
        assert!(worst_overlap(&c, &d).is_none());
    }
}
