//! A rigid sphere in frictionless, unilateral contact with the surface
//! (docs/model.md §14): the fingertip tool of the press and of the haptic
//! loop.
//!
//! The contact is implicit. After the solver's unconstrained update
//! `Δ₀ = S⁻¹ r`, every surface node `j` predicted inside the sphere may
//! carry a normal force `λ_j n_j` (N, `λ_j ≥ 0`) whose response is
//! `S⁻¹ (λ_j n_j e_j)`; the forces solve the small complementarity problem
//! `g₀ + A λ ≥ 0, λ ≥ 0, λᵀ(g₀ + A λ) = 0` with the capacitance matrix
//! `A_ij = n_iᵀ [S⁻¹ (n_j e_j)]_i` (James & Pai's ArtDefo). The felt force
//! is therefore the tissue's own, not a coupling spring's.

use crate::geometry::{Mat3, Vec3};

/// The tool: a rigid sphere, centre in m, radius in m.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SphereTool {
    pub centre: Vec3,
    pub radius: f64,
}

impl SphereTool {
    pub fn validate(&self) -> crate::Result<()> {
        if !self.centre.iter().all(|c| c.is_finite()) {
            return Err(crate::Error::Input("the tool centre must be finite".into()));
        }
        if !(self.radius.is_finite() && self.radius > 0.0) {
            return Err(crate::Error::Input(format!("tool radius = {} m must be positive", self.radius)));
        }
        Ok(())
    }
}

/// What the last contact solve found, and its scratch (sized on first use;
/// the column pool only grows when more nodes touch than ever before).
#[derive(Default)]
pub struct Contact {
    /// The tool, or None for no contact.
    pub tool: Option<SphereTool>,
    /// Total force of the tool on the tissue, N (the device feels minus this).
    pub force: Vec3,
    /// Nodes in contact after the last solve and their normal forces `λ_j`, N.
    pub nodes: Vec<usize>,
    pub node_force: Vec<f64>,
    /// Node normals `n_j` (unit, out of the tool) of the contact nodes.
    pub node_normal: Vec<Vec3>,
    /// Active-set rounds the last solve took (each a k×k capacitance and
    /// its Cholesky).
    pub rounds: usize,
    /// Whether the last solve's active set settled (else the rounds ran
    /// out and the last set whose forces all pushed was kept).
    pub converged: bool,
    // Complementarity scratch.
    candidates: Vec<usize>,
    cand_normal: Vec<Vec3>,
    cand_gap: Vec<f64>,
    /// How often each candidate was dropped from the active set this solve.
    cand_drops: Vec<u8>,
    // With a bulk rank-one: `n_jᵀ (S⁻¹u)_j`, `n_jᵀ (S⁻¹v)_j` of each
    // candidate, and `1 + vᵀS⁻¹u` (empty without).
    cand_u_normal: Vec<f64>,
    cand_v_normal: Vec<f64>,
    rank_one_denominator: f64,
    active: Vec<usize>,
    lambda: Vec<f64>,
    a: Vec<f64>,
    l: Vec<f64>,
    gap_now: Vec<f64>,
    batch: Vec<usize>,
    active_forces: Vec<Vec3>,
    /// `S⁻¹` times the active forces (3n), the contact's response.
    response: Vec<f64>,
    /// Whether `a` is the capacitance of the final active set.
    a_final: bool,
    previous: Vec<usize>,
    // The last active set whose forces all pushed, and those forces.
    good: Vec<usize>,
    good_lambda: Vec<f64>,
}

/// The bulk's rank-one term of the solved system, `S + u vᵀ` (§8.2): the
/// contact's columns are those of `S`, and Sherman-Morrison corrects them,
/// `(S + u vᵀ)⁻¹ e = S⁻¹e - S⁻¹u (S⁻¹v)ᵀe / (1 + vᵀS⁻¹u)` (S symmetric).
#[derive(Clone, Copy)]
pub struct RankOne<'a> {
    /// `S⁻¹ u` (3n).
    pub s_inv_u: &'a [f64],
    /// `S⁻¹ v` (3n).
    pub s_inv_v: &'a [f64],
    /// `1 + vᵀ S⁻¹ u`.
    pub denominator: f64,
}

