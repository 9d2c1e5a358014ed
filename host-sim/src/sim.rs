//! The closed loop on the host, on virtual time: the scenario turned into the crates' closed loop
//! (`closed_loop::ClosedLoop`: emulated drives -> wire -> control cycle -> wire -> drives ->
//! plant), stepped one period at a time, with one trace row per period of physics time, which
//! starts at the first arming (start-up arms every drive in the period of the first command, so
//! the brakes release under torque).
//!
//! Nothing here reads a clock except to report `wall_s`; a run is bit-for-bit repeatable.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant as WallInstant;

use canproto::{BusMeter, NodeId, OdriveCanSimple};
use closed_loop::{ClosedLoop, DriveSide, Period, Row, WorldSpec};
use ctrl::JointDiag;
use cycle::{
    ControlLaw, Cycle, CycleConfig, CycleFault, DriveHealth, FeedbackLimits, FunnelPolicy,
    IsolationEvent, OnOutside, Recovery,
};
use drive_emu::{BusFaults, EmulatedArm, XorShift};
use manipulator::{PlantState, TwoLinkArm};
use seam::{Duration, Instant};

use crate::law::{AnyLaw, Boxed, ControllerKind};
use crate::scenario::{JOINTS, OnOutsideSpec, Precision, Scenario};
use crate::summary::Figures;
use crate::trace::Trace;

/// Frames each way on the in-memory wire: a period's frames are at most 2 per drive from the
/// drives plus what the delay fault releases (`drive_emu::arm::MAX_DELAYED`), and 3 per drive
/// from the cycle at start-up.
pub const WIRE_FRAMES: usize = 128;

/// Calls `$f::<$S.., M>($args)` with `M` the scenario's drives per joint: the one place where
/// that run-time count becomes a compile-time size.
#[macro_export]
macro_rules! with_drives {
    ($m:expr, $f:ident $(::<$($g:ty),*>)? ($($arg:expr),* $(,)?)) => {
        match $m {
            1 => $f::<$($($g,)*)? 1>($($arg),*),
            2 => $f::<$($($g,)*)? 2>($($arg),*),
            3 => $f::<$($($g,)*)? 3>($($arg),*),
            _ => $f::<$($($g,)*)? { $crate::scenario::MAX_DRIVES }>($($arg),*),
        }
    };
}

/// Bus figures of a run.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BusStats {
    /// Frames the drives sent, by command id.
    pub drives_tx: BusMeter,
    /// Frames the cycle sent, by command id.
    pub cycle_tx: BusMeter,
    /// Frames the cycle could not decode.
    pub rejected: u32,
    /// Valid frames from nodes the cycle does not know.
    pub unknown_node: u32,
    /// Frames lost to the drop fault.
    pub dropped: u32,
    /// Frames delayed by the delay fault.
    pub delayed: u32,
    /// Bus time the figures cover, s.
    pub elapsed_s: f64,
    /// The frames that crossed the bus with their exact stuffing, where counted
    /// ([`crate::trace::CsvStream::frames`]: `host-sim run` does).
    pub exact: Option<crate::bus_load::ExactBits>,
}

/// Where a run's rows (and, if it wants them, its CAN frames) go as it makes them: the streamed
/// `trace.csv` and `trace.mcap` of `host-sim run`.
pub trait RunSink {
    /// Takes one row (the [`Trace`] layout) of the period at virtual time `now`.
    ///
    /// # Errors
    /// The output failed; the run stops with this error.
    fn row(&mut self, now: Instant, cells: &[f64]) -> Result<(), crate::Error>;

    /// Whether [`RunSink::frames`] is wanted (recording frames costs a little per period).
    fn wants_frames(&self) -> bool {
        false
    }

    /// Takes frames that crossed the bus at virtual time `now`, oldest first (`from_drives`:
    /// towards the cycle). A failure is kept by the sink and reported by its owner.
    fn frames(&mut self, now: Instant, from_drives: bool, frames: &[seam::RawFrame]) {
        let _ = (now, from_drives, frames);
    }

    /// Drive `drive` of joint `joint` (0-based) changed health at virtual time `now`.
    fn health(&mut self, now: Instant, joint: usize, drive: usize, health: DriveHealth) {
        let _ = (now, joint, drive, health);
    }
}

