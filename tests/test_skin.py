"""The skin (issue 10) against a P2 FEM with the skin as a solid layer
(python/volspring/validation/skin.py, docs/validation/skin.md).

Both tests run the FEM on its coarsest mesh of the report (scale 2: the
layer's elements t under the tool); the report measured how far that level
is from its finest, and that is the tolerance of the FEM's own sanity
check. The volspring comparison keeps the perception budget (15%).
"""
import json
from pathlib import Path

import numpy as np
import pytest

from volspring.validation import skin
from volspring.validation.fem_skin import LayerFEM, layered_block_mesh

REPORT = Path(__file__).resolve().parents[1] / "docs" / "validation" / "skin.json"
COARSE = skin.FEM_SCALES[0]
T, E_S = skin.CASES[0]
DEPTHS = (0.002, 0.004)


def _coarse_level_error() -> float:
    """The FEM's error at the coarse level as the report measured it: the
    largest |F(coarse) / F(finest) - 1| of the homogeneous block and of the
    layer at the tissue's E, at the test's depths."""
    conv = json.loads(REPORT.read_text())["convergence"]
    coarse = next(c for c in conv if c["scale"] == COARSE)
    finest = conv[-1]
    assert finest["scale"] < coarse["scale"], "the report has no finer FEM level to measure the error against"
    at = [coarse["depths_m"].index(d) for d in DEPTHS]
    return max(abs(coarse[q][j] / finest[q][j] - 1) for q in ("F_homogeneous_N", "F_layer_at_E_N") for j in at)


@pytest.fixture(scope="module")
def fem():
    """FEM forces (N) at DEPTHS: the layered block with the layer at the
    tissue's E and at E_S, and the block meshed as one box."""
    layered = layered_block_mesh(T, 0.5 * T, scale=COARSE)
    box = layered_block_mesh(T, 0.5 * T, scale=COARSE, interface=False)

    def press(mesh, E_s):
        return [r["force_N"] for r in LayerFEM(mesh, skin.E_TISSUE, skin.NU, E_s).press_top(skin.TIP_R, DEPTHS)]

    return {"layer_at_E": press(layered, skin.E_TISSUE), "skin": press(layered, E_S),
            "homogeneous": press(box, skin.E_TISSUE)}


def test_fem_layer_at_the_tissues_E_is_the_homogeneous_block(fem):
    # Two meshes (one with the interface plane and the layer's elements
    # flagged, one box without) of the same material: each is off its
    # converged force by at most the coarse level's error, so they may
    # differ by twice that, no more.
    tol = 2 * _coarse_level_error()
    for d, a, b in zip(DEPTHS, fem["layer_at_E"], fem["homogeneous"]):
        assert abs(a / b - 1) <= tol, f"depth {d * 1000:g} mm: layer at E {a:.5f} N vs homogeneous {b:.5f} N (tol {tol:.2%})"
    # and the layer's own modulus is felt: a stiff layer stiffens the press
    assert all(s > 1.05 * a for s, a in zip(fem["skin"], fem["layer_at_E"])), fem


def test_volspring_skin_stiffening_ratio_against_fem(fem):
    # At 4 mm, the deeper press, where volspring's skin is furthest from
    # the FEM's layer (docs/validation/skin.md).
    import volspring as vs
    d = DEPTHS[-1]
    r_fem = fem["skin"][-1] / fem["layer_at_E"][-1]
    v0 = skin.vs_forces(None, (d,))["force_N"][0]
    v1 = skin.vs_forces(vs.Skin(T, E_S, skin.NU), (d,))["force_N"][0]
    r_vs = v1 / v0
    assert np.isfinite(r_vs) and r_vs > 1.0
    assert abs(r_vs / r_fem - 1) <= skin.TOL_RATIO, (
        f"depth {d * 1000:g} mm: volspring F_skin/F_no_skin {r_vs:.3f} vs FEM {r_fem:.3f}")
