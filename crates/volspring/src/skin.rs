//! The skin: a thin elastic shell on the surface triangles (docs/model.md
//! §15.3), stretching and bending with the tissue under it.
//!
//! Skin is 1.5-2 mm thick and ~20x stiffer than fat; a tetrahedral mesh
//! whose elements are several millimetres cannot hold it as a layer of
//! volume (smearing it over an element stiffens bending by the cube of the
//! thickness ratio). As a shell it lives on the surface, where the paper
//! put its skin springs: a linear plane-stress membrane per triangle and a
//! linearised hinge per edge, both constant matrices added to the solid's.

use crate::error::{Error, Result};
use crate::geometry::{Mat3, SurfaceMesh, Vec3};

/// A skin layer over the whole surface.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Skin {
    /// Thickness `t`, m (breast skin: 1.5-2 mm).
    pub thickness: f64,
    /// Young's modulus `E_s`, Pa (breast skin: ~56 kPa at small strain).
    pub youngs_modulus: f64,
    /// Poisson's ratio `ν_s`, in (-1, 0.5).
    pub poisson_ratio: f64,
}

impl Skin {
    pub fn validate(&self) -> Result<()> {
        let Skin { thickness: t, youngs_modulus: e, poisson_ratio: nu } = *self;
        if !(t.is_finite() && t > 0.0) {
            return Err(Error::Material(format!("skin thickness = {t} m must be positive and finite (skin: 1.5e-3-2e-3 m)")));
        }
        if !(e.is_finite() && e > 0.0 && e <= crate::material::MAX_YOUNGS_MODULUS) {
            return Err(Error::Material(format!(
                "skin Young's modulus = {e} Pa must be positive and at most {:e} Pa (skin: ~5.6e4 Pa)",
                crate::material::MAX_YOUNGS_MODULUS
            )));
        }
        if !nu.is_finite() || nu <= -1.0 || nu >= 0.5 {
            return Err(Error::Material(format!("skin Poisson's ratio = {nu} must lie in (-1, 0.5)")));
        }
        Ok(())
    }

    /// Bending stiffness `D = E t³ / (12 (1 - ν²))`, N·m.
    pub fn bending_stiffness(&self) -> f64 {
        let Skin { thickness: t, youngs_modulus: e, poisson_ratio: nu } = *self;
        e * t.powi(3) / (12.0 * (1.0 - nu * nu))
    }
}

/// Gradients of the barycentric functions of triangle `x` within its
/// plane, 1/m, and its area, m².
fn triangle_gradients(x: [Vec3; 3]) -> (f64, [Vec3; 3]) {
    let (e1, e2) = (x[1] - x[0], x[2] - x[0]);
    let area = 0.5 * e1.cross(&e2).norm();
    // Rows of the pseudo-inverse (GᵀG)⁻¹Gᵀ of G = [e1 e2] are ∇λ1, ∇λ2.
    let (a, b, c) = (e1.dot(&e1), e1.dot(&e2), e2.dot(&e2));
    let det = a * c - b * b;
    let g1 = (e1 * c - e2 * b) / det;
    let g2 = (e2 * a - e1 * b) / det;
    (area, [-(g1 + g2), g1, g2])
}

/// The skin's stiffness blocks `(i, j, K_ij)` with `i <= j`, N/m, over the
/// closed `surface` at rest (§15.3): per triangle the membrane
/// `K_kl = t A [μ ((g_k·g_l) P + g_l g_kᵀ) + λ g_k g_lᵀ]` (plane stress,
/// `μ = E/(2(1+ν))`, `λ = Eν/(1-ν²)`, `P = I - n nᵀ`), and per edge the
/// hinge `k_e ∇θ ∇θᵀ` with `k_e = D |e|² / (A_1 + A_2)`.
pub fn skin_blocks(surface: &SurfaceMesh, skin: &Skin) -> Result<Vec<(usize, usize, Mat3)>> {
    skin.validate()?;
    let Skin { thickness: t, youngs_modulus: e, poisson_ratio: nu } = *skin;
    let mu = e / (2.0 * (1.0 + nu));
    let lambda = e * nu / (1.0 - nu * nu);
    let mut out = Vec::with_capacity(6 * surface.triangles.len() + 10 * surface.triangles.len());
    let mut push = |i: usize, j: usize, m: Mat3| {
        if i <= j {
            out.push((i, j, m));
        }
    };
    let x = &surface.vertices;
    for (k, tri) in surface.triangles.iter().enumerate() {
        let (area, g) = triangle_gradients(tri.map(|i| x[i]));
        if !(area.is_finite() && area > 0.0) {
            return Err(Error::Mesh(format!("surface triangle {k} is degenerate (area {area:.3e} m²)")));
        }
        let n = (x[tri[1]] - x[tri[0]]).cross(&(x[tri[2]] - x[tri[0]])).normalize();
        let p = Mat3::identity() - n * n.transpose();
        for a in 0..3 {
            for b in 0..3 {
                let m = t * area * (mu * (p * g[a].dot(&g[b]) + g[b] * g[a].transpose()) + lambda * g[a] * g[b].transpose());
                push(tri[a], tri[b], m);
            }
        }
    }
    let d = skin.bending_stiffness();
    for edge in surface.edges() {
        // A border edge (an open test mesh) has no hinge.
        if edge.triangles[1] == usize::MAX {
            continue;
        }
        let [a, b] = edge.nodes;
        let (nodes, grad, k_e) = hinge(surface, a, b, edge.triangles);
        let k_e = d * k_e;
        for p in 0..4 {
            for q in 0..4 {
                push(nodes[p], nodes[q], k_e * grad[p] * grad[q].transpose());
            }
        }
    }
    Ok(out)
}

