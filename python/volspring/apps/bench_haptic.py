"""`volspring bench --haptic`: the multirate loop's rates (docs/model.md §16).

For each model, a 4 mm fingertip press and release over `seconds`, with
the loop's defaults (haptic thread at 4 kHz, the body stepped at the rate
its step allows): the haptic rate, the 99th percentile of the interval
between haptic ticks and of a tick's work, the global step rate and its
step time; then the fitted exponent of the global step's median cost
against the node count. Wall-clock figures on a shared machine: the command
prints the load average next to them.
"""
from __future__ import annotations

import json
import os
import time

import numpy as np


def _cases(quick: bool):
    from ..geometry import shapes
    cases = [("breast", "solid", shapes.breast(), "base"),
             ("cube n=20", "B", shapes.cube(n=20), "bottom"),
             ("breast", "B", shapes.breast(), "base"),
             ("cube n=40", "B", shapes.cube(n=40), "bottom"),
             ("icosphere 6", "B", shapes.icosphere(subdivisions=6, radius=0.05), "cap")]
    return cases[:3] if quick else cases


def _fixed(mesh, how):
    from ..geometry import shapes
    z = mesh.vertices[:, 2]
    if how == "base":
        return shapes.base_nodes(mesh)
    if how == "cap":
        return z < z.min() + 0.1 * np.ptp(z)
    return z < z.min() + 1e-9


def run_case(name, scheme, mesh, how, seconds, progress=None):
    from ..core import Material, Model
    from ..realtime import Realtime
    model = Model(mesh, Material(E=3000.0, nu=0.45, mass=0.5), fixed=_fixed(mesh, how), scheme=scheme)
    top = int(np.argmax(np.where(model.fixed, -np.inf, model.rest_positions[:, 2])))
    x0 = model.rest_positions[top].astype(float)
    r = 0.008
    with Realtime(model) as rt:
        rt.set_device(tuple(x0 + [0.0, 0.0, r + 0.002]))
        time.sleep(0.5)
        t0 = time.perf_counter()
        while (t := time.perf_counter() - t0) < seconds:
            d = 0.004 * np.sin(np.pi * t / seconds)
            rt.set_device(tuple(x0 + [0.0, 0.0, r - d]))
            time.sleep(0.002)
        st = rt.stats()
    row = {"case": name, "scheme": scheme, "surface_nodes": int(model.n_nodes), "nodes": int(model.n_points),
           "haptic_rate_hz": st["haptic_rate_hz"], "haptic_p99_us": st["haptic_p99_us"],
           "haptic_compute_p99_us": st["haptic_compute_p99_us"], "global_rate_hz": st["rate_hz"],
           "step_median_us": st["step_median_us"], "step_p99_us": st["step_p99_us"], "status": st["status"]}
    if progress:
        progress(row)
    return row


def fitted_exponent(rows):
    """Slope of log(step median) against log(nodes) over the Scheme B rows."""
    b = [r for r in rows if r["scheme"] == "B" and r["step_median_us"] > 0]
    if len(b) < 2:
        return None
    x = np.log([r["nodes"] for r in b])
    y = np.log([r["step_median_us"] for r in b])
    return float(np.polyfit(x, y, 1)[0])


def bench(quick=False, as_json=False, seconds=4.0):
    def show(row):
        if not as_json:
            print(f"{row['case']:>12} {row['scheme']:>5} {row['nodes']:6d} {row['haptic_rate_hz']:9.0f} "
                  f"{row['haptic_p99_us']:9.0f} {row['haptic_compute_p99_us']:9.1f} {row['global_rate_hz']:8.1f} "
                  f"{row['step_median_us']:10.0f} {row['step_p99_us']:10.0f}", flush=True)
    if not as_json:
        print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; a {seconds:g} s press per model")
        print(f"{'case':>12} {'sch':>5} {'nodes':>6} {'haptic Hz':>9} {'p99 us':>9} {'work p99':>9} "
              f"{'body Hz':>8} {'step med us':>10} {'step p99':>10}")
    rows = [run_case(*c, seconds=seconds, progress=show) for c in _cases(quick)]
    k = fitted_exponent(rows)
    if as_json:
        print(json.dumps({"rows": rows, "scheme_b_step_exponent": k, "load_average": os.getloadavg()[0]}))
    elif k is not None:
        print(f"Scheme B global step cost ~ n^{k:.2f} (median step against all nodes)")
    return 0
