//! Surface geometry: the closed triangle mesh and the quantities the model
//! derives from it (docs/model.md §1).
//!
//! Every function here is pure: positions in, numbers out. Positions are in
//! metres, areas in m², volumes in m³.

use crate::error::{Error, Result};
use nalgebra::{Matrix3, Vector3};
use std::collections::HashMap;

pub type Vec3 = Vector3<f64>;
pub type Mat3 = Matrix3<f64>;

/// A closed, manifold, outward-oriented triangle surface.
#[derive(Clone, Debug)]
pub struct SurfaceMesh {
    /// Rest positions `X_i`, shape (n,), metres.
    pub vertices: Vec<Vec3>,
    /// Triangles, counter-clockwise seen from outside, shape (m,).
    pub triangles: Vec<[usize; 3]>,
}

/// One undirected edge and the (one or two) triangles on either side.
#[derive(Clone, Copy, Debug)]
pub struct Edge {
    pub nodes: [usize; 2],
    /// The two triangles sharing the edge.
    pub triangles: [usize; 2],
}

impl SurfaceMesh {
    /// Builds a mesh and checks it: finite coordinates, valid indices, no
    /// degenerate or duplicate triangles, every edge shared by exactly two
    /// triangles traversed in opposite directions, positive enclosed volume.
    pub fn new(vertices: Vec<Vec3>, triangles: Vec<[usize; 3]>) -> Result<Self> {
        let mesh = SurfaceMesh { vertices, triangles };
        mesh.check()?;
        Ok(mesh)
    }

    pub fn n_nodes(&self) -> usize {
        self.vertices.len()
    }

    fn check(&self) -> Result<()> {
        let n = self.vertices.len();
        if n < 4 || self.triangles.len() < 4 {
            return Err(Error::mesh(format!(
                "a closed surface needs at least 4 vertices and 4 triangles, got {} and {}",
                n,
                self.triangles.len()
            )));
        }
        if let Some(i) = self.vertices.iter().position(|v| !v.iter().all(|c| c.is_finite())) {
            return Err(Error::mesh(format!(
                "vertex {i} has a non-finite coordinate {:?}; remove NaN/inf values from the mesh",
                self.vertices[i].as_slice()
            )));
        }
        let mut mean_area = 0.0;
        for (t, tri) in self.triangles.iter().enumerate() {
            if let Some(&bad) = tri.iter().find(|&&i| i >= n) {
                return Err(Error::mesh(format!(
                    "triangle {t} refers to vertex {bad}, but there are only {n} vertices"
                )));
            }
            if tri[0] == tri[1] || tri[1] == tri[2] || tri[0] == tri[2] {
                return Err(Error::mesh(format!(
                    "triangle {t} {:?} repeats a vertex (degenerate); repair the mesh to drop it",
                    tri
                )));
            }
            mean_area += self.triangle_area(t);
        }
        mean_area /= self.triangles.len() as f64;
        for t in 0..self.triangles.len() {
            if self.triangle_area(t) <= 1e-10 * mean_area {
                return Err(Error::mesh(format!(
                    "triangle {t} {:?} has zero area (degenerate); repair the mesh to drop it",
                    self.triangles[t]
                )));
            }
        }
        let mut seen: HashMap<[usize; 3], usize> = HashMap::new();
        for (t, tri) in self.triangles.iter().enumerate() {
            let mut key = *tri;
            key.sort_unstable();
            if let Some(first) = seen.insert(key, t) {
                return Err(Error::mesh(format!(
                    "triangles {first} and {t} use the same vertices {key:?} (duplicate face)"
                )));
            }
        }
        // Directed half-edges: a closed consistently oriented manifold uses
        // each directed edge exactly once and its reverse exactly once.
        let mut directed: HashMap<(usize, usize), usize> = HashMap::new();
        for (t, tri) in self.triangles.iter().enumerate() {
            for k in 0..3 {
                let (a, b) = (tri[k], tri[(k + 1) % 3]);
                if let Some(other) = directed.insert((a, b), t) {
                    let undirected_count = self
                        .triangles
                        .iter()
                        .filter(|s| s.contains(&a) && s.contains(&b))
                        .count();
                    if undirected_count > 2 {
                        return Err(Error::mesh(format!(
                            "edge ({a}, {b}) is shared by {undirected_count} triangles (non-manifold edge)"
                        )));
                    }
                    return Err(Error::mesh(format!(
                        "triangles {other} and {t} traverse edge ({a}, {b}) in the same direction \
                         (inconsistent orientation); repair the mesh to re-orient its faces"
                    )));
                }
            }
        }
        for (&(a, b), &t) in &directed {
            if !directed.contains_key(&(b, a)) {
                return Err(Error::mesh(format!(
                    "edge ({a}, {b}) of triangle {t} has no neighbour on the other side: \
                     the surface is open (a hole); close it before simulating"
                )));
            }
        }
        // A manifold vertex has one fan of triangles: walking from triangle
        // to triangle around it must visit all of its triangles.
        let mut next: HashMap<(usize, usize), usize> = HashMap::with_capacity(3 * self.triangles.len());
        let mut incident = vec![0usize; n];
        let mut start: Vec<Option<(usize, usize)>> = vec![None; n];
        for tri in &self.triangles {
            for k in 0..3 {
                let (i, j, l) = (tri[k], tri[(k + 1) % 3], tri[(k + 2) % 3]);
                next.insert((i, j), l);
                incident[i] += 1;
                start[i].get_or_insert((i, j));
            }
        }
        for i in 0..n {
            let Some((_, j0)) = start[i] else { continue };
            let (mut j, mut count) = (j0, 0usize);
            loop {
                count += 1;
                j = next[&(i, j)];
                if j == j0 || count > incident[i] {
                    break;
                }
            }
            if count < incident[i] {
                return Err(Error::mesh(format!(
                    "vertex {i} joins separate fans of triangles ({count} of its {} triangles in one fan): \
                     a non-manifold vertex; split it into one vertex per fan",
                    incident[i]
                )));
            }
        }
        let mut used = vec![false; n];
        for tri in &self.triangles {
            for &i in tri {
                used[i] = true;
            }
        }
        if let Some(i) = used.iter().position(|u| !u) {
            return Err(Error::mesh(format!(
                "vertex {i} belongs to no triangle (unreferenced); repair the mesh to drop it"
            )));
        }
        let v = enclosed_volume(&self.vertices, &self.triangles);
        if v <= 0.0 {
            return Err(Error::mesh(format!(
                "the enclosed volume is {v:.3e} m^3 <= 0: the triangles face inward; flip them"
            )));
        }
        Ok(())
    }

