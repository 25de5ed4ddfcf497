"""The multirate loop (docs/model.md §16): the haptic thread's force against
the full model's at the same contact state, against the single-rate loop's,
and passivity.

The global step is held at 20 Hz (rate_hz=20, as a 40k-node body would
run) while the haptic thread runs at 4 kHz, so between steps the felt force
comes from the local contact model alone.
"""
import time

import numpy as np
import pytest

import volspring as vs

R = 0.008          # fingertip radius, m
DEPTH = 0.004      # deepest press, m
PRESS_S = 3.0      # press and release, s (a deliberate palpation)


@pytest.fixture(scope="module")
def dome():
    mesh = vs.shapes.icosphere(subdivisions=3, radius=0.04)
    model = vs.Model(mesh, vs.Material(E=3000.0, nu=0.45, mass=0.2), fixed=mesh.vertices[:, 2] < -0.03)
    top = int(np.argmax(model.rest_positions[:, 2]))
    x0 = model.rest_positions[top].astype(float)
    # The static force along the same path: the full model at each contact state.
    depths = np.linspace(0.0, DEPTH, 17)
    static = [0.0] + [model.press(at=x0, depth=d, tip_radius=R, direction=(0, 0, -1))["force_N"] for d in depths[1:]]
    return model, x0, depths, np.array(static)


def _press_and_release(rt, x0, seconds=PRESS_S, hold=0.0):
    """Moves the tool centre down DEPTH and back along z over `seconds` (a
    half sine), then holds at the surface for `hold` s; returns (depth m,
    centre (3,) m, felt force (3,) N) per sample."""
    rt.set_device(tuple(x0 + [0.0, 0.0, R + 0.002]))
    time.sleep(0.3)
    rows = []
    t0 = time.perf_counter()
    while (t := time.perf_counter() - t0) < seconds + hold:
        d = DEPTH * np.sin(np.pi * min(t, seconds) / seconds) if t < seconds else 0.0
        c = x0 + [0.0, 0.0, R - d]
        rt.set_device(tuple(c))
        time.sleep(0.002)  # a few haptic ticks: the force is for this centre
        rows.append((d, c, np.array(rt.feedback_force())))
    return rows


def _errors(rows, depths, static):
    peak = static.max()
    d = np.array([r[0] for r in rows])
    felt = np.array([r[2][2] for r in rows])
    want = np.interp(d, depths, static)
    # The 10% of the issue, of the force where there is one, else of the peak.
    scale = np.maximum(want, 0.2 * peak)
    return np.abs(felt - want) / scale


def test_the_felt_force_follows_the_full_model_within_ten_percent(dome):
    model, x0, depths, static = dome
    with vs.Realtime(model, rate_hz=20.0) as rt:
        assert rt.multirate
        rows = _press_and_release(rt, x0)
        st = rt.stats()
    assert st["status"] == "running" and st["haptic_rate_hz"] > 1000.0, st
    if st["rate_hz"] < 15.0:
        # Then the haptic thread extrapolates over several times the 50 ms
        # this test is about: it would measure the machine, not the model.
        pytest.skip(f"the machine is too loaded for the global step to hold 20 Hz ({st['rate_hz']:.1f} Hz)")
    err = _errors(rows, depths, static)
    assert np.quantile(err, 0.95) <= 0.10, (np.quantile(err, 0.95), err.max(), st)


def test_multirate_tracks_the_model_better_than_the_single_rate_loop(dome):
    # Same 20 Hz body: single-rate the device holds each step's force for
    # 50 ms; multirate it moves with the hand between steps.
    model, x0, depths, static = dome
    med = {}
    for haptic in (4000.0, None):
        with vs.Realtime(model, rate_hz=20.0, haptic_rate_hz=haptic) as rt:
            rows = _press_and_release(rt, x0, seconds=1.0)
        med[haptic] = float(np.median(_errors(rows, depths, static)))
    assert med[4000.0] < med[None], med


def test_a_press_and_release_takes_energy_from_the_hand(dome):
    # Passivity: over a closed path the device gets no net energy back,
    # W = ∫ F·dc <= 0, up to what a sampled path cannot resolve
    # (Σ ½|ΔF·Δc|, the trapezoid's own error bound).
    model, x0, _, _ = dome
    with vs.Realtime(model, rate_hz=20.0) as rt:
        rows = _press_and_release(rt, x0, hold=0.3)
    c = np.array([r[1] for r in rows])
    f = np.array([r[2] for r in rows])
    dc = np.diff(c, axis=0)
    work = float(np.sum(0.5 * (f[1:] + f[:-1]) * dc))
    slack = float(np.sum(0.5 * np.abs(np.sum(np.diff(f, axis=0) * dc, axis=1))))
    assert work <= slack, (work, slack)


def test_a_held_device_gains_no_energy(dome):
    model, x0, _, _ = dome
    with vs.Realtime(model, rate_hz=20.0) as rt:
        rt.set_device(tuple(x0 + [0.0, 0.0, R - 0.003]))
        time.sleep(1.5)
        forces = []
        for _ in range(200):
            forces.append(np.linalg.norm(rt.feedback_force()))
            time.sleep(0.005)
    forces = np.array(forces)
    # Settled: it neither grows nor rings (1%: well under the 15% a hand tells apart).
    assert forces.max() <= forces[0] * 1.01 + 1e-9 and forces.min() >= forces[0] * 0.99, (forces.min(), forces.max())


def test_the_haptic_rate_is_checked_and_single_rate_is_available(dome):
    model, _, _, _ = dome
    for bad in (0.0, 5e4, float("nan")):
        with pytest.raises(ValueError, match="haptic_rate_hz"):
            vs.Realtime(model, haptic_rate_hz=bad)
    with vs.Realtime(model, haptic_rate_hz=None) as rt:
        assert not rt.multirate
        time.sleep(0.2)
        assert rt.stats()["haptic_ticks"] == 0


def test_pause_holds_the_body_and_step_once_steps_it_once(dome):
    model, x0, _, _ = dome
    with vs.Realtime(model) as rt:
        rt.set_device(tuple(x0 + [0.0, 0.0, R - 0.003]))
        time.sleep(0.5)
        rt.pause()
        time.sleep(0.3)  # the step under way finishes
        held, x = rt.stats()["steps"], rt.positions().copy()
        time.sleep(0.5)
        assert rt.stats()["paused"] and rt.stats()["steps"] == held
        assert np.array_equal(rt.positions(), x)
        # Held, the hand still feels the frozen contact.
        assert rt.feedback_force()[2] > 0.0
        rt.step_once()
        deadline = time.time() + 5.0
        while rt.stats()["steps"] == held and time.time() < deadline:
            time.sleep(0.01)
        time.sleep(0.3)
        assert rt.stats()["steps"] == held + 1
        rt.resume()
        deadline = time.time() + 10.0
        while rt.stats()["steps"] <= held + 3 and time.time() < deadline:
            time.sleep(0.05)
        assert not rt.stats()["paused"] and rt.stats()["steps"] > held + 3


def test_the_server_parses_pause_and_step():
    from volspring.apps.server.protocol import BadMessage, parse_message
    assert parse_message('{"type": "pause", "on": true}') == {"type": "pause", "on": True}
    assert parse_message('{"type": "step"}') == {"type": "step"}
    with pytest.raises(BadMessage, match="'pause' needs 'on'"):
        parse_message('{"type": "pause", "on": 1}')
