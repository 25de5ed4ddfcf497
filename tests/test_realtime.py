"""The 1 kHz loop from Python: a press on the breast stays physical."""
import time

import numpy as np
import pytest

import volspring as vs


@pytest.fixture(scope="module")
def breast_model():
    # The paper's surface model, which holds 1 kHz on the breast: these
    # tests pin the loop's mechanics and the patch probe's regressions.
    mesh = vs.shapes.breast()
    return vs.Model(mesh, vs.Material(E=3000.0, nu=0.45, mass=0.5), scheme="B",
                    fixed=vs.shapes.base_nodes(mesh), gravity=(0, 0, -9.81))


@pytest.fixture(scope="module")
def solid_block():
    """The default solid on a small block with its bottom fixed."""
    mesh = vs.shapes.box(8, 8, 4, size=(0.08, 0.08, 0.04))
    return vs.Model(mesh, vs.Material(E=3000.0, nu=0.45, mass=0.1),
                    fixed=mesh.vertices[:, 2] < -0.02 + 1e-9)


def held_press(model, depth, tip_radius=0.008, E=None, seconds=1.5):
    """The default sphere tool pressed `depth` m into the top centre over
    0.5 s, then held; returns the last frame's force and the stats."""
    top = model.rest_positions[np.argmax(model.rest_positions[:, 2] - 1e-3 * np.abs(model.rest_positions[:, :2]).sum(1))]
    with vs.Realtime(model, tip_radius=tip_radius) as rt:
        for k in range(51):
            rt.set_device(tuple(top + np.array([0.0, 0.0, tip_radius - depth * k / 50])))
            time.sleep(0.01)
        time.sleep(seconds)
        frame, stats = rt.frame(), rt.stats()
    return np.array(frame["feedback_force"]), frame, stats


def test_the_sphere_tool_feels_the_static_press(solid_block):
    # Held still, the loop's force settles to the static press of the same
    # sphere at the same depth (docs/model.md §14) on the same mesh.
    depth = 0.003
    force, frame, stats = held_press(solid_block, depth)
    assert frame["error"] is None and frame["contact"] is not None
    static = solid_block.press(depth=depth, tip_radius=0.008)
    assert static["force_N"] > 0
    assert force[2] > 0, "the device is pushed back up"
    assert abs(force[2] - static["force_N"]) < 0.05 * static["force_N"], (force, static["force_N"])


def test_ten_times_E_feels_ten_times_the_force(solid_block):
    # A linear body in a contact solved with its own matrix: the felt force
    # follows E exactly, no coupling spring in series (the old probe gave
    # 4.5x for 30x).
    stiff = solid_block.with_material(vs.Material(E=30000.0, nu=0.45, mass=0.1))
    f1, _, _ = held_press(solid_block, 0.003)
    f10, _, _ = held_press(stiff, 0.003)
    assert 9.0 < f10[2] / f1[2] < 11.0, (f1, f10)


def press(model, weights, depth=0.016, steps=40):
    """Press the probe `depth` m along -z near the lower pole, then hold."""
    rest = model.rest_positions
    p0 = np.array([0.01, -0.036, 0.0503])
    with vs.Realtime(model, weights=weights, tool="patch", tip_radius=0.006) as rt:
        time.sleep(0.2)
        for k in range(steps + 1):
            rt.set_device(tuple(p0 - np.array([0.0, 0.0, depth * k / steps])))
            time.sleep(0.01)
        time.sleep(0.3)
        frame = rt.frame()
        stats = rt.stats()
        rt.release()
    disp = np.linalg.norm(frame["positions"] - rest, axis=1)
    return disp, np.array(frame["feedback_force"]), frame, stats


@pytest.mark.parametrize("weights", ["uniform", "runtime"])
def test_a_press_moves_the_patch_and_no_node_runs_away(breast_model, weights):
    # Regression: with an evenly split coupling force one patch node ran
    # 3-7 cm away, and runtime weights measured from the pushed-in contact
    # point threw ring nodes out by several centimetres.
    disp, force, frame, stats = press(breast_model, weights)
    assert frame["error"] is None
    assert stats["steps"] > 100
    assert frame["contact"] is not None
    # The tissue is pressed about as far as the tool went (plus gravity sag,
    # about 8 mm), not further.
    assert 0.005 < disp.max() < 0.03, disp.max()
    # The device is pushed back out (up) with a finite, sensible force.
    assert force[2] > 0.05 and np.linalg.norm(force) < 5.0, force


def test_stop_returns_the_state_and_the_loop_can_restart(breast_model):
    rt = vs.Realtime(breast_model)
    time.sleep(0.1)
    assert rt.running
    x, v = rt.stop()
    assert not rt.running
    assert x.shape == (breast_model.n_nodes, 3) and np.isfinite(x).all() and np.isfinite(v).all()
    with pytest.raises(RuntimeError, match="stopped"):
        rt.positions()
    with vs.Realtime(breast_model) as rt2:
        time.sleep(0.05)
        assert rt2.stats()["steps"] > 0


def test_bad_inputs_are_clear_errors(breast_model):
    with pytest.raises(ValueError, match="rate_hz"):
        vs.Realtime(breast_model, rate_hz=-5)
    with pytest.raises(ValueError, match="weights"):
        vs.Realtime(breast_model, weights="bogus")
    with vs.Realtime(breast_model) as rt:
        with pytest.raises(ValueError, match="finite"):
            rt.set_device((float("nan"), 0.0, 0.0))
        with pytest.raises(ValueError, match="radius"):
            rt.set_radius(-1.0)
