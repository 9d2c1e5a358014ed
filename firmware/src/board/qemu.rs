//! QEMU `mps2-an386` (Cortex-M4 with FPU): the whole closed loop on the target CPU. The bus is an
//! in-memory loopback to the emulated ODrives and the arm, running on the same chip in f32.
//! SysTick once per control period of virtual time (1 kHz in the paper's scenario) is the control
//! interrupt; under `-icount shift=3` QEMU runs one instruction per 8 ns of virtual time (a
//! 125 MHz CPU), so SysTick (25 MHz) counts the instructions of a control cycle
//! deterministically, 5 per tick.
//!
//! The supervision of the STM32 board, with this machine's peripherals: the period's lateness
//! from CMSDK TIMER0 running free at 25 MHz ([`mcu::PeriodClock`]); the CMSDK watchdog fed by
//! the control interrupt (its first expiry raises the NMI, which stops the drives; its second
//! resets the machine); after a reset during control (a marker in uninitialised RAM, this
//! machine's stand-in for RCC_CSR) the drives are stopped and control does not start.
//!
//! Faults to inject come on the semihosting command line (`arg=inject=...`, see [`Inject`]):
//! an overrun, a hung control interrupt, a panic, bus-offs (this machine has no CAN controller:
//! the link is cut and the monitor is given the error registers a bus-off leaves).
//!
//! The report goes out over semihosting and the run ends with a semihosting exit code: 0 when
//! both errors stayed inside their bounds at every period and no fault latched.
#![allow(unsafe_code)] // the CMSDK registers, the reset marker, semihosting's command line, and the panic stop, with SAFETY

use core::cell::RefCell;
use core::sync::atomic::{AtomicBool, Ordering};

use canproto::AxisState;
use closed_loop::{ClosedLoop, CycleTimer, DriveSide, WorldSpec};
use cortex_m::interrupt::{self, Mutex};
use cortex_m::peripheral::SYST;
use cortex_m::peripheral::syst::SystClkSource;
use cortex_m_rt::exception;
use cortex_m_semihosting::{debug, hprintln};
use cycle::{Cycle, CycleFault, Funnel, Phase};
use drive_emu::{BusFaults, EmulatedArm, XorShift};
use manipulator::{PlantState, TwoLinkArm};
use mcu::{
    CanHealth, CanHealthConfig, ErrorSample, FreeRunning, LastError, PeriodClock, ResetCause,
    Verdict,
};
use seam::{Duration, Instant};

use crate::app::{self, J, Law, M, QUEUE};
use crate::logger::{Console, Logger};
use crate::slot::Slot;
use crate::stack;

/// SysTick ticks per microsecond (25 MHz).
const TICKS_PER_US: u32 = 25;
/// SysTick ticks per control period.
const RELOAD: u32 = TICKS_PER_US * app::config::PERIOD_US as u32;
/// Instructions per SysTick tick under `-icount shift=3` (8 ns per instruction, that is a
/// 125 MHz CPU, near the STM32F405's 168 MHz; SysTick at 25 MHz ticks every 40 ns).
pub const INSTR_PER_TICK: u32 = 5;
/// Periods of physics to run: the scenario's duration.
const PERIODS: u32 = app::config::world::PERIODS;
/// Instruction histogram: buckets of 100 instructions up to 25,000.
const BUCKETS: usize = 250;

struct Semihosting;

impl Console for Semihosting {
    fn write_line(&self, line: &str) {
        hprintln!("{}", line);
    }
}

static LOGGER: Logger<Semihosting> = Logger::new(Semihosting);

type Arm = EmulatedArm<f32, TwoLinkArm<f32>, J, M>;
type Loop = ClosedLoop<canproto::OdriveCanSimple, Law, f32, TwoLinkArm<f32>, J, M, QUEUE>;

/// Instructions of the measured part of each period (frames in, controller step, frames out),
/// counted with SysTick.
struct Instructions {
    t0: u32,
    k: u64,
    hist: [u32; BUCKETS],
    max: u32,
    /// The period of the longest cycle and how many frames it took in.
    max_at: (u64, usize),
}

