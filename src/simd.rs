//! Which instruction sets the engine's kernels use, decided once per process.
//!
//! The elimination passes have wide versions (256-bit lanes where the CPU has AVX2, the
//! exponential in 512-bit lanes with AVX-512F) and a scalar version for every other CPU. They
//! perform the same IEEE operations in the same order (no fused multiply-add), so every result
//! has the same bits whichever runs. The wide versions are chosen at run time from the CPU's
//! features; setting the environment variable [`FORCE_SCALAR_ENV`] to `1` before the first pass
//! forces the scalar ones, so that the code CI's AVX CPUs would never run is tested there too
//! (and so that a suspected miscompilation of a wide kernel can be ruled out in the field).
//!
//! # Examples
//! ```
//! use coordinated_rl::simd::{self, KernelSet};
//! // Whatever the CPU, the choice is one of three and stays fixed for the process.
//! let k = simd::kernels();
//! assert!(matches!(k, KernelSet::Scalar | KernelSet::Avx2 | KernelSet::Avx512));
//! assert_eq!(simd::kernels(), k);
//! ```

use std::sync::OnceLock;

/// The environment variable that forces the scalar kernels when set to `1` (read once, at the
/// first pass of the process).
pub const FORCE_SCALAR_ENV: &str = "COORDINATED_RL_SCALAR";

/// The kernels the engine runs in this process.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum KernelSet {
    /// Plain scalar code (no x86-64 CPU features beyond the baseline, or [`FORCE_SCALAR_ENV`]).
    Scalar,
    /// 256-bit lanes (AVX2).
    Avx2,
    /// AVX2 lanes and the 512-bit exponential (AVX2 and AVX-512F).
    Avx512,
}

impl KernelSet {
    /// Its name as the benches and reports print it (`scalar`, `avx2`, `avx512`).
    pub fn name(self) -> &'static str {
        match self {
            KernelSet::Scalar => "scalar",
            KernelSet::Avx2 => "avx2",
            KernelSet::Avx512 => "avx512",
        }
    }
}

/// Whether the environment asks for the scalar kernels: the variable is set to exactly `1`.
fn forced_scalar() -> bool {
    std::env::var_os(FORCE_SCALAR_ENV).is_some_and(|v| v == "1")
}

#[cfg(target_arch = "x86_64")]
fn detect() -> KernelSet {
    if forced_scalar() || !std::arch::is_x86_feature_detected!("avx2") {
        KernelSet::Scalar
    } else if std::arch::is_x86_feature_detected!("avx512f") {
        KernelSet::Avx512
    } else {
        KernelSet::Avx2
    }
}

#[cfg(not(target_arch = "x86_64"))]
fn detect() -> KernelSet {
    // Read anyway, so that the variable means the same on every target.
    let _ = forced_scalar();
    KernelSet::Scalar
}

/// The kernels of this process: detected at the first call, then fixed.
pub fn kernels() -> KernelSet {
    static KERNELS: OnceLock<KernelSet> = OnceLock::new();
    *KERNELS.get_or_init(detect)
}

/// Whether the AVX2 kernels may run (the CPU has AVX2 and the scalar ones are not forced).
#[inline]
pub(crate) fn avx2() -> bool {
    kernels() != KernelSet::Scalar
}

/// Whether the AVX-512F kernels may run (the CPU has AVX2 and AVX-512F, and the scalar ones are
/// not forced).
#[inline]
pub(crate) fn avx512f() -> bool {
    kernels() == KernelSet::Avx512
}

/// Writes a method that runs `$any` (an `#[inline(always)]` body, generic code) compiled for
/// AVX2 when [`avx2`] allows it, else as plain code: the dispatcher `$name`, and the wrapper
/// `$wide` with the target feature. One definition for every wide kernel of the engine.
///
/// `avx2_method!(fn name / name_avx2 => name_any(&self, a: A, b: B) -> R);` (the return type
/// is optional; attributes such as doc comments go before `fn`; one const generic parameter
/// may follow `name_any`: `name_any<const L: usize>(&self, …)`).
macro_rules! avx2_method {
    ($(#[$attr:meta])* $vis:vis fn $name:ident / $wide:ident => $any:ident
     $(<const $g:ident: $gt:ty>)? (&self $(, $a:ident: $t:ty)* $(,)?) $(-> $r:ty)?) => {
        $(#[$attr])*
        #[allow(clippy::too_many_arguments)]
        $vis fn $name $(<const $g: $gt>)? (&self $(, $a: $t)*) $(-> $r)? {
            #[cfg(target_arch = "x86_64")]
            if $crate::simd::avx2() {
                // SAFETY: `avx2()` is true only where the CPU supports AVX2.
                return unsafe { self.$wide $(::<$g>)? ($($a),*) };
            }
            self.$any $(::<$g>)? ($($a),*)
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2")]
        #[allow(clippy::too_many_arguments)]
        fn $wide $(<const $g: $gt>)? (&self $(, $a: $t)*) $(-> $r)? {
            self.$any $(::<$g>)? ($($a),*)
        }
    };
}
pub(crate) use avx2_method;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_choice_is_fixed_and_matches_the_environment() {
        let k = kernels();
        assert_eq!(kernels(), k);
        if forced_scalar() {
            assert_eq!(k, KernelSet::Scalar);
        }
        assert_eq!(avx2(), k != KernelSet::Scalar);
        assert_eq!(avx512f(), k == KernelSet::Avx512);
        assert!(["scalar", "avx2", "avx512"].contains(&k.name()));
    }
}
