//! Linear spring-dashpot contact constants derived from material data.
//!
//! One function per formula (PHYSICS.md, "Contact law"):
//! - [`hertz_contact_time`]: tau_H = 2.868 (m*^2 / (R* E*^2 v))^(1/5);
//! - [`spring_dashpot`]: k_n = m* (pi^2 + ln^2 e) / tau^2, c_n = -2 m* ln(e) / tau, the exact
//!   inverse of tau = pi / w_d and e = exp(-c_n tau / (2 m*)) for the damped oscillator
//!   m* d'' + c_n d' + k_n d = 0. The paper prints tau = pi sqrt(k_n (1 - c_n^2) / m*) and
//!   e = exp[sqrt(-pi c_n / (1 - c_n^2))]: both are typos (it writes c_n for the damping ratio);
//! - [`effective_modulus`]: 1/E* = (1 - nu1^2)/E1 + (1 - nu2^2)/E2 (the paper prints
//!   E / [2 (1 - nu)] for equal materials, a typo for E / [2 (1 - nu^2)]);
//! - [`mindlin_coefficient`]: k_t = 2 (3 G^2 (1 - nu) R~)^(1/3) / (2 - nu) |F_n|^(1/3) as in PFC3D's
//!   Hertz model (the paper omits R~ and writes |F_n1 + F_n1| for the current normal force).
//!
//! Normal-force convention: **not clipped**. The normal force k_n d_n + c_n u_n is applied as it
//! is while the spheres overlap, so a small attractive force can act just before separation and
//! the contact ends at zero overlap; e and tau then follow the formulas above exactly. The
//! Coulomb limit and the Mindlin stiffness use the normal force clipped at zero.
//!
//! Constants are derived for the nominal sphere of the scene (all spheres share them, also in a
//! polydisperse packing).

use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Prefactor of the Hertz contact duration, 2.868 (Johnson, Contact Mechanics, eq. 11.24).
pub const HERTZ_TIME_PREFACTOR: f64 = 2.868;

/// An isotropic elastic material.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Material {
    /// Young's modulus E (Pa).
    pub youngs_modulus: f64,
    /// Poisson's ratio nu (-).
    pub poisson_ratio: f64,
    /// Density (kg/m^3).
    pub density: f64,
}

impl Material {
    /// Soda-lime glass: E = 63 GPa, nu = 0.22, 2540 kg/m^3 (PHYSICS.md, the paper's spheres).
    pub const GLASS: Material = Material {
        youngs_modulus: 63e9,
        poisson_ratio: 0.22,
        density: 2540.0,
    };
    /// Aluminium: E = 70 GPa, nu = 0.33, 2700 kg/m^3 (PHYSICS.md).
    pub const ALUMINIUM: Material = Material {
        youngs_modulus: 70e9,
        poisson_ratio: 0.33,
        density: 2700.0,
    };

    /// Shear modulus G = E / (2 (1 + nu)) (Pa).
    pub fn shear_modulus(&self) -> f64 {
        self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio))
    }

    /// Checks the values are physical; `name` prefixes the field names in errors.
    pub fn validate(&self, name: &str) -> crate::Result<()> {
        let field = |f: &str| format!("{name}.{f}");
        if !(self.youngs_modulus.is_finite() && self.youngs_modulus > 0.0) {
            return Err(crate::Error::config(
                field("youngs_modulus"),
                "must be a positive number of pascals",
            ));
        }
        if !(self.poisson_ratio > -1.0 && self.poisson_ratio < 0.5) {
            return Err(crate::Error::config(
                field("poisson_ratio"),
                "must lie in (-1, 0.5)",
            ));
        }
        if !(self.density.is_finite() && self.density > 0.0) {
            return Err(crate::Error::config(
                field("density"),
                "must be a positive number of kg/m^3",
            ));
        }
        Ok(())
    }
}

/// The three kinds of contact, each with its own restitution and friction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PairKind {
    /// Sphere against sphere.
    SphereSphere,
    /// Sphere against the flume base.
    SphereBase,
    /// Sphere against a sidewall, the rear wall or the gate.
    SphereWall,
}

impl PairKind {
    /// All kinds, in the order f_ss, f_sb, f_sw.
    pub const ALL: [PairKind; 3] = [
        PairKind::SphereSphere,
        PairKind::SphereBase,
        PairKind::SphereWall,
    ];

