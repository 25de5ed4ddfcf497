"""The Python API works as documented on every shape, and fails cleanly.

Shapes: cube, icosphere, irregular_sphere, and the breast with its chest
wall (base_nodes) fixed. Failures must be Python exceptions that name the
problem, never a crash.
"""
import math

import numpy as np
import pytest

import volspring as vs

MAT = vs.Material(1e3, 0.45, 0.3)


def _shapes():
    cube = vs.shapes.cube(6, size=0.1)
    breast = vs.shapes.breast(resolution=10)
    return {
        "cube": (cube, vs.shapes.base_nodes(cube, z=-0.05)),
        "icosphere": (vs.shapes.icosphere(2, radius=0.05), None),
        "irregular_sphere": (vs.shapes.irregular_sphere(300, radius=0.05, seed=1), None),
        "breast": (breast, vs.shapes.base_nodes(breast)),
    }


SHAPES = _shapes()


@pytest.fixture(params=sorted(SHAPES))
def shape(request):
    mesh, fixed = SHAPES[request.param]
    return request.param, mesh, fixed


# ---------------------------------------------------------------------------
# construction, masses, the documented fields
# ---------------------------------------------------------------------------
def test_model_fields_and_masses(shape):
    # The paper's surface model (Scheme B) and its per-node estimates.
    name, mesh, fixed = shape
    model = vs.Model(mesh, MAT, fixed=fixed, scheme="B")
    n = mesh.n_vertices
    assert model.n_nodes == n
    assert model.node_mass.shape == (n,)
    assert np.all(model.node_mass > 0)
    assert model.node_mass.sum() == pytest.approx(MAT.mass, rel=1e-12)
    assert model.total_mass == pytest.approx(MAT.mass, rel=1e-12)
    for arr in (model.k_normal, model.k_shear, model.k_bulk, model.node_area, model.column_length):
        assert arr.shape == (n,) and np.all(np.isfinite(arr)) and np.all(arr > 0)
    assert model.rest_volume == pytest.approx(mesh.volume, rel=1e-12)
    assert model.node_area.sum() == pytest.approx(mesh.area, rel=1e-12)
    # G < E and B > G, node by node, as the three stiffness dimensions say
    assert np.all(model.k_shear < model.k_normal)
    assert np.allclose(model.k_bulk / model.k_normal, MAT.bulk_modulus / MAT.E)
    if fixed is not None:
        assert np.array_equal(model.fixed, fixed)


def test_solid_model_fields_and_masses(shape):
    # The default (docs/model.md §13): the surface's vertices first, then
    # the interior; masses per point sum to M; the volume is the surface's.
    name, mesh, fixed = shape
    model = vs.Model(mesh, MAT, fixed=fixed)
    n = mesh.n_vertices
    assert model.scheme == "solid" and model.n_nodes == n and model.n_points > n
    assert np.array_equal(model.points[:n], mesh.vertices)
    assert model.node_mass.shape == (model.n_points,) and np.all(model.node_mass > 0)
    assert model.node_mass.sum() == pytest.approx(MAT.mass, rel=1e-12)
    assert model.node_area.shape == (n,) and model.node_area.sum() == pytest.approx(mesh.area, rel=1e-12)
    assert model.rest_volume == pytest.approx(mesh.volume, rel=1e-12)
    if fixed is not None:
        assert np.array_equal(model.fixed, fixed)


def test_a_free_solid_has_no_static_solve_but_moves():
    mesh, _ = SHAPES["icosphere"]
    model = vs.Model(mesh, MAT)
    with pytest.raises(ValueError, match="fixed"):
        model.solve_static(np.zeros((model.n_nodes, 3)))
    sim = vs.Simulation(model, dt=0.01)
    f = np.zeros((model.n_nodes, 3))
    f[:, 2] = 1e-3 / model.n_nodes
    sim.apply_forces(f)
    sim.step(10)
    # A free body under a net force accelerates as a whole: its centre moves up.
    assert sim.displacements[:, 2].mean() > 0


@pytest.mark.parametrize("mass", [0.01, 0.1, 2.5])
def test_masses_sum_to_the_given_mass_at_any_mass(mass):
    mesh, fixed = SHAPES["irregular_sphere"]
    model = vs.Model(mesh, vs.Material(1e3, 0.3, mass), fixed=fixed)
    assert model.node_mass.sum() == pytest.approx(mass, rel=1e-12)


def test_material_derived_moduli():
    m = vs.Material(E=3e3, nu=0.45, mass=0.5, skin=2.0)
    assert (m.E, m.nu, m.mass, m.skin) == (3e3, 0.45, 0.5, 2.0)
    assert m.shear_modulus == pytest.approx(3e3 / (2 * 1.45))
    assert m.bulk_modulus == pytest.approx(3e3 / (3 * (1 - 0.9)))


