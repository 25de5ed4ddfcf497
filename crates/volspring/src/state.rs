//! The mutable simulation state, like `mjData`: what a step reads and
//! writes, and the scratch it needs, sized once so that a step allocates
//! nothing.

use crate::error::{Error, Result};
use crate::geometry::Vec3;
use crate::linear::{BlockMatrix, Cholesky};
use crate::model::Model;

/// Positions, velocities, time, loads, and the solver's scratch.
pub struct State {
    /// Current positions `x_i`, m, shape (n,).
    pub positions: Vec<Vec3>,
    /// Current velocities `v_i`, m/s, shape (n,).
    pub velocities: Vec<Vec3>,
    /// Simulated time, s.
    pub time: f64,
    /// External nodal forces, N, shape (n,); held until changed.
    pub external_force: Vec<Vec3>,
    /// Bulk-force weights `w_i` (docs/model.md §6-§7), sum to n.
    pub weights: Vec<f64>,
    /// Enclosed volume after the last force evaluation, m³.
    pub volume: f64,
    /// Newton iterations used by the last step.
    pub last_iterations: usize,
    /// The rigid tool and the contact forces of the last step (§14).
    pub contact: crate::contact::Contact,
    pub(crate) scratch: Scratch,
}

pub(crate) struct Scratch {
    pub force: Vec<Vec3>,
    pub grad: Vec<Vec3>,
    pub x_prev: Vec<Vec3>,
    pub v_tmp: Vec<Vec3>,
    pub rhs: Vec<f64>,
    pub bulk_u: Vec<f64>,
    pub bulk_v: Vec<f64>,
    pub matrix: BlockMatrix,
    pub cholesky: Cholesky,
    /// Inverted 3×3 diagonal blocks for PCG, (n,) row-major.
    pub precond: Vec<[f64; 9]>,
    pub cg: crate::linear::CgScratch,
    /// The time step the frozen matrix was factored for (0 = none).
    pub frozen_dt: f64,
    /// Whether the factor currently holds the frozen matrix.
    pub frozen_valid: bool,
    /// Frozen mode: `S⁻¹u₀` for the rest-gradient rank-one (§8.3), valid
    /// until the weights or the matrix change.
    pub bulk_cache_valid: bool,
    pub bulk_vz: f64,
    /// How many times the cached rank-one was rebuilt (a second solve).
    pub bulk_refreshes: u64,
    /// Counts changes of the solved system (factorisations and rank-one
    /// refreshes): cached contact columns are valid for one value (§14).
    pub system_generation: u64,
    /// Contact column solves made so far (§14).
    pub contact_solves: u64,
    /// Counts factorisations only: the contact's cached columns `S⁻¹ e`
    /// hold for one (the bulk rank-one is applied to them on the fly, §14).
    pub factor_generation: u64,
    /// `S⁻¹ v` of the bulk rank-one (§8.2; 3n), for the contact's
    /// correction of its columns, and the `system_generation` it is for.
    pub bulk_sv: Vec<f64>,
    pub bulk_sv_generation: u64,
    /// The contact's full columns when the solver has no factor paths (§14).
    pub contact_columns: crate::contact::ColumnStore,
}

impl State {
    /// The rest state of `model`: positions at rest, at rest, t = 0.
    pub fn new(model: &Model) -> Result<Self> {
        let n = model.n_nodes();
        let matrix = BlockMatrix::new(&model.coupled_nodes(), &model.fixed_dof);
        let cholesky = Cholesky::new(&matrix, model.rest_positions())?;
        Ok(State {
            positions: model.rest_positions().to_vec(),
            velocities: vec![Vec3::zeros(); n],
            time: 0.0,
            external_force: vec![Vec3::zeros(); n],
            weights: vec![1.0; n],
            volume: model.rest_volume,
            last_iterations: 0,
            contact: Default::default(),
            scratch: Scratch {
                force: vec![Vec3::zeros(); n],
                grad: vec![Vec3::zeros(); n],
                x_prev: vec![Vec3::zeros(); n],
                v_tmp: vec![Vec3::zeros(); n],
                rhs: vec![0.0; 3 * n],
                bulk_u: vec![0.0; 3 * n],
                bulk_v: vec![0.0; 3 * n],
                matrix,
                cholesky,
                precond: vec![[0.0; 9]; n],
                cg: crate::linear::CgScratch::new(3 * n),
                frozen_dt: 0.0,
                frozen_valid: false,
                bulk_cache_valid: false,
                bulk_vz: 0.0,
                bulk_refreshes: 0,
                system_generation: 0,
                contact_solves: 0,
                factor_generation: 0,
                bulk_sv: vec![0.0; 3 * n],
                bulk_sv_generation: u64::MAX,
                contact_columns: Default::default(),
            },
        })
    }

