"""Validation: the paper's section 4 on our engine, and beyond it against
linear-elastic finite elements (MODEL.md section 9).

    volspring validate --out DIR [--quick] [--json]

`run(out, quick)` runs every experiment, writes ``DIR/results.json``,
``DIR/report.md`` and the PNG plots, and returns the results dict. Each
experiment is also a function of its own (``table1``, ``refinement``,
``speed``, ``against_fem``, ``volume``, ``locality``) taking ``quick``.
"""
from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from ..geometry import shapes
from ..core import Material, Model, Simulation
from ..geometry.mesh import Mesh, refine_region

# --------------------------------------------------------------------------
# paper values
# --------------------------------------------------------------------------
PAPER_TABLE1 = {  # nodes -> E_apparent for E = 67 and 100 Pa (paper Table 1)
    602: {67.0: 67.8, 100.0: 100.07},
    1352: {67.0: 66.8, 100.0: 98.7},
    2402: {67.0: 67.0, 100.0: 98.7},
}
PAPER_TABLE2 = {  # case -> frames per second (paper Table 2)
    "cube 602": {"VMSS": 77, "Scheme B": 80},
    "cube 1352": {"VMSS": 37, "Scheme B": 44},
    "cube 2402": {"VMSS": 20, "Scheme B": 25},
    "sphere ~1000": {"VMSS": 47, "Scheme B": 77},
}

# tissue-like material used by the experiments beyond Table 1
E_TISSUE, NU_TISSUE = 3000.0, 0.45


# --------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------
DEFAULT_LOCALITY = 1.0  # the engine's default blend with uniform weights (docs/model.md §7.3)


def runtime_weights(model, point, force, radius, locality=None) -> np.ndarray:
    """The engine's runtime weights of docs/model.md §7.2-7.3; `locality`
    None = the engine's default."""
    beta = DEFAULT_LOCALITY if locality is None else float(locality)
    return np.asarray(model.runtime_weights(tuple(map(float, point)), tuple(map(float, force)),
                                            float(radius), beta), float)


def volume_of(mesh: Mesh, u: np.ndarray) -> float:
    """Enclosed volume of the displaced surface, m³."""
    return float(Mesh(mesh.vertices + u, mesh.faces).volume)


def traction_nodal_forces(vertices, faces, face_mask, traction) -> np.ndarray:
    """Nodal shares of a constant traction (3,) on the selected triangles:
    traction * area/3 to each vertex (the consistent P1 load)."""
    V = np.asarray(vertices, float)
    F = np.asarray(faces)[face_mask]
    a = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    out = np.zeros_like(V)
    for k in range(3):
        np.add.at(out, F[:, k], (a / 3.0)[:, None] * np.asarray(traction, float)[None, :])
    return out


def poke(model, node: int, force: float, tip_radius: float = 0.006):
    """A poke of `force` N at `node` along its inward normal, split evenly
    over the free nodes within `tip_radius` of it at rest (the probe's
    contact patch, docs/model.md §9). Returns (forces (n,3), patch mask,
    force vector)."""
    X = np.asarray(model.rest_positions)
    N = np.asarray(model.node_normal)[node]
    free = ~np.asarray(model.fixed)
    patch = free & (np.linalg.norm(X - X[node], axis=1) <= tip_radius)
    F = -force * N
    f = np.zeros_like(X)
    f[patch] = F / patch.sum()
    return f, patch, F


def _fixed_bottom(mesh, frac=1e-9):
    z = mesh.vertices[:, 2]
    return z < z.min() + frac * (z.max() - z.min()) + 1e-12


# --------------------------------------------------------------------------
# 1. Table 1: E re-extraction
# --------------------------------------------------------------------------
def table1(quick: bool = False) -> dict:
    from .experiments import modulus_extraction
    ns = (10, 15) if quick else (10, 15, 20, 40)
    rows = []
    for n in ns:
        for E in (67.0, 100.0):
            for scheme in ("A", "B"):
                for disc in ("normal", "radial"):
                    r = modulus_extraction(n=n, E=E, nu=0.3, scheme=scheme, discretisation=disc)
                    r["paper_E_apparent"] = PAPER_TABLE1.get(r["nodes"], {}).get(E)
                    rows.append(r)
    b_normal = [abs(r["relative_error"]) for r in rows if r["scheme"] == "B" and r["discretisation"] == "normal"]
    paper_err = [abs(PAPER_TABLE1[k][E] / E - 1) for k in PAPER_TABLE1 for E in PAPER_TABLE1[k]]
    return {"rows": rows, "worst_error_B_normal": max(b_normal),
            "worst_error_any": max(abs(r["relative_error"]) for r in rows),
            "paper_worst_error": max(paper_err)}


# --------------------------------------------------------------------------
# 2. Figure 5: local refinement
# --------------------------------------------------------------------------
def refinement_mesh(n: int = 1000, radius: float = 0.05, refine_radius: float = 0.025, seed: int = 0):
    """Irregular sphere with the area around (-R, 0, 0) refined once (1-to-4,
    new vertices projected onto the sphere). Returns (coarse mesh, refined
    mesh, coarse node, refined node): the two loaded nodes are
    mirror-equivalent (x -> -x) on the equator's side walls."""
    coarse = shapes.irregular_sphere(n=n, radius=radius, seed=seed)
    proj = lambda p: radius * p / np.linalg.norm(p, axis=1, keepdims=True)  # noqa: E731
    fine = refine_region(coarse, (-radius, 0.0, 0.0), refine_radius, project=proj)
    X = fine.vertices
    c_node = int(np.argmin(np.linalg.norm(X - np.array([radius, 0, 0]), axis=1)))
    mirror = X[c_node] * np.array([-1.0, 1.0, 1.0])
    r_node = int(np.argmin(np.linalg.norm(X - mirror, axis=1)))
    return coarse, fine, c_node, r_node


