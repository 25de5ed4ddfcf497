//! The solid model (docs/model.md §13) and the sphere tool (§14): physical
//! identities on small boxes anyone can check by hand.

mod common;

use volspring::forces::{elastic_energy, internal_forces, stiffness_blocks};
use volspring::geometry::Vec3;
use volspring::shapes::box_solid;
use volspring::{solve_static, step_implicit, ImplicitSettings, Material, Model, ModelOptions, SphereTool, State};

fn solid_box(l: [f64; 3], d: [usize; 3], e: f64, nu: f64, fixed: impl Fn(&Vec3) -> [bool; 3]) -> Model {
    let (points, tets, surface, ns) = box_solid(l, d);
    let fixed = points.iter().map(fixed).collect();
    let options = ModelOptions { fixed, damping_mass: 2.0, damping_stiffness: 0.002, ..Default::default() };
    Model::solid(points, tets, surface, ns, Material::new(e, nu, 0.1).unwrap(), options).unwrap()
}

/// Consistent nodal shares of a uniform pressure `p` (Pa) on the top face.
fn top_pressure(model: &Model, p: f64) -> Vec<Vec3> {
    let x = model.rest_positions();
    let top = x.iter().map(|v| v.z).fold(f64::MIN, f64::max);
    let mut f = vec![Vec3::zeros(); x.len()];
    for tri in &model.mesh.triangles {
        if tri.iter().all(|&i| (x[i].z - top).abs() < 1e-12) {
            let area = 0.5 * (x[tri[1]] - x[tri[0]]).cross(&(x[tri[2]] - x[tri[0]])).norm();
            for &i in tri {
                f[i].z -= p * area / 3.0;
            }
        }
    }
    f
}

#[test]
fn uniaxial_stress_on_rollers_is_exact() {
    // Constant strain is in the P1 space and the nodal dilatation of a
    // constant field is that constant: the patch test must hold to rounding.
    let (e, nu, h) = (3000.0, 0.45, 0.1);
    let model = solid_box([h, h, h], [4, 4, 4], e, nu, |p| {
        [p.x.abs() < 1e-12, p.y.abs() < 1e-12, (p.z + h / 2.0).abs() < 1e-12]
    });
    // The rollers above sit on the planes x = 0 and y = 0 through the centre.
    let mut state = State::new(&model).unwrap();
    let sigma = 30.0;
    state.set_external_force(&top_pressure(&model, sigma)).unwrap();
    solve_static(&model, &mut state, 20, 1e-12).unwrap();
    let strain_z = -sigma / e;
    for (x, x0) in state.positions.iter().zip(model.rest_positions()) {
        let u = x - x0;
        assert!((u.z - strain_z * (x0.z + h / 2.0)).abs() < 1e-9 * h, "u_z {u:?} at {x0:?}");
        assert!((u.x + nu * strain_z * x0.x).abs() < 1e-9 * h, "u_x {u:?} at {x0:?}");
        assert!((u.y + nu * strain_z * x0.y).abs() < 1e-9 * h, "u_y {u:?} at {x0:?}");
    }
}

