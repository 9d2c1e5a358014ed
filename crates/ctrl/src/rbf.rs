//! Gaussian radial-basis-function network basis S(Z), equations \[5\]-\[7\].
//!
//! ```text
//! s_k(Z) = exp(-|Z - v_k|^2 / sigma_k^2)       (denominator sigma^2, not 2 sigma^2)
//! Z      = [q, q_dot, alpha, alpha_dot]        (4 blocks of J inputs, [43])
//! ```
//! Two layouts:
//! - [`GridBasis`]: centres on a tensor grid (the same L levels on every one of the 4J input
//!   dimensions, N = L^(4J) nodes) with one width. The Gaussian factorises over dimensions, so
//!   S(Z) costs 4J*L exponentials plus about N multiplications (a product tree), not N
//!   exponentials. The factors are not multiplied further into fewer exponentials: each is at
//!   most 1, so the products can only underflow to zero, never overflow in `f32`.
//! - [`CentresBasis`]: an explicit list of up to N centres, each with its own width; unused
//!   slots give s_k = 0.
//!
//! Node order of the grid: dimension 0 (q_1) is the most significant digit in base L.

use crate::{ConfigError, Real};

/// Largest number of grid levels per input dimension.
pub const MAX_GRID_LEVELS: usize = 8;

/// A basis S: R^(4J) -> R^N, evaluated once per control period.
pub trait Basis<T: Real, const J: usize, const N: usize> {
    /// Writes S(Z) into `s`.
    fn eval(&self, z: &[[T; J]; 4], s: &mut [T; N]);

    /// Checks that this basis fills exactly `N` nodes for `J` joints.
    ///
    /// # Errors
    /// [`ConfigError::RbfSize`] or [`ConfigError::OutOfRange`] naming the mismatch.
    fn validate(&self) -> Result<(), ConfigError>;

    /// For every joint i: `f_i = w_i . S(Z)` with the weights as they are, then
    /// `w_i += add_i S(Z)` (the NN pass, \[48\] and \[50\]). `s` is scratch space. The default
    /// materialises S(Z) in `s`; a layout with structure may do better.
    fn weights_pass(
        &self,
        z: &[[T; J]; 4],
        s: &mut [T; N],
        w: &mut [[T; N]; J],
        add: &[T; J],
    ) -> NnPass<T, J> {
        materialised_pass(self, z, s, w, add)
    }
}

/// What one NN pass returns.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NnPass<T, const J: usize> {
    /// `w_i . S(Z)` per joint, with the weights as they were before the update.
    pub dot: [T; J],
    /// `|w_i|^2` per joint after the update, where the pass summed it on the way (the
    /// materialised pass does; the MCU's fused pass does not: the firmware never reads it, and
    /// it would cost 512 multiply-adds a period).
    pub w_sq: Option<[T; J]>,
}

/// The NN pass over a materialised S(Z): S into `s`, then one sweep per joint, which also sums
/// the squares of the new weights.
pub fn materialised_pass<T: Real, const J: usize, const N: usize, B: Basis<T, J, N> + ?Sized>(
    basis: &B,
    z: &[[T; J]; 4],
    s: &mut [T; N],
    w: &mut [[T; N]; J],
    add: &[T; J],
) -> NnPass<T, J> {
    basis.eval(z, s);
    let mut w_sq = [T::zero(); J];
    let dot = core::array::from_fn(|i| {
        let (f, q) = crate::adapt::dot_add_square(&mut w[i], s, add[i]);
        w_sq[i] = q;
        f
    });
    NnPass {
        dot,
        w_sq: Some(w_sq),
    }
}

/// Centres on a tensor grid with one width.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GridBasis<T> {
    levels: [T; MAX_GRID_LEVELS],
    n_levels: usize,
    width: T,
    inv_width_sq: T,
}

