//! The copy routine every `copy_from_slice` of unknown alignment calls (`__aeabi_memcpy`),
//! for the Cortex-M4: it loads and stores whole words at any alignment (ARMv7-M, with
//! CCR.UNALIGN_TRP clear as it is from reset), so a copy whose source and destination differ
//! in alignment, as the TCP socket buffers' copies mostly do, moves a word per load and store
//! instead of the shifts and merges compiler-builtins' portable routine needs for it.
//!
//! The loops are written in assembly so that the compiler cannot recognize them as a copy
//! and call this routine from itself.

/// `__aeabi_memcpy(dest, src, n)` of the ARM run-time ABI: copies `n` bytes from `src` to
/// `dest`, which do not overlap.
///
/// # Safety
/// `src` is valid for reads and `dest` for writes of `n` bytes, and the two do not overlap,
/// as for `core::ptr::copy_nonoverlapping`.
#[no_mangle]
pub unsafe extern "aapcs" fn __aeabi_memcpy(dest: *mut u8, src: *const u8, n: usize) {
    // SAFETY: the caller's contract, which is memcpy's; LDR and STR of a word take any
    // address on this core (LDRD and LDM, which do not, are not used), and every access is
    // within the `n` bytes from `src` and `dest`.
    unsafe {
        core::arch::asm!(
            // Two words a turn while eight bytes are left, then one word, then bytes.
            "subs {n}, {n}, #8",
            "blo 2f",
            "1:",
            "ldr {a}, [{s}], #4",
            "ldr {b}, [{s}], #4",
            "str {a}, [{d}], #4",
            "str {b}, [{d}], #4",
            "subs {n}, {n}, #8",
            "bhs 1b",
            "2:",
            "adds {n}, {n}, #4",
            "blo 3f",
            "ldr {a}, [{s}], #4",
            "str {a}, [{d}], #4",
            "subs {n}, {n}, #4",
            "3:",
            "adds {n}, {n}, #4",
            "beq 5f",
            "4:",
            "ldrb {a}, [{s}], #1",
            "strb {a}, [{d}], #1",
            "subs {n}, {n}, #1",
            "bne 4b",
            "5:",
            d = inout(reg) dest => _,
            s = inout(reg) src => _,
            n = inout(reg) n => _,
            a = out(reg) _,
            b = out(reg) _,
            options(nostack),
        );
    }
}

/// `memcpy(dest, src, n)`, for code that calls it by its C name.
///
/// # Safety
/// As for [`__aeabi_memcpy`].
#[no_mangle]
pub unsafe extern "C" fn memcpy(dest: *mut u8, src: *const u8, n: usize) -> *mut u8 {
    // SAFETY: the caller's contract is the same.
    unsafe { __aeabi_memcpy(dest, src, n) };
    dest
}
