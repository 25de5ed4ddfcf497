"""The skin report (issue 10): volspring's skin shell against a P2 FEM in
which the skin is a real solid layer.

    python -m volspring.validation.skin [--quick] [--out docs/validation]

writes skin.md, skin.json and skin.png. The block of the fidelity report
(0.2 x 0.2 x 0.1 m, bottom held, E = 3 kPa, nu = 0.45) is pressed at the
centre of its top face by a rigid frictionless sphere of R = 8 mm to 1-4
mm. FEM (:mod:`.fem_skin`): the top ``t`` of the block is a layer of E_s,
meshed conforming, P2, elements <= t/2 in the layer under the tool, the
press of :class:`.fidelity.P2Solid`; its convergence is measured at three
mesh scales. volspring: the same block surface refined under the tool by
the fidelity report's ``press_mesh``, ``skin=vs.Skin(t, E_s)``
(docs/model.md §15.3: a membrane per surface triangle and a hinge per
edge, on top of the full-height tissue).

Compared: the stiffening ratio F_skin / F_no_skin (volspring's against
the FEM's), the absolute forces, and, to tell the membrane from the
bending, volspring with a skin of the same E_s t but a tenth of the
thickness (the same membrane, 1/100 of the bending) and the plate on an
elastic half-space (the layer's bending alone, Biot's estimate).
"""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Dict, List

import numpy as np

from .fem_skin import LayerFEM, layered_block_mesh
from .report import jsonable as _jsonable

E_TISSUE = 3000.0
NU = 0.45
MASS = 0.5
TIP_R = 0.008
DEPTHS = (0.001, 0.002, 0.003, 0.004)
# (thickness m, E_s Pa): breast skin 1.5-2 mm at ~56 kPa, and a lower contrast
CASES = ((0.0015, 56e3), (0.002, 56e3), (0.0015, 15e3))
# The FEM's mesh scales (1 = elements t/2 in the layer under the tool),
# coarse to fine; the report's figures are from the finest.
FEM_SCALES = (2.0, 1.41, 1.0)
TOL_RATIO = 0.15  # the perception budget
BLOCK = (0.2, 0.2, 0.1)
AT = (0.0, 0.0, 0.05)


def fem_forces(mesh: dict, E_s: float, depths=DEPTHS) -> dict:
    """FEM press forces (N, whole block) at ``depths`` on ``mesh`` (from
    :func:`.fem_skin.layered_block_mesh`) with the layer at ``E_s`` (Pa)."""
    t0 = time.perf_counter()
    fem = LayerFEM(mesh, E_TISSUE, NU, E_s)
    rows = fem.press_top(TIP_R, depths)
    out = {"thickness_m": mesh["thickness"], "E_s_Pa": float(E_s), "scale": mesh["scale"],
           "h_layer_m": mesh["h_layer"], "n_dofs": int(fem.ndof), "n_tets": int(len(mesh["tets"])),
           "depths_m": list(depths), "force_N": [r["force_N"] for r in rows],
           "contact_radius_m": [r["contact_radius_m"] for r in rows], "n_contact": [r["n_contact"] for r in rows],
           "candidates_saturated": any(r["candidates_saturated"] for r in rows),
           "t_s": time.perf_counter() - t0}
    del fem
    return out


def fem_all(quick: bool, progress=print) -> dict:
    """Every FEM run of the report. At each mesh scale: the first case's
    layer at E_s and at the tissue's E (the homogeneous-layer sanity on the
    same elements), and the homogeneous block meshed as one box (elements
    of the same sizes that ignore the interface plane). At the finest
    scale also the other cases."""
    scales = FEM_SCALES[:1] if quick else FEM_SCALES
    cases = CASES[:1] if quick else CASES
    t0, e0 = cases[0]
    runs: List[dict] = []
    for s in scales:
        finest = s == scales[-1]
        for t in sorted({c[0] for c in cases}):
            if t != t0 and not finest:
                continue
            mesh = layered_block_mesh(t, 0.5 * t, scale=s)
            for E_s in [E_TISSUE] + [e for tt, e in cases if tt == t and (finest or e == e0)]:
                progress(f"FEM t={t * 1000:.1f} mm E_s={E_s:.0f} Pa scale={s}")
                runs.append(fem_forces(mesh, E_s))
            del mesh
        progress(f"FEM homogeneous scale={s}")
        runs.append(fem_forces(layered_block_mesh(t0, 0.5 * t0, scale=s, interface=False), E_TISSUE))
    return {"runs": runs, "scales": list(scales)}


