"""The same body in volspring, MuJoCo and Bullet, for ``volspring bench --peers``.

A :class:`Scene` is a surface, the tetrahedra volspring's solid model fills
it with (surface vertices first) and its fixed nodes; each :class:`Engine`
builds it in one engine, steps dt = 1 ms under gravity and reports the
surface's displacement in the scene's node order. The timing and the table
are :mod:`.peers`.

Damping: volspring's default Rayleigh pair (2 /s on the mass, 0.002 s on
the stiffness); the peers get the same 0.002 s on their elasticity and no
mass-proportional term here, so they ring longer. The spring body has no
elastic constants: its springs get k = E * L (L the mean surface edge, the
axial stiffness of a bar of side L), the same order as a lattice of that
modulus, not a calibrated material.
"""
from __future__ import annotations

import contextlib
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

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
    """The peers' modules, or a RuntimeError naming every one missing and
    the extra to install."""
    found, missing = {}, []
    for name in ("mujoco", "pybullet"):
        try:
            found[name] = __import__(name)
        except ImportError:
            missing.append(name)
    if missing:
        raise RuntimeError(f"--peers needs MuJoCo and PyBullet ({' and '.join(missing)} "
                           f"{'is' if len(missing) == 1 else 'are'} missing): {INSTALL_HINT}")
    return found["mujoco"], found["pybullet"]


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
        # MuJoCo's own warning handler prints and appends to MUJOCO_LOG.TXT in
        # the working folder; the warnings are counted in data.warning (read
        # below) and kept here until close() puts the old handler back.
        self.warnings = []
        self._old_handler = mujoco.get_mju_user_warning()
        mujoco.set_mju_user_warning(self.warnings.append)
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

    def close(self):
        self.mj.set_mju_user_warning(self._old_handler)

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
