"""The cost of a step in volspring against its peers, MuJoCo and Bullet.

``volspring bench --peers`` builds one scene (a cube with its bottom face
fixed, the breast with its chest wall fixed; E = 3 kPa, nu = 0.45, 0.5 kg,
gravity) in each engine and times steps of dt = 1 ms on one thread:

- volspring, ``scheme="solid"`` (the default) and ``scheme="B"``, each with
  the default ``Simulation`` (exact Newton, up to 8 iterations, f64 factor)
  and with the real-time settings ``vs.Realtime`` steps with (frozen matrix,
  one Newton iteration, f32 factor: ``ImplicitSettings::realtime()``);
- MuJoCo: a 3-D ``flexcomp`` of the very tetrahedra the solid model runs on
  (``type="direct"``), its elasticity from the same Young's modulus and
  Poisson's ratio, the fixed nodes pinned;
- Bullet (the deformable world): a Neo-Hookean body on the same tetrahedra
  (a VTK file), and a mass-spring body on the surface (an OBJ file), the
  fixed nodes anchored to the world.

Steps per CPU-second come from ``time.process_time`` (every thread of the
process is counted, so a peer that spread over more threads would not
gain), medians over repeats. It is a cost comparison at equal dt, material
and mesh, not one of equal fidelity: each engine solves a different
discretisation with a different integrator, so each row also reports the
sag of the top under gravity at the same simulated time and whether the
state stayed finite and bounded (a peer that is not stable at this dt is
marked, and its speed means nothing).

The spring body has no elastic constants: its springs get k = E * L (L the
mean surface edge, the axial stiffness of a bar of side L), the same order
as a lattice of that modulus, not a calibrated material.
"""
from __future__ import annotations

import contextlib
import os
import statistics
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional

import numpy as np

INSTALL_HINT = "pip install 'volspring[peers]'"

# One thread everywhere. volspring's engine has no thread pool (faer is built
# without rayon and every factor and solve runs Par::Seq); MuJoCo steps on the
# calling thread unless a thread pool is attached; Bullet's deformable solver
# is serial in the wheels. The variables keep any BLAS or OpenMP runtime that
# a library loads later to one thread too.
THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "RAYON_NUM_THREADS")

MATERIAL = dict(E=3000.0, nu=0.45, mass=0.5)  # Pa, -, kg: the tissue of `volspring bench`
GRAVITY = (0.0, 0.0, -9.81)  # m/s^2
DT = 1e-3  # s
# Stiffness-proportional damping (s) of volspring's default; given to the
# peers' elasticity damping too so no engine is helped by more of it.
DAMPING_STIFFNESS = 0.002


def one_thread() -> None:
    for name in THREAD_VARIABLES:
        os.environ[name] = "1"


def require_peers():
    """The peers' modules, or a RuntimeError naming the extra to install."""
    try:
        import mujoco
        import pybullet
    except ImportError as e:
        raise RuntimeError(f"--peers needs MuJoCo and PyBullet ({e.name or e} is missing): "
                           f"{INSTALL_HINT}") from None
    return mujoco, pybullet


@dataclass
class Scene:
    """One body for every engine: the surface, volspring's tetrahedra of it
    (surface vertices first), and which nodes are fixed."""
    name: str
    vertices: np.ndarray  # (n,3) m, the surface
    faces: np.ndarray  # (m,3)
    points: np.ndarray  # (N,3) m, the surface's vertices first
    tets: np.ndarray  # (T,4), positively oriented
    fixed_points: np.ndarray  # (N,) bool

    @property
    def fixed(self) -> np.ndarray:
        return self.fixed_points[: len(self.vertices)]

    @property
    def top(self) -> np.ndarray:
        """Surface vertices in the highest 5% of the height: where the sag is read."""
        z = self.vertices[:, 2]
        return z > z.max() - 0.05 * np.ptp(z)

    @property
    def size(self) -> float:
        return float(np.ptp(self.vertices, axis=0).max())


def _default_tet_size(vertices: np.ndarray, faces: np.ndarray) -> float:
    # The same rule as vs.Model's default (core.py): the edge of the
    # area-weighted mean triangle, times 1.6.
    t = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
    return 1.6 * float(np.sqrt((area ** 2).sum() / area.sum()))