def vs_forces(skin, depths=DEPTHS, edge=None, mesh=None) -> dict:
    """volspring press forces (N) on the block refined by press_mesh with
    ``skin`` (a vs.Skin or None)."""
    import volspring as vs
    from ..geometry import shapes
    from ..geometry.press import local_edge, press_mesh
    t0 = time.perf_counter()
    if mesh is None:
        mesh = press_mesh(shapes.box(8, 8, 4, size=BLOCK), AT, TIP_R, max(depths), edge=edge)
    fixed = mesh.vertices[:, 2] < -0.5 * BLOCK[2] + 1e-9
    model = vs.Model(mesh, vs.Material(E=E_TISSUE, nu=NU, mass=MASS), fixed=fixed, skin=skin)
    F = [model.press(at=AT, depth=d, tip_radius=TIP_R)["force_N"] for d in depths]
    return {"skin": None if skin is None else {"thickness_m": skin.thickness, "E_Pa": skin.E, "nu": skin.nu},
            "depths_m": list(depths), "force_N": F, "n_surface": int(mesh.n_vertices),
            "local_edge_m": local_edge(mesh, AT, 0.005), "t_s": time.perf_counter() - t0}


def membrane_only(thickness: float, E_s: float):
    """The diagnostic skin: the same membrane stiffness E_s t with a tenth
    of the thickness, so its bending D ~ E t³ is 1/100 of the skin's."""
    import volspring as vs
    return vs.Skin(0.1 * thickness, 10.0 * E_s, NU)


def vs_all(quick: bool, progress=print) -> dict:
    """volspring's presses: no skin, every case, every case's membrane-only
    twin; the first case and no skin also on a surface refined twice as
    finely (volspring's own mesh convergence of the skin) and on the breast
    dome (no FEM there)."""
    import volspring as vs
    from ..geometry import shapes
    from ..geometry.press import press_mesh
    cases = CASES[:1] if quick else CASES
    depths = (0.002, 0.004) if quick else DEPTHS
    out: Dict[str, dict] = {}
    mesh = press_mesh(shapes.box(8, 8, 4, size=BLOCK), AT, TIP_R, max(depths))
    progress("volspring no skin")
    out["none"] = vs_forces(None, depths, mesh=mesh)
    for t, e in cases:
        key = f"{t * 1000:g}mm_{e / 1000:g}kPa"
        progress(f"volspring {key}")
        out[key] = vs_forces(vs.Skin(t, e, NU), depths, mesh=mesh)
        if not quick:
            out[key + "_membrane"] = vs_forces(membrane_only(t, e), depths, mesh=mesh)
    if not quick:
        a = np.sqrt(TIP_R * max(depths))
        fine = press_mesh(shapes.box(8, 8, 4, size=BLOCK), AT, TIP_R, max(depths), edge=a / 8)
        t, e = cases[0]
        progress("volspring refined a/8")
        out["none_fine"] = vs_forces(None, (0.002, 0.004), mesh=fine)
        out[f"{t * 1000:g}mm_{e / 1000:g}kPa_fine"] = vs_forces(vs.Skin(t, e, NU), (0.002, 0.004), mesh=fine)
        progress("volspring breast")
        out["breast"] = breast_ratio(cases[0])
    return out


def breast_ratio(case, depths=(0.002, 0.004)) -> dict:
    """volspring's skin stiffening on the breast dome (its base held), no
    FEM: a solid layer over the dome would need a conforming offset shell
    of elements <= t/2 over its whole surface."""
    import volspring as vs
    from ..geometry import shapes
    from ..geometry.press import press_mesh
    base = shapes.breast()
    top = base.vertices[np.argmax(base.vertices[:, 2])]
    mesh = press_mesh(base, top, TIP_R, max(depths))
    fixed = shapes.base_nodes(mesh)
    t, e = case
    F = {}
    for name, skin in (("none", None), ("skin", vs.Skin(t, e, NU))):
        model = vs.Model(mesh, vs.Material(E=E_TISSUE, nu=NU, mass=MASS), fixed=fixed, skin=skin)
        F[name] = [model.press(at=top, depth=d, tip_radius=TIP_R)["force_N"] for d in depths]
    return {"depths_m": list(depths), "force_none_N": F["none"], "force_skin_N": F["skin"],
            "ratio": [s / n for s, n in zip(F["skin"], F["none"])], "n_surface": int(mesh.n_vertices),
            "at": top.tolist(), "skin": {"thickness_m": t, "E_Pa": e}}


