//! The closed loop on the host, on virtual time and through the drive protocol: each period the
//! emulated drives put their heartbeats and encoder reports on an in-process bus, the control
//! cycle (the same `cycle` code the MCU runs) decodes them, runs the law and sends
//! Set_Input_Torque to every drive of each joint ([15]), the drives take their frames, and the
//! plant integrates the period with what the drives really deliver. One trace row per period of
//! physics time, which starts when the brakes release at the first torque command.
//!
//! Nothing here reads a clock except to report `wall_s`; a run is bit-for-bit repeatable.

use std::collections::VecDeque;
use std::time::Instant as WallInstant;

use canproto::{NodeId, OdriveCanSimple, RawFrame};
use cycle::{
    Bus, BusError, BusMeter, Cycle, CycleConfig, CycleFault, DriveHealth, Duration, Instant, Phase,
};
use drive_emu::{ArmConfig, BusFaults, EmulatedArm, OdriveConfig, XorShift};
use manipulator::{Drive, Plant, PlantState};

use crate::law::{BoxedLaw, ControllerKind};
use crate::scenario::{JOINTS, MAX_DRIVES, Precision, Scenario, faults_on};
use crate::trace::Trace;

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
}

/// Everything one run produced.
#[derive(Debug)]
pub struct RunResult {
    /// One row per control period of physics time.
    pub trace: Trace,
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
}

/// An in-process bus end: frames sent go to `tx`, frames received come from `rx`.
#[derive(Debug)]
pub struct Duplex<'a> {
    /// Frames to receive.
    pub rx: &'a mut VecDeque<RawFrame>,
    /// Frames sent.
    pub tx: &'a mut VecDeque<RawFrame>,
}

impl Bus for Duplex<'_> {
    fn try_recv(&mut self) -> Option<RawFrame> {
        self.rx.pop_front()
    }

    fn try_send(&mut self, frame: &RawFrame) -> Result<(), BusError> {
        self.tx.push_back(*frame);
        Ok(())
    }
}

/// Runs scenario `s` with `law`; `progress` is called with the fraction done every 1000 periods.
pub fn run(
    s: &Scenario,
    law: BoxedLaw,
    controller: ControllerKind,
    precision: Precision,
    progress: &mut dyn FnMut(f64),
) -> Result<RunResult, String> {
    let start = WallInstant::now();
    let mut r = match s.drives_per_joint() {
        1 => run_m::<1>(s, law, progress),
        2 => run_m::<2>(s, law, progress),
        3 => run_m::<3>(s, law, progress),
        _ => run_m::<MAX_DRIVES>(s, law, progress),
    }?;
    r.controller = controller;
    r.precision = precision;
    r.wall_s = start.elapsed().as_secs_f64();
    Ok(r)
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
    }
}

/// The emulated arm (plant, drives, faults) of scenario `s` with `M` drives per joint.
pub fn emulated_arm<const M: usize>(
    s: &Scenario,
) -> EmulatedArm<f64, manipulator::TwoLinkArm<f64>, JOINTS, M> {
    let b = &s.bus;
    let period_us = (s.dt_s() * 1e6).round() as u64;
    let encoder_us = (1e6 / b.encoder_hz).round() as u64;
    let drives: [[Drive<f64>; M]; JOINTS] = core::array::from_fn(|i| {
        core::array::from_fn(|j| {
            let limit = s
                .drive_limits_nm
                .get(i)
                .and_then(|d| d.get(j))
                .copied()
                .unwrap_or(1.0);
            let mut d =
                Drive::new(limit).unwrap_or_else(|| unreachable!("limits are validated > 0"));
            for w in faults_on(&s.faults, i, j).filter_map(|f| f.drive_window()) {
                // The scenario checks the count per drive.
                let _ = d.add_fault(w);
            }
            d
        })
    });
    let init = PlantState {
        q_rad: s.q0_rad,
        q_dot_rad_s: s.q_dot0_rad_s,
    };
    let plant = Plant::new(s.arm, init, drives, s.plant_substeps);
    let cfg = ArmConfig {
        drives: core::array::from_fn(|i| {
            core::array::from_fn(|j| OdriveConfig {
                node: node(b.node_ids[i][j]),
                heartbeat_period: Duration::from_millis(b.heartbeat_ms),
                encoder_period: Duration::from_micros(encoder_us),
                // Drive j reports j periods after drive 0: the drives of a joint take turns.
                encoder_phase: Duration::from_micros((j as u64 * period_us) % encoder_us),
                watchdog_timeout: Duration::from_millis(b.watchdog_ms),
                rad_per_turn: core::f32::consts::TAU,
            })
        }),
        can_faults: core::array::from_fn(|i| {
            core::array::from_fn(|j| {
                let mut v = heapless::Vec::new();
                for w in faults_on(&s.faults, i, j).filter_map(|f| f.can_window()) {
                    let _ = v.push(w);
                }
                v
            })
        }),
        bus_faults: BusFaults {
            drop_rate: b.drop_rate,
            delay_rate: b.delay_rate,
            delay: Duration::from_micros(b.delay_us),
            rng: XorShift::new(b.seed),
        },
    };
    EmulatedArm::new(plant, cfg)
}