/// How a run keeps and streams its rows, and what may stop it early.
#[derive(Default)]
pub struct RunOptions<'a> {
    /// Every `sink_every`-th row (from the first) goes here as it is made.
    pub sink: Option<&'a mut dyn RunSink>,
    /// Decimation of the sink (0 or 1: every row).
    pub sink_every: usize,
    /// Rows kept in [`RunResult::trace`]: every row (`None`), or at most this many, every k-th
    /// (for the figures of a long run; the summary sees every row either way).
    pub keep_rows: Option<usize>,
    /// Set (by a signal handler): the run ends at the end of the period it is in.
    pub stop: Option<&'a AtomicBool>,
    /// End the run in the period the cycle latches a fault (a campaign's case: what follows is
    /// an arm let go, not the controller's doing).
    pub end_on_fault: bool,
}

impl core::fmt::Debug for RunOptions<'_> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("RunOptions")
            .field("sink", &self.sink.is_some())
            .field("sink_every", &self.sink_every)
            .field("keep_rows", &self.keep_rows)
            .finish_non_exhaustive()
    }
}

/// Everything one run produced.
#[derive(Debug)]
pub struct RunResult {
    /// One row per control period of physics time (every k-th with
    /// [`RunOptions::keep_rows`]).
    pub trace: Trace,
    /// The figures of merit over every row.
    pub figures: Figures,
    /// Stopped early by [`RunOptions::stop`].
    pub interrupted: bool,
    /// Controller that ran.
    pub controller: ControllerKind,
    /// Its precision.
    pub precision: Precision,
    /// Simulated physics time, s.
    pub sim_s: f64,
    /// Wall time of the loop, s.
    pub wall_s: f64,
    /// Virtual time from power-up to the first torque command (start-up over the bus), s.
    pub startup_s: Option<f64>,
    /// The cycle's latched fault, with the physics time it latched at.
    pub fault: Option<(f64, CycleFault)>,
    /// Bus figures.
    pub bus: BusStats,
    /// Changes of drive health the cycle saw: (physics time s, joint, drive, new health), 0-based.
    pub health_events: Vec<(f64, usize, usize, DriveHealth)>,
    /// What the cycle's torque monitors and joint checks found: (physics time s, joint, drive,
    /// event), 0-based.
    pub isolation_events: Vec<(f64, usize, usize, IsolationEvent)>,
    /// The joint checks' tests: (physics time s, joint, event), 0-based.
    pub check_events: Vec<(f64, usize, cycle::CheckEvent)>,
    /// Periods in which joint i's command exceeded a drive's limit and the cycle clamped it
    /// (zero where the cycle ran on the other side of a CAN interface).
    pub saturated_periods: [u32; JOINTS],
    /// Encoder reports of joint i's drives the cycle dropped as implausible.
    pub implausible_reports: [u32; JOINTS],
    /// Re-initialisations of joint i's funnel (`[funnel] on_outside = "reinit"`).
    pub funnel_reinits: [u32; JOINTS],
}

/// The control period of scenario `s`.
pub fn period_of(s: &Scenario) -> Duration {
    Duration::from_micros((s.dt_s() * 1e6).round() as u64)
}

fn node(id: u8) -> NodeId {
    NodeId::new(id).unwrap_or_else(|| unreachable!("node ids are validated"))
}

/// The cycle's configuration for scenario `s` with `M` drives per joint.
pub fn cycle_config<const M: usize>(s: &Scenario) -> CycleConfig<JOINTS, M> {
    let b = &s.bus;
    CycleConfig {
        nodes: core::array::from_fn(|i| core::array::from_fn(|j| node(b.node_ids[i][j]))),
        encoder_max_age: Duration::from_micros((b.encoder_max_age_ms * 1e3).round() as u64),
        heartbeat_timeout: Duration::from_millis(b.heartbeat_timeout_ms),
        startup_timeout: Duration::from_millis(b.startup_timeout_ms),
        max_lateness: Duration::from_micros(b.max_lateness_us),
        retry: Duration::from_millis(b.heartbeat_ms),
        torque_limit_nm: core::array::from_fn(|i| {
            core::array::from_fn(|j| drive_limit(s, i, j) as f32)
        }),
        feedback: core::array::from_fn(|i| {
            let f = &s.feedback;
            FeedbackLimits {
                pos_min_rad: f.position_range_rad[i][0] as f32,
                pos_max_rad: f.position_range_rad[i][1] as f32,
                max_speed_rad_s: f.max_speed_rad_s[i] as f32,
                max_jump_rad: f.max_jump_rad[i] as f32,
            }
        }),
        funnel: funnel_policy(s),
        feedback_hold: Duration::from_micros(
            (b.feedback_hold_ms.unwrap_or(b.encoder_max_age_ms) * 1e3).round() as u64,
        ),
        encoder_latency: Duration::from_micros(b.encoder_latency_us),
        recovery: Recovery {
            max_attempts: b.recovery_attempts,
            settle: Duration::from_millis(b.recovery_settle_ms),
        },
        isolation: isolation_config(s),
        joint_check: joint_check_config(s),
    }
}

