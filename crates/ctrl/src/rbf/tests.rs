//! Unit tests of `rbf`.

use super::*;

fn z_sample() -> [[f64; 2]; 4] {
    [[0.3, -1.2], [0.05, 0.7], [-0.4, 2.0], [1.5, -0.9]]
}

/// The product tree must equal the direct definition \[7\] for every node.
#[test]
fn grid_product_tree_equals_direct_gaussians() {
    let g = GridBasis::new(&[-1.0, 1.0], 2.0).unwrap();
    let mut s = [0.0; 256];
    Basis::<f64, 2, 256>::eval(&g, &z_sample(), &mut s);
    let flat: Vec<f64> = z_sample().iter().flatten().copied().collect();
    for (k, sk) in s.iter().enumerate() {
        let mut d2 = 0.0;
        for (dim, zd) in flat.iter().enumerate() {
            let digit = (k >> (7 - dim)) & 1;
            let c = if digit == 0 { -1.0 } else { 1.0 };
            d2 += (zd - c) * (zd - c);
        }
        let direct = (-d2 / 4.0).exp();
        // Eight rounded products against one exponential of the rounded sum: a few ulp.
        assert!(
            (sk - direct).abs() <= 1e-14 * direct,
            "node {k}: {sk} vs {direct}"
        );
    }
}

#[test]
fn three_level_grid_matches_explicit_centres() {
    // J = 1: 4 dims, 3 levels, 81 nodes; the same nodes listed explicitly.
    let levels = [-1.0, 0.0, 1.0];
    let g = GridBasis::new(&levels, 1.5).unwrap();
    Basis::<f64, 1, 81>::validate(&g).unwrap();
    let mut c = CentresBasis::<f64, 1, 81>::new();
    for k in 0..81usize {
        let d = |p: u32| levels[(k / 3usize.pow(p)) % 3];
        c.push([[d(3)], [d(2)], [d(1)], [d(0)]], 1.5).unwrap();
    }
    let z = [[0.2], [-0.7], [1.1], [0.0]];
    let (mut sg, mut sc) = ([0.0; 81], [0.0; 81]);
    g.eval(&z, &mut sg);
    c.eval(&z, &mut sc);
    for (a, b) in sg.iter().zip(&sc) {
        assert!((a - b).abs() < 1e-15);
    }
}

/// The structured NN pass of `g` equals the pass over the materialised S.
fn check_fused_pass<const J: usize, const N: usize>(g: &GridBasis<f64>, z: &[[f64; J]; 4]) {
    let mut w1 = [[0.0f64; N]; J];
    for (k, x) in w1.iter_mut().flatten().enumerate() {
        *x = (k as f64 * 0.37).sin();
    }
    let mut w2 = w1;
    let add: [f64; J] = core::array::from_fn(|i| 0.3 - i as f64);
    let mut s = [0.0; N];
    let f1 = g.weights_pass_fused(z, &mut s, &mut w1, &add);
    let mut s2 = [0.0; N];
    Basis::<f64, J, N>::eval(g, z, &mut s2);
    for i in 0..J {
        let f2 = crate::adapt::dot_and_add(&mut w2[i], &s2, add[i]);
        assert!((f1[i] - f2).abs() < 1e-12, "{} vs {f2}", f1[i]);
        for k in 0..N {
            assert!((w1[i][k] - w2[i][k]).abs() < 1e-15);
        }
    }
}

/// The paper's grid (rows of 16, unrolled) and a 3-level one (rows of 9, the general loop).
#[test]
fn grid_weights_pass_equals_the_materialised_pass() {
    let g = GridBasis::new(&[-1.0, 1.0], 2.0).unwrap();
    check_fused_pass::<2, 256>(&g, &z_sample());
    let g3 = GridBasis::new(&[-1.0, 0.0, 1.0], 1.5).unwrap();
    check_fused_pass::<1, 81>(&g3, &[[0.2], [-0.7], [1.1], [0.0]]);
}

