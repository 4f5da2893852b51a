//! `make bench`: the firmware's cost on the Cortex-M4F, measured under QEMU with
//! `-icount shift=0,align=off,sleep=off` from SysTick deltas (one count = 40 instructions).
//!
//! Three measurements over the same seeded synthetic thesis stream (critter-learn's
//! `SyntheticThesisStream`: the §5.2 sensors of a robot spinning in place, open loop):
//! 1. loops of known length check the SysTick-count-to-instruction ratio (40 at 25 MHz);
//! 2. the whole firmware as it runs by default (`RobotConfig::default()`: telemetry every 2
//!    ticks = 50 Hz, the 1 s host-silence stop armed), through `Firmware::poll` exactly as the
//!    board's main loop calls it: every tick's 20 frames arrive as SLCAN text on the bus
//!    stream (parsing, sample assembly, safety, the decision on every 10th tick, the three
//!    WheelCommands encoded and written to UART1), StateDrops are encoded and written to
//!    UART2, and the host sends a signed GetStatus keep-alive every 100 ms, as the host tools
//!    do. Every poll that moves a byte is timed; the ticks are classed by what they held, so
//!    each part's cost is the difference of two medians;
//! 3. the bank alone: `LearnerBank::learn` (one decision of 8 learners).
//!
//! Results go out on UART0 as `BENCH key=value` lines; semihosting only gives the exit code.
#![no_std]
#![no_main]

use core::fmt::Write as _;
use core::ptr::addr_of_mut;

use core::convert::Infallible;

use cortex_m_rt::entry;
use critter_app::bank::LearnerBank;
use critter_app::calibration::SensorRanges;
use critter_app::firmware::Firmware;
use critter_app::host_port::HostPort;
use critter_app::robot::{Mode, Robot, RobotConfig};
use critter_app::thesis_bank::{sensor, BankConfig, ThesisLearners};
use critter_board_qemu::clock::SysTickClock;
use critter_board_qemu::uart::CmsdkUart;
use critter_board_qemu::{exit, SYSCLK_HZ, UART0_BASE, UART1_BASE, UART2_BASE};
use critter_learn::synthetic::SyntheticThesisStream;
use critter_learn::ThesisBank;
use critter_protocol::auth::{Key, Signer, Verifier, NONCE_LEN};
use critter_protocol::bus::{BusFrame, MotorStatus, SensorSample, TickMarker, SAMPLE_FRAME_COUNT};
use critter_protocol::link::{encode_frame as encode_link, MAX_WIRE_FRAME, PROTOCOL_VERSION};
use critter_protocol::messages::{
    Command, Frame, Hello, Message, Mode as WireMode, Request, Version,
};
use critter_protocol::sensors::SENSOR_COUNT;
use critter_protocol::slcan::{encode_frame as encode_slcan, SLCAN_MAX_FRAME_TEXT};
use embedded_io::{ErrorType, Read, ReadReady, Write};

const DECISIONS: usize = 1000;
const WARMUP_DECISIONS: usize = 50;
const TICKS: usize = (WARMUP_DECISIONS + DECISIONS) * 10;
const LOG_BYTES: usize = 1024 * 1024;
/// A signed keep-alive (GetStatus) every this many ticks: 100 ms, as the host tools send.
const KEEP_ALIVE_EVERY_TICKS: u32 = 10;
/// The keep-alive goes out on ticks 5, 15, 25, ...: away from the decision ticks (9, 19, ...).
const KEEP_ALIVE_PHASE: u32 = 5;
const RX_BYTES: usize = 1024;

/// A received byte stream the bench fills before each tick; what the firmware writes goes to
/// a real UART of the board (unconnected in the bench run), as it does in service.
struct Stream {
    rx: [u8; RX_BYTES],
    len: usize,
    at: usize,
    tx: CmsdkUart,
}

impl Stream {
    fn new(tx: CmsdkUart) -> Self {
        Self {
            rx: [0; RX_BYTES],
            len: 0,
            at: 0,
            tx,
        }
    }

