//! Fault tolerance: the adaptive compensation matters (freezing it fails on the same faults),
//! and the controller holds the funnel over a sweep of stuck torques, onset times and fault
//! kinds, with no knowledge of which drive failed.

use closed_loop_tests::{drive, paper_with_faults, run};
use host_sim::{ControllerKind, Precision, Scenario};
use manipulator::FaultKind;

fn stuck(t1: f64, t2: f64, start: f64, end: Option<f64>) -> Scenario {
    paper_with_faults(&[
        (0, 1, drive(FaultKind::Stuck { torque_nm: t1 }), start, end),
        (1, 1, drive(FaultKind::Stuck { torque_nm: t2 }), start, end),
    ])
}

/// Fails if the compensation does nothing: with lambda_hat and h_hat frozen the same stuck drives
/// push the errors out of the funnel, and their peak during the fault is several times larger.
#[test]
fn frozen_compensation_does_measurably_worse_on_the_same_fault() {
    let s = Scenario::paper();
    let adaptive = run(&s, ControllerKind::Paper, Precision::F64);
    let frozen = run(&s, ControllerKind::Frozen, Precision::F64);
    assert!(adaptive.inside());
    assert!(
        !frozen.inside(),
        "frozen compensation should leave the funnel: {:?}",
        frozen.summary.joints
    );
    for i in 0..2 {
        let a = adaptive.summary.joints[i]
            .max_abs_e_fault_rad
            .expect("fault");
        let f = frozen.summary.joints[i].max_abs_e_fault_rad.expect("fault");
        assert!(f > 3.0 * a, "joint {}: frozen {f} vs adaptive {a}", i + 1);
    }
}

#[test]
fn stuck_torque_sweep_stays_inside() {
    for t1 in [-20.0, -10.0, -5.0, 0.0, 5.0, 10.0, 20.0, 30.0] {
        let o = run(
            &stuck(t1, 0.4 * t1, 5.0, Some(10.0)),
            ControllerKind::Paper,
            Precision::F64,
        );
        assert!(
            o.inside(),
            "stuck at ({t1}, {}) Nm: margin {}",
            0.4 * t1,
            o.min_margin()
        );
    }
}

/// Beyond the healthy drive's authority no controller can hold the joint: stuck at -40 Nm, the
/// healthy drive of joint 1 would have to deliver more than its 50 Nm limit. The test pins down
/// that this is the cause (saturation), not a controller failure at smaller faults.
#[test]
fn a_stuck_torque_beyond_the_healthy_drives_limit_cannot_be_compensated() {
    // The run goes on after the error leaves, to see the saturation (the default stops:
    // tests/tests/funnel.rs).
    let mut s = stuck(-40.0, -16.0, 5.0, Some(10.0));
    s.funnel.on_outside = host_sim::scenario::OnOutsideSpec::Continue;
    let o = run(&s, ControllerKind::Paper, Precision::F64);
    assert!(!o.summary.joints[0].inside_bounds);
    let tr = &o.run.trace;
    let healthy = tr.drive_col(0, 0);
    let saturated = tr
        .iter_rows()
        .filter(|r| (5.0..10.0).contains(&r[0]) && r[healthy].abs() >= 50.0)
        .count();
    assert!(
        saturated > 1000,
        "healthy drive saturated for only {saturated} periods"
    );
    // The cycle's envelope saw it too: it clamped joint 1's command in at least as many periods,
    // and no drive was ever sent more than its limit.
    let clamped = o.summary.joints[0].saturated_periods as usize;
    assert!(clamped >= saturated, "clamped {clamped} < {saturated}");
    let cmd = tr.joint(0).cmd();
    assert!(
        tr.iter_rows().any(|r| r[cmd].abs() > 50.0),
        "the law asked for more"
    );
    for j in 0..2 {
        let c = tr.drive_col(0, j);
        assert!(tr.iter_rows().all(|r| r[c].abs() <= 50.0));
    }
}

#[test]
fn onset_time_sweep_with_permanent_faults_stays_inside() {
    for start in [0.5, 2.0, 5.0, 12.0, 19.0] {
        let o = run(
            &stuck(-5.0, -2.0, start, None),
            ControllerKind::Paper,
            Precision::F64,
        );
        assert!(o.inside(), "onset {start} s: margin {}", o.min_margin());
    }
}

#[test]
fn other_fault_kinds_stay_inside_and_frozen_compensation_does_not() {
    for (name, kind) in [
        (
            "loss of effectiveness 0.3",
            FaultKind::LossOfEffectiveness { effectiveness: 0.3 },
        ),
        ("stuck at last command", FaultKind::StuckAtLast),
        ("idle", FaultKind::Idle),
    ] {
        let s = paper_with_faults(&[
            (0, 1, drive(kind), 5.0, Some(10.0)),
            (1, 1, drive(kind), 5.0, Some(10.0)),
        ]);
        let o = run(&s, ControllerKind::Paper, Precision::F64);
        assert!(o.inside(), "{name}: margin {}", o.min_margin());
        let f = run(&s, ControllerKind::Frozen, Precision::F64);
        assert!(!f.inside(), "{name}: frozen compensation unexpectedly held");
    }
}

#[test]
fn pd_baseline_runs_on_the_same_plant_and_faults() {
    let o = run(&Scenario::paper(), ControllerKind::Pd, Precision::F64);
    assert_eq!(o.run.trace.rows(), 20_000);
    // High-gain PD with the true gravity holds these faults, but with larger errors and torques.
    let p = run(&Scenario::paper(), ControllerKind::Paper, Precision::F64);
    for i in 0..2 {
        let (pd, paper) = (&o.summary.joints[i], &p.summary.joints[i]);
        assert!(
            pd.max_abs_e_fault_rad > paper.max_abs_e_fault_rad,
            "joint {}",
            i + 1
        );
        assert!(pd.peak_tau_nm > paper.peak_tau_nm);
    }
}
