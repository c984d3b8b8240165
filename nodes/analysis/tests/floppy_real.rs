//! Singular stiffness on a real low-coordination network (DESIGN §7, "singular stiffness"):
//! the contact network of a 64-disk B4 specimen (frictional preparation, kappa = 1e4, z* about
//! 3.3; `tests/fixtures/b4_64_network.json`, reproduced from its recipe by
//! `tests/tests/network_fixture.rs` of the workspace) made locally hypostatic. With
//! `FloppyPolicy::Error` the analysis stops with `FloppyModes`, whose message names the cause
//! and the knobs (`stiffness.floppy`, `stiffness.min_contacts`); with `FloppyPolicy::Condense`
//! it returns a finite, positive-definite C that the dense pseudo-inverse confirms.

mod common;

use common::rel_diff;
use dem_analysis::{
    AnalysisError, FloppyPolicy, NetworkSnapshot, StiffnessOptions, find_rattlers, stiffness,
    stiffness_dense,
};

fn fixture() -> NetworkSnapshot {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/b4_64_network.json");
    let text = std::fs::read_to_string(&path).expect("the B4 network fixture is committed");
    serde_json::from_str(&text).expect("the fixture is a network snapshot")
}

fn error_policy(min_contacts: usize) -> StiffnessOptions {
    StiffnessOptions {
        floppy: FloppyPolicy::Error,
        min_contacts,
        ..StiffnessOptions::default()
    }
}

/// The energy form of C is positive definite: every eigenvalue of the symmetric 3x3 > 0.
fn positive_definite(form: &[[f64; 3]; 3]) -> bool {
    let m = nalgebra::Matrix3::from_fn(|a, b| form[a][b]);
    m.symmetric_eigenvalues().iter().all(|&l| l > 0.0)
}

fn assert_message_names_cause_and_knobs(err: &AnalysisError) {
    let text = err.to_string();
    for needle in [
        "floppy mode(s)",
        "hypostatic",
        "K_uu is singular",
        "`stiffness.floppy = \"condense\"`",
        "`stiffness.min_contacts`",
    ] {
        assert!(text.contains(needle), "`{needle}` missing from: {text}");
    }
}

/// The specimen as prepared is rigid: every non-rattler is held by its contacts.
#[test]
fn real_b4_network_is_rigid_as_prepared() {
    let net = fixture();
    let s = stiffness(&net, &error_policy(2)).expect("a prepared specimen has no floppy mode");
    assert!(s.floppy_modes.is_empty());
    assert!(s.c.iter().flatten().all(|v| v.is_finite()));
    assert!(positive_definite(&s.energy_form));
    // low coordination: z* = 2 N_c / N* between 3 (isostatic for frictional disks) and 4
    let z_star = 2.0 * s.active_contacts as f64 / s.active_particles as f64;
    assert!(z_star > 3.0 && z_star < 3.6, "z* = {z_star}");
}

