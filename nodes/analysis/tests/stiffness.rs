//! The elastic stiffness: closed form on a triangular lattice, energy of the assembly, sparse
//! against dense condensation, rattlers and floppy modes, determinism.

mod common;

use common::{disordered, empty, rel_diff, triangular_lattice};
use dem_analysis::{
    AnalysisError, Assembly, Contact, FloppyPolicy, Particle, StiffnessOptions, find_rattlers,
    geometric_effect, stiffness, stiffness_dense,
};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * b.abs().max(1e-300)
}

/// Triangular lattice, spacing l = 2R, area per disk 2 sqrt(3) R^2, 3 contacts per disk at
/// 0/60/120 degrees. Affine deformation (Bravais lattice, centro-symmetric, 6-fold):
/// isotropic compression e I: W/A = 2 B e^2 with W per disk = 6 R^2 K_N e^2, so
/// B = sqrt(3)/2 K_N; shear e12 = g: W per disk = 3 R^2 (K_N + K_T) g^2 = 2 G g^2 A_disk, so
/// G = sqrt(3)/4 (K_N + K_T). C1111 = B + G, C1122 = B - G, C[2][2] = 2 G (tensor shear).
#[test]
fn triangular_lattice_closed_form() {
    for (nx, ny, r, kn, kt) in [(4, 3, 0.5, 1.0e4, 1.0e4), (6, 4, 0.7, 1.0e3, 370.0)] {
        let net = triangular_lattice(nx, ny, r, kn, kt, 2.5);
        assert!(net.contacts.len() == 3 * net.particles.len());
        let s = stiffness(&net, &StiffnessOptions::default()).unwrap();
        assert!(s.rattlers.is_empty() && s.floppy_modes.is_empty());
        assert_eq!(s.active_particles, 2 * nx * ny);
        let b = 3f64.sqrt() / 2.0 * kn;
        let g = 3f64.sqrt() / 4.0 * (kn + kt);
        let c = s.c;
        let tol = 1e-9;
        assert!(
            close(0.5 * (c[0][0] + c[0][1]), b, tol),
            "bulk {c:?} vs {b}"
        );
        assert!(
            close(0.5 * (c[1][1] + c[1][0]), b, tol),
            "bulk {c:?} vs {b}"
        );
        assert!(close(0.5 * c[2][2], g, tol), "shear {c:?} vs {g}");
        assert!(close(c[0][0], b + g, tol) && close(c[1][1], b + g, tol));
        assert!((c[0][1] - (b - g)).abs() <= tol * b && (c[1][0] - (b - g)).abs() <= tol * b);
        for (x, y) in [(0, 2), (1, 2), (2, 0), (2, 1)] {
            assert!(
                c[x][y].abs() <= tol * b,
                "coupling C[{x}][{y}] = {}",
                c[x][y]
            );
        }
        // S is the inverse, and the elastic strain of an isotropic stress is isotropic
        let e = s.elastic_strain([1.0, 1.0, 0.0]);
        assert!(close(e[0], 1.0 / (2.0 * b), 1e-9) && close(e[1], 1.0 / (2.0 * b), 1e-9));
        // the dense path agrees
        let d = stiffness_dense(&net, &StiffnessOptions::default()).unwrap();
        assert!(rel_diff(&d.c, &s.c) < 1e-10);
    }
}

/// The geometric term on the lattice: under affine strain it adds -(F_N/2|l|) (dl.t)^2, i.e.
/// K_T -> K_T - F_N/l in the shear modulus: G = sqrt(3)/4 (K_N + K_T - F_N/(2R)); B unchanged.
#[test]
fn triangular_lattice_geometric_term() {
    let (r, kn, kt, f) = (0.5, 1.0e3, 1.0e3, 10.0);
    let net = triangular_lattice(4, 3, r, kn, kt, f);
    let eff = geometric_effect(&net, &StiffnessOptions::default()).unwrap();
    assert!(eff.with.geometric && !eff.without.geometric);
    let c = eff.with.c;
    let b = 3f64.sqrt() / 2.0 * kn;
    let g = 3f64.sqrt() / 4.0 * (kn + kt - f / (2.0 * r));
    assert!(close(0.5 * (c[0][0] + c[0][1]), b, 1e-9), "{c:?}");
    assert!(close(0.5 * c[2][2], g, 1e-9), "{c:?} vs G {g}");
    // order 1/kappa: F/(K_N l) = 0.01
    assert!(
        eff.relative_change > 1e-3 && eff.relative_change < 1e-2,
        "{}",
        eff.relative_change
    );
}

