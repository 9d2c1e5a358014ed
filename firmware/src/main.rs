//! The firmware: the paper's controller in the control cycle, run by a 1 kHz interrupt, all state
//! in statics, f32 everywhere, no allocator. Boards differ only in `board/`:
//!
//! | feature | board | bus | log |
//! |---|---|---|---|
//! | `qemu` (default) | QEMU `mps2-an386`, Cortex-M4 with FPU | in-memory loopback to the emulated drives and arm on the same chip | semihosting |
//! | `stm32f405` | STM32F405 at 168 MHz (ODrive v3's MCU class) | bxCAN1, PB8 RX / PB9 TX, 1 Mbit/s | RTT |
//! The panic handler commands zero torque and Estop to every drive, then halts.
//!
//! Built for a host (as `cargo doc --workspace` does) the board code compiles and is documented,
//! but `main` only says where the firmware runs: there it links `std`, whatever other workspace
//! members enable in the shared dependencies, so its panic handler cannot collide with std's.
#![cfg_attr(target_os = "none", no_std)]
#![cfg_attr(target_os = "none", no_main)]

mod app;
mod logger;
mod slot;
mod stack;

#[cfg(all(feature = "qemu", feature = "stm32f405"))]
compile_error!(
    "choose one board: the default `qemu`, or --no-default-features --features stm32f405"
);
#[cfg(not(any(feature = "qemu", feature = "stm32f405")))]
compile_error!(
    "no board selected: the default `qemu`, or --no-default-features --features stm32f405"
);

#[cfg_attr(feature = "qemu", path = "board/qemu.rs")]
#[cfg_attr(feature = "stm32f405", path = "board/stm32f405.rs")]
mod board;

#[cfg(target_os = "none")]
#[cortex_m_rt::entry]
fn main() -> ! {
    board::run()
}

#[cfg(not(target_os = "none"))]
fn main() {
    eprintln!(
        "this is the Cortex-M4F firmware: build it with `cargo fw` and run it with `cargo fw-run`"
    );
    std::process::exit(2);
}

#[cfg(target_os = "none")]
#[panic_handler]
fn panic(info: &core::panic::PanicInfo<'_>) -> ! {
    log::error!("panic: {}", info.message());
    board::emergency_stop();
    loop {
        cortex_m::asm::wfi();
    }
}
