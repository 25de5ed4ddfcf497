"""A surface refined where a tool presses (docs/model.md §14).

A rigid sphere of radius R pressed a depth d into a surface touches a disc
of radius about ``a = sqrt(R d)`` (Hertz). The contact force is resolved
when several nodes lie across that disc, so the surface is refined around
the touch point, red-green (:func:`refine_region`), ring by ring, until
the edges within two contact radii are no longer than ``a / 3``; each
coarser ring is twice as wide, so element sizes grade smoothly into the
rest of the mesh.
"""
from __future__ import annotations

import numpy as np

from .mesh import Mesh, refine_region

__all__ = ["press_mesh", "local_edge_length"]


def local_edge_length(mesh: Mesh, at, radius: float) -> float:
    """Mean length (m) of the edges with a vertex within `radius` of `at`."""
    at = np.asarray(at, float)
    e = mesh.edges
    near = (np.linalg.norm(mesh.vertices[e[:, 0]] - at, axis=1) <= radius) | (
        np.linalg.norm(mesh.vertices[e[:, 1]] - at, axis=1) <= radius)
    if not near.any():
        d = np.linalg.norm(mesh.vertices - at, axis=1)
        near = (e == int(np.argmin(d))).any(axis=1)
    return float(np.linalg.norm(mesh.vertices[e[near, 0]] - mesh.vertices[e[near, 1]], axis=1).mean())


def press_mesh(mesh: Mesh, at, tip_radius: float, depth: float, per_radius: float = 3.0,
               max_levels: int = 6) -> Mesh:
    """`mesh` refined around `at` (m) for a sphere of `tip_radius` (m) pressed
    `depth` (m): edges within two contact radii at most ``a / per_radius``.
    The first vertices keep their indices; new ones follow."""
    a = float(np.sqrt(max(tip_radius, 0.0) * max(depth, 0.0)))
    if a <= 0:
        return mesh
    target = a / per_radius
    out = mesh
    for _ in range(max_levels):
        h = local_edge_length(out, at, 2 * a)
        if h <= target:
            break
        # The refined disc reaches past the contact by a few current edges.
        out = refine_region(out, at, 2 * a + 2 * h)
    return out