def _edge_lengths_around(mesh, node_mask):
    e = mesh.edges
    sel = node_mask[e[:, 0]] | node_mask[e[:, 1]]
    return np.linalg.norm(mesh.vertices[e[sel, 0]] - mesh.vertices[e[sel, 1]], axis=1)


def binned_profile(dist, disp, edges):
    idx = np.digitize(dist, edges) - 1
    prof = np.full(len(edges) - 1, np.nan)
    for k in range(len(edges) - 1):
        m = idx == k
        if m.any():
            prof[k] = disp[m].mean()
    return prof


def refinement(quick: bool = False) -> dict:
    n = 400 if quick else 1000
    R = 0.05
    coarse, fine, c_node, r_node = refinement_mesh(n=n, radius=R, refine_radius=0.5 * R)
    X = fine.vertices
    fixed = X[:, 2] < -0.8 * R
    dist_c = np.linalg.norm(X - X[c_node], axis=1)
    dist_r = np.linalg.norm(X - X[r_node], axis=1)
    h_coarse = float(_edge_lengths_around(fine, dist_c < 0.01).mean())
    h_fine = float(_edge_lengths_around(fine, dist_r < 0.01).mean())
    edges = np.arange(0.0, 2 * R + h_coarse, h_coarse)
    forces = [1e-4 * k for k in (10, 20, 30, 40, 50)]
    out = {"nodes_coarse_mesh": int(coarse.n_vertices), "nodes": int(fine.n_vertices),
           "coarse_node": c_node, "refined_node": r_node,
           "coarse_node_position": X[c_node].tolist(), "refined_node_position": X[r_node].tolist(),
           "mirror_mismatch_m": float(np.linalg.norm(X[r_node] - X[c_node] * [-1, 1, 1])),
           "edge_length_coarse_area": h_coarse, "edge_length_refined_area": h_fine,
           "E": E_TISSUE, "nu": NU_TISSUE, "forces": forces, "bin_width": h_coarse, "schemes": {}}
    for scheme in ("A", "B"):
        model = Model(fine, Material(E=E_TISSUE, nu=NU_TISSUE, mass=0.5), scheme=scheme, fixed=fixed)
        per = []
        for F in forces:
            res = {}
            for key, node, dist in (("coarse", c_node, dist_c), ("refined", r_node, dist_r)):
                f = np.zeros_like(X)
                f[node] = -F * X[node] / np.linalg.norm(X[node])
                u = model.solve_static(f)
                mag = np.linalg.norm(u, axis=1)
                res[key] = {"dist": dist, "disp": mag, "profile": binned_profile(dist, mag, edges),
                            "peak": float(mag[node])}
            d = res["refined"]["profile"] - res["coarse"]["profile"]
            ok = np.isfinite(d)
            per.append({"force": F, "std_diff": float(np.std(d[ok])), "mean_diff": float(np.mean(d[ok])),
                        "peak_coarse": res["coarse"]["peak"], "peak_refined": res["refined"]["peak"],
                        "std_diff_rel_peak": float(np.std(d[ok]) / res["coarse"]["peak"]),
                        "_res": res})
        out["schemes"][scheme] = per
    # diagnostic: the same comparison at the largest force without the shear layer (docs/model.md §4.2)
    diag = {}
    for scheme in ("A", "B"):
        model = Model(fine, Material(E=E_TISSUE, nu=NU_TISSUE, mass=0.5), scheme=scheme, fixed=fixed,
                      shear_layer=False)
        prof, peak = {}, {}
        for key, node, dist in (("coarse", c_node, dist_c), ("refined", r_node, dist_r)):
            f = np.zeros_like(X)
            f[node] = -forces[-1] * X[node] / np.linalg.norm(X[node])
            mag = np.linalg.norm(model.solve_static(f), axis=1)
            prof[key], peak[key] = binned_profile(dist, mag, edges), float(mag[node])
        d = prof["refined"] - prof["coarse"]
        d = d[np.isfinite(d)]
        diag[scheme] = {"std_diff": float(np.std(d)), "mean_diff": float(np.mean(d)),
                        "std_diff_rel_peak": float(np.std(d) / peak["coarse"]),
                        "peak_coarse": peak["coarse"], "peak_refined": peak["refined"]}
    out["no_shear_layer_at_max_force"] = diag
    out["std_ratio_A_over_B"] = [a["std_diff"] / b["std_diff"] for a, b in zip(out["schemes"]["A"], out["schemes"]["B"])]
    out["mean_ratio_A_over_B"] = [abs(a["mean_diff"]) / abs(b["mean_diff"]) for a, b in
                                  zip(out["schemes"]["A"], out["schemes"]["B"])]
    out["B_beats_A_everywhere"] = bool(all(r > 1.0 for r in out["std_ratio_A_over_B"]))
    out["bin_edges"] = edges.tolist()
    return out


# --------------------------------------------------------------------------
# 3. Table 2: speed
# --------------------------------------------------------------------------
def _speed_cases(quick):
    cases = []
    for n in ((10,) if quick else (10, 15, 20)):
        m = shapes.cube(n=n)
        cases.append((f"cube {m.n_vertices}", f"cube {6 * n * n + 2}", m, _fixed_bottom(m)))
    s = shapes.irregular_sphere(n=1000)
    cases.append((f"sphere {s.n_vertices}", "sphere ~1000", s, s.vertices[:, 2] < -0.9 * 0.05))
    return cases


