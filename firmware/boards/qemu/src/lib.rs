//! Board support for QEMU's mps2-an386 (Cortex-M4F, 25 MHz): TCP ports over the LAN9118
//! Ethernet controller and the CMSDK APB UARTs as embedded-io byte streams, SysTick as the time base, and the step log's memory region.
#![no_std]

use cortex_m_semihosting::debug;

pub mod checksum;
pub mod clock;
pub mod entropy;
pub mod key;
pub mod lan9118;
pub mod mem;
pub mod net;
pub mod serve;
pub mod uart;

/// Ends the program: semihosting SYS_EXIT_EXTENDED passes the verdict through to QEMU's exit
/// status, which is what a test reads. Semihosting is otherwise used only for the boot nonce
/// ([`entropy`]) and the key file ([`key`]).
pub fn exit(success: bool) -> ! {
    debug::exit(if success {
        debug::EXIT_SUCCESS
    } else {
        debug::EXIT_FAILURE
    });
    loop {
        cortex_m::asm::wfi();
    }
}

/// A panic ends the program with a failing exit status, in every binary of this board.
#[panic_handler]
fn panic(_info: &core::panic::PanicInfo) -> ! {
    exit(false)
}

/// Every interrupt without its own handler: the LAN9118's (it only wakes the main loop from
/// its sleep, [`lan9118::Lan9118::sleep_until_frame`]); any other one ends the program as a
/// failure.
#[cortex_m_rt::exception]
unsafe fn DefaultHandler(irqn: i16) {
    if lan9118::IRQ_LINES
        .iter()
        .any(|&line| i32::from(line) == i32::from(irqn))
    {
        lan9118::on_interrupt(LAN9118_BASE);
    } else {
        exit(false);
    }
}

/// Base address of the CMSDK APB UART that carries the host link (QEMU's first `-serial`).
pub const UART0_BASE: usize = 0x4000_4000;
/// Base address of the CMSDK APB UART that carries the robot bus as SLCAN text (second `-serial`).
pub const UART1_BASE: usize = 0x4000_5000;
/// UART2 of mps2-an386 (the bench writes the host link's output there, unconnected).
pub const UART2_BASE: usize = 0x4000_6000;
/// Base address of the LAN9118 Ethernet controller (QEMU's `lan9118-mmio`, `-nic ...`).
pub const LAN9118_BASE: usize = 0x4020_0000;
/// The board's system clock, which drives SysTick (QEMU's mps2 SYSCLK_FRQ).
pub const SYSCLK_HZ: u32 = 25_000_000;

/// The step log's region (PSRAM at 0x2100_0000, see memory.x), as bounds from the linker.
pub fn log_region_bounds() -> (usize, usize) {
    extern "C" {
        static __slog: u8;
        static __elog: u8;
    }
    // Only the addresses of the linker symbols are taken, never their contents.
    (
        core::ptr::addr_of!(__slog) as usize,
        core::ptr::addr_of!(__elog) as usize,
    )
}
