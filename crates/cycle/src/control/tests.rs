//! Unit tests of `control`.

use std::collections::VecDeque;

use canproto::{AxisState, Message, OdriveCanSimple};
use ctrl::JointDiag;
use seam::BusError;

use super::*;

#[derive(Default)]
struct Loopback {
    rx: VecDeque<RawFrame>,
    tx: Vec<RawFrame>,
    /// Frames sent by `try_send_stop`, by index into `tx`.
    stop_frames: Vec<usize>,
}

impl Bus for Loopback {
    fn try_recv(&mut self) -> Option<RawFrame> {
        self.rx.pop_front()
    }
    fn try_send(&mut self, f: &RawFrame) -> Result<(), BusError> {
        self.tx.push(*f);
        Ok(())
    }
    fn try_send_stop(&mut self, f: &RawFrame) -> Result<(), BusError> {
        self.stop_frames.push(self.tx.len());
        self.try_send(f)
    }
}

struct Echo;

impl ControlLaw<1> for Echo {
    type Scalar = f32;

    fn step(&mut self, _t: Duration, q: &[f32; 1], _qd: &[f32; 1]) -> LawOutput<f32, 1> {
        LawOutput {
            command_nm: [-q[0]],
            fault: None,
            outside: None,
            error_rad: [0.0],
        }
    }

    fn diagnostics(&self) -> [JointDiag<f32>; 1] {
        [JointDiag::zero()]
    }
}

fn n(k: u8) -> NodeId {
    NodeId::new(k).unwrap()
}

fn cfg() -> CycleConfig<1, 2> {
    CycleConfig {
        nodes: [[n(1), n(2)]],
        encoder_max_age: Duration::from_millis(3),
        heartbeat_timeout: Duration::from_millis(350),
        startup_timeout: Duration::from_millis(1000),
        max_lateness: Duration::from_micros(500),
        retry: Duration::from_millis(100),
        torque_limit_nm: [[2.0, 1.0]],
        feedback: [FeedbackLimits {
            pos_min_rad: -4.0,
            pos_max_rad: 4.0,
            max_speed_rad_s: 20.0,
            max_jump_rad: 0.05,
        }],
        funnel: FunnelPolicy {
            on_outside: OnOutside::Stop,
            hold: Duration::ZERO,
            hold_kp_nm_rad: [0.0],
            hold_kd_nm_s_rad: [0.0],
        },
        feedback_hold: Duration::from_millis(3),
        encoder_latency: Duration::ZERO,
        recovery: Recovery {
            max_attempts: 0,
            settle: Duration::from_millis(500),
        },
        isolation: crate::isolation::IsolationConfig::DEFAULT,
        joint_check: crate::joint_check::JointCheckConfig::DEFAULT,
    }
}

fn ms(t: u64) -> Instant {
    Instant::from_micros(t * 1000)
}

/// What the safe stop sends to the two drives: zero torque to each, then Estop to each.
fn safe_stop() -> Vec<Message> {
    vec![
        Message::SetInputTorque { torque_nm: 0.0 },
        Message::SetInputTorque { torque_nm: 0.0 },
        Message::Estop,
        Message::Estop,
    ]
}

fn heartbeat(node: u8) -> RawFrame {
    Message::Heartbeat {
        axis_error: 0,
        axis_state: AxisState::ClosedLoopControl,
        procedure_result: 0,
        trajectory_done: false,
    }
    .emit(n(node))
}

fn encoder(node: u8, turns: f32) -> RawFrame {
    Message::EncoderEstimates {
        pos_turns: turns,
        vel_turns_s: 0.0,
    }
    .emit(n(node))
}

