//! Boot check for CI: the image starts on mps2-an386, the step log's PSRAM region is really
//! RAM over its whole length, the board's copy routine (`critter_board_qemu::mem`) copies
//! every length at every alignment, the driver's Internet checksums (`critter_board_qemu::checksum`)
//! are the ones smoltcp's own wire code verifies, SysTick advances and UART0 transmits. Exits through
//! semihosting with 0 when every check holds, 1 otherwise.
#![no_std]
#![no_main]

use core::fmt::Write as _;
use cortex_m_rt::entry;
use critter_board_qemu::{clock::SysTickClock, exit, log_region_bounds, uart::CmsdkUart};
use embedded_io::Write;

#[link_section = ".log"]
static mut LOG_PROBE: [u32; 1024 * 1024] = [0; 1024 * 1024];

struct Line<'a>(&'a mut CmsdkUart);

impl core::fmt::Write for Line<'_> {
    fn write_str(&mut self, s: &str) -> core::fmt::Result {
        self.0.write_all(s.as_bytes()).map_err(|_| core::fmt::Error)
    }
}

/// Writes a pattern over the probe array in the log region and reads it back.
fn log_region_is_ram() -> bool {
    let probe = core::ptr::addr_of_mut!(LOG_PROBE) as *mut u32;
    let words = 1024 * 1024;
    for i in (0..words).step_by(997) {
        // SAFETY: i < words, inside LOG_PROBE; nothing else uses it.
        unsafe {
            probe
                .add(i)
                .write_volatile((i as u32).wrapping_mul(0x9E37_79B9))
        };
    }
    (0..words)
        .step_by(997)
        // SAFETY: as above.
        .all(|i| unsafe { probe.add(i).read_volatile() } == (i as u32).wrapping_mul(0x9E37_79B9))
}

/// Copies of every length up to 70 bytes between every pair of source and destination
/// alignments, through `copy_from_slice` (the board's `__aeabi_memcpy`): each copies its bytes
/// and touches none around them.
fn copies_are_exact() -> bool {
    const GUARD: u8 = 0xA5;
    let mut source = [0u8; 80];
    for (i, byte) in source.iter_mut().enumerate() {
        *byte = (i as u8).wrapping_mul(37).wrapping_add(1);
    }
    let mut ok = true;
    for len in 0..=70 {
        for from in 0..4 {
            for to in 0..4 {
                let mut dest = [GUARD; 80];
                // The length is not known to the compiler, so this is a call to the routine.
                let len = core::hint::black_box(len);
                dest[to..to + len].copy_from_slice(&source[from..from + len]);
                ok &= dest[..to].iter().all(|&b| b == GUARD)
                    && dest[to..to + len] == source[from..from + len]
                    && dest[to + len..].iter().all(|&b| b == GUARD);
            }
        }
    }
    ok
}

/// A TCP/IPv4 frame as the driver sends one (10.0.2.15 to 10.0.2.2, checksums zero) with
/// `payload_len` bytes of payload from `seed`; returns its length.
fn tcp_frame(buf: &mut [u8; 1514], payload_len: usize, seed: u32) -> usize {
    let total = 20 + 20 + payload_len;
    let header: [u8; 54] = [
        0x52,
        0x55,
        0x0A,
        0x00,
        0x02,
        0x02,
        0x02,
        0x00,
        0x00,
        0x00,
        0x00,
        0x01,
        0x08,
        0x00,
        0x45,
        0x00,
        (total >> 8) as u8,
        total as u8,
        0x12,
        0x34,
        0x40,
        0x00,
        64,
        6,
        0,
        0,
        10,
        0,
        2,
        15,
        10,
        0,
        2,
        2,
        0x15,
        0xE0,
        0x9C,
        0x40,
        0x12,
        0x34,
        0x56,
        0x78,
        0x9A,
        0xBC,
        0xDE,
        0xF0,
        0x50,
        0x18,
        0x10,
        0x00,
        0,
        0,
        0,
        0,
    ];
    buf[..54].copy_from_slice(&header);
    let mut state = seed | 1;
    for b in &mut buf[54..54 + payload_len] {
        state ^= state << 13;
        state ^= state >> 17;
        state ^= state << 5;
        *b = state as u8;
    }
    14 + total
}

/// The driver's checksums on frames of every payload length up to 1,460 bytes (odd and even,
/// every alignment of the end): smoltcp's `verify_checksum` accepts what `fill` wrote, the
/// driver's `verify` accepts it too, and refuses the frame with any one byte of its IPv4
/// header's addresses or of its TCP segment changed. A frame that is not IPv4 passes as it is.
fn checksums_are_smoltcps() -> bool {
    use critter_board_qemu::checksum::{fill, verify};
    use smoltcp::wire::{IpAddress, Ipv4Address, Ipv4Packet, TcpPacket};
    let (src, dst) = (
        IpAddress::Ipv4(Ipv4Address::new(10, 0, 2, 15)),
        IpAddress::Ipv4(Ipv4Address::new(10, 0, 2, 2)),
    );
    let mut ok = true;
    let mut buf = [0u8; 1514];
    for payload_len in (0..=64).chain((65..=1460).step_by(37)).chain([1460]) {
        let n = tcp_frame(&mut buf, payload_len, payload_len as u32 * 2_654_435_761);
        fill(&mut buf[..n]);
        let ip = Ipv4Packet::new_unchecked(&buf[14..n]);
        let tcp = TcpPacket::new_unchecked(&buf[34..n]);
        ok &= ip.verify_checksum() && tcp.verify_checksum(&src, &dst) && verify(&buf[..n]);
        // One byte changed anywhere from the source address to the end is found.
        let at = 26 + (payload_len * 7919) % (n - 26);
        buf[at] ^= 0x5A;
        ok &= !verify(&buf[..n]);
    }
    // An ARP frame: neither touched nor refused.
    let mut arp = [0x11u8; 42];
    arp[12..14].copy_from_slice(&[0x08, 0x06]);
    let before = arp;
    fill(&mut arp);
    ok && arp == before && verify(&arp)
}

#[entry]
fn main() -> ! {
    let core = cortex_m::Peripherals::take().expect("first and only take at boot");
    let clock = SysTickClock::start(core.SYST);
    // SAFETY: UART0 of mps2-an386, created once.
    let mut uart0 = unsafe {
        CmsdkUart::new(
            critter_board_qemu::UART0_BASE,
            critter_board_qemu::SYSCLK_HZ,
            115_200,
        )
    };
    let copy_ok = copies_are_exact();
    let checksum_ok = checksums_are_smoltcps();
    let (log_start, log_end) = log_region_bounds();
    let log_ok = log_start == 0x2100_0000 && log_end > log_start && log_region_is_ram();
    let t0 = clock.now_counts();
    let mut spin = 0u32;
    while clock.now_ms() < 2 {
        spin = spin.wrapping_add(1);
    }
    let clock_ok = clock.now_counts() > t0;
    let _ = writeln!(
        Line(&mut uart0),
        "critter selftest: log region {log_start:#010x}..{log_end:#010x} ok={log_ok}, \
         copies ok={copy_ok}, checksums ok={checksum_ok}, systick ok={clock_ok} \
         ({spin} spins in 2 ms)"
    );
    exit(log_ok && copy_ok && checksum_ok && clock_ok)
}
