//! critter firmware as a std program: the same application as the robot's, with the host link
//! and the robot bus (SLCAN text) on TCP ports, for development and large simulated runs.
//!
//! ```text
//! critter-native --host-port P --bus-port Q [--key-file F] [--bind ADDR] [--horde]
//! ```
//!
//! `--horde` runs a horde the host configures (`critter bank set`) over a pool of 92 control
//! and 108 prediction demon slots, the QEMU horde image's, in place of the fixed thesis bank;
//! it boots holding the thesis bank's 8 learners as its control demons.
//!
//! Port 0 picks a free port; the ports in use are printed on the first line of stdout as
//! `critter-native listening host=P bus=Q`. Each port serves one peer at a time: while one is
//! connected, a second host is sent an `Error(LinkBusy)` frame and closed, a second bus peer
//! is closed; the first is undisturbed.

mod tcp;

use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use core::mem::MaybeUninit;
use core::ptr::addr_of_mut;

use critter_app::bank::LearnerBank;
use critter_app::firmware::Firmware;
use critter_app::horde::{CONTROL_DEMONS, PREDICTION_DEMONS};
use critter_app::horde_bank::HordeLearners;
use critter_app::host_port::HostPort;
use critter_app::robot::{Robot, RobotConfig};
use critter_app::thesis_bank::{BankConfig, ThesisLearners};
use critter_learn::horde::{ControlSlot, PredictionSlot};
use critter_learn::ThesisBank;
use critter_protocol::auth::{Key, NONCE_LEN};
use critter_protocol::link::{encode_frame, MAX_WIRE_FRAME};
use critter_protocol::messages::{ErrorCode, ErrorReport, Frame, Message};
use static_cell::ConstStaticCell;

use tcp::TcpPort;

/// Busy passes of the main loop after which a link found empty is read again.
const REREAD_PASSES: u32 = 8;

/// The step log's memory: 16 MiB, as the qemu board's PSRAM (about 690,000 thesis decisions).
const LOG_BYTES: usize = 16 * 1024 * 1024;

static BANK: ConstStaticCell<ThesisBank> = ConstStaticCell::new(ThesisBank::UNCONFIGURED);
static LOG_MEMORY: ConstStaticCell<[u8; LOG_BYTES]> = ConstStaticCell::new([0; LOG_BYTES]);

/// The horde's pool (`--horde`), written slot by slot before use ([`horde_pool`]).
static mut CONTROL_POOL: MaybeUninit<[ControlSlot; CONTROL_DEMONS]> = MaybeUninit::uninit();
static mut PREDICTION_POOL: MaybeUninit<[PredictionSlot; PREDICTION_DEMONS]> =
    MaybeUninit::uninit();
static POOL_TAKEN: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// The horde's slots, each written `UNCONFIGURED`; `None` on a second call.
fn horde_pool() -> Option<(&'static mut [ControlSlot], &'static mut [PredictionSlot])> {
    if POOL_TAKEN.swap(true, std::sync::atomic::Ordering::SeqCst) {
        return None;
    }
    // SAFETY: the flag above lets this run once, so these are the only references ever made
    // to the two statics; every slot is written whole (one at a time, never a whole array on
    // the stack) before the references are made.
    unsafe {
        let control = addr_of_mut!(CONTROL_POOL).cast::<ControlSlot>();
        for k in 0..CONTROL_DEMONS {
            control.add(k).write(ControlSlot::UNCONFIGURED);
        }
        let prediction = addr_of_mut!(PREDICTION_POOL).cast::<PredictionSlot>();
        for j in 0..PREDICTION_DEMONS {
            prediction.add(j).write(PredictionSlot::UNCONFIGURED);
        }
        Some((
            (*addr_of_mut!(CONTROL_POOL)).assume_init_mut(),
            (*addr_of_mut!(PREDICTION_POOL)).assume_init_mut(),
        ))
    }
}

struct Args {
    host_port: u16,
    bus_port: u16,
    key_file: Option<PathBuf>,
    bind: IpAddr,
    horde: bool,
}

