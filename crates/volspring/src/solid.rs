//! The solid under the surface: linear tetrahedra with a nodally averaged
//! volumetric strain (docs/model.md §13).
//!
//! This stage turns a tetrahedral mesh of the closed surface (the surface
//! nodes first) into the constant stiffness `K` of small-strain linear
//! elasticity, stored as 3×3 blocks: one diagonal block per node and one
//! block per coupled node pair. Everything the default model feels (the
//! press, sag, bending) comes from this matrix.

use std::collections::HashMap;

use crate::error::{Error, Result};
use crate::geometry::{Mat3, Vec3};
use crate::tissue::ElementModuli;

/// The assembled solid: `K = Σ_e K_dev,e + Σ_a (κ/V_a) b_a b_aᵀ` (§13.2).
pub struct SolidStiffness {
    /// Diagonal blocks `K_ii`, N/m, shape (n,).
    pub diagonal: Vec<Mat3>,
    /// Coupled pairs `[i, j]` with `i < j`, sorted.
    pub pairs: Vec<[usize; 2]>,
    /// Off-diagonal blocks `K_ij` (row node i, column node j) of each pair, N/m.
    /// `K_ji = K_ijᵀ`.
    pub blocks: Vec<Mat3>,
    /// Node volume `V_a = Σ_{e∋a} V_e/4`, m³, shape (n,).
    pub node_volume: Vec<f64>,
    /// Total volume of the tetrahedra, m³.
    pub volume: f64,
}

/// Gradients of the four barycentric (P1 shape) functions of a tetrahedron
/// and its volume (positive for a positively oriented tetrahedron).
pub fn shape_gradients(x: [Vec3; 4]) -> (f64, [Vec3; 4]) {
    let d = Mat3::from_columns(&[x[1] - x[0], x[2] - x[0], x[3] - x[0]]);
    let vol = d.determinant() / 6.0;
    // Rows of D⁻¹ are the gradients of the barycentric coordinates 1..3.
    let inv = d.try_inverse().unwrap_or_else(Mat3::zeros);
    let g1: Vec3 = inv.row(0).transpose();
    let g2: Vec3 = inv.row(1).transpose();
    let g3: Vec3 = inv.row(2).transpose();
    (vol, [-(g1 + g2 + g3), g1, g2, g3])
}