impl CycleTimer for Instructions {
    fn start(&mut self) {
        self.t0 = SYST::get_current();
    }

    fn stop(&mut self, frames_in: usize, law_ran: bool) {
        let t1 = SYST::get_current();
        if law_ran {
            let instr = ticks_between(self.t0, t1) * INSTR_PER_TICK;
            if instr > self.max {
                self.max = instr;
                self.max_at = (self.k, frames_in);
            }
            let b = ((instr / 100) as usize).min(BUCKETS - 1);
            self.hist[b] += 1;
        }
    }
}

/// Microseconds shown as seconds with 1 to 6 decimals (truncated), by integer arithmetic: the
/// firmware then links no fixed-precision float formatting (6 KB of flash).
struct Secs(u64, u32);

impl core::fmt::Display for Secs {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let d = self.1.clamp(1, 6);
        let frac = self.0 % 1_000_000 / 10u64.pow(6 - d);
        write!(f, "{}.{:0w$}", self.0 / 1_000_000, frac, w = d as usize)
    }
}

/// An f32 in scientific notation with 8 significant digits, through f64 and integers: float
/// formatting (`{}`, `{:e}`) is 20 KB of flash, and the firmware links none. Exact to the
/// digits shown (the f64 scaling errs by about 1e-15 relative).
struct Sci(f32);

impl core::fmt::Display for Sci {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let x = self.0;
        if x.is_nan() {
            return f.write_str("NaN");
        }
        let sign = if x.is_sign_negative() { "-" } else { "" };
        if x.is_infinite() {
            return write!(f, "{sign}inf");
        }
        let mut m = f64::from(x).abs();
        if m == 0.0 {
            return write!(f, "{sign}0e0");
        }
        let mut e = 0i32;
        while m >= 10.0 {
            m *= 0.1;
            e += 1;
        }
        while m < 1.0 {
            m *= 10.0;
            e -= 1;
        }
        let mut digits = (m * 1e7 + 0.5) as u64;
        if digits >= 100_000_000 {
            digits /= 10;
            e += 1;
        }
        write!(
            f,
            "{sign}{}.{:07}e{e}",
            digits / 10_000_000,
            digits % 10_000_000
        )
    }
}

/// The CMSDK peripherals this board uses (ARM DDI 0479: APB timer, APB watchdog).
mod cmsdk {
    /// TIMER0 (down-counter at PCLK, 25 MHz).
    const TIMER0: usize = 0x4000_0000;
    /// The watchdog (WDOGCLK = 25 MHz).
    const WDOG: usize = 0x4000_8000;
    const WDOG_UNLOCK: u32 = 0x1ACC_E551;

    fn write(addr: usize, v: u32) {
        // SAFETY: a register of a CMSDK peripheral QEMU's mps2-an386 maps at this fixed address.
        unsafe { core::ptr::write_volatile(addr as *mut u32, v) }
    }

    fn read(addr: usize) -> u32 {
        // SAFETY: as for `write`; reads have no side effects on these registers.
        unsafe { core::ptr::read_volatile(addr as *const u32) }
    }

    /// TIMER0 free-running from 0xFFFF_FFFF, wrapping (RELOAD), no interrupt.
    pub fn start_counter() {
        write(TIMER0 + 0x8, u32::MAX);
        write(TIMER0 + 0x4, u32::MAX);
        write(TIMER0, 1);
    }

    /// TIMER0 as an up-counter.
    pub fn counter() -> u32 {
        !read(TIMER0 + 0x4)
    }

    /// Arms the watchdog: `ticks` to the first expiry (the NMI), as many again to the reset.
    pub fn arm_watchdog(ticks: u32) {
        write(WDOG + 0xC00, WDOG_UNLOCK);
        write(WDOG, ticks);
        // INTEN | RESEN
        write(WDOG + 0x8, 0b11);
        write(WDOG + 0xC00, 0);
    }

