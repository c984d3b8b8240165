//! Invariants on a dense, deforming packing with sliding contacts and several neighbour-list
//! rebuilds: 1 thread, 2 threads and a thread team of 2 or 3 give bit-identical states; checkpoint -> restore ->
//! continue gives the same state as an uninterrupted run; Love-Weber equals the boundary stress
//! in equilibrium.

mod common;

use common::*;
use dem_servo::Targets;
use dem_sim::checkpoint;
use dem_sim::forces::PairLoop;
use dem_sim::programme::{LAB_CHECKPOINT, Lab};
use dem_sim::stress::{StressKind, stress_tensor};

/// The A4 fixture tiled 2x2 (1600 disks: more than one parallel chunk of disks and pairs),
/// under fast biaxial compression with a small skin so that the list is rebuilt often.
fn deforming_lab() -> Lab {
    deforming_lab_numbered(false)
}

/// [`deforming_lab`], with the disks renumbered in space order if `in_space_order` (the
/// fixture's are in the order of its random placement).
fn deforming_lab_numbered(in_space_order: bool) -> Lab {
    let fixture = a4_lab();
    let (mut p, c) = dem_sim::tiling::tile(&fixture.sim.particles, &fixture.sim.cell, 2).unwrap();
    if in_space_order {
        let order = dem_sim::space_order::default_strip_order(&p, &c).unwrap();
        p = p.renumbered(&order).unwrap();
    }
    let sim = dem_sim::SimState::new(p, c, fixture.sim.law, fixture.sim.dt, 0.01).unwrap();
    let t0 = fixture.scale.time_unit();
    let mut lab = Lab::new(
        sim,
        fixture.servo.clone(),
        Targets::biaxial(1.0, 2e-2 / t0),
        5,
        fixture.scale,
    );
    if let dem_servo::ServoLaw::ProportionalIntegral(l) = &mut lab.servo {
        l.max_rate = 5e-2 / t0;
    }
    lab
}

fn run(lab: &mut Lab, periods: usize) {
    for _ in 0..periods {
        lab.control_step().unwrap();
    }
}

#[test]
fn one_and_two_threads_give_bit_identical_states() {
    let a = with_threads(1, || {
        let mut lab = deforming_lab();
        run(&mut lab, 300);
        lab
    });
    let b = with_threads(2, || {
        let mut lab = deforming_lab();
        run(&mut lab, 300);
        lab
    });
    let sliding = a
        .sim
        .neighbors
        .fnorm
        .iter()
        .zip(&a.sim.neighbors.ftan)
        .filter(|(n, t)| **n > 0.0 && t.abs() >= a.sim.law.mu * **n * (1.0 - 1e-12))
        .count();
    assert!(
        a.sim.particles.len() > dem_sim::engine::PARTICLE_CHUNK,
        "needs several chunks"
    );
    assert!(
        a.sim.neighbors.pairs.len() > dem_sim::forces::PAIR_CHUNK,
        "needs several chunks"
    );
    assert!(
        a.sim.neighbors.builds >= 3,
        "only {} neighbour-list builds",
        a.sim.neighbors.builds
    );
    assert!(sliding >= 10, "only {sliding} sliding contacts");
    assert_eq!(checkpoint::digest(&a), checkpoint::digest(&b));
}

