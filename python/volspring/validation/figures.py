"""Plots of the validation (matplotlib, Agg backend), including the paper's
Figure 6 comparison. Drawing only: every function takes results computed
elsewhere (:mod:`.validate`) and a path; nothing here runs an experiment."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _surface(ax, V, F, values, cmap, vmin, vmax, view=(25, -60), light=True):
    """A shaded triangle surface coloured by per-vertex `values`."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection
    import matplotlib.colors as mcolors
    plt = _plt()
    tri = V[F]
    fv = values[F].mean(axis=1)
    norm = mcolors.Normalize(vmin=vmin, vmax=vmax)
    rgba = plt.get_cmap(cmap)(norm(fv))
    if light:
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-30
        el, az = np.radians(view[0]), np.radians(view[1])
        eye = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        shade = 0.55 + 0.45 * np.clip(n @ eye, 0, 1)
        rgba[:, :3] *= shade[:, None]
    pc = Poly3DCollection(tri, facecolors=rgba, edgecolors=(0, 0, 0, 0.08), linewidths=0.2)
    ax.add_collection3d(pc)
    lo, hi = V.min(axis=0), V.max(axis=0)
    ext = np.maximum(hi - lo, 1e-3 * (hi - lo).max())
    ax.set_xlim(lo[0], lo[0] + ext[0])
    ax.set_ylim(lo[1], lo[1] + ext[1])
    ax.set_zlim(lo[2], lo[2] + ext[2])
    ax.set_box_aspect(tuple(ext), zoom=1.25)
    ax.view_init(*view)
    ax.set_axis_off()
    return plt.cm.ScalarMappable(norm=norm, cmap=cmap)


