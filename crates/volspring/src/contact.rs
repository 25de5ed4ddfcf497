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
    /// Nodes in contact after the last solve and the size of their forces,
    /// N: a node's own force `λ_j`, plus its weight's share of the force on
    /// an edge or triangle point it carries.
    pub nodes: Vec<usize>,
    pub node_force: Vec<f64>,
    /// Directions of those forces (unit, out of the tool).
    pub node_normal: Vec<Vec3>,
    /// Surface points in contact after the last solve: nodes, and the
    /// points of edges and triangles the tool pressed into between them.
    pub points: Vec<ContactPoint>,
    /// Active-set rounds the last solve took (each a k×k capacitance and
    /// its Cholesky).
    pub rounds: usize,
    /// Whether the last solve's active set settled (else the rounds ran
    /// out and the last set whose forces all pushed was kept).
    pub converged: bool,
    // Complementarity scratch.
    candidates: Vec<ContactPoint>,
    cand_normal: Vec<Vec3>,
    cand_gap: Vec<f64>,
    /// Candidate edges of the triangles' closest points (their key and
    /// point), kept only where no adjacent triangle's interior point is.
    edge_points: Vec<ContactPoint>,
    /// Each surface node's distance from the tool's centre this solve, m.
    node_distance: Vec<f64>,
    batch_forces: Vec<Vec3>,
    /// How often each candidate was dropped from the active set this solve.
    cand_drops: Vec<u8>,
    // With a bulk rank-one: `n_jᵀ (S⁻¹u)_j`, `n_jᵀ (S⁻¹v)_j` of each
    // candidate, and `1 + vᵀS⁻¹u` (empty without).
    cand_u_normal: Vec<f64>,
    cand_v_normal: Vec<f64>,
    rank_one_denominator: f64,
    /// `A₀⁻¹ a` of `solve_capacitance` (k).
    rank_one_scratch: Vec<f64>,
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
    /// Keys (`ContactPoint::key`) of the last solve's active points.
    previous: Vec<u64>,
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

/// A point of the surface the tool may push (§14.1): a node, or the point
/// of an edge or of a triangle closest to the tool centre, carried by its
/// nodes with fixed (barycentric) weights while one solve lasts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ContactPoint {
    /// Surface nodes carrying the point (the first `len`).
    pub nodes: [usize; 3],
    /// Their weights, summing to 1.
    pub weights: [f64; 3],
    pub len: usize,
    /// How far the sphere may reach past the point before it pushes, m: 0
    /// on a node; on an edge or triangle the depth the sphere reaches when
    /// the edge's ends or the triangle's corners lie on it (§14.1).
    pub allowance: f64,
    /// Which of the nodes move (a held node's compliance is zero).
    free: [bool; 3],
}

impl ContactPoint {
    fn node(j: usize) -> Self {
        ContactPoint { nodes: [j, j, j], weights: [1.0, 0.0, 0.0], len: 1, allowance: 0.0, free: [true; 3] }
    }

    /// The point of an edge (`len` 2) or a triangle (3) at weights `w`.
    fn on(nodes: [usize; 3], weights: [f64; 3], len: usize, allowance: f64, fixed_dof: &[bool]) -> Self {
        let free = nodes.map(|j| crate::model::node_moves(fixed_dof, j));
        ContactPoint { nodes, weights, len, allowance, free }
    }

