//! STM32F405 at 168 MHz (the MCU class of ODrive v3): bxCAN1 on PB8 (RX) / PB9 (TX) at 1 Mbit/s
//! to the drives, TIM2 at 1 kHz as the control interrupt, received frames moved by the CAN RX0
//! interrupt into a fixed queue, transmitted frames queued for the TX-mailbox interrupt, log over
//! RTT. It builds in the test command; it cannot run here (what decides is in the `mcu` crate,
//! tested on the host and, through the QEMU board, on the Cortex-M4).
//!
//! Bit timing at 1 Mbit/s from APB1 = 42 MHz: prescaler 3 (71.4 ns quanta), 1 + 11 + 2 = 14
//! quanta per bit, sample point 85.7 %, SJW 1: BTR = 0x001A_0002.
//!
//! What keeps it safe below the control law:
//!
//! - **Time** from DWT CYCCNT, free-running at 168 MHz ([`mcu::PeriodClock`]): a period's
//!   lateness is measured against the schedule, so an overrun of several periods is reported as
//!   what it is (TIM2's own counter restarts every period and would show it modulo a period).
//! - **The independent watchdog** (IWDG, LSI): fed by the control interrupt after each period of
//!   the cycle, [`WATCHDOG_MS`] nominal. A control interrupt that stops resets the MCU; after
//!   that reset (or any but power-on and the pin, [`mcu::ResetCause`]) the firmware sends zero
//!   torque and Estop to every drive and stays stopped.
//! - **CAN errors**: the status-change interrupt (error warning, error passive, bus-off) and a
//!   sample of ESR every period feed [`mcu::CanHealth`]: logged, counted; bxCAN's automatic
//!   bus-off management rejoins; too many bus-offs stop the cycle (`CanBusOff`).
//! - **Transmit** through [`mcu::TxQueue`]: stop frames first (the mailboxes are aborted for
//!   them), newest command per id, nothing but stop frames after a stop.
//! - **The panic path** writes zero torque and Estop straight into the mailboxes through the
//!   registers, whatever held the driver, from init, sleep, bus-off or full mailboxes.
//! - **Start-up** waits at most [`JOIN_TIMEOUT_MS`] for the bus (11 recessive bits); on a stuck
//!   bus it says so and keeps trying each period, and the cycle's start-up timeout stops it.
#![allow(unsafe_code)] // NVIC unmasking and the register paths of the panic stop, with SAFETY

use core::cell::RefCell;

use bxcan::filter::Mask32;
use bxcan::{Fifo, Frame, Id, Interrupts, Mailbox, StandardId};
use canproto::RawFrame;
use cortex_m::interrupt::{self as cs_interrupt, Mutex};
use cortex_m::peripheral::DWT;
use cycle::{Cycle, CycleFault};
use heapless::Deque;
use mcu::{
    CanHealth, CanHealthConfig, ErrorSample, FreeRunning, PeriodClock, ResetCause, TxQueue, Verdict,
};
use rtt_target::{rprintln, rtt_init_print};
use seam::{Bus, BusError, Instant};
use stm32f4xx_hal::can::Can;
use stm32f4xx_hal::pac::{self, CAN1, Interrupt, TIM2, interrupt};
use stm32f4xx_hal::prelude::*;
use stm32f4xx_hal::rcc::Config;
use stm32f4xx_hal::timer::{CounterUs, Event};
use stm32f4xx_hal::watchdog::IndependentWatchdog;

use crate::app::{self, J, Law, M, QUEUE};
use crate::logger::{Console, Logger};
use crate::slot::Slot;

/// CPU clock, and so DWT CYCCNT's rate.
const CPU_HZ: u32 = 168_000_000;
/// The independent watchdog's timeout, nominal (LSI at 32 kHz; the LSI is 17-47 kHz over
/// temperature and parts, so 6.8-18.8 ms): several control periods, so one late period is the
/// cycle's to judge (`TimingViolation`), a stopped control interrupt the watchdog's.
pub const WATCHDOG_MS: u32 = 10;
/// How long start-up waits for bxCAN to join the bus (11 recessive bits: 11 us on a healthy bus).
pub const JOIN_TIMEOUT_MS: u32 = 100;

struct Rtt;

