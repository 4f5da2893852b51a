//! The board's main loops: the app (`critter_app::firmware::Firmware`) over Ethernet
//! ([`ethernet`], the `critter-qemu` image) or over the UARTs ([`uart`], `critter-qemu-uart`),
//! with the thesis bank, the step log in PSRAM and the key of [`crate::key`] (the development
//! key unless `--key-file` names another); over Ethernet with a horde the host configures in
//! place of the thesis bank, its pool of demons in PSRAM beside a smaller log
//! ([`ethernet_horde`], `critter-qemu-horde`). The same loops with a
//! [`LoopMeter`] are the `critter-qemu-*-meter` images of `tests/bench/qemu_transport.py`.

use core::cell::RefCell;
use core::mem::MaybeUninit;
use core::ptr::addr_of_mut;

use critter_app::bank::LearnerBank;
use critter_app::bus_port::{InPlace, SlcanPort};
use critter_app::firmware::Firmware;
use critter_app::horde::{CONTROL_DEMONS, PREDICTION_DEMONS};
use critter_app::horde_bank::HordeLearners;
use critter_app::host_port::HostPort;
use critter_app::robot::{Robot, RobotConfig};
use critter_app::thesis_bank::{BankConfig, ThesisLearners};
use critter_learn::horde::{ControlSlot, PredictionSlot};
use critter_learn::ThesisBank;
use critter_protocol::link::{encode_frame, MAX_WIRE_FRAME};
use critter_protocol::messages::{ErrorCode, ErrorReport, Frame, Message};
use smoltcp::iface::SocketStorage;
use static_cell::ConstStaticCell;

use crate::clock::{self, SysTickClock};
use crate::entropy::{boot_nonce, BOOT_NONCE_LEN};
use crate::key::boot_key;
use crate::lan9118::Lan9118;
use crate::net::{NetStack, Refuser, TcpPort, BUS_PORT, HOST_LINK_PORT, SOCKETS};
use crate::uart::CmsdkUart;
use crate::{exit, LAN9118_BASE, SYSCLK_HZ, UART0_BASE, UART1_BASE};

/// The step log's share of the 16 MiB PSRAM: 12 MiB of 1 KiB chunks, each holding 10
/// decisions with all 46 raw sensors (`critter_protocol::step_log`); `make bench`
/// (tests/bench/firmware_memory.py) reports the capacity in decisions from the ELF.
const LOG_BYTES: usize = 12 * 1024 * 1024;

/// In PSRAM, not zeroed at boot (memory.x): a plain static, referenced once in [`app`].
#[link_section = ".log"]
static mut LOG_MEMORY: [u8; LOG_BYTES] = [0; LOG_BYTES];

static BANK: ConstStaticCell<ThesisBank> = ConstStaticCell::new(ThesisBank::UNCONFIGURED);

/// Socket buffers. The bus receives a tick's sensor frames (about 400 bytes of SLCAN) and
/// sends three command frames; the host link sends telemetry, log and weight chunks.
const BUS_RX: usize = 4096;
const BUS_TX: usize = 2048;
const HOST_RX: usize = 2048;
const HOST_TX: usize = 8192;
const REFUSER_BUF: usize = MAX_WIRE_FRAME;

