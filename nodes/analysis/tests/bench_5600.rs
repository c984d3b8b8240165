//! Timing of assembly + factorisation + floppy-mode check + condensation on 5600-disk
//! networks (goal <= 1 s; the assertion allows 5 s for a loaded CI machine). Prints the times.

mod common;

use std::path::Path;
use std::time::Instant;

use common::{disordered, read_lammps};
use dem_analysis::{StiffnessOptions, stiffness};

fn run(name: &str, net: &dem_analysis::NetworkSnapshot) -> f64 {
    let started = Instant::now();
    let s = stiffness(net, &StiffnessOptions::default()).unwrap();
    let t = started.elapsed().as_secs_f64();
    let again = stiffness(net, &StiffnessOptions::default()).unwrap();
    assert_eq!(s, again, "not deterministic");
    println!(
        "{name}: {} disks, {} contacts, {} non-rattlers, {} rattlers, {} active contacts, {} DOFs, {} floppy modes: {:.3} s\n  C = {:?}",
        net.particles.len(),
        net.contacts.len(),
        s.active_particles,
        s.rattlers.len(),
        s.active_contacts,
        s.dofs,
        s.floppy_modes.len(),
        t,
        s.c
    );
    assert!(s.c.iter().flatten().all(|v| v.is_finite()));
    t
}

#[test]
fn synthetic_5600() {
    // 70 x 40 unit cells of 2 disks: a perturbed polydisperse lattice, every 3rd contact dropped
    let net = disordered(70, 40, 42, 0.05, 0.05, 0.04, 3);
    assert_eq!(net.particles.len(), 5600);
    let t = run("synthetic 5600", &net);
    assert!(t < 5.0, "{t} s");
}

#[test]
fn lammps_dense5600() {
    let path = Path::new("/work/shared/bench/dense5600.data");
    let Some(net) = read_lammps(path, 1.0e4) else {
        println!("SKIPPED: {} not readable", path.display());
        return;
    };
    assert_eq!(net.particles.len(), 5600);
    let t = run("LAMMPS dense5600", &net);
    let g = dem_analysis::geometric_effect(&net, &StiffnessOptions::default()).unwrap();
    println!(
        "  geometric term (kappa ~ 1e4): relative change of C {:.3e}",
        g.relative_change
    );
    assert!(t < 5.0, "{t} s");
}
