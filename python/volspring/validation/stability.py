"""Largest stable time step of the integrators, measured (docs/stability.md).

For a model and an integrator setting, a time step ``dt`` is called
*stable* when 200 steps from a perturbed start (every free node moved by a
seeded random displacement of 0.1 % of the object's size, at rest, no
external load, no gravity) stay finite and the total energy (kinetic +
elastic) never exceeds ``energy_factor`` (10) times its initial value. The
default Rayleigh damping of the model stays on, as a user would run it:
with damping the physical energy can only decrease, so growth beyond the
start is a numerical instability.

The largest stable step is found by a bisection on ``log(dt)`` between
``dt_min`` = 1e-6 s and ``dt_max`` = 0.1 s: if ``dt_max`` is stable the
result is reported as ``>= dt_max``, if ``dt_min`` is not, as ``< dt_min``.
Stability is not guaranteed to be monotone in ``dt`` for a nonlinear
solver, so the table also checks 0.01 s and 0.001 s directly.

    python -m volspring.stability            # the table of docs/stability.md
    python -m volspring.stability --quick    # a smaller grid, for a smoke test
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from typing import Dict, Iterable, List, Optional, Sequence

import numpy as np

from ..geometry import shapes
from ..core import Material, Model, Simulation

__all__ = ["INTEGRATORS", "make_model", "is_stable", "max_stable_dt", "stability_table",
           "markdown_table", "main"]

#: Integrator settings compared: name -> keyword arguments of Simulation.
INTEGRATORS: Dict[str, dict] = {
    "implicit": dict(integrator="implicit"),
    "realtime": dict(integrator="implicit", newton_iterations=1, matrix="frozen"),
    "symplectic": dict(integrator="symplectic"),
}

#: Meshes compared: name -> (mesh factory, fixed-node mask factory).
RESOLUTIONS = {
    "cube10": (lambda: shapes.cube(10, size=0.1),
               lambda m: shapes.base_nodes(m, z=-0.05)),
    "cube20": (lambda: shapes.cube(20, size=0.1),
               lambda m: shapes.base_nodes(m, z=-0.05)),
    "breast": (lambda: shapes.breast(),
               lambda m: shapes.base_nodes(m)),
}

_MESHES: dict = {}


def make_model(resolution: str, E: float, nu: float, density: float = 1000.0, **options) -> Model:
    """A Scheme B model of ``resolution`` ("cube10", "cube20", "breast"),
    its fixed nodes on the base, mass = ``density`` (kg/m^3) x volume."""
    if resolution not in _MESHES:
        mk, fx = RESOLUTIONS[resolution]
        mesh = mk()
        _MESHES[resolution] = (mesh, fx(mesh))
    mesh, fixed = _MESHES[resolution]
    mass = density * abs(mesh.volume)
    return Model(mesh, Material(E, nu, mass), fixed=fixed, **options)


def _perturbation(model: Model, amplitude: float, seed: int) -> np.ndarray:
    rest = model.rest_positions
    size = float(np.ptp(rest, axis=0).max())
    rng = np.random.default_rng(seed)
    d = amplitude * size * rng.standard_normal(rest.shape)
    d[model.fixed_dofs] = 0.0
    return rest + d


def is_stable(model: Model, dt: float, integrator: str = "implicit", steps: int = 200,
              amplitude: float = 1e-3, energy_factor: float = 10.0, seed: int = 0) -> bool:
    """True if ``steps`` steps of size ``dt`` from a perturbed start stay
    finite with the energy bounded by ``energy_factor`` x its start value.
    A RuntimeError of the solver (divergence) counts as unstable."""
    sim = Simulation(model, dt=dt, **INTEGRATORS[integrator])
    sim.positions = _perturbation(model, amplitude, seed)
    e0 = sim.kinetic_energy + sim.elastic_energy
    bound = energy_factor * e0
    try:
        for _ in range(steps):
            sim.step(1)
            e = sim.kinetic_energy + sim.elastic_energy
            if not math.isfinite(e) or e > bound:
                return False
    except RuntimeError:
        return False
    return bool(np.all(np.isfinite(sim.positions)))


def max_stable_dt(model: Model, integrator: str, dt_min: float = 1e-6, dt_max: float = 0.1,
                  rel_tol: float = 0.02, **kw) -> float:
    """Largest stable ``dt`` by bisection on log(dt) in [dt_min, dt_max],
    to a relative precision ``rel_tol``. Returns ``dt_max`` if it is stable
    and 0.0 if even ``dt_min`` is not."""
    if is_stable(model, dt_max, integrator, **kw):
        return dt_max
    if not is_stable(model, dt_min, integrator, **kw):
        return 0.0
    lo, hi = math.log(dt_min), math.log(dt_max)
    while hi - lo > math.log1p(rel_tol):
        mid = 0.5 * (lo + hi)
        if is_stable(model, math.exp(mid), integrator, **kw):
            lo = mid
        else:
            hi = mid
    return math.exp(lo)


def stability_table(E_values: Sequence[float] = (10, 100, 1e3, 1e4, 1e5),
                    nu_values: Sequence[float] = (0.3, 0.45, 0.49),
                    resolutions: Sequence[str] = ("cube10", "cube20", "breast"),
                    integrators: Sequence[str] = ("implicit", "realtime", "symplectic"),
                    full_grid: Optional[Iterable[str]] = None,
                    sweep_nu: float = 0.49, sweep_E: float = 1e5,
                    check_dts: Sequence[float] = (0.01, 0.001),
                    dt_min: float = 1e-6, dt_max: float = 0.1,
                    progress=None, **kw) -> List[dict]:
    """One row per (resolution, E, nu, integrator): the largest stable
    ``dt`` (``max_dt``, s; ``dt_max`` means "at least", 0 means "below
    dt_min"), whether ``dt`` = 0.01 and 0.001 are stable (``stable_0.01``,
    ``stable_0.001``) and the seconds the row took.

    ``full_grid``: the (resolution, integrator) pairs, as "resolution/integrator"
    strings, that get every (E, nu) combination; the others get the
    one-at-a-time sweep (E at ``sweep_nu``, nu at ``sweep_E``), which keeps
    the expensive runs (the exact-Newton implicit step on the 2,400-node
    meshes) to minutes. Default: the full grid everywhere except
    implicit on cube20 and breast.
    """
    if full_grid is None:
        full_grid = {f"{r}/{i}" for r in resolutions for i in integrators
                     if not (i == "implicit" and r != "cube10")}
    full_grid = set(full_grid)
    rows = []
    for res in resolutions:
        for integ in integrators:
            if f"{res}/{integ}" in full_grid:
                combos = [(E, nu) for E in E_values for nu in nu_values]
            else:
                combos = [(E, sweep_nu) for E in E_values]
                combos += [(sweep_E, nu) for nu in nu_values if nu != sweep_nu]
            for E, nu in combos:
                t0 = time.perf_counter()
                model = make_model(res, E, nu)
                dmax = max_stable_dt(model, integ, dt_min=dt_min, dt_max=dt_max, **kw)
                row = dict(resolution=res, nodes=model.n_nodes, E=float(E), nu=float(nu),
                           integrator=integ, max_dt=dmax)
                for dt in check_dts:
                    row[f"stable_{dt:g}"] = is_stable(model, dt, integ, **kw)
                row["seconds"] = time.perf_counter() - t0
                rows.append(row)
                if progress:
                    progress(row)
    return rows


def _fmt_dt(dt: float, dt_min: float, dt_max: float) -> str:
    if dt >= dt_max:
        return f">= {dt_max:g}"
    if dt <= 0.0:
        return f"< {dt_min:g}"
    return f"{dt:.3g}"


def markdown_table(rows: List[dict], dt_min: float = 1e-6, dt_max: float = 0.1) -> str:
    """The rows as a markdown table."""
    checks = [k for k in rows[0] if k.startswith("stable_")] if rows else []
    head = ["mesh", "nodes", "E (Pa)", "nu", "integrator", "max stable dt (s)"]
    head += [f"dt={k[7:]}" for k in checks] + ["time (s)"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["resolution"], str(r["nodes"]), f"{r['E']:g}", f"{r['nu']:g}", r["integrator"],
                 _fmt_dt(r["max_dt"], dt_min, dt_max)]
        cells += ["stable" if r[k] else "**unstable**" for k in checks]
        cells.append(f"{r['seconds']:.1f}")
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m volspring.stability", description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="cube10 only, E in {100, 1e4}, nu in {0.3, 0.49}")
    p.add_argument("--steps", type=int, default=200)
    args = p.parse_args(argv)
    kw = dict(steps=args.steps)
    if args.quick:
        kw.update(E_values=(100, 1e4), nu_values=(0.3, 0.49), resolutions=("cube10",))
    t0 = time.perf_counter()

    def progress(r):
        print(f"  {r['resolution']} E={r['E']:g} nu={r['nu']:g} {r['integrator']}: "
              f"max dt {r['max_dt']:.3g} ({r['seconds']:.1f} s)", file=sys.stderr, flush=True)

    rows = stability_table(progress=progress, **kw)
    print(markdown_table(rows))
    print(f"\n{len(rows)} rows in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
