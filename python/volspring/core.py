"""The Python face of the engine: `Material`, `Model`, `Simulation`.

Thin wrappers over the compiled `volspring._core`; they accept `Mesh`
objects and boolean masks, and keep numpy arrays in SI units throughout.
"""
from __future__ import annotations

import numpy as np

from . import _core
from .geometry.mesh import Mesh

Material = _core.Material

_SHAPE_HINT = "pass a volspring.Mesh, or a (vertices (n,3), faces (m,3)) pair"


def _as_mesh(mesh) -> Mesh:
    if isinstance(mesh, Mesh):
        return mesh
    if isinstance(mesh, (tuple, list)) and len(mesh) == 2:
        return Mesh(np.asarray(mesh[0], float), np.asarray(mesh[1], np.int64))
    raise TypeError(f"mesh must be a Mesh: {_SHAPE_HINT}")


def _vectors(a, n: int, what: str) -> np.ndarray:
    """An (n,3) float64 array, or a ValueError that says what was wrong."""
    arr = np.asarray(a, dtype=float)
    if arr.shape != (n, 3):
        raise ValueError(f"{what} must have shape ({n}, 3), got {arr.shape}")
    if not np.isfinite(arr).all():
        bad = int(np.argwhere(~np.isfinite(arr))[0][0])
        raise ValueError(f"{what}: row {bad} is not finite (NaN or inf)")
    return np.ascontiguousarray(arr)


def _fixed_mask(fixed, n: int):
    if fixed is None:
        return None
    f = np.asarray(fixed)
    if f.dtype != bool:
        # A list of node indices.
        idx = f.astype(np.int64).ravel()
        if idx.size and (idx.min() < 0 or idx.max() >= n):
            raise ValueError(f"fixed node indices must lie in 0..{n - 1}")
        m = np.zeros(n, bool)
        m[idx] = True
        f = m
    if f.shape == (n,):
        f = np.repeat(f[:, None], 3, axis=1)
    if f.shape != (n, 3):
        raise ValueError(f"fixed must be a bool mask of shape ({n},) or ({n}, 3), or node indices; got {f.shape}")
    return np.ascontiguousarray(f, dtype=bool)


class Model(_core.CoreModel):
    """The immutable model: mesh, estimated masses and stiffnesses, material.

    Model(mesh, material, scheme="B", discretisation="normal", column="through",
          normal_modulus="young", fixed=None, gravity=(0,0,0), damping_mass=2.0,
          damping_stiffness=0.002, shear_layer=True)

    `fixed` is a bool mask (n,) or per axis (n,3), or node indices. See
    docs/api.md for every field and unit.
    """

    def __new__(cls, mesh, material, fixed=None, **options):
        mesh = _as_mesh(mesh)
        f = _fixed_mask(fixed, mesh.n_vertices)
        self = super().__new__(
            cls,
            np.ascontiguousarray(mesh.vertices, float),
            np.ascontiguousarray(mesh.faces, np.int64),
            material,
            fixed=f,
            **options,
        )
        self._mesh = mesh
        self._options = dict(options)
        return self

    def __init__(self, *args, **kwargs):
        pass

    @property
    def mesh(self) -> Mesh:
        return self._mesh

    @property
    def fixed(self) -> np.ndarray:
        """Nodes with every axis fixed, bool (n,)."""
        return self.fixed_dofs.all(axis=1)

    def with_material(self, material, **changes) -> "Model":
        """A new model of the same mesh and fixed nodes with another material."""
        opts = dict(self._options)
        opts.update(changes)
        return Model(self._mesh, material, fixed=self.fixed_dofs, **opts)

    def solve_static(self, forces, weights="uniform", **kw):
        """Static equilibrium displacement (n,3) m under nodal forces (n,3) N.

        weights: "uniform" (default), "load" (docs/model.md §7.1), or an
        array (n,) summing to n.
        """
        f = _vectors(forces, self.n_nodes, "forces")
        if isinstance(weights, str):
            if weights == "uniform":
                w = None
            elif weights == "load":
                w = self.load_weights(f)
            else:
                raise ValueError(f'weights = {weights!r}: use "uniform", "load" or an array')
        else:
            w = np.ascontiguousarray(weights, float)
        return super().solve_static(f, w, **kw)

    def __repr__(self):
        return (f"Model(nodes={self.n_nodes}, scheme={self.scheme!r}, {self.material!r}, "
                f"volume={self.rest_volume:.4g} m^3)")


class Simulation(_core.CoreSimulation):
    """A model and a mutable state advanced in time.

    Simulation(model, dt=0.01, integrator="implicit"|"symplectic",
               newton_iterations=8, matrix="exact"|"frozen")
    """

    def __new__(cls, model, dt=0.01, **kw):
        self = super().__new__(cls, model, dt, **kw)
        self.model = model
        return self

    def __init__(self, *args, **kwargs):
        pass

    def apply_forces(self, forces):
        super().apply_forces(_vectors(forces, self.model.n_nodes, "forces"))

    def set_weights(self, weights):
        super().set_weights(np.ascontiguousarray(weights, float))

    @property
    def volume_deviation(self) -> float:
        """(V - V0) / V0, dimensionless."""
        return self.volume / self.model.rest_volume - 1.0


def _boundary_faces(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Boundary triangles of a tetrahedral mesh, oriented outward."""
    t = np.asarray(tets, np.int64)
    # Each tet's four faces, oriented outward for a positively oriented tet.
    faces = np.concatenate([t[:, [1, 2, 3]], t[:, [0, 3, 2]], t[:, [0, 1, 3]], t[:, [0, 2, 1]]])
    opposite = np.concatenate([t[:, 0], t[:, 1], t[:, 2], t[:, 3]])
    key = np.sort(faces, axis=1)
    _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    once = counts[inv.ravel()] == 1
    faces, opposite = faces[once], opposite[once]
    p = np.asarray(points, float)
    a, b, c = p[faces[:, 0]], p[faces[:, 1]], p[faces[:, 2]]
    inward = np.einsum("ij,ij->i", np.cross(b - a, c - a), p[opposite] - a) > 0
    faces[inward] = faces[inward][:, [0, 2, 1]]
    return faces


def VolumeMassSpring(points, tets, material, fixed=None, surface=None, **options):
    """A volume mass-spring system (VMSS) on a tetrahedral mesh: springs on
    every tet edge, the paper's comparison (docs/model.md §12). Works with
    `Simulation` and `solve_static` like a `Model` (weights do not apply:
    it has no bulk term).

    VolumeMassSpring(points (N,3), tets (T,4), material, fixed=None,
                     surface=None, gravity=(0,0,0), damping_mass=2.0,
                     damping_stiffness=0.002)
    """
    points = np.ascontiguousarray(points, float)
    tets = np.ascontiguousarray(tets, np.int64)
    if surface is None:
        surface = _boundary_faces(points, tets)
    f = _fixed_mask(fixed, len(points))
    return _core.CoreModel.volume_mass_spring(points, tets, np.ascontiguousarray(surface, np.int64),
                                              material, fixed=f, **options)
