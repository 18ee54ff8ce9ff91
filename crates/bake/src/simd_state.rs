//! The CPU's vector-register state before the ray tracer's SSE code.
//!
//! obvhs and glam are compiled for baseline x86-64, so the traversal runs legacy-SSE
//! instructions. On Intel cores since Skylake, each of those pays a merge with the upper halves of
//! the vector registers while that state is "dirty", that is, after 256- or 512-bit code that
//! did not end with `vzeroupper`. faer's AVX-512 matrix kernels, which `compress` runs on the
//! same rayon threads between batches of rows, leave it that way.

/// Clears the upper halves of the vector registers on the calling thread (`vzeroupper`) where
/// the CPU has AVX; a no-op elsewhere. It costs a cycle, and nothing live is lost: the
/// registers hold no values across this call.
#[inline]
pub(crate) fn clean_upper_state() {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx") {
            // SAFETY: the `avx` target feature was detected at run time just above.
            unsafe { zeroupper() }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
fn zeroupper() {
    // (Safe to call here: this function's target feature enables the AVX it needs.)
    std::arch::x86_64::_mm256_zeroupper()
}
