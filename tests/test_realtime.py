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


# --------------------------------------------------------------------------- hardening (issue 9)

def _soft_breast(E):
    """The breast without gravity: at rest it stays at rest, so a state that
    moves after a reset was moved by the loop, not by its own sag."""
    mesh = vs.shapes.breast()
    return vs.Model(mesh, vs.Material(E=E, nu=0.45, mass=0.5), fixed=vs.shapes.base_nodes(mesh), scheme="B")


def _wait_for(pred, timeout=10.0):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(0.01)
    return False


ABOVE = (0.01, -0.036, 0.09)  # above the lower pole, touching nothing


@pytest.mark.parametrize("setter", [
    lambda rt, k: rt.set_device(ABOVE),
    lambda rt, k: rt.release(),
    lambda rt, k: rt.set_radius(0.02 + 0.001 * (k % 3)),
    lambda rt, k: rt.set_weights_mode("uniform" if k % 2 else "runtime"),
    lambda rt, k: rt.set_locality(0.5 + 0.1 * (k % 3)),
], ids=["set_device", "release", "set_radius", "set_weights_mode", "set_locality"])
def test_setters_after_one_reset_do_not_reset_again(breast_model, setter):
    # Regression: each setter copied a stale input slot that still held the
    # reset, so after one reset() every later setter reset the simulation.
    with vs.Realtime(breast_model) as rt:
        assert _wait_for(lambda: rt.frame()["step"] > 20)
        rt.reset()
        time.sleep(0.05)
        f0 = rt.frame()
        for k in range(20):
            setter(rt, k)
            time.sleep(0.005)
        f1 = rt.frame()
        stats = rt.stats()
        dt = 1.0 / rt.rate_hz  # the rate held (§10), 1 kHz or less
    # Simulated time runs on with the steps: no reset in between.
    assert f1["step"] > f0["step"]
    assert f1["time"] - f0["time"] == pytest.approx((f1["step"] - f0["step"]) * dt, abs=1e-9)
    assert stats["resets"] == 1


def test_an_exploded_state_is_a_fault_with_zero_force_and_reset_recovers():
    # Regression: E = 1 Pa under the probe moved nodes metres and read a
    # volume of -199.8% with error=None; a failed step halted the loop for
    # good with reset() doing nothing and a 1,790 N force.
    model = _soft_breast(E=1.0)
    rest = model.rest_positions
    with vs.Realtime(model, coupling_stiffness=1e9, tool="patch") as rt:
        rt.set_device((0.01, -0.036, 0.0503 - 0.03))
        assert _wait_for(lambda: rt.stats()["status"] == "fault"), rt.stats()
        st = rt.stats()
        assert "exploded" in st["error"]
        assert st["faults"] == 1 and not rt.running
        assert rt.feedback_force() == (0.0, 0.0, 0.0)
        # Halted at rest: the device is ignored until reset().
        rt.set_device((0.01, -0.036, 0.0503 - 0.03))
        time.sleep(0.05)
        assert rt.feedback_force() == (0.0, 0.0, 0.0)
        assert np.abs(rt.positions() - rest).max() < 1e-6
        rt.reset()
        assert _wait_for(lambda: rt.stats()["status"] == "running")
        s0 = rt.stats()
        assert _wait_for(lambda: rt.stats()["steps"] > s0["steps"] + 20)
        st = rt.stats()
        assert st["error"] is None and rt.running and st["time"] > 0.0
        # No force left on the tissue: a body with no load stays at rest.
        assert np.abs(rt.positions() - rest).max() < 1e-6


def _sample_forces(rt, count, pause):
    """(read time s, feedback force N) pairs, `pause` s apart."""
    out = []
    for _ in range(count):
        f = rt.feedback_force()
        out.append((time.perf_counter(), np.array(f)))
        time.sleep(pause)
    return np.array([t for t, _ in out]), np.array([f for _, f in out])


def _assert_rate_limited(times, forces, rate_limit, haptic_rate_hz=4000.0):
    """The rate limit is in N/s (docs/model.md §10.1): between two reads the
    force moves at most that times the time between them, plus the two
    haptic ticks (§16) a read can fall on either side of."""
    jumps = np.linalg.norm(np.diff(forces, axis=0), axis=1)
    allowed = rate_limit * (np.diff(times) + 2.0 / haptic_rate_hz)
    assert (jumps <= allowed + 1e-9).all(), (jumps / allowed).max()