static SOCKET_STORAGE: ConstStaticCell<[SocketStorage<'static>; SOCKETS]> =
    ConstStaticCell::new([SocketStorage::EMPTY; SOCKETS]);
static BUS_RX_BUF: ConstStaticCell<[u8; BUS_RX]> = ConstStaticCell::new([0; BUS_RX]);
static BUS_TX_BUF: ConstStaticCell<[u8; BUS_TX]> = ConstStaticCell::new([0; BUS_TX]);
static HOST_RX_BUF: ConstStaticCell<[u8; HOST_RX]> = ConstStaticCell::new([0; HOST_RX]);
static HOST_TX_BUF: ConstStaticCell<[u8; HOST_TX]> = ConstStaticCell::new([0; HOST_TX]);
static REFUSER_RX_BUF: ConstStaticCell<[u8; REFUSER_BUF]> = ConstStaticCell::new([0; REFUSER_BUF]);
static REFUSER_TX_BUF: ConstStaticCell<[u8; REFUSER_BUF]> = ConstStaticCell::new([0; REFUSER_BUF]);
static LINK_BUSY: ConstStaticCell<[u8; MAX_WIRE_FRAME]> = ConstStaticCell::new([0; MAX_WIRE_FRAME]);
static STACK: static_cell::StaticCell<RefCell<NetStack<'static>>> = static_cell::StaticCell::new();

type App = Firmware<'static, ThesisLearners<'static>>;

/// The boot's key ([`crate::key`]), or the end of the program with a message naming the fix.
fn key() -> critter_protocol::auth::Key {
    match boot_key(critter_app::DEV_KEY_TEXT) {
        Ok(key) => key,
        Err(e) => {
            cortex_m_semihosting::heprintln!(
                "critter-qemu: the key file named by --key-file cannot be used ({:?}); \
                 write one with `critter keys new FILE`",
                e
            );
            exit(false)
        }
    }
}

/// The app with the thesis bank and the boot's key, its clock started.
fn app(clock: &SysTickClock, nonce: [u8; BOOT_NONCE_LEN]) -> App {
    // SAFETY: the only reference ever made to the log region (this runs once: BANK.take()
    // below ends the program on a second call).
    let log_memory = unsafe { &mut *addr_of_mut!(LOG_MEMORY) };
    let key = key();
    let Ok(learners) = ThesisLearners::new(BANK.take(), BankConfig::THESIS) else {
        exit(false)
    };
    let robot = Robot::new(learners, log_memory, RobotConfig::default(), clock.now_ms());
    Firmware::new(robot, HostPort::new(key, nonce))
}

/// The horde image's share of PSRAM for the step log: what the pool of demons leaves, 9 MiB
/// (94,208 decisions with all 46 sensors, 2.6 hours at 10 Hz); `make bench` reports both from
/// the ELF.
const HORDE_LOG_BYTES: usize = 9 * 1024 * 1024;

#[link_section = ".log"]
static mut HORDE_LOG_MEMORY: [u8; HORDE_LOG_BYTES] = [0; HORDE_LOG_BYTES];

type ControlPool = [ControlSlot; CONTROL_DEMONS];
type PredictionPool = [PredictionSlot; PREDICTION_DEMONS];

/// The pool of demon slots in PSRAM (memory.x's `.horde`), not zeroed at boot: [`horde_app`]
/// writes every slot before it makes a reference to them.
#[link_section = ".horde"]
static mut CONTROL_POOL: MaybeUninit<ControlPool> = MaybeUninit::uninit();
#[link_section = ".horde"]
static mut PREDICTION_POOL: MaybeUninit<PredictionPool> = MaybeUninit::uninit();
static HORDE_TAKEN: ConstStaticCell<()> = ConstStaticCell::new(());

/// The horde image's app: a horde the host configures (`critter bank set`) over 92 control
/// and 108 prediction slots in PSRAM, booting with the thesis bank's 8 learners.
pub type HordeApp = Firmware<'static, HordeLearners<'static>>;

fn horde_app(clock: &SysTickClock, nonce: [u8; BOOT_NONCE_LEN]) -> HordeApp {
    // A second call would make second references to the statics below: end instead.
    let Some(_) = HORDE_TAKEN.try_take() else {
        exit(false)
    };
    // SAFETY: this runs once (above), so these are the only references ever made to the log
    // region and the pool; each slot is written whole, one at a time (never a whole array on
    // the stack), before the references to the arrays are made.
    let (log_memory, control, prediction) = unsafe {
        let c = addr_of_mut!(CONTROL_POOL).cast::<ControlSlot>();
        for k in 0..CONTROL_DEMONS {
            c.add(k).write(ControlSlot::UNCONFIGURED);
        }
        let p = addr_of_mut!(PREDICTION_POOL).cast::<PredictionSlot>();
        for j in 0..PREDICTION_DEMONS {
            p.add(j).write(PredictionSlot::UNCONFIGURED);
        }
        (
            &mut *addr_of_mut!(HORDE_LOG_MEMORY),
            (*addr_of_mut!(CONTROL_POOL)).assume_init_mut(),
            (*addr_of_mut!(PREDICTION_POOL)).assume_init_mut(),
        )
    };
    let key = key();
    let Ok(learners) = HordeLearners::new(control, prediction) else {
        exit(false)
    };
    let robot = Robot::new(learners, log_memory, RobotConfig::default(), clock.now_ms());
    Firmware::new(robot, HostPort::new(key, nonce))
}

fn start_clock() -> SysTickClock {
    let Some(core) = cortex_m::Peripherals::take() else {
        exit(false)
    };
    SysTickClock::start(core.SYST)
}

/// Serves the robot bus on TCP port [`BUS_PORT`] and the host link on [`HOST_LINK_PORT`]
/// of the LAN9118, as the native board does: a new bus peer starts a fresh SLCAN stream, a new
/// host a fresh session, a second host is sent `Error(LinkBusy)` and closed.
pub fn ethernet(meter: Option<&mut LoopMeter>) -> ! {
    ethernet_with(app, meter)
}

/// [`ethernet`] with the horde image's app ([`HordeApp`]): the `critter-qemu-horde` image.
pub fn ethernet_horde(meter: Option<&mut LoopMeter>) -> ! {
    ethernet_with(horde_app, meter)
}

fn ethernet_with<B: LearnerBank>(
    make_app: fn(&SysTickClock, [u8; BOOT_NONCE_LEN]) -> Firmware<'static, B>,
    mut meter: Option<&mut LoopMeter>,
) -> ! {
    let clock = start_clock();
    let nonce = boot_nonce();
    // SAFETY: the LAN9118 of mps2-an386, driven by this one instance.
    let Ok(device) = (unsafe { Lan9118::new(LAN9118_BASE) }) else {
        exit(false)
    };
    let mut seed = [0u8; 8];
    seed.copy_from_slice(&nonce[..8]);
    let stack: &RefCell<NetStack<'static>> = STACK.init(RefCell::new(NetStack::new(
        device,
        SOCKET_STORAGE.take(),
        u64::from_le_bytes(seed),
        clock::millis,
    )));
    // The host link's own socket is made before its refuser, so that a connection goes to
    // the refuser only while the host link has a peer.
    let mut bus_io = TcpPort::listen(stack, BUS_PORT, BUS_RX_BUF.take(), BUS_TX_BUF.take());
    let mut host_io = TcpPort::listen(
        stack,
        HOST_LINK_PORT,
        HOST_RX_BUF.take(),
        HOST_TX_BUF.take(),
    );
    let busy = Frame {
        seq: 0,
        message: Message::Error(ErrorReport {
            code: ErrorCode::LinkBusy,
            detail: 0,
        }),
    };
    let busy_wire = LINK_BUSY.take();
    let Ok(busy_len) = encode_frame(&busy, busy_wire) else {
        exit(false)
    };
    let mut refuser = Refuser::listen(
        stack,
        HOST_LINK_PORT,
        &busy_wire[..busy_len],
        REFUSER_RX_BUF.take(),
        REFUSER_TX_BUF.take(),
    );
    let mut fw = make_app(&clock, nonce);
    // SAFETY: the board's DefaultHandler serves the LAN9118's lines.
    unsafe { crate::lan9118::unmask_interrupt() };
    loop {
        let t0 = meter.as_ref().map(|_| clock.now_counts());
        let before = stack.borrow().device_stats();
        stack.borrow_mut().poll();
        if bus_io.maintain() {
            fw.bus = SlcanPort::new();
        }
        if host_io.maintain() {
            // A connection is no proof of the host: only signed traffic refreshes the safety
            // timer.
            fw.host.reset_session();
        }
        refuser.maintain();
        let t1 = meter.as_ref().map(|_| clock.now_counts());
        let moved = match fw.poll(&mut host_io, &mut InPlace(&mut bus_io), clock.now_ms()) {
            Ok(moved) => moved,
            Err(e) => match e {},
        };
        let t2 = meter.as_ref().map(|_| clock.now_counts());
        if moved {
            // The pass's answers and telemetry go out now, not one turn later.
            stack.borrow_mut().send();
        }
        // Without a pass that moved bytes nothing was sent after it, so the frames counted
        // now are those the network poll moved.
        let after = stack.borrow().device_stats();
        if let (Some(m), Some(t0), Some(t1), Some(t2)) = (meter.as_deref_mut(), t0, t1, t2) {
            let t3 = clock.now_counts();
            let rx = after.rx_frames.wrapping_sub(before.rx_frames);
            let tx = after.tx_frames.wrapping_sub(before.tx_frames);
            m.record((t1 - t0) + (t3 - t2), t2 - t1, rx, tx, moved);
            m.report_every(&fw);
        }
        if after.frames() == before.frames() && !moved {
            stack.borrow_mut().sleep();
        }
    }
}

