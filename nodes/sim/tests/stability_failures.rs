//! Stability where methods fail (DESIGN §7): each method pushed past its limit stops with an
//! error that names the cause and the knob.
//!
//! - servo gains that make the cell oscillate: `SimError::ServoOscillation`, naming
//!   `servo.relax_periods` / `servo.modulus_over_kn`;
//! - equilibrium tolerances below round-off: refused, naming the field and the range; the
//!   measures of a held packing stall above the floors;
//! - a time step beyond the stability limit: the measured critical `c` against the two-disk
//!   estimate, and `SimError::BlowUp` naming `time_step.c` above it.
//!
//! All on one 128-disk A4 packing (seed 1, kappa = 1e4), prepared once per test binary.

mod common;

use std::sync::OnceLock;

use common::*;
use dem_servo::ComponentMode;
use dem_sim::checkpoint;
use dem_sim::diagnostics::{self, EquilibriumCriteria, MIN_FORCE_TOLERANCE, MIN_KINETIC_TOLERANCE};
use dem_sim::oscillation::OscillationWatch;
use dem_sim::params::TimeStep;
use dem_sim::programme::{
    BiaxialSpec, Family, InProcess, LAB_CHECKPOINT, Lab, PreparationSpec, ServoSpec, prepare,
};
use dem_sim::stability_probe::{CriticalStepSpec, hold_at, measure_critical_c};
use dem_sim::{SimError, stability};

/// The equilibrated 128-disk A4 packing (friction restored), prepared once.
fn packing() -> Lab {
    static PACKING: OnceLock<Lab> = OnceLock::new();
    PACKING
        .get_or_init(|| {
            let spec = PreparationSpec::family(Family::A4, 128, 1);
            prepare(&spec, |_, _| {}).expect("the A4 recipe prepares").0
        })
        .clone()
}

/// `lab` with its servo rebuilt from `spec` (same time step, rate cap 1e-2 / t0), holding the
/// present stress.
fn with_servo(mut lab: Lab, law: &str, relax_periods: f64, modulus_over_kn: f64) -> Lab {
    let spec = ServoSpec {
        law: law.into(),
        relax_periods,
        modulus_over_kn,
        control_period: lab.control_period,
    };
    lab.servo = spec
        .build(&lab.sim.law, &lab.scale, lab.sim.dt, 1e-2)
        .expect("valid servo settings");
    lab.hold_current_stress().expect("stress targets");
    lab
}

/// Gains that make the cell oscillate are stopped within a few tens of control periods, with
/// the knob named: measured, the error of the PI law at `relax_periods = 1` grows tenfold per
/// period and is caught 10 boundaries in; a modulus 50 times too small and a
/// Parrinello-Rahman cell 10 times too fast likewise.
#[test]
fn oscillating_servo_gains_stop_with_the_knob_named() {
    for (law, relax, modulus, knob) in [
        ("pi", 1.0, 0.5, "servo.relax_periods"),
        ("pi", 0.5, 0.5, "servo.relax_periods"),
        ("pi", 20.0, 0.01, "servo.modulus_over_kn"),
        ("parrinello_rahman", 0.1, 0.5, "servo.relax_periods"),
    ] {
        let mut lab = with_servo(packing(), law, relax, modulus);
        let start = lab.sim.step;
        let err = lab
            .equilibrate(&EquilibriumCriteria::default().fine(), 100_000, 100)
            .expect_err("an oscillating servo is an error");
        let text = err.to_string();
        match err {
            SimError::ServoOscillation {
                step,
                component,
                boundaries,
                amplitude_over_p,
                knob: named,
                ..
            } => {
                assert_eq!(named, knob, "{law} {relax} {modulus}: {text}");
                assert_eq!(step, lab.sim.step, "stopped at the boundary of detection");
                assert!(
                    step - start <= 20 * lab.control_period,
                    "detected after {} steps",
                    step - start
                );
                assert_eq!(boundaries, OscillationWatch::default().boundaries);
                assert!(amplitude_over_p > 1e-3, "{amplitude_over_p}");
                assert!(["11", "22", "12"].contains(&component));
            }
            other => panic!("{law} {relax} {modulus}: {other}"),
        }
        assert!(text.contains(&format!("change `{knob}`")), "{text}");
        assert!(text.contains("enabled = false"), "{text}");
    }
}