    fn push(&mut self, bytes: &[u8]) {
        let n = bytes.len().min(RX_BYTES - self.len);
        self.rx[self.len..self.len + n].copy_from_slice(&bytes[..n]);
        self.len += n;
    }

    fn pending(&self) -> bool {
        self.at < self.len
    }

    fn clear(&mut self) {
        self.len = 0;
        self.at = 0;
    }
}

impl ErrorType for Stream {
    type Error = Infallible;
}

impl Read for Stream {
    fn read(&mut self, buf: &mut [u8]) -> Result<usize, Infallible> {
        let n = buf.len().min(self.len - self.at);
        buf[..n].copy_from_slice(&self.rx[self.at..self.at + n]);
        self.at += n;
        Ok(n)
    }
}

impl ReadReady for Stream {
    fn read_ready(&mut self) -> Result<bool, Infallible> {
        Ok(self.pending())
    }
}

impl Write for Stream {
    fn write(&mut self, buf: &[u8]) -> Result<usize, Infallible> {
        self.tx.write(buf)
    }
    fn flush(&mut self) -> Result<(), Infallible> {
        self.tx.flush()
    }
}

/// One tick of the robot bus as SLCAN text: three motor statuses, 16 sample frames, the
/// TickMarker.
fn tick_text(tick: u32, sensors: &[i16; SENSOR_COUNT], out: &mut Stream) {
    let mut text = [0u8; SLCAN_MAX_FRAME_TEXT];
    let mut put = |frame: BusFrame, out: &mut Stream| {
        if let Ok(n) = encode_slcan(&frame.to_can(), &mut text) {
            out.push(&text[..n]);
        }
    };
    for m in 0..3u8 {
        let status = BusFrame::MotorStatus(MotorStatus {
            motor: m,
            speed: sensors[0],
            current: 100,
            temperature: 15000,
            faults: 0,
            counter: tick as u8,
        });
        put(status, out);
    }
    for k in 0..SAMPLE_FRAME_COUNT {
        if let Ok(frame) = SensorSample::from_sample(k as u8, tick, sensors) {
            put(BusFrame::SensorSample(frame), out);
        }
    }
    let marker = TickMarker {
        sample_counter: tick,
        frame_count: SAMPLE_FRAME_COUNT as u8,
        flags: 0,
    };
    put(BusFrame::TickMarker(marker), out);
}

fn host_frame(seq: u16, message: Message, out: &mut Stream) {
    let mut wire = [0u8; MAX_WIRE_FRAME];
    if let Ok(n) = encode_link(&Frame { seq, message }, &mut wire) {
        out.push(&wire[..n]);
    }
}

#[link_section = ".log"]
static mut LOG_MEMORY: [u8; LOG_BYTES] = [0; LOG_BYTES];

struct Out<'a>(&'a mut CmsdkUart);

impl core::fmt::Write for Out<'_> {
    fn write_str(&mut self, s: &str) -> core::fmt::Result {
        self.0.write_all(s.as_bytes()).map_err(|_| core::fmt::Error)
    }
}

/// `count` iterations of a two-instruction loop (subs, bne).
#[inline(never)]
fn known_loop(count: u32) {
    // SAFETY: a register-only countdown loop.
    unsafe {
        core::arch::asm!(
            "2:",
            "subs {0}, {0}, #1",
            "bne 2b",
            inout(reg) count => _,
            options(nomem, nostack),
        );
    }
}

/// `count` iterations of a four-instruction loop (two nops, subs, bne): a cross-check that
/// the SysTick ratio does not depend on the loop's shape.
#[inline(never)]
fn known_loop_4(count: u32) {
    // SAFETY: a register-only countdown loop.
    unsafe {
        core::arch::asm!(
            "2:",
            "nop",
            "nop",
            "subs {0}, {0}, #1",
            "bne 2b",
            inout(reg) count => _,
            options(nomem, nostack),
        );
    }
}