fn running() -> (Cycle<OdriveCanSimple, 1, 2>, Loopback) {
    let mut c = Cycle::new(cfg(), OdriveCanSimple::default(), ms(0));
    let mut bus = Loopback::default();
    c.poll(ms(0), Duration::ZERO, &mut bus, &mut Echo);
    // Torque mode asked of both drives, and nothing that arms one: the brakes would release
    // with nothing holding the arm.
    let sent: Vec<_> = bus
        .tx
        .drain(..)
        .map(|f| Message::parse(&f).unwrap().1)
        .collect();
    assert_eq!(sent.len(), 2, "{sent:?}");
    assert!(
        sent.iter()
            .all(|m| matches!(m, Message::SetControllerMode { .. })),
        "{sent:?}"
    );
    bus.rx.extend([
        heartbeat_in(1, AxisState::Idle),
        heartbeat_in(2, AxisState::Idle),
        encoder(1, 0.25),
        encoder(2, 0.25),
    ]);
    let rep = c.poll(ms(1), Duration::ZERO, &mut bus, &mut Echo);
    assert_eq!(rep.phase, Phase::Running { t0: ms(1) });
    // Every drive ready: closed loop asked of both, then (below, the callers) the first
    // command in the same period; both count as in control before their heartbeats say so.
    let armed: Vec<_> = bus
        .tx
        .drain(..2)
        .map(|f| Message::parse(&f).unwrap())
        .collect();
    let enable = Message::SetAxisState {
        state: AxisState::ClosedLoopControl,
    };
    assert_eq!(armed, vec![(n(1), enable), (n(2), enable)]);
    assert_eq!(rep.health, [[DriveHealth::Ok; 2]]);
    (c, bus)
}

fn heartbeat_in(node: u8, axis_state: AxisState) -> RawFrame {
    Message::Heartbeat {
        axis_error: 0,
        axis_state,
        procedure_result: 0,
        trajectory_done: false,
    }
    .emit(n(node))
}

#[test]
fn runs_once_every_drive_is_closed_loop_and_commands_every_drive_within_its_limit() {
    let (c, bus) = running();
    let cmds: Vec<_> = bus.tx.iter().map(|f| Message::parse(f).unwrap()).collect();
    // The law asks -pi/2 Nm; drive 1 (limit 2 Nm) gets it, drive 2 (limit 1 Nm) its limit.
    let q = 0.25 * core::f32::consts::TAU;
    assert_eq!(
        cmds,
        vec![
            (n(1), Message::SetInputTorque { torque_nm: -q }),
            (n(2), Message::SetInputTorque { torque_nm: -1.0 })
        ]
    );
    assert_eq!(c.saturated_periods, [1]);
}

/// A law whose commands are given, in f64 (which may overflow the wire's f32).
struct Scripted(Vec<f64>);

impl ControlLaw<1> for Scripted {
    type Scalar = f64;

    fn step(&mut self, _t: Duration, _q: &[f32; 1], _qd: &[f32; 1]) -> LawOutput<f64, 1> {
        LawOutput {
            command_nm: [if self.0.is_empty() {
                0.0
            } else {
                self.0.remove(0)
            }],
            fault: None,
            outside: None,
            error_rad: [0.0],
        }
    }

    fn diagnostics(&self) -> [JointDiag<f64>; 1] {
        [JointDiag::zero()]
    }
}

/// Brings a cycle configured by `cfg` to running with `law`, then runs one period per
/// `(node, turns)` encoder report; returns every frame the cycle sent after start-up, period by
/// period, and the cycle.
fn run_periods(
    cfg: CycleConfig<1, 2>,
    law: &mut impl ControlLaw<1>,
    reports: impl IntoIterator<Item = (u8, f32)>,
) -> (Vec<Vec<Message>>, Cycle<OdriveCanSimple, 1, 2>) {
    let mut c = Cycle::new(cfg, OdriveCanSimple::default(), ms(0));
    let mut bus = Loopback::default();
    c.poll(ms(0), Duration::ZERO, &mut bus, law);
    bus.rx.extend([heartbeat(1), heartbeat(2)]);
    let mut periods = Vec::new();
    for (k, (node, turns)) in reports.into_iter().enumerate() {
        bus.tx.clear();
        bus.rx.push_back(encoder(node, turns));
        c.poll(ms(1 + k as u64), Duration::ZERO, &mut bus, law);
        let mut sent: Vec<Message> = bus
            .tx
            .iter()
            .map(|f| Message::parse(f).unwrap().1)
            .collect();
        if k == 0 {
            // Start-up's last act, before the first command: closed loop for both drives.
            let enable = Message::SetAxisState {
                state: AxisState::ClosedLoopControl,
            };
            assert_eq!(sent.drain(..2).collect::<Vec<_>>(), vec![enable; 2]);
        }
        periods.push(sent);
    }
    (periods, c)
}

