"""Procedural test and demo shapes.

Every function returns a :class:`volspring.Mesh` that is closed,
manifold and outward (it passes :func:`volspring.check`). Units are
metres.

- :func:`box`, :func:`cube`: regular grids on the faces of a box
- :func:`icosphere`: subdivided icosahedron
- :func:`irregular_sphere`: scattered points on a sphere, irregular valences
- :func:`breast`: a convex procedural adult female breast on a flat chest wall
- :func:`breast_anatomical`: the breast with a nipple; :func:`areola_nodes` marks the areola
- :func:`base_nodes`: mask of the vertices on a plane z = const (the chest wall)
"""
from __future__ import annotations

from typing import Sequence, Tuple

import numpy as np

from .mesh import Mesh, check

__all__ = ["box", "cube", "icosphere", "irregular_sphere", "breast", "breast_anatomical", "areola_nodes",
           "base_nodes"]


# --------------------------------------------------------------------------
# box / cube
# --------------------------------------------------------------------------
def box(nx: int = 10, ny: int = 10, nz: int = 10, size: Sequence[float] = (0.1, 0.1, 0.1),
        center: Sequence[float] = (0.0, 0.0, 0.0), pattern: str = "radial") -> Mesh:
    """Surface of an axis-aligned box, each face a regular grid of
    squares (rectangles) split into two triangles.

    ``nx, ny, nz`` cells along x, y, z; ``size`` = (lx, ly, lz) [m]; the box
    is centred on ``center`` (so for the default the bottom face is
    z = -lz/2). The grid vertices are shared between faces: there are
    ``2(nx ny + ny nz + nz nx) + 2`` vertices, no duplicates on edges or
    corners.

    Diagonals (``pattern``):

    - ``"radial"`` (default): in each cell the diagonal points towards the
      centre of its face (the main diagonal in the quadrants where
      u*v > 0 of the face's own centred (u, v) coordinates, the other one
      elsewhere). Each face then has the mirror symmetries of the
      rectangle, and a cube the full symmetry of the cube, when the cell
      counts are even; with an odd count the middle row/column uses the
      main diagonal. Every vertex touches 6 edges except the face centres
      (8) and the box's edges/corners.
    - ``"uniform"``: every cell is split along the same diagonal, from
      (u, v) to (u+1, v+1) in the face's right-handed outward frame.
    """
    n = (int(nx), int(ny), int(nz))
    if min(n) < 1:
        raise ValueError("box needs at least one cell along each axis")
    if pattern not in ("radial", "uniform"):
        raise ValueError("pattern must be 'radial' or 'uniform'")
    L = np.broadcast_to(np.asarray(size, dtype=np.float64), (3,))
    c = np.asarray(center, dtype=np.float64).reshape(3)
    axes = [np.linspace(-L[k] / 2, L[k] / 2, n[k] + 1) for k in range(3)]

    # index every lattice point on the boundary
    idx = -np.ones((n[0] + 1, n[1] + 1, n[2] + 1), dtype=np.int64)
    on = np.zeros(idx.shape, dtype=bool)
    on[[0, -1], :, :] = True
    on[:, [0, -1], :] = True
    on[:, :, [0, -1]] = True
    ii = np.argwhere(on)
    idx[on] = np.arange(len(ii))  # argwhere and boolean indexing share C order
    verts = np.stack([axes[0][ii[:, 0]], axes[1][ii[:, 1]], axes[2][ii[:, 2]]], axis=1) + c

    faces = []
    for a in range(3):
        b, cc = (a + 1) % 3, (a + 2) % 3  # e_b x e_c = e_a
        for side in (0, -1):
            # grid of vertex indices on this face, indexed [u, v]
            sl = [slice(None)] * 3
            sl[a] = side
            grid = idx[tuple(sl)]  # axes (remaining in order) -> map to (b, cc)
            rem = [k for k in range(3) if k != a]
            if rem != [b, cc]:
                grid = grid.T  # now indexed [b, cc]
            if side == 0:  # normal -e_a: u = cc, v = b
                grid = grid.T
                nu, nv = n[cc], n[b]
            else:  # normal +e_a: u = b, v = cc
                nu, nv = n[b], n[cc]
            p00 = grid[:-1, :-1]
            p10 = grid[1:, :-1]
            p11 = grid[1:, 1:]
            p01 = grid[:-1, 1:]
            if pattern == "uniform":
                main = np.ones((nu, nv), dtype=bool)
            else:
                u = np.arange(nu) + 0.5 - nu / 2.0
                w = np.arange(nv) + 0.5 - nv / 2.0
                main = (u[:, None] * w[None, :]) >= 0
            t1 = np.where(main[..., None], np.stack([p00, p10, p11], -1), np.stack([p00, p10, p01], -1))
            t2 = np.where(main[..., None], np.stack([p00, p11, p01], -1), np.stack([p10, p11, p01], -1))
            faces += [t1.reshape(-1, 3), t2.reshape(-1, 3)]
    mesh = Mesh(verts, np.vstack(faces))
    check(mesh)
    return mesh


