//! Macroscopic stress, compression positive, force/length (2D).
//!
//! * **Love-Weber**: `sigma = (1/A) [ sum_c F_ij (x) l_ij + sum_p m v'_p (x) v'_p ]`, with
//!   `F_ij` the force exerted by `i` on `j` and `l_ij` the branch vector from `i` to `j`
//!   (image shift included).
//! * **Boundary**: `sigma_b = (1/A) [ sum_c F_ij (x) H n_c + sum_p m v' (x) v' ]`, only the
//!   contacts whose branch crosses the cell boundary (`n_c != 0`) contribute: the average of the
//!   forces transmitted across the cell faces. The two differ by `(1/A) sum_p F_p (x) r_p`
//!   (net forces), so they agree in equilibrium — an independent check of both.

use rayon::prelude::*;

use crate::cell::{Mat2, Vec2};
use crate::engine::SimState;
use crate::forces::PAIR_CHUNK;

/// Which stress estimate to compute.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StressKind {
    /// Love-Weber average over all contacts.
    LoveWeber,
    /// Average of the forces across the cell boundary.
    Boundary,
}

/// Contact contribution `sum_c F_ij (x) b_c` with `b_c` the branch vector (Love-Weber) or the
/// boundary offset `H n_c`, summed in fixed chunks (thread-count independent).
fn contact_sum(state: &SimState, kind: StressKind) -> Mat2 {
    let h = state.cell.h;
    let (a1, a2) = (h.column(0).into_owned(), h.column(1).into_owned());
    let p = &state.particles;
    let nl = &state.neighbors;
    let partial: Vec<Mat2> = nl
        .pairs
        .par_chunks(PAIR_CHUNK)
        .zip(nl.fnorm.par_chunks(PAIR_CHUNK))
        .zip(nl.ftan.par_chunks(PAIR_CHUNK))
        .map(|((pairs, fnorm), ftan)| {
            let mut sum = Mat2::zeros();
            for k in 0..pairs.len() {
                if fnorm[k] == 0.0 && ftan[k] == 0.0 {
                    continue;
                }
                let pr = pairs[k];
                let offset = a1 * pr.n1 as f64 + a2 * pr.n2 as f64;
                let l = h * (p.s[pr.j as usize] - p.s[pr.i as usize]) + offset;
                let n = l / l.norm();
                let t = Vec2::new(-n.y, n.x);
                let f = n * fnorm[k] + t * ftan[k];
                let b = match kind {
                    StressKind::LoveWeber => l,
                    StressKind::Boundary => offset,
                };
                sum += f * b.transpose();
            }
            sum
        })
        .collect();
    partial.iter().fold(Mat2::zeros(), |a, b| a + b)
}

/// Kinetic contribution `sum_p m v' (x) v'` (fluctuating velocities).
pub fn kinetic_sum(state: &SimState) -> Mat2 {
    let p = &state.particles;
    let partial: Vec<Mat2> =
        p.v.par_chunks(crate::engine::PARTICLE_CHUNK)
            .zip(p.mass.par_chunks(crate::engine::PARTICLE_CHUNK))
            .map(|(v, m)| {
                v.iter()
                    .zip(m)
                    .fold(Mat2::zeros(), |acc, (v, m)| acc + (v * v.transpose()) * *m)
            })
            .collect();
    partial.iter().fold(Mat2::zeros(), |a, b| a + b)
}

/// Stress tensor (compression positive, force/length) of the given kind, kinetic part included.
/// Uses the pair forces of the last evaluation: call after a step or `Engine::ensure_ready`.
pub fn stress_tensor(state: &SimState, kind: StressKind) -> Mat2 {
    (contact_sum(state, kind) + kinetic_sum(state)) / state.cell.area()
}

/// Love-Weber stress as `[s11, s22, s12]`, compression positive.
pub fn stress_components(state: &SimState) -> [f64; 3] {
    crate::cell::sym_components(&stress_tensor(state, StressKind::LoveWeber))
}

/// Mean stress `p = (s11 + s22)/2` and deviator `q = (s22 - s11)/2` (compression positive).
pub fn p_q(stress: &[f64; 3]) -> (f64, f64) {
    (0.5 * (stress[0] + stress[1]), 0.5 * (stress[1] - stress[0]))
}
