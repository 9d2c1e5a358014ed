//! The real-time loop's timing check, deterministically: one control period is made slow on
//! purpose, and the timing fault must latch in the very next period (zero torque and Estop).
//!
//! This test runs without SCHED_FIFO on a shared, non-real-time kernel whose wake-ups are
//! sometimes milliseconds late, so the allowed lateness is set to 20 ms and the slow step takes
//! 50 ms: the injected overrun always trips the check and ordinary jitter never does.

use std::collections::VecDeque;

use canproto::OdriveCanSimple;
use cycle::{ControlLaw, Cycle, CycleFault, Duration, Instant, LawOutput, Phase};
use host_sim::law::{self, BoxedLaw};
use host_sim::rt;
use host_sim::sim::{Duplex, cycle_config, emulated_arm};
use host_sim::{ControllerKind, Precision, Scenario};

/// The paper's law, with one step that takes 50 ms.
struct SlowOnce {
    inner: BoxedLaw,
    calls: u32,
    slow_at: u32,
}

impl ControlLaw<2> for SlowOnce {
    fn step(&mut self, t: Duration, q: &[f32; 2], qd: &[f32; 2]) -> LawOutput<2> {
        self.calls += 1;
        if self.calls == self.slow_at {
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
        self.inner.step(t, q, qd)
    }
}

#[test]
fn a_slow_step_latches_the_timing_fault_within_one_period() {
    let s = Scenario::paper();
    let mut arm = emulated_arm::<2>(&s);
    let mut cfg = cycle_config::<2>(&s);
    cfg.max_lateness = Duration::from_millis(20);
    let mut cycle = Cycle::new(cfg, OdriveCanSimple::default(), Instant::ZERO);
    let inner = law::build(&s, ControllerKind::Paper, Precision::F32).unwrap();
    let mut law = SlowOnce {
        inner,
        calls: 0,
        slow_at: 50,
    };
    let (mut up, mut down) = (VecDeque::new(), VecDeque::new());
    let start = rt::now();
    let mut phases = Vec::new();
    let mut periods_running = 0u32;
    rt::periodic(Duration::from_millis(1), |wall, late| {
        let now = Instant::ZERO + wall.saturating_since(start);
        arm.emit(
            now,
            &mut Duplex {
                rx: &mut down,
                tx: &mut up,
            },
        );
        let rep = cycle.poll(
            now,
            late,
            &mut Duplex {
                rx: &mut up,
                tx: &mut down,
            },
            &mut law,
        );
        while let Some(f) = down.pop_front() {
            arm.receive(now, &f);
        }
        arm.advance(now, 1e-3);
        if rep.law.is_some() || matches!(rep.phase, Phase::Stopped(_)) {
            periods_running += 1;
            phases.push((law.calls, rep.phase));
        }
        periods_running < 60
    });
    // The law ran 50 times: the 50th was slow, and the period after it stopped the cycle.
    let stopped = phases
        .iter()
        .position(|(_, p)| matches!(p, Phase::Stopped(_)))
        .expect("timing fault latched");
    assert_eq!(phases[stopped - 1].0, 50, "{phases:?}");
    assert_eq!(law.calls, 50, "no law step after the fault");
    match phases[stopped].1 {
        Phase::Stopped(CycleFault::TimingViolation { late_us }) => {
            assert!(late_us >= 49_000, "late {late_us} us")
        }
        other => panic!("{other:?}"),
    }
    // The drives got Estop: every axis is idle.
    for d in arm.drives().iter().flatten() {
        assert_eq!(d.state(), canproto::AxisState::Idle);
    }
}
