"""Reproducible experiments of the paper (docs/model.md §11)."""
from __future__ import annotations

import numpy as np

from ..geometry import shapes
from ..core import Material, Model


def top_pressure_forces(mesh, sigma: float, z_top: float, tol: float = 1e-9) -> np.ndarray:
    """Nodal shares of a uniform pressure `sigma` (Pa) on the face z = z_top:
    each top-face triangle gives area/3 * sigma to each of its vertices (N)."""
    v, f = mesh.vertices, mesh.faces
    on_top = np.all(np.abs(v[f, 2] - z_top) < tol * max(1.0, abs(z_top)) + 1e-12, axis=1)
    forces = np.zeros_like(v)
    areas = mesh.face_areas[on_top]
    for k in range(3):
        np.add.at(forces[:, 2], f[on_top, k], -sigma * areas / 3.0)
    return forces


def modulus_extraction(n: int = 10, E: float = 100.0, nu: float = 0.3, scheme: str = "B",
                       discretisation: str = "normal", size: float = 0.1, strain: float = 0.01,
                       weights: str = "load", mass: float = 0.1) -> dict:
    """The paper's Table 1: press a cube (bottom face fixed) with a uniform
    pressure at `strain` nominal strain, solve the static equilibrium, and
    report E_apparent = sigma / (mean top displacement / size)."""
    mesh = shapes.cube(n=n, size=size)
    z = mesh.vertices[:, 2]
    fixed = z < z.min() + 1e-9 * size
    model = Model(mesh, Material(E=E, nu=nu, mass=mass), scheme=scheme,
                  discretisation=discretisation, fixed=fixed)
    sigma = strain * E
    forces = top_pressure_forces(mesh, sigma, z.max())
    u = model.solve_static(forces, weights=weights if scheme == "B" else "uniform")
    top = np.abs(z - z.max()) < 1e-9 * size
    delta = -u[top, 2].mean()
    e_app = sigma / (delta / size)
    return {
        "experiment": "modulus", "shape": "cube", "n": n, "nodes": int(model.n_nodes),
        "scheme": scheme, "discretisation": discretisation, "weights": weights if scheme == "B" else "uniform",
        "E_input": E, "nu": nu, "sigma": sigma, "mean_top_displacement": float(delta),
        "E_apparent": float(e_app), "relative_error": float(e_app / E - 1.0),
    }
