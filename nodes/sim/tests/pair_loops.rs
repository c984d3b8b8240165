//! The pair loops of the force pass ([`PairLoop`]: the scalar reference and the batched AVX2
//! loop, where the CPU has AVX2) give bit-identical pair outputs
//! (`u_T`, `F_N`, `F_T`), per-disk sums and worst overlaps, on the committed A4 packing with
//! spins, velocities, a velocity gradient and stretched tangential histories that make contacts
//! slip, for every contact law the engine specialises (frictional or not, damped or not,
//! global or per-pair dashpot), with NaN geometry and with tied worst overlaps; and every loop,
//! run as the inner steps of a run run it (adding into slots, storing no pair forces), gives
//! the same `u_T`, sums and worst overlap.

mod common;

use common::*;
use dem_sim::forces::{
    Accumulated, Body, ForceInputs, LANES, PairLoop, WorstOverlap, contact_forces_accumulate_with,
    contact_forces_add_by_slot,
};
use dem_sim::{ContactLaw, DampingModel, Engine, Mat2, SimState};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The fixture with its Verlet list built, perturbed: random velocities and spins, and every
/// third history stretched beyond the Coulomb bound, so that sticking and slipping contacts,
/// pairs apart and the tail after the last full batch all occur.
fn perturbed_state() -> SimState {
    let mut state = a4_lab().sim;
    Engine::new()
        .ensure_ready(&mut state)
        .expect("fixture is ready");
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let p = &mut state.particles;
    for k in 0..p.len() {
        p.v[k].x += rng.random_range(-1e-2..1e-2);
        p.v[k].y += rng.random_range(-1e-2..1e-2);
        p.omega[k] += rng.random_range(-1e-2..1e-2);
    }
    for (k, u) in state.neighbors.ut.iter_mut().enumerate() {
        if k % 3 == 0 {
            *u += rng.random_range(-1e-2..1e-2);
        }
    }
    state.cell.l = Mat2::new(1e-3, 2e-4, -3e-4, -1e-3);
    state
}

/// The outputs of one force pass.
struct Pass {
    ut: Vec<f64>,
    fnorm: Vec<f64>,
    ftan: Vec<f64>,
    acc: Vec<Accumulated>,
    worst: WorstOverlap,
}

/// The force pass's inputs: `bodies` of `state` under `law`.
fn inputs<'a>(state: &'a SimState, bodies: &'a [Body], law: &'a ContactLaw) -> ForceInputs<'a> {
    ForceInputs {
        law,
        bodies,
        h: &state.cell.h,
        l: &state.cell.l,
        dt: state.dt,
    }
}

/// One force pass of `law` with the pair loop `which` over the first `m` of the state's pairs
/// and `bodies`.
fn run(which: PairLoop, state: &SimState, bodies: &[Body], law: &ContactLaw, m: usize) -> Pass {
    let n = &state.neighbors;
    let (mut ut, mut fnorm, mut ftan) = (
        n.ut[..m].to_vec(),
        n.fnorm[..m].to_vec(),
        n.ftan[..m].to_vec(),
    );
    let mut acc = vec![Accumulated::default(); state.particles.len()];
    let inp = inputs(state, bodies, law);
    let worst = contact_forces_accumulate_with(
        which,
        &inp,
        &state.particles,
        &n.pairs[..m],
        &mut ut,
        &mut fnorm,
        &mut ftan,
        &mut acc,
    );
    Pass {
        ut,
        fnorm,
        ftan,
        acc,
        worst,
    }
}

/// [`run`] as the inner steps of `Engine::run` evaluate the pairs: through the slot pass (each
/// pair's slots its disks, so that the sums are per disk as in [`run`]), storing no pair
/// forces. Returns `u_T`, the sums and the worst overlap.
fn run_unstored(
    which: PairLoop,
    state: &SimState,
    bodies: &[Body],
    law: &ContactLaw,
    m: usize,
) -> (Vec<f64>, Vec<Accumulated>, WorstOverlap) {
    let n = &state.neighbors;
    let mut ut = n.ut[..m].to_vec();
    let slots: Vec<[u32; 2]> = n.pairs[..m].iter().map(|p| [p.i, p.j]).collect();
    let mut acc = vec![Accumulated::default(); state.particles.len()];
    let inp = inputs(state, bodies, law);
    let worst = contact_forces_add_by_slot(
        which,
        &inp,
        &state.particles,
        &n.pairs[..m],
        &slots,
        &mut ut,
        None,
        &mut acc,
    );
    (ut, acc, worst)
}

