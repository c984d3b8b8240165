//! Builders of hand-made and synthetic networks shared by the tests.
#![allow(dead_code)]

use dem_analysis::{Contact, NetworkSnapshot, Particle};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// An empty snapshot in a rectangular cell `lx x ly`.
pub fn empty(lx: f64, ly: f64, kn: f64, kt: f64) -> NetworkSnapshot {
    NetworkSnapshot {
        step: 0,
        cell_matrix: [lx, 0.0, 0.0, ly],
        kn,
        kt,
        mu: 0.3,
        particles: Vec::new(),
        contacts: Vec::new(),
    }
}

/// Contacts by overlap (`|d| < r_i + r_j + slack`) in a rectangular periodic cell, minimum
/// image, through a cell list; `normal_force = force(overlap)`. Deterministic order (i < j).
pub fn contacts_by_overlap(net: &mut NetworkSnapshot, slack: f64, force: impl Fn(f64) -> f64) {
    let (lx, ly) = (net.cell_matrix[0], net.cell_matrix[3]);
    let rmax = net.particles.iter().map(|p| p.radius).fold(0.0, f64::max);
    let reach = 2.0 * rmax + slack;
    let nx = ((lx / reach).floor() as usize).max(1);
    let ny = ((ly / reach).floor() as usize).max(1);
    let cell_of = |p: &Particle| {
        let cx = ((p.x.rem_euclid(lx) / lx * nx as f64) as usize).min(nx - 1);
        let cy = ((p.y.rem_euclid(ly) / ly * ny as f64) as usize).min(ny - 1);
        (cx, cy)
    };
    let mut cells: Vec<Vec<usize>> = vec![Vec::new(); nx * ny];
    for (k, p) in net.particles.iter().enumerate() {
        let (cx, cy) = cell_of(p);
        cells[cy * nx + cx].push(k);
    }
    let mut contacts = Vec::new();
    for i in 0..net.particles.len() {
        let pi = net.particles[i];
        let (cx, cy) = cell_of(&pi);
        let mut cand: Vec<usize> = Vec::new();
        for dy in -1i64..=1 {
            for dx in -1i64..=1 {
                let x = (cx as i64 + dx).rem_euclid(nx as i64) as usize;
                let y = (cy as i64 + dy).rem_euclid(ny as i64) as usize;
                cand.extend(cells[y * nx + x].iter().copied().filter(|&j| j > i));
            }
        }
        cand.sort_unstable();
        cand.dedup();
        for j in cand {
            let pj = net.particles[j];
            let mut d = [pj.x - pi.x, pj.y - pi.y];
            let sx = -(d[0] / lx).round();
            let sy = -(d[1] / ly).round();
            d[0] += sx * lx;
            d[1] += sy * ly;
            let dist = d[0].hypot(d[1]);
            let overlap = pi.radius + pj.radius - dist;
            if overlap + slack > 0.0 {
                contacts.push(Contact {
                    i: i as u32,
                    j: j as u32,
                    shift: [sx as i32, sy as i32],
                    branch: d,
                    normal_force: force(overlap),
                    tangential_force: 0.0,
                    sliding: false,
                });
            }
        }
    }
    net.contacts = contacts;
}

/// A regular triangular lattice of touching disks of radius `r`: `nx x ny` rectangular unit
/// cells `2r x 2 sqrt(3) r` of two disks each; every disk has 6 contacts, each with
/// `normal_force = f`.
pub fn triangular_lattice(
    nx: usize,
    ny: usize,
    r: f64,
    kn: f64,
    kt: f64,
    f: f64,
) -> NetworkSnapshot {
    let (a, b) = (2.0 * r, 2.0 * 3f64.sqrt() * r);
    let mut net = empty(nx as f64 * a, ny as f64 * b, kn, kt);
    for iy in 0..ny {
        for ix in 0..nx {
            let (x0, y0) = (ix as f64 * a, iy as f64 * b);
            net.particles.push(Particle {
                x: x0,
                y: y0,
                radius: r,
            });
            net.particles.push(Particle {
                x: x0 + r,
                y: y0 + 0.5 * b,
                radius: r,
            });
        }
    }
    contacts_by_overlap(&mut net, 1e-9 * r, |_| f);
    net
}

