//! Bad input: the error names the record, the value and what is allowed.

mod common;

use common::triangular_lattice;
use dem_analysis::{NetworkSnapshot, StiffnessOptions, stiffness};
use dem_msgs::{ContactRecord, ParticleRecord};

fn lattice() -> NetworkSnapshot {
    triangular_lattice(4, 3, 0.5, 1.0e4, 1.0e4, 1.0)
}

fn err_of(net: &NetworkSnapshot) -> String {
    let e = net.validate().unwrap_err().to_string();
    // stiffness validates too
    assert_eq!(
        stiffness(net, &StiffnessOptions::default())
            .unwrap_err()
            .to_string(),
        e
    );
    e
}

#[test]
fn nan_and_inf_are_named() {
    let mut net = lattice();
    net.particles[5].x = f64::NAN;
    assert_eq!(err_of(&net), "particles[5].x = NaN: must be finite");
    let mut net = lattice();
    net.contacts[17].normal_force = f64::INFINITY;
    assert_eq!(
        err_of(&net),
        "contacts[17].normal_force = inf: must be finite"
    );
    let mut net = lattice();
    net.contacts[3].branch[1] = f64::NAN;
    assert_eq!(err_of(&net), "contacts[3].branch[1] = NaN: must be finite");
    let mut net = lattice();
    net.cell_matrix[2] = f64::NEG_INFINITY;
    assert_eq!(err_of(&net), "cell_matrix[2] = -inf: must be finite");
}

#[test]
fn missing_particle_is_named() {
    let mut net = lattice();
    net.contacts[17].j = 900;
    assert_eq!(
        err_of(&net),
        "contacts[17].j = 900: no such particle (24 particles, allowed 0..=23)"
    );
    let mut net = lattice();
    net.contacts[0].i = 24;
    assert_eq!(
        err_of(&net),
        "contacts[0].i = 24: no such particle (24 particles, allowed 0..=23)"
    );
}

#[test]
fn zero_branch_and_ranges_are_named() {
    let mut net = lattice();
    net.contacts[9].branch = [0.0, 0.0];
    assert!(err_of(&net).starts_with("contacts[9].branch = [0.0, 0.0]: must be a non-zero vector"));
    let mut net = lattice();
    net.contacts[2].normal_force = -1.0;
    assert_eq!(
        err_of(&net),
        "contacts[2].normal_force = -1: must be >= 0 (repulsive)"
    );
    let mut net = lattice();
    net.kt = -1.0;
    assert_eq!(err_of(&net), "kt = -1: must be >= 0");
    let mut net = lattice();
    net.particles[4].radius = -0.5;
    assert_eq!(err_of(&net), "particles[4].radius = -0.5: must be > 0");
    let mut net = lattice();
    net.cell_matrix = [1.0, 0.0, 0.0, -1.0];
    assert!(err_of(&net).contains("det H must be > 0"));
    let mut net = lattice();
    net.contacts[1].j = net.contacts[1].i;
    net.contacts[1].shift = [0, 0];
    assert!(err_of(&net).starts_with("contacts[1].j = "));
}

#[test]
fn options_are_checked() {
    let opts = StiffnessOptions {
        floppy_tolerance: 0.0,
        ..Default::default()
    };
    let e = stiffness(&lattice(), &opts).unwrap_err().to_string();
    assert_eq!(e, "options.floppy_tolerance = 0: must be in (0, 1)");
}

#[test]
fn from_records_and_json() {
    let net = lattice();
    let particles: Vec<ParticleRecord> = net
        .particles
        .iter()
        .map(|p| ParticleRecord {
            x: p.x,
            y: p.y,
            radius: p.radius,
            mass: 1.0,
            ..Default::default()
        })
        .collect();
    let contacts: Vec<ContactRecord> = net
        .contacts
        .iter()
        .map(|c| ContactRecord {
            i: c.i,
            j: c.j,
            shift: c.shift,
            branch: c.branch,
            normal_force: c.normal_force,
            tangential_force: c.tangential_force,
            overlap: 0.0,
            sliding: u8::from(c.sliding),
            _reserved: [0; 7],
        })
        .collect();
    let back = NetworkSnapshot::from_records(
        net.step,
        net.cell_matrix,
        net.kn,
        net.kt,
        net.mu,
        &particles,
        &contacts,
    );
    assert_eq!(back, net);
    let json = serde_json::to_string(&net).unwrap();
    let parsed: NetworkSnapshot = serde_json::from_str(&json).unwrap();
    assert_eq!(parsed, net);
    let bad = json.replacen("\"kn\"", "\"kn_typo\": 1, \"kn\"", 1);
    let err = serde_json::from_str::<NetworkSnapshot>(&bad)
        .unwrap_err()
        .to_string();
    assert!(err.contains("kn_typo"), "{err}");
}
