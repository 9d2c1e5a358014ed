//! STM32F405 at 168 MHz (the MCU class of ODrive v3): bxCAN1 on PB8 (RX) / PB9 (TX) at 1 Mbit/s
//! to the drives, TIM2 at 1 kHz as the control interrupt, received frames moved by the CAN RX0
//! interrupt into a fixed queue, transmitted frames queued for the TX-mailbox interrupt, log over
//! RTT. It builds in the test command; it cannot run here.
//!
//! Bit timing at 1 Mbit/s from APB1 = 42 MHz: prescaler 3 (71.4 ns quanta), 1 + 11 + 2 = 14
//! quanta per bit, sample point 85.7 %, SJW 1: BTR = 0x001A_0002.
#![allow(unsafe_code)] // NVIC unmasking, with SAFETY

use core::cell::RefCell;

use bxcan::filter::Mask32;
use bxcan::{Fifo, Frame, Id, Interrupts, StandardId};
use canproto::RawFrame;
use cortex_m::interrupt::{self as cs_interrupt, Mutex};
use cycle::Cycle;
use heapless::Deque;
use rtt_target::{rprintln, rtt_init_print};
use seam::{Bus, BusError, Duration, Instant};
use stm32f4xx_hal::can::Can;
use stm32f4xx_hal::pac::{self, CAN1, Interrupt, TIM2, interrupt};
use stm32f4xx_hal::prelude::*;
use stm32f4xx_hal::rcc::Config;
use stm32f4xx_hal::timer::{CounterUs, Event};

use crate::app::{self, J, Law, M, QUEUE};
use crate::logger::{Console, Logger};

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
    k: u64,
}

static CAN: Mutex<RefCell<Option<Can1>>> = Mutex::new(RefCell::new(None));
static RX: Mutex<RefCell<Deque<RawFrame, QUEUE>>> = Mutex::new(RefCell::new(Deque::new()));
static TX: Mutex<RefCell<Deque<RawFrame, QUEUE>>> = Mutex::new(RefCell::new(Deque::new()));
static CONTROL: Mutex<RefCell<Option<Control>>> = Mutex::new(RefCell::new(None));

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

impl Bus for Queues {
    fn try_recv(&mut self) -> Option<RawFrame> {
        cs_interrupt::free(|cs| RX.borrow(cs).borrow_mut().pop_front())
    }

    fn try_send(&mut self, f: &RawFrame) -> Result<(), BusError> {
        cs_interrupt::free(|cs| TX.borrow(cs).borrow_mut().push_back(*f))
            .map_err(|_| BusError::Full)?;
        // Start the transmitter if it is idle; the TX interrupt drains the rest.
        pac::NVIC::pend(Interrupt::CAN1_TX);
        Ok(())
    }
}

/// Board entry.
pub fn run() -> ! {
    rtt_init_print!();
    let _ = log::set_logger(&LOGGER);
    log::set_max_level(log::LevelFilter::Info);
    let Some(dp) = pac::Peripherals::take() else {
        halt()
    };
    // 8 MHz crystal (as on ODrive v3) -> 168 MHz; APB1 42 MHz clocks bxCAN and (x2) TIM2.
    let mut rcc = dp.RCC.freeze(
        Config::hse(8.MHz())
            .sysclk(168.MHz())
            .pclk1(42.MHz())
            .pclk2(84.MHz()),
    );
    let gpiob = dp.GPIOB.split(&mut rcc);
    let can = dp.CAN1.can((gpiob.pb9, gpiob.pb8), &mut rcc);
    let mut can1 = bxcan::Can::builder(can)
        .set_bit_timing(0x001a_0002)
        .enable();
    can1.modify_filters()
        .enable_bank(0, Fifo::Fifo0, Mask32::accept_all());
    can1.enable_interrupts(Interrupts::FIFO0_MESSAGE_PENDING | Interrupts::TRANSMIT_MAILBOX_EMPTY);
    // On hardware the initial error is not known before the first feedback; the funnel at t = 0
    // is checked against zero, and the cycle's start-up brings the drives up first.
    let Ok(law) = app::law([0.0; J]) else { halt() };
    let mut timer = dp.TIM2.counter_us(&mut rcc);
    if timer
        .start((app::config::PERIOD_US as u32).micros())
        .is_err()
    {
        halt()
    }
    timer.listen(Event::Update);
    let control = Control {
        cycle: Cycle::new(
            app::cycle_config(),
            canproto::OdriveCanSimple::default(),
            Instant::ZERO,
        ),
        law,
        timer,
        k: 0,
    };
    cs_interrupt::free(|cs| {
        CAN.borrow(cs).replace(Some(can1));
        CONTROL.borrow(cs).replace(Some(control));
    });
    log::info!(
        "firmware (stm32f405): scenario {} ({}), bxCAN1 1 Mbit/s, TIM2 1 kHz",
        app::config::SCENARIO,
        app::config::SOURCE
    );
    // SAFETY: the handlers' shared state is initialised above, behind critical sections.
    unsafe {
        pac::NVIC::unmask(Interrupt::CAN1_RX0);
        pac::NVIC::unmask(Interrupt::CAN1_TX);
        pac::NVIC::unmask(Interrupt::TIM2);
    }
    loop {
        cortex_m::asm::wfi();
    }
}

#[interrupt]
fn TIM2() {
    cs_interrupt::free(|cs| {
        let mut guard = CONTROL.borrow(cs).borrow_mut();
        let Some(c) = guard.as_mut() else { return };
        let _ = c.timer.wait();
        // The counter restarted at the update event: its value is how late this period began.
        let late_us = c.timer.now().ticks();
        let now = Instant::from_micros(c.k * app::PERIOD.as_micros());
        let rep = c.cycle.poll(
            now,
            Duration::from_micros(u64::from(late_us)),
            &mut Queues,
            &mut c.law,
        );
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
        while let Some(f) = tx.front().copied() {
            let Some(frame) = to_bxcan(&f) else {
                tx.pop_front();
                continue;
            };
            match can.transmit(&frame) {
                Ok(_) => {
                    tx.pop_front();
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

/// The panic path: zero torque and Estop to every drive, written straight into the CAN
/// mailboxes (the interrupts may be what panicked), then halt.
pub fn emergency_stop() {
    cs_interrupt::free(|cs| {
        let Ok(mut can) = CAN.borrow(cs).try_borrow_mut() else {
            return;
        };
        let Some(can) = can.as_mut() else { return };
        for n in app::nodes().into_iter().flatten() {
            for m in [
                canproto::Message::SetInputTorque { torque_nm: 0.0 },
                canproto::Message::Estop,
            ] {
                if let Some(f) = to_bxcan(&m.emit(n)) {
                    // Three mailboxes: spin until one frees (bounded: a dead bus gives up).
                    for _ in 0..100_000 {
                        if can.transmit(&f).is_ok() {
                            break;
                        }
                    }
                }
            }
        }
    });
}