    /// The free nodes and their weights.
    fn free_nodes(&self) -> impl Iterator<Item = (usize, f64)> + '_ {
        (0..self.len).filter(|&k| self.free[k]).map(|k| (self.nodes[k], self.weights[k]))
    }

    /// Identifies the same node, edge or triangle across solves.
    fn key(&self) -> u64 {
        let mut n = self.nodes;
        n[..self.len].sort_unstable();
        match self.len {
            1 => n[0] as u64,
            2 => (1u64 << 62) | ((n[0] as u64) << 31) | n[1] as u64,
            // 21 bits a node: unique up to 2 million surface nodes, and a
            // collision beyond only loses a warm start.
            _ => (2u64 << 62) | ((n[0] as u64 & 0x1f_ffff) << 42) | ((n[1] as u64 & 0x1f_ffff) << 21) | (n[2] as u64 & 0x1f_ffff),
        }
    }

    /// The point at positions `x` (m).
    pub fn position(&self, x: &[Vec3]) -> Vec3 {
        (0..self.len).map(|k| self.weights[k] * x[self.nodes[k]]).sum()
    }

    /// The point's motion in a field `w` of 3 values a node (3n).
    fn motion(&self, w: &[f64]) -> Vec3 {
        (0..self.len).map(|k| self.weights[k] * Vec3::new(w[3 * self.nodes[k]], w[3 * self.nodes[k] + 1], w[3 * self.nodes[k] + 2])).sum()
    }

    /// Its signed distance outside the sphere, m (negative: pressed in).
    pub fn gap(&self, x: &[Vec3], tool: &SphereTool) -> f64 {
        (self.position(x) - tool.centre).norm() - tool.radius + self.allowance
    }
}

/// The weights of the point of triangle `(a, b, c)` closest to `p`
/// (Ericson, *Real-Time Collision Detection*, §5.1.5): exact zeros mark an
/// edge's or a corner's region. None when no region holds (a NaN).
pub fn closest_on_triangle(p: Vec3, a: Vec3, b: Vec3, c: Vec3) -> Option<[f64; 3]> {
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(&ap), ac.dot(&ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return Some([1.0, 0.0, 0.0]);
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(&bp), ac.dot(&bp));
    if d3 >= 0.0 && d4 <= d3 {
        return Some([0.0, 1.0, 0.0]);
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return Some([1.0 - v, v, 0.0]);
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(&cp), ac.dot(&cp));
    if d6 >= 0.0 && d5 <= d6 {
        return Some([0.0, 0.0, 1.0]);
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return Some([1.0 - w, 0.0, w]);
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && d4 - d3 >= 0.0 && d5 - d6 >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return Some([0.0, 1.0 - w, w]);
    }
    let sum = va + vb + vc;
    if !(sum > 0.0) {
        return None;
    }
    let (v, w) = (vb / sum, vc / sum);
    Some([1.0 - v - w, v, w])
}

/// How far the sphere may reach past an edge's or triangle's point before it
/// pushes, m (§14.1): the sagitta `r - √(r² - ρ²)` of the circle through
/// its ends or corners (radius `rho`), the depth the sphere reaches past the
/// point when they touch it. Where the nodes alone hold the sphere the
/// point sits exactly at that limit, and rounding would decide whether it
/// or they carry the force: `TIE` keeps it out of those ties (without it
/// a held press cycled up to 9 active-set rounds a step, §14.1). Capped at
/// the sagitta of `ρ = r/√2`: a face much wider than the sphere cannot
/// wrap it, and with the full sagitta (`r` at `ρ = r`) it would never push.
fn allowance(r: f64, rho: f64) -> f64 {
    let rho = rho.min(std::f64::consts::FRAC_1_SQRT_2 * r);
    r - (r * r - rho * rho).sqrt() + TIE * r
}

/// A length a point must reach past its allowance to push, in tool radii
/// (§14.1): above the nodes' distance from the sphere that the
/// linearisation leaves once a press is held, below any press a hand feels.
const TIE: f64 = 1e-4;

/// How often a point may leave the active set in one solve before it is
/// kept out (§14).
const MAX_DROPS: u8 = 2;