/// The hinge of edge `(a, b)` between triangles `tris`: its four nodes
/// `[a, b, o1, o2]`, the gradient of the dihedral angle with respect to
/// each (1/m, §15.3) and `|e|² / (A_1 + A_2)` (dimensionless).
fn hinge(surface: &SurfaceMesh, a: usize, b: usize, tris: [usize; 2]) -> ([usize; 4], [Vec3; 4], f64) {
    let x = &surface.vertices;
    let e = x[b] - x[a];
    let l2 = e.norm_squared();
    let mut nodes = [a, b, 0, 0];
    let mut grad = [Vec3::zeros(); 4];
    let mut area_sum = 0.0;
    for (s, &t) in tris.iter().enumerate() {
        let tri = surface.triangles[t];
        let o = tri.iter().copied().find(|&i| i != a && i != b).unwrap_or(a);
        nodes[2 + s] = o;
        // The triangle's own outward normal: on a closed, outward surface
        // both sides agree on what "folding outward" means.
        let cr = (x[tri[1]] - x[tri[0]]).cross(&(x[tri[2]] - x[tri[0]]));
        let area = 0.5 * cr.norm();
        area_sum += area;
        let n = cr / (2.0 * area);
        let h = 2.0 * area / l2.sqrt();
        let alpha = (x[o] - x[a]).dot(&e) / l2;
        // Lifting o along n by δ turns its triangle by δ/h about the edge;
        // the edge's nodes share the opposite lift by where o projects
        // onto the edge, so translations and rotations turn nothing.
        grad[2 + s] = n / h;
        grad[0] -= (1.0 - alpha) * n / h;
        grad[1] -= alpha * n / h;
    }
    (nodes, grad, l2 / area_sum)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shapes;

    fn energy(blocks: &[(usize, usize, Mat3)], u: &[Vec3]) -> f64 {
        // ½ uᵀ K u over the upper triangle: off-diagonal blocks count twice.
        blocks
            .iter()
            .map(|&(i, j, m)| if i == j { 0.5 * u[i].dot(&(m * u[i])) } else { u[i].dot(&(m * u[j])) })
            .sum()
    }

    fn skin() -> Skin {
        Skin { thickness: 0.0015, youngs_modulus: 56e3, poisson_ratio: 0.45 }
    }

    #[test]
    fn rigid_motions_store_no_energy() {
        let mesh = shapes::icosphere(3, 0.05);
        let k = skin_blocks(&mesh, &skin()).unwrap();
        let t = Vec3::new(1e-3, -2e-3, 5e-4);
        let w = Vec3::new(0.3, -0.2, 0.5) * 1e-2;
        let c = Vec3::new(0.01, 0.02, -0.01);
        // A stretch for scale: the energies of rigid motions must vanish against it.
        let stretch: Vec<Vec3> = mesh.vertices.iter().map(|p| p * 1e-2).collect();
        let scale = energy(&k, &stretch);
        assert!(scale > 0.0);
        for u in [vec![t; mesh.vertices.len()], mesh.vertices.iter().map(|p| w.cross(&(p - c))).collect()] {
            assert!(energy(&k, &u).abs() < 1e-10 * scale, "{} vs {scale}", energy(&k, &u));
        }
    }

    #[test]
    fn a_uniform_stretch_stores_the_plane_stress_energy() {
        // A sphere of radius R stretched radially by ε: every triangle has
        // the in-plane strain ε I₂ (to first order), so the membrane stores
        // t A (μ 2ε² + λ/2 (2ε)²) and the hinges nothing (angles unchanged).
        let (r, eps) = (0.05, 1e-3);
        let mesh = shapes::icosphere(3, r);
        let s = skin();
        let k = skin_blocks(&mesh, &s).unwrap();
        let u: Vec<Vec3> = mesh.vertices.iter().map(|p| p * eps).collect();
        let mu = s.youngs_modulus / (2.0 * (1.0 + s.poisson_ratio));
        let lambda = s.youngs_modulus * s.poisson_ratio / (1.0 - s.poisson_ratio.powi(2));
        let area: f64 = (0..mesh.triangles.len()).map(|t| mesh.triangle_area(t)).sum();
        let want = s.thickness * area * (2.0 * mu * eps * eps + 2.0 * lambda * eps * eps);
        let got = energy(&k, &u);
        assert!((got / want - 1.0).abs() < 1e-9, "{got} vs {want}");
    }

    #[test]
    fn the_hinge_gradient_is_the_derivative_of_the_dihedral_angle() {
        let mesh = shapes::icosphere(2, 0.05);
        let x = &mesh.vertices;
        let angle = |y: &[Vec3], tris: [usize; 2]| {
            let n = |t: usize| {
                let [p, q, r] = mesh.triangles[t];
                (y[q] - y[p]).cross(&(y[r] - y[p])).normalize()
            };
            n(tris[0]).dot(&n(tris[1])).clamp(-1.0, 1.0).acos()
        };
        for edge in mesh.edges().into_iter().step_by(37) {
            let [a, b] = edge.nodes;
            let (nodes, grad, _) = hinge(&mesh, a, b, edge.triangles);
            for (p, &i) in nodes.iter().enumerate() {
                for d in 0..3 {
                    let h = 1e-7;
                    let mut y = x.clone();
                    y[i][d] += h;
                    let up = angle(&y, edge.triangles);
                    y[i][d] -= 2.0 * h;
                    let down = angle(&y, edge.triangles);
                    // ∇θ measures the fold toward the outside: lifting o
                    // along its normal. On a convex surface that flattens the
                    // ridge, so the angle between the normals falls: -acos.
                    let fd = -(up - down) / (2.0 * h);
                    assert!((fd - grad[p][d]).abs() < 1e-5 * grad[p].norm(), "node {i} axis {d}: {fd} vs {}", grad[p][d]);
                }
            }
        }
    }

    #[test]
    fn bending_a_plate_into_a_cylinder_stores_half_d_kappa_squared() {
        // An equilateral grid in the plane z = 0, bent by w = κ s²/2 along
        // a direction s: the plate energy is ½ D κ² per area. The hinge sum
        // matches it to the few per cent a regular mesh's anisotropy allows
        // (§15.3); the interior edges only, away from the free border.
        let (a, n) = (1e-3, 30usize);
        let h = a * 3f64.sqrt() / 2.0;
        let mut vertices = Vec::new();
        for j in 0..n {
            for i in 0..n {
                vertices.push(Vec3::new(i as f64 * a + 0.5 * a * (j % 2) as f64, j as f64 * h, 0.0));
            }
        }
        let id = |i: usize, j: usize| j * n + i;
        let mut triangles = Vec::new();
        for j in 0..n - 1 {
            for i in 0..n - 1 {
                if j % 2 == 0 {
                    triangles.push([id(i, j), id(i + 1, j), id(i, j + 1)]);
                    triangles.push([id(i + 1, j), id(i + 1, j + 1), id(i, j + 1)]);
                } else {
                    triangles.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
                    triangles.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                }
            }
        }
        let mesh = SurfaceMesh { vertices, triangles };
        let s = skin();
        let centre = mesh.vertices.iter().sum::<Vec3>() / mesh.vertices.len() as f64;
        let kappa = 1.0;
        for turn in [0.0f64, 0.3, 0.7] {
            let dir = Vec3::new(turn.cos(), turn.sin(), 0.0);
            let u: Vec<Vec3> =
                mesh.vertices.iter().map(|p| Vec3::new(0.0, 0.0, 0.5 * kappa * (p - centre).dot(&dir).powi(2))).collect();
            let (mut e, mut area) = (0.0, 0.0);
            for edge in mesh.edges() {
                let [p, q] = edge.nodes;
                if edge.triangles[1] == usize::MAX {
                    continue;
                }
                let mid = 0.5 * (mesh.vertices[p] + mesh.vertices[q]);
                if (mid - centre).norm() > 0.3 * n as f64 * a {
                    continue;
                }
                let (nodes, grad, k_e) = hinge(&mesh, p, q, edge.triangles);
                let theta: f64 = nodes.iter().zip(&grad).map(|(&i, g)| g.dot(&u[i])).sum();
                e += 0.5 * s.bending_stiffness() * k_e * theta * theta;
                // Each triangle's area is shared by its three edges.
                area += edge.triangles.iter().map(|&t| mesh.triangle_area(t)).sum::<f64>() / 3.0;
            }
            let want = 0.5 * s.bending_stiffness() * kappa * kappa;
            assert!((e / area / want - 1.0).abs() < 0.05, "turn {turn}: {} vs {want}", e / area);
        }
    }
}