/// `1/2 x^T K x` of the assembly equals the energy of the documented contact law, with
/// `dU = u_j - u_i - (theta_i R_i + theta_j R_j) t - deps . l`, for random DOFs and strains.
#[test]
fn assembly_energy_matches_contact_law() {
    let net = disordered(4, 6, 7, 0.03, 0.08, 0.02, 5);
    net.validate().unwrap();
    for geometric in [false, true] {
        let opts = StiffnessOptions {
            geometric,
            ..Default::default()
        };
        let asm = Assembly::new(&net, &opts).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..5 {
            let x: Vec<f64> = (0..asm.n).map(|_| rng.random::<f64>() - 0.5).collect();
            let e = [
                rng.random::<f64>() - 0.5,
                rng.random::<f64>() - 0.5,
                rng.random::<f64>() - 0.5,
            ];
            let dof = |p: usize, k: usize| asm.particle_dofs[p][k].map_or(0.0, |d| x[d]);
            let mut w = 0.0;
            for &k in &asm.rattlers.active_contacts {
                let c = &net.contacts[k];
                let (i, j) = (c.i as usize, c.j as usize);
                let l = c.branch;
                let len = l[0].hypot(l[1]);
                let n = [l[0] / len, l[1] / len];
                let t = [-n[1], n[0]];
                let el = [e[0] * l[0] + e[2] * l[1], e[2] * l[0] + e[1] * l[1]];
                let (ri, rj) = (net.particles[i].radius, net.particles[j].radius);
                let rot = dof(i, 2) * ri + dof(j, 2) * rj;
                let dl = [dof(j, 0) - dof(i, 0) - el[0], dof(j, 1) - dof(i, 1) - el[1]];
                let du = [dl[0] - rot * t[0], dl[1] - rot * t[1]];
                let un = du[0] * n[0] + du[1] * n[1];
                let ut = du[0] * t[0] + du[1] * t[1];
                w += 0.5 * (net.kn * un * un + net.kt * ut * ut);
                if geometric {
                    let lt = dl[0] * t[0] + dl[1] * t[1];
                    w -= 0.5 * c.normal_force / len * lt * lt;
                }
            }
            let wa = asm.energy(&x, e);
            assert!(close(wa, w, 1e-12), "{wa} vs {w}");
        }
    }
}

/// Sparse condensation against the dense pseudo-inverse on a ~50-disk disordered network
/// (perturbed lattice, polydisperse, some contacts removed: non-affine but rigid).
#[test]
fn sparse_matches_dense_on_disordered_network() {
    for (seed, drop) in [(1, 4), (2, 5), (3, 0)] {
        let net = disordered(4, 6, seed, 0.04, 0.06, 0.03, drop);
        for geometric in [false, true] {
            let opts = StiffnessOptions {
                geometric,
                ..Default::default()
            };
            let s = stiffness(&net, &opts).unwrap();
            let d = stiffness_dense(&net, &opts).unwrap();
            assert!(
                s.floppy_modes.is_empty() && d.floppy_modes.is_empty(),
                "{:?}",
                s.floppy_modes
            );
            assert_eq!(s.rattlers, d.rattlers);
            let diff = rel_diff(&s.c, &d.c);
            assert!(
                diff < 1e-10,
                "seed {seed}: sparse {:?} dense {:?} rel {diff:e}",
                s.c,
                d.c
            );
            assert!(rel_diff(&s.s, &d.s) < 1e-10);
            // not affine: condensation lowers the stiffness below K_ee/A
            let asm = Assembly::new(&net, &opts).unwrap();
            let affine = asm.kee[0][0] / s.area;
            assert!(
                s.energy_form[0][0] < (1.0 - 1e-3) * affine,
                "{} vs affine {affine}",
                s.energy_form[0][0]
            );
            // C S = I
            for a in 0..3 {
                for b in 0..3 {
                    let v: f64 = (0..3).map(|k| s.c[a][k] * s.s[k][b]).sum();
                    assert!((v - if a == b { 1.0 } else { 0.0 }).abs() < 1e-12);
                }
            }
        }
    }
}

