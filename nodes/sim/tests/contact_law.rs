//! The contact law against closed forms: two-disk collisions with the unilateral dashpot,
//! stick and slip of one tangential contact, rolling, and the affine relative velocity.

mod common;

use common::*;
use dem_sim::forces::{Body, ForceInputs, contact_forces};
use dem_sim::neighbors::Pair;
use dem_sim::{Cell, Engine, Mat2, Vec2};

/// Closed form for two equal disks (reduced mass m/2, omega0 = sqrt(2 K_N/m)): the damped
/// oscillator `h = (v0/wd) e^{-zeta w0 t} sin(wd t)` ends when `K_N h + alpha dh/dt` first
/// reaches 0. Returns (restitution, contact time * omega0).
fn unilateral_closed_form(zeta: f64) -> (f64, f64) {
    if zeta == 0.0 {
        return (1.0, std::f64::consts::PI);
    }
    let wd = (1.0 - zeta * zeta).sqrt();
    let h = |t: f64| (-zeta * t).exp() * (wd * t).sin() / wd;
    let hd = |t: f64| (-zeta * t).exp() * ((wd * t).cos() - zeta / wd * (wd * t).sin());
    let f = |t: f64| h(t) + 2.0 * zeta * hd(t);
    let mut t = 1e-9;
    while f(t + 1e-3) > 0.0 {
        t += 1e-3;
    }
    let (mut a, mut b) = (t, t + 1e-3);
    for _ in 0..80 {
        let m = 0.5 * (a + b);
        if f(m) > 0.0 { a = m } else { b = m }
    }
    (-hd(a), a)
}

/// Simulates a head-on collision of two unit disks; returns (restitution, contact time *
/// omega0) measured from the trajectory, with the contact start and end (zero of the
/// unclipped force) interpolated linearly between steps.
fn collide(zeta: f64, c: f64) -> (f64, f64) {
    collide_from_gap(zeta, c, 0.02)
}

fn collide_from_gap(zeta: f64, c: f64, gap: f64) -> (f64, f64) {
    let kn = 1e4;
    let cell = Cell::rectangle(20.0, 20.0);
    let p = disks(
        &cell,
        &[Vec2::new(9.0, 10.0), Vec2::new(10.0 + gap, 10.0)],
        &[0.5, 0.5],
    );
    let mut s = state(p, cell, law(kn, 0.0, zeta), c * (M1 / kn).sqrt());
    let v0 = 0.05;
    s.particles.v[0] = Vec2::new(0.5 * v0, 0.0);
    s.particles.v[1] = Vec2::new(-0.5 * v0, 0.0);
    let alpha = s.law.alpha_global();
    let omega0 = (2.0 * kn / M1).sqrt();
    let mut engine = Engine::new();
    let raw = |s: &dem_sim::SimState| {
        let r = dem_sim::engine::positions(s);
        let h = 1.0 - (r[1] - r[0]).norm();
        let hdot = -(s.particles.v[1] - s.particles.v[0]).x;
        (h, kn * h + alpha * hdot)
    };
    let (mut t_start, mut t_end) = (None, None);
    let (mut prev_h, mut prev_f, mut prev_t) = (raw(&s).0, raw(&s).1, 0.0);
    for _ in 0..2_000_000 {
        engine.step(&mut s, &Mat2::zeros()).unwrap();
        let (h, f) = raw(&s);
        if t_start.is_none() && h > 0.0 {
            t_start = Some(prev_t + (s.time - prev_t) * (-prev_h) / (h - prev_h));
        }
        if t_start.is_some() && t_end.is_none() && f <= 0.0 && prev_f > 0.0 {
            t_end = Some(prev_t + (s.time - prev_t) * prev_f / (prev_f - f));
        }
        if t_end.is_some() && h < -0.005 {
            break;
        }
        (prev_h, prev_f, prev_t) = (h, f, s.time);
    }
    let v_after = (s.particles.v[1] - s.particles.v[0]).x;
    (v_after / v0, (t_end.unwrap() - t_start.unwrap()) * omega0)
}

