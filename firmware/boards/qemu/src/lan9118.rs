//! The SMSC LAN9118 Ethernet controller of mps2-an386 (at 0x4020_0000), polled, as a smoltcp
//! [`Device`]: one received frame is copied out of the RX data FIFO into a buffer of the
//! driver, one frame to send is built in another and pushed into the TX data FIFO; the driver
//! checks and fills in the IPv4 and TCP checksums on the way ([`crate::checksum`]). No heap,
//! no interrupt (the board polls it from its main loop, which also works under `-icount`).
//!
//! Registers used (SMSC LAN9118 datasheet, §5): the RX/TX data FIFO ports at 0x00/0x20, the
//! RX status FIFO at 0x40, ID_REV 0x50, BYTE_TEST 0x64, RX_CFG 0x6C, TX_CFG 0x70, HW_CFG 0x74,
//! RX_FIFO_INF 0x7C, TX_FIFO_INF 0x80, and the MAC's own registers (MAC_CR, ADDRH, ADDRL)
//! through MAC_CSR_CMD/MAC_CSR_DATA at 0xA4/0xA8.

use core::ptr::{read_volatile, write_volatile};

use smoltcp::phy::{Checksum, Device, DeviceCapabilities, Medium};
use smoltcp::time::Instant;

use crate::checksum;

const RX_DATA_FIFO: usize = 0x00;
const TX_DATA_FIFO: usize = 0x20;
const RX_STATUS_FIFO: usize = 0x40;
const ID_REV: usize = 0x50;
const IRQ_CFG: usize = 0x54;
const INT_STS: usize = 0x58;
const INT_EN: usize = 0x5C;
const FIFO_INT: usize = 0x68;
const BYTE_TEST: usize = 0x64;
const RX_CFG: usize = 0x6C;
const TX_CFG: usize = 0x70;
const HW_CFG: usize = 0x74;
const RX_FIFO_INF: usize = 0x7C;
const TX_FIFO_INF: usize = 0x80;
/// The RX and TX data FIFO ports each answer at eight consecutive word addresses (0x00-0x1C
/// and 0x20-0x3C), so that a burst of word accesses reaches the FIFO.
const FIFO_PORT_WORDS: usize = 8;
const MAC_CSR_CMD: usize = 0xA4;
const MAC_CSR_DATA: usize = 0xA8;

/// BYTE_TEST always reads this on a LAN9118 in 32-bit mode.
const BYTE_TEST_PATTERN: u32 = 0x8765_4321;
/// ID_REV's upper half: the chip ID of the LAN9118.
const CHIP_ID: u32 = 0x0118;

const HW_CFG_SRST: u32 = 1 << 0;
/// IRQ_CFG: the IRQ pin enabled, active high, push-pull.
const IRQ_CFG_ACTIVE_HIGH: u32 = (1 << 8) | (1 << 4) | (1 << 0);
/// INT_STS/INT_EN: RX status FIFO level (more entries than FIFO_INT's RX status level).
const RSFL_INT: u32 = 1 << 3;
/// FIFO_INT: the reset value's TX data level, an RX status level of 0 (one frame interrupts).
const FIFO_INT_RX_ANY: u32 = 0x4800_0000;
const TX_CFG_TX_ON: u32 = 1 << 1;
/// TX status FIFO allow overrun: the driver never reads TX status, so the FIFO must not stall.
const TX_CFG_TXSAO: u32 = 1 << 2;
const MAC_CSR_BUSY: u32 = 1 << 31;
const MAC_CSR_READ: u32 = 1 << 30;

const MAC_CR: u32 = 1;
const MAC_ADDRH: u32 = 2;
const MAC_ADDRL: u32 = 3;
const MAC_CR_FDPX: u32 = 1 << 20;
const MAC_CR_TXEN: u32 = 1 << 3;
const MAC_CR_RXEN: u32 = 1 << 2;

/// TX command A: first and last segment of a frame in one buffer.
const TX_CMD_A_FIRST: u32 = 1 << 13;
const TX_CMD_A_LAST: u32 = 1 << 12;

/// RX status: error summary (CRC, length, runt, ...).
const RX_STS_ERROR: u32 = 1 << 15;

/// The largest Ethernet frame, header included, without its 4-byte FCS.
pub const MAX_FRAME: usize = 1514;
/// A received frame with its FCS, rounded up to whole FIFO words.
const RX_BUF: usize = 1520;

