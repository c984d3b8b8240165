//! The fused pass of [`crate::engine::Engine::run`] (force combination and second half kick of
//! one step, first half kick and drift of the next) on four disks at a time, one disk per
//! lane of a 256-bit AVX2 register, on x86-64 CPUs that have AVX2.
//!
//! Every lane performs exactly the IEEE operations of the scalar per-disk code in
//! `engine.rs` (`combine_and_kick_with` followed by `kick_and_drift`), in the same order:
//! products and sums of the matrix-vector products component by component, no fused
//! multiply-add (none is enabled). Each disk's force sums are added from its block entries one
//! by one, in block order, as in the scalar code. The results are therefore bit-identical to
//! the scalar loop, which also handles the disks after the last full group of four.

use std::arch::x86_64::*;

use crate::cell::{Mat2, Vec2};
use crate::force_blocks::ForceBlocks;
use crate::forces::{Accumulated, Body, PairLoop};
use crate::simd::{WIDTH, load, load_split, neg, store, store_split, transpose};

/// Disks per group: one AVX2 register of doubles.
pub(crate) const GROUP: usize = WIDTH;

/// What every disk of the fused pass reads besides its own state: the second half kick of
/// the ending step (`kick_dt`, `M = (I + dt/2 L)^-1`) and the first half of the next
/// (`L`, the inverse mid-step cell `h_mid_inv`, the new cell `h1`, `dt`).
pub(crate) struct FusedConstants {
    /// Time step of the second half kick.
    pub kick_dt: f64,
    /// `M` of the second half kick.
    pub m: Mat2,
    /// Velocity gradient (1/time).
    pub l: Mat2,
    /// Inverse of the mid-step cell matrix.
    pub h_mid_inv: Mat2,
    /// Cell matrix at the end of the drift.
    pub h1: Mat2,
    /// Time step of the drift.
    pub dt: f64,
}

/// One range of disks of the fused pass: inputs cut to the range, and outputs.
pub(crate) struct FusedRange<'a> {
    /// Layout of `sums` (`None` before any force pass: no sums).
    pub layout: Option<&'a ForceBlocks>,
    /// Index of the range's first disk.
    pub base: usize,
    /// The blocks' force sums.
    pub sums: &'a [Accumulated],
    /// `[1/m, 1/I]` per disk.
    pub recip: &'a [[f64; 2]],
    /// Radius per disk.
    pub radius: &'a [f64],
    /// Reduced position at the last rebuild, per disk.
    pub s_build: &'a [Vec2],
    /// Reduced positions (updated).
    pub s: &'a mut [Vec2],
    /// Fluctuating velocities (updated).
    pub v: &'a mut [Vec2],
    /// Angular velocities (updated).
    pub omega: &'a mut [f64],
    /// Net contact forces (written).
    pub force: &'a mut [Vec2],
    /// Net torques (written).
    pub torque: &'a mut [f64],
    /// Bodies of the pair loop (position, velocity, spin written).
    pub bodies: &'a mut [Body],
}

/// Runs the fused pass on the full groups of four disks of `r` (all slices as long as `r.s`)
/// with the vector code of `isa`, if the CPU has its features, and returns the squared
/// displacements since the last rebuild of those disks, in disk order, through
/// `each(k, d2, omega)`; returns the number of disks done (0 for [`PairLoop::Scalar`] or a
/// CPU without the features: the caller's scalar loop does them all).
pub(crate) fn run(
    isa: PairLoop,
    c: &FusedConstants,
    r: FusedRange<'_>,
    each: impl FnMut(usize, f64, f64),
) -> usize {
    if !isa.is_available() {
        return 0;
    }
    match isa {
        // SAFETY: the CPU supports AVX2, AVX-512F and AVX-512VL (`is_available` just above),
        // the requirements of this `target_feature` function.
        PairLoop::BatchedAvx512Vl => unsafe { groups_avx512vl(c, r, each) },
        // SAFETY: the CPU supports AVX2 (`is_available` just above), the only requirement of
        // a `target_feature(enable = "avx2")` function.
        PairLoop::BatchedAvx2 => unsafe { groups_avx2(c, r, each) },
        PairLoop::Scalar => 0,
    }
}

/// The four entries of a 2x2 matrix, each broadcast.
#[inline]
#[target_feature(enable = "avx2")]
fn splat_matrix(m: &Mat2) -> [__m256d; 4] {
    [m[(0, 0)], m[(0, 1)], m[(1, 0)], m[(1, 1)]].map(|x| _mm256_set1_pd(x))
}

/// `m (x, y)` on components: `(m00 x + m01 y, m10 x + m11 y)`.
#[inline]
#[target_feature(enable = "avx2")]
fn times(m: &[__m256d; 4], x: __m256d, y: __m256d) -> (__m256d, __m256d) {
    let (add, mul) = (_mm256_add_pd, _mm256_mul_pd);
    (
        add(mul(m[0], x), mul(m[1], y)),
        add(mul(m[2], x), mul(m[3], y)),
    )
}