def plot_table1(t1: dict, path, paper: dict) -> Path:
    """E re-extracted against the node count; ``paper`` maps nodes to
    {E: E_apparent} (the paper's Table 1, drawn as black triangles)."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, E in zip(axes, (67.0, 100.0)):
        for s, d, st in (("A", "normal", "s--"), ("A", "radial", "s:"), ("B", "normal", "o-"), ("B", "radial", "o:")):
            rows = [r for r in t1["rows"] if r["E_input"] == E and r["scheme"] == s and r["discretisation"] == d]
            ax.plot([r["nodes"] for r in rows], [r["E_apparent"] for r in rows], st, label=f"Scheme {s}, {d}")
        ks = sorted(paper)
        ax.plot(ks, [paper[k][E] for k in ks], "k^", ms=8, label="paper")
        ax.axhline(E, color="gray", lw=0.8)
        ax.set_xscale("log")
        ax.set_xlabel("nodes")
        ax.set_title(f"E = {E:g} Pa")
    axes[0].set_ylabel("re-extracted E (Pa)")
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_refinement(r: dict, path) -> Path:
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.3))
    k = len(r["forces"]) - 1
    edges = np.asarray(r["bin_edges"])
    mids = 0.5 * (edges[1:] + edges[:-1])
    for ax, scheme in zip(axes[:2], ("A", "B")):
        res = r["schemes"][scheme][k]["_res"]
        for key, col in (("coarse", "tab:blue"), ("refined", "tab:red")):
            d = res[key]
            ax.plot(1e3 * d["dist"], 1e3 * d["disp"], ".", ms=2, color=col, alpha=0.35)
            ax.plot(1e3 * mids, 1e3 * d["profile"], "-", color=col, lw=1.8,
                    label=f"force on a node in the {key} area")
        ax.set_xlabel("distance from the loaded node (mm)")
        ax.set_ylabel("|u| (mm)")
        ax.set_yscale("log")
        ax.set_title(f"Scheme {scheme}, F = {1e4 * r['forces'][k]:.0f}e-4 N: "
                     f"std of difference {1e3 * r['schemes'][scheme][k]['std_diff']:.3f} mm")
        ax.legend(fontsize=8)
    ax = axes[2]
    for scheme, st, col in (("A", "s-", "tab:purple"), ("B", "o-", "tab:green")):
        ax.plot([1e4 * f for f in r["forces"]], [1e3 * x["std_diff"] for x in r["schemes"][scheme]], st,
                color=col, label=f"Scheme {scheme} std")
        ax.plot([1e4 * f for f in r["forces"]], [1e3 * abs(x["mean_diff"]) for x in r["schemes"][scheme]],
                st.replace("-", ":"), color=col, mfc="none", label=f"Scheme {scheme} |mean|")
    ax.set_xlabel("force (1e-4 N)")
    ax.set_ylabel("difference of the patterns (mm)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_fem(f: dict, path) -> Path:
    plt = _plt()
    cases = [c for c in f["cases"] if "_fields" in c]
    labels = ["FEM"] + [k for k in ("A", "B", "VMSS") if any(k in c["_fields"] for c in cases)]
    fig = plt.figure(figsize=(3.2 * len(labels) + 0.6, 3.0 * len(cases)))
    views = {"cube compression": (20, -60), "cube shear": (10, -90), "sphere indentation": (15, -60),
             "breast indentation": (15, -70)}
    for i, c in enumerate(cases):
        mesh = c["_mesh"]
        V, F = mesh.vertices, mesh.faces
        size = (V.max(axis=0) - V.min(axis=0)).max()
        peak = c["fem_peak"]
        scale = 0.15 * size / peak
        vmax = 1.5 * peak  # colours clipped at 1.5 x the FEM peak (a model's outliers would wash out the rest)
        for j, k in enumerate(labels):
            ax = fig.add_subplot(len(cases), len(labels), i * len(labels) + j + 1, projection="3d")
            u = c["_fields"].get(k)
            if u is None:
                ax.set_axis_off()
                continue
            sm = _surface(ax, V + scale * u, F, np.linalg.norm(u, axis=1), "viridis", 0, vmax,
                          view=views.get(c["name"], (20, -60)))
            t = f"{c['name']}: {k}" if k == "FEM" else \
                f"{k}: RMS {100 * c['models'][k]['rms_rel']:.1f}%, max {100 * c['models'][k]['max_rel']:.0f}%"
            ax.set_title(t, fontsize=8)
        cax = fig.add_axes([0.925, 1 - (i + 0.85) / len(cases), 0.008, 0.7 / len(cases)])
        cb = fig.colorbar(sm, cax=cax, extend="max")
        cb.ax.tick_params(labelsize=6)
        cb.set_label(f"|u| (m), clipped at 1.5 x FEM peak; shapes x{scale:.0f}", fontsize=6)
    fig.subplots_adjust(left=0.0, right=0.91, top=0.97, bottom=0.0, wspace=0.0, hspace=0.08)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_volume(v: dict, path) -> Path:
    plt = _plt()
    names = list(v["cases"])
    fig, axes = plt.subplots(1, len(names), figsize=(5.5 * len(names), 4))
    axes = np.atleast_1d(axes)
    for ax, name in zip(axes, names):
        c = v["cases"][name]
        for key, st in (("A_uniform", "s--"), ("A_runtime", "s-"), ("B_uniform", "o--"), ("B_runtime", "o-"),
                        ("B_runtime_local", "^-")):
            ax.plot(v["forces"], c[key]["volume_deviation_percent"], st, label=key.replace("_", ", ") + " weights")
        ax.axhline(0, color="gray", lw=0.8)
        ax.set_xlabel("poke force (N)")
        ax.set_ylabel("volume deviation (%)")
        ax.set_title(f"{name} ({c['nodes']} nodes)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_figure6(lo: dict, path) -> Path:
    """Side by side: the same poke with uniform and with runtime weights,
    coloured by the normal displacement (red = outward: the restoring
    bulge; blue = inward)."""
    plt = _plt()
    mesh = lo["_mesh"]
    V, F = mesh.vertices, mesh.faces
    fn = mesh.face_normals * mesh.face_areas[:, None]
    N = np.zeros_like(V)
    for k in range(3):
        np.add.at(N, F[:, k], fn)
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    ws = list(lo["weights"])
    uns = {k: np.einsum("ij,ij->i", lo["weights"][k]["_u"], N) for k in ws}
    out_max = max(lo["weights"][k]["max_outward_m"] for k in ws)
    fig = plt.figure(figsize=(5 * len(ws) + 1, 4.2))
    size = (V.max(axis=0) - V.min(axis=0)).max()
    indent = max(lo["weights"][k]["indentation_m"] for k in ws)
    scale = min(1.0, 0.2 * size / max(indent, 1e-12))
    for j, k in enumerate(ws):
        ax = fig.add_subplot(1, len(ws), j + 1, projection="3d")
        d = lo["weights"][k]
        sm = _surface(ax, V + scale * d["_u"], F, uns[k], "RdBu_r", -out_max, out_max, view=(30, -75))
        lab = {"runtime": f"runtime weights (locality {lo.get('default_locality', '')})",
               "runtime_local": "runtime weights, fully local"}.get(k, f"{k} weights")
        ax.set_title(f"{lab}:\n{100 * d['share_restoring_within_2r']:.0f}% of the restoring bulge "
                     f"within 2r, volume {d['volume_deviation_percent']:+.2f}%", fontsize=9)
    cb = fig.colorbar(sm, ax=fig.axes, shrink=0.6, extend="min")
    cb.set_label("u·N (m), clipped at the largest outward value", fontsize=8)
    fig.suptitle(f"Same poke ({lo['force_N']:g} N at the apex, r = {1e3 * lo['radius']:.0f} mm), Scheme B"
                 + ("" if scale == 1.0 else f", displacement shown x{scale:.2f}"), fontsize=11)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_fidelity(res: dict, path) -> Path:
    """The fidelity report (issue 8): model / reference per case, the
    default model (filled) and Scheme B (open, patch rows), with the goal's
    +-15% band."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.8), gridspec_kw={"width_ratios": [3, 1]})
    ax = axes[0]
    labels, x = [], 0
    marks = {0.3: "o", 0.45: "s", 0.49: "^"}
    for r in res["indentation"]:
        for kind in ("patch", "press"):
            for p in r[kind]:
                ratio = p.get("ratio")
                m = marks.get(r["nu"], "o")
                col = "C0" if kind == "patch" else "C3"
                if ratio is not None:
                    ax.plot(x, ratio, m, color=col, ms=5)
                if kind == "patch" and p.get("ratio_B") is not None:
                    ax.plot(x, p["ratio_B"], m, mfc="none", color="gray", ms=5)
                tag = f"{p['a_m'] * 1000:.0f}" if kind == "patch" else f"d{p['depth_m'] * 1000:.0f}"
                labels.append(f"{r['shape']} {r['nu']} {tag}")
                x += 1
    ax.axhspan(0.85, 1.15, color="C2", alpha=0.15, label="goal ±15%")
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xticks(range(len(labels)))
    ax.set_xticklabels(labels, rotation=90, fontsize=5)
    ax.set_ylabel("model / FEM")
    ax.set_yscale("log")
    ax.set_title("patch (blue: centre displacement, grey open: Scheme B) and rigid sphere (red: force)")
    ax.legend(loc="lower right", fontsize=7)
    ax = axes[1]
    names, vals, tols = [], [], []
    for c in res.get("cube", []):
        for k, tol in (("clamped", 0.02), ("rollers", 0.02)):
            names.append(f"cube {k} {c['nu']}")
            vals.append(c[k]["ratio"])
            tols.append(tol)
    for key, tol in (("sag", 0.15), ("beam", 0.20)):
        for c in res.get(key, []):
            names.append(f"{key} {c['nu']}")
            vals.append(c["ratio"])
            tols.append(tol)
    y = np.arange(len(names))
    ax.errorbar(np.ones(len(y)), y, xerr=np.asarray(tols), fmt="none", ecolor="C2", alpha=0.5, elinewidth=6)
    ax.plot(vals, y, "ko", ms=5)
    ax.set_yticks(y)
    ax.set_yticklabels(names, fontsize=7)
    ax.axvline(1.0, color="k", lw=0.8)
    ax.set_xlabel("model / FEM (green: goal)")
    ax.set_title("global modes")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return Path(path)