def test_static_solve_and_simulation_run_on_every_shape(shape):
    name, mesh, fixed = shape
    # The grounded surface model holds a body with no fixed node; the solid
    # needs a support (see test_a_free_solid_has_no_static_solve_but_moves).
    model = vs.Model(mesh, MAT, fixed=fixed, scheme="B" if fixed is None else "solid")
    n = mesh.n_vertices
    # a small outward-normal push on the highest free node
    free = np.ones(n, bool) if fixed is None else ~fixed
    i = int(np.flatnonzero(free)[np.argmax(mesh.vertices[free, 2])])
    f = np.zeros((n, 3))
    f[i] = -1e-3 * model.node_normal[i]
    # (with no fixed node the anchored volume springs still hold the body)
    for weights in ("uniform", "load"):
        u = model.solve_static(f, weights=weights)
        assert u.shape == (n, 3) and np.all(np.isfinite(u))
        assert u[i] @ model.node_normal[i] < 0  # pushed in, moves in
        if fixed is not None:
            assert np.all(u[fixed] == 0)
    sim = vs.Simulation(model, dt=0.01)
    sim.apply_forces(f)
    t = sim.step(5)
    assert t == pytest.approx(0.05)
    assert sim.positions.shape == (n, 3) and np.all(np.isfinite(sim.positions))
    assert np.all(np.isfinite(sim.velocities))
    assert sim.volume > 0 and math.isfinite(sim.volume_deviation)
    assert sim.kinetic_energy >= 0 and sim.elastic_energy >= 0
    sim.reset()
    assert sim.time == 0.0 and np.array_equal(sim.positions, model.rest_positions)


# ---------------------------------------------------------------------------
# bad input
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("kw, name", [
    (dict(E=0.0, nu=0.3, mass=1.0), "E ="),
    (dict(E=-5.0, nu=0.3, mass=1.0), "E ="),
    (dict(E=float("nan"), nu=0.3, mass=1.0), "E ="),
    (dict(E=float("inf"), nu=0.3, mass=1.0), "E ="),
    (dict(E=1e3, nu=0.5, mass=1.0), "nu ="),
    (dict(E=1e3, nu=0.7, mass=1.0), "nu ="),
    (dict(E=1e3, nu=float("nan"), mass=1.0), "nu ="),
    (dict(E=1e3, nu=0.3, mass=0.0), "mass ="),
    (dict(E=1e3, nu=0.3, mass=-1.0), "mass ="),
    (dict(E=1e3, nu=0.3, mass=float("nan")), "mass ="),
    (dict(E=1e3, nu=0.3, mass=1.0, skin=-1.0), "skin"),
])
def test_bad_material_raises_value_error_naming_the_parameter(kw, name):
    with pytest.raises(ValueError, match=name):
        vs.Material(**kw)


def test_nu_just_below_half_is_accepted():
    m = vs.Material(1e3, 0.499, 1.0)
    assert m.bulk_modulus == pytest.approx(1e3 / (3 * 0.002))


@pytest.fixture(scope="module")
def small_model():
    mesh = vs.shapes.cube(4, size=0.1)
    return vs.Model(mesh, MAT, fixed=vs.shapes.base_nodes(mesh, z=-0.05))


@pytest.mark.parametrize("bad", ["few_rows", "two_columns", "nan", "inf", "transposed"])
def test_bad_forces_raise_value_error(small_model, bad):
    n = small_model.n_nodes
    f = {
        "few_rows": np.zeros((n - 1, 3)),
        "two_columns": np.zeros((n, 2)),
        "nan": np.where(np.arange(n)[:, None] == 3, np.nan, np.zeros((n, 3))),
        "inf": np.where(np.arange(n)[:, None] == 0, np.inf, np.zeros((n, 3))),
        "transposed": np.zeros((3, n)),
    }[bad]
    with pytest.raises(ValueError, match="forces"):
        small_model.solve_static(f)
    sim = vs.Simulation(small_model)
    with pytest.raises(ValueError, match="forces"):
        sim.apply_forces(f)
    # the simulation is unharmed and still steps
    sim.step(1)
    assert np.all(np.isfinite(sim.positions))


def test_one_dimensional_forces_raise_value_error(small_model):
    # Regression: a 1-D array used to raise TypeError from the binding's
    # array conversion instead of a ValueError naming the argument.
    with pytest.raises(ValueError, match="forces"):
        small_model.solve_static(np.zeros(small_model.n_nodes))
    with pytest.raises(ValueError, match="forces"):
        vs.Simulation(small_model).apply_forces(np.zeros(small_model.n_nodes))


def test_bad_simulation_options_raise_value_error(small_model):
    for kw in (dict(dt=0.0), dict(dt=-1e-3), dict(dt=float("nan")),
               dict(integrator="rk4"), dict(matrix="lazy"), dict(newton_iterations=0)):
        with pytest.raises(ValueError):
            vs.Simulation(small_model, **kw)
    with pytest.raises(ValueError, match="weights"):
        small_model.solve_static(np.zeros((small_model.n_nodes, 3)), weights="bogus")


