"""Hidden stiff lumps (issue 10): can a fingertip find them by force, and
does the default model feel them as the FEM does?

    volspring validate [--quick]   # writes lumps.md / lumps.json / lumps.png

1. Contrast. A sphere lump (radius 5, 10, 15 mm; E 3x and 10x the tissue's
   3 kPa, nu 0.45 in both) lies under a press point at depth 5, 15, 25 mm,
   the depth being the tissue between the skin point and the lump's
   nearest point, measured along the skin's inward normal there (the lump's
   centre is at depth + radius on that normal). A rigid sphere of R = 8 mm
   (a fingertip) is pressed 4 mm above the lump (F_on) and at the mirror
   point x -> -x (F_off: the same thickness and curvature on the block and
   the dome, which are both symmetric in x, and 80 / 40 mm from the lump).
   The contrast F_on/F_off of the default model (``vs.Model`` with
   ``inclusions``) is compared with the P2 FEM's (the lump meshed
   conforming, :mod:`.fem_lumps`): goal, their ratio within 15%.
2. Detection map: the force at 4 mm over a 7x7 grid at 5 mm pitch centred
   over a lump, the model's against the FEM's: goal, Pearson r >= 0.95.
3. A scripted trainee on ten seeded cases inside the dome (the trainer's
   own case generator and scoring, :mod:`volspring.apps.trainer`): it
   presses a grid at 4 mm, divides by the same grid on normal tissue (the
   case without lumps), marks the local maxima whose excess is at least
   the 15% a hand can tell, and is scored.

Why 4 mm: a fingertip palpates by pressing a few millimetres; at 4 mm its
contact radius sqrt(R d) = 5.7 mm is the size of the lumps sought, the
press stays well below the 3R/4 = 6 mm the model allows, and it is one of
the fidelity report's two press depths (where the homogeneous model was
measured against the same FEM).
"""
from __future__ import annotations

import json
import time
from typing import Dict, List, Optional

import numpy as np

from ..geometry import shapes
from ..geometry.press import local_edge, press_mesh
from .fem_lumps import FineZone, Lump, LumpFEM
from .report import jsonable as _jsonable

E0 = 3000.0
NU0 = 0.45
MASS0 = 0.1
TIP_R = 0.008
PRESS_DEPTH = 0.004
LUMP_DEPTHS = (0.005, 0.015, 0.025)
LUMP_RADII = (0.005, 0.010, 0.015)
CONTRASTS = (3.0, 10.0)
TOL_CONTRAST = 0.15       # the perception budget: a 15% force difference is what a hand tells apart
R_MAP = 0.95
WEBER = 0.15              # the trainee's threshold on force excess over normal tissue, same budget
EDGE = 0.003              # surface edge under the tool (m); the FEM's convergence is measured at 4.5 and 3 mm
# The study's edge: on two shared cores the 3 mm mesh (about 70,000 dofs) is
# minutes of factorisation per lump modulus; the FEM convergence rows give
# what 4.5 mm changes in the force and the contrast.
EDGE_STUDY = 0.0045
ZONE_R = 0.010            # radius of the fine zone around a press point (m)
MAP_N, MAP_PITCH = 7, 0.005
TRAINEE_PITCH = 0.015
TRAINEE_RESOLUTION = 14  # the dome's rings: 1,010 nodes, a press ~2 s (the trainer's 22 rings: ~30 s)
N_TRAINEE_CASES = 10


# ---------------------------------------------------------------------------
# shapes and geometry
# ---------------------------------------------------------------------------
def _normals(V, F):
    n = np.zeros_like(V)
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    for k in range(3):
        np.add.at(n, F[:, k], fn)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def surface_point_above(mesh, xy) -> np.ndarray:
    """The point of the upward-facing surface over (x, y) (m): the shapes
    here are height fields over their base."""
    V, F = mesh.vertices, mesh.faces
    t = V[F]
    up = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])[:, 2] > 0
    p = np.asarray(xy, float)
    for a, b, c in t[up]:
        m = np.array([[b[0] - a[0], c[0] - a[0]], [b[1] - a[1], c[1] - a[1]]])
        try:
            s, u = np.linalg.solve(m, p - a[:2])
        except np.linalg.LinAlgError:
            continue
        if s >= -1e-12 and u >= -1e-12 and s + u <= 1 + 1e-12:
            return a + s * (b - a) + u * (c - a)
    raise ValueError(f"no upward surface over {tuple(p)}")


def shape_specs() -> List[dict]:
    """The block of the fidelity report (0.2 x 0.2 x 0.1 m, base fixed) and
    the dome of vs.shapes.breast (chest wall fixed), each with its press
    point over the lump (x < 0) and its mirror."""
    return [
        dict(name="block", mesh=shapes.box(8, 8, 4, size=(0.2, 0.2, 0.1)),
             fixed=lambda V: V[:, 2] < -0.05 + 1e-9, on_xy=(-0.04, 0.0), h_max=0.025),
        dict(name="breast", mesh=shapes.breast(resolution=8),
             fixed=lambda V: np.abs(V[:, 2]) < 1e-9, on_xy=(-0.02, 0.0), h_max=0.012),
    ]