#[test]
fn forces_are_minus_the_energy_gradient_and_blocks_its_hessian() {
    let model = solid_box([0.1, 0.08, 0.06], [2, 2, 2], 1000.0, 0.3, |_| [false; 3]);
    let n = model.n_nodes();
    let mut rng = common::Rng::new(7);
    let x = common::perturbed(model.rest_positions(), 1e-3, &mut rng);
    let v = vec![Vec3::zeros(); n];
    let w = vec![1.0; n];
    let mut f = vec![Vec3::zeros(); n];
    let mut g = vec![Vec3::zeros(); n];
    internal_forces(&model, &x, &v, &w, &mut f, &mut g);
    let h = 1e-7;
    let mut worst: f64 = 0.0;
    let scale = f.iter().map(|q| q.amax()).fold(0.0, f64::max);
    for i in 0..n {
        for a in 0..3 {
            let (mut xp, mut xm) = (x.clone(), x.clone());
            xp[i][a] += h;
            xm[i][a] -= h;
            let fd = -(elastic_energy(&model, &xp) - elastic_energy(&model, &xm)) / (2.0 * h);
            worst = worst.max((fd - f[i][a]).abs() / scale);
        }
    }
    assert!(worst < 1e-6, "force vs -dE/dx: {worst:e}");
    // K = -dF/dx, column by column against a central difference.
    let mut dense = common::Dense::zeros(3 * n);
    stiffness_blocks(&model, &x, &w, false, |i, j, b| dense.add_block(i, j, b));
    let mut worst: f64 = 0.0;
    for j in 0..n {
        for b in 0..3 {
            let (mut xp, mut xm) = (x.clone(), x.clone());
            xp[j][b] += h;
            xm[j][b] -= h;
            let (mut fp, mut fm) = (f.clone(), f.clone());
            internal_forces(&model, &xp, &v, &w, &mut fp, &mut g);
            internal_forces(&model, &xm, &v, &w, &mut fm, &mut g);
            for i in 0..n {
                for a in 0..3 {
                    let fd = -(fp[i][a] - fm[i][a]) / (2.0 * h);
                    worst = worst.max((fd - dense.get(3 * i + a, 3 * j + b)).abs() / dense.max_abs());
                }
            }
        }
    }
    assert!(worst < 1e-7, "K vs -dF/dx: {worst:e}");
}

#[test]
fn rigid_motions_cost_nothing_and_energy_scales_with_the_square() {
    let model = solid_box([0.1, 0.1, 0.1], [2, 3, 2], 500.0, 0.49, |_| [false; 3]);
    let x0 = model.rest_positions().to_vec();
    let c = Vec3::new(0.01, -0.02, 0.03);
    let omega = Vec3::new(0.3, -0.2, 0.5) * 1e-3;
    // A translation and an infinitesimal rotation: no strain, no energy.
    let moved: Vec<Vec3> = x0.iter().map(|p| p + c + omega.cross(&(p - Vec3::new(0.02, 0.0, -0.01)))).collect();
    let e_rigid = elastic_energy(&model, &moved);
    let mut rng = common::Rng::new(3);
    let u = common::perturbed(&vec![Vec3::zeros(); x0.len()], 1e-3, &mut rng);
    let at = |s: f64| -> Vec<Vec3> { x0.iter().zip(&u).map(|(p, q)| p + s * q).collect() };
    let (e1, e2) = (elastic_energy(&model, &at(1.0)), elastic_energy(&model, &at(2.0)));
    assert!(e_rigid < 1e-12 * e1, "rigid motion energy {e_rigid:e} vs {e1:e}");
    assert!((e2 / e1 - 4.0).abs() < 1e-10, "E(2u)/E(u) = {}", e2 / e1);
    let total: f64 = model.node_mass.iter().sum();
    assert!((total - 0.1).abs() < 1e-14);
}

#[test]
fn sphere_contact_is_unilateral_and_in_equilibrium() {
    let (l, r, depth) = (0.1, 0.01, 0.002);
    let model = solid_box([l, l, 0.05], [8, 8, 4], 3000.0, 0.45, |p| [(p.z + 0.025).abs() < 1e-12; 3]);
    let mut state = State::new(&model).unwrap();
    let centre = Vec3::new(0.0, 0.0, 0.025 + r - depth);
    state.set_tool(Some(SphereTool { centre, radius: r })).unwrap();
    solve_static(&model, &mut state, 30, 1e-10).unwrap();
    let c = &state.contact;
    assert!(!c.nodes.is_empty());
    assert!(c.node_force.iter().all(|&l| l >= 0.0), "a node pulls: {:?}", c.node_force);
    // No surface node inside the sphere; the ones pushed lie on it.
    for j in 0..model.n_surface {
        let d = (state.positions[j] - centre).norm();
        assert!(d > r - 1e-9, "node {j} is {:e} m inside", r - d);
    }
    for &j in &c.nodes {
        let off = ((state.positions[j] - centre).norm() - r).abs();
        assert!(off < 1e-6 * r, "node {j} is {off:e} m off the sphere");
    }
    // The press pushes down; the fixed base carries it: the body pushes on
    // its supports (internal forces on the fixed nodes) with the tool's force.
    // (The Kuhn tetrahedra are not mirror-symmetric, so a small sideways
    // share is allowed.)
    assert!(c.force.z < 0.0 && c.force.xy().norm() < 0.1 * c.force.z.abs(), "{:?}", c.force);
    let n = model.n_nodes();
    let mut f = vec![Vec3::zeros(); n];
    let mut g = vec![Vec3::zeros(); n];
    internal_forces(&model, &state.positions, &vec![Vec3::zeros(); n], &vec![1.0; n], &mut f, &mut g);
    let on_supports: Vec3 = (0..n).filter(|&i| model.fixed_dof[3 * i]).map(|i| f[i]).sum();
    assert!((on_supports - c.force).norm() < 1e-6 * c.force.norm(), "supports {on_supports:?} tool {:?}", c.force);
    // Releasing the tool: the body goes back to rest.
    state.set_tool(None).unwrap();
    solve_static(&model, &mut state, 30, 1e-10).unwrap();
    let back = state.positions.iter().zip(model.rest_positions()).map(|(a, b)| (a - b).norm()).fold(0.0, f64::max);
    assert!(back < 1e-12, "{back:e}");
}

