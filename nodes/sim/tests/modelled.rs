//! What a law does not model costs nothing and changes nothing: a pass with `mu = 0` keeps no
//! tangential history (a later switch to friction starts every contact from `u_T = 0`, as the
//! lubricated preparation expects) and exerts no torque; the specialised loops without
//! friction or without damping are the limits of the general one.

mod common;

use common::*;
use dem_sim::programme::Lab;

fn periods(lab: &mut Lab, n: usize) {
    for _ in 0..n {
        lab.control_step().expect("control step");
    }
}

fn all_zero_bits(x: &[f64]) -> bool {
    x.iter().all(|v| v.to_bits() == 0)
}

#[test]
fn frictionless_passes_keep_no_tangential_history_and_no_torque() {
    let mut lab = a4_lab();
    // the fixture carries history: friction was restored after the lubricated compression
    periods(&mut lab, 5);
    assert!(
        !all_zero_bits(&lab.sim.neighbors.ut),
        "the fixture should carry tangential history"
    );
    assert!(lab.sim.neighbors.contacts() > 0);
    lab.sim.law.set_friction(0.0).unwrap();
    periods(&mut lab, 1);
    // the first frictionless pass clears the history left by friction, and every later one
    // leaves it clear
    assert!(
        all_zero_bits(&lab.sim.neighbors.ut),
        "history survived mu = 0"
    );
    // (the first half kick of the first frictionless step still used the frictional torques)
    let omega: Vec<f64> = lab.sim.particles.omega.clone();
    periods(&mut lab, 30);
    let nl = &lab.sim.neighbors;
    assert!(all_zero_bits(&nl.ut), "a frictionless pass wrote history");
    assert!(
        all_zero_bits(&nl.ftan),
        "a frictionless pass wrote tangential forces"
    );
    assert!(nl.contacts() > 0);
    // (-R * 0.0 is -0.0: compared as numbers)
    assert!(lab.sim.particles.torque.iter().all(|t| *t == 0.0));
    // no torque: spins do not change at all
    assert_eq!(
        omega
            .iter()
            .zip(&lab.sim.particles.omega)
            .filter(|(a, b)| a.to_bits() != b.to_bits())
            .count(),
        0,
        "spins changed without friction"
    );

    // friction restored: the same as a state whose history was cleared by hand
    let mut by_hand = lab.clone();
    by_hand.sim.neighbors.ut.iter_mut().for_each(|u| *u = 0.0);
    lab.sim.law.set_friction(0.3).unwrap();
    by_hand.sim.law.set_friction(0.3).unwrap();
    periods(&mut lab, 20);
    periods(&mut by_hand, 20);
    assert_eq!(
        dem_sim::checkpoint::digest(&lab.sim),
        dem_sim::checkpoint::digest(&by_hand.sim)
    );
    assert!(
        !all_zero_bits(&lab.sim.neighbors.ut),
        "friction builds history again"
    );
}

/// Largest distance between the disks of two labs, in units of the mean diameter.
fn max_distance(a: &Lab, b: &Lab) -> f64 {
    let (ra, rb) = (
        dem_sim::engine::positions(&a.sim),
        dem_sim::engine::positions(&b.sim),
    );
    ra.iter()
        .zip(&rb)
        .map(|(x, y)| (x - y).norm())
        .fold(0.0, f64::max)
        / a.sim.particles.mean_diameter()
}

#[test]
fn frictionless_and_undamped_loops_are_limits_of_the_general_one() {
    let start = a4_lab();
    let tiny = 1e-300;
    for (mu, zeta, what) in [(0.0, 0.9, "friction"), (0.3, 0.0, "damping")] {
        let mut skipped = start.clone();
        skipped.sim.law.mu = mu;
        skipped.sim.law.zeta = zeta;
        // the general loop, with a friction coefficient or a damping ratio too small to matter
        let mut general = skipped.clone();
        if mu == 0.0 {
            general.sim.law.mu = tiny;
        } else {
            general.sim.law.zeta = tiny;
        }
        // shear the packing so that contacts move and slide
        for lab in [&mut skipped, &mut general] {
            lab.targets = dem_servo::Targets::biaxial(1.0, 1e-2 / lab.scale.time_unit());
        }
        periods(&mut skipped, 200);
        periods(&mut general, 200);
        let d = max_distance(&skipped, &general);
        assert!(d < 1e-12, "without {what}: disks {d} d apart");
        let (s, g) = (skipped.stress().unwrap(), general.stress().unwrap());
        for k in 0..3 {
            assert!(
                (s[k] - g[k]).abs() <= 1e-12 * s[0].abs(),
                "without {what}: stress {s:?} vs {g:?}"
            );
        }
        assert!(skipped.sim.step > start.sim.step);
    }
}
