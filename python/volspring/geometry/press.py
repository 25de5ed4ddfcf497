"""A surface refined under a pressing tool.

:func:`press_mesh` refines a closed surface locally around the point a
rigid sphere will touch, so the contact patch is resolved: the triangles
within ``radius`` of ``at`` get edges no longer than ``edge``, and the size
grows back to the mesh's own by about a factor two per ring of width
``grading`` x the local edge (conforming red-green refinement,
:func:`volspring.geometry.mesh.refine_faces`; the original vertices keep
their indices).

Defaults come from the Hertz contact radius ``a = sqrt(tip_radius *
depth)``: ``edge = a / 4`` and ``radius = 2.5 a``. The fidelity report
(docs/validation/fidelity.md) measured how the press force of the solid
model converges with ``edge`` on the block.
"""
from __future__ import annotations

from typing import Callable, Optional

import numpy as np

from .mesh import Mesh, refine_faces

__all__ = ["press_mesh", "local_edge"]


def _longest_edges(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    t = v[f]
    return np.max(np.linalg.norm(t - np.roll(t, 1, axis=1), axis=2), axis=1)


def local_edge(mesh: Mesh, at, radius: float) -> float:
    """Longest edge of the triangles whose centroid lies within ``radius``
    of ``at`` (m); of the nearest triangle if none does."""
    v, f = mesh.vertices, mesh.faces
    d = np.linalg.norm(v[f].mean(axis=1) - np.asarray(at, float).reshape(3), axis=1)
    sel = d <= radius
    if not sel.any():
        sel = d <= d.min()
    return float(_longest_edges(v, f[sel]).max())


def press_mesh(mesh: Mesh, at, tip_radius: float = 0.008, depth: float = 0.002,
               edge: Optional[float] = None, radius: Optional[float] = None,
               grading: float = 2.5, project: Optional[Callable[[np.ndarray], np.ndarray]] = None,
               max_levels: int = 10) -> Mesh:
    """The surface refined around ``at`` for a press of a sphere of
    ``tip_radius`` to ``depth`` (m).

    Within ``radius`` (default 2.5 sqrt(tip_radius depth)) of ``at`` every
    triangle ends with its longest edge <= ``edge`` (default
    sqrt(tip_radius depth) / 4). ``project`` maps new vertices onto the
    true surface (e.g. a sphere's); by default they stay on the flat
    triangles (the enclosed volume is unchanged).
    """
    if not (tip_radius > 0 and depth > 0):
        raise ValueError("tip_radius and depth must be positive")
    a = float(np.sqrt(tip_radius * depth))
    h_t = float(edge) if edge is not None else a / 4.0
    r_in = float(radius) if radius is not None else 2.5 * a
    at = np.asarray(at, float).reshape(3)
    m = mesh
    for _ in range(int(max_levels)):
        v, f = m.vertices, m.faces
        le = _longest_edges(v, f)
        d = np.linalg.norm(v[f].mean(axis=1) - at, axis=1)
        inside = d <= r_in
        if not inside.any():
            inside = d <= d.min()
        if le[inside].max() <= h_t * (1 + 1e-9):
            break
        # a ring of width `grading` x its own edge outside the fine zone:
        # coarser faces are refined further out, so the size roughly
        # doubles per ring
        sel = (le > h_t * (1 + 1e-9)) & (d <= r_in + grading * le)
        m = refine_faces(m, sel, project)
    return m