impl<T: Real> GridBasis<T> {
    /// A grid with the given per-dimension `levels` and Gaussian `width` (sigma of \[7\]).
    ///
    /// # Errors
    /// [`ConfigError::OutOfRange`] if there are no levels, more than [`MAX_GRID_LEVELS`], a
    /// non-finite level, or a width that is not positive and finite.
    pub fn new(levels: &[T], width: T) -> Result<Self, ConfigError> {
        if levels.is_empty() || levels.len() > MAX_GRID_LEVELS {
            return Err(ConfigError::OutOfRange {
                joint: None,
                field: "rbf.levels",
                value: levels.len() as f64,
                rule: "must have 1 to 8 entries",
            });
        }
        if let Some(bad) = levels.iter().find(|l| !l.is_finite()) {
            return Err(ConfigError::OutOfRange {
                joint: None,
                field: "rbf.levels",
                value: bad.to_f64(),
                rule: "must be finite",
            });
        }
        if !(width > T::zero() && width.is_finite()) {
            return Err(ConfigError::OutOfRange {
                joint: None,
                field: "rbf.width",
                value: width.to_f64(),
                rule: "must be > 0",
            });
        }
        let mut l = [T::zero(); MAX_GRID_LEVELS];
        l.iter_mut().zip(levels).for_each(|(d, s)| *d = *s);
        Ok(Self {
            levels: l,
            n_levels: levels.len(),
            width,
            inv_width_sq: T::one() / (width * width),
        })
    }

    /// The paper's layout (docs/EQUATIONS.md A8): centres at {-1, +1}^(4J), width 2.
    pub fn paper() -> Self {
        let mut levels = [T::zero(); MAX_GRID_LEVELS];
        levels[0] = -T::one();
        levels[1] = T::one();
        let width = T::lit(2.0);
        Self {
            levels,
            n_levels: 2,
            width,
            inv_width_sq: T::one() / (width * width),
        }
    }

    /// The per-dimension levels.
    pub fn levels(&self) -> &[T] {
        self.levels.get(..self.n_levels).unwrap_or(&[])
    }

    /// The Gaussian width sigma.
    pub fn width(&self) -> T {
        self.width
    }
}

impl<T: Real> GridBasis<T> {
    /// The factor of one input dimension at distance `d` from a level: exp(-d^2 / sigma^2).
    #[inline(always)]
    fn gauss(&self, d: T) -> T {
        (-(d * d) * self.inv_width_sq).exp_nonpos()
    }

    /// Kronecker product of the factor vectors of `dims` into the front of `s`, in place;
    /// returns its length. The dimensions are taken last first, each new one becoming the most
    /// significant digit: the L - 1 new blocks are copies of the product so far times a factor,
    /// then the product so far is scaled by the first factor. Every pass is contiguous, with no
    /// index arithmetic.
    fn kron_in_place(&self, s: &mut [T], dims: &[T]) -> usize {
        let Some((c0, others)) = self.levels().split_first() else {
            return 0;
        };
        let Some(first) = s.first_mut() else { return 0 };
        *first = T::one();
        if let [c1] = others {
            return self.kron_two_levels(s, dims, *c0, *c1);
        }
        let mut count = 1usize;
        for &zd in dims.iter().rev() {
            let Some(s) = s.get_mut(..count.saturating_mul(self.n_levels)) else {
                return count;
            };
            let (base, rest) = s.split_at_mut(count);
            for (block, c) in rest.chunks_exact_mut(count).zip(others) {
                let f = self.gauss(zd - *c);
                for (d, b) in block.iter_mut().zip(base.iter()) {
                    *d = *b * f;
                }
            }
            let f0 = self.gauss(zd - *c0);
            base.iter_mut().for_each(|b| *b *= f0);
            count *= self.n_levels;
        }
        count
    }

    /// [`Self::kron_in_place`] for two levels (the paper's layout, A8), with `s[0] = 1` set:
    /// the one new block and the rescaled old one in a single pass. The general loop costs 500
    /// instructions more per NN pass on the M4 (its block iterator and second pass), a twentieth
    /// of the cycle budget.
    fn kron_two_levels(&self, s: &mut [T], dims: &[T], c0: T, c1: T) -> usize {
        let mut count = 1usize;
        for &zd in dims.iter().rev() {
            let Some(s) = s.get_mut(..2 * count) else {
                return count;
            };
            let (f0, f1) = (self.gauss(zd - c0), self.gauss(zd - c1));
            let (base, new) = s.split_at_mut(count);
            for (n, b) in new.iter_mut().zip(base.iter_mut()) {
                *n = *b * f1;
                *b *= f0;
            }
            count *= 2;
        }
        count
    }