#[test]
fn a_held_tool_settles_to_the_static_press_in_the_realtime_setting() {
    let (r, depth) = (0.008, 0.003);
    let model = solid_box([0.08, 0.08, 0.04], [6, 6, 3], 3000.0, 0.45, |p| [(p.z + 0.02).abs() < 1e-12; 3]);
    let centre = Vec3::new(0.0, 0.0, 0.02 + r - depth);
    let mut stat = State::new(&model).unwrap();
    stat.set_tool(Some(SphereTool { centre, radius: r })).unwrap();
    solve_static(&model, &mut stat, 30, 1e-10).unwrap();
    let mut dynamic = State::new(&model).unwrap();
    dynamic.set_tool(Some(SphereTool { centre, radius: r })).unwrap();
    let settings = ImplicitSettings::realtime();
    let mut energy_prev = f64::INFINITY;
    for step in 0..6000 {
        step_implicit(&model, &mut dynamic, 1e-3, &settings).unwrap();
        if step > 3000 {
            // Held still, the contact never gains energy (passivity).
            let e = dynamic.kinetic_energy(&model) + elastic_energy(&model, &dynamic.positions);
            assert!(e <= energy_prev * (1.0 + 1e-6) + 1e-15, "energy grew at step {step}");
            energy_prev = e;
        }
    }
    let (fs, fd) = (stat.contact.force, dynamic.contact.force);
    assert!((fs - fd).norm() < 0.01 * fs.norm(), "static {fs:?} vs settled {fd:?}");
}

#[test]
fn the_exact_newton_step_of_a_linear_solid_is_factored_once() {
    // Regression: the default exact Newton refactored the solid's constant
    // matrix every iteration (1.07 s a step on a 1,194-node dome against
    // 1.6 ms frozen). Its matrix is the frozen one: the same steps, one
    // factorisation.
    let h = 0.1;
    let model = solid_box([h, h, h], [4, 4, 4], 3000.0, 0.45, |p| [(p.z + h / 2.0).abs() < 1e-12; 3]);
    let mut load = top_pressure(&model, 50.0);
    load.iter_mut().for_each(|f| f.x += 0.3 * f.z);
    let run = |settings: &ImplicitSettings| {
        let mut state = State::new(&model).unwrap();
        state.external_force.copy_from_slice(&load);
        for _ in 0..5 {
            step_implicit(&model, &mut state, 0.01, settings).unwrap();
        }
        state
    };
    let exact = run(&ImplicitSettings::default());
    let frozen = run(&ImplicitSettings { max_iterations: 1, matrix: volspring::solver::MatrixUpdate::Frozen, ..Default::default() });
    let scale = frozen.positions.iter().zip(model.rest_positions()).map(|(x, x0)| (x - x0).amax()).fold(0.0, f64::max);
    assert!(scale > 1e-5);
    for (a, b) in exact.positions.iter().zip(&frozen.positions) {
        assert!((a - b).amax() <= 1e-9 * scale, "{a:?} vs {b:?}");
    }
    assert_eq!(exact.system_generation(), frozen.system_generation());
    assert_eq!(frozen.system_generation(), 1, "one factorisation for five steps");
}

