# critter: `make demo` runs the whole system, `make test` runs every test suite.
# Every target installs what it needs through `make setup`, which is idempotent.

SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
.DEFAULT_GOAL := help

VENV        := .venv
PY          := $(VENV)/bin/python
PIP         := $(PY) -m pip --disable-pip-version-check -q
THUMB       := thumbv7em-none-eabihf
STAMPS      := $(VENV)/.stamps
export CARGO_TERM_COLOR ?= never
# One venv for every Python package; maturin builds the bindings into it.
export VIRTUAL_ENV := $(abspath $(VENV))

LEARN_SOURCES := $(shell find firmware/learn firmware/learn-py -name '*.rs' -o -name 'Cargo.toml' -o -name 'pyproject.toml' 2>/dev/null)
PY_PROJECTS   := protocol/pyproject.toml hil-sim/pyproject.toml host/pyproject.toml

.PHONY: help setup setup-rust setup-qemu test lint bench bench-full fuzz firmware-qemu firmware-native \
        firmware-stm32f429i-disc1 flash demo clean

help:
	@echo "make setup   install everything a fresh machine lacks (idempotent)"
	@echo "make demo    the thesis robot experiment on the firmware, with a report in demo-out/"
	@echo "             (SEED=1 SCENARIO=lab BOARD=native|qemu QUICK=1 PAIRS=2 OUT=demo-out REFERENCE=1)"
	@echo "make test    setup, then every test suite, with one summary"
	@echo "make lint    clippy, rustfmt, ruff"
	@echo "make bench   the benchmarks"
	@echo "make bench-full  the long benchmarks (thesis chapter 6 at full size)"
	@echo "make fuzz    fuzz the protocol decoders (FUZZ_SECONDS=60 per target, nightly + cargo-fuzz)"
	@echo "make flash BOARD=stm32f429i-disc1 KEY_FILE=robot.key"
	@echo "             build the board's image with the robot's key and flash it through probe-rs"

## ---------------------------------------------------------------- setup
setup: setup-rust setup-qemu $(STAMPS)/python $(STAMPS)/learn

setup-rust:
	@command -v rustup >/dev/null || { echo "error: rustup not found; install Rust from your package manager or rustup first" >&2; exit 1; }
	@rustup target list --installed | grep -qx '$(THUMB)' || rustup target add $(THUMB)

setup-qemu:
	@command -v qemu-system-arm >/dev/null || { \
	  echo "installing qemu-system-arm through apt-get"; \
	  SUDO=$$([ "$$(id -u)" = 0 ] || echo sudo); \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq qemu-system-arm >/dev/null; }

$(PY):
	python3 -m venv $(VENV)

# Third-party Python packages, pinned by requirements.lock.
$(STAMPS)/deps: requirements.lock | $(PY)
	$(PIP) install -r requirements.lock
	@mkdir -p $(STAMPS) && touch $@

# The Rust learner core as the Python module critter_learn (release build, as the host uses it).
$(STAMPS)/learn: $(STAMPS)/deps $(LEARN_SOURCES) Cargo.lock
	$(VENV)/bin/maturin develop --release --quiet -m firmware/learn-py/Cargo.toml
	@touch $@

# critter's own Python packages, editable, without touching the pinned dependencies.
$(STAMPS)/python: $(STAMPS)/deps $(PY_PROJECTS)
	$(PIP) install --no-deps --no-build-isolation -e ./protocol -e ./hil-sim -e ./host
	@touch $@

## ---------------------------------------------------------------- build, test
firmware-qemu: setup-rust
	cargo build --release -p critter-board-qemu --target $(THUMB)

firmware-native: setup-rust
	cargo build --release -p critter-board-native

## ---------------------------------------------------------------- a real board
# The STM32F429I-DISC1 image (firmware/boards/stm32f429i-disc1). Its host-link key is compiled
# in from KEY_FILE (`critter keys new PATH` writes one); the public development key only with
# ALLOW_DEV_KEY=1, for a bench board. `make test` builds it with the development key.
FLASH_BOARDS := stm32f429i-disc1
PROBE_CHIP   := STM32F429ZITx
KEY_FILE     ?=
ALLOW_DEV_KEY ?=
BOARD_ELF    := target/$(THUMB)/release/critter-stm32f429i-disc1
ifneq ($(KEY_FILE),)
export CRITTER_KEY_FILE := $(abspath $(KEY_FILE))
endif
ifneq ($(ALLOW_DEV_KEY),)
export CRITTER_ALLOW_DEV_KEY := $(ALLOW_DEV_KEY)
endif

firmware-stm32f429i-disc1: setup-rust
	cargo build --release -p critter-board-stm32f429i-disc1 --target $(THUMB)

