//! The scene of the paper: a reservoir behind a gate on a tilted flume (PHYSICS.md,
//! "The experiment"), configurable from one TOML file.
//!
//! Frame (the paper's): origin at the reservoir's rear base corner, x downstream along the
//! base, y normal to the base, z across the width; gravity g (sin theta, -cos theta, 0).

use crate::contact::{
    ContactModel, ContactTable, Friction, Material, PairInput, PairKind, PerKind,
};
use crate::engine::{EngineSettings, Wall};
use crate::error::{Error, Result};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use std::path::Path;

/// Standard gravity (m/s^2).
pub const GRAVITY: f64 = 9.81;
/// Largest tilt accepted (degrees).
pub const MAX_ANGLE_DEG: f64 = 60.0;
/// Default time step as a fraction of the shortest contact duration (-): dt = tau_min / 25.
pub const STEPS_PER_CONTACT: f64 = 25.0;

/// Reservoir dimensions.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Reservoir {
    /// Length from the rear wall to the gate, along x (m).
    pub length: f64,
    /// Height of the walls, along y (m).
    pub height: f64,
    /// Width between the sidewalls, along z (m); the flume has the same width.
    pub width: f64,
}

impl Default for Reservoir {
    fn default() -> Self {
        Reservoir {
            length: 0.35,
            height: 0.45,
            width: 0.15,
        }
    }
}

/// The spheres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Spheres {
    /// Diameter D (m).
    pub diameter: f64,
    /// Total mass (kg); the count is round(total_mass / m). Ignored when `count` is set.
    pub total_mass: f64,
    /// Number of spheres, overriding `total_mass`.
    pub count: Option<usize>,
}

impl Default for Spheres {
    fn default() -> Self {
        Spheres {
            diameter: 0.016,
            total_mass: 16.0,
            count: None,
        }
    }
}

/// Materials of spheres, base and walls. In a file every table and key is optional: what is
/// left out keeps its default.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(from = "MaterialsPatch")]
pub struct Materials {
    /// The spheres (glass).
    pub sphere: Material,
    /// The base (aluminium).
    pub base: Material,
    /// Sidewalls, rear wall and gate (glass).
    pub wall: Material,
}

impl Default for Materials {
    fn default() -> Self {
        Materials {
            sphere: Material::GLASS,
            base: Material::ALUMINIUM,
            wall: Material::GLASS,
        }
    }
}

/// Restitution and friction per pair kind. In a file every table and key is optional: what
/// is left out keeps its default.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(from = "PairsPatch")]
pub struct Pairs {
    /// Sphere-sphere (e = 0.9, f = 0.3).
    pub sphere_sphere: PairInput,
    /// Sphere-base (e = 0.85, f = 0.25).
    pub sphere_base: PairInput,
    /// Sphere-wall (e = 0.9, f = 0.1).
    pub sphere_wall: PairInput,
}

impl Default for Pairs {
    fn default() -> Self {
        Pairs {
            sphere_sphere: PairInput {
                restitution: 0.9,
                friction: 0.3,
            },
            sphere_base: PairInput {
                restitution: 0.85,
                friction: 0.25,
            },
            sphere_wall: PairInput {
                restitution: 0.9,
                friction: 0.1,
            },
        }
    }
}

/// [`Materials`] as written in a file: the materials and their keys that are given.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct MaterialsPatch {
    sphere: Option<MaterialPatch>,
    base: Option<MaterialPatch>,
    wall: Option<MaterialPatch>,
}

/// A [`Material`] as written in a file: the keys that are given.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct MaterialPatch {
    youngs_modulus: Option<f64>,
    poisson_ratio: Option<f64>,
    density: Option<f64>,
}

impl MaterialPatch {
    /// `m` with the given keys replaced.
    fn over(patch: Option<MaterialPatch>, m: Material) -> Material {
        let Some(p) = patch else { return m };
        Material {
            youngs_modulus: p.youngs_modulus.unwrap_or(m.youngs_modulus),
            poisson_ratio: p.poisson_ratio.unwrap_or(m.poisson_ratio),
            density: p.density.unwrap_or(m.density),
        }
    }
}

impl From<MaterialsPatch> for Materials {
    fn from(p: MaterialsPatch) -> Self {
        let d = Materials::default();
        Materials {
            sphere: MaterialPatch::over(p.sphere, d.sphere),
            base: MaterialPatch::over(p.base, d.base),
            wall: MaterialPatch::over(p.wall, d.wall),
        }
    }
}

