//! `critter-qemu-horde` with the main loop's instruction meter (`serve::LoopMeter`), reported
//! through semihosting every 250 robot ticks; run by `tests/bench/horde_loop.py` under
//! `-icount shift=0`: the whole firmware with a horde, as it runs.
#![no_std]
#![no_main]

use cortex_m_rt::entry;
use critter_board_qemu::serve::{self, LoopMeter};
use static_cell::ConstStaticCell;

static METER: ConstStaticCell<LoopMeter> = ConstStaticCell::new(LoopMeter::new());

#[entry]
fn main() -> ! {
    serve::ethernet_horde(Some(METER.take()))
}