/// With 16 force blocks (each a buffer of only the disks it touches) the bits are again the
/// same for 1 thread and teams of 2 and 3; they differ from 2 blocks only in the last bits of
/// the sums (checked on the forces of one pass), and a checkpoint keeps the count.
#[test]
fn sixteen_force_blocks_give_the_same_bits_for_any_team() {
    let blocked = |threads: usize| {
        let mut lab = deforming_lab();
        lab.sim.neighbors.set_force_blocks_count(16).unwrap();
        if threads > 1 {
            lab.engine_mut().use_team(threads).unwrap();
        }
        run(&mut lab, 300);
        lab
    };
    let one = with_threads(1, || blocked(1));
    assert!(one.sim.neighbors.builds >= 3);
    assert_eq!(one.sim.neighbors.force_blocks_count(), 16);
    for threads in [2, 3] {
        assert_eq!(
            checkpoint::digest(&one),
            checkpoint::digest(&blocked(threads)),
            "team of {threads}"
        );
    }
    // the same state's forces with 2 and 16 blocks: equal but for rounding
    let forces = |blocks: usize| {
        let mut sim = one.sim.clone();
        sim.neighbors.set_force_blocks_count(blocks).unwrap();
        sim.forces_current = false;
        let mut e = dem_sim::Engine::new();
        e.ensure_ready(&mut sim).unwrap();
        sim.particles.force.clone()
    };
    let (f2, f16) = (forces(2), forces(16));
    let scale = f2.iter().map(|f| f.norm()).fold(0.0, f64::max);
    let worst = f2
        .iter()
        .zip(&f16)
        .map(|(a, b)| (a - b).norm())
        .fold(0.0, f64::max);
    assert!(scale > 0.0 && worst <= 1e-12 * scale, "{worst} of {scale}");
    assert!(
        f2 != f16,
        "the block counts should differ in some last bits"
    );
    // saved and read back, the state keeps its count
    let text = serde_json::to_string(&one.sim).unwrap();
    let back: dem_sim::SimState = serde_json::from_str(&text).unwrap();
    assert_eq!(back.neighbors.force_blocks_count(), 16);
}

/// A team of 2 or 3 gives the bits of one thread, with the inner steps of its runs as the
/// default chooses them (two passes on a team, one sweep over the force blocks on one thread)
/// and with each forced either way (`Engine::sweep`).
#[test]
fn a_thread_team_gives_the_same_bits_as_the_pool() {
    let pooled = |sweep: Option<bool>| {
        with_threads(1, || {
            let mut lab = deforming_lab();
            lab.engine_mut().sweep = sweep;
            run(&mut lab, 300);
            lab
        })
    };
    let reference = pooled(None);
    assert_eq!(
        checkpoint::digest(&pooled(Some(false))),
        checkpoint::digest(&reference),
        "one thread, two passes"
    );
    for (threads, sweep) in [2, 3]
        .into_iter()
        .flat_map(|t| [None, Some(true), Some(false)].map(|s| (t, s)))
    {
        let teamed = {
            let mut lab = deforming_lab();
            lab.engine_mut().use_team(threads).unwrap();
            lab.engine_mut().sweep = sweep;
            assert_eq!(lab.engine_mut().team_threads(), threads);
            run(&mut lab, 300);
            lab
        };
        assert!(teamed.sim.neighbors.builds >= 3);
        assert_eq!(
            checkpoint::digest(&reference),
            checkpoint::digest(&teamed),
            "team of {threads}, sweep {sweep:?}"
        );
    }
}

/// On the packing numbered in space order, with 16 force blocks, teams of 2, 3 and 4 give
/// the bits of one thread whichever way the inner steps run: each range waits for every block
/// that touches its disks and is run by the thread that ran its own block, each share but the
/// last with its last two blocks swapped. The default runs the inner steps of a team of 2 as one sweep
/// there (3 or 4 of the 16 ranges wait for the other thread), and on the fixture's own
/// (random) numbering as two passes.
#[test]
fn space_ordered_teams_sweep_and_give_the_bits_of_one_thread() {
    let lab = |in_space_order: bool, team: usize, sweep: Option<bool>| {
        let mut lab = deforming_lab_numbered(in_space_order);
        lab.sim.neighbors.set_force_blocks_count(16).unwrap();
        if team > 1 {
            lab.engine_mut().use_team(team).unwrap();
        }
        lab.engine_mut().sweep = sweep;
        lab
    };
    let reference = with_threads(1, || {
        let mut one = lab(true, 1, None);
        run(&mut one, 300);
        one
    });
    assert!(reference.sim.neighbors.builds >= 3);
    for team in [2, 3, 4] {
        for sweep in [None, Some(true), Some(false)] {
            let mut teamed = lab(true, team, sweep);
            run(&mut teamed, 300);
            assert_eq!(
                checkpoint::digest(&reference),
                checkpoint::digest(&teamed),
                "team of {team}, sweep {sweep:?}"
            );
            if sweep.is_none() && team == 2 {
                let mut sim = teamed.sim.clone();
                assert!(
                    teamed.engine_mut().sweeps_inner_steps(&mut sim),
                    "team of {team}: the default sweeps"
                );
            }
        }
    }
    let mut random = lab(false, 2, None);
    run(&mut random, 2);
    let mut sim = random.sim.clone();
    assert!(
        !random.engine_mut().sweeps_inner_steps(&mut sim),
        "randomly numbered: two passes"
    );
}

