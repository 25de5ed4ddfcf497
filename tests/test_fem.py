"""Tests of the linear-elastic FEM reference solver (volspring.validation.fem)
and of the tet mesher it uses (volspring.geometry.tetra).

Meshes are kept small so the whole file runs in a few seconds.
"""
import numpy as np
import pytest

pytest.importorskip("skfem")
pytest.importorskip("gmsh")

from volspring.validation import fem  # noqa: E402


E = 100.0


def _tet_volumes(P, T):
    d = P[T]
    return np.einsum("ij,ij->i", d[:, 1] - d[:, 0],
                     np.cross(d[:, 2] - d[:, 0], d[:, 3] - d[:, 0])) / 6


@pytest.mark.parametrize("shape", ["box", "sphere"])
def test_surface_nodes_are_input_vertices(shape):
    if shape == "box":
        V, F = fem.box_surface((0.1, 0.2, 0.1), (3, 6, 3))
        h = 0.03
    else:
        V, F = fem.icosphere(0.05, 2)
        h = 0.015
    P, T = fem.tet_mesh_from_surface(V, F, target_size=h, keep_surface=True)
    n = len(V)
    assert len(P) > n  # interior nodes were added
    assert np.array_equal(P[:n], V)
    vol = _tet_volumes(P, T)
    assert np.all(vol > 0)
    assert np.isclose(vol.sum(), fem.check_closed_surface(V, F)["volume"],
                      rtol=1e-10)
    # the boundary triangles of the tet mesh are exactly the input faces
    fac = np.sort(np.concatenate([T[:, [0, 1, 2]], T[:, [0, 1, 3]],
                                  T[:, [0, 2, 3]], T[:, [1, 2, 3]]]), axis=1)
    u, c = np.unique(fac, axis=0, return_counts=True)
    bnd = {tuple(x) for x in u[c == 1].tolist()}
    assert bnd == {tuple(x) for x in np.sort(F, axis=1).tolist()}


def test_rejects_open_surface():
    V, F = fem.box_surface((0.1,) * 3, (2,) * 3)
    with pytest.raises(ValueError):
        fem.tet_mesh_from_surface(V, F[1:])


@pytest.mark.parametrize("order", [1, 2])
def test_uniaxial_rollers_nu0(order):
    r = fem.cube_compression(size=0.1, E=E, nu=0.0, sigma=1.0, h=0.025,
                             order=order, rollers=True)
    delta_exact = 1.0 * 0.1 / E
    assert abs(r["delta"] / delta_exact - 1) < 0.01
    assert abs(r["E_apparent"] / E - 1) < 0.01
    np.testing.assert_allclose(r["traction_resultant"], [0, 0, -1.0 * 0.01],
                               rtol=1e-10, atol=1e-14)


def test_uniaxial_rollers_poisson():
    nu = 0.3
    r = fem.cube_compression(size=0.1, E=E, nu=nu, h=0.025, order=1,
                             rollers=True)
    assert abs(r["E_apparent"] / E - 1) < 0.01
    assert r["axial_strain"] < 0
    assert abs(r["lateral_strain"] / (-nu * r["axial_strain"]) - 1) < 0.01


def test_clamped_cube_p1_p2_agree():
    r1 = fem.cube_compression(size=0.1, E=E, nu=0.3, h=0.025, order=1)
    r2 = fem.cube_compression(size=0.1, E=E, nu=0.3, h=0.025, order=2)
    # clamping the bottom stops the Poisson expansion there: stiffer than E
    for r in (r1, r2):
        assert E < r["E_apparent"] < 1.15 * E
    assert abs(r1["E_apparent"] / r2["E_apparent"] - 1) < 0.04
    rel = (np.linalg.norm(r1["displacement"] - r2["displacement"], axis=1)
           .max() / r2["peak"])
    assert rel < 0.08
    assert r2["displacement"].shape == (r2["n_surface"], 3)


