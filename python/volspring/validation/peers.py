"""The cost of a step in volspring against its peers, MuJoCo and Bullet.

``volspring bench --peers`` builds one scene (a cube with its bottom face
fixed, the breast with its chest wall fixed; E = 3 kPa, nu = 0.45, 0.5 kg,
gravity) in each engine and times steps of dt = 1 ms on one thread:

- volspring, ``scheme="solid"`` (the default) and ``scheme="B"``, each with
  the default ``Simulation`` (exact Newton, up to 8 iterations, an f64
  factor; a linear model's matrix stays frozen) and with the settings
  ``vs.Realtime`` steps with (``ImplicitSettings::realtime()``: the matrix
  frozen at rest, one Newton iteration, an f32 factor);
- MuJoCo: a 3-D ``flexcomp`` of the very tetrahedra the solid model runs on
  (``type="direct"``), its elasticity from the same Young's modulus and
  Poisson's ratio, the fixed nodes pinned; integrator "discrete" (the one
  MuJoCo asks for with flex elasticity), and "Euler" to show that the
  explicit elastic force does not hold 1 ms;
- Bullet (the deformable world): a Neo-Hookean body on the same tetrahedra
  (a VTK file), and a mass-spring body on the surface (an OBJ file), the
  fixed nodes anchored to the world.

Steps per CPU-second come from ``time.process_time`` (every thread of the
process is counted, so a peer that spread over more threads would not
gain; the CPU over wall time of each row, above 1 only for a step on
several threads at once, is in the JSON), medians over repeats. It is a
cost comparison at equal dt, material and mesh, not one of equal fidelity:
each engine solves a different discretisation with a different integrator,
so each row also reports the mean sag of the top under gravity over the
same window of simulated time, beside volspring's static sag, and whether
the state stayed finite and bounded (a peer that is not stable at this dt
is marked, and its speed means nothing).
"""
from __future__ import annotations

import statistics
import time
from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional

import numpy as np

from .peer_engines import (DT, GRAVITY, MATERIAL, Bullet, Engine, MujocoFlex, Scene, Volspring, make_scene,
                           one_thread, require_peers)


# --------------------------------------------------------------------------
# timing
# --------------------------------------------------------------------------
def time_steps(step: Callable[[int], None], repeats: int = 5, min_cpu: float = 0.3,
               max_steps: int = 2000):
    """CPU and wall seconds per step of ``repeats`` batches, each long
    enough (about ``min_cpu`` s of CPU) for process_time's resolution."""
    t0 = time.process_time()
    step(1)
    one = max(time.process_time() - t0, 1e-6)
    batch = int(min(max_steps, max(1, round(min_cpu / one))))
    cpu, wall = [], []
    for _ in range(repeats):
        t0, w0 = time.process_time(), time.perf_counter()
        step(batch)
        cpu.append((time.process_time() - t0) / batch)
        wall.append((time.perf_counter() - w0) / batch)
    return cpu, wall


@dataclass
class Row:
    case: str
    engine: str
    nodes: int
    cpu_per_step: List[float] = field(default_factory=list)  # s
    wall_per_step: List[float] = field(default_factory=list)  # s
    sag_mm: float = float("nan")
    at_time_s: float = 0.0
    failure: str = ""  # "diverged" or "collapsed" (see _failure)
    note: str = ""

    @property
    def stable(self) -> bool:
        return self.failure != "diverged"

    @property
    def steps_per_cpu_s(self) -> float:
        return 1.0 / statistics.median(self.cpu_per_step) if self.cpu_per_step else float("nan")

    @property
    def cpu_over_wall(self) -> float:
        """Above 1 only if the step ran on more than one thread at once."""
        if not self.cpu_per_step:
            return float("nan")
        return statistics.median(self.cpu_per_step) / statistics.median(self.wall_per_step)


