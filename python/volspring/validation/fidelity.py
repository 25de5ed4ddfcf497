"""The fidelity report of issue 8: the default model (scheme "solid")
against P2 finite elements computed in the run and against the formulas.

    volspring validate [--quick]   # writes fidelity.md / fidelity.json

:func:`run` returns a JSON-ready dict of rows; :func:`report` renders the
markdown. Every row is 'model / reference' with a pass/fail against the
goal of the issue:

1. patch indentation (uniform pressure on a patch of radius 5, 10, 20 mm):
   centre displacement vs P2 FEM with the same traction on the same
   surface, +-15%; the block also vs Boussinesq; the nu trend (0.45 ->
   0.3) of the same sign as the FEM's; the paper's Scheme B for contrast;
2. rigid-sphere indentation (R = 10 mm, depth 2 and 4 mm): force vs a P2
   FEM of the same frictionless contact (active set, mortar coupling,
   written here independently of the engine), +-15%; the block also vs
   Hertz and Sneddon's exact sphere, log-slope of F(d) in [1.3, 1.7];
3. cube compression (clamped 1.08 E, rollers 1.00 E), +-2%;
4. self-weight sag of a cube on rollers, +-15%;
5. a beam held at one end under a tip load, +-20%;
6. field RMS (surface, node by node) under 10% of the FEM peak.

The FEM here is a self-contained numpy P2 (10-node) tetrahedron on the
same gmsh tetrahedra as :mod:`volspring.validation.fem` uses (the same
surface, kept), with one sparse LU per (shape, nu) reused for every load
case. Its own convergence is measured: the block's press and patch
cases are repeated on a surface refined once more (full run).
"""
from __future__ import annotations

import json
import time
from typing import Dict, List, Optional

import numpy as np

from ..geometry import shapes
from ..geometry.mesh import Mesh
from ..geometry.press import local_edge, press_mesh
from ..geometry.tetra import tet_mesh_from_surface
from .report import jsonable as _jsonable

E0 = 3000.0
MASS0 = 0.1
TIP_R = 0.010
DEPTHS = (0.002, 0.004)
PATCHES = (0.005, 0.010, 0.020)
TOL_PATCH = 0.15
TOL_PRESS = 0.15
TOL_CUBE = 0.02
TOL_SAG = 0.15
TOL_BEAM = 0.20
TOL_RMS = 0.10
SLOPE = (1.3, 1.7)

# ---------------------------------------------------------------------------
# P2 tetrahedral FEM (independent of the engine)
# ---------------------------------------------------------------------------
_LOC_EDGES = np.array([(0, 1), (1, 2), (0, 2), (0, 3), (1, 3), (2, 3)])
_QA, _QB = 0.5854101966249685, 0.1381966011250105
_QP = np.full((4, 4), _QB) + np.eye(4) * (_QA - _QB)  # barycentric, rows = points