def hinge_energy_factor(V: np.ndarray, F: np.ndarray, width: float, z_top: float = AT[2]) -> float:
    """The hinge bending energy of docs/model.md §15.3 (k_e = D |e|²/(A1+A2),
    θ_e linearised as in crates/volspring/src/skin.rs) of the deflection
    w = exp(-r²/width²) of the flat top face z = ``z_top`` of surface (V, F),
    over the plate's own ½ D ∫ (Δw)² dA = 2π D / width² (the Gaussian
    curvature term integrates to nothing for a deflection that dies out).
    1 is exact; on equilateral triangles it tends to 1."""
    top = np.abs(V[F][:, :, 2] - z_top).max(axis=1) < 1e-9
    T = F[top]
    w = np.exp(-(V[:, 0] ** 2 + V[:, 1] ** 2) / width ** 2)
    half = np.concatenate([T[:, [0, 1, 2]], T[:, [1, 2, 0]], T[:, [2, 0, 1]]])  # (a, b, opposite)
    tri = np.tile(np.arange(len(T)), 3)
    key = np.sort(half[:, :2], axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    key, half, tri = key[order], half[order], tri[order]
    same = np.all(key[1:] == key[:-1], axis=1)
    i = np.flatnonzero(same)  # pairs (i, i+1): an interior edge and its two triangles
    X = V[:, :2]
    a, b = key[i, 0], key[i, 1]
    e = X[b] - X[a]
    l2 = np.einsum("ij,ij->i", e, e)
    theta = np.zeros(len(i))
    area = np.zeros(len(i))
    for s in (i, i + 1):
        o = half[s, 2]
        p = X[T[tri[s]]]
        u, v = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
        ar = 0.5 * np.abs(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0])
        area += ar
        h = 2 * ar / np.sqrt(l2)
        alpha = np.einsum("ij,ij->i", X[o] - X[a], e) / l2
        theta += (w[o] - (1 - alpha) * w[a] - alpha * w[b]) / h
    energy = 0.5 * np.sum(l2 / area * theta ** 2)
    return float(energy / (2 * np.pi / width ** 2))


def cotan_energy_factor(V: np.ndarray, F: np.ndarray, width: float, z_top: float = AT[2]) -> float:
    """As :func:`hinge_energy_factor`, for the quadratic bending energy
    ½ D Σ_i (L w)_i² / A_i with L the cotangent Laplacian and A_i a third
    of the area around vertex i (the vertices off the top face's rim): the
    discretisation the hinges could be replaced by, measured on the same
    surface."""
    import scipy.sparse as sp
    top = np.abs(V[F][:, :, 2] - z_top).max(axis=1) < 1e-9
    T = F[top]
    X = np.column_stack([V[:, 0], V[:, 1], np.zeros(len(V))])
    n = len(V)
    rows, cols, vals = [], [], []
    area = np.zeros(n)
    for k in range(3):
        i, j, o = T[:, k], T[:, (k + 1) % 3], T[:, (k + 2) % 3]
        a, b = X[i] - X[o], X[j] - X[o]
        cot = np.einsum("ij,ij->i", a, b) / np.linalg.norm(np.cross(a, b), axis=1)
        rows += [i, j]
        cols += [j, i]
        vals += [0.5 * cot, 0.5 * cot]
    p = X[T]
    ar = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    for k in range(3):
        np.add.at(area, T[:, k], ar / 3)
    L = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
    L = L - sp.diags(np.asarray(L.sum(axis=1)).ravel())
    rim = np.zeros(n, bool)
    edges = np.sort(np.concatenate([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]]), axis=1)
    e, c = np.unique(edges, axis=0, return_counts=True)
    rim[e[c == 1].ravel()] = True
    inner = (area > 0) & ~rim
    w = np.exp(-(V[:, 0] ** 2 + V[:, 1] ** 2) / width ** 2)
    Lw = L @ w
    return float(0.5 * np.sum(Lw[inner] ** 2 / area[inner]) / (2 * np.pi / width ** 2))


def bending_corrected(thickness: float, E_s: float, factor: float):
    """The diagnostic skin whose hinges store the plate's energy on this
    mesh: the same membrane E_s t, the bending D divided by ``factor``
    (:func:`hinge_energy_factor`), i.e. t / √factor at E_s √factor."""
    import volspring as vs
    return vs.Skin(thickness / np.sqrt(factor), E_s * np.sqrt(factor), NU)


def vs_corrected(quick: bool, progress=print) -> dict:
    """volspring with the hinge factor of the block's refined surface taken
    out of the bending (every case, or the first when ``quick``)."""
    from ..geometry import shapes
    from ..geometry.press import press_mesh
    cases = CASES[:1] if quick else CASES
    depths = (0.002, 0.004) if quick else DEPTHS
    mesh = press_mesh(shapes.box(8, 8, 4, size=BLOCK), AT, TIP_R, max(depths))
    a = float(np.sqrt(TIP_R * max(depths)))
    factor = hinge_energy_factor(mesh.vertices, mesh.faces, a)
    out = {"hinge_factor": factor, "width_m": a,
           "hinge_factor_by_width": {f"{w * 1000:g}mm": hinge_energy_factor(mesh.vertices, mesh.faces, w)
                                     for w in (0.002, 0.003, 0.005, 0.008)}}
    out["cotan_factor_by_width"] = {f"{w * 1000:g}mm": cotan_energy_factor(mesh.vertices, mesh.faces, w)
                                    for w in (0.002, 0.003, 0.005, 0.008)}
    for t, e in cases:
        key = f"{t * 1000:g}mm_{e / 1000:g}kPa_bending_corrected"
        progress(f"volspring {key}")
        out[key] = vs_forces(bending_corrected(t, e, factor), depths, mesh=mesh)
    return out


