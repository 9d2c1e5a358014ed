//! Worst stack depth, measured: cortex-m-rt's `paint-stack` fills the stack with 0xCCCCCCCC at
//! reset; the deepest word no longer holding the pattern marks the high-water mark.
#![allow(unsafe_code)]

unsafe extern "C" {
    static mut __sheap: u32;
    static mut _stack_start: u32;
}

/// Bytes of stack used so far (high-water mark).
pub fn used_bytes() -> usize {
    // Only the addresses of the linker symbols are taken, never a reference.
    let (bottom, top) = (
        &raw const __sheap as usize,
        &raw const _stack_start as usize,
    );
    let mut p = bottom;
    while p < top {
        // SAFETY: [bottom, top) is the stack region between the end of the statics and the initial
        // stack pointer, RAM that is always mapped; the read is volatile and word-aligned.
        let w = unsafe { core::ptr::read_volatile(p as *const u32) };
        if w != 0xCCCC_CCCC {
            break;
        }
        p += 4;
    }
    top - p
}
