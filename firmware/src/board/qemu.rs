//! QEMU `mps2-an386` (Cortex-M4 with FPU): the whole closed loop on the target CPU. The bus is an
//! in-memory loopback to the emulated ODrives and the arm, running on the same chip in f32.
//! SysTick once per control period of virtual time (1 kHz in the paper's scenario) is the control
//! interrupt; under `-icount shift=3` QEMU runs one instruction per 8 ns of virtual time (a
//! 125 MHz CPU), so SysTick (25 MHz) counts the instructions of a control cycle
//! deterministically, 5 per tick.
//!
//! The report goes out over semihosting and the run ends with a semihosting exit code: 0 when
//! both errors stayed inside their bounds at every period and no fault latched.

use core::cell::RefCell;
use core::sync::atomic::{AtomicBool, Ordering};

use closed_loop::{ClosedLoop, CycleTimer, DriveSide, WorldSpec};
use cortex_m::interrupt::{self, Mutex};
use cortex_m::peripheral::SYST;
use cortex_m::peripheral::syst::SystClkSource;
use cortex_m_rt::exception;
use cortex_m_semihosting::{debug, hprintln};
use cycle::{Cycle, Funnel, Phase};
use drive_emu::{BusFaults, EmulatedArm, XorShift};
use manipulator::{PlantState, TwoLinkArm};
use seam::{Duration, Instant};

use crate::app::{self, J, Law, M, QUEUE};
use crate::logger::{Console, Logger};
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

struct State {
    cl: Loop,
    instr: Instructions,
    k: u64,
    rows: u32,
    inside: bool,
    min_margin: [f32; J],
    late_max_us: u32,
}

static STATE: Mutex<RefCell<Option<State>>> = Mutex::new(RefCell::new(None));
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
    let law = match app::law(app::config::world::E0_RAD.map(|e| e as f32)) {
        Ok(l) => l,
        Err(_) => fail("invalid controller configuration"),
    };
    let funnel = Funnel::new(&app::config::REFERENCE, app::bounds());
    let state = State {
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
        k: 0,
        rows: 0,
        inside: true,
        min_margin: [f32::INFINITY; J],
        late_max_us: 0,
    };
    interrupt::free(|cs| STATE.borrow(cs).replace(Some(state)));
    log::info!(
        "firmware (qemu mps2-an386): scenario {} ({}), SysTick every {} us, {} periods",
        app::config::SCENARIO,
        app::config::SOURCE,
        app::config::PERIOD_US,
        PERIODS
    );
    cp.SYST.set_clock_source(SystClkSource::Core);
    cp.SYST.set_reload(RELOAD - 1);
    cp.SYST.clear_current();
    cp.SYST.enable_interrupt();
    cp.SYST.enable_counter();
    // Spin instead of WFI: under -icount a sleeping CPU lets virtual time follow the host's
    // clock, which would make interrupt latency (and so the timing check) non-deterministic.
    while !DONE.load(Ordering::Acquire) {
        cortex_m::asm::nop();
    }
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

fn period(st: &mut State) {
    let entry = SYST::get_current();
    let late_us = (RELOAD - 1 - entry.min(RELOAD - 1)) / TICKS_PER_US;
    st.late_max_us = st.late_max_us.max(late_us);
    let now = Instant::from_micros(st.k * app::config::PERIOD_US);
    st.instr.k = st.k;
    let p = st.cl.step(
        now,
        Duration::from_micros(u64::from(late_us)),
        &mut st.instr,
    );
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
                "sample t={:.3} e1={:e} e2={:e} lambda1={} lambda2={}",
                row.t.as_secs_f64(),
                e[0],
                e[1],
                l[0],
                l[1]
            );
        }
        st.rows += 1;
    }
    st.k += 1;
    if st.rows >= PERIODS
        || matches!(p.report.phase, Phase::Stopped(_))
        || st.k > u64::from(PERIODS) + 2000
    {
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
            st.min_margin[0],
            st.min_margin[1]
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

/// The panic path: zero torque and Estop to every drive (here: the emulated ones on this chip),
/// then report and halt.
pub fn emergency_stop() {
    let stopped = interrupt::free(|cs| {
        let Ok(mut guard) = STATE.borrow(cs).try_borrow_mut() else {
            return false;
        };
        let Some(st) = guard.as_mut() else {
            return false;
        };
        let now = Instant::from_micros(st.k * app::config::PERIOD_US);
        for n in app::nodes().into_iter().flatten() {
            st.cl.drives.receive(
                now,
                &canproto::Message::SetInputTorque { torque_nm: 0.0 }.emit(n),
            );
            st.cl.drives.receive(now, &canproto::Message::Estop.emit(n));
        }
        true
    });
    hprintln!(
        "panic: zero torque and Estop sent to every drive: {}",
        stopped
    );
    debug::exit(debug::EXIT_FAILURE);
}