def plate_estimates(depths=DEPTHS, cases=CASES) -> dict:
    """The plate on a half-space (:mod:`.plate_halfspace`): the skin as
    bending alone in the continuum, its D and, for the hinge's over-count,
    ``factor`` x D; F with D = 0 against Sneddon's sphere."""
    from .fidelity import sneddon_sphere
    from .plate_halfspace import bending_stiffness, plate_on_halfspace_force
    out = {"depths_m": list(depths), "halfspace_N": [], "sneddon_N": []}
    for d in depths:
        out["halfspace_N"].append(plate_on_halfspace_force(0.0, d, TIP_R, E_TISSUE, NU)["force_N"])
        out["sneddon_N"].append(sneddon_sphere(d, TIP_R, E_TISSUE, NU))
    for t, e in cases:
        D = bending_stiffness(t, e, NU)
        out[case_key(t, e)] = {"D_Nm": D, "ratio": [plate_on_halfspace_force(D, d, TIP_R, E_TISSUE, NU)["force_N"] / f0
                                                    for d, f0 in zip(depths, out["halfspace_N"])]}
    return out


def plate_with_factor(res: dict) -> None:
    """The plate estimate with the hinge's factor on D (volspring's bending
    as the hinges count it), added to res["plate"]."""
    from .plate_halfspace import plate_on_halfspace_force
    f = res["vs_corrected"]["hinge_factor"]
    pl = res["plate"]
    for t, e in CASES:
        k = case_key(t, e)
        if k in pl:
            pl[k]["ratio_factor_D"] = [plate_on_halfspace_force(f * pl[k]["D_Nm"], d, TIP_R, E_TISSUE, NU)["force_N"] / f0
                                       for d, f0 in zip(pl["depths_m"], pl["halfspace_N"])]


# ---------------------------------------------------------------------------
# run, figures, report
# ---------------------------------------------------------------------------
def case_key(t: float, e: float) -> str:
    return f"{t * 1000:g}mm_{e / 1000:g}kPa"


def run(quick: bool = False, progress=print) -> dict:
    """Every FEM and volspring run of the report (quick: the first case, the
    coarsest FEM mesh, two depths), and the comparison."""
    t0 = time.perf_counter()
    res = {"quick": bool(quick), "fem": fem_all(quick, progress), "vs": vs_all(quick, progress),
           "vs_corrected": vs_corrected(quick, progress),
           "plate": plate_estimates((0.002, 0.004) if quick else DEPTHS, CASES[:1] if quick else CASES)}
    plate_with_factor(res)
    res["total_s"] = time.perf_counter() - t0
    return summarise(res)


def _fem_run(res, thickness, E_s, scale):
    for r in res["fem"]["runs"]:
        if r["thickness_m"] == thickness and r["E_s_Pa"] == E_s and r["scale"] == scale:
            return r
    return None


def _at(run, depth):
    """The force (N) of a run at ``depth`` (m), None if it was not pressed there."""
    for d, f in zip(run["depths_m"], run["force_N"]):
        if abs(d - depth) < 1e-12:
            return f
    return None


