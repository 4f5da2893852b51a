//! SysTick as the board's time base: a 24-bit down-counter at the 25 MHz system clock,
//! reloaded every millisecond, with the millisecond count kept in the SysTick exception.
//!
//! Under QEMU with `-icount shift=0` every instruction advances virtual time by 1 ns, so one
//! SysTick count (40 ns at 25 MHz) is 40 instructions: deltas of `now_cycles` are repeatable
//! instruction counts (the benchmark calibrates the ratio against a loop of known length).

use core::cell::Cell;
use core::sync::atomic::{AtomicU32, Ordering};
use cortex_m::peripheral::{syst::SystClkSource, SYST};
use cortex_m_rt::exception;

use crate::SYSCLK_HZ;

/// SysTick counts per millisecond.
pub const COUNTS_PER_MS: u32 = SYSCLK_HZ / 1000;

static MILLIS: AtomicU32 = AtomicU32::new(0);

/// The running SysTick time base.
pub struct SysTickClock {
    _syst: SYST,
    /// The last [`SysTickClock::now_counts`], which time never goes behind.
    last_counts: Cell<u64>,
}

impl SysTickClock {
    /// Starts SysTick from the processor clock with a 1 ms period and its exception enabled.
    pub fn start(mut syst: SYST) -> Self {
        syst.set_clock_source(SystClkSource::Core);
        syst.set_reload(COUNTS_PER_MS - 1);
        syst.clear_current();
        syst.enable_interrupt();
        syst.enable_counter();
        Self {
            _syst: syst,
            last_counts: Cell::new(0),
        }
    }

    /// Milliseconds since start.
    pub fn now_ms(&self) -> u64 {
        u64::from(MILLIS.load(Ordering::Relaxed))
    }

    /// SysTick counts since start (25 per µs), read without a race against the 1 ms wrap.
    ///
    /// The counter can show its reload value a little before the emulator marks the SysTick
    /// exception pending (the wrap is then in neither MILLIS nor the pending bit): a reading
    /// that would go behind the last one is such a wrap, and counts its millisecond.
    pub fn now_counts(&self) -> u64 {
        loop {
            let ms_before = MILLIS.load(Ordering::Acquire);
            let current = SYST::get_current();
            let ms_after = MILLIS.load(Ordering::Acquire);
            if ms_before == ms_after && !SYST::has_wrapped_pending() {
                let elapsed = (COUNTS_PER_MS - 1).saturating_sub(current);
                let mut counts =
                    u64::from(ms_before) * u64::from(COUNTS_PER_MS) + u64::from(elapsed);
                if counts < self.last_counts.get() {
                    counts += u64::from(COUNTS_PER_MS);
                }
                self.last_counts.set(counts);
                return counts;
            }
            // A wrap happened while reading: the exception runs, then read again.
            cortex_m::asm::nop();
        }
    }
}

/// Milliseconds since [`SysTickClock::start`] (0 before), for code that holds no clock (the
/// network stack's timestamps).
pub fn millis() -> u64 {
    u64::from(MILLIS.load(Ordering::Relaxed))
}

trait WrapPending {
    fn has_wrapped_pending() -> bool;
}

impl WrapPending for SYST {
    /// Whether the SysTick exception is pending, i.e. the counter wrapped and MILLIS lags.
    fn has_wrapped_pending() -> bool {
        // SAFETY: a read of the SCB ICSR register, which has no side effect.
        let icsr = unsafe { (*cortex_m::peripheral::SCB::PTR).icsr.read() };
        icsr & (1 << 26) != 0
    }
}

#[exception]
fn SysTick() {
    MILLIS.fetch_add(1, Ordering::Release);
}
