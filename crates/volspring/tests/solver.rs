//! Solvers (docs/model.md §8, §9): statics against settled dynamics,
//! energy decay, explicit against implicit, stability, fixed dofs, and the
//! paper's Table 1 modulus re-extraction.

mod common;

use common::{perturbed, Rng};
use volspring::forces::elastic_energy;
use volspring::geometry::Vec3;
use volspring::interaction::load_weights;
use volspring::{
    shapes, solve_static, step_implicit, step_symplectic, ImplicitSettings, Material, Model, ModelOptions, Scheme,
    State, SurfaceMesh,
};

const SIDE: f64 = 0.1;

fn bottom_fixed(mesh: &SurfaceMesh) -> Vec<[bool; 3]> {
    mesh.vertices.iter().map(|v| [v.z < -0.0499; 3]).collect()
}

fn cube_model(n: usize, e: f64, nu: f64, scheme: Scheme, alpha: f64, beta: f64) -> Model {
    let mesh = shapes::cube(n, SIDE);
    let fixed = bottom_fixed(&mesh);
    let mat = Material::new(e, nu, 0.1).unwrap();
    let opts = ModelOptions { scheme, fixed, damping_mass: alpha, damping_stiffness: beta, ..Default::default() };
    Model::new(mesh, mat, opts).unwrap()
}

/// Uniform pressure `sigma` on the top face as nodal shares (area / 3 of
/// every top-face triangle to each of its vertices), pointing down.
fn top_pressure(model: &Model, sigma: f64) -> Vec<Vec3> {
    let x = model.rest_positions();
    let mut f = vec![Vec3::zeros(); model.n_nodes()];
    for (t, tri) in model.mesh.triangles.iter().enumerate() {
        if tri.iter().all(|&i| x[i].z > 0.0499) {
            let share = model.mesh.triangle_area(t) / 3.0;
            for &i in tri {
                f[i].z -= sigma * share;
            }
        }
    }
    f
}

fn max_diff(a: &[Vec3], b: &[Vec3]) -> f64 {
    a.iter().zip(b).fold(0.0f64, |m, (p, q)| m.max((p - q).norm()))
}

fn assert_fixed_unmoved(model: &Model, state: &State, what: &str) {
    let rest = model.rest_positions();
    let mut count = 0;
    for d in 0..model.n_dofs() {
        if model.fixed_dof[d] {
            count += 1;
            assert_eq!(state.positions[d / 3][d % 3], rest[d / 3][d % 3], "{what}: fixed dof {d} moved");
            assert_eq!(state.velocities[d / 3][d % 3], 0.0, "{what}: fixed dof {d} has a velocity");
        }
    }
    assert!(count > 0 || model.options.fixed.is_empty());
}

/// Kinetic plus elastic energy, J.
fn total_energy(model: &Model, state: &State) -> f64 {
    state.kinetic_energy(model) + elastic_energy(model, &state.positions)
}

#[test]
fn static_solve_equals_settled_dynamics() {
    for scheme in [Scheme::A, Scheme::B] {
        let model = cube_model(6, 100.0, 0.3, scheme, 30.0, 0.002);
        let f = top_pressure(&model, 1.0);
        let mut st = State::new(&model).unwrap();
        st.set_external_force(&f).unwrap();
        let rep = solve_static(&model, &mut st, 50, 1e-12).unwrap();
        assert_fixed_unmoved(&model, &st, "static");
        let x_static = st.positions.clone();
        let u_max = max_diff(&x_static, model.rest_positions());
        assert!(u_max > 1e-4, "the load hardly moved the cube: {u_max:e}");

        let mut dy = State::new(&model).unwrap();
        dy.set_external_force(&f).unwrap();
        let settings = ImplicitSettings { tolerance: 1e-10, ..Default::default() };
        let mut steps = 0;
        loop {
            step_implicit(&model, &mut dy, 0.01, &settings).unwrap();
            steps += 1;
            let vmax = dy.velocities.iter().fold(0.0f64, |m, v| m.max(v.norm()));
            if vmax < 1e-10 || steps >= 3000 {
                break;
            }
        }
        assert_fixed_unmoved(&model, &dy, "dynamics");
        let rel = max_diff(&dy.positions, &x_static) / u_max;
        println!(
            "scheme {scheme:?}: static in {} Newton iterations, dynamics settled in {steps} steps; \
             max |x_dyn - x_static| / max |u| = {rel:.2e}",
            rep.iterations
        );
        assert!(steps < 3000, "the dynamics did not settle");
        assert!(rel < 1e-4, "scheme {scheme:?}: settled dynamics differ from statics by {rel:e}");
    }
}

