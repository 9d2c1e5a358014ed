//! One emulated ODrive axis on CAN Simple (0.6): what it does with the frames addressed to it and
//! what it sends on its own.
//!
//! - Set_Axis_State CLOSED_LOOP enters closed-loop control (calibration is assumed done), IDLE
//!   leaves it; Set_Controller_Mode must select torque control for Set_Input_Torque to act.
//! - Every standard frame with its node id feeds its watchdog, whatever the command and even
//!   when it cannot be decoded, as ODrive's CAN Simple does (`do_command` feeds it before it
//!   looks at the command); extended frames never reach it (ODrive compares `is_extended` with
//!   its configuration first). In closed loop with no frame for `watchdog_timeout` it disarms
//!   with WATCHDOG_TIMER_EXPIRED.
//! - Errors as firmware 0.6 keeps them: `active_errors` (a reported fault while it lasts) and
//!   `disarm_reason` (what disarmed the axis last, kept until Clear_Errors); the heartbeat's
//!   Axis_Error is the two or-ed, Get_Error carries them apart. Closed loop is refused while
//!   either is set. Estop disarms with ESTOP_REQUESTED.
//! - Procedure_Result as 0.6.11 reports it: SUCCESS after power-up, BUSY while in closed loop,
//!   CANCELLED when IDLE was requested, DISARMED after an error (the odrive 0.6.11 package
//!   takes CANCELLED or SUCCESS as a clean exit from closed loop, anything else as a failure).
//!   Trajectory_Done is 1: the controller starts with `trajectory_done_ = true` and only a
//!   trajectory input mode clears it.
//! - Cyclic messages at their configured rates: heartbeat, encoder estimates (offset by
//!   `encoder_phase`, so that the drives of a joint take turns: the bus budget allows one encoder
//!   report per joint per period, not one per drive), and where set Get_Torques
//!   (`torques_msg_rate_ms`: the torque target and the drive's estimate of what it delivers)
//!   and Get_Error (`error_msg_rate_ms`). A rate of zero is off, as on ODrive.
//! - Get_Version, Get_Iq, Get_Temperature, Get_Bus_Voltage_Current and Get_Powers at their
//!   rates where set (`version_msg_rate_ms`, `iq_msg_rate_ms`, ...; off by default), from the
//!   drive's [`MotorModel`]: the current and powers of its torque estimate, its temperatures.
//! - A remote request (RTR) for any of the Get_* messages above is answered at the next poll,
//!   whatever the rates (the heartbeat is not requested: it is cyclic).

use canproto::{AxisState, CmdId, Message, NodeId, RawFrame, axis_error, procedure_result};
use seam::{Duration, Instant};

use crate::motor::{MotorModel, Thermal};

/// The reports a drive sends only where configured (each an interval and the offset of the
/// first; None: off, ODrive's default) and always on request.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Telemetry {
    /// Get_Version (`version_msg_rate_ms`).
    pub version: Option<(Duration, Duration)>,
    /// Get_Iq (`iq_msg_rate_ms`).
    pub iq: Option<(Duration, Duration)>,
    /// Get_Temperature (`temperature_msg_rate_ms`).
    pub temperature: Option<(Duration, Duration)>,
    /// Get_Bus_Voltage_Current (`bus_voltage_msg_rate_ms`).
    pub bus_voltage: Option<(Duration, Duration)>,
    /// Get_Powers (`powers_msg_rate_ms`).
    pub powers: Option<(Duration, Duration)>,
}

impl Telemetry {
    /// None sent unasked.
    pub const OFF: Self = Self {
        version: None,
        iq: None,
        temperature: None,
        bus_voltage: None,
        powers: None,
    };
}

/// The commands of [`Telemetry`], in its order (and the order they go out in one poll).
const TELEMETRY: [CmdId; 5] = [
    CmdId::GetVersion,
    CmdId::GetIq,
    CmdId::GetTemperature,
    CmdId::GetBusVoltageCurrent,
    CmdId::GetPowers,
];