/// Bits of a slice of doubles.
fn bits(x: &[f64]) -> Vec<u64> {
    x.iter().map(|v| v.to_bits()).collect()
}

/// Bits of the per-disk sums.
fn acc_bits(acc: &[Accumulated]) -> Vec<[u64; 3]> {
    acc.iter()
        .map(|a| [a.force.x.to_bits(), a.force.y.to_bits(), a.ft_sum.to_bits()])
        .collect()
}

/// Asserts that every available pair loop reproduces the scalar pass bit for bit, over the
/// whole list and over shorter prefixes (every length modulo [`LANES`], so that the scalar
/// tail after the last full batch is covered); returns the scalar pass over the whole list.
fn assert_loops_agree(state: &SimState, bodies: &[Body], law: &ContactLaw, what: &str) -> Pass {
    let all = state.neighbors.pairs.len();
    for m in (all - LANES + 1..all).rev() {
        compare(state, bodies, law, m, what);
    }
    compare(state, bodies, law, all, what)
}

/// [`assert_loops_agree`] over the first `m` pairs.
fn compare(state: &SimState, bodies: &[Body], law: &ContactLaw, m: usize, what: &str) -> Pass {
    let reference = run(PairLoop::Scalar, state, bodies, law, m);
    for which in PairLoop::ALL.into_iter().filter(|w| w.is_available()) {
        let (ut, acc, worst) = run_unstored(which, state, bodies, law, m);
        assert_eq!(
            bits(&ut),
            bits(&reference.ut),
            "{what}: {which:?} unstored u_T"
        );
        assert_eq!(
            acc_bits(&acc),
            acc_bits(&reference.acc),
            "{what}: {which:?} unstored sums"
        );
        assert_eq!(
            (worst.ratio.to_bits(), worst.pair),
            (reference.worst.ratio.to_bits(), reference.worst.pair),
            "{what}: {which:?} unstored worst overlap"
        );
    }
    for which in [PairLoop::BatchedAvx2, PairLoop::BatchedAvx512Vl] {
        if !which.is_available() {
            eprintln!("{what}: {which:?} not available on this CPU, not compared");
            continue;
        }
        let got = run(which, state, bodies, law, m);
        assert_eq!(bits(&got.ut), bits(&reference.ut), "{what}: {which:?} u_T");
        assert_eq!(
            bits(&got.fnorm),
            bits(&reference.fnorm),
            "{what}: {which:?} F_N"
        );
        assert_eq!(
            bits(&got.ftan),
            bits(&reference.ftan),
            "{what}: {which:?} F_T"
        );
        assert_eq!(
            acc_bits(&got.acc),
            acc_bits(&reference.acc),
            "{what}: {which:?} sums"
        );
        assert_eq!(
            (got.worst.ratio.to_bits(), got.worst.pair),
            (reference.worst.ratio.to_bits(), reference.worst.pair),
            "{what}: {which:?} worst overlap"
        );
    }
    reference
}

#[test]
fn pair_loops_are_bit_identical_on_a_real_packing() {
    let state = perturbed_state();
    let bodies = Body::collect(&state.particles, &state.cell.h);
    let pairs = state.neighbors.pairs.len();
    assert!(pairs > 2 * LANES, "{pairs} pairs make several batches");
    let base = state.law;
    let per_pair = ContactLaw {
        damping: DampingModel::PerPairReducedMass,
        ..base
    };
    let laws = [
        ("frictional, damped", base),
        ("frictional, undamped", ContactLaw { zeta: 0.0, ..base }),
        ("frictional, per-pair dashpot", per_pair),
        ("frictionless, damped", ContactLaw { mu: 0.0, ..base }),
        (
            "frictionless, undamped",
            ContactLaw {
                mu: 0.0,
                zeta: 0.0,
                ..base
            },
        ),
        (
            "frictionless, per-pair dashpot",
            ContactLaw {
                mu: 0.0,
                ..per_pair
            },
        ),
    ];
    for (what, law) in laws {
        let out = assert_loops_agree(&state, &bodies, &law, what);
        let touching = out.fnorm.iter().filter(|f| **f > 0.0).count();
        assert!(
            touching > 0 && touching < pairs,
            "{what}: {touching} of {pairs} touch"
        );
        if law.mu > 0.0 {
            let slipping = out
                .fnorm
                .iter()
                .zip(&out.ftan)
                .filter(|(n, t)| **n > 0.0 && t.abs() >= law.mu * **n * (1.0 - 1e-12))
                .count();
            let sticking = out
                .fnorm
                .iter()
                .zip(&out.ftan)
                .filter(|(n, t)| **n > 0.0 && t.abs() < law.mu * **n * 0.99)
                .count();
            assert!(
                slipping > 0 && sticking > 0,
                "{what}: {slipping} slip, {sticking} stick"
            );
        } else {
            assert!(
                out.ut.iter().all(|u| u.to_bits() == 0),
                "{what}: history cleared"
            );
        }
    }
}

