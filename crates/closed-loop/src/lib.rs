//! One period of the whole closed loop, the same code wherever the drives are emulated beside the
//! controller: `host-sim run`, `host-sim jitter`, the timing tests and the QEMU firmware.
//!
//! ```text
//! drives emit (heartbeats, encoder reports of the plant's state, delayed frames)  --wire-->
//!   cycle.poll(now, lateness): frames in, controller step, frames out            --wire-->
//!   drives take their frames; each delivers what its state, limit and faults allow
//!   -> the plant integrates the period with those torques held; the judge samples the funnel
//! ```
//!
//! [`DriveSide`] is the far end alone (the emulated drives, the plant and the judge): `host-sim
//! drives` runs it against a real CAN interface. [`ClosedLoop`] joins it to a [`Cycle`] and a
//! [`ControlLaw`] over an in-memory [`Wire`]. The caller owns the clock: it passes `now` and how
//! late the period started, on virtual time (a scenario in milliseconds, bit for bit repeatable)
//! or on a real one.
//!
//! The judge measures the plant's truth, which no controller sees: the reference and the bounds
//! come from a [`Funnel`] on the cycle's clock (integer microseconds since control started, which
//! is also physics time: both begin in the period of the first torque command).
//!
//! `no_std`, no `alloc`, no `unsafe`.
#![cfg_attr(not(test), no_std)]
#![deny(missing_docs)]
#![forbid(unsafe_code)]

use canproto::{DriveProtocol, NodeId};
use ctrl::BoundSample;
use cycle::{ControlLaw, Cycle, CycleFault, CycleReport, Funnel};
use drive_emu::{ArmConfig, BusFaults, CanFaultWindow, EmulatedArm, OdriveConfig, Sensing};
use manipulator::{Drive, Dynamics, FaultWindow, Plant, PlantState, Real, StepTorques};
use seam::{Bus, Duration, Instant, RawFrame, Wire};

/// Everything that makes the emulated world of a scenario: the arm, its drives with their limits
/// and faults, the drives' CAN behaviour and the bus faults. The host fills it from a scenario
/// file, the QEMU firmware from the configuration its build wrote from one.
#[derive(Clone, Debug)]
pub struct WorldSpec<'a, T, A, const J: usize, const M: usize> {
    /// The arm's dynamics.
    pub arm: A,
    /// Its state at power-up.
    pub initial: PlantState<T, J>,
    /// RK4 substeps per control period.
    pub substeps: u32,
    /// Torque limit of drive j of joint i, Nm (> 0).
    pub torque_limit_nm: [[T; M]; J],
    /// Physical drive faults: (joint, drive, window), 0-based; silent on the bus.
    pub drive_faults: &'a [(usize, usize, FaultWindow<T>)],
    /// Bus-visible drive faults: (joint, drive, window), 0-based.
    pub can_faults: &'a [(usize, usize, CanFaultWindow)],
    /// Node id of drive j of joint i.
    pub nodes: [[NodeId; M]; J],
    /// The drives' heartbeat interval.
    pub heartbeat: Duration,
    /// Each drive's encoder report interval; the drives of a joint take turns, drive j (0-based)
    /// reporting j control periods after the first.
    pub encoder_period: Duration,
    /// The drives' Get_Torques interval (`torques_msg_rate_ms`; zero: off). The drives take
    /// turns: drive k of the J M drives (joint-major) reports k/(J M) of the interval after the
    /// first, rounded down to a control period.
    pub torques_period: Duration,
    /// The drives' Get_Error interval (`error_msg_rate_ms`; zero: off), staggered the same way.
    pub error_period: Duration,
    /// The drives' Get_Iq, Get_Temperature, Get_Bus_Voltage_Current and Get_Powers intervals,
    /// in that order (zero: off), staggered the same way.
    pub telemetry_periods: [Duration; 4],
    /// The drives' watchdog timeout.
    pub watchdog: Duration,
    /// Dropped and delayed frames.
    pub bus_faults: BusFaults,
    /// What the reports carry (quantised, noisy, late) and the drives' torque response.
    pub sensing: Sensing,
    /// The control period.
    pub period: Duration,
}

