//! The guards on the adaptive laws (docs/EQUATIONS.md, F4 and R1-R4), closed loop: each one is
//! shown needed (the failure it prevents happens without it) and shown to work, and together
//! they leave the paper's run as it was.

use closed_loop_tests::{Fault, drive, paper_with_faults, run, soak, soak_scenario};
use host_sim::scenario::{OnOutsideSpec, RbfSpec};
use host_sim::{ControllerKind, Precision, Scenario};
use manipulator::FaultKind;

/// The paper's scenario with every guard switched off (F1-F3 stay: they are the sampled-data
/// fixes the paper's figures were measured with).
fn unguarded(mut s: Scenario) -> Scenario {
    let c = &mut s.controller;
    c.robust_layer_beta = None;
    c.lambda_range = None;
    c.h_hat_range_nm = None;
    c.leakage_per_s = None;
    c.dead_zone_rad_s = None;
    c.anti_windup = false;
    s
}

/// Issue 9: the guards must not change the nominal run (its figures within 2 %). Measured:
/// margins -0.09 % and -0.01 %; 0.5 % would already be five times that.
#[test]
fn the_guards_leave_the_paper_run_as_it_was() {
    let with = run(&Scenario::paper(), ControllerKind::Paper, Precision::F64);
    let without = run(
        &unguarded(Scenario::paper()),
        ControllerKind::Paper,
        Precision::F64,
    );
    for (a, b) in with.summary.joints.iter().zip(&without.summary.joints) {
        let rel = (a.min_margin_rad - b.min_margin_rad).abs() / b.min_margin_rad;
        assert!(
            rel < 5e-3,
            "joint {}: margin {} vs {}",
            a.joint,
            a.min_margin_rad,
            b.min_margin_rad
        );
        let fault = |j: &host_sim::summary::JointSummary| j.max_abs_e_fault_rad.unwrap_or(f64::NAN);
        let rel = (fault(a) - fault(b)).abs() / fault(b);
        assert!(
            rel < 2e-2,
            "joint {}: fault-window max |e| {} vs {}",
            a.joint,
            fault(a),
            fault(b)
        );
        assert_eq!(a.saturated_periods, 0);
    }
}

/// R1-R3 under the soak's sensing (noise, quantisation, latency, torque lag): without them the
/// noise pumps lambda_hat far past where the loop chatters within two minutes; with them it
/// stays in its set, no drive is clamped and the command does not chatter.
#[test]
fn noise_cannot_pump_the_estimates() {
    let s = soak_scenario(120.0);
    let bad = soak(&unguarded(s.clone()));
    let worst = bad
        .joints
        .iter()
        .map(|j| j.lambda_hat_max)
        .fold(0.0, f64::max);
    assert!(
        worst > 50.0,
        "without the guards lambda_hat reached only {worst}"
    );

    let good = soak(&s);
    good.check().unwrap();
    for j in &good.joints {
        assert!(j.lambda_hat_max <= 6.0 && j.lambda_hat_min >= 0.1, "{j:?}");
        assert_eq!(j.saturated_periods, 0, "{j:?}");
        assert_eq!(j.sign_flips, 0, "{j:?}");
    }
}

/// R4 on a fault the healthy drive can carry only at its limit for a while (drive 1 of joint 1
/// stuck at -35 Nm, 50 Nm limits): without it h_hat winds up towards its projection edge while
/// the command is clamped, and after the fault the error stays at about half the bound; with it
/// h_hat stays small and the error comes back to where it was.
#[test]
fn anti_windup_keeps_the_estimates_from_winding_up_at_the_limit() {
    let fault: Fault = (
        0,
        0,
        drive(FaultKind::Stuck { torque_nm: -35.0 }),
        5.0,
        Some(10.0),
    );
    let mut with = paper_with_faults(&[fault]);
    with.controller.anti_windup = true;
    // The error leaves its bounds for a moment at the fault's start; here the run goes on, to
    // see what the estimates do (the default stops: tests/tests/funnel.rs).
    with.funnel.on_outside = OnOutsideSpec::Continue;
    let mut without = with.clone();
    without.controller.anti_windup = false;
    let after = |s: &Scenario| {
        let o = run(s, ControllerKind::Paper, Precision::F64);
        assert!(
            o.summary.joints[0].saturated_periods > 100,
            "the case must clamp"
        );
        let t = &o.run.trace;
        let c = t.joint(0);
        let (mut max_e, mut max_h) = (0.0f64, 0.0f64);
        for k in 0..t.rows() {
            let row = t.row(k);
            max_h = max_h.max(row[c.h_hat()].abs());
            if row[0] >= 10.5 {
                max_e = max_e.max(row[c.e()].abs());
            }
        }
        (max_e, max_h)
    };
    let (e_with, h_with) = after(&with);
    let (e_without, h_without) = after(&without);
    assert!(h_without > 9.0, "without R4 h_hat reached only {h_without}");
    assert!(
        e_without > 0.03,
        "without R4 the error after the fault was {e_without}"
    );
    assert!(h_with < 2.0, "with R4 h_hat reached {h_with}");
    assert!(
        e_with < 0.01,
        "with R4 the error after the fault was {e_with}"
    );
}

/// F4 with the 6561-node grid: without it the robust term, a sign function at this f_hat, makes
/// the command change sign with a jump over 5 Nm in about half the periods; with it in none.
#[test]
fn the_larger_network_does_not_chatter() {
    let mut s = Scenario::paper();
    s.rbf = RbfSpec::Grid {
        levels: vec![-1.0, 0.0, 1.0],
        width: 2.0,
    };
    let mut no_f4 = s.clone();
    no_f4.controller.robust_layer_beta = None;
    let bad = soak(&no_f4);
    assert!(
        bad.joints.iter().all(|j| j.flip_fraction() > 0.1),
        "without F4: {:?}",
        bad.joints
    );
    let good = soak(&s);
    good.check().unwrap();
    for j in &good.joints {
        assert_eq!(j.sign_flips, 0, "{j:?}");
    }
}
