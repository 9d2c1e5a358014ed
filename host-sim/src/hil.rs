//! Hardware-in-the-loop style runs over a real CAN interface (SocketCAN: `vcan0`, or a real
//! `can0`): the emulated drives and arm on one side, the control cycle on the other, as two
//! processes (`host-sim drives`, `host-sim controller`) or two threads (`host-sim run --can`).
//!
//! Two timing modes:
//! - **real time**: both sides run on absolute deadlines of the host clock, one per control period;
//! - **lockstep**: the drives send `Sim_Sync(k)` after period k's feedback, the controller runs
//!   period k on it and answers `Sim_Ack(k)` after its commands, and the drives advance the
//!   physics once the ack is in; deterministic on a slow or emulated machine (see [`crate::can`]).

use std::collections::VecDeque;
use std::sync::atomic::Ordering;
use std::time::Duration as StdDuration;

use canproto::{BusMeter, OdriveCanSimple, RawFrame};
use cycle::{ControlLaw, Cycle, CycleFault, DriveHealth, Phase};
use seam::{Bus, BusError, Duration, Instant};

use crate::can::{Received, SIM_DONE, SocketBus};
use crate::law::{AnyLaw, Boxed, ControllerKind};
use crate::live::LiveView;
use crate::rt::{self, Timing};
use crate::scenario::{JOINTS, Precision, Scenario};
use crate::sim::{BusStats, RunResult, cycle_config, drive_side, note_health, period_of, push_row};
use crate::trace::Trace;
use crate::with_drives;

/// How the two sides keep time.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Mode {
    /// Absolute deadlines of the host clock.
    Realtime,
    /// Sync / ack frames: deterministic, as fast as the machine allows.
    Lockstep,
}

/// How long a lockstep side waits for the other before giving up.
const LOCKSTEP_TIMEOUT: StdDuration = StdDuration::from_secs(10);

/// Runs the emulated drives and arm of `s` on `bus`; returns the run (trace from the plant's
/// truth, bus figures as seen by the drives).
///
/// # Errors
/// The controller never released the brakes, or (lockstep) stopped answering.
pub fn run_drives(
    s: &Scenario,
    bus: SocketBus,
    mode: Mode,
    live: Option<&mut LiveView>,
) -> Result<RunResult, String> {
    with_drives!(s.drives_per_joint(), drives_m(s, bus, mode, live))
}