/// A seeded disordered network: a triangular lattice of `nx x ny` unit cells (2 disks each,
/// spacing 1) with positions perturbed by up to `jitter`, radii `0.5 + overlap/2 +- spread`,
/// contacts by overlap with `normal_force = kn * overlap`, then every `drop_every`-th contact
/// removed (0: none).
pub fn disordered(
    nx: usize,
    ny: usize,
    seed: u64,
    jitter: f64,
    overlap: f64,
    spread: f64,
    drop_every: usize,
) -> NetworkSnapshot {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let kn = 1.0e4;
    let (a, b) = (1.0, 3f64.sqrt());
    let mut net = empty(nx as f64 * a, ny as f64 * b, kn, kn);
    for iy in 0..ny {
        for ix in 0..nx {
            for (ox, oy) in [(0.0, 0.0), (0.5, 0.5 * b)] {
                let x = ix as f64 * a + ox + jitter * (2.0 * rng.random::<f64>() - 1.0);
                let y = iy as f64 * b + oy + jitter * (2.0 * rng.random::<f64>() - 1.0);
                let radius = 0.5 + 0.5 * overlap + spread * (2.0 * rng.random::<f64>() - 1.0);
                net.particles.push(Particle { x, y, radius });
            }
        }
    }
    contacts_by_overlap(&mut net, 0.0, |h| kn * h);
    if drop_every > 0 {
        let mut k = 0;
        net.contacts.retain(|_| {
            k += 1;
            k % drop_every != 0
        });
    }
    for (k, c) in net.contacts.iter_mut().enumerate() {
        c.tangential_force = 0.1 * c.normal_force * (((k * 7919) % 13) as f64 / 6.0 - 1.0);
        c.sliding = k % 11 == 0;
    }
    net
}

/// Reads a LAMMPS `write_data` file of atom_style sphere (`id type diameter density x y z ix
/// iy iz`) into a snapshot of a square periodic cell; contacts by overlap with `kn`.
pub fn read_lammps(path: &std::path::Path, kn: f64) -> Option<NetworkSnapshot> {
    let text = std::fs::read_to_string(path).ok()?;
    let mut lo_hi = [[0.0; 2]; 2];
    let mut in_atoms = false;
    let mut particles = Vec::new();
    for line in text.lines() {
        let w: Vec<&str> = line.split_whitespace().collect();
        if w.len() == 4 && w[2] == "xlo" {
            lo_hi[0] = [w[0].parse().ok()?, w[1].parse().ok()?];
        } else if w.len() == 4 && w[2] == "ylo" {
            lo_hi[1] = [w[0].parse().ok()?, w[1].parse().ok()?];
        } else if line.starts_with("Atoms") {
            in_atoms = true;
        } else if in_atoms && w.len() >= 7 {
            let id: usize = w[0].parse().ok()?;
            let d: f64 = w[2].parse().ok()?;
            let x: f64 = w[4].parse().ok()?;
            let y: f64 = w[5].parse().ok()?;
            particles.push((
                id,
                Particle {
                    x,
                    y,
                    radius: 0.5 * d,
                },
            ));
        } else if in_atoms && !w.is_empty() && w[0].chars().next()?.is_alphabetic() {
            in_atoms = false;
        }
    }
    particles.sort_by_key(|p| p.0);
    let mut net = empty(lo_hi[0][1] - lo_hi[0][0], lo_hi[1][1] - lo_hi[1][0], kn, kn);
    net.particles = particles.into_iter().map(|p| p.1).collect();
    contacts_by_overlap(&mut net, 0.0, |h| kn * h);
    Some(net)
}

/// Relative Frobenius distance of two 3x3 matrices.
pub fn rel_diff(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> f64 {
    let (mut num, mut den) = (0.0, 0.0);
    for r in 0..3 {
        for c in 0..3 {
            num += (a[r][c] - b[r][c]).powi(2);
            den += b[r][c].powi(2);
        }
    }
    (num / den).sqrt()
}
