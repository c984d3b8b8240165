//! Two independent paths to the elastic response: the engine's dynamic response to small
//! stress probes, and `S dsigma` from the stiffness matrix of the contact network
//! (`dem-analysis`, which reads only the network snapshot). With sliding disabled (mu = 1e6)
//! they agree to 1e-3 in every direction (DESIGN §8 asks for 1%; measured 2.7e-4).
//!
//! Probe size: level 1 of the paper, |dsigma| = 2 sqrt(2) 1e-3 P. Both the probes and the
//! equilibrium before them are held to tolerances of 1e-6 (force, torque, stress, kinetic),
//! and the prediction uses the stress increment the probe actually reached (its servo meets
//! the target only to the stress tolerance).

use dem_servo::ComponentMode;
use dem_sim::diagnostics::EquilibriumCriteria;
use dem_sim::probe::ProbeSpec;
use dem_sim::programme::{Family, InProcess, PreparationSpec, prepare};

#[test]
fn small_probes_follow_the_stiffness_matrix_when_nothing_slides() {
    let spec = PreparationSpec::family(Family::A4, 200, 3);
    let (mut lab, _) = prepare(&spec, |_, _| {}).expect("preparation");
    lab.sim.law.set_friction(1e6).unwrap();
    let tight = EquilibriumCriteria {
        force: 1e-6,
        torque: 1e-6,
        stress: 1e-6,
        kinetic: 1e-6,
    };
    let mut ctl = InProcess(lab.servo.clone());
    let hold = lab
        .hold_investigation_point(&mut ctl, &tight, 4_000_000, 200)
        .unwrap();
    assert!(hold.converged, "{:?}", hold.equilibrium);
    lab.servo = ctl.0;
    assert!(
        lab.targets
            .modes
            .iter()
            .all(|m| matches!(m, ComponentMode::Stress(_)))
    );

    let network = dem_bus::snapshot::network_snapshot(&lab.sim);
    let stiff = dem_analysis::stiffness::stiffness(&network, &Default::default()).unwrap();
    assert!(stiff.floppy_modes.is_empty());

    let p = lab.scale.pressure;
    let norm = 2.0 * 2f64.sqrt() * 1e-3 * p;
    let mut worst: f64 = 0.0;
    for j in 0..8 {
        let angle = f64::from(j) * std::f64::consts::PI / 4.0;
        let probe = ProbeSpec {
            dsigma: [norm * angle.cos(), norm * angle.sin(), 0.0],
            ramp_time: 0.05,
            criteria: tight,
            max_steps: 400_000,
            check_every: 100,
            min_steps: 0,
            integral_factor: 1.0,
        };
        let mut fork = lab.clone();
        let mut ctl = InProcess(fork.servo.clone());
        let out = fork.probe_with(&mut ctl, &probe).unwrap();
        assert!(out.converged, "direction {j}: {:?}", out.equilibrium);
        let ds = [0, 1, 2].map(|k| out.stress_end[k] - out.stress_start[k]);
        let de = stiff.elastic_strain(ds);
        let diff = [0, 1, 2].map(|k| out.deps[k] - de[k]);
        let rel = (diff[0].powi(2) + diff[1].powi(2) + diff[2].powi(2)).sqrt()
            / (out.deps[0].powi(2) + out.deps[1].powi(2) + out.deps[2].powi(2)).sqrt();
        eprintln!(
            "direction {j}: deps {:?}  S dsigma {:?}  relative difference {rel:.2e}",
            out.deps, de
        );
        worst = worst.max(rel);
    }
    // measured: 2.7e-4 at worst (the 1% of DESIGN §8 with a margin of 10 below it)
    assert!(worst < 1e-3, "worst relative difference {worst}");
}
