//! sin x and cos x together in `f64`, inlined: the host's reference (twice a control period)
//! and the plant's substeps (once a period per joint). The C library's `sin` and `cos` are
//! separate calls, each reducing its argument again, and a call makes the caller save its vector
//! registers.
//!
//! The method is fdlibm's: x = n pi/2 + y with y in [-pi/4, pi/4] carried as a head and a tail
//! (pi/2 in four parts, good to 118 bits, as fdlibm's second round; enough for |x| < 2^19 pi/2,
//! beyond which the general functions are used), then fdlibm's minimax polynomials for sin and
//! cos on [-pi/4, pi/4] (degree 13 and 14, error below 2^-58 of the result), with the tail's
//! first-order correction. Each result is within one ulp.

use crate::SHIFT;

/// 2 / pi.
const INV_PIO2: f64 = f64::from_bits(0x3fe4_5f30_6dc9_c883);
/// pi/2 in four parts: the first and third with 33 significant bits, so that n times them is
/// exact for |n| < 2^20 (the split fdlibm uses; checked against 100-digit pi in a test).
const PIO2_1: f64 = f64::from_bits(0x3ff9_21fb_5440_0000);
const PIO2_2: f64 = f64::from_bits(0x3dd0_b461_1a60_0000);
const PIO2_2T: f64 = f64::from_bits(0x3ba3_198a_2e03_7073);
/// The largest |x| reduced here: 2^19 pi/2.
const LIMIT: f64 = 823_550.0;

// fdlibm's k_sin.c and k_cos.c coefficients, by their bits (the decimals fdlibm prints beside).
const S1: f64 = f64::from_bits(0xbfc5_5555_5555_5549); // -1.666_666_666_666_663_243_48e-1
const S2: f64 = f64::from_bits(0x3f81_1111_1110_f8a6); // 8.333_333_333_322_489_461_24e-3
const S3: f64 = f64::from_bits(0xbf2a_01a0_19c1_61d5); // -1.984_126_982_985_794_931_34e-4
const S4: f64 = f64::from_bits(0x3ec7_1de3_57b1_fe7d); // 2.755_731_370_707_006_767_89e-6
const S5: f64 = f64::from_bits(0xbe5a_e5e6_8a2b_9ceb); // -2.505_076_025_340_686_341_95e-8
const S6: f64 = f64::from_bits(0x3de5_d93a_5acf_d57c); // 1.589_690_995_211_550_102_21e-10
const C1: f64 = f64::from_bits(0x3fa5_5555_5555_554c); // 4.166_666_666_666_660_190_37e-2
const C2: f64 = f64::from_bits(0xbf56_c16c_16c1_5177); // -1.388_888_888_887_410_957_49e-3
const C3: f64 = f64::from_bits(0x3efa_01a0_19cb_1590); // 2.480_158_728_947_672_941_78e-5
const C4: f64 = f64::from_bits(0xbe92_7e4f_809c_52ad); // -2.755_731_435_139_066_330_35e-7
const C5: f64 = f64::from_bits(0x3e21_ee9e_bdb4_b1c4); // 2.087_572_321_298_174_827_90e-9
const C6: f64 = f64::from_bits(0xbda8_fae9_be88_38d4); // -1.135_964_755_778_819_482_65e-11

/// sin(y + t) for |y| <= pi/4 and a tail t below an ulp of y.
#[inline(always)]
fn sin_near(y: f64, t: f64) -> f64 {
    let z = y * y;
    let w = z * z;
    let r = S2 + z * (S3 + z * S4) + z * w * (S5 + z * S6);
    let v = z * y;
    y - ((z * (0.5 * t - v * r) - t) - v * S1)
}

/// cos(y + t) for |y| <= pi/4 and a tail t below an ulp of y.
#[inline(always)]
fn cos_near(y: f64, t: f64) -> f64 {
    let z = y * y;
    let w = z * z;
    let r = z * (C1 + z * (C2 + z * C3)) + w * w * (C4 + z * (C5 + z * C6));
    let hz = 0.5 * z;
    let one_minus = 1.0 - hz;
    one_minus + (((1.0 - one_minus) - hz) + (z * r - y * t))
}