/// [`Pairs`] as written in a file: the pair kinds and their keys that are given.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PairsPatch {
    sphere_sphere: Option<PairPatch>,
    sphere_base: Option<PairPatch>,
    sphere_wall: Option<PairPatch>,
}

/// A [`PairInput`] as written in a file: the keys that are given.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PairPatch {
    restitution: Option<f64>,
    friction: Option<f64>,
}

impl PairPatch {
    /// `pair` with the given keys replaced.
    fn over(patch: Option<PairPatch>, pair: PairInput) -> PairInput {
        let Some(p) = patch else { return pair };
        PairInput {
            restitution: p.restitution.unwrap_or(pair.restitution),
            friction: p.friction.unwrap_or(pair.friction),
        }
    }
}

impl From<PairsPatch> for Pairs {
    fn from(p: PairsPatch) -> Self {
        let d = Pairs::default();
        Pairs {
            sphere_sphere: PairPatch::over(p.sphere_sphere, d.sphere_sphere),
            sphere_base: PairPatch::over(p.sphere_base, d.sphere_base),
            sphere_wall: PairPatch::over(p.sphere_wall, d.sphere_wall),
        }
    }
}

impl Pairs {
    /// The three inputs, per pair kind.
    pub fn per_kind(&self) -> PerKind<PairInput> {
        PerKind::new(self.sphere_sphere, self.sphere_base, self.sphere_wall)
    }

    /// The friction coefficients (f_ss, f_sb, f_sw).
    pub fn friction(&self) -> Friction {
        self.per_kind().map(|p| p.friction)
    }

    /// Replaces the friction coefficients (f_ss, f_sb, f_sw).
    pub fn set_friction(&mut self, f: impl Into<Friction>) {
        let f = f.into();
        self.sphere_sphere.friction = f[PairKind::SphereSphere];
        self.sphere_base.friction = f[PairKind::SphereBase];
        self.sphere_wall.friction = f[PairKind::SphereWall];
    }
}

/// How the gate opens at t = 0.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Gate {
    /// Lift speed along +y (m/s); `None` removes the gate instantly (the paper's release).
    pub lift_speed: Option<f64>,
}

/// Settling of a fresh packing.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Settle {
    /// Packing fraction of the random pour before settling (-).
    pub pour_fraction: f64,
    /// Extra spheres poured, as a fraction of the count, removed from the top to level the
    /// free surface (-).
    pub level_margin: f64,
    /// Settled when the mean sphere speed falls below this (m/s).
    pub rest_speed: f64,
    /// Longest settling time (s).
    pub max_time: f64,
}

impl Default for Settle {
    fn default() -> Self {
        Settle {
            pour_fraction: 0.3,
            level_margin: 0.04,
            rest_speed: 2e-3,
            max_time: 1.5,
        }
    }
}

/// A whole scene: geometry, spheres, materials, contact law, time step, gate, settling.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Scene {
    /// Tilt of the flume theta (degrees), 0 to 60.
    pub angle: f64,
    /// Reservoir dimensions.
    pub reservoir: Reservoir,
    /// Length of the flume beyond the gate (m); spheres past its end are removed.
    pub downstream_length: f64,
    /// The spheres.
    pub spheres: Spheres,
    /// Materials.
    pub materials: Materials,
    /// Restitution and friction per pair kind.
    pub pairs: Pairs,
    /// Contact law settings.
    pub contact: ContactModel,
    /// Time step (s); default: the shortest contact duration / 25.
    pub time_step: Option<f64>,
    /// Gate release.
    pub gate: Gate,
    /// Settling of a fresh packing.
    pub settle: Settle,
    /// Largest sphere overlap tolerated, as a fraction of D, before a run stops as failed (-).
    pub max_overlap: f64,
}

impl Default for Scene {
    fn default() -> Self {
        Scene {
            angle: 19.0,
            reservoir: Reservoir::default(),
            downstream_length: 1.0,
            spheres: Spheres::default(),
            materials: Materials::default(),
            pairs: Pairs::default(),
            contact: ContactModel::default(),
            time_step: None,
            gate: Gate::default(),
            settle: Settle::default(),
            max_overlap: 0.05,
        }
    }
}

fn positive(field: &str, value: f64, unit: &str) -> Result<()> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(Error::config(
            field,
            format!("{value} must be a positive number of {unit}"),
        ))
    }
}

/// Checks that a tilt angle is within [0, 60] degrees.
pub fn validate_angle(field: &str, angle: f64) -> Result<()> {
    if angle.is_finite() && (0.0..=MAX_ANGLE_DEG).contains(&angle) {
        Ok(())
    } else {
        Err(Error::config(
            field,
            format!("angle {angle} must lie in [0, {MAX_ANGLE_DEG}] degrees (the paper uses 19, 24, 29)"),
        ))
    }
}