#[test]
fn pair_loops_agree_on_nan_geometry() {
    let state = perturbed_state();
    let mut bodies = Body::collect(&state.particles, &state.cell.h);
    // a disk in the middle of the list, so that its pairs fall into full batches
    let bad = state.neighbors.pairs[state.neighbors.pairs.len() / 2].j as usize;
    bodies[bad].r.x = f64::NAN;
    for law in [
        state.law,
        ContactLaw {
            mu: 0.0,
            ..state.law
        },
    ] {
        let out = assert_loops_agree(&state, &bodies, &law, "NaN position");
        assert_eq!(
            out.worst.ratio,
            f64::INFINITY,
            "NaN geometry is reported as infinite"
        );
    }
}

#[test]
fn pair_loops_report_the_first_of_tied_worst_overlaps() {
    let state = perturbed_state();
    let mut bodies = Body::collect(&state.particles, &state.cell.h);
    let pairs = &state.neighbors.pairs;
    // three interior pairs of distinct disks: `first` in the last lane of its batch, `lower`
    // in the first lane of a later batch, `same` in the first one's lane two batches on
    let interior = |k: usize| pairs[k].n1 == 0 && pairs[k].n2 == 0;
    let first = (0..pairs.len() / 2)
        .find(|&k| k % LANES == LANES - 1 && interior(k))
        .expect("an interior pair in the last lane");
    let disjoint = |k: usize, taken: &[usize]| {
        let p = pairs[k];
        taken.iter().all(|&t| {
            ![pairs[t].i, pairs[t].j]
                .iter()
                .any(|d| *d == p.i || *d == p.j)
        })
    };
    let same = (first + 2 * LANES..pairs.len())
        .step_by(LANES)
        .find(|&k| interior(k) && disjoint(k, &[first]))
        .expect("an interior pair in the same lane");
    let lower = (first + 1..pairs.len())
        .find(|&k| k % LANES == 0 && k != same && interior(k) && disjoint(k, &[first, same]))
        .expect("an interior pair in the first lane");
    // the same exact overlap (radius 0.5, centres 0.5 apart: ratio 0.5) far from the packing
    for (n, &k) in [first, lower, same].iter().enumerate() {
        let p = pairs[k];
        for (d, x) in [(p.i, 0.0), (p.j, 0.5)] {
            let b = &mut bodies[d as usize];
            b.r.x = 1024.0 + 8.0 * n as f64 + x;
            b.r.y = 1024.0;
            b.radius = 0.5;
            b.inv_diameter = 1.0;
        }
    }
    for law in [
        state.law,
        ContactLaw {
            mu: 0.0,
            ..state.law
        },
    ] {
        let out = assert_loops_agree(&state, &bodies, &law, "tied overlaps");
        assert_eq!(out.worst.ratio, 0.5, "the three tied pairs are the worst");
        assert_eq!(
            out.worst.pair, first,
            "the first of the tied pairs is reported"
        );
    }
}

#[test]
fn every_pair_loop_refuses_a_pair_whose_disk_has_no_body() {
    // the vector loops read the bodies without bounds checks, after checking every pair's
    // indices once per pass: a pair naming a disk beyond the bodies must stop the pass, in a
    // the first and in the last pair, never read past the slice
    let mut state = perturbed_state();
    let law = state.law;
    let bodies = Body::collect(&state.particles, &state.cell.h);
    let n = bodies.len() as u32;
    for k in [0, state.neighbors.pairs.len() - 1] {
        let saved = state.neighbors.pairs[k];
        state.neighbors.pairs[k].j = n;
        for which in PairLoop::ALL.into_iter().filter(|w| w.is_available()) {
            let all = state.neighbors.pairs.len();
            let outcome = std::panic::catch_unwind(|| run(which, &state, &bodies, &law, all));
            assert!(outcome.is_err(), "{which:?} accepted disk {n} at pair {k}");
        }
        state.neighbors.pairs[k] = saved;
    }
}