/// Appends one trace row: the plant's state `st` at physics time `t` (before the period), the
/// command sent, the law's diagnostics if known, and the torques delivered over the period.
pub fn record<const M: usize>(
    trace: &mut Trace,
    s: &Scenario,
    t: f64,
    st: &PlantState<f64, JOINTS>,
    command_nm: Option<[f64; JOINTS]>,
    law: Option<&cycle::LawOutput<JOINTS>>,
    tq: &manipulator::StepTorques<f64, JOINTS, M>,
) {
    let r = s.reference.sample::<f64>(t);
    let row = trace.push_row();
    row.push(t);
    for i in 0..JOINTS {
        let b = s.controller.joints[i].bounds.sample(t);
        let d = |f: fn(&cycle::LawOutput<JOINTS>) -> [f32; JOINTS]| {
            law.map_or(f64::NAN, |o| f64::from(f(o)[i]))
        };
        row.extend_from_slice(&[
            st.q_rad[i],
            r.q_rad[i],
            st.q_rad[i] - r.q_rad[i],
            b.lo,
            b.hi,
            command_nm.map_or(0.0, |c| c[i]),
            tq.joint_nm[i],
            d(|o| o.h_hat),
            d(|o| o.lambda_hat),
            d(|o| o.w_norm),
        ]);
    }
    for i in 0..JOINTS {
        row.extend_from_slice(&tq.drive_nm[i]);
    }
}

fn run_m<const M: usize>(
    s: &Scenario,
    mut law: BoxedLaw,
    progress: &mut dyn FnMut(f64),
) -> Result<RunResult, String> {
    let period = Duration::from_micros((s.dt_s() * 1e6).round() as u64);
    let dt = s.dt_s();
    let steps = s.steps();
    let mut arm = emulated_arm::<M>(s);
    let mut cycle = Cycle::new(
        cycle_config::<M>(s),
        OdriveCanSimple::default(),
        Instant::ZERO,
    );
    let (mut to_host, mut to_drives) = (VecDeque::new(), VecDeque::new());
    let mut trace = Trace::new(JOINTS, M, steps);
    let mut fault = None;
    let mut now = Instant::ZERO;
    // Start-up over the bus is bounded by its timeout; after that the cycle has stopped.
    let startup_limit =
        Instant::ZERO + Duration::from_millis(s.bus.startup_timeout_ms) + period + period;
    let mut rows = 0usize;
    let mut health = [[DriveHealth::Unknown; M]; JOINTS];
    let mut health_events = Vec::new();
    while rows < steps {
        arm.emit(
            now,
            &mut Duplex {
                rx: &mut to_drives,
                tx: &mut to_host,
            },
        );
        let rep = cycle.poll(
            now,
            Duration::ZERO,
            &mut Duplex {
                rx: &mut to_host,
                tx: &mut to_drives,
            },
            law.as_mut(),
        );
        if fault.is_none()
            && let Phase::Stopped(f) = rep.phase
        {
            if arm.released_at().is_none() {
                return Err(format!("start-up over the bus failed: {f}"));
            }
            fault = Some((arm.physics_s(now), f));
        }
        while let Some(f) = to_drives.pop_front() {
            arm.receive(now, &f);
        }
        for i in 0..JOINTS {
            for j in 0..M {
                if rep.health[i][j] != health[i][j] {
                    health[i][j] = rep.health[i][j];
                    health_events.push((arm.physics_s(now), i, j, health[i][j]));
                }
            }
        }
        let st = *arm.plant().state();
        let t = arm.physics_s(now);
        match arm.advance(now, dt) {
            Some(tq) => {
                record(
                    &mut trace,
                    s,
                    t,
                    &st,
                    rep.command_nm.map(|c| c.map(f64::from)),
                    rep.law.as_ref(),
                    &tq,
                );
                rows += 1;
                if rows.is_multiple_of(1000) {
                    progress(rows as f64 / steps as f64);
                }
            }
            None if now > startup_limit => {
                let why = fault.map_or(
                    "the drives did not release their brakes".to_string(),
                    |(_, f)| f.to_string(),
                );
                return Err(format!("start-up over the bus failed: {why}"));
            }
            None => {}
        }
        now += period;
    }
    let released = arm.released_at();
    Ok(RunResult {
        trace,
        controller: ControllerKind::Paper,
        precision: Precision::F64,
        sim_s: rows as f64 * dt,
        wall_s: 0.0,
        startup_s: released.map(|r| r.saturating_since(Instant::ZERO).as_secs_f64()),
        fault,
        bus: BusStats {
            drives_tx: arm.tx,
            cycle_tx: cycle.tx,
            rejected: cycle.rejected,
            unknown_node: cycle.unknown_node,
            dropped: arm.dropped,
            delayed: arm.delayed_count,
            elapsed_s: now.saturating_since(Instant::ZERO).as_secs_f64(),
        },
        health_events,
    })
}