#[test]
fn damped_energy_decays_monotonically() {
    let mut rng = Rng::new(3);
    for scheme in [Scheme::A, Scheme::B] {
        for (name, mesh) in [("cube n=5", shapes::cube(5, SIDE)), ("icosphere 2", shapes::icosphere(2, 0.05))] {
            let mat = Material::new(100.0, 0.4, 0.1).unwrap().with_skin(2.0).unwrap();
            let opts = ModelOptions { scheme, ..Default::default() };
            let model = Model::new(mesh, mat, opts).unwrap();
            let mut st = State::new(&model).unwrap();
            st.positions = perturbed(model.rest_positions(), 0.01 * SIDE, &mut rng);
            let settings = ImplicitSettings { tolerance: 1e-10, ..Default::default() };
            let e0 = total_energy(&model, &st);
            let mut prev = e0;
            for k in 0..200 {
                step_implicit(&model, &mut st, 0.005, &settings).unwrap();
                let e = total_energy(&model, &st);
                assert!(e <= prev * (1.0 + 1e-9), "{name} {scheme:?} step {k}: energy rose {prev:e} -> {e:e}");
                prev = e;
            }
            println!("{name} scheme {scheme:?}: energy {e0:.3e} J -> {prev:.3e} J after 1 s");
            assert!(prev < 0.1 * e0, "{name} {scheme:?}: damping removed too little energy");
        }
    }
}

#[test]
fn symplectic_and_implicit_euler_agree_to_first_order() {
    let mut rng = Rng::new(8);
    let model = cube_model(3, 100.0, 0.3, Scheme::B, 2.0, 0.002);
    let x0 = perturbed(model.rest_positions(), 0.01 * SIDE, &mut rng);
    let horizon = 0.1;
    let settings = ImplicitSettings { tolerance: 1e-12, ..Default::default() };
    let run = |dt: f64| -> f64 {
        let steps = (horizon / dt).round() as usize;
        let mut a = State::new(&model).unwrap();
        let mut b = State::new(&model).unwrap();
        for st in [&mut a, &mut b] {
            st.positions = x0.clone();
            for d in 0..model.n_dofs() {
                if model.fixed_dof[d] {
                    st.positions[d / 3][d % 3] = model.rest_positions()[d / 3][d % 3];
                }
            }
        }
        for _ in 0..steps {
            step_symplectic(&model, &mut a, dt).unwrap();
            step_implicit(&model, &mut b, dt, &settings).unwrap();
        }
        assert_fixed_unmoved(&model, &a, "symplectic");
        assert_fixed_unmoved(&model, &b, "implicit");
        max_diff(&a.positions, &b.positions)
    };
    let d: Vec<f64> = [1e-3, 5e-4, 2.5e-4].iter().map(|&dt| run(dt)).collect();
    let amplitude = 0.01 * SIDE;
    println!(
        "symplectic vs implicit at t = {horizon} s: dt 1e-3 {:.3e}, 5e-4 {:.3e}, 2.5e-4 {:.3e} m; ratios {:.3} {:.3}",
        d[0], d[1], d[2], d[0] / d[1], d[1] / d[2]
    );
    assert!(d[0] < 0.1 * amplitude, "the two integrators disagree: {:e}", d[0]);
    for k in 0..2 {
        let r = d[k] / d[k + 1];
        assert!((1.7..2.3).contains(&r), "halving dt divided the difference by {r} (first order: 2)");
    }
}

