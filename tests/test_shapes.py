import numpy as np
import pytest
from scipy.spatial import ConvexHull

from volspring import shapes
from volspring.geometry.mesh import Mesh, check, check_report


def min_angles_deg(mesh: Mesh) -> np.ndarray:
    p = mesh.vertices[mesh.faces]
    out = []
    for k in range(3):
        a, b, c = p[:, k], p[:, (k + 1) % 3], p[:, (k + 2) % 3]
        u, w = b - a, c - a
        cos = (u * w).sum(1) / np.linalg.norm(u, axis=1) / np.linalg.norm(w, axis=1)
        out.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    return np.min(out, axis=0)


def valences(mesh: Mesh) -> np.ndarray:
    return np.bincount(mesh.edges.ravel(), minlength=mesh.n_vertices)


ALL_SHAPES = {
    "cube": lambda: shapes.cube(10),
    "cube_odd": lambda: shapes.cube(5),
    "cube_uniform": lambda: shapes.cube(6, pattern="uniform"),
    "box": lambda: shapes.box(3, 4, 5, size=(0.1, 0.2, 0.3)),
    "icosphere": lambda: shapes.icosphere(3),
    "irregular_sphere": lambda: shapes.irregular_sphere(1000),
    "breast": lambda: shapes.breast(),
    "breast_coarse": lambda: shapes.breast(8),
}


@pytest.mark.parametrize("name", sorted(ALL_SHAPES))
def test_closed_manifold_outward(name):
    m = ALL_SHAPES[name]()
    assert check_report(m) == []
    check(m)
    assert m.volume > 0
    # Euler characteristic of a sphere: V - E + F = 2
    assert m.n_vertices - len(m.edges) + m.n_faces == 2
    # every edge shared by exactly two faces
    assert 3 * m.n_faces == 2 * len(m.edges)


@pytest.mark.parametrize("n,expected", [(10, 602), (15, 1352), (20, 2402), (40, 9602)])
def test_cube_node_count(n, expected):
    m = shapes.cube(n)
    assert m.n_vertices == expected == 6 * n * n + 2
    assert m.n_faces == 12 * n * n
    # no duplicate vertices on edges or corners
    assert len(np.unique(m.vertices, axis=0)) == m.n_vertices


def test_cube_geometry():
    m = shapes.cube(10, size=0.1)
    assert m.volume == pytest.approx(0.1 ** 3, rel=1e-12)
    assert m.area == pytest.approx(6 * 0.01, rel=1e-12)
    np.testing.assert_allclose(m.bounds, [[-0.05] * 3, [0.05] * 3], atol=0)
    assert np.sum(m.vertices[:, 2] == -0.05) == 11 * 11
    assert shapes.base_nodes(m, z=-0.05).sum() == 121
    c = shapes.cube(4, size=0.2, center=(1.0, 2.0, 3.0))
    assert c.volume == pytest.approx(0.008, rel=1e-12)
    np.testing.assert_allclose(c.centroid, [1, 2, 3], atol=1e-12)


def test_cube_radial_pattern_is_symmetric():
    m = shapes.cube(10)
    # mirror in x: the vertex set and the edge set map onto themselves
    v = m.vertices
    key = {tuple(np.round(p, 12)): i for i, p in enumerate(v)}
    mirror = np.array([key[tuple(np.round(p * [-1, 1, 1], 12))] for p in v])
    e = {tuple(sorted(x)) for x in m.edges.tolist()}
    e_m = {tuple(sorted((int(mirror[a]), int(mirror[b])))) for a, b in e}
    assert e == e_m
    # valence 6 inside the faces, 8 at face centres
    val = valences(m)
    interior = np.sum(np.abs(v) < 0.05 - 1e-12, axis=1) == 2
    centre = np.sum(np.abs(v) < 1e-12, axis=1) == 2
    assert set(val[interior & ~centre]) == {6}
    assert set(val[centre]) == {8}


def test_box_counts_and_volume():
    m = shapes.box(3, 4, 5, size=(0.1, 0.2, 0.3))
    assert m.n_vertices == 2 * (3 * 4 + 4 * 5 + 5 * 3) + 2
    assert m.volume == pytest.approx(0.1 * 0.2 * 0.3, rel=1e-12)


def test_icosphere_volume():
    r = 0.05
    m = shapes.icosphere(3, radius=r)
    assert m.n_vertices == 10 * 4 ** 3 + 2
    assert m.volume == pytest.approx(4 / 3 * np.pi * r ** 3, rel=0.01)
    np.testing.assert_allclose(np.linalg.norm(m.vertices, axis=1), r, rtol=1e-12)


