//! The scenario parser on any text: an error or a scenario, never a panic; an accepted scenario
//! holds the bounds the run relies on.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(s) = scenario::Scenario::from_toml_str(text, "fuzz") {
        assert!(s.steps() >= 1);
        assert!(s.duration_s <= scenario::limits::MAX_DURATION_S);
        assert!(s.control_hz <= scenario::limits::MAX_CONTROL_HZ);
        assert!(!s.name.contains('/'));
    }
});
