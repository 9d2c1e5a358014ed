//! Picks the memory layout of the board being built and tells the linker to use cortex-m-rt's
//! script (only for this binary, so the host never sees it).
#![allow(clippy::expect_used)] // a build script that cannot write its output must stop the build
use std::{env, fs, path::PathBuf};

fn main() {
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    let memory = if env::var_os("CARGO_FEATURE_STM32F405").is_some() {
        include_str!("memory-stm32f405.x")
    } else {
        include_str!("memory-qemu.x")
    };
    fs::write(out.join("memory.x"), memory).expect("OUT_DIR is writable");
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rustc-link-arg-bins=-Tlink.x");
    println!("cargo:rerun-if-changed=memory-qemu.x");
    println!("cargo:rerun-if-changed=memory-stm32f405.x");
}
