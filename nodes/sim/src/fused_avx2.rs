//! The per-disk passes of the engine on four disks at a time, one disk per lane of a 256-bit
//! AVX2 register, on x86-64 CPUs that have AVX2: the fused pass of
//! [`crate::engine::Engine::run`] (force combination and second half kick of one step, first
//! half kick and drift of the next), and each half alone (the passes of
//! [`crate::engine::Engine::step`]). One source, specialised by two constants, serves all three.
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
    /// Reduced position at the last rebuild, per disk.
    pub s_build: &'a [Vec2],
    /// Reduced positions (updated).
    pub s: &'a mut [Vec2],
    /// Fluctuating velocities: read by the first half alone, written by both halves alone;
    /// the fused pass neither reads nor writes them (the bodies carry them).
    pub v: &'a mut [Vec2],
    /// Angular velocities, as `v`.
    pub omega: &'a mut [f64],
    /// Net contact forces: read by the first half alone, written by the combination alone.
    pub force: &'a mut [Vec2],
    /// Net torques, as `force`.
    pub torque: &'a mut [f64],
    /// Bodies of the pair loop: their velocity and spin are the combination's input (the
    /// mid-step values the last first half left there); the first half writes position,
    /// velocity and spin.
    pub bodies: &'a mut [Body],
}

/// Runs a pass on the full groups of four disks of `r` (all slices as long as `r.s`) with the
/// vector code of `isa`, if the CPU has its features: with `COMBINE` and `DRIFT` the fused pass
/// of [`crate::engine::Engine::run`] (from the bodies' velocities and spins into the bodies,
/// `v`, `omega`, `force` and `torque` untouched: the inner steps of a run keep the disks'
/// state in the bodies and the block sums); with `DRIFT` alone the first half of a step (kick
/// and drift from the stored `force`, `torque`, `v` and `omega`: `layout` and `sums` are not
/// read); with `COMBINE` alone the force combination and second half kick from the
/// bodies' velocities and spins into `v`, `omega`, `force` and `torque` (`s`, `s_build` and
/// the bodies are not written, `c.l`, `c.h_mid_inv`, `c.h1`, `c.dt` not read). Returns the squared
/// displacements since the last rebuild of those disks, in disk order, through
/// `each(k, d2, omega)`; returns the number of disks done (0 for [`PairLoop::Scalar`] or a
/// CPU without the features: the caller's scalar loop does them all) and the largest squared
/// displacement of the groups whose disks all have a number `d2` and a finite `omega`. The
/// disks of the other groups (a disk blowing up) go through `each` one by one, in disk order;
/// the largest `d2` is the same whichever way it is taken, so the result is that of calling
/// `each` on every disk.
pub(crate) fn run<const COMBINE: bool, const DRIFT: bool>(
    isa: PairLoop,
    c: &FusedConstants,
    r: FusedRange<'_>,
    each: impl FnMut(usize, f64, f64),
) -> (usize, f64) {
    if !isa.is_available() {
        return (0, 0.0);
    }
    match isa {
        // SAFETY: the CPU supports AVX2, AVX-512F and AVX-512VL (`is_available` just above),
        // the requirements of this `target_feature` function.
        PairLoop::BatchedAvx512Vl => unsafe { groups_avx512vl::<COMBINE, DRIFT>(c, r, each) },
        // SAFETY: the CPU supports AVX2 (`is_available` just above), the only requirement of
        // a `target_feature(enable = "avx2")` function.
        PairLoop::BatchedAvx2 => unsafe { groups_avx2::<COMBINE, DRIFT>(c, r, each) },
        PairLoop::Scalar => (0, 0.0),
    }
}

/// The four entries of a 2x2 matrix, each broadcast.
#[inline]
#[target_feature(enable = "avx2")]
fn splat_matrix(m: &Mat2) -> [__m256d; 4] {
    [m[(0, 0)], m[(0, 1)], m[(1, 0)], m[(1, 1)]].map(|x| _mm256_set1_pd(x))
}

/// Writes `[x, y, v_x, v_y]`, the first four doubles of a disk's body (one 256-bit store).
#[inline]
#[target_feature(enable = "avx2")]
fn store_head(b: &mut Body, v: __m256d) {
    // SAFETY: `Body` is `repr(C)` of seven doubles, `r` and `v` first (`Vec2` is two
    // contiguous doubles), so doubles 0-3 are writable; unaligned stores are allowed.
    unsafe { _mm256_storeu_pd((b as *mut Body).cast::<f64>(), v) }
}

