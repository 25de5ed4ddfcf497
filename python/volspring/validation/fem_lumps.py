"""The P2 FEM reference with stiff lumps (issue 10, validation only).

A lump is an ellipsoid (semi-axes along x, y, z) of its own Young's
modulus and Poisson ratio inside the tissue. :func:`tet_mesh_with_lumps`
fills a closed surface with tetrahedra *conforming* to every lump's
boundary: the lump's surface (a geodesic sphere scaled to the ellipsoid)
is a discrete surface of its own, the tissue is the volume between the
outer surface and the lumps' (a surface loop with holes), and every lump
is a volume of its own, so each tetrahedron lies wholly in one material
and the jump in stiffness sits on element faces (no material averaging
inside an element). The outer surface is kept unchanged (its vertices are
the first points), as in :mod:`volspring.geometry.tetra`, so the FEM and
the engine see the same surface. A size function refines the interior
near the tool (the press points) and around the lumps.

:class:`LumpFEM` is the P2 solid of :mod:`volspring.validation.fidelity`
on that mesh with the material of each element (its frictionless rigid
sphere press, active set and mortar coupling, is used unchanged).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import List, Optional, Sequence, Tuple

import numpy as np

from ..geometry.tetra import _c_signal_handlers, _restore_c_signal_handlers, check_closed_surface
from .fem import icosphere
from .fidelity import P2Solid

__all__ = ["Lump", "FineZone", "tet_mesh_with_lumps", "LumpFEM", "lump_edge_for"]


@dataclass(frozen=True)
class Lump:
    """An ellipsoidal inclusion: ``center`` (m), semi-axes ``radii`` (m,
    along x, y, z), ``E`` (Pa), ``nu`` (None = the background's)."""
    center: Tuple[float, float, float]
    radii: Tuple[float, float, float]
    E: float
    nu: Optional[float] = None

    @staticmethod
    def sphere(center, radius, E, nu=None) -> "Lump":
        r = float(radius)
        return Lump(tuple(map(float, center)), (r, r, r), float(E), nu)

    def contains(self, x) -> np.ndarray:
        q = (np.asarray(x, float) - np.asarray(self.center)) / np.asarray(self.radii)
        return np.einsum("ij,ij->i", q, q) <= 1.0


@dataclass(frozen=True)
class FineZone:
    """Interior elements of size ``h`` (m) within ``radius`` (m) of
    ``center``; beyond it the size grows by ``grading`` m per m."""
    center: Tuple[float, float, float]
    radius: float
    h: float


def lump_edge_for(lump: Lump) -> float:
    """The target edge of a lump's surface triangles (m): a third of its
    smallest semi-axis, within 1.5-4 mm (a 5-15 mm lump gets the geodesic
    sphere of level 2, 162 vertices)."""
    return float(np.clip(min(lump.radii) / 3.0, 0.0015, 0.004))


def _lump_surface(lump: Lump, edge: float):
    r = max(lump.radii)
    level = max(1, int(np.ceil(np.log2(1.0515 * r / edge) - 1e-9)))
    V, F = icosphere(1.0, level)
    return V * np.asarray(lump.radii) + np.asarray(lump.center), F


def _winding(points, V, F) -> np.ndarray:
    """Generalised winding number of a closed surface at points (1 inside,
    0 outside): the solid angle of every triangle (Van Oosterom-Strackee)."""
    out = np.zeros(len(points))
    for s in range(0, len(points), 256):
        a = V[F[:, 0]][None] - points[s:s + 256, None]
        b = V[F[:, 1]][None] - points[s:s + 256, None]
        c = V[F[:, 2]][None] - points[s:s + 256, None]
        la, lb, lc = (np.linalg.norm(x, axis=2) for x in (a, b, c))
        det = np.einsum("pfi,pfi->pf", a, np.cross(b, c))
        den = la * lb * lc + np.einsum("pfi,pfi->pf", a, b) * lc + \
            np.einsum("pfi,pfi->pf", b, c) * la + np.einsum("pfi,pfi->pf", c, a) * lb
        out[s:s + 256] = 2 * np.arctan2(det, den).sum(axis=1) / (4 * np.pi)
    return out


def _check_lumps(V, F, lumps, surfaces, lump_scale=1.0):
    for k, (lump, (LV, _)) in enumerate(zip(lumps, surfaces)):
        w = _winding(LV, V, F)
        if np.any(w < 0.5):
            raise ValueError(f"lump {k} (centre {lump.center}, radii {lump.radii} m) reaches outside the body: "
                             "move it inward or make it smaller (the FEM meshes it as a closed volume inside)")
        gap = np.min(np.linalg.norm(LV[:, None] - V[None], axis=2)) if len(V) * len(LV) < 2e7 else None
        if gap is not None and gap < 0.5 * lump_edge_for(lump) * min(1.0, lump_scale):
            raise ValueError(f"lump {k} comes within {gap * 1000:.2f} mm of the surface: too close to mesh "
                             "conforming; keep at least half its surface edge")
    for i in range(len(lumps)):
        for j in range(i + 1, len(lumps)):
            if np.any(lumps[j].contains(surfaces[i][0])) or np.any(lumps[i].contains(surfaces[j][0])):
                raise ValueError(f"lumps {i} and {j} overlap: the FEM needs disjoint lumps")


def tet_mesh_with_lumps(vertices, faces, lumps: Sequence[Lump], h_max: float,
                        zones: Sequence[FineZone] = (), grading: float = 0.5,
                        lump_scale: float = 1.0, optimize: bool = True):
    """See :func:`_tet_mesh_with_lumps`. gmsh now and then leaves a flat
    tetrahedron on a flat patch of the kept surface (its four nodes on the
    surface, zero volume: a singular element); the mesh is then made again
    with the interior sizes 3% smaller, which moves the interior nodes."""
    for attempt in range(4):
        P, T, region = _tet_mesh_with_lumps(vertices, faces, lumps, h_max * 0.97 ** attempt, zones,
                                            grading * 0.97 ** attempt, lump_scale, optimize)
        d = P[T]
        vol = np.einsum("ij,ij->i", d[:, 1] - d[:, 0], np.cross(d[:, 2] - d[:, 0], d[:, 3] - d[:, 0])) / 6
        edge = np.linalg.norm(d[:, 1] - d[:, 0], axis=1)
        if np.all(vol > 1e-6 * edge ** 3):
            return P, T, region
    raise RuntimeError("gmsh keeps leaving flat tetrahedra on the surface; change the mesh sizes")


def _tet_mesh_with_lumps(vertices, faces, lumps: Sequence[Lump], h_max: float,
                         zones: Sequence[FineZone] = (), grading: float = 0.5,
                         lump_scale: float = 1.0, optimize: bool = True):
    """Tetrahedra filling the closed surface, conforming to every lump.

    Returns ``points`` (N,3) (the first len(vertices) are the surface's,
    unchanged), ``tets`` (T,4) positively oriented, and ``region`` (T,)
    int: 0 for the tissue, k+1 for the elements of lump k. The element
    size is min(h_max, h_zone + grading * distance beyond the zone) over
    the zones and the lumps (each lump a zone of its surface edge around
    its surface; ``lump_scale`` scales the lumps' edges, for convergence
    studies).
    """
    import gmsh

    V = np.ascontiguousarray(vertices, float)
    F = np.ascontiguousarray(faces, np.int64)
    info = check_closed_surface(V, F)
    if not info["closed"] or info["volume"] <= 0:
        raise ValueError("the surface must be closed and outward-oriented")
    lumps = list(lumps)
    surfaces = [_lump_surface(L, lump_scale * lump_edge_for(L)) for L in lumps]
    _check_lumps(V, F, lumps, surfaces, lump_scale)
    n = len(V)
    zc = np.array([z.center for z in zones], float).reshape(-1, 3)
    zr = np.array([z.radius for z in zones], float)
    zh = np.array([z.h for z in zones], float)

    def size_at(x):
        h = h_max
        if len(zc):
            d = np.maximum(np.linalg.norm(zc - x, axis=1) - zr, 0.0)
            h = min(h, float(np.min(zh + grading * d)))
        for L in lumps:
            # distance to the ellipsoid's surface, roughly (exact for a sphere)
            q = (x - np.asarray(L.center)) / np.asarray(L.radii)
            d = abs(np.linalg.norm(q) - 1.0) * min(L.radii)
            h = min(h, lump_scale * lump_edge_for(L) + grading * d)
        return h

    saved = _c_signal_handlers()
    t0 = time.perf_counter()
    gmsh.initialize(["-nopopup"], readConfigFiles=False, interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.option.setNumber("General.NumThreads", 1)
        gmsh.model.add("volspring_lumps")
        gmsh.model.addDiscreteEntity(2, 1)
        gmsh.model.mesh.addNodes(2, 1, np.arange(1, n + 1), V.ravel())
        gmsh.model.mesh.addElementsByType(1, 2, [], (F + 1).ravel())
        next_node = n + 1
        for k, (LV, LF) in enumerate(surfaces):
            tag = 2 + k
            gmsh.model.addDiscreteEntity(2, tag)
            gmsh.model.mesh.addNodes(2, tag, np.arange(next_node, next_node + len(LV)), LV.ravel())
            gmsh.model.mesh.addElementsByType(tag, 2, [], (LF + next_node).ravel())
            next_node += len(LV)
        outer = gmsh.model.geo.addSurfaceLoop([1])
        loops = [gmsh.model.geo.addSurfaceLoop([2 + k]) for k in range(len(lumps))]
        tissue = gmsh.model.geo.addVolume([outer] + loops)
        lump_vols = [gmsh.model.geo.addVolume([lp]) for lp in loops]
        gmsh.model.geo.synchronize()
        gmsh.option.setNumber("Mesh.CharacteristicLengthMax", float(h_max))
        gmsh.option.setNumber("Mesh.Optimize", 1 if optimize else 0)
        gmsh.model.mesh.setSizeCallback(lambda dim, tag, x, y, z, lc: min(lc, size_at(np.array([x, y, z]))))
        gmsh.model.mesh.generate(3)
        tags, coords, _ = gmsh.model.mesh.getNodes()
        per_vol = []
        for vol in [tissue] + lump_vols:
            _, tn = gmsh.model.mesh.getElementsByType(4, vol)
            per_vol.append(np.asarray(tn, np.int64).reshape(-1, 4))
    finally:
        gmsh.finalize()
        _restore_c_signal_handlers(saved)

    tags = np.asarray(tags, np.int64)
    coords = np.asarray(coords, float).reshape(-1, 3)
    lut_xyz = np.zeros((tags.max() + 1, 3))
    lut_xyz[tags] = coords
    tet_tags = np.vstack(per_vol)
    region = np.concatenate([np.full(len(t), k, np.int64) for k, t in enumerate(per_vol)])
    used = np.unique(tet_tags)
    if not np.all(np.isin(np.arange(1, n + 1), used)):
        raise RuntimeError("some surface vertices are not in the tet mesh")
    interior = used[used > n]
    lut = np.full(tags.max() + 1, -1, np.int64)
    lut[np.arange(1, n + 1)] = np.arange(n)
    lut[interior] = n + np.arange(len(interior))
    points = np.vstack([V, lut_xyz[interior]])
    if np.abs(lut_xyz[1:n + 1] - V).max() > 1e-12 * (1 + np.abs(V).max()):
        raise RuntimeError("gmsh moved surface nodes")
    tets = lut[tet_tags]
    d = points[tets]
    vol = np.einsum("ij,ij->i", d[:, 1] - d[:, 0], np.cross(d[:, 2] - d[:, 0], d[:, 3] - d[:, 0]))
    tets[vol < 0] = tets[vol < 0][:, [0, 2, 1, 3]]
    if len(lumps) and np.any(np.bincount(region, minlength=len(lumps) + 1)[1:] == 0):
        raise RuntimeError("a lump got no element")
    return points, tets, region


class LumpFEM(P2Solid):
    """P2 linear elasticity on the conforming lump mesh, the material of
    each element from its region (tissue ``E``, ``nu``; lump k its own).
    ``P2Solid.press`` gives the frictionless rigid-sphere force.

    ``lumps_E`` may replace the lumps' moduli on the same mesh (e.g. the
    background's, for the homogeneous reference on identical elements)."""

    def __init__(self, V, F, E, nu, fixed, lumps: Sequence[Lump], h_max: float,
                 zones: Sequence[FineZone] = (), lumps_E: Optional[Sequence[float]] = None,
                 mesh=None, lump_scale: float = 1.0):
        t0 = time.perf_counter()
        lumps = list(lumps)
        if mesh is None:
            mesh = tet_mesh_with_lumps(V, F, lumps, h_max, zones, lump_scale=lump_scale)
        P, T, region = mesh
        self.mesh_lumps = mesh
        self.t_mesh = time.perf_counter() - t0
        Es = [float(E)] + [float(L.E) for L in lumps] if lumps_E is None else \
            [float(E)] + [float(e) for e in lumps_E]
        nus = [float(nu)] + [float(nu if L.nu is None else L.nu) for L in lumps]
        if any(not e > 0 for e in Es) or any(not -1 < v < 0.5 for v in nus):
            raise ValueError(f"need E > 0 and -1 < nu < 0.5 for the tissue and every lump, got E {Es}, nu {nus}")
        self.region = region
        super().__init__(V, F, np.asarray(Es)[region], np.asarray(nus)[region], fixed, mesh=(P, T))
        self.t_setup += self.t_mesh

    def press_map(self, nodes: Sequence[int], directions, radius: float, depth: float) -> List[dict]:
        """The rigid-sphere force (as :meth:`P2Solid.press`, one depth) at
        every surface vertex of ``nodes``, each pushed along its row of
        ``directions`` ((3,) or (k,3), into the body).

        The mortar column of a vertex is linear in the press direction, so
        the body's response to a unit contact pressure at each candidate
        vertex is solved once per axis for the union of all presses'
        candidates, not once per press (a 7x7 map costs a few hundred
        columns instead of 49 x 80)."""
        nodes = np.asarray(nodes, np.int64)
        D = np.broadcast_to(np.asarray(directions, float), (len(nodes), 3)).copy()
        D /= np.linalg.norm(D, axis=1, keepdims=True)
        X = self.V
        free = np.zeros(len(X), bool)
        free[self.free[self.free < 3 * len(X)] // 3] = True

        def need(node, d):
            c = X[node] - d * radius + d * depth
            r = X - c
            xi = r @ d
            lat = np.linalg.norm(r - xi[:, None] * d, axis=1)
            s = np.sqrt(np.clip(radius ** 2 - lat ** 2, 0, None))
            return np.where(lat < radius, s - xi, -np.inf)

        needs = [need(nd, d) for nd, d in zip(nodes, D)]
        cands = [np.flatnonzero(free & (nv > -0.75 * depth)) for nv in needs]
        union = np.unique(np.concatenate(cands))
        axes = [c for c in range(3) if np.abs(D[:, c]).max() > 1e-12]
        Z = {}
        for c in axes:
            e = np.zeros(3)
            e[c] = 1.0
            W, vert_area = self._mortar_columns(union, e)
            Z[c] = self.solve(W.toarray())
        col = -np.ones(len(X), np.int64)
        col[union] = np.arange(len(union))
        out = []
        for nd, d, nv, cand in zip(nodes, D, needs, cands):
            k = col[cand]
            Zd = sum(d[c] * Z[c][:, k] for c in axes)
            sd = 3 * cand[:, None] + np.arange(3)[None, :]
            C = np.einsum("kc,kcj->kj", np.broadcast_to(d, (len(cand), 3)), Zd[sd])
            delta = nv[cand]
            act = delta > 0
            lam = np.zeros(len(cand))
            for it in range(100):
                lam[:] = 0
                if act.any():
                    A = np.flatnonzero(act)
                    lam[A] = np.linalg.solve(C[np.ix_(A, A)], delta[A])
                gap = C @ lam - delta
                new = (act & (lam > 0)) | (~act & (gap < -1e-9 * depth))
                if np.array_equal(new, act):
                    break
                act = new
            us = self.surface(Zd @ lam)
            pen = float(np.max(np.where(np.isfinite(nv), nv - us @ d, -np.inf)))
            out.append({"force_N": float(lam @ vert_area[k]), "n_contact": int((lam > 0).sum()),
                        "n_candidates": int(len(cand)), "iterations": it + 1, "max_penetration_m": pen,
                        "candidates_saturated": bool(act[nv[cand] < -0.5 * depth].any())})
        return out