def test_irregular_sphere():
    m = shapes.irregular_sphere(1000, radius=0.05, seed=0)
    assert m.n_vertices == 1000
    np.testing.assert_allclose(np.linalg.norm(m.vertices, axis=1), 0.05, rtol=1e-12)
    assert valences(m).std() > 0.5  # irregular topology
    assert min_angles_deg(m).min() > 10  # no slivers
    assert m.volume == pytest.approx(4 / 3 * np.pi * 0.05 ** 3, rel=0.01)


def test_irregular_sphere_deterministic():
    a = shapes.irregular_sphere(500, seed=3)
    b = shapes.irregular_sphere(500, seed=3)
    c = shapes.irregular_sphere(500, seed=4)
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.faces, b.faces)
    assert not np.allclose(a.vertices, c.vertices)


def test_breast_size_and_base():
    m = shapes.breast()
    assert 2000 <= m.n_vertices <= 3000
    vol_ml = m.volume * 1e6
    assert 400 <= vol_ml <= 700
    lo, hi = m.bounds
    assert lo[2] == 0.0
    assert 0.05 <= hi[2] <= 0.07  # projection
    width = hi[0] - lo[0]
    assert 0.12 <= width <= 0.16  # base diameter
    base = shapes.base_nodes(m)
    assert base.sum() > 0.2 * m.n_vertices
    assert np.all(m.vertices[base, 2] == 0.0)
    assert np.all(m.vertices[~base, 2] > 0.0)
    # the base faces all point down
    n = m.face_normals
    on_base = base[m.faces].all(axis=1)
    np.testing.assert_allclose(n[on_base], [[0, 0, -1]] * on_base.sum(), atol=1e-12)


def test_breast_convex_and_good_triangles():
    m = shapes.breast()
    hull = ConvexHull(m.vertices)
    assert hull.volume == pytest.approx(m.volume, rel=1e-9)
    ang = min_angles_deg(m)
    assert ang.min() > 15
    assert np.percentile(ang, 5) > 25


def test_breast_lower_pole_fuller():
    from scipy.interpolate import LinearNDInterpolator

    m = shapes.breast()
    v = m.vertices
    dome = v[(v[:, 2] > 0) | (np.hypot(v[:, 0] / 0.07, v[:, 1] / 0.0675) > 1 - 1e-9)]
    apex = v[np.argmax(v[:, 2])]
    height = LinearNDInterpolator(dome[:, :2], dome[:, 2], fill_value=0.0)
    x, y = np.meshgrid(np.linspace(-0.07, 0.07, 401), np.linspace(-0.07, 0.07, 401))
    z = height(x, y)
    dA = (0.14 / 400) ** 2
    assert z.sum() * dA == pytest.approx(m.volume, rel=1e-3)
    lower = z[y < apex[1]].sum() / z.sum()
    assert 0.52 < lower < 0.6  # about 45:55 upper:lower
    # at the same distance from the apex the lower pole is higher (rounder)
    d = np.hypot(v[:, 0] - apex[0], v[:, 1] - apex[1])
    ring = (d > 0.04) & (d < 0.05) & (np.abs(v[:, 0] - apex[0]) < 0.01) & (v[:, 2] > 0)
    up = ring & (v[:, 1] > apex[1])
    low = ring & (v[:, 1] < apex[1])
    assert up.any() and low.any()
    assert v[low, 2].mean() > v[up, 2].mean()


def test_breast_ptotic_option():
    m = shapes.breast(nipple_offset=(0.0, -0.012))
    check(m)
    assert m.vertices[np.argmax(m.vertices[:, 2]), 1] == pytest.approx(-0.012)
    assert ConvexHull(m.vertices).volume == pytest.approx(m.volume, rel=1e-9)


@pytest.mark.parametrize("res", [20, 44])
def test_breast_resolution(res):
    m = shapes.breast(res)
    assert 1800 <= m.n_vertices <= 10500
    check(m)
    assert 400 <= m.volume * 1e6 <= 700


def test_base_nodes_tolerance():
    m = shapes.cube(2, size=1.0).translated([0, 0, 1e-7])
    assert shapes.base_nodes(m, z=-0.5).sum() == 0
    assert shapes.base_nodes(m, z=-0.5, tol=1e-6).sum() == 9
