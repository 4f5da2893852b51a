//! `make bench` (tests/bench/horde_bench.py): the 200-demon horde of issue 16 on the
//! Cortex-M4F, its weights in the board's PSRAM, measured under QEMU with
//! `-icount shift=0,align=off,sleep=off` from SysTick deltas (one count = 40 instructions).
//!
//! The horde (critter_app::horde: 92 Greedy-GQ(λ) control demons on the thesis coder, 108
//! TD(λ) nexting predictions on its one-action twin) learns from critter-learn's seeded
//! synthetic thesis stream, its 11 sensors spread over the 46 (`synthetic_sensors`). After
//! `WARMUP_DECISIONS` decisions (the predictions' traces take about 117 to fill), each of
//! `DECISIONS` decisions times the control bank's step and the prediction bank's step apart;
//! between steps, outside the timed part, the image sums every demon's trace length, from
//! which the bench script counts the external-RAM accesses.
//!
//! Results go out on UART0 as `BENCH key=value` lines; semihosting only gives the exit code.
#![no_std]
#![no_main]

use core::fmt::Write as _;
use core::mem::{size_of, MaybeUninit};
use core::ptr::addr_of_mut;

use cortex_m_rt::entry;
use critter_app::horde::{
    synthetic_ranges, synthetic_sensors, CONTROL, CONTROL_DEMONS, PREDICTION, PREDICTION_DEMONS,
    TILE_SENSORS,
};
use critter_board_qemu::clock::SysTickClock;
use critter_board_qemu::uart::CmsdkUart;
use critter_board_qemu::{exit, SYSCLK_HZ, UART0_BASE};
use critter_learn::horde::{
    ControlSlot, ControlStorage, FixedHorde, HordeLayout, PredictionSlot, PredictionStorage,
};
use critter_learn::synthetic::SyntheticThesisStream;
use critter_learn::{Behaviour, Fixed};
use embedded_io::Write as _;

const WARMUP_DECISIONS: usize = 150;
const DECISIONS: usize = 200;

type ControlSlots = [ControlSlot; CONTROL_DEMONS];
type PredictionSlots = [PredictionSlot; PREDICTION_DEMONS];

/// The demons, in PSRAM (memory.x's `.horde`), not zeroed at boot: [`main`] writes them whole
/// before any reference to them exists.
#[link_section = ".horde"]
static mut CONTROL_SLOTS: MaybeUninit<ControlSlots> = MaybeUninit::uninit();
#[link_section = ".horde"]
static mut PREDICTION_SLOTS: MaybeUninit<PredictionSlots> = MaybeUninit::uninit();

struct Out<'a>(&'a mut CmsdkUart);

impl core::fmt::Write for Out<'_> {
    fn write_str(&mut self, s: &str) -> core::fmt::Result {
        self.0.write_all(s.as_bytes()).map_err(|_| core::fmt::Error)
    }
}

/// A fault ends the run as a failure instead of spinning in the default handler.
#[cortex_m_rt::exception]
unsafe fn HardFault(_frame: &cortex_m_rt::ExceptionFrame) -> ! {
    exit(false)
}

fn median(values: &mut [u32]) -> u64 {
    values.sort_unstable();
    values.get(values.len() / 2).map_or(0, |&v| u64::from(v))
}