def make_scene(name: str, n: int = 20) -> Scene:
    """``"cube"`` (side 0.1 m, ``n`` cells a side, the bottom fixed) or
    ``"breast"`` (the chest wall fixed), with the tetrahedra volspring's
    solid model fills it with."""
    from .. import core
    from ..geometry import shapes
    if name == "cube":
        mesh = shapes.cube(n=n)
        z = mesh.vertices[:, 2]
        fixed = z < z.min() + 1e-9
        label = f"cube n={n}"
    elif name == "breast":
        mesh = shapes.breast()
        fixed = shapes.base_nodes(mesh)
        label = "breast"
    else:
        raise ValueError(f"scene {name!r}: use 'cube' or 'breast'")
    v = np.ascontiguousarray(mesh.vertices, float)
    f = np.ascontiguousarray(mesh.faces, np.int64)
    # The solid model's own cache: the same call gives it the same mesh.
    points, tets = core._tetrahedra(v, f, _default_tet_size(v, f))
    fixed_points = np.zeros(len(points), bool)
    # gmsh keeps the surface as it is, so no interior node lies on it:
    # the fixed nodes are the surface's.
    fixed_points[: len(v)] = fixed
    return Scene(label, v, f, np.asarray(points, float), np.asarray(tets, np.int64), fixed_points)


# --------------------------------------------------------------------------
# engines: each steps one dt and reports the surface displacement
# --------------------------------------------------------------------------
class Engine:
    label = ""
    time = 0.0

    def step(self, steps: int) -> None:
        raise NotImplementedError

    def surface_displacement(self) -> np.ndarray:
        """(n,3) m, one row per surface vertex of the scene."""
        raise NotImplementedError


class Volspring(Engine):
    SETTINGS = {"default": {},
                "real-time": dict(newton_iterations=1, matrix="frozen", solver="direct-single")}

    def __init__(self, scene: Scene, scheme: str, setting: str):
        from ..core import Material, Model, Simulation
        self.label = f"volspring {scheme} {setting}"
        self.model = Model((scene.vertices, scene.faces), Material(**MATERIAL), fixed=scene.fixed,
                           gravity=GRAVITY, scheme=scheme)
        if scheme == "solid" and self.model.n_points != len(scene.points):
            raise RuntimeError(f"the solid model has {self.model.n_points} nodes, the peers' mesh "
                               f"{len(scene.points)}: the default tetrahedron size rule has changed; "
                               "update _default_tet_size")
        self.sim = Simulation(self.model, dt=DT, **self.SETTINGS[setting])
        self.nodes = int(self.model.n_points)

    def step(self, steps):
        self.sim.step(steps)
        self.time = self.sim.time

    def surface_displacement(self):
        return np.asarray(self.sim.displacements)


def _flexcomp_xml(scene: Scene, mass: float, integrator: str = "discrete") -> str:
    E, nu = MATERIAL["E"], MATERIAL["nu"]
    pins = " ".join(str(i) for i in np.flatnonzero(scene.fixed_points))
    return f"""<mujoco model="volspring peer">
  <option integrator="{integrator}" timestep="{DT!r}" gravity="{' '.join(map(repr, GRAVITY))}"/>
  <worldbody>
    <flexcomp name="body" type="direct" dim="3" mass="{mass!r}"
              point="{' '.join(repr(float(c)) for c in scene.points.ravel())}"
              element="{' '.join(str(int(i)) for i in scene.tets.ravel())}">
      <contact contype="0" conaffinity="0" selfcollide="none"/>
      <edge equality="false"/>
      <elasticity young="{E!r}" poisson="{nu!r}" damping="{DAMPING_STIFFNESS!r}"/>
      <pin id="{pins}"/>
    </flexcomp>
  </worldbody>
</mujoco>"""