    /// Reloads the watchdog (and clears its interrupt).
    pub fn feed_watchdog() {
        write(WDOG + 0xC00, WDOG_UNLOCK);
        write(WDOG + 0xC, 1);
        write(WDOG + 0xC00, 0);
    }

    /// Stops the watchdog (the run is over; the breakdown runs without the control interrupt).
    pub fn disarm_watchdog() {
        write(WDOG + 0xC00, WDOG_UNLOCK);
        write(WDOG + 0x8, 0);
        write(WDOG + 0xC, 1);
        write(WDOG + 0xC00, 0);
    }
}

/// The watchdog's timeout to its NMI: 10 ms, as on the STM32 board, then as long again to the
/// reset.
const WATCHDOG_TICKS: u32 = TICKS_PER_US * 10_000;

/// The marker the control run leaves in RAM that a reset does not clear (QEMU reloads the image,
/// not `.uninit`): set while control runs, cleared at the end of a run. Found at boot, it means
/// the machine was reset during control, which only the watchdog does here.
#[unsafe(link_section = ".uninit.RESET_MARK")]
static mut RESET_MARK: u32 = 0;
const CONTROL_RUNNING: u32 = 0x5AFE_C0DE;

fn reset_mark() -> u32 {
    // SAFETY: a word of RAM read and written only with volatile accesses, at boot, when control
    // starts and when it ends (never concurrently).
    unsafe { core::ptr::read_volatile(&raw const RESET_MARK) }
}

fn set_reset_mark(v: u32) {
    // SAFETY: as for `reset_mark`.
    unsafe { core::ptr::write_volatile(&raw mut RESET_MARK, v) }
}

/// A fault to inject, from the semihosting command line: `inject=KIND@T_MS[:ARGS]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Inject {
    /// Nothing.
    None,
    /// `overrun@T:US`: the control interrupt of period T runs US microseconds longer.
    Overrun {
        /// Period (ms of the run).
        at_ms: u32,
        /// Extra time.
        us: u32,
    },
    /// `hang@T`: the control interrupt of period T never returns.
    Hang {
        /// Period.
        at_ms: u32,
    },
    /// `panic@T`: the control interrupt of period T panics (the driver state borrowed).
    Panic {
        /// Period.
        at_ms: u32,
    },
    /// `busoff@T:MS[xN/EVERY]`: N bus-offs (default 1) of MS milliseconds, one every EVERY ms.
    BusOff {
        /// First bus-off.
        at_ms: u32,
        /// Length of each.
        ms: u32,
        /// How many.
        times: u32,
        /// Start to start.
        every_ms: u32,
    },
}

impl Inject {
    fn parse(cmdline: &str) -> Option<Self> {
        let Some(spec) = cmdline.split(' ').find_map(|w| w.strip_prefix("inject=")) else {
            return Some(Self::None);
        };
        let (kind, rest) = spec.split_once('@')?;
        let (at, args) = rest.split_once(':').unwrap_or((rest, ""));
        let at_ms = at.parse().ok()?;
        let num = |s: &str| s.parse::<u32>().ok();
        Some(match kind {
            "overrun" => Self::Overrun {
                at_ms,
                us: num(args)?,
            },
            "hang" => Self::Hang { at_ms },
            "panic" => Self::Panic { at_ms },
            "busoff" => {
                let (ms, more) = args.split_once('x').unwrap_or((args, "1/0"));
                let (times, every) = more.split_once('/')?;
                Self::BusOff {
                    at_ms,
                    ms: num(ms)?,
                    times: num(times)?,
                    every_ms: num(every)?,
                }
            }
            _ => return None,
        })
    }

    /// Whether the bus is off at `t_ms`.
    fn bus_off(self, t_ms: u64) -> bool {
        let Self::BusOff {
            at_ms,
            ms,
            times,
            every_ms,
        } = self
        else {
            return false;
        };
        (0..u64::from(times)).any(|n| {
            let t0 = u64::from(at_ms) + n * u64::from(every_ms);
            (t0..t0 + u64::from(ms)).contains(&t_ms)
        })
    }
}