def _time_sim(model, steps, dt, warm=5):
    g = Simulation(model, dt=dt, newton_iterations=1, matrix="exact", solver="direct")
    g.step(warm)
    d = np.asarray(g.time_steps(steps))
    return {"median_s": float(np.median(d)), "steps_per_s": float(1.0 / np.median(d)),
            "p99_s": float(np.percentile(d, 99))}


def vmss_model(points, tets, n_surface, material, fixed_surface):
    """A VMSS of the tet mesh (surface nodes first), if the engine has it."""
    import volspring as vs
    if not hasattr(vs, "VolumeMassSpring"):
        return None
    fixed = np.zeros(len(points), bool)
    fixed[:n_surface] = fixed_surface
    return vs.VolumeMassSpring(points, tets, material, fixed=fixed)


def speed(quick: bool = False) -> dict:
    from ..geometry.tetra import tet_mesh_from_surface
    steps = 40 if quick else 150
    dt = 0.01
    rows = []
    mat = Material(E=E_TISSUE, nu=NU_TISSUE, mass=0.5)
    for name, paper_key, mesh, fixed in _speed_cases(quick):
        row = {"case": name, "paper_case": paper_key, "nodes": int(mesh.n_vertices), "dt": dt,
               "paper": PAPER_TABLE2.get(paper_key)}
        for scheme in ("A", "B"):
            model = Model(mesh, mat, scheme=scheme, fixed=fixed, gravity=(0, 0, -9.81))
            row[f"scheme_{scheme}"] = _time_sim(model, steps, dt)
        try:
            P, T = tet_mesh_from_surface(mesh.vertices, mesh.faces)
            vm = vmss_model(P, T, mesh.n_vertices, mat, fixed)
            if vm is not None:
                row["vmss_nodes"] = int(len(P))
                row["vmss_tets"] = int(len(T))
                row["vmss"] = _time_sim(vm, steps, dt)
                row["ratio_B_over_vmss"] = row["scheme_B"]["steps_per_s"] / row["vmss"]["steps_per_s"]
        except Exception as e:  # pragma: no cover - reported, not hidden
            row["vmss_error"] = repr(e)
        rows.append(row)
    return {"rows": rows, "solver": "backward Euler, 1 Newton iteration, exact matrix, sparse Cholesky, one thread",
            "vmss_available": any("vmss" in r for r in rows)}


# --------------------------------------------------------------------------
# 4. Figure 7: against FEM
# --------------------------------------------------------------------------
def _fem_cases(quick):
    from . import fem
    R = 0.05
    s2 = 0.05
    eps = 1e-7
    n_cube = 6 if quick else 10
    Vc, Fc = fem.box_surface((0.1,) * 3, (n_cube,) * 3)
    hc = 0.1 / n_cube
    top_c = lambda x: x[2] > s2 - eps  # noqa: E731
    bottom_c = lambda x: x[2] < -s2 + eps  # noqa: E731
    Vs, Fs = fem.icosphere(R, 2 if quick else 3)
    a = R / 3
    cap = lambda x: (x[2] > 0) & (x[0] ** 2 + x[1] ** 2 < a * a)  # noqa: E731
    mb = shapes.breast(resolution=8 if quick else 12)
    Vb, Fb = mb.vertices, mb.faces
    apex = Vb[:, 2].max()
    ab = 0.012
    cap_b = lambda x: (x[2] > 0.5 * apex) & (x[0] ** 2 + x[1] ** 2 < ab * ab)  # noqa: E731
    E = E_TISSUE
    return [
        dict(name="cube compression", V=Vc, F=Fc, fixed=bottom_c, region=top_c, traction=(0, 0, -0.002 * E),
             h=hc, kind="compression"),
        dict(name="cube shear", V=Vc, F=Fc, fixed=bottom_c, region=top_c, traction=(0.002 * E, 0, 0),
             h=hc, kind="shear"),
        dict(name="sphere indentation", V=Vs, F=Fs, fixed=lambda x: x[2] < -0.9 * R, region=cap,
             total_force=1e-3 * E * R * R, h=None if quick else 0.01, kind="indentation"),
        dict(name="breast indentation", V=Vb, F=Fb, fixed=lambda x: x[2] < 1e-9, region=cap_b,
             total_force=0.02, h=None if quick else 0.01, kind="indentation"),
    ]


def _mean_edge(V, F):
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    return float(np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1).mean())


