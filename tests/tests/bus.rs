//! The product through its bus: every closed-loop run goes emulated drives -> CAN Simple frames ->
//! control cycle -> frames -> drives. These tests check what the bus adds: the load budget,
//! drives that report errors or leave the bus (flagged, feedback fails over), the safe stop when a
//! joint has no feedback left, start-up errors that name the drive, and lossy buses.

use closed_loop_tests::{drive, paper_with_faults, run};
use cycle::{CycleFault, DriveHealth};
use drive_emu::CanFault;
use host_sim::scenario::FaultAction;
use host_sim::{ControllerKind, Precision, Scenario};
use manipulator::FaultKind;

fn bus(f: CanFault) -> FaultAction {
    FaultAction::Bus(f)
}

/// 2 joints x 2 drives at 1 kHz on 1 Mbit/s: 4 torque commands per period and one encoder report
/// per joint (the drives take turns), each drive's Get_Torques every 15 ms, heartbeats included,
/// computed from the frames really sent with worst-case bit stuffing: at most 70 %.
#[test]
fn bus_load_stays_within_budget() {
    let o = run(&Scenario::paper(), ControllerKind::Paper, Precision::F64);
    let b = &o.summary.bus;
    assert!(b.load_percent <= 70.0, "load {} %", b.load_percent);
    // The figure is real: 4 commands (95 bits) + 2 encoder reports (135 bits) per ms is 65 %,
    // 4 torque reports (135 bits) per 15 ms 3.6 % more.
    assert!(b.load_percent > 68.0, "load {} %", b.load_percent);
    let fps = |name: &str| b.frames_per_s.get(name).copied().unwrap_or(0.0);
    assert!(
        (fps("SetInputTorque") - 4000.0).abs() < 50.0,
        "{:?}",
        b.frames_per_s
    );
    assert!((fps("GetEncoderEstimates") - 2000.0).abs() < 10.0);
    assert!(
        (fps("GetTorques") - 4000.0 / 15.0).abs() < 5.0,
        "{:?}",
        b.frames_per_s
    );
    assert!((fps("Heartbeat") - 40.0).abs() < 1.0);
    assert_eq!((b.rejected, b.unknown_node, b.dropped), (0, 0, 0));
}

/// The drives' other reports at rates a ros_odrive user might set (Get_Iq and Get_Powers every
/// 10 ms, Get_Temperature and Get_Bus_Voltage_Current every 100 ms): on the bus at those rates
/// and counted in the load, while the cycle, which does not use them, runs to the bit as
/// without them. The load they add is what makes them off by default.
#[test]
fn telemetry_at_its_rates_is_on_the_bus_and_changes_nothing_the_cycle_does() {
    let base = Scenario::paper();
    let mut s = base.clone();
    s.bus.iq_ms = 10;
    s.bus.powers_ms = 10;
    s.bus.temperature_ms = 100;
    s.bus.bus_voltage_ms = 100;
    let a = run(&base, ControllerKind::Paper, Precision::F64);
    let o = run(&s, ControllerKind::Paper, Precision::F64);
    let b = &o.summary.bus;
    let fps = |name: &str| b.frames_per_s.get(name).copied().unwrap_or(0.0);
    for (name, per_s) in [
        ("GetIq", 400.0),
        ("GetPowers", 400.0),
        ("GetTemperature", 40.0),
        ("GetBusVoltageCurrent", 40.0),
    ] {
        assert!(
            (fps(name) - per_s).abs() < 0.01 * per_s,
            "{name}: {:?}",
            b.frames_per_s
        );
    }
    assert!(!a.summary.bus.frames_per_s.contains_key("GetIq"));
    // 880 more 8-byte frames a second, at most 135 bits each with stuffing: 11.9 % of 1 Mbit/s.
    let added = b.load_percent - a.summary.bus.load_percent;
    assert!((11.0..=11.9).contains(&added), "{added} %");
    assert!(o.summary.fault.is_none() && o.inside());
    let rows = |x: &closed_loop_tests::Outcome| {
        x.run
            .trace
            .iter_rows()
            .map(<[f64]>::to_vec)
            .collect::<Vec<_>>()
    };
    assert!(rows(&a) == rows(&o), "the cycle's run changed");
}

/// The paper's fault on a real bus is silent: the stuck drives keep reporting CLOSED_LOOP with no
/// error, so the cycle never flags them, and the adaptive law alone compensates.
#[test]
fn silent_stuck_drives_are_invisible_to_the_cycle() {
    let o = run(&Scenario::paper(), ControllerKind::Paper, Precision::F64);
    assert!(
        o.run
            .health_events
            .iter()
            .all(|(t, .., h)| *t == 0.0 || *h == DriveHealth::Ok),
        "{:?}",
        o.run.health_events
    );
    assert!(o.inside());
}