/// Timing and identity of one drive.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OdriveConfig {
    /// Node id.
    pub node: NodeId,
    /// Heartbeat interval (ODrive default 100 ms).
    pub heartbeat_period: Duration,
    /// Encoder report interval.
    pub encoder_period: Duration,
    /// Offset of the first encoder report.
    pub encoder_phase: Duration,
    /// Get_Torques interval and the offset of the first (None: off, ODrive's default).
    pub torques: Option<(Duration, Duration)>,
    /// Get_Error interval and the offset of the first (None: off, ODrive's default).
    pub errors: Option<(Duration, Duration)>,
    /// The other Get_* reports' rates.
    pub telemetry: Telemetry,
    /// The motor, power stage and supply behind them.
    pub motor: MotorModel,
    /// Watchdog timeout.
    pub watchdog_timeout: Duration,
    /// Joint radians per motor turn.
    pub rad_per_turn: f32,
}

/// What the axis senses in one poll.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AxisInputs {
    /// The joint's position as its encoder gives it, rad.
    pub q_rad: f32,
    /// The joint's velocity, rad/s.
    pub q_dot_rad_s: f32,
    /// The torque the drive delivered last period, Nm: its Torque_Estimate.
    pub torque_nm: f32,
    /// Error bits of a fault the drive reports while it lasts (0: none).
    pub fault_bits: u32,
    /// Gone from the bus: it sends nothing.
    pub silent: bool,
}

/// A cyclic message's schedule: the next time it is due.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Cyclic {
    period: Duration,
    phase: Duration,
    next: Option<Instant>,
}

impl Cyclic {
    const fn new(period: Duration, phase: Duration) -> Self {
        Self {
            period,
            phase,
            next: None,
        }
    }

    /// A schedule at a configured rate, if there is one.
    const fn at(rate: Option<(Duration, Duration)>) -> Option<Self> {
        match rate {
            Some((p, ph)) => Some(Self::new(p, ph)),
            None => None,
        }
    }

    /// Whether it is due at `now` (the first poll starts the schedule, `phase` later).
    fn due(&mut self, now: Instant) -> bool {
        let at = *self.next.get_or_insert(now + self.phase);
        if now >= at {
            self.next = Some(at + self.period);
            true
        } else {
            false
        }
    }
}

/// The emulated axis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OdriveEmu {
    cfg: OdriveConfig,
    state: AxisState,
    torque_mode: bool,
    active_errors: u32,
    disarm_reason: u32,
    procedure_result: u8,
    setpoint_nm: f32,
    last_rx: Option<Instant>,
    heartbeat: Cyclic,
    encoder: Cyclic,
    torques: Option<Cyclic>,
    errors: Option<Cyclic>,
    telemetry: [Option<Cyclic>; TELEMETRY.len()],
    thermal: Thermal,
    /// Remote requests to answer at the next poll, one bit per command id.
    requested: u32,
}

impl OdriveEmu {
    /// A drive in IDLE, not yet in torque mode.
    pub const fn new(cfg: OdriveConfig) -> Self {
        Self {
            cfg,
            state: AxisState::Idle,
            torque_mode: false,
            active_errors: 0,
            disarm_reason: 0,
            procedure_result: procedure_result::SUCCESS,
            setpoint_nm: 0.0,
            last_rx: None,
            heartbeat: Cyclic::new(cfg.heartbeat_period, Duration::ZERO),
            encoder: Cyclic::new(cfg.encoder_period, cfg.encoder_phase),
            torques: Cyclic::at(cfg.torques),
            errors: Cyclic::at(cfg.errors),
            telemetry: {
                let t = cfg.telemetry;
                [
                    Cyclic::at(t.version),
                    Cyclic::at(t.iq),
                    Cyclic::at(t.temperature),
                    Cyclic::at(t.bus_voltage),
                    Cyclic::at(t.powers),
                ]
            },
            thermal: cfg.motor.thermal(),
            requested: 0,
        }
    }

    /// Its node id.
    pub fn node(&self) -> NodeId {
        self.cfg.node
    }

    /// Current axis state.
    pub fn state(&self) -> AxisState {
        self.state
    }

    /// The heartbeat's error bits: active errors or-ed with the disarm reason.
    pub fn error_bits(&self) -> u32 {
        self.active_errors | self.disarm_reason
    }

    /// What disarmed the axis last (0 after Clear_Errors).
    pub fn disarm_reason(&self) -> u32 {
        self.disarm_reason
    }

    /// The heartbeat's Procedure_Result ([`procedure_result`]).
    pub fn procedure_result(&self) -> u8 {
        self.procedure_result
    }

