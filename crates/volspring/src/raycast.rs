//! Rays against the surface through a bounding-volume tree (docs/model.md
//! §5.2: every node's column length is a ray cast through the body).
//!
//! A cast against every triangle costs O(T) and the model casts one to
//! three rays per node, so building a 40,962-node model spent 25 s in
//! them; a median-split tree of axis-aligned boxes makes a cast
//! O(log T) with the same per-triangle test and the same answer.

use crate::geometry::{ray_triangle, SurfaceMesh, Vec3};

/// Triangles per leaf.
const LEAF_TRIANGLES: usize = 4;

struct Node {
    lo: Vec3,
    hi: Vec3,
    /// Leaf: `start..start + count` in `order`; inner: children `start`, `start + 1`... (count == 0).
    start: usize,
    count: usize,
}

/// A bounding-volume tree over a mesh's triangles (built once, read-only).
pub struct TriangleTree {
    nodes: Vec<Node>,
    order: Vec<usize>,
    /// Box padding, m: the triangle test accepts hits 1e-9 (barycentric)
    /// outside a triangle, so its box must hold them.
    pad: f64,
}

impl TriangleTree {
    pub fn new(mesh: &SurfaceMesh) -> Self {
        let centroid: Vec<Vec3> = mesh
            .triangles
            .iter()
            .map(|t| (mesh.vertices[t[0]] + mesh.vertices[t[1]] + mesh.vertices[t[2]]) / 3.0)
            .collect();
        let (lo, hi) = bounds(mesh, &(0..mesh.triangles.len()).collect::<Vec<_>>());
        let pad = 1e-6 * (hi - lo).norm().max(f64::MIN_POSITIVE);
        let mut tree = TriangleTree { nodes: Vec::new(), order: (0..mesh.triangles.len()).collect(), pad };
        tree.nodes.push(Node { lo, hi, start: 0, count: 0 });
        let mut stack = vec![(0usize, 0usize, mesh.triangles.len())];
        while let Some((node, begin, end)) = stack.pop() {
            let (lo, hi) = bounds(mesh, &tree.order[begin..end]);
            tree.nodes[node].lo = lo - Vec3::repeat(pad);
            tree.nodes[node].hi = hi + Vec3::repeat(pad);
            if end - begin <= LEAF_TRIANGLES {
                tree.nodes[node].start = begin;
                tree.nodes[node].count = end - begin;
                continue;
            }
            let axis = (hi - lo).imax();
            let mid = (begin + end) / 2;
            tree.order[begin..end].select_nth_unstable_by(mid - begin, |&a, &b| centroid[a][axis].total_cmp(&centroid[b][axis]));
            let left = tree.nodes.len();
            tree.nodes.push(Node { lo, hi, start: 0, count: 0 });
            tree.nodes.push(Node { lo, hi, start: 0, count: 0 });
            tree.nodes[node].start = left;
            stack.push((left, begin, mid));
            stack.push((left + 1, mid, end));
        }
        tree
    }

    /// Distance from `origin` along unit `dir` to the nearest triangle hit
    /// beyond `min_t`, or None: the answer of `SurfaceMesh::ray_cast`.
    pub fn cast(&self, mesh: &SurfaceMesh, origin: &Vec3, dir: &Vec3, min_t: f64) -> Option<f64> {
        let mut best: Option<f64> = None;
        let mut stack = vec![0usize];
        while let Some(k) = stack.pop() {
            let node = &self.nodes[k];
            if !self.box_hit(node, origin, dir, min_t, best.unwrap_or(f64::INFINITY)) {
                continue;
            }
            if node.count > 0 {
                for &t in &self.order[node.start..node.start + node.count] {
                    let [a, b, c] = mesh.triangles[t].map(|i| mesh.vertices[i]);
                    if let Some(d) = ray_triangle(origin, dir, &a, &b, &c) {
                        if d > min_t && best.is_none_or(|b| d < b) {
                            best = Some(d);
                        }
                    }
                }
            } else {
                stack.push(node.start);
                stack.push(node.start + 1);
            }
        }
        best
    }

    /// Whether the ray meets the box for some t in [min_t - pad, max_t + pad].
    fn box_hit(&self, node: &Node, origin: &Vec3, dir: &Vec3, min_t: f64, max_t: f64) -> bool {
        let (mut t0, mut t1) = (min_t - self.pad, max_t + self.pad);
        for a in 0..3 {
            if dir[a] == 0.0 {
                if origin[a] < node.lo[a] || origin[a] > node.hi[a] {
                    return false;
                }
                continue;
            }
            let inv = 1.0 / dir[a];
            let (mut near, mut far) = ((node.lo[a] - origin[a]) * inv, (node.hi[a] - origin[a]) * inv);
            if near > far {
                std::mem::swap(&mut near, &mut far);
            }
            t0 = t0.max(near);
            t1 = t1.min(far);
            if t0 > t1 {
                return false;
            }
        }
        true
    }
}

fn bounds(mesh: &SurfaceMesh, triangles: &[usize]) -> (Vec3, Vec3) {
    let mut lo = Vec3::repeat(f64::INFINITY);
    let mut hi = Vec3::repeat(f64::NEG_INFINITY);
    for &t in triangles {
        for &i in &mesh.triangles[t] {
            lo = lo.inf(&mesh.vertices[i]);
            hi = hi.sup(&mesh.vertices[i]);
        }
    }
    (lo, hi)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tree_gives_the_brute_force_answer() {
        // Rays from every vertex inward along -position and along a skew
        // direction, from inside and outside, on a sphere and a cube: the
        // same triangle test, so the same distance to the last bit.
        for mesh in [crate::shapes::icosphere(3, 0.05), crate::shapes::cube(6, 0.1)] {
            let tree = TriangleTree::new(&mesh);
            let skew = Vec3::new(0.3, -0.5, 0.81).normalize();
            let mut hits = 0;
            for (i, v) in mesh.vertices.iter().enumerate() {
                let inward = (-v).normalize();
                let outside = v * 1.7 + Vec3::new(1e-3 * (i % 7) as f64, 0.0, 0.0);
                for (o, d, min_t) in [(*v, inward, 1e-9), (*v, skew, 1e-9), (outside, inward, 0.0), (0.3 * v, -skew, 0.0)] {
                    let brute = mesh.ray_cast(&o, &d, min_t);
                    assert_eq!(tree.cast(&mesh, &o, &d, min_t), brute, "vertex {i}");
                    hits += brute.is_some() as usize;
                }
            }
            assert!(hits > 2 * mesh.vertices.len(), "too few rays hit: {hits}");
        }
    }
}
