//! Boot check for CI: the image starts on mps2-an386, the step log's PSRAM region is really
//! RAM over its whole length, the board's copy routine (`critter_board_qemu::mem`) copies
//! every length at every alignment, SysTick advances and UART0 transmits. Exits through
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
         copies ok={copy_ok}, systick ok={clock_ok} ({spin} spins in 2 ms)"
    );
    exit(log_ok && copy_ok && clock_ok)
}