def test_nearly_incompressible_p2_no_locking():
    nu = 0.49
    p2c = fem.cube_compression(size=0.1, E=E, nu=nu, h=0.05, order=2)
    p2f = fem.cube_compression(size=0.1, E=E, nu=nu, h=0.025, order=2)
    p1 = fem.cube_compression(size=0.1, E=E, nu=nu, h=0.025, order=1)
    assert abs(p2c["delta"] / p2f["delta"] - 1) < 0.03
    assert E < p2f["E_apparent"] < 1.2 * E
    # P1 locks: much stiffer on the same mesh
    assert p1["E_apparent"] > 1.25 * p2f["E_apparent"]


@pytest.mark.parametrize("nu", [0.0, 0.3])
def test_cantilever_euler_bernoulli(nu):
    L, b, Eb, force = 0.5, 0.05, 1e4, 1e-2
    V, F = fem.box_surface((L, b, b), (20, 2, 2), center=(L / 2, 0, 0))
    eps = 1e-9
    r = fem.surface_solve(
        V, F, Eb, nu, fixed=lambda x: x[0] < eps,
        traction=(lambda x: x[0] > L - eps, (0.0, 0.0, -force / b ** 2)),
        order=2, h=0.025)
    np.testing.assert_allclose(r["traction_resultant"], [0, 0, -force],
                               rtol=1e-10, atol=1e-14)
    tip = V[:, 0] > L - eps
    deflection = -r["displacement"][tip, 2].mean()
    eb = force * L ** 3 / (3 * Eb * b ** 4 / 12)
    assert abs(deflection / eb - 1) < 0.05


def test_point_loads_p1_only():
    V, F = fem.box_surface((0.1,) * 3, (2,) * 3)
    P, T = fem.tet_mesh_from_surface(V, F, 0.05)
    top = int(np.argmax(V[:, 2] + 1e-3 * V[:, 0]))
    fixed = lambda x: x[2] < -0.0499  # noqa: E731
    u = fem.solve_linear_elastic(P, T, E, 0.3, fixed, order=1,
                                 point_loads={top: (0, 0, -1e-3)})
    assert u.shape == P.shape
    assert u[top, 2] < 0
    assert np.all(u[V[:, 2] < -0.0499] == 0)
    with pytest.raises(ValueError):
        fem.solve_linear_elastic(P, T, E, 0.3, fixed, order=2,
                                 point_loads={top: (0, 0, -1e-3)})


def test_sphere_indentation_total_force():
    r = fem.sphere_indentation(radius=0.05, E=E, nu=0.3, force=2.5e-4,
                               contact_radius=0.02, h=0.02, order=1)
    np.testing.assert_allclose(r["traction_resultant"], [0, 0, -2.5e-4],
                               rtol=1e-10, atol=1e-14)
    assert r["pole_displacement"] < 0
    assert r["peak"] == pytest.approx(abs(r["pole_displacement"]), rel=0.3)
    fixed = r["vertices"][:, 2] < -0.9 * 0.05
    assert np.all(r["displacement"][fixed] == 0)


def test_cube_shear_convergence_study():
    c = fem.convergence_study(
        lambda h: fem.cube_shear(size=0.1, E=E, nu=0.3, h=h, order=2),
        sizes=(0.05, 0.025))
    assert c["match_distance"] == 0.0  # nested grids: exact node matches
    assert c["rel_change_peak"] < 0.05
    assert c["rel_change_rms"] < 0.05
    r = c["results"][-1]
    assert r["mean_top_ux"] > 0


def test_meshing_leaves_sigpipe_ignored():
    # Regression: gmsh's initialize reset SIGPIPE to its default at the C
    # level, and a later write to a closed socket (the server tests) killed
    # the whole test process.
    import signal as _signal
    from volspring.geometry import tetra as _fem
    from volspring import shapes as _shapes

    def sigpipe_ignored():
        with open("/proc/self/status") as fh:
            mask = int(next(l for l in fh if l.startswith("SigIgn")).split()[1], 16)
        return bool(mask >> (_signal.SIGPIPE - 1) & 1)

    cube = _shapes.cube(3)
    _fem.tet_mesh_from_surface(cube.vertices, cube.faces)
    assert sigpipe_ignored()