    /// Index 0, 1, 2 in [`PairKind::ALL`] order.
    pub fn index(self) -> usize {
        self as usize
    }

    /// Short name used in reports and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            PairKind::SphereSphere => "sphere_sphere",
            PairKind::SphereBase => "sphere_base",
            PairKind::SphereWall => "sphere_wall",
        }
    }
}

/// One value per pair kind, indexed by [`PairKind`] (`values[PairKind::SphereBase]`), in the
/// order sphere-sphere, sphere-base, sphere-wall; serialised as that array.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(transparent)]
pub struct PerKind<T>(pub [T; 3]);

impl<T> PerKind<T> {
    /// The values for sphere-sphere, sphere-base and sphere-wall contacts.
    pub const fn new(sphere_sphere: T, sphere_base: T, sphere_wall: T) -> Self {
        PerKind([sphere_sphere, sphere_base, sphere_wall])
    }

    /// Applies `f` to each value, in [`PairKind::ALL`] order.
    pub fn map<U>(self, f: impl FnMut(T) -> U) -> PerKind<U> {
        PerKind(self.0.map(f))
    }

    /// Each kind with its value, in [`PairKind::ALL`] order.
    pub fn iter(&self) -> impl Iterator<Item = (PairKind, &T)> {
        PairKind::ALL.into_iter().zip(self.0.iter())
    }

    /// Each kind with its value, mutably.
    pub fn iter_mut(&mut self) -> impl Iterator<Item = (PairKind, &mut T)> {
        PairKind::ALL.into_iter().zip(self.0.iter_mut())
    }

    /// The values in [`PairKind::ALL`] order.
    pub fn values(&self) -> impl Iterator<Item = &T> {
        self.0.iter()
    }
}

impl<T> std::ops::Index<PairKind> for PerKind<T> {
    type Output = T;
    fn index(&self, kind: PairKind) -> &T {
        &self.0[kind.index()]
    }
}

impl<T> std::ops::IndexMut<PairKind> for PerKind<T> {
    fn index_mut(&mut self, kind: PairKind) -> &mut T {
        &mut self.0[kind.index()]
    }
}

impl<T> From<[T; 3]> for PerKind<T> {
    fn from(values: [T; 3]) -> Self {
        PerKind(values)
    }
}

impl<T> From<PerKind<T>> for [T; 3] {
    fn from(values: PerKind<T>) -> Self {
        values.0
    }
}

/// The friction coefficients (f_ss, f_sb, f_sw) of the three pair kinds (-).
pub type Friction = PerKind<f64>;

impl Friction {
    /// Checks each coefficient with [`validate_friction`]; `field` prefixes the field names,
    /// as in `field.sphere_base`.
    pub fn validate(&self, field: &str) -> crate::Result<()> {
        for (kind, f) in self.iter() {
            validate_friction(&format!("{field}.{}", kind.name()), *f)?;
        }
        Ok(())
    }
}

impl std::fmt::Display for PerKind<f64> {
    /// `f_ss = 0.25, f_sb = 0.2, f_sw = 0.1`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let [ss, sb, sw] = self.0;
        write!(f, "f_ss = {ss}, f_sb = {sb}, f_sw = {sw}")
    }
}

impl std::str::FromStr for PerKind<f64> {
    type Err = crate::Error;

    /// Parses `f_ss,f_sb,f_sw`, each a friction coefficient in [0, [`MAX_FRICTION`]]; errors
    /// name `--friction` and the kind.
    fn from_str(text: &str) -> crate::Result<Self> {
        let parts: Vec<&str> = text.split(',').map(str::trim).collect();
        if parts.len() != 3 {
            return Err(crate::Error::config(
                "--friction",
                format!("`{text}` must be three numbers f_ss,f_sb,f_sw"),
            ));
        }
        let mut f = PerKind([0.0; 3]);
        for (kind, p) in PairKind::ALL.into_iter().zip(parts) {
            let field = format!("--friction ({})", kind.name());
            f[kind] = p
                .parse()
                .map_err(|_| crate::Error::config(&field, format!("`{p}` is not a number")))?;
            validate_friction(&field, f[kind])?;
        }
        Ok(f)
    }
}

/// How the tangential spring stiffness is set.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "model", rename_all = "snake_case", deny_unknown_fields)]
pub enum TangentialStiffness {
    /// Mindlin: k_t = c |F_n|^(1/3) with c from [`mindlin_coefficient`] (the paper's choice).
    Mindlin,
    /// A fixed fraction of k_n (2/7 is common in other DEM codes, e.g. the LAMMPS peer).
    Ratio {
        /// k_t / k_n (-).
        ratio: f64,
    },
}

