//! The thesis configuration: tile coder layout, memory of the 8-learner bank, the bank against
//! its learners run one by one, and fixed point against f64 on the synthetic thesis stream.
// Index loops read like the equations they check.
#![allow(clippy::needless_range_loop)]

use std::collections::{HashMap, HashSet};

use critter_learn::bank::{THESIS_FEATURES, THESIS_LEARNERS, THESIS_TRACE_CAPACITY};
use critter_learn::synthetic::{SyntheticThesisStream, THESIS_STEPS};
use critter_learn::{
    ArrayBank, ArrayStorage, Behaviour, FeatureView, Fixed, Learner, Numerics, StateFeatures,
    TileCoder, TileCoderConfig, TileInput, Transition, F64, MAX_ACTIONS,
};

type FixedBank = critter_learn::ThesisBank;

/// Runs `f` on a thread with a large stack: the banks are built in place but debug builds may
/// still move them through the stack.
fn with_big_stack<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> T {
    std::thread::Builder::new()
        .stack_size(64 << 20)
        .spawn(f)
        .unwrap()
        .join()
        .unwrap()
}

#[test]
fn thesis_bank_fits_512_kib() {
    let bank = core::mem::size_of::<FixedBank>();
    let learner = core::mem::size_of::<
        Learner<Fixed, ArrayStorage<Fixed, THESIS_FEATURES, THESIS_TRACE_CAPACITY>>,
    >();
    let weights = 2 * THESIS_FEATURES * 4;
    let trace = THESIS_TRACE_CAPACITY * core::mem::size_of::<critter_learn::TraceEntry<Fixed>>();
    println!(
        "thesis bank (fixed point): {bank} bytes = {:.1} KiB for {THESIS_LEARNERS} learners; \
         {learner} bytes per learner ({weights} θ and w, {trace} trace, {} configuration and state)",
        bank as f64 / 1024.0,
        learner - weights - trace
    );
    assert!(bank <= 512 * 1024, "{bank} bytes");
    assert!(learner * THESIS_LEARNERS <= bank);
}

#[test]
fn tile_coder_thesis_layout() {
    let config = TileCoderConfig::thesis([
        TileInput {
            sensor: 0,
            min: 0,
            max: 800,
        },
        TileInput {
            sensor: 1,
            min: -100,
            max: 100,
        },
        TileInput {
            sensor: 2,
            min: 1000,
            max: 3000,
        },
    ]);
    let coder = TileCoder::new(&config).unwrap();
    assert_eq!(coder.n_state_features(), 2052);
    assert_eq!(coder.n_state_features() * coder.n_actions(), 6156);
    assert_eq!(coder.active_per_state(), 6);
    let encode = |sensors: [i32; 3], last: usize| {
        let mut x = StateFeatures::<8>::EMPTY;
        coder.encode(&sensors, last, &mut x).unwrap();
        x.indices().to_vec()
    };
    let x = encode([400, 0, 2000], 2);
    assert_eq!(x.len(), 6);
    for (t, &i) in x[..4].iter().enumerate() {
        assert!(
            (t as u32 * 512..(t as u32 + 1) * 512).contains(&i),
            "tiling {t}: {i}"
        );
    }
    assert_eq!(x[4], 2048 + 2, "last action one-hot");
    assert_eq!(x[5], 2051, "bias");
    // Clamping: values beyond the calibrated range code as the range's ends.
    assert_eq!(encode([-50, -1000, 0], 0), encode([0, -100, 1000], 0));
    assert_eq!(encode([9000, 1000, 99_999], 1), encode([800, 100, 3000], 1));
    // The lowest corner is cell 0 of every tiling; the highest is the last cell.
    assert_eq!(encode([0, -100, 1000], 0)[..4], [0, 512, 1024, 1536]);
    assert_eq!(encode([800, 100, 3000], 0)[..4], [511, 1023, 1535, 2047]);
    // Generalization: a small move changes some tilings but not all (the offsets differ).
    let a = encode([400, 0, 2000], 0);
    let b = encode([430, 0, 2000], 0);
    let shared = a[..4].iter().zip(&b[..4]).filter(|(p, q)| p == q).count();
    assert!(shared > 0 && shared < 4, "shared {shared} of 4");
    // Out-of-range configuration and input are typed errors.
    let mut bad = config;
    bad.inputs[1].max = bad.inputs[1].min;
    assert!(TileCoder::new(&bad).is_err());
    let mut x = StateFeatures::<8>::EMPTY;
    assert!(coder.encode(&[1, 2], 0, &mut x).is_err(), "too few sensors");
    assert!(
        coder.encode(&[1, 2, 3], 3, &mut x).is_err(),
        "bad last action"
    );
}

