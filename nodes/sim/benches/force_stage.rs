//! Force-stage benchmarks on the dense 1400-disk packing, in a 1-thread rayon pool:
//!
//! * `contact_forces/dense1400`: one call of [`dem_sim::forces::contact_forces`] over the
//!   Verlet list (the engine's internals are private, so the force pass is called directly);
//! * `engine_step/dense1400`: one full [`Engine::step`] at `L = 0`.
//!
//! The packing is `$DEM_BENCH_DATA`, by default `shared/bench/dense1400.data` next to the
//! workspace (`CARGO_MANIFEST_DIR/../../../shared/bench/dense1400.data`); when it is missing
//! the benchmarks are skipped with a message.

use std::hint::black_box;
use std::path::PathBuf;
use std::time::Instant;

use criterion::{Criterion, criterion_group, criterion_main};
use dem_sim::forces::{Body, ForceInputs, contact_forces};
use dem_sim::lammps::{self, MassConvention};
use dem_sim::{Engine, Mat2, SimState, Vec2};

fn data_path() -> PathBuf {
    match std::env::var_os("DEM_BENCH_DATA") {
        Some(p) => PathBuf::from(p),
        None => {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/bench/dense1400.data")
        }
    }
}

/// The packing with the benchmark law (`K_N = K_T = 1e4`, `mu = 0.3`, `zeta = 0.9`,
/// `dt = 5e-4`, skin 0.1), or `None` (with a message) if it cannot be loaded.
fn load() -> Option<SimState> {
    let path = data_path();
    if !path.exists() {
        eprintln!(
            "force_stage: {} not found (set DEM_BENCH_DATA); skipping",
            path.display()
        );
        return None;
    }
    let built =
        lammps::read(&path, MassConvention::LammpsFile).and_then(|p| p.benchmark_state(5e-4));
    match built {
        Ok(state) => Some(state),
        Err(e) => {
            eprintln!("force_stage: cannot load {}: {e}; skipping", path.display());
            None
        }
    }
}

fn benches(c: &mut Criterion) {
    let Some(mut state) = load() else {
        return;
    };
    let pool = match rayon::ThreadPoolBuilder::new().num_threads(1).build() {
        Ok(pool) => pool,
        Err(e) => {
            eprintln!("force_stage: cannot start a 1-thread pool: {e}; skipping");
            return;
        }
    };
    // force stage alone
    if let Err(e) = state.neighbors.rebuild(&mut state.particles, &state.cell) {
        eprintln!("force_stage: neighbour list: {e}; skipping");
        return;
    }
    let n = state.particles.len();
    let mut probe = state.clone();
    let bodies = Body::collect(&probe.particles, &probe.cell.h);
    let mut force_on_j = vec![Vec2::zeros(); probe.neighbors.pairs.len()];
    // `Criterion` cannot enter the pool, so each batch of iterations runs inside it
    c.bench_function(&format!("contact_forces/dense{n}"), |b| {
        b.iter_custom(|iters| {
            pool.install(|| {
                let nl = &mut probe.neighbors;
                let inputs = ForceInputs {
                    law: &probe.law,
                    bodies: &bodies,
                    h: &probe.cell.h,
                    l: &probe.cell.l,
                    dt: probe.dt,
                };
                let start = Instant::now();
                for _ in 0..iters {
                    black_box(contact_forces(
                        &inputs,
                        &probe.particles,
                        &nl.pairs,
                        &mut nl.ut,
                        &mut nl.fnorm,
                        &mut nl.ftan,
                        &mut force_on_j,
                    ));
                }
                start.elapsed()
            })
        })
    });

    // full time step
    let mut engine = Engine::new();
    if let Err(e) = pool.install(|| engine.ensure_ready(&mut state)) {
        eprintln!("force_stage: first force evaluation: {e}; skipping the step bench");
        return;
    }
    let l = Mat2::zeros();
    c.bench_function(&format!("engine_step/dense{n}"), |b| {
        b.iter_custom(|iters| {
            pool.install(|| {
                let start = Instant::now();
                for _ in 0..iters {
                    if let Err(e) = engine.step(&mut state, &l) {
                        panic!("engine step failed during the benchmark: {e}");
                    }
                }
                start.elapsed()
            })
        })
    });
}

criterion_group!(force_stage, benches);
criterion_main!(force_stage);
