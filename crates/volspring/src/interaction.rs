//! Bulk-force weights from the interaction (docs/model.md §7).

use crate::geometry::Vec3;
use crate::model::Model;

/// Renormalises non-negative raw weights so that they sum to n (§6).
/// All-zero raw weights fall back to uniform.
pub fn normalise_weights(raw: &mut [f64]) {
    let n = raw.len() as f64;
    let s: f64 = raw.iter().sum();
    if s <= 0.0 {
        raw.iter_mut().for_each(|w| *w = 1.0);
    } else {
        raw.iter_mut().for_each(|w| *w *= n / s);
    }
}

/// Weights for a distributed nodal load (§7.1): a node pushed along a face
/// normal carries no bulk penalty (its displaced volume goes elsewhere),
/// `w_i ∝ 1 - f̂ᵀ P̂_i f̂`; unloaded nodes get 1; the total is n.
pub fn load_weights(model: &Model, forces: &[Vec3], out: &mut [f64]) {
    for i in 0..model.n_nodes() {
        let f = forces[i];
        let m = f.norm();
        out[i] = if m > 0.0 {
            let d = f / m;
            (1.0 - d.dot(&(model.node_normal_tensor[i] * d))).clamp(0.0, 1.0)
        } else {
            1.0
        };
    }
    normalise_weights(out);
}

/// Runtime weights for a force `force` acting at `point` with radius of
/// influence `radius` (§7.2): `w_i ∝ φ(s) (1 - (1 - s) f̂ᵀ P̂_i f̂)` with
/// `s = |X_i - p_f|/r`, the smooth falloff `φ(s) = (1 - s²)²` for s < 1 and 0
/// beyond, renormalised to sum to n. The node under the finger, pressed along
/// its normal, takes no penalty; the ring around it (and any node whose
/// normal lies across the force) restores the volume: it bulges.
///
/// `locality` β ∈ [0, 1] blends them with uniform weights, `w = (1-β) + β w_local`
/// (§7.3). The weighted bulk force is not conservative; fully local weights
/// (β = 1, the default) are stable with the tangential shear layer (§4.2),
/// measured on the breast for E = 0.5-30 kPa and ν = 0.3-0.49.
pub const DEFAULT_LOCALITY: f64 = 1.0;

///
/// Inputs are checked (a NaN force gave NaN weights, an unclamped locality
/// negative ones): `point` (m) and `force` (N) finite, `radius` (m) finite
/// and positive, `locality` in [0, 1]; otherwise `Error::Input` and `out`
/// is left as it was. The force direction is taken after scaling by its
/// largest component, so neither 1e-300 N nor 1e300 N under- or overflows.
pub fn runtime_weights(
    model: &Model,
    point: &Vec3,
    force: &Vec3,
    radius: f64,
    locality: f64,
    out: &mut [f64],
) -> crate::Result<()> {
    let bad = |m: String| Err(crate::Error::Input(m));
    if !point.iter().all(|c| c.is_finite()) {
        return bad(format!("runtime weights: point {:?} m must be finite", point.as_slice()));
    }
    if !force.iter().all(|c| c.is_finite()) {
        return bad(format!("runtime weights: force {:?} N must be finite", force.as_slice()));
    }
    if !(radius.is_finite() && radius > 0.0) {
        return bad(format!("runtime weights: radius = {radius} m must be positive and finite"));
    }
    if !(0.0..=1.0).contains(&locality) {
        return bad(format!("runtime weights: locality = {locality} must lie in [0, 1]"));
    }
    if out.len() != model.n_nodes() {
        return bad(format!("runtime weights: {} outputs for {} nodes", out.len(), model.n_nodes()));
    }
    let scale = force.amax();
    if scale == 0.0 {
        out.iter_mut().for_each(|w| *w = 1.0);
        return Ok(());
    }
    let d = (force / scale).normalize();
    for (i, x) in model.rest_positions().iter().enumerate() {
        let s = (x - point).norm() / radius;
        out[i] = if s < 1.0 {
            let falloff = (1.0 - s * s).powi(2);
            let along = d.dot(&(model.node_normal_tensor[i] * d)).clamp(0.0, 1.0);
            let orientation = 1.0 - (1.0 - s) * along;
            falloff * orientation
        } else {
            0.0
        };
    }
    normalise_weights(out);
    out.iter_mut().for_each(|w| *w = (1.0 - locality) + locality * *w);
    Ok(())
}

/// What the device holds (§9, §14).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ProbeKind {
    /// A rigid sphere of radius `tip_radius` centred at the device point, in
    /// implicit contact with the surface (§14): the felt force is the
    /// tissue's. The default.
    Sphere,
    /// The older patch probe: a spring-damper between the device and the
    /// nodes within `tip_radius` of the first touch (§9).
    Patch,
}

/// A virtual haptic probe (§9, §14).
#[derive(Clone, Copy, Debug)]
pub struct Probe {
    pub kind: ProbeKind,
    /// Coupling stiffness `k_c` of the patch probe, N/m (clamped to the explicit limit, §9).
    pub stiffness: f64,
    /// Coupling damping `b_c` of the patch probe, N·s/m.
    pub damping: f64,
    /// The sphere's radius, or the patch's rest radius, m (a fingertip: 8 mm).
    pub tip_radius: f64,
}

impl Default for Probe {
    fn default() -> Self {
        Probe { kind: ProbeKind::Sphere, stiffness: 200.0, damping: 0.5, tip_radius: 0.008 }
    }
}

