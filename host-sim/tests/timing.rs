//! The real-time loop's timing check, deterministically: one control period is made slow on
//! purpose, and the timing fault must latch in the very next period (zero torque and Estop).
//!
//! This test runs without SCHED_FIFO on a shared, non-real-time kernel whose wake-ups are
//! sometimes milliseconds late, so the allowed lateness is set to 20 ms and the slow step takes
//! 50 ms: the injected overrun always trips the check and ordinary jitter never does.

use cycle::{ControlLaw, CycleFault, LawOutput, Phase};
use host_sim::law::{self, AnyLaw, Boxed};
use host_sim::rt;
use host_sim::sim::{closed_loop, cycle_config};
use host_sim::{ControllerKind, Precision, Scenario};
use seam::{Duration, Instant};

/// The paper's law, with one step that takes 50 ms.
struct SlowOnce {
    inner: Boxed<f32>,
    calls: u32,
    slow_at: u32,
}

impl ControlLaw<2> for SlowOnce {
    type Scalar = f32;

    fn step(&mut self, t: Duration, q: &[f32; 2], qd: &[f32; 2]) -> LawOutput<f32, 2> {
        self.calls += 1;
        if self.calls == self.slow_at {
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
        self.inner.step(t, q, qd)
    }

    fn diagnostics(&self) -> [ctrl::JointDiag<f32>; 2] {
        self.inner.diagnostics()
    }

    fn set_command_limits(&mut self, limits_nm: [f32; 2]) {
        self.inner.set_command_limits(limits_nm);
    }
}

#[test]
fn a_slow_step_latches_the_timing_fault_within_one_period() {
    let s = Scenario::paper();
    let mut cfg = cycle_config::<2>(&s);
    cfg.max_lateness = Duration::from_millis(20);
    let AnyLaw::F32(inner) = law::build(&s, ControllerKind::Paper, Precision::F32).unwrap() else {
        panic!("f32 law")
    };
    let law = SlowOnce {
        inner,
        calls: 0,
        slow_at: 50,
    };
    let mut cl = closed_loop(&s, cfg, law);
    let start = rt::now();
    let mut phases = Vec::new();
    let mut periods_running = 0u32;
    rt::periodic(Duration::from_millis(1), |wall, late| {
        let now = Instant::ZERO + wall.saturating_since(start);
        let rep = cl.step(now, late, &mut ()).report;
        if rep.law.is_some() || matches!(rep.phase, Phase::Stopped(_)) {
            periods_running += 1;
            phases.push((cl.law.calls, rep.phase));
        }
        periods_running < 60
    });
    // The law ran 50 times: the 50th was slow, and the period after it stopped the cycle.
    let stopped = phases
        .iter()
        .position(|(_, p)| matches!(p, Phase::Stopped(_)))
        .expect("timing fault latched");
    assert_eq!(phases[stopped - 1].0, 50, "{phases:?}");
    assert_eq!(cl.law.calls, 50, "no law step after the fault");
    match phases[stopped].1 {
        Phase::Stopped(CycleFault::TimingViolation { late_us }) => {
            assert!(late_us >= 49_000, "late {late_us} us")
        }
        other => panic!("{other:?}"),
    }
    // The drives got Estop: every axis is idle.
    for d in cl.drives.arm().drives().iter().flatten() {
        assert_eq!(d.state(), canproto::AxisState::Idle);
    }
}