def refined_surface(spec, centres, edge=EDGE, radius=ZONE_R):
    """The shape's surface refined under every press centre (the same
    surface for the model and the FEM)."""
    m = spec["mesh"]
    for c in centres:
        m = press_mesh(m, c, TIP_R, PRESS_DEPTH, edge=edge, radius=radius)
    return m


def press_points(mesh, centres):
    """Nearest vertex and inward normal of each centre."""
    V, F = mesh.vertices, mesh.faces
    N = _normals(V, F)
    nodes = [int(np.argmin(np.linalg.norm(V - np.asarray(c), axis=1))) for c in centres]
    return nodes, -N[nodes]


def lump_under(point, inward, depth, radius, E) -> Lump:
    """A sphere lump whose nearest point is ``depth`` below ``point`` along
    the inward normal."""
    return Lump.sphere(np.asarray(point) + (depth + radius) * np.asarray(inward), radius, E)


# ---------------------------------------------------------------------------
# the two sides
# ---------------------------------------------------------------------------
def vs_inclusions(lumps):
    import volspring as vs
    return [vs.Inclusion(center=tuple(L.center), radius=tuple(L.radii) if len(set(L.radii)) > 1 else L.radii[0],
                         E=L.E, nu=L.nu) for L in lumps]


def engine_has_inclusions() -> bool:
    import volspring as vs
    return hasattr(vs, "Inclusion")


def vs_model(mesh, fixed, lumps=()):
    from ..core import Material, Model
    kw = {"inclusions": vs_inclusions(lumps)} if lumps else {}
    return Model(mesh, Material(E0, NU0, MASS0), fixed=fixed, **kw)


def vs_forces(model, mesh, nodes, dirs) -> List[Optional[float]]:
    out = []
    for nd, d in zip(nodes, dirs):
        try:
            out.append(model.press(at=mesh.vertices[nd], depth=PRESS_DEPTH, tip_radius=TIP_R, direction=d)["force_N"])
        except Exception:  # noqa: BLE001 - a failed press is reported as a missing value
            out.append(None)
    return out


def fem_forces(fem, nodes, dirs) -> List[float]:
    return [r["force_N"] for r in fem.press_map(nodes, dirs, TIP_R, PRESS_DEPTH)]


# ---------------------------------------------------------------------------
# 1. contrast
# ---------------------------------------------------------------------------
def settings(quick: bool) -> dict:
    """What a run computes. The P2 FEM costs minutes per lump case on two
    shared cores (about 70,000 dofs for the 3 mm edge under two press
    points, one sparse LU per lump modulus), so the full run takes a
    subset of the depth x radius x contrast grid: every depth at r = 10 mm
    and every radius at 5 mm, both contrasts, on the block; 5 and 15 mm at
    10x on the dome. The quick run (CI) has one case on a coarser mesh."""
    if quick:
        return {"edge": EDGE_STUDY, "contrast": {"block": [(0.005, 0.010, (10.0,))], "breast": []},
                "maps": (), "trainee_seeds": (), "trainee_pitch": TRAINEE_PITCH, "fem_convergence": False}
    block = [(d, 0.010, CONTRASTS) for d in LUMP_DEPTHS] + [(0.005, r, (10.0,)) for r in LUMP_RADII if r != 0.010]
    return {"edge": EDGE_STUDY, "contrast": {"block": block, "breast": [(0.005, 0.010, CONTRASTS)]},
            "maps": ((0.005, 0.010, 10.0),), "trainee_seeds": tuple(range(N_TRAINEE_CASES)),
            "trainee_pitch": TRAINEE_PITCH, "fem_convergence": True}


def contrast_study(quick: bool, with_model: bool = True, progress=None) -> List[dict]:
    rows = []
    s = settings(quick)
    todo, edge = s["contrast"], s["edge"]
    for spec in shape_specs():
        cases = todo[spec["name"]]
        if not cases:
            continue
        on = surface_point_above(spec["mesh"], spec["on_xy"])
        off = surface_point_above(spec["mesh"], (-spec["on_xy"][0], spec["on_xy"][1]))
        mesh = refined_surface(spec, [on, off], edge=edge)
        V, F = mesh.vertices, mesh.faces
        fixed = spec["fixed"](V)
        nodes, dirs = press_points(mesh, [on, off])
        base = None
        if with_model:
            t0 = time.perf_counter()
            base_model = vs_model(mesh, fixed)
            base = vs_forces(base_model, mesh, nodes, dirs)
            t_base = time.perf_counter() - t0
        for depth, radius, ratios in cases:
            geo = lump_under(V[nodes[0]], dirs[0], depth, radius, E0)
            t0 = time.perf_counter()
            zones = [FineZone(tuple(V[n]), ZONE_R, edge) for n in nodes]
            fem_mesh = None
            for ratio in ratios:
                lump = Lump(geo.center, geo.radii, ratio * E0)
                t1 = time.perf_counter()
                fem = LumpFEM(V, F, E0, NU0, fixed, [lump], spec["h_max"], zones, mesh=fem_mesh)
                fem_mesh = fem.mesh_lumps
                f_on, f_off = fem_forces(fem, nodes, dirs)
                t_fem = time.perf_counter() - t1
                row = {"shape": spec["name"], "depth_m": depth, "radius_m": radius, "ratio_E": ratio,
                       "center_m": list(lump.center), "F_fem_on_N": f_on, "F_fem_off_N": f_off,
                       "contrast_fem": f_on / f_off, "fem_dofs": int(fem.ndof),
                       "fem_lump_tets": int((fem.region == 1).sum()), "t_fem_s": t_fem,
                       "n_surface": int(len(V)), "local_edge_m": local_edge(mesh, V[nodes[0]], 0.005)}
                del fem
                if with_model:
                    t1 = time.perf_counter()
                    try:
                        model = vs_model(mesh, fixed, [lump])
                        m_on, m_off = vs_forces(model, mesh, nodes, dirs)
                        # the same elements without the lump: separates the
                        # lump's own stiffening from the elements refined
                        # around it (which change the on-press by themselves)
                        h_on, h_off = vs_forces(model.with_inclusions([]), mesh, nodes, dirs)
                        row.update({"F_model_same_elements_on_N": h_on, "F_model_same_elements_off_N": h_off})
                    except Exception as e:  # noqa: BLE001 - reported in the row
                        m_on = m_off = None
                        row["error"] = f"{type(e).__name__}: {e}"
                    row.update({"F_model_on_N": m_on, "F_model_off_N": m_off,
                                "F_model_homog_on_N": base[0], "F_model_homog_off_N": base[1],
                                "t_model_s": time.perf_counter() - t1})
                    if m_on and m_off:
                        row["contrast_model"] = m_on / m_off
                        row["contrast_ratio"] = row["contrast_model"] / row["contrast_fem"]
                rows.append(row)
                if progress:
                    progress(f"{spec['name']} d={depth * 1000:.0f} r={radius * 1000:.0f} {ratio:.0f}x")
    return rows