/// Each tiling's cell along an input advances once per cell width, with the offset of the
/// tiling: sweeping one input over its range visits every cell of every tiling in order.
#[test]
fn tile_coder_offsets_sweep_every_cell() {
    let config = TileCoderConfig::thesis([
        TileInput {
            sensor: 0,
            min: 0,
            max: 8000,
        },
        TileInput {
            sensor: 1,
            min: 0,
            max: 1,
        },
        TileInput {
            sensor: 2,
            min: 0,
            max: 1,
        },
    ]);
    let coder = TileCoder::new(&config).unwrap();
    let mut seen: Vec<HashSet<u32>> = vec![HashSet::new(); 4];
    let mut changes = [0usize; 4];
    let mut previous: Option<Vec<u32>> = None;
    for v in 0..=8000 {
        let mut x = StateFeatures::<8>::EMPTY;
        coder.encode(&[v, 0, 0], 0, &mut x).unwrap();
        let x = x.indices().to_vec();
        for t in 0..4 {
            seen[t].insert(x[t]);
            if let Some(p) = &previous {
                if p[t] != x[t] {
                    changes[t] += 1;
                }
            }
        }
        previous = Some(x);
    }
    for t in 0..4 {
        assert_eq!(seen[t].len(), 8, "tiling {t} visits its 8 cells");
        assert_eq!(changes[t], 7);
    }
}

/// The bank shares one feature computation among its learners; running each learner alone on
/// the same transitions (tile-coding by hand) gives the same weights, bit for bit.
#[test]
fn bank_equals_learners_run_alone() {
    with_big_stack(|| {
        let steps = 3000;
        let coder_config = SyntheticThesisStream::tile_coder_config();
        let configs = SyntheticThesisStream::bank_config(17);
        let mut bank: Box<FixedBank> = Box::new(FixedBank::UNCONFIGURED);
        bank.configure(&coder_config, &configs).unwrap();
        let coder = TileCoder::new(&coder_config).unwrap();
        let stream = SyntheticThesisStream::new(5);
        let initial = stream.initial_sensors();
        let trajectory: Vec<_> = stream.take(steps).collect();

        bank.start(&initial, 0).unwrap();
        for s in &trajectory {
            let b = Behaviour::from_f64(s.behaviour_prob).unwrap();
            bank.step(&s.sensors, s.action, b, false).unwrap();
        }

        for (k, cfg) in configs.iter().enumerate().take(3) {
            let mut learner: Box<
                Learner<Fixed, ArrayStorage<Fixed, THESIS_FEATURES, THESIS_TRACE_CAPACITY>>,
            > = Box::new(Learner::UNCONFIGURED);
            learner.configure(&cfg.learner, 2052, 3).unwrap();
            let mut x_t = StateFeatures::<8>::EMPTY;
            coder.encode(&initial, 0, &mut x_t).unwrap();
            let mut last_delta = 0;
            for s in &trajectory {
                let mut x_tp1 = StateFeatures::<8>::EMPTY;
                coder.encode(&s.sensors, s.action, &mut x_tp1).unwrap();
                let r = cfg
                    .reward
                    .normalize::<Fixed>(s.sensors[cfg.reward.sensor as usize])
                    .unwrap();
                last_delta = learner
                    .update(&Transition {
                        x_t: x_t.view(),
                        a_t: s.action,
                        r_tp1: r,
                        x_tp1: x_tp1.view(),
                        terminal: false,
                        behaviour: Behaviour::from_f64(s.behaviour_prob).unwrap(),
                    })
                    .unwrap();
                x_t = x_tp1;
            }
            assert_eq!(
                learner.theta(),
                bank.slots()[k].learner.theta(),
                "learner {k}"
            );
            assert_eq!(learner.w(), bank.slots()[k].learner.w(), "learner {k}");
            assert_eq!(learner.digest(), bank.slots()[k].learner.digest());
            assert_eq!(
                last_delta,
                bank.slots()[k].last_delta(),
                "learner {k}: last δ"
            );
        }
        // Rewards differ, so the learners differ.
        assert_ne!(
            bank.slots()[0].learner.theta(),
            bank.slots()[1].learner.theta()
        );
    });
}

