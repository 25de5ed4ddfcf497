"""Linear-elastic finite-element reference solver (validation only).

This module is the "ground truth" the mass-spring engine is compared with
(MODEL.md section 9, "Against FEM").  It is independent of the engine:
every function takes and returns plain numpy arrays; the tet mesher comes
from :mod:`volspring.geometry.tetra` (re-exported here).

Pipeline
--------
1. :func:`tet_mesh_from_surface` tetrahedralises the interior of a closed,
   outward-oriented triangle surface with gmsh.  With ``keep_surface=True``
   (the default) the input triangles are used unchanged as the boundary
   mesh, so the first ``len(vertices)`` points of the tet mesh *are* the
   input vertices, in the same order.
2. :func:`solve_linear_elastic` solves small-strain isotropic linear
   elasticity with scikit-fem, P1 or P2 Lagrange tetrahedra:

   * Dirichlet zero displacement on nodes given by a mask / index array / a
     predicate of position, optionally per component (rollers);
   * surface loads as *consistent* tractions (or normal pressures)
     integrated over boundary facets selected by a predicate of the facet
     midpoint;
   * nodal point loads (P1 only: a point load is not in H^-1 in 3D, so
     with P2 -- or under refinement with any element -- the displacement
     under the load does not converge; it is refused for P2);
   * body forces.

   The returned displacement is the nodal value at the input points (for
   P2 the vertex dofs, i.e. the P2 field evaluated at the P1 vertices).
3. :func:`surface_solve` glues both together and returns displacements *at
   the input surface vertices*, for node-by-node comparison.
4. Validation cases: :func:`cube_compression`, :func:`cube_shear`,
   :func:`sphere_indentation`, and :func:`convergence_study`.

Use P2 for ``nu`` close to 0.5: P1 tetrahedra lock (they are far too
stiff) while P2 stays usable at ``nu = 0.49``.

Units are whatever the caller uses consistently (SI in this project:
m, Pa, N).
"""
from __future__ import annotations

import time
from typing import Any, Callable, Dict, Optional, Sequence, Tuple, Union

import numpy as np

from ..geometry.tetra import check_closed_surface, tet_mesh_from_surface  # noqa: F401  (re-exported)

__all__ = [
    "box_surface",
    "icosphere",
    "check_closed_surface",
    "tet_mesh_from_surface",
    "solve_linear_elastic",
    "surface_solve",
    "cube_compression",
    "cube_shear",
    "sphere_indentation",
    "convergence_study",
]

ArrayLike = Union[np.ndarray, Sequence]
Selector = Union[np.ndarray, Sequence[int], Callable[[np.ndarray], np.ndarray]]


# ---------------------------------------------------------------------------
# Simple surface generators (used by the validation cases and the tests)
# ---------------------------------------------------------------------------

