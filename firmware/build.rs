//! The firmware's build script: picks the memory layout of the board being built, tells the
//! linker to use cortex-m-rt's script (only for this binary, so the host never sees it), and
//! writes the firmware's configuration from a scenario file.
//!
//! The scenario is `FIRMWARE_SCENARIO` (a path, relative to the repository root or absolute),
//! `scenarios/paper.toml` when unset. It is read and validated by the `scenario` crate, the code
//! `host-sim` reads scenarios with, and an invalid file fails the build with the message
//! `host-sim run` would give, naming the file and the field.
#![allow(clippy::expect_used)] // a build script that cannot write its output must stop the build
use std::{env, fs, path::PathBuf};

fn fail(msg: &str) -> ! {
    eprintln!("error: firmware configuration: {msg}");
    std::process::exit(1);
}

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

    println!("cargo:rerun-if-env-changed=FIRMWARE_SCENARIO");
    let given = env::var("FIRMWARE_SCENARIO").unwrap_or_else(|_| "scenarios/paper.toml".into());
    let manifest = PathBuf::from(env::var_os("CARGO_MANIFEST_DIR").expect("cargo sets it"));
    let root = manifest.parent().map_or(manifest.clone(), PathBuf::from);
    let path = root.join(&given);
    println!("cargo:rerun-if-changed={}", path.display());
    let text =
        fs::read_to_string(&path).unwrap_or_else(|e| fail(&format!("{given}: cannot read: {e}")));
    let s =
        scenario::Scenario::from_toml_str(&text, &given).unwrap_or_else(|e| fail(&e.to_string()));
    let src =
        scenario::firmware::rust_config(&s).unwrap_or_else(|e| fail(&format!("{given}: {e}")));
    fs::write(out.join("scenario.rs"), src).expect("OUT_DIR is writable");
}