#[test]
fn a_reported_drive_error_is_flagged_and_control_fails_over() {
    let s = paper_with_faults(&[(
        0,
        0,
        bus(CanFault::Reported {
            error_bits: canproto::axis_error::DRV_FAULT,
        }),
        5.0,
        None,
    )]);
    let o = run(&s, ControllerKind::Paper, Precision::F64);
    let flagged = o
        .run
        .health_events
        .iter()
        .find(|(t, i, j, h)| *t > 0.0 && (*i, *j, *h) == (0, 0, DriveHealth::Errored));
    let (t, ..) = flagged.expect("drive 1.1 flagged");
    // Flagged at its next heartbeat.
    assert!((5.0..5.11).contains(t), "flagged at {t}");
    assert!(o.summary.fault.is_none());
    assert!(o.inside(), "margin {}", o.min_margin());
    // The drive went IDLE: it delivers nothing after the fault.
    let tr = &o.run.trace;
    let c = tr.drive_col(0, 0);
    assert!(tr.iter_rows().filter(|r| r[0] > 5.01).all(|r| r[c] == 0.0));
}

#[test]
fn a_drive_gone_from_the_bus_is_flagged_silent_and_control_continues() {
    let s = paper_with_faults(&[(1, 0, bus(CanFault::Gone), 5.0, None)]);
    let o = run(&s, ControllerKind::Paper, Precision::F64);
    let (t, ..) = o
        .run
        .health_events
        .iter()
        .find(|(t, i, j, h)| *t > 0.0 && (*i, *j, *h) == (1, 0, DriveHealth::Silent))
        .expect("drive 2.1 flagged silent");
    // Last heartbeat at or before 5.0 s, timeout 350 ms.
    assert!((5.25..5.46).contains(t), "flagged at {t}");
    assert!(o.summary.fault.is_none(), "{:?}", o.summary.fault);
    assert!(o.inside(), "margin {}", o.min_margin());
    // Its watchdog expired: no torque from it 200 ms after it left.
    let tr = &o.run.trace;
    let c = tr.drive_col(1, 0);
    assert!(tr.iter_rows().filter(|r| r[0] > 5.21).all(|r| r[c] == 0.0));
}

/// With no drive of joint 1 left on the bus, the cycle stops once its last report is older than
/// `feedback_hold_ms` (it runs on the extrapolated report until then): zero
/// torque and Estop to every drive; joint 2's drives obey at once, joint 1's go IDLE when their
/// watchdogs expire.
#[test]
fn losing_every_drive_of_a_joint_stops_safely() {
    let s = paper_with_faults(&[
        (0, 0, bus(CanFault::Gone), 5.0, None),
        (0, 1, bus(CanFault::Gone), 5.0, None),
    ]);
    let o = run(&s, ControllerKind::Paper, Precision::F64);
    let (t, f) = o.run.fault.expect("safe stop");
    assert_eq!(f, CycleFault::NoFeedback { joint: 0 });
    let hold_s = s.bus.feedback_hold_ms.expect("set in the paper scenario") / 1e3;
    assert!((5.0..=5.001 + hold_s).contains(&t), "stopped at {t}");
    assert!(
        t > 5.0 + hold_s - 0.002,
        "stopped at {t}, before the hold was over"
    );
    let tr = &o.run.trace;
    let (j1, j2) = (tr.joint(0), tr.joint(1));
    for r in tr.iter_rows().filter(|r| r[0] > t) {
        assert_eq!(
            (r[j1.cmd()], r[j2.cmd()]),
            (0.0, 0.0),
            "commands after the stop at {}",
            r[0]
        );
        assert_eq!(
            r[j2.joint()],
            0.0,
            "joint 2 drives obey the Estop at {}",
            r[0]
        );
        if r[0] > 5.21 {
            assert_eq!(r[j1.joint()], 0.0, "joint 1 drives' watchdogs at {}", r[0]);
        }
    }
    // Each joint's brake engages once none of its drives is armed, and holds it where it was:
    // joint 2 from the Estop, joint 1 once both its drives' watchdogs have disarmed them.
    let still = |col: usize, from: f64| {
        let rows: Vec<_> = tr.iter_rows().filter(|r| r[0] > from).collect();
        assert!(rows.len() > 1000, "rows after {from} s");
        assert!(
            rows.iter().all(|r| r[col] == rows[0][col]),
            "column {col} moves after {from} s"
        );
    };
    still(j2.q(), t + 0.002);
    still(j1.q(), 5.21);
    let moving = tr
        .iter_rows()
        .filter(|r| r[0] > t + 0.002 && r[0] < 5.2)
        .map(|r| r[j1.q()])
        .collect::<Vec<_>>();
    assert!(
        moving.first() != moving.last(),
        "joint 1 is free while its silent drives are armed"
    );
}

