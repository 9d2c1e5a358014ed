//! The cycle state machine: start-up, running, safe stop.
//!
//! - **Starting**: every drive is put in torque control (errors cleared), again every `retry`,
//!   and left disarmed: an arm's brakes release when its drives arm (ODrive's mechanical brake),
//!   and nothing would hold it between the arming and the first torque. Once every drive is ready
//!   (heard, without error) and every joint's encoder reports, all are asked for CLOSED_LOOP and given the
//!   law's first command in the same period, the closed-loop request first, so the brakes
//!   release under torque. A drive then counts as in control until its heartbeat shows
//!   closed loop, for up to the heartbeat timeout (a heartbeat may predate the request); an
//!   error ends that at once. When the start-up timeout passes first, the cycle stops with
//!   [`CycleFault::StartupTimeout`] naming the drives that were not ready, none of them armed.
//! - **Running**: each period the law gets q, q_dot of every joint from the freshest encoder report
//!   of a healthy drive of that joint (failover is implicit: a stale, errored or silent drive is
//!   simply not a candidate; with none fresh, the last accepted report extrapolated, for up to
//!   `feedback_hold`), and every drive of joint i in control gets Set_Input_Torque v_i. A drive
//!   that stops being healthy leaves control (zero torque); when it is back on the bus it is
//!   asked to come back ([`Recovery`]) and is re-admitted after a settle time.
//! - **Holding**: the controlled stop (IEC 60204-1 category 1) after a joint's error left its
//!   prescribed bounds ([`OnOutside::Stop`]): for [`FunnelPolicy::hold`], every drive gets a
//!   bounded hold command on the position where the error left (the last command from inside as
//!   feedforward, PD on the position), then the cycle stops.
//! - **Stopped**: zero torque and Estop to every drive, once, then Estop again every `retry`,
//!   all as stop frames ([`Bus::try_send_stop`]: first in a transmit queue, nothing after them).
//!   Faults latch, the cycle's own and those the shell finds below it ([`Cycle::fail`]: the
//!   CAN controller, the MCU's reset); only a new [`Cycle`] restarts.

use canproto::{BusMeter, DriveCommand, DriveProtocol, NodeId, RawFrame};
use ctrl::{Fault, Real};
use seam::{Bus, Duration, Instant};

use crate::allocation::{Role, share};
use crate::drives::{DriveHealth, DriveState, FeedbackLimits};
use crate::isolation::{FailureKind, IsolationConfig, IsolationEvent, TorqueMonitor};
use crate::joint_check::{AbortReason, CheckEvent, JointCheckConfig, JointChecks};
use crate::law::{ControlLaw, LawOutput};

/// Faults of the cycle. Codes travel in logs and telemetry; they are explicit and never reused
/// (the controller's own faults are 32-33).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CycleFault {
    /// A period started later than the allowed lateness.
    TimingViolation {
        /// How late, us.
        late_us: u64,
    },
    /// Joint `joint` (0-based) has no fresh feedback from any healthy drive.
    NoFeedback {
        /// The joint.
        joint: usize,
    },
    /// These drives were not ready (heard, without error, their joint's encoder reporting) within
    /// the start-up timeout.
    StartupTimeout {
        /// Bit n set: node n was not ready.
        missing: u64,
    },
    /// The law returned a command that is not a finite `f32` (NaN, infinite, or beyond f32's
    /// range once rounded to the wire's type) for joint `joint` (0-based).
    NonFiniteCommand {
        /// The joint.
        joint: usize,
    },
    /// The controller latched a fault.
    Controller(Fault),
    /// The shell asked for the stop ([`Cycle::shutdown`]: a signal, the end of a run, an error
    /// in the shell). Not a fault of the arm or the drives.
    StopRequested,
    /// Joint `joint`'s (0-based) tracking error left its prescribed bounds.
    OutsideBounds {
        /// The joint.
        joint: usize,
    },
    /// The board's CAN controller went bus-off too often (`events` in all, the last of them
    /// past the limit): the bus cannot be trusted to carry the commands.
    CanBusOff {
        /// Bus-offs seen since start.
        events: u32,
    },
    /// The MCU started after a reset that does not allow control to start (a watchdog,
    /// a brown-out, a software reset): the drives stay stopped until a power-on or the pin.
    UnexpectedReset,
}

impl CycleFault {
    /// The wire code.
    pub const fn code(self) -> u8 {
        match self {
            Self::TimingViolation { .. } => 48,
            Self::NoFeedback { .. } => 49,
            Self::StartupTimeout { .. } => 50,
            Self::NonFiniteCommand { .. } => 51,
            Self::StopRequested => 52,
            Self::OutsideBounds { .. } => 53,
            Self::CanBusOff { .. } => 54,
            Self::UnexpectedReset => 55,
            Self::Controller(f) => f.code(),
        }
    }
}

