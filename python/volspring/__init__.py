"""volspring: real-time soft-tissue simulation.

A surface mass-spring system given a volume by volume springs whose
stiffness comes from real material parameters. See docs/model.md.

    import volspring as vs
    mesh = vs.shapes.cube(n=20, size=0.1)
    model = vs.Model(mesh, vs.Material(E=100.0, nu=0.3, mass=0.1),
                     fixed=mesh.vertices[:, 2] < -0.0499)
    u = model.solve_static(forces)

The library is this package's top level (``core``, ``realtime``) and
:mod:`volspring.geometry`; :mod:`volspring.validation` holds the research
code and :mod:`volspring.apps` the command line and the browser demo.
"""
from . import geometry  # noqa: F401
from .geometry import shapes  # noqa: F401
from .geometry.mesh import Mesh, MeshError, load, save, repair, check  # noqa: F401
from .core import Material, Model, Simulation, VolumeMassSpring  # noqa: F401
from .tissue import Inclusion, Skin  # noqa: F401

try:  # the real-time loop is optional in builds without threads
    from .realtime import Realtime  # noqa: F401
except ImportError:  # pragma: no cover
    pass
from . import haptics  # noqa: F401  (devices over UDP; the bridge is apps/haptics.py)

__version__ = "0.1.0"
__all__ = ["shapes", "Mesh", "MeshError", "load", "save", "repair", "check",
           "Material", "Inclusion", "Skin", "Model", "Simulation", "VolumeMassSpring", "Realtime", "haptics"]
