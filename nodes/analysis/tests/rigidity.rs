//! Where the stiffness matrix becomes singular, on the real low-coordination network of a
//! 64-disk B4 specimen (`tests/fixtures/b4_64_network.json`, z* about 3.3): the sweeps of
//! `stiffness.kt_ratio` and `stiffness.removed_fraction` of [`dem_analysis::rigidity`],
//! checked against the counting of degrees of freedom and constraints. The number of floppy
//! modes is compared with `DOFs - rank(A)`, the nullity of the compatibility matrix `A`
//! (relative contact displacements per particle DOF) computed here by a dense SVD,
//! independently of the stiffness code.

// Index loops over matrix rows and columns read like the formulas they implement.
#![allow(clippy::needless_range_loop)]

use dem_analysis::rigidity::{RigidityKnob, RigidityPoint, RigiditySweep, rigidity_sweep};
use dem_analysis::{
    AnalysisError, NetworkSnapshot, StiffnessOptions, find_rattlers, stiffness, stiffness_dense,
};

fn fixture() -> NetworkSnapshot {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/b4_64_network.json");
    let text = std::fs::read_to_string(&path).expect("the B4 network fixture is committed");
    serde_json::from_str(&text).expect("the fixture is a network snapshot")
}

/// The compatibility matrix of the non-rattler network of `net`: one row per constraint
/// (normal, and tangential when `with_tangential`), one column per particle DOF (`u_x`,
/// `u_y` and, with `with_rotations`, `theta`; the first non-rattler's displacement fixed).
/// Returns its rank (singular values above `1e-9` of the largest) and its column count.
fn compatibility_rank(
    net: &NetworkSnapshot,
    with_tangential: bool,
    with_rotations: bool,
) -> (usize, usize) {
    let r = find_rattlers(net, 2);
    let per = if with_rotations { 3 } else { 2 };
    let fixed = r.active.iter().position(|&a| a).expect("a network");
    let mut col = vec![[None; 3]; net.particles.len()];
    let mut n = 0;
    for p in 0..net.particles.len() {
        if !r.active[p] {
            continue;
        }
        for k in 0..per {
            if p == fixed && k < 2 {
                continue;
            }
            col[p][k] = Some(n);
            n += 1;
        }
    }
    let rows_per = if with_tangential { 2 } else { 1 };
    let mut a = nalgebra::DMatrix::<f64>::zeros(rows_per * r.active_contacts.len(), n);
    for (row, &k) in r.active_contacts.iter().enumerate() {
        let c = net.contacts[k];
        let (i, j) = (c.i as usize, c.j as usize);
        let len = c.branch[0].hypot(c.branch[1]);
        let nv = [c.branch[0] / len, c.branch[1] / len];
        let tv = [-nv[1], nv[0]];
        let mut put = |row: usize, p: usize, k: usize, v: f64| {
            if let Some(cidx) = col[p][k] {
                a[(row, cidx)] += v;
            }
        };
        for x in 0..2 {
            put(rows_per * row, i, x, -nv[x]);
            put(rows_per * row, j, x, nv[x]);
        }
        if with_tangential {
            let tr = rows_per * row + 1;
            for x in 0..2 {
                put(tr, i, x, -tv[x]);
                put(tr, j, x, tv[x]);
            }
            put(tr, i, 2, -net.particles[i].radius);
            put(tr, j, 2, -net.particles[j].radius);
        }
    }
    let sv = a.svd(false, false).singular_values;
    let max = sv.iter().copied().fold(0.0, f64::max);
    (sv.iter().filter(|&&s| s > 1e-9 * max).count(), n)
}

fn sweep(knob: RigidityKnob, values: &[f64], floppy_tolerance: f64) -> Vec<RigidityPoint> {
    rigidity_sweep(
        &fixture(),
        &RigiditySweep {
            knob,
            values: values.to_vec(),
            kt_ratio: None,
            removed_fraction: 0.0,
            options: StiffnessOptions {
                floppy_tolerance,
                regularisation: 1e-3 * floppy_tolerance.min(1e-9),
                ..StiffnessOptions::default()
            },
        },
    )
    .expect("valid sweep")
}