/// What the contact solve needs of the tissue's compliance `S⁻¹` (§14),
/// however it is obtained: from full column solves (`Columns`) or from the
/// factor's sparse paths (`linear::Cholesky::prepare_paths`).
pub trait Compliance {
    /// Makes `block` and `response` ready for `nodes`; returns how many
    /// nodes needed a solve.
    fn prepare(&mut self, nodes: &[usize]) -> usize;
    /// `[S⁻¹]_ij`, the 3×3 block between prepared nodes `i` and `j` (m/N).
    fn block(&mut self, i: usize, j: usize) -> Mat3;
    /// `out = S⁻¹ Σ_q E_q f_q` (3n, m): the motion under forces `forces[q]`
    /// (N) on the prepared `nodes[q]`.
    fn response(&mut self, nodes: &[usize], forces: &[Vec3], out: &mut [f64]);
}

/// Full columns `S⁻¹ e_{3j+a}` (a = 0, 1, 2) of contact nodes, 3 × 3n
/// values a node, cached for one factorisation (`generation`).
#[derive(Default)]
pub struct ColumnStore {
    slot_of: Vec<u32>,
    columns: Vec<Vec<f64>>,
    used: usize,
    generation: u64,
    batch: Vec<usize>,
    batch_columns: Vec<f64>,
}

/// A `Compliance` from full columns: `solve(nodes, out)` fills `out`
/// (column-major, 3 columns of length 3n per node, in order) with
/// `S⁻¹ e_{3j+a}` (zero on fixed dofs).
pub struct Columns<'a, F: FnMut(&[usize], &mut [f64])> {
    store: &'a mut ColumnStore,
    solve: F,
    n_dof: usize,
}

impl<'a, F: FnMut(&[usize], &mut [f64])> Columns<'a, F> {
    /// The store's columns if they are of `generation`, else none.
    pub fn new(store: &'a mut ColumnStore, generation: u64, n_dof: usize, solve: F) -> Self {
        if store.slot_of.len() != n_dof / 3 || store.generation != generation {
            store.slot_of.clear();
            store.slot_of.resize(n_dof / 3, u32::MAX);
            store.used = 0;
            store.generation = generation;
        }
        Columns { store, solve, n_dof }
    }
}

impl<F: FnMut(&[usize], &mut [f64])> Compliance for Columns<'_, F> {
    fn prepare(&mut self, nodes: &[usize]) -> usize {
        let n3 = self.n_dof;
        let st = &mut *self.store;
        st.batch.clear();
        st.batch.extend(nodes.iter().copied().filter(|&j| st.slot_of[j] == u32::MAX));
        let b = st.batch.len();
        if b == 0 {
            return 0;
        }
        st.batch_columns.resize(3 * n3 * b, 0.0);
        (self.solve)(&st.batch, &mut st.batch_columns[..3 * n3 * b]);
        for (q, &j) in st.batch.iter().enumerate() {
            if st.columns.len() <= st.used {
                st.columns.push(vec![0.0; 3 * n3]);
            }
            st.columns[st.used].copy_from_slice(&st.batch_columns[3 * n3 * q..3 * n3 * (q + 1)]);
            st.slot_of[j] = st.used as u32;
            st.used += 1;
        }
        b
    }

    fn block(&mut self, i: usize, j: usize) -> Mat3 {
        let col = &self.store.columns[self.store.slot_of[j] as usize];
        let n3 = self.n_dof;
        Mat3::from_fn(|a, b| col[b * n3 + 3 * i + a])
    }

    fn response(&mut self, nodes: &[usize], forces: &[Vec3], out: &mut [f64]) {
        let n3 = self.n_dof;
        out.iter_mut().for_each(|v| *v = 0.0);
        for (&j, f) in nodes.iter().zip(forces) {
            let col = &self.store.columns[self.store.slot_of[j] as usize];
            for (d, o) in out.iter_mut().enumerate() {
                *o += f.x * col[d] + f.y * col[n3 + d] + f.z * col[2 * n3 + d];
            }
        }
    }
}

/// How often a node may leave the active set in one solve before it is
/// kept out (§14).
const MAX_DROPS: u8 = 2;