#[test]
fn the_tool_stiffness_is_the_derivative_of_the_contact_force() {
    // K_tool = NᵀA⁻¹N (§16.1) against central differences of static
    // presses. It keeps the contact normals fixed; the true derivative adds
    // their turning as the tool and the nodes move on the sphere, a
    // geometric stiffness of at most Σ λ_j / |x_j - c| = |F|/R in any
    // component: that bounds the difference (measured: 0.2% of K_zz here).
    let (l, r, depth) = (0.1, 0.01, 0.002);
    let model = solid_box([l, l, 0.05], [8, 8, 4], 3000.0, 0.45, |p| [(p.z + 0.025).abs() < 1e-12; 3]);
    let press = |centre: Vec3| {
        let mut state = State::new(&model).unwrap();
        state.set_tool(Some(SphereTool { centre, radius: r })).unwrap();
        solve_static(&model, &mut state, 30, 1e-12).unwrap();
        state
    };
    let c0 = Vec3::new(0.0, 0.0, 0.025 + r - depth);
    let mut state = press(c0);
    let k = state.contact.tool_stiffness();
    let c = &state.contact;
    let turning: f64 = c
        .nodes
        .iter()
        .zip(&c.node_force)
        .zip(&c.node_normal)
        .map(|((&j, &lam), _n)| lam / (state.positions[j] - c0).norm())
        .sum();
    let nodes = c.nodes.clone();
    let h = 1e-7;
    let (up, down) = (press(c0 + Vec3::new(0.0, 0.0, h)), press(c0 - Vec3::new(0.0, 0.0, h)));
    assert_eq!(up.contact.nodes, nodes, "the finite difference must keep the contact nodes");
    assert_eq!(down.contact.nodes, nodes);
    // The force on the tissue grows as the tool comes down: dF/dc = K_tool.
    let fd = (up.contact.force.z - down.contact.force.z) / (2.0 * h);
    assert!(k[(2, 2)] > 0.0 && (k - k.transpose()).norm() < 1e-9 * k.norm());
    assert!((fd - k[(2, 2)]).abs() <= turning + 1e-4 * k[(2, 2)], "fd {fd} vs K_zz {} (turning {turning})", k[(2, 2)]);
}

#[test]
fn a_held_press_finds_its_contact_in_a_round_or_two() {
    // Regression: each step of a held press began its active set with every
    // node the unconstrained update sank into the sphere and dropped them
    // one a round (23 rounds a step here, 120 on the 40,962-node icosphere). The last
    // step's contact set is the answer of a held press: one round confirms
    // it, two if a rim node changes.
    let mesh = volspring::shapes::icosphere(5, 0.05);
    let zmin = mesh.vertices.iter().map(|v| v.z).fold(f64::MAX, f64::min);
    let fixed = mesh.vertices.iter().map(|v| [v.z < zmin + 0.01; 3]).collect();
    let options = ModelOptions { fixed, ..Default::default() };
    let model = Model::new(mesh, Material::new(3000.0, 0.45, 0.5).unwrap(), options).unwrap();
    let r = 0.008;
    let mut state = State::new(&model).unwrap();
    let settings = ImplicitSettings::realtime();
    let mut worst_held = 0;
    for step in 0..200 {
        let depth = 0.004 * (step as f64 / 50.0).min(1.0);
        state.set_tool(Some(SphereTool { centre: Vec3::new(0.0, 0.0, 0.05 + r - depth), radius: r })).unwrap();
        step_implicit(&model, &mut state, 1.0 / 64.0, &settings).unwrap();
        // Held from the end of the ramp (step 50): the tool stands still.
        if step >= 50 {
            worst_held = worst_held.max(state.contact.rounds);
        }
    }
    assert!(state.contact.nodes.len() > 3, "a 4 mm press touches several nodes: {:?}", state.contact.nodes);
    // The bound is the algorithm's, not a measurement: from the last set,
    // one round confirms it; a node entering or leaving as the body settles
    // costs one more. (Measured: 1 round at every held step.)
    assert!(worst_held <= 2, "a held press took {worst_held} active-set rounds a step");
}

