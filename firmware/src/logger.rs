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

/// Appends as much of `s` as fits, cut at a character boundary.
fn push_cut<const N: usize>(line: &mut heapless::String<N>, s: &str) {
    let room = N - line.len();
    let mut end = s.len().min(room);
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    let _ = line.push_str(&s[..end]);
}

impl<C: Console> log::Log for Logger<C> {
    fn enabled(&self, m: &log::Metadata<'_>) -> bool {
        m.level() <= log::max_level()
    }

    fn log(&self, r: &log::Record<'_>) {
        if self.enabled(r.metadata()) {
            let mut line: heapless::String<160> = heapless::String::new();
            // A line longer than the buffer is cut, never a panic.
            match r.args().as_str() {
                // A message without arguments (every one the control cycle logs): copied, not
                // formatted. `core::fmt` cost about 1,000 instructions on the M4F, in the
                // period in which control starts, the longest of the run.
                Some(msg) => {
                    for part in [r.level().as_str(), " ", r.target(), ": ", msg] {
                        push_cut(&mut line, part);
                    }
                }
                None => {
                    let _ = write!(line, "{} {}: {}", r.level(), r.target(), r.args());
                }
            }
            self.console.write_line(&line);
        }
    }

    fn flush(&self) {}
}