    /// Back to rest, keeping loads and weights.
    pub fn reset(&mut self, model: &Model) {
        self.positions.copy_from_slice(model.rest_positions());
        self.velocities.iter_mut().for_each(|v| *v = Vec3::zeros());
        self.time = 0.0;
        self.volume = model.rest_volume;
    }

    /// Sets the external nodal forces, N; checks shape and finiteness.
    pub fn set_external_force(&mut self, forces: &[Vec3]) -> Result<()> {
        if forces.len() != self.external_force.len() {
            return Err(Error::Input(format!(
                "forces have {} rows but the model has {} nodes",
                forces.len(),
                self.external_force.len()
            )));
        }
        if let Some(i) = forces.iter().position(|f| !f.iter().all(|c| c.is_finite())) {
            return Err(Error::Input(format!("force on node {i} is not finite")));
        }
        self.external_force.copy_from_slice(forces);
        Ok(())
    }

    /// Sets the bulk weights; they must be finite, >= 0 and sum to n.
    pub fn set_weights(&mut self, weights: &[f64]) -> Result<()> {
        let n = self.weights.len();
        if weights.len() != n {
            return Err(Error::Input(format!("weights have {} entries, expected {n}", weights.len())));
        }
        if weights.iter().any(|w| !w.is_finite() || *w < 0.0) {
            return Err(Error::Input("weights must be finite and >= 0".into()));
        }
        let s: f64 = weights.iter().sum();
        if (s - n as f64).abs() > 1e-6 * n as f64 {
            return Err(Error::Input(format!("weights sum to {s}, they must sum to the node count {n}")));
        }
        self.weights.copy_from_slice(weights);
        self.scratch.bulk_cache_valid = false;
        Ok(())
    }

    /// Kinetic energy `½ Σ m_i |v_i|²`, J.
    pub fn kinetic_energy(&self, model: &Model) -> f64 {
        self.velocities
            .iter()
            .zip(&model.node_mass)
            .map(|(v, m)| 0.5 * m * v.norm_squared())
            .sum()
    }

    /// Displacements `x_i - X_i`, m.
    pub fn displacements(&self, model: &Model) -> Vec<Vec3> {
        self.positions.iter().zip(model.rest_positions()).map(|(x, r)| x - r).collect()
    }

    /// True if every position and velocity is finite.
    pub fn is_finite(&self) -> bool {
        self.positions.iter().chain(&self.velocities).all(|v| v.iter().all(|c| c.is_finite()))
    }
}

impl State {
    /// Conjugate-gradient iterations of the last linear solve (0 for direct).
    pub fn cg_iterations(&self) -> usize {
        self.scratch.cg.iterations
    }
}

impl State {
    /// Times the frozen solver rebuilt its cached bulk rank-one (§8.3).
    pub fn bulk_refreshes(&self) -> u64 {
        self.scratch.bulk_refreshes
    }

    /// Changes of the solved system so far (factorisations and rank-one
    /// refreshes, §8.3).
    pub fn system_generation(&self) -> u64 {
        self.scratch.system_generation
    }

    /// Column solves the contact has needed so far (§14): one per node
    /// that touches the tool, per factorisation.
    pub fn contact_solves(&self) -> u64 {
        self.scratch.contact_solves
    }

    /// Sets the rigid sphere tool (centre, radius in m) or removes it.
    pub fn set_tool(&mut self, tool: Option<crate::contact::SphereTool>) -> Result<()> {
        if let Some(t) = &tool {
            t.validate()?;
        }
        self.contact.tool = tool;
        if tool.is_none() {
            // No tool, no contact forces (the static residual includes them).
            self.contact.clear_result();
        }
        Ok(())
    }

    /// Non-zeros of the Cholesky factor (what a direct solve streams).
    pub fn factor_nnz(&self) -> usize {
        self.scratch.cholesky.factor_nnz()
    }
}