impl Scene {
    /// Reads a scene from a TOML file; unknown keys and bad values are errors naming the key.
    pub fn from_file(path: &Path) -> Result<Scene> {
        let text = crate::io::read_text(path)?;
        let scene: Scene = parse_toml(path, &text)?;
        scene
            .validate()
            .map_err(|e| locate_in_toml(path, &text, e))?;
        Ok(scene)
    }

    /// Checks every value is in range.
    pub fn validate(&self) -> Result<()> {
        validate_angle("angle", self.angle)?;
        positive("reservoir.length", self.reservoir.length, "metres")?;
        positive("reservoir.height", self.reservoir.height, "metres")?;
        positive("reservoir.width", self.reservoir.width, "metres")?;
        if !(self.downstream_length.is_finite() && self.downstream_length >= 0.0) {
            return Err(Error::config(
                "downstream_length",
                "must be a length >= 0 m",
            ));
        }
        positive("spheres.diameter", self.spheres.diameter, "metres")?;
        let d = self.spheres.diameter;
        if d * 2.0 > self.reservoir.width.min(self.reservoir.length) {
            return Err(Error::config(
                "spheres.diameter",
                "must be less than half the reservoir's width and length",
            ));
        }
        positive("spheres.total_mass", self.spheres.total_mass, "kilograms")?;
        if self.sphere_count() == 0 {
            return Err(Error::config("spheres.count", "the scene has no spheres"));
        }
        self.materials.sphere.validate("materials.sphere")?;
        self.materials.base.validate("materials.base")?;
        self.materials.wall.validate("materials.wall")?;
        self.pairs.sphere_sphere.validate("pairs.sphere_sphere")?;
        self.pairs.sphere_base.validate("pairs.sphere_base")?;
        self.pairs.sphere_wall.validate("pairs.sphere_wall")?;
        self.contact.validate()?;
        if let Some(dt) = self.time_step {
            positive("time_step", dt, "seconds")?;
            let tau = self.contact_table().shortest_contact_time();
            if dt > tau / 5.0 {
                return Err(Error::config(
                    "time_step",
                    format!("{dt} s is more than a fifth of the shortest contact duration {tau:.3e} s; use at most {:.3e} s", tau / 5.0),
                ));
            }
        }
        if !(self.max_overlap > 0.0 && self.max_overlap <= 0.5) {
            return Err(Error::config(
                "max_overlap",
                "must lie in (0, 0.5] (a fraction of the diameter)",
            ));
        }
        if let Some(v) = self.gate.lift_speed {
            positive("gate.lift_speed", v, "m/s")?;
        }
        let s = &self.settle;
        if !(s.pour_fraction > 0.05 && s.pour_fraction <= 0.35) {
            return Err(Error::config(
                "settle.pour_fraction",
                "must lie in (0.05, 0.35]",
            ));
        }
        if !(0.0..=0.5).contains(&s.level_margin) {
            return Err(Error::config("settle.level_margin", "must lie in [0, 0.5]"));
        }
        positive("settle.rest_speed", s.rest_speed, "m/s")?;
        positive("settle.max_time", s.max_time, "seconds")?;
        Ok(())
    }

    /// Radius of the spheres (m).
    pub fn radius(&self) -> f64 {
        0.5 * self.spheres.diameter
    }

    /// Mass of one sphere, rho pi D^3 / 6 (kg).
    pub fn sphere_mass(&self) -> f64 {
        self.materials.sphere.density * PI * self.spheres.diameter.powi(3) / 6.0
    }

    /// Number of spheres: `count`, or round(total_mass / m) (16 kg of 1.6 cm glass: 2937).
    pub fn sphere_count(&self) -> usize {
        self.spheres
            .count
            .unwrap_or_else(|| (self.spheres.total_mass / self.sphere_mass()).round() as usize)
    }

    /// Replaces the friction coefficients (f_ss, f_sb, f_sw) after checking their range.
    pub fn with_friction(mut self, friction: impl Into<Friction>) -> Result<Self> {
        let friction = friction.into();
        friction.validate("friction")?;
        self.pairs.set_friction(friction);
        Ok(self)
    }

    /// The derived contact constants.
    pub fn contact_table(&self) -> ContactTable {
        ContactTable::derive(
            &self.contact,
            &self.materials.sphere,
            &self.materials.base,
            &self.materials.wall,
            self.radius(),
            self.pairs.per_kind(),
        )
    }