/// The host's swept pass equals the materialised pass bit for bit: the dot products, |w|^2
/// and every updated weight.
#[cfg(not(target_arch = "arm"))]
fn check_swept_pass<T: Real, const J: usize, const N: usize>(g: &GridBasis<T>, z: &[[T; J]; 4]) {
    let mut w1 = [[T::zero(); N]; J];
    for (k, x) in w1.iter_mut().flatten().enumerate() {
        *x = T::lit((k as f64 * 0.37).sin());
    }
    let mut w2 = w1;
    let add: [T; J] = core::array::from_fn(|i| T::lit(0.3 - i as f64 * 1.7));
    let got = g.weights_pass_swept(z, &mut [T::zero(); N], &mut w1, &add);
    let want = materialised_pass(g, z, &mut [T::zero(); N], &mut w2, &add);
    let bits = |x: &T| x.to_f64().to_bits();
    assert_eq!(got.dot.map(|x| bits(&x)), want.dot.map(|x| bits(&x)));
    assert_eq!(
        got.w_sq.map(|q| q.map(|x| bits(&x))),
        want.w_sq.map(|q| q.map(|x| bits(&x)))
    );
    assert!(
        w1.iter()
            .flatten()
            .zip(w2.iter().flatten())
            .all(|(a, b)| bits(a) == bits(b))
    );
}

/// The paper's grid in both precisions, four levels (rows of 256), and three (not whole
/// chunks of four: the materialised pass itself).
#[cfg(not(target_arch = "arm"))]
#[test]
fn grid_swept_pass_equals_the_materialised_pass_bit_for_bit() {
    let z = z_sample();
    check_swept_pass::<f64, 2, 256>(&GridBasis::new(&[-1.0, 1.0], 2.0).unwrap(), &z);
    let z32 = z.map(|r| r.map(|x| x as f32));
    check_swept_pass::<f32, 2, 256>(&GridBasis::new(&[-1.0, 1.0], 2.0).unwrap(), &z32);
    let g4 = GridBasis::new(&[-1.5, -0.5, 0.5, 1.5], 1.2).unwrap();
    check_swept_pass::<f64, 1, 256>(&g4, &[[0.2], [-0.7], [1.1], [0.0]]);
    let g3 = GridBasis::new(&[-1.0, 0.0, 1.0], 1.5).unwrap();
    check_swept_pass::<f64, 1, 81>(&g3, &[[0.2], [-0.7], [1.1], [0.0]]);
}

#[test]
fn grid_size_mismatch_is_rejected() {
    let g = GridBasis::new(&[-1.0, 0.0, 1.0], 2.0).unwrap();
    assert_eq!(
        Basis::<f64, 2, 256>::validate(&g),
        Err(ConfigError::RbfSize {
            levels: 3,
            dims: 8,
            nodes: 256
        })
    );
    assert!(GridBasis::<f64>::new(&[], 2.0).is_err());
    assert!(GridBasis::new(&[0.0], -1.0).is_err());
    assert!(GridBasis::new(&[f64::NAN], 1.0).is_err());
}

#[test]
fn explicit_centres_fill_up_to_capacity_and_zero_the_rest() {
    let mut c = CentresBasis::<f64, 2, 3>::new();
    assert!(c.validate().is_err());
    c.push([[0.0; 2]; 4], 1.0).unwrap();
    c.push([[1.0; 2]; 4], 2.0).unwrap();
    let mut s = [9.0; 3];
    c.eval(&[[0.0; 2]; 4], &mut s);
    assert_eq!(s[0], 1.0);
    assert!((s[1] - (-8.0f64 / 4.0).exp()).abs() < 1e-15);
    assert_eq!(s[2], 0.0);
    c.push([[0.0; 2]; 4], 1.0).unwrap();
    assert!(c.push([[0.0; 2]; 4], 1.0).is_err());
    assert!(c.push([[f64::INFINITY; 2]; 4], 1.0).is_err());
}

#[test]
fn huge_inputs_give_zero_not_nan_in_f32() {
    let g = GridBasis::<f32>::paper();
    let mut s = [1.0f32; 256];
    Basis::<f32, 2, 256>::eval(&g, &[[1e30; 2]; 4], &mut s);
    assert!(s.iter().all(|x| *x == 0.0));
}