impl<T: Real, A: Dynamics<T, J>, const J: usize, const M: usize> WorldSpec<'_, T, A, J, M> {
    /// The emulated arm of this world, all drives IDLE, brakes on. Faults beyond what a drive can
    /// carry (`manipulator::MAX_FAULTS_PER_DRIVE`, `drive_emu::arm::MAX_CAN_FAULTS`) and a
    /// non-positive torque limit (a 1 Nm drive instead) are the caller's to reject first: the
    /// scenario's validation does.
    pub fn build(self) -> EmulatedArm<T, A, J, M> {
        let drives: [[Drive<T>; M]; J] = core::array::from_fn(|i| {
            core::array::from_fn(|j| {
                let mut d = Drive::new(self.torque_limit_nm[i][j])
                    .or_else(|| Drive::new(T::one()))
                    .unwrap_or_else(|| unreachable!("1 Nm is a valid limit"));
                for (_, _, w) in self
                    .drive_faults
                    .iter()
                    .filter(|(a, b, _)| (*a, *b) == (i, j))
                {
                    let _ = d.add_fault(*w);
                }
                d
            })
        });
        let plant = Plant::new(self.arm, self.initial, drives, self.substeps);
        let enc = self.encoder_period.as_micros().max(1);
        let period_us = self.period.as_micros().max(1);
        // Drive k of the J M drives starts k/(J M) of `every` later, on a period boundary.
        let staggered = |every: Duration, i: usize, j: usize| {
            let us = every.as_micros();
            (us > 0).then(|| {
                let k = (i * M + j) as u64;
                let phase = us.saturating_mul(k) / (J * M).max(1) as u64;
                (every, Duration::from_micros(phase / period_us * period_us))
            })
        };
        let cfg = ArmConfig {
            drives: core::array::from_fn(|i| {
                core::array::from_fn(|j| OdriveConfig {
                    node: self.nodes[i][j],
                    heartbeat_period: self.heartbeat,
                    encoder_period: self.encoder_period,
                    encoder_phase: Duration::from_micros(
                        (j as u64).saturating_mul(self.period.as_micros()) % enc,
                    ),
                    torques: staggered(self.torques_period, i, j),
                    errors: staggered(self.error_period, i, j),
                    telemetry: {
                        let [iq, temperature, bus_voltage, powers] =
                            self.telemetry_periods.map(|p| staggered(p, i, j));
                        drive_emu::Telemetry {
                            version: None,
                            iq,
                            temperature,
                            bus_voltage,
                            powers,
                        }
                    },
                    motor: drive_emu::MotorModel::DEFAULT,
                    watchdog_timeout: self.watchdog,
                    rad_per_turn: core::f32::consts::TAU,
                })
            }),
            sensing: self.sensing,
            can_faults: core::array::from_fn(|i| {
                core::array::from_fn(|j| {
                    let mut v = heapless::Vec::new();
                    for (_, _, w) in self
                        .can_faults
                        .iter()
                        .filter(|(a, b, _)| (*a, *b) == (i, j))
                    {
                        let _ = v.push(*w);
                    }
                    v
                })
            }),
            bus_faults: self.bus_faults,
        };
        EmulatedArm::new(plant, cfg)
    }
}

/// What the plant did over one period, with the funnel it is judged against.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Row<T, const J: usize, const M: usize> {
    /// Physics time at the start of the period.
    pub t: Duration,
    /// The plant's state at the start of the period (what the drives reported).
    pub state: PlantState<T, J>,
    /// The reference q_d at `t`, rad.
    pub q_d_rad: [T; J],
    /// The prescribed bounds at `t`.
    pub bounds: [BoundSample<T>; J],
    /// The torques the drives delivered over the period.
    pub torques: StepTorques<T, J, M>,
}

impl<T: Real, const J: usize, const M: usize> Row<T, J, M> {
    /// Tracking error e = q - q_d of each joint, rad.
    pub fn e_rad(&self) -> [T; J] {
        core::array::from_fn(|i| self.state.q_rad[i] - self.q_d_rad[i])
    }

