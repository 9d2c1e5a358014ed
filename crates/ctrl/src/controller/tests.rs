//! Unit tests of `controller`.

use super::*;
use crate::{AnyBasis, CentresBasis, K3Form, Reference};
use proptest::prelude::*;

type Paper<T> = Controller<T, 2, 256>;

fn paper<T: Real>() -> Paper<T> {
    Controller::new(
        Config::paper(1e-3),
        GridBasis::paper(),
        [T::lit(0.2), T::lit(-0.2)],
    )
    .unwrap()
}

#[test]
fn first_step_matches_a_hand_evaluation() {
    let mut c = paper::<f64>();
    let r = Reference::paper().sample::<f64>(0.0);
    let q = [0.2, 1.8];
    let out = c.step(0.0, &q, &[0.0, 0.0], &r);
    // W_hat(0) = 0 so f_hat = 0; h_hat(0) = 0; xi = +-1 so zeta = 1.
    let delta = (2.0 * 0.92f64 * 0.92 + 0.5).sqrt();
    let alpha1 = 0.3 - 0.4 - 2.0 * 0.008 - delta * 0.2 - 2.0 * 0.2f64.sqrt();
    let z1 = 0.0 - alpha1;
    let th1 = -2.0 * z1 - 0.2 - 2.0 * z1 * z1 * z1 - 2.0 * z1.sqrt();
    assert!((out.joints[0].tau_hat_nm - th1).abs() < 1e-12);
    assert!((out.command_nm[0] - 0.5 * th1).abs() < 1e-12);
    assert_eq!(out.joints[0].f_hat_nm, 0.0);
    // lambda_hat(1) = 0.5 - c z tau_hat dt, within the 10 % clamp here.
    assert!((out.joints[0].lambda_hat - (0.5 - z1 * th1 * 1e-3)).abs() < 1e-12);
    assert!((out.joints[0].h_hat_nm - z1 * 1e-3).abs() < 1e-15);
}

#[test]
fn initial_error_outside_bounds_is_rejected() {
    let err = Paper::<f64>::new(Config::paper(1e-3), GridBasis::paper(), [0.2, -1.0]).unwrap_err();
    assert_eq!(
        format!("{err}"),
        "joint 2: initial error -1 rad is outside the prescribed bounds (-1, 1)"
    );
    let bad_grid = GridBasis::new(&[-1.0, 0.0, 1.0], 2.0).unwrap();
    assert!(matches!(
        Paper::<f64>::new(Config::paper(1e-3), bad_grid, [0.0; 2]),
        Err(ConfigError::RbfSize { .. })
    ));
}

#[test]
fn non_finite_input_latches_and_zeroes_the_command() {
    let mut c = paper::<f32>();
    let r = Reference::paper().sample::<f32>(0.0);
    let ok = c.step(0.0, &[0.2, 1.8], &[0.0; 2], &r);
    assert!(ok.fault.is_none() && ok.command_nm[0] != 0.0);
    let bad = c.step(0.001, &[f32::NAN, 1.8], &[0.0; 2], &r);
    assert_eq!(bad.fault, Some(Fault::NonFiniteInput));
    assert_eq!(bad.command_nm, [0.0; 2]);
    // Latched: good input does not clear it.
    let still = c.step(0.002, &[0.2, 1.8], &[0.0; 2], &r);
    assert_eq!(still.fault, Some(Fault::NonFiniteInput));
    assert_eq!(still.command_nm, [0.0; 2]);
    assert!(c.lambda_hat()[0].is_finite());
    c.reset();
    assert!(c.step(0.003, &[0.2, 1.8], &[0.0; 2], &r).fault.is_none());
}

#[test]
fn literal_and_explicit_centre_variants_run() {
    let mut cfg = Config::<f64, 2>::paper(1e-3);
    cfg.k3_form = K3Form::Literal;
    let mut centres = CentresBasis::<f64, 2, 256>::new();
    for k in 0..256usize {
        let mut v = [[0.0; 2]; 4];
        for (d, x) in v.iter_mut().flatten().enumerate() {
            *x = if (k >> (7 - d)) & 1 == 0 { -1.0 } else { 1.0 };
        }
        centres.push(v, 2.0).unwrap();
    }
    let r = Reference::paper().sample::<f64>(0.5);
    let mut grid: Controller<f64, 2, 256, AnyBasis<f64, 2, 256>> =
        Controller::new(cfg, AnyBasis::Grid(GridBasis::paper()), [0.1, 0.1]).unwrap();
    let mut list: Controller<f64, 2, 256, AnyBasis<f64, 2, 256>> =
        Controller::new(cfg, AnyBasis::Centres(centres), [0.1, 0.1]).unwrap();
    for k in 0..50 {
        let t = k as f64 * 1e-3;
        let q = [r.q_rad[0] + 0.05, r.q_rad[1] - 0.05];
        let a = grid.step(t, &q, &[0.1, -0.2], &r);
        let b = list.step(t, &q, &[0.1, -0.2], &r);
        for i in 0..2 {
            assert!((a.command_nm[i] - b.command_nm[i]).abs() < 1e-12);
        }
    }
    assert!(grid.w_norm()[0] > 0.0);
}