# ---------------------------------------------------------------------------
# 2. detection map
# ---------------------------------------------------------------------------
def map_grid(centre_xy, n=MAP_N, pitch=MAP_PITCH):
    h = (n - 1) / 2 * pitch
    g = np.linspace(-h, h, n)
    X, Y = np.meshgrid(centre_xy[0] + g, centre_xy[1] + g, indexing="ij")
    return X, Y


def detection_map(depth, radius, ratio, n=MAP_N, pitch=MAP_PITCH, with_model=True, edge=EDGE_STUDY) -> dict:
    """Force at 4 mm over an n x n grid above a lump on the block."""
    spec = shape_specs()[0]
    c = surface_point_above(spec["mesh"], spec["on_xy"])
    half = (n - 1) / 2 * pitch * np.sqrt(2)
    mesh = refined_surface(spec, [c], edge=edge, radius=half + ZONE_R)
    V, F = mesh.vertices, mesh.faces
    fixed = spec["fixed"](V)
    X, Y = map_grid(spec["on_xy"], n, pitch)
    pts = [surface_point_above(spec["mesh"], (x, y)) for x, y in zip(X.ravel(), Y.ravel())]
    nodes, dirs = press_points(mesh, pts)
    cn, cd = press_points(mesh, [c])
    lump = lump_under(V[cn[0]], cd[0], depth, radius, ratio * E0)
    t0 = time.perf_counter()
    # fine under every press point, graded into the depth (a hemisphere of
    # the map's size at the tool's edge would double the dofs)
    fem = LumpFEM(V, F, E0, NU0, fixed, [lump], spec["h_max"],
                  [FineZone(tuple(V[k]), pitch / 2, edge) for k in nodes])
    ff = np.array(fem_forces(fem, nodes, dirs)).reshape(n, n)
    out = {"depth_m": depth, "radius_m": radius, "ratio_E": ratio, "n": n, "pitch_m": pitch, "edge_m": edge,
           "x_m": X.tolist(), "y_m": Y.tolist(), "F_fem_N": ff.tolist(), "fem_dofs": int(fem.ndof),
           "t_fem_s": time.perf_counter() - t0, "n_surface": int(len(V)), "center_m": list(lump.center)}
    del fem
    if with_model:
        t0 = time.perf_counter()
        model = vs_model(mesh, fixed, [lump])
        fm = vs_forces(model, mesh, nodes, dirs)
        out["t_model_s"] = time.perf_counter() - t0
        if None not in fm:
            fm = np.array(fm).reshape(n, n)
            out["F_model_N"] = fm.tolist()
            out["pearson_r"] = float(np.corrcoef(fm.ravel(), ff.ravel())[0, 1])
            # the shape of the bump alone: each map over its own far-field level
            out["peak_excess_fem"] = float(ff.max() / ff.min() - 1)
            out["peak_excess_model"] = float(fm.max() / fm.min() - 1)
    return out


# ---------------------------------------------------------------------------
# 3. the scripted trainee
# ---------------------------------------------------------------------------
def trainee_grid(mesh, fixed, pitch=TRAINEE_PITCH, margin=0.8):
    """Press points on an xy grid of ``pitch`` over the dome, inside
    ``margin`` of the base ellipse (the rim is too thin to press 4 mm)."""
    V = mesh.vertices
    base = V[fixed]
    ax, ay = np.abs(base[:, 0]).max(), np.abs(base[:, 1]).max()
    g = np.arange(-ax, ax + 1e-9, pitch)
    h = np.arange(-ay, ay + 1e-9, pitch)
    gx, gy = np.meshgrid(g - (g.mean()), h - h.mean(), indexing="ij")
    inside = (gx / ax) ** 2 + (gy / ay) ** 2 <= margin ** 2
    return gx, gy, inside