/// Settings of the contact law that are not per pair kind.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ContactModel {
    /// Characteristic impact speed v in the Hertz contact time (m/s).
    pub impact_speed: f64,
    /// Tangential stiffness model.
    pub tangential: TangentialStiffness,
    /// Tangential dashpot as a fraction of the normal one, c_t = ratio c_n (-); 0 = none.
    pub tangential_damping_ratio: f64,
}

impl Default for ContactModel {
    fn default() -> Self {
        ContactModel {
            impact_speed: 1.0,
            tangential: TangentialStiffness::Mindlin,
            tangential_damping_ratio: 0.0,
        }
    }
}

impl ContactModel {
    /// Checks the settings are in range.
    pub fn validate(&self) -> crate::Result<()> {
        if !(self.impact_speed.is_finite() && self.impact_speed > 0.0) {
            return Err(crate::Error::config(
                "contact.impact_speed",
                "must be a positive speed in m/s",
            ));
        }
        if let TangentialStiffness::Ratio { ratio } = self.tangential {
            if !(ratio.is_finite() && ratio > 0.0 && ratio <= 10.0) {
                return Err(crate::Error::config(
                    "contact.tangential.ratio",
                    "must lie in (0, 10]",
                ));
            }
        }
        if !(self.tangential_damping_ratio.is_finite()
            && (0.0..=10.0).contains(&self.tangential_damping_ratio))
        {
            return Err(crate::Error::config(
                "contact.tangential_damping_ratio",
                "must lie in [0, 10]",
            ));
        }
        Ok(())
    }
}

/// Effective mass m* = m1 m2 / (m1 + m2) (kg); `None` for an immovable wall gives m1.
pub fn effective_mass(m1: f64, m2: Option<f64>) -> f64 {
    match m2 {
        Some(m2) => m1 * m2 / (m1 + m2),
        None => m1,
    }
}

/// Hertz effective radius R* = R1 R2 / (R1 + R2) (m); a flat wall (`None`) gives R1.
pub fn effective_radius(r1: f64, r2: Option<f64>) -> f64 {
    match r2 {
        Some(r2) => r1 * r2 / (r1 + r2),
        None => r1,
    }
}

/// Effective modulus E* from 1/E* = (1 - nu1^2)/E1 + (1 - nu2^2)/E2 (Pa).
pub fn effective_modulus(a: &Material, b: &Material) -> f64 {
    1.0 / ((1.0 - a.poisson_ratio.powi(2)) / a.youngs_modulus
        + (1.0 - b.poisson_ratio.powi(2)) / b.youngs_modulus)
}

/// Hertz contact duration tau_H = 2.868 (m*^2 / (R* E*^2 v))^(1/5) (s), impact speed v (m/s).
pub fn hertz_contact_time(
    effective_mass: f64,
    effective_radius: f64,
    effective_modulus: f64,
    impact_speed: f64,
) -> f64 {
    HERTZ_TIME_PREFACTOR
        * (effective_mass.powi(2) / (effective_radius * effective_modulus.powi(2) * impact_speed))
            .powf(0.2)
}

/// Normal spring k_n (N/m) and dashpot c_n (N s/m) giving contact duration `contact_time` (s)
/// and restitution `restitution` for effective mass `effective_mass` (kg).
pub fn spring_dashpot(effective_mass: f64, contact_time: f64, restitution: f64) -> (f64, f64) {
    let ln_e = restitution.ln();
    let stiffness = effective_mass * (PI * PI + ln_e * ln_e) / contact_time.powi(2);
    let damping = -2.0 * effective_mass * ln_e / contact_time;
    (stiffness, damping)
}

/// Damping ratio zeta = c_n / (2 sqrt(m* k_n)) (-).
pub fn damping_ratio(effective_mass: f64, stiffness: f64, damping: f64) -> f64 {
    damping / (2.0 * (effective_mass * stiffness).sqrt())
}

/// Contact duration tau = pi / w_d of the damped oscillator (s); infinite if overdamped.
pub fn oscillator_contact_time(effective_mass: f64, stiffness: f64, damping: f64) -> f64 {
    let zeta = damping_ratio(effective_mass, stiffness, damping);
    if zeta >= 1.0 {
        return f64::INFINITY;
    }
    PI / ((stiffness / effective_mass).sqrt() * (1.0 - zeta * zeta).sqrt())
}