/// The surface points near the tool into `contact.candidates` with their
/// normals and linearised gaps (§14, §14.1).
fn gather_candidates(
    contact: &mut Contact,
    tool: SphereTool,
    x: &[Vec3],
    n_surface: usize,
    triangles: &[[usize; 3]],
    fixed_dof: &[bool],
    delta: &[f64],
    rank_one: Option<RankOne<'_>>,
) {
    contact.candidates.clear();
    contact.cand_normal.clear();
    contact.cand_gap.clear();
    contact.cand_u_normal.clear();
    contact.cand_v_normal.clear();
    contact.edge_points.clear();
    let r = tool.radius;
    let moves = |j: usize| crate::model::node_moves(fixed_dof, j);
    let push = |contact: &mut Contact, point: ContactPoint, nrm: Vec3, gap: f64| {
        // A held node moves nothing: its weight is kept for the point's
        // position, its compliance is zero.
        contact.candidates.push(point);
        contact.cand_normal.push(nrm);
        contact.cand_gap.push(gap + nrm.dot(&point.motion(delta)));
        if let Some(ro) = rank_one {
            contact.cand_u_normal.push(nrm.dot(&point.motion(ro.s_inv_u)));
            contact.cand_v_normal.push(nrm.dot(&point.motion(ro.s_inv_v)));
        }
    };
    // An edge's or triangle's point, kept if it is within half a radius of
    // reaching past its allowance.
    let offer = |contact: &mut Contact, point: ContactPoint| {
        let d = point.position(x) - tool.centre;
        let dist = d.norm();
        if dist - r + point.allowance < 0.5 * r && dist > 1e-9 * r {
            push(contact, point, d / dist, dist - r + point.allowance);
        }
    };
    contact.node_distance.resize(n_surface, 0.0);
    for j in 0..n_surface {
        let d = x[j] - tool.centre;
        let dist = d.norm();
        contact.node_distance[j] = dist;
        if !moves(j) {
            continue;
        }
        let dj = Vec3::new(delta[3 * j], delta[3 * j + 1], delta[3 * j + 2]);
        // A margin: a node just outside may be pulled in by its neighbours' forces.
        if (dj + d).norm().min(dist) < 1.5 * r && dist > 1e-9 * r {
            push(contact, ContactPoint::node(j), d / dist, dist - r);
        }
    }
    // The points of triangles and edges nearest the centre (§14.1), where
    // the sphere could press in between nodes. A triangle's point is no
    // farther from the centre than its corners, and is within its longest
    // side of each of them.
    for tri in triangles {
        let [a, b, c] = *tri;
        if !(moves(a) || moves(b) || moves(c)) {
            continue;
        }
        let (pa, pb, pc) = (x[a], x[b], x[c]);
        let node_distance = &contact.node_distance;
        // Squared sides: this test rejects nearly every triangle of a large
        // surface, so it takes no square root (a 2.4x faster scan at 41k).
        let beyond = node_distance[a].min(node_distance[b]).min(node_distance[c]) - 1.5 * r;
        let longest2 = (pb - pa).norm_squared().max((pc - pb).norm_squared()).max((pa - pc).norm_squared());
        if beyond > 0.0 && beyond * beyond > longest2 {
            continue;
        }
        // Only a face the centre is in front of: one the sphere has passed
        // (a tool set down inside the body) would hold it there, pushing
        // the tissue the wrong way.
        let outward = (pb - pa).cross(&(pc - pa));
        if outward.dot(&(tool.centre - pa)) <= 0.0 {
            continue;
        }
        let Some(w) = closest_on_triangle(tool.centre, pa, pb, pc) else { continue };
        let inside = w.iter().filter(|&&v| v > 0.0).count();
        match inside {
            3 => {
                // The circumradius ρ = |ab||bc||ca| / (4 area).
                let rho = (pb - pa).norm() * (pc - pb).norm() * (pa - pc).norm() / (2.0 * outward.norm());
                offer(contact, ContactPoint::on([a, b, c], w, 3, allowance(r, rho), fixed_dof));
            }
            2 => {
                // The corner left out is the one of weight 0.
                let out = (0..3).find(|&k| w[k] == 0.0).unwrap_or(2);
                let (k0, k1) = ((out + 1) % 3, (out + 2) % 3);
                let (i, j) = (tri[k0], tri[k1]);
                let half = 0.5 * (x[i] - x[j]).norm();
                contact.edge_points.push(ContactPoint::on([i, j, j], [w[k0], w[k1], 0.0], 2, allowance(r, half), fixed_dof));
            }
            _ => {} // a corner: the node's own constraint
        }
    }
    // An edge's point is the closest of both its triangles when the centre
    // is over neither's interior: keep it once, and not where an adjacent
    // triangle's interior point (closer) already is.
    let mut edges = std::mem::take(&mut contact.edge_points);
    for e in 0..edges.len() {
        let edge = edges[e];
        let key = edge.key();
        let seen = edges[..e].iter().any(|f| f.key() == key)
            || contact.candidates.iter().any(|c| c.len == 3 && c.nodes.contains(&edge.nodes[0]) && c.nodes.contains(&edge.nodes[1]));
        if !seen {
            offer(contact, edge);
        }
    }
    edges.clear();
    contact.edge_points = edges;
}