/// Serves the host link on UART0 and the robot bus on UART1 (one peer each, by QEMU's
/// chardev), as a board without Ethernet does.
pub fn uart(mut meter: Option<&mut LoopMeter>) -> ! {
    /// UART speed; QEMU does not pace the UARTs, a real radio link runs at this.
    const LINK_BAUD: u32 = 115_200;
    let clock = start_clock();
    // SAFETY: the two UARTs of mps2-an386, each created once.
    let mut host_io = unsafe { CmsdkUart::new(UART0_BASE, SYSCLK_HZ, LINK_BAUD) };
    let mut bus_io = unsafe { CmsdkUart::new(UART1_BASE, SYSCLK_HZ, LINK_BAUD) };
    let mut fw = app(&clock, boot_nonce());
    loop {
        let t1 = meter.as_ref().map(|_| clock.now_counts());
        let moved = match fw.poll(&mut host_io, &mut bus_io, clock.now_ms()) {
            Ok(moved) => moved,
            Err(e) => match e {},
        };
        if let (Some(m), Some(t1)) = (meter.as_deref_mut(), t1) {
            let t2 = clock.now_counts();
            m.record(0, t2 - t1, 0, 0, moved);
            m.report_every(&fw);
        }
    }
}

/// Robot ticks between two [`LoopMeter`] reports.
const REPORT_EVERY_TICKS: u32 = 250;