impl core::fmt::Display for CycleFault {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            Self::TimingViolation { late_us } => {
                write!(f, "timing violation: period started {late_us} us late")
            }
            Self::NoFeedback { joint } => write!(
                f,
                "joint {}: no fresh feedback from any healthy drive",
                joint + 1
            ),
            Self::StartupTimeout { missing } => {
                let one = missing.count_ones() == 1;
                f.write_str(if one { "drive node" } else { "drive nodes" })?;
                for (k, n) in (0..64).filter(|n| missing >> n & 1 == 1).enumerate() {
                    write!(f, "{}{n}", if k == 0 { " " } else { ", " })?;
                }
                f.write_str(" not ready at start-up (a heartbeat without error, the joint's encoder reports)")
            }
            Self::NonFiniteCommand { joint } => write!(
                f,
                "joint {}: the law's command is not a finite f32; nothing of it was sent",
                joint + 1
            ),
            Self::Controller(c) => write!(f, "controller fault: {c}"),
            Self::StopRequested => f.write_str("stop requested by the shell"),
            Self::OutsideBounds { joint } => write!(
                f,
                "joint {}: the tracking error left its prescribed bounds",
                joint + 1
            ),
            Self::CanBusOff { events } => write!(
                f,
                "CAN bus-off too often ({events} since start): the bus cannot carry the commands"
            ),
            Self::UnexpectedReset => f.write_str(
                "restarted after a reset that does not allow control to start; the drives stay stopped until a power-on or the reset pin",
            ),
        }
    }
}

/// Where the cycle is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    /// Bringing the drives to torque mode, disarmed, until every one is ready; since the given
    /// time.
    Starting {
        /// When start-up began.
        since: Instant,
    },
    /// Controlling, since the given time (t = 0 of the law).
    Running {
        /// Start of control.
        t0: Instant,
    },
    /// The controlled stop after `fault`, since the given time.
    Holding {
        /// When the hold began.
        since: Instant,
        /// Why.
        fault: CycleFault,
    },
    /// Safe stop after a fault.
    Stopped(CycleFault),
}

impl Phase {
    /// The fault that ended control, if it has ended (holding or stopped).
    pub const fn fault(&self) -> Option<CycleFault> {
        match *self {
            Self::Holding { fault, .. } | Self::Stopped(fault) => Some(fault),
            _ => None,
        }
    }
}

/// What the cycle does when a joint's error leaves its prescribed bounds (the law reports it,
/// [`LawOutput::outside`]). The paper's V1 is no barrier (docs/EQUATIONS.md, E3): its law stays
/// finite outside, and nothing in it brings the error back.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OnOutside {
    /// Latch [`CycleFault::OutsideBounds`] and make the controlled stop ([`Phase::Holding`]).
    Stop,
    /// Ask the law to re-initialise that joint's funnel around the present error
    /// ([`ControlLaw::reinit_funnel`]), count it and go on; stop as for `Stop` if it cannot.
    Reinit,
    /// Count the periods outside and go on: for comparing controllers, never for an arm.
    Continue,
}

/// The cycle's policy for an error outside the bounds, and its controlled stop.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FunnelPolicy<const J: usize> {
    /// What to do.
    pub on_outside: OnOutside,
    /// How long the controlled stop holds before zero torque and Estop (zero: at once).
    pub hold: Duration,
    /// Hold stiffness of each drive of joint i, Nm/rad, on the position where the error left.
    pub hold_kp_nm_rad: [f32; J],
    /// Hold damping of each drive of joint i, Nm s/rad.
    pub hold_kd_nm_s_rad: [f32; J],
}

/// Timing and topology of the cycle for `J` joints with `M` drives each.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CycleConfig<const J: usize, const M: usize> {
    /// Node id of drive j of joint i.
    pub nodes: [[NodeId; M]; J],
    /// Encoder reports older than this are not used.
    pub encoder_max_age: Duration,
    /// A drive with no heartbeat for this long is silent.
    pub heartbeat_timeout: Duration,
    /// Start-up must finish within this.
    pub startup_timeout: Duration,
    /// A period starting later than this latches a timing fault.
    pub max_lateness: Duration,
    /// Interval of start-up requests and of Estop repeats while stopped.
    pub retry: Duration,
    /// Torque limit of drive j of joint i, Nm (> 0, finite): the same number the drive is
    /// configured with. Every command is clamped to it before it is sent.
    pub torque_limit_nm: [[f32; M]; J],
    /// What joint i's encoders can plausibly report.
    pub feedback: [FeedbackLimits; J],
    /// What happens when a joint's error leaves its bounds.
    pub funnel: FunnelPolicy<J>,
    /// How long a joint may run on its last accepted encoder report, extrapolated with its
    /// velocity, when no fresh one has come (lost frames), before the cycle stops with
    /// `NoFeedback`; at least `encoder_max_age`.
    pub feedback_hold: Duration,
    /// How old a drive's measurement already is when its report is sent (CAN Simple carries no
    /// timestamp): added to the time since a report was received wherever the cycle judges its
    /// age (`encoder_max_age`, `feedback_hold`) and extrapolates it.
    pub encoder_latency: Duration,
    /// Re-admission of a drive that left control.
    pub recovery: Recovery,
    /// Which drive failed, from its Get_Torques reports ([`crate::isolation`]).
    pub isolation: IsolationConfig,
    /// Which drive failed when its reports hide it ([`crate::joint_check`]).
    pub joint_check: JointCheckConfig<J>,
}

/// Re-admission of a drive that was dropped (it reported an error, left closed loop or went
/// silent) and comes back.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Recovery {
    /// Recovery requests (Clear_Errors, torque mode, closed loop) sent to a dropped drive that
    /// is on the bus but not in closed loop, the first at once and each next one after twice the
    /// wait of the one before, starting at `retry` (a drive with a persistent fault is asked
    /// less and less often); 0: never.
    pub max_attempts: u8,
    /// How long a drive must be healthy (closed loop, no error, heartbeats on time) before it
    /// is used again.
    pub settle: Duration,
}