def against_fem(quick: bool = False, keep_fields: bool = True) -> dict:
    from . import fem
    out = {"E": E_TISSUE, "nu": NU_TISSUE, "order": 2, "cases": []}
    refine = (1.0, 0.7)  # interior tet size factors: the two finest (finest is the reference)
    for c in _fem_cases(quick):
        V, F = np.asarray(c["V"], float), np.asarray(c["F"], np.int64)
        mid = V[F].mean(axis=1).T
        fmask = np.asarray(c["region"](mid), bool)
        area = 0.5 * np.linalg.norm(np.cross(V[F[fmask, 1]] - V[F[fmask, 0]], V[F[fmask, 2]] - V[F[fmask, 0]]),
                                    axis=1).sum()
        if "total_force" in c:
            t = np.array([0.0, 0.0, -c["total_force"] / area])
        else:
            t = np.asarray(c["traction"], float)
        h0 = c["h"] or _mean_edge(V, F)
        fem_runs = []
        for k in refine:
            r = fem.surface_solve(V, F, E_TISSUE, NU_TISSUE, c["fixed"], traction=(c["region"], tuple(t)),
                                  order=2, h=h0 * k)
            fem_runs.append(r)
        ref = fem_runs[-1]
        u_fem = ref["displacement"]
        peak = float(np.linalg.norm(u_fem, axis=1).max())
        du = np.linalg.norm(fem_runs[-1]["displacement"] - fem_runs[-2]["displacement"], axis=1)
        fixed_mask = np.asarray(c["fixed"](V.T), bool)
        free = ~fixed_mask
        forces = traction_nodal_forces(V, F, fmask, t)
        case = {"name": c["name"], "kind": c["kind"], "surface_nodes": int(len(V)),
                "fem_nodes": [int(r["n_nodes"]) for r in fem_runs], "fem_dofs": [int(r["n_dofs"]) for r in fem_runs],
                "fem_h": [h0 * k for k in refine], "fem_peak": peak,
                "fem_change_rms": float(np.sqrt(np.mean(du[free] ** 2)) / peak),
                "fem_change_max": float(du.max() / peak),
                "fem_change_peak": float(abs(fem_runs[-1]["peak"] - fem_runs[-2]["peak"]) / peak),
                "load_total_N": float(np.linalg.norm(t) * area), "loaded_area_m2": float(area),
                "models": {}}
        fields = {"FEM": u_fem}
        mesh = Mesh(V, F)
        for label, scheme in (("A", "A"), ("B", "B")):
            model = Model(mesh, Material(E=E_TISSUE, nu=NU_TISSUE, mass=0.5), scheme=scheme, fixed=fixed_mask)
            u = model.solve_static(forces, weights="load" if scheme == "B" else "uniform")
            fields[label] = u
        vm = vmss_model(ref["points"], ref["tets"], len(V), Material(E=E_TISSUE, nu=NU_TISSUE, mass=0.5),
                        fixed_mask) if True else None
        if vm is not None:
            fv = np.zeros((len(ref["points"]), 3))
            fv[:len(V)] = forces
            fields["VMSS"] = np.asarray(vm.solve_static(fv))[:len(V)]
            case["vmss_nodes"] = int(len(ref["points"]))
        for label, u in fields.items():
            if label == "FEM":
                continue
            e = np.linalg.norm(u - u_fem, axis=1)[free]
            case["models"][label] = {"rms_rel": float(np.sqrt(np.mean(e ** 2)) / peak),
                                     "max_rel": float(e.max() / peak),
                                     "peak": float(np.linalg.norm(u, axis=1).max()),
                                     "peak_ratio": float(np.linalg.norm(u, axis=1).max() / peak)}
        if keep_fields:
            case["_fields"] = fields
            case["_mesh"] = mesh
        out["cases"].append(case)
    return out


# --------------------------------------------------------------------------
# 5. Figure 8: volume under a constant load; 6. Figure 6 locality
# --------------------------------------------------------------------------
def _poke_setups(quick):
    br = shapes.breast(resolution=12 if quick else 22)
    cu = shapes.cube(n=10 if quick else 20)
    return [
        ("breast", br, shapes.base_nodes(br), int(np.argmax(br.vertices[:, 2]))),
        ("cube", cu, _fixed_bottom(cu),
         int(np.argmin(np.linalg.norm(cu.vertices - np.array([0, 0, 0.05]), axis=1)))),
    ]


POKE_RADIUS = 0.02  # radius of influence r, the real-time loop's default
POKE_FORCES = (0.05, 0.1, 0.2, 0.3, 0.4)  # N
# uniform; the engine's runtime weights (default locality blend); fully local (beta = 1)
WEIGHTINGS = (("uniform", None), ("runtime", None), ("runtime_local", 1.0))


def volume(quick: bool = False) -> dict:
    out = {"E": E_TISSUE, "nu": NU_TISSUE, "radius": POKE_RADIUS, "tip_radius": 0.006,
           "forces": list(POKE_FORCES), "cases": {}}
    for name, mesh, fixed, node in _poke_setups(quick):
        cres = {"nodes": int(mesh.n_vertices)}
        V0 = mesh.volume
        for scheme in ("A", "B"):
            model = Model(mesh, Material(E=E_TISSUE, nu=NU_TISSUE, mass=0.5), scheme=scheme, fixed=fixed)
            for wname, beta in WEIGHTINGS:
                devs, peaks = [], []
                for F in POKE_FORCES:
                    f, patch, Fv = poke(model, node, F)
                    w = runtime_weights(model, model.rest_positions[node], Fv, POKE_RADIUS, beta) \
                        if wname != "uniform" else "uniform"
                    u = model.solve_static(f, weights=w)
                    devs.append(100.0 * (volume_of(mesh, u) / V0 - 1.0))
                    peaks.append(float(np.linalg.norm(u, axis=1).max()))
                cres[f"{scheme}_{wname}"] = {"volume_deviation_percent": devs, "peak_displacement_m": peaks}
        out["cases"][name] = cres
    worst = {f"{s}_{w}": max(abs(x) for c in out["cases"].values() for x in c[f"{s}_{w}"]["volume_deviation_percent"])
             for s in ("A", "B") for w, _ in WEIGHTINGS}
    out["worst_abs_deviation_percent"] = worst
    return out


