//! The probe's excursion measures on the committed 400-disk A4 fixture: a fast probe under the
//! plain PI servo overshoots its final target, and the same probe with the integral term off
//! during the probe (`integral_factor = 0`) approaches it from below. The factor is restored at
//! the end of the probe.

mod common;

use dem_sim::diagnostics::EquilibriumCriteria;
use dem_sim::probe::ProbeSpec;
use dem_sim::programme::InProcess;

fn probe(integral_factor: f64) -> ProbeSpec {
    // level 6 of the paper along +dsigma22, ramped in 0.01 t0: faster than the servo
    let norm = 6.0 * 2.0 * 2f64.sqrt() * 1e-3;
    ProbeSpec {
        dsigma: [0.0, norm, 0.0],
        ramp_time: 0.01,
        criteria: EquilibriumCriteria::default(),
        max_steps: 400_000,
        check_every: 200,
        min_steps: 0,
        integral_factor,
    }
}

#[test]
fn a_fast_probe_overshoots_under_pi_and_not_without_the_integral() {
    let lab = common::a4_lab();
    let run = |f: f64| {
        let mut l = lab.clone();
        let mut ctl = InProcess(l.servo.clone());
        let out = l.probe_with(&mut ctl, &probe(f)).expect("probe runs");
        assert!(out.converged, "factor {f}: {:?}", out.equilibrium);
        assert_eq!(ctl.0, {
            let mut s = l.servo.clone();
            s.set_state(ctl.0.state());
            s
        });
        out
    };
    let pi = run(1.0);
    let p = run(0.0);
    let (a, b) = (pi.excursion, p.excursion);
    eprintln!("PI: {a:?}\nP: {b:?}");
    assert!(a.overshoot > 0.05, "PI overshoot {}", a.overshoot);
    assert!(
        b.overshoot < 0.2 * a.overshoot,
        "P overshoot {}",
        b.overshoot
    );
    // the ramp is faster than the servo: most of the increment is still to come at its end
    assert!(a.lag_at_ramp_end > 0.5 && b.lag_at_ramp_end > 0.5);
    assert!(a.peak_strain_rate > 0.0 && a.peak_strain_rate <= a.rate_cap);
    assert!(a.peak_kinetic > 0.0);
}

#[test]
fn an_integral_factor_outside_zero_one_is_refused_by_name() {
    let mut l = common::a4_lab();
    let mut ctl = InProcess(l.servo.clone());
    let e = l.probe_with(&mut ctl, &probe(1.5)).unwrap_err().to_string();
    assert!(e.contains("probes.integral_factor"), "{e}");
}