/// Bit-identical results run to run.
#[test]
fn deterministic() {
    let net = disordered(6, 8, 11, 0.04, 0.06, 0.03, 6);
    let a = stiffness(&net, &StiffnessOptions::default()).unwrap();
    for _ in 0..3 {
        let b = stiffness(&net, &StiffnessOptions::default()).unwrap();
        for r in 0..3 {
            for c in 0..3 {
                assert_eq!(a.c[r][c].to_bits(), b.c[r][c].to_bits());
            }
        }
    }
}

fn contact(net: &dem_analysis::NetworkSnapshot, i: u32, j: u32, f: f64) -> Contact {
    let (pi, pj) = (net.particles[i as usize], net.particles[j as usize]);
    Contact {
        i,
        j,
        shift: [0, 0],
        branch: [pj.x - pi.x, pj.y - pi.y],
        normal_force: f,
        tangential_force: 0.0,
        sliding: false,
    }
}

/// A chain hanging off a rigid lattice (A touches the lattice and B, B touches only A) is
/// removed recursively; a disk whose second contact carries no force is a rattler too.
#[test]
fn rattlers_removed_recursively() {
    let mut net = triangular_lattice(4, 3, 0.5, 1.0e4, 1.0e4, 1.0);
    let base = net.particles.len() as u32;
    let p0 = net.particles[0];
    // A above disk 0 (the lattice is packed: geometry is not checked, only the branches)
    net.particles.push(Particle {
        x: p0.x + 0.3,
        y: p0.y + 0.95,
        radius: 0.5,
    });
    net.particles.push(Particle {
        x: p0.x + 0.3,
        y: p0.y + 1.95,
        radius: 0.5,
    });
    net.particles.push(Particle {
        x: p0.x - 0.3,
        y: p0.y - 0.95,
        radius: 0.5,
    });
    let (a, b, c) = (base, base + 1, base + 2);
    let extra = vec![
        contact(&net, 0, a, 1.0),
        contact(&net, a, b, 1.0),
        contact(&net, 0, c, 1.0),
        contact(&net, 1, c, 0.0),
    ];
    net.contacts.extend(extra);
    let r = find_rattlers(&net, 2);
    assert_eq!(r.rattlers, vec![a, b, c]);
    assert_eq!(r.active_contacts.len(), 3 * base as usize);
    let s = stiffness(&net, &StiffnessOptions::default()).unwrap();
    assert_eq!(s.rattlers, vec![a, b, c]);
    assert_eq!(s.active_particles, base as usize);
    let lattice = stiffness(
        &triangular_lattice(4, 3, 0.5, 1.0e4, 1.0e4, 1.0),
        &StiffnessOptions::default(),
    )
    .unwrap();
    assert!(rel_diff(&s.c, &lattice.c) < 1e-12);
    // everything a rattler: a clear error
    let mut lone = empty(10.0, 10.0, 1.0, 1.0);
    lone.particles = vec![
        Particle {
            x: 1.0,
            y: 1.0,
            radius: 0.5,
        },
        Particle {
            x: 2.0,
            y: 1.0,
            radius: 0.5,
        },
    ];
    lone.contacts = vec![contact(&lone, 0, 1, 1.0)];
    let err = stiffness(&lone, &StiffnessOptions::default()).unwrap_err();
    assert!(
        matches!(
            err,
            AnalysisError::NoNetwork {
                particles: 2,
                contacts: 1,
                ..
            }
        ),
        "{err}"
    );
}

