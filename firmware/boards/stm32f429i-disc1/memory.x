/* STM32F429ZIT6 on the STM32F429I-DISC1 (RM0090, UM1670):
     0x08000000  2 MiB   flash                      -> FLASH (code and constants)
     0x10000000  64 KiB  CCM data RAM (core only)   -> CCMRAM, the stack
     0x20000000  192 KiB SRAM1 + SRAM2 + SRAM3      -> RAM (.data, .bss)
     0xD0000000  8 MiB   IS42S16400J SDRAM on FMC bank 2 (SDNE1/SDCKE1) -> SDRAM: the learner
                         pool (the thesis bank) and the step log, usable only after the board
                         has started the FMC (src/sdram.rs), so nothing in it is loaded or
                         zeroed by the reset handler. */
MEMORY
{
  FLASH  : ORIGIN = 0x08000000, LENGTH = 2M
  CCMRAM : ORIGIN = 0x10000000, LENGTH = 64K
  RAM    : ORIGIN = 0x20000000, LENGTH = 192K
  SDRAM  : ORIGIN = 0xD0000000, LENGTH = 8M
}

/* The whole CCM is the stack: the main loop's deepest chain (a host command answered with a
   weights chunk) stays far below it, and a stack overflow runs off the bottom of CCM into
   unmapped memory (a HardFault) rather than into the statics. */
_stack_start = ORIGIN(CCMRAM) + LENGTH(CCMRAM);
_stack_end = ORIGIN(CCMRAM);
_stack_reserve = LENGTH(CCMRAM);

SECTIONS
{
  /* The learner pool: first in SDRAM, at a fixed address, so a test can tell from the ELF
     that the bank lives there. */
  .sdram_pool (NOLOAD) : ALIGN(8)
  {
    __spool = .;
    *(.sdram_pool .sdram_pool.*);
    __epool = .;
  } > SDRAM

  /* The step log's own region; the log's header, written by the app at start, says what is
     valid. */
  .log (NOLOAD) : ALIGN(8)
  {
    __slog = .;
    *(.log .log.*);
    __elog = .;
  } > SDRAM
} INSERT AFTER .uninit;

ASSERT(__euninit <= ORIGIN(RAM) + LENGTH(RAM),
  "critter: .data + .bss + .uninit do not fit the 192 KiB SRAM");
ASSERT(__elog <= ORIGIN(SDRAM) + LENGTH(SDRAM),
  "critter: the learner pool and the step log do not fit the 8 MiB SDRAM");
