//! Isotropic preparation (DESIGN §3.1): lubricated A specimens reach z* ~ 4, frictional B
//! specimens z* ~ 3, both in equilibrium by the criteria of DESIGN §5.

use dem_sim::programme::{Family, PreparationReport, PreparationSpec, prepare};

fn prepared(family: Family, n: usize, seed: u64) -> PreparationReport {
    let spec = PreparationSpec::family(family, n, seed);
    let (mut lab, report) = prepare(&spec, |_, _| {}).unwrap();
    let eq = lab.equilibrium().unwrap();
    assert!(
        eq.meets(&spec.equilibrium),
        "{family:?}: not in equilibrium: {eq:?}"
    );
    let s = lab.stress().unwrap();
    assert!(
        (s[0] - 1.0).abs() <= 1e-4 && (s[1] - 1.0).abs() <= 1e-4 && s[2].abs() <= 1e-4,
        "stress {s:?}"
    );
    assert_eq!(
        lab.sim.law.mu, 0.3,
        "friction restored after a lubricated preparation"
    );
    eprintln!(
        "{family:?} n={n} seed={seed}: z = {:.3}, z* = {:.3}, rattlers {:.1}%, solid fraction {:.4}, {} + {} steps",
        report.coordination.z,
        report.coordination.z_star,
        100.0 * report.coordination.rattler_fraction,
        report.solid_fraction,
        report.compression_steps,
        report.equilibration_steps
    );
    report
}

#[test]
fn lubricated_a4_reaches_high_coordination() {
    let r = prepared(Family::A4, 300, 2);
    assert!(
        (3.85..=4.2).contains(&r.coordination.z_star),
        "A4 z* = {}",
        r.coordination.z_star
    );
    assert!(
        (0.82..0.87).contains(&r.solid_fraction),
        "A4 solid fraction {}",
        r.solid_fraction
    );
}

#[test]
fn frictional_b4_reaches_low_coordination() {
    let r = prepared(Family::B4, 300, 2);
    assert!(
        (3.0..=3.6).contains(&r.coordination.z_star),
        "B4 z* = {}",
        r.coordination.z_star
    );
    assert!(
        (0.78..0.84).contains(&r.solid_fraction),
        "B4 solid fraction {}",
        r.solid_fraction
    );
}

#[test]
#[ignore = "long: 1400 disks per family (run with --ignored)"]
fn families_at_1400_disks() {
    for family in [Family::A4, Family::B4] {
        let r = prepared(family, 1400, 1);
        let z = r.coordination.z_star;
        if family.lubricated() {
            assert!((3.85..=4.2).contains(&z), "{family:?} z* = {z}");
        } else {
            assert!((3.0..=3.6).contains(&z), "{family:?} z* = {z}");
        }
    }
}