    /// Signed distance of each joint's error to its nearer bound, rad (negative outside).
    pub fn margin_rad(&self) -> [T; J] {
        let e = self.e_rad();
        core::array::from_fn(|i| self.bounds[i].margin(e[i]))
    }
}

/// The emulated drives and arm, and the judge.
#[derive(Debug)]
pub struct DriveSide<T, A, const J: usize, const M: usize> {
    arm: EmulatedArm<T, A, J, M>,
    funnel: Funnel<T, J>,
    period: Duration,
    dt_s: T,
}

impl<T, A, const J: usize, const M: usize> DriveSide<T, A, J, M>
where
    T: Real,
    A: Dynamics<T, J>,
{
    /// `arm`, judged against `funnel`, integrated over `period` each step.
    pub fn new(arm: EmulatedArm<T, A, J, M>, funnel: Funnel<T, J>, period: Duration) -> Self {
        Self {
            arm,
            funnel,
            period,
            dt_s: T::secs_from_micros(period.as_micros()),
        }
    }

    /// The emulated arm.
    pub fn arm(&self) -> &EmulatedArm<T, A, J, M> {
        &self.arm
    }

    /// The funnel the plant is judged against.
    pub fn funnel(&self) -> &Funnel<T, J> {
        &self.funnel
    }

    /// The period each step integrates.
    pub fn period(&self) -> Duration {
        self.period
    }

    /// Puts what the drives have due at `now` on `bus`.
    #[inline]
    pub fn emit(&mut self, now: Instant, bus: &mut impl Bus) {
        self.arm.emit(now, bus);
    }

    /// Hands a frame from the controller's side to the drives.
    #[inline]
    pub fn receive(&mut self, now: Instant, frame: &RawFrame) {
        self.arm.receive(now, frame);
    }

    /// Integrates the period from `now`, once the brakes have released.
    #[inline]
    pub fn advance(&mut self, now: Instant) -> Option<Row<T, J, M>> {
        let t = self.arm.physics_time(now)?;
        let state = *self.arm.plant().state();
        let torques = self.arm.advance(now, self.dt_s)?;
        Some(Row {
            t,
            state,
            q_d_rad: self.funnel.reference(t).q_rad,
            bounds: self.funnel.bounds(t),
            torques,
        })
    }
}

/// Shows `tap` a direction's queued frames, the ring's two runs, each that holds any.
fn show_runs(
    tap: &mut impl FnMut(bool, &[RawFrame]),
    from_drives: bool,
    (older, newer): (&[RawFrame], &[RawFrame]),
) {
    for run in [older, newer] {
        if !run.is_empty() {
            tap(from_drives, run);
        }
    }
}

/// Hooks around the measured part of a period (frames in, controller step, frames out): the
/// QEMU firmware counts its instructions there. `()` measures nothing.
pub trait CycleTimer {
    /// Before the cycle runs.
    fn start(&mut self) {}
    /// After it ran; `frames_in` were waiting for it, and the law ran if `law_ran`.
    fn stop(&mut self, frames_in: usize, law_ran: bool) {
        let _ = (frames_in, law_ran);
    }
}

impl CycleTimer for () {}

/// What one period produced.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Period<S, T, const J: usize, const M: usize> {
    /// The cycle's report (phase, commands sent, feedback used, the law's output).
    pub report: CycleReport<S, J, M>,
    /// The plant's period, once the brakes have released.
    pub row: Option<Row<T, J, M>>,
}

/// The closed loop: the drive side and the control cycle with its law, over a wire of `Q` frames
/// each way.
#[derive(Debug)]
pub struct ClosedLoop<P, L, T, A, const J: usize, const M: usize, const Q: usize> {
    /// The emulated drives, the arm and the judge.
    pub drives: DriveSide<T, A, J, M>,
    /// The control cycle.
    pub cycle: Cycle<P, J, M>,
    /// The control law.
    pub law: L,
    wire: Wire<Q>,
    /// The controller's side of the bus is off (an injected bus-off): frames of both
    /// directions are lost.
    severed: bool,
}