def trainee_marks(F, F0, gx, gy, inside, threshold=WEBER):
    """Local maxima (8-neighbourhood, on the pressed grid) of F/F0 - 1 at
    least ``threshold``: the grid points a hand would mark."""
    rel = np.full(F.shape, -np.inf)
    rel[inside] = F[inside] / F0[inside] - 1
    marks = []
    nx, ny = rel.shape
    for i in range(nx):
        for j in range(ny):
            if not inside[i, j] or rel[i, j] < threshold:
                continue
            nb = rel[max(0, i - 1):i + 2, max(0, j - 1):j + 2]
            if rel[i, j] >= nb.max():
                marks.append((i, j, float(rel[i, j])))
    return rel, marks


class Trainee:
    """The scripted trainee on the dome: its press grid, and the grid's
    forces on normal tissue (the dome without lumps), pressed once."""

    def __init__(self, pitch=TRAINEE_PITCH, threshold=WEBER, reference="same_elements"):
        import volspring as vs
        # the trainer's dome, fewer rings: the same surface to 0.1 mm, so
        # its cases (placed in the 22-ring dome) fit; a press costs ~2 s
        self.mesh = shapes.breast(resolution=TRAINEE_RESOLUTION)
        self.fixed = np.asarray(shapes.base_nodes(self.mesh), bool)
        self.gx, self.gy, self.inside = trainee_grid(self.mesh, self.fixed, pitch)
        self.pitch, self.threshold = pitch, threshold
        self.idx = np.argwhere(self.inside)
        pts = [surface_point_above(self.mesh, (self.gx[i, j], self.gy[i, j])) for i, j in self.idx]
        self.nodes, self.dirs = press_points(self.mesh, pts)
        if reference not in ("same_elements", "plain"):
            raise ValueError(f"reference = {reference!r}: 'same_elements' or 'plain'")
        self.reference = reference
        t0 = time.perf_counter()
        self.F0 = None
        if reference == "plain":
            self.F0 = self.grid_forces(vs.Model(self.mesh, vs.Material(E0, NU0, MASS0), fixed=self.fixed))
        self.t_normal = time.perf_counter() - t0

    def grid_forces(self, model):
        F = np.full(self.gx.shape, np.nan)
        for (i, j), f in zip(self.idx, vs_forces(model, self.mesh, self.nodes, self.dirs)):
            F[i, j] = np.nan if f is None else f
        return F

    def play(self, case) -> dict:
        """Press the grid on the case, mark, score (the trainer's scoring)."""
        import volspring as vs
        from ..apps.trainer import case_lumps, lump_depths, score_marks
        t1 = time.perf_counter()
        # a model of its own, its elements refined around the lumps (the
        # plain model's coarse elements, re-used by with_inclusions, would
        # over-stiffen them). Normal tissue is the same elements without the
        # lumps: against the plain dome's own elements the forces differ by
        # a median 4-6% and up to 23% where nothing is hidden (the contact
        # patch spans a few nodes of the 6 mm surface), which a 15%
        # threshold marks as lumps.
        model = vs.Model(self.mesh, vs.Material(E0, NU0, MASS0), fixed=self.fixed,
                         inclusions=case_lumps(vs, case))
        F = self.grid_forces(model)
        F0 = self.F0 if self.reference == "plain" else self.grid_forces(model.with_inclusions([]))
        ok = self.inside & np.isfinite(F) & np.isfinite(F0)
        rel, marks = trainee_marks(F, F0, self.gx, self.gy, ok, self.threshold)
        V = self.mesh.vertices
        row_of = {(int(i), int(j)): k for k, (i, j) in enumerate(self.idx)}
        mark_pts = [V[self.nodes[row_of[(i, j)]]].tolist() for i, j, _ in marks]
        info = lump_depths(case)
        sc = score_marks(case, mark_pts, [d["surface_point"] for d in info], depths=[d["depth_m"] for d in info])
        lumps = [{"center_m": l["center"], "radius_m": l["radius"], "ratio_E": l["E"] / E0,
                  "depth_m": d["depth_m"], "found": s["found"], "error_m": s["error_m"],
                  "peak_excess": _peak_near(rel, self.gx, self.gy, d["surface_point"], l["radius"])}
                 for l, d, s in zip(case["lumps"], info, sc["lumps"])]
        far = np.ones(rel.shape, bool)
        for d, l in zip(info, case["lumps"]):
            far &= np.hypot(self.gx - d["surface_point"][0], self.gy - d["surface_point"][1]) > l["radius"] + 0.02
        far &= ok
        return {"seed": case.get("seed"), "lumps": lumps,
                "far_rel_median_abs": float(np.median(np.abs(rel[far]))) if far.any() else None,
                "far_rel_max": float(rel[far].max()) if far.any() else None, "marks_m": mark_pts, "mark_excess": [m[2] for m in marks],
                "hits": sc["hits"], "misses": sc["misses"], "false_marks": sc["false_marks"],
                "mean_error_m": sc["mean_error_m"], "t_s": time.perf_counter() - t1,
                "failed_presses": int((self.inside & ~np.isfinite(F)).sum()),
                "rel_map": np.where(np.isfinite(rel), rel, np.nan).tolist()}