/// The cycle's joint check, from `[joint_check]`, in the scenario's control periods.
pub fn joint_check_config(s: &Scenario) -> cycle::JointCheckConfig<{ scenario::JOINTS }> {
    let c = &s.joint_check;
    let dt = s.dt_s();
    let p = c.periods_of(dt);
    let u16_of = |n: u64| u16::try_from(n).unwrap_or(u16::MAX);
    let u32_of = |n: u64| u32::try_from(n).unwrap_or(u32::MAX);
    cycle::JointCheckConfig {
        enabled: c.enabled,
        period_s: dt as f32,
        trigger_factor: c.trigger_factor as f32,
        trigger_floor_rad: c.trigger_floor_rad as f32,
        bucket_periods: u16_of(p.bucket),
        excitation_nm: c.excitation_nm.0.map(|d| d as f32),
        half_periods: p.half.map(u16_of),
        lag_periods: u16_of(p.lag),
        t_crit: c.t_crit as f32,
        confirm_below_t: c.confirm_below_t as f32,
        min_response_rad_s2: c.min_response_rad_s2 as f32,
        holdoff_periods: u32_of(p.holdoff),
        retest_periods: u32_of(p.retest),
        clear_tests: c.clear_tests,
        self_test_periods: u32_of(p.self_test),
    }
}

/// The cycle's torque monitors and re-allocation, from `[isolation]`.
pub fn isolation_config(s: &Scenario) -> cycle::IsolationConfig {
    let i = &s.isolation;
    cycle::IsolationConfig {
        departure_nm: i.departure_nm as f32,
        departure_frac: i.departure_frac as f32,
        floor_nm: i.floor_nm as f32,
        persistence: i.persistence,
        clear_reports: i.clear_reports,
        reallocate: i.reallocate,
        probe_nm: i.probe_nm as f32,
        transfer: Duration::from_millis(i.transfer_ms),
        idle_hold: i.idle_hold_ms.map(Duration::from_millis),
    }
}

/// The cycle's policy for an error outside the bounds, from `[funnel]`.
pub fn funnel_policy(s: &Scenario) -> FunnelPolicy<JOINTS> {
    let f = &s.funnel;
    FunnelPolicy {
        on_outside: match f.on_outside {
            OnOutsideSpec::Stop => OnOutside::Stop,
            OnOutsideSpec::Reinit => OnOutside::Reinit,
            OnOutsideSpec::Continue => OnOutside::Continue,
        },
        hold: Duration::from_millis(f.hold_ms),
        hold_kp_nm_rad: f.hold_kp_nm_rad.map(|x| x as f32),
        hold_kd_nm_s_rad: f.hold_kd_nm_s_rad.map(|x| x as f32),
    }
}

/// The torque limit of drive j of joint i (validated > 0 and finite by the scenario).
fn drive_limit(s: &Scenario, i: usize, j: usize) -> f64 {
    s.drive_limits_nm
        .get(i)
        .and_then(|d| d.get(j))
        .copied()
        .unwrap_or(1.0)
}