/// Solves for the contact forces given the unconstrained update `delta`
/// (3n, m) from the current positions `x`, and adds their response
/// to `delta`, with `compliance` the system's `S⁻¹` and `rank_one` the
/// bulk's term of the system if it has one. Returns the number of nodes
/// whose compliance needed a solve.
#[allow(clippy::too_many_arguments)]
pub fn solve_contact(
    contact: &mut Contact,
    x: &[Vec3],
    n_surface: usize,
    triangles: &[[usize; 3]],
    fixed_dof: &[bool],
    delta: &mut [f64],
    rank_one: Option<RankOne<'_>>,
    compliance: &mut dyn Compliance,
) -> usize {
    contact.force = Vec3::zeros();
    // The last solve's contact points start the next one active: a rim
    // node then does not flip in and out between Newton iterations.
    contact.previous.clear();
    contact.previous.extend(contact.points.iter().map(|p| p.key()));
    contact.points.clear();
    contact.nodes.clear();
    contact.node_force.clear();
    contact.node_normal.clear();
    let Some(tool) = contact.tool else {
        return 0;
    };
    contact.a_final = false;
    // Candidates: surface points whose prediction is near the sphere. The
    // constraint is linearised about the current positions,
    // `g_p ≈ |x_p - c| - R + s_p + n_pᵀ Δ_p` with `n_p = (x_p - c)/|x_p - c|`,
    // so repeated solves (Newton, or the steps of a held press) converge to
    // points on the sphere with forces along its true normals.
    contact.rank_one_denominator = rank_one.map_or(0.0, |r| r.denominator);
    gather_candidates(contact, tool, x, n_surface, triangles, fixed_dof, delta, rank_one);
    let r = tool.radius;
    let m = contact.candidates.len();
    if m == 0 || (contact.previous.is_empty() && contact.cand_gap.iter().all(|&g| g >= 0.0)) {
        return 0;
    }
    let mut solves = 0;
    let tol = 1e-9 * r;
    // Active set: start with the last solve's contact points, which in a
    // press held or moved a little are the answer or near it; without them
    // (a first touch), with every point predicted inside. (Starting with
    // both, a held press on the 40,962-node icosphere began each step with
    // the ~150 nodes its unconstrained update sank into the sphere and
    // dropped them one a round: 120 rounds of k×k capacitance and Cholesky,
    // 77 ms a step against 25 ms without the tool.)
    contact.active.clear();
    for c in 0..m {
        if contact.previous.contains(&contact.candidates[c].key()) {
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
        // Compliance for the active points' nodes that have none yet, in
        // one batch.
        contact.batch.clear();
        for &c in &contact.active {
            for (j, _) in contact.candidates[c].free_nodes() {
                if !contact.batch.contains(&j) {
                    contact.batch.push(j);
                }
            }
        }
        solves += compliance.prepare(&contact.batch);
        // Capacitance matrix over the active set, then λ by Cholesky.
        let k = fill_capacitance(contact, compliance);
        for (p, &cp) in contact.active.iter().enumerate() {
            contact.lambda[p] = -contact.cand_gap[cp];
        }
        if !solve_capacitance(contact, k) {
            // Not positive definite (rounding in a degenerate set): drop the last.
            if let Some(c) = contact.active.pop() {
                contact.cand_drops[c] = contact.cand_drops[c].saturating_add(1);
            }
            continue;
        }
        // Drop pulling points (most negative first), else add the most violated.
        if let Some((p, _)) = contact.lambda.iter().enumerate().filter(|(_, &l)| l < 0.0).min_by(|a, b| a.1.total_cmp(b.1)) {
            let c = contact.active.remove(p);
            contact.cand_drops[c] = contact.cand_drops[c].saturating_add(1);
            continue;
        }
        contact.good.clear();
        contact.good.extend_from_slice(&contact.active);
        contact.good_lambda.clear();
        contact.good_lambda.extend_from_slice(&contact.lambda);
        // The motion under these forces everywhere, and every point it
        // leaves inside the sphere is added at once.
        let s_bulk = respond(contact, rank_one, compliance);
        let before = contact.active.len();
        for c in 0..m {
            let mut g = contact.cand_gap[c] + contact.cand_normal[c].dot(&contact.candidates[c].motion(&contact.response));
            if !contact.cand_u_normal.is_empty() {
                g -= contact.cand_u_normal[c] * s_bulk;
            }
            contact.gap_now[c] = g;
            // A point dropped twice is not taken back: it sits on the rim
            // with no force to give, and adding it again cycles (with the
            // runtime weights' unsymmetric rank-one, a press on the
            // 40,962-node icosphere took 1,756 rounds, 1.7 s, in one step).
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
        // The rounds ran out with the set still changing (points cycling in
        // and out on a rim): keep the last set whose forces all pushed, so
        // every active point has its force and its compliance. (Indexing the
        // grown set past its forces panicked: a fault in the loop.)
        std::mem::swap(&mut contact.active, &mut contact.good);
        std::mem::swap(&mut contact.lambda, &mut contact.good_lambda);
        fill_capacitance(contact, compliance);
        respond(contact, rank_one, compliance);
    }
    contact.a_final = true;
    // Apply: delta += Σ λ_p (S + u vᵀ)⁻¹(n_p w_p), the last response.
    let s_bulk = bulk_share(contact, rank_one);
    for (d, dv) in delta.iter_mut().enumerate() {
        *dv += contact.response[d];
    }
    if let Some(ro) = rank_one {
        for (dv, z) in delta.iter_mut().zip(ro.s_inv_u) {
            *dv -= s_bulk * z;
        }
    }
    // The nodes' shares: a point's force is split by its weights.
    let mut shares = std::mem::take(&mut contact.batch_forces);
    shares.clear();
    for (p, &cp) in contact.active.iter().enumerate() {
        let (point, nrm, lam) = (contact.candidates[cp], contact.cand_normal[cp], contact.lambda[p]);
        contact.force += lam * nrm;
        contact.points.push(point);
        for k in 0..point.len {
            let j = point.nodes[k];
            let f = point.weights[k] * lam * nrm;
            match contact.nodes.iter().position(|&i| i == j) {
                Some(q) => shares[q] += f,
                None => {
                    contact.nodes.push(j);
                    shares.push(f);
                }
            }
        }
    }
    for f in &shares {
        contact.node_force.push(f.norm());
        contact.node_normal.push(f.try_normalize(0.0).unwrap_or_else(Vec3::zeros));
    }
    contact.batch_forces = shares;
    solves
}

/// `contact.response = S⁻¹ Σ_p λ_p n_p w_p` for the active set's forces
/// (`w_p` the point's node weights); returns the bulk's share
/// `Σ_p λ_p n_pᵀ(S⁻¹v)_p / (1 + vᵀS⁻¹u)` that Sherman-Morrison takes off
/// along `S⁻¹u` (0 without a rank-one).
fn respond(contact: &mut Contact, rank_one: Option<RankOne<'_>>, compliance: &mut dyn Compliance) -> f64 {
    contact.batch.clear();
    contact.active_forces.clear();
    for (p, &cp) in contact.active.iter().enumerate() {
        for (j, w) in contact.candidates[cp].free_nodes() {
            contact.batch.push(j);
            contact.active_forces.push(w * contact.lambda[p] * contact.cand_normal[cp]);
        }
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
    /// Forgets the last solve's contact (no tool, or a state set anew).
    pub fn clear_result(&mut self) {
        self.force = Vec3::zeros();
        self.nodes.clear();
        self.node_force.clear();
        self.node_normal.clear();
        self.points.clear();
    }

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
        if !solve_capacitance(contact, k) {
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

/// `n_pᵀ [S⁻¹ (n_q w_q)]_p`: the normal motion of candidate point p per
/// newton on point q (m/N) without the bulk's rank-one, `w` their node
/// weights; both prepared. A held node's block is zero. Symmetric in p, q.
#[inline]
fn response(c: &Contact, compliance: &mut dyn Compliance, p: usize, q: usize) -> f64 {
    let (pp, pq) = (&c.candidates[p], &c.candidates[q]);
    let mut s = 0.0;
    for (i, wi) in pp.free_nodes() {
        for (j, wj) in pq.free_nodes() {
            s += wi * wj * c.cand_normal[p].dot(&(compliance.block(i, j) * c.cand_normal[q]));
        }
    }
    s
}

/// Solves `A y = b` in place in `contact.lambda` for the active set's
/// capacitance `A = A₀ - a bᵀ/d` (§14): `A₀ = contact.a` the symmetric
/// compliance part, `a_p = n_pᵀ(S⁻¹u)_p`, `b_q = n_qᵀ(S⁻¹v)_q`,
/// `d = 1 + vᵀS⁻¹u` the bulk's rank-one (none without a bulk). By Cholesky
/// of `A₀` and Sherman-Morrison on the k×k system, so the solve is exact
/// when `u ≠ v`: the runtime weights' rank-one is unsymmetric, and solving
/// its symmetrised `A` left the active points off the sphere, so the set
/// took points in and dropped them again (111 rounds a step for a held
/// press on the 40,962-node icosphere, 180 ms where 40 ms do). False when
/// `A₀` is not positive definite or `A` is singular.
fn solve_capacitance(contact: &mut Contact, k: usize) -> bool {
    if !cholesky_factor(&contact.a, &mut contact.l, k) {
        return false;
    }
    cholesky_substitute(&contact.l, &mut contact.lambda, k);
    if contact.cand_u_normal.is_empty() {
        return true;
    }
    let z = &mut contact.rank_one_scratch;
    z.clear();
    z.extend(contact.active.iter().map(|&c| contact.cand_u_normal[c]));
    cholesky_substitute(&contact.l, z, k);
    let (mut bz, mut by) = (0.0, 0.0);
    for (p, &c) in contact.active.iter().enumerate() {
        bz += contact.cand_v_normal[c] * z[p];
        by += contact.cand_v_normal[c] * contact.lambda[p];
    }
    let denominator = contact.rank_one_denominator - bz;
    if !(denominator.abs() > 1e-12 * contact.rank_one_denominator.abs()) {
        return false;
    }
    for (y, zp) in contact.lambda.iter_mut().zip(z.iter()) {
        *y += zp * by / denominator;
    }
    true
}

/// Solves the dense symmetric positive definite `A y = b` (k × k, row-major)
/// in place in `b` with `l` as the factor's storage; false if A is not
/// positive definite.
#[cfg(test)]
fn cholesky_solve(a: &[f64], l: &mut [f64], b: &mut [f64], k: usize) -> bool {
    if !cholesky_factor(a, l, k) {
        return false;
    }
    cholesky_substitute(l, b, k);
    true
}

/// The lower Cholesky factor of the symmetric `A` (k × k, row-major) into
/// `l`; false if A is not positive definite.
fn cholesky_factor(a: &[f64], l: &mut [f64], k: usize) -> bool {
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
    true
}

/// `b ← (L Lᵀ)⁻¹ b` with the factor of `cholesky_factor`.
fn cholesky_substitute(l: &[f64], b: &mut [f64], k: usize) {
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
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `S⁻¹ = I/k` a node: each node moves by its own force over `k`.
    struct Springs {
        k: f64,
    }

    impl Compliance for Springs {
        fn prepare(&mut self, _nodes: &[usize]) -> usize {
            0
        }
        fn block(&mut self, i: usize, j: usize) -> Mat3 {
            if i == j { Mat3::identity() / self.k } else { Mat3::zeros() }
        }
        fn response(&mut self, nodes: &[usize], forces: &[Vec3], out: &mut [f64]) {
            out.iter_mut().for_each(|v| *v = 0.0);
            for (&j, f) in nodes.iter().zip(forces) {
                for a in 0..3 {
                    out[3 * j + a] += f[a] / self.k;
                }
            }
        }
    }

    #[test]
    fn closest_point_of_a_triangle_in_each_region() {
        let (a, b, c) = (Vec3::zeros(), Vec3::x(), Vec3::y());
        let w = |p: Vec3| closest_on_triangle(p, a, b, c).unwrap();
        assert_eq!(w(Vec3::new(0.25, 0.25, 1.0)), [0.5, 0.25, 0.25]); // over the interior
        assert_eq!(w(Vec3::new(0.5, -1.0, 0.3)), [0.5, 0.5, 0.0]); // beside edge ab
        assert_eq!(w(Vec3::new(1.0, 1.0, 0.0)), [0.0, 0.5, 0.5]); // beside edge bc
        assert_eq!(w(Vec3::new(-1.0, -1.0, 2.0)), [1.0, 0.0, 0.0]); // past corner a
        assert_eq!(w(Vec3::new(2.0, -0.5, 0.0)), [0.0, 1.0, 0.0]); // past corner b
        // A triangle flattened onto a segment still has its closest point.
        assert_eq!(closest_on_triangle(Vec3::new(0.5, 1.0, 0.0), a, b, 2.0 * b), Some([0.5, 0.5, 0.0]));
        assert!(closest_on_triangle(Vec3::new(f64::NAN, 0.0, 0.0), a, b, c).is_none());
    }

    #[test]
    fn allowance_is_the_sagitta_of_a_face_whose_corners_touch_the_sphere() {
        // A circle of radius 0.6 on a sphere of radius 1 sits 0.8 from its
        // centre: the sphere reaches 0.2 past it.
        assert!((allowance(1.0, 0.6) - 0.2 - TIE).abs() < 1e-15);
        assert_eq!(allowance(2.0, 0.0), 2.0 * TIE);
        let wide = 1.0 - std::f64::consts::FRAC_1_SQRT_2 + TIE;
        assert!((allowance(1.0, 0.9) - wide).abs() < 1e-15 && (allowance(1.0, 5.0) - wide).abs() < 1e-15);
    }

    #[test]
    fn an_unsymmetric_rank_one_closes_every_active_gap() {
        // Regression: the runtime weights' bulk rank-one `u vᵀ` has u ≠ v;
        // with it symmetrised the solved forces left the active nodes off
        // the sphere, and a held press took 111 active-set rounds a step.
        // Four nodes in the plane z = 0 under a sphere pressed 0.3 in, on
        // S = k I plus u vᵀ: the forces must close each active gap, push,
        // and satisfy (S + u vᵀ) Δ = F exactly.
        let (r, k, depth) = (1.0, 40.0, 0.3);
        let x = vec![Vec3::new(0.2, 0.0, 0.0), Vec3::new(-0.1, 0.25, 0.0), Vec3::new(-0.15, -0.2, 0.0), Vec3::new(0.05, 0.05, 0.0)];
        let tool = SphereTool { centre: Vec3::new(0.0, 0.0, r - depth), radius: r };
        let u: Vec<f64> = (0..12).map(|d| 3.0 + (d % 5) as f64).collect();
        let v: Vec<f64> = (0..12).map(|d| if d % 3 == 2 { 2.0 } else { -0.5 * (d % 4) as f64 }).collect();
        let s_inv_u: Vec<f64> = u.iter().map(|a| a / k).collect();
        let s_inv_v: Vec<f64> = v.iter().map(|a| a / k).collect();
        let denominator = 1.0 + v.iter().zip(&s_inv_u).map(|(a, b)| a * b).sum::<f64>();
        let rank_one = RankOne { s_inv_u: &s_inv_u, s_inv_v: &s_inv_v, denominator };
        let mut contact = Contact { tool: Some(tool), ..Default::default() };
        let mut delta = vec![0.0; 12];
        solve_contact(&mut contact, &x, 4, &[], &[false; 12], &mut delta, Some(rank_one), &mut Springs { k });
        assert!(contact.converged && contact.rounds <= 2, "{} rounds", contact.rounds);
        assert!(!contact.nodes.is_empty());
        let mut force = vec![0.0; 12];
        for (q, &j) in contact.nodes.iter().enumerate() {
            assert!(contact.node_force[q] > 0.0, "node {j} pulls");
            let d = x[j] - tool.centre;
            let (gap, normal) = (d.norm() - r, d.normalize());
            let dj = Vec3::new(delta[3 * j], delta[3 * j + 1], delta[3 * j + 2]);
            assert!((gap + normal.dot(&dj)).abs() < 1e-12, "node {j} left {:e} off the sphere", gap + normal.dot(&dj));
            for a in 0..3 {
                force[3 * j + a] = contact.node_force[q] * contact.node_normal[q][a];
            }
        }
        let v_delta: f64 = v.iter().zip(&delta).map(|(a, b)| a * b).sum();
        for d in 0..12 {
            assert!((k * delta[d] + u[d] * v_delta - force[d]).abs() < 1e-10, "dof {d}");
        }
    }

    /// A fingertip pressed into the middle of a triangle wider than itself:
    /// its corners stay outside the sphere, so a contact on nodes alone
    /// feels nothing; the triangle's point takes the force.
    #[test]
    fn a_sphere_between_the_corners_pushes_the_triangle() {
        let (r, k, depth) = (1.0, 50.0, 0.4);
        // Equilateral, circumradius 3 about the origin, in the plane z = 0.
        let x: Vec<Vec3> = (0..3)
            .map(|i| {
                let t = 2.0 * std::f64::consts::PI * i as f64 / 3.0;
                Vec3::new(3.0 * t.cos(), 3.0 * t.sin(), 0.0)
            })
            .collect();
        // Its outward side is +z (counter-clockwise seen from there).
        let tool = SphereTool { centre: Vec3::new(0.0, 0.0, r - depth), radius: r };
        let push = |triangles: &[[usize; 3]]| {
            let mut contact = Contact { tool: Some(tool), ..Default::default() };
            let mut delta = vec![0.0; 9];
            solve_contact(&mut contact, &x, 3, triangles, &[false; 9], &mut delta, None, &mut Springs { k });
            (contact, delta)
        };
        let (alone, delta) = push(&[]);
        assert!(alone.points.is_empty() && alone.force == Vec3::zeros() && delta.iter().all(|&d| d == 0.0));

        let (contact, delta) = push(&[[0, 1, 2]]);
        // The point at the centroid moves by Σ w² λ / k = λ / (3k) along -z
        // and must close the gap depth - allowance.
        let a = allowance(r, 3.0);
        let lambda = 3.0 * k * (depth - a);
        assert_eq!(contact.points.len(), 1);
        assert!((contact.force + Vec3::new(0.0, 0.0, lambda)).norm() < 1e-12 * lambda, "{:?}", contact.force);
        // Each corner carries a third and moves by (depth - allowance).
        for j in 0..3 {
            assert!((delta[3 * j + 2] + (depth - a)).abs() < 1e-12 && delta[3 * j].abs() < 1e-12);
            assert!((contact.node_force[contact.nodes.iter().position(|&i| i == j).unwrap()] - lambda / 3.0).abs() < 1e-12);
        }
        let moved: Vec<Vec3> = (0..3).map(|j| x[j] + Vec3::new(delta[3 * j], delta[3 * j + 1], delta[3 * j + 2])).collect();
        assert!(contact.points[0].gap(&moved, &tool).abs() < 1e-12);
        // From behind (a sphere the face has passed), it pushes nothing.
        let mut behind = Contact { tool: Some(SphereTool { centre: -tool.centre, radius: r }), ..Default::default() };
        solve_contact(&mut behind, &x, 3, &[[0, 1, 2]], &[false; 9], &mut vec![0.0; 9], None, &mut Springs { k });
        assert!(behind.points.is_empty());
    }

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