    /// The torque the drive is commanding its motor: the setpoint in closed-loop torque control,
    /// 0 Nm otherwise.
    pub fn commanded_nm(&self) -> f32 {
        if self.state == AxisState::ClosedLoopControl && self.torque_mode {
            self.setpoint_nm
        } else {
            0.0
        }
    }

    fn disarm(&mut self, bits: u32) {
        if self.state == AxisState::ClosedLoopControl {
            self.procedure_result = procedure_result::DISARMED;
        }
        self.disarm_reason |= bits;
        self.state = AxisState::Idle;
        self.setpoint_nm = 0.0;
    }

    /// A standard frame with this drive's node id arrived at `now`, decodable or not: it feeds
    /// the watchdog.
    pub fn feed(&mut self, now: Instant) {
        self.last_rx = Some(now);
    }

    /// A remote request (RTR) for `cmd` arrived at `now`: it feeds the watchdog, and a Get_*
    /// message the drive emulates is answered at the next poll. Returns whether it will be.
    pub fn request(&mut self, now: Instant, cmd: CmdId) -> bool {
        self.feed(now);
        let answered = matches!(
            cmd,
            CmdId::GetError | CmdId::GetEncoderEstimates | CmdId::GetTorques
        ) || TELEMETRY.contains(&cmd);
        if answered {
            self.requested |= 1 << (cmd as u32);
        }
        answered
    }

    /// Handles a message addressed to this drive, received at `now` (and fed to the watchdog
    /// through [`OdriveEmu::feed`]). Returns true for a torque setpoint taken in closed-loop
    /// torque control.
    pub fn handle(&mut self, now: Instant, m: &Message) -> bool {
        self.feed(now);
        match *m {
            Message::SetAxisState { state } => match state {
                AxisState::ClosedLoopControl if self.error_bits() == 0 => {
                    self.state = AxisState::ClosedLoopControl;
                    self.procedure_result = procedure_result::BUSY;
                }
                AxisState::Idle => {
                    if self.state == AxisState::ClosedLoopControl {
                        self.procedure_result = procedure_result::CANCELLED;
                    }
                    self.state = AxisState::Idle;
                    self.setpoint_nm = 0.0;
                }
                _ => {}
            },
            Message::SetControllerMode { control_mode, .. } => {
                self.torque_mode = control_mode == canproto::odrive::CONTROL_MODE_TORQUE;
            }
            Message::SetInputTorque { torque_nm } => {
                if torque_nm.is_finite() {
                    self.setpoint_nm = torque_nm;
                }
                return self.state == AxisState::ClosedLoopControl && self.torque_mode;
            }
            Message::Estop => self.disarm(axis_error::ESTOP_REQUESTED),
            Message::ClearErrors { .. } => self.disarm_reason = 0,
            Message::Heartbeat { .. }
            | Message::Error { .. }
            | Message::EncoderEstimates { .. }
            | Message::Torques { .. }
            | Message::Version(_)
            | Message::Iq { .. }
            | Message::Temperature { .. }
            | Message::BusVoltageCurrent { .. }
            | Message::Powers { .. } => {}
        }
        false
    }

