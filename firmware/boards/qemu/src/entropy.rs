//! The boot nonce of the host link's sessions (see `critter_protocol::auth`): 16 bytes that
//! differ on every boot.
//!
//! mps2-an386 has no hardware random number generator and no storage that survives a reboot,
//! and under `-icount` everything the guest can observe on its own (SysTick, instruction
//! timing) repeats exactly from boot to boot. What does differ is outside the guest: QEMU's
//! semihosting (`-semihosting-config enable=on,target=native`, as the cargo runner, the tests
//! and the benchmarks start it) opens files of the host, so the nonce is read from the host's
//! `/dev/urandom`. If that file cannot be read, the host's wall-clock time (semihosting
//! SYS_TIME, seconds) and the semihosting elapsed-ticks counter are used instead: they still
//! differ between two boots a second apart, but are guessable, so a deployment must keep
//! `/dev/urandom` readable.

use cortex_m_semihosting::{nr, syscall};

/// Bytes of the boot nonce.
pub const BOOT_NONCE_LEN: usize = 16;

/// Semihosting's "the call failed" result.
const FAILED: usize = usize::MAX;

/// 16 bytes from the host's `/dev/urandom`, or the wall-clock fallback (module docs).
pub fn boot_nonce() -> [u8; BOOT_NONCE_LEN] {
    let mut nonce = [0u8; BOOT_NONCE_LEN];
    if read_host_urandom(&mut nonce) {
        return nonce;
    }
    // SAFETY: SYS_TIME takes no arguments and returns seconds since the epoch.
    let seconds = unsafe { syscall!(TIME) } as u32;
    // SAFETY: SYS_CLOCK takes no arguments and returns centiseconds since the start.
    let centis = unsafe { syscall!(CLOCK) } as u32;
    nonce[..4].copy_from_slice(&seconds.to_le_bytes());
    nonce[4..8].copy_from_slice(&centis.to_le_bytes());
    nonce
}

fn read_host_urandom(out: &mut [u8]) -> bool {
    let path = b"/dev/urandom\0";
    // SAFETY: SYS_OPEN reads `path.len() - 1` bytes of a NUL-terminated string that lives
    // for the call; the mode is a semihosting open mode.
    let fd = unsafe { syscall!(OPEN, path.as_ptr(), nr::open::R_BINARY, path.len() - 1) };
    if fd == FAILED {
        return false;
    }
    // SAFETY: SYS_READ writes at most `out.len()` bytes into `out`, which lives for the call;
    // it returns the number of bytes NOT read.
    let left = unsafe { syscall!(READ, fd, out.as_mut_ptr(), out.len()) };
    // SAFETY: SYS_CLOSE of the handle opened above.
    unsafe { syscall!(CLOSE, fd) };
    left == 0
}