const USAGE: &str =
    "usage: critter-native --host-port P --bus-port Q [--key-file F] [--bind ADDR] [--horde]
  --host-port P  TCP port of the host link (0 = any free port)
  --bus-port Q   TCP port of the robot bus, SLCAN text (0 = any free port)
  --key-file F   the robot's HMAC-SHA256 signing key (hex key file); default: the public
                 development key firmware/app/dev-key.txt
  --bind ADDR    address to listen on (default 127.0.0.1)
  --horde        a horde the host configures (critter bank set), 92 control and 108
                 prediction demon slots, instead of the fixed thesis bank";

/// The arguments, or None for `--help` (the usage, asked for: not an error).
fn parse_args() -> Result<Option<Args>, String> {
    let mut host_port = None;
    let mut bus_port = None;
    let mut key_file = None;
    let mut bind = IpAddr::V4(Ipv4Addr::LOCALHOST);
    let mut horde = false;
    let mut args = std::env::args().skip(1);
    while let Some(flag) = args.next() {
        let mut value = |name: &str| {
            args.next()
                .ok_or_else(|| format!("{name} needs a value\n{USAGE}"))
        };
        match flag.as_str() {
            "--host-port" => {
                let v = value("--host-port")?;
                host_port = Some(v.parse::<u16>().map_err(|_| {
                    format!("--host-port {v}: not a port number (0..65535)\n{USAGE}")
                })?);
            }
            "--bus-port" => {
                let v = value("--bus-port")?;
                bus_port = Some(v.parse::<u16>().map_err(|_| {
                    format!("--bus-port {v}: not a port number (0..65535)\n{USAGE}")
                })?);
            }
            "--key-file" => key_file = Some(PathBuf::from(value("--key-file")?)),
            "--bind" => {
                let v = value("--bind")?;
                bind = v
                    .parse()
                    .map_err(|_| format!("--bind {v}: not an IP address\n{USAGE}"))?;
            }
            "--horde" => horde = true,
            "-h" | "--help" => return Ok(None),
            other => return Err(format!("unknown argument {other}\n{USAGE}")),
        }
    }
    Ok(Some(Args {
        host_port: host_port.ok_or_else(|| format!("--host-port is required\n{USAGE}"))?,
        bus_port: bus_port.ok_or_else(|| format!("--bus-port is required\n{USAGE}"))?,
        key_file,
        bind,
        horde,
    }))
}

/// The Error frame a second host connection gets before it is closed.
fn link_busy_frame() -> Vec<u8> {
    let frame = Frame {
        seq: 0,
        message: Message::Error(ErrorReport {
            code: ErrorCode::LinkBusy,
            detail: 0,
        }),
    };
    let mut wire = [0u8; MAX_WIRE_FRAME];
    match encode_frame(&frame, &mut wire) {
        Ok(n) => wire[..n].to_vec(),
        Err(_) => Vec::new(),
    }
}