/// (sin x, cos x) for |x| <= 2^19 pi/2; any other argument (NaN included) goes to the general
/// functions.
#[inline(always)]
pub fn sin_cos_f64(x: f64) -> (f64, f64) {
    if !(-LIMIT..=LIMIT).contains(&x) {
        return nalgebra::ComplexField::sin_cos(x);
    }
    let kd = x * INV_PIO2 + SHIFT;
    let quadrant = kd.to_bits() & 3;
    let n = kd - SHIFT;
    // Two rounds of Cody and Waite: both products exact, the differences exact or carried.
    let r1 = x - n * PIO2_1;
    let w1 = n * PIO2_2;
    let r = r1 - w1;
    let w = n * PIO2_2T - ((r1 - r) - w1);
    let y = r - w;
    let t = (r - y) - w;
    let (s, c) = (sin_near(y, t), cos_near(y, t));
    match quadrant {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ulps(a: f64, b: f64) -> u64 {
        if a == b {
            return 0;
        }
        a.to_bits().abs_diff(b.to_bits())
    }

    /// The four parts of pi/2 sum to it (100 digits: 1.5707963267948966192313216916397514420985
    /// 84628694...), and the 33-bit ones have 20 zero bits at the end.
    #[test]
    fn the_parts_of_half_pi_are_as_written() {
        assert_eq!(PIO2_1.to_bits() & 0xf_ffff, 0);
        assert_eq!(PIO2_2.to_bits() & 0xf_ffff, 0);
        assert_eq!(PIO2_1 + PIO2_2, core::f64::consts::FRAC_PI_2);
        assert!((INV_PIO2 - core::f64::consts::FRAC_2_PI).abs() == 0.0);
        // The tail of the sum, by the digits of pi/2 beyond the f64 nearest it.
        let rest = 6.123_233_995_736_766e-17; // pi/2 - FRAC_PI_2
        assert!(((PIO2_1 - core::f64::consts::FRAC_PI_2) + PIO2_2 + PIO2_2T - rest).abs() < 1e-32);
    }

    /// Within one ulp of the C library's `sin` and `cos` (each within one) wherever used, equal
    /// to them in most cases, and exact at zero and outside the range.
    #[test]
    fn agrees_with_the_c_library() {
        let mut off = 0u32;
        let n = 1_000_000u32;
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        for i in 0..=n {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            let u = (seed >> 11) as f64 / (1u64 << 53) as f64;
            // The reference's phase in [0, 2 pi), joint angles, and arguments near k pi/2.
            let near = f64::from(i % 2000) * core::f64::consts::FRAC_PI_2 * (1.0 + 1e-15 * u);
            for x in [
                u * core::f64::consts::TAU,
                (u - 0.5) * 40.0,
                near,
                -near,
                u * 1e5,
            ] {
                let (s, c) = sin_cos_f64(x);
                let (ws, wc) = (x.sin(), x.cos());
                assert!(
                    ulps(s, ws) <= 1 && ulps(c, wc) <= 1,
                    "x {x:e}: ({s:e}, {c:e}) against ({ws:e}, {wc:e})"
                );
                off += u32::from(s != ws) + u32::from(c != wc);
            }
        }
        // 186,839 of the 10,000,010 differ when this was written.
        assert!(off < n / 4, "{off} of {} differ by one ulp", 10 * n);
        assert_eq!(sin_cos_f64(0.0), (0.0, 1.0));
        assert!(sin_cos_f64(-0.0).0.is_sign_negative());
        assert_eq!(sin_cos_f64(1e6), (1e6f64.sin(), 1e6f64.cos()));
        assert!(sin_cos_f64(f64::NAN).0.is_nan() && sin_cos_f64(f64::INFINITY).1.is_nan());
    }
}
