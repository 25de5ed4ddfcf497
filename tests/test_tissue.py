"""Heterogeneous tissue (docs/model.md §15): lumps and skin in the solid model.

The identities here hold exactly in linear elasticity with a rigid
frictionless tool; the FEM comparison of lump contrasts is in test_lumps.py.
"""
import numpy as np
import pytest

import volspring as vs

E, NU = 3000.0, 0.45


@pytest.fixture(scope="module")
def dome():
    """A hemisphere-like dome: the sphere's lower cap held, pressed on top."""
    mesh = vs.shapes.icosphere(subdivisions=3, radius=0.04)
    fixed = mesh.vertices[:, 2] < -0.03
    return mesh, fixed


def _press(model, depth=0.004):
    top = model.rest_positions[:, 2].max()
    return model.press(at=(0.0, 0.0, top), depth=depth, tip_radius=0.008)["force_N"]


def test_a_lump_of_the_background_material_changes_nothing(dome):
    mesh, fixed = dome
    mat = vs.Material(E=E, nu=NU, mass=0.2)
    base = vs.Model(mesh, mat, fixed=fixed)
    same = base.with_inclusions([vs.Inclusion((0.0, 0.0, 0.02), 0.01, E)])
    assert np.allclose(same.element_youngs_modulus, E, rtol=1e-12)
    assert _press(same) == pytest.approx(_press(base), rel=1e-9)


def test_a_lump_filling_the_body_scales_the_force_with_its_modulus(dome):
    # Linear elasticity: K scales with E at fixed nu, the contact is
    # geometric, so the same displacement needs exactly 4x the force.
    mesh, fixed = dome
    base = vs.Model(mesh, vs.Material(E=E, nu=NU, mass=0.2), fixed=fixed)
    filled = base.with_inclusions([vs.Inclusion((0.0, 0.0, 0.0), 1.0, 4 * E)])
    assert np.allclose(filled.element_youngs_modulus, 4 * E, rtol=1e-12)
    assert _press(filled) == pytest.approx(4 * _press(base), rel=1e-6)


def test_a_stiffer_lump_under_the_tool_pushes_back_harder(dome):
    mesh, fixed = dome
    mat = vs.Material(E=E, nu=NU, mass=0.2)
    centre = (0.0, 0.0, 0.04 - 0.006 - 0.008)  # 6 mm under the top, 8 mm radius
    soft = vs.Model(mesh, mat, fixed=fixed)
    forces = [_press(soft)]
    for contrast in (3, 10):
        forces.append(_press(soft.with_inclusions([vs.Inclusion(centre, 0.008, contrast * E)])))
    assert forces[0] < forces[1] < forces[2], forces


def test_a_model_built_with_lumps_is_refined_around_them_and_moves_them_on_the_same_elements(dome):
    mesh, fixed = dome
    mat = vs.Material(E=E, nu=NU, mass=0.2)
    plain = vs.Model(mesh, mat, fixed=fixed)
    lump = vs.Inclusion((0.0, 0.0, 0.015), 0.006, 10 * E)
    model = vs.Model(mesh, mat, fixed=fixed, inclusions=[lump])
    assert model.n_points > plain.n_points
    assert model.inclusions == (lump,)
    moved = model.with_inclusions([vs.Inclusion((0.01, 0.0, 0.0), 0.006, 10 * E)])
    assert moved.n_points == model.n_points
    assert np.array_equal(moved.tetrahedra, model.tetrahedra)
    # The element fully inside the lump takes the lump's modulus.
    assert model.element_youngs_modulus.max() == pytest.approx(10 * E, rel=1e-9)
    # Rebuilding a model from the same pieces gives the same model.
    again = vs.Model(mesh, mat, fixed=fixed, inclusions=[lump])
    assert np.array_equal(again.element_youngs_modulus, model.element_youngs_modulus)


def test_a_skin_stiffens_the_press_and_vanishes_as_it_thins(dome):
    mesh, fixed = dome
    mat = vs.Material(E=E, nu=NU, mass=0.2)
    base = _press(vs.Model(mesh, mat, fixed=fixed))
    skin = _press(vs.Model(mesh, mat, fixed=fixed, skin=vs.Skin(0.0015, 56e3)))
    thin = _press(vs.Model(mesh, mat, fixed=fixed, skin=vs.Skin(1e-7, 56e3)))
    assert skin > base
    # A 0.1 µm skin stores (t/1.5 mm) of the membrane energy: nothing felt.
    assert thin == pytest.approx(base, rel=1e-3)


@pytest.mark.parametrize("make, needle", [
    (lambda: vs.Inclusion((0, 0, 0), -0.01, 1e4), "radius"),
    (lambda: vs.Inclusion((0, 0, np.nan), 0.01, 1e4), "center"),
    (lambda: vs.Inclusion((0, 0, 0), 0.01, 0.0), "E"),
    (lambda: vs.Inclusion((0, 0, 0), 0.01, 1e4, nu=0.5), "nu"),
    (lambda: vs.Skin(0.0, 56e3), "thickness"),
    (lambda: vs.Skin(0.0015, 56e3, nu=0.7), "nu"),
])
def test_bad_lumps_and_skins_are_refused_with_the_reason(make, needle):
    with pytest.raises(ValueError, match=needle):
        make()


def test_the_surface_schemes_refuse_lumps(dome):
    mesh, fixed = dome
    with pytest.raises(ValueError, match="solid"):
        vs.Model(mesh, vs.Material(E=E, nu=NU, mass=0.2), fixed=fixed, scheme="B",
                 inclusions=[vs.Inclusion((0, 0, 0), 0.01, 1e4)])
    with pytest.raises(TypeError, match="Inclusion"):
        vs.Model(mesh, vs.Material(E=E, nu=NU, mass=0.2), fixed=fixed, inclusions=[(0, 0, 0, 0.01, 1e4)])


def test_the_press_command_names_a_malformed_lump_or_skin(capsys):
    from volspring.apps.cli import main
    assert main(["press", "--shape", "sphere", "--lump", "0,0,0.02"]) == 2
    assert "--lump '0,0,0.02': give 5 numbers" in capsys.readouterr().err
    assert main(["press", "--shape", "sphere", "--skin", "0.0015,-1"]) == 2
    assert "skin E" in capsys.readouterr().err


def test_the_press_command_feels_a_lump(capsys):
    import json
    from volspring.apps.cli import main
    forces = []
    for extra in ([], ["--lump", "0,0,0.034,0.008,30000"]):
        assert main(["press", "--shape", "sphere", "--depth", "0.003", "--json", *extra]) == 0
        forces.append(json.loads(capsys.readouterr().out)["force_N"])
    assert forces[1] > forces[0]
