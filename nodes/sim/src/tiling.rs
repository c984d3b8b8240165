//! Periodic tiling: a `k x k` copy of a periodic packing is the same packing in a bigger cell
//! (used to scale benchmarks and to give tests enough disks for several parallel chunks).

use crate::cell::{Cell, Vec2};
use crate::error::{SimError, SimResult};
use crate::particles::Particles;

/// Tiles `particles` in `cell` `k x k` times. Velocities, spins, masses and radii are copied;
/// net forces are reset (they are recomputed on the next evaluation).
pub fn tile(particles: &Particles, cell: &Cell, k: usize) -> SimResult<(Particles, Cell)> {
    if k == 0 || k > 1000 {
        return Err(SimError::invalid("replicate", k, "1..=1000"));
    }
    let n = particles.len();
    if n.saturating_mul(k * k) > Particles::MAX_DISKS {
        return Err(SimError::invalid(
            "replicate",
            k,
            format!(
                "at most {} for {n} disks ({} disks in all, the pair list's 32-bit indices)",
                (Particles::MAX_DISKS / n.max(1)).isqrt(),
                Particles::MAX_DISKS
            ),
        ));
    }
    let mut out = Particles::default();
    for b in 0..k {
        for a in 0..k {
            let offset = Vec2::new(a as f64, b as f64);
            for p in 0..n {
                let s = particles.s[p];
                let wrapped = Vec2::new(s.x - s.x.floor(), s.y - s.y.floor());
                out.s.push((wrapped + offset) / k as f64);
            }
            out.radius.extend_from_slice(&particles.radius);
            out.mass.extend_from_slice(&particles.mass);
            out.inertia.extend_from_slice(&particles.inertia);
            out.v.extend_from_slice(&particles.v);
            out.omega.extend_from_slice(&particles.omega);
        }
    }
    out.force = vec![Vec2::zeros(); out.s.len()];
    out.torque = vec![0.0; out.s.len()];
    let mut big = Cell::from_matrix(cell.h * k as f64);
    big.h_ref = cell.h_ref * k as f64;
    big.l = cell.l;
    Ok((out, big))
}
