//! The paper's scenario end to end (section 4.2): both errors inside their prescribed bounds at
//! every control period, in f64 and in the MCU's f32, and the two precisions agree.

use closed_loop_tests::run;
use host_sim::{ControllerKind, Precision, Scenario};

#[test]
fn paper_scenario_stays_inside_the_bounds_in_f64() {
    let o = run(&Scenario::paper(), ControllerKind::Paper, Precision::F64);
    assert_eq!(
        o.run.trace.rows(),
        20_000,
        "one row per 1 kHz period for 20 s"
    );
    assert!(o.summary.fault.is_none());
    for j in &o.summary.joints {
        assert!(j.inside_bounds, "joint {} left its bounds: {j:?}", j.joint);
        assert!(
            j.min_margin_rad > 0.04,
            "joint {}: margin {}",
            j.joint,
            j.min_margin_rad
        );
        // The paper: "converges ... within 2 s"; docs/EQUATIONS.md (D) expects well under 0.5 s.
        let settle = j.settle_time_s.expect("settles");
        assert!(settle < 0.5, "joint {} settles at {settle} s", j.joint);
        // The stuck drives (5 s to 10 s) disturb the error but it stays below rho_inf.
        assert!(j.max_abs_e_fault_rad.expect("fault window") < 0.08);
        // Never near the drives' limits: the envelope does not touch the nominal run.
        assert_eq!(j.saturated_periods, 0, "joint {}", j.joint);
        // And the feedback limits never reject a real report.
        assert_eq!(j.implausible_reports, 0, "joint {}", j.joint);
    }
}

#[test]
fn paper_scenario_stays_inside_the_bounds_in_f32() {
    let o = run(&Scenario::paper(), ControllerKind::Paper, Precision::F32);
    assert!(o.summary.fault.is_none());
    for j in &o.summary.joints {
        assert!(
            j.inside_bounds,
            "joint {} left its bounds in f32: {j:?}",
            j.joint
        );
        assert!(j.settle_time_s.expect("settles") < 0.5);
    }
}

/// f32 carries 24 bits (6e-8 relative). The loop is contracting, so rounding does not grow: the
/// errors of the two runs measured 2.4e-7 and 5.5e-7 rad apart at worst. 1e-5 rad is 1/8000 of
/// the settled bound (0.08 rad): a disagreement that large would mean a precision bug, not
/// rounding.
#[test]
fn f32_and_f64_controllers_agree() {
    let a = run(&Scenario::paper(), ControllerKind::Paper, Precision::F64);
    let b = run(&Scenario::paper(), ControllerKind::Paper, Precision::F32);
    let (ta, tb) = (&a.run.trace, &b.run.trace);
    assert_eq!(ta.rows(), tb.rows());
    for i in 0..2 {
        let c = ta.joint(i);
        let max_de = (0..ta.rows())
            .map(|k| (ta.row(k)[c.e()] - tb.row(k)[c.e()]).abs())
            .fold(0.0, f64::max);
        assert!(
            max_de < 1e-5,
            "joint {}: f32 and f64 errors differ by {max_de} rad",
            i + 1
        );
        assert!(max_de > 0.0, "the f32 run must really be f32");
        let la = a.summary.joints[i].final_lambda_hat;
        let lb = b.summary.joints[i].final_lambda_hat;
        assert!(((la - lb) / la).abs() < 1e-3, "lambda_hat {la} vs {lb}");
    }
}

/// The expectations of docs/EQUATIONS.md (D) of the sampled controller with F1-F3: no sample-to-sample torque
/// oscillation above 0.05 Nm after the start, lambda_hat rising several-fold but bounded.
#[test]
fn sampled_torque_does_not_chatter_and_lambda_hat_grows_boundedly() {
    let o = run(&Scenario::paper(), ControllerKind::Paper, Precision::F32);
    let tr = &o.run.trace;
    for i in 0..2 {
        let c = tr.joint(i);
        let cmd: Vec<f64> = tr.column(c.cmd());
        // A +-a oscillation every two samples shows as a second difference of 4a.
        let worst = (1000..cmd.len() - 1)
            .filter(|k| {
                let t = tr.row(*k)[0];
                // The fault edges are steps, not chatter.
                !(4.99..5.3).contains(&t) && !(9.99..10.3).contains(&t)
            })
            .map(|k| (cmd[k + 1] - 2.0 * cmd[k] + cmd[k - 1]).abs() / 4.0)
            .fold(0.0, f64::max);
        assert!(
            worst < 0.05,
            "joint {}: oscillation amplitude {worst} Nm",
            i + 1
        );
        let lam = o.summary.joints[i].final_lambda_hat;
        assert!(
            lam > 1.0 && lam < 12.0,
            "joint {}: lambda_hat(20 s) = {lam}",
            i + 1
        );
    }
}
