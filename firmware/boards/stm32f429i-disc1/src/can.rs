//! The robot bus on bxCAN1, as an `embedded_can::nb::Can` for the app's `CanPort`.
//!
//! A sensor-node sample arrives as a burst of 17 frames (16 sample frames and the TickMarker)
//! and the hardware receive FIFO holds 3, so frames are not left to the main loop, which may be
//! in a learning decision: the FIFO 0 interrupt moves each frame into [`RX_FRAMES`] of RAM as it
//! arrives, and [`RobotBus::receive`] takes them from there. Transmission goes straight to the
//! three transmit mailboxes; with all three pending (a bus that does not acknowledge, or is
//! off), a new frame is refused at once rather than waited for, so the main loop never blocks
//! on the bus: the app counts it as a transmit error.

use core::cell::RefCell;
use core::sync::atomic::{AtomicU32, Ordering};

use bxcan::filter::Mask32;
use bxcan::{Fifo, Frame, Interrupt, OverrunError, Rx0, Tx};
use critical_section::Mutex;
use heapless::spsc::{Consumer, Producer, Queue};
use static_cell::ConstStaticCell;
use stm32f4xx_hal::can::Can;
use stm32f4xx_hal::pac::{self, interrupt, CAN1};

/// Frames buffered between the receive interrupt and the main loop: four ticks' worth.
pub const RX_FRAMES: usize = 128;

/// bxCAN1 bit timing for 1 Mbit/s from the 42 MHz APB1 clock (RM0090 §32.7.7, CAN_BTR):
/// prescaler 3 gives 14 time quanta per bit, 1 + 11 (BS1) + 2 (BS2), sampled at 85.7%, resync
/// jump width 1. The robot bus carries about 2,300 frames/s (16 sample frames, a TickMarker,
/// 3 motor statuses and 3 wheel commands per 10 ms tick), about 28% of 1 Mbit/s.
pub const BIT_TIMING_1MBIT_APB1_42MHZ: u32 = btr(3, 11, 2, 1);
/// The bus bit rate.
pub const BITRATE: u32 = 1_000_000;

const fn btr(prescaler: u32, bs1: u32, bs2: u32, sjw: u32) -> u32 {
    ((sjw - 1) << 24) | ((bs2 - 1) << 20) | ((bs1 - 1) << 16) | (prescaler - 1)
}
const _: () = assert!(42_000_000 / (3 * (1 + 11 + 2)) == BITRATE);

type Can1 = Can<CAN1>;

static RX_QUEUE: ConstStaticCell<Queue<Frame, RX_FRAMES>> = ConstStaticCell::new(Queue::new());
static RX_SIDE: Mutex<RefCell<Option<RxSide>>> = Mutex::new(RefCell::new(None));
/// Frames lost because [`RX_QUEUE`] was full.
static DROPPED: AtomicU32 = AtomicU32::new(0);
/// Hardware FIFO overruns (frames lost before the interrupt could take them).
static OVERRUNS: AtomicU32 = AtomicU32::new(0);

struct RxSide {
    fifo: Rx0<Can1>,
    queue: Producer<'static, Frame>,
}

/// The bus as the app's `CanPort` sees it.
pub struct RobotBus {
    tx: Tx<Can1>,
    rx: Consumer<'static, Frame>,
    /// Pending frames that a new, more urgent one replaced in a mailbox.
    pub replaced: u32,
}

/// Counters of frames the board lost before the app saw them.
#[derive(Clone, Copy, Debug, defmt::Format)]
pub struct RxLosses {
    pub dropped: u32,
    pub overruns: u32,
}

/// The interrupt side's counters.
pub fn rx_losses() -> RxLosses {
    RxLosses {
        dropped: DROPPED.load(Ordering::Relaxed),
        overruns: OVERRUNS.load(Ordering::Relaxed),
    }
}

impl RobotBus {
    /// Configures bxCAN1 (1 Mbit/s, every frame into FIFO 0, automatic bus-off recovery),
    /// waits for it to join the bus (11 recessive bits) and starts the receive interrupt.
    pub fn start(can: Can1) -> Self {
        let mut can = bxcan::Can::builder(can)
            .set_bit_timing(BIT_TIMING_1MBIT_APB1_42MHZ)
            .set_automatic_retransmit(true)
            .leave_disabled();
        can.modify_filters()
            .enable_bank(0, Fifo::Fifo0, Mask32::accept_all());
        let mut waited_ms = 0u32;
        while can.enable_non_blocking().is_err() {
            if waited_ms.is_multiple_of(1000) {
                defmt::warn!(
                    "CAN1 waits for the bus (11 recessive bits on PB8): is the transceiver \
                     powered and the bus terminated?"
                );
            }
            cortex_m::asm::delay(168_000);
            waited_ms = waited_ms.wrapping_add(1);
        }
        can.enable_interrupt(Interrupt::Fifo0MessagePending);
        let (tx, fifo, _fifo1) = can.split();
        let (producer, consumer) = RX_QUEUE.take().split();
        critical_section::with(|cs| {
            RX_SIDE.replace(
                cs,
                Some(RxSide {
                    fifo,
                    queue: producer,
                }),
            );
        });
        // SAFETY: the handler below only touches RX_SIDE, filled above.
        unsafe { cortex_m::peripheral::NVIC::unmask(pac::Interrupt::CAN1_RX0) };
        Self {
            tx,
            rx: consumer,
            replaced: 0,
        }
    }
}

/// Why a frame was not sent.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BusError {
    /// All three transmit mailboxes hold frames the bus has not taken.
    MailboxesFull,
}

impl embedded_can::Error for BusError {
    fn kind(&self) -> embedded_can::ErrorKind {
        embedded_can::ErrorKind::Overrun
    }
}

impl embedded_can::nb::Can for RobotBus {
    type Frame = Frame;
    type Error = BusError;

    fn transmit(&mut self, frame: &Frame) -> nb::Result<Option<Frame>, BusError> {
        match self.tx.transmit(frame) {
            Ok(status) => {
                let replaced = status.dequeued_frame().cloned();
                if replaced.is_some() {
                    self.replaced = self.replaced.wrapping_add(1);
                }
                Ok(replaced)
            }
            Err(nb::Error::WouldBlock) => Err(nb::Error::Other(BusError::MailboxesFull)),
            Err(nb::Error::Other(never)) => match never {},
        }
    }

    fn receive(&mut self) -> nb::Result<Frame, BusError> {
        self.rx.dequeue().ok_or(nb::Error::WouldBlock)
    }
}

#[interrupt]
fn CAN1_RX0() {
    critical_section::with(|cs| {
        let mut side = RX_SIDE.borrow_ref_mut(cs);
        let Some(side) = side.as_mut() else {
            return;
        };
        // The FIFO holds 3 frames; an overrun is reported once and then the frames are read.
        for _ in 0..4 {
            match side.fifo.receive() {
                Ok(frame) => {
                    if side.queue.enqueue(frame).is_err() {
                        DROPPED.fetch_add(1, Ordering::Relaxed);
                    }
                }
                Err(nb::Error::Other(OverrunError { .. })) => {
                    OVERRUNS.fetch_add(1, Ordering::Relaxed);
                }
                Err(nb::Error::WouldBlock) => break,
            }
        }
    });
    // Wakes the main loop from its WFE.
    cortex_m::asm::sev();
}