def box_surface(lengths=(0.1, 0.1, 0.1), divisions=(10, 10, 10),
                center=(0.0, 0.0, 0.0)) -> Tuple[np.ndarray, np.ndarray]:
    """Structured, closed, outward-oriented triangle surface of a box.

    ``divisions = (nx, ny, nz)`` grid cells along each side; every face is a
    regular grid split into triangles (alternating diagonals).  A cube with
    ``n`` divisions has ``6 n^2 + 2`` vertices (n = 10 -> 602).  Doubling the
    divisions gives a nested vertex set (useful for convergence studies).
    """
    nx, ny, nz = (int(d) for d in divisions)
    if min(nx, ny, nz) < 1:
        raise ValueError("divisions must be >= 1")
    L = np.asarray(lengths, float)
    c = np.asarray(center, float)
    n = np.array([nx, ny, nz])

    # integer lattice points on the boundary of [0,nx]x[0,ny]x[0,nz]
    I, J, K = np.meshgrid(np.arange(nx + 1), np.arange(ny + 1),
                          np.arange(nz + 1), indexing="ij")
    on = ((I == 0) | (I == nx) | (J == 0) | (J == ny) | (K == 0) | (K == nz))
    index = -np.ones(I.shape, dtype=np.int64)
    ijk = np.stack([I[on], J[on], K[on]], axis=1)
    index[on] = np.arange(len(ijk))
    verts = c - L / 2 + ijk / n * L

    faces = []
    for axis in range(3):
        a1, a2 = [a for a in range(3) if a != axis]
        for side, sign in ((0, -1.0), (n[axis], 1.0)):
            for u in range(n[a1]):
                for v in range(n[a2]):
                    def node(du, dv):
                        idx = [0, 0, 0]
                        idx[axis] = side
                        idx[a1] = u + du
                        idx[a2] = v + dv
                        return index[tuple(idx)]
                    q = [node(0, 0), node(1, 0), node(1, 1), node(0, 1)]
                    if (u + v) % 2 == 0:
                        tris = [(q[0], q[1], q[2]), (q[0], q[2], q[3])]
                    else:
                        tris = [(q[0], q[1], q[3]), (q[1], q[2], q[3])]
                    for t in tris:
                        p = verts[list(t)]
                        nrm = np.cross(p[1] - p[0], p[2] - p[0])
                        if nrm[axis] * sign < 0:
                            t = (t[0], t[2], t[1])
                        faces.append(t)
    return verts, np.asarray(faces, dtype=np.int64)