/// The detector only reads: with it off, the same oscillating run reaches the same state bit
/// for bit at the boundary where it would have stopped, and goes on oscillating (the rate cap
/// bounds it) without an error.
#[test]
fn the_detector_only_reads_and_can_be_turned_off() {
    let mut on = with_servo(packing(), "pi", 1.0, 0.5);
    let start = on.sim.step;
    let mut ctl = InProcess(on.servo.clone());
    let err = loop {
        if let Err(e) = on.period(&mut ctl) {
            break e;
        }
    };
    assert!(matches!(err, SimError::ServoOscillation { .. }), "{err}");
    let periods = (on.sim.step - start) / on.control_period;

    let mut off = with_servo(packing(), "pi", 1.0, 0.5);
    off.oscillation.enabled = false;
    for _ in 0..periods {
        off.control_step().expect("no detector, no error");
    }
    assert_eq!(checkpoint::digest(&off.sim), checkpoint::digest(&on.sim));
    // the oscillation goes on: the error keeps changing sign, at the scale of P
    let mut signs = Vec::new();
    for _ in 0..40 {
        let t = off.targets;
        let s = off.control_step().expect("watching the oscillation");
        if let ComponentMode::Stress(target) = t.modes[0] {
            signs.push((target - s[0]).signum());
        }
    }
    let changes = signs.windows(2).filter(|w| w[0] != w[1]).count();
    assert!(changes >= 30, "{changes} sign changes in 40 periods");
}

/// A healthy servo never triggers it, and it changes no trajectory: biaxial loading with the
/// default servo gives bit-identical curves and states with the detector on and off.
#[test]
fn healthy_servo_is_not_flagged_and_trajectories_are_unchanged() {
    let spec = BiaxialSpec {
        max_axial_strain: 0.005,
        ..BiaxialSpec::default()
    };
    let mut on = packing();
    let curve_on = on
        .biaxial(&spec, |_| {})
        .expect("no oscillation in biaxial loading");
    let mut off = packing();
    off.oscillation.enabled = false;
    let curve_off = off.biaxial(&spec, |_| {}).expect("biaxial loading");
    assert_eq!(curve_on, curve_off);
    off.oscillation = on.oscillation;
    assert_eq!(checkpoint::digest(&on), checkpoint::digest(&off));
    // and a fine hold of the point reached
    on.hold_current_stress().expect("stress targets");
    on.equilibrate(&EquilibriumCriteria::default().fine(), 2_000_000, 500)
        .expect("a healthy hold equilibrates");
}

/// Checkpoints written before the detector existed load with its defaults; its settings
/// round-trip; its running state is not serialised; bad settings are refused by name.
#[test]
fn detector_settings_in_checkpoints() {
    let old = a4_lab();
    assert_eq!(old.oscillation, OscillationWatch::default());
    let mut lab = packing();
    lab.oscillation.enabled = false;
    lab.oscillation.boundaries = 12;
    let text = checkpoint::to_string(&lab, LAB_CHECKPOINT).expect("serialises");
    assert!(!text.contains("oscillation_state"));
    let back: Lab =
        checkpoint::from_str(&text, LAB_CHECKPOINT, "<memory>".as_ref()).expect("loads");
    assert_eq!(back.oscillation, lab.oscillation);

    let mut bad = packing();
    bad.oscillation.boundaries = 1;
    let err = bad.control_step().expect_err("K = 1 is refused");
    assert!(err.to_string().contains("oscillation.boundaries"), "{err}");
}