fn q_f64<N: Numerics>(learner_q: [N::Wide; MAX_ACTIONS]) -> [f64; 3] {
    [
        N::wide_to_f64(learner_q[0]),
        N::wide_to_f64(learner_q[1]),
        N::wide_to_f64(learner_q[2]),
    ]
}

fn argmax(q: &[f64; 3]) -> usize {
    let mut best = 0;
    for a in 1..3 {
        if q[a] > q[best] {
            best = a;
        }
    }
    best
}

/// Fixed point against f64 on the synthetic thesis stream: 8 Greedy-GQ(λ) learners, 6156
/// features, 114,000 steps, γ = 0.98, λ = 0.4, α_θ = 0.1/6, α_w = 0.001/6. Over the visited
/// state-actions the RMS difference of Q is at most 1% of the f64 Q range, and the greedy
/// action agrees on at least 99% of the visited states, for every learner.
#[test]
fn thesis_stream_fixed_vs_f64() {
    with_big_stack(|| {
        let configs = SyntheticThesisStream::bank_config(2026);
        let start = std::time::Instant::now();
        let (visited, q_fixed, fixed) = thesis_run::<Fixed>(1, &configs);
        let (_, q_reference, reference) = thesis_run::<F64>(1, &configs);
        println!(
            "{THESIS_STEPS} steps × 8 learners, fixed and f64 (test profile): {:.2} s; \
             {} visited states",
            start.elapsed().as_secs_f64(),
            visited.len()
        );

        let mut failures = Vec::new();
        println!(
            "learner  Q range   RMS ΔQ   ratio   greedy agree  saturations  max trace  evictions  max|θ|  max|w|"
        );
        let compared = compare(&visited, &q_fixed, &q_reference);
        for (k, c) in compared.iter().enumerate() {
            let (range, rms, agreement) = (c.range, c.rms, c.agreement);
            let lf = &fixed.slots()[k].learner;
            let lr = &reference.slots()[k].learner;
            let sat = lf.saturations();
            println!(
                "{k:>7} {range:>8.4} {rms:>9.2e} {:>6.3}% {:>12.2}% {:>12} {:>10} {:>10} {:>7.2} {:>7.4}",
                100.0 * rms / range,
                100.0 * agreement,
                sat.total(),
                lf.counters().max_trace_len,
                lf.counters().trace_evictions,
                lr.theta().iter().fold(0.0f64, |m, x| m.max(x.abs())),
                lr.w().iter().fold(0.0f64, |m, x| m.max(x.abs())),
            );
            let checks = [
                (
                    range > 0.1,
                    format!("learner {k} learned something: range {range}"),
                ),
                (
                    rms <= 0.01 * range,
                    format!("learner {k}: RMS {rms} within 1% of {range}"),
                ),
                (
                    agreement >= 0.99,
                    format!("learner {k}: greedy agreement {agreement}"),
                ),
                (
                    lf.counters().trace_evictions == 0,
                    format!("learner {k}: no evictions"),
                ),
            ];
            failures.extend(checks.into_iter().filter(|c| !c.0).map(|c| c.1));
        }
        assert!(failures.is_empty(), "{failures:#?}");
        println!("fixed bank digest {:016x}", fixed.digest());
    });
}

/// Streams and rounding seeds of the sweep.
const SWEEP_STREAMS: [u64; 5] = [1, 2, 3, 4, 5];
const SWEEP_SEEDS: [u64; 6] = [2026, 7, 99, 1, 2, 3];
/// Relative changes of α_θ that measure how sensitive the f64 solution itself is.
const SWEEP_PERTURBATIONS: [f64; 4] = [1e-5, -1e-5, 1e-4, -1e-4];

/// One run's Q over the visited states (in first-visit order), per learner.
type FinalQ = Vec<Vec<[f64; 3]>>;
/// The visited states in first-visit order: their features, and the actions taken there.
type Visited = Vec<(Vec<u32>, [bool; 3])>;

/// A bank of `N` with the thesis arrays.
type Bank<N> = ArrayBank<N, THESIS_LEARNERS, THESIS_FEATURES, THESIS_TRACE_CAPACITY>;