def icosphere(radius=0.05, subdivisions=3,
              center=(0.0, 0.0, 0.0)) -> Tuple[np.ndarray, np.ndarray]:
    """Outward-oriented geodesic sphere.  Level k has 10*4^k + 2 vertices and
    the vertices of level k are a subset (same indices) of level k+1."""
    t = (1.0 + 5 ** 0.5) / 2.0
    v = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0),
         (0, -1, t), (0, 1, t), (0, -1, -t), (0, 1, -t),
         (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    f = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11),
         (1, 5, 9), (5, 11, 4), (11, 10, 2), (10, 7, 6), (7, 1, 8),
         (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9),
         (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    verts = [np.array(p, float) / np.linalg.norm(p) for p in v]
    faces = [tuple(x) for x in f]
    for _ in range(int(subdivisions)):
        cache: Dict[Tuple[int, int], int] = {}

        def mid(a, b):
            key = (min(a, b), max(a, b))
            if key not in cache:
                m = verts[a] + verts[b]
                verts.append(m / np.linalg.norm(m))
                cache[key] = len(verts) - 1
            return cache[key]

        new = []
        for a, b, c_ in faces:
            ab, bc, ca = mid(a, b), mid(b, c_), mid(c_, a)
            new += [(a, ab, ca), (b, bc, ab), (c_, ca, bc), (ab, bc, ca)]
        faces = new
    V = np.asarray(verts) * radius + np.asarray(center, float)
    F = np.asarray(faces, dtype=np.int64)
    return V, F


def _icosphere_level_for(radius, h):
    """Smallest subdivision level whose mean edge length is <= h."""
    # level-0 edge length on the unit sphere is ~1.0515; it halves per level
    edge0 = 1.0515 * radius
    return max(0, int(np.ceil(np.log2(edge0 / h) - 1e-9)))


# ---------------------------------------------------------------------------
# Solver
# ---------------------------------------------------------------------------

def _node_selection(sel, points: np.ndarray) -> np.ndarray:
    """Boolean mask over the mesh points from a mask / indices / predicate."""
    N = len(points)
    if callable(sel):
        m = np.asarray(sel(points.T), dtype=bool).reshape(-1)
        if m.shape != (N,):
            raise ValueError("fixed predicate must return one bool per point")
        return m
    a = np.asarray(sel)
    if a.dtype == bool:
        if a.shape[0] > N:
            raise ValueError("mask longer than the number of points")
        m = np.zeros(N, dtype=bool)
        m[:a.shape[0]] = a  # a mask over the surface vertices is allowed
        return m
    m = np.zeros(N, dtype=bool)
    m[a.astype(np.int64)] = True
    return m


def _fixed_dofs(basis, mesh, points, fixed) -> np.ndarray:
    """Global dof numbers of the Dirichlet (zero) dofs."""
    if fixed is None:
        raise ValueError("no Dirichlet condition: the problem is singular")
    spec = fixed if isinstance(fixed, dict) else {c: fixed for c in range(3)}
    has_edges = basis.edge_dofs.size > 0 if hasattr(basis, "edge_dofs") \
        else False
    dofs = []
    for comp, sel in spec.items():
        comp = int(comp)
        if not 0 <= comp < 3:
            raise ValueError("component must be 0, 1 or 2")
        node_mask = _node_selection(sel, points)
        dofs.append(basis.nodal_dofs[comp][node_mask])
        if has_edges:
            edges = mesh.edges  # (2, n_edges)
            if callable(sel):
                mid = points[edges.T].mean(axis=1)
                emask = np.asarray(sel(mid.T), dtype=bool).reshape(-1)
                # only edges whose end nodes are both fixed (keeps the
                # constrained set a union of facets/edges on the boundary)
                emask &= node_mask[edges[0]] & node_mask[edges[1]]
            else:
                emask = node_mask[edges[0]] & node_mask[edges[1]]
            dofs.append(basis.edge_dofs[comp][emask])
    d = np.unique(np.concatenate(dofs)).astype(np.int64)
    if d.size == 0:
        raise ValueError("the Dirichlet selection is empty")
    return d


def _as_field(value, x):
    """Evaluate a constant (3,) vector or a callable of position on x of
    shape (3, ...) and return an array of shape (3, ...)."""
    if callable(value):
        out = np.asarray(value(x), dtype=float)
        if out.shape[0] != 3:
            raise ValueError("load callables must return shape (3, ...)")
        return np.broadcast_to(out, x.shape)
    v = np.asarray(value, dtype=float).reshape((3,) + (1,) * (x.ndim - 1))
    return np.broadcast_to(v, x.shape)


def _as_scalar_field(value, x):
    if callable(value):
        return np.broadcast_to(np.asarray(value(x), float), x.shape[1:])
    return np.full(x.shape[1:], float(value))


def _load_list(spec):
    """Normalise a (region, value) pair or a list of such pairs."""
    if spec is None:
        return []
    if isinstance(spec, tuple) and len(spec) == 2 and (
            spec[0] is None or callable(spec[0])
            or isinstance(spec[0], np.ndarray)):
        return [spec]
    return list(spec)


def _region_facets(mesh, region):
    bfac = mesh.boundary_facets()
    if region is None:
        return bfac
    if callable(region):
        mid = mesh.p[:, mesh.facets[:, bfac]].mean(axis=1)
        m = np.asarray(region(mid), dtype=bool).reshape(-1)
        return bfac[m]
    return np.asarray(region, dtype=np.int64)  # explicit facet indices


def solve_linear_elastic(points, tets, E, nu, fixed,
                         traction=None, pressure=None, point_loads=None,
                         order=1, body_force=None, solver="auto",
                         return_info=False):
    """Static small-strain linear elasticity on a tetrahedral mesh.

    Parameters
    ----------
    points : (N, 3), tets : (T, 4)
    E, nu : Young's modulus and Poisson ratio (nu < 0.5).
    fixed : zero-displacement (Dirichlet) nodes, one of
        * boolean mask over the points (or over the first n points, e.g.
          the surface vertices), or an index array;
        * predicate ``f(x) -> bool array`` with ``x`` of shape (3, M), e.g.
          ``lambda x: x[2] < -0.0499``;
        * a dict ``{component: selector}`` to fix only some components,
          e.g. rollers ``{2: bottom, 0: line_x, 1: line_y}``.
        For P2 the edge (mid-side) dofs of edges whose two end nodes are
        fixed are fixed as well (for a predicate the edge midpoint must
        also satisfy it).
    traction : ``(region, t)`` or a list of such pairs.  ``region`` is a
        predicate of the boundary-facet midpoint (shape (3, M)) or None
        (whole boundary) or an array of facet indices; ``t`` is a constant
        (3,) vector or a callable ``t(x)`` with ``x`` of shape (3, ...)
        returning shape (3, ...) (force per unit area).  Integrated
        consistently over the facets (FacetBasis), so valid for P1 and P2.
    pressure : ``(region, p)`` or list: normal pressure (positive pushes
        inward), i.e. traction ``-p n``; ``p`` constant or callable of x.
    point_loads : (N, 3) or (n, 3) nodal forces (first n points), or a dict
        ``{node: (fx, fy, fz)}``.  P1 only -- in 3D a point force gives
        infinite displacement under the load in the continuum, so with P2
        (and under refinement with P1) the nodal displacement under a point
        load does not converge; use tractions instead.  Refused for P2.
    order : 1 or 2 (P1 / P2 Lagrange tetrahedra).
    body_force : constant (3,) or callable of x, force per unit volume.
    solver : "direct" (scipy sparse LU), "cg" (conjugate gradients with a
        Jacobi preconditioner, relative residual 1e-10; falls back to the
        direct solver if it does not converge) or "auto" (direct up to
        20000 free dofs; above, cg capped at 3000 iterations, then direct:
        for 3D P2 systems LU fill-in grows fast, but Jacobi-CG is slow on
        slender or nearly incompressible bodies).
    return_info : also return a dict (basis, full dof vector, timings,
        reaction-free load resultant ...).

    Returns
    -------
    u : (N, 3) displacement at the input points (for P2: the vertex dofs).
    """
    from skfem import (Basis, ElementTetP1, ElementTetP2, ElementVector,
                       FacetBasis, LinearForm, MeshTet, asm)
    from skfem.helpers import dot
    from skfem.models.elasticity import lame_parameters, linear_elasticity

    t0 = time.perf_counter()
    P = np.ascontiguousarray(points, float)
    T = np.ascontiguousarray(tets, dtype=np.int64)
    if not (0 < E) or not (-1 < nu < 0.5):
        raise ValueError("need E > 0 and -1 < nu < 0.5")
    if order not in (1, 2):
        raise ValueError("order must be 1 or 2")
    N = len(P)
    mesh = MeshTet(np.ascontiguousarray(P.T), np.ascontiguousarray(T.T))
    if mesh.p.shape[1] != N:
        raise RuntimeError("scikit-fem reordered the mesh points")
    elem = ElementVector(ElementTetP1() if order == 1 else ElementTetP2())
    intorder = 2 * order
    basis = Basis(mesh, elem, intorder=intorder)
    lam, mu = lame_parameters(E, nu)  # returns (lambda, mu)
    K = asm(linear_elasticity(lam, mu), basis)
    f = np.zeros(basis.N)
    resultant = np.zeros(3)

    loads = [(r, v, False) for r, v in _load_list(traction)]
    loads += [(r, v, True) for r, v in _load_list(pressure)]
    for region, value, is_pressure in loads:
        facets = _region_facets(mesh, region)
        if len(facets) == 0:
            raise ValueError("a traction/pressure region selects no facet")
        fb = FacetBasis(mesh, elem, facets=facets, intorder=intorder + 1)

        if is_pressure:
            @LinearForm
            def lf(v, w, _p=value):
                return -_as_scalar_field(_p, w.x) * dot(w.n, v)
        else:
            @LinearForm
            def lf(v, w, _t=value):
                return dot(_as_field(_t, w.x), v)
        fl = asm(lf, fb)
        f += fl
        resultant += [fl[basis.nodal_dofs[c]].sum()
                      + (fl[basis.edge_dofs[c]].sum() if order == 2 else 0)
                      for c in range(3)]

    if body_force is not None:
        @LinearForm
        def bf(v, w):
            return dot(_as_field(body_force, w.x), v)
        fbv = asm(bf, basis)
        f += fbv

    if point_loads is not None:
        if order != 1:
            raise ValueError("point loads are only allowed with P1: with P2 "
                             "the displacement under a point load does not "
                             "converge; use a traction over a small patch")
        if isinstance(point_loads, dict):
            for node, force in point_loads.items():
                f[basis.nodal_dofs[:, int(node)]] += np.asarray(force, float)
        else:
            pl = np.asarray(point_loads, float)
            if pl.ndim != 2 or pl.shape[1] != 3 or pl.shape[0] > N:
                raise ValueError("point_loads must be (n, 3) with n <= N")
            for c in range(3):
                f[basis.nodal_dofs[c, :len(pl)]] += pl[:, c]

    D = _fixed_dofs(basis, mesh, P, fixed)
    t1 = time.perf_counter()
    x = _solve(K, f, D, solver)
    t2 = time.perf_counter()
    u = x[basis.nodal_dofs].T.copy()  # (N, 3)
    if not np.all(np.isfinite(u)):
        raise RuntimeError("solution is not finite (rigid-body modes left?)")
    if return_info:
        info = {
            "basis": basis, "mesh": mesh, "x": x, "K": K, "f": f,
            "n_dofs": int(basis.N), "n_fixed_dofs": int(len(D)),
            "traction_resultant": resultant,
            "energy": float(0.5 * x @ f),
            "t_assemble": t1 - t0, "t_solve": t2 - t1,
        }
        return u, info
    return u


def _solve(K, f, D, solver="auto"):
    import scipy.sparse.linalg as sla
    from skfem import condense, solve

    if solver not in ("auto", "direct", "cg"):
        raise ValueError("solver must be 'auto', 'direct' or 'cg'")
    A, b, x, I = condense(K, f, D=D)
    maxiter = 20 * int(np.sqrt(len(b))) + 2000
    if solver == "auto":
        solver = "direct" if len(b) <= 20000 else "cg"
        maxiter = 3000
    if solver == "cg":
        A = A.tocsr()
        dinv = 1.0 / A.diagonal()
        M = sla.LinearOperator(A.shape, matvec=lambda v: dinv * v,
                               dtype=float)
        y, status = sla.cg(A, b, rtol=1e-10, atol=0.0, M=M,
                           maxiter=maxiter)
        if status == 0:
            out = np.zeros(K.shape[0])
            out[I] = y
            return out
    return solve(A, b, x, I)


# ---------------------------------------------------------------------------
# Surface-level driver and validation cases
# ---------------------------------------------------------------------------

def surface_solve(vertices, faces, E, nu, fixed, traction=None,
                  pressure=None, point_loads=None, order=2, h=None,
                  body_force=None, solver="auto") -> Dict[str, Any]:
    """Mesh the closed surface (keeping it), solve, and return the
    displacement AT THE INPUT SURFACE VERTICES.

    ``fixed``/``traction``/``pressure``/``point_loads``/``body_force`` as in
    :func:`solve_linear_elastic` (a boolean ``fixed`` mask may be over the
    surface vertices only).  ``h`` is the maximum tet edge length (default:
    mean surface edge length).

    Returns a dict: ``displacement`` (n, 3) at the surface vertices,
    ``peak`` (max norm there), ``displacement_all`` (all tet nodes),
    ``points``, ``tets``, ``vertices``, ``faces`` and mesh/solver stats.
    """
    V = np.asarray(vertices, float)
    F = np.asarray(faces, dtype=np.int64)
    t0 = time.perf_counter()
    P, T = tet_mesh_from_surface(V, F, target_size=h, keep_surface=True)
    t1 = time.perf_counter()
    u, info = solve_linear_elastic(P, T, E, nu, fixed, traction=traction,
                                   pressure=pressure, point_loads=point_loads,
                                   order=order, body_force=body_force,
                                   solver=solver, return_info=True)
    t2 = time.perf_counter()
    us = u[:len(V)]
    return {
        "displacement": us,
        "peak": float(np.linalg.norm(us, axis=1).max()),
        "peak_all": float(np.linalg.norm(u, axis=1).max()),
        "displacement_all": u,
        "points": P, "tets": T, "vertices": V, "faces": F,
        "n_surface": int(len(V)), "n_nodes": int(len(P)),
        "n_tets": int(len(T)), "n_dofs": info["n_dofs"],
        "order": order, "h": h, "E": E, "nu": nu,
        "traction_resultant": info["traction_resultant"],
        "energy": info["energy"],
        "t_mesh": t1 - t0, "t_solve": t2 - t1,
    }


def _cube(size, h, center=(0.0, 0.0, 0.0)):
    n = max(1, int(round(size / h)))
    return box_surface((size,) * 3, (n,) * 3, center)


def cube_compression(size=0.1, E=100.0, nu=0.3, sigma=None, h=None,
                     order=2, rollers=False) -> Dict[str, Any]:
    """Cube of side ``size`` centred at the origin, bottom face
    (z = -size/2) fixed, uniform normal pressure ``sigma`` on the top face
    (default: 1% nominal strain, ``sigma = 0.01 E``).

    ``rollers=True``: the bottom is only fixed in z, plus ux = 0 on the
    bottom edge x = -size/2 and uy = 0 on the bottom edge y = -size/2 (this
    removes the rigid motions and is compatible with free lateral
    expansion; the exact solution is then homogeneous uniaxial stress).

    Adds ``delta`` (mean downward displacement of the top-face vertices),
    ``E_apparent = sigma / (delta / size)`` and ``lateral_strain`` (mean
    ux/x over top vertices with |x| > size/4, rollers only meaningful).
    """
    if sigma is None:
        sigma = 0.01 * E
    if h is None:
        h = size / 10
    V, F = _cube(size, h)
    s2 = size / 2
    eps = 1e-6 * size
    bottom = lambda x: x[2] < -s2 + eps  # noqa: E731
    top = lambda x: x[2] > s2 - eps  # noqa: E731
    if rollers:
        fixed = {2: bottom,
                 0: lambda x: bottom(x) & (x[0] < -s2 + eps),
                 1: lambda x: bottom(x) & (x[1] < -s2 + eps)}
    else:
        fixed = bottom
    r = surface_solve(V, F, E, nu, fixed, pressure=(top, sigma),
                      order=order, h=h)
    tmask = V[:, 2] > s2 - eps
    delta = float(-r["displacement"][tmask, 2].mean())
    r["delta"] = delta
    r["E_apparent"] = sigma / (delta / size)
    r["sigma"] = sigma
    r["size"] = size
    side = tmask & (np.abs(V[:, 0] + s2) > size / 4)
    ex = r["displacement"][side, 0] / (V[side, 0] + s2)
    r["lateral_strain"] = float(ex.mean())
    r["axial_strain"] = -delta / size
    return r


def cube_shear(size=0.1, E=100.0, nu=0.3, tau=None, h=None,
               order=2) -> Dict[str, Any]:
    """Cube, bottom face fixed, uniform tangential traction ``tau`` in +x
    on the top face (default ``tau = 0.01 E``).  Adds ``mean_top_ux`` and
    the nominal ``G_apparent = tau / (mean_top_ux / size)`` (includes
    bending, so it is not the shear modulus)."""
    if tau is None:
        tau = 0.01 * E
    if h is None:
        h = size / 10
    V, F = _cube(size, h)
    s2 = size / 2
    eps = 1e-6 * size
    r = surface_solve(V, F, E, nu, lambda x: x[2] < -s2 + eps,
                      traction=(lambda x: x[2] > s2 - eps, (tau, 0.0, 0.0)),
                      order=order, h=h)
    tmask = V[:, 2] > s2 - eps
    ux = float(r["displacement"][tmask, 0].mean())
    r["mean_top_ux"] = ux
    r["G_apparent"] = tau / (ux / size)
    r["tau"] = tau
    r["size"] = size
    return r


def sphere_indentation(radius=0.05, E=100.0, nu=0.3, force=None,
                       contact_radius=None, h=None, order=2,
                       vertices=None, faces=None) -> Dict[str, Any]:
    """Sphere centred at the origin on a fixed patch (all nodes with
    z < -0.9 R fixed), loaded by a downward traction of total ``force``
    (default 0.001 E R^2) spread uniformly over the boundary facets whose
    midpoint is in the top half and within horizontal distance
    ``contact_radius`` (default R/3) of the top pole's axis.

    The traction magnitude is ``force / A`` with A the area of the selected
    facets of the discrete surface, so the applied resultant is exactly
    ``force``.  The surface is an icosphere of edge <= h unless
    ``vertices``/``faces`` are given.  Adds ``pole_displacement`` (uz of the
    top-most vertex), ``mean_cap_uz``, ``cap_area``.
    """
    R = float(radius)
    if force is None:
        force = 1e-3 * E * R * R
    if contact_radius is None:
        contact_radius = R / 3
    if h is None:
        h = R / 5
    if vertices is None:
        V, F = icosphere(R, _icosphere_level_for(R, h))
    else:
        V, F = np.asarray(vertices, float), np.asarray(faces, np.int64)
    a = float(contact_radius)

    def cap(x):
        return (x[2] > 0) & (x[0] ** 2 + x[1] ** 2 < a * a)

    mid = V[F].mean(axis=1).T
    sel = cap(mid)
    if not np.any(sel):
        raise ValueError("contact_radius is smaller than the surface mesh "
                         "size: no facet is loaded")
    tri = V[F[sel]]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0],
                                         tri[:, 2] - tri[:, 0]), axis=1).sum()
    q = force / area
    r = surface_solve(V, F, E, nu, lambda x: x[2] < -0.9 * R,
                      traction=(cap, (0.0, 0.0, -q)), order=order, h=h)
    pole = int(np.argmax(V[:, 2]))
    vcap = cap(V.T)
    r["pole_displacement"] = float(r["displacement"][pole, 2])
    r["mean_cap_uz"] = float(r["displacement"][vcap, 2].mean())
    r["cap_area"] = float(area)
    r["force"] = float(force)
    r["traction"] = float(q)
    return r