#[test]
fn restart_from_checkpoint_continues_bit_identically() {
    let mut straight = deforming_lab();
    run(&mut straight, 300);
    let mut first = deforming_lab();
    run(&mut first, 120);
    let text = checkpoint::to_string(&first, LAB_CHECKPOINT).unwrap();
    drop(first);
    let mut restored: Lab = checkpoint::from_str(&text, LAB_CHECKPOINT, "memory".as_ref()).unwrap();
    // forking: two copies of one checkpoint evolve identically
    let mut fork = restored.clone();
    run(&mut restored, 180);
    run(&mut fork, 180);
    assert!(straight.sim.neighbors.builds >= 3);
    assert_eq!(checkpoint::digest(&straight), checkpoint::digest(&restored));
    assert_eq!(checkpoint::digest(&fork), checkpoint::digest(&restored));
}

#[test]
fn corrupt_or_foreign_checkpoints_are_refused() {
    let lab = a4_lab();
    let text = checkpoint::to_string(&lab.sim, "sim_state").unwrap();
    let err = checkpoint::from_str::<Lab>(&text, LAB_CHECKPOINT, "x".as_ref()).unwrap_err();
    assert!(err.to_string().contains("expected a `lab`"), "{err}");
    let tampered = text.replacen("\"step\":", "\"step\":1", 1);
    let err = checkpoint::from_str::<dem_sim::SimState>(&tampered, "sim_state", "x".as_ref())
        .unwrap_err();
    assert!(err.to_string().contains("checksum mismatch"), "{err}");
}

#[test]
fn love_weber_equals_boundary_stress_in_equilibrium() {
    let mut lab = a4_lab();
    let eq = lab.equilibrium().unwrap();
    assert!(eq.force <= 1e-4, "fixture not equilibrated: {eq:?}");
    let lw = stress_tensor(&lab.sim, StressKind::LoveWeber);
    let b = stress_tensor(&lab.sim, StressKind::Boundary);
    let diff = (lw - b).abs().max();
    eprintln!("Love-Weber {lw}, boundary {b}, largest difference {diff:e} P");
    assert!((lw[(0, 0)] - 1.0).abs() < 1e-3 && (lw[(1, 1)] - 1.0).abs() < 1e-3);
    // net forces <= 1e-4 P d per disk: the two estimates agree to ~1e-5 P
    assert!(
        diff < 2e-5,
        "Love-Weber and boundary stress differ by {diff:e} P"
    );
    // out of equilibrium they do not: a sudden strain of the packing
    let mut shaken = lab.clone();
    shaken
        .sim
        .particles
        .v
        .iter_mut()
        .enumerate()
        .for_each(|(k, v)| v.x += 1e-3 * ((k % 7) as f64 - 3.0));
    let l = dem_sim::Mat2::new(0.0, 0.0, 0.0, -0.2);
    let mut engine = dem_sim::Engine::new();
    engine.run(&mut shaken.sim, &l, 50).unwrap();
    let lw = stress_tensor(&shaken.sim, StressKind::LoveWeber);
    let b = stress_tensor(&shaken.sim, StressKind::Boundary);
    assert!(
        (lw - b).abs().max() > 1e-3,
        "the boundary estimate must differ out of equilibrium"
    );
}

#[test]
fn a_fused_run_gives_the_bits_of_single_steps() {
    // fast shear and compression so that the list is rebuilt inside the runs; kinetic checks
    // every 7 steps fall inside the runs of 20
    let l = dem_sim::Mat2::new(-2e-3, 1e-3, 0.0, 2e-3) / deforming_lab().scale.time_unit();
    let engine = || {
        let mut e = dem_sim::Engine::new();
        e.limits.check_every = 7;
        e
    };
    let mut stepped = deforming_lab().sim;
    let mut e = engine();
    for _ in 0..600 {
        e.step(&mut stepped, &l).unwrap();
    }
    for (team, pinned) in [(1, false), (2, false), (2, true)] {
        let mut fused = deforming_lab().sim;
        let mut e = engine();
        if pinned {
            // bound to cores or, where the system refuses, unbound: the same bits either way
            e.use_pinned_team(team).unwrap();
            assert!(e.team().is_some_and(|t| t.is_pinned()));
        } else {
            e.use_team(team).unwrap();
        }
        for k in [1, 20, 19, 2, 7, 14, 137, 400] {
            e.run(&mut fused, &l, k).unwrap();
        }
        assert!(
            fused.neighbors.builds >= 3,
            "only {} builds",
            fused.neighbors.builds
        );
        assert_eq!(fused.step, stepped.step);
        assert_eq!(
            checkpoint::digest(&fused),
            checkpoint::digest(&stepped),
            "team of {team}, pinned {pinned}"
        );
    }
}