fn show(p: &RigidityPoint) {
    eprintln!(
        "value {:e}: z* {:.3}, N* {}, N_c {}, dofs {}, constraints {}, floppy {:?} (rotational {:?}), lowest eigenvalues {:?} / {:?}, stopped {}",
        p.value,
        p.z_star,
        p.active_particles,
        p.active_contacts,
        p.dofs,
        p.constraints,
        p.floppy_modes,
        p.rotational_modes,
        p.smallest_eigenvalue,
        p.smallest_rigid_eigenvalue,
        p.stopped.is_some(),
    );
}

/// K_T/K_N from 1 to 0 on a network with 3 < z* < 4. The counting: with friction the
/// compatibility matrix has full column rank (rigid for every K_T > 0); without, its nullity
/// is 2 N* - 2 - rank(normal rows) = 19 = 2 N* - 2 - N_c here (no state of self-stress).
/// Those 19 modes soften as K_T: the smallest eigenvalue is 0.0144 K_T/K_N and the weakest
/// modulus 1.57 K_T, so the analysis counts them floppy once they pass below the tolerance,
/// and all 19, with a gap to the rest, at K_T/K_N = 1e-10. At K_T = 0 exactly the analysis
/// stops with N* + 19 floppy modes (the rotations of every disk and the 19), whatever the
/// tolerance.
#[test]
fn kt_ratio_sweep_floppy_modes_match_the_frictionless_count() {
    let net = fixture();
    let (rank_n, cols_n) = compatibility_rank(&net, false, false);
    let (rank_f, cols_f) = compatibility_rank(&net, true, true);
    let values = [
        1.0, 0.1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-10, 0.0,
    ];
    let pts = sweep(RigidityKnob::KtRatio, &values, 1e-9);
    for p in &pts {
        show(p);
    }
    eprintln!(
        "normal rows: rank {rank_n} of {cols_n}; with tangential rows and rotations: rank {rank_f} of {cols_f}"
    );
    let base = &pts[0];
    let (n_star, n_c) = (base.active_particles, base.active_contacts);
    assert!(
        base.z_star > 3.0 && base.z_star < 4.0,
        "z* = {}",
        base.z_star
    );
    // frictional: rigid by counting (full column rank, 3 N* - 2 DOFs)
    assert_eq!(cols_f, 3 * n_star - 2);
    assert_eq!(
        rank_f, cols_f,
        "the frictional network is rigid by counting"
    );
    // frictionless: 2 N* - 2 - rank floppy translations, at least 2 N* - 2 - N_c
    assert_eq!(cols_n, 2 * n_star - 2);
    let frictionless = cols_n - rank_n;
    assert!(frictionless >= 2 * n_star - 2 - n_c);
    assert_eq!(frictionless, 19);
    for p in &pts {
        assert_eq!((p.active_particles, p.active_contacts), (n_star, n_c));
        assert_eq!(p.stopped.is_some(), p.floppy_modes != Some(0), "{p:?}");
        if p.stopped.is_some() {
            assert!(
                p.stopped_floppy(),
                "stops with FloppyModes: {:?}",
                p.stopped
            );
            let text = p.stopped.as_deref().unwrap_or_default();
            assert!(text.contains("`stiffness.floppy = \"condense\"`"), "{text}");
            assert!(text.contains("`stiffness.min_contacts`"), "{text}");
        }
    }
    // rigid down to 1e-7, every modulus positive, the softest mode linear in K_T below 1e-3
    for p in pts.iter().filter(|p| p.value >= 1e-7) {
        assert_eq!(p.floppy_modes, Some(0), "{p:?}");
        let m = p.moduli.expect("moduli");
        assert!(m.bulk > 0.0 && m.shear > 0.0 && m.weakest > 0.0, "{m:?}");
        if p.value <= 1e-3 {
            let lambda = p.smallest_eigenvalue.expect("eigenvalue") / p.value;
            assert!(
                (lambda - 0.0144).abs() < 0.0144 * 0.01,
                "lambda / (K_T/K_N) = {lambda}"
            );
            let weakest = m.weakest / (p.value * net.kn);
            assert!(
                (weakest - 1.567).abs() < 1.567 * 0.02,
                "weakest / K_T = {weakest}"
            );
        }
    }
    let at = |v: f64| pts.iter().find(|p| p.value == v).expect("value swept");
    // 1e-8: the softest mode (0.0144e-8) under the tolerance
    assert_eq!(at(1e-8).floppy_modes, Some(1));
    // 1e-10: exactly the frictionless count, the next mode far above
    let p = at(1e-10);
    assert_eq!(p.floppy_modes, Some(frictionless));
    assert_eq!(p.rotational_modes, Some(0));
    assert!(p.smallest_rigid_eigenvalue.expect("gap") > 1e-3, "{p:?}");
    // K_T = 0: one rotation per disk and the frictionless translations; one constraint a contact
    let p = at(0.0);
    assert_eq!(p.constraints, n_c);
    assert_eq!(p.floppy_modes, Some(n_star + frictionless));
    assert!(
        p.condense_error.is_some(),
        "C = 0 without friction at z* < 4"
    );
    // the boundary at K_T > 0 is the tolerance's; the one at K_T = 0 is not
    let tight = sweep(RigidityKnob::KtRatio, &[1e-8, 0.0], 1e-12);
    assert_eq!(tight[0].floppy_modes, Some(0));
    assert!(tight[0].stopped.is_none());
    assert_eq!(tight[1].floppy_modes, Some(n_star + frictionless));
}

