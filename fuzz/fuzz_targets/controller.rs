//! The paper's controller (f64, the 256-node grid, behind the cycle's law adapter) fed any
//! measurements, period after period:
//! never a panic, and every command finite (a non-finite input latches a fault and the command
//! is zero).
#![no_main]

use ctrl::{Config, Controller, GridBasis, Reference};
use cycle::{ControlLaw, PaperLaw};
use libfuzzer_sys::fuzz_target;
use seam::Duration;

fuzz_target!(|data: &[u8]| {
    let Ok(c) = Controller::<f64, 2, 256>::new(Config::paper(1e-3), GridBasis::paper(), [0.2, -0.2])
    else {
        return;
    };
    let mut law = PaperLaw::new(c, &Reference::paper());
    // Measurements come off the wire as f32 (16 bytes a period).
    for (k, chunk) in data.chunks_exact(16).take(2000).enumerate() {
        let x = |i: usize| f32::from_le_bytes(chunk[4 * i..4 * i + 4].try_into().unwrap_or([0; 4]));
        let out = law.step(Duration::from_micros(k as u64 * 1000), &[x(0), x(1)], &[x(2), x(3)]);
        for v in out.command_nm {
            assert!(v.is_finite(), "period {k}: command {v}");
        }
        if out.fault.is_some() {
            assert_eq!(out.command_nm, [0.0, 0.0], "a latched fault commands zero");
        }
    }
});
