"""`fixed` is a bool mask or integer node indices; numbers that may be a
0/1 mask are refused (issue 9, item 12: they were read as node indices)."""
import numpy as np
import pytest

import volspring as vs

MAT = vs.Material(E=1000.0, nu=0.3, mass=0.1)


@pytest.fixture(scope="module")
def mesh():
    return vs.shapes.cube(n=4, size=0.1)


def _bottom(mesh):
    z = mesh.vertices[:, 2]
    return z < z.min() + 1e-9


def test_bool_mask_fixes_the_masked_nodes(mesh):
    mask = _bottom(mesh)
    m = vs.Model(mesh, MAT, fixed=mask, scheme="B")
    assert np.array_equal(m.fixed, mask)
    assert np.array_equal(vs.Model(mesh, MAT, fixed=np.repeat(mask[:, None], 3, 1), scheme="B").fixed, mask)


def test_integer_indices_fix_those_nodes(mesh):
    mask = _bottom(mesh)
    for idx in (np.flatnonzero(mask), np.flatnonzero(mask).astype(np.int32), list(np.flatnonzero(mask)),
                np.array([0, 1])):
        m = vs.Model(mesh, MAT, fixed=idx, scheme="B")
        want = np.zeros(mesh.n_vertices, bool)
        want[np.asarray(idx)] = True
        assert np.array_equal(m.fixed, want)


@pytest.mark.parametrize("kind", ["float", "int", "uint8", "float-list", "int-list"])
def test_numeric_mask_is_refused_with_the_fix(mesh, kind):
    mask = _bottom(mesh)
    arr = {"float": mask.astype(float), "int": mask.astype(int), "uint8": mask.astype(np.uint8),
           "float-list": mask.astype(float).tolist(), "int-list": mask.astype(int).tolist()}[kind]
    with pytest.raises(ValueError, match=r"mask\.astype\(bool\)") as e:
        vs.Model(mesh, MAT, fixed=arr, scheme="B")
    assert "indices" in str(e.value)


def test_float_indices_and_bad_indices_are_refused(mesh):
    with pytest.raises(ValueError, match="dtype float"):
        vs.Model(mesh, MAT, fixed=np.array([0.0, 3.0, 7.0]), scheme="B")
    with pytest.raises(ValueError, match="must lie in"):
        vs.Model(mesh, MAT, fixed=np.array([0, mesh.n_vertices]), scheme="B")
    with pytest.raises(ValueError, match="must lie in"):
        vs.Model(mesh, MAT, fixed=np.array([-1]), scheme="B")
