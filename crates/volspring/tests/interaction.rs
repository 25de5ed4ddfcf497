//! Runtime weights, the virtual coupling and the real-time loop.
use std::sync::Arc;
use std::time::Duration;
use volspring::interaction::{load_weights, runtime_weights, Probe};
use volspring::realtime::{DeviceInput, Realtime, RealtimeConfig, WeightsMode};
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
    runtime_weights(&model, &p, &f, r, 1.0, &mut w);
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
    runtime_weights(&model, &p, &f, r, 0.3, &mut wb);
    for i in 0..n {
        assert!((wb[i] - (0.7 + 0.3 * w[i])).abs() < 1e-12);
    }
    // No force: uniform.
    runtime_weights(&model, &p, &Vec3::zeros(), r, 1.0, &mut w);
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
    rt.send(DeviceInput { device: Some(device), weights: WeightsMode::Runtime, radius: 0.03, locality: 0.3, reset_generation: 0 });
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