/// A run that blows up leaves the same state on one thread (where its inner steps are one
/// sweep over the force blocks), on two (two passes) and on a team of two (two passes, and
/// the sweep), bit for bit, and
/// the state single steps leave, as `Engine::run` documents. Blown up by a time step far above
/// the stability limit:
///
/// * with no overlap limit and no kinetic checks, by the first non-finite disk or a rebuild
///   error, found before a step's force pass: the same step, and every disk's position,
///   velocity, spin and net force, the cell and the tangential history bit for bit;
/// * by the overlap check of an inner step's force pass: reported once that step's pass over
///   the disks is done, so the run's state is one step on (its positions drifted into the
///   next step); the same error, the same tangential history, and the net forces of the
///   failing evaluation, checked against the failing pair forces that single steps store,
///   added up here independently from the positions (and against the previous step's, which
///   the check must tell apart).
///
/// The pair forces of a run's failure are those of the last step that stored them (the run's
/// first evaluation here), or zero if the list was rebuilt since.
#[test]
fn a_fused_run_that_blows_up_leaves_the_state_of_single_steps() {
    let l = dem_sim::Mat2::new(-2e-3, 1e-3, 0.0, 2e-3) / deforming_lab().scale.time_unit();
    for (what, max_overlap, check_every) in [("overlap", 0.1, 100), ("unlimited", f64::INFINITY, 0)]
    {
        let unstable = || {
            let mut sim = deforming_lab().sim;
            sim.dt *= 5.0;
            sim
        };
        let engine = || {
            let mut e = dem_sim::Engine::new();
            e.limits.max_overlap = max_overlap;
            e.limits.check_every = check_every;
            e
        };
        let mut stepped = unstable();
        let mut e = engine();
        let mut previous = stepped.clone();
        let stepped_error = (0..100_000)
            .find_map(|_| {
                previous.clone_from(&stepped);
                e.step(&mut stepped, &l).err()
            })
            .expect("single steps blow up");
        let fused_run = |threads: usize, team: usize, sweep: Option<bool>| {
            with_threads(threads, || {
                let mut fused = unstable();
                let mut e = engine();
                e.use_team(team).expect("a team");
                e.sweep = sweep;
                let error = e
                    .run(&mut fused, &l, 100_000)
                    .expect_err("the run blows up");
                (fused, error.to_string())
            })
        };
        let (fused, fused_error) = fused_run(1, 1, None);
        for (threads, team, sweep) in [(2, 1, None), (1, 2, None), (1, 2, Some(true))] {
            let (other, error) = fused_run(threads, team, sweep);
            let case = format!("{what}: {threads} threads, team of {team}, sweep {sweep:?}");
            assert_eq!(error, fused_error, "{case}");
            assert_eq!(
                checkpoint::digest(&other),
                checkpoint::digest(&fused),
                "{case}"
            );
        }
        eprintln!("{what}: step {}: {stepped_error}", stepped.step);
        assert!(stepped.step > 2, "{what}: blew up at step {}", stepped.step);
        assert_eq!(fused_error, stepped_error.to_string(), "{what}");
        // the pair forces of the run's first evaluation, or zero after a rebuild
        let mut first = unstable();
        engine().ensure_ready(&mut first).expect("a sound start");
        let (fnorm, ftan) = if fused.neighbors.builds == first.neighbors.builds {
            (first.neighbors.fnorm.clone(), first.neighbors.ftan.clone())
        } else {
            let m = fused.neighbors.pairs.len();
            (vec![0.0; m], vec![0.0; m])
        };
        eprintln!(
            "{what}: {} rebuilds in the run",
            fused.neighbors.builds - first.neighbors.builds
        );
        let bits = |x: &[f64]| x.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&fused.neighbors.fnorm), bits(&fnorm), "{what}");
        assert_eq!(bits(&fused.neighbors.ftan), bits(&ftan), "{what}");
        let vector_bits = |x: &[dem_sim::Vec2]| {
            x.iter()
                .map(|v| [v.x.to_bits(), v.y.to_bits()])
                .collect::<Vec<_>>()
        };
        assert_eq!(
            vector_bits(&fused.particles.force),
            vector_bits(&stepped.particles.force),
            "{what}: net forces"
        );
        assert_eq!(
            bits(&fused.particles.torque),
            bits(&stepped.particles.torque),
            "{what}: torques"
        );
        assert_eq!(
            bits(&fused.neighbors.ut),
            bits(&stepped.neighbors.ut),
            "{what}"
        );
        if what == "unlimited" {
            // everything but the pair forces, bit for bit
            let without_pair_forces = |s: &dem_sim::SimState| {
                let mut s = s.clone();
                s.neighbors.fnorm.clear();
                s.neighbors.ftan.clear();
                checkpoint::digest(&s)
            };
            assert_eq!(
                without_pair_forces(&fused),
                without_pair_forces(&stepped),
                "{what}"
            );
            continue;
        }
        // one step on: the failing step done, the next one's first half too
        assert_eq!(fused.step, stepped.step + 1, "{what}");
        assert_ne!(
            vector_bits(&fused.particles.s),
            vector_bits(&stepped.particles.s),
            "{what}: positions drifted on"
        );
        // the net forces of the failing evaluation: its pair forces (stored by the single
        // step) added up per disk, with normals from the positions
        let (force, torque) = net_forces_of_pair_forces(&stepped);
        let scale = force.iter().map(|f| f.norm()).fold(0.0, f64::max);
        let off = |got: &[dem_sim::Vec2]| {
            got.iter()
                .zip(&force)
                .map(|(a, b)| (a - b).norm())
                .fold(0.0, f64::max)
                / scale
        };
        let torque_off = torque
            .iter()
            .zip(&fused.particles.torque)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        eprintln!(
            "{what}: net forces off the failing evaluation's by {:.1e} after the run, {:.1e} after single steps, {:.1e} for the previous step's (of the largest, {scale:.3e}); torques by {torque_off:.1e}",
            off(&fused.particles.force),
            off(&stepped.particles.force),
            off(&previous.particles.force)
        );
        assert!(off(&fused.particles.force) < 1e-9, "{what}");
        assert!(off(&stepped.particles.force) < 1e-9, "{what}");
        assert!(torque_off < 1e-9 * scale, "{what}");
        // the check tells them apart from the previous step's
        assert!(off(&previous.particles.force) > 1e-6, "{what}");
    }
}