/// Restitution e = exp(-pi zeta / sqrt(1 - zeta^2)) of the damped oscillator (-).
pub fn oscillator_restitution(effective_mass: f64, stiffness: f64, damping: f64) -> f64 {
    let zeta = damping_ratio(effective_mass, stiffness, damping);
    if zeta >= 1.0 {
        return 0.0;
    }
    (-PI * zeta / (1.0 - zeta * zeta).sqrt()).exp()
}

/// Mindlin coefficient c in k_t = c |F_n|^(1/3) (N^(2/3)/m):
/// c = 2 (3 G^2 (1 - nu) R~)^(1/3) / (2 - nu), with R~ = 2 R1 R2/(R1 + R2) for two spheres and
/// R~ = R_ball against a wall (`None`), G and nu the pair's averaged shear modulus and Poisson
/// ratio (PFC3D Hertz model; PHYSICS.md).
pub fn mindlin_coefficient(a: &Material, b: &Material, r1: f64, r2: Option<f64>) -> f64 {
    let shear = 0.5 * (a.shear_modulus() + b.shear_modulus());
    let nu = 0.5 * (a.poisson_ratio + b.poisson_ratio);
    let radius = match r2 {
        Some(r2) => 2.0 * r1 * r2 / (r1 + r2),
        None => r1,
    };
    2.0 * (3.0 * shear * shear * (1.0 - nu) * radius).cbrt() / (2.0 - nu)
}

/// Restitution and friction of one pair kind: the user's inputs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PairInput {
    /// Normal restitution coefficient e (-), in (0, 1].
    pub restitution: f64,
    /// Coulomb friction coefficient f (-), in [0, 2].
    pub friction: f64,
}

/// Largest friction coefficient accepted anywhere (-).
pub const MAX_FRICTION: f64 = 2.0;

/// Checks that a friction coefficient is in [0, [`MAX_FRICTION`]].
pub fn validate_friction(field: &str, friction: f64) -> crate::Result<()> {
    if !(friction.is_finite() && (0.0..=MAX_FRICTION).contains(&friction)) {
        return Err(crate::Error::config(
            field,
            format!("friction coefficient {friction} must lie in [0, {MAX_FRICTION}]"),
        ));
    }
    Ok(())
}

impl PairInput {
    /// Checks e in (0, 1] and f in [0, 2]; `name` prefixes the field names.
    pub fn validate(&self, name: &str) -> crate::Result<()> {
        if !(self.restitution > 0.0 && self.restitution <= 1.0) {
            return Err(crate::Error::config(
                format!("{name}.restitution"),
                format!("{} must lie in (0, 1]", self.restitution),
            ));
        }
        validate_friction(&format!("{name}.friction"), self.friction)
    }
}

/// The derived constants of one pair kind, as the force kernel uses them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PairParams {
    /// Which pair kind.
    pub kind: PairKind,
    /// Effective mass m* (kg).
    pub effective_mass: f64,
    /// Hertz contact duration at the impact speed, the target of k_n and c_n (s).
    pub contact_time: f64,
    /// Normal restitution e (-).
    pub restitution: f64,
    /// Normal spring k_n (N/m).
    pub normal_stiffness: f64,
    /// Normal dashpot c_n (N s/m).
    pub normal_damping: f64,
    /// Damping ratio zeta (-).
    pub damping_ratio: f64,
    /// Mindlin coefficient c in k_t = c |F_n|^(1/3) (N^(2/3)/m); 0 when a fixed ratio is used.
    pub mindlin_coefficient: f64,
    /// Fixed k_t (N/m) when the ratio model is used; 0 for Mindlin.
    pub fixed_tangential_stiffness: f64,
    /// Tangential dashpot c_t (N s/m).
    pub tangential_damping: f64,
    /// Coulomb friction coefficient f (-).
    pub friction: f64,
}

