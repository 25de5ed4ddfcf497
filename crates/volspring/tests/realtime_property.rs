//! Property test of the real-time loop (docs/model.md §10): seeded random
//! device paths with teleports, NaN and huge positions, random resets and
//! setter calls. Whatever comes in, the loop never panics, never publishes
//! a NaN, and never a device force above its limits.
//!
//! CI runs `CASES` seeds of `ACTIONS` actions each (about 2 s); set
//! `VOLSPRING_PROPERTY_CASES` for a longer run.

mod common;

use common::Rng;
use std::sync::Arc;
use std::time::Duration;
use volspring::interaction::{Probe, ProbeKind};
use volspring::realtime::{Frame, LoopStatus, Realtime, RealtimeConfig, WeightsMode};
use volspring::*;

const CASES: u64 = 6;
const ACTIONS: usize = 250;

/// A 10 cm cube on its bottom face under gravity: the surface model
/// (Scheme B), or with `solid` the tetrahedral one (§13).
fn model(e: f64, solid: bool) -> Model {
    let material = Material::new(e, 0.45, 0.2).unwrap();
    let bottom = |v: &Vec3| [v.z < -0.0499; 3];
    if solid {
        let (points, tets, surface, ns) = shapes::box_solid([0.1; 3], [4; 3]);
        let fixed = points.iter().map(bottom).collect();
        let opts = ModelOptions { fixed, gravity: Vec3::new(0.0, 0.0, -9.81), ..Default::default() };
        return Model::solid(points, tets, surface, ns, material, opts).unwrap();
    }
    let mesh = shapes::cube(5, 0.1);
    let fixed = mesh.vertices.iter().map(bottom).collect();
    let opts = ModelOptions { fixed, gravity: Vec3::new(0.0, 0.0, -9.81), ..Default::default() };
    Model::new(mesh, material, opts).unwrap()
}

/// A position a hand, a glitch or a hostile client might send, m.
fn random_position(rng: &mut Rng) -> Vec3 {
    match (rng.uniform() * 10.0) as u32 {
        0 => Vec3::new(f64::NAN, 0.0, 0.0),
        1 => Vec3::new(0.0, f64::INFINITY, 0.0),
        2 => 1e300 * rng.vec3(),
        3 => 10.0 * rng.vec3(),
        4 => Vec3::new(0.0, 0.0, 0.05 - 9.0),
        // Near the top face, pressed in up to 4 cm.
        _ => Vec3::new(0.03 * rng.signed(), 0.03 * rng.signed(), 0.05 - 0.04 * rng.uniform() + 0.005),
    }
}

/// `f` read `elapsed` s after `prev`.
fn assert_sane(f: &Frame, prev: &Frame, elapsed: f64, config: &RealtimeConfig, what: &str) {
    let limit = config.force_limit;
    let m = f.feedback_force.norm();
    assert!(m.is_finite() && m <= limit, "{what}: force {:?} N", f.feedback_force);
    assert!(f.positions.iter().all(|p| p.iter().all(|c| c.is_finite())), "{what}: NaN position");
    assert!(f.volume_deviation.is_finite() && f.time.is_finite(), "{what}");
    assert!(f.step >= prev.step, "{what}: frames go forward");
    let jump = (f.feedback_force - prev.feedback_force).norm();
    // Faults drop the force at once (to zero); anything else keeps to the rate.
    if f.status == LoopStatus::Running && f.stats.faults == prev.stats.faults {
        // N/s (§10.1) over the time between the reads, plus the two ticks
        // of the loop that sets the force (§16) a read can fall between.
        let tick = 1.0 / config.haptic_rate_hz.unwrap_or(config.rate_hz);
        let bound = config.force_rate_limit * (elapsed + 2.0 * tick);
        assert!(jump <= bound * (1.0 + 1e-9) + 1e-12, "{what}: force jumped {jump} N in {elapsed} s");
    } else if f.status == LoopStatus::Fault {
        assert_eq!(f.feedback_force, Vec3::zeros(), "{what}: a fault zeroes the force");
        assert!(f.error.is_some(), "{what}: a fault says why");
    }
    if let Some(e) = &f.error {
        assert!(!e.contains("internal error"), "{what}: the loop caught a panic: {e}");
    }
}