#[test]
fn implicit_euler_is_stable_for_soft_and_stiff_nearly_incompressible() {
    for (name, mesh, fixed) in [
        ("cube n=6", shapes::cube(6, SIDE), true),
        ("icosphere 2", shapes::icosphere(2, 0.05), false),
    ] {
        for e in [10.0, 1e5] {
            let mat = Material::new(e, 0.49, 0.1).unwrap();
            let fx = if fixed { bottom_fixed(&mesh) } else { Vec::new() };
            let opts = ModelOptions { fixed: fx, ..Default::default() };
            let model = Model::new(mesh.clone(), mat, opts).unwrap();
            // A push down on the highest nodes sized to ~1% strain.
            let ztop = model.rest_positions().iter().fold(f64::MIN, |m, p| m.max(p.z));
            let mut f = vec![Vec3::zeros(); model.n_nodes()];
            for (i, p) in model.rest_positions().iter().enumerate() {
                if p.z > ztop - 0.2 * SIDE {
                    f[i].z = -0.01 * e * model.node_area[i];
                }
            }
            let mut stat = State::new(&model).unwrap();
            stat.set_external_force(&f).unwrap();
            solve_static(&model, &mut stat, 50, 1e-10).unwrap();
            let u_static = max_diff(&stat.positions, model.rest_positions());
            for dt in [0.01f64, 0.001] {
                let mut st = State::new(&model).unwrap();
                st.set_external_force(&f).unwrap();
                let steps = (0.2 / dt).round() as usize;
                let mut u_peak = 0.0f64;
                let mut h_max = f64::MIN;
                for _ in 0..steps {
                    step_implicit(&model, &mut st, dt, &ImplicitSettings::default()).unwrap();
                    assert!(st.is_finite());
                    u_peak = u_peak.max(max_diff(&st.positions, model.rest_positions()));
                    // Step load from rest: H = KE + E_el - F.u starts at 0 and
                    // backward Euler can only dissipate it.
                    let work: f64 = f.iter().zip(st.displacements(&model)).map(|(fi, u)| fi.dot(&u)).sum();
                    h_max = h_max.max(total_energy(&model, &st) - work);
                }
                if fixed {
                    assert_fixed_unmoved(&model, &st, name);
                }
                let work_scale = f.iter().map(|fi| fi.norm()).sum::<f64>() * u_static;
                println!(
                    "{name} E = {e:e} nu = 0.49 dt = {dt}: peak |u| / static |u| = {:.3}, max H / (|F| u_s) = {:.2e}",
                    u_peak / u_static,
                    h_max / work_scale
                );
                assert!(u_peak < 2.0 * u_static, "{name} E {e} dt {dt}: peak {u_peak:e} vs static {u_static:e}");
                assert!(h_max < 1e-6 * work_scale, "{name} E {e} dt {dt}: energy grew ({h_max:e} J)");
            }
        }
    }
}

/// Paper Table 1: E_app = sigma / (mean top displacement / H).
fn apparent_modulus(n: usize, e: f64, scheme: Scheme) -> f64 {
    let model = cube_model(n, e, 0.3, scheme, 2.0, 0.002);
    let sigma = 0.01 * e;
    let f = top_pressure(&model, sigma);
    let mut st = State::new(&model).unwrap();
    st.set_external_force(&f).unwrap();
    let mut w = vec![0.0; model.n_nodes()];
    load_weights(&model, &f, &mut w);
    st.set_weights(&w).unwrap();
    solve_static(&model, &mut st, 50, 1e-10).unwrap();
    assert_fixed_unmoved(&model, &st, "Table 1");
    let top: Vec<usize> = (0..model.n_nodes()).filter(|&i| model.rest_positions()[i].z > 0.0499).collect();
    assert_eq!(top.len(), (n + 1) * (n + 1));
    let mean = top.iter().map(|&i| model.rest_positions()[i].z - st.positions[i].z).sum::<f64>() / top.len() as f64;
    sigma / (mean / SIDE)
}

