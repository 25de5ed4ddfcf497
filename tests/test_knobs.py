"""Every material knob does what it says, measured by a response.

A cube of side 0.1 m with its bottom face fixed, loaded on top, and the
procedural breast on its chest wall. Loads are small (well below 1 %
strain) so the model is in its linear regime unless a test says otherwise.
The measured figures are in the comments next to each assertion.
"""
import numpy as np
import pytest

import volspring as vs
from volspring.geometry.mesh import Mesh

SIZE = 0.1


@pytest.fixture(scope="module")
def cube():
    m = vs.shapes.cube(8, size=SIZE)
    fixed = vs.shapes.base_nodes(m, z=-SIZE / 2)
    top = np.abs(m.vertices[:, 2] - SIZE / 2) < 1e-9
    centre = int(np.argmin(np.linalg.norm(m.vertices - [0, 0, SIZE / 2], axis=1)))
    return m, fixed, top, centre


def model(cube, E=1e3, nu=0.3, mass=0.1, skin=0.0, **options):
    m, fixed, _, _ = cube
    return vs.Model(m, vs.Material(E, nu, mass, skin), fixed=fixed, **options)


def point_load(cube, F=1e-3):
    m, _, _, c = cube
    f = np.zeros((m.n_vertices, 3))
    f[c, 2] = -F
    return f


def patch_load(cube, F=1e-3, radius=0.021):
    m, _, top, _ = cube
    sel = top & (np.linalg.norm(m.vertices[:, :2], axis=1) < radius)
    assert sel.sum() >= 5
    f = np.zeros((m.n_vertices, 3))
    f[sel, 2] = -F / sel.sum()
    return f


def wide_load(cube, pressure=2.0):
    """A uniform pressure (Pa) on the whole top face, nodal share p A_i."""
    m, _, top, _ = cube
    area = model(cube).node_area
    f = np.zeros((m.n_vertices, 3))
    f[top, 2] = -pressure * area[top]
    return f


def volume_deviation(mesh, u, v0):
    return Mesh(mesh.vertices + u, mesh.faces).volume / v0 - 1.0


# ---------------------------------------------------------------------------
# E
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("load", ["point", "patch", "wide"])
def test_doubling_E_halves_the_displacement(cube, load):
    f = {"point": point_load, "patch": patch_load, "wide": wide_load}[load](cube)
    c = cube[3]
    u1 = model(cube, E=1e3).solve_static(f)
    u2 = model(cube, E=2e3).solve_static(f)
    ratio = u2[c, 2] / u1[c, 2]
    # measured: 0.5000014 (point), 0.5000031 (patch), 0.50024 (wide, 2 Pa)
    assert abs(ratio - 0.5) < 0.01, ratio
    # the whole field scales, not only the loaded node
    assert np.abs(u2 - 0.5 * u1).max() < 0.02 * np.abs(u1).max()


# ---------------------------------------------------------------------------
# nu
# ---------------------------------------------------------------------------
def test_higher_nu_keeps_volume_better_and_is_stiffer_under_a_wide_load(cube):
    m, _, top, _ = cube
    f = wide_load(cube, pressure=10.0)
    dev, sag = [], []
    for nu in (0.3, 0.45, 0.49):
        md = model(cube, nu=nu)
        u = md.solve_static(f)
        dev.append(abs(volume_deviation(m, u, md.rest_volume)))
        sag.append(-u[top, 2].mean())
    # measured (10 Pa, E = 1 kPa): |dV/V| 0.318 %, 0.096 %, 0.020 %;
    # mean top sag 0.998, 0.943, 0.924 mm
    assert dev[0] > dev[1] > dev[2]
    assert dev[2] < 0.1 * dev[0]
    assert sag[0] > sag[1] > sag[2]
    assert sag[2] / sag[0] < 0.95  # measured 0.925


