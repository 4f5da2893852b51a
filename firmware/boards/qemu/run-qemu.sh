#!/usr/bin/env bash
# Boots a critter firmware image on QEMU's mps2-an386 with UART0 (host link) and UART1 (robot
# bus, SLCAN) as TCP servers on loopback, so the host tools and the simulator connect to them.
#
#   firmware/boards/qemu/run-qemu.sh [ELF] [HOST_PORT] [BUS_PORT]
#
# Defaults: the release image, host link on 7000, robot bus on 7001. The instruction counter
# runs with -icount shift=0 (one instruction = 1 ns of virtual time), so SysTick counts are
# repeatable; semihosting passes the exit code out and reads the boot nonce of the
# host-link sessions from the host's /dev/urandom (firmware/boards/qemu/src/entropy.rs).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/../../.." && pwd)"
elf="${1:-${CARGO_TARGET_DIR:-$root/target}/thumbv7em-none-eabihf/release/critter-qemu}"
host_port="${2:-7000}"
bus_port="${3:-7001}"
if [[ ! -f "$elf" ]]; then
  echo "error: no firmware image at $elf; build it with: make firmware-qemu" >&2
  exit 2
fi
exec qemu-system-arm -machine mps2-an386 -cpu cortex-m4 \
  -display none -monitor none \
  -semihosting-config enable=on,target=native \
  -icount shift=0,align=off,sleep=off \
  -serial "tcp:127.0.0.1:${host_port},server=on,wait=off,nodelay=on" \
  -serial "tcp:127.0.0.1:${bus_port},server=on,wait=off,nodelay=on" \
  -kernel "$elf"