/// Start-up arms no drive before every drive is ready: with one never heard, the arm stands
/// still on its brakes for the whole start-up timeout, no closed-loop request goes on the bus,
/// and the stop names the drive.
#[test]
fn start_up_arms_nothing_while_a_drive_is_missing() {
    use canproto::{AxisState, Message};
    use ctrl::JointDiag;
    use cycle::{ControlLaw, LawOutput};
    use seam::Duration;
    /// Never asked: start-up must not get as far as the law.
    struct Unused;
    impl ControlLaw<2> for Unused {
        type Scalar = f64;
        fn step(&mut self, _: Duration, _: &[f32; 2], _: &[f32; 2]) -> LawOutput<f64, 2> {
            panic!("the law ran with a drive missing")
        }
        fn diagnostics(&self) -> [JointDiag<f64>; 2] {
            [JointDiag::zero(); 2]
        }
    }
    let s = paper_with_faults(&[(1, 1, bus(CanFault::Gone), 0.0, None)]);
    let mut cl = host_sim::sim::closed_loop::<_, 2>(&s, host_sim::sim::cycle_config(&s), Unused);
    let mut armed = 0;
    let mut tap = |_, from_drives: bool, frames: &[seam::RawFrame]| {
        for f in frames {
            if !from_drives
                && let Ok((_, Message::SetAxisState { state })) = Message::parse(f)
                && state == AxisState::ClosedLoopControl
            {
                armed += 1;
            }
        }
    };
    let q0 = s.q0_rad;
    let mut moved = false;
    let mut last = seam::Instant::ZERO;
    let r = host_sim::sim::step_periods(
        &s,
        &mut cl,
        1,
        None,
        false,
        Some(&mut tap),
        |cl, _, _, now| {
            moved |= cl.drives.arm().plant().state().q_rad != q0;
            last = now;
            Ok(())
        },
    );
    let err = r.expect_err("start-up with a drive missing must fail");
    assert!(err.contains("drive node 4 not ready"), "{err}");
    assert_eq!(armed, 0, "closed-loop requests");
    let waited_ms = last.saturating_since(seam::Instant::ZERO).as_micros() / 1000;
    assert!(
        waited_ms >= s.bus.startup_timeout_ms,
        "stopped after {waited_ms} ms"
    );
    assert!(!moved, "the arm moved during start-up");
    assert_eq!(cl.drives.arm().brakes(), [true, true]);
}

#[test]
fn a_drive_missing_at_start_up_is_an_error_naming_it() {
    let s = paper_with_faults(&[(0, 1, bus(CanFault::Gone), 0.0, None)]);
    let Err(err) = host_sim::simulate(&s, ControllerKind::Paper, Precision::F64, &mut |_| {})
    else {
        panic!("start-up with a drive missing must fail");
    };
    assert!(
        err.to_string()
            .contains("drive node 2 not ready at start-up"),
        "{err}"
    );
    assert_eq!(err.exit_code(), 1, "a run that failed, not a bad scenario");
}

/// Seeded lossy bus: 1 % of frames lost and 1 % held for 1.5 ms, both directions. Commands a drive
/// misses are held from the previous period; feedback falls back to the other drive.
#[test]
fn dropped_and_delayed_frames_are_tolerated() {
    let mut s = Scenario::paper();
    s.bus.drop_rate = 0.01;
    s.bus.delay_rate = 0.01;
    s.bus.delay_us = 1500;
    let o = run(&s, ControllerKind::Paper, Precision::F64);
    assert!(
        o.summary.bus.dropped > 800 && o.summary.bus.delayed > 800,
        "{:?}",
        o.summary.bus
    );
    assert!(o.summary.fault.is_none(), "{:?}", o.summary.fault);
    assert!(o.inside(), "margin {}", o.min_margin());
    // Seeded: the same run twice is identical.
    let again = run(&s, ControllerKind::Paper, Precision::F64);
    assert_eq!(o.run.trace.column(1), again.run.trace.column(1));
}

#[test]
fn loss_of_effectiveness_through_the_bus_stays_inside() {
    let s = paper_with_faults(&[(
        0,
        0,
        drive(FaultKind::LossOfEffectiveness { effectiveness: 0.2 }),
        2.0,
        None,
    )]);
    assert!(run(&s, ControllerKind::Paper, Precision::F32).inside());
}