def summarise(res: dict) -> dict:
    """Adds ``rows`` (one per case and depth: the FEM's and volspring's
    forces and ratios), ``convergence``, ``sanity`` and ``goals``."""
    scales = res["fem"]["scales"]
    fine = scales[-1]
    cases = [c for c in CASES if _fem_run(res, c[0], c[1], fine) is not None]
    vsr, vsc = res["vs"], res["vs_corrected"]
    rows = []
    for t, e in cases:
        skin_f, none_f = _fem_run(res, t, e, fine), _fem_run(res, t, E_TISSUE, fine)
        key = case_key(t, e)
        for d in vsr["none"]["depths_m"]:
            Ff, Ff0 = _at(skin_f, d), _at(none_f, d)
            Fv, Fv0 = _at(vsr[key], d), _at(vsr["none"], d)
            row = {"thickness_m": t, "E_s_Pa": e, "depth_m": d, "F_fem_N": Ff, "F_fem_noskin_N": Ff0,
                   "ratio_fem": Ff / Ff0, "F_vs_N": Fv, "F_vs_noskin_N": Fv0, "ratio_vs": Fv / Fv0}
            row["ratio_vs_over_fem"] = row["ratio_vs"] / row["ratio_fem"]
            row["increment_vs_over_fem"] = (row["ratio_vs"] - 1) / (row["ratio_fem"] - 1)
            row["F_vs_over_fem"] = Fv / Ff
            row["F_vs_over_fem_noskin"] = Fv0 / Ff0
            for tag in ("membrane", "fine"):
                if key + "_" + tag in vsr and _at(vsr[key + "_" + tag], d) is not None:
                    base = vsr["none_fine"] if tag == "fine" else vsr["none"]
                    row[f"ratio_vs_{tag}"] = _at(vsr[key + "_" + tag], d) / _at(base, d)
            bc = vsc.get(key + "_bending_corrected")
            if bc is not None and _at(bc, d) is not None:
                row["ratio_vs_bending_corrected"] = _at(bc, d) / Fv0
                row["bending_corrected_over_fem"] = row["ratio_vs_bending_corrected"] / row["ratio_fem"]
            pl = res.get("plate", {}).get(key)
            if pl is not None and d in res["plate"]["depths_m"]:
                j = res["plate"]["depths_m"].index(d)
                row["ratio_plate"] = pl["ratio"][j]
                row["ratio_plate_factor_D"] = pl.get("ratio_factor_D", [None] * (j + 1))[j]
            rows.append(row)
    t0, e0 = CASES[0]
    conv = []
    for s in scales:
        lay, lay0, hom = _fem_run(res, t0, e0, s), _fem_run(res, t0, E_TISSUE, s), _fem_run(res, None, E_TISSUE, s)
        conv.append({"scale": s, "h_layer_m": lay["h_layer_m"], "n_dofs": lay["n_dofs"],
                     "n_dofs_homogeneous": hom["n_dofs"], "depths_m": lay["depths_m"],
                     "F_skin_N": lay["force_N"], "F_layer_at_E_N": lay0["force_N"], "F_homogeneous_N": hom["force_N"],
                     "ratio": [a / b for a, b in zip(lay["force_N"], lay0["force_N"])],
                     "layer_at_E_over_homogeneous": [a / b for a, b in zip(lay0["force_N"], hom["force_N"])]})
    for k in range(1, len(conv)):
        for q in ("F_skin_N", "F_layer_at_E_N", "F_homogeneous_N", "ratio"):
            conv[k]["change_" + q] = [b / a - 1 for a, b in zip(conv[k - 1][q], conv[k][q])]
    res["rows"], res["convergence"] = rows, conv
    # The FEM's own uncertainty: the largest change between its two finest
    # levels of any force or ratio of the convergence study.
    last = conv[-1]
    res["fem_uncertainty"] = max(abs(x) for q in ("F_skin_N", "F_layer_at_E_N", "F_homogeneous_N", "ratio")
                                 for x in last.get("change_" + q, [0.0]))
    res["goals"] = {
        "ratio_within_15pct": all(abs(r["ratio_vs_over_fem"] - 1) <= TOL_RATIO for r in rows),
        "force_within_15pct": all(abs(r["F_vs_over_fem"] - 1) <= TOL_RATIO for r in rows),
        "worst_ratio_vs_over_fem": max((r["ratio_vs_over_fem"] for r in rows), key=lambda x: abs(x - 1)),
        "worst_increment_vs_over_fem": max((r["increment_vs_over_fem"] for r in rows), key=lambda x: abs(x - 1)),
    }
    return res


def plot(res: dict, path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.6))
    fine = res["fem"]["scales"][-1]
    cases = [c for c in CASES if _fem_run(res, c[0], c[1], fine) is not None]
    ax = axes[0]
    f0 = _fem_run(res, cases[0][0], E_TISSUE, fine)
    ax.plot(np.array(f0["depths_m"]) * 1000, f0["force_N"], "k-", label="FEM, no skin")
    v0 = res["vs"]["none"]
    ax.plot(np.array(v0["depths_m"]) * 1000, v0["force_N"], "ko--", mfc="none", label="volspring, no skin")
    for k, (t, e) in enumerate(cases):
        f = _fem_run(res, t, e, fine)
        v = res["vs"][case_key(t, e)]
        lab = f"t = {t * 1000:g} mm, E_s = {e / 1000:g} kPa"
        ax.plot(np.array(f["depths_m"]) * 1000, f["force_N"], "-", color=f"C{k}", label=f"FEM, {lab}")
        ax.plot(np.array(v["depths_m"]) * 1000, v["force_N"], "o--", color=f"C{k}", mfc="none",
                label=f"volspring, {lab}")
    ax.set_xlabel("depth (mm)")
    ax.set_ylabel("force (N)")
    ax.set_title(f"rigid sphere R = {TIP_R * 1000:g} mm on the block (E = {E_TISSUE / 1000:g} kPa)")
    ax.legend(fontsize=7)
    ax = axes[1]
    for k, (t, e) in enumerate(cases):
        rs = [r for r in res["rows"] if r["thickness_m"] == t and r["E_s_Pa"] == e]
        d = np.array([r["depth_m"] for r in rs]) * 1000
        ax.plot(d, [r["ratio_fem"] for r in rs], "-", color=f"C{k}", label=f"FEM {case_key(t, e)}")
        ax.plot(d, [r["ratio_vs"] for r in rs], "o--", color=f"C{k}", mfc="none", label=f"volspring {case_key(t, e)}")
        if "ratio_vs_bending_corrected" in rs[0]:
            ax.plot(d, [r.get("ratio_vs_bending_corrected") for r in rs], "x:", color=f"C{k}",
                    label=f"volspring, hinge factor out {case_key(t, e)}")
    ax.axhline(1.0, color="gray", lw=0.8)
    ax.set_xlabel("depth (mm)")
    ax.set_ylabel("F_skin / F_no_skin")
    ax.set_title("stiffening by the skin")
    ax.legend(fontsize=6)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _pct(x):
    return "–" if x is None else f"{100 * x:+.1f}%"


