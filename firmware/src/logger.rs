//! A compact `log` backend: one line per record, `LEVEL target: message`, through the board's
//! console (semihosting under QEMU, RTT on the board). The level is fixed at build time.

use core::fmt::Write;

/// The board's console.
pub trait Console: Send + Sync {
    /// Writes one already formatted line.
    fn write_line(&self, line: &str);
}

/// The logger over a console.
pub struct Logger<C: Console + 'static> {
    console: C,
}

impl<C: Console> Logger<C> {
    /// A logger writing to `console`.
    pub const fn new(console: C) -> Self {
        Self { console }
    }
}

impl<C: Console> log::Log for Logger<C> {
    fn enabled(&self, m: &log::Metadata<'_>) -> bool {
        m.level() <= log::max_level()
    }

    fn log(&self, r: &log::Record<'_>) {
        if self.enabled(r.metadata()) {
            let mut line: heapless::String<160> = heapless::String::new();
            // A line longer than the buffer is cut, never a panic.
            let _ = write!(line, "{} {}: {}", r.level(), r.target(), r.args());
            self.console.write_line(&line);
        }
    }

    fn flush(&self) {}
}
