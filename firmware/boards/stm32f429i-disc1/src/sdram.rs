//! The board's 8 MiB IS42S16400J SDRAM on FMC bank 2 (UM1670's pin-out), started by stm32-fmc,
//! and what lives in it: the learner pool and the step log (memory.x places both sections).

use core::mem::MaybeUninit;
use core::ptr::addr_of_mut;

use critter_learn::ThesisBank;
use stm32_fmc::devices::is42s16400j_7::Is42s16400j;
use stm32f4xx_hal::fmc::FmcExt;
use stm32f4xx_hal::gpio::alt::fmc as alt;
use stm32f4xx_hal::gpio::{gpiob, gpioc, gpiod, gpioe, gpiof, gpiog};
use stm32f4xx_hal::pac::FMC;
use stm32f4xx_hal::pac::TIM5;
use stm32f4xx_hal::rcc::Clocks;
use stm32f4xx_hal::timer::delay::DelayUs;

/// The SDRAM's address (FMC SDRAM bank 2).
pub const SDRAM_BASE: usize = 0xD000_0000;
/// The SDRAM's size.
pub const SDRAM_BYTES: usize = 8 * 1024 * 1024;

/// The step log's share of SDRAM: 7 MiB of 1 KiB chunks of 10 decisions each, beside the
/// 406,136-byte thesis bank.
pub const LOG_BYTES: usize = 7 * 1024 * 1024;
const _: () = assert!(core::mem::size_of::<ThesisBank>() + LOG_BYTES <= SDRAM_BYTES);

#[link_section = ".sdram_pool"]
static mut BANK: MaybeUninit<ThesisBank> = MaybeUninit::uninit();

#[link_section = ".log"]
static mut LOG_MEMORY: MaybeUninit<[u8; LOG_BYTES]> = MaybeUninit::uninit();

/// The GPIO ports whose pins the SDRAM uses.
pub struct SdramPins {
    pub b: gpiob::Parts,
    pub c: gpioc::Parts,
    pub d: gpiod::Parts,
    pub e: gpioe::Parts,
    pub f: gpiof::Parts,
    pub g: gpiog::Parts,
}

/// What the board keeps of the ports after the SDRAM took its pins.
pub struct SparePins {
    pub pb8: gpiob::PB8,
    pub pb9: gpiob::PB9,
    pub pg13: gpiog::PG13,
}

/// The pool and the log, in SDRAM.
pub struct SdramRegions {
    pub bank: &'static mut ThesisBank,
    pub log: &'static mut [u8],
}

/// Why the SDRAM could not be used.
#[derive(Clone, Copy, Debug, defmt::Format)]
pub enum SdramError {
    /// stm32-fmc mapped the SDRAM somewhere other than memory.x's SDRAM region.
    WrongBase { base: usize },
    /// A word written did not read back: the SDRAM or its wiring is faulty.
    Pattern { at: usize },
}

/// Starts the SDRAM and hands out the pool (the thesis bank, unconfigured) and the step log
/// (zeroed). Runs once: `FMC` can be taken only once.
pub fn start(
    fmc: FMC,
    ports: SdramPins,
    clocks: &Clocks,
    delay: &mut DelayUs<TIM5>,
) -> Result<(SdramRegions, SparePins), SdramError> {
    let SdramPins { b, c, d, e, f, g } = ports;
    macro_rules! pin {
        ($alt:ident, $pin:expr) => {
            alt::$alt::from($pin.internal_pull_up(true))
        };
    }
    #[rustfmt::skip]
    let pins = (
        pin!(A0, f.pf0), pin!(A1, f.pf1), pin!(A2, f.pf2), pin!(A3, f.pf3),
        pin!(A4, f.pf4), pin!(A5, f.pf5), pin!(A6, f.pf12), pin!(A7, f.pf13),
        pin!(A8, f.pf14), pin!(A9, f.pf15), pin!(A10, g.pg0), pin!(A11, g.pg1),
        pin!(Ba0, g.pg4), pin!(Ba1, g.pg5),
        pin!(D0, d.pd14), pin!(D1, d.pd15), pin!(D2, d.pd0), pin!(D3, d.pd1),
        pin!(D4, e.pe7), pin!(D5, e.pe8), pin!(D6, e.pe9), pin!(D7, e.pe10),
        pin!(D8, e.pe11), pin!(D9, e.pe12), pin!(D10, e.pe13), pin!(D11, e.pe14),
        pin!(D12, e.pe15), pin!(D13, d.pd8), pin!(D14, d.pd9), pin!(D15, d.pd10),
        pin!(Nbl0, e.pe0), pin!(Nbl1, e.pe1),
        pin!(Sdcke1, b.pb5), pin!(Sdclk, g.pg8), pin!(Sdncas, g.pg15),
        pin!(Sdne1, b.pb6), pin!(Sdnras, f.pf11), pin!(Sdnwe, c.pc0),
    );
    let mut sdram = fmc.sdram(pins, Is42s16400j {}, clocks);
    let base = sdram.init(delay) as usize;
    if base != SDRAM_BASE {
        return Err(SdramError::WrongBase { base });
    }
    check_pattern()?;
    // SAFETY: the SDRAM is running (above) and these are the only references ever made to the
    // two statics (FMC, taken by value, exists once, so this runs once). The bank is written
    // whole before a reference to it is made; the log is zeroed before it becomes a slice.
    let regions = unsafe {
        let bank = (*addr_of_mut!(BANK)).write(ThesisBank::UNCONFIGURED);
        let log = addr_of_mut!(LOG_MEMORY) as *mut u8;
        core::ptr::write_bytes(log, 0, LOG_BYTES);
        SdramRegions {
            bank,
            log: core::slice::from_raw_parts_mut(log, LOG_BYTES),
        }
    };
    Ok((
        regions,
        SparePins {
            pb8: b.pb8,
            pb9: b.pb9,
            pg13: g.pg13,
        },
    ))
}

/// Writes a word in each 64 KiB of SDRAM, then reads them all back (so that a stuck address
/// line shows too), so that a board with a bad SDRAM stops at boot with a message instead of
/// learning from corrupt weights.
fn check_pattern() -> Result<(), SdramError> {
    const STEP: usize = 64 * 1024;
    let base = SDRAM_BASE as *mut u32;
    let word = |k: usize| 0xA5C3_0F00 ^ (k as u32).wrapping_mul(0x9E37_79B9);
    for (k, at) in (0..SDRAM_BYTES).step_by(STEP).enumerate() {
        // SAFETY: `at` is inside the running SDRAM and word-aligned; nothing else uses the
        // SDRAM yet.
        unsafe { base.add(at / 4).write_volatile(word(k)) };
    }
    for (k, at) in (0..SDRAM_BYTES).step_by(STEP).enumerate() {
        // SAFETY: as above.
        let back = unsafe { base.add(at / 4).read_volatile() };
        if back != word(k) {
            return Err(SdramError::Pattern {
                at: SDRAM_BASE + at,
            });
        }
    }
    Ok(())
}
