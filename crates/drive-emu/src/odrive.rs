//! One emulated ODrive axis on CAN Simple (0.6): what it does with the frames addressed to it and
//! what it sends on its own.
//!
//! - Set_Axis_State CLOSED_LOOP enters closed-loop control (calibration is assumed done), IDLE
//!   leaves it; Set_Controller_Mode must select torque control for Set_Input_Torque to act.
//! - Every frame addressed to the drive feeds its watchdog; in closed loop with no frame for
//!   `watchdog_timeout` it goes IDLE with WATCHDOG_TIMER_EXPIRED.
//! - Estop: IDLE with ESTOP_REQUESTED. Clear_Errors clears the error bits (a fault still present
//!   reasserts them).
//! - Heartbeat every `heartbeat_period`; encoder estimates every `encoder_period`, offset by
//!   `encoder_phase` so that the drives of a joint take turns (the bus budget allows one encoder
//!   report per joint per period, not one per drive).

use canproto::{AxisState, Message, NodeId, RawFrame, axis_error};
use seam::{Duration, Instant};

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
    /// Watchdog timeout.
    pub watchdog_timeout: Duration,
    /// Joint radians per motor turn.
    pub rad_per_turn: f32,
}

/// The emulated axis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OdriveEmu {
    cfg: OdriveConfig,
    state: AxisState,
    torque_mode: bool,
    error_bits: u32,
    setpoint_nm: f32,
    last_rx: Option<Instant>,
    next_heartbeat: Option<Instant>,
    next_encoder: Option<Instant>,
}

impl OdriveEmu {
    /// A drive in IDLE, not yet in torque mode.
    pub const fn new(cfg: OdriveConfig) -> Self {
        Self {
            cfg,
            state: AxisState::Idle,
            torque_mode: false,
            error_bits: 0,
            setpoint_nm: 0.0,
            last_rx: None,
            next_heartbeat: None,
            next_encoder: None,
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

    /// Current error bits.
    pub fn error_bits(&self) -> u32 {
        self.error_bits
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
        self.error_bits |= bits;
        self.state = AxisState::Idle;
        self.setpoint_nm = 0.0;
    }

    /// Handles a message addressed to this drive, received at `now`. Returns true for a torque
    /// setpoint taken in closed-loop torque control (the brake of the emulated arm releases on the
    /// first one; a zero torque sent to an idle drive by a safe stop does not release it).
    pub fn handle(&mut self, now: Instant, m: &Message) -> bool {
        self.last_rx = Some(now);
        match *m {
            Message::SetAxisState { state } => match state {
                AxisState::ClosedLoopControl if self.error_bits == 0 => {
                    self.state = AxisState::ClosedLoopControl
                }
                AxisState::Idle => {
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
            Message::ClearErrors { .. } => self.error_bits = 0,
            Message::Heartbeat { .. }
            | Message::EncoderEstimates { .. }
            | Message::Torques { .. } => {}
        }
        false
    }

    /// Watchdog, a reported fault (`fault_bits` non-zero while active), and the frames due at
    /// `now` with the joint at `q_rad`, `q_dot_rad_s`; `send` is called for each frame. A drive
    /// gone from the bus passes `silent` and sends nothing.
    pub fn poll(
        &mut self,
        now: Instant,
        q_rad: f32,
        q_dot_rad_s: f32,
        fault_bits: u32,
        silent: bool,
        mut send: impl FnMut(RawFrame),
    ) {
        if fault_bits != 0
            && (self.error_bits & fault_bits != fault_bits || self.state != AxisState::Idle)
        {
            self.disarm(fault_bits);
        }
        if self.state == AxisState::ClosedLoopControl
            && self
                .last_rx
                .is_some_and(|t| now.saturating_since(t) > self.cfg.watchdog_timeout)
        {
            self.disarm(axis_error::WATCHDOG_TIMER_EXPIRED);
        }
        let hb = *self.next_heartbeat.get_or_insert(now);
        if now >= hb {
            self.next_heartbeat = Some(hb + self.cfg.heartbeat_period);
            if !silent {
                send(
                    Message::Heartbeat {
                        axis_error: self.error_bits,
                        axis_state: self.state,
                        procedure_result: 0,
                        trajectory_done: false,
                    }
                    .emit(self.cfg.node),
                );
            }
        }
        let enc = *self
            .next_encoder
            .get_or_insert(now + self.cfg.encoder_phase);
        if now >= enc {
            self.next_encoder = Some(enc + self.cfg.encoder_period);
            if !silent {
                let k = 1.0 / self.cfg.rad_per_turn;
                send(
                    Message::EncoderEstimates {
                        pos_turns: q_rad * k,
                        vel_turns_s: q_dot_rad_s * k,
                    }
                    .emit(self.cfg.node),
                );
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn drive() -> OdriveEmu {
        OdriveEmu::new(OdriveConfig {
            node: NodeId::new(1).unwrap(),
            heartbeat_period: Duration::from_millis(100),
            encoder_period: Duration::from_millis(2),
            encoder_phase: Duration::from_millis(1),
            watchdog_timeout: Duration::from_millis(50),
            rad_per_turn: core::f32::consts::TAU,
        })
    }

    fn ms(t: u64) -> Instant {
        Instant::from_micros(t * 1000)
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
        let mut d = drive();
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

    #[test]
    fn state_machine_watchdog_and_estop() {
        let mut d = armed();
        assert!(d.handle(ms(1), &Message::SetInputTorque { torque_nm: 2.0 }));
        assert_eq!(d.commanded_nm(), 2.0);
        d.poll(ms(40), 0.0, 0.0, 0, false, |_| {});
        assert_eq!(d.state(), AxisState::ClosedLoopControl);
        d.poll(ms(52), 0.0, 0.0, 0, false, |_| {});
        assert_eq!(d.state(), AxisState::Idle, "watchdog expired");
        assert_eq!(d.error_bits(), axis_error::WATCHDOG_TIMER_EXPIRED);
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

    #[test]
    fn heartbeat_and_staggered_encoder_schedule() {
        let mut d = drive();
        let mut frames = Vec::new();
        for t in 0..=200 {
            d.poll(ms(t), 0.5, -0.1, 0, false, |f| {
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
        let mut silent = Vec::new();
        d.poll(ms(300), 0.0, 0.0, 0, true, |f| silent.push(f));
        assert!(silent.is_empty());
    }

    #[test]
    fn a_reported_fault_disarms_and_shows_in_the_heartbeat() {
        let mut d = armed();
        let mut hb = None;
        d.poll(ms(0), 0.0, 0.0, axis_error::DRV_FAULT, false, |f| {
            if let Ok((_, m @ Message::Heartbeat { .. })) = Message::parse(&f) {
                hb = Some(m);
            }
        });
        assert_eq!(
            hb,
            Some(Message::Heartbeat {
                axis_error: axis_error::DRV_FAULT,
                axis_state: AxisState::Idle,
                procedure_result: 0,
                trajectory_done: false
            })
        );
        d.handle(ms(1), &Message::ClearErrors { identify: false });
        d.poll(ms(2), 0.0, 0.0, axis_error::DRV_FAULT, false, |_| {});
        assert_eq!(
            d.error_bits(),
            axis_error::DRV_FAULT,
            "reasserted while the fault lasts"
        );
    }
}