impl Console for Rtt {
    fn write_line(&self, line: &str) {
        rprintln!("{}", line);
    }
}

static LOGGER: Logger<Rtt> = Logger::new(Rtt);

type Can1 = bxcan::Can<Can<CAN1>>;

struct Control {
    cycle: Cycle<canproto::OdriveCanSimple, J, M>,
    law: Law,
    timer: CounterUs<TIM2>,
    clock: PeriodClock,
    watchdog: IndependentWatchdog,
    health: CanHealth,
    /// bxCAN has joined the bus.
    joined: bool,
    k: u64,
}

static CAN: Mutex<RefCell<Option<Can1>>> = Mutex::new(RefCell::new(None));
static RX: Mutex<RefCell<Deque<RawFrame, QUEUE>>> = Mutex::new(RefCell::new(Deque::new()));
static TX: Mutex<RefCell<TxQueue<QUEUE>>> = Mutex::new(RefCell::new(TxQueue::new()));
/// In a [`Slot`], not an `Option`: see there.
static CONTROL: Mutex<RefCell<Slot<Control>>> = Mutex::new(RefCell::new(Slot::Empty));

fn to_bxcan(f: &RawFrame) -> Option<Frame> {
    let id = StandardId::new(f.id())?;
    Some(Frame::new_data(id, bxcan::Data::new(f.data())?))
}

fn from_bxcan(f: &Frame) -> Option<RawFrame> {
    match f.id() {
        Id::Standard(id) if f.is_data_frame() => {
            RawFrame::new(id.as_raw(), f.data().map_or(&[][..], |d| &d[..]))
        }
        _ => None,
    }
}

/// The cycle's bus: the queues between the interrupts.
struct Queues;

impl Queues {
    fn queue(
        push: impl FnOnce(&mut TxQueue<QUEUE>) -> Result<(), BusError>,
    ) -> Result<(), BusError> {
        cs_interrupt::free(|cs| push(&mut TX.borrow(cs).borrow_mut()))?;
        // Start the transmitter if it is idle; the TX interrupt drains the rest.
        pac::NVIC::pend(Interrupt::CAN1_TX);
        Ok(())
    }
}

impl Bus for Queues {
    fn try_recv(&mut self) -> Option<RawFrame> {
        cs_interrupt::free(|cs| RX.borrow(cs).borrow_mut().pop_front())
    }

    fn try_send(&mut self, f: &RawFrame) -> Result<(), BusError> {
        Self::queue(|q| q.push(f))
    }

    fn try_send_stop(&mut self, f: &RawFrame) -> Result<(), BusError> {
        Self::queue(|q| q.push_stop(f))
    }
}

