//! A branch-free `exp` for non-positive arguments, which the compiler can vectorise.
//!
//! The sum pass exponentiates every input entry relative to its table's maximum, so its
//! arguments are ≤ 0 (or −∞). `exp_nonpos` reduces x = k·ln 2 + r with |r| ≤ ln 2 / 2 (k found
//! by the round-to-nearest "magic number" addition, ln 2 split in two for an exact product,
//! Cody & Waite 1980), evaluates the degree-13 Taylor polynomial of e^r (truncation error below
//! 1e-17 relative) by Horner's rule and scales by 2^k built directly in the exponent bits. No
//! branch and no integer-float conversion, so the loops that call it run in SIMD lanes. The
//! maximum relative error against `f64::exp` is checked by a test (`max_relative_error`).

/// ln 2 split so that `k * LN2_HI` is exact for |k| < 2^11.
const LN2_HI: f64 = 0.693_147_180_369_123_8;
const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
/// 1.5 · 2^52: adding it rounds a number of magnitude < 2^51 to an integer, kept in the low bits.
const MAGIC: f64 = 6_755_399_441_055_744.0;
/// Below this the result would be subnormal; it is returned as 0 (the true value is < 3e-308).
const LOWEST: f64 = -708.0;

/// e^x for x ≤ 0 (and −∞ → 0), relative error a few ulp; NaN gives NaN. For x < −708 it returns
/// 0, where `f64::exp` would return a subnormal number below 3e-308. Positive x is outside the
/// contract (the result is then wrong for x > 709).
#[inline(always)]
pub(super) fn exp_nonpos(x: f64) -> f64 {
    let tiny = x < LOWEST;
    let xc = if tiny { LOWEST } else { x };
    let t = xc * std::f64::consts::LOG2_E + MAGIC;
    let k = t - MAGIC;
    let r = (xc - k * LN2_HI) - k * LN2_LO;
    // Horner on 1/n!, n = 13 … 0.
    let mut p = 1.0 / 6_227_020_800.0;
    p = p * r + 1.0 / 479_001_600.0;
    p = p * r + 1.0 / 39_916_800.0;
    p = p * r + 1.0 / 3_628_800.0;
    p = p * r + 1.0 / 362_880.0;
    p = p * r + 1.0 / 40_320.0;
    p = p * r + 1.0 / 5_040.0;
    p = p * r + 1.0 / 720.0;
    p = p * r + 1.0 / 120.0;
    p = p * r + 1.0 / 24.0;
    p = p * r + 1.0 / 6.0;
    p = p * r + 0.5;
    p = p * r + 1.0;
    p = p * r + 1.0;
    // k is in [−1022, 0]: 2^k is normal, its biased exponent k + 1023 fits the field.
    let ki = t.to_bits().wrapping_sub(MAGIC.to_bits());
    let scale = f64::from_bits(ki.wrapping_add(1023) << 52);
    if tiny { 0.0 } else { p * scale }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rel(a: f64, b: f64) -> f64 {
        if a == b { 0.0 } else { ((a - b) / b).abs() }
    }

    #[test]
    fn max_relative_error() {
        let mut worst: f64 = 0.0;
        let n = 2_000_000;
        for i in 0..=n {
            let x = -708.0 * i as f64 / n as f64;
            worst = worst.max(rel(exp_nonpos(x), x.exp()));
        }
        // Near 0, where most arguments of the sum pass lie, and at reduction boundaries.
        for i in 0..100_000 {
            let x = -(i as f64) * 1e-5;
            worst = worst.max(rel(exp_nonpos(x), x.exp()));
            let b = -(i as f64 % 1000.0 + 0.5) * std::f64::consts::LN_2;
            for y in [b, b.next_up(), b.next_down()] {
                worst = worst.max(rel(exp_nonpos(y), y.exp()));
            }
        }
        assert!(worst <= 1e-15, "max relative error {worst:e}");
    }

    #[test]
    fn special_values() {
        assert_eq!(exp_nonpos(0.0), 1.0);
        assert_eq!(exp_nonpos(-0.0), 1.0);
        assert_eq!(exp_nonpos(f64::NEG_INFINITY), 0.0);
        assert_eq!(exp_nonpos(-709.0), 0.0);
        assert!(exp_nonpos(f64::NAN).is_nan());
        assert!((exp_nonpos(-707.9) / (-707.9f64).exp() - 1.0).abs() < 1e-15);
    }
}
