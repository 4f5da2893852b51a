//! The memory floor of the nexting step: `cargo bench -p critter-learn --bench floor`
//! (release profile; `tests/bench/learner_bench.py` runs it beside the learner benchmark).
//!
//! The nexting workload of `benches/learner.rs` (2,000 learners, 6,065 features, 457 active,
//! λ = 0.7), without its learners: only the accesses its step makes to θ, w and the trace,
//! with one multiply-add each, on arrays of the learners' sizes. What this takes per step is
//! what memory alone costs any implementation with these arrays. It is a bench of its own
//! (the workload in `shared/mod.rs`), because code added to `learner.rs` moved the callgrind
//! counts of the baseline build it is compared with.

use std::hint::black_box;

use critter_learn::learner::DEFAULT_TRACE_THRESHOLD;

#[path = "shared/mod.rs"]
mod shared;
use shared::{
    cpu_seconds, median, nexting_features, nexting_gamma, nexting_learners, NEXTING_FEATURES,
    NEXTING_LAMBDA, NEXTING_STEPS,
};

/// The memory floor of a nexting step: what any implementation with these arrays must move.
/// For each of the 2,000 learners, every step reads θ at φ_t and φ_{t+1}, reads and writes θ
/// and the trace entry at every trace index, and for GQ(λ) also reads w at φ_t, reads and
/// writes w at every trace index, and writes θ at φ_{t+1} and w at φ_t: one multiply-add
/// per access, and no merge (the traces hold still). The traces are the workload's after its
/// first 100 steps: the entries an accumulating trace of decay γλ and the default drop
/// threshold holds (on-policy, so the same for TD(λ) and GQ(λ) of one γ), computed here in
/// f64 rather than by running the learners for 100 steps (1,730 entries on average against
/// the learners' 1,735). Milliseconds per step, median of 100, for f64 (θ, w f64, 16-byte
/// trace entries) and fixed point (i32, 8-byte entries), each learner's arrays in its own
/// allocations in order, as `nexting_run`'s.
fn nexting_floor() {
    let features = nexting_features(NEXTING_STEPS);
    let warm = 100;
    // One trace per γ (learner k has γ number k % 8).
    let traces: Vec<Vec<u32>> = (0..8)
        .map(|g| {
            let decay = nexting_gamma(g) * NEXTING_LAMBDA;
            let mut e = vec![0.0f64; NEXTING_FEATURES];
            for x in &features[..warm] {
                for v in e.iter_mut() {
                    *v *= decay;
                    if *v < DEFAULT_TRACE_THRESHOLD {
                        *v = 0.0;
                    }
                }
                for &i in x {
                    e[i as usize] += 1.0;
                }
            }
            (0..NEXTING_FEATURES as u32)
                .filter(|&i| e[i as usize] > 0.0)
                .collect()
        })
        .collect();
    let learners = nexting_learners();
    let mean = (0..learners).map(|k| traces[k % 8].len()).sum::<usize>() as f64 / learners as f64;
    println!(
        "memory floor at nexting scale (the step's accesses to θ, w and the trace, one \
         multiply-add each, no merge; mean trace length {mean:.0}): ms per step, median of 100"
    );
    macro_rules! floor {
        ($gq:expr, $name:expr, $t:ty, $e:ty, $scalar:expr, $touch:expr, $decay:expr) => {{
            let zero = <$t>::default();
            let mut arrays: Vec<(Vec<$t>, Vec<$t>, Vec<(u32, $e)>)> = (0..learners)
                .map(|k| {
                    let mut trace = vec![(0u32, <$e>::default()); NEXTING_FEATURES];
                    for (slot, &i) in trace.iter_mut().zip(&traces[k % 8]) {
                        *slot = (i, <$e>::from(1u8));
                    }
                    (vec![zero; NEXTING_FEATURES], vec![zero; NEXTING_FEATURES], trace)
                })
                .collect();
            let mut per_step = Vec::new();
            for t in warm..NEXTING_STEPS {
                let (x_t, x_tp1) = (&features[t], &features[t + 1]);
                let start = cpu_seconds();
                for (k, (theta, w, trace)) in arrays.iter_mut().enumerate() {
                    let len = traces[k % 8].len();
                    let mut q = zero;
                    for &i in x_t.iter().chain(x_tp1) {
                        q = $touch(q, theta[i as usize]);
                    }
                    if $gq {
                        for &i in x_t {
                            q = $touch(q, w[i as usize]);
                        }
                        for e in &mut trace[..len] {
                            let j = e.0 as usize;
                            theta[j] = $touch(theta[j], e.1);
                            w[j] = $touch(w[j], e.1);
                            e.1 = $decay(e.1);
                        }
                        for &i in x_tp1 {
                            theta[i as usize] = $touch(theta[i as usize], q);
                        }
                        for &i in x_t {
                            w[i as usize] = $touch(w[i as usize], q);
                        }
                    } else {
                        for e in &mut trace[..len] {
                            let j = e.0 as usize;
                            theta[j] = $touch(theta[j], e.1);
                            e.1 = $decay(e.1);
                        }
                    }
                    black_box(q);
                }
                per_step.push((cpu_seconds() - start) * 1e3);
            }
            black_box(&arrays);
            println!("  {:<8} {:<6} {:>11.2}", $name, $scalar, median(per_step));
        }};
    }
    let f64_touch = |a: f64, b: f64| a + 1e-9 * b;
    let fixed_touch = |a: i32, b: i32| a.wrapping_add(b >> 12);
    for (gq, name) in [(false, "TD(λ)"), (true, "GQ(λ)")] {
        floor!(gq, name, f64, f64, "f64", f64_touch, |v: f64| v * 0.999);
        floor!(gq, name, i32, i32, "fixed", fixed_touch, |v: i32| v
            - (v >> 10));
    }
}

fn main() {
    nexting_floor();
}
