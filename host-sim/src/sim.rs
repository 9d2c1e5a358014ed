//! The closed loop on the host, on virtual time: each control period the law reads the arm's
//! q and q_dot, every drive of joint i gets the law's command v_i ([15]), the drives deliver
//! what their faults let them, and the plant integrates the period. One trace row per period.
//!
//! Nothing here reads a clock except to report `wall_s`; a run is bit-for-bit repeatable.

use std::time::Instant;

use manipulator::{Drive, Plant, PlantState};

use crate::law::{ControlLaw, ControllerKind};
use crate::scenario::{JOINTS, MAX_DRIVES, Precision, Scenario};
use crate::trace::Trace;

/// Everything one run produced.
#[derive(Debug)]
pub struct RunResult {
    /// One row per control period.
    pub trace: Trace,
    /// Controller that ran.
    pub controller: ControllerKind,
    /// Its precision.
    pub precision: Precision,
    /// Simulated time, s.
    pub sim_s: f64,
    /// Wall time of the loop, s.
    pub wall_s: f64,
    /// Time at which the controller latched a fault, if it did, and the fault.
    pub fault: Option<(f64, ctrl::Fault)>,
}

/// Runs scenario `s` with `law`; `progress` is called with the fraction done every 1000 periods.
pub fn run(
    s: &Scenario,
    law: &mut dyn ControlLaw,
    controller: ControllerKind,
    precision: Precision,
    progress: &mut dyn FnMut(f64),
) -> RunResult {
    let start = Instant::now();
    let trace = match s.drives_per_joint() {
        1 => run_m::<1>(s, law, progress),
        2 => run_m::<2>(s, law, progress),
        3 => run_m::<3>(s, law, progress),
        _ => run_m::<MAX_DRIVES>(s, law, progress),
    };
    let (trace, fault) = trace;
    RunResult {
        trace,
        controller,
        precision,
        sim_s: s.steps() as f64 * s.dt_s(),
        wall_s: start.elapsed().as_secs_f64(),
        fault,
    }
}

fn run_m<const M: usize>(
    s: &Scenario,
    law: &mut dyn ControlLaw,
    progress: &mut dyn FnMut(f64),
) -> (Trace, Option<(f64, ctrl::Fault)>) {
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
            for f in s.faults.iter().filter(|f| f.joint == i && f.drive == j) {
                // The scenario checks the count per drive.
                let _ = d.add_fault(f.window);
            }
            d
        })
    });
    let init = PlantState {
        q_rad: s.q0_rad,
        q_dot_rad_s: s.q_dot0_rad_s,
    };
    let mut plant = Plant::new(s.arm, init, drives, s.plant_substeps);
    let dt = s.dt_s();
    let steps = s.steps();
    let mut trace = Trace::new(JOINTS, M, steps);
    let mut fault = None;
    for k in 0..steps {
        let t = k as f64 * dt;
        let st = *plant.state();
        let out = law.step(t, &st.q_rad, &st.q_dot_rad_s, &s.reference);
        if fault.is_none() {
            fault = out.fault.map(|f| (t, f));
        }
        let commands = out.command_nm.map(|v| [v; M]);
        let tq = plant.step(t, &commands, dt);
        let r = s.reference.sample::<f64>(t);
        let row = trace.push_row();
        row.push(t);
        for i in 0..JOINTS {
            let b = s.controller.joints[i].bounds.sample(t);
            row.extend_from_slice(&[
                st.q_rad[i],
                r.q_rad[i],
                st.q_rad[i] - r.q_rad[i],
                b.lo,
                b.hi,
                out.command_nm[i],
                tq.joint_nm[i],
                out.h_hat[i],
                out.lambda_hat[i],
                out.w_norm[i],
            ]);
        }
        for i in 0..JOINTS {
            row.extend_from_slice(&tq.drive_nm[i]);
        }
        if k % 1000 == 999 {
            progress((k + 1) as f64 / steps as f64);
        }
    }
    (trace, fault)
}