#[test]
fn table1_modulus_re_extraction() {
    for (n, e) in [(10, 67.0), (10, 100.0), (15, 67.0), (15, 100.0)] {
        let eb = apparent_modulus(n, e, Scheme::B);
        let ea = apparent_modulus(n, e, Scheme::A);
        let (rb, ra) = ((eb - e) / e, (ea - e) / e);
        println!(
            "Table 1: n = {n}, E = {e}: Scheme B E_app = {eb:.3} Pa ({:+.3}%), Scheme A E_app = {ea:.3} Pa ({:+.2}%)",
            100.0 * rb,
            100.0 * ra
        );
        assert!(rb.abs() < 0.005, "Scheme B: E_app = {eb} for E = {e} (n = {n})");
        assert!(ra.abs() < 0.30, "Scheme A: E_app = {ea} for E = {e} (n = {n})");
    }
}

#[test]
fn partially_fixed_dofs_never_move() {
    // Bottom nodes held in z only (a frictionless support), a shear and a
    // downward load on the top: x and y of the bottom slide, z stays.
    let mesh = shapes::cube(4, SIDE);
    let fixed: Vec<[bool; 3]> = mesh.vertices.iter().map(|v| [false, false, v.z < -0.0499]).collect();
    let mat = Material::new(100.0, 0.45, 0.1).unwrap();
    let model = Model::new(mesh, mat, ModelOptions { fixed, ..Default::default() }).unwrap();
    let mut f = top_pressure(&model, 1.0);
    for (i, p) in model.rest_positions().iter().enumerate() {
        if p.z > 0.0499 {
            f[i].x += 1e-4;
        }
    }
    let mut rng = Rng::new(1);
    let mut st = State::new(&model).unwrap();
    st.set_external_force(&f).unwrap();
    solve_static(&model, &mut st, 50, 1e-10).unwrap();
    assert_fixed_unmoved(&model, &st, "static");
    let bottom_slide = (0..model.n_nodes())
        .filter(|&i| model.fixed_dof[3 * i + 2])
        .fold(0.0f64, |m, i| m.max((st.positions[i].x - model.rest_positions()[i].x).abs()));
    assert!(bottom_slide > 0.0, "the free x of the support did not move");
    for implicit in [true, false] {
        let mut st = State::new(&model).unwrap();
        st.set_external_force(&f).unwrap();
        // Even a velocity given to a fixed dof must not move it.
        for v in st.velocities.iter_mut() {
            *v = 1e-3 * rng.vec3();
        }
        for _ in 0..50 {
            if implicit {
                step_implicit(&model, &mut st, 0.01, &ImplicitSettings::default()).unwrap();
            } else {
                step_symplectic(&model, &mut st, 1e-3).unwrap();
            }
        }
        for d in 0..model.n_dofs() {
            if model.fixed_dof[d] {
                assert_eq!(st.positions[d / 3][d % 3], model.rest_positions()[d / 3][d % 3], "dof {d}");
            }
        }
    }
}

#[test]
fn realtime_setting_settles_to_the_static_equilibrium() {
    // One frozen-matrix Newton iteration per step is a quasi-Newton
    // iteration with the same fixed point: F(x) + F_ext = 0.
    let model = cube_model(5, 100.0, 0.3, Scheme::B, 30.0, 0.002);
    let f = top_pressure(&model, 1.0);
    let mut st = State::new(&model).unwrap();
    st.set_external_force(&f).unwrap();
    solve_static(&model, &mut st, 50, 1e-12).unwrap();
    let x_static = st.positions.clone();
    let u_max = max_diff(&x_static, model.rest_positions());
    let mut rt = State::new(&model).unwrap();
    rt.set_external_force(&f).unwrap();
    for _ in 0..1500 {
        step_implicit(&model, &mut rt, 0.01, &ImplicitSettings::realtime()).unwrap();
    }
    assert_fixed_unmoved(&model, &rt, "realtime");
    let rel = max_diff(&rt.positions, &x_static) / u_max;
    println!("realtime (frozen, 1 iteration) after 15 s: max |x - x_static| / max |u| = {rel:.2e}");
    assert!(rel < 1e-4, "{rel:e}");
}

/// A 10 cm sphere (radius 5 cm) on its lowest nodes, one node loaded by
/// `load` N.
fn loaded_sphere(e: f64, nu: f64, radius: f64) -> (Model, usize) {
    let mesh = shapes::icosphere(3, radius);
    let fixed = mesh.vertices.iter().map(|v| [v.z < -0.8 * radius; 3]).collect();
    let model = Model::new(mesh, Material::new(e, nu, 0.5).unwrap(), ModelOptions { fixed, ..Default::default() }).unwrap();
    let top = (0..model.n_nodes()).max_by(|&a, &b| model.rest_positions()[a].z.total_cmp(&model.rest_positions()[b].z)).unwrap();
    (model, top)
}