/// Contacts removed around the centre of the cell, nearest first, until the network has a
/// floppy mode: a few disks there are no longer pinned (a bridge of disks with two contacts
/// each, which survives the rattler threshold of 2). The rest still spans the cell.
#[test]
fn locally_thinned_network_has_floppy_modes_error_or_condensed() {
    let mut net = fixture();
    let (h, n) = (net.cell_matrix, net.particles.len());
    let centre = (0.5 * (h[0] + h[1]), 0.5 * (h[2] + h[3]));
    let mut order: Vec<(f64, usize)> = net
        .contacts
        .iter()
        .enumerate()
        .filter(|(_, c)| c.normal_force > 0.0)
        .map(|(k, c)| {
            let p = net.particles[c.i as usize];
            let mid = (p.x + 0.5 * c.branch[0], p.y + 0.5 * c.branch[1]);
            ((mid.0 - centre.0).hypot(mid.1 - centre.1), k)
        })
        .collect();
    order.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let mut found = None;
    for (removed, &(_, k)) in order.iter().enumerate() {
        net.contacts[k].normal_force = 0.0;
        let s = stiffness(&net, &StiffnessOptions::default())
            .unwrap_or_else(|e| panic!("after {} removals: {e}", removed + 1));
        if !s.floppy_modes.is_empty() {
            found = Some((removed + 1, s));
            break;
        }
    }
    let (removed, condensed) = found.expect("thinning makes the network floppy");
    eprintln!(
        "floppy after removing {removed} of {} force-carrying contacts: {} mode(s), disks {:?}; {} rattlers; C = {:?}",
        order.len(),
        condensed.floppy_modes.len(),
        condensed.floppy_particles(),
        condensed.rattlers.len(),
        condensed.c
    );
    let floppy = condensed.floppy_particles();
    assert!(!floppy.is_empty() && floppy.len() < n / 4, "{floppy:?}");
    // hypostatic there: the floppy disks have fewer constraints (2 per force-carrying contact
    // between non-rattlers that touches them) than degrees of freedom (3 each)
    let active = find_rattlers(&net, 2).active_contacts;
    let touching = active
        .iter()
        .filter(|&&k| {
            let c = net.contacts[k];
            floppy.contains(&c.i) || floppy.contains(&c.j)
        })
        .count();
    assert!(
        2 * touching < 3 * floppy.len(),
        "{touching} contacts hold the {} floppy disks",
        floppy.len()
    );
    // Condense: finite, positive definite, and the dense pseudo-inverse agrees
    assert!(condensed.c.iter().flatten().all(|v| v.is_finite()));
    assert!(condensed.s.iter().flatten().all(|v| v.is_finite()));
    assert!(positive_definite(&condensed.energy_form));
    let dense = stiffness_dense(&net, &StiffnessOptions::default()).expect("dense path");
    assert_eq!(dense.floppy_modes.len(), condensed.floppy_modes.len());
    assert_eq!(dense.floppy_particles(), floppy);
    assert!(
        rel_diff(&condensed.c, &dense.c) < 1e-9,
        "{:?} vs {:?}",
        condensed.c,
        dense.c
    );
    // Error: FloppyModes with the same disks, a message with the cause and the knobs
    let err = stiffness(&net, &error_policy(2)).expect_err("floppy modes are an error");
    match &err {
        AnalysisError::FloppyModes { count, particles } => {
            assert_eq!(*count, condensed.floppy_modes.len());
            assert_eq!(particles, &floppy);
        }
        other => panic!("{other}"),
    }
    assert_message_names_cause_and_knobs(&err);
    // the dense path raises the same error
    let dense_err = stiffness_dense(&net, &error_policy(2)).expect_err("dense: error too");
    assert!(
        matches!(dense_err, AnalysisError::FloppyModes { .. }),
        "{dense_err}"
    );
    // the other knob: a higher rattler threshold removes the under-connected disks
    let strict = stiffness(&net, &error_policy(3));
    match strict {
        Ok(s) => assert!(s.floppy_modes.is_empty()),
        Err(e) => assert!(
            !matches!(e, AnalysisError::FloppyModes { .. }),
            "min_contacts = 3 still floppy: {e}"
        ),
    }
}

/// A disk left with a single force-carrying contact (one of its two removed) is a rattler with
/// the default threshold, and a floppy mode (rolling on its contact) with `min_contacts = 1`:
/// an error naming the knobs with `Error`, and with `Condense` the same C as without it (the
/// mode carries no energy under any strain).
#[test]
fn one_contact_disk_is_floppy_unless_min_contacts_removes_it() {
    let mut net = fixture();
    let mut count = vec![0usize; net.particles.len()];
    for c in net.contacts.iter().filter(|c| c.normal_force > 0.0) {
        count[c.i as usize] += 1;
        count[c.j as usize] += 1;
    }
    // the first contact whose two disks have 2 and >= 4 contacts: removing it leaves one
    // disk hanging on one contact and its partner still well held
    let k = net
        .contacts
        .iter()
        .position(|c| {
            let (a, b) = (count[c.i as usize], count[c.j as usize]);
            c.normal_force > 0.0 && ((a == 2 && b >= 4) || (b == 2 && a >= 4))
        })
        .expect("the B4 specimen has disks with two contacts");
    let c = net.contacts[k];
    let lone = if count[c.i as usize] == 2 { c.i } else { c.j };
    net.contacts[k].normal_force = 0.0;

    let rigid = stiffness(&net, &error_policy(2)).expect("threshold 2: a rattler, not floppy");
    assert!(rigid.rattlers.contains(&lone));

    let err = stiffness(&net, &error_policy(1)).expect_err("threshold 1: floppy");
    match &err {
        AnalysisError::FloppyModes { count, particles } => {
            assert!(*count >= 1);
            assert!(particles.contains(&lone), "{particles:?} lacks {lone}");
        }
        other => panic!("{other}"),
    }
    assert_message_names_cause_and_knobs(&err);

    let condensed = stiffness(
        &net,
        &StiffnessOptions {
            min_contacts: 1,
            ..StiffnessOptions::default()
        },
    )
    .expect("Condense gives C");
    assert!(condensed.floppy_particles().contains(&lone));
    assert!(condensed.c.iter().flatten().all(|v| v.is_finite()));
    assert!(
        rel_diff(&condensed.c, &rigid.c) < 1e-9,
        "{:?} vs {:?}",
        condensed.c,
        rigid.c
    );
}