def test_open_mesh_raises_an_error_naming_the_problem():
    cube = vs.shapes.cube(4, size=0.1)
    open_mesh = vs.Mesh(cube.vertices, cube.faces[:-1])
    with pytest.raises(ValueError, match="open"):
        vs.Model(open_mesh, MAT)


def test_inward_mesh_raises_an_error_naming_the_problem():
    cube = vs.shapes.cube(4, size=0.1)
    flipped = vs.Mesh(cube.vertices, cube.faces[:, ::-1])
    with pytest.raises(ValueError, match="inward"):
        vs.Model(flipped, MAT)


# ---------------------------------------------------------------------------
# statics against dynamics
# ---------------------------------------------------------------------------
def test_static_solve_equals_settled_implicit_dynamics():
    mesh = vs.shapes.cube(6, size=0.1)
    top = np.abs(mesh.vertices[:, 2] - 0.05) < 1e-9
    model = vs.Model(mesh, vs.Material(1e3, 0.3, 0.1), fixed=vs.shapes.base_nodes(mesh, z=-0.05),
                     damping_mass=20.0)
    f = np.zeros((mesh.n_vertices, 3))
    f[top, 2] = -2e-4
    f[top, 0] = 1e-4  # a little shear too
    u = model.solve_static(f)
    sim = vs.Simulation(model, dt=0.01)
    sim.apply_forces(f)
    # Mass damping alpha = 20/s takes the kinetic energy down by e^-(alpha t):
    # e^-40 after 2 s, far below the bound below.
    sim.step(200)
    err = np.abs(sim.displacements - u).max() / np.abs(u).max()
    assert err < 1e-3, err
    assert sim.kinetic_energy < 1e-12 * (np.abs(f).sum() * np.abs(u).max())


# ---------------------------------------------------------------------------
# volume under gravity: Scheme B against Scheme A
# ---------------------------------------------------------------------------
def test_scheme_B_keeps_the_volume_under_gravity_better_than_scheme_A():
    mesh, fixed = SHAPES["breast"]
    zero = np.zeros((mesh.n_vertices, 3))
    dev = {}
    for scheme in ("A", "B"):
        model = vs.Model(mesh, vs.Material(1e3, 0.49, 0.5), fixed=fixed, scheme=scheme,
                         gravity=(0.0, -9.81, 0.0))
        u = model.solve_static(zero)
        dev[scheme] = abs(vs.Mesh(mesh.vertices + u, mesh.faces).volume / model.rest_volume - 1)
        # and the damped dynamics agree
        sim = vs.Simulation(model, dt=0.01)
        sim.step(60)
        assert abs(abs(sim.volume_deviation) - dev[scheme]) < 0.3 * dev[scheme] + 1e-4
    # measured (breast resolution 10, nu = 0.49, E = 1 kPa): A 1.24 %, B 0.15 %
    # (at nu = 0.3 Scheme B loses more volume than A: 1.5 % against 1.2 %
    # on resolution 12; the bulk term only wins for nearly incompressible tissue)
    assert dev["B"] < 0.005
    assert dev["A"] > 4 * dev["B"]


# ---------------------------------------------------------------------------
# explicit against implicit at dt = 0.01, E = 100 kPa
# ---------------------------------------------------------------------------
def test_symplectic_explodes_where_implicit_holds():
    mesh = vs.shapes.cube(6, size=0.1)
    model = vs.Model(mesh, vs.Material(1e5, 0.3, 0.1), fixed=vs.shapes.base_nodes(mesh, z=-0.05),
                     gravity=(0.0, 0.0, -9.81))
    explicit = vs.Simulation(model, dt=0.01, integrator="symplectic")
    with pytest.raises(RuntimeError, match="stability limit"):
        explicit.step(200)  # measured: diverges at t = 0.06 s
    implicit = vs.Simulation(model, dt=0.01, integrator="implicit")
    implicit.step(200)
    u = implicit.displacements
    assert np.all(np.isfinite(u))
    static = model.solve_static(np.zeros((mesh.n_vertices, 3)))
    assert np.abs(u - static).max() < 1e-3 * np.abs(static).max()


# ---------------------------------------------------------------------------
# the stability measurement (docs/stability.md) on its cheapest case
# ---------------------------------------------------------------------------
def test_stability_module_brackets_the_explicit_limit():
    from volspring.validation import stability

    model = stability.make_model("cube10", 1e4, 0.3)
    dt = stability.max_stable_dt(model, "symplectic", steps=100)
    assert 2e-4 < dt < 5e-3  # measured: 1.3e-3 s (200 steps)
    assert not stability.is_stable(model, 4 * dt, "symplectic", steps=100)
    assert stability.is_stable(model, 0.01, "realtime", steps=50)
    table = stability.markdown_table([dict(resolution="cube10", nodes=602, E=1e4, nu=0.3,
                                           integrator="symplectic", max_dt=dt,
                                           **{"stable_0.01": False}, seconds=0.1)])
    assert "**unstable**" in table and "cube10" in table