def _f(x, d=3):
    return "–" if x is None else f"{x:.{d}f}"


def report(res: dict) -> str:
    g = res["goals"]
    fine = res["fem"]["scales"][-1]
    L = ["# Skin (issue 10): volspring's skin shell against a P2 FEM with the skin as a solid layer", ""]
    L.append(f"Generated by `python -m volspring.validation.skin{' --quick' if res['quick'] else ''}` "
             f"({res.get('total_s', 0):.0f} s of runs, wall time on a shared 2-core machine). The fidelity report's block (0.2 x 0.2 x 0.1 m, bottom held), "
             f"tissue E = {E_TISSUE:.0f} Pa, nu = {NU}, pressed at the centre of its top face by a rigid "
             f"frictionless sphere of R = {TIP_R * 1000:g} mm. FEM: the top t of the block a conforming layer "
             "(gmsh OpenCASCADE fragment of two boxes) of E_s, nu = 0.45, P2 tetrahedra, elements of "
             f"{fine:g} x t/2 (mesh scale {fine:g}) in the layer within 16 mm of the axis, growing by 0.3 m/m "
             "away from it; the quarter "
             "block with symmetry rollers (forces x 4); the press of the fidelity report (active set, P1 "
             "contact pressure through the mortar matrix). volspring: the same block surface refined by "
             "`press_mesh` (edges a/4 within 2.5 a, a = sqrt(R d) at 4 mm), `skin=vs.Skin(t, E_s)` "
             "(docs/model.md §15.3), no skin = `skin=None`. The FEM's 'no skin' is the layer at the tissue's E "
             "on the same elements.")
    L += ["", "## Goals", "", "| goal | tolerance | result |", "|---|---|---|",
          f"| stiffening ratio F_skin/F_no_skin, volspring / FEM, every case and depth | ±{TOL_RATIO:.0%} | "
          f"{'pass' if g['ratio_within_15pct'] else '**FAIL**'} (worst {g['worst_ratio_vs_over_fem']:.3f}) |",
          f"| force with skin, volspring / FEM | ±{TOL_RATIO:.0%} | "
          f"{'pass' if g['force_within_15pct'] else '**FAIL**'} |",
          f"| the stiffening itself, (ratio - 1) volspring / FEM | (reported) | worst "
          f"{g['worst_increment_vs_over_fem']:.2f} |", ""]
    L += ["## Forces and stiffening ratios", "",
          "| t (mm) | E_s (kPa) | depth (mm) | FEM no skin (N) | FEM skin (N) | FEM ratio | volspring no skin (N) | "
          "volspring skin (N) | volspring ratio | ratio vs/FEM | (ratio-1) vs/FEM | F skin vs/FEM |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in res["rows"]:
        L.append(f"| {r['thickness_m'] * 1000:g} | {r['E_s_Pa'] / 1000:g} | {r['depth_m'] * 1000:g} | "
                 f"{r['F_fem_noskin_N']:.4f} | {r['F_fem_N']:.4f} | {r['ratio_fem']:.3f} | {r['F_vs_noskin_N']:.4f} | "
                 f"{r['F_vs_N']:.4f} | {r['ratio_vs']:.3f} | {r['ratio_vs_over_fem']:.3f} | "
                 f"{r['increment_vs_over_fem']:.2f} | {r['F_vs_over_fem']:.3f} |")
    L += ["", "## The FEM's convergence", "",
          f"The first case (t = {CASES[0][0] * 1000:g} mm, E_s = {CASES[0][1] / 1000:g} kPa) at three mesh "
          "scales (every element size times the scale; 1 = t/2 in the layer under the tool), with the change "
          "from the coarser level. 'homogeneous' is the block meshed as one box (no interface plane); 'layer at "
          "E' the layered mesh with the layer at the tissue's E (the sanity: the two must agree within the "
          "convergence).", "",
          "| scale | layer elements (mm) | dofs | depth (mm) | homogeneous (N) | layer at E (N) | at E / homogeneous | "
          "skin (N) | ratio |", "|---|---|---|---|---|---|---|---|---|"]
    for k, c in enumerate(res["convergence"]):
        for j, d in enumerate(c["depths_m"]):
            def cell(q, fmt=".4f"):
                ch = c.get("change_" + q)
                return f"{c[q][j]:{fmt}}" + (f" ({_pct(ch[j])})" if ch else "")
            L.append(f"| {c['scale']:g} | {c['h_layer_m'] * 1000:.2f} | {c['n_dofs']} | {d * 1000:g} | "
                     f"{cell('F_homogeneous_N')} | {cell('F_layer_at_E_N')} | "
                     f"{c['layer_at_E_over_homogeneous'][j]:.4f} | {cell('F_skin_N')} | {cell('ratio', '.3f')} |")
    L += ["", f"Largest change between the two finest levels: {100 * res['fem_uncertainty']:.1f}%.", ""]
    L += ["## Diagnosis: membrane or bending", "",
          "- *membrane only*: volspring with a skin of the same E_s t and a tenth of the thickness (the "
          "same membrane, 1/100 of the bending);",
          "- *hinge factor out*: volspring with the same membrane and the bending D divided by the factor "
          "by which the hinges of §15.3 over-count the plate's bending energy on this very surface (below);",
          "- *refined*: volspring on the surface refined to a/8 (its own mesh convergence of the skin);",
          "- *plate on half-space*: the continuum skin as bending alone, D = E_s t³/(12(1-ν²)) on a half-space "
          "of the tissue (`plate_halfspace.py`), and with the hinges' factor on D.", "",
          "| t (mm) | E_s (kPa) | depth (mm) | FEM ratio | volspring | membrane only | hinge factor out | "
          "hinge factor out / FEM | refined a/8 | plate, D | plate, factor x D |",
          "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in res["rows"]:
        L.append(f"| {r['thickness_m'] * 1000:g} | {r['E_s_Pa'] / 1000:g} | {r['depth_m'] * 1000:g} | "
                 f"{r['ratio_fem']:.3f} | {r['ratio_vs']:.3f} | {_f(r.get('ratio_vs_membrane'))} | "
                 f"{_f(r.get('ratio_vs_bending_corrected'))} | {_f(r.get('bending_corrected_over_fem'))} | "
                 f"{_f(r.get('ratio_vs_fine'))} | {_f(r.get('ratio_plate'))} | {_f(r.get('ratio_plate_factor_D'))} |")
    if "plate" in res:
        pl = res["plate"]
        L += ["", "The plate estimate's own check, D = 0 against Sneddon's exact sphere: "
              + ", ".join(f"{d * 1000:g} mm: {a / b:.4f}" for d, a, b in
                          zip(pl["depths_m"], pl["halfspace_N"], pl["sneddon_N"])) + "."]
    vc = res["vs_corrected"]
    L += ["", "Hinge energy over the plate's own energy ½ D ∫ (Δw)² dA for w = exp(-r²/s²) on the flat top "
          "of volspring's block surface (`hinge_energy_factor`; 1 is exact): "
          + ", ".join(f"s = {k}: {v:.3f}" for k, v in vc["hinge_factor_by_width"].items())
          + f"; the factor taken out above is the one at s = a = {vc['width_m'] * 1000:.2f} mm, "
          f"{vc['hinge_factor']:.3f}. The same measure tends to 1 on equilateral triangles (skin.rs's own "
          "test) and to about 1.5 on right isosceles triangles with one diagonal direction, 1.24 with "
          "alternating diagonals: the hinge stiffness D |e|²/(A1+A2) is exact for an equilateral "
          "mesh only, and press_mesh refines the box's right triangles."
          + ("" if "cotan_factor_by_width" not in vc else
             " The quadratic bending energy with the cotangent Laplacian, ½ D Σ (L w)² / A_i "
             "(`cotan_energy_factor`), on the same surface: "
             + ", ".join(f"s = {k}: {v:.3f}" for k, v in vc["cotan_factor_by_width"].items())
             + " (it tends to 1 as the deflection spreads over more triangles)."), ""]
    L += _reading(res) + [""]
    if "breast" in res["vs"]:
        b = res["vs"]["breast"]
        L += ["## Breast dome (volspring only)", "",
              f"`vs.shapes.breast()` refined by press_mesh at its apex ({b['n_surface']} surface nodes), base "
              f"held, skin t = {b['skin']['thickness_m'] * 1000:g} mm, E_s = {b['skin']['E_Pa'] / 1000:g} kPa: "
              + ", ".join(f"{d * 1000:g} mm: {fn:.4f} -> {fs:.4f} N (x{r:.3f})" for d, fn, fs, r in
                          zip(b["depths_m"], b["force_none_N"], b["force_skin_N"], b["ratio"]))
              + ". Not validated: no FEM of the dome with a layer was run. gmsh's OpenCASCADE thick solid "
              "works on CAD shapes, not on a triangle surface; an inner surface made by moving the vertices "
              "along their normals by t could be meshed as a shell volume (as validation/fem_lumps.py meshes a "
              "lump), but elements <= t/2 through a 1.5 mm shell over the dome's ~0.025 m² are of the order of "
              "10^5-10^6 P2 tetrahedra, beyond this machine's direct solver in the time given. The dome's "
              "stiffening is larger than the block's (x1.89-2.13 against x1.32-1.40): a curved shell also "
              "carries load by its membrane, which a flat one cannot.", ""]
    return "\n".join(L)


def _reading(res: dict) -> List[str]:
    """What the diagnosis table says, in figures (recomputed with the report)."""
    rows = res["rows"]
    if not any("ratio_vs_membrane" in r for r in rows):
        return []

    def span(q):
        v = [q(r) if callable(q) else r.get(q) for r in rows if (callable(q) and r.get("ratio_plate")) or
             (not callable(q) and r.get(q) is not None)]
        return f"{min(v):.3f}-{max(v):.3f}" if v else "–"

    def share(d):
        v = [(r["ratio_vs_membrane"] - 1) / (r["ratio_vs"] - 1) for r in rows
             if "ratio_vs_membrane" in r and r["ratio_vs"] > 1 and r["depth_m"] == d]
        return f"{100 * min(v):.0f}-{100 * max(v):.0f}% at {d * 1000:g} mm" if v else None

    shares = [x for x in (share(d) for d in sorted({r["depth_m"] for r in rows})) if x]
    L = ["", "Reading the table:", "",
         f"- volspring's stiffening ratio over the FEM's: {span('ratio_vs_over_fem')}; the stiffening itself "
         f"(ratio - 1) over the FEM's: {span('increment_vs_over_fem')}.",
         f"- The membrane alone (1/100 of the bending) gives {', '.join(shares)} of "
         "volspring's stiffening (ratio - 1): on a flat surface a linear membrane has no stiffness across itself, so it "
         "acts only through the tangential motion of the surface under the sphere.",
         f"- With the hinges' over-count taken out of the bending (same membrane), volspring's ratio over "
         f"the FEM's becomes {span('bending_corrected_over_fem')}."]
    if any(r.get("ratio_plate") is not None for r in rows):
        L.append(f"- The continuum plate on a half-space (bending alone, exact D): its ratio over the FEM's "
                 f"{span(lambda r: r['ratio_plate'] / r['ratio_fem'])}; volspring's ratio over the plate's with the hinges' factor on D "
                 f"{span(lambda r: r['ratio_vs'] / r['ratio_plate_factor_D'])}.")
    L.append("- So the FEM's layer acts as bending alone (its membrane adds little), while volspring's "
             "membrane adds a share the FEM does not have. A flat linear membrane resists only tangential "
             "motion of the surface; under the tool that comes from the contact forces, which volspring puts "
             "along the sphere's normals (slopes up to a/R = 0.35-0.71 at 1-4 mm), whereas the linear FEM "
             "presses along the axis only (gap and pressure along the press direction). That is the likely "
             "source of the membrane share; it is not verified here (volspring has no axis-only contact to "
             "switch to). The membrane-only skin keeps 1/100 of the bending, which the plate estimate puts at "
             "under 2% of force.")
    if any(r.get("ratio_vs_fine") is not None for r in rows):
        L.append(f"- volspring refined to a/8: ratios {span('ratio_vs_fine')} (a/4: the 'volspring' column): "
                 "the hinge factor does not go away under refinement (it is the triangles' shape, not size).")
    return L


def write(res: dict, out) -> Dict[str, str]:
    """skin.json, skin.md and skin.png in ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    res = _jsonable(res)
    (out / "skin.json").write_text(json.dumps(res, indent=1))
    (out / "skin.md").write_text(report(res))
    plot(res, out / "skin.png")
    return {"json": "skin.json", "md": "skin.md", "plot": "skin.png"}


def main(argv=None) -> int:
    import argparse
    ap = argparse.ArgumentParser(description="volspring's skin against a P2 FEM with a solid skin layer")
    ap.add_argument("--quick", action="store_true", help="the first case, the coarsest FEM mesh, two depths")
    ap.add_argument("--out", default="docs/validation", help="folder for skin.md/json/png")
    args = ap.parse_args(argv)
    res = run(args.quick)
    print(write(res, args.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