class P2Solid:
    """Small-strain isotropic linear elasticity with 10-node tetrahedra on
    the gmsh filling of a closed surface (kept: the first n points are the
    surface vertices). ``fixed`` is a bool mask (n,) or (n,3) over the
    surface vertices. Loads are assembled consistently (exact for constant
    tractions on flat facets and constant body forces).

    ``E`` and ``nu`` may be one value or one per tetrahedron, and ``mesh``
    a ready (points, tets) filling whose first n points are V (both for
    heterogeneous tissue: validation/fem_lumps.py meshes a lump conforming
    and gives its elements their own material)."""

    def __init__(self, V, F, E, nu, fixed, tet_size=None, mesh=None):
        import scipy.sparse as sp
        import scipy.sparse.linalg as sla

        t0 = time.perf_counter()
        self.V = np.asarray(V, float)
        self.F = np.asarray(F, np.int64)
        n = len(self.V)
        if mesh is None:
            P, T = tet_mesh_from_surface(self.V, self.F, target_size=tet_size)
        else:
            P, T = np.asarray(mesh[0], float), np.asarray(mesh[1], np.int64)
            if len(P) < n or not np.array_equal(P[:n], self.V):
                raise ValueError("mesh: the first len(V) points must be the surface vertices V")
        self.P, self.T = P, T
        N = len(P)
        e = np.sort(T[:, _LOC_EDGES].reshape(-1, 2), axis=1)
        edges, inv = np.unique(e, axis=0, return_inverse=True)
        self.edges = edges
        self._ekey = edges[:, 0] * N + edges[:, 1]
        conn = np.hstack([T, N + inv.reshape(-1, 6)])
        self.n_nodes = N + len(edges)
        self.ndof = 3 * self.n_nodes
        X = P[T]
        J = np.transpose(X[:, 1:] - X[:, [0]], (0, 2, 1))
        vol = np.linalg.det(J) / 6.0
        Jinv = np.linalg.inv(J)
        gl = np.empty((len(T), 4, 3))
        gl[:, 1:] = Jinv
        gl[:, 0] = -Jinv.sum(axis=1)
        self.vol = vol
        E = np.broadcast_to(np.asarray(E, float), (len(T),))
        nu = np.broadcast_to(np.asarray(nu, float), (len(T),))
        lam = (E * nu / ((1 + nu) * (1 - 2 * nu)))[:, None, None, None, None]
        mu = (E / (2 * (1 + nu)))[:, None, None, None, None]
        Ke = np.zeros((len(T), 10, 3, 10, 3))
        for q in range(4):
            L = _QP[q]
            G = np.empty((len(T), 10, 3))
            G[:, :4] = (4 * L[None, :, None] - 1) * gl
            i, j = _LOC_EDGES[:, 0], _LOC_EDGES[:, 1]
            G[:, 4:] = 4 * (L[i][None, :, None] * gl[:, j] + L[j][None, :, None] * gl[:, i])
            w = (vol / 4.0)[:, None, None, None, None]
            A = np.einsum("eai,ebj->eaibj", G, G)
            Ke += w * (lam * A + mu * np.transpose(A, (0, 1, 4, 3, 2)))
            Ke += w * mu * np.einsum("eab,ij->eaibj", np.einsum("eak,ebk->eab", G, G), np.eye(3))
        dof = (3 * conn[:, :, None] + np.arange(3)[None, None, :]).reshape(len(T), 30)
        rows = np.repeat(dof, 30, axis=1).ravel()
        cols = np.tile(dof, (1, 30)).ravel()
        K = sp.csr_matrix((Ke.reshape(-1), (rows, cols)), shape=(self.ndof, self.ndof))
        del Ke, rows, cols
        fx = np.asarray(fixed, bool)
        if fx.ndim == 1:
            fx = np.repeat(fx[:, None], 3, axis=1)
        fv = np.zeros((N, 3), bool)
        fv[:n] = fx
        fe = fv[edges[:, 0]] & fv[edges[:, 1]]
        fixed_dofs = np.vstack([fv, fe]).reshape(-1)
        self.free = np.flatnonzero(~fixed_dofs)
        Kff = K[self.free][:, self.free].tocsc()
        self.lu = sla.splu(Kff, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                               options={"SymmetricMode": True})
        self.n_free = len(self.free)
        self.t_setup = time.perf_counter() - t0

    # -- loads ---------------------------------------------------------------
    def _edge_id(self, a, b):
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        k = lo * len(self.P) + hi
        idx = np.searchsorted(self._ekey, k)
        return len(self.P) + idx

    def facet_load(self, face_mask, traction) -> np.ndarray:
        """Consistent load of a constant traction per selected face;
        ``traction`` (3,) or (n_sel,3) N/m^2. P2 on a flat triangle:
        nothing at the vertices, area/3 at each edge midpoint."""
        F = self.F[face_mask]
        t = np.broadcast_to(np.asarray(traction, float), (len(F), 3))
        V = self.V
        area = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
        f = np.zeros((self.n_nodes, 3))
        for a, b in ((0, 1), (1, 2), (2, 0)):
            np.add.at(f, self._edge_id(F[:, a], F[:, b]), (area / 3.0)[:, None] * t)
        return f.reshape(-1)

    def body_load(self, b) -> np.ndarray:
        b = np.asarray(b, float)
        f = np.zeros((self.n_nodes, 3))
        T = self.T
        for k in range(4):
            np.add.at(f, T[:, k], (-self.vol / 20.0)[:, None] * b)
        for i, j in _LOC_EDGES:
            np.add.at(f, self._edge_id(T[:, i], T[:, j]), (self.vol / 5.0)[:, None] * b)
        return f.reshape(-1)

    def solve(self, f) -> np.ndarray:
        """Full dof vector for load vector(s) f (ndof,) or (ndof, k)."""
        f = np.asarray(f, float)
        x = np.zeros(f.shape)
        x[self.free] = self.lu.solve(np.ascontiguousarray(f[self.free]))
        return x

    def surface(self, x) -> np.ndarray:
        return x[: 3 * len(self.V)].reshape(-1, 3)

    # -- rigid frictionless sphere ----------------------------------------------
    def _mortar_columns(self, cand, d):
        """Columns W[:, k] = d * integral of phi_k^P1 psi^P2 over the faces
        around surface vertex cand[k] (the consistent load of a unit nodal
        contact pressure), and the vertex areas integral(phi_k)."""
        import scipy.sparse as sp
        V, F = self.V, self.F
        area = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
        col_of = -np.ones(len(V), np.int64)
        col_of[cand] = np.arange(len(cand))
        rows, cols, vals = [], [], []
        vert_area = np.zeros(len(cand))
        for k in range(3):
            j = F[:, k]
            on = col_of[j] >= 0
            Fo, A, c = F[on], area[on], col_of[j[on]]
            jj, o1, o2 = Fo[:, k], Fo[:, (k + 1) % 3], Fo[:, (k + 2) % 3]
            nodes_w = [(jj, A / 30), (o1, -A / 60), (o2, -A / 60),
                       (self._edge_id(jj, o1), 2 * A / 15), (self._edge_id(jj, o2), 2 * A / 15),
                       (self._edge_id(o1, o2), A / 15)]
            for nd, w in nodes_w:
                for comp in range(3):
                    rows.append(3 * nd + comp)
                    cols.append(c)
                    vals.append(w * d[comp])
            np.add.at(vert_area, c, A / 3)
        W = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                          shape=(self.ndof, len(cand)))
        return W, vert_area

    def press(self, node, direction, radius, depths, f_ext=None) -> List[dict]:
        """Force of a rigid sphere of ``radius`` first touching surface
        vertex ``node`` and pushed ``depth`` along ``direction`` (into the
        body), for each depth. Linearised frictionless contact: the gap is
        measured along ``direction`` at the surface vertices (the exact
        sphere, not a paraboloid), the contact pressure is P1 over the
        surface and enters the P2 equations through the mortar matrix W;
        the active set is iterated to exact complementarity."""
        d = np.asarray(direction, float)
        d = d / np.linalg.norm(d)
        X = self.V
        dmax = max(depths)
        free = np.zeros(len(X), bool)
        free[self.free[self.free < 3 * len(X)] // 3] = True

        def need(depth):
            c = X[node] - d * radius + d * depth
            r = X - c
            xi = r @ d
            lat = np.linalg.norm(r - xi[:, None] * d, axis=1)
            s = np.sqrt(np.clip(radius ** 2 - lat ** 2, 0, None))
            out = np.where(lat < radius, s - xi, -np.inf)
            return out

        cand = np.flatnonzero(free & (need(dmax) > -0.75 * dmax))
        W, vert_area = self._mortar_columns(cand, d)
        Z = self.solve(W.toarray())
        x0 = np.zeros(self.ndof) if f_ext is None else self.solve(f_ext)
        sd = (3 * cand[:, None] + np.arange(3)[None, :])
        C = np.einsum("kc,kcj->kj", np.broadcast_to(d, (len(cand), 3)), Z[sd])
        u0 = x0[sd] @ d
        out = []
        for depth in depths:
            delta = need(depth)[cand]
            act = delta > u0
            lam = np.zeros(len(cand))
            for it in range(100):
                lam[:] = 0
                if act.any():
                    A = np.flatnonzero(act)
                    lam[A] = np.linalg.solve(C[np.ix_(A, A)], delta[A] - u0[A])
                gap = u0 + C @ lam - delta
                new = (act & (lam > 0)) | (~act & (gap < -1e-9 * dmax))
                if np.array_equal(new, act):
                    break
                act = new
            x = x0 + Z @ lam
            us = self.surface(x)
            allneed = need(depth)
            pen = float(np.max(np.where(np.isfinite(allneed), allneed - us @ d, -np.inf)))
            lat = np.linalg.norm((X[cand] - X[node]) - ((X[cand] - X[node]) @ d)[:, None] * d, axis=1)
            out.append({"force_N": float(lam @ vert_area), "displacement": us,
                        "contact_radius_m": float(lat[lam > 0].max()) if (lam > 0).any() else 0.0,
                        "n_contact": int((lam > 0).sum()), "n_candidates": int(len(cand)),
                        "iterations": it + 1, "max_penetration_m": pen,
                        "candidates_saturated": bool(act[need(dmax)[cand] < -0.5 * dmax].any())})
        return out


# ---------------------------------------------------------------------------
# formulas
# ---------------------------------------------------------------------------
def boussinesq(p, a, E, nu):
    """Centre displacement of a half-space under a uniform circular pressure."""
    return 2 * (1 - nu ** 2) * p * a / E


def hertz(d, R, E, nu):
    return 4.0 / 3.0 * E / (1 - nu ** 2) * np.sqrt(R) * d ** 1.5


def sneddon_sphere(d, R, E, nu):
    """Sneddon (1965): a rigid *sphere* (not a paraboloid) on a half-space:
    d = a/2 ln((R+a)/(R-a)), F = E*/2 [(a^2+R^2) ln((R+a)/(R-a)) - 2aR]."""
    from scipy.optimize import brentq
    Es = E / (1 - nu ** 2)
    a = brentq(lambda a: 0.5 * a * np.log((R + a) / (R - a)) - d, 1e-9 * R, R * (1 - 1e-12))
    return Es / 2 * ((a * a + R * R) * np.log((R + a) / (R - a)) - 2 * a * R)


# ---------------------------------------------------------------------------
# shapes
# ---------------------------------------------------------------------------
def peanut(subdivisions=3, radius=0.05) -> tuple:
    """A peanut lying along x: an icosphere deformed radially,
    r = R (0.6 + 0.8 x_hat^2). Its waist (radius 0.6 R) is concave along x
    (the lobes rise 0.11 R above it). Returns (mesh, projection)."""
    base = shapes.icosphere(subdivisions, 1.0)

    def project(p):
        p = np.asarray(p, float)
        u = p / np.linalg.norm(p, axis=1, keepdims=True)
        return radius * (0.6 + 0.8 * u[:, :1] ** 2) * u

    return Mesh(project(base.vertices), base.faces), project


def _sphere_project(R):
    return lambda p: R * p / np.linalg.norm(p, axis=1, keepdims=True)


def shape_cases(quick: bool) -> List[dict]:
    """name, base mesh, fixed predicate, press point, projection; the fine
    zone's edge and radius for the local refinement (the same surface for
    the model and the FEM)."""
    cases = []
    cases.append(dict(name="block", mesh=shapes.box(8, 8, 4, size=(0.2, 0.2, 0.1)),
                      fixed=lambda V: V[:, 2] < -0.05 + 1e-9, at=(0, 0, 0.05), project=None))
    cases.append(dict(name="cube", mesh=shapes.cube(4, 0.1),
                      fixed=lambda V: V[:, 2] < -0.05 + 1e-9, at=(0, 0, 0.05), project=None))
    cases.append(dict(name="slab", mesh=shapes.box(8, 8, 1, size=(0.2, 0.2, 0.02)),
                      fixed=lambda V: V[:, 2] < -0.01 + 1e-9, at=(0, 0, 0.01), project=None))
    pn, proj = peanut(2)
    cases.append(dict(name="peanut", mesh=pn, fixed=lambda V: V[:, 2] < -0.027,
                      at=(0, 0, 0.03), project=proj))
    cases.append(dict(name="sphere", mesh=shapes.icosphere(2, 0.05),
                      fixed=lambda V: V[:, 2] < -0.045, at=(0, 0, 0.05), project=_sphere_project(0.05)))
    cases.append(dict(name="breast", mesh=shapes.breast(resolution=8),
                      fixed=lambda V: np.abs(V[:, 2]) < 1e-9, at=(0, 0, 0.065), project=None))
    return cases


def _mean_edge(mesh):
    V, F = mesh.vertices, mesh.faces
    return float(np.linalg.norm(V[F] - V[np.roll(F, 1, axis=1)], axis=2).mean())


def interior_size(case):
    """The interior tet size cap: the shape's own (unrefined) edge, so the
    filling grades from the fine zone to the coarse mesh (gmsh's default,
    the refined surface's mean edge, fills the whole body finely)."""
    return _mean_edge(case["mesh"])


def local_surface(case, edge, radius):
    m = press_mesh(case["mesh"], case["at"], TIP_R, max(DEPTHS), edge=edge, radius=radius,
                   project=case["project"])
    return m


def _normals(V, F):
    n = np.zeros_like(V)
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    for k in range(3):
        np.add.at(n, F[:, k], fn)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def patch_load(V, F, centre, a, p):
    """Facets whose centroid is within a of centre; their inward pressure
    p: per-face traction (k,3) and the model's consistent nodal forces
    (p area/3 per facet vertex)."""
    c = V[F].mean(axis=1)
    sel = np.linalg.norm(c - centre, axis=1) <= a
    fn = np.cross(V[F[sel, 1]] - V[F[sel, 0]], V[F[sel, 2]] - V[F[sel, 0]])
    area = 0.5 * np.linalg.norm(fn, axis=1)
    t = -p * fn / (2 * area)[:, None]
    nodal = np.zeros_like(V)
    for k in range(3):
        np.add.at(nodal, F[sel, k], (area / 3)[:, None] * t)
    return sel, t, nodal, float(area.sum())


def field_rms(u, ref):
    peak = float(np.linalg.norm(ref, axis=1).max())
    return float(np.sqrt(np.mean(np.sum((u - ref) ** 2, axis=1))) / peak), peak


def _model(mesh, nu, fixed, scheme="solid", mass=MASS0, **kw):
    from ..core import Material, Model
    return Model(mesh, Material(E0, nu, mass), fixed=fixed, scheme=scheme, **kw)


# ---------------------------------------------------------------------------
# experiments
# ---------------------------------------------------------------------------
def indentation(case, nu, edge, radius, with_b=True, fem_check=False) -> dict:
    """Patch and rigid-sphere rows of one shape at one nu."""
    m = local_surface(case, edge, radius)
    V, F = m.vertices, m.faces
    fixed = case["fixed"](V)
    at = np.asarray(case["at"], float)
    node = int(np.argmin(np.linalg.norm(V - at, axis=1)))
    t0 = time.perf_counter()
    ts = interior_size(case)
    fem = P2Solid(V, F, E0, nu, fixed, tet_size=ts)
    t_fem = fem.t_setup
    model = _model(m, nu, fixed, tet_size=ts)
    modelB = _model(m, nu, fixed, scheme="B") if with_b else None
    t_model = time.perf_counter() - t0 - t_fem
    out = {"shape": case["name"], "nu": nu, "n_surface": int(len(V)), "n_fem_dofs": int(fem.ndof), "n_points": int(model.n_points), "tet_size_m": ts,
           "local_edge_m": local_edge(m, V[node], 0.005), "patch": [], "press": []}
    d_in = -_normals(V, F)[node]
    p = 0.02 * E0
    for a in PATCHES:
        sel, t, nodal, area = patch_load(V, F, V[node], a, p)
        t1 = time.perf_counter()
        uf = fem.surface(fem.solve(fem.facet_load(sel, t)))
        t_fem += time.perf_counter() - t1
        t1 = time.perf_counter()
        um = model.solve_static(nodal)
        t_model += time.perf_counter() - t1
        wf, wm = float(uf[node] @ d_in), float(um[node] @ d_in)
        rms, peak = field_rms(um, uf)
        row = {"a_m": a, "area_m2": area, "pressure_Pa": p, "w_fem_m": wf, "w_model_m": wm,
               "ratio": wm / wf, "rms_of_peak": rms, "fem_peak_m": peak}
        if with_b:
            ub = modelB.solve_static(nodal)
            row["w_B_m"] = float(ub[node] @ d_in)
            row["ratio_B"] = row["w_B_m"] / wf
        if case["name"] == "block":
            a_eff = np.sqrt(area / np.pi)
            row["w_boussinesq_m"] = boussinesq(p, a_eff, E0, nu)
            row["ratio_boussinesq"] = wm / row["w_boussinesq_m"]
            row["fem_over_boussinesq"] = wf / row["w_boussinesq_m"]
        out["patch"].append(row)
    t1 = time.perf_counter()
    presses = []
    errors = []
    for dep in DEPTHS:
        try:
            presses.append(model.press(at=V[node], depth=dep, tip_radius=TIP_R))
        except Exception as e:  # noqa: BLE001 - reported as a failed row
            presses.append(None)
            errors.append(f"{type(e).__name__}: {e}")
    t_model += time.perf_counter() - t1
    direction = next((r["direction"] for r in presses if r is not None), d_in)
    t1 = time.perf_counter()
    fr = fem.press(node, direction, TIP_R, DEPTHS)
    t_fem += time.perf_counter() - t1
    for dep, rm, rf in zip(DEPTHS, presses, fr):
        row = {"depth_m": dep, "F_fem_N": rf["force_N"], "a_fem_m": rf["contact_radius_m"],
               "fem_contact_nodes": rf["n_contact"], "fem_max_penetration_m": rf["max_penetration_m"],
               "fem_candidates_saturated": rf["candidates_saturated"]}
        if rm is None:
            row.update({"F_model_N": None, "ratio": None, "error": errors.pop(0) if errors else "failed"})
        else:
            rms, peak = field_rms(rm["displacement"], rf["displacement"])
            row.update({"F_model_N": rm["force_N"], "ratio": rm["force_N"] / rf["force_N"],
                        "a_model_m": rm["contact_radius_m"], "model_contact_nodes": int(len(rm["contact_nodes"])),
                        "rms_of_peak": rms})
        if case["name"] == "block":
            row["F_hertz_N"] = hertz(dep, TIP_R, E0, nu)
            row["F_sneddon_N"] = sneddon_sphere(dep, TIP_R, E0, nu)
            row["fem_over_hertz"] = rf["force_N"] / row["F_hertz_N"]
            if rm is not None:
                row["ratio_hertz"] = rm["force_N"] / row["F_hertz_N"]
                row["ratio_sneddon"] = rm["force_N"] / row["F_sneddon_N"]
        out["press"].append(row)
    fm = [r["F_model_N"] for r in out["press"]]
    ff = [r["F_fem_N"] for r in out["press"]]
    lg = np.log(DEPTHS[1] / DEPTHS[0])
    out["slope_fem"] = float(np.log(ff[1] / ff[0]) / lg)
    out["slope_model"] = float(np.log(fm[1] / fm[0]) / lg) if None not in fm else None
    out["t_fem_s"] = t_fem
    out["t_model_s"] = t_model
    return out


def press_convergence(edges, nu=0.45) -> dict:
    """The model's press force on the block against the local edge length
    under the tool (the surface refined by press_mesh)."""
    case = shape_cases(False)[0]
    rows = []
    for h in edges:
        m = local_surface(case, h, None)
        model = _model(m, nu, case["fixed"](m.vertices), tet_size=interior_size(case))
        row = {"edge_param_m": h, "edge_m": local_edge(m, case["at"], 0.005),
               "n_surface": int(m.n_vertices), "n_points": int(model.n_points)}
        for dep in DEPTHS:
            try:
                r = model.press(at=case["at"], depth=dep, tip_radius=TIP_R)
                row[f"F_{dep * 1000:.0f}mm_N"] = r["force_N"]
                row[f"hertz_{dep * 1000:.0f}mm"] = r["force_N"] / hertz(dep, TIP_R, E0, nu)
            except Exception as e:  # noqa: BLE001
                row[f"F_{dep * 1000:.0f}mm_N"] = None
                row[f"error_{dep * 1000:.0f}mm"] = f"{type(e).__name__}: {e}"
        rows.append(row)
    for k in range(1, len(rows)):
        for dep in DEPTHS:
            key = f"F_{dep * 1000:.0f}mm_N"
            a, b = rows[k - 1].get(key), rows[k].get(key)
            rows[k][f"change_{dep * 1000:.0f}mm"] = (b / a - 1) if (a and b) else None
    return {"nu": nu, "rows": rows}


def cube_compression(nu, n=10) -> dict:
    """Clamped and roller cube (0.1 m) under a top pressure: apparent E."""
    mesh = shapes.cube(n, 0.1)
    V, F = mesh.vertices, mesh.faces
    s2 = 0.05
    bottom = V[:, 2] < -s2 + 1e-9
    top_f = V[F].mean(axis=1)[:, 2] > s2 - 1e-9
    top_v = V[:, 2] > s2 - 1e-9
    sigma = 0.01 * E0
    out = {"nu": nu, "n_surface": int(len(V))}
    for kind in ("clamped", "rollers"):
        if kind == "clamped":
            fx = np.repeat(bottom[:, None], 3, axis=1)
        else:
            fx = np.zeros((len(V), 3), bool)
            fx[:, 2] = bottom
            fx[:, 0] = bottom & (V[:, 0] < -s2 + 1e-9)
            fx[:, 1] = bottom & (V[:, 1] < -s2 + 1e-9)
        fem = P2Solid(V, F, E0, nu, fx)
        t = np.array([0, 0, -sigma])
        uf = fem.surface(fem.solve(fem.facet_load(top_f, t)))
        nodal = np.zeros_like(V)
        Ft = F[top_f]
        area = 0.5 * np.linalg.norm(np.cross(V[Ft[:, 1]] - V[Ft[:, 0]], V[Ft[:, 2]] - V[Ft[:, 0]]), axis=1)
        for k in range(3):
            np.add.at(nodal, Ft[:, k], (area / 3)[:, None] * t)
        um = _model(mesh, nu, fx).solve_static(nodal)
        Ef = sigma / (-uf[top_v, 2].mean() / 0.1)
        Em = sigma / (-um[top_v, 2].mean() / 0.1)
        rms, _ = field_rms(um, uf)
        out[kind] = {"E_fem_over_E": Ef / E0, "E_model_over_E": Em / E0, "ratio": Em / Ef,
                     "ratio_formula": Em / E0 if kind == "rollers" else None, "rms_of_peak": rms}
    return out


def self_weight_sag(nu, n=10) -> dict:
    """Cube (0.1 m) on rollers under gravity with rho g H = 0.05 E."""
    mesh = shapes.cube(n, 0.1)
    V, F = mesh.vertices, mesh.faces
    s2, H, g = 0.05, 0.1, 9.81
    bottom = V[:, 2] < -s2 + 1e-9
    top_v = V[:, 2] > s2 - 1e-9
    fx = np.zeros((len(V), 3), bool)
    fx[:, 2] = bottom
    fx[:, 0] = bottom & (V[:, 0] < -s2 + 1e-9)
    fx[:, 1] = bottom & (V[:, 1] < -s2 + 1e-9)
    rho = 0.05 * E0 / (g * H)
    mass = rho * H ** 3
    fem = P2Solid(V, F, E0, nu, fx)
    uf = fem.surface(fem.solve(fem.body_load((0, 0, -rho * g))))
    model = _model(mesh, nu, fx, mass=mass, gravity=(0, 0, -g))
    um = model.solve_static(np.zeros_like(V))
    wf, wm = -uf[top_v, 2].mean(), -um[top_v, 2].mean()
    w_formula = rho * g * H ** 2 / (2 * E0)
    rms, _ = field_rms(um, uf)
    return {"nu": nu, "mass_kg": mass, "w_fem_m": float(wf), "w_model_m": float(wm),
            "w_formula_m": w_formula, "ratio": float(wm / wf), "ratio_formula": float(wm / w_formula),
            "fem_over_formula": float(wf / w_formula), "rms_of_peak": rms}


def cantilever(nu, cells=(20, 4, 4)) -> dict:
    """A 0.2 x 0.04 x 0.04 m beam, the end x = -0.1 fixed, a downward
    traction of total P on the end face x = +0.1."""
    L, b = 0.2, 0.04
    mesh = shapes.box(*cells, size=(L, b, b))
    V, F = mesh.vertices, mesh.faces
    fixed = V[:, 0] < -L / 2 + 1e-9
    tip_f = V[F].mean(axis=1)[:, 0] > L / 2 - 1e-9
    tip_v = V[:, 0] > L / 2 - 1e-9
    I = b ** 4 / 12
    P = 3 * E0 * I * 0.002 / L ** 3  # ~2 mm by Euler-Bernoulli
    t = np.array([0, 0, -P / b ** 2])
    fem = P2Solid(V, F, E0, nu, fixed)
    uf = fem.surface(fem.solve(fem.facet_load(tip_f, t)))
    nodal = np.zeros_like(V)
    Ft = F[tip_f]
    area = 0.5 * np.linalg.norm(np.cross(V[Ft[:, 1]] - V[Ft[:, 0]], V[Ft[:, 2]] - V[Ft[:, 0]]), axis=1)
    for k in range(3):
        np.add.at(nodal, Ft[:, k], (area / 3)[:, None] * t)
    um = _model(mesh, nu, fixed).solve_static(nodal)
    wf, wm = -uf[tip_v, 2].mean(), -um[tip_v, 2].mean()
    G = E0 / (2 * (1 + nu))
    w_formula = P * L ** 3 / (3 * E0 * I) + P * L / (5 / 6 * G * b * b)
    rms, _ = field_rms(um, uf)
    return {"nu": nu, "P_N": P, "w_fem_m": float(wf), "w_model_m": float(wm), "w_formula_m": w_formula,
            "ratio": float(wm / wf), "ratio_formula": float(wm / w_formula),
            "fem_over_formula": float(wf / w_formula), "rms_of_peak": rms}


# ---------------------------------------------------------------------------
# run, goals, report
# ---------------------------------------------------------------------------
QUICK_CASES = (("block", 0.3), ("block", 0.45), ("peanut", 0.45))


def settings(quick: bool) -> dict:
    if quick:
        return {"nus": (0.3, 0.45), "edge": 0.003, "radius": 0.012, "conv_edges": (0.005, 0.003),
                "fem_check": False, "cube_n": 8, "beam": (20, 4, 4), "nus_global": (0.45,)}
    return {"nus": (0.3, 0.45, 0.49), "edge": 0.003, "radius": 0.012, "conv_edges": (0.009, 0.005, 0.003, 0.002),
            "fem_check": True, "fem_check_edges": (0.005, 0.002), "cube_n": 10, "beam": (20, 4, 4), "nus_global": (0.3, 0.45, 0.49)}


def run(quick: bool = False, progress: bool = True) -> dict:
    from tqdm import tqdm
    s = settings(quick)
    t_start = time.perf_counter()
    res = {"quick": bool(quick), "E_Pa": E0, "mass_kg": MASS0, "tip_radius_m": TIP_R,
           "settings": {k: v for k, v in s.items()}, "indentation": [], "timings_s": {}}
    jobs = [(c, nu) for c in shape_cases(quick) for nu in s["nus"]
            if not quick or (c["name"], nu) in QUICK_CASES]
    bar = tqdm(total=len(jobs) + 2 + 3 * len(s["nus_global"]), desc="fidelity", disable=not progress)
    for case, nu in jobs:
        bar.set_postfix_str(f"{case['name']} nu={nu}")
        res["indentation"].append(indentation(case, nu, s["edge"], s["radius"]))
        bar.update()
    if s["fem_check"]:
        # the FEM's own convergence on the block: the surface under the load
        # one level coarser and one finer than the report's
        bar.set_postfix_str("block FEM convergence")
        case = shape_cases(False)[0]
        base = next(r for r in res["indentation"] if r["shape"] == "block" and r["nu"] == 0.45)
        levels = [indentation(case, 0.45, s["fem_check_edges"][0], s["radius"], with_b=False), base,
                  indentation(case, 0.45, s["fem_check_edges"][1], s["radius"], with_b=False)]
        res["fem_convergence"] = {
            "edge_m": [r["local_edge_m"] for r in levels],
            "fem_patch_m": [[p["w_fem_m"] for p in r["patch"]] for r in levels],
            "fem_press_N": [[p["F_fem_N"] for p in r["press"]] for r in levels],
            "model_patch_m": [[p["w_model_m"] for p in r["patch"]] for r in levels],
            "model_press_N": [[p["F_model_N"] for p in r["press"]] for r in levels],
        }
    bar.update()
    bar.set_postfix_str("press convergence")
    t0 = time.perf_counter()
    res["press_convergence"] = press_convergence(s["conv_edges"])
    res["timings_s"]["press_convergence"] = time.perf_counter() - t0
    bar.update()
    res["cube"], res["sag"], res["beam"] = [], [], []
    for nu in s["nus_global"]:
        bar.set_postfix_str(f"cube/sag/beam nu={nu}")
        res["cube"].append(cube_compression(nu, s["cube_n"]))
        bar.update()
        res["sag"].append(self_weight_sag(nu, s["cube_n"]))
        bar.update()
        res["beam"].append(cantilever(nu, s["beam"]))
        bar.update()
    bar.close()
    res["goals"] = goals(res)
    res["total_s"] = time.perf_counter() - t_start
    return res


def _within(r, tol):
    return r is not None and abs(r - 1) <= tol


def goals(res) -> dict:
    ind = res["indentation"]
    patch = [p["ratio"] for r in ind for p in r["patch"]]
    press = [p["ratio"] for r in ind for p in r["press"]]
    blk = [r for r in ind if r["shape"] == "block"]
    bous = [p["ratio_boussinesq"] for r in blk for p in r["patch"]]
    hz = [p.get("ratio_hertz") for r in blk for p in r["press"]]
    slopes = [r["slope_model"] for r in blk]
    trend = nu_trend(ind)
    rms = [p["rms_of_peak"] for r in ind for p in r["patch"]] + \
          [p.get("rms_of_peak") for r in ind for p in r["press"]] + \
          [c[k]["rms_of_peak"] for c in res["cube"] for k in ("clamped", "rollers")] + \
          [c["rms_of_peak"] for c in res["sag"] + res["beam"]]
    g = {
        "patch_vs_fem": all(_within(x, TOL_PATCH) for x in patch),
        "block_vs_boussinesq": all(_within(x, TOL_PATCH) for x in bous),
        "nu_trend": all(t["same_sign"] for t in trend) if trend else None,
        "press_vs_fem": all(_within(x, TOL_PRESS) for x in press),
        "block_vs_hertz": all(_within(x, TOL_PRESS) for x in hz),
        "hertz_slope": all(x is not None and SLOPE[0] <= x <= SLOPE[1] for x in slopes),
        "cube_clamped": all(_within(c["clamped"]["ratio"], TOL_CUBE) for c in res["cube"]),
        "cube_rollers": all(_within(c["rollers"]["ratio"], TOL_CUBE) and _within(c["rollers"]["ratio_formula"], TOL_CUBE)
                            for c in res["cube"]),
        "sag": all(_within(c["ratio"], TOL_SAG) for c in res["sag"]),
        "beam": all(_within(c["ratio"], TOL_BEAM) for c in res["beam"]),
        "field_rms": all(x is not None and x < TOL_RMS for x in rms),
    }
    g["worst"] = {
        "patch_ratio": [min(patch), max(patch)],
        "press_ratio": [min(x for x in press if x is not None), max(x for x in press if x is not None)]
        if any(x is not None for x in press) else None,
        "rms_of_peak_max": max(x for x in rms if x is not None),
    }
    return g


def nu_trend(ind) -> List[dict]:
    out = []
    for shape in dict.fromkeys(r["shape"] for r in ind):
        by = {r["nu"]: r for r in ind if r["shape"] == shape}
        if 0.3 not in by or 0.45 not in by:
            continue
        for p3, p45 in zip(by[0.3]["patch"], by[0.45]["patch"]):
            gm = p3["w_model_m"] / p45["w_model_m"]
            gf = p3["w_fem_m"] / p45["w_fem_m"]
            gb = p3["w_B_m"] / p45["w_B_m"] if "w_B_m" in p3 else None
            out.append({"shape": shape, "a_m": p3["a_m"], "model": gm, "fem": gf, "B": gb,
                        "same_sign": bool((gm - 1) * (gf - 1) > 0)})
    return out


def _f(x, d=3):
    return "–" if x is None else f"{x:.{d}f}"


def _pct(x):
    return "–" if x is None else f"{100 * x:.1f}%"


def _chg(x):
    return "–" if x is None else f"{100 * x:+.1f}%"


def _pf(ok):
    return "pass" if ok else "**FAIL**"


def report(res) -> str:
    L = ["# Fidelity report (issue 8): the default model against FEM and the formulas", ""]
    L.append(f"Generated by `volspring validate{' --quick' if res['quick'] else ''}` in {res['total_s']:.0f} s. "
             f"Default model (`vs.Model(mesh, vs.Material(E, nu, mass), fixed=...)`, scheme \"solid\"), "
             f"E = {E0:.0f} Pa, mass {MASS0} kg. References: a P2 (10-node tetrahedron) FEM computed in "
             "the run on the same surface and the same gmsh filling, and the formulas. Every ratio is "
             "model / reference.")
    L.append("")
    g = res["goals"]
    L += ["## Goals", "", "| goal | tolerance | result |", "|---|---|---|"]
    names = [("patch_vs_fem", "patch indentation vs FEM, every shape/nu/size", "±15%"),
             ("block_vs_boussinesq", "block patch vs Boussinesq", "±15%"),
             ("nu_trend", "nu trend 0.45 -> 0.3 the FEM's sign", "sign"),
             ("press_vs_fem", "rigid sphere vs FEM contact, every shape/nu/depth", "±15%"),
             ("block_vs_hertz", "block rigid sphere vs Hertz", "±15%"),
             ("hertz_slope", "log-slope of F(d), block", "1.3-1.7"),
             ("cube_clamped", "cube compression clamped vs FEM", "±2%"),
             ("cube_rollers", "cube compression rollers vs FEM and 1.00 E", "±2%"),
             ("sag", "self-weight sag vs FEM", "±15%"),
             ("beam", "beam held at one end, tip deflection vs FEM", "±20%"),
             ("field_rms", "field RMS / FEM peak, every case", "< 10%")]
    for k, name, tol in names:
        L.append(f"| {name} | {tol} | {'–' if g[k] is None else _pf(g[k])} |")
    w = g["worst"]
    L += ["", f"Range of patch ratios {w['patch_ratio'][0]:.3f}-{w['patch_ratio'][1]:.3f}; "
          + (f"press ratios {w['press_ratio'][0]:.3f}-{w['press_ratio'][1]:.3f}; " if w["press_ratio"] else "")
          + f"largest field RMS {100 * w['rms_of_peak_max']:.1f}% of the FEM peak.", ""]

    L += ["## 1. Patch indentation (uniform pressure 60 Pa, centre displacement along the inward normal)", "",
          "Scheme B (the paper's surface model, the old default) on the same loads for contrast.", "",
          "| shape | nu | a (mm) | FEM (mm) | model (mm) | model/FEM | B/FEM | RMS/peak | pass |",
          "|---|---|---|---|---|---|---|---|---|"]
    for r in res["indentation"]:
        for p in r["patch"]:
            L.append(f"| {r['shape']} | {r['nu']} | {p['a_m'] * 1000:.0f} | {p['w_fem_m'] * 1000:.4f} | "
                     f"{p['w_model_m'] * 1000:.4f} | {p['ratio']:.3f} | {_f(p.get('ratio_B'))} | "
                     f"{100 * p['rms_of_peak']:.1f}% | {_pf(_within(p['ratio'], TOL_PATCH))} |")
    L += ["", "Block vs Boussinesq `w0 = 2(1-nu^2) p a / E` (a from the loaded facets' area):", "",
          "| nu | a (mm) | model/Boussinesq | FEM/Boussinesq | pass |", "|---|---|---|---|---|"]
    for r in res["indentation"]:
        if r["shape"] != "block":
            continue
        for p in r["patch"]:
            L.append(f"| {r['nu']} | {p['a_m'] * 1000:.0f} | {p['ratio_boussinesq']:.3f} | "
                     f"{p['fem_over_boussinesq']:.3f} | {_pf(_within(p['ratio_boussinesq'], TOL_PATCH))} |")
    tr = nu_trend(res["indentation"])
    if tr:
        L += ["", "nu trend: w(nu=0.3) / w(nu=0.45)", "", "| shape | a (mm) | model | FEM | Scheme B | same sign |",
              "|---|---|---|---|---|---|"]
        for t in tr:
            L.append(f"| {t['shape']} | {t['a_m'] * 1000:.0f} | {t['model']:.3f} | {t['fem']:.3f} | {_f(t['B'])} | "
                     f"{_pf(t['same_sign'])} |")
    L += ["", f"## 2. Rigid sphere (R = {TIP_R * 1000:.0f} mm), force", "",
          "FEM reference: P2 with frictionless contact, active set over the surface vertices, P1 contact "
          "pressure coupled through the mortar matrix (exact sphere gap along the press direction).", "",
          "| shape | nu | depth (mm) | FEM (N) | model (N) | model/FEM | a FEM / model (mm) | RMS/peak | pass |",
          "|---|---|---|---|---|---|---|---|---|"]
    for r in res["indentation"]:
        for p in r["press"]:
            a_m = p.get("a_model_m")
            L.append(f"| {r['shape']} | {r['nu']} | {p['depth_m'] * 1000:.0f} | {p['F_fem_N']:.4f} | "
                     f"{_f(p['F_model_N'], 4)} | {_f(p['ratio'])} | {p['a_fem_m'] * 1000:.1f} / "
                     f"{_f(None if a_m is None else a_m * 1000, 1)} | "
                     f"{_pct(p.get('rms_of_peak'))} | "
                     f"{_pf(_within(p['ratio'], TOL_PRESS))} |" + (f" {p['error'][:80]}" if p.get("error") else ""))
    L += ["", "Block vs Hertz `F = 4/3 E/(1-nu^2) sqrt(R) d^1.5` and Sneddon's exact sphere:", "",
          "| nu | depth (mm) | model/Hertz | FEM/Hertz | model/Sneddon | pass (Hertz) |", "|---|---|---|---|---|---|"]
    for r in res["indentation"]:
        if r["shape"] != "block":
            continue
        for p in r["press"]:
            L.append(f"| {r['nu']} | {p['depth_m'] * 1000:.0f} | {_f(p.get('ratio_hertz'))} | {p['fem_over_hertz']:.3f} | "
                     f"{_f(p.get('ratio_sneddon'))} | {_pf(_within(p.get('ratio_hertz'), TOL_PRESS))} |")
    L += ["", "Log-slope of F(d) between 2 and 4 mm:", "", "| shape | nu | model | FEM |", "|---|---|---|---|"]
    for r in res["indentation"]:
        L.append(f"| {r['shape']} | {r['nu']} | {_f(r['slope_model'], 2)} | {r['slope_fem']:.2f} |")
    pc = res["press_convergence"]
    L += ["", f"Refinement under the tool (block, nu = {pc['nu']}, press_mesh with the given edge within "
          "2.5 a): the model's force and its change from the previous row", "",
          "| edge (mm) | surface nodes | all nodes | F 2 mm (N) | change | F 4 mm (N) | change | F/Hertz 2 mm | F/Hertz 4 mm |",
          "|---|---|---|---|---|---|---|---|---|"]
    for row in pc["rows"]:
        ch2, ch4 = row.get("change_2mm"), row.get("change_4mm")
        L.append(f"| {row['edge_m'] * 1000:.1f} | {row['n_surface']} | {row['n_points']} | {_f(row.get('F_2mm_N'), 4)} | "
                 f"{'–' if ch2 is None else f'{100 * ch2:+.1f}%'} | {_f(row.get('F_4mm_N'), 4)} | "
                 f"{'–' if ch4 is None else f'{100 * ch4:+.1f}%'} | {_f(row.get('hertz_2mm'))} | {_f(row.get('hertz_4mm'))} |"
                 + "".join(f" {row[k][:80]}" for k in ("error_2mm", "error_4mm") if k in row))
    if "fem_convergence" in res:
        fc = res["fem_convergence"]
        L += ["", "FEM convergence (block, nu = 0.45), the surface under the load at three levels (the "
              "middle one is the report's): FEM and model, centre displacement of the 5/10/20 mm patches "
              "and force at 2/4 mm, with the change from the coarser level", "",
              "| local edge (mm) | FEM patch (mm) | FEM press (N) | model patch (mm) | model press (N) |",
              "|---|---|---|---|---|"]

        def cell(vals, k, scale, fmt):
            out = []
            for i, v in enumerate(vals[k]):
                if v is None:
                    out.append("–")
                    continue
                prev = vals[k - 1][i] if k else None
                out.append(f"{v * scale:{fmt}}" + (f" ({100 * (v / prev - 1):+.1f}%)" if prev else ""))
            return ", ".join(out)

        for k, h in enumerate(fc["edge_m"]):
            L.append(f"| {h * 1000:.2f} | {cell(fc['fem_patch_m'], k, 1000, '.4f')} | "
                     f"{cell(fc['fem_press_N'], k, 1, '.4f')} | {cell(fc['model_patch_m'], k, 1000, '.4f')} | "
                     f"{cell(fc['model_press_N'], k, 1, '.4f')} |")
    L += ["", "## 3-5. Cube compression, self-weight sag, beam held at one end", "",
          "| case | nu | model | FEM | formula | model/FEM | model/formula | RMS/peak | pass |",
          "|---|---|---|---|---|---|---|---|---|"]
    for c in res["cube"]:
        for k, ref in (("clamped", None), ("rollers", 1.0)):
            x = c[k]
            ok = _within(x["ratio"], TOL_CUBE) and (ref is None or _within(x["ratio_formula"], TOL_CUBE))
            L.append(f"| cube {k}, E_app/E | {c['nu']} | {x['E_model_over_E']:.4f} | {x['E_fem_over_E']:.4f} | "
                     f"{'1.08 (clamped, FEM)' if ref is None else '1.00'} | {x['ratio']:.4f} | {_f(x['ratio_formula'], 4)} | "
                     f"{100 * x['rms_of_peak']:.1f}% | {_pf(ok)} |")
    for c in res["sag"]:
        L.append(f"| sag, top (mm) | {c['nu']} | {c['w_model_m'] * 1000:.3f} | {c['w_fem_m'] * 1000:.3f} | "
                 f"{c['w_formula_m'] * 1000:.3f} | {c['ratio']:.3f} | {c['ratio_formula']:.3f} | "
                 f"{100 * c['rms_of_peak']:.1f}% | {_pf(_within(c['ratio'], TOL_SAG))} |")
    for c in res["beam"]:
        L.append(f"| beam tip (mm) | {c['nu']} | {c['w_model_m'] * 1000:.3f} | {c['w_fem_m'] * 1000:.3f} | "
                 f"{c['w_formula_m'] * 1000:.3f} | {c['ratio']:.3f} | {c['ratio_formula']:.3f} | "
                 f"{100 * c['rms_of_peak']:.1f}% | {_pf(_within(c['ratio'], TOL_BEAM))} |")
    L += ["", "The beam's formula is Timoshenko's P L^3/(3EI) + P L/(kGA), k = 5/6 (a reference only: the "
          "clamped end of the 3D body adds compliance).", ""]
    L += ["## Cases", ""]
    for r in res["indentation"]:
        L.append(f"- {r['shape']} nu={r['nu']}: {r['n_surface']} surface nodes, local edge "
                 f"{r['local_edge_m'] * 1000:.2f} mm, FEM {r['n_fem_dofs']} dofs ({r['t_fem_s']:.0f} s), "
                 f"model {r['t_model_s']:.0f} s")
    L.append("")
    return "\n".join(L)


def write(res, out) -> Dict[str, str]:
    """fidelity.json, fidelity.md and fidelity.png in ``out``."""
    from pathlib import Path
    from . import figures
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    res = _jsonable(res)
    (out / "fidelity.json").write_text(json.dumps(res, indent=1))
    (out / "fidelity.md").write_text(report(res))
    png = figures.plot_fidelity(res, out / "fidelity.png")
    return {"json": "fidelity.json", "md": "fidelity.md", "plot": Path(png).name}