/// Why the controller did not come up.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InitError {
    /// BYTE_TEST or ID_REV did not read as a LAN9118's: no controller at that address.
    NotFound,
    /// The soft reset did not complete.
    ResetTimeout,
    /// A MAC register access stayed busy.
    MacTimeout,
}

/// Counters of what the driver saw.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Stats {
    pub rx_frames: u32,
    pub tx_frames: u32,
    /// Frames received with the error bit set, or longer than [`MAX_FRAME`]: dropped.
    pub rx_dropped: u32,
    /// Frames received whose IPv4 header or TCP segment does not sum right: dropped.
    pub rx_bad_checksum: u32,
}

impl Stats {
    /// Frames moved either way.
    pub fn frames(&self) -> u32 {
        self.rx_frames.wrapping_add(self.tx_frames)
    }
}

/// The polled LAN9118.
pub struct Lan9118 {
    base: usize,
    mac: [u8; 6],
    rx_buf: [u8; RX_BUF],
    tx_buf: [u8; MAX_FRAME],
    pub stats: Stats,
}

fn read(base: usize, offset: usize) -> u32 {
    // SAFETY: `base` is a LAN9118's register block (the contract of `Lan9118::new`), offset
    // one of its 32-bit registers.
    unsafe { read_volatile((base + offset) as *const u32) }
}

fn write(base: usize, offset: usize, value: u32) {
    // SAFETY: as in `read`.
    unsafe { write_volatile((base + offset) as *mut u32, value) }
}

/// Polls for a busy bit to clear, a bounded number of times.
fn wait_clear(base: usize, offset: usize, bit: u32) -> bool {
    (0..100_000).any(|_| read(base, offset) & bit == 0)
}

impl Lan9118 {
    /// Resets the controller at `base` and starts its transmitter and receiver (full duplex,
    /// the MAC address it holds, its own address and broadcast accepted).
    ///
    /// # Safety
    /// `base` must be the address of a LAN9118's register block, and only one `Lan9118` may
    /// exist for it.
    pub unsafe fn new(base: usize) -> Result<Self, InitError> {
        if read(base, BYTE_TEST) != BYTE_TEST_PATTERN || read(base, ID_REV) >> 16 != CHIP_ID {
            return Err(InitError::NotFound);
        }
        write(base, HW_CFG, HW_CFG_SRST);
        if !wait_clear(base, HW_CFG, HW_CFG_SRST) {
            return Err(InitError::ResetTimeout);
        }
        let mut dev = Self {
            base,
            mac: [0; 6],
            rx_buf: [0; RX_BUF],
            tx_buf: [0; MAX_FRAME],
            stats: Stats::default(),
        };
        let low = dev.mac_read(MAC_ADDRL)?;
        let high = dev.mac_read(MAC_ADDRH)?;
        let [a, b, c, d] = low.to_le_bytes();
        let [e, f, _, _] = high.to_le_bytes();
        dev.mac = [a, b, c, d, e, f];
        // No RX offset or end padding: a frame's bytes start at its first FIFO word.
        write(base, RX_CFG, 0);
        write(base, TX_CFG, TX_CFG_TX_ON | TX_CFG_TXSAO);
        write(base, INT_EN, 0);
        write(base, FIFO_INT, FIFO_INT_RX_ANY);
        write(base, IRQ_CFG, IRQ_CFG_ACTIVE_HIGH);
        // Clearing PRMS (set by reset) filters on the MAC address; broadcast stays accepted.
        dev.mac_write(MAC_CR, MAC_CR_FDPX | MAC_CR_TXEN | MAC_CR_RXEN)?;
        Ok(dev)
    }

    /// The controller's MAC address (QEMU's `-nic ...,mac=` or its default 52:54:00:12:34:56).
    pub fn mac(&self) -> [u8; 6] {
        self.mac
    }

    fn mac_read(&mut self, reg: u32) -> Result<u32, InitError> {
        write(self.base, MAC_CSR_CMD, MAC_CSR_BUSY | MAC_CSR_READ | reg);
        if !wait_clear(self.base, MAC_CSR_CMD, MAC_CSR_BUSY) {
            return Err(InitError::MacTimeout);
        }
        Ok(read(self.base, MAC_CSR_DATA))
    }