def cube(n: int = 10, size: float = 0.1, center: Sequence[float] = (0.0, 0.0, 0.0),
         pattern: str = "radial") -> Mesh:
    """A cube of edge ``size`` [m] centred on ``center``, every face an
    ``n`` x ``n`` grid of squares split into two triangles: ``6 n^2 + 2``
    vertices (602, 1352, 2402, 9602 for n = 10, 15, 20, 40), ``12 n^2``
    faces. The bottom face is z = center_z - size/2. See :func:`box` for
    the diagonal ``pattern``."""
    return box(n, n, n, size=(size, size, size), center=center, pattern=pattern)


# --------------------------------------------------------------------------
# spheres
# --------------------------------------------------------------------------
def _orient_outward_about(verts: np.ndarray, faces: np.ndarray, origin: np.ndarray) -> np.ndarray:
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    n = np.cross(b - a, c - a)
    inward = np.einsum("ij,ij->i", n, (a + b + c) / 3.0 - origin) < 0
    faces = faces.copy()
    faces[inward] = faces[inward][:, ::-1]
    return faces


def icosphere(subdivisions: int = 3, radius: float = 0.05,
              center: Sequence[float] = (0.0, 0.0, 0.0)) -> Mesh:
    """A subdivided icosahedron on a sphere of ``radius`` [m]:
    ``10 * 4**subdivisions + 2`` vertices."""
    import trimesh

    t = trimesh.creation.icosphere(subdivisions=int(subdivisions), radius=float(radius))
    v = np.asarray(t.vertices, dtype=np.float64)
    f = _orient_outward_about(v, np.asarray(t.faces, dtype=np.int64), np.zeros(3))
    mesh = Mesh(v + np.asarray(center, dtype=np.float64), f)
    check(mesh)
    return mesh