def _failure(engine: Engine, u: np.ndarray, size: float):
    """("diverged" | "collapsed" | "", why). A state that is not finite, or
    that MuJoCo reset, diverged; so did one in which a node moved farther
    than free fall from rest, g t^2 / 2, plus the body's size (the elastic
    energy a body of that size can release). One within that bound but with
    a node moved more than half the body's size has collapsed (Bullet's
    spring surfaces fall through their fixed base and hang there)."""
    if getattr(engine, "diverged", False):
        return "diverged", "not stable at dt = 1 ms: MuJoCo found a bad acceleration and reset the state"
    if not np.isfinite(u).all():
        return "diverged", "not stable at dt = 1 ms: the state is not finite"
    moved = float(np.abs(u).max())
    if moved > 0.5 * abs(GRAVITY[2]) * engine.time ** 2 + size:
        return "diverged", f"not stable at dt = 1 ms: a node moved {moved * 1e3:.0f} mm, beyond free fall"
    if moved > 0.5 * size:
        return "collapsed", (f"does not hold its shape: a node moved {moved * 1e3:.0f} mm, more than half the "
                             "body's size, less than free fall")
    return "", ""


def _measure(engine: Engine, scene: Scene, repeats: int, settle_time: float, budget_s: float = 120.0) -> Row:
    """Settles the body under gravity to ``settle_time`` (s) and reads the
    sag of its top, then times steps from there. A step too slow to reach
    ``settle_time`` within ``budget_s`` of CPU is timed from rest, its sag
    not read."""
    row = Row(scene.name, engine.label, int(engine.nodes))
    try:
        engine.step(1)  # volspring's first step factors its matrix, Bullet's sets up
        t0 = time.process_time()
        engine.step(1)
        per_step = time.process_time() - t0
        settle = int(round(settle_time / DT)) - 2
        if per_step * settle < budget_s:
            # The bodies still ring at settle_time (lightly damped, a period
            # of about 0.15 s on the cube): the sag is the mean over the last
            # half, two periods, read every 10 ms.
            window = settle // 2
            reads = max(1, window // 10)
            engine.step(settle - window)
            sags = []
            for k in range(reads):
                engine.step(window * (k + 1) // reads - window * k // reads)
                u = engine.surface_displacement()
                row.failure, row.note = _failure(engine, u, scene.size)
                if row.failure == "diverged":
                    break
                sags.append(float(-u[scene.top, 2].mean() * 1e3))
            row.at_time_s = float(engine.time)
            if row.failure != "diverged":
                row.sag_mm = float(np.mean(sags))
        else:
            row.note = f"sag not read: {per_step:.1f} s a step"
        if per_step > 1.0:
            repeats = min(repeats, 3)  # seconds a step: three batches of one
        row.cpu_per_step, row.wall_per_step = time_steps(engine.step, repeats=repeats)
        if not row.failure:
            failure, note = _failure(engine, engine.surface_displacement(), scene.size)
            if failure:
                row.failure, row.note = failure, note
    except RuntimeError as e:  # volspring refuses an exploded state with a RuntimeError
        row.failure, row.note = "diverged", f"failed: {e}"
    return row


def engines_for(scene: Scene, include_default: bool = True):
    """Factories of every engine of the comparison for ``scene``."""
    out = []
    for scheme in ("solid", "B"):
        for setting in (("default", "real-time") if include_default else ("real-time",)):
            out.append(lambda s=scheme, k=setting: Volspring(scene, s, k))
    out.append(lambda: MujocoFlex(scene, "discrete"))
    out.append(lambda: MujocoFlex(scene, "Euler"))
    out.append(lambda: Bullet(scene, "neo-hookean"))
    out.append(lambda: Bullet(scene, "springs"))
    return out


def static_sag_mm(scene: Scene) -> float:
    """The sag of the top at static equilibrium under gravity (mm),
    volspring's solid (the model docs/validation/fidelity.md checks against
    a P2 FEM): what the rows' sags settle towards if their models agree."""
    e = Volspring(scene, "solid", "real-time")
    u = e.model.solve_static(np.zeros((e.model.n_nodes, 3)))  # gravity is the model's
    return float(-u[scene.top, 2].mean() * 1e3)


def run(cases=(("cube", 10), ("cube", 20), ("breast", None)), repeats: int = 5, settle_time: float = 0.6,
        progress: Optional[Callable[[str], None]] = None) -> Dict:
    """Times every engine on every case; returns rows, the static sag of
    each case and the versions."""
    one_thread()
    require_peers()
    rows, static = [], {}
    for name, n in cases:
        scene = make_scene(name, n) if n else make_scene(name)
        static[scene.name] = static_sag_mm(scene)
        for make in engines_for(scene):
            engine = make()
            if progress:
                progress(f"{scene.name}: {engine.label}")
            rows.append(_measure(engine, scene, repeats, settle_time))
            if isinstance(engine, (Bullet, MujocoFlex)):
                engine.close()
    return {"dt_s": DT, "material": dict(MATERIAL), "gravity": list(GRAVITY), "settle_time_s": settle_time,
            "static_sag_mm": static, "versions": versions(), "caveat": CAVEAT,
            "rows": [_row_dict(r, rows) for r in rows]}


def versions() -> Dict[str, str]:
    import platform
    from importlib import metadata
    out = {"python": platform.python_version()}
    for dist in ("volspring", "mujoco", "pybullet", "numpy"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def _baseline(rows: List[Row], case: str, engine: str) -> float:
    for r in rows:
        if r.case == case and r.engine == engine and r.stable:
            return r.steps_per_cpu_s
    return float("nan")


def _row_dict(r: Row, rows: List[Row]) -> Dict:
    s = r.steps_per_cpu_s
    return {"case": r.case, "engine": r.engine, "nodes": r.nodes, "steps_per_cpu_s": s,
            "cpu_over_wall": r.cpu_over_wall,
            "median_ms": 1e3 / s if s == s else float("nan"),
            "vs_solid_realtime": s / _baseline(rows, r.case, "volspring solid real-time"),
            "vs_B_realtime": s / _baseline(rows, r.case, "volspring B real-time"),
            "sag_mm": r.sag_mm, "at_time_s": r.at_time_s, "stable": r.stable, "failure": r.failure or None,
            "note": r.note}


CAVEAT = ("A cost comparison at equal dt (1 ms), material (E = 3 kPa, nu = 0.45, 0.5 kg) and mesh, on one "
          "thread, in CPU time; not one of equal fidelity: the engines solve different models with different "
          "integrators (the sag column, the top's mean sag under gravity over the same window of simulated time, shows how "
          "differently they deflect), a row marked not stable has no meaningful speed, and one that does not hold its shape is timed on a "
          "collapsed body. Ratios: this row's "
          "steps per CPU-second over volspring's real-time step (solid, Scheme B) of the same case.")


def format_table(result: Dict) -> str:
    lines = [f"{'case':>10} {'engine':>28} {'nodes':>6} {'steps/CPU-s':>12} {'ms/step':>9} "
             f"{'/ solid rt':>10} {'/ B rt':>8} {'sag mm':>7} {'to s':>5}  note"]
    for r in result["rows"]:
        lines.append(f"{r['case']:>10} {r['engine']:>28} {r['nodes']:6d} {r['steps_per_cpu_s']:12.1f} "
                     f"{r['median_ms']:9.2f} {r['vs_solid_realtime']:10.3g} {r['vs_B_realtime']:8.3g} "
                     f"{r['sag_mm']:7.2f} {r['at_time_s']:5.2f}  {r['note']}")
    t = result["settle_time_s"]
    lines.append(f"sag mm: the top's mean sag over t = {t / 2:g}-{t:g} s under gravity (rows ringing about it); "
                 "static sag (volspring solid, FEM-checked): " +
                 ", ".join(f"{k} {v:.2f} mm" for k, v in result["static_sag_mm"].items()))
    v = result["versions"]
    lines.append("versions: " + ", ".join(f"{k} {val}" for k, val in v.items()))
    lines.append(CAVEAT)
    return "\n".join(lines)


def bench(quick: bool = False, as_json: bool = False) -> int:
    """``volspring bench --peers``: prints the table (or JSON)."""
    import json
    import sys
    require_peers()  # before any work: a missing extra is a one-line error
    cases = (("cube", 10),) if quick else (("cube", 10), ("cube", 20), ("breast", None))
    result = run(cases, progress=None if as_json else (lambda m: print(m, file=sys.stderr, flush=True)))
    print(json.dumps(_no_nan(result), allow_nan=False) if as_json else format_table(result))
    return 0


def _no_nan(x):
    """NaN (a figure not measured) as JSON null: NaN is not JSON."""
    if isinstance(x, float) and x != x:
        return None
    if isinstance(x, dict):
        return {k: _no_nan(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_no_nan(v) for v in x]
    return x