    /// Builds the prefix grid (over q, q_dot) at the front of `s` and the suffix grid (over
    /// alpha, alpha_dot) at its end; returns their lengths, or None if this is not a full grid of
    /// `s.len()` nodes.
    fn halves<const J: usize>(&self, z: &[[T; J]; 4], s: &mut [T]) -> Option<(usize, usize)> {
        let n = s.len();
        let q = (0..2 * J).try_fold(1usize, |acc, _| acc.checked_mul(self.n_levels))?;
        if q.checked_mul(q)? != n || 2 * q > n {
            return None;
        }
        let (front, back) = z.split_at(2);
        let (head, suffix) = s.split_at_mut(n - q);
        self.kron_in_place(suffix, back.as_flattened());
        let p = self.kron_in_place(head, front.as_flattened());
        Some((p, q))
    }
}

impl<T: Real, const J: usize, const N: usize> Basis<T, J, N> for GridBasis<T> {
    /// Two-level product: the grids over (q, q_dot) and over (alpha, alpha_dot) are built
    /// separately (L^(2J) entries each, the first at the front of S, the second at its end), then
    /// S = prefix (x) suffix is one contiguous, vectorisable multiply per prefix entry: N
    /// multiplications in all, and no scratch buffer.
    fn eval(&self, z: &[[T; J]; 4], s: &mut [T; N]) {
        let Some((p, q)) = self.halves(z, s) else {
            // Not a full grid of this size (validate() rejects it): the one-level product.
            s.fill(T::zero());
            self.kron_in_place(s, z.as_flattened());
            return;
        };
        let (head, suffix) = s.split_at_mut(N - q);
        // Blocks a = p-2 .. 0 land in front of the suffix; block a writes [a q, (a+1) q), all at
        // or after index a, so each prefix entry is read before it is overwritten. The last
        // block is the suffix itself, scaled in place.
        let last = head.get(p.wrapping_sub(1)).copied().unwrap_or(T::zero());
        for a in (0..p.saturating_sub(1)).rev() {
            let base = head[a];
            if let Some(dst) = head.get_mut(a * q..(a + 1) * q) {
                for (d, h) in dst.iter_mut().zip(suffix.iter()) {
                    *d = base * *h;
                }
            }
        }
        suffix.iter_mut().for_each(|h| *h *= last);
    }

    /// On a target without vector floating point (the Cortex-M4F) the structured pass of
    /// [`GridBasis::weights_pass_fused`] is the cheaper one (4,575 instructions for both joints
    /// against 6,520 materialised); on the host, one long sweep over S vectorises better and is
    /// faster ([`GridBasis::weights_pass_swept`], S made as the sweep goes).
    fn weights_pass(
        &self,
        z: &[[T; J]; 4],
        s: &mut [T; N],
        w: &mut [[T; N]; J],
        add: &[T; J],
    ) -> NnPass<T, J> {
        #[cfg(target_arch = "arm")]
        {
            NnPass {
                dot: self.weights_pass_fused(z, s, w, add),
                w_sq: None,
            }
        }
        #[cfg(not(target_arch = "arm"))]
        {
            self.weights_pass_swept(z, s, w, add)
        }
    }

    fn validate(&self) -> Result<(), ConfigError> {
        let dims = 4 * J;
        let nodes = (0..dims).try_fold(1usize, |acc, _| acc.checked_mul(self.n_levels));
        if nodes != Some(N) {
            return Err(ConfigError::RbfSize {
                levels: self.n_levels,
                dims,
                nodes: N,
            });
        }
        Ok(())
    }
}