impl Probe {
    pub fn validate(&self) -> crate::Result<()> {
        for (name, v) in [("stiffness", self.stiffness), ("damping", self.damping), ("tip_radius", self.tip_radius)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(crate::Error::Input(format!("probe {name} = {v} must be finite and >= 0")));
            }
        }
        Ok(())
    }

    pub fn clone_state(&self) -> ProbeState {
        ProbeState { probe: *self, nodes: Vec::new(), normal: Vec3::zeros(), last: None }
    }
}

/// The probe's contact: which nodes it holds and the force it last applied.
#[derive(Clone, Debug)]
pub struct ProbeState {
    pub probe: Probe,
    nodes: Vec<usize>,
    normal: Vec3,
    last: Option<(Vec3, Vec3)>,
}

impl ProbeState {
    pub fn release(&mut self) {
        self.nodes.clear();
        self.last = None;
    }

    /// Lifts the tool off a state (after a reset).
    pub fn release_from(&mut self, state: &mut crate::State) {
        self.release();
        let _ = state.set_tool(None);
    }

    pub fn contact_nodes(&self) -> &[usize] {
        &self.nodes
    }

    /// The force on the device after the step that followed `update`, N:
    /// the sphere's reaction from the contact solve (§14), or the patch
    /// coupling's from `update` itself.
    pub fn feedback(&mut self, model: &Model, state: &crate::State, from_update: Vec3) -> Vec3 {
        if self.probe.kind == ProbeKind::Patch {
            return from_update;
        }
        let c = &state.contact;
        self.nodes.clear();
        self.nodes.extend_from_slice(&c.nodes);
        self.last = if c.nodes.is_empty() {
            None
        } else {
            let rest = model.rest_positions();
            let centre = c.nodes.iter().map(|&i| rest[i]).sum::<Vec3>() / c.nodes.len() as f64;
            Some((centre, c.force))
        };
        -c.force
    }

    /// The contact patch centre at rest (where §7.2 measures distances from)
    /// and the force on the tissue, if pressing.
    pub fn contact_force(&self) -> Option<(Vec3, Vec3)> {
        self.last
    }

    pub fn contact_point(&self, state: &crate::State) -> Option<Vec3> {
        if self.nodes.is_empty() {
            return None;
        }
        Some(self.nodes.iter().map(|&i| state.positions[i]).sum::<Vec3>() / self.nodes.len() as f64)
    }

    /// Sets the coupling force on the contact nodes for the coming step of
    /// size `dt` and returns the force on the device, N. The coupling is
    /// unilateral: it presses, it never pulls the surface out.
    pub fn update(&mut self, model: &Model, state: &mut crate::State, device: Option<Vec3>, dt: f64) -> Vec3 {
        if self.probe.kind == ProbeKind::Sphere {
            // The step solves the contact (§14); `feedback` reads it.
            state.contact.tool = device.map(|p| crate::contact::SphereTool { centre: p, radius: self.probe.tip_radius });
            if device.is_none() {
                let _ = state.set_tool(None);
            }
            return Vec3::zeros();
        }
        for &i in &self.nodes {
            state.external_force[i] = Vec3::zeros();
        }
        self.last = None;
        let Some(p) = device else {
            self.nodes.clear();
            return Vec3::zeros();
        };
        if self.nodes.is_empty() {
            // Pick the nearest free node to the device, then its patch.
            let free = |i: usize| crate::model::node_moves(&model.fixed_dof, i);
            let Some(c) = (0..model.n_nodes())
                .filter(|&i| free(i))
                .min_by(|&a, &b| (state.positions[a] - p).norm().total_cmp(&(state.positions[b] - p).norm()))
            else {
                return Vec3::zeros();
            };
            let rest = model.rest_positions();
            self.nodes = (0..model.n_nodes())
                .filter(|&i| free(i) && (rest[i] - rest[c]).norm() <= self.probe.tip_radius)
                .collect();
            if self.nodes.is_empty() {
                self.nodes.push(c);
            }
            self.normal = model.node_normal[c];
        }
        let k = self.nodes.len() as f64;
        let rest = model.rest_positions();
        let xc: Vec3 = self.nodes.iter().map(|&i| state.positions[i]).sum::<Vec3>() / k;
        let rest_c: Vec3 = self.nodes.iter().map(|&i| rest[i]).sum::<Vec3>() / k;
        let gap = p - xc;
        if gap.dot(&self.normal) >= 0.0 {
            // The device is outside the surface: no contact force. Forget the
            // contact once it is well clear, so the next touch is picked anew.
            if gap.norm() > 2.0 * self.probe.tip_radius.max(1e-3) {
                self.nodes.clear();
            }
            return Vec3::zeros();
        }
        // A rigid tool face: each patch node is coupled to the device point
        // offset by its rest offset in the patch, with a share k_c/k of the
        // stiffness. Equal forces would let the softest node run away. The
        // coupling is explicit, so each share stays below ½ m_j/dt² (§9).
        let mut force = Vec3::zeros();
        for &i in &self.nodes {
            let m = model.node_mass[i];
            let kj = (self.probe.stiffness / k).min(0.5 * m / (dt * dt));
            let bj = (self.probe.damping / k).min(0.5 * m / dt);
            let fj = kj * (p + (rest[i] - rest_c) - state.positions[i]) - bj * state.velocities[i];
            state.external_force[i] = fj;
            force += fj;
        }
        self.last = Some((rest_c, force));
        -force
    }
}