/// Board entry.
pub fn run() -> ! {
    rtt_init_print!();
    let _ = log::set_logger(&LOGGER);
    log::set_max_level(log::LevelFilter::Info);
    let (Some(dp), Some(mut cp)) = (pac::Peripherals::take(), cortex_m::Peripherals::take()) else {
        halt()
    };
    // Why this MCU started, before anything else touches RCC; then clear the flags so that the
    // next reset reads its own.
    let cause = ResetCause::from_stm32f4_csr(dp.RCC.csr().read().bits());
    dp.RCC.csr().modify(|_, w| w.rmvf().set_bit());
    cp.DCB.enable_trace();
    cp.DWT.enable_cycle_counter();
    // 8 MHz crystal (as on ODrive v3) -> 168 MHz; APB1 42 MHz clocks bxCAN and (x2) TIM2.
    let mut rcc = dp.RCC.freeze(
        Config::hse(8.MHz())
            .sysclk(CPU_HZ.Hz())
            .pclk1(42.MHz())
            .pclk2(84.MHz()),
    );
    let gpiob = dp.GPIOB.split(&mut rcc);
    let can = dp.CAN1.can((gpiob.pb9, gpiob.pb8), &mut rcc);
    let mut can1 = bxcan::Can::builder(can)
        .set_bit_timing(0x001a_0002)
        .leave_disabled();
    can1.modify_filters()
        .enable_bank(0, Fifo::Fifo0, Mask32::accept_all());
    // Joining the bus needs 11 recessive bits: a bus stuck dominant (a shorted transceiver, a
    // babbling node) never gives them, and `enable` would wait forever. Bounded here; the
    // control interrupt keeps trying.
    let t0 = DWT::cycle_count();
    let joined = loop {
        if can1.enable_non_blocking().is_ok() {
            break true;
        }
        if DWT::cycle_count().wrapping_sub(t0) > JOIN_TIMEOUT_MS * (CPU_HZ / 1000) {
            break false;
        }
    };
    can1.enable_interrupts(
        Interrupts::FIFO0_MESSAGE_PENDING | Interrupts::TRANSMIT_MAILBOX_EMPTY | Interrupts::ERROR,
    );
    // SAFETY: IER bits 8-10 (EWGIE, EPVIE, BOFIE: the status-change interrupt on error warning,
    // error passive and bus-off), which bxcan does not expose; read-modify-write of a register
    // only this function touches before the interrupts are unmasked. LECIE stays off: on a bad
    // bus it would fire on every error frame; the per-period sample counts the codes.
    unsafe {
        (*pac::CAN1::ptr())
            .ier()
            .modify(|r, w| w.bits(r.bits() | 0b111 << 8));
    }
    // On hardware the initial error is not known before the first feedback; the funnel at t = 0
    // is checked against zero, and the cycle's start-up brings the drives up first.
    let Ok(law) = app::law([0.0; J]) else { halt() };
    let mut timer = dp.TIM2.counter_us(&mut rcc);
    let mut watchdog = IndependentWatchdog::new(dp.IWDG);
    // Halted by a debugger, the core does not feed it: let it wait too.
    watchdog.stop_on_debug(&dp.DBGMCU, true);
    let mut cycle = Cycle::new(
        app::cycle_config(),
        canproto::OdriveCanSimple::default(),
        Instant::ZERO,
    );
    log::info!(
        "firmware (stm32f405): scenario {} ({}), bxCAN1 1 Mbit/s, TIM2 1 kHz; reset cause: {}",
        app::config::SCENARIO,
        app::config::SOURCE,
        cause.as_str()
    );
    if !joined {
        log::error!(
            "CAN1 did not join the bus within {} ms (no 11 recessive bits: stuck dominant, or no transceiver); retrying every period",
            JOIN_TIMEOUT_MS
        );
    }
    if !cause.allows_start() {
        // The stop frames wait in the queue for the bus; the TX interrupt sends them first.
        cycle.fail(&mut Queues, Instant::ZERO, CycleFault::UnexpectedReset);
    }
    let period = app::PERIOD;
    // The first update event comes one period after the timer starts.
    let start = DWT::cycle_count();
    if timer
        .start((app::config::PERIOD_US as u32).micros())
        .is_err()
    {
        halt()
    }
    timer.listen(Event::Update);
    watchdog.start(WATCHDOG_MS.millis());
    let control = Control {
        cycle,
        law,
        timer,
        clock: PeriodClock::new(
            FreeRunning::new(CPU_HZ / 1_000_000, start),
            Instant::ZERO + period,
            period,
        ),
        watchdog,
        health: CanHealth::new(CanHealthConfig::DEFAULT, Instant::ZERO),
        joined,
        k: 0,
    };
    cs_interrupt::free(|cs| {
        CAN.borrow(cs).replace(Some(can1));
        CONTROL.borrow(cs).replace(Slot::Full(control));
    });
    // SAFETY: the handlers' shared state is initialised above, behind critical sections.
    unsafe {
        pac::NVIC::unmask(Interrupt::CAN1_RX0);
        pac::NVIC::unmask(Interrupt::CAN1_TX);
        pac::NVIC::unmask(Interrupt::CAN1_SCE);
        pac::NVIC::unmask(Interrupt::TIM2);
    }
    // The stop of an unexpected reset, queued before the interrupts ran.
    pac::NVIC::pend(Interrupt::CAN1_TX);
    loop {
        cortex_m::asm::wfi();
    }
}