/// What one period did; `T` is the law's scalar.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CycleReport<T, const J: usize, const M: usize> {
    /// Phase after the period.
    pub phase: Phase,
    /// The law's command of each joint this period, rounded to the wire's f32 (None: nothing
    /// sent): what every drive of the joint gets in the paper's allocation (\[15\]).
    pub command_nm: Option<[f32; J]>,
    /// What drive j of joint i was sent, Nm, within its limit: the law's command, zero out of
    /// control, or its part of the joint's share ([`crate::allocation`]).
    pub drive_command_nm: Option<[[f32; M]; J]>,
    /// Joints whose command exceeded a drive's limit this period (and was clamped).
    pub saturated: [bool; J],
    /// Feedback used: (drive index, q, q_dot) per joint, when running.
    pub feedback: [Option<(usize, f32, f32)>; J],
    /// The law's output, when it ran.
    pub law: Option<LawOutput<T, J>>,
    /// Health of every drive at the end of the period.
    pub health: [[DriveHealth; M]; J],
    /// The first joint whose error was outside its bounds this period, if any.
    pub outside: Option<usize>,
    /// What this period changed in drive j of joint i's isolation: its Get_Torques report
    /// through its monitor, or the joint check's verdict.
    pub isolation: [[Option<IsolationEvent>; M]; J],
    /// What this period changed in joint i's check ([`crate::joint_check`]).
    pub checks: [Option<CheckEvent>; J],
}

impl<T, const J: usize, const M: usize> CycleReport<T, J, M> {
    /// A period that did nothing yet, in `phase`: every drive silent, no law, no events.
    pub const fn new(phase: Phase) -> Self {
        Self {
            phase,
            command_nm: None,
            drive_command_nm: None,
            saturated: [false; J],
            feedback: [None; J],
            law: None,
            health: [[DriveHealth::Silent; M]; J],
            outside: None,
            isolation: [[None; M]; J],
            checks: [None; J],
        }
    }
}

/// The control cycle.
#[derive(Debug)]
pub struct Cycle<P, const J: usize, const M: usize> {
    cfg: CycleConfig<J, M>,
    proto: P,
    drives: [[DriveState; M]; J],
    phase: Phase,
    last_retry: Option<Instant>,
    /// The law has been given the command limits (`ControlLaw::set_command_limits`).
    limits_given: bool,
    /// Frames sent by the cycle.
    pub tx: BusMeter,
    /// Frames received and decoded.
    pub rx: BusMeter,
    /// Frames that failed to decode (wrong length, unknown command).
    pub rejected: u32,
    /// Valid frames from nodes that are not ours.
    pub unknown_node: u32,
    /// Frames the bus would not take.
    pub tx_failed: u32,
    /// Periods in which joint i's command exceeded a drive's limit and was clamped.
    pub saturated_periods: [u32; J],
    /// Periods in which joint i's error was outside its bounds.
    pub outside_periods: [u32; J],
    /// Re-initialisations of joint i's funnel ([`OnOutside::Reinit`]).
    pub funnel_reinits: [u32; J],
    /// Periods in which joint i ran on an extrapolated, not fresh, encoder report.
    pub stale_feedback_periods: [u32; J],
    /// The last command of each joint sent while every error was inside, Nm: the feedforward
    /// of the controlled stop.
    last_inside_nm: [f32; J],
    /// The position the controlled stop holds, rad.
    hold_q_rad: [f32; J],
    /// Each drive's torque monitor, and the time of the Get_Torques report it saw last.
    monitors: [[(TorqueMonitor, Option<Instant>); M]; J],
    /// Each drive's commands as sent over the last [`RESPONSE_PERIODS`] periods, the newest at
    /// `recent_at`, Nm.
    recent_command_nm: [[[f32; RESPONSE_PERIODS]; M]; J],
    recent_at: usize,
    /// Each drive's place in its joint's share (re-allocation only).
    share: [[Share; M]; J],
    /// The joint checks: triggers, excitation, the drives they isolated.
    pub checks: JointChecks<J, M>,
    /// When each drive was sent IDLE on its flag ([`IsolationConfig::idle_hold`]).
    idled_at: [[Option<Instant>; M]; J],
    /// Joint i and drive j of each node id, as i M + j (u16::MAX: none): a frame finds its drive
    /// in one load, not a search of every drive (about 12 instructions a frame on the M4F, seven
    /// frames in the worst period).
    slot_of_node: [u16; 64],
}

/// A drive's place in its joint's share.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Share {
    /// At its full weight.
    Full,
    /// Entering since then: its weight ramps over the transfer time.
    Entering(Instant),
    /// Isolated or out of control.
    Out,
}

/// Periods over which a drive's torque may still be following the cycle's commands: ODrive's
/// current loop at its default 1000 rad/s bandwidth (95 % after 3 ms), the report's estimate a
/// period behind its target, and, where frames are lost or late, a setpoint that trails the
/// cycle and a report that arrives late (`scenarios/soak-lossy.toml`: 2 % of frames lost, 2 %
/// delayed 2 ms; with 4 periods, 10 single-report flags in 30 simulated minutes without a fault).
pub const RESPONSE_PERIODS: usize = 8;