    pub fn triangle_area(&self, t: usize) -> f64 {
        let [a, b, c] = self.triangles[t];
        0.5 * (self.vertices[b] - self.vertices[a])
            .cross(&(self.vertices[c] - self.vertices[a]))
            .norm()
    }

    /// Unit outward normal of triangle `t` at rest.
    pub fn triangle_normal(&self, t: usize) -> Vec3 {
        let [a, b, c] = self.triangles[t];
        (self.vertices[b] - self.vertices[a])
            .cross(&(self.vertices[c] - self.vertices[a]))
            .normalize()
    }

    /// Each vertex's neighbours along the triangles' edges (each listed
    /// once per incident triangle side; order unspecified).
    pub fn vertex_neighbours(&self) -> Vec<Vec<usize>> {
        let mut nb = vec![Vec::new(); self.vertices.len()];
        for t in &self.triangles {
            for a in 0..3 {
                let (i, j) = (t[a], t[(a + 1) % 3]);
                nb[i].push(j);
                nb[j].push(i);
            }
        }
        nb
    }

    /// The unique edges with their two adjacent triangles, sorted by nodes.
    pub fn edges(&self) -> Vec<Edge> {
        let mut map: HashMap<(usize, usize), [usize; 2]> = HashMap::new();
        for (t, tri) in self.triangles.iter().enumerate() {
            for k in 0..3 {
                let (a, b) = (tri[k], tri[(k + 1) % 3]);
                let key = (a.min(b), a.max(b));
                map.entry(key)
                    .and_modify(|e| e[1] = t)
                    .or_insert([t, usize::MAX]);
            }
        }
        let mut edges: Vec<Edge> = map
            .into_iter()
            .map(|((a, b), tris)| Edge { nodes: [a, b], triangles: tris })
            .collect();
        edges.sort_unstable_by_key(|e| e.nodes);
        edges
    }

    /// Triangles containing each node.
    pub fn node_triangles(&self) -> Vec<Vec<usize>> {
        let mut out = vec![Vec::new(); self.n_nodes()];
        for (t, tri) in self.triangles.iter().enumerate() {
            for &i in tri {
                out[i].push(t);
            }
        }
        out
    }

    /// Node area `A_i = Σ_{t∋i} area(t)/3` (docs/model.md §1), m².
    pub fn node_areas(&self) -> Vec<f64> {
        let mut a = vec![0.0; self.n_nodes()];
        for t in 0..self.triangles.len() {
            let share = self.triangle_area(t) / 3.0;
            for &i in &self.triangles[t] {
                a[i] += share;
            }
        }
        a
    }

    /// Node normal `N_i`: area-weighted mean of adjacent face normals (§1).
    pub fn node_normals(&self) -> Vec<Vec3> {
        let mut nrm = vec![Vec3::zeros(); self.n_nodes()];
        for tri in &self.triangles {
            let [a, b, c] = *tri;
            // The cross product is twice the area times the unit normal.
            let w = (self.vertices[b] - self.vertices[a]).cross(&(self.vertices[c] - self.vertices[a]));
            for &i in tri {
                nrm[i] += w;
            }
        }
        nrm.iter().map(|v| v.normalize()).collect()
    }

