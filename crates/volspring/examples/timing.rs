//! Where a real-time step's time goes, next to what this core streams:
//! `cargo run --release -p volspring --example timing [subdivisions] [dt]`.
//! The icosphere of radius 5 cm with its lowest tenth held, Scheme B,
//! E = 3 kPa, ν = 0.45, 0.5 kg, gravity, dt = 1/60 s by default.
//! Medians of rounds that alternate the stages (the machine is shared).
use std::time::Instant;
use volspring::linear::{BlockMatrix, Cholesky};
use volspring::*;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let subdivisions: usize = std::env::args().nth(1).map_or(6, |s| s.parse().expect("subdivisions: an integer"));
    let dt: f64 = std::env::args().nth(2).map_or(1.0 / 60.0, |s| s.parse().expect("dt: a number of seconds"));
    let mesh = shapes::icosphere(subdivisions, 0.05);
    let zmin = mesh.vertices.iter().map(|v| v.z).fold(f64::INFINITY, f64::min);
    let fixed: Vec<[bool; 3]> = mesh.vertices.iter().map(|v| [v.z < zmin + 0.01; 3]).collect();
    let options = ModelOptions { fixed, gravity: Vec3::new(0.0, 0.0, -9.81), ..Default::default() };
    let model = Model::new(mesh, Material::new(3000.0, 0.45, 0.5).unwrap(), options).unwrap();
    let n = model.n_nodes();
    let settings = ImplicitSettings::realtime();
    let mut st = State::new(&model).unwrap();
    for _ in 0..3 {
        step_implicit(&model, &mut st, dt, &settings).unwrap();
    }
    // A factor of the step's pattern, for the solve alone.
    let mut matrix = BlockMatrix::new(&model.coupled_nodes(), &model.fixed_dof);
    forces::stiffness_blocks(&model, model.rest_positions(), &vec![1.0; n], true, |i, j, b| matrix.add_block(i, j, b));
    for (i, &m) in model.node_mass.iter().enumerate() {
        matrix.add_diagonal(i, m / (dt * dt));
    }
    matrix.apply_fixed();
    let mut cholesky = Cholesky::new(&matrix, model.rest_positions()).unwrap();
    cholesky.factor(&matrix, true).unwrap();
    let entries = cholesky.factor_nnz();
    let stream: Vec<f32> = (0..entries).map(|k| (k % 7) as f32).collect();
    let mut b: Vec<f64> = (0..3 * n).map(|d| ((d * 7919) % 13) as f64 - 6.0).collect();
    let (mut f, mut g) = (vec![Vec3::zeros(); n], vec![Vec3::zeros(); n]);
    let time = |reps: usize, run: &mut dyn FnMut()| {
        let t = Instant::now();
        for _ in 0..reps {
            run();
        }
        t.elapsed().as_secs_f64() / reps as f64
    };
    let (mut steps, mut solves, mut streams, mut forces_t, mut volumes) = (vec![], vec![], vec![], vec![], vec![]);
    let reps = (400_000 / n).clamp(5, 200);
    let mut sink = 0.0f32;
    for _ in 0..15 {
        steps.push(time(reps, &mut || step_implicit(&model, &mut st, dt, &settings).unwrap()));
        solves.push(time(reps, &mut || cholesky.solve(&mut b)));
        // Both passes' worth of the factor's bytes, forward then back.
        streams.push(time(reps, &mut || {
            let sum = |c: &[f32]| {
                let mut lanes = [0.0f32; 8];
                for x in c.chunks_exact(8) {
                    for k in 0..8 {
                        lanes[k] += x[k];
                    }
                }
                lanes.iter().sum::<f32>()
            };
            sink += stream.chunks(4096).map(sum).sum::<f32>();
            sink += stream.chunks(4096).rev().map(sum).sum::<f32>();
        }));
        forces_t.push(time(reps, &mut || {
            forces::internal_forces(&model, &st.positions, &st.velocities, &st.weights, &mut f, &mut g);
        }));
        volumes.push(time(reps, &mut || {
            sink += geometry::enclosed_volume(&st.positions, &model.mesh.triangles) as f32;
        }));
    }
    let (step, solve, stream_t, force, volume) = (median(steps), median(solves), median(streams), median(forces_t), median(volumes));
    let ms = |s: f64| s * 1e3;
    println!("icosphere {subdivisions}: {n} nodes, factor {:.2}M entries, dt = {dt:.4} s", entries as f64 / 1e6);
    println!("  step   {:7.3} ms ({:.1} Hz)", ms(step), 1.0 / step);
    println!("  solve  {:7.3} ms ({:.0}% of the step; streaming its bytes twice takes {:.3} ms = {:.1} GB/s)", ms(solve), 100.0 * solve / step, ms(stream_t), 8.0 * entries as f64 / stream_t / 1e9);
    println!("  forces {:7.3} ms ({:.0} ns a node), volume {:.3} ms, the rest {:.3} ms", ms(force), force / n as f64 * 1e9, ms(volume), ms(step - solve - force - volume));
    if sink == 1.2345 {
        println!();
    }
}