/// The 46 raw sensors with the synthetic stream's 11 in the thesis bank's places.
fn place(synthetic: &[i32; 11]) -> [i16; SENSOR_COUNT] {
    let mut s = [0i16; SENSOR_COUNT];
    let v = |i: usize| synthetic[i].clamp(i16::MIN.into(), i16::MAX.into()) as i16;
    s[usize::from(sensor::MAG_X)] = v(0);
    s[usize::from(sensor::IR_DISTANCE_2)] = v(1);
    s[usize::from(sensor::WHEEL_SPEED_0)] = v(2);
    s[usize::from(sensor::IR_DISTANCE_0)] = v(5);
    s[usize::from(sensor::IR_DISTANCE_7)] = v(7);
    s[usize::from(sensor::IR_DISTANCE_9)] = v(8);
    s[usize::from(sensor::IR_BEACON_0)] = v(9);
    s[usize::from(sensor::THERMAL_0)] = v(10);
    s
}

fn ranges() -> SensorRanges {
    let mut r = SensorRanges::FULL;
    let mut set = |s: u8, min: i16, max: i16| {
        r.min[usize::from(s)] = min;
        r.max[usize::from(s)] = max;
    };
    set(sensor::MAG_X, 100, 924);
    set(sensor::IR_DISTANCE_2, 120, 904);
    set(sensor::WHEEL_SPEED_0, 90, 934);
    set(sensor::IR_DISTANCE_0, 180, 920);
    set(sensor::IR_DISTANCE_7, 180, 920);
    set(sensor::IR_DISTANCE_9, 180, 920);
    set(sensor::IR_BEACON_0, 0, 900);
    set(sensor::THERMAL_0, 300, 820);
    r
}

fn median(values: &mut [u32]) -> u64 {
    values.sort_unstable();
    values.get(values.len() / 2).map_or(0, |&v| u64::from(v))
}

fn mean(values: &[u32]) -> u64 {
    values.iter().map(|&v| u64::from(v)).sum::<u64>() / values.len().max(1) as u64
}

