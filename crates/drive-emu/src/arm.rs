//! The emulated arm as the bus sees it: M emulated ODrives on each of J joints around the plant.
//!
//! Per period the shell calls, in this order: [`EmulatedArm::emit`] (frames due now: heartbeats,
//! encoder reports of the state as the sensors give it ([`crate::sensing`]), delayed frames that came due), then delivers the host's
//! frames with [`EmulatedArm::receive`], then [`EmulatedArm::advance`] (each drive's motor torque
//! through its physical fault model, RK4 over the period). Each joint has a mechanical brake, as
//! ODrive drives one: released while any drive of the joint is in closed loop, engaged while
//! none is (IDLE, an error, the watchdog, Estop). Physics time, which the fault schedules use,
//! counts from the first arming; the arm stands still before it.

use canproto::{BusMeter, CmdId, DecodeError, Message, RawFrame};
use heapless::Vec;
use manipulator::{Dynamics, Plant, Real, StepTorques};
use seam::{Bus, Duration, Instant};

use crate::{BusFaults, CanFault, CanFaultWindow, OdriveConfig, OdriveEmu, Sensing, Sensors};

/// Bus-visible faults one drive can carry.
pub const MAX_CAN_FAULTS: usize = 4;
/// Frames held back by delay faults at once; more are dropped.
pub const MAX_DELAYED: usize = 64;

/// The drives of the arm and the bus faults.
#[derive(Clone, Debug)]
pub struct ArmConfig<const J: usize, const M: usize> {
    /// Drive j of joint i.
    pub drives: [[OdriveConfig; M]; J],
    /// Bus-visible faults of drive j of joint i.
    pub can_faults: [[Vec<CanFaultWindow, MAX_CAN_FAULTS>; M]; J],
    /// Dropped and delayed frames.
    pub bus_faults: BusFaults,
    /// Quantisation, noise and latency of the reports; the drives' torque response.
    pub sensing: Sensing,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Dir {
    ToHost,
    ToDrives,
}

/// Drives, faults and plant.
#[derive(Debug)]
pub struct EmulatedArm<T, A, const J: usize, const M: usize> {
    plant: Plant<T, A, J, M>,
    emus: [[OdriveEmu; M]; J],
    can_faults: [[Vec<CanFaultWindow, MAX_CAN_FAULTS>; M]; J],
    bus_faults: BusFaults,
    delayed: Vec<(Instant, Dir, RawFrame), MAX_DELAYED>,
    released_at: Option<Instant>,
    sensors: Sensors<T, J, M>,
    /// What each drive delivered over the last period, Nm (its Torque_Estimate).
    delivered_nm: [[f32; M]; J],
    /// What each drive estimates it delivered over the last period, Nm: what it delivered, or
    /// for one that hides its torque what its current loop made of its command (what a healthy
    /// drive delivers).
    estimate_nm: [[f32; M]; J],
    /// Frames the drives put on the bus.
    pub tx: BusMeter,
    /// Frames lost to the drop fault (both directions).
    pub dropped: u32,
    /// Frames delayed (both directions).
    pub delayed_count: u32,
}

impl<T: Real, A: Dynamics<T, J>, const J: usize, const M: usize> EmulatedArm<T, A, J, M> {
    /// The arm `plant` with drives as in `cfg`, all IDLE, brakes on.
    pub fn new(plant: Plant<T, A, J, M>, cfg: ArmConfig<J, M>) -> Self {
        Self {
            plant,
            emus: cfg.drives.map(|row| row.map(OdriveEmu::new)),
            can_faults: cfg.can_faults,
            bus_faults: cfg.bus_faults,
            delayed: Vec::new(),
            released_at: None,
            sensors: Sensors::new(cfg.sensing),
            delivered_nm: [[0.0; M]; J],
            estimate_nm: [[0.0; M]; J],
            tx: BusMeter::default(),
            dropped: 0,
            delayed_count: 0,
        }
    }

    /// The plant.
    pub fn plant(&self) -> &Plant<T, A, J, M> {
        &self.plant
    }

    /// The emulated drives.
    pub fn drives(&self) -> &[[OdriveEmu; M]; J] {
        &self.emus
    }

    /// When the brakes released (physics time zero), if they have.
    pub fn released_at(&self) -> Option<Instant> {
        self.released_at
    }

    /// Physics time at `now` (None before release): the same integer-microsecond clock the
    /// control cycle gives its law, since both start in the period of the first torque command.
    pub fn physics_time(&self, now: Instant) -> Option<Duration> {
        self.released_at.map(|r| now.saturating_since(r))
    }

    /// Physics time at `now`, s (0 before release).
    pub fn physics_s(&self, now: Instant) -> f64 {
        self.released_at
            .map_or(0.0, |r| now.saturating_since(r).as_secs_f64())
    }

    /// The fault drive j of joint i shows on the bus at `t_s` (what it reports aside).
    fn can_fault(&self, i: usize, j: usize, t_s: f64) -> Option<CanFault> {
        self.can_faults[i][j]
            .iter()
            .find(|w| w.fault != CanFault::HidesTorque && w.active_at(t_s))
            .map(|w| w.fault)
    }

    fn hides_torque(&self, i: usize, j: usize, t_s: f64) -> bool {
        self.can_faults[i][j]
            .iter()
            .any(|w| w.fault == CanFault::HidesTorque && w.active_at(t_s))
    }

