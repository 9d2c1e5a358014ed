//! The control cycle fed any frames and any law outputs, period after period: never a panic,
//! never a command that is not finite or beyond its drive's limit, and nothing but the stop
//! (zero torque, Estop) once it has stopped.
#![no_main]

use canproto::{Message, NodeId, OdriveCanSimple, RawFrame};
use ctrl::JointDiag;
use cycle::{
    ControlLaw, Cycle, CycleConfig, FeedbackLimits, FunnelPolicy, LawOutput, OnOutside, Phase,
    Recovery,
};
use libfuzzer_sys::fuzz_target;
use seam::{Bus, BusError, Duration, Instant};

const LIMIT_NM: [f32; 2] = [2.0, 1.0];

/// The law says whatever the input says.
struct Scripted(f32);

impl ControlLaw<1> for Scripted {
    type Scalar = f32;

    fn step(&mut self, _t: Duration, _q: &[f32; 1], _qd: &[f32; 1]) -> LawOutput<f32, 1> {
        LawOutput {
            command_nm: [self.0],
            fault: None,
            outside: None,
            // The joint check's trigger sees whatever the input says too.
            error_rad: [self.0],
        }
    }

    fn diagnostics(&self) -> [JointDiag<f32>; 1] {
        [JointDiag::zero()]
    }
}

#[derive(Default)]
struct Wire {
    rx: Vec<RawFrame>,
    tx: Vec<RawFrame>,
}

impl Bus for Wire {
    fn try_recv(&mut self) -> Option<RawFrame> {
        self.rx.pop()
    }
    fn try_send(&mut self, f: &RawFrame) -> Result<(), BusError> {
        self.tx.push(*f);
        Ok(())
    }
}

fn node(k: u8) -> NodeId {
    NodeId::new(k).unwrap_or_else(|| unreachable!())
}

fuzz_target!(|data: &[u8]| {
    let cfg = CycleConfig::<1, 2> {
        nodes: [[node(1), node(2)]],
        encoder_max_age: Duration::from_millis(3),
        heartbeat_timeout: Duration::from_millis(350),
        startup_timeout: Duration::from_millis(1000),
        max_lateness: Duration::from_micros(500),
        retry: Duration::from_millis(100),
        torque_limit_nm: [LIMIT_NM],
        feedback: [FeedbackLimits {
            pos_min_rad: -4.0,
            pos_max_rad: 4.0,
            max_speed_rad_s: 20.0,
            max_jump_rad: 0.05,
        }],
        funnel: FunnelPolicy {
            on_outside: OnOutside::Stop,
            hold: Duration::from_millis(5),
            hold_kp_nm_rad: [1.0],
            hold_kd_nm_s_rad: [0.1],
        },
        feedback_hold: Duration::from_millis(5),
        encoder_latency: Duration::ZERO,
        recovery: Recovery {
            max_attempts: 2,
            settle: Duration::from_millis(5),
        },
        isolation: cycle::IsolationConfig::DEFAULT,
        // On, in short periods, self-testing: the input reaches its excitation and verdicts.
        joint_check: cycle::JointCheckConfig {
            enabled: true,
            bucket_periods: 1,
            half_periods: [3],
            lag_periods: 1,
            holdoff_periods: 2,
            retest_periods: 10,
            self_test_periods: 20,
            excitation_nm: [0.5],
            ..cycle::JointCheckConfig::DEFAULT
        },
    };
    let mut c = Cycle::new(cfg, OdriveCanSimple::default(), Instant::ZERO);
    let mut bus = Wire::default();
    // Each 16-byte record is one period: lateness, the law's command, and one frame.
    for (k, r) in data.chunks_exact(16).take(3000).enumerate() {
        let late = Duration::from_micros(u64::from(r[0]) * 4);
        let command = f32::from_le_bytes([r[1], r[2], r[3], r[4]]);
        let id = u16::from_le_bytes([r[5], r[6]]) & 0x7FF;
        let len = usize::from(r[7] % 9).min(r.len() - 8);
        if let Some(f) = RawFrame::new(id, &r[8..8 + len]) {
            bus.rx.push(f);
        }
        let was_stopped = matches!(c.phase(), Phase::Stopped(_));
        bus.tx.clear();
        c.poll(Instant::from_micros(k as u64 * 1000), late, &mut bus, &mut Scripted(command));
        for f in &bus.tx {
            let Ok((n, m)) = Message::parse(f) else {
                panic!("the cycle sent a frame it cannot parse: {f:?}");
            };
            if let Message::SetInputTorque { torque_nm } = m {
                let limit = LIMIT_NM[usize::from(n.as_raw() == 2)];
                assert!(torque_nm.is_finite() && torque_nm.abs() <= limit, "{torque_nm} Nm to node {n:?}");
                if was_stopped {
                    assert_eq!(torque_nm, 0.0, "a torque after the stop");
                }
            } else if was_stopped {
                assert!(matches!(m, Message::Estop), "{m:?} after the stop");
            }
        }
    }
});