    /// Watchdog, a reported fault, and the frames due at `now` with what the axis senses;
    /// `send` is called for each frame. A drive gone from the bus sends nothing.
    pub fn poll(&mut self, now: Instant, x: &AxisInputs, mut send: impl FnMut(RawFrame)) {
        // A fault is active while it lasts; in closed loop it disarms the axis.
        self.active_errors = x.fault_bits;
        if x.fault_bits != 0 && self.state == AxisState::ClosedLoopControl {
            self.disarm(x.fault_bits);
        }
        if self.state == AxisState::ClosedLoopControl
            && self
                .last_rx
                .is_some_and(|t| now.saturating_since(t) > self.cfg.watchdog_timeout)
        {
            self.disarm(axis_error::WATCHDOG_TIMER_EXPIRED);
        }
        let node = self.cfg.node;
        let mut out = |m: Message| {
            if !x.silent {
                send(m.emit(node));
            }
        };
        let asked = |c: CmdId| self.requested & (1 << (c as u32)) != 0;
        if self.heartbeat.due(now) {
            out(Message::Heartbeat {
                axis_error: self.error_bits(),
                axis_state: self.state,
                procedure_result: self.procedure_result,
                trajectory_done: true,
            });
        }
        let (ask_encoder, ask_torques, ask_error) = (
            asked(CmdId::GetEncoderEstimates),
            asked(CmdId::GetTorques),
            asked(CmdId::GetError),
        );
        let ask_telemetry = TELEMETRY.map(asked);
        self.requested = 0;
        if self.encoder.due(now) | ask_encoder {
            let k = 1.0 / self.cfg.rad_per_turn;
            out(Message::EncoderEstimates {
                pos_turns: x.q_rad * k,
                vel_turns_s: x.q_dot_rad_s * k,
            });
        }
        if self.torques.as_mut().is_some_and(|c| c.due(now)) | ask_torques {
            out(Message::Torques {
                target_nm: self.commanded_nm(),
                estimate_nm: x.torque_nm,
            });
        }
        if self.errors.as_mut().is_some_and(|c| c.due(now)) | ask_error {
            out(Message::Error {
                active_errors: self.active_errors,
                disarm_reason: self.disarm_reason,
            });
        }
        let motor = self.cfg.motor;
        let e = motor.electrical(self.commanded_nm(), x.torque_nm, x.q_dot_rad_s);
        motor.heat(&mut self.thermal, now, e.iq_measured_a);
        for ((c, cyclic), ask) in TELEMETRY.iter().zip(&mut self.telemetry).zip(ask_telemetry) {
            if !(cyclic.as_mut().is_some_and(|s| s.due(now)) | ask) {
                continue;
            }
            out(match c {
                CmdId::GetVersion => Message::Version(motor.version),
                CmdId::GetIq => Message::Iq {
                    setpoint_a: e.iq_setpoint_a,
                    measured_a: e.iq_measured_a,
                },
                CmdId::GetTemperature => Message::Temperature {
                    fet_c: self.thermal.fet_c,
                    motor_c: self.thermal.motor_c,
                },
                CmdId::GetBusVoltageCurrent => Message::BusVoltageCurrent {
                    voltage_v: e.bus_voltage_v,
                    current_a: e.bus_current_a,
                },
                CmdId::GetPowers => Message::Powers {
                    electrical_w: e.electrical_w,
                    mechanical_w: e.mechanical_w,
                },
                _ => continue,
            });
        }
    }