fn drives_m<const M: usize>(
    s: &Scenario,
    mut bus: SocketBus,
    mode: Mode,
    mut live: Option<&mut LiveView>,
) -> Result<RunResult, String> {
    let wall = std::time::Instant::now();
    let period = period_of(s);
    let steps = s.steps();
    let mut side = drive_side::<M>(s);
    let mut trace = Trace::new(JOINTS, M, steps);
    let mut host_tx = BusMeter::default();
    let mut rows = 0usize;
    let give_up = Instant::ZERO + Duration::from_millis(s.bus.startup_timeout_ms + 1000);
    let mut now = Instant::ZERO;
    let mut k: u32 = 0;
    let mut err = None;
    let mut step = |now: Instant,
                    side: &mut closed_loop::DriveSide<f64, _, JOINTS, M>,
                    frames: &mut dyn Iterator<Item = RawFrame>| {
        for f in frames {
            host_tx.count(&f);
            side.receive(now, &f);
            if let Some(l) = live.as_deref_mut() {
                l.frame(now, false, &f);
            }
        }
        // What the drives took: drive 1 of each joint's setpoint as the joint's command (in the
        // paper's allocation the cycle sends them all the same), and each drive's own. The
        // monitors' states are the controller's, in the other process.
        let arm = side.arm();
        let sent: Option<[f32; JOINTS]> = arm
            .released_at()
            .map(|_| core::array::from_fn(|i| arm.drives()[i][0].commanded_nm()));
        let per = crate::sim::Per::<M> {
            drive_command_nm: arm.released_at().map(|_| {
                core::array::from_fn(|i| {
                    core::array::from_fn(|j| arm.drives()[i][j].commanded_nm())
                })
            }),
            flags: None,
        };
        match side.advance(now) {
            Some(row) => {
                push_row::<f64, M>(&mut trace, &row, sent, per, None);
                if let Some(l) = live.as_deref_mut() {
                    l.row(now, trace.row(trace.rows() - 1));
                }
                rows += 1;
                Ok(rows < steps)
            }
            None if now > give_up => {
                Err("the controller never sent torque: no control started".to_string())
            }
            None => Ok(true),
        }
    };
    let timing = match mode {
        Mode::Lockstep => {
            loop {
                side.emit(now, &mut bus);
                bus.send_lockstep(true, k)
                    .map_err(|e| format!("sending Sim_Sync: {e}"))?;
                let mut got = Vec::new();
                let waiting = std::time::Instant::now();
                loop {
                    // A sync sent before the controller was listening is lost: send it again
                    // (the controller runs each period once).
                    let Some(r) = bus.recv_timeout(StdDuration::from_millis(500)) else {
                        if waiting.elapsed() > LOCKSTEP_TIMEOUT {
                            return Err(format!(
                                "lockstep: no Sim_Ack for period {k} within 10 s; is `host-sim controller --mode lockstep` running on this interface?"
                            ));
                        }
                        bus.send_lockstep(true, k)
                            .map_err(|e| format!("sending Sim_Sync: {e}"))?;
                        continue;
                    };
                    match r {
                        Received::Lockstep { sync: false, k: a } if a == k => break,
                        Received::Lockstep { .. } => {}
                        Received::Frame(f) => got.push(f),
                    }
                }
                match step(now, &mut side, &mut got.into_iter()) {
                    Ok(true) => {}
                    Ok(false) => break,
                    Err(e) => return Err(e),
                }
                now += period;
                k = k.wrapping_add(1);
            }
            let _ = bus.send_lockstep(true, SIM_DONE);
            None
        }
        Mode::Realtime => {
            let start = rt::now();
            let t = rt::periodic(period, |wall_now, _late| {
                let now = Instant::ZERO + wall_now.saturating_since(start);
                let mut got = Vec::new();
                while let Some(f) = bus.try_recv() {
                    got.push(f);
                }
                let go = match step(now, &mut side, &mut got.into_iter()) {
                    Ok(go) => go,
                    Err(e) => {
                        err = Some(e);
                        false
                    }
                };
                side.emit(now, &mut bus);
                go
            });
            Some(t)
        }
    };
    if let Some(e) = err {
        return Err(e);
    }
    if let Some(t) = &timing {
        eprintln!(
            "drives: {} periods, {} missed, wake-up latency p50 {} us p99 {} us max {} us",
            t.periods,
            t.missed,
            t.latency.quantile(0.5),
            t.latency.quantile(0.99),
            t.latency.max()
        );
    }
    let dt = s.dt_s();
    let elapsed_s = now
        .saturating_since(Instant::ZERO)
        .as_secs_f64()
        .max(rows as f64 * dt);
    let arm = side.arm();
    let mut figures = crate::summary::Figures::new(s, &trace);
    for r in trace.iter_rows() {
        figures.push(r);
    }
    Ok(RunResult {
        trace,
        figures,
        interrupted: false,
        controller: ControllerKind::Paper,
        precision: Precision::F64,
        sim_s: rows as f64 * dt,
        wall_s: wall.elapsed().as_secs_f64(),
        startup_s: arm.released_at().map(|r| r.as_micros() as f64 * 1e-6),
        fault: None,
        bus: BusStats {
            drives_tx: arm.tx,
            cycle_tx: host_tx,
            rejected: 0,
            unknown_node: 0,
            dropped: arm.dropped,
            delayed: arm.delayed_count,
            elapsed_s,
            exact: None,
        },
        health_events: Vec::new(),
        isolation_events: Vec::new(),
        check_events: Vec::new(),
        saturated_periods: [0; JOINTS],
        implausible_reports: [0; JOINTS],
        funnel_reinits: [0; JOINTS],
    })
}