impl PairParams {
    /// Derives the constants for a sphere (radius `radius` m, material `sphere`) against a
    /// partner of material `other`: another equal sphere (`partner_is_sphere`) or a wall.
    pub fn derive(
        kind: PairKind,
        model: &ContactModel,
        sphere: &Material,
        other: &Material,
        radius: f64,
        input: &PairInput,
    ) -> Self {
        let mass = sphere.density * 4.0 / 3.0 * PI * radius.powi(3);
        let partner = (kind == PairKind::SphereSphere).then_some(());
        let effective_mass = effective_mass(mass, partner.map(|_| mass));
        let effective_r = effective_radius(radius, partner.map(|_| radius));
        let modulus = effective_modulus(sphere, other);
        let contact_time =
            hertz_contact_time(effective_mass, effective_r, modulus, model.impact_speed);
        let (k_n, c_n) = spring_dashpot(effective_mass, contact_time, input.restitution);
        let (mindlin, fixed) = match model.tangential {
            TangentialStiffness::Mindlin => (
                mindlin_coefficient(sphere, other, radius, partner.map(|_| radius)),
                0.0,
            ),
            TangentialStiffness::Ratio { ratio } => (0.0, ratio * k_n),
        };
        PairParams {
            kind,
            effective_mass,
            contact_time,
            restitution: input.restitution,
            normal_stiffness: k_n,
            normal_damping: c_n,
            damping_ratio: damping_ratio(effective_mass, k_n, c_n),
            mindlin_coefficient: mindlin,
            fixed_tangential_stiffness: fixed,
            tangential_damping: model.tangential_damping_ratio * c_n,
            friction: input.friction,
        }
    }

    /// Tangential stiffness k_t (N/m) at normal force `normal_force` (N, clipped at zero).
    #[inline]
    pub fn tangential_stiffness(&self, normal_force: f64) -> f64 {
        if self.mindlin_coefficient > 0.0 {
            self.mindlin_coefficient * fast_cbrt(normal_force.max(0.0))
        } else {
            self.fixed_tangential_stiffness
        }
    }

    /// Largest stable time step estimate, tau / 10 (s); flumecal's default step is tau_min / 25.
    pub fn max_stable_time_step(&self) -> f64 {
        // The undamped critical step of a linear spring is 2/w0 = (2/pi) tau; DEM practice keeps
        // well below it so each contact is resolved by many steps.
        self.contact_time / 10.0
    }
}

/// Cube root of `x` to a relative error below 1e-14 (checked against `f64::cbrt` in the tests),
/// about three times cheaper than `f64::cbrt`: an exponent-splitting bit-hack first guess
/// (relative error under 3.2 %) refined by two Halley steps y <- y (y^3 + 2x) / (2y^3 + x),
/// each cubing the error. Zero, subnormal, infinite and NaN inputs go to `f64::cbrt`.
#[inline(always)]
pub fn fast_cbrt(x: f64) -> f64 {
    if !(f64::MIN_POSITIVE..=f64::MAX).contains(&x) {
        return x.cbrt();
    }
    let mut y = cbrt_guess(x);
    for _ in 0..2 {
        let y3 = y * y * y;
        y *= (y3 + 2.0 * x) / (2.0 * y3 + x);
    }
    y
}

/// Added to a third of the bit pattern in [`cbrt_guess`] (W. Kahan's cube-root bit trick).
pub const CBRT_MAGIC: u64 = 0x2A9F_7893_782D_A1CE;

/// First guess of the cube root of a positive normal `x`: a third of its bit pattern (rounded
/// to the nearest integer) plus [`CBRT_MAGIC`] (relative error under 3.2 %). The third is
/// taken in floating point on the top bits n = bits >> 11 (exact conversions through 2^52), as
/// n * fl(1/3) rounded to an integer through 2^52: a multiplication, shorter than a division
/// in the kernel's dependency chain. For x < 2^513 (n < 1.5 * 2^51, every force this code
/// meets) it equals the correctly rounded n / 3: fl(1/3) is low by 2^-54 of itself, so the
/// product is low by under n / 3 * 2^-54 < 1/16 before its own rounding (half an ulp, at most
/// 1/16 below 2^50), an error under 1/8, while n / 3 (a whole number and 0, 1/3 or 2/3) lies
/// at least 1/6 from the nearest half-integer. Above, the two may
/// differ by one (a test checks both claims), which moves the guess by 2^-41 of itself. The
/// vector kernel (`engine::lanes`) computes the same bits with the same operations.
#[inline(always)]
pub fn cbrt_guess(x: f64) -> f64 {
    const TWO52: f64 = 4_503_599_627_370_496.0;
    let high = x.to_bits() >> 11;
    let as_float = f64::from_bits(high | TWO52.to_bits()) - TWO52;
    let third = as_float * (1.0 / 3.0) + TWO52;
    let q = third.to_bits().wrapping_sub(TWO52.to_bits());
    f64::from_bits((q << 11).wrapping_add(CBRT_MAGIC))
}

