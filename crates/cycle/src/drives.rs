//! What the cycle knows of each drive: its last encoder report and when it came, its axis state
//! and error bits from heartbeats (and from Get_Error where the drive sends it), its last
//! torque target and estimate (Get_Torques), and how many of its frames arrived. Health is derived
//! from ages against the caller's `now`, like ODrive's own output ports whose age resets every
//! cycle so stale values are detected.

use canproto::{DriveEvent, NodeId};

use seam::{Duration, Instant};

/// A drive's health as the cycle judges it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DriveHealth {
    /// Heartbeats on time, closed loop, no error bits.
    Ok,
    /// Not heard from yet, and the heartbeat timeout has not passed.
    Unknown,
    /// Heard from, no error bits, but not in closed-loop control: before start-up puts it
    /// there, or after it left without an error (not usable either way).
    Idle,
    /// Reports error bits.
    Errored,
    /// No heartbeat within the timeout: gone from the bus.
    Silent,
    /// Back in closed loop without error after it was dropped, and not yet for the settle time:
    /// neither its feedback nor a torque command is used.
    Settling,
}

/// What a joint's encoder can plausibly report: a position range, a top speed, and how far the
/// position may move from the drive's last accepted report beyond what that speed allows (the
/// encoder's own noise and quantisation). A report outside is not feedback: it is counted and
/// dropped, so a spoofed or corrupted frame never reaches the controller as a number, and the
/// cycle fails over to the joint's other drives (or stops when none is left).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FeedbackLimits {
    /// Lowest plausible position, rad.
    pub pos_min_rad: f32,
    /// Highest plausible position, rad.
    pub pos_max_rad: f32,
    /// Highest plausible speed, rad/s (also bounds the reported velocity).
    pub max_speed_rad_s: f32,
    /// Slack on the position step between two reports, rad.
    pub max_jump_rad: f32,
}

impl FeedbackLimits {
    /// Whether a report of `pos_rad`, `vel_rad_s` at `now` is plausible after the drive's last
    /// accepted report `last` (time, position, velocity).
    #[inline]
    pub fn plausible(
        &self,
        last: Option<(Instant, f32, f32)>,
        now: Instant,
        pos_rad: f32,
        vel_rad_s: f32,
    ) -> bool {
        // Written so that NaN fails every comparison.
        let in_range = pos_rad >= self.pos_min_rad
            && pos_rad <= self.pos_max_rad
            && vel_rad_s.abs() <= self.max_speed_rad_s;
        in_range
            && last.is_none_or(|(at, p, _)| {
                // Through u32: one hardware conversion on the M4F (u64 to f32 is a library
                // call); over 71 minutes it saturates, where the top speed allows any step.
                let dt_us = u32::try_from(now.saturating_since(at).as_micros()).unwrap_or(u32::MAX);
                let dt_s = dt_us as f32 * 1e-6;
                (pos_rad - p).abs() <= self.max_jump_rad + self.max_speed_rad_s * dt_s
            })
    }
}

/// One drive's feedback state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DriveState {
    /// Its node id.
    pub node: NodeId,
    /// Last encoder report: (time received, position rad, velocity rad/s).
    pub encoder: Option<(Instant, f32, f32)>,
    /// Time of the last heartbeat.
    pub heartbeat_at: Option<Instant>,
    /// Error bits of the last heartbeat or Get_Error report (active errors or-ed with the
    /// disarm reason, as the heartbeat carries them).
    pub error_bits: u32,
    /// What disarmed the drive last, from its last Get_Error report (0: none or not reported).
    pub disarm_reason: u32,
    /// Last Get_Torques report: (time received, torque target Nm, torque estimate Nm); a
    /// report with a non-finite value is counted as implausible and not kept.
    pub torques: Option<(Instant, f32, f32)>,
    /// Whether the last heartbeat said closed-loop control.
    pub closed_loop: bool,
    /// Frames from this node received.
    pub frames: u32,
    /// Encoder reports dropped as implausible (non-finite, out of range, too fast, a jump).
    pub implausible: u32,
    /// Part of control: its feedback may be used and it gets the joint's command. Dropped
    /// when it stops being healthy; re-admitted after it has been healthy for the settle time.
    pub admitted: bool,
    /// Since when it has been healthy again after it was dropped.
    pub ok_since: Option<Instant>,
    /// Recovery requests (Clear_Errors, torque mode, closed loop) sent since it was dropped.
    pub recovery_attempts: u8,
    /// When start-up asked it for closed loop, until a heartbeat shows closed loop or an error:
    /// meanwhile a heartbeat saying IDLE may have been sent before the request, and the drive
    /// counts as in control for up to the heartbeat timeout.
    pub arming_since: Option<Instant>,
    /// When the last one was sent.
    pub recovery_at: Option<Instant>,
}