/// Solves for the contact forces given the unconstrained update `delta`
/// (3n, m) from the current positions `x`, and adds their response
/// to `delta`, with `compliance` the system's `S⁻¹` and `rank_one` the
/// bulk's term of the system if it has one. Returns the number of nodes
/// whose compliance needed a solve.
pub fn solve_contact(
    contact: &mut Contact,
    x: &[Vec3],
    n_surface: usize,
    fixed_dof: &[bool],
    delta: &mut [f64],
    rank_one: Option<RankOne<'_>>,
    compliance: &mut dyn Compliance,
) -> usize {
    contact.force = Vec3::zeros();
    // The last solve's contact nodes start the next one active: a rim node
    // then does not flip in and out between Newton iterations.
    std::mem::swap(&mut contact.nodes, &mut contact.previous);
    contact.nodes.clear();
    contact.node_force.clear();
    contact.node_normal.clear();
    let Some(tool) = contact.tool else {
        return 0;
    };
    contact.a_final = false;
    // Candidates: free surface nodes whose prediction is near the sphere.
    // The constraint is linearised about the current positions,
    // `g_j ≈ |x_j - c| - R + n_jᵀ Δ_j` with `n_j = (x_j - c)/|x_j - c|`, so
    // repeated solves (Newton, or the steps of a held press) converge to
    // nodes on the sphere with forces along its true normals.
    contact.candidates.clear();
    contact.cand_normal.clear();
    contact.cand_gap.clear();
    contact.cand_u_normal.clear();
    contact.cand_v_normal.clear();
    contact.rank_one_denominator = rank_one.map_or(0.0, |r| r.denominator);
    let r = tool.radius;
    for j in 0..n_surface {
        if !crate::model::node_moves(fixed_dof, j) {
            continue;
        }
        let dj = Vec3::new(delta[3 * j], delta[3 * j + 1], delta[3 * j + 2]);
        let (d, dy) = (x[j] - tool.centre, x[j] + dj - tool.centre);
        let dist = d.norm();
        // A margin: a node just outside may be pulled in by its neighbours' forces.
        if dy.norm().min(dist) < 1.5 * r && dist > 1e-9 * r {
            let (nrm, gap) = (d / dist, dist - r);
            contact.candidates.push(j);
            contact.cand_normal.push(nrm);
            contact.cand_gap.push(gap + nrm.dot(&dj));
            if let Some(ro) = rank_one {
                let at = |w: &[f64]| Vec3::new(w[3 * j], w[3 * j + 1], w[3 * j + 2]);
                contact.cand_u_normal.push(nrm.dot(&at(ro.s_inv_u)));
                contact.cand_v_normal.push(nrm.dot(&at(ro.s_inv_v)));
            }
        }
    }
    let m = contact.candidates.len();
    if m == 0 || (contact.previous.is_empty() && contact.cand_gap.iter().all(|&g| g >= 0.0)) {
        return 0;
    }
    let mut solves = 0;
    let tol = 1e-9 * r;
    // Active set: start with the last solve's contact nodes, which in a
    // press held or moved a little are the answer or near it; without them
    // (a first touch), with every node predicted inside. (Starting with
    // both, a held press on the 40,962-node icosphere began each step with
    // the ~150 nodes its unconstrained update sank into the sphere and
    // dropped them one a round: 120 rounds of k×k capacitance and Cholesky,
    // 77 ms a step against 25 ms without the tool.)
    contact.active.clear();
    for c in 0..m {
        if contact.previous.contains(&contact.candidates[c]) {
            contact.active.push(c);
        }
    }
    if contact.active.is_empty() {
        contact.active.extend((0..m).filter(|&c| contact.cand_gap[c] < 0.0));
    }
    contact.gap_now.resize(m, 0.0);
    contact.cand_drops.clear();
    contact.cand_drops.resize(m, 0);
    contact.response.resize(3 * x.len(), 0.0);
    contact.good.clear();
    contact.good_lambda.clear();
    let mut converged = false;
    contact.rounds = 0;
    for _round in 0..4 * m + 8 {
        contact.rounds += 1;
        // Compliance for the active nodes that have none yet, in one batch.
        contact.batch.clear();
        let batch = &mut contact.batch;
        batch.extend(contact.active.iter().map(|&c| contact.candidates[c]));
        solves += compliance.prepare(batch);
        // Capacitance matrix over the active set, then λ by Cholesky.
        let k = fill_capacitance(contact, compliance);
        for (p, &cp) in contact.active.iter().enumerate() {
            contact.lambda[p] = -contact.cand_gap[cp];
        }
        if !cholesky_solve(&contact.a, &mut contact.l, &mut contact.lambda, k) {
            // Not positive definite (rounding in a degenerate set): drop the last.
            if let Some(c) = contact.active.pop() {
                contact.cand_drops[c] = contact.cand_drops[c].saturating_add(1);
            }
            continue;
        }
        // Drop pulling nodes (most negative first), else add the most violated.
        if let Some((p, _)) = contact.lambda.iter().enumerate().filter(|(_, &l)| l < 0.0).min_by(|a, b| a.1.total_cmp(b.1)) {
            let c = contact.active.remove(p);
            contact.cand_drops[c] = contact.cand_drops[c].saturating_add(1);
            continue;
        }
        contact.good.clear();
        contact.good.extend_from_slice(&contact.active);
        contact.good_lambda.clear();
        contact.good_lambda.extend_from_slice(&contact.lambda);
        // The motion under these forces everywhere, and every node it
        // leaves inside the sphere is added at once.
        let s_bulk = respond(contact, rank_one, compliance);
        let before = contact.active.len();
        for c in 0..m {
            let j = contact.candidates[c];
            let r = Vec3::new(contact.response[3 * j], contact.response[3 * j + 1], contact.response[3 * j + 2]);
            let mut g = contact.cand_gap[c] + contact.cand_normal[c].dot(&r);
            if !contact.cand_u_normal.is_empty() {
                g -= contact.cand_u_normal[c] * s_bulk;
            }
            contact.gap_now[c] = g;
            // A node dropped twice is not taken back: it sits on the rim with
            // no force to give, and adding it again cycles (with the runtime
            // weights' unsymmetric rank-one, a press on the 40,962-node
            // icosphere took 1,756 rounds, 1.7 s, in one step).
            if g < -tol && contact.cand_drops[c] < MAX_DROPS && !contact.active[..before].contains(&c) {
                contact.active.push(c);
            }
        }
        if contact.active.len() == before {
            converged = true;
            break;
        }
    }
    contact.converged = converged;
    if !converged {
        // The rounds ran out with the set still changing (nodes cycling in
        // and out on a rim): keep the last set whose forces all pushed, so
        // every active node has its force and its compliance. (Indexing the
        // grown set past its forces panicked: a fault in the loop.)
        std::mem::swap(&mut contact.active, &mut contact.good);
        std::mem::swap(&mut contact.lambda, &mut contact.good_lambda);
        fill_capacitance(contact, compliance);
        respond(contact, rank_one, compliance);
    }
    contact.a_final = true;
    // Apply: delta += Σ λ_p (S + u vᵀ)⁻¹(n_p e_p), the last response.
    let s_bulk = bulk_share(contact, rank_one);
    for (d, dv) in delta.iter_mut().enumerate() {
        *dv += contact.response[d];
    }
    if let Some(ro) = rank_one {
        for (dv, z) in delta.iter_mut().zip(ro.s_inv_u) {
            *dv -= s_bulk * z;
        }
    }
    for (p, &cp) in contact.active.iter().enumerate() {
        let (j, nrm, lam) = (contact.candidates[cp], contact.cand_normal[cp], contact.lambda[p]);
        contact.force += lam * nrm;
        contact.nodes.push(j);
        contact.node_force.push(lam);
        contact.node_normal.push(nrm);
    }
    solves
}