/// Defines the groups loop of the fused pass under the name `$name`, compiled for the CPU
/// features `$features`: for AVX2, and for AVX2 with AVX-512F and AVX-512VL (32 vector
/// registers instead of 16; still 256-bit operations, the same IEEE operations and bits).
macro_rules! fused_groups {
    ($name:ident, $features:literal) => {
        #[target_feature(enable = $features)]
        fn $name(
            c: &FusedConstants,
            r: FusedRange<'_>,
            mut each: impl FnMut(usize, f64, f64),
        ) -> usize {
            let FusedRange {
                layout,
                base,
                sums,
                recip,
                radius,
                s_build,
                s,
                v,
                omega,
                force,
                torque,
                bodies,
            } = r;
            let n = s.len();
            assert!(
                [
                    recip.len(),
                    radius.len(),
                    s_build.len(),
                    v.len(),
                    omega.len()
                ]
                .into_iter()
                .chain([force.len(), torque.len(), bodies.len()])
                .all(|len| len == n),
                "one entry per disk of the range"
            );
            let (add, sub, mul) = (_mm256_add_pd, _mm256_sub_pd, _mm256_mul_pd);
            let splat = |x: f64| _mm256_set1_pd(x);
            let (m, l, h, h1) = (
                splat_matrix(&c.m),
                splat_matrix(&c.l),
                splat_matrix(&c.h_mid_inv),
                splat_matrix(&c.h1),
            );
            // `0.5 * dt` of the kick and of the drift, as the scalar code's first product
            let (half_kick, half_dt, dt) = (splat(0.5 * c.kick_dt), splat(0.5 * c.dt), splat(c.dt));
            let full = n / GROUP * GROUP;
            for g in (0..full).step_by(GROUP) {
                let range = g..g + GROUP;
                // the net force and sum of tangential forces of each disk, entry by entry
                let (mut fx, mut fy, mut fts) = ([0.0; GROUP], [0.0; GROUP], [0.0; GROUP]);
                for (q, k) in range.clone().enumerate() {
                    let sum = match layout {
                        Some(layout) => layout.disk_sum(sums, base + k),
                        None => Accumulated::default(),
                    };
                    (fx[q], fy[q], fts[q]) = (sum.force.x, sum.force.y, sum.ft_sum);
                }
                let (fx, fy, fts) = (load(&fx), load(&fy), load(&fts));
                // t = -R * ft_sum
                let neg_radius = neg(load(&radius[range.clone()]));
                let t = mul(neg_radius, fts);
                store_split(&mut force[range.clone()], fx, fy);
                store(&mut torque[range.clone()], t);
                let (inv_m, inv_i) = load_split(&recip[range.clone()]);
                // second half kick: v <- M (v + F (0.5 dt / m)), omega += 0.5 dt t / I
                let (vx, vy) = load_split(&v[range.clone()]);
                let k = mul(half_kick, inv_m);
                let (wx, wy) = (add(vx, mul(fx, k)), add(vy, mul(fy, k)));
                let (vx, vy) = times(&m, wx, wy);
                let w = add(load(&omega[range.clone()]), mul(mul(half_kick, t), inv_i));
                // first half kick of the next step: v + (F / m - L v) 0.5 dt, omega += 0.5 dt t / I
                let (lvx, lvy) = times(&l, vx, vy);
                let vkx = add(vx, mul(sub(mul(fx, inv_m), lvx), half_dt));
                let vky = add(vy, mul(sub(mul(fy, inv_m), lvy), half_dt));
                let w = add(w, mul(mul(half_dt, t), inv_i));
                store_split(&mut v[range.clone()], vkx, vky);
                store(&mut omega[range.clone()], w);
                // drift: s += (H_mid^-1 v) dt, then r = H1 s
                let (sx, sy) = load_split(&s[range.clone()]);
                let (dsx, dsy) = times(&h, vkx, vky);
                let (sx, sy) = (add(sx, mul(dsx, dt)), add(sy, mul(dsy, dt)));
                store_split(&mut s[range.clone()], sx, sy);
                let (rx, ry) = times(&h1, sx, sy);
                // squared displacement since the last rebuild: |H1 (s - s_build)|^2
                let (bx, by) = load_split(&s_build[range.clone()]);
                let (ex, ey) = times(&h1, sub(sx, bx), sub(sy, by));
                let d2 = add(mul(ex, ex), mul(ey, ey));
                // bodies: [r, v] of each disk as one row, then its spin
                let (mut rows, mut spins, mut d2s) =
                    ([[0.0; 4]; GROUP], [0.0; GROUP], [0.0; GROUP]);
                let cols = transpose([rx, ry, vkx, vky]);
                for (row, col) in rows.iter_mut().zip(cols) {
                    store(row, col);
                }
                store(&mut spins, w);
                store(&mut d2s, d2);
                for (q, body) in bodies[range].iter_mut().enumerate() {
                    let [x, y, vx, vy] = rows[q];
                    body.r = Vec2::new(x, y);
                    body.v = Vec2::new(vx, vy);
                    body.omega = spins[q];
                    each(g + q, d2s[q], spins[q]);
                }
            }
            full
        }
    };
}

fused_groups!(groups_avx2, "avx2");
fused_groups!(groups_avx512vl, "avx2,avx512f,avx512vl");