/// Runs a bank of `N` over `stream`'s thesis trajectory with `configs`; returns the visited
/// states (their features, and which actions were taken in them), the final Q there, and the
/// bank.
fn thesis_run<N: Numerics>(
    stream: u64,
    configs: &[critter_learn::BankLearnerConfig; 8],
) -> (Visited, FinalQ, Box<Bank<N>>) {
    let mut bank: Box<Bank<N>> = Box::new(Bank::UNCONFIGURED);
    bank.configure(&SyntheticThesisStream::tile_coder_config(), configs)
        .unwrap();
    let trajectory = SyntheticThesisStream::new(stream);
    bank.start(&trajectory.initial_sensors(), 0).unwrap();
    let mut order: HashMap<Vec<u32>, usize> = HashMap::new();
    let mut visited: Visited = Vec::new();
    for s in trajectory.take(THESIS_STEPS) {
        let x = bank.features().to_vec();
        let next = visited.len();
        let i = *order.entry(x.clone()).or_insert(next);
        if i == visited.len() {
            visited.push((x, [false; 3]));
        }
        visited[i].1[s.action] = true;
        let b = Behaviour::from_f64(s.behaviour_prob).unwrap();
        bank.step(&s.sensors, s.action, b, false).unwrap();
    }
    let q = (0..THESIS_LEARNERS)
        .map(|k| {
            let learner = &bank.slots()[k].learner;
            visited
                .iter()
                .map(|(x, _)| q_f64::<N>(learner.q_values(&FeatureView::binary(x)).unwrap()))
                .collect()
        })
        .collect();
    (visited, q, bank)
}

/// One learner's Q against the reference's.
struct Comparison {
    /// The reference's Q range over the visited state-actions.
    range: f64,
    /// RMS difference of Q over the visited state-actions.
    rms: f64,
    /// Fraction of the visited states where the greedy actions agree.
    agreement: f64,
}

/// Per learner: Q of `q` against `reference` over the visited states.
fn compare(visited: &Visited, q: &FinalQ, reference: &FinalQ) -> Vec<Comparison> {
    (0..THESIS_LEARNERS)
        .map(|k| {
            let (mut lo, mut hi, mut sq, mut n, mut agree) = (f64::MAX, f64::MIN, 0.0, 0, 0);
            for (i, (_, taken)) in visited.iter().enumerate() {
                let (a, b) = (q[k][i], reference[k][i]);
                for act in 0..3 {
                    if taken[act] {
                        lo = lo.min(b[act]);
                        hi = hi.max(b[act]);
                        sq += (a[act] - b[act]).powi(2);
                        n += 1;
                    }
                }
                agree += usize::from(argmax(&a) == argmax(&b));
            }
            Comparison {
                range: hi - lo,
                rms: (sq / n as f64).sqrt(),
                agreement: agree as f64 / visited.len() as f64,
            }
        })
        .collect()
}

/// Per learner: the RMS difference of Q as a percentage of the reference's Q range, and the
/// greedy agreement (%).
fn sweep_compare(visited: &Visited, q: &FinalQ, reference: &FinalQ) -> Vec<(f64, f64)> {
    compare(visited, q, reference)
        .iter()
        .map(|c| (100.0 * c.rms / c.range, 100.0 * c.agreement))
        .collect()
}