/// Drives the cycle to running with the scripted law, then one period per command with fresh
/// feedback (the drives taking turns); returns every frame the cycle sent after start-up,
/// period by period, and the final phase.
fn run_scripted(commands: &[f64]) -> (Vec<Vec<Message>>, Phase) {
    let mut law = Scripted(commands.to_vec());
    let reports = (0..commands.len()).map(|k| (1 + (k % 2) as u8, 0.1));
    let (periods, c) = run_periods(cfg(), &mut law, reports);
    (periods, c.phase())
}

#[test]
fn a_command_that_is_not_a_finite_f32_stops_and_sends_only_the_stop() {
    for bad in [f64::NAN, f64::INFINITY, -1e300] {
        let (periods, phase) = run_scripted(&[0.5, bad, 0.5]);
        assert_eq!(
            periods[0],
            vec![
                Message::SetInputTorque { torque_nm: 0.5 },
                Message::SetInputTorque { torque_nm: 0.5 }
            ]
        );
        assert_eq!(periods[1], safe_stop(), "{bad}");
        assert!(periods[2].iter().all(|m| *m == Message::Estop), "{bad}");
        assert_eq!(
            phase,
            Phase::Stopped(CycleFault::NonFiniteCommand { joint: 0 })
        );
    }
    assert_eq!(CycleFault::NonFiniteCommand { joint: 0 }.code(), 51);
}

proptest::proptest! {
    /// Whatever the law returns (any f64 bits: NaN, infinities, values beyond f32), every torque
    /// the cycle puts on the bus is finite and within its drive's limit, and once it has stopped
    /// it sends nothing but zero torque and Estop.
    #[test]
    fn no_command_on_the_bus_is_non_finite_or_over_its_limit(
        bits in proptest::collection::vec(proptest::prelude::any::<u64>(), 1..40),
        scale in proptest::prelude::prop_oneof![proptest::prelude::Just(1.0), proptest::prelude::Just(1e-300)],
    ) {
        let commands: Vec<f64> = bits.iter().map(|b| f64::from_bits(*b) * scale).collect();
        let (periods, _) = run_scripted(&commands);
        let limits = cfg().torque_limit_nm[0];
        let mut stopped = false;
        for msgs in &periods {
            let mut drive = 0;
            for m in msgs {
                match *m {
                    Message::SetInputTorque { torque_nm } => {
                        proptest::prop_assert!(torque_nm.is_finite());
                        proptest::prop_assert!(torque_nm.abs() <= limits[drive % 2], "{torque_nm}");
                        proptest::prop_assert!(!stopped || torque_nm == 0.0);
                        drive += 1;
                    }
                    Message::Estop => stopped = true,
                    ref other => proptest::prop_assert!(false, "unexpected {other:?}"),
                }
            }
        }
    }
}

#[test]
fn a_late_period_latches_the_timing_fault_in_that_period() {
    let (mut c, mut bus) = running();
    bus.tx.clear();
    bus.rx.push_back(encoder(2, 0.1));
    let rep = c.poll(ms(2), Duration::from_micros(501), &mut bus, &mut Echo);
    assert_eq!(
        rep.phase,
        Phase::Stopped(CycleFault::TimingViolation { late_us: 501 })
    );
    assert_eq!(
        rep.command_nm, None,
        "the late period commands nothing but the safe stop"
    );
    let sent: Vec<_> = bus
        .tx
        .iter()
        .map(|f| Message::parse(f).unwrap().1)
        .collect();
    assert_eq!(sent, safe_stop());
    // Latched: good periods do not restart it.
    bus.rx.extend([heartbeat(1), encoder(1, 0.1)]);
    assert!(matches!(
        c.poll(ms(3), Duration::ZERO, &mut bus, &mut Echo).phase,
        Phase::Stopped(_)
    ));
    assert_eq!(CycleFault::TimingViolation { late_us: 0 }.code(), 48);
}

#[test]
fn bad_frames_and_unknown_nodes_are_counted_and_ignored() {
    let (mut c, mut bus) = running();
    bus.rx.extend([
        RawFrame::new(1 << 5 | 0x09, &[1, 2, 3]).unwrap(), // wrong length
        RawFrame::new(1 << 5 | 0x0C, &[0; 8]).unwrap(),    // command not in use
        heartbeat(9),                                      // not one of ours
        encoder(1, 0.1),
    ]);
    let rep = c.poll(ms(2), Duration::ZERO, &mut bus, &mut Echo);
    assert!(matches!(rep.phase, Phase::Running { .. }));
    assert_eq!((c.rejected, c.unknown_node), (2, 1));
}