    /// Normal tensor `P_i = Σ_t (area_t/3) n_t n_tᵀ / A_i` (§5.2): its
    /// eigenvectors separate the face normals meeting at a crease.
    pub fn node_normal_tensors(&self) -> Vec<Mat3> {
        let mut p = vec![Mat3::zeros(); self.n_nodes()];
        let mut w = vec![0.0; self.n_nodes()];
        for t in 0..self.triangles.len() {
            let n = self.triangle_normal(t);
            let share = self.triangle_area(t) / 3.0;
            for &i in &self.triangles[t] {
                p[i] += share * n * n.transpose();
                w[i] += share;
            }
        }
        p.iter().zip(&w).map(|(m, &a)| m / a).collect()
    }

    /// Volume centroid of the enclosed solid (§1), metres.
    pub fn volume_centroid(&self) -> Vec3 {
        let mut c = Vec3::zeros();
        let mut v = 0.0;
        for tri in &self.triangles {
            let [a, b, cc] = tri.map(|i| self.vertices[i]);
            let vt = a.dot(&b.cross(&cc)) / 6.0;
            c += vt * (a + b + cc) / 4.0;
            v += vt;
        }
        c / v
    }

    /// Distance from `origin` along unit `dir` to the nearest triangle hit
    /// beyond `min_t` (Möller–Trumbore), or None.
    pub fn ray_cast(&self, origin: &Vec3, dir: &Vec3, min_t: f64) -> Option<f64> {
        let mut best: Option<f64> = None;
        for tri in &self.triangles {
            let [a, b, c] = tri.map(|i| self.vertices[i]);
            if let Some(t) = ray_triangle(origin, dir, &a, &b, &c) {
                if t > min_t && best.is_none_or(|b| t < b) {
                    best = Some(t);
                }
            }
        }
        best
    }
}

/// The ray parameter where `origin + t dir` meets triangle (a, b, c)
/// (Möller–Trumbore, accepting 1e-9 outside its edges in barycentric
/// terms so that a ray through an edge or a vertex is not lost), or None.
#[inline]
pub fn ray_triangle(origin: &Vec3, dir: &Vec3, a: &Vec3, b: &Vec3, c: &Vec3) -> Option<f64> {
    let e1 = b - a;
    let e2 = c - a;
    let p = dir.cross(&e2);
    let det = e1.dot(&p);
    if det.abs() < 1e-300 {
        return None;
    }
    let inv = 1.0 / det;
    let s = origin - a;
    let u = s.dot(&p) * inv;
    if !(-1e-9..=1.0 + 1e-9).contains(&u) {
        return None;
    }
    let q = s.cross(&e1);
    let v = dir.dot(&q) * inv;
    if v < -1e-9 || u + v > 1.0 + 1e-9 {
        return None;
    }
    Some(e2.dot(&q) * inv)
}

/// Enclosed volume `V = 1/6 Σ_t x_a·(x_b × x_c)` (§1), m³.
pub fn enclosed_volume(x: &[Vec3], triangles: &[[usize; 3]]) -> f64 {
    triangles
        .iter()
        .map(|&[a, b, c]| x[a].dot(&x[b].cross(&x[c])))
        .sum::<f64>()
        / 6.0
}

/// Volume gradient `g_i = ∂V/∂x_i = 1/6 Σ_{t∋i} x_b × x_c` (§1), written
/// into `g`, m².
pub fn volume_gradient(x: &[Vec3], triangles: &[[usize; 3]], g: &mut [Vec3]) {
    g.iter_mut().for_each(|v| *v = Vec3::zeros());
    for &[a, b, c] in triangles {
        g[a] += x[b].cross(&x[c]) / 6.0;
        g[b] += x[c].cross(&x[a]) / 6.0;
        g[c] += x[a].cross(&x[b]) / 6.0;
    }
}

/// Enclosed volume from positions and the volume gradient there, m³: V is
/// homogeneous of degree 3 in x, so `V = ⅓ Σ x_i·g_i` (Euler). The force
/// evaluation uses it to skip a second pass over the triangles, and the
/// model's rest volume is computed the same way so that `V(X) - V0` is
/// exactly zero at rest.
pub fn volume_from_gradient(x: &[Vec3], g: &[Vec3]) -> f64 {
    x.iter().zip(g).map(|(xi, gi)| xi.dot(gi)).sum::<f64>() / 3.0
}

/// Skew matrix `[v]×` with `[v]× w = v × w`.
pub fn skew(v: &Vec3) -> Mat3 {
    Mat3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}