impl<P: DriveProtocol, const J: usize, const M: usize> Cycle<P, J, M> {
    /// A cycle that starts bringing the drives up at `now`.
    pub fn new(cfg: CycleConfig<J, M>, proto: P, now: Instant) -> Self {
        // The first drive of a node id wins, as the search it replaces found it.
        let mut slot_of_node = [u16::MAX; 64];
        for (i, row) in cfg.nodes.iter().enumerate().rev() {
            for (j, n) in row.iter().enumerate().rev() {
                if let Some(s) = slot_of_node.get_mut(usize::from(n.as_raw())) {
                    *s = u16::try_from(i * M + j).unwrap_or(u16::MAX);
                }
            }
        }
        Self {
            slot_of_node,
            drives: cfg.nodes.map(|row| row.map(DriveState::new)),
            cfg,
            proto,
            phase: Phase::Starting { since: now },
            last_retry: None,
            limits_given: false,
            tx: BusMeter::default(),
            rx: BusMeter::default(),
            rejected: 0,
            unknown_node: 0,
            tx_failed: 0,
            saturated_periods: [0; J],
            outside_periods: [0; J],
            funnel_reinits: [0; J],
            stale_feedback_periods: [0; J],
            last_inside_nm: [0.0; J],
            hold_q_rad: [0.0; J],
            monitors: [[(TorqueMonitor::new(), None); M]; J],
            recent_command_nm: [[[0.0; RESPONSE_PERIODS]; M]; J],
            recent_at: 0,
            share: [[Share::Full; M]; J],
            checks: JointChecks::new(&cfg.joint_check),
            idled_at: [[None; M]; J],
        }
    }

    /// What each drive looks like, if its torque monitor or its joint's check has flagged it.
    pub fn flagged(&self) -> [[Option<FailureKind>; M]; J] {
        core::array::from_fn(|i| core::array::from_fn(|j| self.flagged_at(i, j)))
    }

    fn flagged_at(&self, i: usize, j: usize) -> Option<FailureKind> {
        self.monitors[i][j]
            .0
            .flagged()
            .or_else(|| self.checks.flagged(i, j))
    }

    /// The phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// The per-drive state.
    pub fn drives(&self) -> &[[DriveState; M]; J] {
        &self.drives
    }

    fn since(&self) -> Instant {
        match self.phase {
            Phase::Starting { since } => since,
            Phase::Running { t0 } => t0,
            Phase::Holding { .. } | Phase::Stopped(_) => Instant::ZERO,
        }
    }

    fn send(&mut self, bus: &mut impl Bus, node: NodeId, cmd: DriveCommand) {
        let f = self.proto.encode(node, cmd);
        // Once stopped, every frame is a frame of the stop: it goes first in a transmit queue.
        let sent = if matches!(self.phase, Phase::Stopped(_)) {
            bus.try_send_stop(&f)
        } else {
            bus.try_send(&f)
        };
        match sent {
            Ok(()) => self.tx.count(&f),
            Err(_) => self.tx_failed = self.tx_failed.wrapping_add(1),
        }
    }

    fn send_all(&mut self, bus: &mut impl Bus, cmd: impl Fn(usize, usize) -> DriveCommand) {
        for i in 0..J {
            for j in 0..M {
                let node = self.cfg.nodes[i][j];
                self.send(bus, node, cmd(i, j));
            }
        }
    }

    fn receive(&mut self, now: Instant, frame: &RawFrame) {
        let Ok((node, event)) = self.proto.decode(frame) else {
            self.rejected = self.rejected.wrapping_add(1);
            return;
        };
        self.rx.count(frame);
        let k = self
            .slot_of_node
            .get(usize::from(node.as_raw()))
            .map_or(usize::MAX, |&k| usize::from(k));
        let (i, j) = (k / M.max(1), k % M.max(1));
        let found = self.drives.get_mut(i).and_then(|row| row.get_mut(j));
        match (found, self.cfg.feedback.get(i)) {
            (Some(d), Some(limits)) => d.apply(now, event, limits),
            _ if matches!(event, canproto::DriveEvent::HostCommand) => {}
            _ => self.unknown_node = self.unknown_node.wrapping_add(1),
        }
    }

    fn stop(&mut self, bus: &mut impl Bus, now: Instant, fault: CycleFault) {
        if fault == CycleFault::StopRequested {
            log::info!("cycle stopped: {fault}; zero torque and Estop to every drive");
        } else {
            log::error!("cycle stopped: {fault}; zero torque and Estop to every drive");
        }
        self.phase = Phase::Stopped(fault);
        self.send_all(bus, |_, _| DriveCommand::Torque(0.0));
        self.send_all(bus, |_, _| DriveCommand::Estop);
        self.last_retry = Some(now);
    }

    /// The safe stop on the shell's request (a signal, the end of a run, an error): zero torque
    /// and Estop to every drive, as for a fault, unless the cycle has stopped already (then
    /// it has sent them). Returns how many frames it queued.
    pub fn shutdown(&mut self, bus: &mut impl Bus, now: Instant) -> u64 {
        self.fail(bus, now, CycleFault::StopRequested)
    }

    /// A fault the shell found below the cycle (the CAN controller, the MCU's reset): latched and
    /// stopped as the cycle's own, unless the cycle has stopped already. Returns how many frames
    /// it queued.
    pub fn fail(&mut self, bus: &mut impl Bus, now: Instant, fault: CycleFault) -> u64 {
        if matches!(self.phase, Phase::Stopped(_)) {
            return 0;
        }
        let before = self.tx.frames();
        self.stop(bus, now, fault);
        self.tx.frames() - before
    }

    fn retry_due(&self, now: Instant) -> bool {
        self.last_retry
            .is_none_or(|t| now.saturating_since(t) >= self.cfg.retry)
    }