fn static_compliance(model: &Model, node: usize, load: f64) -> f64 {
    let mut f = vec![Vec3::zeros(); model.n_nodes()];
    f[node].z = -load;
    let mut st = State::new(model).unwrap();
    st.set_external_force(&f).unwrap();
    solve_static(model, &mut st, 100, 1e-10).unwrap_or_else(|e| panic!("load {load:e} N: {e}"));
    (st.positions[node] - model.rest_positions()[node]).norm() / load
}

#[test]
fn static_solve_converges_at_any_load_scale_and_is_linear_there() {
    // Regression: an absolute residual test below rounding failed ("the
    // load may be too large") for 1e-6 N on a 10 cm sphere, for E = 1e12 Pa,
    // nu = 0.499999 and a 10 um body. Small loads are the linear regime:
    // the displacement per newton must not depend on the load.
    for (e, nu, radius) in [(3000.0, 0.45, 0.05), (1e12, 0.45, 0.05), (3000.0, 0.499999, 0.05), (3000.0, 0.45, 5e-6)] {
        let (model, top) = loaded_sphere(e, nu, radius);
        // The load of a 0.1% strain on this body: sigma A ~ 1e-3 E r².
        let unit = 1e-3 * e * radius * radius;
        let reference = static_compliance(&model, top, 1e-3 * unit);
        assert!(reference.is_finite() && reference > 0.0);
        // Down to a strain of 1e-12, still thousands of ulps of the coordinates.
        for scale in [1e-4, 1e-6, 1e-9] {
            let c = static_compliance(&model, top, scale * unit);
            assert!((c / reference - 1.0).abs() < 1e-3, "E {e:e} nu {nu} r {radius:e} load {:e}: {c:e} vs {reference:e}", scale * unit);
        }
    }
}

#[test]
fn static_solve_refuses_an_exploded_equilibrium_and_bad_settings() {
    // Regression: 100 N on one node of a 10 cm sphere moved it 1.7 m without a word.
    let (model, top) = loaded_sphere(3000.0, 0.45, 0.05);
    let mut f = vec![Vec3::zeros(); model.n_nodes()];
    f[top].z = -100.0;
    let mut st = State::new(&model).unwrap();
    st.set_external_force(&f).unwrap();
    let e = solve_static(&model, &mut st, 100, 1e-10).unwrap_err().to_string();
    assert!(e.contains("exploded") && e.contains("rest radius"), "{e}");
    // 1 N is a physical 1.6 cm and passes.
    f[top].z = -1.0;
    st.reset(&model);
    st.set_external_force(&f).unwrap();
    solve_static(&model, &mut st, 100, 1e-10).unwrap();
    for (it, tol) in [(0, 1e-10), (10, 0.0), (10, f64::NAN), (10, 1.0)] {
        let e = solve_static(&model, &mut st, it, tol).unwrap_err();
        assert!(matches!(e, volspring::Error::Input(_)), "{it} {tol}: {e}");
    }
}

