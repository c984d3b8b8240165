//! The integrator: energy conservation without damping (second order in dt), and a
//! contact-free gas in a deforming cell (no forces; `dv'/dt = -L v'`; `H = exp(L t) H0`).

mod common;

use common::*;
use dem_sim::gas::GasSpec;
use dem_sim::{Cell, Engine, Mat2, Vec2};
use rand::{RngExt, SeedableRng};

/// A frictionless, undamped gas at solid fraction 0.5 with random velocities; returns the
/// largest relative deviation of the total energy over `time` and the number of contacts seen.
fn energy_drift(c: f64, time: f64) -> (f64, usize) {
    let spec = GasSpec {
        particles: 80,
        solid_fraction: 0.5,
        seed: 7,
        ..GasSpec::default()
    };
    let (mut particles, cell) = spec.generate().unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    for v in particles.v.iter_mut() {
        *v = Vec2::new(rng.random::<f64>() - 0.5, rng.random::<f64>() - 0.5) * 0.2;
    }
    let kn = 1e3;
    let dt = c * (particles.min_mass() / kn).sqrt();
    let mut s = state(particles, cell, law(kn, 0.0, 0.0), dt);
    let mut engine = Engine::new();
    engine.ensure_ready(&mut s).unwrap();
    let energy = |s: &dem_sim::SimState| {
        dem_sim::diagnostics::kinetic_energy(&s.particles, None)
            + dem_sim::diagnostics::elastic_energy(s)
    };
    let e0 = energy(&s);
    let mut worst = 0.0f64;
    let mut contacts = 0;
    while s.time < time {
        engine.step(&mut s, &Mat2::zeros()).unwrap();
        worst = worst.max((energy(&s) - e0).abs() / e0);
        contacts = contacts.max(s.neighbors.contacts());
    }
    (worst, contacts)
}

#[test]
fn undamped_gas_conserves_energy_through_collisions() {
    // contacts open and close (the stiffness jumps at h = 0), so the error is not of a clean
    // order; it must be small and fall with dt
    let (e1, contacts) = energy_drift(0.2, 20.0);
    let (e3, _) = energy_drift(0.05, 20.0);
    assert!(
        contacts >= 5,
        "the gas must collide: {contacts} contacts at most"
    );
    assert!(
        e3 < 1e-3 && e3 < 0.25 * e1,
        "energy errors {e1:e} (c = 0.2) {e3:e} (c = 0.05)"
    );
}

/// The dense A4 fixture made frictionless and undamped, with small random velocities that
/// never open a contact: a harmonic network where velocity Verlet is cleanly second order.
fn dense_energy_error(c: f64) -> f64 {
    let lab = a4_lab();
    let mut s = lab.sim;
    s.law.zeta = 0.0;
    s.law.mu = 0.0;
    s.dt = c * (s.particles.min_mass() / s.law.kn).sqrt();
    s.forces_current = false;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    for v in s.particles.v.iter_mut() {
        *v = Vec2::new(rng.random::<f64>() - 0.5, rng.random::<f64>() - 0.5) * 2e-5;
    }
    let mut engine = Engine::new();
    engine.ensure_ready(&mut s).unwrap();
    let energy = |s: &dem_sim::SimState| {
        dem_sim::diagnostics::kinetic_energy(&s.particles, None)
            + dem_sim::diagnostics::elastic_energy(s)
    };
    let ke0 = dem_sim::diagnostics::kinetic_energy(&s.particles, None);
    let contacts0 = s.neighbors.contacts();
    let e0 = energy(&s);
    let mut worst = 0.0f64;
    let t_end = s.time + 2.0;
    while s.time < t_end {
        engine.step(&mut s, &Mat2::zeros()).unwrap();
        worst = worst.max((energy(&s) - e0).abs() / ke0);
    }
    assert_eq!(
        s.neighbors.contacts(),
        contacts0,
        "a contact opened or closed"
    );
    worst
}

#[test]
fn undamped_network_conserves_energy_at_second_order() {
    let errs: Vec<f64> = [0.2, 0.1, 0.05]
        .iter()
        .map(|&c| dense_energy_error(c))
        .collect();
    eprintln!("energy error / kinetic energy at c = 0.2, 0.1, 0.05: {errs:?}");
    assert!(errs[2] < 1e-2, "{errs:?}");
    for w in errs.windows(2) {
        let order = (w[0] / w[1]).log2();
        assert!(
            (1.7..2.4).contains(&order),
            "order of the energy error {order} ({errs:?})"
        );
    }
}

#[test]
fn free_gas_in_a_deforming_cell_follows_the_affine_solution() {
    // disks on a coarse lattice with small velocities never touch
    let cell = Cell::from_matrix(Mat2::new(40.0, 6.0, 0.0, 36.0));
    let mut r = Vec::new();
    for a in 0..6 {
        for b in 0..6 {
            r.push(Vec2::new(
                3.0 + 6.0 * a as f64 + 1.0 * b as f64,
                3.0 + 6.0 * b as f64,
            ));
        }
    }
    let radius = vec![0.5; r.len()];
    let mut particles = disks(&cell, &r, &radius);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    for v in particles.v.iter_mut() {
        *v = Vec2::new(rng.random::<f64>() - 0.5, rng.random::<f64>() - 0.5) * 0.01;
    }
    let v0 = particles.v.clone();
    let h0 = cell.h;
    let dt = 0.01;
    let mut s = state(particles, cell, law(1e4, 0.3, 0.9), dt);
    // stretch, compression and shear; symmetric (the cell does not spin)
    let l = Mat2::new(2e-3, 1.5e-3, 1.5e-3, -3e-3);
    let mut engine = Engine::new();
    let steps = 20_000;
    engine.run(&mut s, &l, steps).unwrap();
    let t = steps as f64 * dt;
    assert_eq!(s.neighbors.contacts(), 0);
    assert!(s.particles.force.iter().all(|f| *f == Vec2::zeros()));
    let decay = (-l * t).exp();
    for (v, v0) in s.particles.v.iter().zip(&v0) {
        let expected = decay * v0;
        assert!(
            (v - expected).norm() < 1e-9 * v0.norm(),
            "v' = {v:?}, expected {expected:?}"
        );
    }
    let h_expected = (l * t).exp() * h0;
    assert!(
        (s.cell.h - h_expected).norm() < 1e-9 * h0.norm(),
        "H = {}, expected {}",
        s.cell.h,
        h_expected
    );
    // the strain of the cell: eps = -sym(F - I); log strain = -sym(L) t
    let f = s.cell.h * h0.try_inverse().unwrap();
    let eps = s.cell.strain();
    assert!(
        (eps[0] + (f[(0, 0)] - 1.0)).abs() < 1e-15
            && (eps[2] + 0.5 * (f[(0, 1)] + f[(1, 0)])).abs() < 1e-15
    );
    assert!(
        (s.cell.log_strain[1] - 3e-3 * t).abs() < 1e-12,
        "{:?}",
        s.cell.log_strain
    );
}
