//! A bare `thumbv7em-none-eabihf` binary that runs the whole closed loop of the product on the
//! chip (emulated drives and arm, the bus, the control cycle, the paper's controller in f32,
//! J = 2, N = 256 grid), linked with **no global allocator**. If anything in `ctrl`,
//! `manipulator`, `canproto`, `cycle` or `drive-emu` used `alloc`, this would fail to link
//! ("no global memory allocator found"). It is built by the test command, never run: the
//! firmware that runs on the chip is its own crate.
#![no_std]
#![no_main]
// The entry point must be exported unmangled for the linker.
#![allow(unsafe_code)]

use core::hint::black_box;
use core::panic::PanicInfo;

use canproto::{NodeId, OdriveCanSimple, RawFrame};
use ctrl::{Config, Controller, GridBasis, Reference, TickReference};
use cycle::{Bus, BusError, ControlLaw, Cycle, CycleConfig, Duration, Instant, LawOutput};
use drive_emu::{ArmConfig, BusFaults, EmulatedArm, OdriveConfig};
use heapless::Deque;
use manipulator::{Drive, FaultKind, FaultWindow, Plant, PlantState, TwoLinkArm};

struct Half<'a> {
    rx: &'a mut Deque<RawFrame, 32>,
    tx: &'a mut Deque<RawFrame, 32>,
}

impl Bus for Half<'_> {
    fn try_recv(&mut self) -> Option<RawFrame> {
        self.rx.pop_front()
    }
    fn try_send(&mut self, f: &RawFrame) -> Result<(), BusError> {
        self.tx.push_back(*f).map_err(|_| BusError::Full)
    }
}

struct Law(Controller<f32, 2, 256>, TickReference<f32, 2>);

impl ControlLaw<2> for Law {
    fn step(&mut self, t: Duration, q: &[f32; 2], qd: &[f32; 2]) -> LawOutput<2> {
        let out = self.0.step(
            t.as_micros() as f32 * 1e-6,
            q,
            qd,
            &self.1.sample_us(t.as_micros()),
        );
        LawOutput {
            command_nm: out.command_nm,
            fault: out.fault,
            h_hat: out.joints.map(|d| d.h_hat_nm),
            lambda_hat: out.joints.map(|d| d.lambda_hat),
            // |W_hat| costs a pass over the weights; the MCU does not spend it every period.
            w_norm: [f32::NAN; 2],
        }
    }
}

fn node(k: u8) -> NodeId {
    NodeId::new(k).unwrap_or_else(|| halt())
}

/// Entry point: the closed loop of the paper's scenario through the protocol, forever.
#[unsafe(no_mangle)]
pub extern "C" fn _start() -> ! {
    let Ok(c) =
        Controller::<f32, 2, 256>::new(Config::paper(1e-3), GridBasis::paper(), [0.2, -0.2])
    else {
        halt()
    };
    let mut law = Law(c, Reference::paper().ticked());
    let d = || Drive::new(50.0f32).unwrap_or_else(|| halt());
    let (a, mut b, e, mut f) = (d(), d(), d(), d());
    let stuck = |t: f32| FaultWindow {
        kind: FaultKind::Stuck { torque_nm: t },
        start_s: 5.0,
        end_s: Some(10.0),
    };
    let _ = b.add_fault(stuck(-5.0));
    let _ = f.add_fault(stuck(-2.0));
    let state = PlantState {
        q_rad: [0.2f32, 1.8],
        q_dot_rad_s: [0.0, 0.0],
    };
    let plant = Plant::new(TwoLinkArm::paper(), state, [[a, b], [e, f]], 10);
    let ids = [[1, 2], [3, 4]];
    let cfg = ArmConfig {
        drives: core::array::from_fn(|i| {
            core::array::from_fn(|j| OdriveConfig {
                node: node(ids[i][j]),
                heartbeat_period: Duration::from_millis(100),
                encoder_period: Duration::from_millis(2),
                encoder_phase: Duration::from_millis(j as u64),
                watchdog_timeout: Duration::from_millis(200),
                rad_per_turn: core::f32::consts::TAU,
            })
        }),
        can_faults: Default::default(),
        bus_faults: BusFaults::NONE,
    };
    let mut arm = EmulatedArm::new(plant, cfg);
    let ccfg = CycleConfig {
        nodes: ids.map(|r| r.map(node)),
        encoder_max_age: Duration::from_millis(3),
        heartbeat_timeout: Duration::from_millis(350),
        startup_timeout: Duration::from_millis(1000),
        max_lateness: Duration::from_micros(500),
        retry: Duration::from_millis(100),
    };
    let mut cycle = Cycle::new(ccfg, OdriveCanSimple::default(), Instant::ZERO);
    let (mut up, mut down) = (Deque::new(), Deque::new());
    let mut now = Instant::ZERO;
    loop {
        arm.emit(
            now,
            &mut Half {
                rx: &mut down,
                tx: &mut up,
            },
        );
        black_box(cycle.poll(
            now,
            Duration::ZERO,
            &mut Half {
                rx: &mut up,
                tx: &mut down,
            },
            &mut law,
        ));
        while let Some(fr) = down.pop_front() {
            arm.receive(now, &fr);
        }
        black_box(arm.advance(now, 1e-3));
        now += Duration::from_millis(1);
    }
}

fn halt() -> ! {
    loop {
        core::hint::spin_loop();
    }
}

#[panic_handler]
fn panic(_: &PanicInfo) -> ! {
    halt()
}