/// A periodic chain of N disks along x, disconnected from a rigid lattice. Its 3N DOFs are
/// constrained by N normal conditions (the u_x differences around the ring: rank N - 1) and N
/// tangential ones (`u_y,k+1 - u_y,k = R (theta_k + theta_k+1)`: rank N), so it has
/// 3N - (2N - 1) = N + 1 floppy modes (among them its rigid translation relative to the
/// lattice). Reported with the chain's particles; C computed on the rest agrees with the
/// dense pseudo-inverse; with FloppyPolicy::Error a clear error.
#[test]
fn floppy_chain_detected() {
    let nchain = 4;
    let mut net = triangular_lattice(4, 3, 0.5, 1.0e4, 1.0e4, 1.0);
    let lx = net.cell_matrix[0];
    let base = net.particles.len() as u32;
    let spacing = lx / nchain as f64;
    for k in 0..nchain {
        net.particles.push(Particle {
            x: k as f64 * spacing,
            y: 0.25,
            radius: 0.5 * spacing,
        });
    }
    for k in 0..nchain as u32 {
        let i = base + k;
        let j = base + (k + 1) % nchain as u32;
        let mut c = contact(&net, i, j, 1.0);
        if k + 1 == nchain as u32 {
            c.shift = [1, 0];
            c.branch = [spacing, 0.0];
        }
        net.contacts.push(c);
    }
    let chain: Vec<u32> = (base..base + nchain as u32).collect();
    let s = stiffness(&net, &StiffnessOptions::default()).unwrap();
    let d = stiffness_dense(&net, &StiffnessOptions::default()).unwrap();
    assert_eq!(
        d.floppy_modes.len(),
        nchain + 1,
        "dense {:?}",
        d.floppy_modes
    );
    assert_eq!(
        s.floppy_modes.len(),
        nchain + 1,
        "sparse {:?}",
        s.floppy_modes
    );
    assert_eq!(s.floppy_particles(), chain);
    assert_eq!(d.floppy_particles(), chain);
    assert!(s.c.iter().flatten().all(|v| v.is_finite()));
    assert!(rel_diff(&s.c, &d.c) < 1e-10, "{:?} vs {:?}", s.c, d.c);
    let err = stiffness(
        &net,
        &StiffnessOptions {
            floppy: FloppyPolicy::Error,
            ..Default::default()
        },
    )
    .unwrap_err();
    match err {
        AnalysisError::FloppyModes { count, particles } => {
            assert_eq!(count, nchain + 1);
            assert_eq!(particles, chain);
        }
        other => panic!("{other}"),
    }
    // the chain alone cannot resist e22: no compliance, a clear error (no NaN)
    let mut alone = empty(lx, 5.0, 1.0e4, 1.0e4);
    alone.particles = net.particles[base as usize..].to_vec();
    alone.contacts = net.contacts[net.contacts.len() - nchain..]
        .iter()
        .map(|c| Contact {
            i: c.i - base,
            j: c.j - base,
            ..*c
        })
        .collect();
    let err = stiffness(&alone, &StiffnessOptions::default()).unwrap_err();
    assert!(
        matches!(err, AnalysisError::SingularStiffness { .. }),
        "{err}"
    );
}

/// Networks thinned until they have floppy modes (every 3rd contact dropped): the sparse
/// subspace iteration finds as many modes as the dense eigen-decomposition, on the same
/// particles, and the condensed C agree to 1e-8 (not 1e-10: the thinned networks also have
/// soft non-floppy modes, generalised eigenvalue ~1e-6, and the dense eigenvector errors
/// scale as eps/lambda_min ~ 3e-10).
#[test]
fn floppy_counts_agree_with_dense() {
    let mut total = 0;
    for seed in 0..6 {
        let net = disordered(8, 8, 100 + seed, 0.05, 0.05, 0.04, 3);
        let s = stiffness(&net, &StiffnessOptions::default()).unwrap();
        let d = stiffness_dense(&net, &StiffnessOptions::default()).unwrap();
        assert_eq!(s.floppy_modes.len(), d.floppy_modes.len(), "seed {seed}");
        assert_eq!(s.floppy_particles(), d.floppy_particles(), "seed {seed}");
        assert!(
            rel_diff(&s.c, &d.c) < 1e-8,
            "seed {seed}: {:?} vs {:?}",
            s.c,
            d.c
        );
        total += s.floppy_modes.len();
    }
    assert!(total > 0, "the thinned networks should have floppy modes");
}