    /// The time step: the configured one or tau_min / 25 (s).
    pub fn time_step(&self) -> f64 {
        self.time_step
            .unwrap_or_else(|| self.contact_table().shortest_contact_time() / STEPS_PER_CONTACT)
    }

    /// Gravity in the flume frame, g (sin theta, -cos theta, 0) (m/s^2).
    pub fn gravity(&self) -> [f64; 3] {
        let t = self.angle.to_radians();
        [GRAVITY * t.sin(), -GRAVITY * t.cos(), 0.0]
    }

    /// x of the end of the flume, where spheres are removed (m).
    pub fn flume_end(&self) -> f64 {
        self.reservoir.length + self.downstream_length
    }

    /// Engine settings for this scene (time step, gravity, removal past the flume end).
    pub fn engine_settings(&self) -> EngineSettings {
        let r = &self.reservoir;
        let margin = 4.0 * self.spheres.diameter;
        EngineSettings {
            time_step: self.time_step(),
            gravity: self.gravity(),
            keep_region: Some([
                [-margin, -margin, -margin],
                [self.flume_end(), 4.0 * r.height, r.width + margin],
            ]),
            max_overlap_fraction: self.max_overlap,
            ..Default::default()
        }
    }

    /// The walls: base (whole length), two sidewalls (whole length), rear wall and gate.
    /// `wall_height` is the height of the walls (m): the reservoir's, or more while pouring.
    pub fn walls(&self, wall_height: f64) -> Vec<Wall> {
        let r = &self.reservoir;
        let length = self.flume_end();
        let ex = Vector3::new(1.0, 0.0, 0.0);
        let ey = Vector3::new(0.0, 1.0, 0.0);
        let ez = Vector3::new(0.0, 0.0, 1.0);
        let w = r.width;
        let h = wall_height;
        vec![
            Wall::rectangle(
                "base",
                PairKind::SphereBase,
                Vector3::zeros(),
                ez * w,
                ex * length,
            ),
            Wall::rectangle(
                "sidewall z=0",
                PairKind::SphereWall,
                Vector3::zeros(),
                ex * length,
                ey * h,
            ),
            Wall::rectangle(
                "sidewall z=W",
                PairKind::SphereWall,
                ez * w,
                ey * h,
                ex * length,
            ),
            Wall::rectangle(
                "rear wall",
                PairKind::SphereWall,
                Vector3::zeros(),
                ey * h,
                ez * w,
            ),
            Wall::rectangle("gate", PairKind::SphereWall, ex * r.length, ez * w, ey * h),
        ]
    }

    /// Opens the gate of `walls` (from [`Scene::walls`]): removes it, or sets it lifting.
    pub fn open_gate(&self, walls: &mut [Wall]) {
        if let Some(gate) = walls.iter_mut().find(|w| w.name == "gate") {
            match self.gate.lift_speed {
                None => gate.active = false,
                Some(v) => gate.velocity = [0.0, v, 0.0],
            }
        }
    }
}

/// Parses TOML into `T`, turning errors into [`Error::Input`] with the line and key.
pub fn parse_toml<T: serde::de::DeserializeOwned>(path: &Path, text: &str) -> Result<T> {
    toml::from_str(text).map_err(|e| {
        let line = e
            .span()
            .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1)
            .unwrap_or(0);
        let message = e.message().to_string();
        let field = message
            .split('`')
            .nth(1)
            .filter(|_| message.contains("unknown field") || message.contains("missing field"))
            .map(str::to_string)
            .or_else(|| {
                toml_keys(text)
                    .find(|(l, _)| *l == line)
                    .map(|(_, key)| key)
            })
            .unwrap_or_else(|| "value".to_string());
        Error::input(path, line, field, message)
    })
}

/// A range or consistency error of a value read from the TOML file `path` (`text`): an
/// [`Error::Input`] at the line of the key it names (`reservoir.length` also matches
/// `[scene.reservoir] length`), or at line 0 when the key is not written in the file.
pub fn locate_in_toml(path: &Path, text: &str, e: Error) -> Error {
    match e {
        Error::Config { field, message } => {
            // the key itself, else the scene's in a calibration file, else any table's
            let (in_scene, suffix) = (format!("scene.{field}"), format!(".{field}"));
            let rank = |key: &str| match key {
                k if k == field => Some(0),
                k if k == in_scene => Some(1),
                k if k.ends_with(&suffix) => Some(2),
                _ => None,
            };
            let line = toml_keys(text)
                .filter_map(|(line, key)| Some((rank(&key)?, line)))
                .min()
                .map_or(0, |(_, line)| line);
            Error::input(path, line, field, message)
        }
        other => other,
    }
}

