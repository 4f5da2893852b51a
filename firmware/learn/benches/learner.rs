//! Learner throughput: `cargo bench -p critter-learn --bench learner` (release profile).
//!
//! 1. The synthetic thesis stream through the 8-learner bank (tile coding once per step, each
//!    learner's reward, Greedy-GQ(λ) updates), f64 and fixed point: learner-steps per second.
//! 2. A nexting-scale workload (Modayil, White & Sutton 2014): 2000 learners over 6065 features
//!    with 457 active, λ = 0.7, 200 steps, TD(λ) and GQ(λ) prediction: ms per step.
//! 3. Memory of the thesis bank in fixed point.
//!
//! Every figure is the median of repeated runs of process CPU time, so that another process
//! on the machine costs this one its share of the cores, not its figures. A plain harness (no
//! criterion) keeps the workspace's test build light; the medians are what criterion would
//! report for runs this long.
//!
//! tests/bench/learner_bench.py also builds this file against an earlier version of the crate
//! (the baseline it compares with, side by side): it uses only the API that version has.

use std::hint::black_box;

#[path = "shared/mod.rs"]
mod shared;
use shared::{
    cpu_seconds, median, nexting_features, nexting_gamma, nexting_learners, NEXTING_ACTIVE,
    NEXTING_FEATURES, NEXTING_LAMBDA, NEXTING_STEPS,
};

use critter_learn::bank::{THESIS_FEATURES, THESIS_LEARNERS, THESIS_TRACE_CAPACITY};
use critter_learn::learner::LearnerParts;
use critter_learn::synthetic::{SyntheticStep, SyntheticThesisStream};
use critter_learn::{
    ArrayBank, ArrayStorage, Behaviour, BehaviourMode, FeatureView, Fixed, Learner, LearnerConfig,
    LearnerKind, LearnerStorage, Numerics, TargetPolicy, TraceEntry, TraceKind, Transition, F64,
    MAX_ACTIONS,
};

/// Seconds per bank step over `trajectory`, one sample per repeat.
fn thesis_bank_run<N: Numerics>(trajectory: &[SyntheticStep], initial: &[i32]) -> f64 {
    let mut bank: Box<ArrayBank<N, THESIS_LEARNERS, THESIS_FEATURES, THESIS_TRACE_CAPACITY>> =
        Box::new(ArrayBank::UNCONFIGURED);
    bank.configure(
        &SyntheticThesisStream::tile_coder_config(),
        &SyntheticThesisStream::bank_config(2026),
    )
    .unwrap();
    let behaviours: Vec<Behaviour<N>> = trajectory
        .iter()
        .map(|s| Behaviour::from_f64(s.behaviour_prob).unwrap())
        .collect();
    bank.start(initial, 0).unwrap();
    let start = cpu_seconds();
    for (s, &b) in trajectory.iter().zip(&behaviours) {
        bank.step(black_box(&s.sensors), s.action, b, false)
            .unwrap();
    }
    let elapsed = cpu_seconds() - start;
    black_box(bank.digest());
    elapsed / trajectory.len() as f64
}

struct VecStorage<N: Numerics> {
    theta: Vec<N::Theta>,
    w: Vec<N::W>,
    trace: Vec<TraceEntry<N>>,
}

impl<N: Numerics> LearnerStorage<N> for VecStorage<N> {
    fn parts_mut(&mut self) -> LearnerParts<'_, N> {
        (&mut self.theta, &mut self.w, &mut self.trace)
    }
    fn theta(&self) -> &[N::Theta] {
        &self.theta
    }
    fn w(&self) -> &[N::W] {
        &self.w
    }
    fn trace_slots(&self) -> &[TraceEntry<N>] {
        &self.trace
    }
}