#[test]
fn feedback_fails_over_and_a_joint_without_feedback_stops_safely() {
    let (mut c, mut bus) = running();
    // Drive 1's reports stop; drive 2's take over.
    bus.rx.push_back(encoder(2, 0.251));
    let rep = c.poll(ms(2), Duration::ZERO, &mut bus, &mut Echo);
    assert_eq!(rep.feedback[0].map(|f| f.0), Some(1));
    // NaN reports are not feedback: once the last good one is more than 3 ms old, the cycle stops.
    for t in 3..=5 {
        bus.rx.push_back(encoder(2, f32::NAN));
        let rep = c.poll(ms(t), Duration::ZERO, &mut bus, &mut Echo);
        assert!(matches!(rep.phase, Phase::Running { .. }), "t = {t}");
    }
    bus.tx.clear();
    let rep = c.poll(ms(6), Duration::ZERO, &mut bus, &mut Echo);
    assert_eq!(
        rep.phase,
        Phase::Stopped(CycleFault::NoFeedback { joint: 0 })
    );
    assert!(
        bus.tx
            .iter()
            .any(|f| Message::parse(f).unwrap().1 == Message::Estop)
    );
}

#[test]
fn start_up_timeout_names_the_drive_that_did_not_answer() {
    let mut c = Cycle::new(cfg(), OdriveCanSimple::default(), ms(0));
    let mut bus = Loopback::default();
    for t in (0..=1050).step_by(50) {
        bus.rx
            .extend([heartbeat_in(1, AxisState::Idle), encoder(1, 0.0)]);
        c.poll(ms(t), Duration::ZERO, &mut bus, &mut Echo);
        // Not one drive armed while another is awaited.
        assert!(
            bus.tx
                .drain(..)
                .all(|f| !matches!(Message::parse(&f).unwrap().1, Message::SetAxisState { .. }))
        );
    }
    assert_eq!(
        c.phase(),
        Phase::Stopped(CycleFault::StartupTimeout { missing: 1 << 2 })
    );
    assert_eq!(
        format!("{}", CycleFault::StartupTimeout { missing: 1 << 2 }),
        "drive node 2 not ready at start-up (a heartbeat without error, the joint's encoder reports)"
    );
    assert_eq!(
        format!(
            "{}",
            CycleFault::StartupTimeout {
                missing: 1 << 2 | 1 << 4
            }
        ),
        "drive nodes 2, 4 not ready at start-up (a heartbeat without error, the joint's encoder reports)"
    );
}

/// A spoofed encoder report (10 rad, outside the joint's range) is dropped and counted; the law
/// gets the other drive's report instead, and never the spoofed number.
#[test]
fn a_spoofed_report_never_reaches_the_law() {
    let (mut c, mut bus) = running();
    let turns = 10.0 / core::f32::consts::TAU;
    bus.rx.extend([encoder(2, 0.26), encoder(1, turns)]);
    let rep = c.poll(ms(2), Duration::ZERO, &mut bus, &mut Echo);
    let (drive, q, _) = rep.feedback[0].expect("feedback");
    assert_eq!(drive, 1, "failed over to drive 2");
    assert!((q - 0.26 * core::f32::consts::TAU).abs() < 1e-6);
    assert_eq!(c.drives()[0][0].implausible, 1);
    // With no plausible report left, the joint has no feedback: the safe stop.
    for t in 3..=6 {
        bus.rx.push_back(encoder(1, turns));
        c.poll(ms(t), Duration::ZERO, &mut bus, &mut Echo);
    }
    assert_eq!(
        c.phase(),
        Phase::Stopped(CycleFault::NoFeedback { joint: 0 })
    );
}

#[test]
fn a_requested_stop_sends_zero_torque_and_estop_once() {
    let (mut c, mut bus) = running();
    bus.tx.clear();
    assert_eq!(c.shutdown(&mut bus, ms(2)), 4);
    let sent: Vec<_> = bus
        .tx
        .drain(..)
        .map(|f| Message::parse(&f).unwrap().1)
        .collect();
    assert_eq!(sent, safe_stop());
    assert_eq!(c.phase(), Phase::Stopped(CycleFault::StopRequested));
    assert_eq!(
        c.shutdown(&mut bus, ms(3)),
        0,
        "already stopped: nothing more"
    );
    assert_eq!(CycleFault::StopRequested.code(), 52);
}