    /// Its motor's and power stage's temperatures now.
    pub fn thermal(&self) -> Thermal {
        self.thermal
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> OdriveConfig {
        OdriveConfig {
            node: NodeId::new(1).unwrap(),
            heartbeat_period: Duration::from_millis(100),
            encoder_period: Duration::from_millis(2),
            encoder_phase: Duration::from_millis(1),
            torques: None,
            errors: None,
            telemetry: Telemetry::OFF,
            motor: MotorModel::DEFAULT,
            watchdog_timeout: Duration::from_millis(50),
            rad_per_turn: core::f32::consts::TAU,
        }
    }

    fn drive() -> OdriveEmu {
        OdriveEmu::new(config())
    }

    fn ms(t: u64) -> Instant {
        Instant::from_micros(t * 1000)
    }

    const QUIET: AxisInputs = AxisInputs {
        q_rad: 0.0,
        q_dot_rad_s: 0.0,
        torque_nm: 0.0,
        fault_bits: 0,
        silent: false,
    };

    fn faulted(bits: u32) -> AxisInputs {
        AxisInputs {
            fault_bits: bits,
            ..QUIET
        }
    }

    fn request_closed_loop(d: &mut OdriveEmu, at: Instant) {
        d.handle(
            at,
            &Message::SetAxisState {
                state: AxisState::ClosedLoopControl,
            },
        );
    }

    /// A drive put in torque control and asked for closed loop at t = 0, as the cycle does.
    fn armed() -> OdriveEmu {
        arm(drive())
    }

    /// `d` put in torque control and asked for closed loop at t = 0.
    fn arm(mut d: OdriveEmu) -> OdriveEmu {
        d.handle(
            ms(0),
            &Message::SetControllerMode {
                control_mode: 1,
                input_mode: 1,
            },
        );
        request_closed_loop(&mut d, ms(0));
        d
    }

    fn heartbeats(d: &mut OdriveEmu, at: Instant, x: &AxisInputs) -> Vec<Message> {
        let mut v = Vec::new();
        d.poll(at, x, |f| {
            if let Ok((_, m @ Message::Heartbeat { .. })) = Message::parse(&f) {
                v.push(m);
            }
        });
        v
    }

    #[test]
    fn state_machine_watchdog_and_estop() {
        let mut d = armed();
        assert!(d.handle(ms(1), &Message::SetInputTorque { torque_nm: 2.0 }));
        assert_eq!(d.commanded_nm(), 2.0);
        d.poll(ms(40), &QUIET, |_| {});
        assert_eq!(d.state(), AxisState::ClosedLoopControl);
        d.poll(ms(52), &QUIET, |_| {});
        assert_eq!(d.state(), AxisState::Idle, "watchdog expired");
        assert_eq!(d.error_bits(), axis_error::WATCHDOG_TIMER_EXPIRED);
        assert_eq!(d.procedure_result(), procedure_result::DISARMED);
        assert_eq!(d.commanded_nm(), 0.0);
        request_closed_loop(&mut d, ms(53));
        assert_eq!(d.state(), AxisState::Idle, "errors must be cleared first");
        d.handle(ms(54), &Message::ClearErrors { identify: false });
        request_closed_loop(&mut d, ms(54));
        assert_eq!(d.state(), AxisState::ClosedLoopControl);
        d.handle(ms(55), &Message::Estop);
        assert_eq!(
            (d.state(), d.error_bits()),
            (AxisState::Idle, axis_error::ESTOP_REQUESTED)
        );
    }

    /// Any frame with the drive's node id feeds the watchdog (the arm calls `feed` for frames
    /// it cannot decode); without one the axis disarms after the timeout.
    #[test]
    fn any_frame_to_the_node_feeds_the_watchdog() {
        let mut d = armed();
        for t in (10..=200).step_by(10) {
            d.feed(ms(t));
            d.poll(ms(t), &QUIET, |_| {});
        }
        assert_eq!(d.state(), AxisState::ClosedLoopControl);
        d.poll(ms(251), &QUIET, |_| {});
        assert_eq!(d.state(), AxisState::Idle);
    }

    /// SUCCESS after power-up, BUSY in closed loop, CANCELLED after an IDLE request, DISARMED
    /// after an error; Trajectory_Done always 1 (no trajectory mode).
    #[test]
    fn procedure_result_as_firmware_0_6_11_reports_it() {
        let result = |d: &mut OdriveEmu, t| match heartbeats(d, ms(t), &QUIET).as_slice() {
            [
                Message::Heartbeat {
                    procedure_result,
                    trajectory_done,
                    ..
                },
            ] => {
                assert!(*trajectory_done);
                *procedure_result
            }
            other => panic!("one heartbeat expected at {t} ms, got {other:?}"),
        };
        let mut d = drive();
        assert_eq!(result(&mut d, 0), procedure_result::SUCCESS);
        d.handle(
            ms(1),
            &Message::SetAxisState {
                state: AxisState::ClosedLoopControl,
            },
        );
        d.feed(ms(99));
        assert_eq!(result(&mut d, 100), procedure_result::BUSY);
        d.handle(
            ms(101),
            &Message::SetAxisState {
                state: AxisState::Idle,
            },
        );
        assert_eq!(result(&mut d, 200), procedure_result::CANCELLED);
        request_closed_loop(&mut d, ms(201));
        d.feed(ms(290));
        d.poll(ms(290), &faulted(axis_error::DRV_FAULT), |_| {});
        assert_eq!(result(&mut d, 300), procedure_result::DISARMED);
    }

    #[test]
    fn heartbeat_and_staggered_encoder_schedule() {
        let mut d = drive();
        let mut frames = Vec::new();
        let x = AxisInputs {
            q_rad: 0.5,
            q_dot_rad_s: -0.1,
            ..QUIET
        };
        for t in 0..=200 {
            d.poll(ms(t), &x, |f| {
                frames.push((t, Message::parse(&f).unwrap().1))
            });
        }
        let hb: Vec<u64> = frames
            .iter()
            .filter(|(_, m)| matches!(m, Message::Heartbeat { .. }))
            .map(|(t, _)| *t)
            .collect();
        assert_eq!(hb, vec![0, 100, 200]);
        let enc: Vec<u64> = frames
            .iter()
            .filter(|(_, m)| matches!(m, Message::EncoderEstimates { .. }))
            .map(|(t, _)| *t)
            .collect();
        assert_eq!(enc.len(), 100);
        assert!(enc.iter().all(|t| t % 2 == 1), "phase 1 ms, period 2 ms");
        assert_eq!(
            frames.len(),
            103,
            "nothing else when the other rates are off"
        );
        let mut silent = Vec::new();
        let gone = AxisInputs {
            silent: true,
            ..QUIET
        };
        d.poll(ms(300), &gone, |f| silent.push(f));
        assert!(silent.is_empty());
    }

    /// Get_Torques and Get_Error at their own rates and offsets: the target is what the drive
    /// commands its motor, the estimate what it delivered; Get_Error carries the active errors
    /// and the disarm reason apart.
    #[test]
    fn torques_and_errors_at_their_rates() {
        let mut d = arm(OdriveEmu::new(OdriveConfig {
            torques: Some((Duration::from_millis(20), Duration::from_millis(5))),
            errors: Some((Duration::from_millis(50), Duration::ZERO)),
            ..config()
        }));
        d.handle(ms(0), &Message::SetInputTorque { torque_nm: 3.0 });
        let mut torques = Vec::new();
        let mut errors = Vec::new();
        for t in 0..=100 {
            d.feed(ms(t));
            // A stuck drive: it is asked for 3 Nm and delivers 1.5 Nm; from 60 ms a fault.
            let x = AxisInputs {
                torque_nm: 1.5,
                fault_bits: if t >= 60 {
                    axis_error::MOTOR_OVER_TEMP
                } else {
                    0
                },
                ..QUIET
            };
            d.poll(ms(t), &x, |f| match Message::parse(&f).unwrap().1 {
                Message::Torques {
                    target_nm,
                    estimate_nm,
                } => torques.push((t, target_nm, estimate_nm)),
                Message::Error {
                    active_errors,
                    disarm_reason,
                } => errors.push((t, active_errors, disarm_reason)),
                _ => {}
            });
        }
        assert_eq!(
            torques,
            vec![
                (5, 3.0, 1.5),
                (25, 3.0, 1.5),
                (45, 3.0, 1.5),
                (65, 0.0, 1.5),
                (85, 0.0, 1.5)
            ]
        );
        let m = axis_error::MOTOR_OVER_TEMP;
        assert_eq!(errors, vec![(0, 0, 0), (50, 0, 0), (100, m, m)]);
        // The fault ends: no longer active, but the disarm reason stays until Clear_Errors.
        d.poll(ms(101), &QUIET, |_| {});
        assert_eq!((d.error_bits(), d.disarm_reason()), (m, m));
        d.handle(ms(102), &Message::ClearErrors { identify: false });
        assert_eq!(d.error_bits(), 0);
    }

    /// A remote request is answered at the next poll, once, with the rates off; one for a
    /// message the drive does not emulate is not.
    #[test]
    fn remote_requests_are_answered_once() {
        // Slow cyclic messages, so that only the answers go out between 1 and 500 ms.
        let mut d = OdriveEmu::new(OdriveConfig {
            heartbeat_period: Duration::from_millis(1000),
            encoder_period: Duration::from_millis(1000),
            encoder_phase: Duration::from_millis(500),
            ..config()
        });
        d.poll(ms(0), &QUIET, |_| {});
        assert!(d.request(ms(10), CmdId::GetTorques));
        assert!(d.request(ms(10), CmdId::GetError));
        assert!(!d.request(ms(10), CmdId::Heartbeat));
        let mut got = Vec::new();
        d.poll(ms(10), &QUIET, |f| got.push(Message::parse(&f).unwrap().1));
        assert_eq!(
            got,
            vec![
                Message::Torques {
                    target_nm: 0.0,
                    estimate_nm: 0.0
                },
                Message::Error {
                    active_errors: 0,
                    disarm_reason: 0
                }
            ]
        );
        got.clear();
        d.poll(ms(12), &QUIET, |f| got.push(Message::parse(&f).unwrap().1));
        assert!(got.is_empty(), "answered once: {got:?}");
        assert!(d.request(ms(12), CmdId::GetEncoderEstimates));
        d.poll(ms(12), &QUIET, |f| got.push(Message::parse(&f).unwrap().1));
        assert!(
            matches!(got[..], [Message::EncoderEstimates { .. }]),
            "{got:?}"
        );
    }

    /// The other Get_* reports: each on request, and at its rate where one is set; what they
    /// carry agrees with the drive's torque estimate (its current, its powers) and its
    /// temperatures rise with the current it measures.
    #[test]
    fn version_current_bus_powers_and_temperatures_on_request_and_at_their_rates() {
        let slow = Duration::from_millis(1_000_000);
        let mut d = arm(OdriveEmu::new(OdriveConfig {
            heartbeat_period: slow,
            encoder_period: slow,
            encoder_phase: slow,
            telemetry: Telemetry {
                temperature: Some((Duration::from_millis(100), Duration::from_millis(50))),
                ..Telemetry::OFF
            },
            ..config()
        }));
        d.handle(ms(0), &Message::SetInputTorque { torque_nm: 24.0 });
        // It delivers 20 of the 24 Nm asked, at 2 rad/s.
        let x = AxisInputs {
            q_dot_rad_s: 2.0,
            torque_nm: 20.0,
            ..QUIET
        };
        // The first poll starts the schedules (and sends the first heartbeat).
        d.poll(ms(0), &x, |_| {});
        let mut got = Vec::new();
        for c in TELEMETRY {
            assert!(d.request(ms(1), c), "{c:?}");
        }
        d.poll(ms(1), &x, |f| got.push(Message::parse(&f).unwrap().1));
        let m = MotorModel::DEFAULT;
        let copper_w = 1.5 * 0.1 * 25.0;
        assert_eq!(got.len(), 5, "{got:?}");
        assert_eq!(got[0], Message::Version(m.version));
        assert_eq!(
            got[1],
            Message::Iq {
                setpoint_a: 6.0,
                measured_a: 5.0
            }
        );
        // 1 ms after power-up: the ambient temperature still.
        assert!(
            matches!(got[2], Message::Temperature { fet_c, motor_c }
                if (fet_c - 25.0).abs() < 1e-3 && (motor_c - 25.0).abs() < 1e-3),
            "{:?}",
            got[2]
        );
        assert!(
            matches!(got[3], Message::BusVoltageCurrent { voltage_v, current_a }
                if voltage_v == 48.0 && (current_a - (40.0 + copper_w) / 48.0).abs() < 1e-5),
            "{:?}",
            got[3]
        );
        assert!(
            matches!(got[4], Message::Powers { electrical_w, mechanical_w }
                if mechanical_w == 40.0 && (electrical_w - 40.0 - copper_w).abs() < 1e-4),
            "{:?}",
            got[4]
        );
        // Unasked, only the temperature goes out, every 100 ms from 50 ms, and rises.
        let mut temps = Vec::new();
        for t in 2..=400 {
            d.feed(ms(t));
            d.poll(ms(t), &x, |f| match Message::parse(&f).unwrap().1 {
                Message::Temperature { fet_c, motor_c } => temps.push((t, fet_c, motor_c)),
                other => panic!("unasked {other:?} at {t} ms"),
            });
        }
        assert_eq!(
            temps.iter().map(|r| r.0).collect::<Vec<_>>(),
            [50, 150, 250, 350]
        );
        assert!(
            temps.windows(2).all(|w| w[1].1 > w[0].1 && w[1].2 > w[0].2),
            "{temps:?}"
        );
        let th = d.thermal();
        assert!(
            th.fet_c > 25.0 && th.motor_c > 25.0 && th.motor_c < 25.1,
            "{th:?}"
        );
    }

    #[test]
    fn a_reported_fault_disarms_and_shows_in_the_heartbeat() {
        let mut d = armed();
        let hb = heartbeats(&mut d, ms(0), &faulted(axis_error::DRV_FAULT));
        assert_eq!(
            hb,
            vec![Message::Heartbeat {
                axis_error: axis_error::DRV_FAULT,
                axis_state: AxisState::Idle,
                procedure_result: procedure_result::DISARMED,
                trajectory_done: true
            }]
        );
        d.handle(ms(1), &Message::ClearErrors { identify: false });
        d.poll(ms(2), &faulted(axis_error::DRV_FAULT), |_| {});
        assert_eq!(
            d.error_bits(),
            axis_error::DRV_FAULT,
            "active while the fault lasts"
        );
        request_closed_loop(&mut d, ms(3));
        assert_eq!(
            d.state(),
            AxisState::Idle,
            "not armed while a fault is active"
        );
    }
}