    fn mac_write(&mut self, reg: u32, value: u32) -> Result<(), InitError> {
        write(self.base, MAC_CSR_DATA, value);
        write(self.base, MAC_CSR_CMD, MAC_CSR_BUSY | reg);
        if wait_clear(self.base, MAC_CSR_CMD, MAC_CSR_BUSY) {
            Ok(())
        } else {
            Err(InitError::MacTimeout)
        }
    }

    /// Takes the next good frame out of the RX FIFO into `rx_buf`; its length without FCS.
    /// Bad or oversized frames are read out and dropped.
    fn receive_frame(&mut self) -> Option<usize> {
        loop {
            if !self.rx_pending() {
                return None;
            }
            let status = read(self.base, RX_STATUS_FIFO);
            // Packet length, bits 29:16, FCS included.
            let len = ((status >> 16) & 0x3FFF) as usize;
            let words = len.div_ceil(4);
            if status & RX_STS_ERROR != 0 || !(4..=RX_BUF).contains(&len) {
                for _ in 0..words {
                    read(self.base, RX_DATA_FIFO);
                }
                self.stats.rx_dropped += 1;
                continue;
            }
            // The data port is aliased over eight words: a block of eight reads at rising
            // addresses pops eight words, in as many loads as there are words.
            let mut blocks = self.rx_buf[..words * 4].chunks_exact_mut(4 * FIFO_PORT_WORDS);
            for block in &mut blocks {
                let popped: [u32; FIFO_PORT_WORDS] =
                    core::array::from_fn(|i| read(self.base, RX_DATA_FIFO + 4 * i));
                for (bytes, word) in block.chunks_exact_mut(4).zip(popped) {
                    bytes.copy_from_slice(&word.to_le_bytes());
                }
            }
            for bytes in blocks.into_remainder().chunks_exact_mut(4) {
                bytes.copy_from_slice(&read(self.base, RX_DATA_FIFO).to_le_bytes());
            }
            self.stats.rx_frames += 1;
            if !checksum::verify(&self.rx_buf[..len - 4]) {
                self.stats.rx_bad_checksum += 1;
                continue;
            }
            return Some(len - 4);
        }
    }

    /// Whether a received frame waits in the RX FIFO.
    pub fn rx_pending(&self) -> bool {
        // RXSUSED, bits 23:16: entries in the RX status FIFO (one per received frame).
        (read(self.base, RX_FIFO_INF) >> 16) & 0xFF != 0
    }

    /// Sleeps (WFI) until a frame arrives or another interrupt (SysTick, every millisecond)
    /// comes; returns at once if a frame is already there. The controller's interrupt line is
    /// armed only for the sleep: [`on_interrupt`] disarms it.
    pub fn sleep_until_frame(&mut self) {
        cortex_m::interrupt::free(|_| {
            write(self.base, INT_STS, RSFL_INT);
            write(self.base, INT_EN, RSFL_INT);
            if !self.rx_pending() {
                // With interrupts masked, WFI still wakes on a pending one, which runs once
                // they are unmasked: no frame is missed between the check and the sleep.
                cortex_m::asm::wfi();
            }
            write(self.base, INT_EN, 0);
        });
    }

    /// Room in the TX data FIFO for a frame of `len` bytes and its two command words.
    fn tx_room(base: usize, len: usize) -> bool {
        // TDFREE, bits 15:0: free bytes in the TX data FIFO.
        (read(base, TX_FIFO_INF) & 0xFFFF) as usize >= len + 8
    }
}

/// Pushes one frame into the TX FIFO; the controller sends it once its last word is in.
fn send_frame(base: usize, frame: &[u8]) {
    let len = frame.len() as u32;
    // Wait (bounded) for room: QEMU sends each frame at once, a real chip drains at line rate.
    let _ = (0..100_000).any(|_| Lan9118::tx_room(base, frame.len()));
    write(base, TX_DATA_FIFO, TX_CMD_A_FIRST | TX_CMD_A_LAST | len);
    // Command B: packet tag (the length, for a status reader) and packet length.
    write(base, TX_DATA_FIFO, (len << 16) | len);
    let word = |w: &[u8]| u32::from_le_bytes([w[0], w[1], w[2], w[3]]);
    // Eight words at a time through the data port's eight aliases, as on receive.
    let mut blocks = frame.chunks_exact(4 * FIFO_PORT_WORDS);
    for block in &mut blocks {
        for (i, w) in block.chunks_exact(4).enumerate() {
            write(base, TX_DATA_FIFO + 4 * i, word(w));
        }
    }
    let mut words = blocks.remainder().chunks_exact(4);
    for w in &mut words {
        write(base, TX_DATA_FIFO, word(w));
    }
    let rest = words.remainder();
    if !rest.is_empty() {
        let mut last = [0u8; 4];
        last[..rest.len()].copy_from_slice(rest);
        write(base, TX_DATA_FIFO, u32::from_le_bytes(last));
    }
}

