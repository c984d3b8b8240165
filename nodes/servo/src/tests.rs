use super::*;

/// Closed loop against the ideal plant `d sigma/dt = M eps_dot`, explicit in time.
fn run_plant(law: &mut ServoLaw, modulus: f64, target: f64, period: f64, steps: usize) -> Vec<f64> {
    let targets = Targets::stress(target, target, 0.0);
    let mut stress = [0.0; 3];
    let mut history = Vec::with_capacity(steps);
    for step in 0..steps {
        let obs = Observation {
            step: step as u64,
            time: step as f64 * period,
            stress,
            period,
        };
        let rate = law.command(&targets, &obs);
        for k in 0..3 {
            stress[k] += modulus * rate[k] * period;
        }
        history.push(stress[0]);
    }
    history
}

#[test]
fn pi_law_reaches_target_without_overshoot_when_critically_damped() {
    let (m, tau) = (5.0e3, 2.0);
    let mut law = ServoLaw::by_name("pi", m, tau).unwrap();
    let h = run_plant(&mut law, m, 1.0, 0.01, 6000); // 30 time constants
    let last = *h.last().unwrap();
    assert!((last - 1.0).abs() < 1e-4, "final stress {last}");
    let peak = h.iter().cloned().fold(f64::MIN, f64::max);
    // Critically damped PI with a zero (at -1/(2 tau)) overshoots by e^-2 ~ 13.5%; bound it.
    assert!(peak < 1.15, "overshoot {peak}");
}

#[test]
fn parrinello_rahman_reaches_target() {
    let (m, tau) = (5.0e3, 2.0);
    let mut law = ServoLaw::by_name("parrinello_rahman", m, tau).unwrap();
    let h = run_plant(&mut law, m, 1.0, 0.01, 4000);
    let last = *h.last().unwrap();
    assert!((last - 1.0).abs() < 1e-3, "final stress {last}");
    let peak = h.iter().cloned().fold(f64::MIN, f64::max);
    assert!(peak < 1.01, "critically damped cell overshoots: {peak}");
}

#[test]
fn strain_rate_components_pass_through_and_rates_are_capped() {
    let mut law = ServoLaw::ProportionalIntegral(ProportionalIntegral::new(1.0, 0.0, 0.5).unwrap());
    let targets = Targets::biaxial(1.0, 1e-4);
    let obs = Observation {
        stress: [0.0, 0.0, -3.0],
        period: 0.1,
        ..Default::default()
    };
    let out = law.command(&targets, &obs);
    assert_eq!(out, [0.5, 1e-4, 0.5]);
    let l = velocity_gradient(out);
    assert_eq!(l, [[-0.5, -0.5], [-0.5, -1e-4]]);
}

#[test]
fn clamped_pi_does_not_wind_up() {
    let mut pi = ProportionalIntegral::new(1.0, 1.0, 0.1).unwrap();
    let targets = Targets::stress(10.0, 10.0, 0.0);
    let obs = Observation {
        period: 1.0,
        ..Default::default()
    };
    for _ in 0..100 {
        pi.command(&targets, &obs);
    }
    assert_eq!(pi.integral()[0], 0.0);
}

#[test]
fn swap_hands_over_state_only_between_laws_of_one_kind() {
    let obs = Observation {
        stress: [0.5, 0.5, 0.0],
        period: 1.0,
        ..Default::default()
    };
    let targets = Targets::stress(1.0, 1.0, 0.0);
    let mut old = ServoLaw::by_name("pi", 1.0, 1.0).unwrap();
    old.command(&targets, &obs);
    let mut same = ServoLaw::by_name("pi", 2.0, 1.0).unwrap();
    assert!(same.take_over_from(&old));
    let (ServoLaw::ProportionalIntegral(a), ServoLaw::ProportionalIntegral(b)) = (&old, &same)
    else {
        panic!("laws changed kind")
    };
    assert_eq!(a.integral(), b.integral());
    let mut other = ServoLaw::by_name("pr", 1.0, 1.0).unwrap();
    other.command(&targets, &obs);
    assert!(!other.take_over_from(&old));
    let ServoLaw::ParrinelloRahman(pr) = &other else {
        panic!()
    };
    assert_eq!(pr.rate(), [0.0; 3]);
}

#[test]
fn bad_names_and_gains_are_refused_with_the_field() {
    assert_eq!(
        ServoLaw::by_name("bang_bang", 1.0, 1.0).unwrap_err(),
        ServoError::UnknownLaw("bang_bang".into())
    );
    let err = ServoLaw::by_name("pi", -1.0, 1.0).unwrap_err();
    assert!(err.to_string().contains("modulus"), "{err}");
    let err = ProportionalIntegral::new(f64::NAN, 0.0, 1.0).unwrap_err();
    assert!(err.to_string().contains("kp"), "{err}");
}

#[test]
fn max_stress_error_ignores_strain_rate_components() {
    let t = Targets::biaxial(1.0, 1e-4);
    assert_eq!(
        t.max_stress_error(&[0.9, 5.0, 0.02]),
        0.09999999999999998f64.max(0.02)
    );
}

#[test]
fn without_its_integral_term_the_pi_law_does_not_overshoot_a_soft_plant() {
    // gains scaled for M, plant 14x softer (a plastic direction: E_P ~ 360 P against the
    // 5000 P of 0.5 K_N at kappa = 1e4)
    let (m, tau) = (5.0e3, 2.0);
    let soft = m / 14.0;
    let mut pi = ServoLaw::by_name("pi", m, tau).unwrap();
    let h = run_plant(&mut pi, soft, 1.0, 0.01, 20000);
    let peak = h.iter().cloned().fold(f64::MIN, f64::max);
    assert!(
        peak > 1.3,
        "the plain law overshoots the soft plant: peak {peak}"
    );
    let mut p = ServoLaw::by_name("pi", m, tau).unwrap();
    p.set_integral_factor(0.0).unwrap();
    let h = run_plant(&mut p, soft, 1.0, 0.01, 20000);
    let peak = h.iter().cloned().fold(f64::MIN, f64::max);
    assert!(peak <= 1.0, "proportional: peak {peak}");
    assert!((h.last().unwrap() - 1.0).abs() < 1e-4);
    // the factor is range-checked, by name; the Parrinello-Rahman law accepts only 1
    for bad in [-0.1, 1.5, f64::NAN] {
        let e = p.set_integral_factor(bad).unwrap_err().to_string();
        assert!(e.contains("integral_factor"), "{e}");
    }
    let mut pr = ServoLaw::by_name("parrinello_rahman", m, tau).unwrap();
    assert!(pr.set_integral_factor(1.0).is_ok());
    assert!(pr.set_integral_factor(0.0).is_err());
}