@pytest.mark.parametrize("depth", [0.2, 9.0])
def test_the_device_force_stays_within_the_force_and_rate_limits(breast_model, depth):
    # Regression: a 20 cm teleport gave 10-30 N, 9 m inside 490-1,790 N.
    p0 = np.array([0.01, -0.036, 0.0503])
    with vs.Realtime(breast_model, tool="patch") as rt:
        assert rt.force_limit == 8.0 and rt.force_rate_limit == 1000.0
        rt.set_device(tuple(p0 - [0.0, 0.0, 0.001]))
        assert _wait_for(lambda: rt.frame()["contact"] is not None)
        rt.set_device(tuple(p0 - [0.0, 0.0, depth]))
        times, forces = _sample_forces(rt, 200, 0.002)
        st = rt.stats()
    assert np.isfinite(forces).all()
    mags = np.linalg.norm(forces, axis=1)
    assert mags.max() <= 8.0, mags.max()
    # The limit is reached (the press is far past it) but not at once.
    assert mags.max() > 7.9, st
    _assert_rate_limited(times, forces, 1000.0)
    assert st["force_limited"] > 0 and st["status"] == "running"


def test_force_limits_are_configurable_and_checked(breast_model):
    p0 = np.array([0.01, -0.036, 0.0503])
    with vs.Realtime(breast_model, force_limit=2.0, force_rate_limit=100.0, tool="patch") as rt:
        rt.set_device(tuple(p0 - [0.0, 0.0, 0.2]))
        times, forces = _sample_forces(rt, 100, 0.003)
    assert np.linalg.norm(forces, axis=1).max() <= 2.0
    _assert_rate_limited(times, forces, 100.0)
    for bad in [dict(force_limit=0.0), dict(force_limit=float("nan")), dict(force_rate_limit=-1.0),
                dict(force_rate_limit=float("inf"))]:
        with pytest.raises(ValueError, match="force"):
            vs.Realtime(breast_model, **bad)


def test_stop_does_not_wait_for_the_period(breast_model):
    # Regression: stop() slept out the period (19.5 s at 0.05 Hz). At the
    # slowest rate accepted, 1 Hz, stop() 0.2 s after start came back only
    # after the rest of the period, 0.8 s; it now wakes the loop. (This is a
    # behaviour, not a speed: the bound is half the period.)
    rt = vs.Realtime(breast_model, rate_hz=1.0)
    time.sleep(0.2)
    t0 = time.monotonic()
    x, v = rt.stop()
    assert time.monotonic() - t0 < 0.5
    assert np.isfinite(x).all() and not rt.running


@pytest.mark.parametrize("rate", [0.05, 0.0, -5.0, 1e5, float("nan"), float("inf")])
def test_rates_outside_1_hz_to_20_khz_are_refused(breast_model, rate):
    with pytest.raises(ValueError, match=r"rate_hz .* must lie in \[1, 20000\]"):
        vs.Realtime(breast_model, rate_hz=rate)


def test_every_setter_refuses_bad_values_with_value_error(breast_model):
    with vs.Realtime(breast_model) as rt:
        for call in [lambda: rt.set_device((float("nan"), 0.0, 0.0)), lambda: rt.set_device((0.0, float("inf"), 0.0)),
                     lambda: rt.set_radius(0.0), lambda: rt.set_radius(float("nan")),
                     lambda: rt.set_locality(5.0), lambda: rt.set_locality(float("nan")),
                     lambda: rt.set_weights_mode("bogus")]:
            with pytest.raises(ValueError):
                call()
        assert rt.stats()["resets"] == 0 and rt.stats()["status"] == "running"