/// Tolerances below what double precision resolves are refused with the field and the range.
#[test]
fn tolerances_below_round_off_are_refused() {
    let floors = EquilibriumCriteria {
        force: MIN_FORCE_TOLERANCE,
        torque: MIN_FORCE_TOLERANCE,
        stress: MIN_FORCE_TOLERANCE,
        kinetic: MIN_KINETIC_TOLERANCE,
    };
    floors
        .validate()
        .expect("the floors themselves are allowed");
    EquilibriumCriteria::default()
        .fine()
        .validate()
        .expect("the defaults are allowed");
    for (field, criteria) in [
        (
            "equilibrium.force",
            EquilibriumCriteria {
                force: 1e-13,
                ..floors
            },
        ),
        (
            "equilibrium.torque",
            EquilibriumCriteria {
                torque: 5e-13,
                ..floors
            },
        ),
        (
            "equilibrium.stress",
            EquilibriumCriteria {
                stress: 1e-15,
                ..floors
            },
        ),
        (
            "equilibrium.kinetic",
            EquilibriumCriteria {
                kinetic: 1e-25,
                ..floors
            },
        ),
        (
            "equilibrium.force",
            EquilibriumCriteria {
                force: f64::NAN,
                ..floors
            },
        ),
        (
            "equilibrium.kinetic",
            EquilibriumCriteria {
                kinetic: 0.0,
                ..floors
            },
        ),
    ] {
        let err = criteria.validate().expect_err("below the floor");
        let text = err.to_string();
        assert!(text.contains(&format!("`{field}`")), "{text}");
        assert!(
            text.contains(">= 1e-12") || text.contains(">= 1e-24"),
            "{text}"
        );
        assert!(text.contains("round-off"), "{text}");
    }
    // and every stage that takes criteria refuses them before running
    let mut lab = packing();
    let step = lab.sim.step;
    let err = lab
        .equilibrate(
            &EquilibriumCriteria {
                force: 1e-14,
                ..EquilibriumCriteria::default()
            },
            1000,
            100,
        )
        .expect_err("refused");
    assert!(err.to_string().contains("equilibrium.force"), "{err}");
    assert_eq!(lab.sim.step, step);
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The round-off floor, measured: the packing held with every tolerance at its floor never
/// converges, and its measures stall above the floors. Measured (128 disks, kappa = 1e4,
/// 60 000 steps, medians over the second half): net force 9.8e-11 P d, torque 8.0e-12 P d^2,
/// stress error 3.4e-12 P (it fluctuates around zero, so single checks dip lower); the
/// rotational kinetic energy stalls at 4.7e-24 of the elastic energy, just above the 1e-24
/// floor, while the kinetic measure stalls at 1.4e-8: it is the drift of the packing's centre
/// of mass, which no dashpot damps.
#[test]
fn held_packing_stalls_above_the_round_off_floor() {
    let floors = EquilibriumCriteria {
        force: MIN_FORCE_TOLERANCE,
        torque: MIN_FORCE_TOLERANCE,
        stress: MIN_FORCE_TOLERANCE,
        kinetic: MIN_KINETIC_TOLERANCE,
    };
    let mut lab = packing();
    let mut ctl = InProcess(lab.servo.clone());
    let hold = lab
        .hold_investigation_point(&mut ctl, &floors, 60_000, 500)
        .expect("a hold runs");
    assert!(!hold.converged, "round-off tolerances cannot be met");
    let late = &hold.history[hold.history.len() / 2..];
    let force = median(late.iter().map(|p| p.report.force).collect());
    let torque = median(late.iter().map(|p| p.report.torque).collect());
    let stress = median(late.iter().map(|p| p.report.stress).collect());
    let kinetic = median(late.iter().map(|p| p.report.kinetic).collect());
    let rattler = diagnostics::rattlers(&lab.sim, 2);
    let p = &lab.sim.particles;
    let elastic = diagnostics::elastic_energy(&lab.sim);
    let rotational: f64 = (0..p.len())
        .filter(|&k| !rattler[k])
        .map(|k| 0.5 * p.inertia[k] * p.omega[k] * p.omega[k])
        .sum::<f64>()
        / elastic;
    let drift = diagnostics::drift_kinetic_energy(p, Some(&rattler)) / elastic;
    let last = hold.equilibrium.kinetic;
    eprintln!(
        "floors after {} steps: force {force:.2e} P d, torque {torque:.2e} P d^2, stress {stress:.2e} P, kinetic {kinetic:.2e} (drift {drift:.2e}, rotational {rotational:.2e}, last {last:.2e})",
        hold.steps
    );
    assert!(force > MIN_FORCE_TOLERANCE && force < 1e-9, "{force}");
    assert!(torque > MIN_FORCE_TOLERANCE && torque < 1e-9, "{torque}");
    assert!(stress > 1e-14 && stress < 1e-9, "{stress}");
    assert!(
        rotational > MIN_KINETIC_TOLERANCE && rotational < 1e-18,
        "{rotational}"
    );
    assert!(kinetic > 1e-12, "{kinetic}");
    // the kinetic measure is the drift
    assert!(
        drift > 0.99 * last && drift <= last * (1.0 + 1e-9),
        "{drift} vs {last}"
    );
}

/// The measured stability limit of `c` on the packing against the two-disk estimate, and a
/// `BlowUp` naming `time_step.c` above it. Measured: c_critical = 0.302 against the estimate
/// 0.490 (ratio 0.62); from c = 0.306 disks chatter in their damped contacts (net force
/// ~0.2-10 P d) with overlaps still at 4e-4 of a diameter, and the engine's own overlap
/// detector fires only from about 1.4 times the estimate.
#[test]
fn measured_critical_time_step_and_blow_up_above_it() {
    let lab = packing();
    let spec = CriticalStepSpec::default();
    let found = measure_critical_c(&lab, &spec).expect("a bracket");
    let est = stability::estimate(&lab.sim.law, lab.sim.particles.min_mass());
    assert_eq!(found.estimate, est);
    eprintln!(
        "critical c {:.4} (unstable from {:.4}), estimate {:.4}, ratio {:.3}, {} trials",
        found.c_critical,
        found.c_unstable,
        est.c_limit,
        found.ratio,
        found.trials.len()
    );
    for t in &found.trials {
        eprintln!("  c = {:.4}: stable {} {:?}", t.c, t.stable, t.blow_up_step);
    }
    assert!(
        found.ratio > 0.3 && found.ratio <= 1.05,
        "critical c {} vs estimate {}",
        found.c_critical,
        est.c_limit
    );
    assert!(found.c_unstable - found.c_critical <= spec.tolerance);
    assert!(found.trials.iter().any(|t| t.stable) && found.trials.iter().any(|t| !t.stable));
    for t in found.trials.iter().filter(|t| !t.stable) {
        let text = t.error.as_deref().unwrap_or("");
        assert!(text.contains("`time_step.c`"), "{text}");
    }
    // at the limit it holds; just above it, a blow-up naming the knob
    hold_at(&lab, &spec, found.c_critical).expect("stable at the measured limit");
    let err = hold_at(&lab, &spec, found.c_unstable).expect_err("unstable above it");
    assert!(matches!(err, SimError::BlowUp { .. }), "{err}");
    assert!(err.to_string().contains("`time_step.c`"), "{err}");
    // far above it, the engine's own detector (overlap) fires, naming the knob too
    let err = hold_at(&lab, &spec, 1.5 * est.c_limit).expect_err("far above");
    match &err {
        SimError::BlowUp { quantity, .. } => {
            assert_eq!(*quantity, "overlap / smaller diameter", "{err}")
        }
        other => panic!("{other}"),
    }
    assert!(err.to_string().contains("`time_step.c`"), "{err}");
}

/// A time step accepted by the estimate (`c` <= `c_limit`) but above the packing's measured
/// limit does not equilibrate; the error says so and names `time_step.c`. The chatter makes
/// the servo's error alternate too, but the oscillation detector sees that the packing goes
/// on swinging with the cell held still and blames the time step, not the servo.
#[test]
fn chattering_time_step_fails_equilibration_naming_the_knob() {
    let mut lab = packing();
    let m_min = lab.sim.particles.min_mass();
    let est = stability::estimate(&lab.sim.law, m_min);
    let c = 0.85 * est.c_limit;
    lab.sim.dt = TimeStep {
        c,
        allow_unstable: false,
    }
    .dt(&lab.sim.law, m_min, est.c_limit)
    .expect("accepted by the estimate");
    lab.servo = ServoSpec::default()
        .build(&lab.sim.law, &lab.scale, lab.sim.dt, 1e-3)
        .expect("servo");
    let err = lab
        .equilibrate(&EquilibriumCriteria::default().fine(), 20_000, 500)
        .expect_err("chatter does not equilibrate");
    assert!(
        matches!(err, SimError::BlowUp { .. } | SimError::NotConverged { .. }),
        "{err}"
    );
    assert!(err.to_string().contains("`time_step.c`"), "{err}");
    eprintln!("{err}");
}