/// `contact.response = S⁻¹ Σ_p λ_p n_p e_p` for the active set's forces;
/// returns the bulk's share `Σ_p λ_p n_pᵀ(S⁻¹v)_p / (1 + vᵀS⁻¹u)` that
/// Sherman-Morrison takes off along `S⁻¹u` (0 without a rank-one).
fn respond(contact: &mut Contact, rank_one: Option<RankOne<'_>>, compliance: &mut dyn Compliance) -> f64 {
    contact.batch.clear();
    contact.active_forces.clear();
    for (p, &cp) in contact.active.iter().enumerate() {
        contact.batch.push(contact.candidates[cp]);
        contact.active_forces.push(contact.lambda[p] * contact.cand_normal[cp]);
    }
    compliance.response(&contact.batch, &contact.active_forces, &mut contact.response);
    bulk_share(contact, rank_one)
}

fn bulk_share(contact: &Contact, rank_one: Option<RankOne<'_>>) -> f64 {
    match rank_one {
        Some(ro) => {
            contact.active.iter().enumerate().map(|(p, &cp)| contact.lambda[p] * contact.cand_v_normal[cp]).sum::<f64>()
                / ro.denominator
        }
        None => 0.0,
    }
}

impl Contact {
    /// The contact stiffness the tool feels after the last solve,
    /// `K_tool = Nᵀ A⁻¹ N` (N/m, §16.1): moving the tool by `δc` with the
    /// same contact nodes changes the device's force by `-K_tool δc`. Zero
    /// without contact. Computed on demand (the haptic loop wants it once a
    /// step, not once a Newton iteration).
    pub fn tool_stiffness(&mut self) -> Mat3 {
        if self.nodes.is_empty() {
            return Mat3::zeros();
        }
        tool_stiffness(self)
    }
}