/// Recovery (issue 9, item 6): a drive whose reported error ends is asked back (Clear_Errors,
/// closed loop; after 0, 0.1, 0.3, 0.7 s ...), settles for 500 ms without commands, and is
/// used again: it delivers torque again and the errors stay inside throughout.
#[test]
fn a_drive_whose_error_clears_is_readmitted_after_it_settles() {
    let s = paper_with_faults(&[(
        0,
        0,
        bus(CanFault::Reported {
            error_bits: canproto::axis_error::DRV_FAULT,
        }),
        12.0,
        Some(12.5),
    )]);
    assert_eq!(s.bus.recovery_settle_ms, 500);
    let o = run(&s, ControllerKind::Paper, Precision::F64);
    assert!(o.summary.fault.is_none(), "{:?}", o.summary.fault);
    assert!(o.inside(), "margin {}", o.min_margin());
    let ev: Vec<_> = o
        .run
        .health_events
        .iter()
        .filter(|(t, i, j, _)| *t > 0.0 && (*i, *j) == (0, 0))
        .collect();
    let at = |h: DriveHealth| ev.iter().find(|e| e.3 == h).map(|e| e.0);
    let errored = at(DriveHealth::Errored).expect("flagged");
    let settling = at(DriveHealth::Settling).expect("back in closed loop");
    let ok = ev
        .iter()
        .rev()
        .find(|e| e.3 == DriveHealth::Ok)
        .map(|e| e.0)
        .expect("re-admitted");
    assert!((12.0..12.11).contains(&errored), "{ev:?}");
    // The fault ends at 12.5 s; the first recovery request after that (they go 0, 0.1, 0.3,
    // 0.7 s after the drop) finds it cleared, and the next heartbeat (100 ms) says closed loop.
    let request = [0.0, 0.1, 0.3, 0.7, 1.5]
        .map(|d| errored + d)
        .into_iter()
        .find(|t| *t >= 12.5)
        .unwrap();
    assert!(
        (request..request + 0.101).contains(&settling),
        "request {request}: {ev:?}"
    );
    assert!((ok - settling - 0.5).abs() < 0.02, "{ev:?}");
    // While dropped and settling it delivers nothing; after re-admission, its share again.
    let tr = &o.run.trace;
    let c = tr.drive_col(0, 0);
    assert!(
        tr.iter_rows()
            .filter(|r| r[0] > 12.01 && r[0] < ok)
            .all(|r| r[c] == 0.0)
    );
    assert!(
        tr.iter_rows()
            .filter(|r| r[0] > ok + 0.01)
            .all(|r| r[c] != 0.0)
    );
    // And the drive that never failed kept working.
    let readmit = |e: &&(f64, usize, usize, DriveHealth)| e.1 == 0 && e.2 == 1 && e.0 > 0.0;
    assert!(!o.run.health_events.iter().any(|e| readmit(&e)));
}

/// A remote request on the bus (another host polling a drive, as odrivetool, ros_odrive or a
/// CAN tool may) is answered by the emulated drive at its next report, for every Get_* message
/// of firmware 0.6 but the heartbeat, and reaches the cycle as another host's frame, not as
/// feedback.
#[test]
fn remote_requests_are_answered_by_the_drive() {
    use canproto::{CmdId, Message, NodeId};
    use seam::{Bus, Instant, Wire};
    let mut arm = host_sim::sim::emulated_arm::<2>(&Scenario::paper());
    let mut wire = Wire::<64>::default();
    let t = |us| Instant::from_micros(us);
    arm.emit(t(0), &mut wire.a());
    while wire.b().try_recv().is_some() {}
    let node = NodeId::new(1).unwrap();
    let asked = [
        CmdId::GetTorques,
        CmdId::GetError,
        CmdId::GetVersion,
        CmdId::GetIq,
        CmdId::GetTemperature,
        CmdId::GetBusVoltageCurrent,
        CmdId::GetPowers,
    ];
    for cmd in asked {
        arm.receive(t(500), &Message::request_frame(node, cmd));
    }
    arm.emit(t(1000), &mut wire.a());
    let mut answers = Vec::new();
    while let Some(f) = wire.b().try_recv() {
        if let Ok((n, m)) = Message::parse(&f)
            && n == node
            && asked.contains(&m.cmd())
        {
            answers.push(m);
        }
    }
    assert_eq!(
        answers,
        vec![
            Message::Torques {
                target_nm: 0.0,
                estimate_nm: 0.0
            },
            Message::Error {
                active_errors: 0,
                disarm_reason: 0
            },
            // An ODrive S1 on firmware 0.6.11, idle, at ambient temperature on a 48 V bus.
            Message::Version(canproto::Version {
                protocol: 2,
                hw: [5, 2, 0],
                fw: [0, 6, 11],
                fw_unreleased: 0
            }),
            Message::Iq {
                setpoint_a: 0.0,
                measured_a: 0.0
            },
            Message::Temperature {
                fet_c: 25.0,
                motor_c: 25.0
            },
            Message::BusVoltageCurrent {
                voltage_v: 48.0,
                current_a: 0.0
            },
            Message::Powers {
                electrical_w: 0.0,
                mechanical_w: 0.0
            },
        ],
        "drive 1 answers every request at 1 ms (its cyclic Get_Torques starts at 0, the next is at 15 ms)"
    );
}