def test_runtime_weights_refuse_nan_and_out_of_range_inputs(breast_model):
    p, f = (0.01, -0.036, 0.0503), (0.0, 0.0, -1.0)
    for args, match in [((p, (float("nan"), 0.0, -1.0), 0.02, 1.0), "force"),
                        (((float("nan"), 0.0, 0.0), f, 0.02, 1.0), "point"),
                        ((p, f, 0.02, 5.0), "locality"), ((p, f, 0.02, -0.1), "locality"),
                        ((p, f, 0.02, float("nan")), "locality"), ((p, f, 0.0, 1.0), "radius")]:
        with pytest.raises(ValueError, match=match):
            breast_model.runtime_weights(*args)
    for scale in [1e-300, 1.0, 1e300]:
        w = breast_model.runtime_weights(p, (0.0, 0.0, -scale), 0.02, 1.0)
        assert np.isfinite(w).all() and (w >= 0).all()
        assert w.sum() == pytest.approx(breast_model.n_nodes, rel=1e-9)
        assert w.max() > 1.0


@pytest.mark.parametrize("scheme", ["B", "solid"])
def test_simulation_and_solve_static_say_when_the_state_explodes(scheme):
    # Regression: 100 N on one node of a 10 cm sphere moved it 1.7 m
    # without a word; E = 1 Pa dynamics left the body exploded silently.
    mesh = vs.shapes.icosphere(3, 0.05)
    x = mesh.vertices
    model = vs.Model(mesh, vs.Material(E=3000.0, nu=0.45, mass=0.5), fixed=x[:, 2] < -0.04, scheme=scheme)
    f = np.zeros((model.n_nodes, 3))
    f[np.argmax(x[:, 2]), 2] = -1.0
    u = model.solve_static(f)  # 1 N: 1.6 cm (B), 5.3 cm (solid), no alarm
    assert 0.005 < np.abs(u).max() < 0.1
    f *= 100.0
    with pytest.raises(RuntimeError, match="exploded"):
        model.solve_static(f)
    soft = vs.Model(mesh, vs.Material(E=1.0, nu=0.45, mass=0.5), fixed=x[:, 2] < -0.04, scheme=scheme)
    sim = vs.Simulation(soft, dt=0.01)
    sim.apply_forces(f)
    with pytest.raises(RuntimeError, match="exploded"):
        sim.step(200)
    sim.reset()
    sim.apply_forces(np.zeros_like(f))
    sim.step(5)
    assert np.abs(sim.displacements).max() < 1e-9


@pytest.mark.parametrize("scheme", ["B", "solid"])
def test_solve_static_converges_for_small_loads_linearly(scheme):
    # Regression: 1e-6 N and below on a 10 cm sphere failed with "the load
    # may be too large": the residual test sat below rounding.
    mesh = vs.shapes.icosphere(3, 0.05)
    x = mesh.vertices
    model = vs.Model(mesh, vs.Material(E=3000.0, nu=0.45, mass=0.5), fixed=x[:, 2] < -0.04, scheme=scheme)
    f = np.zeros((model.n_nodes, 3))
    f[np.argmax(x[:, 2]), 2] = -1.0
    ref = np.abs(model.solve_static(1e-3 * f)).max() / 1e-3
    for F in [1e-4, 1e-6, 1e-9, 1e-12]:
        u = np.abs(model.solve_static(F * f)).max() / F
        assert u == pytest.approx(ref, rel=1e-3), F


def test_binding_errors_are_value_or_runtime_errors_never_panics(breast_model):
    # A panic would surface as pyo3's PanicException, a BaseException that
    # `except Exception` does not catch: every bad input must be an Exception.
    f = np.zeros((breast_model.n_nodes, 3))
    for call, exc in [(lambda: breast_model.solve_static(f, max_iterations=0), ValueError),
                      (lambda: breast_model.solve_static(f, tolerance=float("nan")), ValueError),
                      (lambda: breast_model.solve_static(f, tolerance=2.0), ValueError),
                      (lambda: breast_model.solve_static(f, weights=np.ones(3)), ValueError),
                      (lambda: vs.Simulation(breast_model, tolerance=-1.0), ValueError),
                      (lambda: vs.Simulation(breast_model, dt=float("nan")), ValueError),
                      (lambda: vs.Realtime(breast_model, coupling_stiffness=float("nan")), ValueError),
                      (lambda: vs.Realtime(breast_model, locality=5.0), ValueError),
                      (lambda: vs.Realtime(breast_model, solver="bogus"), ValueError)]:
        with pytest.raises(exc):
            call()
    rt = vs.Realtime(breast_model)
    rt.stop()
    for call in [rt.reset, rt.release, rt.stats, rt.frame, lambda: rt.set_device((0, 0, 0)),
                 lambda: rt.force_limit]:
        with pytest.raises(RuntimeError, match="stopped"):
            call()
    assert rt.stop() is not None  # the wrapper keeps the final state