def _tangent_basis(p: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    helper = np.where(np.abs(p[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    t1 = np.cross(p, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(p, t1)
    return t1, t2


def irregular_sphere(n: int = 1000, radius: float = 0.05, seed: int = 0,
                     jitter: float = 0.45, min_spacing: float = 0.4) -> Mesh:
    """``n`` scattered points on a sphere, triangulated by their convex hull.

    The points start on a Fibonacci lattice (spacing ``d`` of a hexagonal
    packing of ``n`` points) and are moved in the tangent plane by a
    random offset of up to ``jitter * d``; points that land closer than
    ``min_spacing * d`` to another are drawn again (with a shrinking jitter
    if needed), so there are no near-coincident points and no sliver
    triangles. The hull of points on a sphere is their spherical Delaunay
    triangulation. Seeded (``numpy.random.default_rng(seed)``): the same
    seed gives the same mesh. Vertex valences vary (irregular topology).
    """
    from scipy.spatial import ConvexHull, cKDTree

    n = int(n)
    if n < 12:
        raise ValueError("irregular_sphere needs n >= 12 points")
    rng = np.random.default_rng(seed)
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i + rng.uniform(0, 2 * np.pi)
    r = np.sqrt(1.0 - z * z)
    base = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    t1, t2 = _tangent_basis(base)
    d = np.sqrt(8.0 * np.pi / (np.sqrt(3.0) * n))

    def jittered(idx, amp):
        ang = rng.uniform(0, 2 * np.pi, len(idx))
        rad = amp * d * np.sqrt(rng.uniform(0, 1, len(idx)))
        p = base[idx] + rad[:, None] * (np.cos(ang)[:, None] * t1[idx] + np.sin(ang)[:, None] * t2[idx])
        return p / np.linalg.norm(p, axis=1, keepdims=True)

    pts = jittered(np.arange(n), jitter)
    amp = np.full(n, jitter)
    for it in range(200):
        pairs = cKDTree(pts).query_pairs(min_spacing * d, output_type="ndarray")
        if len(pairs) == 0:
            break
        redo = np.unique(pairs.max(axis=1))
        if it >= 20:
            amp[redo] *= 0.9
        pts[redo] = jittered(redo, amp[redo])
    else:  # pragma: no cover - does not happen for sane parameters
        raise RuntimeError("irregular_sphere could not reach the minimum spacing")
    hull = ConvexHull(pts)
    f = _orient_outward_about(pts, hull.simplices.astype(np.int64), np.zeros(3))
    mesh = Mesh(pts * radius, f)
    check(mesh)
    return mesh


# --------------------------------------------------------------------------
# breast
# --------------------------------------------------------------------------
def _march_rings(ia: np.ndarray, ta: np.ndarray, ib: np.ndarray, tb: np.ndarray) -> np.ndarray:
    """Triangulate the band between an inner ring ``ia`` and an outer ring ``ib``.

    ``ta``/``tb`` are the vertices' angles, increasing counter-clockwise
    seen from +z; the triangles are counter-clockwise seen from +z (flip
    them for a surface facing -z). Walks both rings, always advancing the
    ring whose next vertex comes first in angle.
    """
    ia = np.asarray(ia)
    ib = np.asarray(ib)
    na, nb = len(ia), len(ib)
    if na == 1:
        return np.stack([np.full(nb, ia[0]), ib, np.roll(ib, -1)], axis=1)
    two_pi = 2 * np.pi
    t0 = ta[0]
    ra = np.mod(np.asarray(ta) - t0, two_pi)
    rb = np.mod(np.asarray(tb) - t0, two_pi)
    s = int(np.argmin(np.minimum(rb, two_pi - rb)))
    ib = np.roll(ib, -s)
    rb = np.unwrap(np.roll(rb, -s))
    if rb[0] > np.pi:
        rb = rb - two_pi
    ra_ext = np.append(ra, ra[0] + two_pi)
    rb_ext = np.append(rb, rb[0] + two_pi)
    tris = []
    i = j = 0
    while i < na or j < nb:
        if j >= nb or (i < na and ra_ext[i + 1] < rb_ext[j + 1]):
            tris.append((ia[i % na], ib[j % nb], ia[(i + 1) % na]))
            i += 1
        else:
            tris.append((ia[i % na], ib[j % nb], ib[(j + 1) % nb]))
            j += 1
    return np.asarray(tris, dtype=np.int64)


def breast(resolution: int = 22, base_width: float = 0.14, base_height: float = 0.135,
           projection: float = 0.065, nipple_offset: Sequence[float] = (0.0, 0.0),
           upper_exponent: float = 1.5, lower_exponent: float = 3.0,
           areola_height: float = 0.003, areola_radius: float = 0.015,
           base_rings: int = None, convex: bool = True) -> Mesh:
    """A procedural adult female breast on a flat chest wall.

    Frame: the chest wall is the plane z = 0 and the tissue lies in z > 0;
    x is medio-lateral (+x lateral), y cranio-caudal (+y towards the head).
    The base (footprint) is an ellipse of ``base_width`` (along x) by
    ``base_height`` (along y) centred on the origin; the apex (nipple) is at
    height ``projection`` above the point ``nipple_offset`` (default: the
    centre of the base). A negative y offset lowers the nipple (more
    ptotic look; it also moves volume to the upper pole).

    Shape: along every ray from the apex's foot to the rim, at fraction
    ``s`` of the way, the height is ``z = (1 - s**p(theta)) * (projection
    - areola_height + areola_height * exp(-(d/areola_radius)**2))``, with
    ``d`` the in-plane distance to the apex. The exponent ``p`` blends
    (with sin theta) from ``upper_exponent`` on the upper pole (a nearly
    straight, cone-like slope) to ``lower_exponent`` on the lower pole
    (rounded and full), so the lower pole is fuller than the upper one: with
    the defaults 55 % of the volume lies below the nipple's level, the
    45:55 upper:lower pole proportion, straight-to-concave upper slope and
    convex lower pole that Mallucci P, Branford OA (J Plast Reconstr
    Aesthet Surg 2012;65:8-16, "Concepts in aesthetic breast dimensions:
    analysis of the ideal breast") found in 100 natural breasts (their
    ratio is of pole heights in profile; a convex model can only make the
    upper slope straight, not concave). For a constant ``p >= 1`` and no
    areola this height is a concave function
    of position (``s`` is the gauge of the convex base ellipse about the
    apex), i.e. the solid is convex; the blended exponents and the broad,
    low areola mound (3 mm over 1.5 cm) keep every dome vertex on the
    convex hull. With ``convex=True`` (default) the dome is triangulated
    by the convex hull of its vertices, so every edge of the mesh is convex
    (no reflex dihedral), which the model (MODEL.md section 1) assumes.
    There is no protruding nipple: it would make the shape non-convex.

    Realistic sizes (defaults: 14 cm x 13.5 cm base, 6.5 cm projection,
    about 480 ml, a C-cup-like size). The ranges below are typical values
    from the plastic-surgery literature as we recall it, not numbers quoted
    from one table (the Tebbetts and Mallucci references were checked
    against their abstracts; check the others before quoting them):

    - base width typically 11-16 cm; implant selection starts from it
      (Tebbetts JB, Plast Reconstr Surg 2002;109:1396-1409, "A system for
      breast implant selection based on patient tissue characteristics and
      implant-soft tissue dynamics");
    - projection of the mound from the chest wall about 5-7 cm for B-D
      cups; anthropometric protocols measuring base, projection and
      nipple position: Westreich M, Plast Reconstr Surg 1997;100:468-479,
      "Anthropomorphic breast measurement: protocol and results in 50 women
      with aesthetically perfect breasts and clinical application";
    - volume roughly 250-350 ml for an A/B cup, 400-600 ml for a C/D cup,
      and well above 700 ml in hypertrophy (e.g. Sigurdson LJ, Kirkland SA,
      Plast Reconstr Surg 2006;118:313-320, "Breast volume determination in
      breast hypertrophy: an accurate method using two anthropomorphic
      measurements"; Turner AJ, Dujon DG, Br J Plast Surg 2005;58:290-298,
      "Predicting cup size after reduction mammaplasty").

    Mesh: the dome is ``resolution`` rings around the apex (ring k has 6k
    vertices, spaced evenly in arc length along each ray), the base is a
    flat elliptical disc of ``base_rings`` rings (default chosen so that its
    radial spacing matches the dome's) sharing the dome's rim vertices. About
    ``5 resolution**2`` vertices: 22 (default) gives about 2,450, 44
    about 9,900; the smallest triangle angle is above 20
    degrees. Use :func:`base_nodes` for the vertices on the chest wall
    (the rim included).
    """
    K = int(resolution)
    if K < 2:
        raise ValueError("resolution must be at least 2")
    ax, ay = 0.5 * float(base_width), 0.5 * float(base_height)
    h = float(projection)
    apx, apy = (float(nipple_offset[0]), float(nipple_offset[1]))
    if (apx / ax) ** 2 + (apy / ay) ** 2 >= 1.0:
        raise ValueError("nipple_offset must lie inside the base ellipse")
    if not (1.0 <= upper_exponent and 1.0 <= lower_exponent):
        raise ValueError("the exponents must be >= 1 for a convex shape")

    def ray_length(theta):
        # distance from the apex foot to the ellipse rim along direction theta
        cx, cy = np.cos(theta), np.sin(theta)
        A = (cx / ax) ** 2 + (cy / ay) ** 2
        B = 2 * (apx * cx / ax ** 2 + apy * cy / ay ** 2)
        C = (apx / ax) ** 2 + (apy / ay) ** 2 - 1.0
        return (-B + np.sqrt(B * B - 4 * A * C)) / (2 * A)

    def exponent(theta):
        # upper pole (+y): upper_exponent; lower pole (-y): lower_exponent
        mid = 0.5 * (upper_exponent + lower_exponent)
        return mid + 0.5 * (upper_exponent - lower_exponent) * np.sin(theta)

    def height(s, theta, d):
        env = h - areola_height + areola_height * np.exp(-(d / areola_radius) ** 2)
        return (1.0 - s ** exponent(theta)) * env

    def dome_point(frac, theta):
        """Points at arc-length fraction ``frac`` along the rays ``theta``."""
        theta = np.asarray(theta, dtype=np.float64)
        R = ray_length(theta)
        S = np.linspace(0.0, 1.0, 801)[None, :]
        d = S * R[:, None]
        z = height(S, theta[:, None], d)
        seg = np.sqrt(np.diff(d, axis=1) ** 2 + np.diff(z, axis=1) ** 2)
        arc = np.concatenate([np.zeros((len(theta), 1)), np.cumsum(seg, axis=1)], axis=1)
        arc /= arc[:, -1:]
        s = np.array([np.interp(frac, arc[i], S[0]) for i in range(len(theta))])
        dd = s * R
        zz = height(s, theta, dd)
        zz = np.where(s >= 1.0, 0.0, zz)
        return np.stack([apx + dd * np.cos(theta), apy + dd * np.sin(theta), zz], axis=1)

    verts = [np.array([[apx, apy, h]])]
    ring_idx = [np.array([0])]
    ring_theta = [np.array([0.0])]
    count = 1
    for k in range(1, K + 1):
        nk = 6 * k
        th = (np.arange(nk) + 0.5 * (k % 2)) * 2 * np.pi / nk
        p = dome_point(k / K, th)
        verts.append(p)
        ring_idx.append(np.arange(count, count + nk))
        ring_theta.append(th)
        count += nk
    rim_idx = ring_idx[-1]
    rim_pts = verts[-1]
    faces = []
    for k in range(K):
        faces.append(_march_rings(ring_idx[k], ring_theta[k], ring_idx[k + 1], ring_theta[k + 1]))

    # base disc: rings from the ellipse centre, sharing the rim vertices
    rim_phi = np.arctan2(rim_pts[:, 1] / ay, rim_pts[:, 0] / ax)  # elliptic angle
    if base_rings is None:
        # dome spacing along a ray vs base spacing from the centre
        four = np.array([0.0, np.pi / 2, np.pi, -np.pi / 2])
        rays = np.stack([dome_point(k / K, four) for k in range(K + 1)])  # (K+1, 4, 3)
        dome_arc = np.linalg.norm(np.diff(rays, axis=0), axis=2).sum(axis=0).mean()
        mean_r = 0.5 * (ax + ay)
        base_rings = max(2, int(round(K * mean_r / dome_arc)))
    Kb = int(base_rings)
    n_rim = len(rim_idx)
    # order the rim by elliptic angle
    order = np.argsort(rim_phi)
    b_idx = [rim_idx[order]]
    b_phi = [rim_phi[order]]
    for j in range(Kb - 1, 0, -1):
        nj = max(6, int(round(n_rim * j / Kb)))
        ph = (np.arange(nj) + 0.5 * ((Kb - j) % 2)) * 2 * np.pi / nj - np.pi
        frac = j / Kb
        p = np.stack([frac * ax * np.cos(ph), frac * ay * np.sin(ph), np.zeros(nj)], axis=1)
        verts.append(p)
        b_idx.append(np.arange(count, count + nj))
        b_phi.append(ph)
        count += nj
    verts.append(np.zeros((1, 3)))
    b_idx.append(np.array([count]))
    b_phi.append(np.array([0.0]))
    count += 1
    for j in range(len(b_idx) - 1):
        inner, outer = b_idx[j + 1], b_idx[j]
        t = _march_rings(inner, b_phi[j + 1], outer, b_phi[j])
        faces.append(t[:, ::-1])  # the base faces -z
    v = np.vstack(verts)
    n_dome = 1 + 3 * K * (K + 1)
    dome_faces = np.vstack(faces[:K])
    base_faces = np.vstack(faces[K:])
    if convex:
        hull_faces = _dome_hull_faces(v, n_dome)
        if hull_faces is not None:
            dome_faces = hull_faces
    mesh = Mesh(v, np.vstack([dome_faces, base_faces]))
    check(mesh)
    return mesh


def _dome_hull_faces(v: np.ndarray, n_dome: int):
    """The dome triangulated by the convex hull of its vertices (exactly
    convex edges), or None if the hull does not use every dome vertex or
    does not end at the rim."""
    from scipy.spatial import ConvexHull

    dome = v[:n_dome]
    hull = ConvexHull(dome)
    if len(hull.vertices) != n_dome:
        return None
    f = hull.simplices.astype(np.int64)
    on_base = np.all(dome[f][:, :, 2] == 0.0, axis=1)
    f = f[~on_base]
    f = _orient_outward_about(dome, f, dome.mean(axis=0))
    return f


def base_nodes(mesh: Mesh, z: float = 0.0, tol: float = 1e-9) -> np.ndarray:
    """Boolean mask of the vertices on the plane ``z`` (within ``tol`` [m]),
    e.g. the chest-wall nodes of :func:`breast` (rim included) or the
    bottom face of a cube (``z=-size/2``)."""
    return np.abs(mesh.vertices[:, 2] - z) <= tol


#: The anatomical breast's landmarks, m: the nipple's height above the
#: areola and its radius (adult nipples are about 1 cm across and project
#: 4-6 mm), the areola's radius (3-5 cm across).
NIPPLE_HEIGHT = 0.005
NIPPLE_RADIUS = 0.0055
AREOLA_RADIUS = 0.02


def breast_anatomical(resolution: int = 22, nipple_height: float = NIPPLE_HEIGHT,
                      nipple_radius: float = NIPPLE_RADIUS, **kwargs) -> Mesh:
    """:func:`breast` (same frame, sizes and node count: about 2,450 with
    the default ``resolution``) with a nipple on the areola mound: the dome
    rises by ``nipple_height * exp(-(d / nipple_radius)**4)`` at the
    in-plane distance ``d`` from the apex (a flat-topped bump with steep
    sides). The surface is no longer convex, so it is for the solid model
    (tetrahedra; the mass-spring Schemes A and B assume convex edges) and it
    is triangulated along the rings, not by the convex hull. With the rings
    about 4.5 mm apart the nipple is carried by the apex and the first two
    rings: a landmark, not a resolved shape. :func:`areola_nodes` marks the
    areola; :func:`base_nodes` the chest wall. ``kwargs`` go to :func:`breast`."""
    if not (nipple_height >= 0 and nipple_radius > 0):
        raise ValueError("nipple_height must be >= 0 and nipple_radius > 0 (m)")
    kwargs.setdefault("convex", False)
    mesh = breast(resolution=resolution, **kwargs)
    v = np.array(mesh.vertices, dtype=np.float64)
    apex = v[0, :2]  # breast() puts the apex first
    d = np.linalg.norm(v[:, :2] - apex, axis=1)
    dome = v[:, 2] > 0.0
    v[dome, 2] += nipple_height * np.exp(-(d[dome] / nipple_radius) ** 4)
    out = Mesh(v, np.asarray(mesh.faces))
    check(out)
    return out


def areola_nodes(mesh: Mesh, radius: float = AREOLA_RADIUS) -> np.ndarray:
    """Boolean mask of the dome vertices within ``radius`` (m, in the chest
    wall's plane) of the apex of :func:`breast` or :func:`breast_anatomical`
    (the highest vertex): the areola, for drawing it."""
    v = np.asarray(mesh.vertices)
    apex = v[int(np.argmax(v[:, 2])), :2]
    return (np.linalg.norm(v[:, :2] - apex, axis=1) <= radius) & (v[:, 2] > 0.0)