/// The emulated arm (plant, drives, faults) of scenario `s` with `M` drives per joint.
pub fn emulated_arm<const M: usize>(s: &Scenario) -> EmulatedArm<f64, TwoLinkArm<f64>, JOINTS, M> {
    let b = &s.bus;
    let drive_faults: Vec<_> = s
        .faults
        .iter()
        .filter_map(|f| f.drive_window().map(|w| (f.joint, f.drive, w)))
        .collect();
    let can_faults: Vec<_> = s
        .faults
        .iter()
        .filter_map(|f| f.can_window().map(|w| (f.joint, f.drive, w)))
        .collect();
    WorldSpec {
        arm: s.arm,
        initial: PlantState {
            q_rad: s.q0_rad,
            q_dot_rad_s: s.q_dot0_rad_s,
        },
        substeps: s.plant_substeps,
        torque_limit_nm: core::array::from_fn(|i| core::array::from_fn(|j| drive_limit(s, i, j))),
        drive_faults: &drive_faults,
        can_faults: &can_faults,
        nodes: core::array::from_fn(|i| core::array::from_fn(|j| node(b.node_ids[i][j]))),
        heartbeat: Duration::from_millis(b.heartbeat_ms),
        encoder_period: Duration::from_micros((1e6 / b.encoder_hz).round() as u64),
        torques_period: Duration::from_millis(b.torques_ms),
        error_period: Duration::from_millis(b.error_ms),
        telemetry_periods: b.telemetry_ms().map(|(_, ms)| Duration::from_millis(ms)),
        watchdog: Duration::from_millis(b.watchdog_ms),
        bus_faults: BusFaults {
            drop_rate: b.drop_rate,
            delay_rate: b.delay_rate,
            delay: Duration::from_micros(b.delay_us),
            rng: XorShift::new(b.seed),
        },
        sensing: s.sensing,
        period: period_of(s),
    }
    .build()
}

/// The drive side of scenario `s`: its emulated arm, judged against its funnel.
pub fn drive_side<const M: usize>(s: &Scenario) -> DriveSide<f64, TwoLinkArm<f64>, JOINTS, M> {
    DriveSide::new(
        emulated_arm::<M>(s),
        crate::law::funnel::<f64>(s),
        period_of(s),
    )
}

/// The closed loop of scenario `s` with `law`.
pub type Loop<L, const M: usize> =
    ClosedLoop<OdriveCanSimple, L, f64, TwoLinkArm<f64>, JOINTS, M, WIRE_FRAMES>;

/// The closed loop of scenario `s` with the cycle configured by `cfg` (normally
/// [`cycle_config`]) and `law`, at virtual time zero.
pub fn closed_loop<L: ControlLaw<JOINTS>, const M: usize>(
    s: &Scenario,
    cfg: CycleConfig<JOINTS, M>,
    law: L,
) -> Loop<L, M> {
    ClosedLoop::new(
        drive_side::<M>(s),
        Cycle::new(cfg, OdriveCanSimple::default(), Instant::ZERO),
        law,
    )
}

/// The law's diagnostics of one period, for the trace.
#[derive(Clone, Copy, Debug)]
pub struct LawDiag<S> {
    /// Per joint, as the law computed them.
    pub joints: [JointDiag<S>; JOINTS],
    /// |W_hat_i|.
    pub w_norm: [S; JOINTS],
}

impl<S: ctrl::Real> LawDiag<S> {
    /// What `law` reports after a period it ran.
    pub fn of(law: &impl ControlLaw<JOINTS, Scalar = S>) -> Self {
        Self {
            joints: law.diagnostics(),
            w_norm: law.w_norm(),
        }
    }
}

/// Appends one trace row: the plant's period `row`, the command the cycle sent (or the drives
/// took), and the law's diagnostics if it ran.
pub fn push_row<S: ctrl::Real, const M: usize>(
    trace: &mut Trace,
    row: &Row<f64, JOINTS, M>,
    command_nm: Option<[f32; JOINTS]>,
    sent: Per<M>,
    law: Option<&LawDiag<S>>,
) {
    let e = row.e_rad();
    let cells = trace.push_row();
    cells.push(row.t.as_secs_f64());
    for i in 0..JOINTS {
        let d = |f: fn(&JointDiag<S>) -> S| law.map_or(f64::NAN, |l| f(&l.joints[i]).to_f64());
        cells.extend_from_slice(&[
            row.state.q_rad[i],
            row.q_d_rad[i],
            e[i],
            row.bounds[i].lo,
            row.bounds[i].hi,
            command_nm.map_or(0.0, |c| f64::from(c[i])),
            row.torques.joint_nm[i],
            d(|j| j.h_hat_nm),
            d(|j| j.lambda_hat),
            law.map_or(f64::NAN, |l| l.w_norm[i].to_f64()),
        ]);
    }
    for i in 0..JOINTS {
        cells.extend_from_slice(&row.torques.drive_nm[i]);
    }
    for i in 0..JOINTS {
        cells.extend((0..M).map(|j| {
            sent.drive_command_nm
                .map_or(f64::NAN, |c| f64::from(c[i][j]))
        }));
    }
    for i in 0..JOINTS {
        cells.extend((0..M).map(|j| sent.flags.map_or(f64::NAN, |f| f[i][j])));
    }
}

