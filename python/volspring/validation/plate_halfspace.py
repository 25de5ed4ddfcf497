"""A thin plate on an elastic half-space pressed by a rigid frictionless
sphere (validation only): the continuum version of a skin that is bending
alone, the estimate against which the skin report (:mod:`.skin`) tells
volspring's discretisation from its physics.

Axisymmetric, linear, small slopes: a surface pressure p(r) deflects the
plate-and-half-space by ŵ(k) = p̂(k) / (D k⁴ + E* k / 2) in Hankel space
(order 0; E* = E/(1-ν²); D = 0 is Boussinesq's half-space), the plate's
membrane is not coupled (flat, frictionless, normal load). p is piecewise
constant on rings; the contact rings satisfy w = d - (R - √(R² - r²)),
p >= 0 elsewhere zero (active set). With D = 0 the force is within 0.5% of
Sneddon's exact sphere at 2-4 mm under R = 8 mm (the report prints it).
"""
from __future__ import annotations

import numpy as np

__all__ = ["plate_on_halfspace_force", "bending_stiffness"]


def bending_stiffness(thickness: float, E: float, nu: float) -> float:
    """D = E t³ / (12 (1 - ν²)), N·m."""
    return E * thickness ** 3 / (12 * (1 - nu ** 2))


def plate_on_halfspace_force(D: float, depth: float, radius: float, E: float, nu: float,
                             rings: int = 80, nk: int = 40000) -> dict:
    """Force (N) and contact radius (m) of a sphere of ``radius`` pushed
    ``depth`` (m) into a plate of bending stiffness ``D`` (N·m) on a
    half-space of ``E`` (Pa), ``nu``."""
    from scipy.special import j0, j1
    if not (depth > 0 and radius > 0 and E > 0 and D >= 0 and -1 < nu < 0.5):
        raise ValueError("need depth > 0, radius > 0, E > 0, D >= 0 and -1 < nu < 0.5")
    e_star = E / (1 - nu ** 2)
    r_max = min(1.6 * np.sqrt(radius * depth), 0.999 * radius)
    s = np.linspace(0.0, r_max, rings + 1)
    r = 0.5 * (s[1:] + s[:-1])
    k = np.geomspace(1e-2 / r_max, 400.0 * rings / r_max, nk)
    dk = np.gradient(k)
    # p̂ of a unit pressure on ring j, times k: s J1(k s) between its edges
    ring = s[1:, None] * j1(k * s[1:, None]) - s[:-1, None] * j1(k * s[:-1, None])
    G = (j0(k * r[:, None]) * (dk / (D * k ** 4 + 0.5 * e_star * k))) @ ring.T
    target = depth - (radius - np.sqrt(radius ** 2 - r ** 2))
    act = target > 0
    p = np.zeros(rings)
    for _ in range(4 * rings):
        p[:] = 0.0
        p[act] = np.linalg.solve(G[np.ix_(act, act)], target[act])
        w = G @ p
        new = (act & (p > 0)) | (~act & (w < target - 1e-12 * depth))
        if np.array_equal(new, act):
            break
        act = new
    area = np.pi * (s[1:] ** 2 - s[:-1] ** 2)
    return {"force_N": float(p @ area), "contact_radius_m": float(s[1:][act].max()) if act.any() else 0.0}
