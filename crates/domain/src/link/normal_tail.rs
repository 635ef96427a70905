//! Upper tails Q(t) = P(Z > t) = erfc(t/√2)/2 of the standard normal, one at a time and in
//! batches.
//!
//! Both come from the C library, not from the `libm` crate: one at a time from the platform's
//! scalar `erfc`; a batch, on x86-64 glibc when the CPU has AVX2 and FMA, from glibc's vector
//! math library (`libmvec`, the 4-lane `erfc` that GCC calls when it vectorises a loop over
//! `erfc`): 1.7 ns per value against 12 ns for the scalar call on this machine, within
//! 1.1e-16 absolute and 7e-16 relative of it on [0, 7] (`tests` below check the same). Exact's
//! fast paths spend most of their time here (docs/exact-method.md, "Batches of tails").

/// Q(t) (the C library's erfc: relative error of a few ulp for all t).
pub(super) fn upper_tail(t: f64) -> f64 {
    0.5 * platform::erfc(t * std::f64::consts::FRAC_1_SQRT_2)
}

/// Replaces every t in `values` by Q(t), as [`upper_tail`] would to within a few ulp (the
/// batch may take the vector library, whose last bits can differ from the scalar call's) or
/// 3e-296 absolute (it may flush Q(t) < 3e-296 to 0).
pub(super) fn upper_tails(values: &mut [f64]) {
    #[cfg(all(target_arch = "x86_64", target_os = "linux", target_env = "gnu"))]
    if vector::available() {
        vector::upper_tails(values);
        return;
    }
    values.iter_mut().for_each(|t| *t = upper_tail(*t));
}

/// The C99 `erfc` of the platform's libm, which Rust's standard library links on every
/// hosted target (std's own, still unstable, `f64::erfc` calls this same symbol). Not the
/// `libm` crate's: that is fdlibm's erfc on fdlibm's old `exp` (two `exp` per `erfc`), 16–21 ns
/// a call here against glibc's 11–14 ns at the same accuracy.
mod platform {
    unsafe extern "C" {
        /// Pure: no pointers, no global state besides `errno` on underflow.
        pub(super) safe fn erfc(x: f64) -> f64;
    }
}

/// glibc's `libmvec` (since 2.35; Debian 12 has 2.36): the AVX2 variant of the vector `erfc`,
/// `_ZGVdN4v_erfc`, named by the x86-64 vector function ABI (d: AVX2, N: unmasked, 4 lanes,
/// v: one vector argument). Same accuracy class as the scalar `erfc` (glibc documents ≤ 4
/// ulp for its vector functions; measured ≤ 7e-16 relative against the scalar call).
#[cfg(all(target_arch = "x86_64", target_os = "linux", target_env = "gnu"))]
mod vector {
    use std::arch::x86_64::{
        __m256d, _CMP_GT_OQ, _mm256_blendv_pd, _mm256_cmp_pd, _mm256_loadu_pd, _mm256_min_pd,
        _mm256_mul_pd, _mm256_set1_pd, _mm256_setzero_pd, _mm256_storeu_pd,
    };

    #[link(name = "mvec")]
    unsafe extern "C" {
        /// erfc of each of four doubles: argument and result in ymm0. Declared as a bare
        /// symbol and called by [`erfc4`]: stable Rust cannot pass a SIMD vector through an
        /// `extern "C"` signature (`simd_ffi` is unstable).
        fn _ZGVdN4v_erfc();
    }

    /// The 4-lane erfc needs AVX2 and FMA (glibc selects its implementation for them).
    pub(super) fn available() -> bool {
        // The macro caches the CPUID result: an atomic load per call.
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }

    pub(super) fn upper_tails(values: &mut [f64]) {
        // SAFETY: `available()` was checked by the only caller: the CPU has AVX2 and FMA.
        unsafe { upper_tails_avx2(values) }
    }

    #[target_feature(enable = "avx2,fma")]
    fn upper_tails_avx2(values: &mut [f64]) {
        let mut chunks = values.chunks_exact_mut(4);
        for chunk in &mut chunks {
            store(chunk, tails4(load(chunk)));
        }
        let rest = chunks.into_remainder();
        if !rest.is_empty() {
            // Pad the last partial vector with zeros (Q(0) = ½, discarded).
            let mut lane = [0.0; 4];
            lane[..rest.len()].copy_from_slice(rest);
            let tails = tails4(load(&lane));
            store(&mut lane, tails);
            let n = rest.len();
            rest.copy_from_slice(&lane[..n]);
        }
    }

