//! The scalar every numeric crate computes in: `f32` on the MCU (single-precision FPU), `f64` on
//! the host, behind one trait, [`Real`], so the controller and the plant are one generic code.
//!
//! Beyond `nalgebra::RealField` it carries what a sampled controller on a Cortex-M4F needs:
//! conversions that cost nothing where the types agree ([`Real::exact_from_f32`],
//! [`Real::round_to_f32`]), time from integer microseconds ([`Real::secs_from_micros`]), an angle
//! from a 64-bit fixed-point phase ([`Real::turns_to_rad`]), and sine, exponential and square
//! root routines for `f32` on ARM, where libm's compute in emulated `f64` or integer code
//! ([`exp_nonpos_f32`], [`root_f32`], `Real::sin_cos_2pi`).
//!
//! `no_std`, no `alloc`, no `unsafe`.
#![cfg_attr(not(test), no_std)]
#![deny(missing_docs)]
#![forbid(unsafe_code)]

/// The scalar the controller and the plant run on: `f32` on the MCU (single-precision FPU), `f64` on the host.
///
/// On `no_std` builds nalgebra's transcendental functions come from `libm`, on host builds from
/// `std`. Exceptions for `f32` on the MCU, where `libm` is slow: [`Real::sin_cos_2pi`], which
/// the reference needs every period, has its own polynomial (everywhere), because `libm`'s
/// `sinf`/`cosf` compute in `f64`, which a Cortex-M4F emulates in software (about 1,300
/// instructions each); [`Real::exp_nonpos`] and [`Real::root`] use [`exp_nonpos_f32`] and
/// [`root_f32`] on ARM and the host's own functions elsewhere. For `f64`, `exp_nonpos` and the
/// sines and cosines are the crate's inlined [`exp_nonpos_f64`] and [`sin_cos_f64`].
pub trait Real: nalgebra::RealField + Copy {
    /// Converts an `f64` literal or configuration value into this scalar (rounding for `f32`).
    #[inline(always)]
    fn lit(x: f64) -> Self {
        nalgebra::convert(x)
    }

    /// The larger of `self` and `other` by one comparison. `max`/`min` of `f32` follow IEEE
    /// 754's NaN rules, which cost about 20 instructions each on the Cortex-M4F (measured under
    /// QEMU: 12 of them in one controller step cost 280); this is a compare and a select. A NaN
    /// `self` passes through, so the controller's finiteness checks still see it.
    #[inline(always)]
    fn max_cmp(self, other: Self) -> Self {
        if self < other { other } else { self }
    }

    /// The smaller of `self` and `other` by one comparison (see [`Real::max_cmp`]).
    #[inline(always)]
    fn min_cmp(self, other: Self) -> Self {
        if self > other { other } else { self }
    }

    /// `self` clamped into `[lo, hi]` by two comparisons (see [`Real::max_cmp`]).
    #[inline(always)]
    fn clamp_cmp(self, lo: Self, hi: Self) -> Self {
        self.max_cmp(lo).min_cmp(hi)
    }

    /// `self * a + b`, fused into one rounding where the CPU has the instruction (x86-64 with
    /// FMA, the host's build: the plant's RK4 chain of dependent multiply-adds then takes one
    /// instruction's latency each instead of two), else computed as written (the Cortex-M4F
    /// build: `core` has no fused multiply-add, and `libm`'s is integer code).
    #[inline(always)]
    fn mul_plus(self, a: Self, b: Self) -> Self {
        #[cfg(target_feature = "fma")]
        {
            nalgebra::ComplexField::mul_add(self, a, b)
        }
        #[cfg(not(target_feature = "fma"))]
        {
            self * a + b
        }
    }

    /// This value as `f64`, for diagnostics and error messages.
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self.to_subset().unwrap_or(f64::NAN)
    }

    /// (sin x, cos x) for x in [0, 2 pi); other arguments fall back to the general `sin_cos`.
    fn sin_cos_2pi(self) -> (Self, Self);

    /// (sin x, cos x) for any x, within one ulp: [`sin_cos_f64`] inlined for `f64`, the general
    /// `sin_cos` otherwise.
    #[inline(always)]
    fn sin_cos_any(self) -> (Self, Self) {
        nalgebra::ComplexField::sin_cos(self)
    }

    /// e^x for x <= 0 (Gaussians and decaying bounds, the only exponentials here); a positive
    /// argument falls back to the general `exp`.
    #[inline(always)]
    fn exp_nonpos(self) -> Self {
        self.exp()
    }

    /// The square root, within one rounding unit (twelve per period on the MCU).
    #[inline(always)]
    fn root(self) -> Self {
        self.sqrt()
    }

    /// A measurement from the wire (CAN Simple carries `f32`), exactly.
    fn exact_from_f32(x: f32) -> Self;

    /// This value rounded to `f32` (the wire's type): free for `f32`, where going through `f64`
    /// would cost two emulated conversions on the MCU.
    fn round_to_f32(self) -> f32;

    /// Seconds from integer microseconds: the controller's clock is a tick count (docs/EQUATIONS.md,
    /// D); a float time would stop advancing after hours in `f32`.
    fn secs_from_micros(us: u64) -> Self;

    /// An angle in [0, 2 pi) from a 64-bit fixed-point phase (one turn = 2^64), keeping as many
    /// of its top bits as the scalar holds.
    fn turns_to_rad(turns: u64) -> Self;

    /// Four lanes of this scalar in one SIMD register (the host only).
    #[cfg(not(target_arch = "arm"))]
    type Quad: Quad<Self>;
}

