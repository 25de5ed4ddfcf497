//! Runtime weights, the virtual coupling and the real-time loop.
use std::sync::Arc;
use std::time::Duration;
use volspring::interaction::{load_weights, runtime_weights, Probe, ProbeKind};
use volspring::realtime::{DeviceInput, LoopStatus, Realtime, RealtimeConfig, WeightsMode};
use volspring::*;

fn cube_model() -> Model {
    let mesh = shapes::cube(8, 0.1);
    let fixed: Vec<[bool; 3]> = mesh.vertices.iter().map(|v| [v.z < -0.0499; 3]).collect();
    let mat = Material::new(3000.0, 0.45, 0.2).unwrap();
    Model::new(mesh, mat, ModelOptions { fixed, ..Default::default() }).unwrap()
}

#[test]
fn runtime_weights_sum_to_n_vanish_beyond_radius_and_spare_pressed_nodes() {
    let model = cube_model();
    let n = model.n_nodes();
    let p = Vec3::new(0.0, 0.0, 0.05);
    let f = Vec3::new(0.0, 0.0, -1.0);
    let r = 0.03;
    let mut w = vec![0.0; n];
    runtime_weights(&model, &p, &f, r, 1.0, &mut w).unwrap();
    let s: f64 = w.iter().sum();
    assert!((s - n as f64).abs() < 1e-9 * n as f64, "sum {s}");
    for (i, x) in model.rest_positions().iter().enumerate() {
        if (x - p).norm() >= r {
            assert_eq!(w[i], 0.0, "node {i} beyond r has weight {}", w[i]);
        }
        // The node under the finger is pressed along its normal: no penalty.
        if (x - p).norm() < 1e-12 {
            assert!(w[i].abs() < 1e-12, "pressed node {i} has weight {}", w[i]);
        }
    }
    assert!(w.iter().any(|&v| v > 1.0), "the penalty must concentrate somewhere");
    // It peaks on a ring around the contact, not at it.
    let (imax, _) = w.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).unwrap();
    let smax = (model.rest_positions()[imax] - p).norm() / r;
    assert!(smax > 0.2 && smax < 0.8, "peak at s = {smax}");
    // Locality blends with uniform and keeps the sum.
    let mut wb = vec![0.0; n];
    runtime_weights(&model, &p, &f, r, 0.3, &mut wb).unwrap();
    for i in 0..n {
        assert!((wb[i] - (0.7 + 0.3 * w[i])).abs() < 1e-12);
    }
    // No force: uniform.
    runtime_weights(&model, &p, &Vec3::zeros(), r, 1.0, &mut w).unwrap();
    assert!(w.iter().all(|&v| v == 1.0));
    // No loads: uniform.
    load_weights(&model, &vec![Vec3::zeros(); n], &mut w);
    assert!(w.iter().all(|&v| (v - 1.0).abs() < 1e-15));
}

#[test]
fn virtual_coupling_follows_the_spring_damper_law() {
    let model = cube_model();
    let mut state = State::new(&model).unwrap();
    let probe = Probe { kind: volspring::interaction::ProbeKind::Patch, stiffness: 50.0, damping: 0.1, tip_radius: 0.0 };
    let mut ps = probe.clone_state();
    let top = (0..model.n_nodes())
        .find(|&i| {
            let x = model.rest_positions()[i];
            x.z > 0.0499 && x.x.abs() < 1e-9 && x.y.abs() < 1e-9
        })
        .unwrap();
    state.velocities[top] = Vec3::new(0.0, 0.0, -0.01);
    let dt = 1e-3;
    let device = model.rest_positions()[top] + Vec3::new(0.001, 0.0, -0.004);
    let fb = ps.update(&model, &mut state, Some(device), dt);
    assert_eq!(ps.contact_nodes(), &[top]);
    // One node: the patch offset is zero and the law is the plain spring-damper.
    let m = model.node_mass[top];
    let kc = probe.stiffness.min(0.5 * m / (dt * dt));
    let bc = probe.damping.min(0.5 * m / dt);
    let expect = kc * (device - state.positions[top]) - bc * state.velocities[top];
    assert!((state.external_force[top] - expect).norm() < 1e-12 * expect.norm());
    assert!((fb + expect).norm() < 1e-12 * expect.norm(), "device feels the opposite force");
    // Outside the surface: no pulling.
    let fb = ps.update(&model, &mut state, Some(model.rest_positions()[top] + Vec3::new(0.0, 0.0, 0.001)), dt);
    assert_eq!(fb, Vec3::zeros());
    assert_eq!(state.external_force[top], Vec3::zeros());
    // Released: force removed.
    ps.update(&model, &mut state, Some(device), dt);
    ps.update(&model, &mut state, None, dt);
    assert_eq!(state.external_force[top], Vec3::zeros());
}