/// The semihosting command line (QEMU: `-semihosting-config ...,arg=...`).
fn cmdline(buf: &mut [u8; 128]) -> &str {
    let mut block = [buf.as_mut_ptr() as usize, buf.len()];
    // SAFETY: SYS_GET_CMDLINE writes at most block[1] bytes into the buffer block[0] points to
    // and the length it wrote into block[1]; both live across the call.
    let r = unsafe {
        cortex_m_semihosting::syscall1(
            cortex_m_semihosting::nr::GET_CMDLINE,
            block.as_mut_ptr() as usize,
        )
    };
    // SAFETY: the block is ours; volatile because the host wrote it behind the compiler's back.
    let len = unsafe { core::ptr::read_volatile(&raw const block[1]) };
    if r != 0 {
        return "";
    }
    core::str::from_utf8(&buf[..len.min(buf.len())]).unwrap_or("")
}

struct State {
    cl: Loop,
    instr: Instructions,
    clock: PeriodClock,
    health: CanHealth,
    inject: Inject,
    /// When the cycle stopped.
    stopped_at: Option<Instant>,
    k: u64,
    rows: u32,
    inside: bool,
    min_margin: [f32; J],
    late_max_us: u32,
}

/// In a [`Slot`], not an `Option`: see there.
static STATE: Mutex<RefCell<Slot<State>>> = Mutex::new(RefCell::new(Slot::Empty));
static DONE: AtomicBool = AtomicBool::new(false);
fn arm() -> Arm {
    use app::config::{HEARTBEAT_MS, world as c};
    WorldSpec {
        arm: c::ARM,
        initial: PlantState {
            q_rad: c::Q0_RAD,
            q_dot_rad_s: c::Q_DOT0_RAD_S,
        },
        substeps: c::SUBSTEPS,
        torque_limit_nm: app::config::DRIVE_LIMITS_NM,
        drive_faults: c::DRIVE_FAULTS,
        can_faults: c::CAN_FAULTS,
        nodes: app::nodes(),
        heartbeat: Duration::from_millis(HEARTBEAT_MS),
        encoder_period: Duration::from_micros(c::ENCODER_PERIOD_US),
        torques_period: Duration::from_millis(c::TORQUES_MS),
        error_period: Duration::from_millis(c::ERROR_MS),
        telemetry_periods: c::TELEMETRY_MS.map(Duration::from_millis),
        watchdog: Duration::from_millis(c::WATCHDOG_MS),
        bus_faults: BusFaults {
            drop_rate: c::DROP_RATE,
            delay_rate: c::DELAY_RATE,
            delay: Duration::from_micros(c::DELAY_US),
            rng: XorShift::new(c::SEED),
        },
        sensing: c::SENSING,
        period: app::PERIOD,
    }
    .build()
}

