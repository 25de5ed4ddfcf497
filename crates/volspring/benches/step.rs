//! Implicit steps per second on one thread (issue: engine benchmark).
//! `cargo bench -p volspring`; the breast case lives in `volspring bench`.
use criterion::{criterion_group, criterion_main, Criterion};
use volspring::*;

fn cube_model(n: usize) -> Model {
    let mesh = shapes::cube(n, 0.1);
    let fixed: Vec<[bool; 3]> = mesh.vertices.iter().map(|v| [v.z < -0.0499; 3]).collect();
    let options = ModelOptions { fixed, gravity: Vec3::new(0.0, 0.0, -9.81), ..Default::default() };
    Model::new(mesh, Material::new(3000.0, 0.45, 0.5).unwrap(), options).unwrap()
}

fn bench_steps(c: &mut Criterion) {
    let mut group = c.benchmark_group("implicit_step_dt1ms");
    group.sample_size(20);
    for n in [20usize, 40] {
        let model = cube_model(n);
        for (label, linear) in [
            ("direct", LinearSolver::Direct),
            ("direct_single", LinearSolver::DirectSingle),
            ("cg", LinearSolver::ConjugateGradient { tolerance: 1e-6, max_iterations: 300 }),
        ] {
            let settings = ImplicitSettings { linear, ..ImplicitSettings::realtime() };
            let mut state = State::new(&model).unwrap();
            step_implicit(&model, &mut state, 1e-3, &settings).unwrap();
            group.bench_function(format!("cube_n{n}_{}nodes_{label}", model.n_nodes()), |b| {
                b.iter(|| step_implicit(&model, &mut state, 1e-3, &settings).unwrap())
            });
        }
    }
    group.finish();
}

/// One real-time solve (single precision, the real-time default) of the
/// frozen step matrix under each fill-reducing order, same process (§8.3).
fn bench_ordering(c: &mut Criterion) {
    use volspring::linear::{BlockMatrix, Cholesky, FillOrdering};
    let mut group = c.benchmark_group("solve_by_fill_order");
    group.sample_size(20);
    for (label, mesh) in [("icosphere5", shapes::icosphere(5, 0.05)), ("icosphere6", shapes::icosphere(6, 0.05))] {
        let n = mesh.vertices.len();
        let zmin = mesh.vertices.iter().map(|v| v.z).fold(f64::MAX, f64::min);
        let fixed: Vec<[bool; 3]> = mesh.vertices.iter().map(|v| [v.z < zmin + 0.01; 3]).collect();
        let positions = mesh.vertices.clone();
        let options = ModelOptions { fixed, ..Default::default() };
        let model = Model::new(mesh, Material::new(3000.0, 0.45, 0.5).unwrap(), options).unwrap();
        // the step matrix of §8.1 at rest for dt = 1/64 s
        let mut matrix = BlockMatrix::new(&model.coupled_nodes(), &model.fixed_dof);
        volspring::forces::stiffness_blocks(&model, model.rest_positions(), &vec![1.0; n], true, |i, j, b| matrix.add_block(i, j, b));
        for (i, &m) in model.node_mass.iter().enumerate() {
            matrix.add_diagonal(i, m * 64.0 * 64.0);
        }
        matrix.apply_fixed();
        for (order_label, ordering) in [("minimum_degree", FillOrdering::MinimumDegree), ("nested_dissection", FillOrdering::NestedDissection)] {
            let mut chol = Cholesky::with_ordering(&matrix, &positions, ordering).unwrap();
            chol.factor(&matrix, true).unwrap();
            let mut b: Vec<f64> = (0..3 * n).map(|d| ((d * 7919) % 13) as f64 - 6.0).collect();
            group.bench_function(format!("{label}_{n}nodes_{order_label}_{}M", chol.factor_nnz() / 1_000_000), |bench| {
                bench.iter(|| chol.solve(&mut b))
            });
        }
    }
    group.finish();
}

criterion_group!(benches, bench_steps, bench_ordering);
criterion_main!(benches);