    /// Runs one period at `now`, which started `lateness` after its deadline.
    pub fn poll<L: ControlLaw<J> + ?Sized>(
        &mut self,
        now: Instant,
        lateness: Duration,
        bus: &mut impl Bus,
        law: &mut L,
    ) -> CycleReport<L::Scalar, J, M> {
        let mut report = CycleReport::new(self.phase);
        self.poll_into(now, lateness, bus, law, &mut report);
        report
    }

    /// [`Cycle::poll`], writing the period's report over `report` in place: the MCU's shell
    /// calls this, since returning the report copied its 200-odd bytes inside the period (about
    /// 220 instructions on the M4F).
    pub fn poll_into<L: ControlLaw<J> + ?Sized>(
        &mut self,
        now: Instant,
        lateness: Duration,
        bus: &mut impl Bus,
        law: &mut L,
        report: &mut CycleReport<L::Scalar, J, M>,
    ) {
        while let Some(f) = bus.try_recv() {
            self.receive(now, &f);
        }
        let since = self.since();
        let timeout = self.cfg.heartbeat_timeout;
        // By index, not `self.drives.map`: that copies every DriveState first (about 80
        // instructions a period on the M4F).
        for (row, h) in self.drives.iter().zip(&mut report.health) {
            for (d, h) in row.iter().zip(h) {
                *h = d.health(now, since, timeout);
            }
        }
        if matches!(self.phase, Phase::Running { .. } | Phase::Holding { .. }) {
            self.admit(now, bus, &mut report.health);
        }
        // Field by field: a struct written whole is built on the stack and copied.
        report.phase = self.phase;
        report.command_nm = None;
        report.drive_command_nm = None;
        report.saturated = [false; J];
        report.feedback = [None; J];
        report.law = None;
        report.outside = None;
        report.isolation = [[None; M]; J];
        report.checks = [None; J];

        if lateness > self.cfg.max_lateness && !matches!(self.phase, Phase::Stopped(_)) {
            self.stop(
                bus,
                now,
                CycleFault::TimingViolation {
                    late_us: lateness.as_micros(),
                },
            );
        }
        match self.phase {
            Phase::Starting { since } => {
                // Every drive heard lately without error, and every joint with a fresh encoder
                // report for the law's first period.
                let age = self.cfg.encoder_max_age;
                let mut not_ready = 0u64;
                for (row, h) in self.drives.iter().zip(&report.health) {
                    let fed = row.iter().any(|d| d.fresh_encoder(now, age).is_some());
                    for (d, h) in row.iter().zip(h) {
                        if !(fed && matches!(h, DriveHealth::Idle | DriveHealth::Ok)) {
                            not_ready |= 1 << d.node.as_raw();
                        }
                    }
                }
                let ready = not_ready == 0 && self.last_retry.is_some_and(|t| t < now);
                // The law learns its limits in a start-up period, which runs no law: the period
                // in which control starts is the longest on the MCU already.
                if !self.limits_given {
                    self.limits_given = true;
                    law.set_command_limits(
                        self.cfg
                            .torque_limit_nm
                            .map(|d| d.iter().fold(f32::INFINITY, |m, l| m.min(*l))),
                    );
                }
                if ready {
                    // No arguments: this runs inside the control period, and formatting one
                    // costs a few hundred instructions on the MCU.
                    log::info!("every drive ready; closed loop requested, control starts");
                    // Closed loop, then the first command in this period: the brakes release
                    // under the law's torque, not under none.
                    self.send_all(bus, |_, _| DriveCommand::Enable);
                    for (row, h) in self.drives.iter_mut().zip(&mut report.health) {
                        for (d, h) in row.iter_mut().zip(h) {
                            if *h == DriveHealth::Idle {
                                d.arming_since = Some(now);
                                *h = DriveHealth::Ok;
                            }
                        }
                    }
                    self.phase = Phase::Running { t0: now };
                    self.run_period(now, bus, law, report);
                } else if now.saturating_since(since) > self.cfg.startup_timeout {
                    let missing = not_ready;
                    self.stop(bus, now, CycleFault::StartupTimeout { missing });
                } else if self.retry_due(now) {
                    // Every drive, ready or not: the requests also feed the watchdog of a drive
                    // that is in closed loop already (armed by someone else).
                    self.last_retry = Some(now);
                    for i in 0..J {
                        for j in 0..M {
                            let d = self.drives[i][j];
                            if d.error_bits != 0 {
                                self.send(bus, d.node, DriveCommand::ClearErrors);
                            }
                            self.send(bus, d.node, DriveCommand::TorqueMode);
                        }
                    }
                }
            }
            Phase::Running { .. } => self.run_period(now, bus, law, report),
            Phase::Holding { .. } => self.hold_period(now, bus, report),
            Phase::Stopped(_) => {
                if self.retry_due(now) {
                    self.last_retry = Some(now);
                    self.send_all(bus, |_, _| DriveCommand::Estop);
                }
            }
        }
        report.phase = self.phase;
    }