/// What the controller side saw.
#[derive(Debug)]
pub struct ControllerRun {
    /// Periods run.
    pub periods: u64,
    /// The cycle's final phase.
    pub phase: Phase,
    /// The latched fault, if any (a requested stop is none).
    pub fault: Option<CycleFault>,
    /// SIGINT or SIGTERM ended the run.
    pub interrupted: bool,
    /// The final stop: (frames queued, frames seen on the bus).
    pub stop_frames: (usize, usize),
    /// Frames sent by the cycle.
    pub tx_frames: u64,
    /// Frames received and decoded.
    pub rx_frames: u64,
    /// Frames rejected by the decoder.
    pub rejected: u32,
    /// Frames from unknown nodes.
    pub unknown_node: u32,
    /// Periods in which joint i's command exceeded a drive's limit and was clamped.
    pub saturated_periods: [u32; JOINTS],
    /// Health changes: (seconds since start, joint, drive, health).
    pub health_events: Vec<(f64, usize, usize, DriveHealth)>,
    /// Whether a flagged drive's share went to its joint's healthy drives.
    pub reallocate: bool,
    /// What the torque monitors found: "t s: joint i drive j (node n): ...".
    pub isolation_events: Vec<String>,
    /// Real-time timing (None in lockstep).
    pub timing: Option<Timing>,
}

/// The cycle's bus in lockstep: frames buffered until the sync, sent straight to the socket.
struct Buffered<'a> {
    rx: &'a mut VecDeque<RawFrame>,
    sock: &'a mut SocketBus,
}

impl Bus for Buffered<'_> {
    fn try_recv(&mut self) -> Option<RawFrame> {
        self.rx.pop_front()
    }
    fn try_send(&mut self, f: &RawFrame) -> Result<(), BusError> {
        self.sock.try_send(f)
    }
}

/// Runs the control cycle of `s` with `law` on `bus` until the run is over.
///
/// # Errors
/// (lockstep) the drives stopped sending syncs.
pub fn run_controller(
    s: &Scenario,
    bus: SocketBus,
    mode: Mode,
    law: AnyLaw,
    live: Option<&mut LiveView>,
) -> Result<ControllerRun, String> {
    let m = s.drives_per_joint();
    match law {
        AnyLaw::F64(l) => with_drives!(m, controller_m::<f64>(s, bus, mode, l, live)),
        AnyLaw::F32(l) => with_drives!(m, controller_m::<f32>(s, bus, mode, l, live)),
    }
}

/// One period of the cycle as `/cycle` shows it.
fn cycle_json<S: ctrl::Real, const M: usize>(
    now: Instant,
    rep: &cycle::CycleReport<S, JOINTS, M>,
    law: &Boxed<S>,
) -> serde_json::Value {
    let phase = match rep.phase {
        Phase::Starting { .. } => "starting".to_string(),
        Phase::Running { .. } => "running".to_string(),
        Phase::Holding { .. } => "holding".to_string(),
        Phase::Stopped(f) => format!("stopped: {f}"),
    };
    let lambda: Vec<f64> = ControlLaw::diagnostics(law)
        .iter()
        .map(|d| d.lambda_hat.to_f64())
        .collect();
    serde_json::json!({
        "t_s": now.as_micros() as f64 * 1e-6,
        "phase": phase,
        "command_nm": rep.command_nm.map(|c| c.to_vec()),
        "q_rad": rep.feedback.iter().map(|f| f.map(|(_, q, _)| q)).collect::<Vec<_>>(),
        "lambda_hat": lambda,
    })
}