/// Board entry.
pub fn run() -> ! {
    let _ = log::set_logger(&LOGGER);
    log::set_max_level(log::LevelFilter::Info);
    let Some(mut cp) = cortex_m::Peripherals::take() else {
        fail("core peripherals taken")
    };
    let mut buf = [0u8; 128];
    let Some(inject) = Inject::parse(cmdline(&mut buf)) else {
        fail("bad inject= argument (overrun@T:US, hang@T, panic@T, busoff@T:MS[xN/EVERY])")
    };
    let cause = if reset_mark() == CONTROL_RUNNING {
        ResetCause::IndependentWatchdog
    } else {
        ResetCause::PowerOn
    };
    let law = match app::law(app::config::world::E0_RAD.map(|e| e as f32)) {
        Ok(l) => l,
        Err(_) => fail("invalid controller configuration"),
    };
    let funnel = Funnel::new(&app::config::REFERENCE, app::bounds());
    cmsdk::start_counter();
    // Built in place: `State` is 10 KB, and each move of it is a copy on the stack.
    interrupt::free(|cs| {
        STATE.borrow(cs).replace(Slot::Full(State {
            cl: ClosedLoop::new(
                DriveSide::new(arm(), funnel, app::PERIOD),
                Cycle::new(
                    app::cycle_config(),
                    canproto::OdriveCanSimple::default(),
                    Instant::ZERO,
                ),
                law,
            ),
            instr: Instructions {
                t0: 0,
                k: 0,
                hist: [0; BUCKETS],
                max: 0,
                max_at: (0, 0),
            },
            // Replaced just before SysTick starts, with the counter's value then.
            clock: PeriodClock::new(
                FreeRunning::new(TICKS_PER_US, 0),
                Instant::ZERO,
                app::PERIOD,
            ),
            health: CanHealth::new(CanHealthConfig::DEFAULT, Instant::ZERO),
            inject,
            stopped_at: None,
            k: 0,
            rows: 0,
            inside: true,
            min_margin: [f32::INFINITY; J],
            late_max_us: 0,
        }));
    });
    log::info!(
        "firmware (qemu mps2-an386): scenario {} ({}), SysTick every {} us, {} periods; reset cause: {}",
        app::config::SCENARIO,
        app::config::SOURCE,
        app::config::PERIOD_US,
        PERIODS,
        cause.as_str()
    );
    if inject != Inject::None {
        hprintln!("inject {:?}", inject);
    }
    if !cause.allows_start() {
        let frames = interrupt::free(|cs| {
            let mut st = STATE.borrow(cs).borrow_mut();
            st.as_mut().map_or(0, |st| {
                st.cl.fail(Instant::ZERO, CycleFault::UnexpectedReset)
            })
        });
        hprintln!("reset_cause={} stop_frames={}", cause.as_str(), frames);
    }
    cp.SYST.set_clock_source(SystClkSource::Core);
    cp.SYST.set_reload(RELOAD - 1);
    cp.SYST.clear_current();
    // Deadline 0 is the first SysTick, one period from now; TIMER0 counts at SysTick's rate.
    let first = cmsdk::counter().wrapping_add(RELOAD);
    interrupt::free(|cs| {
        if let Some(st) = STATE.borrow(cs).borrow_mut().as_mut() {
            st.clock = PeriodClock::new(
                FreeRunning::new(TICKS_PER_US, first),
                Instant::ZERO,
                app::PERIOD,
            );
        }
    });
    set_reset_mark(CONTROL_RUNNING);
    cmsdk::arm_watchdog(WATCHDOG_TICKS);
    cp.SYST.enable_interrupt();
    cp.SYST.enable_counter();
    // Spin instead of WFI: under -icount a sleeping CPU lets virtual time follow the host's
    // clock, which would make interrupt latency (and so the timing check) non-deterministic.
    while !DONE.load(Ordering::Acquire) {
        cortex_m::asm::nop();
    }
    cmsdk::disarm_watchdog();
    set_reset_mark(0);
    // The counter keeps running for the breakdown, without interrupts.
    cp.SYST.disable_interrupt();
    breakdown();
    cp.SYST.disable_counter();
    report()
}

fn ticks_between(earlier: u32, later: u32) -> u32 {
    // SysTick counts down and wraps at RELOAD.
    if earlier >= later {
        earlier - later
    } else {
        earlier + RELOAD - later
    }
}

/// The error registers a bus-off leaves (ESR: TEC over 255, the three flags, a bit error), and
/// those of a controller back on the bus.
const BUS_OFF: ErrorSample = ErrorSample {
    tec: 255,
    rec: 0,
    warning: true,
    passive: true,
    bus_off: true,
    last_error: LastError::BitDominant,
};
const ERROR_ACTIVE: ErrorSample = ErrorSample {
    tec: 0,
    rec: 0,
    warning: false,
    passive: false,
    bus_off: false,
    last_error: LastError::None,
};