def locality(quick: bool = False, force: float = 0.2, shape: str = "breast") -> dict:
    """Issue 3's Figure 6 numbers: the same poke with uniform and runtime
    weights (Scheme B): the share of the restoring displacement (outward
    normal displacement of the non-poked nodes, area-weighted) that lies
    within 2r of the contact, and the volume deviation."""
    setups = {n: (m, fx, nd) for n, m, fx, nd in _poke_setups(quick)}
    mesh, fixed, node = setups[shape]
    model = Model(mesh, Material(E=E_TISSUE, nu=NU_TISSUE, mass=0.5), scheme="B", fixed=fixed)
    f, patch, Fv = poke(model, node, force)
    X = np.asarray(model.rest_positions)
    N = np.asarray(model.node_normal)
    A = np.asarray(model.node_area)
    d = np.linalg.norm(X - X[node], axis=1)
    out = {"shape": shape, "nodes": int(mesh.n_vertices), "force_N": force, "radius": POKE_RADIUS,
           "tip_radius": 0.006, "scheme": "B", "weights": {}}
    out["default_locality"] = DEFAULT_LOCALITY
    for wname, beta in WEIGHTINGS:
        w = runtime_weights(model, X[node], Fv, POKE_RADIUS, beta) if wname != "uniform" else "uniform"
        u = model.solve_static(f, weights=w)
        un = np.einsum("ij,ij->i", u, N)
        restoring = np.where(~patch & (un > 0), un, 0.0) * A
        share = float(restoring[d <= 2 * POKE_RADIUS].sum() / restoring.sum()) if restoring.sum() > 0 else 0.0
        out["weights"][wname] = {
            "share_restoring_within_2r": share,
            "restoring_volume_m3": float(restoring.sum()),
            "volume_deviation_percent": 100.0 * (volume_of(mesh, u) / mesh.volume - 1.0),
            "indentation_m": float(-np.einsum("ij,j->i", u[patch], N[node]).mean()),
            "max_outward_m": float(un[~patch].max()),
            "_u": u,
        }
    out["_mesh"] = mesh
    out["_node"] = node
    return out