/// Where the main loop's time goes, in SysTick counts (40 instructions each under QEMU's
/// `-icount shift=0`; the clock reads themselves included). A turn is busy if it moved an
/// Ethernet frame or a byte of the app's streams; idle turns are the loop waiting for input.
#[derive(Clone, Copy, Debug, Default)]
pub struct LoopMeter {
    pub net_busy: u64,
    pub net_idle: u64,
    pub app_busy: u64,
    pub app_idle: u64,
    pub busy_turns: u64,
    pub idle_turns: u64,
    /// Ethernet frames received and sent.
    pub rx_frames: u64,
    pub tx_frames: u64,
    last_report: Option<u32>,
}

impl LoopMeter {
    /// An empty meter.
    pub const fn new() -> Self {
        Self {
            net_busy: 0,
            net_idle: 0,
            app_busy: 0,
            app_idle: 0,
            busy_turns: 0,
            idle_turns: 0,
            rx_frames: 0,
            tx_frames: 0,
            last_report: None,
        }
    }

    fn record(&mut self, net: u64, app: u64, rx: u32, tx: u32, moved: bool) {
        self.rx_frames += u64::from(rx);
        self.tx_frames += u64::from(tx);
        if rx > 0 || tx > 0 || moved {
            self.net_busy += net;
            self.app_busy += app;
            self.busy_turns += 1;
        } else {
            self.net_idle += net;
            self.app_idle += app;
            self.idle_turns += 1;
        }
    }

    /// Prints the totals through semihosting (QEMU's stdout) each [`REPORT_EVERY_TICKS`]
    /// robot ticks: `LOOP tick=... net_busy=... ...`.
    fn report_every<B: LearnerBank>(&mut self, fw: &Firmware<'static, B>) {
        let tick = fw.robot.last_tick();
        let due = match self.last_report {
            None => tick > 0,
            Some(last) => tick / REPORT_EVERY_TICKS != last / REPORT_EVERY_TICKS,
        };
        if due {
            self.last_report = Some(tick);
            cortex_m_semihosting::hprintln!(
                "LOOP tick={} net_busy={} net_idle={} app_busy={} app_idle={} busy_turns={} idle_turns={} rx_frames={} tx_frames={}",
                tick,
                self.net_busy,
                self.net_idle,
                self.app_busy,
                self.app_idle,
                self.busy_turns,
                self.idle_turns,
                self.rx_frames,
                self.tx_frames
            );
        }
    }
}