def test_nu_under_a_point_load_softens_through_the_shear_modulus(cube):
    """Not a knob failure but worth pinning: under a point load the
    response is set by the volume spring (E) and the shear layer (G), and
    G = E / (2 (1 + nu)) falls with nu, so a higher nu is *softer* there;
    the bulk term, which stiffens, hardly acts on a load that displaces
    little volume."""
    c = cube[3]
    f = point_load(cube)
    u = [model(cube, nu=nu, scheme="B").solve_static(f)[c, 2] for nu in (0.3, 0.45, 0.49)]
    # measured: -34.4, -36.7, -37.3 um
    assert abs(u[0]) < abs(u[1]) < abs(u[2])


def test_the_solid_has_the_continuums_nu_trend_under_a_patch(cube):
    """The default solid: a local press has the compliance of a continuum,
    about (1 - nu^2)/E (Boussinesq), so a higher nu is *stiffer*: from
    nu = 0.45 to 0.3 the displacement grows by (1-0.09)/(1-0.2025) = 1.14
    on a half-space (the wrong sign was Scheme B's, above)."""
    c = cube[3]
    f = patch_load(cube)
    u = {nu: model(cube, nu=nu).solve_static(f)[c, 2] for nu in (0.3, 0.45, 0.49)}
    assert abs(u[0.3]) > abs(u[0.45]) > abs(u[0.49])
    ratio = u[0.3] / u[0.45]
    assert 1.14 / 1.15 < ratio < 1.14 * 1.15, ratio


def test_scheme_A_has_no_volume_term(cube):
    """In Scheme A there is no bulk term: nu enters only through G, which
    a uniform pressure does not engage (measured: dV/V = -1.000 % and a
    sag of exactly 1.000 mm at every nu, i.e. E_app = E)."""
    m = cube[0]
    f = wide_load(cube, pressure=10.0)
    devs = []
    for nu in (0.3, 0.49):
        md = model(cube, nu=nu, scheme="A")
        devs.append(abs(volume_deviation(m, md.solve_static(f), md.rest_volume)))
    assert devs[1] == pytest.approx(devs[0], rel=1e-6)
    assert devs[0] == pytest.approx(0.01, rel=1e-3)


# ---------------------------------------------------------------------------
# mass
# ---------------------------------------------------------------------------
def test_mass_does_not_change_statics(cube):
    f = point_load(cube)
    u1 = model(cube, mass=0.1).solve_static(f)
    u2 = model(cube, mass=0.2).solve_static(f)
    assert np.array_equal(u1, u2) or np.abs(u1 - u2).max() <= 1e-12 * np.abs(u1).max()


def first_zero_crossing(md, f, dt=2e-4, max_steps=4000):
    """Release from the static shape under `f`; the first time the loaded
    node's displacement crosses zero (linear interpolation), s."""
    c = np.argmax(np.abs(f[:, 2]))
    u0 = md.solve_static(f)
    sim = vs.Simulation(md, dt=dt)
    sim.positions = md.rest_positions + u0
    prev = u0[c, 2]
    for k in range(1, max_steps + 1):
        sim.step(1)
        cur = sim.displacements[c, 2]
        if np.sign(cur) != np.sign(prev):
            return dt * (k - 1 + prev / (prev - cur))
        prev = cur
    raise AssertionError("no zero crossing")


def test_mass_scales_the_period_like_sqrt_mass(cube):
    f = wide_load(cube)
    light = dict(damping_mass=0.05, damping_stiffness=0.0)
    t1 = first_zero_crossing(model(cube, mass=0.1, **light), f)
    t2 = first_zero_crossing(model(cube, mass=0.2, **light), f)
    # measured: t1 = 21.2 ms, t2 = 30.0 ms, ratio 1.4133 (sqrt 2 = 1.4142)
    assert abs(t2 / t1 / np.sqrt(2.0) - 1.0) < 0.05, (t1, t2)