impl DriveState {
    /// A drive not heard from yet.
    pub const fn new(node: NodeId) -> Self {
        Self {
            node,
            encoder: None,
            heartbeat_at: None,
            error_bits: 0,
            disarm_reason: 0,
            torques: None,
            closed_loop: false,
            frames: 0,
            implausible: 0,
            admitted: true,
            ok_since: None,
            recovery_attempts: 0,
            arming_since: None,
            recovery_at: None,
        }
    }

    /// Applies an event received at `now`; encoder reports are checked against `limits`.
    pub fn apply(&mut self, now: Instant, e: DriveEvent, limits: &FeedbackLimits) {
        self.frames = self.frames.wrapping_add(1);
        match e {
            DriveEvent::Status {
                error_bits,
                closed_loop,
            } => {
                self.heartbeat_at = Some(now);
                self.error_bits = error_bits;
                self.closed_loop = closed_loop;
                if closed_loop || error_bits != 0 {
                    self.arming_since = None;
                }
            }
            DriveEvent::Encoder { pos_rad, vel_rad_s } => {
                // An implausible report (NaN included) is not feedback; it must never reach
                // the controller.
                if limits.plausible(self.encoder, now, pos_rad, vel_rad_s) {
                    self.encoder = Some((now, pos_rad, vel_rad_s));
                } else {
                    self.implausible = self.implausible.wrapping_add(1);
                }
            }
            DriveEvent::Errors {
                active,
                disarm_reason,
            } => {
                self.error_bits = active | disarm_reason;
                self.disarm_reason = disarm_reason;
            }
            DriveEvent::Torque {
                target_nm,
                estimate_nm,
            } => {
                if target_nm.is_finite() && estimate_nm.is_finite() {
                    self.torques = Some((now, target_nm, estimate_nm));
                } else {
                    self.implausible = self.implausible.wrapping_add(1);
                }
            }
            DriveEvent::Telemetry | DriveEvent::HostCommand => {}
        }
    }

    /// Health at `now`; `since` is when the cycle started listening (a drive never heard from
    /// counts as silent once the heartbeat timeout has passed since then).
    pub fn health(&self, now: Instant, since: Instant, heartbeat_timeout: Duration) -> DriveHealth {
        match self.heartbeat_at {
            None if now.saturating_since(since) > heartbeat_timeout => DriveHealth::Silent,
            None => DriveHealth::Unknown,
            Some(at) if now.saturating_since(at) > heartbeat_timeout => DriveHealth::Silent,
            Some(_) if self.error_bits != 0 => DriveHealth::Errored,
            Some(_) if self.closed_loop => DriveHealth::Ok,
            Some(_) => match self.arming_since {
                Some(asked) if now.saturating_since(asked) <= heartbeat_timeout => DriveHealth::Ok,
                _ => DriveHealth::Idle,
            },
        }
    }

    /// The last accepted encoder report as (age of its measurement at `now`, us; position;
    /// velocity): the time since it was received plus the drive's `latency_us`.
    pub fn measured(&self, now: Instant, latency_us: u64) -> Option<(u64, f32, f32)> {
        let (at, p, v) = self.encoder?;
        let age_us = now.saturating_since(at).as_micros();
        Some((age_us.saturating_add(latency_us), p, v))
    }