/// `[v_x, v_y, omega, R]` of a disk's body (one 256-bit load).
#[inline]
#[target_feature(enable = "avx2")]
fn velocity_and_spin(b: &Body) -> __m256d {
    // SAFETY: `Body` is `repr(C)` of seven doubles, `r` first and `v` next (`Vec2` is two
    // contiguous doubles), then `omega` and `radius`: doubles 2-5 are readable; unaligned
    // loads are allowed.
    unsafe { _mm256_loadu_pd((b as *const Body).cast::<f64>().add(2)) }
}

/// Lane-wise `|x|` (clears the sign bit).
#[inline]
#[target_feature(enable = "avx2")]
fn abs(x: __m256d) -> __m256d {
    _mm256_andnot_pd(_mm256_set1_pd(-0.0), x)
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
        fn $name<const COMBINE: bool, const DRIFT: bool>(
            c: &FusedConstants,
            r: FusedRange<'_>,
            mut each: impl FnMut(usize, f64, f64),
        ) -> (usize, f64) {
            let FusedRange {
                layout,
                base,
                sums,
                recip,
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
                [recip.len(), s_build.len(), v.len(), omega.len()]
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
            let mut largest = _mm256_setzero_pd();
            for g in (0..full).step_by(GROUP) {
                let range = g..g + GROUP;
                let (fx, fy, t, inv_m, inv_i, vx, vy, w) = if COMBINE {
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
                    // the mid-step velocities and spins the first half left in the bodies,
                    // with the radii
                    let b = &bodies[range.clone()];
                    let [vx, vy, w, radii] =
                        transpose([0, 1, 2, 3].map(|q| velocity_and_spin(&b[q])));
                    // t = -R * ft_sum
                    let t = mul(neg(radii), fts);
                    if !DRIFT {
                        store_split(&mut force[range.clone()], fx, fy);
                        store(&mut torque[range.clone()], t);
                    }
                    let (inv_m, inv_i) = load_split(&recip[range.clone()]);
                    // second half kick: v <- M (v + F (0.5 dt / m)), omega += 0.5 dt t / I
                    let k = mul(half_kick, inv_m);
                    let (wx, wy) = (add(vx, mul(fx, k)), add(vy, mul(fy, k)));
                    let (vx, vy) = times(&m, wx, wy);
                    let w = add(w, mul(mul(half_kick, t), inv_i));
                    if !DRIFT {
                        store_split(&mut v[range.clone()], vx, vy);
                        store(&mut omega[range], w);
                        continue;
                    }
                    (fx, fy, t, inv_m, inv_i, vx, vy, w)
                } else {
                    // the first half alone: the stored net force and torque
                    let (fx, fy) = load_split(&force[range.clone()]);
                    let t = load(&torque[range.clone()]);
                    let (inv_m, inv_i) = load_split(&recip[range.clone()]);
                    let (vx, vy) = load_split(&v[range.clone()]);
                    (fx, fy, t, inv_m, inv_i, vx, vy, load(&omega[range.clone()]))
                };
                // first half kick of the next step: v + (F / m - L v) 0.5 dt, omega += 0.5 dt t / I
                let (lvx, lvy) = times(&l, vx, vy);
                let vkx = add(vx, mul(sub(mul(fx, inv_m), lvx), half_dt));
                let vky = add(vy, mul(sub(mul(fy, inv_m), lvy), half_dt));
                let w = add(w, mul(mul(half_dt, t), inv_i));
                if !COMBINE {
                    store_split(&mut v[range.clone()], vkx, vky);
                    store(&mut omega[range.clone()], w);
                }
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
                // bodies: [r, v] of each disk as one row (the first four doubles of its
                // `Body`), then its spin
                let (mut spins, mut d2s) = ([0.0; GROUP], [0.0; GROUP]);
                let cols = transpose([rx, ry, vkx, vky]);
                for (body, col) in bodies[range.clone()].iter_mut().zip(cols) {
                    store_head(body, col);
                }
                store(&mut spins, w);
                for (body, &spin) in bodies[range].iter_mut().zip(&spins) {
                    body.omega = spin;
                }
                // the drift note: a lane maximum while every disk is sound, else disk by disk
                let sound = _mm256_andnot_pd(
                    _mm256_cmp_pd::<_CMP_UNORD_Q>(d2, d2),
                    _mm256_cmp_pd::<_CMP_LT_OQ>(abs(w), splat(f64::INFINITY)),
                );
                if _mm256_movemask_pd(sound) == 0b1111 {
                    largest = _mm256_max_pd(d2, largest);
                } else {
                    store(&mut d2s, d2);
                    for q in 0..GROUP {
                        each(g + q, d2s[q], spins[q]);
                    }
                }
            }
            // the lanes' largest squared displacement (every value is a number: the maximum is
            // exact in any order)
            let mut lanes = [0.0; GROUP];
            store(&mut lanes, largest);
            (full, lanes.into_iter().fold(0.0, f64::max))
        }
    };
}