/// The weakest contacts removed, 2% at a time: at every setting the number of floppy modes is
/// the nullity of the frictional compatibility matrix (Maxwell-Calladine with the states of
/// self-stress counted), and the network stops being rigid as z* crosses 3: rigid at every
/// setting with z* > 3, floppy at every setting with z* < 3.
#[test]
fn removed_fraction_sweep_floppy_count_is_the_nullity_and_the_boundary_is_z_3() {
    let net = fixture();
    let values: Vec<f64> = (0..=15).map(|k| 0.02 * k as f64).collect();
    let pts = sweep(RigidityKnob::RemovedFraction, &values, 1e-9);
    let mut seen_floppy = false;
    for p in &pts {
        show(p);
        let (m, removed) = dem_analysis::rigidity::modified_network(&net, None, p.value);
        assert_eq!(removed, p.removed_contacts);
        let (rank, cols) = compatibility_rank(&m, true, true);
        assert_eq!(cols, p.dofs);
        let nullity = cols - rank;
        let self_stress = p.constraints - rank;
        eprintln!(
            "   rank {rank} of {cols}: nullity {nullity}, states of self-stress {self_stress}"
        );
        assert_eq!(p.floppy_modes, Some(nullity), "{p:?}");
        assert_eq!(
            nullity as i64 - self_stress as i64,
            p.maxwell_count(),
            "Maxwell-Calladine"
        );
        assert_eq!(p.stopped.is_some(), nullity > 0);
        if p.z_star > 3.0 {
            assert_eq!(nullity, 0, "rigid above z* = 3: {p:?}");
            assert!(!seen_floppy, "rigid again after a floppy setting: {p:?}");
        } else {
            assert!(nullity > 0, "floppy below z* = 3: {p:?}");
            seen_floppy = true;
        }
    }
    assert!(seen_floppy);
    assert_eq!(pts[0].floppy_modes, Some(0));
}