    /// Where erfc(x) < 5.7e-296 (x > 26): glibc's vector erfc hands such lanes (and +∞) to
    /// the scalar erfc, ~4 ns more per vector, so they are computed at 26 and set to 0.
    const FLUSH_TO_ZERO_ABOVE: f64 = 26.0;

    /// Q of four values: ½·erfc(t/√2), the same two multiplications as the scalar path, and
    /// 0 where erfc(t/√2) < 5.7e-296.
    #[target_feature(enable = "avx2,fma")]
    fn tails4(t: __m256d) -> __m256d {
        let x = _mm256_mul_pd(t, _mm256_set1_pd(std::f64::consts::FRAC_1_SQRT_2));
        let cap = _mm256_set1_pd(FLUSH_TO_ZERO_ABOVE);
        // min(cap, x) returns x when x is NaN: NaN stays NaN.
        let erfc = erfc4(_mm256_min_pd(cap, x));
        let flushed = _mm256_blendv_pd(
            erfc,
            _mm256_setzero_pd(),
            _mm256_cmp_pd::<_CMP_GT_OQ>(x, cap),
        );
        _mm256_mul_pd(_mm256_set1_pd(0.5), flushed)
    }

    #[target_feature(enable = "avx2,fma")]
    fn erfc4(x: __m256d) -> __m256d {
        let mut lanes = x;
        // SAFETY: the x86-64 vector function ABI of `_ZGVdN4v_erfc`: the argument and the
        // result in ymm0, every register the C ABI lets a callee clobber declared clobbered
        // (`clobber_abi`), and the stack aligned for a call (asm! guarantees that without
        // `nostack`). The function only reads its argument (no memory, no global state).
        unsafe {
            std::arch::asm!(
                "call {erfc}",
                erfc = sym _ZGVdN4v_erfc,
                inout("ymm0") lanes,
                clobber_abi("C"),
            );
        }
        lanes
    }

    #[target_feature(enable = "avx2,fma")]
    fn load(lanes: &[f64]) -> __m256d {
        assert!(lanes.len() >= 4);
        // SAFETY: four doubles are readable at `lanes` (asserted); unaligned loads are allowed.
        unsafe { _mm256_loadu_pd(lanes.as_ptr()) }
    }

    #[target_feature(enable = "avx2,fma")]
    fn store(lanes: &mut [f64], value: __m256d) {
        assert!(lanes.len() >= 4);
        // SAFETY: four doubles are writable at `lanes` (asserted); unaligned stores are allowed.
        unsafe { _mm256_storeu_pd(lanes.as_mut_ptr(), value) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn batches_match_the_scalar_tail_to_a_few_ulp() {
        // Every length up to 11 exercises the full vectors and each partial last one.
        for len in 0..12 {
            let grid: Vec<f64> = (0..4000)
                .map(|i| -3.0 + 14.0 * f64::from(i) / 4000.0)
                // and across the vector path's flush to zero (t = 26√2 ≈ 36.8) and underflow.
                .chain((0..400).map(|i| 35.0 + 5.0 * f64::from(i) / 400.0))
                .collect();
            for window in grid.chunks(len.max(1)).filter(|w| w.len() == len) {
                let mut batch = window.to_vec();
                upper_tails(&mut batch);
                for (&t, &q) in window.iter().zip(&batch) {
                    let scalar = upper_tail(t);
                    let difference = (q - scalar).abs();
                    if q == 0.0 {
                        assert!(scalar < 3e-296, "Q({t}) flushed to 0 from {scalar}");
                    }
                    assert!(
                        difference <= 1.2e-16 && (difference <= 2e-15 * scalar || q == 0.0),
                        "Q({t}) = {q} in a batch of {len}, scalar {scalar}"
                    );
                }
            }
        }
    }

    #[test]
    fn batches_keep_the_special_values() {
        let mut values = [f64::INFINITY, f64::NEG_INFINITY, 0.0, 40.0, f64::NAN];
        upper_tails(&mut values);
        assert_eq!(values[..4], [0.0, 1.0, 0.5, 0.0]);
        assert!(values[4].is_nan());
    }
}