/// What a trace row says of each drive beyond what it delivered: what the cycle sent it, and its
/// torque monitor's state (None where the cycle is not in this process).
#[derive(Clone, Copy, Debug, Default)]
pub struct Per<const M: usize> {
    /// What drive j of joint i was sent, Nm.
    pub drive_command_nm: Option<[[f32; M]; JOINTS]>,
    /// Drive j of joint i's monitor: [`flag_code`].
    pub flags: Option<[[f64; M]; JOINTS]>,
}

/// A drive's isolation as a number for the trace: 0 following its commands, 1 idle, 2 frozen,
/// 3 stuck, 4 loss of effectiveness (its torque monitor's), 5 hidden (its joint check's).
pub fn flag_code(k: Option<cycle::FailureKind>) -> f64 {
    use cycle::FailureKind as K;
    match k {
        None => 0.0,
        Some(K::Idle) => 1.0,
        Some(K::Frozen { .. }) => 2.0,
        Some(K::Stuck { .. }) => 3.0,
        Some(K::Loss { .. }) => 4.0,
        Some(K::Hidden { .. }) => 5.0,
    }
}

/// A period's isolation events as (joint, drive, event), 0-based.
pub fn events_of<const M: usize>(
    now: &[[Option<IsolationEvent>; M]; JOINTS],
) -> impl Iterator<Item = (usize, usize, IsolationEvent)> + '_ {
    now.iter().enumerate().flat_map(|(i, row)| {
        row.iter()
            .enumerate()
            .filter_map(move |(j, e)| e.map(|e| (i, j, e)))
    })
}

/// Runs scenario `s` with `law`; `progress` is called with the fraction done every 1000 periods.
///
/// # Errors
/// [`crate::Error::Run`] when the start-up over the bus failed (a drive never reached closed
/// loop); the sink's error when it failed.
pub fn run(
    s: &Scenario,
    law: AnyLaw,
    controller: ControllerKind,
    precision: Precision,
    progress: &mut dyn FnMut(f64),
    opts: RunOptions<'_>,
) -> Result<RunResult, crate::Error> {
    let start = WallInstant::now();
    let m = s.drives_per_joint();
    let mut r = match law {
        AnyLaw::F64(l) => with_drives!(m, run_m::<f64>(s, l, progress, opts)),
        AnyLaw::F32(l) => with_drives!(m, run_m::<f32>(s, l, progress, opts)),
    }?;
    r.controller = controller;
    r.precision = precision;
    r.wall_s = start.elapsed().as_secs_f64();
    Ok(r)
}

/// A period's isolation events, appended to `events` at time `t_s`.
pub fn note_isolation<const M: usize>(
    now: &[[Option<IsolationEvent>; M]; JOINTS],
    t_s: f64,
    events: &mut Vec<(f64, usize, usize, IsolationEvent)>,
) {
    events.extend(events_of(now).map(|(i, j, e)| (t_s, i, j, e)));
}

/// A drive flagged up to this long after its scheduled fault ended is flagged for that fault (its
/// monitor had not cleared yet), s.
pub const FLAG_GRACE_S: f64 = 1.0;

/// Whether drive j of joint i flagged at `t_s` had a fault scheduled then: from its start to
/// [`FLAG_GRACE_S`] after its end. A flag without one is a false isolation.
pub fn flag_scheduled(s: &Scenario, i: usize, j: usize, t_s: f64) -> bool {
    crate::scenario::faults_on(&s.faults, i, j)
        .any(|f| t_s >= f.start_s && f.end_s.is_none_or(|end| t_s <= end + FLAG_GRACE_S))
}

/// One isolation event as a line: "joint i drive j (node n): flagged: stuck at -5.00 Nm".
pub fn isolation_line(s: &Scenario, i: usize, j: usize, e: &IsolationEvent) -> String {
    let node = s
        .bus
        .node_ids
        .get(i)
        .and_then(|r| r.get(j))
        .copied()
        .unwrap_or(0);
    let what = match e {
        IsolationEvent::Flagged(k @ cycle::FailureKind::Hidden { .. }) => {
            format!("named by its joint's check: {k}")
        }
        IsolationEvent::Flagged(k) => format!("departs from its commands: {k}"),
        IsolationEvent::Reclassified(k) => format!("looks, with more reports, {k}"),
        IsolationEvent::Cleared => "follows its commands again".to_string(),
    };
    format!("joint {} drive {} (node {node}): {what}", i + 1, j + 1)
}