/// Net force and torque of every disk from the state's pair forces (`F_N n + F_T t` on `j`,
/// its opposite on `i`, torque `-R F_T` on both), with `n` from the positions `H s`.
fn net_forces_of_pair_forces(state: &dem_sim::SimState) -> (Vec<dem_sim::Vec2>, Vec<f64>) {
    let p = &state.particles;
    let mut force = vec![dem_sim::Vec2::zeros(); p.len()];
    let mut torque = vec![0.0; p.len()];
    for (k, pair) in state.neighbors.pairs.iter().enumerate() {
        let (f_n, f_t) = (state.neighbors.fnorm[k], state.neighbors.ftan[k]);
        if f_n == 0.0 && f_t == 0.0 {
            continue;
        }
        let (i, j) = (pair.i as usize, pair.j as usize);
        let l = state.cell.h * (p.s[j] + pair.shift() - p.s[i]);
        let n = l / l.norm();
        let f = n * f_n + dem_sim::Vec2::new(-n.y, n.x) * f_t;
        force[j] += f;
        force[i] -= f;
        torque[i] -= p.radius[i] * f_t;
        torque[j] -= p.radius[j] * f_t;
    }
    (force, torque)
}

#[test]
fn a_fused_run_gives_the_bits_of_single_steps_when_no_range_is_a_multiple_of_four() {
    // 263 disks: a range of 256 and one of 7, so that the fused pass's scalar tail after its
    // groups of four runs in both; a dense gas with fast velocities collides, with friction
    // and damping, in a cell compressed and sheared
    use dem_sim::{Engine, Mat2, Vec2};
    use rand::{RngExt, SeedableRng};
    let spec = dem_sim::gas::GasSpec {
        particles: 263,
        solid_fraction: 0.55,
        seed: 5,
        ..dem_sim::gas::GasSpec::default()
    };
    let (mut particles, cell) = spec.generate().unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    for (v, w) in particles.v.iter_mut().zip(particles.omega.iter_mut()) {
        *v = Vec2::new(rng.random::<f64>() - 0.5, rng.random::<f64>() - 0.5) * 0.5;
        *w = rng.random::<f64>() - 0.5;
    }
    let kn = 1e3;
    let dt = 0.05 * (particles.min_mass() / kn).sqrt();
    let start = state(particles, cell, law(kn, 0.3, 0.5), dt);
    let l = Mat2::new(-2e-2, 1e-2, 0.0, -2e-2);
    let mut stepped = start.clone();
    let mut e = Engine::new();
    for _ in 0..400 {
        e.step(&mut stepped, &l).unwrap();
    }
    assert!(stepped.neighbors.contacts() > 0, "the gas collides");
    // the scalar loops everywhere (the reference where the CPU lacks AVX2), stepped and run
    let mut scalar = start.clone();
    let mut e = Engine::new();
    e.loops = Some(PairLoop::Scalar);
    for _ in 0..200 {
        e.step(&mut scalar, &l).unwrap();
    }
    e.run(&mut scalar, &l, 200).unwrap();
    assert_eq!(
        checkpoint::digest(&scalar),
        checkpoint::digest(&stepped),
        "scalar loops"
    );
    for (team, loops) in [1, 2]
        .into_iter()
        .flat_map(|team| available_vector_loops().map(move |loops| (team, loops)))
    {
        let mut fused = start.clone();
        let mut e = Engine::new();
        e.loops = Some(loops);
        e.use_team(team).unwrap();
        for k in [3, 20, 77, 300] {
            e.run(&mut fused, &l, k).unwrap();
        }
        assert_eq!(
            checkpoint::digest(&fused),
            checkpoint::digest(&stepped),
            "team of {team}, {loops:?}"
        );
    }
}