def trainee_study(seeds=tuple(range(N_TRAINEE_CASES)), pitch=TRAINEE_PITCH, progress=None, partial=None) -> dict:
    """The trainee on the trainer's seeded dome cases (1 lump for even
    seeds, 2 for odd where the generator fits two). ``partial(rows)`` is
    called after every case."""
    from ..apps.trainer import CaseError, random_case
    tr = Trainee(pitch)
    rows = []
    for seed in seeds:
        try:
            case = random_case(int(seed), n_lumps=1 + int(seed) % 2, shape="dome", material={"E": E0, "nu": NU0})
        except CaseError:
            # the generator found no room for a second lump with this seed: one lump
            case = random_case(int(seed), n_lumps=1, shape="dome", material={"E": E0, "nu": NU0})
        rows.append(tr.play(case))
        if partial:
            partial(rows)
        if progress:
            progress(f"trainee seed {seed}")
    tot = {k: sum(r[k] for r in rows) for k in ("hits", "misses", "false_marks")}
    errs = [l["error_m"] for r in rows for l in r["lumps"] if l["error_m"] is not None]
    return {"pitch_m": pitch, "threshold": tr.threshold, "n_presses": int(len(tr.idx)), "reference": tr.reference,
            "gx_m": tr.gx.tolist(), "gy_m": tr.gy.tolist(),
            "cases": rows, "totals": tot, "lumps_total": sum(len(r["lumps"]) for r in rows),
            "mean_error_m": float(np.mean(errs)) if errs else None}


def _peak_near(rel, gx, gy, point, radius):
    """The largest force excess on the grid within the lump's radius + 10 mm
    of its skin point (what the trainee could have felt there)."""
    d = np.hypot(gx - point[0], gy - point[1])
    sel = (d <= radius + 0.010) & np.isfinite(rel)
    return float(rel[sel].max()) if sel.any() else None


# ---------------------------------------------------------------------------
# FEM convergence
# ---------------------------------------------------------------------------
CONV_LEVELS = ((0.0045, 1.5), (0.003, 1.0))


def fem_convergence(depth=0.005, radius=0.010, ratio=10.0, levels=CONV_LEVELS) -> dict:
    """The block's lump case at two mesh levels (a third, 2 mm, is some
    170,000 dofs: more than two shared cores factor in the run): the surface edge under
    the tool (and the interior zone there) and the lump's edge together."""
    spec = shape_specs()[0]
    on = surface_point_above(spec["mesh"], spec["on_xy"])
    off = surface_point_above(spec["mesh"], (-spec["on_xy"][0], spec["on_xy"][1]))
    rows = []
    for edge, scale in levels:
        mesh = refined_surface(spec, [on, off], edge=edge)
        V, F = mesh.vertices, mesh.faces
        fixed = spec["fixed"](V)
        nodes, dirs = press_points(mesh, [on, off])
        lump = lump_under(V[nodes[0]], dirs[0], depth, radius, ratio * E0)
        zones = [FineZone(tuple(V[n]), ZONE_R, edge) for n in nodes]
        row = {"edge_m": edge, "lump_scale": scale}
        for name, lE in (("homog", E0), ("lump", ratio * E0)):
            fem = LumpFEM(V, F, E0, NU0, fixed, [lump], spec["h_max"], zones, lumps_E=[lE],
                          mesh=row.pop("_mesh", None), lump_scale=scale)
            row["_mesh"] = fem.mesh_lumps
            f = fem_forces(fem, nodes, dirs)
            row[f"F_{name}_on_N"], row[f"F_{name}_off_N"] = f
            row["fem_dofs"] = int(fem.ndof)
            del fem
        row.pop("_mesh")
        row["contrast"] = row["F_lump_on_N"] / row["F_lump_off_N"]
        rows.append(row)
    for k in range(1, len(rows)):
        for key in ("F_lump_on_N", "F_lump_off_N", "contrast"):
            rows[k][f"change_{key}"] = rows[k][key] / rows[k - 1][key] - 1
    return {"depth_m": depth, "radius_m": radius, "ratio_E": ratio, "rows": rows}


# ---------------------------------------------------------------------------
# run, goals, report
# ---------------------------------------------------------------------------
def run(quick: bool = False, progress: bool = True) -> dict:
    from tqdm import tqdm
    bar = tqdm(desc="lumps", disable=not progress)

    def tick(msg):
        bar.set_postfix_str(msg)
        bar.update()

    t0 = time.perf_counter()
    s = settings(quick)
    have = engine_has_inclusions()
    res = {"quick": bool(quick), "settings": s, "E_Pa": E0, "nu": NU0, "tip_radius_m": TIP_R, "press_depth_m": PRESS_DEPTH,
           "engine_has_inclusions": have, "timings_s": {}}
    t1 = time.perf_counter()
    res["contrast"] = contrast_study(quick, with_model=have, progress=tick)
    res["timings_s"]["contrast"] = time.perf_counter() - t1
    if s["maps"]:
        t1 = time.perf_counter()
        res["maps"] = [detection_map(*c, with_model=have) for c in s["maps"]]
        res["timings_s"]["maps"] = time.perf_counter() - t1
        tick("maps")
    if s["fem_convergence"]:
        t1 = time.perf_counter()
        res["fem_convergence"] = fem_convergence()
        res["timings_s"]["fem_convergence"] = time.perf_counter() - t1
        tick("fem convergence")
    if have:
        t1 = time.perf_counter()
        res["trainee"] = trainee_study(s["trainee_seeds"], s["trainee_pitch"], progress=tick)
        res["timings_s"]["trainee"] = time.perf_counter() - t1
    bar.close()
    res["goals"] = goals(res)
    res["total_s"] = time.perf_counter() - t0
    return res