fn period(st: &mut State) {
    let inject = st.inject;
    let tick = st.clock.tick(cmsdk::counter());
    let late_us = tick.lateness.as_micros() as u32;
    st.late_max_us = st.late_max_us.max(late_us);
    let now = tick.deadline;
    let t_ms = now.as_micros() / 1000;
    match inject {
        Inject::Overrun { at_ms, us } if t_ms == u64::from(at_ms) => {
            log::warn!("inject: period {} runs {} us longer", t_ms, us);
            let t0 = cmsdk::counter();
            while cmsdk::counter().wrapping_sub(t0) < us * TICKS_PER_US {}
        }
        Inject::Hang { at_ms } if t_ms == u64::from(at_ms) => {
            log::warn!("inject: the control interrupt hangs in period {}", t_ms);
            loop {
                cortex_m::asm::nop();
            }
        }
        Inject::Panic { at_ms } if t_ms == u64::from(at_ms) => {
            #[allow(clippy::panic)] // the injected fault
            {
                panic!("injected in period {t_ms}")
            }
        }
        Inject::BusOff { .. } => {
            let off = inject.bus_off(t_ms);
            st.cl.set_link(!off);
            let sample = if off { BUS_OFF } else { ERROR_ACTIVE };
            match st.health.update(now, sample) {
                Verdict::Ok => {}
                Verdict::Changed(from, to) => hprintln!(
                    "can t={} {} -> {} (TEC {}, last error {}); bus-offs {}, recoveries {}",
                    Secs(now.as_micros(), 3),
                    from.as_str(),
                    to.as_str(),
                    sample.tec,
                    sample.last_error.as_str(),
                    st.health.bus_off_events(),
                    st.health.recoveries()
                ),
                Verdict::GiveUp(..) => {
                    let events = st.health.bus_off_events();
                    st.cl.fail(now, CycleFault::CanBusOff { events });
                }
            }
        }
        _ => {}
    }
    st.instr.k = st.k;
    let p = st.cl.step(now, tick.lateness, &mut st.instr);
    app::log_isolation(&p.report);
    if let Some(row) = p.row {
        let margin = row.margin_rad();
        for i in 0..J {
            st.inside &= margin[i] > 0.0;
            st.min_margin[i] = st.min_margin[i].min(margin[i]);
        }
        if st.rows.is_multiple_of(1000) {
            let e = row.e_rad();
            let l = cycle::ControlLaw::diagnostics(&st.cl.law).map(|d| d.lambda_hat);
            hprintln!(
                "sample t={} e1={} e2={} lambda1={} lambda2={}",
                Secs(row.t.as_micros(), 3),
                Sci(e[0]),
                Sci(e[1]),
                Sci(l[0]),
                Sci(l[1])
            );
        }
        st.rows += 1;
    }
    st.k += 1;
    // Fed only here, once the period's work is done.
    cmsdk::feed_watchdog();
    // After a stop, long enough for the Estop repeats (every `retry`) to reach the drives of a
    // bus that comes back.
    if matches!(p.report.phase, Phase::Stopped(_)) && st.stopped_at.is_none() {
        st.stopped_at = Some(now);
    }
    let stop_done = st.stopped_at.is_some_and(|t| {
        now.saturating_since(t) >= Duration::from_millis(2 * app::config::HEARTBEAT_MS)
    });
    if st.rows >= PERIODS || stop_done || st.k > u64::from(PERIODS) + 2000 {
        DONE.store(true, Ordering::Release);
    }
}

#[exception]
fn SysTick() {
    if DONE.load(Ordering::Acquire) {
        return;
    }
    interrupt::free(|cs| {
        if let Some(st) = STATE.borrow(cs).borrow_mut().as_mut() {
            period(st);
        }
    });
}

fn quantile(hist: &[u32; BUCKETS], p: f32) -> u32 {
    let n: u32 = hist.iter().sum();
    let target = ((n as f32) * p) as u32;
    let mut acc = 0;
    for (k, c) in hist.iter().enumerate() {
        acc += c;
        if acc > target {
            return (k as u32 + 1) * 100;
        }
    }
    BUCKETS as u32 * 100
}

