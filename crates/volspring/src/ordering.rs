//! A fill-reducing ordering of the nodes for the Cholesky factor: geometric
//! nested dissection (docs/model.md §8.3).
//!
//! Minimum degree (faer's AMD, the default of a sparse Cholesky) is greedy
//! and local; on the graph of a surface or of a tetrahedral mesh its factor
//! grows faster than nested dissection's (a 2-D graph of n nodes has
//! separators of O(√n) nodes, so nested dissection's factor holds
//! O(n log n) entries). The nodes have coordinates, so a separator is found
//! directly: cut the node set by the median plane across its longest
//! principal axis and take, on one side, the nodes with a neighbour on the
//! other. Both halves are ordered first (recursively), the separator last.

use crate::geometry::Vec3;
use nalgebra::Matrix3;

/// Subsets at most this large are not cut further: their own fill is small
/// next to the separators'. (Measured on the 40,962-node icosphere: leaves
/// of 16, 48 and 128 nodes gave 21.8M, 22.7M and 25.1M factor entries.)
const LEAF_NODES: usize = 16;

/// The nested-dissection order of the nodes: `order[k]` is the node
/// eliminated `k`-th. `positions[i]` is node `i`'s position (m, any frame);
/// `neighbours[i]` the nodes coupled to it in the matrix (symmetric).
pub fn nested_dissection(positions: &[Vec3], neighbours: &[Vec<usize>]) -> Vec<usize> {
    let n = positions.len();
    assert_eq!(n, neighbours.len(), "one neighbour list per node");
    let mut order = Vec::with_capacity(n);
    // side[i]: the half node i fell in at the current cut (0 or 1); `active`
    // marks the nodes of the subset being cut.
    let mut side = vec![0u8; n];
    let mut active = vec![false; n];
    let mut nodes: Vec<usize> = (0..n).collect();
    dissect(&mut nodes, positions, neighbours, &mut side, &mut active, &mut order);
    debug_assert_eq!(order.len(), n);
    order
}

fn dissect(
    nodes: &mut [usize],
    positions: &[Vec3],
    neighbours: &[Vec<usize>],
    side: &mut [u8],
    active: &mut [bool],
    order: &mut Vec<usize>,
) {
    if nodes.len() <= LEAF_NODES {
        order.extend_from_slice(nodes);
        return;
    }
    let axis = principal_axis(nodes, positions);
    let key = |i: usize| positions[i].dot(&axis);
    let mid = nodes.len() / 2;
    nodes.select_nth_unstable_by(mid, |&a, &b| key(a).total_cmp(&key(b)));
    for (k, &i) in nodes.iter().enumerate() {
        side[i] = (k >= mid) as u8;
        active[i] = true;
    }
    // The boundary of each half towards the other; the smaller one is the
    // separator (either one separates: every cut edge has an end in it).
    let on_boundary = |i: usize, active: &[bool], side: &[u8]| {
        neighbours[i].iter().any(|&j| active[j] && side[j] != side[i])
    };
    let (mut lower_boundary, mut upper_boundary) = (0usize, 0usize);
    for &i in nodes.iter() {
        if on_boundary(i, active, side) {
            if side[i] == 0 {
                lower_boundary += 1;
            } else {
                upper_boundary += 1;
            }
        }
    }
    let separator_side = if lower_boundary <= upper_boundary { 0u8 } else { 1u8 };
    // Partition into [lower \ separator | upper \ separator | separator].
    let mut lower = Vec::with_capacity(mid);
    let mut upper = Vec::with_capacity(nodes.len() - mid);
    let mut separator = Vec::with_capacity(lower_boundary.min(upper_boundary));
    for &i in nodes.iter() {
        if side[i] == separator_side && on_boundary(i, active, side) {
            separator.push(i);
        } else if side[i] == 0 {
            lower.push(i);
        } else {
            upper.push(i);
        }
    }
    for &i in nodes.iter() {
        active[i] = false;
    }
    if lower.is_empty() || upper.is_empty() {
        // Nothing was separated (a subset whose nodes all touch the cut):
        // keep it whole rather than recurse without progress.
        order.extend_from_slice(nodes);
        return;
    }
    dissect(&mut lower, positions, neighbours, side, active, order);
    dissect(&mut upper, positions, neighbours, side, active, order);
    order.extend_from_slice(&separator);
}