def goals(res) -> dict:
    cr = [r.get("contrast_ratio") for r in res["contrast"]]
    rs = [m.get("pearson_r") for m in res.get("maps", [])]
    g = {"contrast_within_15pct": (all(x is not None and abs(x - 1) <= TOL_CONTRAST for x in cr)
                                   if res["engine_has_inclusions"] else None),
         "map_r_095": (all(x is not None and x >= R_MAP for x in rs) if rs and res["engine_has_inclusions"] else None)}
    ok = [x for x in cr if x is not None]
    g["contrast_ratio_range"] = [min(ok), max(ok)] if ok else None
    g["pearson_r"] = rs
    return g


def _excess_ratio(r):
    """(C_model - 1) / (C_fem - 1): how much of the lump's extra force the
    model gives (the contrast ratio is lenient for faint lumps, whose
    contrast is near 1 on both sides)."""
    cm = r.get("contrast_model")
    return None if cm is None else (cm - 1) / (r["contrast_fem"] - 1)


def _own_excess_ratio(r):
    """The model's excess over its own elements without the lump, F_on /
    F_on(no lump) - 1, over the FEM's mirror excess."""
    h = r.get("F_model_same_elements_on_N")
    return None if not h or r.get("F_model_on_N") is None else (r["F_model_on_N"] / h - 1) / (r["contrast_fem"] - 1)


def _f(x, d=3):
    return "–" if x is None else f"{x:.{d}f}"


