/* QEMU mps2-an386 memory map (checked with `info mtree` on QEMU 7.2):
     0x00000000  4 MiB  ZBT SSRAM1   -> FLASH (code and constants)
     0x20000000  4 MiB  ZBT SSRAM2/3 -> RAM, capped at the 512 KiB on-chip budget on purpose,
                                        so that the linker refuses a build that does not fit
     0x21000000 16 MiB  PSRAM        -> PSRAM, external RAM as a real board has it: the step
                                        log's own region (.log) first, then the horde's weights
                                        (.horde, used by the horde images only) */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 4M
  RAM   : ORIGIN = 0x20000000, LENGTH = 512K
  PSRAM : ORIGIN = 0x21000000, LENGTH = 16M
}

/* Stack kept free between the end of .uninit and the top of RAM. The learner bank works on
   the statics, so the deepest call chain (host command -> weights chunk encode) stays far
   below this; the build fails if .data + .bss + .uninit leave less than this for the stack. */
_stack_reserve = 32K;

SECTIONS
{
  /* NOLOAD: the step log is not zeroed at boot (16 MiB would take a while); the log's own
     header, written by the app at start, says what is valid. */
  .log (NOLOAD) : ALIGN(4)
  {
    __slog = .;
    *(.log .log.*);
    __elog = .;
  } > PSRAM

  /* The horde's demons (src/bin/horde.rs, src/bin/horde_bench.rs): NOLOAD too; the image writes every slot
     before it makes a reference to it. After the log, so that the log never moves. */
  .horde (NOLOAD) : ALIGN(8)
  {
    __shorde = .;
    *(.horde .horde.*);
    __ehorde = .;
  } > PSRAM
} INSERT AFTER .uninit;

/* With .log and .horde placed after .uninit the location counter ends in PSRAM; the stack's
   lower bound is the end of the RAM statics, not that. */
_stack_end = __euninit;

ASSERT(__euninit + _stack_reserve <= ORIGIN(RAM) + LENGTH(RAM),
  "critter: .data + .bss + .uninit leave less than _stack_reserve of the 512 KiB RAM for the stack");