class MujocoFlex(Engine):
    """MuJoCo's 3-D flex on volspring's tetrahedra. flexcomp spreads its
    ``mass`` evenly over the vertex bodies and the pinned vertices carry
    none, so the free vertices get the body's mass between them.

    ``integrator="discrete"`` is the one MuJoCo asks for with flex
    elasticity (it refuses "implicit" and "implicitfast"); "Euler" treats
    the elastic force explicitly and is kept to show it cannot hold 1 ms."""

    def __init__(self, scene: Scene, integrator: str = "discrete"):
        import mujoco
        self.mj = mujoco
        self.label = f"MuJoCo flex {integrator}"
        self.model = mujoco.MjModel.from_xml_string(_flexcomp_xml(scene, MATERIAL["mass"], integrator))
        self.data = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, self.data)
        self.rest = np.array(self.data.flexvert_xpos)
        if self.rest.shape != scene.points.shape or np.abs(self.rest - scene.points).max() > 1e-9:
            raise RuntimeError("MuJoCo reordered or moved the flex vertices; cannot compare displacements")
        self.n_surface = len(scene.vertices)
        self.nodes = int(self.model.nflexvert)
        self.diverged = False
        self._bad = (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
                     mujoco.mjtWarning.mjWARN_BADQACC)

    def step(self, steps):
        for _ in range(steps):
            self.mj.mj_step(self.model, self.data)
        # MuJoCo resets a diverged state to rest (and its clock to 0) and
        # counts the event: the count, not the state, tells divergence.
        self.diverged = any(self.data.warning[int(w)].number > 0 for w in self._bad)
        self.time += steps * DT

    def surface_displacement(self):
        # mj_step leaves the vertex positions of the step's start; forward
        # brings them to the state reached.
        self.mj.mj_forward(self.model, self.data)
        return np.array(self.data.flexvert_xpos[: self.n_surface]) - self.rest[: self.n_surface]


@contextlib.contextmanager
def _quiet_stdout():
    """Bullet prints its loader's counts from C on file descriptor 1, which
    would corrupt ``--json``; they go to /dev/null while it loads."""
    import sys
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def write_vtk_tets(path: Path, points: np.ndarray, tets: np.ndarray) -> None:
    """A legacy-VTK unstructured grid of tetrahedra (cell type 10), Bullet's input."""
    with open(path, "w") as f:
        f.write("# vtk DataFile Version 2.0\nvolspring tetrahedra\nASCII\nDATASET UNSTRUCTURED_GRID\n")
        f.write(f"POINTS {len(points)} double\n")
        np.savetxt(f, points, fmt="%.17g")
        f.write(f"CELLS {len(tets)} {5 * len(tets)}\n")
        np.savetxt(f, np.column_stack([np.full(len(tets), 4), tets]), fmt="%d")
        f.write(f"CELL_TYPES {len(tets)}\n")
        np.savetxt(f, np.full(len(tets), 10), fmt="%d")