fused_groups!(groups_avx2, "avx2");
fused_groups!(groups_avx512vl, "avx2,avx512f,avx512vl");

#[cfg(test)]
mod tests {
    use super::*;

    /// [`pass`] of one kind.
    type Pass = fn(PairLoop, &[Vec2], &[f64]) -> (Vec<(usize, f64, f64)>, usize, f64);

    /// One fused pass (`COMBINE`) or first half of a step over eight disks at rest, without
    /// forces, in the unit cell: each disk
    /// stays where it is, and its squared displacement since the last rebuild (at the origin)
    /// is `|s|^2`. Returns the `each` calls and the groups' largest displacement.
    fn pass<const COMBINE: bool>(
        isa: PairLoop,
        s: &[Vec2],
        omega: &[f64],
    ) -> (Vec<(usize, f64, f64)>, usize, f64) {
        let n = s.len();
        let (mut s, mut omega) = (s.to_vec(), omega.to_vec());
        let (mut v, mut force, mut torque) =
            (vec![Vec2::zeros(); n], vec![Vec2::zeros(); n], vec![0.0; n]);
        // the fused pass starts from the bodies' spins, the first half from `omega`
        let mut bodies: Vec<Body> = omega
            .iter()
            .map(|&omega| Body {
                omega,
                radius: 0.5,
                ..Body::default()
            })
            .collect();
        let c = FusedConstants {
            kick_dt: 1e-3,
            m: Mat2::identity(),
            l: Mat2::zeros(),
            h_mid_inv: Mat2::identity(),
            h1: Mat2::identity(),
            dt: 1e-3,
        };
        let range = FusedRange {
            layout: None,
            base: 0,
            sums: &[],
            recip: &vec![[1.0, 2.0]; n],
            s_build: &vec![Vec2::zeros(); n],
            s: &mut s,
            v: &mut v,
            omega: &mut omega,
            force: &mut force,
            torque: &mut torque,
            bodies: &mut bodies,
        };
        let mut calls = Vec::new();
        let (done, largest) =
            run::<COMBINE, true>(isa, &c, range, |k, d2, w| calls.push((k, d2, w)));
        (calls, done, largest)
    }

    #[test]
    fn only_the_groups_with_an_unsound_disk_are_noted_disk_by_disk() {
        let s: Vec<Vec2> = (0..8)
            .map(|k| Vec2::new(0.01 * k as f64, 0.02 - 0.001 * k as f64))
            .collect();
        let d2 = |k: usize| s[k].norm_squared();
        let passes: [(_, Pass); 2] = [("fused", pass::<true>), ("first half", pass::<false>)];
        for (isa, (what, pass)) in [PairLoop::BatchedAvx2, PairLoop::BatchedAvx512Vl]
            .into_iter()
            .flat_map(|isa| passes.map(|p| (isa, p)))
        {
            if !isa.is_available() {
                eprintln!("{isa:?} is not available on this CPU: not tested");
                continue;
            }
            let isa_what = format!("{isa:?}, {what}");
            // all sound: no call, the largest of all eight
            let (calls, done, largest) = pass(isa, &s, &[0.5; 8]);
            assert_eq!((calls.len(), done), (0, 8), "{isa_what}");
            assert_eq!(largest, (0..8).map(d2).fold(0.0, f64::max), "{isa_what}");
            // a NaN spin in the second group, an infinite one in the first
            for (disk, bad) in [(5, f64::NAN), (2, f64::NEG_INFINITY)] {
                let mut omega = [0.5; 8];
                omega[disk] = bad;
                let (calls, _, largest) = pass(isa, &s, &omega);
                let group = disk / GROUP * GROUP;
                let keys: Vec<usize> = calls.iter().map(|c| c.0).collect();
                assert_eq!(
                    keys,
                    (group..group + GROUP).collect::<Vec<_>>(),
                    "{isa_what}"
                );
                for &(k, got, w) in &calls {
                    assert_eq!(got.to_bits(), d2(k).to_bits(), "{isa_what}, disk {k}");
                    assert_eq!(w.is_finite(), k != disk, "{isa_what}, disk {k}");
                }
                let sound = (0..8).filter(|k| k / GROUP * GROUP != group);
                assert_eq!(largest, sound.map(d2).fold(0.0, f64::max), "{isa_what}");
            }
        }
    }
}
