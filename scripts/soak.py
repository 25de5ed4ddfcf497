"""Soak of the real-time loop (hardening issue): minutes of a moving probe,
resets and material changes, watching for a growing memory, a stuck loop
or insane stats.

    .venv/bin/python scripts/soak.py [--minutes 10] [--scheme solid|B] [--out out/soak.json]

Every second it moves the fingertip along a Lissajous path over the breast
(in and out of contact, up to 6 mm deep), every 20 s resets the loop, every
60 s changes the material (a new model on the same elements and a new loop,
as the demo does). It records the process's resident memory, the loop's
rates and status, and fails (exit 1) on a fault that reset does not clear,
a loop that stops stepping for 5 s, a force above the limit or a NaN.
The RSS trend is the slope of a line fitted to the second half of the run
(after the allocator's warm-up), MB per minute.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--scheme", default="solid", choices=["solid", "B"])
    p.add_argument("--out", default="out/soak.json")
    args = p.parse_args(argv)
    import volspring as vs

    mesh = vs.shapes.breast()
    fixed = vs.shapes.base_nodes(mesh)
    moduli = [3000.0, 1500.0, 6000.0, 3000.0, 12000.0]
    model = vs.Model(mesh, vs.Material(E=moduli[0], nu=0.45, mass=0.5), fixed=fixed, scheme=args.scheme)
    top = mesh.vertices[:, 2].max()
    rt = vs.Realtime(model)
    limit = rt.force_limit
    samples, problems = [], []
    t0 = time.perf_counter()
    last_steps, last_progress = 0, t0
    k_material, k_reset = 0, 0
    end = args.minutes * 60.0
    while (t := time.perf_counter() - t0) < end:
        # The path: a Lissajous figure over the top, 6 mm deep at most, out
        # of contact a third of the time.
        x, y = 0.03 * math.sin(0.7 * t), 0.03 * math.sin(1.1 * t + 0.5)
        depth = 0.006 * max(0.0, math.sin(0.5 * t))
        rt.set_device((x, y, top + 0.008 - depth))
        time.sleep(0.02)
        st = rt.stats()
        f = np.array(rt.feedback_force())
        now = time.perf_counter()
        if not np.isfinite(f).all() or np.linalg.norm(f) > limit * (1 + 1e-9):
            problems.append(f"t={t:.0f}s: force {f.tolist()} N (limit {limit} N)")
        if st["steps"] != last_steps or st.get("paused"):
            last_steps, last_progress = st["steps"], now
        elif now - last_progress > 5.0:
            problems.append(f"t={t:.0f}s: no step for {now - last_progress:.1f} s ({st['status']}, {st['error']})")
            last_progress = now
        if st["status"] == "fault":
            rt.reset()
        if int(t // 20) > k_reset:
            k_reset = int(t // 20)
            rt.reset()
        if int(t // 60) > k_material:
            k_material = int(t // 60)
            rt.stop()
            model = model.with_material(vs.Material(E=moduli[k_material % len(moduli)], nu=0.45, mass=0.5))
            rt = vs.Realtime(model)
            last_steps, last_progress = 0, time.perf_counter()
        if not samples or now - t0 - samples[-1]["t"] >= 1.0:
            samples.append({"t": round(now - t0, 2), "rss_mb": round(rss_mb(), 2), "rate_hz": st["rate_hz"],
                            "haptic_rate_hz": st.get("haptic_rate_hz", 0.0), "step_p99_us": st["step_p99_us"],
                            "haptic_p99_us": st.get("haptic_p99_us", 0.0), "status": st["status"],
                            "force_N": float(np.linalg.norm(f))})
            if len(samples) % 30 == 0:
                s = samples[-1]
                print(f"{s['t']:7.0f} s  RSS {s['rss_mb']:7.1f} MB  body {s['rate_hz']:7.1f} Hz  "
                      f"haptic {s['haptic_rate_hz']:6.0f} Hz  force {s['force_N']:.3f} N", flush=True)
    rt.stop()
    half = [s for s in samples if s["t"] >= end / 2]
    slope = float(np.polyfit([s["t"] / 60 for s in half], [s["rss_mb"] for s in half], 1)[0]) if len(half) > 2 else 0.0
    out = {"minutes": args.minutes, "scheme": args.scheme, "load_average": os.getloadavg()[0],
           "rss_start_mb": samples[0]["rss_mb"], "rss_end_mb": samples[-1]["rss_mb"],
           "rss_max_mb": max(s["rss_mb"] for s in samples), "rss_slope_mb_per_min_second_half": slope,
           "material_changes": k_material, "resets": k_reset,
           "body_rate_hz_median": float(np.median([s["rate_hz"] for s in samples])),
           "haptic_rate_hz_median": float(np.median([s["haptic_rate_hz"] for s in samples])),
           "haptic_p99_us_median": float(np.median([s["haptic_p99_us"] for s in samples])),
           "problems": problems}
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        json.dump({"summary": out, "samples": samples}, f, indent=1)
    print(json.dumps(out, indent=1))
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
