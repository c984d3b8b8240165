//! Contact detection and contact forces (paper §2): for every candidate pair, the overlap
//! `h_N = R_i + R_j - |l_ij|`; when `h_N > 0`
//!
//! * normal: `F_N = max(0, K_N h_N + alpha_N dh_N/dt)` (unilateral, no attraction);
//! * tangential: `u_T += v_T dt` (incremental, a scalar along the rotating tangent
//!   `t = (-n_y, n_x)`), `F_T = -K_T u_T`, projected on `|F_T| <= mu F_N` (the clipped total);
//!
//! Forces are evaluated after the drift with the mid-step velocities: the tangential increment
//! is then the exact displacement increment of the drift, and the dashpot lags by half a step
//! (first order in `dt`, as in LAMMPS' granular styles). A dashpot fed with velocities
//! *predicted* at the end of the step is second order for an isolated collision but, in a
//! packing, feeds a period-2 force oscillation that the integer-step velocities do not show;
//! it is deliberately not used. Both parts use
//! the relative velocity of the contact point of `j` with respect to `i`
//! `v_rel = v'_j - v'_i + L l_ij - (omega_i R_i + omega_j R_j) t` — the affine term `L l_ij`
//! enters every contact, interior or across the boundary. A pair that is not touching loses its
//! history. The force on `j` is `F_N n + F_T t`, on `i` its opposite; both disks receive the
//! torque `-R F_T`.

use rayon::prelude::*;

use crate::cell::{Mat2, Vec2};
use crate::neighbors::Pair;
use crate::params::ContactLaw;
use crate::particles::Particles;

/// Pairs per parallel task: fixed, so results never depend on the number of threads.
pub const PAIR_CHUNK: usize = 2048;

/// The worst overlap seen in a force pass: ratio to the smaller diameter and its pair index.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WorstOverlap {
    /// `h_N / min(2 R_i, 2 R_j)`; NaN is reported as infinite.
    pub ratio: f64,
    /// Index of the pair in the neighbour list.
    pub pair: usize,
}

/// Inputs of the force pass that are not per pair.
pub struct ForceInputs<'a> {
    /// The contact law.
    pub law: &'a ContactLaw,
    /// Physical positions `r = H s`.
    pub r: &'a [Vec2],
    /// Cell matrix.
    pub h: &'a Mat2,
    /// Velocity gradient.
    pub l: &'a Mat2,
    /// Time step (for the tangential increment).
    pub dt: f64,
}

/// Evaluates every pair; writes `F_N`, `F_T`, the force on `j` and updates `u_T`. Returns the
/// worst overlap (for blow-up detection).
pub fn contact_forces(
    inp: &ForceInputs<'_>,
    particles: &Particles,
    pairs: &[Pair],
    ut: &mut [f64],
    fnorm: &mut [f64],
    ftan: &mut [f64],
    force_on_j: &mut [Vec2],
) -> WorstOverlap {
    let law = inp.law;
    let frictional = law.mu > 0.0;
    let damped = law.zeta > 0.0;
    let alpha_global = law.alpha_global();
    let per_pair_alpha = matches!(law.damping, crate::params::DampingModel::PerPairReducedMass);
    let (a1, a2) = (inp.h.column(0).into_owned(), inp.h.column(1).into_owned());
    pairs
        .par_chunks(PAIR_CHUNK)
        .zip(ut.par_chunks_mut(PAIR_CHUNK))
        .zip(fnorm.par_chunks_mut(PAIR_CHUNK))
        .zip(ftan.par_chunks_mut(PAIR_CHUNK))
        .zip(force_on_j.par_chunks_mut(PAIR_CHUNK))
        .enumerate()
        .map(|(chunk, ((((pairs, ut), fnorm), ftan), fj))| {
            let mut worst = WorstOverlap::default();
            for k in 0..pairs.len() {
                let p = pairs[k];
                let (i, j) = (p.i as usize, p.j as usize);
                let l = inp.r[j] - inp.r[i] + a1 * p.n1 as f64 + a2 * p.n2 as f64;
                let (ri, rj) = (particles.radius[i], particles.radius[j]);
                let sum = ri + rj;
                let d2 = l.norm_squared();
                if d2 >= sum * sum || d2.is_nan() {
                    if d2.is_nan() {
                        worst = WorstOverlap {
                            ratio: f64::INFINITY,
                            pair: chunk * PAIR_CHUNK + k,
                        };
                    }
                    ut[k] = 0.0;
                    fnorm[k] = 0.0;
                    ftan[k] = 0.0;
                    fj[k] = Vec2::zeros();
                    continue;
                }
                let dist = d2.sqrt();
                let n = l / dist;
                let t = Vec2::new(-n.y, n.x);
                let h = sum - dist;
                let ratio = h / (2.0 * ri.min(rj));
                if ratio > worst.ratio {
                    worst = WorstOverlap {
                        ratio,
                        pair: chunk * PAIR_CHUNK + k,
                    };
                }
                let dv = particles.v[j] - particles.v[i] + inp.l * l;
                let spin = particles.omega[i] * ri + particles.omega[j] * rj;
                let mut f_n = law.kn * h;
                if damped {
                    let hdot = -dv.dot(&n);
                    let alpha = if per_pair_alpha {
                        law.alpha(particles.mass[i], particles.mass[j])
                    } else {
                        alpha_global
                    };
                    f_n += alpha * hdot;
                }
                let f_n = f_n.max(0.0);
                let mut f_t = 0.0;
                if frictional {
                    let vt = dv.dot(&t) - spin;
                    let mut u = ut[k] + vt * inp.dt;
                    f_t = -law.kt * u;
                    let bound = law.mu * f_n;
                    if f_t.abs() > bound {
                        f_t = bound.copysign(f_t);
                        u = -f_t / law.kt;
                    }
                    ut[k] = u;
                } else {
                    ut[k] = 0.0;
                }
                fnorm[k] = f_n;
                ftan[k] = f_t;
                fj[k] = n * f_n + t * f_t;
            }
            worst
        })
        .reduce(WorstOverlap::default, |a, b| {
            // exact and order-independent: larger ratio wins, ties by smaller pair index
            if b.ratio > a.ratio || (b.ratio == a.ratio && b.pair < a.pair && b.ratio > 0.0) {
                b
            } else {
                a
            }
        })
}