/// Fixed point against f64 over 30 (stream, rounding seed) pairs of the thesis stream.
///
/// Greedy-GQ(λ) has near-ties, where the greedy action, hence ρ and the trace cut, turns on
/// differences of 10⁻⁶ in Q, and a learner whose Q is nearly flat (learner 0, the wheel
/// velocity: a range of 1.5 on a level of 34) can settle on either of two nearby solutions
/// depending on which side of such ties a run falls. Which one a run reaches is not a property
/// of the number system: the f64 learner itself lands on the other one when α_θ changes by
/// 10⁻⁵ to 10⁻⁴ of itself. So for every learner of every pair this checks that the RMS difference of
/// Q is within 1% of the f64 Q range, or else no more than 1.25 times the largest difference
/// between the f64 run and f64 runs with α_θ·(1 ± 10⁻⁵) and α_θ·(1 ± 10⁻⁴): the fixed-point
/// run is no further from f64 than f64 is from itself under those changes. Greedy agreement
/// must be at least 99% everywhere. A gross defect shows as a learner outside both bounds or
/// below 99% agreement (a θ rounding that always rounds down fails on the agreement of learner
/// 2); a bias of a fraction of a unit is `numerics::tests::tiny_updates_are_unbiased`'s to find.
/// The sweep prints every figure.
#[test]
fn thesis_stream_fixed_vs_f64_sweep() {
    let results: Vec<_> = std::thread::scope(|scope| {
        let handles: Vec<_> = SWEEP_STREAMS
            .iter()
            .map(|&stream| {
                std::thread::Builder::new()
                    .stack_size(64 << 20)
                    .spawn_scoped(scope, move || {
                        let base = SyntheticThesisStream::bank_config(2026);
                        let (visited, reference, _) = thesis_run::<F64>(stream, &base);
                        let mut sensitivity = [0.0f64; THESIS_LEARNERS];
                        for eps in SWEEP_PERTURBATIONS {
                            let mut changed = base;
                            for c in changed.iter_mut() {
                                c.learner.alpha_theta *= 1.0 + eps;
                            }
                            let (_, q, _) = thesis_run::<F64>(stream, &changed);
                            for (k, (pct, _)) in
                                sweep_compare(&visited, &q, &reference).iter().enumerate()
                            {
                                sensitivity[k] = sensitivity[k].max(*pct);
                            }
                        }
                        let pairs: Vec<_> = SWEEP_SEEDS
                            .iter()
                            .map(|&seed| {
                                let configs = SyntheticThesisStream::bank_config(seed);
                                let (_, q, _) = thesis_run::<Fixed>(stream, &configs);
                                (seed, sweep_compare(&visited, &q, &reference))
                            })
                            .collect();
                        (stream, sensitivity, pairs)
                    })
                    .unwrap()
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });

    let mut failures = Vec::new();
    let (mut within_one_percent, mut all) = (0, 0);
    println!("stream seed  RMS ΔQ as % of the f64 Q range, learners 0-7 (f64 sensitivity below)");
    for (stream, sensitivity, pairs) in &results {
        for (seed, per_learner) in pairs {
            let cells: Vec<String> = per_learner
                .iter()
                .map(|(p, _)| format!("{p:6.3}"))
                .collect();
            let worst_agree = per_learner.iter().map(|x| x.1).fold(100.0, f64::min);
            println!(
                "{stream:>6} {seed:>5}  {}  greedy ≥ {worst_agree:.2}%",
                cells.join(" ")
            );
            for (k, &(pct, agree)) in per_learner.iter().enumerate() {
                all += 1;
                within_one_percent += usize::from(pct <= 1.0);
                if pct > 1.0 && pct > 1.25 * sensitivity[k] {
                    failures.push(format!(
                        "stream {stream} seed {seed} learner {k}: {pct:.3}% > 1% and > 1.25 × \
                         {:.3}% (f64 against itself)",
                        sensitivity[k]
                    ));
                }
                if agree < 99.0 {
                    failures.push(format!(
                        "stream {stream} seed {seed} learner {k}: greedy agreement {agree:.2}%"
                    ));
                }
            }
        }
        let cells: Vec<String> = sensitivity.iter().map(|p| format!("{p:6.3}")).collect();
        println!("{stream:>6}   f64  {}", cells.join(" "));
    }
    println!(
        "{within_one_percent} of {all} (pair, learner) cases within 1% of the Q range; the \
         others within 1.25 × the f64 sensitivity"
    );
    assert!(failures.is_empty(), "{failures:#?}");
}

/// Which pairs of actions tie exactly in learner `k`'s Q at the bank's current state, as a bit
/// mask (bit 3a + b for a < b), with the greedy set {a : Q(s, a) = max_b Q(s, b)} above them
/// (bits 16 + a).
fn tie_pattern<N: Numerics>(bank: &Bank<N>, k: usize) -> u32 {
    let q = bank.q_values(k).unwrap();
    let n_actions = bank.tile_coder().n_actions();
    let mut best = q[0];
    for &qa in &q[1..n_actions] {
        if qa > best {
            best = qa;
        }
    }
    let mut pattern = 0;
    for a in 0..n_actions {
        if q[a] == best {
            pattern |= 1 << (16 + a);
        }
        for b in a + 1..n_actions {
            if q[a] == q[b] {
                pattern |= 1 << (3 * a + b);
            }
        }
    }
    pattern
}

/// Steps of the thesis stream over which fixed point must keep every exact tie of f64.
const TIE_STEPS: usize = 1000;

/// Exact ties stay exact in fixed point. Where actions tie for greedy at s_{t+1}, Greedy-GQ(λ)'s
/// correction term −α_θ γ (1−λ) (wᵀe_t) π(s_{t+1}, a) φ(s_{t+1}, a) (Figure 3.1) adds the same
/// value to the same feature of every tied action's block; f64 stores identical values there,
/// so the tie (π = 1/k each) survives, and fixed point must store identical words.
///
/// The tie meets a nonzero wᵀe_t when θ is zero where w is not: here the bank starts from
/// θ = 0 with w written in (the same exactly representable words in both number systems, as a
/// host writes a checkpoint's w with θ cleared), so every action ties at s_1 and the correction
/// acts from the first step. On the first `TIE_STEPS` steps of three thesis streams, wherever
/// two action blocks hold equal θ at a state feature in f64, they hold equal words in fixed
/// point, and at every step every learner has the same greedy set and the same tied pairs of
/// actions at the current state in both (without the shared rounding bits, tied blocks differ
/// by 1 LSB at step 0). (On the calibrated thesis stream from zero weights the case does not arise: every
/// exact tie there has w = 0 on the trace, so the correction is zero.)
#[test]
fn fixed_keeps_the_exact_ties_of_f64() {
    with_big_stack(|| {
        let coder = SyntheticThesisStream::tile_coder_config();
        let n_state = TileCoder::new(&coder).unwrap().n_state_features();
        for stream_seed in [1u64, 3, 5] {
            let configs = SyntheticThesisStream::bank_config(2026);
            let mut fixed: Box<Bank<Fixed>> = Box::new(Bank::UNCONFIGURED);
            let mut reference: Box<Bank<F64>> = Box::new(Bank::UNCONFIGURED);
            fixed.configure(&coder, &configs).unwrap();
            reference.configure(&coder, &configs).unwrap();
            let mut rng = critter_learn::Dither::from_seed(stream_seed);
            for k in 0..THESIS_LEARNERS {
                let (_, w_fixed) = fixed.slots_mut()[k].learner.weights_mut();
                let (_, w_reference) = reference.slots_mut()[k].learner.weights_mut();
                for (wf, wr) in w_fixed.iter_mut().zip(w_reference.iter_mut()) {
                    // |w| < 2⁻⁸ (w of the thesis run reaches 0.11), exact in f64.
                    *wf = (rng.next_u32() as i32) >> 12;
                    *wr = Fixed::w_to_f64(*wf);
                }
            }
            let stream = SyntheticThesisStream::new(stream_seed);
            fixed.start(&stream.initial_sensors(), 0).unwrap();
            reference.start(&stream.initial_sensors(), 0).unwrap();
            let (mut tied_q, mut tied_words) = (0, 0);
            for (t, s) in stream.take(TIE_STEPS).enumerate() {
                let b = Behaviour::from_f64(s.behaviour_prob).unwrap();
                fixed.step(&s.sensors, s.action, b, false).unwrap();
                let b = Behaviour::from_f64(s.behaviour_prob).unwrap();
                reference.step(&s.sensors, s.action, b, false).unwrap();
                for k in 0..THESIS_LEARNERS {
                    let (p_fixed, p_reference) =
                        (tie_pattern(&fixed, k), tie_pattern(&reference, k));
                    assert_eq!(
                        p_fixed, p_reference,
                        "stream {stream_seed}, step {t}, learner {k}: pairs tied in f64 \
                         {p_reference:019b}, in fixed point {p_fixed:019b}"
                    );
                    tied_q += usize::from(p_reference & 0xFFFF != 0);
                    let theta_fixed = fixed.slots()[k].learner.theta();
                    let theta_reference = reference.slots()[k].learner.theta();
                    for i in 0..n_state {
                        for (a, b) in [(0, 1), (0, 2), (1, 2)] {
                            let (ia, ib) = (a * n_state + i, b * n_state + i);
                            if theta_reference[ia] == theta_reference[ib]
                                && theta_reference[ia] != 0.0
                            {
                                tied_words += 1;
                                assert_eq!(
                                    theta_fixed[ia], theta_fixed[ib],
                                    "stream {stream_seed}, step {t}, learner {k}, feature {i}: \
                                     blocks {a} and {b} equal in f64, not in fixed point"
                                );
                            }
                        }
                    }
                }
            }
            println!(
                "stream {stream_seed}: {tied_q} (step, learner) Q ties and {tied_words} nonzero \
                 tied θ pairs kept over {TIE_STEPS} steps"
            );
            assert!(
                tied_q >= THESIS_LEARNERS && tied_words > 0,
                "the run must meet ties"
            );
        }
    });
}
