"""Run every test suite of critter and print one summary.

Called by `make test` after `make setup`. Each suite is a command; its test count is read from
its own report (cargo's "test result" lines, pytest's JUnit XML). A suite that is a single check
(a cross build, say) counts as one test. Exits non-zero if anything failed.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BUILD = ROOT / "target" / "test-reports"
THUMB = "thumbv7em-none-eabihf"
PY = sys.executable


@dataclass
class Outcome:
    name: str
    passed: int
    failed: int
    skipped: int
    seconds: float
    note: str = ""


def run(cmd: list[str], log: Path) -> tuple[int, str]:
    """Run a command, echo its output live and keep a copy in `log`."""
    print(f"\n$ {' '.join(cmd)}", flush=True)
    with log.open("w") as out:
        proc = subprocess.Popen(
            cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
        assert proc.stdout is not None
        captured = []
        for line in proc.stdout:
            sys.stdout.write(line)
            out.write(line)
            captured.append(line)
        code = proc.wait()
    return code, "".join(captured)


CARGO_RESULT = re.compile(r"test result: \w+\. (\d+) passed; (\d+) failed; (\d+) ignored")


def cargo_suite(name: str, args: list[str]) -> Outcome:
    start = time.monotonic()
    code, text = run(["cargo", *args], BUILD / f"{name}.log")
    passed = failed = skipped = 0
    for m in CARGO_RESULT.finditer(text):
        passed += int(m[1])
        failed += int(m[2])
        skipped += int(m[3])
    if code != 0 and failed == 0:
        failed = 1  # a build error: nothing ran
        return Outcome(name, passed, failed, skipped, time.monotonic() - start, "did not build")
    return Outcome(name, passed, failed, skipped, time.monotonic() - start)


def check_suite(name: str, cmds: list[list[str]]) -> Outcome:
    """A suite of commands that pass or fail as a whole, one test per command."""
    start = time.monotonic()
    passed = failed = 0
    for i, cmd in enumerate(cmds):
        code, _ = run(cmd, BUILD / f"{name}-{i}.log")
        if code == 0:
            passed += 1
        else:
            failed += 1
    return Outcome(name, passed, failed, 0, time.monotonic() - start)


def pytest_suite(name: str, paths: list[str], extra: list[str] | None = None) -> Outcome:
    start = time.monotonic()
    report = BUILD / f"{name}.xml"
    report.unlink(missing_ok=True)
    cmd = [PY, "-m", "pytest", *paths, f"--junitxml={report}", *(extra or [])]
    code, _ = run(cmd, BUILD / f"{name}.log")
    if not report.exists():
        return Outcome(name, 0, 1, 0, time.monotonic() - start, f"pytest exited {code}, no report")
    suites = ET.parse(report).getroot()
    tests = failures = skipped = 0
    for suite in suites.iter("testsuite"):
        tests += int(suite.get("tests", 0))
        failures += int(suite.get("failures", 0)) + int(suite.get("errors", 0))
        skipped += int(suite.get("skipped", 0))
    note = ""
    if code not in (0, 1) and failures == 0:
        failures, note = 1, f"pytest exited {code}"
    return Outcome(
        name, tests - failures - skipped, failures, skipped, time.monotonic() - start, note
    )


def main() -> int:
    BUILD.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("CARGO_TERM_COLOR", "never")
    outcomes = [
        cargo_suite(
            "cargo-test",
            [
                "test",
                "--workspace",
                "--exclude",
                "critter-board-qemu",
                "--exclude",
                "critter-board-stm32f429i-disc1",
            ],
        ),
        check_suite(
            "firmware-cross-build",
            [
                [
                    "cargo",
                    "build",
                    "-p",
                    "critter-learn",
                    "-p",
                    "critter-protocol",
                    "-p",
                    "critter-app",
                    "--target",
                    THUMB,
                ],
                ["cargo", "build", "--release", "-p", "critter-board-qemu", "--target", THUMB],
                # The real board's image, with the public development key (the key a robot's
                # image takes is its own, given to `make flash`); tests/test_board_*.py reads it.
                [
                    "env",
                    "CRITTER_ALLOW_DEV_KEY=1",
                    "cargo",
                    "build",
                    "--release",
                    "-p",
                    "critter-board-stm32f429i-disc1",
                    "--target",
                    THUMB,
                ],
            ],
        ),
        check_suite(
            "qemu-boot",
            # The boot self-test: log region is RAM, SysTick runs, UART0 sends; exits through
            # semihosting. The firmware itself runs forever; tests/hil drives it over Ethernet and
            # over its UARTs.
            [
                [
                    "cargo",
                    "run",
                    "-q",
                    "--release",
                    "-p",
                    "critter-board-qemu",
                    "--bin",
                    "critter-qemu-selftest",
                    "--target",
                    THUMB,
                ]
            ],
        ),
        pytest_suite("pytest", ["protocol/tests", "hil-sim/tests", "host/tests", "tests"]),
    ]
    print("\n== critter test summary ==")
    for o in outcomes:
        extra = f", {o.skipped} skipped" if o.skipped else ""
        note = f"  ({o.note})" if o.note else ""
        print(
            f"{o.name:<22} {o.passed} passed, {o.failed} failed{extra}  [{o.seconds:.0f} s]{note}"
        )
    passed = sum(o.passed for o in outcomes)
    failed = sum(o.failed for o in outcomes)
    skipped = sum(o.skipped for o in outcomes)
    print(f"TOTAL: {passed} passed, {failed} failed" + (f", {skipped} skipped" if skipped else ""))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