#[entry]
fn main() -> ! {
    static mut CONTROL_COUNTS: [u32; DECISIONS] = [0; DECISIONS];
    static mut PREDICTION_COUNTS: [u32; DECISIONS] = [0; DECISIONS];
    static mut HORDE_COUNTS: [u32; DECISIONS] = [0; DECISIONS];

    let Some(core) = cortex_m::Peripherals::take() else {
        exit(false)
    };
    let clock = SysTickClock::start(core.SYST);
    // SAFETY: UART0 of mps2-an386, created once.
    let mut uart = unsafe { CmsdkUart::new(UART0_BASE, SYSCLK_HZ, 115_200) };
    let instructions_per_count = u64::from(1_000_000_000 / SYSCLK_HZ);

    // SAFETY: `main` runs once, and these are the only references ever made to the two
    // statics. Each slot is written whole, one at a time (a whole array would be built on the
    // stack first), before the reference to the array is made.
    let (control_slots, prediction_slots) = unsafe {
        let control = addr_of_mut!(CONTROL_SLOTS).cast::<ControlSlot>();
        for k in 0..CONTROL_DEMONS {
            control.add(k).write(ControlSlot::UNCONFIGURED);
        }
        let prediction = addr_of_mut!(PREDICTION_SLOTS).cast::<PredictionSlot>();
        for j in 0..PREDICTION_DEMONS {
            prediction.add(j).write(PredictionSlot::UNCONFIGURED);
        }
        (
            (*addr_of_mut!(CONTROL_SLOTS)).assume_init_mut(),
            (*addr_of_mut!(PREDICTION_SLOTS)).assume_init_mut(),
        )
    };
    let ranges = synthetic_ranges();
    let layout = HordeLayout {
        tile_sensors: TILE_SENSORS,
        ranges: &ranges,
        control: &CONTROL,
        prediction: &PREDICTION,
    };
    let t = clock.now_counts();
    let Ok(mut horde) = FixedHorde::new(control_slots, prediction_slots, &layout) else {
        exit(false)
    };
    let configure_counts = clock.now_counts() - t;

    let mut stream = SyntheticThesisStream::new(7);
    if horde
        .start(&synthetic_sensors(&stream.initial_sensors()), 0)
        .is_err()
    {
        exit(false);
    }
    let (mut control_trace_sum, mut prediction_trace_sum) = (0u64, 0u64);
    for i in 0..WARMUP_DECISIONS + DECISIONS {
        let Some(step) = stream.next() else {
            exit(false)
        };
        let sensors = synthetic_sensors(&step.sensors);
        // b(s_t, a_t) in Q15, as the robot's decision loop passes it.
        let mu = f64::from((step.behaviour_prob * 32768.0) as u16) / 32768.0;
        let Ok(behaviour) = Behaviour::<Fixed>::from_f64(mu) else {
            exit(false)
        };
        let t0 = clock.now_counts();
        if horde
            .step_control(&sensors, step.action, behaviour, false)
            .is_err()
        {
            exit(false);
        }
        let t1 = clock.now_counts();
        if horde.step_prediction(&sensors, false).is_err() {
            exit(false);
        }
        let t2 = clock.now_counts();
        if i < WARMUP_DECISIONS {
            continue;
        }
        let k = i - WARMUP_DECISIONS;
        CONTROL_COUNTS[k] = (t1 - t0) as u32;
        PREDICTION_COUNTS[k] = (t2 - t1) as u32;
        HORDE_COUNTS[k] = (t2 - t0) as u32;
        for slot in horde.control().slots() {
            control_trace_sum += slot.learner.trace().len() as u64;
        }
        for slot in horde.prediction().slots() {
            prediction_trace_sum += slot.learner.trace().len() as u64;
        }
    }
    let evictions: u64 = horde
        .control()
        .slots()
        .iter()
        .map(|s| u64::from(s.learner.counters().trace_evictions))
        .chain(
            horde
                .prediction()
                .slots()
                .iter()
                .map(|s| u64::from(s.learner.counters().trace_evictions)),
        )
        .sum();
    let saturations =
        horde.control().saturations().total() + horde.prediction().saturations().total();
    let max_prediction_trace = horde
        .prediction()
        .slots()
        .iter()
        .map(|s| s.learner.counters().max_trace_len)
        .max()
        .unwrap_or(0);

    let i = |counts: u64| counts * instructions_per_count;
    let control = i(median(CONTROL_COUNTS));
    let prediction = i(median(PREDICTION_COUNTS));
    let whole = i(median(HORDE_COUNTS));
    let mut out = Out(&mut uart);
    let x100 = |sum: u64, n: usize| sum * 100 / (DECISIONS * n) as u64;
    let lines: [(&str, u64); 19] = [
        ("instructions_per_systick_count", instructions_per_count),
        ("decisions", DECISIONS as u64),
        ("warmup_decisions", WARMUP_DECISIONS as u64),
        ("control_demons", CONTROL_DEMONS as u64),
        ("prediction_demons", PREDICTION_DEMONS as u64),
        ("horde_step_median", whole),
        ("control_bank_step_median", control),
        ("prediction_bank_step_median", prediction),
        ("configure_instructions", i(configure_counts)),
        (
            "control_trace_len_mean_x100",
            x100(control_trace_sum, CONTROL_DEMONS),
        ),
        (
            "prediction_trace_len_mean_x100",
            x100(prediction_trace_sum, PREDICTION_DEMONS),
        ),
        ("prediction_trace_len_max", u64::from(max_prediction_trace)),
        ("trace_evictions", evictions),
        ("saturations", saturations),
        ("control_slot_bytes", size_of::<ControlSlot>() as u64),
        ("prediction_slot_bytes", size_of::<PredictionSlot>() as u64),
        ("control_storage_bytes", size_of::<ControlStorage>() as u64),
        (
            "prediction_storage_bytes",
            size_of::<PredictionStorage>() as u64,
        ),
        (
            "digest_low32",
            (horde.control().digest() ^ horde.prediction().digest()) & 0xffff_ffff,
        ),
    ];
    for (key, value) in lines {
        let _ = writeln!(out, "BENCH {key}={value}");
    }
    let _ = writeln!(out, "BENCH done");
    exit(true)
}