/// Reads ESR into the monitor at `now`; logs what changed; stops the cycle when the monitor
/// gives up on the bus.
fn sample_errors(c: &mut Control, now: Instant) {
    // SAFETY: a read of ESR, which has no read side effects.
    let esr = unsafe { (*pac::CAN1::ptr()).esr().read().bits() };
    let s = ErrorSample::from_bxcan_esr(esr);
    match c.health.update(now, s) {
        Verdict::Ok => {}
        Verdict::Changed(from, to) => log::warn!(
            "CAN1: {} -> {} (TEC {}, REC {}, last error {}); bus-offs {}, recoveries {}",
            from.as_str(),
            to.as_str(),
            s.tec,
            s.rec,
            s.last_error.as_str(),
            c.health.bus_off_events(),
            c.health.recoveries()
        ),
        Verdict::GiveUp(..) => {
            let events = c.health.bus_off_events();
            c.cycle
                .fail(&mut Queues, now, CycleFault::CanBusOff { events });
        }
    }
}

#[interrupt]
fn TIM2() {
    // First, before the critical section's own cost: the time this period really began.
    let raw = DWT::cycle_count();
    cs_interrupt::free(|cs| {
        let mut guard = CONTROL.borrow(cs).borrow_mut();
        let Some(c) = guard.as_mut() else { return };
        let _ = c.timer.wait();
        let tick = c.clock.tick(raw);
        if !c.joined
            && let Some(can) = CAN.borrow(cs).borrow_mut().as_mut()
            && can.enable_non_blocking().is_ok()
        {
            c.joined = true;
            log::info!("CAN1 joined the bus");
        }
        sample_errors(c, tick.deadline);
        if tick.missed > 0 {
            log::error!(
                "overrun: this period began {} us late, {} periods missed ({} overruns so far)",
                tick.lateness.as_micros(),
                tick.missed,
                c.clock.overruns()
            );
        }
        let rep = c
            .cycle
            .poll(tick.deadline, tick.lateness, &mut Queues, &mut c.law);
        // Fed only here: if this interrupt stops running, the MCU resets and the drives are
        // stopped at boot.
        c.watchdog.feed();
        app::log_isolation(&rep);
        if (c.k * app::config::PERIOD_US).is_multiple_of(10_000_000) {
            log::info!(
                "t = {} s: {:?}; stack high-water {} B",
                c.k * app::config::PERIOD_US / 1_000_000,
                rep.phase,
                crate::stack::used_bytes()
            );
        }
        c.k += 1;
    });
}

#[interrupt]
fn CAN1_SCE() {
    let raw = DWT::cycle_count();
    // SAFETY: MSR.ERRI is write-1-to-clear; writing only that bit acknowledges the interrupt
    // and leaves the mode bits as they are.
    unsafe { (*pac::CAN1::ptr()).msr().write(|w| w.bits(1 << 2)) };
    cs_interrupt::free(|cs| {
        if let Some(c) = CONTROL.borrow(cs).borrow_mut().as_mut() {
            let now = c.clock.now(raw);
            sample_errors(c, now);
        }
    });
}

#[interrupt]
fn CAN1_RX0() {
    cs_interrupt::free(|cs| {
        let mut can = CAN.borrow(cs).borrow_mut();
        let Some(can) = can.as_mut() else { return };
        let mut rx = RX.borrow(cs).borrow_mut();
        // An overrun or a full queue drops frames; the cycle sees them as stale feedback.
        while let Ok(f) = can.receive() {
            if let Some(r) = from_bxcan(&f) {
                let _ = rx.push_back(r);
            }
        }
    });
}

#[interrupt]
fn CAN1_TX() {
    cs_interrupt::free(|cs| {
        let mut can = CAN.borrow(cs).borrow_mut();
        let Some(can) = can.as_mut() else { return };
        can.clear_tx_interrupt();
        let mut tx = TX.borrow(cs).borrow_mut();
        if tx.take_abort() {
            // The mailboxes hold commands queued before the stop: they must not go after it.
            for m in [Mailbox::Mailbox0, Mailbox::Mailbox1, Mailbox::Mailbox2] {
                can.abort(m);
            }
        }
        while let Some(f) = tx.front().copied() {
            let Some(frame) = to_bxcan(&f) else {
                tx.pop();
                continue;
            };
            match can.transmit(&frame) {
                Ok(status) => {
                    tx.pop();
                    // All three mailboxes were full and bxCAN gave up one of lower priority for
                    // this frame: it goes back to the head of the queue.
                    if let Some(back) = status.dequeued_frame().and_then(from_bxcan) {
                        let stopping = tx.is_stopping();
                        tx.requeue(&back, stopping);
                        break;
                    }
                }
                Err(nb::Error::WouldBlock) => break,
                Err(nb::Error::Other(never)) => match never {},
            }
        }
    });
}