    /// The encoder report, if younger than `max_age` at `now`.
    pub fn fresh_encoder(&self, now: Instant, max_age: Duration) -> Option<(Instant, f32, f32)> {
        let (age_us, ..) = self.measured(now, 0)?;
        self.encoder.filter(|_| age_us <= max_age.as_micros())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const WIDE: FeedbackLimits = FeedbackLimits {
        pos_min_rad: -100.0,
        pos_max_rad: 100.0,
        max_speed_rad_s: 100.0,
        max_jump_rad: 1.0,
    };

    #[test]
    fn health_follows_heartbeats_errors_and_age() {
        let n = NodeId::new(1).unwrap();
        let mut d = DriveState::new(n);
        let t = |ms: u64| Instant::from_micros(ms * 1000);
        let timeout = Duration::from_millis(300);
        assert_eq!(d.health(t(0), t(0), timeout), DriveHealth::Unknown);
        assert_eq!(d.health(t(301), t(0), timeout), DriveHealth::Silent);
        d.apply(
            t(10),
            DriveEvent::Status {
                error_bits: 0,
                closed_loop: true,
            },
            &WIDE,
        );
        assert_eq!(d.health(t(100), t(0), timeout), DriveHealth::Ok);
        assert_eq!(d.health(t(311), t(0), timeout), DriveHealth::Silent);
        d.apply(
            t(320),
            DriveEvent::Status {
                error_bits: 0x20,
                closed_loop: false,
            },
            &WIDE,
        );
        assert_eq!(d.health(t(330), t(0), timeout), DriveHealth::Errored);
        // Heard, no error, not in closed loop (before start-up): Idle, not an error.
        d.apply(
            t(330),
            DriveEvent::Status {
                error_bits: 0,
                closed_loop: false,
            },
            &WIDE,
        );
        assert_eq!(d.health(t(330), t(0), timeout), DriveHealth::Idle);
        d.apply(
            t(331),
            DriveEvent::Encoder {
                pos_rad: 0.5,
                vel_rad_s: 0.1,
            },
            &WIDE,
        );
        d.apply(
            t(332),
            DriveEvent::Encoder {
                pos_rad: f32::NAN,
                vel_rad_s: 0.0,
            },
            &WIDE,
        );
        assert_eq!(
            d.encoder,
            Some((t(331), 0.5, 0.1)),
            "non-finite feedback is dropped"
        );
        assert!(d.fresh_encoder(t(333), Duration::from_millis(2)).is_some());
        assert!(d.fresh_encoder(t(334), Duration::from_millis(2)).is_none());
    }

    /// Get_Torques is kept (finite values only); Get_Error sets the error bits as the heartbeat
    /// would (the fault is known at the error report's rate, not only the heartbeat's).
    #[test]
    fn torques_and_error_reports_enter_the_state() {
        let mut d = DriveState::new(NodeId::new(1).unwrap());
        let t = |ms: u64| Instant::from_micros(ms * 1000);
        let timeout = Duration::from_millis(300);
        d.apply(
            t(0),
            DriveEvent::Status {
                error_bits: 0,
                closed_loop: true,
            },
            &WIDE,
        );
        let torque = |target_nm, estimate_nm| DriveEvent::Torque {
            target_nm,
            estimate_nm,
        };
        d.apply(t(5), torque(3.0, 1.5), &WIDE);
        d.apply(t(6), torque(f32::NAN, 1.0), &WIDE);
        d.apply(t(7), torque(1.0, f32::INFINITY), &WIDE);
        assert_eq!(d.torques, Some((t(5), 3.0, 1.5)));
        assert_eq!(d.implausible, 2);
        assert_eq!(d.health(t(8), t(0), timeout), DriveHealth::Ok);
        d.apply(
            t(10),
            DriveEvent::Errors {
                active: 0x20,
                disarm_reason: 0x20,
            },
            &WIDE,
        );
        assert_eq!((d.error_bits, d.disarm_reason), (0x20, 0x20));
        assert_eq!(d.health(t(11), t(0), timeout), DriveHealth::Errored);
    }

    /// Out of range, too fast, a jump beyond what the top speed allows since the last accepted
    /// report, NaN: dropped and counted; the last good report stays.
    #[test]
    fn implausible_reports_are_counted_and_never_become_feedback() {
        let limits = FeedbackLimits {
            pos_min_rad: -3.0,
            pos_max_rad: 3.0,
            max_speed_rad_s: 10.0,
            max_jump_rad: 0.01,
        };
        let mut d = DriveState::new(NodeId::new(1).unwrap());
        let t = |ms: u64| Instant::from_micros(ms * 1000);
        let enc = |p, v| DriveEvent::Encoder {
            pos_rad: p,
            vel_rad_s: v,
        };
        d.apply(t(0), enc(1.0, 0.5), &limits);
        // 2 ms later 10 rad/s allow 0.02 rad, plus the 0.01 slack.
        d.apply(t(2), enc(1.029, 0.5), &limits);
        assert_eq!(d.encoder, Some((t(2), 1.029, 0.5)));
        for bad in [
            enc(10.0, 0.0),  // spoofed position
            enc(1.1, 0.0),   // a jump: 0.071 rad in 2 ms
            enc(1.03, 50.0), // too fast
            enc(f32::NAN, 0.0),
            enc(1.03, f32::INFINITY),
        ] {
            d.apply(t(4), bad, &limits);
        }
        assert_eq!(d.implausible, 5);
        assert_eq!(
            d.encoder,
            Some((t(2), 1.029, 0.5)),
            "the last good report stays"
        );
        // After a long gap the reachable set grows with the top speed: no drive is locked out.
        d.apply(t(200), enc(2.5, 0.0), &limits);
        assert_eq!(d.encoder, Some((t(200), 2.5, 0.0)));
    }
}
