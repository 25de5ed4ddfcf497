"""`volspring bench --peers`: the missing extra's message, and that each
peer's scene is the same body and sags under gravity the way gravity pulls
(physics, not timing; speed is in docs/performance.md)."""
import builtins

import numpy as np
import pytest

from volspring.apps import cli
from volspring.validation import peer_engines as engines
from volspring.validation import peers


def _without(monkeypatch, *names):
    real = builtins.__import__

    def fake(name, *args, **kwargs):
        if name.split(".")[0] in names:
            raise ImportError(f"No module named {name!r}", name=name)
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", fake)


@pytest.mark.parametrize("missing", ["mujoco", "pybullet"])
def test_missing_extra_is_one_line_naming_the_install(monkeypatch, capsys, missing):
    _without(monkeypatch, missing)
    code = cli.main(["bench", "--peers", "--quick"])
    out, err = capsys.readouterr()
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and "pip install 'volspring[peers]'" in err and missing in err


@pytest.fixture(scope="module")
def scene():
    return engines.make_scene("cube", 4)  # 98 surface nodes: quick to build in every engine


def _peer_factories(scene):
    pytest.importorskip("mujoco")
    pytest.importorskip("pybullet")
    return {"mujoco": lambda: engines.MujocoFlex(scene, "discrete"),
            "bullet-neo-hookean": lambda: engines.Bullet(scene, "neo-hookean"),
            "bullet-springs": lambda: engines.Bullet(scene, "springs")}


@pytest.mark.parametrize("which", ["mujoco", "bullet-neo-hookean", "bullet-springs"])
def test_peer_sags_under_gravity_and_stays_bounded(scene, which):
    engine = _peer_factories(scene)[which]()
    assert engine.surface_displacement().shape == scene.vertices.shape
    assert np.abs(engine.surface_displacement()).max() < 1e-6 * scene.size  # at rest before a step
    engine.step(200)  # 0.2 s at dt = 1 ms
    u = engine.surface_displacement()
    assert np.isfinite(u).all() and not getattr(engine, "diverged", False)
    # The fixed bottom stays put; the top moves down, the way gravity pulls.
    assert np.abs(u[scene.fixed]).max() < 1e-6 * scene.size
    top = u[scene.top].mean(axis=0)
    assert top[2] < 0
    # The cube and its load are symmetric about the vertical axis, so the
    # continuum's top moves straight down; a coarse tetrahedral mesh is not
    # symmetric, but the top must still move along the pull (within 27 deg).
    assert np.hypot(top[0], top[1]) < 0.5 * -top[2]
    # A stable body under its own weight deflects a fraction of its size.
    assert np.abs(u).max() < 0.5 * scene.size
    if hasattr(engine, "close"):
        engine.close()


def test_peers_run_on_volspring_solid_mesh(scene):
    # The solid model's own tetrahedra: same node count, surface first.
    e = engines.Volspring(scene, "solid", "real-time")
    assert e.model.n_points == len(scene.points)
    assert np.array_equal(scene.points[: len(scene.vertices)], scene.vertices)


class _Fixed(engines.Engine):
    """An engine whose every node sits at ``u`` (m) after any step."""
    label, nodes = "fixed", 1

    def __init__(self, n, u):
        self.u = np.full((n, 3), u)

    def step(self, steps):
        self.time += steps * engines.DT

    def surface_displacement(self):
        return self.u


def test_a_state_that_is_not_finite_is_marked_not_stable(scene):
    row = peers._measure(_Fixed(len(scene.vertices), np.nan), scene, repeats=1, settle_time=0.05)
    assert not row.stable and row.failure == "diverged" and "not stable" in row.note and np.isnan(row.sag_mm)


def test_a_bounded_body_that_falls_through_itself_is_marked_collapsed_not_diverged(scene):
    row = peers._measure(_Fixed(len(scene.vertices), -0.6 * scene.size), scene, repeats=1, settle_time=0.05)
    assert row.stable and row.failure == "collapsed" and "does not hold its shape" in row.note
    assert row.sag_mm == pytest.approx(0.6 * scene.size * 1e3)
