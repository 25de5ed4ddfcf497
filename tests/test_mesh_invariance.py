"""Mesh checks do not depend on where the mesh sits or on its size (issue 9,
item 13): a convex 10 cm sphere read as inward at 100 km, a 10 um one at
1 km. The engine itself sums in absolute coordinates, so Model refuses a
mesh too far from the origin for its size, saying how to move it."""
import numpy as np
import pytest

import volspring as vs
from volspring.geometry.mesh import check_report, repair
from volspring.geometry.tetra import check_closed_surface

PLACES = [0.0, 1e3, 1e5]          # m from the origin
SIZES = [1e-5, 0.1, 1e3]          # m across
DIRECTION = np.array([1.0, 0.3, -0.7]) / np.linalg.norm([1.0, 0.3, -0.7])


def _shapes(size):
    yield "sphere", vs.shapes.icosphere(3, radius=size / 2)
    yield "box", vs.shapes.box(6, 5, 4, size=(size, 0.8 * size, 0.6 * size))


@pytest.mark.parametrize("size", SIZES)
@pytest.mark.parametrize("place", PLACES)
def test_check_is_invariant(place, size):
    for name, m0 in _shapes(size):
        m = m0.translated(place * DIRECTION)
        assert check_report(m) == [], (name, place, size)
        np.testing.assert_allclose(m.volume, m0.volume, rtol=1e-6)
        assert np.linalg.norm(m.centroid - place * DIRECTION) <= 1e-6 * size + 1e-15 * place
        assert check_closed_surface(m.vertices, m.faces)["volume"] > 0
        flipped = vs.Mesh(m.vertices, m.faces[:, ::-1])
        problems = check_report(flipped)
        assert len(problems) == 1 and problems[0].startswith("inward orientation"), (name, place, size, problems)
        mended = repair(flipped)
        np.testing.assert_allclose(mended.volume, m0.volume, rtol=1e-6)


@pytest.mark.parametrize("size", SIZES)
@pytest.mark.parametrize("place", PLACES)
def test_a_flat_closed_surface_is_zero_volume_anywhere(place, size):
    # A square, its two sides triangulated along different diagonals: closed,
    # manifold, no degenerate or duplicate face, and no volume. Tilted, so
    # the sums round.
    u = np.array([1.0, 0.2, 0.1])
    w = np.cross(u, [0.3, 1.0, -0.2])
    v = np.array([np.zeros(3), u, u + w / np.linalg.norm(w) * np.linalg.norm(u), w / np.linalg.norm(w)
                  * np.linalg.norm(u)]) * size + place * DIRECTION
    m = vs.Mesh(v, np.array([[0, 1, 2], [0, 2, 3], [1, 0, 3], [1, 3, 2]]))
    assert check_report(m) == ["zero enclosed volume: the surface is flat or folded onto itself; "
                               "this is not a solid object"], check_report(m)


def test_model_far_from_origin_is_refused_clearly_and_works_moved_back():
    mat = vs.Material(E=1000.0, nu=0.3, mass=0.5)
    m0 = vs.shapes.icosphere(2, radius=0.05)
    ref = vs.Model(m0, mat, scheme="B")
    for place, size in [(1e5, 0.1), (1e3, 1e-5)]:
        m = m0.scaled(size / 0.1).translated(place * DIRECTION)
        with pytest.raises(ValueError, match=r"from the origin.*translated\(-mesh\.centroid\)"):
            vs.Model(m, mat, scheme="B")
        back = vs.Model(m.translated(-m.centroid), mat, scheme="B")
        np.testing.assert_allclose(back.rest_volume, ref.rest_volume * (size / 0.1) ** 3, rtol=1e-6)
    # Near enough: accepted, and the same model as at the origin.
    near = vs.Model(m0.translated(10.0 * DIRECTION), mat, scheme="B")
    np.testing.assert_allclose(near.rest_volume, ref.rest_volume, rtol=1e-6)
    np.testing.assert_allclose(near.k_normal, ref.k_normal, rtol=1e-5)