fn controller_m<S: ctrl::Real, const M: usize>(
    s: &Scenario,
    mut bus: SocketBus,
    mode: Mode,
    mut law: Boxed<S>,
    mut live: Option<&mut LiveView>,
) -> Result<ControllerRun, String> {
    let period = period_of(s);
    let mut cycle = Cycle::new(
        cycle_config::<M>(s),
        OdriveCanSimple::default(),
        Instant::ZERO,
    );
    // SIGINT and SIGTERM only set a flag; the loop looks at it once a period.
    let interrupted =
        rt::stop_on_signals().map_err(|e| format!("cannot handle SIGINT and SIGTERM: {e}"))?;
    let mut health = [[DriveHealth::Unknown; M]; JOINTS];
    let mut events = Vec::new();
    let mut isolation_events = Vec::new();
    let mut periods = 0u64;
    let mut last_now = Instant::ZERO;
    let run_for = Duration::from_micros((s.duration_s * 1e6).round() as u64);
    let mut note = |now: Instant,
                    rep: &cycle::CycleReport<S, JOINTS, M>,
                    law: &Boxed<S>,
                    periods: &mut u64| {
        *periods += 1;
        // Said as it happens (stderr), for the operator watching, and in the report at the end.
        for (i, j, e) in crate::sim::events_of(&rep.isolation) {
            let line = format!(
                "{:.3} s: {}",
                now.as_micros() as f64 * 1e-6,
                crate::sim::isolation_line(s, i, j, &e)
            );
            eprintln!("isolation: {line}");
            isolation_events.push(line);
        }
        let changed = note_health(
            &mut health,
            &rep.health,
            now.as_micros() as f64 * 1e-6,
            &mut events,
        );
        if let Some(l) = live.as_deref_mut() {
            for &(_, i, j, h) in changed {
                l.health(now, i, j, h);
            }
            l.cycle(now, &cycle_json(now, rep, law));
        }
    };
    let done = |now: Instant, phase: Phase| match phase {
        Phase::Running { t0 } => now.saturating_since(t0) >= run_for,
        Phase::Stopped(_) => true,
        Phase::Starting { .. } | Phase::Holding { .. } => false,
    };
    let stop_now = || interrupted.load(Ordering::Relaxed);
    let outcome: Result<Option<Timing>, String> = match mode {
        Mode::Lockstep => (|| {
            let mut pending = VecDeque::new();
            let mut last: Option<u32> = None;
            let mut waited = StdDuration::ZERO;
            loop {
                if stop_now() {
                    return Ok(None);
                }
                // The drives may start after the controller: wait longer for the first sync.
                let wait = if last.is_none() {
                    6 * LOCKSTEP_TIMEOUT
                } else {
                    LOCKSTEP_TIMEOUT
                };
                // In slices, so that a signal is seen while waiting.
                let slice = StdDuration::from_millis(100);
                let Some(r) = bus.recv_timeout(slice) else {
                    waited += slice;
                    if waited >= wait {
                        return Err("lockstep: no Sim_Sync in time; is `host-sim drives --mode lockstep` running on this interface?".to_string());
                    }
                    continue;
                };
                waited = StdDuration::ZERO;
                match r {
                    Received::Lockstep {
                        sync: true,
                        k: SIM_DONE,
                    } => return Ok(None),
                    // A repeated sync (the drives resend when unsure we heard): answer, don't rerun.
                    Received::Lockstep { sync: true, k } if last.is_some_and(|l| k <= l) => {
                        bus.send_lockstep(false, k)
                            .map_err(|e| format!("sending Sim_Ack: {e}"))?;
                    }
                    Received::Lockstep { sync: true, k } => {
                        last = Some(k);
                        let now = Instant::ZERO
                            + Duration::from_micros(u64::from(k) * period.as_micros());
                        last_now = now;
                        let rep = cycle.poll(
                            now,
                            Duration::ZERO,
                            &mut Buffered {
                                rx: &mut pending,
                                sock: &mut bus,
                            },
                            &mut law,
                        );
                        note(now, &rep, &law, &mut periods);
                        bus.send_lockstep(false, k)
                            .map_err(|e| format!("sending Sim_Ack: {e}"))?;
                    }
                    Received::Lockstep { sync: false, .. } => {}
                    Received::Frame(f) => pending.push_back(f),
                }
            }
        })(),
        Mode::Realtime => {
            let start = rt::now();
            let t = rt::periodic(period, |wall_now, late| {
                let now = Instant::ZERO + wall_now.saturating_since(start);
                last_now = now;
                if stop_now() {
                    return false;
                }
                let rep = cycle.poll(now, late, &mut bus, &mut law);
                note(now, &rep, &law, &mut periods);
                !done(now, rep.phase)
            });
            Ok(Some(t))
        }
    };
    // Whatever ended the run (its end, a signal, an error above), the drives get zero torque and
    // Estop before the process goes, and we wait to see those frames on the bus: a real ODrive
    // ships with its watchdog off and would hold the last torque it was given.
    let (stop_sent, stop_seen) = stop_drives(&mut cycle, &mut bus, last_now);
    let timing = outcome?;
    let phase = cycle.phase();
    Ok(ControllerRun {
        periods,
        phase,
        fault: match phase {
            Phase::Stopped(CycleFault::StopRequested) | Phase::Running { .. } => None,
            Phase::Stopped(fault) | Phase::Holding { fault, .. } => Some(fault),
            Phase::Starting { .. } => None,
        },
        interrupted: interrupted.load(Ordering::Relaxed),
        stop_frames: (stop_sent, stop_seen),
        tx_frames: cycle.tx.frames(),
        rx_frames: cycle.rx.frames(),
        rejected: cycle.rejected,
        unknown_node: cycle.unknown_node,
        saturated_periods: cycle.saturated_periods,
        health_events: events,
        reallocate: s.isolation.reallocate,
        isolation_events,
        timing,
    })
}