/// A received frame, borrowed from the driver's buffer.
pub struct RxToken<'a> {
    frame: &'a [u8],
}

/// Room to build one frame to send.
pub struct TxToken<'a> {
    base: usize,
    buf: &'a mut [u8; MAX_FRAME],
    sent: &'a mut u32,
}

impl smoltcp::phy::RxToken for RxToken<'_> {
    fn consume<R, F>(self, f: F) -> R
    where
        F: FnOnce(&[u8]) -> R,
    {
        f(self.frame)
    }
}

impl smoltcp::phy::TxToken for TxToken<'_> {
    fn consume<R, F>(self, len: usize, f: F) -> R
    where
        F: FnOnce(&mut [u8]) -> R,
    {
        // smoltcp never asks for more than the MTU of `capabilities`.
        let len = len.min(MAX_FRAME);
        let result = f(&mut self.buf[..len]);
        checksum::fill(&mut self.buf[..len]);
        send_frame(self.base, &self.buf[..len]);
        *self.sent += 1;
        result
    }
}

impl Device for Lan9118 {
    type RxToken<'a> = RxToken<'a>;
    type TxToken<'a> = TxToken<'a>;

    fn receive(&mut self, _timestamp: Instant) -> Option<(RxToken<'_>, TxToken<'_>)> {
        let len = self.receive_frame()?;
        let Self {
            base,
            rx_buf,
            tx_buf,
            stats,
            ..
        } = self;
        Some((
            RxToken {
                frame: &rx_buf[..len],
            },
            TxToken {
                base: *base,
                buf: tx_buf,
                sent: &mut stats.tx_frames,
            },
        ))
    }

    fn transmit(&mut self, _timestamp: Instant) -> Option<TxToken<'_>> {
        if !Self::tx_room(self.base, MAX_FRAME) {
            return None;
        }
        Some(TxToken {
            base: self.base,
            buf: &mut self.tx_buf,
            sent: &mut self.stats.tx_frames,
        })
    }

    fn capabilities(&self) -> DeviceCapabilities {
        let mut caps = DeviceCapabilities::default();
        caps.medium = Medium::Ethernet;
        caps.max_transmission_unit = MAX_FRAME;
        // The driver sums IPv4 headers and TCP segments both ways, as the chip's checksum
        // offload would ([`checksum`]); smoltcp keeps ICMP's.
        caps.checksum.ipv4 = Checksum::None;
        caps.checksum.tcp = Checksum::None;
        caps
    }
}

/// The NVIC lines QEMU wires the LAN9118 to: 13 on mps2-an385/an386, 47 on later images.
pub const IRQ_LINES: [u16; 2] = [13, 47];

/// One of [`IRQ_LINES`], for the NVIC.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Irq(pub u16);

// SAFETY: `Irq` holds one NVIC line number, below the 240 the Cortex-M4 has.
unsafe impl cortex_m::interrupt::InterruptNumber for Irq {
    fn number(self) -> u16 {
        self.0
    }
}

/// Enables the controller's interrupt in the NVIC; it wakes [`Lan9118::sleep_until_frame`].
///
/// # Safety
/// The handler [`on_interrupt`] must be installed for [`IRQ_LINES`] (the board's
/// `DefaultHandler` calls it).
pub unsafe fn unmask_interrupt() {
    for line in IRQ_LINES {
        cortex_m::peripheral::NVIC::unmask(Irq(line));
    }
}

/// The interrupt handler's work: disarms the controller's interrupt (its level would
/// otherwise stay high); the main loop then polls the RX FIFO.
pub fn on_interrupt(base: usize) {
    write(base, INT_EN, 0);
}
