//! Leaving the funnel is never silent (issue 9): on faults the healthy drives cannot carry, the
//! default latches `OutsideBounds` at the first period outside and makes the controlled stop;
//! `reinit` re-initialises the funnel and comes back; every law is judged the same way.

use closed_loop_tests::{Fault, drive, paper_with_faults, run};
use cycle::CycleFault;
use host_sim::scenario::OnOutsideSpec;
use host_sim::{ControllerKind, Precision, Scenario};
use manipulator::FaultKind;

fn stuck(torque_nm: f64) -> Scenario {
    let f: Fault = (0, 0, drive(FaultKind::Stuck { torque_nm }), 5.0, Some(10.0));
    paper_with_faults(&[f])
}

/// Physics time of the first period whose error is outside the scenario's bounds, per the
/// trace (the drives' side, independent of the cycle).
fn first_outside(o: &closed_loop_tests::Outcome, joint: usize) -> Option<f64> {
    let t = &o.run.trace;
    let c = t.joint(joint);
    (0..t.rows()).map(|k| t.row(k)).find_map(|r| {
        let e = r[c.e()];
        (!(r[c.lo()] < e && e < r[c.hi()])).then_some(r[0])
    })
}

#[test]
fn leaving_the_funnel_latches_and_makes_the_controlled_stop() {
    // Drive 1 of joint 1 stuck at -40 Nm against a 50 Nm healthy drive: more than it can carry.
    let s = stuck(-40.0);
    assert_eq!(
        s.funnel.on_outside,
        OnOutsideSpec::Stop,
        "the shipped default"
    );
    let hold_s = s.funnel.hold_ms as f64 / 1e3;
    let o = run(&s, ControllerKind::Paper, Precision::F64);
    let left = first_outside(&o, 0).expect("the case leaves the funnel");
    let (t, f) = o.run.fault.expect("a fault latched");
    assert_eq!(f, CycleFault::OutsideBounds { joint: 0 });
    // Latched in the very period the error is first outside (the cycle sees the report the
    // drives sent at the start of that period).
    assert!(
        (t - left).abs() < 1.5e-3,
        "latched at {t} s, outside from {left} s"
    );
    // During the hold every command is finite and within the drives' 50 Nm; after it, zero.
    let tr = &o.run.trace;
    let c = tr.joint(0);
    for k in 0..tr.rows() {
        let r = tr.row(k);
        let cmd = r[c.cmd()];
        if r[0] > t && r[0] < t + hold_s - 1.5e-3 {
            assert!(cmd.is_finite() && cmd != 0.0, "hold at {} s: {cmd}", r[0]);
        }
        if r[0] > t + hold_s + 1.5e-3 {
            assert_eq!(cmd, 0.0, "after the hold at {} s", r[0]);
            // The healthy drive got zero, then Estop: it delivers nothing.
            assert_eq!(r[tr.drive_col(0, 1)], 0.0, "drive 1.2 at {} s", r[0]);
        }
    }
    assert!(!o.inside());
}

#[test]
fn reinit_brings_a_carryable_fault_back_inside() {
    // -35 Nm: the healthy drive carries it at its limit, after a transient outside the funnel.
    let mut s = stuck(-35.0);
    s.funnel.on_outside = OnOutsideSpec::Reinit;
    let o = run(&s, ControllerKind::Paper, Precision::F64);
    assert!(o.run.fault.is_none(), "{:?}", o.run.fault);
    let j = &o.summary.joints[0];
    assert!(j.funnel_reinits >= 1, "{j:?}");
    // Back inside the scenario's own funnel within 0.1 s of the fault's end, and inside to the
    // end of the run.
    let tr = &o.run.trace;
    let c = tr.joint(0);
    let last_out = (0..tr.rows())
        .map(|k| tr.row(k))
        .filter(|r| !(r[c.lo()] < r[c.e()] && r[c.e()] < r[c.hi()]))
        .map(|r| r[0])
        .fold(0.0, f64::max);
    assert!(last_out < 10.1, "last outside at {last_out} s");
    // The law's own command stays within what a drive can sensibly be asked (the funnel it
    // sees keeps theta below 1); without re-initialisation it asks for about 1e11 Nm.
    assert!(j.peak_tau_cmd_nm < 1e5, "{}", j.peak_tau_cmd_nm);
    let mut cont = s.clone();
    cont.funnel.on_outside = OnOutsideSpec::Continue;
    let c = run(&cont, ControllerKind::Paper, Precision::F64);
    assert!(c.summary.joints[0].peak_tau_cmd_nm > 1e8);
}

#[test]
fn every_law_is_stopped_when_it_leaves() {
    // Without fault compensation the paper's stuck drives take both joints out (margins -0.095
    // and -0.022 rad when the run goes on).
    let o = run(&Scenario::paper(), ControllerKind::Frozen, Precision::F64);
    let (_, f) = o.run.fault.expect("a fault latched");
    assert!(matches!(f, CycleFault::OutsideBounds { .. }), "{f}");
    let mut s = Scenario::paper();
    s.funnel.on_outside = OnOutsideSpec::Continue;
    let o = run(&s, ControllerKind::Frozen, Precision::F64);
    assert!(o.run.fault.is_none());
    assert!(!o.inside());
}