/// \[50\] integrated directly, W <- (1 - dt Q m) W + dt Q z S(Z), from the step's own z, alpha
/// and alpha_dot, against the controller's scaled representation: a sigma-modification that
/// halves the scale every few periods exercises the folding as well.
#[test]
fn weights_follow_equation_50_through_scale_folding() {
    let mut cfg = Config::<f64, 2>::paper(1e-3);
    for j in &mut cfg.joints {
        j.nn_gain = 100.0;
        j.sigma_mod = 2.0; // dt Q m = 0.2 per period
    }
    let basis = GridBasis::<f64>::paper();
    let mut c: Controller<f64, 2, 256> = Controller::new(cfg, basis, [0.1, 0.1]).unwrap();
    let reference = Reference::paper();
    let mut w_ref = [[0.0f64; 256]; 2];
    let mut s = [0.0f64; 256];
    for k in 0..40 {
        let t = k as f64 * 1e-3;
        let r = reference.sample::<f64>(t);
        let q = [r.q_rad[0] + 0.05, r.q_rad[1] - 0.04];
        let qd = [0.1 + 0.01 * k as f64, -0.2];
        let out = c.step(t, &q, &qd, &r);
        assert!(out.fault.is_none());
        let d = out.joints;
        let z = [
            [q[0], q[1]],
            [qd[0], qd[1]],
            [d[0].alpha_rad_s, d[1].alpha_rad_s],
            [d[0].alpha_dot_rad_s2, d[1].alpha_dot_rad_s2],
        ];
        Basis::<f64, 2, 256>::eval(&basis, &z, &mut s);
        for i in 0..2 {
            let f: f64 = w_ref[i].iter().zip(&s).map(|(w, s)| w * s).sum();
            assert!(
                (d[i].f_hat_nm - f).abs() <= 1e-9 * (1.0 + f.abs()),
                "period {k} joint {i}: f_hat {} vs {f}",
                d[i].f_hat_nm
            );
            for (w, sk) in w_ref[i].iter_mut().zip(&s) {
                *w = (1.0 - 1e-3 * 100.0 * 2.0) * *w + 1e-3 * 100.0 * d[i].z_rad_s * sk;
            }
            let norm = w_ref[i].iter().map(|w| w * w).sum::<f64>().sqrt();
            assert!(
                (c.w_norm()[i] - norm).abs() <= 1e-9 * norm,
                "period {k} joint {i}: |W| {} vs {norm}",
                c.w_norm()[i]
            );
            // The norm the pass summed on the way is the one a sweep finds.
            let swept = c.w_norm_swept()[i];
            assert!(
                (c.w_norm()[i] - swept).abs() <= 1e-13 * swept,
                "period {k} joint {i}: |W| from the pass {} vs swept {swept}",
                c.w_norm()[i]
            );
        }
    }
    assert!(c.w_norm()[0] > 0.0);
    // A reset forgets the weights and their norm.
    c.reset();
    assert_eq!(c.w_norm(), [0.0; 2]);
}