impl<T: Real> GridBasis<T> {
    /// [`materialised_pass`] with S's entries made four at a time as the sweep reaches them
    /// (`S[a q + b] = P[a] Q[b]`, as [`Basis::eval`] makes them), in one register
    /// (`scalar::Quad`), and both joints' weights swept together: every weight sees the same
    /// operations in the same order, so the results are the same bits, without S's N stores and
    /// 2 N loads. (Left to LLVM, the same loop was vectorised across the two joints instead,
    /// with shuffles: 65.7 M -> 114 M instructions.) The materialised pass where the suffix
    /// grid is not whole chunks of four (an odd number of levels). The host only.
    #[cfg(not(target_arch = "arm"))]
    pub fn weights_pass_swept<const J: usize, const N: usize>(
        &self,
        z: &[[T; J]; 4],
        s: &mut [T; N],
        w: &mut [[T; N]; J],
        add: &[T; J],
    ) -> NnPass<T, J> {
        use scalar::Quad;
        type Q<T> = <T as Real>::Quad;
        if !self.n_levels.is_multiple_of(2) {
            return materialised_pass(self, z, s, w, add);
        }
        let Some((p, q)) = self.halves(z, s) else {
            return materialised_pass(self, z, s, w, add);
        };
        let (head, suffix) = s.split_at(N - q);
        let (suffix, _) = suffix.as_chunks::<4>();
        let rows = w.each_mut().map(|r| r.as_chunks_mut::<4>().0);
        let add = add.map(Q::<T>::splat);
        let mut f = [Q::<T>::splat(T::zero()); J];
        let mut sq = f;
        let mut k = 0;
        for &base in head.iter().take(p) {
            let base = Q::<T>::splat(base);
            for h in suffix {
                let s4 = base * Q::<T>::new(*h);
                for i in 0..J {
                    let Some(wk) = rows[i].get_mut(k) else {
                        continue;
                    };
                    let old = Q::<T>::new(*wk);
                    f[i] = f[i] + old * s4;
                    let new = old + add[i] * s4;
                    *wk = new.to_array();
                    sq[i] = sq[i] + new * new;
                }
                k += 1;
            }
        }
        let sums: [(T, T); J] =
            core::array::from_fn(|i| crate::adapt::fold_lanes(f[i].to_array(), sq[i].to_array()));
        NnPass {
            dot: sums.map(|s| s.0),
            w_sq: Some(sums.map(|s| s.1)),
        }
    }

    /// The NN pass without materialising S: with S[a q + b] = P\[a\] Q\[b\],
    /// `w . S = sum_a P[a] (w_a . Q)` and `w_a += (add P[a]) Q`, so each row of the weights is
    /// swept against the small suffix grid Q. Saves the N multiplications and stores of S.
    pub fn weights_pass_fused<const J: usize, const N: usize>(
        &self,
        z: &[[T; J]; 4],
        s: &mut [T; N],
        w: &mut [[T; N]; J],
        add: &[T; J],
    ) -> [T; J] {
        let Some((p, q)) = self.halves(z, s) else {
            return materialised_pass(self, z, s, w, add).dot;
        };
        let (head, suffix) = s.split_at(N - q);
        let head = head.get(..p).unwrap_or(&[]);
        // The paper's grid (2 levels, J = 2) has 16-entry halves: with the row length known at
        // compile time the row sweep unrolls completely, with no bounds checks and the suffix
        // kept in registers; every other size takes rows of run-time length.
        if let Ok(suffix) = <&[T; 16]>::try_from(suffix) {
            let suffix = *suffix;
            let rows = w.each_mut().map(|wi| wi.as_chunks_mut::<16>().0.iter_mut());
            fused_rows(head, rows, add, |row, c| dot_and_add_fixed(row, &suffix, c))
        } else {
            let rows = w.each_mut().map(|wi| wi.chunks_exact_mut(q));
            fused_rows(head, rows, add, |row, c| {
                crate::adapt::dot_and_add(row, suffix, c)
            })
        }
    }
}

/// The fused NN pass over rows of weights: row a of joint i is paired with the prefix entry
/// `head[a]`; `sweep(row, c)` returns row . Q and adds c Q to the row.
#[inline(always)]
fn fused_rows<T: Real, R, const J: usize>(
    head: &[T],
    mut rows: [impl Iterator<Item = R>; J],
    add: &[T; J],
    mut sweep: impl FnMut(R, T) -> T,
) -> [T; J] {
    let mut f = [T::zero(); J];
    for pa in head {
        for i in 0..J {
            if let Some(row) = rows[i].next() {
                f[i] += *pa * sweep(row, add[i] * *pa);
            }
        }
    }
    f
}

/// [`crate::adapt::dot_and_add`] on arrays of a compile-time length, which the compiler
/// unrolls completely (the slice version, inlined with the same constant length, is not:
/// 800 more instructions per pass on the M4).
#[inline(always)]
fn dot_and_add_fixed<T: Real, const Q: usize>(w: &mut [T; Q], s: &[T; Q], a: T) -> T {
    let mut f = [T::lit(-0.0); 4];
    for k in 0..Q {
        f[k % 4] += w[k] * s[k];
        w[k] += a * s[k];
    }
    (f[0] + f[1]) + (f[2] + f[3])
}

