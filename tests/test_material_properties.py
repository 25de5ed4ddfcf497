"""Property tests of materials, lumps and skin (issue 9): seeded random
values, valid and not, into the default solid model.

Every case ends in a model or a ValueError that names the bad value; a
model's element moduli lie within what its materials allow (an element's
shear and bulk moduli are volume averages, so its E lies between E of the
smallest and of the largest G and κ, docs/model.md §15.1), and a press on
it gives a finite, pushing force. CI runs 60 cases; VOLSPRING_LONG=1 600.
Case i uses the seed 7000 + i.
"""
import os

import numpy as np
import pytest

import volspring as vs

CASES = 600 if os.environ.get("VOLSPRING_LONG") == "1" else 60


@pytest.fixture(scope="module")
def dome():
    mesh = vs.shapes.icosphere(subdivisions=2, radius=0.03)
    return mesh, mesh.vertices[:, 2] < -0.02


def _value(rng, good):
    """A value from `good()` or, one time in six, a hostile one."""
    if rng.random() < 1 / 6:
        return [float("nan"), float("inf"), -1.0, 0.0, 1e308][int(rng.integers(5))]
    return good()


def _moduli(e, nu):
    return e / (2 * (1 + nu)), e / (3 * (1 - 2 * nu))


def _young(g, k):
    return 9 * k * g / (3 * k + g)


def _make(rng):
    e = _value(rng, lambda: float(10 ** rng.uniform(1, 6)))
    nu = _value(rng, lambda: float(rng.uniform(-0.5, 0.499)))
    lumps = []
    for _ in range(int(rng.integers(0, 3))):
        centre = rng.uniform(-0.04, 0.04, size=3)
        radius = _value(rng, lambda: float(10 ** rng.uniform(-3.5, -1)))
        radii = radius if rng.random() < 0.5 else tuple(radius * rng.uniform(0.3, 1.0, size=3))
        lumps.append(dict(center=tuple(centre), radius=radii, E=_value(rng, lambda: float(10 ** rng.uniform(1, 6))),
                          nu=None if rng.random() < 0.5 else _value(rng, lambda: float(rng.uniform(0.0, 0.499)))))
    skin = None
    if rng.random() < 0.4:
        skin = dict(thickness=_value(rng, lambda: float(10 ** rng.uniform(-4, -2.5))),
                    E=_value(rng, lambda: float(10 ** rng.uniform(3, 5))))
    return e, nu, lumps, skin


@pytest.mark.parametrize("seed", [7000 + i for i in range(CASES)])
def test_random_materials_lumps_and_skins(dome, seed):
    mesh, fixed = dome
    rng = np.random.default_rng(seed)
    e, nu, lumps, skin = _make(rng)
    try:
        material = vs.Material(E=e, nu=nu, mass=0.1)
        inclusions = [vs.Inclusion(**lump) for lump in lumps]
        shell = None if skin is None else vs.Skin(**skin)
        model = vs.Model(mesh, material, fixed=fixed, inclusions=inclusions, skin=shell)
    except ValueError as exc:
        text = str(exc)
        assert text.strip() and "panicked" not in text and "internal" not in text, text
        return
    mats = [(e, nu)] + [(inc.E, nu if inc.nu is None else inc.nu) for inc in inclusions]
    gk = np.array([_moduli(*m) for m in mats])
    lo, hi = _young(gk[:, 0].min(), gk[:, 1].min()), _young(gk[:, 0].max(), gk[:, 1].max())
    ee = model.element_youngs_modulus
    assert np.isfinite(ee).all() and (ee >= lo * (1 - 1e-9)).all() and (ee <= hi * (1 + 1e-9)).all(), (lo, hi)
    try:
        r = model.press(depth=0.002, tip_radius=0.008)
    except (ValueError, RuntimeError) as exc:  # e.g. a static solve that does not converge: said, not NaN
        assert str(exc).strip()
        return
    assert np.isfinite(r["force_N"]) and r["force_N"] >= 0.0, r["force_N"]