/// The derived constants of all three pair kinds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ContactTable {
    /// sphere-sphere, sphere-base, sphere-wall.
    pub kinds: PerKind<PairParams>,
}

impl ContactTable {
    /// Derives all three kinds for spheres of radius `radius` (m) and material `sphere`
    /// against each other, a base of material `base` and walls of material `wall`;
    /// `inputs` in the order sphere-sphere, sphere-base, sphere-wall.
    pub fn derive(
        model: &ContactModel,
        sphere: &Material,
        base: &Material,
        wall: &Material,
        radius: f64,
        inputs: impl Into<PerKind<PairInput>>,
    ) -> Self {
        let inputs = inputs.into();
        let partner = PerKind::new(sphere, base, wall);
        let kinds = PerKind(PairKind::ALL).map(|kind| {
            PairParams::derive(kind, model, sphere, partner[kind], radius, &inputs[kind])
        });
        ContactTable { kinds }
    }

    /// The constants of one kind.
    pub fn get(&self, kind: PairKind) -> &PairParams {
        &self.kinds[kind]
    }

    /// Shortest contact duration over the kinds (s).
    pub fn shortest_contact_time(&self) -> f64 {
        self.kinds
            .values()
            .map(|p| p.contact_time)
            .fold(f64::INFINITY, f64::min)
    }