/// Milliseconds per step (median over the steps after the traces filled) for 2000 learners,
/// the mean trace length, and a digest of every learner's weights (FNV-1a over their
/// digests), which tells whether two builds computed the same words.
fn nexting_run<N: Numerics>(kind: LearnerKind, features: &[Vec<u32>]) -> (f64, f64, u64) {
    let mut target = [0.0; MAX_ACTIONS];
    target[0] = 1.0;
    let mut learners: Vec<Learner<N, VecStorage<N>>> = (0..nexting_learners())
        .map(|k| {
            let cfg = LearnerConfig {
                kind,
                target: TargetPolicy::Fixed(target),
                behaviour: BehaviourMode::AssumedOne,
                trace: TraceKind::Accumulating,
                // Nexting's timescales: γ from 0.5 to 0.98.
                gamma: nexting_gamma(k),
                lambda: NEXTING_LAMBDA,
                alpha_theta: 0.1 / NEXTING_ACTIVE as f64,
                alpha_w: 0.001 / NEXTING_ACTIVE as f64,
                trace_threshold: critter_learn::learner::DEFAULT_TRACE_THRESHOLD,
                seed: k as u64,
            };
            let storage = VecStorage {
                theta: vec![N::THETA_ZERO; NEXTING_FEATURES],
                w: vec![N::W_ZERO; NEXTING_FEATURES],
                trace: vec![TraceEntry::EMPTY; NEXTING_FEATURES],
            };
            Learner::new(&cfg, NEXTING_FEATURES, 1, storage).unwrap()
        })
        .collect();
    let mut sat = critter_learn::Saturations::default();
    let mut per_step = Vec::new();
    let mut trace_len = 0;
    for t in 0..NEXTING_STEPS {
        let start = cpu_seconds();
        for (k, learner) in learners.iter_mut().enumerate() {
            // Each learner predicts its own signal (here a bit of the feature index).
            let r = N::wide_from_f64(
                ((features[t + 1][k % NEXTING_ACTIVE] >> (k % 4)) & 1) as f64,
                &mut sat,
            );
            learner
                .update(&Transition {
                    x_t: FeatureView::binary(&features[t]),
                    a_t: 0,
                    r_tp1: r,
                    x_tp1: FeatureView::binary(&features[t + 1]),
                    terminal: false,
                    behaviour: Behaviour::ONE,
                })
                .unwrap();
        }
        let elapsed = cpu_seconds() - start;
        if t >= NEXTING_STEPS / 4 {
            per_step.push(elapsed * 1e3);
        }
        trace_len = learners.iter().map(|l| l.trace().len()).sum::<usize>() / learners.len();
    }
    let mut digest = 0xcbf2_9ce4_8422_2325u64;
    for learner in &learners {
        for byte in learner.digest().to_le_bytes() {
            digest = (digest ^ byte as u64).wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    (median(per_step), trace_len as f64, digest)
}

fn main() {
    // `cargo bench -p critter-learn --bench learner -- thesis` (or `nexting`) runs one part.
    let filter: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with('-'))
        .collect();
    let wanted = |name: &str| filter.is_empty() || filter.iter().any(|f| name.contains(f.as_str()));
    if wanted("thesis") {
        thesis();
    }
    if wanted("nexting") {
        nexting();
    }
    if wanted("memory") {
        memory();
    }
}

fn thesis() {
    let steps = 20_000;
    let repeats = 7;
    let stream = SyntheticThesisStream::new(1);
    let initial = stream.initial_sensors();
    let trajectory: Vec<SyntheticStep> = stream.take(steps).collect();
    let mut f64_runs = Vec::new();
    let mut fixed_runs = Vec::new();
    // `-- thesis f64` or `-- thesis fixed` runs one number system (for instruction counts).
    let only: Vec<String> = std::env::args().skip(1).collect();
    let run_f64 = !only.iter().any(|a| a == "fixed");
    let run_fixed = !only.iter().any(|a| a == "f64");
    for _ in 0..repeats {
        if run_f64 {
            f64_runs.push(thesis_bank_run::<F64>(&trajectory, &initial));
        }
        if run_fixed {
            fixed_runs.push(thesis_bank_run::<Fixed>(&trajectory, &initial));
        }
    }
    let f64_step = if run_f64 { median(f64_runs) } else { f64::NAN };
    let fixed_step = if run_fixed {
        median(fixed_runs)
    } else {
        f64::NAN
    };
    let learners = THESIS_LEARNERS as f64;
    println!(
        "thesis stream: 8 Greedy-GQ(λ) learners, 6156 features, {steps} steps, median of {repeats}"
    );
    println!("  scalar   µs per step (8 learners)   learner-steps/s   vs 2.26 µs reference");
    for (name, s) in [("f64", f64_step), ("fixed", fixed_step)] {
        if s.is_nan() {
            continue;
        }
        println!(
            "  {name:<6} {:>14.3} {:>24.2} M {:>14.2}×",
            s * 1e6,
            learners / s / 1e6,
            THESIS_REFERENCE_US * 1e-6 / s
        );
    }
}

/// The reference library's figures (RLLib, measured outside this repository on 2026-12-15,
/// process CPU time, medians): µs per 8-learner thesis step and ms per nexting step.
const THESIS_REFERENCE_US: f64 = 2.26;
const NEXTING_REFERENCE_MS: [(&str, f64); 2] = [("TD(λ)", 38.8), ("GQ(λ)", 58.8)];

/// `-- nexting [td|gq] [f64|fixed]` runs one learner or number system (the side-by-side
/// comparison runs each in a process of its own).
fn nexting() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let has = |a: &str| args.iter().any(|x| x == a);
    let kinds: Vec<(LearnerKind, &str)> = [
        (LearnerKind::OffPolicyTd, "TD(λ)", "td"),
        (LearnerKind::Gq, "GQ(λ)", "gq"),
    ]
    .into_iter()
    .filter(|&(_, _, arg)| !(has("td") || has("gq")) || has(arg))
    .map(|(kind, name, _)| (kind, name))
    .collect();
    let scalars: Vec<&str> = ["f64", "fixed"]
        .into_iter()
        .filter(|&s| !(has("f64") || has("fixed")) || has(s))
        .collect();
    let features = nexting_features(NEXTING_STEPS);
    println!(
        "nexting scale: {} learners, {NEXTING_FEATURES} features, {NEXTING_ACTIVE} \
         active, λ 0.7, {NEXTING_STEPS} steps (median of the last 150)",
        nexting_learners()
    );
    println!("  learner  scalar   ms per step   mean trace length   vs reference   weights digest");
    for &(kind, name) in &kinds {
        let reference = NEXTING_REFERENCE_MS
            .iter()
            .find(|r| r.0 == name)
            .map_or(f64::NAN, |r| r.1);
        for &scalar in &scalars {
            let (ms, trace, digest) = if scalar == "f64" {
                nexting_run::<F64>(kind, &features)
            } else {
                nexting_run::<Fixed>(kind, &features)
            };
            println!(
                "  {name:<8} {scalar:<6} {ms:>11.2} {trace:>19.0} {:>13.2}×   {digest:016x}",
                reference / ms
            );
        }
    }
}

fn memory() {
    let bank = core::mem::size_of::<critter_learn::ThesisBank>();
    let learner = core::mem::size_of::<
        Learner<Fixed, ArrayStorage<Fixed, THESIS_FEATURES, THESIS_TRACE_CAPACITY>>,
    >();
    println!(
        "memory (fixed point, thesis configuration): {learner} bytes per learner, \
         ThesisBank {bank} bytes ({:.1} KiB of 512 KiB)",
        bank as f64 / 1024.0
    );
}
