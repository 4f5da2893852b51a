//! The host link on USART1 (PA9 TX, PA10 RX), which the board's ST-LINK/V2-B carries to the PC
//! as a USB virtual COM port, as an embedded-io byte stream for the app's `HostPort`.
//!
//! The USART holds one received byte, 87 µs at 115,200 baud, less than a learning decision
//! takes, so its interrupt moves bytes both ways between the data register and two queues in
//! RAM: received bytes into [`HOST_RX`] bytes, bytes to send out of [`HOST_TX`] bytes. The main
//! loop reads and writes the queues and never waits on the line, except when the host reads
//! too slowly for the queued telemetry (then a write waits for room, as on the QEMU board's
//! TCP port).

use core::cell::RefCell;
use core::convert::Infallible;
use core::sync::atomic::{AtomicU32, Ordering};

use critical_section::Mutex;
use embedded_hal_nb::serial::{Read as _, Write as _};
use heapless::spsc::{Consumer, Producer, Queue};
use static_cell::ConstStaticCell;
use stm32f4xx_hal::pac::{self, interrupt, USART1};
use stm32f4xx_hal::serial::{Rx, RxListen, Serial, Tx, TxListen};

/// Bytes queued from the host: about eight of the largest link frames.
pub const HOST_RX: usize = 2048;
/// Bytes queued for the host: telemetry, log and weight chunks (the QEMU board's TCP send
/// buffer is the same size).
pub const HOST_TX: usize = 8192;
/// The line speed of the ST-LINK virtual COM port.
pub const BAUD: u32 = 115_200;

static RX_QUEUE: ConstStaticCell<Queue<u8, HOST_RX>> = ConstStaticCell::new(Queue::new());
static TX_QUEUE: ConstStaticCell<Queue<u8, HOST_TX>> = ConstStaticCell::new(Queue::new());
static ISR_SIDE: Mutex<RefCell<Option<IsrSide>>> = Mutex::new(RefCell::new(None));
/// Received bytes lost because [`RX_QUEUE`] was full.
static RX_DROPPED: AtomicU32 = AtomicU32::new(0);
/// Line errors (overrun, framing, noise, parity) the USART reported.
static LINE_ERRORS: AtomicU32 = AtomicU32::new(0);

struct IsrSide {
    rx: Rx<USART1>,
    tx: Tx<USART1>,
    received: Producer<'static, u8>,
    to_send: Consumer<'static, u8>,
}

/// The main loop's side of the host link.
pub struct HostUart {
    received: Consumer<'static, u8>,
    to_send: Producer<'static, u8>,
}

/// Bytes the host link lost on the board's side.
#[derive(Clone, Copy, Debug, defmt::Format)]
pub struct LineLosses {
    pub rx_dropped: u32,
    pub line_errors: u32,
}

pub fn line_losses() -> LineLosses {
    LineLosses {
        rx_dropped: RX_DROPPED.load(Ordering::Relaxed),
        line_errors: LINE_ERRORS.load(Ordering::Relaxed),
    }
}

impl HostUart {
    /// Takes the configured USART and starts its interrupt.
    pub fn start(serial: Serial<USART1>) -> Self {
        let (tx, mut rx) = serial.split();
        rx.listen();
        let (received_in, received_out) = RX_QUEUE.take().split();
        let (to_send_in, to_send_out) = TX_QUEUE.take().split();
        critical_section::with(|cs| {
            ISR_SIDE.replace(
                cs,
                Some(IsrSide {
                    rx,
                    tx,
                    received: received_in,
                    to_send: to_send_out,
                }),
            );
        });
        // SAFETY: the handler below only touches ISR_SIDE, filled above.
        unsafe { cortex_m::peripheral::NVIC::unmask(pac::Interrupt::USART1) };
        Self {
            received: received_out,
            to_send: to_send_in,
        }
    }
}

impl embedded_io::ErrorType for HostUart {
    type Error = Infallible;
}

impl embedded_io::ReadReady for HostUart {
    fn read_ready(&mut self) -> Result<bool, Infallible> {
        Ok(self.received.ready())
    }
}

impl embedded_io::Read for HostUart {
    /// Queued bytes; while there are none, waits for one (the app reads only after
    /// `read_ready`).
    fn read(&mut self, out: &mut [u8]) -> Result<usize, Infallible> {
        if out.is_empty() {
            return Ok(0);
        }
        while !self.received.ready() {
            cortex_m::asm::wfe();
        }
        let mut n = 0;
        while n < out.len() {
            let Some(b) = self.received.dequeue() else {
                break;
            };
            out[n] = b;
            n += 1;
        }
        Ok(n)
    }
}

impl embedded_io::Write for HostUart {
    /// Queues what fits (waiting for room for at least one byte) and starts the sending.
    fn write(&mut self, data: &[u8]) -> Result<usize, Infallible> {
        if data.is_empty() {
            return Ok(0);
        }
        while !self.to_send.ready() {
            cortex_m::peripheral::NVIC::pend(pac::Interrupt::USART1);
            cortex_m::asm::wfe();
        }
        let mut n = 0;
        for &b in data {
            if self.to_send.enqueue(b).is_err() {
                break;
            }
            n += 1;
        }
        cortex_m::peripheral::NVIC::pend(pac::Interrupt::USART1);
        Ok(n)
    }

    /// The queued bytes go out on the interrupt; waiting here for a slow line would stall the
    /// robot bus.
    fn flush(&mut self) -> Result<(), Infallible> {
        Ok(())
    }
}

#[interrupt]
fn USART1() {
    critical_section::with(|cs| {
        let mut side = ISR_SIDE.borrow_ref_mut(cs);
        let Some(side) = side.as_mut() else {
            return;
        };
        // One byte is held; a line error is reported by the read that clears it.
        for _ in 0..2 {
            match side.rx.read() {
                Ok(b) => {
                    if side.received.enqueue(b).is_err() {
                        RX_DROPPED.fetch_add(1, Ordering::Relaxed);
                    }
                }
                Err(nb::Error::Other(_)) => {
                    LINE_ERRORS.fetch_add(1, Ordering::Relaxed);
                }
                Err(nb::Error::WouldBlock) => break,
            }
        }
        while let Some(&b) = side.to_send.peek() {
            match side.tx.write(b) {
                Ok(()) => {
                    side.to_send.dequeue();
                }
                Err(_) => break,
            }
        }
        if side.to_send.ready() {
            side.tx.listen();
        } else {
            side.tx.unlisten();
        }
    });
    cortex_m::asm::sev();
}