/// Instructions of `f`, measured with SysTick (interrupts off; the counter runs freely).
fn instructions(mut f: impl FnMut()) -> u32 {
    let t0 = SYST::get_current();
    f();
    let t1 = SYST::get_current();
    ticks_between(t0, t1) * INSTR_PER_TICK
}

/// Where the instructions of one cycle go, for the README and for optimisation: the law step of
/// this build's scenario, and the parts of the paper's grid (256 nodes) measured alone.
fn breakdown() {
    use core::hint::black_box;
    let Ok(mut law) = app::law(app::config::world::E0_RAD.map(|e| e as f32)) else {
        return;
    };
    let q = [0.21f32, 1.79];
    let qd = [0.01f32, -0.02];
    let total = instructions(|| {
        black_box(cycle::ControlLaw::step(
            &mut law,
            black_box(Duration::from_micros(1_234_000)),
            &q,
            &qd,
        ));
    });
    let r = app::config::REFERENCE.ticked::<f32>();
    let reference = instructions(|| {
        black_box(r.sample_us(black_box(1_234_000)));
    });
    let g = ctrl::GridBasis::<f32>::paper();
    let z = [[0.2f32, 1.8], [0.01, -0.02], [0.3, -0.4], [1.0, -2.0]];
    let mut sv = [0.0f32; 256];
    let basis = instructions(|| ctrl::Basis::<f32, 2, 256>::eval(&g, black_box(&z), &mut sv));
    // The same grid on 4 inputs (J = 1, 16 nodes): 8 exponentials and the small products.
    let z1 = [[0.2f32], [0.01], [0.3], [1.0]];
    let mut s16 = [0.0f32; 16];
    let basis16 = instructions(|| ctrl::Basis::<f32, 1, 16>::eval(&g, black_box(&z1), &mut s16));
    hprintln!("breakdown basis_eval_16_nodes={}", basis16);
    let mut w = [[0.01f32; 256]; 2];
    let nn = instructions(|| {
        black_box(ctrl::Basis::<f32, 2, 256>::weights_pass(
            &g,
            black_box(&z),
            &mut sv,
            &mut w,
            &[1e-4, -1e-4],
        ));
    });
    let x = black_box(1.7f32);
    let sqrt = instructions(|| {
        black_box(libm::sqrtf(black_box(x)));
    });
    let exp = instructions(|| {
        black_box(libm::expf(black_box(-x)));
    });
    let sin = instructions(|| {
        black_box(libm::sinf(black_box(x)));
    });
    let exp_nonpos = instructions(|| {
        black_box(ctrl::Real::exp_nonpos(black_box(-x)));
    });
    // What measuring a function of one black-boxed argument costs by itself.
    let overhead = instructions(|| {
        black_box(black_box(x));
    });
    let root = instructions(|| {
        black_box(ctrl::Real::root(black_box(x)));
    });
    hprintln!(
        "breakdown law_step={} reference={} basis_eval={} grid_weights_pass_both_joints={} sqrtf={} root={} expf={} exp_nonpos={} sinf={} (each including a measuring overhead of {})",
        total,
        reference,
        basis,
        nn,
        sqrt,
        root,
        exp,
        exp_nonpos,
        sin,
        overhead
    );
}