    /// Replaces the three friction coefficients (f_ss, f_sb, f_sw).
    pub fn with_friction(mut self, friction: impl Into<Friction>) -> Self {
        let friction = friction.into();
        for (kind, p) in self.kinds.iter_mut() {
            p.friction = friction[kind];
        }
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn per_kind_values_are_indexed_by_kind_and_written_as_an_array() {
        let f: Friction = "0.25, 0.2,0.1".parse().unwrap();
        assert_eq!(f[PairKind::SphereSphere], 0.25);
        assert_eq!(f[PairKind::SphereBase], 0.2);
        assert_eq!(f[PairKind::SphereWall], 0.1);
        assert_eq!(f.to_string(), "f_ss = 0.25, f_sb = 0.2, f_sw = 0.1");
        // JSON (report.json, the API) keeps the array [f_ss, f_sb, f_sw]
        let json = serde_json::to_string(&f).unwrap();
        assert_eq!(json, "[0.25,0.2,0.1]");
        assert_eq!(serde_json::from_str::<Friction>(&json).unwrap(), f);
        // errors name the option and, for a value, the kind
        let e = "0.25,0.2".parse::<Friction>().unwrap_err().to_string();
        assert!(
            e.contains("--friction") && e.contains("three numbers"),
            "{e}"
        );
        let e = "0.25,x,0.1".parse::<Friction>().unwrap_err().to_string();
        assert!(
            e.contains("sphere_base") && e.contains("not a number"),
            "{e}"
        );
        let e = "0.25,0.2,2.5".parse::<Friction>().unwrap_err().to_string();
        assert!(e.contains("sphere_wall") && e.contains("[0, 2]"), "{e}");
        let e = f.map(|v| -v).validate("bounds").unwrap_err().to_string();
        assert!(e.contains("bounds.sphere_sphere"), "{e}");
    }

    #[test]
    fn physics_md_example_glass_tau_50us() {
        // PHYSICS.md: glass-glass, e = 0.9, tau = 50 us gives k_n = 1.08e7 N/m, c_n = 11.5 N s/m.
        let mass = 2540.0 * PI * 0.016f64.powi(3) / 6.0;
        let (k, c) = spring_dashpot(mass / 2.0, 50e-6, 0.9);
        assert!((k / 1.0764e7 - 1.0).abs() < 1e-3, "k_n = {k}");
        assert!((c / 11.48 - 1.0).abs() < 2e-3, "c_n = {c}");
        // and the inverse: the oscillator gives back e and tau to round-off
        assert!((oscillator_restitution(mass / 2.0, k, c) - 0.9).abs() < 1e-12);
        assert!((oscillator_contact_time(mass / 2.0, k, c) / 50e-6 - 1.0).abs() < 1e-12);
    }

    #[test]
    fn hertz_time_matches_lammps_peer() {
        // ../shared/peers/lammps/params.py: glass pair at 1 m/s gives t_H = 5.05e-5 s and
        // k_n = 1.05515e7 N/m with e = 0.9.
        let glass = Material::GLASS;
        let input = PairInput {
            restitution: 0.9,
            friction: 0.3,
        };
        let p = PairParams::derive(
            PairKind::SphereSphere,
            &ContactModel::default(),
            &glass,
            &glass,
            0.008,
            &input,
        );
        assert!(
            (p.contact_time / 5.05e-5 - 1.0).abs() < 2e-3,
            "{}",
            p.contact_time
        );
        assert!((p.normal_stiffness / 1.05515e7 - 1.0).abs() < 2e-3);
    }

    #[test]
    fn fast_cbrt_matches_cbrt_to_1e14() {
        let mut worst: f64 = 0.0;
        let mut x = 1e-300f64;
        while x < 1e300 {
            for m in [1.0, 1.1, 1.37, 2.0, 2.5, 3.3, 4.9, 7.77] {
                let v = x * m;
                let rel = (fast_cbrt(v) / v.cbrt() - 1.0).abs();
                worst = worst.max(rel);
            }
            x *= 9.7;
        }
        assert!(worst < 1e-14, "relative error {worst}");
        for v in [0.0, -0.0, 1e-310, f64::INFINITY] {
            assert_eq!(fast_cbrt(v).to_bits(), v.cbrt().to_bits());
        }
        assert!(fast_cbrt(f64::NAN).is_nan());
        // the lane versions agree bit for bit, special values included
        use crate::engine::lanes::{cbrt, Lanes, Portable, LANES};
        let xs = [
            0.0,
            -0.0,
            1e-310,
            3.7,
            1e300,
            f64::INFINITY,
            -2.0,
            0.125,
            17.0,
            1e-3,
            2.5,
            8.0,
            f64::NAN,
            7e-5,
            123.4,
            1.0,
        ];
        for chunk in xs.chunks(LANES) {
            let lanes: [f64; LANES] = chunk.try_into().unwrap();
            let y = cbrt(Portable(lanes)).to_array();
            for l in 0..LANES {
                assert_eq!(
                    y[l].to_bits(),
                    fast_cbrt(lanes[l]).to_bits(),
                    "x = {}",
                    lanes[l]
                );
            }
        }
    }

    #[test]
    fn cbrt_guess_third_by_multiplication_is_the_rounded_third_below_2_pow_513() {
        const TWO52: f64 = 4_503_599_627_370_496.0;
        let third = |n: u64| (n as f64 * (1.0 / 3.0) + TWO52).to_bits() - TWO52.to_bits();
        let exact = |n: u64| (n + 1) / 3; // n / 3 rounded to nearest (never a tie)
        let mut rng = crate::rng::SplitMix64::new(11);
        let mut above = 0;
        for exponent in 1u64..2047 {
            for k in 0..2000u64 {
                let mantissa = match k {
                    0..=99 => k,
                    100..=199 => (1 << 52) - 1 - (k - 100),
                    _ => (rng.uniform() * (1u64 << 52) as f64) as u64,
                };
                let n = ((exponent << 52) | mantissa) >> 11;
                if exponent < 1536 {
                    assert_eq!(third(n), exact(n), "exponent {exponent}, n = {n}");
                } else {
                    above += (third(n) != exact(n)) as usize;
                }
            }
        }
        // the bound is needed: above 2^513 the product rounds the other way now and then
        assert!(above > 0);
    }

    #[test]
    fn effective_modulus_of_equal_materials() {
        let g = Material::GLASS;
        let expect = g.youngs_modulus / (2.0 * (1.0 - g.poisson_ratio.powi(2)));
        assert!((effective_modulus(&g, &g) / expect - 1.0).abs() < 1e-14);
    }

    #[test]
    fn mindlin_for_equal_spheres_uses_their_radius() {
        let g = Material::GLASS;
        let c = mindlin_coefficient(&g, &g, 0.008, Some(0.008));
        let gs = g.shear_modulus();
        let nu = g.poisson_ratio;
        let expect = 2.0 * (3.0 * gs * gs * (1.0 - nu) * 0.008).cbrt() / (2.0 - nu);
        assert!((c / expect - 1.0).abs() < 1e-14);
        // against a wall R~ = R_ball: same value for the same materials
        assert!((mindlin_coefficient(&g, &g, 0.008, None) / expect - 1.0).abs() < 1e-14);
    }
}