    /// Drops drives that stopped being healthy from control, asks dropped drives that are on the
    /// bus to come back (Clear_Errors, torque mode, closed loop; [`Recovery::max_attempts`]),
    /// and re-admits a drive once it has been healthy for `recovery.settle` (until then its
    /// health reads [`DriveHealth::Settling`]).
    fn admit(&mut self, now: Instant, bus: &mut impl Bus, health: &mut [[DriveHealth; M]; J]) {
        let rec = self.cfg.recovery;
        let retry_us = self.cfg.retry.as_micros();
        for i in 0..J {
            for j in 0..M {
                let h = health[i][j];
                let d = &mut self.drives[i][j];
                if d.admitted {
                    if h != DriveHealth::Ok {
                        d.admitted = false;
                        d.ok_since = None;
                        d.recovery_attempts = 0;
                        d.recovery_at = None;
                        log::warn!("a drive left control: its feedback and commands are not used");
                    }
                    continue;
                }
                // An idled drive waits out its hold before the recovery path re-arms it.
                if let Some(at) = self.idled_at[i][j]
                    && now.saturating_since(at) < self.cfg.isolation.idle_hold.unwrap_or_default()
                {
                    continue;
                }
                if h == DriveHealth::Ok {
                    let since = *d.ok_since.get_or_insert(now);
                    if now.saturating_since(since) >= rec.settle {
                        d.admitted = true;
                        d.ok_since = None;
                        log::info!("a drive is back in control");
                        // Back from IDLE: a trial, its monitor from scratch.
                        if self.idled_at[i][j].take().is_some() {
                            self.monitors[i][j] = (TorqueMonitor::new(), None);
                            self.checks.forget(i, j);
                        }
                    } else {
                        health[i][j] = DriveHealth::Settling;
                    }
                    continue;
                }
                d.ok_since = None;
                // 0, retry, 2 retry, 4 retry, ... after the previous request.
                let shift = d.recovery_attempts.saturating_sub(1).min(16);
                let wait = Duration::from_micros(retry_us << shift);
                let due = d
                    .recovery_at
                    .is_none_or(|at| now.saturating_since(at) >= wait);
                let out = matches!(h, DriveHealth::Errored | DriveHealth::Idle);
                if out && due && d.recovery_attempts < rec.max_attempts {
                    d.recovery_attempts += 1;
                    d.recovery_at = Some(now);
                    let (node, errored) = (d.node, d.error_bits != 0);
                    if errored {
                        self.send(bus, node, DriveCommand::ClearErrors);
                    }
                    self.send(bus, node, DriveCommand::TorqueMode);
                    self.send(bus, node, DriveCommand::Enable);
                }
            }
        }
    }

    /// q and q_dot of every joint from the freshest encoder report of a healthy drive; when
    /// none is fresh (lost frames), the freshest accepted one no older than `feedback_hold`,
    /// extrapolated with its velocity, and counted. `Err` names the first joint with neither.
    fn feedback<T>(
        &mut self,
        now: Instant,
        report: &mut CycleReport<T, J, M>,
    ) -> Result<([f32; J], [f32; J]), usize> {
        let mut q = [0.0f32; J];
        let mut qd = [0.0f32; J];
        let latency_us = self.cfg.encoder_latency.as_micros();
        let hold_us = self.cfg.feedback_hold.as_micros();
        for i in 0..J {
            // The age of the measurement: since it was received, plus the drive's latency.
            let best = (0..M)
                .filter(|&j| report.health[i][j] == DriveHealth::Ok)
                .filter_map(|j| {
                    let (age_us, p, v) = self.drives[i][j].measured(now, latency_us)?;
                    (age_us <= hold_us).then_some((j, age_us, p, v))
                })
                // The youngest; among equals the last drive, as before the latency was counted.
                .max_by_key(|(_, age_us, _, _)| core::cmp::Reverse(*age_us));
            let (j, age_us, p, v) = best.ok_or(i)?;
            let p = if age_us > self.cfg.encoder_max_age.as_micros() {
                self.stale_feedback_periods[i] = self.stale_feedback_periods[i].saturating_add(1);
                // Whole microseconds through u32: one hardware conversion on the M4F.
                let age_us = u32::try_from(age_us).unwrap_or(u32::MAX);
                p + v * (age_us as f32 * 1e-6)
            } else {
                p
            };
            q[i] = p;
            qd[i] = v;
            report.feedback[i] = Some((j, p, v));
        }
        Ok((q, qd))
    }