/// `K_tool = Nᵀ A⁻¹ N` over the final active set (§16.1): the gaps move by
/// `-N δc` when the tool moves by `δc`, so `δλ = A⁻¹ N δc` and the force
/// on the tissue `Σ λ_j n_j` by `Nᵀ A⁻¹ N δc`. Symmetric positive
/// semi-definite; a few k×k solves (k contact nodes), nothing of size n.
fn tool_stiffness(contact: &mut Contact) -> Mat3 {
    let k = contact.active.len();
    if k == 0 || !contact.a_final || contact.a.len() != k * k {
        return Mat3::zeros();
    }
    let mut out = Mat3::zeros();
    for axis in 0..3 {
        for (p, &cp) in contact.active.iter().enumerate() {
            contact.lambda[p] = contact.cand_normal[cp][axis];
        }
        if !cholesky_solve(&contact.a, &mut contact.l, &mut contact.lambda, k) {
            return Mat3::zeros();
        }
        for (p, &cp) in contact.active.iter().enumerate() {
            let y = contact.lambda[p];
            for row in 0..3 {
                out[(row, axis)] += contact.cand_normal[cp][row] * y;
            }
        }
    }
    0.5 * (out + out.transpose())
}

/// The capacitance matrix `A` of the active set into `contact.a` (row-major,
/// k × k) with room for its factor and forces; returns k.
fn fill_capacitance(contact: &mut Contact, compliance: &mut dyn Compliance) -> usize {
    let k = contact.active.len();
    contact.a.resize(k * k, 0.0);
    contact.l.resize(k * k, 0.0);
    contact.lambda.resize(k, 0.0);
    for q in 0..k {
        let cq = contact.active[q];
        for p in 0..k {
            let cp = contact.active[p];
            contact.a[p * k + q] = response(contact, compliance, cp, cq);
        }
    }
    k
}

/// `n_pᵀ [(S + u vᵀ)⁻¹ (n_q e_q)]_p`: the normal motion of candidate p per
/// newton on candidate q (m/N); both prepared.
#[inline]
fn response(c: &Contact, compliance: &mut dyn Compliance, p: usize, q: usize) -> f64 {
    let (jp, jq) = (c.candidates[p], c.candidates[q]);
    let mut s = c.cand_normal[p].dot(&(compliance.block(jp, jq) * c.cand_normal[q]));
    if !c.cand_u_normal.is_empty() {
        // Sherman-Morrison for the bulk's rank-one (`RankOne`).
        s -= c.cand_u_normal[p] * c.cand_v_normal[q] / c.rank_one_denominator;
    }
    s
}

/// Solves the dense symmetric positive definite `A y = b` (k × k, row-major)
/// in place in `b` with `l` as the factor's storage; false if A is not
/// positive definite.
fn cholesky_solve(a: &[f64], l: &mut [f64], b: &mut [f64], k: usize) -> bool {
    for i in 0..k {
        for j in 0..=i {
            // Symmetrise: the response matrix is symmetric up to rounding.
            let mut s = 0.5 * (a[i * k + j] + a[j * k + i]);
            for p in 0..j {
                s -= l[i * k + p] * l[j * k + p];
            }
            if i == j {
                if !(s > 0.0) {
                    return false;
                }
                l[i * k + i] = s.sqrt();
            } else {
                l[i * k + j] = s / l[j * k + j];
            }
        }
    }
    for i in 0..k {
        let mut s = b[i];
        for p in 0..i {
            s -= l[i * k + p] * b[p];
        }
        b[i] = s / l[i * k + i];
    }
    for i in (0..k).rev() {
        let mut s = b[i];
        for p in i + 1..k {
            s -= l[p * k + i] * b[p];
        }
        b[i] = s / l[i * k + i];
    }
    true
}

#[cfg(test)]
mod tests {
    use super::cholesky_solve;

    #[test]
    fn cholesky_solves_a_small_system_by_hand() {
        // [4 2; 2 3] y = [2; 5] -> y = [-0.5, 2].
        let a = [4.0, 2.0, 2.0, 3.0];
        let mut l = [0.0; 4];
        let mut b = [2.0, 5.0];
        assert!(cholesky_solve(&a, &mut l, &mut b, 2));
        assert!((b[0] + 0.5).abs() < 1e-14 && (b[1] - 2.0).abs() < 1e-14);
        assert!(!cholesky_solve(&[1.0, 2.0, 2.0, 1.0], &mut l, &mut [1.0, 1.0], 2));
    }
}