/// Assembles the solid's stiffness for the element moduli `moduli` (§13.2,
/// §15.2): the deviatoric part per element,
/// `K_kl = G_e V_e ((g_k·g_l) I + g_l g_kᵀ - ⅔ g_k g_lᵀ)`, and the
/// volumetric part from the nodally averaged dilatation
/// `θ̄_a = (1/V_a) Σ_{e∋a} (V_e/4) θ_e` with energy `½ κ_a V_a θ̄_a²`, where
/// `κ_a = (1/V_a) Σ_{e∋a} (V_e/4) κ_e` (uniform tissue: `κ_a = κ`).
/// `extra` blocks `(i, j, K_ij)`, `i <= j` (the skin's, §15.3) are added.
pub fn assemble(
    points: &[Vec3],
    tets: &[[usize; 4]],
    moduli: &ElementModuli,
    extra: &[(usize, usize, Mat3)],
) -> Result<SolidStiffness> {
    let n = points.len();
    if moduli.shear.len() != tets.len() || moduli.bulk.len() != tets.len() {
        return Err(Error::Input(format!(
            "{} element moduli for {} tetrahedra",
            moduli.shear.len().min(moduli.bulk.len()),
            tets.len()
        )));
    }
    let mut node_volume = vec![0.0; n];
    let mut grads: Vec<(f64, [Vec3; 4])> = Vec::with_capacity(tets.len());
    let mut total = 0.0;
    let size = points.iter().fold(0.0f64, |m, p| m.max(p.amax()));
    for (t, tet) in tets.iter().enumerate() {
        if tet.iter().any(|&i| i >= n) {
            return Err(Error::Mesh(format!("tetrahedron {t} refers to a point outside 0..{n}")));
        }
        let (vol, g) = shape_gradients(tet.map(|i| points[i]));
        // A sliver below rounding has no usable gradients.
        if !(vol.is_finite() && vol > 1e-15 * size.powi(3).max(1e-300)) {
            return Err(Error::Mesh(format!(
                "tetrahedron {t} has volume {vol:.3e} m³ (it must be positively oriented and not flat)"
            )));
        }
        total += vol;
        for &i in tet {
            node_volume[i] += vol / 4.0;
        }
        grads.push((vol, g));
    }
    if let Some(i) = node_volume.iter().position(|&v| v <= 0.0) {
        return Err(Error::Mesh(format!("point {i} belongs to no tetrahedron")));
    }

    let mut blocks: HashMap<(usize, usize), Mat3> = HashMap::with_capacity(16 * n);
    // Both loops below visit every block (i, j) and its transpose (j, i):
    // only i <= j is stored, the (j, i) block is its transpose.
    let mut add = |i: usize, j: usize, m: Mat3| {
        if i <= j {
            *blocks.entry((i, j)).or_insert_with(Mat3::zeros) += m;
        }
    };
    // §13.2 deviatoric part.
    for ((tet, (vol, g)), &g_mod) in tets.iter().zip(&grads).zip(&moduli.shear) {
        for k in 0..4 {
            for l in 0..4 {
                let m = g_mod
                    * vol
                    * (Mat3::identity() * g[k].dot(&g[l]) + g[l] * g[k].transpose()
                        - (2.0 / 3.0) * g[k] * g[l].transpose());
                add(tet[k], tet[l], m);
            }
        }
    }
    // §13.2 volumetric part: b_a has one 3-vector per node i of the
    // elements around a, b_{a,i} = Σ_{e∋a,i} (V_e/4) g_{e,i}.
    let mut node_tets: Vec<Vec<usize>> = vec![Vec::new(); n];
    // §15.2: the bulk modulus of node a's share of volume, V_a κ_a.
    let mut node_bulk_volume = vec![0.0; n];
    for (t, tet) in tets.iter().enumerate() {
        for &a in tet {
            node_tets[a].push(t);
            node_bulk_volume[a] += grads[t].0 / 4.0 * moduli.bulk[t];
        }
    }
    let mut b: Vec<(usize, Vec3)> = Vec::new();
    for a in 0..n {
        b.clear();
        for &t in &node_tets[a] {
            let (vol, g) = &grads[t];
            for (k, &i) in tets[t].iter().enumerate() {
                let w = vol / 4.0 * g[k];
                match b.iter_mut().find(|(j, _)| *j == i) {
                    Some((_, v)) => *v += w,
                    None => b.push((i, w)),
                }
            }
        }
        // κ_a / V_a = (V_a κ_a) / V_a².
        let c = node_bulk_volume[a] / (node_volume[a] * node_volume[a]);
        for &(i, bi) in &b {
            for &(j, bj) in &b {
                add(i, j, c * bi * bj.transpose());
            }
        }
    }

    for &(i, j, m) in extra {
        if i.max(j) >= n {
            return Err(Error::Input(format!("an added stiffness block refers to node {} of {n}", i.max(j))));
        }
        add(i, j, m);
    }
    let mut diagonal = vec![Mat3::zeros(); n];
    let mut off: Vec<([usize; 2], Mat3)> = Vec::with_capacity(blocks.len());
    for ((i, j), m) in blocks {
        if i == j {
            // Symmetrise away rounding: K_ii is symmetric in exact arithmetic.
            diagonal[i] = 0.5 * (m + m.transpose());
        } else {
            off.push(([i, j], m));
        }
    }
    off.sort_unstable_by_key(|(p, _)| *p);
    Ok(SolidStiffness {
        diagonal,
        pairs: off.iter().map(|(p, _)| *p).collect(),
        blocks: off.into_iter().map(|(_, m)| m).collect(),
        node_volume,
        volume: total,
    })
}