/// Health changes between two periods' reports, appended to `events` at time `t_s`; returns
/// the ones just appended (for a live view or a sink).
pub fn note_health<'e, const M: usize>(
    seen: &mut [[DriveHealth; M]; JOINTS],
    now: &[[DriveHealth; M]; JOINTS],
    t_s: f64,
    events: &'e mut Vec<(f64, usize, usize, DriveHealth)>,
) -> &'e [(f64, usize, usize, DriveHealth)] {
    let before = events.len();
    for i in 0..JOINTS {
        for j in 0..M {
            if now[i][j] != seen[i][j] {
                seen[i][j] = now[i][j];
                events.push((t_s, i, j, now[i][j]));
            }
        }
    }
    events.get(before..).unwrap_or(&[])
}

/// Sees every frame that crosses the bus: virtual time, `true` from the drives, the frames (a
/// run of them, oldest first).
pub type FrameTap<'a> = dyn FnMut(Instant, bool, &[seam::RawFrame]) + 'a;

/// How a stepped run ended: the first fault the cycle latched (physics time s) and the virtual
/// time after the last period.
#[derive(Debug)]
pub struct Stepped {
    /// The cycle's latched fault, with the physics time it latched at.
    pub fault: Option<(f64, CycleFault)>,
    /// Virtual time after the last period.
    pub end: Instant,
    /// Ended early by the stop flag.
    pub interrupted: bool,
}

/// Steps `cl` one period at a time from virtual time zero until `steps` periods of physics
/// have run, calling `each` with every period (before and after the first arming) and its
/// physics time and virtual time; the one loop of `host-sim run`, `host-sim soak` and the
/// campaigns. It ends early when `stop` is set (`Stepped::interrupted`) and, with
/// `end_on_fault`, in the period a fault latches; `tap` sees every frame on the bus.
///
/// # Errors
/// The start-up over the bus failed (the cycle stopped before the law ever ran, or no drive
/// armed within the start-up timeout), or `each` failed.
pub fn step_periods<L: ControlLaw<JOINTS>, const M: usize>(
    s: &Scenario,
    cl: &mut Loop<L, M>,
    steps: u64,
    stop: Option<&AtomicBool>,
    end_on_fault: bool,
    mut tap: Option<&mut FrameTap<'_>>,
    mut each: impl FnMut(
        &Loop<L, M>,
        &Period<L::Scalar, f64, JOINTS, M>,
        f64,
        Instant,
    ) -> Result<(), String>,
) -> Result<Stepped, String> {
    let period = period_of(s);
    // Start-up over the bus is bounded by its timeout; after that the cycle has stopped.
    let startup_limit =
        Instant::ZERO + Duration::from_millis(s.bus.startup_timeout_ms) + period + period;
    let mut fault = None;
    let mut now = Instant::ZERO;
    let mut rows = 0u64;
    let mut controlled = false;
    let mut interrupted = false;
    while rows < steps {
        if stop.is_some_and(|f| f.load(Ordering::Relaxed)) {
            interrupted = true;
            break;
        }
        let p = match tap.as_mut() {
            Some(t) => cl.step_tapped(now, Duration::ZERO, &mut (), |d, f| t(now, d, f)),
            None => cl.step(now, Duration::ZERO, &mut ()),
        };
        let t_s = cl.drives.arm().physics_s(now);
        controlled |= p.report.law.is_some();
        if fault.is_none()
            && let Some(f) = p.report.phase.fault()
        {
            if !controlled {
                return Err(format!("start-up over the bus failed: {f}"));
            }
            fault = Some((t_s, f));
        }
        each(cl, &p, t_s, now)?;
        if end_on_fault && fault.is_some() {
            break;
        }
        match p.row {
            Some(_) => rows += 1,
            None if now > startup_limit => {
                let why = fault.map_or(
                    "no drive armed (the brakes never released)".to_string(),
                    |(_, f)| f.to_string(),
                );
                return Err(format!("start-up over the bus failed: {why}"));
            }
            None => {}
        }
        now += period;
    }
    Ok(Stepped {
        fault,
        end: now,
        interrupted,
    })
}