impl<P, L, T, A, const J: usize, const M: usize, const Q: usize> ClosedLoop<P, L, T, A, J, M, Q>
where
    P: DriveProtocol,
    L: ControlLaw<J>,
    T: Real,
    A: Dynamics<T, J>,
{
    /// The loop of `drives`, `cycle` and `law`, with an empty wire.
    pub fn new(drives: DriveSide<T, A, J, M>, cycle: Cycle<P, J, M>, law: L) -> Self {
        Self {
            drives,
            cycle,
            law,
            wire: Wire::new(),
            severed: false,
        }
    }

    /// Takes the controller off the bus (`false`: a bus-off) or puts it back: while off, the
    /// drives' frames never reach the cycle, and the cycle's wait in its queue.
    #[inline]
    pub fn set_link(&mut self, up: bool) {
        self.severed = !up;
    }

    /// Stops the cycle for a fault the board found ([`Cycle::fail`]); its frames go out in the
    /// next period. Returns how many it queued.
    pub fn fail(&mut self, now: Instant, fault: CycleFault) -> u64 {
        self.cycle.fail(&mut self.wire.b(), now, fault)
    }

    /// The cycle's period between the timer's two reads (frames in, controller step, frames
    /// out), the report written in place inside them: returned by value from the cycle it was
    /// copied inside the measured window.
    #[inline(always)]
    fn timed_poll(
        &mut self,
        now: Instant,
        lateness: Duration,
        timer: &mut impl CycleTimer,
    ) -> CycleReport<L::Scalar, J, M> {
        let frames_in = self.wire.pending_for_b();
        let mut report = CycleReport::new(self.cycle.phase());
        timer.start();
        self.cycle.poll_into(
            now,
            lateness,
            &mut self.wire.b(),
            &mut self.law,
            &mut report,
        );
        timer.stop(frames_in, report.law.is_some());
        report
    }

    /// One period at `now`, which started `lateness` after its deadline.
    #[inline]
    pub fn step(
        &mut self,
        now: Instant,
        lateness: Duration,
        timer: &mut impl CycleTimer,
    ) -> Period<L::Scalar, T, J, M> {
        self.drives.emit(now, &mut self.wire.a());
        if self.severed {
            while self.wire.b().try_recv().is_some() {}
        }
        let report = self.timed_poll(now, lateness, timer);
        // Off the bus, the cycle's frames wait in its queue (a full queue refuses more, which the
        // cycle counts) and go out once it is back.
        while !self.severed
            && let Some(f) = self.wire.a().try_recv()
        {
            self.drives.receive(now, &f);
        }
        Period {
            report,
            row: self.drives.advance(now),
        }
    }

    /// [`ClosedLoop::step`], showing `tap` every frame that crosses the wire this period (`true`:
    /// from the drives to the cycle), oldest first, as a bus capture would see them: in runs of
    /// consecutive frames (at most two a direction), so that a recorder copies them at once
    /// rather than one call a frame. Kept apart from `step` (the firmware's): routing `step`
    /// through this with a no-op tap cost the MCU's cycle 20 instructions at its maximum, in code
    /// generation alone.
    pub fn step_tapped(
        &mut self,
        now: Instant,
        lateness: Duration,
        timer: &mut impl CycleTimer,
        mut tap: impl FnMut(bool, &[RawFrame]),
    ) -> Period<L::Scalar, T, J, M> {
        self.drives.emit(now, &mut self.wire.a());
        show_runs(&mut tap, true, self.wire.queued_for_b());
        if self.severed {
            while self.wire.b().try_recv().is_some() {}
        }
        let report = self.timed_poll(now, lateness, timer);
        if !self.severed {
            show_runs(&mut tap, false, self.wire.queued_for_a());
        }
        // Off the bus, the cycle's frames wait in its queue (a full queue refuses more, which the
        // cycle counts) and go out once it is back.
        while !self.severed
            && let Some(f) = self.wire.a().try_recv()
        {
            self.drives.receive(now, &f);
        }
        Period {
            report,
            row: self.drives.advance(now),
        }
    }
}