/// A law that asks 0.5 Nm and reports joint 0 outside its bounds from period `from` on; it can
/// or cannot re-initialise its funnel.
struct Leaves {
    from: usize,
    calls: usize,
    can_reinit: bool,
    reinits: usize,
}

impl Leaves {
    fn new(from: usize, can_reinit: bool) -> Self {
        Self {
            from,
            calls: 0,
            can_reinit,
            reinits: 0,
        }
    }
}

impl ControlLaw<1> for Leaves {
    type Scalar = f32;

    fn step(&mut self, _t: Duration, _q: &[f32; 1], _qd: &[f32; 1]) -> LawOutput<f32, 1> {
        self.calls += 1;
        LawOutput {
            command_nm: [0.5],
            fault: None,
            outside: (self.calls > self.from && self.reinits == 0).then_some(0),
            error_rad: [0.0],
        }
    }

    fn diagnostics(&self) -> [JointDiag<f32>; 1] {
        [JointDiag::zero()]
    }

    fn reinit_funnel(&mut self, joint: usize) -> bool {
        assert_eq!(joint, 0);
        self.reinits += usize::from(self.can_reinit);
        self.can_reinit
    }
}

/// Runs `law` under `policy`, drive 1 reporting `turns[k]` in period k.
fn run_leaving(
    policy: FunnelPolicy<1>,
    law: &mut Leaves,
    turns: &[f32],
) -> (Vec<Vec<Message>>, Cycle<OdriveCanSimple, 1, 2>) {
    let mut cfg = cfg();
    cfg.funnel = policy;
    run_periods(cfg, law, turns.iter().map(|t| (1, *t)))
}

#[test]
fn leaving_the_bounds_latches_outside_bounds_and_makes_the_controlled_stop() {
    let policy = FunnelPolicy {
        on_outside: OnOutside::Stop,
        hold: Duration::from_millis(3),
        hold_kp_nm_rad: [100.0],
        hold_kd_nm_s_rad: [0.0],
    };
    let mut law = Leaves::new(2, false);
    // The drive moves 0.01 turn a period after the error leaves at period 2.
    let turns = [0.1, 0.1, 0.1, 0.11, 0.12, 0.13, 0.14];
    let (periods, c) = run_leaving(policy, &mut law, &turns);
    let torque = |t: f32| Message::SetInputTorque { torque_nm: t };
    assert_eq!(periods[1], vec![torque(0.5), torque(0.5)]);
    // Period 2: outside. Not the law's command but the hold: the last command from inside
    // (0.5) plus PD on the position held (here it is that position: 0.5).
    assert_eq!(periods[2], vec![torque(0.5), torque(0.5)]);
    // Then the hold pulls back against the motion, clamped to each drive's limit (2 and 1 Nm)...
    // Then the hold pulls back against the motion (100 Nm/rad x 0.01 turn = 6.3 Nm), clamped
    // to each drive's limit (2 and 1 Nm)...
    assert_eq!(periods[3], vec![torque(-2.0), torque(-1.0)]);
    assert_eq!(periods[4], vec![torque(-2.0), torque(-1.0)]);
    // ... for 3 ms, then zero torque and Estop, then only Estop.
    assert_eq!(periods[5], safe_stop());
    assert!(periods[6].iter().all(|m| *m == Message::Estop));
    assert_eq!(law.calls, 3, "the law does not run while the cycle holds");
    assert_eq!(
        c.phase(),
        Phase::Stopped(CycleFault::OutsideBounds { joint: 0 })
    );
    assert_eq!(c.outside_periods, [1]);
    assert_eq!(CycleFault::OutsideBounds { joint: 0 }.code(), 53);
}