#[test]
fn loop_runs_stops_cleanly_and_never_tears_a_frame() {
    let model = Arc::new(cube_model());
    let config = RealtimeConfig { rate_hz: 500.0, ..Default::default() };
    let mut rt = Realtime::start(model.clone(), None, config).unwrap();
    let top = model.rest_positions().iter().position(|x| x.z > 0.0499 && x.x.abs() < 1e-9 && x.y.abs() < 1e-9).unwrap();
    // The device holds the centre of the default sphere tool: 5 mm deep.
    let device = model.rest_positions()[top] + Vec3::new(0.0, 0.0, config.probe.tip_radius - 0.005);
    rt.send(DeviceInput {
        device: Some(device),
        weights: WeightsMode::Runtime,
        radius: 0.03,
        locality: 0.3,
        ..*rt.last_input()
    })
    .unwrap();
    let mut last_step = 0;
    for _ in 0..40 {
        std::thread::sleep(Duration::from_millis(10));
        let f = rt.latest();
        assert!(f.step >= last_step, "frames go forward");
        last_step = f.step;
        // A consistent frame: the fixed bottom is exactly at rest and the
        // stored volume deviation matches the published positions.
        let x: Vec<Vec3> = f.positions.iter().map(|p| Vec3::new(p[0] as f64, p[1] as f64, p[2] as f64)).collect();
        let v = geometry::enclosed_volume(&x, &model.mesh.triangles);
        let dev = v / model.rest_volume - 1.0;
        assert!((dev - f.volume_deviation).abs() < 1e-5, "torn frame: {dev} vs {}", f.volume_deviation);
        assert!(f.error.is_none(), "{:?}", f.error);
    }
    assert!(last_step > 20, "the loop ran ({last_step} steps)");
    let f = rt.latest().clone();
    assert!(f.feedback_force.z > 0.0, "pressing down, the device is pushed up: {:?}", f.feedback_force);
    assert!(f.contact.is_some());
    assert!(rt.is_running());
    let state = rt.stop().expect("the loop hands back its state");
    assert!(!rt.is_running());
    assert!(state.time > 0.0 && state.is_finite());
    // Lose no state: the returned positions are at least as new as the last frame.
    assert!(state.time + 1e-12 >= f.time);
}

fn top_centre(model: &Model) -> Vec3 {
    let top = model.rest_positions().iter().position(|x| x.z > 0.0499 && x.x.abs() < 1e-9 && x.y.abs() < 1e-9).unwrap();
    model.rest_positions()[top]
}

fn soft_cube(e: f64) -> Model {
    let mesh = shapes::cube(8, 0.1);
    let fixed: Vec<[bool; 3]> = mesh.vertices.iter().map(|v| [v.z < -0.0499; 3]).collect();
    Model::new(mesh, Material::new(e, 0.45, 0.2).unwrap(), ModelOptions { fixed, ..Default::default() }).unwrap()
}

/// Where the device goes to press the top centre `depth` m deep: the
/// sphere tool's centre (§14) or the patch probe's point (§9).
fn press_point(model: &Model, config: &RealtimeConfig, depth: f64) -> Vec3 {
    let offset = if config.probe.kind == ProbeKind::Sphere { config.probe.tip_radius } else { 0.0 };
    top_centre(model) + Vec3::new(0.0, 0.0, offset - depth)
}

