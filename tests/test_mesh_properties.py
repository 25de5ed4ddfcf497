"""Property tests of mesh input (issue 9): random meshes from a seeded
generator, of six kinds:

- ``valid``: an icosphere or a box, randomly rotated, scaled 1e-4..1e3 m
  and translated up to 10 sizes from the origin;
- ``jittered``: the same with every vertex moved up to 10% of an edge;
- ``degenerate``: one vertex moved onto another (zero-area faces);
- ``flipped``: every face, or a random share of them, reversed;
- ``holed``: 1 to 4 faces removed;
- ``far``: a valid mesh 1e3 to 1e6 of its sizes from the origin.

For each, ``vs.check``, ``vs.repair`` and ``vs.Model(mesh, material,
scheme="B")`` end in a result or a ValueError (MeshError is one) with a
message; never another exception type, never NaN in a result. Beyond that,
``check`` must accept every valid, jittered and far mesh (wherever it sits,
whatever its size) and name the defect of the others, and the model must
build on every valid mesh.

CI runs 240 cases (40 of each kind, 5 s here);
``VOLSPRING_LONG=1`` runs 2400 (400 of each kind, 26 s here). Case i of
kind k (in the order above) uses the seed 9 + 1000 k + i: a failing id
"kind-i" gives its seed.
"""
import os

import numpy as np
import pytest

import volspring as vs
from volspring.geometry.mesh import check_report

LONG = os.environ.get("VOLSPRING_LONG") == "1"
PER_KIND = 400 if LONG else 40
KINDS = ["valid", "jittered", "degenerate", "flipped", "holed", "far"]
MATERIAL = vs.Material(E=3000.0, nu=0.45, mass=0.5)


def _rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def _base(rng):
    if rng.random() < 0.5:
        return vs.shapes.icosphere(int(rng.integers(1, 3)), radius=0.5)
    n = rng.integers(1, 4, size=3)
    return vs.shapes.box(*map(int, n), size=tuple(rng.uniform(0.3, 1.0, size=3)))


def _edge(mesh):
    e = mesh.edges
    return float(np.linalg.norm(mesh.vertices[e[:, 0]] - mesh.vertices[e[:, 1]], axis=1).mean())


def make_case(kind, rng):
    """(mesh, what check must say: None for fine, else a fragment of the report)."""
    m = _base(rng)
    v, f = m.vertices.copy(), m.faces.copy()
    expect = None
    if kind == "jittered":
        v += rng.uniform(-0.1, 0.1, size=v.shape) * _edge(m) / np.sqrt(3)
    elif kind == "degenerate":
        a, b = f[int(rng.integers(len(f)))][:2]
        v[a] = v[b]
        expect = "degenerate"
    elif kind == "flipped":
        share = 1.0 if rng.random() < 0.5 else rng.uniform(0.05, 0.5)
        sel = rng.random(len(f)) < share
        sel[int(rng.integers(len(f)))] = True
        f[sel] = f[sel][:, ::-1]
        expect = "inward" if sel.all() else "orientation"
    elif kind == "holed":
        drop = rng.choice(len(f), size=int(rng.integers(1, 5)), replace=False)
        f = np.delete(f, drop, axis=0)
        expect = "open boundary"
    size = 10.0 ** rng.uniform(-4, 3)
    v = (v @ _rotation(rng).T) * size
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    dist = size * (10.0 ** rng.uniform(3, 6) if kind == "far" else rng.uniform(0, 10))
    return vs.Mesh(v + dist * direction, f), expect


def _message(exc):
    assert isinstance(exc, ValueError), f"{type(exc).__name__}: {exc}"
    text = str(exc)
    assert text.strip() and "Traceback" not in text, repr(exc)
    return text


def _finite(name, a):
    a = np.asarray(a, float)
    assert np.isfinite(a).all(), f"{name} has NaN or inf"


def _cases():
    for k, kind in enumerate(KINDS):
        for i in range(PER_KIND):
            yield pytest.param(kind, 9 + 1000 * k + i, id=f"{kind}-{i}")


def _run(kind, seed):
    rng = np.random.default_rng(seed)
    mesh, expect = make_case(kind, rng)
    report = check_report(mesh)
    assert all(isinstance(p, str) and p for p in report)
    try:
        vs.check(mesh)
        ok = True
    except Exception as exc:  # noqa: BLE001 -- the type is what is tested
        msg = _message(exc)
        ok = False
    if expect is None:
        assert ok, f"check refused a {kind} mesh: {report}"
    else:
        assert not ok and expect in msg, f"{kind}: expected {expect!r} in {report}"
    _finite("volume", mesh.volume)
    _finite("centroid", mesh.centroid)
    try:
        fixed = vs.repair(mesh)
        assert check_report(fixed) == []
        _finite("repaired vertices", fixed.vertices)
    except Exception as exc:  # noqa: BLE001
        _message(exc)
    try:
        model = vs.Model(mesh, MATERIAL, scheme="B")
    except Exception as exc:  # noqa: BLE001
        msg = _message(exc)
        assert kind != "valid", f"a valid mesh was refused: {msg}"
        if kind == "far":
            assert "origin" in msg, msg
        return
    assert model.rest_volume > 0
    for name in ("rest_volume", "total_mass", "node_area", "node_mass", "node_height", "column_length",
                 "k_normal", "k_shear", "k_bulk", "node_normal"):
        _finite(name, getattr(model, name))
    np.testing.assert_allclose(model.rest_volume, abs(mesh.volume), rtol=1e-6)


@pytest.mark.parametrize("kind, seed", list(_cases()))
def test_random_mesh(kind, seed):
    _run(kind, seed)