    fn hold_or(&mut self, now: Instant, dir: Dir, f: RawFrame) -> Option<RawFrame> {
        match self.bus_faults.fate() {
            None => {
                self.dropped = self.dropped.wrapping_add(1);
                None
            }
            Some(d) if d > Duration::ZERO => {
                self.delayed_count = self.delayed_count.wrapping_add(1);
                if self.delayed.push((now + d, dir, f)).is_err() {
                    self.dropped = self.dropped.wrapping_add(1);
                }
                None
            }
            Some(_) => Some(f),
        }
    }

    /// Delivers a frame sent by the host at `now` (subject to the bus faults).
    pub fn receive(&mut self, now: Instant, frame: &RawFrame) {
        if let Some(f) = self.hold_or(now, Dir::ToDrives, *frame) {
            self.deliver(now, &f);
        }
    }

    fn deliver(&mut self, now: Instant, frame: &RawFrame) {
        // Every frame with a drive's node id feeds its watchdog; a remote request for a message
        // it emulates is answered; a frame it cannot decode does nothing else.
        let (node, _) = canproto::id::split(frame.id());
        // One parse serves both: a remote request is the parse's `RemoteRequest`.
        let (m, request) = match Message::parse(frame) {
            Ok((_, m)) => (Some(m), None),
            Err(DecodeError::RemoteRequest { cmd }) => (None, CmdId::from_raw(cmd)),
            Err(_) => (None, None),
        };
        let t = self.physics_s(now);
        for i in 0..J {
            for j in 0..M {
                if self.emus[i][j].node() != node || self.can_fault(i, j, t) == Some(CanFault::Gone)
                {
                    continue;
                }
                let Some(m) = &m else {
                    match request {
                        Some(c) => {
                            self.emus[i][j].request(now, c);
                        }
                        None => self.emus[i][j].feed(now),
                    }
                    continue;
                };
                self.emus[i][j].handle(now, m);
                if self.released_at.is_none()
                    && self.emus[i][j].state() == canproto::AxisState::ClosedLoopControl
                {
                    self.released_at = Some(now);
                }
            }
        }
    }

    /// Sends what the drives have due at `now`, and delayed frames that came due.
    pub fn emit(&mut self, now: Instant, bus: &mut impl Bus) {
        let mut k = 0;
        while k < self.delayed.len() {
            if self.delayed[k].0 <= now {
                let (_, dir, f) = self.delayed.swap_remove(k);
                match dir {
                    Dir::ToHost => self.send(bus, &f),
                    Dir::ToDrives => self.deliver(now, &f),
                }
            } else {
                k += 1;
            }
        }
        let t = self.physics_s(now);
        let state = self.sensors.measure(self.plant.state());
        let mut out: Vec<RawFrame, { 2 * MAX_DELAYED }> = Vec::new();
        for i in 0..J {
            for j in 0..M {
                // Each drive its own encoder: its own noise.
                let (q, qd) = self.sensors.report(&state, i);
                let (q, qd) = (q as f32, qd as f32);
                let fault = self.can_fault(i, j, t);
                let bits = match fault {
                    Some(CanFault::Reported { error_bits }) => error_bits,
                    _ => 0,
                };
                let x = crate::AxisInputs {
                    q_rad: q,
                    q_dot_rad_s: qd,
                    torque_nm: self.estimate_nm[i][j],
                    fault_bits: bits,
                    silent: fault == Some(CanFault::Gone),
                };
                self.emus[i][j].poll(now, &x, |f| {
                    let _ = out.push(f);
                });
            }
        }
        // By reference: moving the vector into its iterator copied all its capacity (1.5 KB).
        for f in &out {
            if let Some(f) = self.hold_or(now, Dir::ToHost, *f) {
                self.send(bus, &f);
            }
        }
    }

    fn send(&mut self, bus: &mut impl Bus, f: &RawFrame) {
        if bus.try_send(f).is_ok() {
            self.tx.count(f);
        }
    }

    /// Which joints' brakes are engaged: those with no drive in closed loop.
    pub fn brakes(&self) -> [bool; J] {
        self.emus.each_ref().map(|row| {
            !row.iter()
                .any(|d| d.state() == canproto::AxisState::ClosedLoopControl)
        })
    }

    /// Integrates one period of `dt_s` from `now` once a drive has first armed, each joint
    /// braked while none of its drives is armed; returns the torques the drives delivered.
    pub fn advance(&mut self, now: Instant, dt_s: T) -> Option<StepTorques<T, J, M>> {
        self.released_at?;
        let brakes = self.brakes();
        if brakes != self.plant.brakes() {
            self.plant.set_brakes(brakes);
        }
        let t = T::lit(self.physics_s(now));
        let cmd = self
            .emus
            .map(|row| row.map(|d| T::lit(f64::from(d.commanded_nm()))));
        let held = self.sensors.actuate(&cmd, dt_s);
        let out = self.plant.step(t, &held, dt_s);
        self.delivered_nm = out.drive_nm.map(|row| row.map(|x| x.to_f64() as f32));
        // Whether it hides its torque over the same period its torque was integrated over.
        let t_s = self.physics_s(now);
        for i in 0..J {
            for j in 0..M {
                self.estimate_nm[i][j] = if self.hides_torque(i, j, t_s) {
                    held[i][j].to_f64() as f32
                } else {
                    self.delivered_nm[i][j]
                };
            }
        }
        Some(out)
    }
}