# ---------------------------------------------------------------------------
# skin
# ---------------------------------------------------------------------------
def test_skin_reduces_the_displacement_under_a_point_load(cube):
    c = cube[3]
    f = point_load(cube)
    u = [abs(model(cube, skin=s).solve_static(f)[c, 2]) for s in (0.0, 10.0, 100.0, 1000.0)]
    # measured on the cube: 34.4, 33.0, 31.7, 31.3 um: monotone but small and
    # saturating (a flat, untensioned membrane has no out-of-plane stiffness
    # at first order; the skin only stiffens through the cube's edges)
    assert u[0] > u[1] > u[2] > u[3]


def test_skin_on_a_curved_surface_is_strong():
    b = vs.shapes.breast(resolution=10)
    fixed = vs.shapes.base_nodes(b)
    apex = int(np.argmax(b.vertices[:, 2]))
    f = np.zeros((b.n_vertices, 3))
    f[apex, 2] = -1e-3
    u = [abs(vs.Model(b, vs.Material(1e3, 0.45, 0.5, s), fixed=fixed).solve_static(f)[apex, 2])
         for s in (0.0, 10.0, 100.0)]
    # measured: 79, 56, 29 um under 1 mN
    assert u[0] > u[1] > u[2]
    assert u[2] < 0.6 * u[0]


# ---------------------------------------------------------------------------
# gravity
# ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def breast():
    b = vs.shapes.breast(resolution=12)
    return b, vs.shapes.base_nodes(b)


def test_gravity_sags_the_breast_down_and_linearly_in_mass(breast):
    b, fixed = breast
    g = (0.0, -9.81, 0.0)  # standing: -y is towards the feet
    zero = np.zeros((b.n_vertices, 3))
    u = {}
    for M in (0.25, 0.5):
        md = vs.Model(b, vs.Material(1e4, 0.45, M), fixed=fixed, gravity=g)
        u[M] = md.solve_static(zero)
    apex = int(np.argmax(b.vertices[:, 2]))
    for M, d in u.items():
        assert d[apex, 1] < 0  # downward
        assert d[~fixed, 1].mean() < 0
        assert abs(d[:, 1]).mean() > abs(d[:, 0]).mean()  # mostly along gravity
    ratio = u[0.5][apex, 1] / u[0.25][apex, 1]
    # measured: 1.9993 (E = 10 kPa; apex sag 0.75 mm for 0.25 kg)
    assert abs(ratio - 2.0) < 0.02 * 2.0, ratio
    # no gravity, no sag
    md0 = vs.Model(b, vs.Material(1e4, 0.45, 0.5), fixed=fixed)
    assert np.abs(md0.solve_static(zero)).max() == 0.0


# ---------------------------------------------------------------------------
# damping
# ---------------------------------------------------------------------------
def energy_after(cube, md, steps=100, dt=1e-3):
    """Fraction of the energy left `steps` steps after release from the
    static shape under a wide load."""
    f = wide_load(cube)
    u0 = md.solve_static(f)
    sim = vs.Simulation(md, dt=dt)
    sim.positions = md.rest_positions + u0
    e0 = sim.kinetic_energy + sim.elastic_energy
    sim.step(steps)
    return (sim.kinetic_energy + sim.elastic_energy) / e0


def test_damping_mass_makes_energy_decay_faster(cube):
    left = [energy_after(cube, model(cube, damping_mass=a, damping_stiffness=0.0)) for a in (0.0, 2.0, 20.0)]
    # measured fraction of the energy left after 0.1 s: 0.58, 0.48, 0.093.
    # Without any damping 42 % is lost anyway: backward Euler's numerical
    # dissipation, about 1/(1 + (w dt)^2) per step at w dt = 0.07.
    assert left[0] > left[1] > left[2]
    assert left[2] < 0.5 * left[0]


def test_damping_stiffness_makes_energy_decay_faster(cube):
    left = [energy_after(cube, model(cube, damping_mass=0.0, damping_stiffness=b)) for b in (0.0, 0.002, 0.02)]
    # measured: 0.58, 0.23, 1e-4
    assert left[0] > left[1] > left[2]