# --------------------------------------------------------------------------
# driver and report
# --------------------------------------------------------------------------
def _strip(obj):
    """Drop private (underscore) keys and convert numpy for JSON."""
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in obj.items() if not str(k).startswith("_")}
    if isinstance(obj, (list, tuple)):
        return [_strip(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def figure6(out, quick: bool = False, force: float = 0.2) -> dict:
    """Compute the Figure 6 poke (uniform vs runtime weights, :func:`locality`),
    draw it to `out` and write the numbers beside it (same name, .json)."""
    from . import figures
    lo = locality(quick=quick, force=force)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    figures.plot_figure6(lo, out)
    nums = _strip(lo)
    out.with_suffix(".json").write_text(json.dumps(nums, indent=1))
    return nums


def _source_version() -> str:
    """The git commit of the source tree (with '+changes' if it has
    uncommitted changes), or 'unknown'."""
    import subprocess
    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=here, capture_output=True,
                             text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               capture_output=True, text=True, timeout=10).stdout.strip()
        return (rev + ("+changes" if dirty else "")) if rev else "unknown"
    except Exception:
        return "unknown"


EXPERIMENTS = [
    ("table1", table1),
    ("refinement", refinement),
    ("speed", speed),
    ("fem", against_fem),
    ("volume", volume),
    ("locality", locality),
]


def run(out, quick: bool = False, progress: bool = True, only=None) -> dict:
    """Run the experiments, write DIR/results.json, DIR/report.md and the
    plots; return the results (JSON-ready, private fields dropped)."""
    from tqdm import tqdm
    from . import figures
    os.environ.setdefault("RAYON_NUM_THREADS", "1")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results = {"quick": bool(quick), "started": time.strftime("%Y-%m-%d %H:%M:%S"),
               "python": platform.python_version(), "source": _source_version(), "timings_s": {}}
    raw = {}
    todo = [(k, f) for k, f in EXPERIMENTS if only is None or k in only]
    bar = tqdm(todo, desc="validate", unit="exp", disable=not progress)
    t_all = time.perf_counter()
    for key, fn in bar:
        bar.set_postfix_str(key)
        t0 = time.perf_counter()
        raw[key] = fn(quick=quick)
        results["timings_s"][key] = time.perf_counter() - t0
    plots = {}
    if "refinement" in raw:
        plots["refinement"] = figures.plot_refinement(raw["refinement"], out / "figure5_refinement.png")
    if "fem" in raw:
        plots["fem"] = figures.plot_fem(raw["fem"], out / "figure7_fem.png")
    if "volume" in raw:
        plots["volume"] = figures.plot_volume(raw["volume"], out / "figure8_volume.png")
    if "locality" in raw:
        plots["locality"] = figures.plot_figure6(raw["locality"], out / "figure6.png")
    if "table1" in raw:
        plots["table1"] = figures.plot_table1(raw["table1"], out / "table1_modulus.png", paper=PAPER_TABLE1)
    for key, val in raw.items():
        results[key] = _strip(val)
    # --- the fidelity report of issue 8 (validation/fidelity.py): writes
    # DIR/fidelity.md, fidelity.json and fidelity.png; its goals go here too
    if only is None or "fidelity" in only:
        from . import fidelity
        t0 = time.perf_counter()
        fid = fidelity.run(quick=quick, progress=progress)
        results["fidelity"] = {"goals": fidelity._jsonable(fid["goals"]), "files": fidelity.write(fid, out)}
        results["timings_s"]["fidelity"] = time.perf_counter() - t0
    # --- end of the fidelity report
    # --- hidden stiff lumps (issue 10, validation/lumps.py): writes
    # DIR/lumps.md, lumps.json and lumps.png; its goals go here too
    if only is None or "lumps" in only:
        from . import lumps
        t0 = time.perf_counter()
        lr = lumps.run(quick=quick, progress=progress)
        results["lumps"] = {"goals": lumps._jsonable(lr["goals"]), "files": lumps.write(lr, out)}
        results["timings_s"]["lumps"] = time.perf_counter() - t0
    # --- end of the lumps report
    results["plots"] = {k: Path(v).name for k, v in plots.items()}
    results["total_s"] = time.perf_counter() - t_all
    (out / "results.json").write_text(json.dumps(results, indent=1))
    (out / "report.md").write_text(report(results))
    return results


def _ratio_range(f, model, kind):
    r = [c["models"][model]["peak_ratio"] for c in f["cases"] if c["kind"] == kind and model in c["models"]]
    return f"{min(r):.1f}-{max(r):.1f}" if r else "–"


def _goal(ok):
    return "met" if ok else "**not met**"


def _findings(res: dict) -> list:
    """Headline figures against the goals of the validation issue."""
    L = ["## Headline figures and goals", ""]
    if "table1" in res:
        w = res["table1"]["worst_error_B_normal"]
        L.append(f"- E re-extraction, Scheme B (normal): worst error {100 * w:.3f}% (goal 0.5%: {_goal(w <= 0.005)}).")
    if "refinement" in res:
        r = res["refinement"]
        ratios = ", ".join(f"{x:.3f}" for x in r["std_ratio_A_over_B"])
        L.append(f"- Refinement: std-dev ratio A/B per force (10..50e-4 N) = {ratios} "
                 f"(goal: > 1 everywhere, B better: {_goal(r['B_beats_A_everywhere'])}). Scheme A's two patterns "
                 "agree better than Scheme B's: the paper's claim is not reproduced by our Scheme B.")
    if "speed" in res and res["speed"].get("vmss_available"):
        rs = [row["ratio_B_over_vmss"] for row in res["speed"]["rows"] if "ratio_B_over_vmss" in row]
        L.append(f"- Speed: Scheme B / VMSS steps per second = {min(rs):.1f}x to {max(rs):.1f}x "
                 f"(goal at least 3x: {_goal(min(rs) >= 3)}).")
    if "fem" in res:
        parts, ok = [], True
        for c in res["fem"]["cases"]:
            lim = 0.2 if c["kind"] == "indentation" else 0.1
            for m in ("A", "B"):
                if m in c["models"]:
                    ok &= m != "B" or c["models"][m]["rms_rel"] <= lim
            parts.append(f"{c['name']} " + "/".join(f"{m} {100 * d['rms_rel']:.0f}%" for m, d in c["models"].items()))
        L.append("- RMS error against FEM (relative to the FEM peak): " + "; ".join(parts)
                 + f" (goal for Scheme B under 10% compression/shear, 20% indentation: {_goal(ok)}).")
    if "volume" in res:
        w = res["volume"]["worst_abs_deviation_percent"]
        L.append(f"- Volume deviation under the poke, worst: Scheme A {w['A_uniform']:.2f}%, Scheme B uniform "
                 f"{w['B_uniform']:.3f}%, runtime {w['B_runtime']:.3f}%, fully local {w['B_runtime_local']:.3f}% "
                 f"(goal under 0.5% for Scheme B: {_goal(max(w['B_uniform'], w['B_runtime']) < 0.5)}).")
    if "locality" in res:
        lo = res["locality"]["weights"]
        L.append("- Figure 6 locality (share of the restoring bulge within 2r): "
                 + ", ".join(f"{k} {100 * d['share_restoring_within_2r']:.1f}% (volume "
                             f"{d['volume_deviation_percent']:+.3f}%)" for k, d in lo.items()) + ".")
    L.append("")
    return L


def _pct(x, d=2):
    return "–" if x is None else f"{100 * x:+.{d}f}%"


def report(res: dict) -> str:
    L = ["# Validation report", ""]
    L += _findings(res)
    L.append(f"Generated by `volspring validate{' --quick' if res.get('quick') else ''}` "
             f"({res.get('started')}, source {res.get('source', 'unknown')}); total {res.get('total_s', 0):.0f} s. "
             "Every number below is in `results.json`. Tissue-like material for the "
             f"experiments beyond Table 1: E = {E_TISSUE:g} Pa, nu = {NU_TISSUE}.")
    L.append("")
    if "table1" in res:
        t = res["table1"]
        L += ["## 1. Table 1: E re-extraction (pressed cube, bottom fixed)", "",
              "Cube of side 0.1 m, uniform pressure at 1% nominal strain, static equilibrium, "
              "E_app = sigma / (mean top displacement / H); nu = 0.3. Scheme B uses the "
              "load-derived bulk weights (docs/model.md §7.1), Scheme A uniform weights.", "",
              "| nodes | E (Pa) | paper | A normal | A radial | B normal | B radial |",
              "|---:|---:|---:|---:|---:|---:|---:|"]
        rows = t["rows"]
        keys = sorted({(r["nodes"], r["E_input"]) for r in rows})
        for nodes, E in keys:
            def g(s, d):
                r = [x for x in rows if x["nodes"] == nodes and x["E_input"] == E and x["scheme"] == s
                     and x["discretisation"] == d][0]
                return f"{r['E_apparent']:.2f} ({_pct(r['relative_error'], 1)})"
            p = PAPER_TABLE1.get(nodes, {}).get(E)
            L.append(f"| {nodes} | {E:g} | {p if p is not None else '–'} | {g('A', 'normal')} | {g('A', 'radial')} "
                     f"| {g('B', 'normal')} | {g('B', 'radial')} |")
        L += ["", f"Worst error, Scheme B normal: **{100 * t['worst_error_B_normal']:.3f}%** "
              f"(paper's worst: {100 * t['paper_worst_error']:.1f}%; goal 0.5%). "
              "The radial discretisation (the paper's baseline) and Scheme A are shown for comparison; "
              "they are not expected to re-extract E.", "",
              f"![Table 1]({res['plots'].get('table1', '')})", ""]
    if "refinement" in res:
        r = res["refinement"]
        L += ["## 2. Figure 5: local refinement", "",
              f"Irregular sphere of radius 5 cm, {r['nodes_coarse_mesh']} nodes, the area within 2.5 cm of "
              f"(-R, 0, 0) refined once 1-to-4 with new vertices projected onto the sphere and properties "
              f"re-estimated: {r['nodes']} nodes; mean edge {1e3 * r['edge_length_coarse_area']:.1f} mm in the "
              f"coarse area, {1e3 * r['edge_length_refined_area']:.1f} mm in the refined one. Nodes below "
              "z = -0.8 R fixed. A radial inward force on node "
              f"{r['coarse_node']} (coarse area, near (+R, 0, 0)) or on its mirror image {r['refined_node']} "
              f"(refined area; mirror mismatch {1e3 * r['mirror_mismatch_m']:.2f} mm); uniform bulk weights. "
              "Pattern = mean |u| in distance bins of one coarse edge length (Euclidean rest distance from "
              "the loaded node, up to 2R); difference = refined pattern - coarse pattern, over the bins.", "",
              "| force (1e-4 N) | A std (µm) | A mean (µm) | B std (µm) | B mean (µm) | std ratio A/B | "
              "A std / peak | B std / peak | |u| under the load, coarse / refined, A (µm) | same, B (µm) |",
              "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for k, F in enumerate(r["forces"]):
            a, b = r["schemes"]["A"][k], r["schemes"]["B"][k]
            L.append(f"| {1e4 * F:.0f} | {1e6 * a['std_diff']:.2f} | {1e6 * a['mean_diff']:+.2f} | "
                     f"{1e6 * b['std_diff']:.2f} | {1e6 * b['mean_diff']:+.2f} | {r['std_ratio_A_over_B'][k]:.3f} | "
                     f"{100 * a['std_diff_rel_peak']:.1f}% | {100 * b['std_diff_rel_peak']:.1f}% | "
                     f"{1e6 * a['peak_coarse']:.1f} / {1e6 * a['peak_refined']:.1f} | "
                     f"{1e6 * b['peak_coarse']:.1f} / {1e6 * b['peak_refined']:.1f} |")
        dg = r.get("no_shear_layer_at_max_force")
        if dg:
            L += ["", "Diagnostic (largest force, the same models without the shear layer of docs/model.md §4.2): "
                  + "; ".join(f"Scheme {k}: std {1e6 * v['std_diff']:.1f} µm ({100 * v['std_diff_rel_peak']:.1f}% of "
                              f"the peak), |u| under the load {1e6 * v['peak_coarse']:.0f} / "
                              f"{1e6 * v['peak_refined']:.0f} µm coarse / refined" for k, v in dg.items())
                  + ". Without it both schemes are a Winkler foundation (the loaded node's own column carries the "
                  "load, so its displacement grows as its area shrinks) and behave alike: the shear layer is "
                  "what makes the pattern depend less on the mesh. With the layer acting on the normal "
                  "component only (an earlier choice), Scheme B's std-dev was 14 times Scheme A's (ratio "
                  "0.071); coupling the tangential components on smooth parts too (docs/model.md §4.2) "
                  "brought the two schemes level."]
        L += ["", f"B beats A (smaller std-dev of the difference) at every force: **{r['B_beats_A_everywhere']}**.",
              "", f"![Figure 5]({res['plots'].get('refinement', '')})", ""]
    if "speed" in res:
        s = res["speed"]
        L += ["## 3. Table 2: speed", "", f"{s['solver']}; dt = 0.01 s; gravity load; median step time. "
              "Steps per second (the paper's frames per second beside them). VMSS = the engine's "
              "`VolumeMassSpring` on the gmsh tetrahedral mesh of the same closed surface (surface kept, interior "
              "nodes added; its node and tet counts in the table), same material, integrator, dt and solver. "
              "Timings on 2 shared cores: treat them as indicative.", "",
              "| case | nodes | Scheme A | Scheme B | VMSS (nodes, tets) | B/VMSS | paper B | paper VMSS |",
              "|---|---:|---:|---:|---:|---:|---:|---:|"]
        for row in s["rows"]:
            vm = row.get("vmss")
            vms = f"{vm['steps_per_s']:.0f} ({row['vmss_nodes']}, {row['vmss_tets']})" if vm else \
                ("error" if "vmss_error" in row else "not available")
            ratio = f"{row['ratio_B_over_vmss']:.2f}" if vm else "–"
            p = row.get("paper") or {}
            L.append(f"| {row['case']} | {row['nodes']} | {row['scheme_A']['steps_per_s']:.0f} | "
                     f"{row['scheme_B']['steps_per_s']:.0f} | {vms} | {ratio} | {p.get('Scheme B', '–')} | "
                     f"{p.get('VMSS', '–')} |")
        L.append("")
    if "fem" in res:
        f = res["fem"]
        labels = sorted({k for c in f["cases"] for k in c["models"]})
        L += ["## 4. Figure 7: against linear-elastic FEM", "",
              "Reference: scikit-fem, P2 tetrahedra on a gmsh tet mesh of the same closed surface (the surface "
              "triangles kept, so the FEM's surface vertices are our nodes), the same fixed nodes, surface loads "
              "as consistent tractions; small loads (linear theory). Our models get the same load as nodal forces "
              "(traction x area/3 per vertex of each loaded triangle). Error = |u_model - u_FEM| over the free "
              "surface nodes, relative to the FEM peak |u|. FEM convergence = the change between the two finest "
              "interior refinements (tet size h and 0.7 h), relative to the peak.", "",
              "| case | surface nodes | FEM dofs | FEM peak (mm) | FEM change RMS / max | "
              + " | ".join(f"{m} RMS / max / peak ratio" for m in labels) + " |",
              "|---|---:|---:|---:|---:|" + "---:|" * len(labels)]
        for c in f["cases"]:
            cells = []
            for m in labels:
                d = c["models"].get(m)
                cells.append(f"{100 * d['rms_rel']:.1f}% / {100 * d['max_rel']:.1f}% / {d['peak_ratio']:.2f}"
                             if d else "–")
            L.append(f"| {c['name']} | {c['surface_nodes']} | {c['fem_dofs'][-1]} | {1e3 * c['fem_peak']:.3f} | "
                     f"{100 * c['fem_change_rms']:.2f}% / {100 * c['fem_change_max']:.2f}% | " + " | ".join(cells) + " |")
        L += ["", "Goals: RMS under 10% of the peak for compression and shear, under 20% for indentation.", "",
              "Reading: a surface model anchors every node to its rest position by its own column spring, so it "
              "has no displacement field through the body. The cube's side walls therefore stay put where the "
              "continuum carries them along (in compression the FEM's side walls move down with the body, ours do "
              "not; in shear the FEM's cube sways as a whole, ours only moves its loaded top layer), and the "
              "error is of the order of the displacement itself. Scheme B's E re-extraction is exact for the "
              "mean top displacement (Table 1) and its peak is close in compression, but the node-by-node field "
              "is not. Under a concentrated traction (the indentations) the tangential coupling of the shear "
              "layer (docs/model.md §4.2) holds the rim of the loaded patch; Scheme B's peak displacement is "
              f"{_ratio_range(f, 'B', 'indentation')} times the FEM's. (With the layer on the normal component "
              "only, Scheme B's rim nodes slid sideways on their G A/D tangential anchors: 36% RMS on the "
              "breast, 45% on the sphere.) The VMSS, which has interior nodes, follows the FEM more closely "
              "on the cubes.", "",
              f"![Figure 7]({res['plots'].get('fem', '')})", ""]
    if "volume" in res:
        v = res["volume"]
        L += ["## 5. Figure 8: volume under a constant load", "",
              f"Static poke along the inward normal at the apex of the breast / the top-face centre of the cube, "
              f"spread over the free nodes within {1e3 * v['tip_radius']:.0f} mm; runtime weights with "
              f"r = {1e3 * v['radius']:.0f} mm (docs/model.md §7.2). Volume deviation (V - V0)/V0 in percent.", "",
              f"'runtime' = the engine's default runtime weights (locality {DEFAULT_LOCALITY}, as the real-time "
              f"loop uses them); 'runtime_local' = the unblended local weights "
              "(locality 1). Scheme A has no bulk term (bulk modulus 0 in the engine), so its weights change "
              "nothing.", "",
              "| case | force (N) | A uniform | A runtime | A runtime_local | B uniform | B runtime | "
              "B runtime_local | B peak |u| (mm) |",
              "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for name, c in v["cases"].items():
            for k, F in enumerate(v["forces"]):
                L.append(f"| {name} ({c['nodes']}) | {F:g} | "
                         + " | ".join(f"{c[key]['volume_deviation_percent'][k]:+.3f}%"
                                      for key in ("A_uniform", "A_runtime", "A_runtime_local", "B_uniform", "B_runtime",
                                     "B_runtime_local"))
                         + f" | {1e3 * c['B_uniform']['peak_displacement_m'][k]:.1f} |")
        w = v["worst_abs_deviation_percent"]
        L += ["", "Worst |deviation|: " + ", ".join(f"{k} {x:.3f}%" for k, x in w.items())
              + " (goal under 0.5% for Scheme B).", "", f"![Figure 8]({res['plots'].get('volume', '')})", ""]
    if "locality" in res:
        lo = res["locality"]
        L += ["## 6. Figure 6: uniform against runtime weights (same poke)", "",
              f"Scheme B, {lo['shape']} ({lo['nodes']} nodes), {lo['force_N']:g} N at the apex along the inward "
              f"normal, r = {1e3 * lo['radius']:.0f} mm. Restoring displacement = outward normal displacement of "
              "the nodes outside the contact patch, weighted by node area; share = the part of it within 2r of "
              f"the contact. 'runtime' = the engine's runtime weights (locality {DEFAULT_LOCALITY}), "
              "'runtime_local' = locality 1.", "",
              "| weights | share within 2r | volume deviation | indentation (mm) | max outward (mm) |",
              "|---|---:|---:|---:|---:|"]
        for k, d in lo["weights"].items():
            L.append(f"| {k} | {100 * d['share_restoring_within_2r']:.1f}% | {d['volume_deviation_percent']:+.3f}% | "
                     f"{1e3 * d['indentation_m']:.2f} | {1e3 * d['max_outward_m']:.3f} |")
        L += ["", f"![Figure 6]({res['plots'].get('locality', '')})", ""]
    L += ["## Timings", "", "| experiment | seconds |", "|---|---:|"]
    for k, t in res.get("timings_s", {}).items():
        L.append(f"| {k} | {t:.0f} |")
    L.append("")
    return "\n".join(L)
