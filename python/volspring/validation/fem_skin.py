"""The P2 FEM reference with a skin as a real solid layer (issue 10,
validation only).

The block of the fidelity report (0.2 x 0.2 x 0.1 m, its bottom held) is
two stacked boxes: tissue below, a layer of thickness ``t`` on top, cut
against each other by gmsh's OpenCASCADE fragment so the interface is
conforming (every tetrahedron lies wholly in one material, the jump in
modulus sits on element faces). A press on the top face's centre is
symmetric about x = 0 and y = 0, so only the quarter x, y >= 0 is meshed,
with rollers (no normal displacement) on the two symmetry planes; forces
are multiplied by four.

Element sizes: ``h_layer`` (m) in the layer within ``r_fine`` of the
press axis (the brief: no bigger than ~t/2 under the tool, so P2 carries
the layer's bending through its thickness), growing by ``grading`` m per m
away from that disc, at most ``h_max``. ``scale`` multiplies every size:
the FEM's own convergence study runs the same mesh recipe at several
scales.

:class:`LayerFEM` is the P2 solid of :mod:`volspring.validation.fidelity`
on that mesh, each element with its own material, and its frictionless
rigid-sphere press (active set, P1 contact pressure through the mortar
matrix) unchanged, except that the contact pressure is integrated over the
top face only (a vertex on a symmetry plane also borders faces of that
plane, which a tool never touches).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Dict, List, Optional

import numpy as np

from ..geometry.tetra import _c_signal_handlers, _restore_c_signal_handlers
from .fidelity import P2Solid

__all__ = ["Block", "layered_block_mesh", "LayerFEM"]


@dataclass(frozen=True)
class Block:
    """The fidelity report's block: ``size`` (m) x, y, z centred at the
    origin, so its top face is z = size[2] / 2 and the bottom (held) face
    z = -size[2] / 2."""
    size: tuple = (0.2, 0.2, 0.1)

    @property
    def top(self) -> float:
        return 0.5 * self.size[2]


def _boundary_faces(tets: np.ndarray) -> np.ndarray:
    """Faces of the tetrahedra that belong to one element only, oriented
    outward for positively oriented tets."""
    local = np.array([(1, 2, 3), (0, 3, 2), (0, 1, 3), (0, 2, 1)])
    faces = tets[:, local].reshape(-1, 3)
    key = np.sort(faces, axis=1)
    _, inv, count = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    return faces[count[inv.ravel()] == 1]


def layered_block_mesh(thickness: float, h_layer: float, r_fine: float = 0.016,
                       grading: float = 0.3, h_max: float = 0.02, scale: float = 1.0,
                       block: Block = Block(), interface: bool = True) -> Dict[str, np.ndarray]:
    """The quarter block (x, y >= 0) as tissue + a top layer of
    ``thickness`` (m), meshed conforming by gmsh (OpenCASCADE fragment).
    ``interface=False``: one box with the same element sizes and no layer
    (every ``layer`` flag False), the homogeneous reference on elements
    that do not follow the interface plane.

    Returns a dict: ``points`` (N,3) with the boundary vertices first,
    ``tets`` (T,4) positively oriented, ``layer`` (T,) bool (elements of
    the layer), ``V``/``F`` the boundary surface (V = points[:n]), and
    ``top_faces`` (bool over F: the faces on z = top).
    """
    import gmsh

    t = float(thickness)
    lx, ly, lz = (float(s) for s in block.size)
    top = block.top
    if not 0 < t < 0.5 * lz:
        raise ValueError(f"layer thickness = {t} m must be positive and under half the block's height {lz} m")
    if not (h_layer > 0 and r_fine > 0 and grading > 0 and h_max >= h_layer and scale > 0):
        raise ValueError("need h_layer > 0, r_fine > 0, grading > 0, h_max >= h_layer and scale > 0 (m)")
    z_if = top - t

    def size_at(x, y, z):
        # distance from the fine disc: the layer within r_fine of the axis
        dr = max(np.hypot(x, y) - r_fine, 0.0)
        dz = max(z_if - z, 0.0)
        return scale * min(h_max, h_layer + grading * np.hypot(dr, dz))

    saved = _c_signal_handlers()
    t0 = time.perf_counter()
    gmsh.initialize(["-nopopup"], readConfigFiles=False, interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.option.setNumber("General.NumThreads", 1)
        gmsh.model.add("volspring_skin_block")
        occ = gmsh.model.occ
        if interface:
            tissue = occ.addBox(0, 0, -0.5 * lz, 0.5 * lx, 0.5 * ly, lz - t)
            layer = occ.addBox(0, 0, z_if, 0.5 * lx, 0.5 * ly, t)
            out, out_map = occ.fragment([(3, tissue)], [(3, layer)])
            occ.synchronize()
            tissue_tags = [tag for dim, tag in out_map[0] if dim == 3]
            layer_tags = [tag for dim, tag in out_map[1] if dim == 3]
        else:
            tissue_tags, layer_tags = [occ.addBox(0, 0, -0.5 * lz, 0.5 * lx, 0.5 * ly, lz)], []
            occ.synchronize()
        gmsh.option.setNumber("Mesh.MeshSizeFromPoints", 0)
        gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
        gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
        gmsh.option.setNumber("Mesh.CharacteristicLengthMax", scale * h_max)
        gmsh.option.setNumber("Mesh.Optimize", 1)
        gmsh.model.mesh.setSizeCallback(lambda dim, tag, x, y, z, lc: size_at(x, y, z))
        gmsh.model.mesh.generate(3)
        tags, coords, _ = gmsh.model.mesh.getNodes()
        per = []
        for vol in tissue_tags + layer_tags:
            _, tn = gmsh.model.mesh.getElementsByType(4, vol)
            per.append((vol in layer_tags, np.asarray(tn, np.int64).reshape(-1, 4)))
    finally:
        gmsh.finalize()
        _restore_c_signal_handlers(saved)
    t_mesh = time.perf_counter() - t0

    tags = np.asarray(tags, np.int64)
    xyz = np.zeros((tags.max() + 1, 3))
    xyz[tags] = np.asarray(coords, float).reshape(-1, 3)
    tet_tags = np.vstack([tn for _, tn in per])
    in_layer = np.concatenate([np.full(len(tn), lay) for lay, tn in per])
    # Renumber: the boundary vertices first (P2Solid's convention, its
    # surface V = points[:n]), then the interior ones.
    bf = _boundary_faces(tet_tags)
    bnodes = np.unique(bf)
    inner = np.setdiff1d(np.unique(tet_tags), bnodes)
    lut = np.full(tags.max() + 1, -1, np.int64)
    lut[bnodes] = np.arange(len(bnodes))
    lut[inner] = len(bnodes) + np.arange(len(inner))
    points = np.vstack([xyz[bnodes], xyz[inner]])
    tets = lut[tet_tags]
    d = points[tets]
    vol = np.einsum("ij,ij->i", d[:, 1] - d[:, 0], np.cross(d[:, 2] - d[:, 0], d[:, 3] - d[:, 0]))
    if np.any(np.abs(vol) < 1e-18):
        raise RuntimeError("gmsh produced a degenerate tetrahedron")
    flip = vol < 0
    tets[flip] = tets[flip][:, [0, 2, 1, 3]]
    F = _boundary_faces(tets)
    V = points[: len(bnodes)]
    z_mid = V[F].mean(axis=1)[:, 2]
    top_faces = z_mid > top - 1e-9 * lz
    if not np.isclose(vol.__abs__().sum() / 6, 0.25 * lx * ly * lz, rtol=1e-9):
        raise RuntimeError("the tetrahedra do not fill the quarter block")
    return {"points": points, "tets": tets, "layer": in_layer, "V": V, "F": F,
            "top_faces": top_faces, "t_mesh_s": t_mesh, "thickness": t if interface else None,
            "h_layer": h_layer * scale, "scale": scale,
            "block": block}


def _quarter_fixed(V: np.ndarray, block: Block) -> np.ndarray:
    """Per-axis holds over the boundary vertices: the bottom face fully,
    the symmetry planes x = 0 and y = 0 in their normal."""
    eps = 1e-9 * max(block.size)
    fx = np.zeros((len(V), 3), bool)
    fx[V[:, 2] < -block.top + eps] = True
    fx[np.abs(V[:, 0]) < eps, 0] = True
    fx[np.abs(V[:, 1]) < eps, 1] = True
    return fx


class LayerFEM(P2Solid):
    """P2 elasticity on the layered quarter block: tissue ``E``, ``nu``,
    layer ``E_layer``, ``nu_layer``; :meth:`press_top` is the rigid sphere
    on the top face's centre (force of the whole block, N)."""

    def __init__(self, mesh: Dict[str, np.ndarray], E: float, nu: float, E_layer: float,
                 nu_layer: Optional[float] = None):
        nu_layer = nu if nu_layer is None else nu_layer
        for what, v in (("E", E), ("E_layer", E_layer)):
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{what} = {v!r} Pa must be positive")
        self.mesh_layer = mesh
        lay = mesh["layer"]
        Es = np.where(lay, float(E_layer), float(E))
        nus = np.where(lay, float(nu_layer), float(nu))
        V, F = mesh["V"], mesh["F"]
        super().__init__(V, F, Es, nus, _quarter_fixed(V, mesh["block"]), mesh=(mesh["points"], mesh["tets"]))
        self._contact_faces = mesh["top_faces"]

    def _mortar_columns(self, cand, d):
        # The contact pressure acts on the top face only (see the module's
        # docstring): the parent integrates over the faces in self.F.
        all_faces = self.F
        self.F = all_faces[self._contact_faces]
        try:
            return super()._mortar_columns(cand, d)
        finally:
            self.F = all_faces

    def press_top(self, radius: float, depths) -> List[dict]:
        """The rigid sphere of ``radius`` (m) pushed down on (0, 0, top) to
        each depth (m): the parent's rows with ``force_N`` of the whole
        block (four quarters)."""
        top = self.mesh_layer["block"].top
        node = int(np.argmin(np.linalg.norm(self.V - np.array([0.0, 0.0, top]), axis=1)))
        if np.linalg.norm(self.V[node] - np.array([0.0, 0.0, top])) > 1e-12:
            raise RuntimeError("the quarter mesh has no vertex at the top face's centre")
        # The parent takes as candidates every free boundary vertex the
        # sphere's linearised gap reaches; here that includes vertices of the
        # layer's interface on the symmetry planes, a layer's thickness under
        # the top face, which border no top face (a zero mortar column, a
        # singular contact matrix). They are moved out of the sphere's reach
        # for the press; the top face's vertices (all the mortar uses) stay.
        on_top = np.zeros(len(self.V), bool)
        on_top[self.F[self._contact_faces].ravel()] = True
        V = self.V
        self.V = V.copy()
        self.V[~on_top, 0] += 10.0 * max(self.mesh_layer["block"].size)
        try:
            rows = self.press(node, (0.0, 0.0, -1.0), radius, depths)
        finally:
            self.V = V
        for r in rows:
            r["force_N"] *= 4.0
            r["force_quarter_N"] = r["force_N"] / 4.0
        return rows
