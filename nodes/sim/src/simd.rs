//! AVX2 building blocks shared by the batched pair loop (`forces/avx2.rs`) and the fused
//! integration pass (`fused_avx2.rs`): loads, stores and shuffles of 256-bit registers of four
//! doubles. Every function moves bits only or does one IEEE operation per lane, as scalar code
//! would.

use std::arch::x86_64::*;

use crate::cell::Vec2;

/// Doubles per 256-bit register.
pub(crate) const WIDTH: usize = 4;

/// The first four doubles of `src` (at least 4 long) into a register.
#[inline]
#[target_feature(enable = "avx2")]
pub(crate) fn load(src: &[f64]) -> __m256d {
    assert!(src.len() >= WIDTH);
    // SAFETY: `src` holds at least 4 doubles (asserted); unaligned loads are allowed.
    unsafe { _mm256_loadu_pd(src.as_ptr()) }
}

/// A register into the first four doubles of `dst` (at least 4 long).
#[inline]
#[target_feature(enable = "avx2")]
pub(crate) fn store(dst: &mut [f64], v: __m256d) {
    assert!(dst.len() >= WIDTH);
    // SAFETY: `dst` holds at least 4 writable doubles (asserted); unaligned stores are
    // allowed.
    unsafe { _mm256_storeu_pd(dst.as_mut_ptr(), v) }
}

/// Transposes four rows of four doubles into four columns (moves bits only): `out[q]` holds
/// lane `q` of each input, in input order.
#[inline]
#[target_feature(enable = "avx2")]
pub(crate) fn transpose(r: [__m256d; 4]) -> [__m256d; 4] {
    let t0 = _mm256_unpacklo_pd(r[0], r[1]);
    let t1 = _mm256_unpackhi_pd(r[0], r[1]);
    let t2 = _mm256_unpacklo_pd(r[2], r[3]);
    let t3 = _mm256_unpackhi_pd(r[2], r[3]);
    [
        _mm256_permute2f128_pd::<0x20>(t0, t2),
        _mm256_permute2f128_pd::<0x20>(t1, t3),
        _mm256_permute2f128_pd::<0x31>(t0, t2),
        _mm256_permute2f128_pd::<0x31>(t1, t3),
    ]
}

/// Lane-wise negation (flips the sign bit, as scalar `-x`).
#[inline]
#[target_feature(enable = "avx2")]
pub(crate) fn neg(a: __m256d) -> __m256d {
    _mm256_xor_pd(a, _mm256_set1_pd(-0.0))
}

/// A value made of two contiguous doubles `(a, b)`.
///
/// # Safety
/// An implementor must be exactly two `f64` laid out contiguously (size 16, no padding).
pub(crate) unsafe trait TwoDoubles {}

// SAFETY: nalgebra's `Vector2<f64>` stores its two components in one `[f64; 2]` array.
unsafe impl TwoDoubles for Vec2 {}
// SAFETY: an array of two doubles.
unsafe impl TwoDoubles for [f64; 2] {}

/// The first components `[a0..a3]` and the second ones `[b0..b3]` of the first four values
/// of `src` (at least 4 long).
#[inline]
#[target_feature(enable = "avx2")]
pub(crate) fn load_split<T: TwoDoubles>(src: &[T]) -> (__m256d, __m256d) {
    assert!(src.len() >= WIDTH && std::mem::size_of::<T>() == 16);
    let p = src.as_ptr().cast::<f64>();
    // SAFETY: four values of two contiguous doubles (`TwoDoubles`) are 8 readable doubles
    // (asserted length); unaligned loads are allowed.
    let (a, b) = unsafe { (_mm256_loadu_pd(p), _mm256_loadu_pd(p.add(4))) };
    // per 128-bit half: [a0, a2 | a1, a3] and [b0, b2 | b1, b3], then reorder the quarters
    let (x, y) = (_mm256_unpacklo_pd(a, b), _mm256_unpackhi_pd(a, b));
    (
        _mm256_permute4x64_pd::<0b11_01_10_00>(x),
        _mm256_permute4x64_pd::<0b11_01_10_00>(y),
    )
}

/// Writes the first four values of `dst` (at least 4 long) from their first components `a`
/// and second ones `b`: the inverse of [`load_split`].
#[inline]
#[target_feature(enable = "avx2")]
pub(crate) fn store_split<T: TwoDoubles>(dst: &mut [T], a: __m256d, b: __m256d) {
    assert!(dst.len() >= WIDTH && std::mem::size_of::<T>() == 16);
    let a = _mm256_permute4x64_pd::<0b11_01_10_00>(a);
    let b = _mm256_permute4x64_pd::<0b11_01_10_00>(b);
    let p = dst.as_mut_ptr().cast::<f64>();
    // SAFETY: as in `load_split`, 8 writable doubles.
    unsafe {
        _mm256_storeu_pd(p, _mm256_unpacklo_pd(a, b));
        _mm256_storeu_pd(p.add(4), _mm256_unpackhi_pd(a, b));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_and_transpose_move_every_value_to_its_lane() {
        if !std::arch::is_x86_feature_detected!("avx2") {
            return;
        }
        let v: Vec<Vec2> = (0..4)
            .map(|k| Vec2::new(k as f64, 10.0 + k as f64))
            .collect();
        // SAFETY: the CPU has AVX2 (checked above).
        unsafe {
            let (a, b) = load_split(&v);
            let (mut xa, mut xb) = ([0.0; 4], [0.0; 4]);
            store(&mut xa, a);
            store(&mut xb, b);
            assert_eq!(xa, [0.0, 1.0, 2.0, 3.0]);
            assert_eq!(xb, [10.0, 11.0, 12.0, 13.0]);
            let mut back = vec![Vec2::zeros(); 4];
            store_split(&mut back, a, b);
            assert_eq!(back, v);
            let rows: [[f64; 4]; 4] =
                std::array::from_fn(|r| std::array::from_fn(|c| (4 * r + c) as f64));
            let cols = transpose(rows.map(|r| load(&r)));
            for (c, col) in cols.into_iter().enumerate() {
                let mut got = [0.0; 4];
                store(&mut got, col);
                assert_eq!(got, std::array::from_fn(|r| (4 * r + c) as f64));
            }
        }
    }
}