/// Up to N explicit centres, each with its own width.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CentresBasis<T, const J: usize, const N: usize> {
    centres: [[[T; J]; 4]; N],
    inv_width_sq: [T; N],
    len: usize,
}

impl<T: Real, const J: usize, const N: usize> CentresBasis<T, J, N> {
    /// An empty list (every s_k = 0 until centres are pushed).
    pub fn new() -> Self {
        Self {
            centres: [[[T::zero(); J]; 4]; N],
            inv_width_sq: [T::zero(); N],
            len: 0,
        }
    }

    /// Appends a centre `v` (laid out as Z: `[q, q_dot, alpha, alpha_dot]`) with width `sigma`.
    ///
    /// # Errors
    /// [`ConfigError::OutOfRange`] when the list is full, a coordinate is not finite, or the
    /// width is not positive.
    pub fn push(&mut self, v: [[T; J]; 4], sigma: T) -> Result<(), ConfigError> {
        let full = ConfigError::OutOfRange {
            joint: None,
            field: "rbf.centres",
            value: (self.len + 1) as f64,
            rule: "exceeds the compiled node count N",
        };
        if v.iter().flatten().any(|x| !x.is_finite()) {
            return Err(ConfigError::OutOfRange {
                joint: None,
                field: "rbf.centres",
                value: f64::NAN,
                rule: "must be finite",
            });
        }
        if !(sigma > T::zero() && sigma.is_finite()) {
            return Err(ConfigError::OutOfRange {
                joint: None,
                field: "rbf.widths",
                value: sigma.to_f64(),
                rule: "must be > 0",
            });
        }
        let (Some(c), Some(w)) = (
            self.centres.get_mut(self.len),
            self.inv_width_sq.get_mut(self.len),
        ) else {
            return Err(full);
        };
        *c = v;
        *w = T::one() / (sigma * sigma);
        self.len += 1;
        Ok(())
    }

    /// Number of centres in use.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when no centre has been pushed.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

impl<T: Real, const J: usize, const N: usize> Default for CentresBasis<T, J, N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T: Real, const J: usize, const N: usize> Basis<T, J, N> for CentresBasis<T, J, N> {
    fn eval(&self, z: &[[T; J]; 4], s: &mut [T; N]) {
        for ((sk, c), iw) in s
            .iter_mut()
            .zip(&self.centres)
            .zip(&self.inv_width_sq)
            .take(self.len)
        {
            let mut d2 = T::zero();
            for (zb, cb) in z.iter().zip(c) {
                for (zi, ci) in zb.iter().zip(cb) {
                    let d = *zi - *ci;
                    d2 += d * d;
                }
            }
            *sk = (-d2 * *iw).exp_nonpos();
        }
        s.iter_mut().skip(self.len).for_each(|sk| *sk = T::zero());
    }

    fn validate(&self) -> Result<(), ConfigError> {
        if self.len == 0 {
            return Err(ConfigError::OutOfRange {
                joint: None,
                field: "rbf.centres",
                value: 0.0,
                rule: "must list at least one centre",
            });
        }
        Ok(())
    }
}

/// Either layout, chosen at run time (the host reads it from a scenario file).
#[derive(Clone, Copy, Debug, PartialEq)]
#[allow(clippy::large_enum_variant)]
pub enum AnyBasis<T, const J: usize, const N: usize> {
    /// Tensor grid.
    Grid(GridBasis<T>),
    /// Explicit centres.
    Centres(CentresBasis<T, J, N>),
}

impl<T: Real, const J: usize, const N: usize> Basis<T, J, N> for AnyBasis<T, J, N> {
    fn eval(&self, z: &[[T; J]; 4], s: &mut [T; N]) {
        match self {
            Self::Grid(g) => g.eval(z, s),
            Self::Centres(c) => c.eval(z, s),
        }
    }

    fn validate(&self) -> Result<(), ConfigError> {
        match self {
            Self::Grid(g) => Basis::<T, J, N>::validate(g),
            Self::Centres(c) => c.validate(),
        }
    }

    fn weights_pass(
        &self,
        z: &[[T; J]; 4],
        s: &mut [T; N],
        w: &mut [[T; N]; J],
        add: &[T; J],
    ) -> NnPass<T, J> {
        match self {
            Self::Grid(g) => g.weights_pass(z, s, w, add),
            Self::Centres(c) => c.weights_pass(z, s, w, add),
        }
    }
}

#[cfg(test)]
mod tests;