fn halt() -> ! {
    loop {
        cortex_m::asm::wfi();
    }
}

/// Spins until `done` or about `n` polls; feeds the watchdog meanwhile (so the stop itself is
/// not cut short; the watchdog resets the MCU once the panic handler halts).
fn spin_until(n: u32, mut done: impl FnMut() -> bool) -> bool {
    for _ in 0..n {
        if done() {
            return true;
        }
        // SAFETY: the reload key; a write to KR has no other effect (and none at all while the
        // watchdog is not started).
        unsafe { (*pac::IWDG::ptr()).kr().write(|w| w.key().bits(0xAAAA)) };
    }
    false
}

/// The panic path: zero torque and Estop to every drive, written straight into the CAN
/// mailboxes through the registers, then return (the panic handler halts; the watchdog then
/// resets the MCU, and the boot after it keeps the drives stopped).
///
/// "Every state": the driver may be borrowed by the interrupt that panicked (its `RefCell` is
/// bypassed), bxCAN may be in init or sleep mode (it is asked for normal mode), its mailboxes may
/// hold torque frames (aborted first), it may be bus-off (automatic bus-off management rejoins
/// within the wait). Only a CAN1 that was never clocked is left alone: then this boot has
/// commanded nothing.
pub fn emergency_stop() {
    // SAFETY: the panic handler never returns, so whatever held the CAN driver will not touch
    // the peripheral again; these are the registers of CAN1, RCC and IWDG at their fixed
    // addresses, used with volatile accesses only.
    let (rcc, can) = unsafe { (&*pac::RCC::ptr(), &*pac::CAN1::ptr()) };
    if rcc.apb1enr().read().can1en().bit_is_clear() {
        log::error!("panic before CAN1 was started: nothing was commanded in this boot");
        return;
    }
    can.mcr()
        .modify(|_, w| w.inrq().clear_bit().sleep().clear_bit());
    // Leaving init needs 11 recessive bits; on a stuck bus the frames stay in the mailboxes.
    let normal = spin_until(1_000_000, || {
        let m = can.msr().read();
        m.inak().bit_is_clear() && m.slak().bit_is_clear()
    });
    can.tsr()
        .write(|w| w.abrq0().set_bit().abrq1().set_bit().abrq2().set_bit());
    let all_free = || {
        let t = can.tsr().read();
        t.tme0().bit_is_set() && t.tme1().bit_is_set() && t.tme2().bit_is_set()
    };
    spin_until(100_000, all_free);
    let mut queued = 0u32;
    for n in app::nodes().into_iter().flatten() {
        for m in [
            canproto::Message::SetInputTorque { torque_nm: 0.0 },
            canproto::Message::Estop,
        ] {
            let f = m.emit(n);
            // A free mailbox: its number is TSR.CODE while any TME is set.
            if !spin_until(100_000, || can.tsr().read().bits() & (0b111 << 26) != 0) {
                continue;
            }
            let mb = usize::from(can.tsr().read().code().bits());
            let mut bytes = [0u8; 8];
            bytes[..f.len()].copy_from_slice(f.data());
            let tx = can.tx(mb.min(2));
            // SAFETY: a standard-id data frame laid out as RM0090 32.9.3 gives it: DLC in TDTR,
            // the bytes little-endian in TDLR/TDHR, then STID in TIR[31:21] with TXRQ to send.
            unsafe {
                tx.tdtr().write(|w| w.bits(f.len() as u32));
                tx.tdlr().write(|w| {
                    w.bits(u32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]))
                });
                tx.tdhr().write(|w| {
                    w.bits(u32::from_le_bytes([bytes[4], bytes[5], bytes[6], bytes[7]]))
                });
                tx.tir().write(|w| w.bits(u32::from(f.id()) << 21 | 1));
            }
            queued += 1;
        }
    }
    let sent = spin_until(1_000_000, all_free);
    log::error!(
        "panic stop: {} frames to the mailboxes (bus in normal mode: {}, all sent: {})",
        queued,
        normal,
        sent
    );
}
