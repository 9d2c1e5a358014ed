//! What the cycle knows of each drive: its last encoder report and when it came, its axis state
//! and error bits from heartbeats, and how many of its frames arrived. Health is derived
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
    /// Reports error bits or is not in closed-loop control.
    Errored,
    /// No heartbeat within the timeout: gone from the bus.
    Silent,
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
    /// Error bits of the last heartbeat.
    pub error_bits: u32,
    /// Whether the last heartbeat said closed-loop control.
    pub closed_loop: bool,
    /// Frames from this node received.
    pub frames: u32,
}

impl DriveState {
    /// A drive not heard from yet.
    pub const fn new(node: NodeId) -> Self {
        Self {
            node,
            encoder: None,
            heartbeat_at: None,
            error_bits: 0,
            closed_loop: false,
            frames: 0,
        }
    }

    /// Applies an event received at `now`.
    pub fn apply(&mut self, now: Instant, e: DriveEvent) {
        self.frames = self.frames.wrapping_add(1);
        match e {
            DriveEvent::Status {
                error_bits,
                closed_loop,
            } => {
                self.heartbeat_at = Some(now);
                self.error_bits = error_bits;
                self.closed_loop = closed_loop;
            }
            DriveEvent::Encoder { pos_rad, vel_rad_s } => {
                // A non-finite report is not feedback; it must never reach the controller.
                if pos_rad.is_finite() && vel_rad_s.is_finite() {
                    self.encoder = Some((now, pos_rad, vel_rad_s));
                }
            }
            DriveEvent::Torque { .. } | DriveEvent::HostCommand => {}
        }
    }

    /// Health at `now`; `since` is when the cycle started listening (a drive never heard from
    /// counts as silent once the heartbeat timeout has passed since then).
    pub fn health(&self, now: Instant, since: Instant, heartbeat_timeout: Duration) -> DriveHealth {
        match self.heartbeat_at {
            None if now.saturating_since(since) > heartbeat_timeout => DriveHealth::Silent,
            None => DriveHealth::Unknown,
            Some(at) if now.saturating_since(at) > heartbeat_timeout => DriveHealth::Silent,
            Some(_) if self.error_bits != 0 || !self.closed_loop => DriveHealth::Errored,
            Some(_) => DriveHealth::Ok,
        }
    }

    /// The encoder report, if younger than `max_age` at `now`.
    pub fn fresh_encoder(&self, now: Instant, max_age: Duration) -> Option<(Instant, f32, f32)> {
        self.encoder
            .filter(|(at, _, _)| now.saturating_since(*at) <= max_age)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
        );
        assert_eq!(d.health(t(100), t(0), timeout), DriveHealth::Ok);
        assert_eq!(d.health(t(311), t(0), timeout), DriveHealth::Silent);
        d.apply(
            t(320),
            DriveEvent::Status {
                error_bits: 0x20,
                closed_loop: false,
            },
        );
        assert_eq!(d.health(t(330), t(0), timeout), DriveHealth::Errored);
        d.apply(
            t(331),
            DriveEvent::Encoder {
                pos_rad: 0.5,
                vel_rad_s: 0.1,
            },
        );
        d.apply(
            t(332),
            DriveEvent::Encoder {
                pos_rad: f32::NAN,
                vel_rad_s: 0.0,
            },
        );
        assert_eq!(
            d.encoder,
            Some((t(331), 0.5, 0.1)),
            "non-finite feedback is dropped"
        );
        assert!(d.fresh_encoder(t(333), Duration::from_millis(2)).is_some());
        assert!(d.fresh_encoder(t(334), Duration::from_millis(2)).is_none());
    }
}
