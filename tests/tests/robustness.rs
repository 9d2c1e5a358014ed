//! Robustness of the model-free controller: the same configuration closes the loop around other
//! arms, from initial errors near the bound, and with the paper's literal k3 term.

use closed_loop_tests::run;
use host_sim::{ControllerKind, Precision, Scenario};

/// The controller reads nothing of the plant but q and q_dot: masses and inertias scaled by 0.7
/// and 1.3 with the same gains.
#[test]
fn the_same_controller_holds_arms_with_scaled_masses() {
    for k in [0.7, 1.3] {
        let mut s = Scenario::paper();
        s.arm = s.arm.scaled_mass(k);
        for p in [Precision::F64, Precision::F32] {
            let o = run(&s, ControllerKind::Paper, p);
            assert!(o.inside(), "mass x{k} {p:?}: margin {}", o.min_margin());
        }
    }
}

#[test]
fn initial_errors_near_the_bound_stay_inside() {
    for (a, b) in [
        (0.9, 0.9),
        (0.9, -0.9),
        (-0.9, 0.9),
        (-0.9, -0.9),
        (0.95, -0.95),
        (0.0, 0.0),
    ] {
        let mut s = Scenario::paper();
        let r = s.reference.sample::<f64>(0.0);
        s.q0_rad = [r.q_rad[0] + a, r.q_rad[1] + b];
        for p in [Precision::F64, Precision::F32] {
            let o = run(&s, ControllerKind::Paper, p);
            assert!(o.summary.fault.is_none());
            assert!(
                o.inside(),
                "e(0) = ({a}, {b}) {p:?}: margin {}",
                o.min_margin()
            );
        }
    }
}

/// The literal k3 term of \[33\] (erratum E5) still keeps the errors inside, as docs/EQUATIONS.md (C1) found,
/// with a chattering torque the corrected form does not have.
#[test]
fn literal_k3_form_stays_inside_but_chatters() {
    let mut s = Scenario::paper();
    s.controller.k3_form = ctrl::K3Form::Literal;
    let lit = run(&s, ControllerKind::Paper, Precision::F64);
    assert!(lit.inside(), "margin {}", lit.min_margin());
    let cor = run(&Scenario::paper(), ControllerKind::Paper, Precision::F64);
    let variation = |o: &closed_loop_tests::Outcome| {
        let c = o.run.trace.column(o.run.trace.joint(0).joint());
        c.windows(2)
            .skip(1000)
            .map(|w| (w[1] - w[0]).abs())
            .sum::<f64>()
    };
    let (vl, vc) = (variation(&lit), variation(&cor));
    assert!(
        vl > 10.0 * vc,
        "total variation literal {vl} vs corrected {vc} Nm"
    );
}

#[test]
fn plant_rate_does_not_change_the_result() {
    let mut s = Scenario::paper();
    s.plant_substeps = 20;
    let fine = run(&s, ControllerKind::Paper, Precision::F64);
    let base = run(&Scenario::paper(), ControllerKind::Paper, Precision::F64);
    for i in 0..2 {
        let (a, b) = (&fine.summary.joints[i], &base.summary.joints[i]);
        assert!(
            (a.min_margin_rad - b.min_margin_rad).abs() < 1e-6,
            "{a:?} vs {b:?}"
        );
    }
}