def convergence_study(case_fn: Callable[..., Dict[str, Any]],
                      sizes: Sequence[float] = (0.05, 0.025, 0.0125),
                      **kwargs) -> Dict[str, Any]:
    """Run ``case_fn(h=s, **kwargs)`` for each size and compare the two
    finest runs.

    The surface displacement of the second-finest run is compared node by
    node with the finest run at the nearest finest surface vertex (exact
    match for nested surfaces: cube divisions doubling, icosphere levels;
    ``match_distance`` reports the largest vertex distance).

    Returns dict with ``sizes`` (coarse to fine), ``peaks``,
    ``rel_change_peak`` = |peak_f - peak_c| / peak_f,
    ``rel_change_max`` = max_i |u_f - u_c| / peak_f,
    ``rel_change_rms`` = rms_i |u_f - u_c| / peak_f,
    ``match_distance`` and ``results`` (all case dicts).
    """
    from scipy.spatial import cKDTree

    hs = sorted((float(s) for s in sizes), reverse=True)
    if len(hs) < 2:
        raise ValueError("need at least two sizes")
    results = [case_fn(h=s, **kwargs) for s in hs]
    c, f = results[-2], results[-1]
    dist, idx = cKDTree(f["vertices"]).query(c["vertices"])
    du = np.linalg.norm(f["displacement"][idx] - c["displacement"], axis=1)
    pk = f["peak"]
    return {
        "sizes": hs,
        "peaks": [r["peak"] for r in results],
        "n_nodes": [r["n_nodes"] for r in results],
        "rel_change_peak": abs(f["peak"] - c["peak"]) / pk,
        "rel_change_max": float(du.max() / pk),
        "rel_change_rms": float(np.sqrt(np.mean(du ** 2)) / pk),
        "match_distance": float(dist.max()),
        "results": results,
    }