    fn run_period<L: ControlLaw<J> + ?Sized>(
        &mut self,
        now: Instant,
        bus: &mut impl Bus,
        law: &mut L,
        report: &mut CycleReport<L::Scalar, J, M>,
    ) {
        let Phase::Running { t0 } = self.phase else {
            return;
        };
        let (q, qd) = match self.feedback(now, report) {
            Ok(f) => f,
            Err(joint) => return self.stop(bus, now, CycleFault::NoFeedback { joint }),
        };
        let t = now.saturating_since(t0);
        let out = law.step(t, &q, &qd);
        report.law = Some(out);
        if let Some(f) = out.fault {
            self.stop(bus, now, CycleFault::Controller(f));
            return;
        }
        // The envelope, on the f32 that goes on the wire: a value that was finite in f64 may
        // overflow f32 (no unchecked narrowing), and NaN or infinity never reach a drive.
        let command_nm = out.command_nm.map(Real::round_to_f32);
        if let Some(joint) = command_nm.iter().position(|c| !c.is_finite()) {
            self.stop(bus, now, CycleFault::NonFiniteCommand { joint });
            return;
        }
        match out.outside {
            None => self.last_inside_nm = command_nm,
            Some(joint) => {
                report.outside = Some(joint);
                self.outside_periods[joint] = self.outside_periods[joint].saturating_add(1);
                match self.cfg.funnel.on_outside {
                    OnOutside::Continue => {}
                    OnOutside::Reinit if law.reinit_funnel(joint) => {
                        self.funnel_reinits[joint] = self.funnel_reinits[joint].saturating_add(1);
                        log::warn!("a tracking error left its bounds; its funnel re-initialised");
                    }
                    OnOutside::Reinit | OnOutside::Stop => {
                        log::error!("a tracking error left its bounds; controlled stop");
                        let fault = CycleFault::OutsideBounds { joint };
                        self.hold_q_rad = q;
                        if self.cfg.funnel.hold == Duration::ZERO {
                            self.stop(bus, now, fault);
                        } else {
                            self.phase = Phase::Holding { since: now, fault };
                            self.send_hold(bus, &q, &qd, report);
                        }
                        return;
                    }
                }
            }
        }
        // The monitors before the commands: a drive this period's report flags is isolated in
        // this period. From the second period: the first has no commands before it.
        if t > Duration::ZERO {
            self.monitor(report);
        }
        if self.cfg.isolation.reallocate && self.cfg.isolation.idle_hold.is_some() {
            self.idle_flagged(now, bus, report);
        }
        let mut cmd = self.drive_commands(now, &command_nm);
        if self.cfg.joint_check.enabled {
            // With room for the excitation under its limit: a clamped part would not cancel.
            let jc = &self.cfg.joint_check;
            let limits = &self.cfg.torque_limit_nm;
            let (drives, monitors, health) = (&self.drives, &self.monitors, &report.health);
            let usable = |i: usize, j: usize| {
                if !(drives[i][j].admitted && health[i][j] == DriveHealth::Ok) {
                    Err(AbortReason::LeftControl)
                } else if monitors[i][j].0.flagged().is_some() {
                    Err(AbortReason::Flagged)
                } else if cmd[i][j].abs() + jc.excitation_nm[i] <= limits[i][j] {
                    Ok(())
                } else {
                    // A NaN command too.
                    Err(AbortReason::NoRoom)
                }
            };
            let exc = self.checks.period(
                jc,
                &out.error_rad,
                &qd,
                &usable,
                &mut report.checks,
                &mut report.isolation,
            );
            if let Some(x) = exc {
                cmd[x.joint][x.plus] += x.nm;
                cmd[x.joint][x.minus] -= x.nm;
            }
            // A drive the check named this period goes IDLE now, like one its monitor flagged
            // (its share moves from the next period: the commands were made before the verdict).
            if self.cfg.isolation.reallocate && self.cfg.isolation.idle_hold.is_some() {
                self.idle_flagged(now, bus, report);
                for (c, row) in cmd.iter_mut().zip(&self.idled_at) {
                    for (c, at) in c.iter_mut().zip(row) {
                        if *at == Some(now) {
                            *c = 0.0;
                        }
                    }
                }
            }
        }
        let limits = self.cfg.torque_limit_nm;
        for i in 0..J {
            let over = (0..M).any(|j| cmd[i][j].abs() > limits[i][j]);
            report.saturated[i] = over;
            if over {
                self.saturated_periods[i] = self.saturated_periods[i].saturating_add(1);
            }
        }
        let sent = self.send_torques(bus, &cmd);
        report.command_nm = Some(command_nm);
        report.drive_command_nm = Some(sent);
        self.recent_at = (self.recent_at + 1) % RESPONSE_PERIODS;
        for (r, c) in self.recent_command_nm.iter_mut().zip(&sent) {
            for (r, c) in r.iter_mut().zip(c) {
                r[self.recent_at] = *c;
            }
        }
    }

    /// Sends IDLE to every drive in control that its monitor or its joint's check flagged this
    /// period, and takes it out of control at once, so that its share moves in this period.
    fn idle_flagged<T>(
        &mut self,
        now: Instant,
        bus: &mut impl Bus,
        report: &mut CycleReport<T, J, M>,
    ) {
        for i in 0..J {
            for j in 0..M {
                let flagged = matches!(report.isolation[i][j], Some(IsolationEvent::Flagged(_)));
                if !(flagged && self.drives[i][j].admitted) {
                    continue;
                }
                let node = self.drives[i][j].node;
                self.send(bus, node, DriveCommand::Disable);
                let d = &mut self.drives[i][j];
                d.admitted = false;
                d.ok_since = None;
                d.closed_loop = false;
                d.arming_since = None;
                d.recovery_at = None;
                self.idled_at[i][j] = Some(now);
                report.health[i][j] = DriveHealth::Idle;
                log::warn!("a flagged drive is sent IDLE");
            }
        }
    }

    /// Each new Get_Torques report of a drive in control through its monitor. The report's
    /// target is the setpoint the drive took (a command sent before, within its limit), and its
    /// estimate what it delivered since, behind it by the drive's response: the departure is
    /// measured from the range of the drive's commands over [`RESPONSE_PERIODS`].
    fn monitor<T>(&mut self, report: &mut CycleReport<T, J, M>) {
        let cfg = &self.cfg.isolation;
        for i in 0..J {
            for j in 0..M {
                let d = &self.drives[i][j];
                let Some((at, target_nm, estimate_nm)) = d.torques else {
                    continue;
                };
                let (m, seen) = &mut self.monitors[i][j];
                if *seen == Some(at) || !d.admitted || report.health[i][j] != DriveHealth::Ok {
                    continue;
                }
                *seen = Some(at);
                // By comparison: `f32::min` is a call on the M4F.
                let recent = &self.recent_command_nm[i][j];
                let lo_hi = recent.iter().fold((recent[0], recent[0]), |(l, h), &c| {
                    (if c < l { c } else { l }, if c > h { c } else { h })
                });
                report.isolation[i][j] = m.report(cfg, target_nm, estimate_nm, lo_hi);
                if matches!(report.isolation[i][j], Some(IsolationEvent::Flagged(_))) {
                    self.checks.forget(i, j);
                }
            }
        }
    }