/// Polls the loop's newest frame until `pred` holds (or 10 s pass).
fn wait_for(rt: &mut Realtime, mut pred: impl FnMut(&volspring::realtime::Frame) -> bool) -> bool {
    let t_end = std::time::Instant::now() + Duration::from_secs(10);
    while std::time::Instant::now() < t_end {
        if pred(rt.latest()) {
            return true;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    false
}

fn max_displacement(model: &Model, f: &volspring::realtime::Frame) -> f64 {
    f.positions
        .iter()
        .zip(model.rest_positions())
        .map(|(p, x)| (Vec3::new(p[0] as f64, p[1] as f64, p[2] as f64) - x).norm())
        .fold(0.0, f64::max)
}

#[test]
fn a_reset_is_done_once_and_leaves_no_force_on_the_tissue() {
    // Regressions: every input sent after one reset reset the simulation
    // again (the sender copied a stale input slot); and the probe's force
    // stayed on the patch after a reset, pressing it with no device.
    for kind in [ProbeKind::Sphere, ProbeKind::Patch] {
        let model = Arc::new(cube_model());
        let config = RealtimeConfig { probe: Probe { kind, ..Default::default() }, ..Default::default() };
        let mut rt = Realtime::start(model.clone(), None, config).unwrap();
        let mut inp = *rt.last_input();
        inp.device = Some(press_point(&model, &config, 0.005));
        rt.send(inp).unwrap();
        assert!(wait_for(&mut rt, |f| f.step > 300));
        assert!(max_displacement(&model, rt.latest()) > 1e-3, "the press moved the top");
        rt.reset();
        assert!(wait_for(&mut rt, |f| f.stats.resets == 1));
        let f0 = rt.latest().clone();
        for k in 0..30 {
            let mut inp = *rt.last_input();
            inp.radius = 0.02 + 0.001 * (k % 3) as f64;
            inp.locality = 0.5;
            inp.device = Some(top_centre(&model) + Vec3::new(0.0, 0.0, 0.05));
            rt.send(inp).unwrap();
            std::thread::sleep(Duration::from_millis(3));
        }
        assert!(wait_for(&mut rt, |f| f.step > f0.step + 100));
        let f1 = rt.latest().clone();
        assert_eq!(f1.stats.resets, 1);
        let dt = 1.0 / rt.config.rate_hz;
        assert!(((f1.time - f0.time) - (f1.step - f0.step) as f64 * dt).abs() < 1e-9, "time ran with the steps");
        // An unloaded cube without gravity stays at rest (to the f32 of the frame).
        assert!(max_displacement(&model, &f1) < 1e-7, "{kind:?}: a force was left on the tissue: {:e} m", max_displacement(&model, &f1));
        assert_eq!(f1.feedback_force, Vec3::zeros());
    }
}

#[test]
fn an_exploded_state_halts_the_loop_at_zero_force_until_a_reset() {
    // Regression: E = 1 Pa under a stiff coupling blew the body up with no
    // error; a failed step stopped the loop for good.
    let model = Arc::new(soft_cube(1.0));
    // The patch probe: its coupling force is what blew the body up.
    let config = RealtimeConfig { probe: Probe { kind: ProbeKind::Patch, stiffness: 1e9, ..Default::default() }, ..Default::default() };
    let mut rt = Realtime::start(model.clone(), None, config).unwrap();
    let mut inp = *rt.last_input();
    inp.device = Some(top_centre(&model) - Vec3::new(0.0, 0.0, 0.03));
    rt.send(inp).unwrap();
    assert!(wait_for(&mut rt, |f| f.status == LoopStatus::Fault), "{:?}", rt.latest().error);
    let f = rt.latest().clone();
    assert!(f.error.as_deref().unwrap().contains("exploded"), "{:?}", f.error);
    assert_eq!(f.feedback_force, Vec3::zeros());
    assert_eq!(f.stats.faults, 1);
    assert!(rt.is_halted() && !rt.is_running());
    // Halted at rest, the device ignored.
    std::thread::sleep(Duration::from_millis(30));
    let f = rt.latest().clone();
    assert!(max_displacement(&model, &f) < 1e-7 && f.feedback_force == Vec3::zeros() && f.contact.is_none());
    rt.reset();
    assert!(wait_for(&mut rt, |f| f.status == LoopStatus::Running));
    let s0 = rt.latest().step;
    assert!(wait_for(&mut rt, |f| f.step > s0 + 50));
    let f = rt.latest().clone();
    assert!(f.error.is_none() && rt.is_running() && f.time > 0.0);
    assert!(max_displacement(&model, &f) < 1e-7);
    // And the loop works again: a gentle press on a stiff enough body.
    drop(rt);
    let model = Arc::new(soft_cube(3000.0));
    let mut rt = Realtime::start(model.clone(), None, RealtimeConfig::default()).unwrap();
    let mut inp = *rt.last_input();
    inp.device = Some(top_centre(&model) - Vec3::new(0.0, 0.0, 0.005));
    rt.send(inp).unwrap();
    assert!(wait_for(&mut rt, |f| f.step > 200));
    assert_eq!(rt.latest().status, LoopStatus::Running);
}

#[test]
fn the_device_force_keeps_to_the_force_and_rate_limits() {
    // Regression: a 20 cm teleport gave 10 N, 9 m inside 1,790 N.
    // The patch probe's force grows with the depth; the sphere's is the
    // tissue's reaction: a 5 mm jump into this cube peaks at 4.7 N unlimited.
    let patch = Probe { kind: ProbeKind::Patch, ..Default::default() };
    let sphere = Probe::default();
    for (probe, depth, limit, rate) in [
        (patch, 0.2, 8.0, 1000.0),
        (patch, 9.0, 8.0, 1000.0),
        (patch, 0.05, 1.0, 50.0),
        (patch, 1e300, 8.0, 1000.0),
        (sphere, 0.006, 0.5, 1000.0),
    ] {
        let model = Arc::new(cube_model());
        let config = RealtimeConfig { probe, force_limit: limit, force_rate_limit: rate, ..Default::default() };
        let mut rt = Realtime::start(model.clone(), None, config).unwrap();
        // The limit is in N/s (§10.1): between two reads the force moves at
        // most that times the time between them, plus the two haptic ticks
        // (§16) a read can fall on either side of.
        let tick = 1.0 / config.haptic_rate_hz.unwrap_or(rt.config.rate_hz);
        let mut inp = *rt.last_input();
        inp.device = Some(press_point(&model, &config, 0.001));
        rt.send(inp).unwrap();
        assert!(wait_for(&mut rt, |f| f.step > 20 && f.contact.is_some()));
        inp.device = Some(press_point(&model, &config, depth));
        rt.send(inp).unwrap();
        let (mut last, mut peak) = (rt.latest().clone(), 0.0f64);
        let mut read = std::time::Instant::now();
        for _ in 0..300 {
            std::thread::sleep(Duration::from_micros(700));
            let f = rt.latest().clone();
            let now = std::time::Instant::now();
            let m = f.feedback_force.norm();
            assert!(m.is_finite() && m <= limit, "depth {depth}: {m} N over {limit} N");
            let jump = (f.feedback_force - last.feedback_force).norm();
            // Multirate: at most `rate × tick` a tick, and ticks never come
            // closer than a period (no catch-up bursts), whatever the reader's
            // own timing (on a loaded machine a read can be a millisecond
            // stale). Single-rate: by the reads' clock.
            let allowed = if config.haptic_rate_hz.is_some() {
                rate * tick * (f.stats.haptic_ticks - last.stats.haptic_ticks) as f64
            } else {
                rate * ((now - read).as_secs_f64() + 2.0 * tick)
            };
            assert!(jump <= allowed * (1.0 + 1e-9) + 1e-12, "depth {depth}: {jump} N in more than {allowed} N");
            read = now;
            assert_eq!(f.status, LoopStatus::Running, "depth {depth}: {:?}", f.error);
            peak = peak.max(m);
            last = f;
        }
        assert!(peak > 0.99 * limit, "depth {depth}: the press is far past the limit, yet {peak} N");
        // Tick k comes no earlier than k periods after the first (§16), so a
        // window of w >= 0.5 s holds at most w/tick + 1 ticks: the rate it
        // reports is at most 1/tick + 1/w <= 1/tick + 2 Hz.
        let achieved = rt.latest().stats.haptic_rate_hz;
        assert!(achieved <= 1.0 / tick + 2.0, "depth {depth}: {achieved} Hz ticks, above the nominal rate");
        assert!(last.stats.force_limited > 0);
    }
}

#[test]
fn stop_wakes_the_loop_and_rates_outside_the_range_are_refused() {
    let model = Arc::new(cube_model());
    // At 1 Hz the loop sleeps a second between steps; stop() must not wait for it.
    let mut rt = Realtime::start(model.clone(), None, RealtimeConfig { rate_hz: 1.0, ..Default::default() }).unwrap();
    std::thread::sleep(Duration::from_millis(100));
    let t0 = std::time::Instant::now();
    assert!(rt.stop().is_some());
    assert!(t0.elapsed() < Duration::from_millis(500), "stop waited {:?} of the 1 s period", t0.elapsed());
    for rate in [0.05, 0.999, 20_001.0, 1e9, f64::NAN, f64::INFINITY, 0.0, -1.0] {
        let e = Realtime::start(model.clone(), None, RealtimeConfig { rate_hz: rate, ..Default::default() }).err().unwrap();
        assert!(e.to_string().contains("rate_hz") && e.to_string().contains("[1, 20000]"), "{e}");
    }
    for (limit, rate) in [(0.0, 1000.0), (f64::NAN, 1000.0), (8.0, -1.0), (8.0, f64::INFINITY)] {
        let config = RealtimeConfig { force_limit: limit, force_rate_limit: rate, ..Default::default() };
        assert!(Realtime::start(model.clone(), None, config).is_err());
    }
}

#[test]
fn runtime_weights_refuse_bad_inputs_and_stay_finite_at_any_force_scale() {
    let model = cube_model();
    let n = model.n_nodes();
    let (p, f, r) = (Vec3::new(0.0, 0.0, 0.05), Vec3::new(0.0, 0.0, -1.0), 0.03);
    let mut w = vec![7.0; n];
    let nan = f64::NAN;
    for (p, f, r, b) in [
        (p, Vec3::new(nan, 0.0, -1.0), r, 1.0),
        (p, Vec3::new(0.0, f64::INFINITY, -1.0), r, 1.0),
        (Vec3::new(nan, 0.0, 0.0), f, r, 1.0),
        (p, f, 0.0, 1.0),
        (p, f, nan, 1.0),
        (p, f, r, 5.0),
        (p, f, r, -0.1),
        (p, f, r, nan),
    ] {
        let e = runtime_weights(&model, &p, &f, r, b, &mut w).unwrap_err();
        assert!(matches!(e, Error::Input(_)), "{e}");
        assert!(w.iter().all(|&v| v == 7.0), "left untouched on an error");
    }
    assert!(runtime_weights(&model, &p, &f, r, 1.0, &mut w[1..]).is_err());
    let mut reference = vec![0.0; n];
    runtime_weights(&model, &p, &f, r, 1.0, &mut reference).unwrap();
    for scale in [1e-310, 1e-300, 1e300, f64::MAX] {
        runtime_weights(&model, &p, &(scale * f), r, 1.0, &mut w).unwrap();
        assert!(w.iter().zip(&reference).all(|(a, b)| (a - b).abs() < 1e-12), "force scale {scale:e}");
    }
}
