//! A bare `thumbv7em-none-eabihf` binary that instantiates the paper's controller (f32, J = 2,
//! N = 256 grid) and the simulated arm and runs their periods, linked with **no global
//! allocator**. If anything in `ctrl` or `manipulator` used `alloc`, this would fail to link
//! ("no global memory allocator found"). It is built by the test command, never run: the firmware
//! that runs on the chip is its own crate.
#![no_std]
#![no_main]
// The entry point must be exported unmangled for the linker.
#![allow(unsafe_code)]

use core::hint::black_box;
use core::panic::PanicInfo;

use ctrl::{Config, Controller, GridBasis, Reference};
use manipulator::{Drive, FaultKind, FaultWindow, Plant, PlantState, TwoLinkArm};

/// Entry point: the closed loop of the paper's scenario, forever.
#[unsafe(no_mangle)]
pub extern "C" fn _start() -> ! {
    let Ok(mut c) =
        Controller::<f32, 2, 256>::new(Config::paper(1e-3), GridBasis::paper(), [0.2, -0.2])
    else {
        halt()
    };
    let d = || Drive::new(50.0f32);
    let (Some(a), Some(mut b), Some(e), Some(mut f)) = (d(), d(), d(), d()) else {
        halt()
    };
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
    let mut plant = Plant::new(TwoLinkArm::paper(), state, [[a, b], [e, f]], 10);
    let reference = Reference::paper();
    let mut k: u32 = 0;
    loop {
        let t = k as f32 * 1e-3;
        let s = *plant.state();
        let out = c.step(t, &s.q_rad, &s.q_dot_rad_s, &reference.sample(f64::from(t)));
        black_box(plant.step(t, &out.command_nm.map(|v| [v; 2]), 1e-3));
        k = k.wrapping_add(1);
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