# Flashes through probe-rs (installed here when missing, never by setup or test) and resets
# the board; `probe-rs attach --chip $(PROBE_CHIP) $(BOARD_ELF)` then shows its defmt log.
flash:
	@case "$(BOARD)" in $(FLASH_BOARDS)) ;; \
	  *) echo "error: BOARD=$(BOARD): flash takes a real board: BOARD=stm32f429i-disc1" >&2; exit 2 ;; esac
	@if [ -z "$(KEY_FILE)" ] && [ "$(ALLOW_DEV_KEY)" != 1 ]; then \
	  echo "error: no key: make flash BOARD=$(BOARD) KEY_FILE=robot.key (\`critter keys new robot.key\` writes one)," >&2; \
	  echo "       or ALLOW_DEV_KEY=1 for a bench board that may take the public development key" >&2; exit 2; fi
	$(MAKE) -s firmware-$(BOARD)
	@command -v probe-rs >/dev/null || { \
	  echo "installing probe-rs (cargo install probe-rs-tools --locked; a few minutes, once)"; \
	  cargo install probe-rs-tools --locked || { \
	    echo "error: probe-rs did not build; on Linux it needs libudev-dev and pkg-config" >&2; exit 1; }; }
	@probe-rs list 2>/dev/null | grep -q '^\[' || { \
	  echo "error: no debug probe found: plug the board's ST-LINK USB port (CN1, mini-B) into this" >&2; \
	  echo "       machine (on Linux, install probe-rs's udev rules), then run make flash again" >&2; exit 1; }
	probe-rs download --chip $(PROBE_CHIP) $(BOARD_ELF)
	probe-rs reset --chip $(PROBE_CHIP)
	@echo "flashed $(BOARD); its log: probe-rs attach --chip $(PROBE_CHIP) $(BOARD_ELF)"

test: setup
	$(PY) tests/run_suites.py

## ---------------------------------------------------------------- demo
# The thesis's robot experiment (§5.2–5.3) on the firmware against the simulator, driven by the
# host tool, ending in OUT/report.md (host/src/critter/demo). QUICK=1 is the CI size.
SEED     ?= 1
SCENARIO ?= lab
BOARD    ?= native
QUICK    ?=
PAIRS    ?=
REFERENCE ?=
OUT      ?= demo-out
# Quoted for the shell: a SCENARIO or OUT path may hold spaces.
DEMO_ARGS := --seed '$(SEED)' --scenario '$(SCENARIO)' --board '$(BOARD)' --out '$(OUT)' \
             $(if $(QUICK),--quick) $(if $(PAIRS),--pairs '$(PAIRS)')
demo: setup
	@case "$(BOARD)" in native) $(MAKE) -s firmware-native ;; qemu) $(MAKE) -s firmware-qemu ;; \
	  *) echo "error: BOARD=$(BOARD): use native or qemu" >&2; exit 2 ;; esac
	$(VENV)/bin/critter demo $(DEMO_ARGS)
	$(if $(REFERENCE),$(VENV)/bin/critter reference '$(OUT)')

lint: setup
	cargo fmt --all --check
	cargo clippy --all-targets -- -D warnings
	cargo clippy -p critter-board-qemu --target $(THUMB) -- -D warnings
	CRITTER_ALLOW_DEV_KEY=1 cargo clippy -p critter-board-stm32f429i-disc1 --target $(THUMB) -- -D warnings
	cargo clippy -p critter-learn -p critter-protocol -p critter-app --target $(THUMB) -- -D warnings
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

bench: setup
	$(PY) tests/bench/run_benches.py

bench-full: setup
	$(PY) tests/bench/run_benches.py --full

## ---------------------------------------------------------------- fuzz
# Coverage-guided fuzzing (libFuzzer through cargo-fuzz, which needs nightly) of the host-link
# decoder and the SLCAN / robot-bus parsers, FUZZ_SECONDS per target. Seeds come from
# protocol/fuzz/seeds; new corpus entries go to target/fuzz-corpus, crashes to
# protocol/fuzz/artifacts.
FUZZ_SECONDS ?= 60
FUZZ_TARGETS := link_decoder slcan
fuzz: setup-rust
	@rustup toolchain list | grep -q '^nightly' || { echo "error: the nightly toolchain is missing: rustup toolchain install nightly" >&2; exit 1; }
	@command -v cargo-fuzz >/dev/null || cargo +nightly install cargo-fuzz --locked
	@for t in $(FUZZ_TARGETS); do \
	  mkdir -p target/fuzz-corpus/$$t; \
	  echo "fuzzing $$t for $(FUZZ_SECONDS) s"; \
	  (cd protocol && cargo +nightly fuzz run $$t ../target/fuzz-corpus/$$t fuzz/seeds/$$t -- \
	    -max_total_time=$(FUZZ_SECONDS) -print_final_stats=1) || exit 1; \
	done

clean:
	cargo clean
	rm -rf $(VENV)