#[test]
fn the_bulk_refreshes_keep_the_contact_columns_and_the_press_settles_to_the_static_one() {
    // Scheme B's bulk rank-one is refreshed as the surface turns (§8.3);
    // the contact corrects its cached columns of S by Sherman-Morrison
    // instead of solving them again at each refresh (§14): a press that
    // moves solves each node it touches once. Held, it still settles to
    // the static press.
    let mesh = volspring::shapes::icosphere(3, 0.05);
    let zmin = mesh.vertices.iter().map(|v| v.z).fold(f64::MAX, f64::min);
    let fixed = mesh.vertices.iter().map(|v| [v.z < zmin + 0.01; 3]).collect();
    // Soft and sagging under its weight, so that the surface turns enough
    // to refresh the rank-one while pressed (a local press alone moves the
    // volume gradient by less than the 2% that refreshes it).
    let options = ModelOptions { fixed, gravity: Vec3::new(0.0, 0.0, -9.81), ..Default::default() };
    let model = Model::new(mesh, Material::new(300.0, 0.45, 0.5).unwrap(), options).unwrap();
    assert!(model.bulk_modulus > 0.0);
    let r = 0.008;
    let mut sagged = State::new(&model).unwrap();
    solve_static(&model, &mut sagged, 50, 1e-10).unwrap();
    let apex = sagged.positions.iter().map(|v| v.z).fold(f64::MIN, f64::max);
    // It sags while pressed: from rest, the tool placed against the sagged apex.
    let mut state = State::new(&model).unwrap();
    let settings = ImplicitSettings::realtime();
    let mut touched = std::collections::HashSet::new();
    let (solves0, refreshes0) = (state.contact_solves(), state.bulk_refreshes());
    for step in 0..8000 {
        // in over 0.3 s, then 1 mm up and down at 2 Hz (it moves the
        // contact's nodes in and out; no bound below depends on its size),
        // then held from 2 s
        let t = step as f64 * 1e-3;
        let wobble = if t < 2.0 { 0.001 * (std::f64::consts::TAU * 2.0 * t).sin().abs() } else { 0.0 };
        let depth = 0.004 * (t / 0.3).min(1.0) - wobble;
        state.set_tool(Some(SphereTool { centre: Vec3::new(0.0, 0.0, apex + r - depth), radius: r })).unwrap();
        step_implicit(&model, &mut state, 1e-3, &settings).unwrap();
        touched.extend(state.contact.nodes.iter().copied());
    }
    let refreshes = state.bulk_refreshes() - refreshes0;
    assert!(refreshes > 10, "{refreshes} refreshes: the test shows nothing");
    let solves = state.contact_solves() - solves0;
    assert!(solves as usize <= touched.len(), "{solves} column solves for {} nodes touched ({refreshes} refreshes)", touched.len());
    // the static press from the sagged equilibrium (from rest the tool
    // would start inside the body, §14)
    let mut stat = sagged;
    let centre = Vec3::new(0.0, 0.0, apex + r - 0.004);
    stat.set_tool(Some(SphereTool { centre, radius: r })).unwrap();
    solve_static(&model, &mut stat, 50, 1e-10).unwrap();
    // Held for 6 s, every mode has decayed at least as exp(-α t / 2) (the
    // Rayleigh mass damping α; its stiffness part and backward Euler only
    // add), from a deviation at the hold's start no larger than the force
    // itself; the frozen-matrix step's fixed point is the static
    // equilibrium (its residual is the exact one). (Measured: 0.04%.)
    let (fs, fd) = (stat.contact.force, state.contact.force);
    let decayed = (-model.options.damping_mass * 6.0 / 2.0).exp();
    assert!(model.options.damping_mass > 0.0);
    assert!((fs - fd).norm() < decayed * fs.norm(), "static {fs:?} vs settled {fd:?} ({refreshes} refreshes, {solves} solves)");
}
