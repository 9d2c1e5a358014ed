//! Four lanes of a scalar in one SIMD register (the host only: `wide`'s `f64x4` and `f32x4`,
//! AVX2 and FMA in the host build), for code that evaluates four independent expressions of the
//! same form at once: the 2-link plant's near form evaluates its polynomials four to a register,
//! and the NN pass over a grid makes and sweeps four of its Gaussian products at a time.
//!
//! Every lane is rounded exactly as the scalar operation would be, [`Quad::mul_plus`] included
//! (fused where [`crate::Real::mul_plus`] is), so code moved into lanes computes the same bits.
//! Built on `wide`, whose intrinsics are safe to call here because the build enables the
//! features they need; nothing in this crate is `unsafe`.

use core::ops::{Add, Mul, Neg};

/// Four lanes of `T`.
pub trait Quad<T>: Copy + Add<Output = Self> + Mul<Output = Self> + Neg<Output = Self> {
    /// The lanes `[a, b, c, d]`.
    fn new(lanes: [T; 4]) -> Self;
    /// `x` in every lane.
    fn splat(x: T) -> Self;
    /// The lanes out.
    fn to_array(self) -> [T; 4];
    /// `self * a + b` in every lane, with [`crate::Real::mul_plus`]'s rounding.
    fn mul_plus(self, a: Self, b: Self) -> Self;
}

macro_rules! quad {
    ($t:ty, $q:ty) => {
        impl Quad<$t> for $q {
            #[inline(always)]
            fn new(lanes: [$t; 4]) -> Self {
                <$q>::new(lanes)
            }
            #[inline(always)]
            fn splat(x: $t) -> Self {
                <$q>::splat(x)
            }
            #[inline(always)]
            fn to_array(self) -> [$t; 4] {
                <$q>::to_array(self)
            }
            #[inline(always)]
            fn mul_plus(self, a: Self, b: Self) -> Self {
                // The same condition as `Real::mul_plus`: `wide` would fuse on targets where
                // the scalar form does not (aarch64's NEON), and the lanes must not differ.
                #[cfg(target_feature = "fma")]
                {
                    self.mul_add(a, b)
                }
                #[cfg(not(target_feature = "fma"))]
                {
                    self * a + b
                }
            }
        }
    };
}

quad!(f64, wide::f64x4);
quad!(f32, wide::f32x4);

#[cfg(test)]
mod tests {
    use super::Quad;
    use crate::Real;

    /// Each lane is the scalar operation's result, bit for bit, over awkward values.
    #[test]
    fn lanes_round_as_the_scalars() {
        let xs = [
            0.1,
            -3.7e-5,
            1.0 / 3.0,
            -0.0,
            2.5e300,
            7.0e-310,
            -1.0 + f64::EPSILON,
            6.02e23,
        ];
        for a in xs.windows(4) {
            for b in xs.windows(4).rev() {
                let (a4, b4): ([f64; 4], [f64; 4]) = (a.try_into().unwrap(), b.try_into().unwrap());
                let c4 = [b4[3], a4[1], b4[0], a4[2]];
                let (qa, qb, qc) = (
                    wide::f64x4::new(a4),
                    wide::f64x4::new(b4),
                    wide::f64x4::new(c4),
                );
                let fused = qa.mul_plus(qb, qc).to_array();
                let (prod, sum, neg) =
                    ((qa * qb).to_array(), (qa + qb).to_array(), (-qa).to_array());
                for l in 0..4 {
                    let bits = |x: f64| x.to_bits();
                    assert_eq!(bits(fused[l]), bits(a4[l].mul_plus(b4[l], c4[l])));
                    assert_eq!(bits(prod[l]), bits(a4[l] * b4[l]));
                    assert_eq!(bits(sum[l]), bits(a4[l] + b4[l]));
                    assert_eq!(bits(neg[l]), bits(-a4[l]));
                }
                let f = |v: [f64; 4]| v.map(|x| x as f32);
                let (fa, fb, fc) = (f(a4), f(b4), f(c4));
                let got = wide::f32x4::new(fa)
                    .mul_plus(wide::f32x4::new(fb), wide::f32x4::new(fc))
                    .to_array();
                for l in 0..4 {
                    assert_eq!(got[l].to_bits(), fa[l].mul_plus(fb[l], fc[l]).to_bits());
                }
            }
        }
        assert_eq!(wide::f64x4::splat(2.0).to_array(), [2.0; 4]);
    }
}