impl Real for f64 {
    #[cfg(not(target_arch = "arm"))]
    type Quad = wide::f64x4;

    /// [`exp_nonpos_f64`], inlined (the C library's `exp` gives the same to within one ulp).
    #[inline(always)]
    fn exp_nonpos(self) -> f64 {
        exp_nonpos_f64(self)
    }

    /// [`sin_cos_f64`], inlined.
    #[inline(always)]
    fn sin_cos_2pi(self) -> (f64, f64) {
        sin_cos_f64(self)
    }

    #[inline(always)]
    fn sin_cos_any(self) -> (f64, f64) {
        sin_cos_f64(self)
    }

    #[inline(always)]
    fn exact_from_f32(x: f32) -> f64 {
        f64::from(x)
    }

    #[inline(always)]
    fn round_to_f32(self) -> f32 {
        self as f32
    }

    #[inline(always)]
    fn secs_from_micros(us: u64) -> f64 {
        us as f64 * 1e-6
    }

    #[inline(always)]
    fn turns_to_rad(turns: u64) -> f64 {
        // The top 53 bits, exactly representable.
        (turns >> 11) as f64 * (core::f64::consts::TAU / 9_007_199_254_740_992.0)
    }
}

impl Real for f32 {
    #[cfg(not(target_arch = "arm"))]
    type Quad = wide::f32x4;

    #[inline(always)]
    fn exact_from_f32(x: f32) -> f32 {
        x
    }

    #[inline(always)]
    fn round_to_f32(self) -> f32 {
        self
    }

    #[inline(always)]
    fn secs_from_micros(us: u64) -> f32 {
        us as f32 * 1e-6
    }

    #[inline(always)]
    fn turns_to_rad(turns: u64) -> f32 {
        // The top 24 bits, all an f32 holds: one conversion from u32, no f64 on the MCU.
        ((turns >> 40) as u32 as f32) * (core::f32::consts::TAU / 16_777_216.0)
    }

    /// Folds x into [-pi/2, pi/2] and evaluates Taylor polynomials to x^11 (sin) and x^12 (cos):
    /// truncation below 6e-8, the f32 rounding unit, in about 30 instructions. The folding
    /// subtracts pi and 2 pi in two parts (Cody-Waite): the high part is exact by Sterbenz's lemma
    /// over these ranges, so the reduced argument keeps the input's full precision.
    #[inline]
    fn sin_cos_2pi(self) -> (f32, f32) {
        use core::f32::consts::{FRAC_PI_2, PI, TAU};
        const PI_LO: f32 = -8.742_278e-8; // pi - f32(pi)
        const TAU_LO: f32 = -1.748_455_6e-7; // 2 pi - f32(2 pi)
        if !(0.0..TAU).contains(&self) {
            return nalgebra::ComplexField::sin_cos(self);
        }
        let x = if self > PI {
            (self - TAU) - TAU_LO
        } else {
            self
        };
        // sin(pi - x) = sin x, cos(pi - x) = -cos x (and the mirror for negative x).
        let (r, flip) = if x > FRAC_PI_2 {
            ((PI - x) + PI_LO, true)
        } else if x < -FRAC_PI_2 {
            (-((PI + x) + PI_LO), true)
        } else {
            (x, false)
        };
        let r2 = r * r;
        let s = r
            * (1.0
                + r2 * (-1.0 / 6.0
                    + r2 * (1.0 / 120.0
                        + r2 * (-1.0 / 5040.0
                            + r2 * (1.0 / 362_880.0 + r2 * (-1.0 / 39_916_800.0))))));
        let c = 1.0
            + r2 * (-0.5
                + r2 * (1.0 / 24.0
                    + r2 * (-1.0 / 720.0
                        + r2 * (1.0 / 40_320.0
                            + r2 * (-1.0 / 3_628_800.0 + r2 * (1.0 / 479_001_600.0))))));
        (s, if flip { -c } else { c })
    }

    /// [`exp_nonpos_f32`] on the MCU, where libm's `expf` is integer code; the host's own
    /// `expf` elsewhere.
    #[inline]
    fn exp_nonpos(self) -> f32 {
        if cfg!(target_arch = "arm") {
            exp_nonpos_f32(self)
        } else {
            nalgebra::ComplexField::exp(self)
        }
    }

    /// [`root_f32`] on the MCU (stable Rust has no hardware square root in `no_std`, and libm's
    /// `sqrtf` is integer code there); the hardware instruction elsewhere.
    #[inline]
    fn root(self) -> f32 {
        if cfg!(target_arch = "arm") {
            root_f32(self)
        } else {
            nalgebra::ComplexField::sqrt(self)
        }
    }
}