/// The sparse path's lowest eigenvalues (Ritz values) against the dense spectrum.
#[test]
fn lowest_eigenvalues_agree_with_the_dense_spectrum() {
    for ratio in [1.0, 1e-4, 1e-10] {
        let mut net = fixture();
        net.kt = ratio * net.kn;
        let opts = StiffnessOptions::default();
        let sparse = stiffness(&net, &opts).expect("sparse").lowest_eigenvalues;
        let dense = stiffness_dense(&net, &opts)
            .expect("dense")
            .lowest_eigenvalues;
        eprintln!("K_T/K_N = {ratio:e}: sparse {sparse:?}, dense {dense:?}");
        // relative, with an absolute floor at the round-off of the dense decomposition
        // (about 1e-16 on eigenvalues of order 1)
        let close = |a: Option<f64>, b: Option<f64>, rel: f64| {
            let (a, b) = (a.expect("sparse"), b.expect("dense"));
            (a - b).abs() <= rel * b.abs() + 1e-14
        };
        assert!(close(sparse.smallest, dense.smallest, 1e-6));
        assert!(close(sparse.smallest_rigid, dense.smallest_rigid, 1e-3));
    }
    // K_T = 0: the rotations are unconstrained; both paths count the same modes
    let mut net = fixture();
    net.kt = 0.0;
    let opts = StiffnessOptions::default();
    let e = |r: Result<_, AnalysisError>| match r {
        Err(AnalysisError::SingularStiffness { .. }) => (),
        other => panic!("{other:?}"),
    };
    e(stiffness(&net, &opts).map(|_| ()));
    e(stiffness_dense(&net, &opts).map(|_| ()));
    let error = StiffnessOptions {
        floppy: dem_analysis::FloppyPolicy::Error,
        ..opts
    };
    let count = |r: Result<dem_analysis::Stiffness, AnalysisError>| match r {
        Err(AnalysisError::FloppyModes { count, .. }) => count,
        other => panic!("{other:?}"),
    };
    assert_eq!(count(stiffness(&net, &error)), 77);
    assert_eq!(count(stiffness_dense(&net, &error)), 77);
}

/// Bad input names the field and the allowed range.
#[test]
fn bad_sweeps_name_the_field_and_the_range() {
    let net = fixture();
    let base = RigiditySweep {
        knob: RigidityKnob::KtRatio,
        values: vec![1.0, -0.5],
        kt_ratio: None,
        removed_fraction: 0.0,
        options: StiffnessOptions::default(),
    };
    let err = |s: &RigiditySweep| rigidity_sweep(&net, s).expect_err("invalid").to_string();
    assert_eq!(
        err(&base),
        "stiffness.kt_ratio.values[1] = -0.5: allowed 0..=1e3 (K_T / K_N)"
    );
    let s = RigiditySweep {
        knob: RigidityKnob::RemovedFraction,
        values: vec![0.1, 1.0],
        ..base.clone()
    };
    assert_eq!(
        err(&s),
        "stiffness.removed_fraction.values[1] = 1: allowed 0 <= f < 1 (fraction of contacts)"
    );
    let s = RigiditySweep {
        values: vec![],
        ..base.clone()
    };
    assert!(err(&s).starts_with("stiffness.kt_ratio.values = 0 values: allowed 1..=200"));
    let s = RigiditySweep {
        values: vec![1.0],
        options: StiffnessOptions {
            floppy_tolerance: 2.0,
            ..StiffnessOptions::default()
        },
        ..base.clone()
    };
    assert_eq!(
        err(&s),
        "stiffness.floppy_tolerance = 2: allowed 0 < tolerance < 1"
    );
    let s = RigiditySweep {
        values: vec![1.0],
        options: StiffnessOptions {
            min_contacts: 0,
            ..StiffnessOptions::default()
        },
        ..base.clone()
    };
    assert_eq!(err(&s), "stiffness.min_contacts = 0: allowed 1..=16");
    assert_eq!(
        RigidityKnob::from_name("stiffness.kt")
            .expect_err("unknown")
            .to_string(),
        "knob = stiffness.kt: allowed `stiffness.kt_ratio` or `stiffness.removed_fraction`"
    );
}