/// The keys written in a TOML text, as (1-based line of the key, dotted key): `a.b` for key
/// `b` of table `a` however it is written (`[a] b = 1`, `a.b = 1`, `a = { b = 1 }`), and
/// `t[k].b` for key `b` of the k-th table of an array of tables `[[t]]`. Read from the TOML
/// parser's spans, so a `#` or `=` inside a string cannot misplace a key; empty when the text
/// is not valid TOML (its parse error has a span of its own).
fn toml_keys(text: &str) -> impl Iterator<Item = (usize, String)> {
    use toml::de::{DeTable, DeValue};
    let line_of = |offset: usize| text[..offset.min(text.len())].matches('\n').count() + 1;
    fn walk(
        table: &DeTable<'_>,
        prefix: &str,
        line_of: &dyn Fn(usize) -> usize,
        keys: &mut Vec<(usize, String)>,
    ) {
        for (key, value) in table.iter() {
            let dotted = if prefix.is_empty() {
                key.get_ref().to_string()
            } else {
                format!("{prefix}.{}", key.get_ref())
            };
            keys.push((line_of(key.span().start), dotted.clone()));
            match value.get_ref() {
                DeValue::Table(inner) => walk(inner, &dotted, line_of, keys),
                DeValue::Array(items) => {
                    for (k, item) in items.iter().enumerate() {
                        if let DeValue::Table(inner) = item.get_ref() {
                            walk(inner, &format!("{dotted}[{k}]"), line_of, keys);
                        }
                    }
                }
                _ => {}
            }
        }
    }
    let mut keys = Vec::new();
    if let Ok(root) = DeTable::parse(text) {
        walk(root.get_ref(), "", &line_of, &mut keys);
    }
    keys.sort();
    keys.into_iter()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_scene_has_2937_spheres_and_2us_step() {
        let s = Scene::default();
        assert_eq!(s.sphere_count(), 2937);
        assert!((s.sphere_mass() - 5.447e-3).abs() < 1e-6);
        let dt = s.time_step();
        assert!(dt > 1.9e-6 && dt < 2.1e-6, "dt = {dt}");
    }

    #[test]
    fn walls_face_the_reservoir() {
        let s = Scene::default();
        let inside = [0.1, 0.1, 0.07];
        for w in s.walls(0.45) {
            assert!(w.plane_distance(inside) > 0.0, "{} faces away", w.name);
        }
    }

    #[test]
    fn keys_are_found_at_their_lines_however_they_are_written() {
        // a bracket and a hash inside strings, a dotted key, an inline table and an array of
        // tables: every key at its own line, with its table's name
        let text = "title = \"run [a # b\"\n[reservoir]\nlength = 0.3\nwall.x = 1\n\
                    gate = { lift_speed = 2 }\n[[targets]]\nangle = 19\n[[targets]]\n\
                    # a comment = 3\nangle = 24\n";
        let keys: Vec<(usize, String)> = toml_keys(text).collect();
        for (line, key) in [
            (1, "title"),
            (3, "reservoir.length"),
            (4, "reservoir.wall.x"),
            (5, "reservoir.gate.lift_speed"),
            (7, "targets[0].angle"),
            (10, "targets[1].angle"),
        ] {
            assert!(
                keys.contains(&(line, key.to_string())),
                "{key} at line {line} not in {keys:?}"
            );
        }
        assert!(!keys.iter().any(|(_, k)| k.contains("comment")), "{keys:?}");
        // a range error is placed at its key's line, past the bracket in the string
        let e = locate_in_toml(
            Path::new("s.toml"),
            text,
            Error::Config {
                field: "reservoir.length".into(),
                message: "too short".into(),
            },
        );
        assert!(e.to_string().contains("s.toml:3"), "{e}");
        assert_eq!(toml_keys("not = [toml").count(), 0);
    }

    #[test]
    fn unknown_keys_and_bad_values_are_named() {
        let p = Path::new("scene.toml");
        let e = parse_toml::<Scene>(p, "angle = 19\n[reservoir]\nlenght = 0.3\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("scene.toml:3") && e.contains("lenght"), "{e}");
        let s: Scene = parse_toml(p, "angle = 75\n").unwrap();
        let e = s.validate().unwrap_err().to_string();
        assert!(e.contains("angle") && e.contains("75"), "{e}");
        let s: Scene =
            parse_toml(p, "[pairs.sphere_base]\nrestitution = 0.8\nfriction = -1\n").unwrap();
        assert!(s
            .validate()
            .unwrap_err()
            .to_string()
            .contains("pairs.sphere_base.friction"));
    }
}