def test_the_loop_runs_the_solid_model_with_one_row_per_surface_vertex():
    # The solid (the default model) has interior nodes; the loop's arrays,
    # like Model's and Simulation's, show the surface vertices only, and its
    # limits hold the same way.
    mesh = vs.shapes.cube(4, 0.1)
    model = vs.Model(mesh, vs.Material(E=3000.0, nu=0.45, mass=0.2), fixed=mesh.vertices[:, 2] < -0.0499)
    assert model.scheme == "solid" and model.n_points > model.n_nodes
    with vs.Realtime(model, force_limit=0.5) as rt:
        rt.set_device((0.0, 0.0, 0.05 - 0.05))
        assert _wait_for(lambda: rt.stats()["steps"] > 50)
        f = rt.frame()
        assert rt.positions().shape == f["positions"].shape == (model.n_nodes, 3)
        assert np.linalg.norm(f["feedback_force"]) <= 0.5 and f["status"] == "running"
    x, v = rt.final_state
    assert x.shape == v.shape == (model.n_nodes, 3)


def test_the_sphere_tool_force_keeps_to_the_limits():
    # The default tool (docs/model.md §14): its force is the tissue's
    # reaction, which a 5 mm jump into a 10 cm cube drives to about 4.7 N.
    mesh = vs.shapes.cube(8, 0.1)
    model = vs.Model(mesh, vs.Material(E=3000.0, nu=0.45, mass=0.2), fixed=mesh.vertices[:, 2] < -0.0499,
                     scheme="B")
    top = np.array([0.0, 0.0, 0.05])
    with vs.Realtime(model, force_limit=0.5) as rt:
        r = 0.008  # the default tip radius: the device holds the sphere's centre
        rt.set_device(tuple(top + [0.0, 0.0, r - 0.001]))
        assert _wait_for(lambda: rt.frame()["contact"] is not None)
        rt.set_device(tuple(top + [0.0, 0.0, r - 0.006]))
        times, forces = _sample_forces(rt, 150, 0.002)
        assert rt.stats()["status"] == "running"
    mags = np.linalg.norm(forces, axis=1)
    assert np.isfinite(forces).all() and mags.max() <= 0.5
    assert mags.max() > 0.49
    _assert_rate_limited(times, forces, 1000.0)


def test_a_press_deeper_than_the_fingertip_keeps_its_contact():
    # The default model on the default breast, the 8 mm fingertip pressed
    # 0.5 mm a step (dt = 1/32 s) into its highest point, to 2 r: the
    # reaction must keep growing with the depth (a press goes deeper only
    # against a larger force) and the tool must stay in contact.
    mesh = vs.shapes.breast_anatomical()
    model = vs.Model(mesh, vs.Material(E=3000.0, nu=0.45, mass=0.5), fixed=vs.shapes.base_nodes(mesh))
    sim = vs.Simulation(model, dt=1 / 32, newton_iterations=1, matrix="frozen", solver="direct-single")
    sim.step(60)
    x = np.asarray(sim.positions)
    top, r = x[int(np.argmax(x[:, 2]))].astype(float), 0.008
    forces = []
    for k in range(33):
        sim.set_tool(tuple(top + [0.0, 0.0, r - 0.0005 * k]), r)
        sim.step(1)
        forces.append(-np.asarray(sim.contact_force)[2])
    at_r, at_2r = forces[16], forces[32]
    assert len(sim.contact_nodes[0]) > 0, "the fingertip lost its contact"
    assert at_2r > at_r > 0, (at_r, at_2r)
    # Regression (docs/model.md §14.1): on nodes alone the force peaked at
    # 11 mm and fell to zero by 18 mm as the sphere slipped between them;
    # on the triangles and edges too, it grows at every step of the press.
    rising = np.diff(forces[1:])
    assert (rising > 0).all(), f"the force fell at {0.5 * (1 + np.argmin(rising) + 1)} mm: {np.round(forces, 4)}"