fn report() -> ! {
    let ok = interrupt::free(|cs| {
        let st = STATE.borrow(cs).borrow();
        let Some(st) = st.as_ref() else { return false };
        let fault = st.cl.cycle.phase().fault();
        hprintln!(
            "result periods={} inside={} min_margin1={} min_margin2={}",
            st.rows,
            st.inside,
            Sci(st.min_margin[0]),
            Sci(st.min_margin[1])
        );
        hprintln!(
            "cycle_instructions p50<={} p99<={} max={} at_period={} frames_in={} (frames in, controller step, frames out; {} per SysTick tick)",
            quantile(&st.instr.hist, 0.5),
            quantile(&st.instr.hist, 0.99),
            st.instr.max,
            st.instr.max_at.0,
            st.instr.max_at.1,
            INSTR_PER_TICK
        );
        hprintln!("lateness_max_us={}", st.late_max_us);
        let health = &st.health;
        hprintln!(
            "supervision overruns={} missed_periods={} bus_off_events={} bus_off_recoveries={} longest_bus_off_us={} drives_stopped={}/{}",
            st.clock.overruns(),
            st.clock.missed(),
            health.bus_off_events(),
            health.recoveries(),
            health.longest_bus_off().as_micros(),
            drives_stopped(st),
            J * M
        );
        hprintln!("stack_used_bytes={}", stack::used_bytes());
        match fault {
            Some(f) => hprintln!("fault={}", f),
            None => hprintln!("fault=none"),
        }
        st.inside && fault.is_none() && st.rows >= PERIODS
    });
    if ok {
        debug::exit(debug::EXIT_SUCCESS)
    } else {
        debug::exit(debug::EXIT_FAILURE)
    }
    loop {
        cortex_m::asm::wfi();
    }
}

fn fail(why: &str) -> ! {
    hprintln!("error: {}", why);
    debug::exit(debug::EXIT_FAILURE);
    loop {
        cortex_m::asm::wfi();
    }
}

/// Drives that are not in closed loop, or are there with a zero command.
fn drives_stopped(st: &State) -> usize {
    st.cl
        .drives
        .arm()
        .drives()
        .iter()
        .flatten()
        .filter(|d| d.state() != AxisState::ClosedLoopControl || d.commanded_nm() == 0.0)
        .count()
}

/// Zero torque and Estop to every drive: here the emulated ones on this chip are the mailboxes.
/// Reached from the panic handler and the watchdog's NMI, which may have interrupted the control
/// interrupt with the state borrowed: the `RefCell` is bypassed (see SAFETY). Returns how many
/// drives are stopped after it, and when.
fn stop_every_drive() -> Option<(usize, Instant)> {
    interrupt::free(|cs| {
        // SAFETY: called only on the way to a halt or a reset (the panic handler, the NMI, which
        // never return): whatever holds the borrow of STATE is an interrupted frame that will not
        // run again, so this is the only access from here on.
        let st = unsafe { (*STATE.borrow(cs).as_ptr()).as_mut()? };
        let now = st.clock.now(cmsdk::counter());
        for n in app::nodes().into_iter().flatten() {
            st.cl.drives.receive(
                now,
                &canproto::Message::SetInputTorque { torque_nm: 0.0 }.emit(n),
            );
            st.cl.drives.receive(now, &canproto::Message::Estop.emit(n));
        }
        Some((drives_stopped(st), now))
    })
}

/// The panic path: every drive stopped, then exit.
pub fn emergency_stop() {
    match stop_every_drive() {
        Some((n, t)) => hprintln!(
            "panic stop t={}: zero torque and Estop to every drive; drives_stopped={}/{}",
            Secs(t.as_micros(), 4),
            n,
            J * M
        ),
        None => hprintln!("panic stop: before the control state existed; nothing was commanded"),
    }
    set_reset_mark(0);
    debug::exit(debug::EXIT_FAILURE);
}

/// The watchdog's first expiry: the control interrupt has not fed it for 10 ms. Stop every
/// drive, then wait for its second expiry, which resets the machine; the boot after it keeps the
/// drives stopped.
#[exception]
unsafe fn NonMaskableInt() {
    let (n, t) = stop_every_drive().unwrap_or((0, Instant::ZERO));
    hprintln!(
        "watchdog t={}: the control interrupt stopped feeding it; zero torque and Estop to every drive; drives_stopped={}/{}; reset follows",
        Secs(t.as_micros(), 4),
        n,
        J * M
    );
    loop {
        cortex_m::asm::nop();
    }
}
