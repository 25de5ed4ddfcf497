//! Small built-in shapes for tests and benchmarks. The Python package has
//! the full set (`volspring.shapes`); these two are the ones the Rust
//! benchmarks and tests need without Python.

use crate::geometry::{SurfaceMesh, Vec3};
use std::collections::HashMap;

/// A cube of side `size` (m) centred at the origin, each face an n×n grid of
/// squares split into two triangles: 6n² + 2 nodes.
pub fn cube(n: usize, size: f64) -> SurfaceMesh {
    assert!(n >= 1);
    let mut index: HashMap<[usize; 3], usize> = HashMap::new();
    let mut vertices = Vec::new();
    let mut id = |p: [usize; 3], vertices: &mut Vec<Vec3>| -> usize {
        *index.entry(p).or_insert_with(|| {
            vertices.push(Vec3::new(p[0] as f64, p[1] as f64, p[2] as f64) * (size / n as f64)
                - Vec3::repeat(size / 2.0));
            vertices.len() - 1
        })
    };
    let mut triangles = Vec::new();
    for axis in 0..3 {
        for side in [0usize, n] {
            let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
            for a in 0..n {
                for b in 0..n {
                    let corner = |da: usize, db: usize| {
                        let mut p = [0usize; 3];
                        p[axis] = side;
                        p[u] = a + da;
                        p[v] = b + db;
                        p
                    };
                    let q = [corner(0, 0), corner(1, 0), corner(1, 1), corner(0, 1)];
                    let q = q.map(|p| id(p, &mut vertices));
                    // (u, v, axis) is right-handed, so (00,10,11) faces +axis.
                    let (t1, t2) = if side == n {
                        ([q[0], q[1], q[2]], [q[0], q[2], q[3]])
                    } else {
                        ([q[0], q[2], q[1]], [q[0], q[3], q[2]])
                    };
                    triangles.push(t1);
                    triangles.push(t2);
                }
            }
        }
    }
    SurfaceMesh::new(vertices, triangles).expect("cube is a valid closed surface")
}

/// An icosphere of radius `radius` (m) after `subdivisions` 1-to-4 splits.
pub fn icosphere(subdivisions: usize, radius: f64) -> SurfaceMesh {
    let t = (1.0 + 5f64.sqrt()) / 2.0;
    let mut v: Vec<Vec3> = [
        [-1.0, t, 0.0], [1.0, t, 0.0], [-1.0, -t, 0.0], [1.0, -t, 0.0],
        [0.0, -1.0, t], [0.0, 1.0, t], [0.0, -1.0, -t], [0.0, 1.0, -t],
        [t, 0.0, -1.0], [t, 0.0, 1.0], [-t, 0.0, -1.0], [-t, 0.0, 1.0],
    ]
    .iter()
    .map(|p| Vec3::new(p[0], p[1], p[2]).normalize())
    .collect();
    let mut f: Vec<[usize; 3]> = vec![
        [0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
        [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
        [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1],
    ];
    for _ in 0..subdivisions {
        let mut mid: HashMap<(usize, usize), usize> = HashMap::new();
        let mut nf = Vec::with_capacity(f.len() * 4);
        for &[a, b, c] in &f {
            let mut m = |i: usize, j: usize| -> usize {
                *mid.entry((i.min(j), i.max(j))).or_insert_with(|| {
                    v.push(((v[i] + v[j]) / 2.0).normalize());
                    v.len() - 1
                })
            };
            let (ab, bc, ca) = (m(a, b), m(b, c), m(c, a));
            nf.extend([[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
        }
        f = nf;
    }
    let v = v.into_iter().map(|p| p * radius).collect();
    SurfaceMesh::new(v, f).expect("icosphere is a valid closed surface")
}

/// A tetrahedral box: `lengths` (m) centred at the origin, `divisions`
/// cells along each side, every cell split into six tetrahedra around its
/// main diagonal (Kuhn), so neighbouring cells share faces. Returns
/// `(points, tets, surface, n_surface)` with the surface nodes first and the
/// surface triangles outward — the input `Model::solid` takes.
pub fn box_solid(lengths: [f64; 3], divisions: [usize; 3]) -> (Vec<Vec3>, Vec<[usize; 4]>, Vec<[usize; 3]>, usize) {
    let [nx, ny, nz] = divisions;
    assert!(nx >= 1 && ny >= 1 && nz >= 1);
    let grid = |i: usize, j: usize, k: usize| i + (nx + 1) * (j + (ny + 1) * k);
    let on_boundary = |i: usize, j: usize, k: usize| i == 0 || j == 0 || k == 0 || i == nx || j == ny || k == nz;
    // Surface nodes first, then interior ones.
    let total = (nx + 1) * (ny + 1) * (nz + 1);
    let mut order = vec![usize::MAX; total];
    let mut points = Vec::with_capacity(total);
    for pass in [true, false] {
        for k in 0..=nz {
            for j in 0..=ny {
                for i in 0..=nx {
                    if on_boundary(i, j, k) == pass {
                        order[grid(i, j, k)] = points.len();
                        points.push(Vec3::new(
                            lengths[0] * (i as f64 / nx as f64 - 0.5),
                            lengths[1] * (j as f64 / ny as f64 - 0.5),
                            lengths[2] * (k as f64 / nz as f64 - 0.5),
                        ));
                    }
                }
            }
        }
    }
    let n_surface = total - nx.saturating_sub(1) * ny.saturating_sub(1) * nz.saturating_sub(1);
    // Six tetrahedra per cell: paths from corner 000 to 111 along the axes.
    const PATHS: [[usize; 3]; 6] = [[0, 1, 2], [0, 2, 1], [1, 0, 2], [1, 2, 0], [2, 0, 1], [2, 1, 0]];
    let mut tets = Vec::with_capacity(6 * nx * ny * nz);
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                for path in PATHS {
                    let mut c = [i, j, k];
                    let mut tet = [order[grid(c[0], c[1], c[2])]; 4];
                    for (s, &axis) in path.iter().enumerate() {
                        c[axis] += 1;
                        tet[s + 1] = order[grid(c[0], c[1], c[2])];
                    }
                    let [a, b, cc, d] = tet.map(|t| points[t]);
                    if (b - a).dot(&(cc - a).cross(&(d - a))) < 0.0 {
                        tet.swap(2, 3);
                    }
                    tets.push(tet);
                }
            }
        }
    }
    // Boundary faces appear in exactly one tetrahedron; orient them outward.
    let mut faces: HashMap<[usize; 3], ([usize; 3], usize)> = HashMap::new();
    for (t, tet) in tets.iter().enumerate() {
        for skip in 0..4 {
            let f: Vec<usize> = (0..4).filter(|&q| q != skip).map(|q| tet[q]).collect();
            let mut key = [f[0], f[1], f[2]];
            key.sort_unstable();
            let e = faces.entry(key).or_insert(([f[0], f[1], f[2]], t));
            if e.1 != t {
                e.1 = usize::MAX;
            }
        }
    }
    let mut surface = Vec::new();
    for (_, (f, t)) in faces {
        if t == usize::MAX {
            continue;
        }
        let tet = tets[t];
        let opposite = *tet.iter().find(|q| !f.contains(q)).unwrap();
        let [a, b, c] = f.map(|q| points[q]);
        let normal = (b - a).cross(&(c - a));
        surface.push(if normal.dot(&(points[opposite] - a)) > 0.0 { [f[0], f[2], f[1]] } else { f });
    }
    surface.sort_unstable();
    (points, tets, surface, n_surface)
}