#[test]
fn reinit_goes_on_and_a_law_that_cannot_is_stopped() {
    let mut policy = FunnelPolicy {
        on_outside: OnOutside::Reinit,
        hold: Duration::ZERO,
        hold_kp_nm_rad: [0.0],
        hold_kd_nm_s_rad: [0.0],
    };
    let turns = [0.1; 6];
    let mut law = Leaves::new(2, true);
    let (periods, c) = run_leaving(policy, &mut law, &turns);
    let torque = |t: f32| Message::SetInputTorque { torque_nm: t };
    assert!(
        periods
            .iter()
            .skip(1)
            .all(|p| *p == vec![torque(0.5), torque(0.5)])
    );
    assert_eq!((c.funnel_reinits, c.outside_periods), ([1], [1]));
    assert!(matches!(c.phase(), Phase::Running { .. }));

    let mut law = Leaves::new(2, false);
    let (periods, c) = run_leaving(policy, &mut law, &turns);
    // No hold configured: the stop at once.
    assert_eq!(periods[2], safe_stop());
    assert_eq!(
        c.phase(),
        Phase::Stopped(CycleFault::OutsideBounds { joint: 0 })
    );
    policy.on_outside = OnOutside::Continue;
    let mut law = Leaves::new(2, false);
    let (_, c) = run_leaving(policy, &mut law, &turns);
    assert!(matches!(c.phase(), Phase::Running { .. }));
    assert_eq!(
        c.outside_periods,
        [4],
        "periods 3 to 6: counted, not stopped"
    );
}

/// Lost encoder frames (issue 9, item 6): a joint runs on its last accepted report, extrapolated
/// with its velocity and counted, up to `feedback_hold`; then the cycle stops with NoFeedback.
#[test]
fn lost_feedback_is_bridged_for_the_hold_then_stops() {
    let mut cfg = cfg();
    cfg.feedback_hold = Duration::from_millis(10);
    let mut c = Cycle::new(cfg, OdriveCanSimple::default(), ms(0));
    let mut bus = Loopback::default();
    c.poll(ms(0), Duration::ZERO, &mut bus, &mut Echo);
    let moving = Message::EncoderEstimates {
        pos_turns: 0.25,
        vel_turns_s: 1.0,
    }
    .emit(n(1));
    bus.rx.extend([heartbeat(1), heartbeat(2), moving]);
    c.poll(ms(1), Duration::ZERO, &mut bus, &mut Echo);
    let tau = core::f32::consts::TAU;
    for k in 2..=11u64 {
        bus.tx.clear();
        let rep = c.poll(ms(k), Duration::ZERO, &mut bus, &mut Echo);
        assert!(matches!(rep.phase, Phase::Running { .. }), "at {k} ms");
        let (_, q, _) = rep.feedback[0].unwrap();
        // A fresh report (up to 3 ms old) is used as it came; an older one extrapolated.
        let age_ms = k - 1;
        let ext = if age_ms > 3 {
            age_ms as f32 * 1e-3
        } else {
            0.0
        };
        assert!(
            (q - (0.25 * tau + tau * ext)).abs() < 1e-5,
            "at {k} ms: {q}"
        );
    }
    // Fresh up to 3 ms (ages 1-3 ms), extrapolated from 4 to 10 ms.
    assert_eq!(c.stale_feedback_periods, [7]);
    bus.tx.clear();
    let rep = c.poll(ms(12), Duration::ZERO, &mut bus, &mut Echo);
    assert_eq!(
        rep.phase,
        Phase::Stopped(CycleFault::NoFeedback { joint: 0 })
    );
}

/// The age the cycle judges is the measurement's: time since the report came plus the drive's
/// configured latency. With 2 ms of latency a report is stale 1 ms after it came (3 ms limit).
#[test]
fn feedback_age_counts_the_drives_latency() {
    let mut cfg = cfg();
    cfg.feedback_hold = Duration::from_millis(10);
    cfg.encoder_latency = Duration::from_millis(2);
    let mut c = Cycle::new(cfg, OdriveCanSimple::default(), ms(0));
    let mut bus = Loopback::default();
    c.poll(ms(0), Duration::ZERO, &mut bus, &mut Echo);
    bus.rx
        .extend([heartbeat(1), heartbeat(2), encoder(1, 0.25)]);
    c.poll(ms(1), Duration::ZERO, &mut bus, &mut Echo);
    c.poll(ms(2), Duration::ZERO, &mut bus, &mut Echo);
    assert_eq!(c.stale_feedback_periods, [0], "1 ms + 2 ms: fresh");
    c.poll(ms(3), Duration::ZERO, &mut bus, &mut Echo);
    assert_eq!(c.stale_feedback_periods, [1], "2 ms + 2 ms: stale");
    // And the hold ends 2 ms earlier: 8 ms after the report came.
    for k in 4..=9 {
        assert!(matches!(
            c.poll(ms(k), Duration::ZERO, &mut bus, &mut Echo).phase,
            Phase::Running { .. }
        ));
    }
    let rep = c.poll(ms(10), Duration::ZERO, &mut bus, &mut Echo);
    assert_eq!(
        rep.phase,
        Phase::Stopped(CycleFault::NoFeedback { joint: 0 })
    );
}