proptest! {
    /// Any finite input in a wide envelope (errors of 10 rad, far outside the funnel, and
    /// speeds of 50 rad/s, at any time) gives a finite command and no fault.
    #[test]
    fn finite_inputs_in_a_wide_envelope_give_finite_commands(
        t in 0.0f64..1e4,
        q in prop::array::uniform2(-10.0f64..10.0),
        qd in prop::array::uniform2(-50.0f64..50.0),
        steps in 1usize..20,
    ) {
        let mut c64 = paper::<f64>();
        let mut c32 = paper::<f32>();
        let reference = Reference::paper();
        for k in 0..steps {
            let tk = t + k as f64 * 1e-3;
            let out = c64.step(tk, &q, &qd, &reference.sample(tk));
            prop_assert!(out.fault.is_none());
            prop_assert!(out.command_nm.iter().all(|v| v.is_finite()));
            let q32 = q.map(|x| x as f32);
            let out = c32.step(tk as f32, &q32, &qd.map(|x| x as f32), &reference.sample(tk));
            prop_assert!(out.fault.is_none());
            prop_assert!(out.command_nm.iter().all(|v| v.is_finite()));
        }
    }

    /// Inside the funnel, with |e_dot| < 5 rad/s, tau_hat is bounded by the sum of its terms'
    /// bounds: |alpha| < 2, so |z| < 7.6; k4|z| < 15.2, zeta|e| < 12.5 (xi >= 0.08),
    /// k5|z|^3 < 878, k6 sqrt|z| < 5.6, and |h_hat|, |f_hat| < 1 within 40 periods: < 1000 Nm.
    #[test]
    fn commands_inside_the_funnel_are_bounded(
        t in 0.0f64..100.0,
        off in prop::array::uniform2(-0.079f64..0.079),
        dev in prop::array::uniform2(-5.0f64..5.0),
        steps in 1usize..40,
    ) {
        let mut c = paper::<f64>();
        let reference = Reference::paper();
        for k in 0..steps {
            let tk = t + k as f64 * 1e-3;
            let r = reference.sample::<f64>(tk);
            let q = [r.q_rad[0] + off[0], r.q_rad[1] + off[1]];
            let qd = [r.q_dot_rad_s[0] + dev[0], r.q_dot_rad_s[1] + dev[1]];
            let lam = c.lambda_hat();
            let out = c.step(tk, &q, &qd, &r);
            prop_assert!(out.fault.is_none());
            for i in 0..2 {
                prop_assert!(out.joints[i].tau_hat_nm.abs() < 1000.0, "tau_hat {}", out.joints[i].tau_hat_nm);
                prop_assert!((out.command_nm[i] - lam[i] * out.joints[i].tau_hat_nm).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn arbitrary_bits_never_panic(bits in prop::array::uniform8(any::<u64>())) {
        let f = bits.map(f64::from_bits);
        let mut c = paper::<f64>();
        let r = RefSample { q_rad: [f[4], f[5]], q_dot_rad_s: [f[6], f[7]], q_ddot_rad_s2: [f[0], f[1]] };
        let out = c.step(f[0], &[f[1], f[2]], &[f[3], f[4]], &r);
        prop_assert!(out.command_nm.iter().all(|v| v.is_finite()));
        let out32 = paper::<f32>().step(f[0] as f32, &[f[1] as f32, f[2] as f32], &[0.0; 2],
            &Reference::paper().sample::<f32>(0.0));
        prop_assert!(out32.command_nm.iter().all(|v| v.is_finite()));
    }
}

/// R4: the first step of the paper's start asks for a large negative command, and [45], [46]
/// would both push it further (lambda_hat up, h_hat up). At a limit below that command neither
/// integrates; above it, both do, exactly as without the limit.
#[test]
fn at_the_command_limit_no_estimate_integrates_deeper() {
    let r = Reference::paper().sample::<f64>(0.0);
    let (q, qd) = ([0.2, 1.8], [0.0, 0.0]);
    let free = paper::<f64>().step(0.0, &q, &qd, &r);
    let v = free.command_nm[0];
    assert!(v < -1.0, "{v}");
    assert!(free.joints[0].lambda_hat > 0.5 && free.joints[0].h_hat_nm > 0.0);

    let mut held = paper::<f64>();
    held.set_command_limits([v.abs() * 0.5, 1e6]);
    let out = held.step(0.0, &q, &qd, &r);
    assert_eq!(
        out.command_nm, free.command_nm,
        "R4 never changes the command itself"
    );
    assert_eq!(out.joints[0].lambda_hat, 0.5);
    assert_eq!(out.joints[0].h_hat_nm, 0.0);
    // Joint 2 is far from its limit: untouched.
    assert_eq!(out.joints[1], free.joints[1]);

    let mut roomy = paper::<f64>();
    roomy.set_command_limits([v.abs() * 2.0, 1e6]);
    assert_eq!(roomy.step(0.0, &q, &qd, &r).joints, free.joints);

    // And with R4 off the limit is ignored.
    let mut cfg = Config::paper(1e-3);
    cfg.anti_windup = false;
    let mut off = Paper::<f64>::new(cfg, GridBasis::paper(), [0.2, -0.2]).unwrap();
    off.set_command_limits([v.abs() * 0.5, 1e6]);
    assert_eq!(off.step(0.0, &q, &qd, &r).joints, free.joints);
}

/// R3: with a dead-zone wider than |z| the estimates move only by the leakage (R2), which is
/// zero at their initial values; the command is the same as without it.
#[test]
fn inside_the_dead_zone_nothing_adapts() {
    let r = Reference::paper().sample::<f64>(0.0);
    let (q, qd) = ([0.2, 1.8], [0.0, 0.0]);
    let free = paper::<f64>().step(0.0, &q, &qd, &r);
    let z_max = free
        .joints
        .iter()
        .map(|j| j.z_rad_s.abs())
        .fold(0.0, f64::max);
    let mut cfg = Config::paper(1e-3);
    cfg.dead_zone_rad_s = Some(z_max * 1.01);
    let mut dz = Paper::<f64>::new(cfg, GridBasis::paper(), [0.2, -0.2]).unwrap();
    let out = dz.step(0.0, &q, &qd, &r);
    assert_eq!(out.command_nm, free.command_nm);
    for j in &out.joints {
        assert_eq!((j.lambda_hat, j.h_hat_nm), (0.5, 0.0));
    }
    assert_eq!(dz.w_norm(), [0.0; 2], "W_hat did not learn either");
}