/// The unit direction of the largest spread of `nodes`' positions (the
/// covariance's leading eigenvector): the cut across it is the shortest.
fn principal_axis(nodes: &[usize], positions: &[Vec3]) -> Vec3 {
    let inv = 1.0 / nodes.len() as f64;
    let mean = nodes.iter().fold(Vec3::zeros(), |s, &i| s + positions[i]) * inv;
    let mut cov = Matrix3::zeros();
    for &i in nodes {
        let d = positions[i] - mean;
        cov += d * d.transpose();
    }
    let eig = cov.symmetric_eigen();
    let k = eig.eigenvalues.imax();
    let axis: Vec3 = eig.eigenvectors.column(k).into();
    if axis.iter().all(|c| c.is_finite()) && axis.norm() > 0.5 {
        axis
    } else {
        Vec3::x()
    }
}

/// The inverse of an order: `inverse[order[k]] = k`.
pub fn inverse(order: &[usize]) -> Vec<usize> {
    let mut inv = vec![usize::MAX; order.len()];
    for (k, &i) in order.iter().enumerate() {
        inv[i] = k;
    }
    inv
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A `rows × cols` grid of unit spacing in the x-y plane, 4-connected.
    fn grid(rows: usize, cols: usize) -> (Vec<Vec3>, Vec<Vec<usize>>) {
        let id = |a: usize, b: usize| a * cols + b;
        let mut p = Vec::new();
        let mut nb = vec![Vec::new(); rows * cols];
        for a in 0..rows {
            for b in 0..cols {
                p.push(Vec3::new(a as f64, b as f64, 0.0));
                if a + 1 < rows {
                    nb[id(a, b)].push(id(a + 1, b));
                    nb[id(a + 1, b)].push(id(a, b));
                }
                if b + 1 < cols {
                    nb[id(a, b)].push(id(a, b + 1));
                    nb[id(a, b + 1)].push(id(a, b));
                }
            }
        }
        (p, nb)
    }

    #[test]
    fn the_order_is_a_permutation() {
        let (p, nb) = grid(37, 29);
        let order = nested_dissection(&p, &nb);
        let mut seen = vec![false; p.len()];
        for &i in &order {
            assert!(!seen[i]);
            seen[i] = true;
        }
        assert!(seen.iter().all(|&s| s));
        let inv = inverse(&order);
        assert!((0..p.len()).all(|k| inv[order[k]] == k));
    }

    #[test]
    fn the_first_cut_is_the_middle_grid_line_and_comes_last() {
        // 24 rows of 15: the longest axis is across the rows, the median
        // falls between rows 11 and 12, both boundaries have 15 nodes and
        // the lower one (row 11) is the separator. So the order is rows
        // 0-10 (165 nodes), rows 12-23 (180), then row 11.
        let (rows, cols) = (24, 15);
        let (p, nb) = grid(rows, cols);
        let order = nested_dissection(&p, &nb);
        let row = |i: usize| i / cols;
        assert!(order[..165].iter().all(|&i| row(i) <= 10));
        assert!(order[165..345].iter().all(|&i| row(i) >= 12));
        assert!(order[345..].iter().all(|&i| row(i) == 11));
    }

    #[test]
    fn on_a_sphere_nested_dissection_fills_less_than_minimum_degree() {
        // Symbolic counts, deterministic: the 10,242-node icosphere's
        // factor (3 dofs a node, 1-ring) under both orders.
        use crate::linear::BlockMatrix;
        use faer::sparse::linalg::cholesky::{factorize_symbolic_cholesky, SymmetricOrdering};
        let mesh = crate::shapes::icosphere(5, 0.05);
        let n = mesh.vertices.len();
        let nb = mesh.vertex_neighbours();
        let m = BlockMatrix::new(&nb, &vec![false; 3 * n]);
        let order = nested_dissection(&mesh.vertices, &nb);
        let fwd: Vec<usize> = order.iter().flat_map(|&i| [3 * i, 3 * i + 1, 3 * i + 2]).collect();
        let inv = inverse(&fwd);
        let perm = faer::perm::PermRef::new_checked(&fwd, &inv, 3 * n);
        let sym = m.symbolic_pattern();
        let nd = factorize_symbolic_cholesky(sym, faer::Side::Lower, SymmetricOrdering::Custom(perm), Default::default()).unwrap();
        let amd = factorize_symbolic_cholesky(sym, faer::Side::Lower, SymmetricOrdering::Amd, Default::default()).unwrap();
        assert!(nd.len_val() < amd.len_val(), "nested dissection {} vs minimum degree {}", nd.len_val(), amd.len_val());
    }
}