fn main() -> ExitCode {
    let args = match parse_args() {
        Ok(Some(a)) => a,
        Ok(None) => {
            println!("{USAGE}");
            return ExitCode::SUCCESS;
        }
        Err(message) => {
            eprintln!("error: {message}");
            return ExitCode::from(2);
        }
    };
    let key = match &args.key_file {
        Some(path) => match Key::from_file(path) {
            Ok(k) => k,
            Err(e) => {
                eprintln!("error: key file {}: {e}", path.display());
                return ExitCode::from(2);
            }
        },
        None => {
            eprintln!("critter-native: no --key-file, using the public development key");
            match Key::parse(critter_app::DEV_KEY_TEXT) {
                Ok(k) => k,
                Err(e) => {
                    eprintln!("error: the built-in development key does not parse: {e}");
                    return ExitCode::from(2);
                }
            }
        }
    };
    // The boot nonce of the host link's sessions: OS randomness, fresh on every start, so
    // frames recorded before a restart never verify after it.
    let mut boot_nonce = [0u8; NONCE_LEN];
    if let Err(e) = getrandom::fill(&mut boot_nonce) {
        eprintln!("error: the operating system gives no random bytes for the session nonce: {e}");
        return ExitCode::from(2);
    }
    let bind = |port| SocketAddr::new(args.bind, port);
    let (host_io, bus_io) = match (
        TcpPort::bind(bind(args.host_port), link_busy_frame()),
        TcpPort::bind(bind(args.bus_port), Vec::new()),
    ) {
        (Ok(h), Ok(b)) => (h, b),
        (Err(e), _) | (_, Err(e)) => {
            let fix = if e.kind() == std::io::ErrorKind::AddrNotAvailable {
                "--bind an address of this machine (127.0.0.1, or 0.0.0.0 for all)"
            } else {
                "pick free ports or pass 0"
            };
            eprintln!("error: cannot listen on {}: {e}; {fix}", args.bind);
            return ExitCode::from(2);
        }
    };
    let (Ok(host_addr), Ok(bus_addr)) = (host_io.local_addr(), bus_io.local_addr()) else {
        eprintln!("error: cannot read the listening addresses");
        return ExitCode::from(2);
    };

    let start = Instant::now();
    let hello = |addr: (u16, u16)| {
        println!("critter-native listening host={} bus={}", addr.0, addr.1);
    };
    let ports = (host_addr.port(), bus_addr.port());
    if args.horde {
        let Some((control, prediction)) = horde_pool() else {
            eprintln!("error: the horde's pool is taken");
            return ExitCode::from(2);
        };
        let learners = match HordeLearners::new(control, prediction) {
            Ok(l) => l,
            Err(e) => {
                eprintln!("error: the horde does not configure: {e:?}");
                return ExitCode::from(2);
            }
        };
        hello(ports);
        serve(learners, key, boot_nonce, start, host_io, bus_io)
    } else {
        let learners = match ThesisLearners::new(BANK.take(), BankConfig::THESIS) {
            Ok(l) => l,
            Err(e) => {
                eprintln!("error: the thesis bank does not configure: {e:?}");
                return ExitCode::from(2);
            }
        };
        hello(ports);
        serve(learners, key, boot_nonce, start, host_io, bus_io)
    }
}

/// The board's loop: the app over `learners` on the two ports, until the process ends.
fn serve<B: LearnerBank>(
    learners: B,
    key: Key,
    boot_nonce: [u8; NONCE_LEN],
    start: Instant,
    mut host_io: TcpPort,
    mut bus_io: TcpPort,
) -> ! {
    let now_ms = || start.elapsed().as_millis() as u64;
    let robot = Robot::new(
        learners,
        LOG_MEMORY.take(),
        RobotConfig::default(),
        now_ms(),
    );
    let mut fw = Firmware::new(robot, HostPort::new(key, boot_nonce));

    let mut idle_polls = 0u32;
    let mut busy_polls = 0u32;
    loop {
        let now = now_ms();
        // Waiting peers are looked at when idle: accepted on a free port, refused on a busy one.
        if !bus_io.is_connected() || idle_polls > 0 {
            if bus_io.may_accept() && bus_io.accept() {
                fw.bus = critter_app::bus_port::SlcanPort::new();
            }
            if host_io.may_accept() && host_io.accept() {
                // A connection is no proof of the host: only signed traffic refreshes the
                // safety timer.
                fw.host.reset_session();
            }
        }
        match fw.poll(&mut host_io, &mut bus_io, now) {
            // More may be waiting: poll again at once. What the pass wrote and did not flush
            // (SLCAN acks of a tick not yet complete) goes with the tick's WheelCommands. A
            // link found empty is read again every few busy passes, so a steady stream on one
            // never keeps the other waiting for the loop to go idle.
            Ok(true) => {
                idle_polls = 0;
                busy_polls = busy_polls.wrapping_add(1);
                if busy_polls.is_multiple_of(REREAD_PASSES) {
                    bus_io.reread();
                    host_io.reread();
                }
            }
            Ok(false) => {
                idle_polls = idle_polls.saturating_add(1);
                // Nothing left to take: send what is buffered, then sleep until either link
                // has input (lockstep's latency is the firmware's answer time); the clock is
                // looked at least every millisecond.
                bus_io.send_pending();
                host_io.send_pending();
                TcpPort::wait_any([&mut bus_io, &mut host_io], Duration::from_millis(1));
            }
            Err(e) => match e {},
        }
    }
}