fn run_m<S: ctrl::Real, const M: usize>(
    s: &Scenario,
    law: Boxed<S>,
    progress: &mut dyn FnMut(f64),
    opts: RunOptions<'_>,
) -> Result<RunResult, crate::Error> {
    let steps = s.steps();
    let mut cl = closed_loop(s, cycle_config::<M>(s), law);
    let keep_every = opts
        .keep_rows
        .map_or(1, |n| crate::trace::keep_every(steps, n));
    let mut trace = Trace::new(JOINTS, M, steps.div_ceil(keep_every));
    let mut figures = Figures::new(s, &trace);
    let sink_every = opts.sink_every.max(1);
    // Rows and frames go to the one sink: shared by the period's closure and the frame tap.
    let wants_frames = opts.sink.as_ref().is_some_and(|k| k.wants_frames());
    let sink = std::cell::RefCell::new(opts.sink);
    let mut sink_error = None;
    let mut record = |now: Instant, from_drives: bool, f: &[seam::RawFrame]| {
        if let Some(k) = sink.borrow_mut().as_mut() {
            k.frames(now, from_drives, f);
        }
    };
    let mut cells = Trace::new(JOINTS, M, 0);
    let mut rows = 0usize;
    let mut health = [[DriveHealth::Unknown; M]; JOINTS];
    let mut health_events = Vec::new();
    let mut isolation_events = Vec::new();
    let mut check_events = Vec::new();
    let stepped = step_periods(
        s,
        &mut cl,
        steps as u64,
        opts.stop,
        opts.end_on_fault,
        if wants_frames {
            Some(&mut record)
        } else {
            None
        },
        |cl, p, t_s, now| {
            let changed = note_health(&mut health, &p.report.health, t_s, &mut health_events);
            note_isolation(&p.report.isolation, t_s, &mut isolation_events);
            for (i, c) in p.report.checks.iter().enumerate() {
                check_events.extend(c.map(|c| (t_s, i, c)));
            }
            if let Some(k) = sink.borrow_mut().as_mut() {
                for &(_, i, j, h) in changed {
                    k.health(now, i, j, h);
                }
            }
            if let Some(row) = &p.row {
                let law = p.report.law.map(|_| LawDiag::of(&cl.law));
                cells.clear();
                let flagged = cl.cycle.flagged();
                let per = Per {
                    drive_command_nm: p.report.drive_command_nm,
                    flags: Some(flagged.map(|r| r.map(flag_code))),
                };
                push_row(&mut cells, row, p.report.command_nm, per, law.as_ref());
                let r = cells.row(0);
                figures.push(r);
                if rows.is_multiple_of(keep_every) {
                    trace.push(r);
                }
                if rows.is_multiple_of(sink_every)
                    && let Some(k) = sink.borrow_mut().as_mut()
                    && let Err(e) = k.row(now, r)
                {
                    sink_error = Some(e);
                    return Err(String::new());
                }
                rows += 1;
                if rows.is_multiple_of(1000) {
                    progress(rows as f64 / steps as f64);
                }
            }
            Ok(())
        },
    );
    if let Some(e) = sink_error {
        return Err(e);
    }
    let Stepped {
        fault,
        end: now,
        interrupted,
    } = stepped.map_err(crate::Error::Run)?;
    let arm = cl.drives.arm();
    Ok(RunResult {
        trace,
        figures,
        interrupted,
        controller: ControllerKind::Paper,
        precision: Precision::F64,
        sim_s: rows as f64 * s.dt_s(),
        wall_s: 0.0,
        startup_s: arm
            .released_at()
            .map(|r| r.saturating_since(Instant::ZERO).as_secs_f64()),
        fault,
        bus: BusStats {
            drives_tx: arm.tx,
            cycle_tx: cl.cycle.tx,
            rejected: cl.cycle.rejected,
            unknown_node: cl.cycle.unknown_node,
            dropped: arm.dropped,
            delayed: arm.delayed_count,
            elapsed_s: now.saturating_since(Instant::ZERO).as_secs_f64(),
            exact: None,
        },
        health_events,
        isolation_events,
        check_events,
        saturated_periods: cl.cycle.saturated_periods,
        funnel_reinits: cl.cycle.funnel_reinits,
        implausible_reports: cl
            .cycle
            .drives()
            .map(|row| row.iter().map(|d| d.implausible).sum()),
    })
}