#[test]
fn closed_form_matches_the_issue_values() {
    for (zeta, e, t) in [
        (0.1, 0.7441, 2.956),
        (0.3, 0.4510, 2.654),
        (0.5, 0.2984, 2.418),
        (0.9, 0.1553, 2.069),
    ] {
        let (ce, ct) = unilateral_closed_form(zeta);
        assert!(
            (ce - e).abs() < 1e-4 && (ct - t).abs() < 1e-3,
            "zeta {zeta}: {ce} {ct}"
        );
    }
}

#[test]
fn restitution_and_duration_match_the_unilateral_closed_form() {
    for zeta in [0.0, 0.1, 0.3, 0.5, 0.9] {
        let (e_ref, t_ref) = unilateral_closed_form(zeta);
        let (e, t) = collide(zeta, 0.0005);
        assert!(
            (e - e_ref).abs() < 1e-3,
            "zeta {zeta}: e = {e}, closed form {e_ref}"
        );
        assert!(
            (t - t_ref).abs() < 1e-3,
            "zeta {zeta}: t w0 = {t}, closed form {t_ref}"
        );
    }
}

#[test]
fn collision_error_falls_with_the_time_step() {
    // The dashpot force jumps from 0 to alpha*v0 when the contact opens, so the error of one
    // collision depends on where the opening falls within a step: take the worst over several
    // initial gaps (phases) at each time step.
    // (the worst error over phases is what a user meets)
    let (e_ref, t_ref) = unilateral_closed_form(0.9);
    let worst = |c: f64| {
        (0..7).fold((0.0f64, 0.0f64), |acc, k| {
            let (e, t) = collide_from_gap(0.9, c, 0.02 + 0.0013 * k as f64);
            (acc.0.max((e - e_ref).abs()), acc.1.max((t - t_ref).abs()))
        })
    };
    let errs: Vec<(f64, f64)> = [0.04, 0.02, 0.01].iter().map(|&c| worst(c)).collect();
    for w in errs.windows(2) {
        // first order: the dashpot sees the mid-step velocity, and the force jumps at opening
        assert!(
            w[1].0 < 0.65 * w[0].0,
            "restitution error does not fall: {errs:?}"
        );
        assert!(
            w[1].1 < 0.65 * w[0].1,
            "duration error does not fall: {errs:?}"
        );
        assert!(
            w[1].1 > 0.35 * w[0].1,
            "duration error falls faster than first order: {errs:?}"
        );
    }
}

/// One pair, evaluated by the force stage alone.
struct OnePair {
    particles: dem_sim::Particles,
    r: Vec<Vec2>,
    pairs: Vec<Pair>,
    ut: Vec<f64>,
    fnorm: Vec<f64>,
    ftan: Vec<f64>,
    fj: Vec<Vec2>,
}

impl OnePair {
    fn new(overlap: f64) -> Self {
        let cell = Cell::rectangle(20.0, 20.0);
        let r = vec![Vec2::new(10.0, 10.0), Vec2::new(11.0 - overlap, 10.0)];
        let particles = disks(&cell, &r, &[0.5, 0.5]);
        OnePair {
            particles,
            r,
            pairs: vec![Pair {
                i: 0,
                j: 1,
                n1: 0,
                n2: 0,
            }],
            ut: vec![0.0],
            fnorm: vec![0.0],
            ftan: vec![0.0],
            fj: vec![Vec2::zeros()],
        }
    }

    fn eval(&mut self, law: &dem_sim::ContactLaw, l: &Mat2, dt: f64) {
        let h = Mat2::new(20.0, 0.0, 0.0, 20.0);
        let bodies: Vec<Body> = (0..2)
            .map(|k| Body {
                r: self.r[k],
                v: self.particles.v[k],
                omega: self.particles.omega[k],
                radius: self.particles.radius[k],
                inv_diameter: 0.5 / self.particles.radius[k],
            })
            .collect();
        let inp = ForceInputs {
            law,
            bodies: &bodies,
            h: &h,
            l,
            dt,
        };
        contact_forces(
            &inp,
            &self.particles,
            &self.pairs,
            &mut self.ut,
            &mut self.fnorm,
            &mut self.ftan,
            &mut self.fj,
        );
    }
}