def report(res) -> str:
    L = ["# Hidden stiff lumps (issue 10): contrast and detection against FEM, and a scripted trainee", ""]
    how = res.get("generated_by") or f"`volspring validate{' --quick' if res['quick'] else ''}`"
    L.append(f"Generated by {how} in {res['total_s']:.0f} s. "
             f"Tissue E = {E0:.0f} Pa, nu = {NU0}; sphere lumps of E = 3x / 10x, the same nu; a rigid sphere "
             f"of R = {TIP_R * 1000:.0f} mm pressed {PRESS_DEPTH * 1000:.0f} mm along the inward normal. "
             "Lump depth: tissue from the skin point to the lump's nearest point along the inward normal. "
             "Contrast = F_on / F_off, on = over the lump, off = the mirror point x -> -x. FEM: P2 "
             "tetrahedra conforming to the lump (its own volume in the gmsh mesh), frictionless contact "
             "(validation/fem_lumps.py). Both on the same surface, refined to a "
             f"{res['settings']['edge'] * 1000:.1f} mm edge within {ZONE_R * 1000:.0f} mm of each press point; the "
             "model's elements are its own (refined around the lump, docs/model.md §15.1).")
    L.append("")
    if not res["engine_has_inclusions"]:
        L += ["**The engine has no `vs.Inclusion` in this build: only the FEM side is computed.**", ""]
    g = res["goals"]

    def pf(v):
        return "–" if v is None else ("pass" if v else "**FAIL**")

    cr = g["contrast_ratio_range"]
    L += ["## Goals", "", "| goal | tolerance | result |", "|---|---|---|",
          f"| contrast model / FEM, every case | ±{TOL_CONTRAST * 100:.0f}% | {pf(g['contrast_within_15pct'])}"
          + (f" ({cr[0]:.3f}-{cr[1]:.3f})" if cr else "") + " |",
          f"| detection map, Pearson r model vs FEM | >= {R_MAP} | {pf(g['map_r_095'])}"
          + (f" (r = {', '.join(_f(x) for x in g['pearson_r'])})" if g["pearson_r"] else "") + " |", ""]
    L += ["## 1. Contrast over the lump", "",
          "| shape | depth (mm) | radius (mm) | E ratio | FEM F_on / F_off (N) | FEM contrast | model F_on / F_off (N) "
          "| model contrast | model / FEM | excess model / FEM | excess on own elements / FEM | pass |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in res["contrast"]:
        cr = r.get("contrast_ratio")
        L.append(f"| {r['shape']} | {r['depth_m'] * 1000:.0f} | {r['radius_m'] * 1000:.0f} | {r['ratio_E']:.0f} | "
                 f"{r['F_fem_on_N']:.4f} / {r['F_fem_off_N']:.4f} | {r['contrast_fem']:.3f} | "
                 f"{_f(r.get('F_model_on_N'), 4)} / {_f(r.get('F_model_off_N'), 4)} | {_f(r.get('contrast_model'))} | "
                 f"{_f(cr)} | {_f(_excess_ratio(r))} | {_f(_own_excess_ratio(r))} | "
                 f"{'–' if cr is None else pf(abs(cr - 1) <= TOL_CONTRAST)} |"
                 + (f" {r['error'][:80]}" if r.get("error") else ""))
    L += ["", "Excess = contrast - 1, the lump's share of the force. 'On own elements': the model's F_on "
          "over the same press on its own elements without the lump (`model.with_inclusions([])`) - 1, "
          "against the FEM's excess: the lump's stiffening alone, without the change the elements refined "
          "around the lump make by themselves (the FEM's mirror presses without a lump agree to 1.9% at "
          "this edge, 0.3% at 3 mm). Mesh noise: without a lump the plain model's on and off presses are "
          "mirror images and should be equal; their ratio F_on/F_off is below."]
    for ratio in sorted({r["ratio_E"] for r in res["contrast"]}):
        xs = [_own_excess_ratio(r) for r in res["contrast"] if r["ratio_E"] == ratio and r["contrast_fem"] > 1.05]
        xs = [x for x in xs if x is not None]
        if xs:
            L += ["", f"At {ratio:.0f}x, where the FEM's excess is over 5%, the model's excess on its own elements "
                  f"is {min(xs):.2f}-{max(xs):.2f} of the FEM's."]
    own = [(r, r["F_model_same_elements_on_N"] / r["F_model_same_elements_off_N"]) for r in res["contrast"]
           if r.get("F_model_same_elements_on_N")]
    if own:
        L += ["", "The model's own elements without the lump (refined around where it was), F_on / F_off: "
              + ", ".join(f"{r['shape']} {r['depth_m'] * 1000:.0f}/{r['radius_m'] * 1000:.0f} mm {x:.3f}"
                          for r, x in own if r["ratio_E"] == max(q["ratio_E"] for q, _ in own
                                                                  if q["shape"] == r["shape"]
                                                                  and q["depth_m"] == r["depth_m"]
                                                                  and q["radius_m"] == r["radius_m"]))]
    hom = [r for r in res["contrast"] if r.get("F_model_homog_on_N")]
    if hom:
        L += ["", "The model without the lump, same surface: " + "; ".join(
            f"{s}: F_on {h['F_model_homog_on_N']:.4f} N, F_off {h['F_model_homog_off_N']:.4f} N "
            f"(ratio {h['F_model_homog_on_N'] / h['F_model_homog_off_N']:.3f})"
            for s, h in {h['shape']: h for h in hom}.items())]
    if res.get("maps"):
        L += ["", f"## 2. Detection map ({MAP_N}x{MAP_N} at {MAP_PITCH * 1000:.0f} mm pitch, block, force at "
              f"{PRESS_DEPTH * 1000:.0f} mm)", "",
              "| depth (mm) | radius (mm) | E ratio | FEM peak/min - 1 | model peak/min - 1 | Pearson r | pass |",
              "|---|---|---|---|---|---|---|"]
        for m in res["maps"]:
            r = m.get("pearson_r")
            L.append(f"| {m['depth_m'] * 1000:.0f} | {m['radius_m'] * 1000:.0f} | {m['ratio_E']:.0f} | "
                     f"{m['peak_excess_fem'] if 'peak_excess_fem' in m else float(np.max(m['F_fem_N']) / np.min(m['F_fem_N']) - 1):.3f} | "
                     f"{_f(m.get('peak_excess_model'))} | {_f(r)} | {'–' if r is None else pf(r >= R_MAP)} |")
        L += ["", "![maps and contrasts](lumps.png)"]
    if res.get("fem_convergence"):
        fc = res["fem_convergence"]
        L += ["", f"## FEM convergence (block, lump {fc['depth_m'] * 1000:.0f} mm deep, r = "
              f"{fc['radius_m'] * 1000:.0f} mm, {fc['ratio_E']:.0f}x)", "",
              "The surface edge under the tool, the interior there and the lump's edge refined together; "
              "the change from the coarser level.", "",
              "| edge under tool (mm) | lump edge x | dofs | F_on homog. / lump (N) | F_off (N) | contrast | "
              "change F_on | change contrast |", "|---|---|---|---|---|---|---|---|"]
        for row in fc["rows"]:
            ch = row.get("change_F_lump_on_N")
            cc = row.get("change_contrast")
            L.append(f"| {row['edge_m'] * 1000:.1f} | {row['lump_scale']:.2f} | {row['fem_dofs']} | "
                     f"{row['F_homog_on_N']:.4f} / {row['F_lump_on_N']:.4f} | {row['F_lump_off_N']:.4f} | "
                     f"{row['contrast']:.4f} | {'–' if ch is None else f'{100 * ch:+.1f}%'} | "
                     f"{'–' if cc is None else f'{100 * cc:+.1f}%'} |")
    for key in ("trainee", "trainee_fine"):
        tr = res.get(key)
        if not tr:
            continue
        t = tr["totals"]
        L += ["", f"## 3{'' if key == 'trainee' else 'b'}. The scripted trainee, {tr['pitch_m'] * 1000:.0f} mm grid "
              "(ten seeded dome cases, the trainer's generator and scoring)", "",
              f"It presses {tr['n_presses']} points ({tr['pitch_m'] * 1000:.0f} mm grid inside 0.8 of the base "
              f"ellipse; the dome of {TRAINEE_RESOLUTION} rings, the trainer's dome with fewer nodes) "
              f"{PRESS_DEPTH * 1000:.0f} mm deep, divides each force by the same press on normal tissue "
              "(the case's own elements without its lumps, `model.with_inclusions([])`: the dome's force changes "
              "with thickness and curvature from apex to rim by more than a lump adds, and the plain dome's own "
              "elements differ from the case's, refined around its lumps, by a median 4-6% and up to 23% of "
              "force where nothing is hidden), and marks the grid's local maxima (8 neighbours) whose excess is "
              f"at least {tr['threshold'] * 100:.0f}% (what a hand can tell). A hit: a mark within the lump's "
              "radius + 10 mm of its skin point (the trainer's scoring). Seeds: 1 lump for even, 2 for odd "
              "seeds where the generator fits two.", "",
              f"Totals: {t['hits']} hits of {tr['lumps_total']} lumps, {t['misses']} misses, "
              f"{t['false_marks']} false marks; mean distance error "
              f"{_f(None if tr['mean_error_m'] is None else tr['mean_error_m'] * 1000, 1)} mm. Peak excess near "
              "a lump: the largest F/F_normal - 1 on the grid within its radius + 10 mm; far-field excess: "
              "median |excess| / largest beyond radius + 20 mm of every lump.", "",
              "| seed | lumps (depth / radius mm, E ratio, peak excess near it) | hits | misses | false marks | "
              "mean error (mm) | far-field excess |", "|---|---|---|---|---|---|---|"]
        for c in tr["cases"]:
            desc = "; ".join(f"{l['depth_m'] * 1000:.0f}/{l['radius_m'] * 1000:.0f}, {l['ratio_E']:.1f}x, "
                             f"{_f(l['peak_excess'], 2)}" + (" (found)" if l["found"] else "") for l in c["lumps"])
            L.append(f"| {c['seed']} | {desc} | {c['hits']} | {c['misses']} | {c['false_marks']} | "
                     f"{_f(None if c['mean_error_m'] is None else c['mean_error_m'] * 1000, 1)} | "
                     f"{_f(c.get('far_rel_median_abs'))} / {_f(c.get('far_rel_max'))} |")
    L += ["", "## Timings", "", ", ".join(f"{k} {v:.0f} s" for k, v in res["timings_s"].items()), ""]
    return "\n".join(L)


def plot(res, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    maps = [m for m in res.get("maps", [])]
    ncol = 1 + 2 * max(1, len(maps[:1]))
    fig, ax = plt.subplots(1, ncol, figsize=(4.2 * ncol, 4))
    a = ax[0]
    lo, hi = 0.9, max([1.1] + [r["contrast_fem"] for r in res["contrast"]]) * 1.1
    x = np.linspace(lo, hi, 2)
    a.fill_between(x, x * (1 - TOL_CONTRAST), x * (1 + TOL_CONTRAST), color="0.88", label="±15%", zorder=1)
    a.plot(x, x, "k-", lw=0.8, zorder=2)
    sc = None
    for shape, mk in (("block", "o"), ("breast", "s")):
        rows = [r for r in res["contrast"] if r["shape"] == shape and r.get("contrast_model")]
        if rows:
            sc = a.scatter([r["contrast_fem"] for r in rows], [r["contrast_model"] for r in rows], marker=mk,
                           s=[20 + 3 * r["radius_m"] * 1000 for r in rows],
                           c=[r["depth_m"] * 1000 for r in rows], cmap="viridis", vmin=5, vmax=25, label=shape,
                           edgecolors=["r" if r["ratio_E"] >= 10 else "k" for r in rows], zorder=3)
    if sc is not None:
        fig.colorbar(sc, ax=a, shrink=0.8, label="depth (mm)")
    a.set_xlabel("FEM contrast F_on/F_off")
    a.set_ylabel("model contrast")
    a.set_title("contrast (size: radius; red edge: 10x)", fontsize=9)
    a.legend(loc="upper left", fontsize=8)
    if maps:
        m = maps[0]
        X, Y = np.array(m["x_m"]) * 1000, np.array(m["y_m"]) * 1000
        ff = np.array(m["F_fem_N"])
        fm = np.array(m["F_model_N"]) if "F_model_N" in m else None
        vmin = min(ff.min(), fm.min() if fm is not None else ff.min())
        vmax = max(ff.max(), fm.max() if fm is not None else ff.max())
        ext = [X.min(), X.max(), Y.min(), Y.max()]
        for k, (F, name) in enumerate(((ff, "FEM"), (fm, "model"))):
            a = ax[1 + k]
            if F is None:
                a.set_axis_off()
                a.set_title("model: no inclusions in this build")
                continue
            im = a.imshow(F.T, origin="lower", extent=ext, vmin=vmin, vmax=vmax, cmap="magma")
            a.set_title(f"{name}: force at {PRESS_DEPTH * 1000:.0f} mm (N)\nlump {m['depth_m'] * 1000:.0f} mm deep, "
                        f"r {m['radius_m'] * 1000:.0f} mm, {m['ratio_E']:.0f}x"
                        + (f", r = {m['pearson_r']:.3f}" if name == "model" and "pearson_r" in m else ""), fontsize=9)
            a.set_xlabel("x (mm)")
            a.set_ylabel("y (mm)")
            fig.colorbar(im, ax=a, shrink=0.8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write(res, out) -> Dict[str, str]:
    """lumps.json, lumps.md and lumps.png in ``out``."""
    from pathlib import Path
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    res = _jsonable(res)
    (out / "lumps.json").write_text(json.dumps(res, indent=1))
    (out / "lumps.md").write_text(report(res))
    plot(res, out / "lumps.png")
    return {"json": "lumps.json", "md": "lumps.md", "plot": "lumps.png"}