/// The vector loops of [`PairLoop`] this CPU runs (a note on stderr for each it lacks).
fn available_vector_loops() -> impl Iterator<Item = PairLoop> + Clone {
    [PairLoop::BatchedAvx2, PairLoop::BatchedAvx512Vl]
        .into_iter()
        .filter(|l| {
            let ok = l.is_available();
            if !ok {
                eprintln!("{l:?} is not available on this CPU: not compared");
            }
            ok
        })
}

#[test]
fn the_scalar_loops_give_the_bits_of_the_vector_ones() {
    // the deforming packing with rebuilds, kinetic checks inside the runs, stepped and run,
    // on one thread and on a team of two: the scalar loops (`Engine::loops`) against each
    // vector pair loop and fused pass the CPU has (AVX2, AVX-512VL)
    let l = dem_sim::Mat2::new(-2e-3, 1e-3, 0.0, 2e-3) / deforming_lab().scale.time_unit();
    let go = |loops: PairLoop, team: usize| {
        let mut s = deforming_lab().sim;
        let mut e = dem_sim::Engine::new();
        e.limits.check_every = 7;
        e.loops = Some(loops);
        e.use_team(team).unwrap();
        for _ in 0..150 {
            e.step(&mut s, &l).unwrap();
        }
        for k in [1, 20, 19, 137, 300] {
            e.run(&mut s, &l, k).unwrap();
        }
        assert!(
            s.neighbors.builds >= 2,
            "only {} builds",
            s.neighbors.builds
        );
        checkpoint::digest(&s)
    };
    let reference = go(PairLoop::Scalar, 1);
    let vector = available_vector_loops().flat_map(|l| [(l, 1), (l, 2)]);
    for (loops, team) in vector.chain([(PairLoop::Scalar, 2)]) {
        assert_eq!(go(loops, team), reference, "{loops:?}, team of {team}");
    }
}