def write_obj(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    with open(path, "w") as f:
        np.savetxt(f, vertices, fmt="v %.17g %.17g %.17g")
        np.savetxt(f, faces + 1, fmt="f %d %d %d")


class Bullet(Engine):
    """A Bullet deformable body: Neo-Hookean on the tetrahedra, or springs
    on the surface. Bullet may reorder nodes on load, so they are matched
    to the scene's by position."""

    def __init__(self, scene: Scene, kind: str):
        import pybullet as p
        from scipy.spatial import cKDTree
        self.p = p
        self.client = p.connect(p.DIRECT)
        c = self.client
        p.resetSimulation(p.RESET_USE_DEFORMABLE_WORLD, physicsClientId=c)
        p.setGravity(*GRAVITY, physicsClientId=c)
        p.setPhysicsEngineParameter(fixedTimeStep=DT, physicsClientId=c)
        E, nu, mass = MATERIAL["E"], MATERIAL["nu"], MATERIAL["mass"]
        common = dict(basePosition=[0, 0, 0], scale=1.0, mass=mass, useSelfCollision=0, frictionCoeff=0.0,
                      collisionMargin=0.0, physicsClientId=c)
        with tempfile.TemporaryDirectory() as tmp:
            if kind == "neo-hookean":
                self.label = "Bullet Neo-Hookean (tets)"
                path = Path(tmp) / "body.vtk"
                write_vtk_tets(path, scene.points, scene.tets)
                mu, lam = E / (2 * (1 + nu)), E * nu / ((1 + nu) * (1 - 2 * nu))
                # Bullet's energy is the stable Neo-Hookean of Smith, de Goes and
                # Kim (ACM TOG 2018): its small-strain limit has our E and nu
                # with their reparametrisation mu' = 4/3 mu, lambda' = lambda +
                # 5/6 mu (checked on the first Piola stress in Bullet's source;
                # the plain Lame pair would be 9% off).
                mu, lam = 4.0 / 3.0 * mu, lam + 5.0 / 6.0 * mu
                with _quiet_stdout():
                    self.body = p.loadSoftBody(str(path), useNeoHookean=1, NeoHookeanMu=mu, NeoHookeanLambda=lam,
                                               NeoHookeanDamping=DAMPING_STIFFNESS, **common)
                ref, fixed = scene.points, scene.fixed_points
            elif kind == "springs":
                self.label = "Bullet springs (surface)"
                path = Path(tmp) / "body.obj"
                write_obj(path, scene.vertices, scene.faces)
                e = np.concatenate([scene.faces[:, [0, 1]], scene.faces[:, [1, 2]], scene.faces[:, [2, 0]]])
                edge = float(np.linalg.norm(scene.vertices[e[:, 0]] - scene.vertices[e[:, 1]], axis=1).mean())
                with _quiet_stdout():
                    self.body = p.loadSoftBody(str(path), useMassSpring=1, useBendingSprings=1,
                                               springElasticStiffness=E * edge,
                                               springDampingStiffness=DAMPING_STIFFNESS * E * edge,
                                               springBendingStiffness=E * edge, **common)
                ref, fixed = scene.vertices, scene.fixed
            else:
                raise ValueError(f"kind {kind!r}: use 'neo-hookean' or 'springs'")
        if self.body < 0:
            raise RuntimeError(f"Bullet could not load the {kind} body")
        x = self._positions()
        # Its OBJ reader keeps single precision: a match to 1e-6 of the size.
        dist, self.order = cKDTree(x).query(ref)
        if len(x) != len(ref) or dist.max() > 1e-6 * scene.size or len(set(self.order)) != len(ref):
            raise RuntimeError(f"Bullet's {kind} body has {len(x)} nodes that do not match the scene's {len(ref)}")
        for i in np.flatnonzero(fixed):
            p.createSoftBodyAnchor(self.body, int(self.order[i]), -1, -1, physicsClientId=c)
        self.rest = x[self.order[: len(scene.vertices)]]
        self.n_surface = len(scene.vertices)
        self.nodes = len(x)

    def _positions(self):
        _, x = self.p.getMeshData(self.body, flags=self.p.MESH_DATA_SIMULATION_MESH, physicsClientId=self.client)
        return np.asarray(x, float)

    def step(self, steps):
        for _ in range(steps):
            self.p.stepSimulation(physicsClientId=self.client)
        self.time += steps * DT

    def surface_displacement(self):
        return self._positions()[self.order[: self.n_surface]] - self.rest

    def close(self):
        self.p.disconnect(physicsClientId=self.client)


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
    stable: bool = True
    note: str = ""

    @property
    def steps_per_cpu_s(self) -> float:
        return 1.0 / statistics.median(self.cpu_per_step) if self.cpu_per_step else float("nan")

    @property
    def cpu_over_wall(self) -> float:
        """Above 1 only if the step ran on more than one thread at once."""
        if not self.cpu_per_step:
            return float("nan")
        return statistics.median(self.cpu_per_step) / statistics.median(self.wall_per_step)


def _unstable(engine: Engine, u: np.ndarray, size: float) -> str:
    if getattr(engine, "diverged", False):
        return "not stable at dt = 1 ms: MuJoCo found a bad acceleration and reset the state"
    if not np.isfinite(u).all():
        return "not stable at dt = 1 ms: the state is not finite"
    if np.abs(u).max() > 0.5 * size:
        return f"not stable at dt = 1 ms: a node moved {np.abs(u).max() * 1e3:.0f} mm"
    return ""


def _measure(engine: Engine, scene: Scene, repeats: int, settle_time: float, budget_s: float = 60.0) -> Row:
    """Settles the body under gravity to ``settle_time`` (s) and reads the
    sag of its top, then times steps from there. A step too slow to reach
    ``settle_time`` within ``budget_s`` of CPU is timed from rest, its sag
    not read."""
    row = Row(scene.name, engine.label, int(engine.nodes))
    try:
        t0 = time.process_time()
        engine.step(1)  # volspring's first step factors its matrix
        first = time.process_time() - t0
        settle = int(round(settle_time / DT)) - 1
        if first * settle < budget_s:
            # The bodies still ring at settle_time (lightly damped): the sag
            # is the mean over its last fifth, a period or more of the ringing.
            window, reads = settle // 5, 10
            engine.step(settle - window)
            sags = []
            for k in range(reads):
                engine.step(window * (k + 1) // reads - window * k // reads)
                u = engine.surface_displacement()
                row.note = _unstable(engine, u, scene.size)
                if row.note:
                    break
                sags.append(float(-u[scene.top, 2].mean() * 1e3))
            row.stable = not row.note
            row.at_time_s = float(engine.time)
            if row.stable:
                row.sag_mm = float(np.mean(sags))
        else:
            row.note = f"sag not read: {first:.1f} s for the first step"
        row.cpu_per_step, row.wall_per_step = time_steps(engine.step, repeats=repeats)
        if row.stable:
            row.note = _unstable(engine, engine.surface_displacement(), scene.size) or row.note
            row.stable = not row.note.startswith("not stable")
    except RuntimeError as e:  # volspring refuses an exploded state with a RuntimeError
        row.stable, row.note = False, f"failed: {e}"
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
    """The sag of the top at static equilibrium under gravity, volspring's
    solid (within 0.3% of the FEM's self-weight sag, docs/validation/fidelity.md):
    what the dynamic sags of the rows settle towards if their models agree."""
    e = Volspring(scene, "solid", "real-time")
    u = e.model.solve_static(np.zeros((e.model.n_nodes, 3)))  # gravity is the model's
    return float(-u[scene.top, 2].mean() * 1e3)


def run(cases=(("cube", 10), ("cube", 20), ("breast", None)), repeats: int = 5, settle_time: float = 0.5,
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
            # volspring's exact Newton factors at every iteration: seconds per
            # step on the solid, so fewer repeats there.
            slow = isinstance(engine, Volspring) and "default" in engine.label and "solid" in engine.label
            rows.append(_measure(engine, scene, 3 if slow else repeats, settle_time))
            if isinstance(engine, Bullet):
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
            "sag_mm": r.sag_mm, "at_time_s": r.at_time_s, "stable": r.stable, "note": r.note}


CAVEAT = ("A cost comparison at equal dt (1 ms), material (E = 3 kPa, nu = 0.45, 0.5 kg) and mesh, on one "
          "thread, in CPU time; not one of equal fidelity: the engines solve different models with different "
          "integrators (the sag column, the top's mean sag under gravity over the same window of simulated time, shows how "
          "differently they deflect), and a row marked not stable has no meaningful speed. Ratios: this row's "
          "steps per CPU-second over volspring's real-time step (solid, Scheme B) of the same case.")


def format_table(result: Dict) -> str:
    lines = [f"{'case':>10} {'engine':>28} {'nodes':>6} {'steps/CPU-s':>12} {'ms/step':>9} "
             f"{'/ solid rt':>10} {'/ B rt':>8} {'sag mm':>7} {'to s':>5}  note"]
    for r in result["rows"]:
        lines.append(f"{r['case']:>10} {r['engine']:>28} {r['nodes']:6d} {r['steps_per_cpu_s']:12.1f} "
                     f"{r['median_ms']:9.2f} {r['vs_solid_realtime']:10.3g} {r['vs_B_realtime']:8.3g} "
                     f"{r['sag_mm']:7.2f} {r['at_time_s']:5.2f}  {r['note']}")
    lines.append("static sag of the top under gravity (volspring solid, FEM-checked): " +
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