/// A bus end that records what it sends.
struct Recording<'a> {
    sock: &'a mut SocketBus,
    sent: Vec<RawFrame>,
}

impl Bus for Recording<'_> {
    fn try_recv(&mut self) -> Option<RawFrame> {
        self.sock.try_recv()
    }
    fn try_send(&mut self, f: &RawFrame) -> Result<(), BusError> {
        self.sock.try_send(f)?;
        self.sent.push(*f);
        Ok(())
    }
}

/// The cycle's safe stop on the shell's request, confirmed on the bus: the socket is asked for
/// its own frames back (CAN_RAW_RECV_OWN_MSGS), which SocketCAN delivers once they were sent.
/// Returns (frames queued, frames seen on the bus within 500 ms); nothing is sent when the
/// cycle had already stopped (it sent its stop then).
fn stop_drives<const M: usize>(
    cycle: &mut Cycle<OdriveCanSimple, JOINTS, M>,
    bus: &mut SocketBus,
    now: Instant,
) -> (usize, usize) {
    if matches!(cycle.phase(), Phase::Stopped(_)) {
        return (0, 0);
    }
    let echo = bus.receive_own_frames(true).is_ok();
    let mut rec = Recording {
        sock: bus,
        sent: Vec::new(),
    };
    cycle.shutdown(&mut rec, now);
    let mut left = rec.sent;
    let queued = left.len();
    let deadline = std::time::Instant::now() + StdDuration::from_millis(500);
    while echo && !left.is_empty() {
        let wait = deadline.saturating_duration_since(std::time::Instant::now());
        let Some(r) = bus.recv_timeout(wait) else {
            break;
        };
        if let Some(k) = left.iter().position(|x| Received::Frame(*x) == r) {
            left.remove(k);
        }
    }
    let seen = queued - left.len();
    eprintln!(
        "controller: stop sent: zero torque and Estop to every drive, {seen} of {queued} frames seen on the bus"
    );
    (queued, seen)
}

impl ControllerRun {
    /// A short report for the terminal.
    pub fn report(&self) -> String {
        let mut out = format!(
            "controller: {} periods, phase {:?}; {} frames sent, {} received, {} rejected, {} from unknown nodes; commands clamped to the drives' limits in {:?} periods (per joint)\n",
            self.periods,
            self.phase,
            self.tx_frames,
            self.rx_frames,
            self.rejected,
            self.unknown_node,
            self.saturated_periods
        );
        if let Some(t) = &self.timing {
            out += &format!(
                "timing: wake-up latency p50 {} us, p99 {} us, p99.9 {} us, max {} us; cycle time p50 {} us, max {} us; {} periods missed\n",
                t.latency.quantile(0.5),
                t.latency.quantile(0.99),
                t.latency.quantile(0.999),
                t.latency.max(),
                t.exec.quantile(0.5),
                t.exec.max(),
                t.missed
            );
        }
        for (t, i, j, h) in &self.health_events {
            out += &format!("drive: {t:.3} s: joint {} drive {}: {h:?}\n", i + 1, j + 1);
        }
        out += crate::summary::reallocation_line(self.reallocate);
        for e in &self.isolation_events {
            out += &format!("isolation: {e}\n");
        }
        if self.stop_frames.0 > 0 {
            out += &format!(
                "stop: zero torque and Estop to every drive, {} of {} frames seen on the bus{}\n",
                self.stop_frames.1,
                self.stop_frames.0,
                if self.interrupted {
                    " (on a signal)"
                } else {
                    ""
                }
            );
        }
        if let Some(f) = self.fault {
            out += &format!("fault: {f}\n");
        }
        out
    }
}