    /// What each drive is sent before its limit: the paper's allocation (\[15\]: the joint's
    /// command to every drive in control, zero to the others), or, re-allocating, the joint's
    /// share over the drives that follow their commands ([`crate::allocation`]).
    fn drive_commands(&mut self, now: Instant, command_nm: &[f32; J]) -> [[f32; M]; J] {
        let mut cmd = self.paper_allocation(command_nm);
        let iso = &self.cfg.isolation;
        if !iso.reallocate {
            return cmd;
        }
        // Whole microseconds through u32: one hardware conversion on the M4F.
        let transfer_us = u32::try_from(iso.transfer.as_micros()).unwrap_or(u32::MAX);
        for i in 0..J {
            let mut roles = [Role::Out; M];
            for (j, role) in roles.iter_mut().enumerate() {
                let d = &self.drives[i][j];
                let slot = &mut self.share[i][j];
                *role = if !d.admitted {
                    *slot = Share::Out;
                    Role::Out
                } else if self.monitors[i][j].0.flagged().is_some() {
                    *slot = Share::Out;
                    Role::Isolated {
                        delivers_nm: d.torques.map_or(0.0, |(_, _, e)| e),
                    }
                } else if self.checks.flagged(i, j).is_some() {
                    // Its estimate says it follows: what it delivers is unknown, counted as
                    // none (the law's h_hat takes the rest, as in the paper).
                    *slot = Share::Out;
                    Role::Isolated { delivers_nm: 0.0 }
                } else {
                    if *slot == Share::Out {
                        *slot = Share::Entering(now);
                    }
                    // Exactly 1 at full weight: with every drive there, the share is the
                    // paper's command to the bit.
                    let mut weight = 1.0;
                    if let Share::Entering(since) = *slot {
                        let age = now.saturating_since(since).as_micros();
                        let age_us = u32::try_from(age).unwrap_or(u32::MAX);
                        if age_us >= transfer_us {
                            *slot = Share::Full;
                        } else {
                            weight = age_us as f32 / transfer_us as f32;
                        }
                    }
                    Role::InUse { weight }
                };
            }
            // With no drive left to carry the joint, the paper's allocation stays.
            share(command_nm[i], &roles, iso.probe_nm, &mut cmd[i]);
        }
        cmd
    }

    /// The paper's allocation (\[15\]): joint i's command to every drive of it in control, zero
    /// to the others (a drive out of control feeds its watchdog and delivers nothing).
    fn paper_allocation(&self, command_nm: &[f32; J]) -> [[f32; M]; J] {
        core::array::from_fn(|i| {
            core::array::from_fn(|j| {
                if self.drives[i][j].admitted {
                    command_nm[i]
                } else {
                    0.0
                }
            })
        })
    }

    /// One period of the controlled stop: the hold command until the hold time is over, then
    /// the stop. Without feedback it stops at once.
    fn hold_period<T>(
        &mut self,
        now: Instant,
        bus: &mut impl Bus,
        report: &mut CycleReport<T, J, M>,
    ) {
        let Phase::Holding { since, fault } = self.phase else {
            return;
        };
        if now.saturating_since(since) >= self.cfg.funnel.hold {
            return self.stop(bus, now, fault);
        }
        match self.feedback(now, report) {
            Ok((q, qd)) => self.send_hold(bus, &q, &qd, report),
            Err(_) => self.stop(bus, now, fault),
        }
    }

    /// The hold command of every drive: the last command from inside the bounds (which held the
    /// arm against gravity and the faults a period before) plus PD on the held position, clamped
    /// to each drive's limit. Bounded by construction: every term is finite and the sum is
    /// clamped.
    fn send_hold<T>(
        &mut self,
        bus: &mut impl Bus,
        q: &[f32; J],
        qd: &[f32; J],
        report: &mut CycleReport<T, J, M>,
    ) {
        let p = self.cfg.funnel;
        let cmd: [f32; J] = core::array::from_fn(|i| {
            let c = self.last_inside_nm[i]
                - p.hold_kp_nm_rad[i] * (q[i] - self.hold_q_rad[i])
                - p.hold_kd_nm_s_rad[i] * qd[i];
            if c.is_finite() { c } else { 0.0 }
        });
        let per_drive = self.paper_allocation(&cmd);
        report.drive_command_nm = Some(self.send_torques(bus, &per_drive));
        report.command_nm = Some(cmd);
    }

    /// `command_nm[i][j]` to drive j of joint i, clamped to its limit: the one path every torque
    /// takes to a drive; returns what was sent. A law's non-finite command has stopped the cycle
    /// before it gets here, and the allocation keeps its shares finite; should anything else be
    /// NaN or infinite, the drive gets zero, never the number (NaN passes a clamp by
    /// comparisons).
    fn send_torques(&mut self, bus: &mut impl Bus, command_nm: &[[f32; M]; J]) -> [[f32; M]; J] {
        let limits = self.cfg.torque_limit_nm;
        let sent: [[f32; M]; J] = core::array::from_fn(|i| {
            core::array::from_fn(|j| {
                let c = command_nm[i][j];
                if c.is_finite() {
                    c.clamp_cmp(-limits[i][j], limits[i][j])
                } else {
                    0.0
                }
            })
        });
        self.send_all(bus, |i, j| DriveCommand::Torque(sent[i][j]));
        sent
    }
}

#[cfg(test)]
mod tests;