#[entry]
fn main() -> ! {
    static mut BANK: ThesisBank = ThesisBank::UNCONFIGURED;
    // Of every 10 ticks: 5 plain, 3 with a StateDrop, 1 keep-alive, 1 decision.
    static mut PLAIN: [u32; 5 * DECISIONS] = [0; 5 * DECISIONS];
    static mut PLAIN_DROP: [u32; 3 * DECISIONS] = [0; 3 * DECISIONS];
    static mut KEEP_ALIVE: [u32; DECISIONS] = [0; DECISIONS];
    static mut DECISION: [u32; DECISIONS] = [0; DECISIONS];
    static mut BANK_COUNTS: [u32; DECISIONS] = [0; DECISIONS];

    let Some(core) = cortex_m::Peripherals::take() else {
        exit(false)
    };
    let clock = SysTickClock::start(core.SYST);
    // SAFETY: UART0..2 of mps2-an386, each created once.
    let mut uart = unsafe { CmsdkUart::new(UART0_BASE, SYSCLK_HZ, 115_200) };
    let bus_tx = unsafe { CmsdkUart::new(UART1_BASE, SYSCLK_HZ, 115_200) };
    let host_tx = unsafe { CmsdkUart::new(UART2_BASE, SYSCLK_HZ, 115_200) };

    // 1. SysTick counts per instruction.
    let loop_iterations = 2_000_000u32;
    let t0 = clock.now_counts();
    known_loop(loop_iterations);
    let loop_counts = clock.now_counts() - t0;
    let instructions_per_count_x1000 = 2 * u64::from(loop_iterations) * 1000 / loop_counts.max(1);
    let t0 = clock.now_counts();
    known_loop_4(loop_iterations);
    let loop4_counts = clock.now_counts() - t0;
    let check_x1000 = 4 * u64::from(loop_iterations) * 1000 / loop4_counts.max(1);
    // -icount shift=0: one instruction is 1 ns of virtual time, and SysTick counts at SYSCLK,
    // so one count is 1e9 / SYSCLK_HZ = 40 instructions. The loops above check it: the
    // four-instruction loop gives 40.00; the two-instruction loop reads 53.3 because QEMU
    // charges a TB that branches to itself as 1.5 instructions per pass.
    let instructions_per_count = u64::from(1_000_000_000 / SYSCLK_HZ);
    let to_instructions = |counts: u64| counts * instructions_per_count;

    // 2. The whole firmware at its defaults, through Firmware::poll.
    let Ok(key) = Key::parse(critter_app::DEV_KEY_TEXT) else {
        exit(false)
    };
    let Ok(learners) = ThesisLearners::new(BANK, BankConfig::THESIS) else {
        exit(false)
    };
    // SAFETY: the only reference to the log region.
    let log_memory = unsafe { &mut *addr_of_mut!(LOG_MEMORY) };
    let config = RobotConfig::default();
    let robot = Robot::new(learners, log_memory, config, 0);
    // A fixed boot nonce: the bench's host derives the session the firmware opens for its
    // Hello (the first of this boot) as the firmware does, since the UART's replies are not
    // read back here.
    let boot_nonce = [0x5a; NONCE_LEN];
    let host_nonce = [0xa5; NONCE_LEN];
    let robot_nonce = Verifier::new(key.clone(), boot_nonce).open_session(&host_nonce);
    let mut fw = Firmware::new(robot, HostPort::new(key.clone(), boot_nonce));
    let mut bus = Stream::new(bus_tx);
    let mut host = Stream::new(host_tx);
    let mut signer = Signer::new(&key, &host_nonce, &robot_nonce);
    let mut request_id = 0u32;
    let mut request = |command: Command| {
        request_id = request_id.wrapping_add(1);
        Request {
            id: request_id,
            command,
        }
    };
    let mut seq = 0u16;
    let mut send = |message: Message, host: &mut Stream| {
        seq = seq.wrapping_add(1);
        host_frame(seq, message, host);
    };
    bus.push(b"S6\rO\r");
    send(
        Message::Hello(Hello {
            protocol_version: PROTOCOL_VERSION,
            host_version: Version::default(),
            expected_config_hash: None,
            host_nonce,
        }),
        &mut host,
    );
    let Ok(learn) = signer.sign(request(Command::SetMode(WireMode::Learn))) else {
        exit(false)
    };
    send(Message::Command(learn), &mut host);
    while bus.pending() || host.pending() {
        if fw.poll(&mut host, &mut bus, 0).is_err() {
            exit(false);
        }
    }
    let _ = fw.robot.set_ranges(ranges());
    bus.clear();
    host.clear();
    if fw.robot.mode() != Mode::Learning {
        exit(false);
    }

    let mut stream = SyntheticThesisStream::new(7);
    let mut sensors = place(&stream.initial_sensors());
    let (mut n_plain, mut n_plain_drop, mut n_keep_alive, mut n_decision) = (0, 0, 0, 0);
    let mut total_counts = 0u64;
    let mut measured_ticks = 0u64;
    let mut drops_before = 0u32;
    for tick in 0..TICKS as u32 {
        let now_ms = u64::from(tick) * 10;
        tick_text(tick, &sensors, &mut bus);
        let keep_alive = tick % KEEP_ALIVE_EVERY_TICKS == KEEP_ALIVE_PHASE;
        if keep_alive {
            let Ok(signed) = signer.sign(request(Command::GetStatus)) else {
                exit(false)
            };
            send(Message::Command(signed), &mut host);
        }
        let decisions = fw.robot.counters().decisions;
        let drops = fw.host.counters.state_drops;
        let t = clock.now_counts();
        while bus.pending() || host.pending() {
            if fw.poll(&mut host, &mut bus, now_ms).is_err() {
                exit(false);
            }
        }
        let counts = clock.now_counts() - t;
        bus.clear();
        host.clear();
        let decided = fw.robot.counters().decisions != decisions;
        let dropped = fw.host.counters.state_drops != drops;
        if decided {
            // The next 100 ms of the open-loop stream.
            if let Some(step) = stream.next() {
                sensors = place(&step.sensors);
            }
        }
        if tick < (WARMUP_DECISIONS * 10) as u32 {
            drops_before = fw.host.counters.state_drops;
            continue;
        }
        total_counts += counts;
        measured_ticks += 1;
        let c = counts as u32;
        match (decided, keep_alive, dropped) {
            (true, false, true) if n_decision < DECISIONS => {
                DECISION[n_decision] = c;
                n_decision += 1;
            }
            (false, true, true) if n_keep_alive < KEEP_ALIVE.len() => {
                KEEP_ALIVE[n_keep_alive] = c;
                n_keep_alive += 1;
            }
            (false, false, true) if n_plain_drop < PLAIN_DROP.len() => {
                PLAIN_DROP[n_plain_drop] = c;
                n_plain_drop += 1;
            }
            (false, false, false) if n_plain < PLAIN.len() => {
                PLAIN[n_plain] = c;
                n_plain += 1;
            }
            _ => exit(false),
        }
    }
    let drops = fw.host.counters.state_drops - drops_before;
    if fw.robot.mode() != Mode::Learning || fw.robot.safety.is_faulted() {
        // The run must be the normal one: learning, no safety stop.
        exit(false);
    }
    let robot = &mut fw.robot;
    let updates = robot.bank.status(0).updates;
    let trace_len = robot.bank.status(0).trace_len;
    let saturations = robot.bank.saturations();

    // 3. The bank alone.
    for slot in BANK_COUNTS.iter_mut() {
        let Some(step) = stream.next() else {
            exit(false)
        };
        let s = place(&step.sensors);
        let mu = (step.behaviour_prob * 32768.0) as u16;
        let t = clock.now_counts();
        robot.bank.learn(step.action as u8, mu, &s);
        *slot = (clock.now_counts() - t) as u32;
    }

    let plain = to_instructions(median(&mut PLAIN[..n_plain]));
    let plain_drop = to_instructions(median(&mut PLAIN_DROP[..n_plain_drop]));
    let keep_alive = to_instructions(median(&mut KEEP_ALIVE[..n_keep_alive]));
    let decision = to_instructions(median(&mut DECISION[..n_decision]));
    let bank_median = to_instructions(median(BANK_COUNTS));
    let bank_mean = to_instructions(mean(BANK_COUNTS));
    let mut out = Out(&mut uart);
    let _ = writeln!(
        out,
        "BENCH instructions_per_systick_count={instructions_per_count}"
    );
    let _ = writeln!(
        out,
        "BENCH loop2_instructions_per_count_x1000={instructions_per_count_x1000}"
    );
    let _ = writeln!(
        out,
        "BENCH loop4_instructions_per_count_x1000={check_x1000}"
    );
    let _ = writeln!(out, "BENCH decisions={DECISIONS}");
    let _ = writeln!(out, "BENCH learners=8");
    let _ = writeln!(out, "BENCH measured_ticks={measured_ticks}");
    let _ = writeln!(out, "BENCH state_drops={drops}");
    let _ = writeln!(
        out,
        "BENCH firmware_total={}",
        to_instructions(total_counts)
    );
    let _ = writeln!(out, "BENCH plain_tick_median={plain}");
    let _ = writeln!(out, "BENCH plain_tick_with_drop_median={plain_drop}");
    let _ = writeln!(out, "BENCH keep_alive_tick_median={keep_alive}");
    let _ = writeln!(out, "BENCH decision_tick_median={decision}");
    let _ = writeln!(out, "BENCH bank_step_median={bank_median}");
    let _ = writeln!(out, "BENCH bank_step_mean={bank_mean}");
    let _ = writeln!(out, "BENCH updates={updates}");
    let _ = writeln!(out, "BENCH trace_len={trace_len}");
    let _ = writeln!(out, "BENCH saturations={saturations}");
    let _ = writeln!(
        out,
        "BENCH bank_bytes={}",
        core::mem::size_of::<ThesisBank>()
    );
    let _ = writeln!(
        out,
        "BENCH learner_bytes={}",
        core::mem::size_of::<
            critter_learn::BankSlot<
                critter_learn::Fixed,
                critter_learn::ArrayStorage<
                    critter_learn::Fixed,
                    { critter_learn::bank::THESIS_FEATURES },
                    { critter_learn::bank::THESIS_TRACE_CAPACITY },
                >,
            >,
        >()
    );
    let _ = writeln!(out, "BENCH done");
    exit(true)
}