/// (faults, resets, force-limited steps) the case went through.
fn run_case(seed: u64) -> (u64, u64, u64) {
    let mut rng = Rng::new(seed);
    // Soft to stiff; 1 Pa explodes under the probe and exercises faults.
    let e = [1.0, 300.0, 3000.0, 30000.0][(seed % 4) as usize];
    let solid = matches!(seed % 6, 0 | 5);
    let model = Arc::new(model(e, solid));
    // Even seeds hold the patch probe (§9), odd ones the sphere tool (§14).
    let kind = if seed % 2 == 0 { ProbeKind::Patch } else { ProbeKind::Sphere };
    // The case: E = 1 Pa under a 1e9 N/m coupling.
    let stiffness = if e < 10.0 { 1e9 } else { 200.0 };
    let config = RealtimeConfig {
        rate_hz: 2000.0,
        probe: Probe { kind, stiffness, ..Default::default() },
        force_limit: 1.0 + 9.0 * rng.uniform(),
        force_rate_limit: 100.0 + 2000.0 * rng.uniform(),
        ..Default::default()
    };
    let mut rt = Realtime::start(model, None, config).unwrap();
    // The rate the loop holds (lower than asked if a step does not fit, §10).
    let config = rt.config;
    let mut prev = rt.latest().clone();
    let mut prev_read = std::time::Instant::now();
    let mut requested = 0u64;
    for k in 0..ACTIONS {
        let what = format!("seed {seed} action {k}");
        let mut inp = *rt.last_input();
        let r = rng.uniform();
        if r < 0.55 {
            let p = random_position(&mut rng);
            inp.device = Some(p);
            let finite = p.iter().all(|c| c.is_finite());
            assert_eq!(rt.send(inp).is_ok(), finite, "{what}: a non-finite device is refused");
        } else if r < 0.62 {
            inp.device = None;
            rt.send(inp).unwrap();
        } else if r < 0.65 {
            rt.reset();
            requested += 1;
        } else if r < 0.78 {
            inp.radius = [0.0, -1.0, f64::NAN, 0.001, 0.02, 1.0][(rng.uniform() * 6.0) as usize];
            let ok = inp.radius > 0.0;
            assert_eq!(rt.send(inp).is_ok(), ok, "{what}: radius {}", inp.radius);
        } else if r < 0.86 {
            inp.locality = [-0.5, 5.0, f64::NAN, 0.0, 0.3, 1.0][(rng.uniform() * 6.0) as usize];
            let ok = (0.0..=1.0).contains(&inp.locality);
            assert_eq!(rt.send(inp).is_ok(), ok, "{what}: locality {}", inp.locality);
        } else if r < 0.93 {
            inp.weights = if rng.uniform() < 0.5 { WeightsMode::Uniform } else { WeightsMode::Runtime };
            rt.send(inp).unwrap();
        } else {
            // A stale copy of an old input, as the old setters sent: must
            // not replay a reset.
            inp.reset_generation = 0;
            rt.send(inp).unwrap();
        }
        std::thread::sleep(Duration::from_micros((rng.uniform() * 3000.0) as u64));
        let f = rt.latest().clone();
        let now = std::time::Instant::now();
        assert_sane(&f, &prev, (now - prev_read).as_secs_f64(), &config, &what);
        prev_read = now;
        // Resets asked for in a burst may merge into one, never multiply.
        assert!(f.stats.resets <= requested, "{what}: {} resets for {requested} asked", f.stats.resets);
        prev = f;
    }
    assert!(!rt.is_finished(), "seed {seed}: the loop thread ended (a panic?)");
    let s = rt.latest().stats;
    let state = rt.stop().expect("the loop hands back its state");
    assert!(state.is_finite());
    eprintln!("seed {seed} (E = {e} Pa, solid {solid}, {kind:?}): {} steps, {} faults, {} resets, {} force-limited", s.steps, s.faults, s.resets, s.force_limited);
    (s.faults, s.resets, s.force_limited)
}

#[test]
fn the_loop_survives_random_device_paths_resets_and_setters() {
    let cases = std::env::var("VOLSPRING_PROPERTY_CASES").ok().and_then(|s| s.parse().ok()).unwrap_or(CASES);
    let mut seen = (0, 0, 0);
    for seed in 1..=cases {
        let (f, r, l) = run_case(seed);
        seen = (seen.0 + f, seen.1 + r, seen.2 + l);
    }
    // The paths under test were taken: faults, resets and the force limits.
    assert!(seen.0 > 0 && seen.1 > 0 && seen.2 > 0, "{seen:?}");
}
