//! The firmware: the paper's controller in the control cycle, run by a 1 kHz interrupt, all state
//! in statics, f32 everywhere, no allocator. Boards differ only in `board/`:
//!
//! | feature | board | bus | log |
//! |---|---|---|---|
//! | `qemu` (default) | QEMU `mps2-an386`, Cortex-M4 with FPU | in-memory loopback to the emulated drives and arm on the same chip | semihosting |
//!
//! (The STM32F405 board module, bxCAN at 1 Mbit/s and RTT, is the next step; see the README.)
//! The panic handler commands zero torque and Estop to every drive, then halts.
#![no_std]
#![no_main]

mod app;
mod logger;
mod stack;

#[cfg(not(feature = "qemu"))]
compile_error!("no board selected: build with the default feature `qemu`");

#[path = "board/qemu.rs"]
mod board;

#[cortex_m_rt::entry]
fn main() -> ! {
    board::run()
}

#[panic_handler]
fn panic(info: &core::panic::PanicInfo<'_>) -> ! {
    log::error!("panic: {}", info.message());
    board::emergency_stop();
    loop {
        cortex_m::asm::wfi();
    }
}