#[test]
fn tangential_contact_sticks_slips_and_unloads() {
    let (kn, mu, overlap, dt, w) = (1e4, 0.3, 1e-3, 1e-3, 0.01);
    let law = law(kn, mu, 0.0);
    let mut c = OnePair::new(overlap);
    c.particles.v[1] = Vec2::new(0.0, w); // j slides along +t = +y
    let fn_expected = kn * overlap;
    let slip_steps = (mu * fn_expected / (kn * w * dt)).floor() as usize; // 3
    for step in 1..=slip_steps {
        c.eval(&law, &Mat2::zeros(), dt);
        assert!((c.fnorm[0] - fn_expected).abs() < 1e-9 * fn_expected);
        let stick = -kn * w * dt * step as f64;
        assert!(
            (c.ftan[0] - stick).abs() < 1e-12 * fn_expected,
            "stick step {step}: {}",
            c.ftan[0]
        );
    }
    for _ in 0..5 {
        c.eval(&law, &Mat2::zeros(), dt);
        assert!(
            (c.ftan[0] + mu * c.fnorm[0]).abs() < 1e-12,
            "slip: {}",
            c.ftan[0]
        );
        assert!((c.ut[0] - mu * c.fnorm[0] / kn).abs() < 1e-15);
    }
    // unloading: reverse the sliding, the force comes back elastically with slope K_T
    c.particles.v[1] = Vec2::new(0.0, -w);
    c.eval(&law, &Mat2::zeros(), dt);
    assert!(
        (c.ftan[0] - (-mu * c.fnorm[0] + kn * w * dt)).abs() < 1e-12,
        "unload: {}",
        c.ftan[0]
    );
    for _ in 0..100 {
        c.eval(&law, &Mat2::zeros(), dt);
    }
    assert!(
        (c.ftan[0] - mu * c.fnorm[0]).abs() < 1e-12,
        "reverse slip: {}",
        c.ftan[0]
    );
    // the force on j is F_N n + F_T t
    assert!((c.fj[0] - Vec2::new(c.fnorm[0], c.ftan[0])).norm() < 1e-12);
    // separation erases the history
    c.r[1] = Vec2::new(11.1, 10.0);
    c.eval(&law, &Mat2::zeros(), dt);
    assert_eq!((c.fnorm[0], c.ftan[0], c.ut[0]), (0.0, 0.0, 0.0));
}

#[test]
fn rolling_without_slip_loads_no_tangential_spring_but_spinning_does() {
    let law = law(1e4, 0.3, 0.0);
    let mut c = OnePair::new(1e-3);
    let w = 0.01;
    c.particles.v[1] = Vec2::new(0.0, w);
    c.particles.omega[1] = w / 0.5; // contact point of j moves with v_j - omega_j R_j t = 0
    c.eval(&law, &Mat2::zeros(), 1e-3);
    assert!(
        c.ut[0].abs() < 1e-18,
        "rolling loads the spring: {}",
        c.ut[0]
    );
    let mut c = OnePair::new(1e-3);
    c.particles.omega[0] = -w / 0.5; // i spinning clockwise: same slip as j sliding along +t
    c.eval(&law, &Mat2::zeros(), 1e-3);
    assert!((c.ut[0] - w * 1e-3).abs() < 1e-15, "{}", c.ut[0]);
}

#[test]
fn dashpot_and_tangential_increment_see_the_affine_velocity() {
    let (kn, zeta, overlap, dt) = (1e4, 0.5, 1e-3, 1e-3);
    let law = law(kn, 0.3, zeta);
    // branch vector along x of length 1 - overlap; pure shear L = [[0, g], [g, 0]] plus stretch
    let (g, e) = (2e-3, -1e-3);
    let l = Mat2::new(e, g, g, 0.0);
    let mut c = OnePair::new(overlap);
    c.eval(&law, &l, dt);
    let branch = Vec2::new(1.0 - overlap, 0.0);
    let affine = l * branch; // relative velocity of j with respect to i
    let expected_fn = kn * overlap + law.alpha_global() * (-affine.x);
    assert!(
        (c.fnorm[0] - expected_fn).abs() < 1e-12 * expected_fn,
        "{} vs {expected_fn}",
        c.fnorm[0]
    );
    assert!(
        (c.ut[0] - affine.y * dt).abs() < 1e-18,
        "{} vs {}",
        c.ut[0],
        affine.y * dt
    );
    assert!(
        affine.x != 0.0 && affine.y != 0.0,
        "the test must exercise both parts"
    );
}
