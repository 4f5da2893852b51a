//! critter firmware on QEMU's mps2-an386 over Ethernet with a horde the host configures
//! (`critter bank set horde.toml`): 92 control and 108 prediction demon slots in PSRAM (the
//! `.horde` section), the step log in the 9 MiB before them; otherwise the `critter-qemu`
//! image. It boots with the thesis bank's 8 learners as its control demons.
#![no_std]
#![no_main]

use cortex_m_rt::entry;

#[entry]
fn main() -> ! {
    critter_board_qemu::serve::ethernet_horde(None)
}