#[test]
fn state_check_tells_exploded_and_inverted_states_from_rigid_motion() {
    use volspring::solver::StateCheck;
    let (model, _) = loaded_sphere(3000.0, 0.45, 0.05);
    let check = StateCheck::new(&model);
    assert!((check.rest_radius - 0.05).abs() < 1e-9);
    let mut st = State::new(&model).unwrap();
    check.check(&model, &st).unwrap();
    // Rigid motion is not an explosion: moved 10 m and turned half a turn.
    for x in st.positions.iter_mut() {
        *x = Vec3::new(-x.x, -x.y, x.z) + Vec3::new(10.0, 0.0, -3.0);
    }
    st.volume = volspring::geometry::enclosed_volume(&st.positions, &model.mesh.triangles);
    check.check(&model, &st).unwrap();
    // Turned inside out (mirrored): the volume changes sign.
    st.positions = model.rest_positions().iter().map(|x| Vec3::new(-x.x, x.y, x.z)).collect();
    st.volume = volspring::geometry::enclosed_volume(&st.positions, &model.mesh.triangles);
    assert!(check.check(&model, &st).unwrap_err().to_string().contains("inside out"));
    // Blown up by 20% in each direction: +73% volume.
    st.positions = model.rest_positions().iter().map(|x| 1.2 * x).collect();
    st.volume = volspring::geometry::enclosed_volume(&st.positions, &model.mesh.triangles);
    assert!(check.check(&model, &st).unwrap_err().to_string().contains("volume changed by +72.8%"));
    // One node 3 radii out: a spike that hardly changes the volume.
    st.positions = model.rest_positions().to_vec();
    st.positions[7] *= 3.0;
    st.volume = volspring::geometry::enclosed_volume(&st.positions, &model.mesh.triangles);
    assert!(check.check(&model, &st).unwrap_err().to_string().contains("node 7"));
    st.positions[7].x = f64::NAN;
    assert!(check.check(&model, &st).unwrap_err().to_string().contains("non-finite"));
}

#[test]
fn a_press_with_runtime_weights_takes_few_contact_rounds() {
    // Regression: with the runtime weights (the nodes under the tool at 0,
    // so the bulk's rank-one is unsymmetric) a rim node left and re-entered
    // the active set until the rounds ran out: one step of a press on the
    // 40,962-node icosphere took 1,756 rounds (1.7 s). The loop's weights,
    // §7.2-§7.3: recomputed around the contact each step, the contact
    // nodes' zeroed.
    let mesh = volspring::shapes::icosphere(5, 0.05);
    let zmin = mesh.vertices.iter().map(|v| v.z).fold(f64::INFINITY, f64::min);
    let fixed: Vec<[bool; 3]> = mesh.vertices.iter().map(|v| [v.z < zmin + 0.01; 3]).collect();
    let options = ModelOptions { fixed, gravity: Vec3::new(0.0, 0.0, -9.81), ..Default::default() };
    let model = Model::new(mesh, Material::new(3000.0, 0.45, 0.5).unwrap(), options).unwrap();
    let n = model.n_nodes();
    let settings = ImplicitSettings::realtime();
    let mut state = State::new(&model).unwrap();
    solve_static(&model, &mut state, 50, 1e-10).unwrap();
    let top = (0..n).max_by(|&a, &b| state.positions[a].z.total_cmp(&state.positions[b].z)).unwrap();
    let (x0, r) = (state.positions[top], 0.008);
    let mut weights = vec![1.0; n];
    let mut worst = (0, 0);
    for k in 0..60 {
        let depth = 0.005 * (k as f64 / 40.0).min(1.0);
        let centre = x0 + Vec3::new(0.0005 * (k as f64 * 0.3).sin(), 0.0, r - depth);
        state.set_tool(Some(volspring::SphereTool { centre, radius: r })).unwrap();
        step_implicit(&model, &mut state, 1.0 / 32.0, &settings).unwrap();
        let c = &state.contact;
        worst = worst.max((c.rounds, c.nodes.len()));
        assert!(c.node_force.iter().all(|&l| l >= 0.0), "the tool only pushes");
        assert!(c.converged || c.nodes.is_empty(), "step {k}: the active set did not settle in {} rounds", c.rounds);
        if c.force.norm() > 0.0 {
            let point = c.nodes.iter().map(|&i| state.positions[i]).sum::<Vec3>() / c.nodes.len() as f64;
            volspring::interaction::runtime_weights(&model, &point, &-c.force, 0.02, 1.0, &mut weights).unwrap();
            for &i in &c.nodes {
                weights[i] = 0.0;
            }
            volspring::interaction::normalise_weights(&mut weights);
            state.set_weights(&weights).unwrap();
        }
    }
    // The regression is the cycling, which ran the rounds out (600, the
    // 4m + 8 cap, unconverged): every solve above settled. How many rounds
    // that took is reported, not bounded (it depends on the set's history).
    println!("most rounds in a step {} ({} nodes)", worst.0, worst.1);
    assert!(worst.1 > 5, "the press should touch several nodes");
}