#[test]
fn a_fault_of_the_board_stops_like_the_cycles_own_and_every_stop_frame_is_marked_as_one() {
    let (mut c, mut bus) = running();
    c.poll(ms(2), Duration::ZERO, &mut bus, &mut Echo);
    assert!(bus.stop_frames.is_empty(), "commands are not stop frames");
    bus.tx.clear();
    let fault = CycleFault::CanBusOff { events: 3 };
    assert_eq!(c.fail(&mut bus, ms(3), fault), 4);
    assert_eq!(c.phase(), Phase::Stopped(fault));
    // The repeats of Estop while stopped go the same way.
    for t in 4..400 {
        c.poll(ms(t), Duration::ZERO, &mut bus, &mut Echo);
    }
    assert!(bus.tx.len() > 4, "Estop repeated");
    assert_eq!(bus.stop_frames, (0..bus.tx.len()).collect::<Vec<_>>());
    assert_eq!(
        c.fail(&mut bus, ms(400), CycleFault::UnexpectedReset),
        0,
        "latched"
    );
    assert_eq!((fault.code(), CycleFault::UnexpectedReset.code()), (54, 55));
}

/// After start-up asks for closed loop, a drive counts as in control until a heartbeat says
/// closed loop (then as any drive), an error (at once out), or the heartbeat timeout passes with
/// its heartbeats still saying IDLE (a drive that did not arm: out, and recovery asks again).
#[test]
fn a_drive_is_in_control_while_arming_until_it_says_otherwise_or_the_timeout_passes() {
    let (mut c, mut bus) = running();
    let feed = |bus: &mut Loopback| bus.rx.extend([encoder(1, 0.25), encoder(2, 0.25)]);
    // Heartbeats sent before the request still say IDLE: both stay in control.
    feed(&mut bus);
    bus.rx.extend([
        heartbeat_in(1, AxisState::Idle),
        heartbeat_in(2, AxisState::Idle),
    ]);
    let rep = c.poll(ms(100), Duration::ZERO, &mut bus, &mut Echo);
    assert_eq!(rep.health, [[DriveHealth::Ok; 2]]);
    // Drive 1 arms; drive 2 never does. At 351 ms (the 350 ms timeout after the request at
    // 1 ms) drive 2 is out; drive 1, in closed loop, goes on.
    feed(&mut bus);
    bus.rx
        .extend([heartbeat(1), heartbeat_in(2, AxisState::Idle)]);
    let rep = c.poll(ms(200), Duration::ZERO, &mut bus, &mut Echo);
    assert_eq!(rep.health, [[DriveHealth::Ok; 2]]);
    feed(&mut bus);
    let rep = c.poll(ms(351), Duration::ZERO, &mut bus, &mut Echo);
    assert_eq!(rep.health, [[DriveHealth::Ok, DriveHealth::Ok]]);
    feed(&mut bus);
    bus.tx.clear();
    let rep = c.poll(ms(352), Duration::ZERO, &mut bus, &mut Echo);
    assert_eq!(rep.health, [[DriveHealth::Ok, DriveHealth::Idle]]);
    let sent: Vec<_> = bus.tx.iter().map(|f| Message::parse(f).unwrap()).collect();
    assert!(
        sent.contains(&(n(2), Message::SetInputTorque { torque_nm: 0.0 })),
        "{sent:?}"
    );
    // An error while arming is out at once.
    let (mut c, mut bus) = running();
    feed(&mut bus);
    bus.rx.push_back(
        Message::Heartbeat {
            axis_error: 0x800,
            axis_state: AxisState::Idle,
            procedure_result: 0,
            trajectory_done: false,
        }
        .emit(n(1)),
    );
    let rep = c.poll(ms(2), Duration::ZERO, &mut bus, &mut Echo);
    assert_eq!(rep.health[0][0], DriveHealth::Errored);
}