/// e^x for x <= 0, within one f32 rounding unit: x = k ln 2 + r with |r| <= ln 2 / 2 and
/// e^x = 2^k e^r, ln 2 subtracted in two parts (Cody-Waite; the high part has 12 trailing zero
/// bits, so k ln2_hi is exact), e^r by a degree-7 Taylor polynomial (truncation below 5.2e-9),
/// 2^k built in the exponent bits: 45 instructions on the M4 against libm's `expf` 60. Results
/// below the smallest normal (x < -87) are flushed to zero; positive or NaN x take libm's path.
#[inline]
pub fn exp_nonpos_f32(x: f32) -> f32 {
    const LN2_HI: f32 = 0.693_145_75; // 0x3f31_7200
    const LN2_LO: f32 = 1.428_606_8e-6; // ln 2 - LN2_HI
    if x > 0.0 || x.is_nan() {
        return nalgebra::ComplexField::exp(x);
    }
    if x < -87.0 {
        return 0.0;
    }
    // For y <= 0, truncating y - 1/2 toward zero rounds y to the nearest integer.
    let k = (x * core::f32::consts::LOG2_E - 0.5) as i32;
    let kf = k as f32;
    let r = (x - kf * LN2_HI) - kf * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0
                    + r * (1.0 / 24.0
                        + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r * (1.0 / 5040.0)))))));
    // k >= -126 here, so the biased exponent is at least 1 (a normal power of two).
    p * f32::from_bits(((k + 127) as u32) << 23)
}

/// The square root within one f32 rounding unit: 1/sqrt(x) from the exponent bits (Lomont's
/// constant, 3.4 % off), two Newton steps (1.8e-3, then 4.7e-6), s = x / sqrt(x), and one
/// residual correction s += (x - s^2) / (2 sqrt(x)), which squares the error away: 30
/// instructions on the M4 against libm's `sqrtf` 50. Zero, subnormal, negative and non-finite
/// arguments take libm's path.
#[inline]
pub fn root_f32(x: f32) -> f32 {
    if !(f32::MIN_POSITIVE..=f32::MAX).contains(&x) {
        return nalgebra::ComplexField::sqrt(x);
    }
    let half = 0.5 * x;
    let y = f32::from_bits(0x5f37_5a86 - (x.to_bits() >> 1));
    let y = y * (1.5 - half * y * y);
    let y = y * (1.5 - half * y * y);
    let s = x * y;
    s + (0.5 * y) * (x - s * s)
}

/// 1.5 * 2^52: x + SHIFT rounds x to an integer held in the low bits (the exponential's and
/// the sine's argument reductions).
const SHIFT: f64 = 6_755_399_441_055_744.0;

mod exp_f64;
#[cfg(not(target_arch = "arm"))]
mod quad;
mod trig_f64;
pub use exp_f64::exp_nonpos_f64;
#[cfg(not(target_arch = "arm"))]
pub use quad::Quad;
pub use trig_f64::sin_cos_f64;

#[cfg(test)]
mod tests {
    use super::{exp_nonpos_f32, root_f32};

    /// Relative error against the f64 exponential of the same f32 argument: below one f32 ulp
    /// (1.19e-7) over the whole normal range (measured: 9.7e-8).
    #[test]
    fn f32_exp_nonpos_is_accurate_over_the_normal_range() {
        let mut worst = 0.0f64;
        for k in 0..=870_000 {
            let x = -(k as f32) * 1e-4;
            let got = f64::from(exp_nonpos_f32(x));
            let want = f64::from(x).exp();
            worst = worst.max((got - want).abs() / want);
        }
        assert!(worst < 1.19e-7, "worst relative error {worst:e}");
        assert_eq!(exp_nonpos_f32(0.0), 1.0);
        assert_eq!(exp_nonpos_f32(-87.5), 0.0);
        assert_eq!(exp_nonpos_f32(f32::NEG_INFINITY), 0.0);
        assert!(exp_nonpos_f32(f32::NAN).is_nan());
        assert_eq!(exp_nonpos_f32(1.0), nalgebra::ComplexField::exp(1.0f32));
    }

    /// Relative error against the f64 root of the same f32 argument, over the normal range on a
    /// geometric sweep (and every mantissa of [1, 4) once): below one f32 ulp.
    #[test]
    fn f32_root_is_accurate_over_the_normal_range() {
        let mut worst = 0.0f64;
        let mut check = |x: f32| {
            let got = f64::from(root_f32(x));
            let want = f64::from(x).sqrt();
            worst = worst.max((got - want).abs() / want);
        };
        let mut x = f32::MIN_POSITIVE;
        while x < f32::MAX / 1.001 {
            check(x);
            x *= 1.001;
        }
        (1.0f32.to_bits()..4.0f32.to_bits()).for_each(|b| check(f32::from_bits(b)));
        assert!(worst < 1.19e-7, "worst relative error {worst:e}");
        assert_eq!(root_f32(0.0), 0.0);
        assert_eq!(root_f32(f32::INFINITY), f32::INFINITY);
        assert!(root_f32(-1.0).is_nan());
        assert_eq!(root_f32(1e-40), libm::sqrtf(1e-40));
    }
}
