//! Material parameters and the moduli derived from them (docs/model.md §5).

use crate::error::{Error, Result};

/// The stiffest material accepted, Pa: five times diamond. Beyond it the
/// derived moduli of a nearly incompressible ν overflow to infinity.
pub const MAX_YOUNGS_MODULUS: f64 = 5e12;

/// A homogeneous, linear-elastic soft material and the object's mass.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Material {
    /// Young's modulus `E`, Pa. Soft tissue is 1-30 kPa; the paper used 67-100 Pa.
    pub youngs_modulus: f64,
    /// Poisson's ratio `nu`, dimensionless, in (-1, 0.5). Breast tissue: 0.45-0.49.
    pub poisson_ratio: f64,
    /// Total mass `M` of the object, kg.
    pub mass: f64,
    /// Skin membrane stiffness `E_s h_s` (modulus times thickness), N/m; 0 for no skin.
    pub skin_stiffness: f64,
}

impl Material {
    pub fn new(youngs_modulus: f64, poisson_ratio: f64, mass: f64) -> Result<Self> {
        let m = Material { youngs_modulus, poisson_ratio, mass, skin_stiffness: 0.0 };
        m.validate()?;
        Ok(m)
    }

    pub fn with_skin(mut self, skin_stiffness: f64) -> Result<Self> {
        self.skin_stiffness = skin_stiffness;
        self.validate()?;
        Ok(self)
    }

    pub fn validate(&self) -> Result<()> {
        let Material { youngs_modulus: e, poisson_ratio: nu, mass, skin_stiffness: s } = *self;
        if !(e.is_finite() && e > 0.0 && e <= MAX_YOUNGS_MODULUS) {
            return Err(Error::Material(format!(
                "Young's modulus E = {e} Pa must be positive and at most {MAX_YOUNGS_MODULUS:e} Pa \
                 (soft tissue: 1e3-3e4 Pa; steel 2e11 Pa)"
            )));
        }
        if !nu.is_finite() || nu <= -1.0 || nu >= 0.5 {
            return Err(Error::Material(format!(
                "Poisson's ratio nu = {nu} must lie in (-1, 0.5): at 0.5 the bulk modulus is infinite; \
                 use nu <= 0.499 for nearly incompressible tissue"
            )));
        }
        if !(mass.is_finite() && mass > 0.0) {
            return Err(Error::Material(format!("mass = {mass} kg must be a positive finite number")));
        }
        if !(s.is_finite() && s >= 0.0) {
            return Err(Error::Material(format!(
                "skin stiffness E_s*h_s = {s} N/m must be finite and >= 0 (0 means no skin)"
            )));
        }
        Ok(())
    }

    /// Shear modulus `G = E / (2 (1 + nu))`, Pa (§5.1).
    pub fn shear_modulus(&self) -> f64 {
        self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio))
    }

    /// Bulk modulus `B = E / (3 (1 - 2 nu))`, Pa (§5.1).
    pub fn bulk_modulus(&self) -> f64 {
        self.youngs_modulus / (3.0 * (1.0 - 2.0 * self.poisson_ratio))
    }

    /// Confined (P-wave) modulus `B + 4G/3`, Pa (§5.1).
    pub fn confined_modulus(&self) -> f64 {
        self.bulk_modulus() + 4.0 * self.shear_modulus() / 3.0
    }
}
