//! What the learner and floor benchmarks share: process CPU time, medians and the nexting
//! workload (`#[path]`-included by both, so that neither copies it).

use critter_learn::Dither;

/// The nexting workload's size (Modayil, White & Sutton 2014).
pub const NEXTING_FEATURES: usize = 6065;
pub const NEXTING_ACTIVE: usize = 457;
pub const NEXTING_LEARNERS_DEFAULT: usize = 2000;
pub const NEXTING_STEPS: usize = 200;
/// The learners' λ.
pub const NEXTING_LAMBDA: f64 = 0.7;

/// Learner k's γ: nexting's timescales, eight of them from 0.5 to 0.98.
pub fn nexting_gamma(k: usize) -> f64 {
    0.5 + 0.48 * (k % 8) as f64 / 7.0
}

/// CPU time of this process in seconds (`CLOCK_PROCESS_CPUTIME_ID`).
pub fn cpu_seconds() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec and the clock id is a constant the C library
    // defines; clock_gettime writes only into `ts`.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_PROCESS_CPUTIME_ID) failed");
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

pub fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// The number of nexting learners: 2000, or `CRITTER_NEXTING_LEARNERS` (fewer for callgrind).
pub fn nexting_learners() -> usize {
    std::env::var("CRITTER_NEXTING_LEARNERS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(NEXTING_LEARNERS_DEFAULT)
}

/// Active features of a slowly changing observation: 6065 features in 457 groups of 13 or 14,
/// one active per group, each moving to a neighbour with probability 0.3 per step, as tile
/// codings of smoothly varying sensors do.
pub fn nexting_features(steps: usize) -> Vec<Vec<u32>> {
    let mut rng = Dither::from_seed(77);
    let start = |g: usize| g * NEXTING_FEATURES / NEXTING_ACTIVE;
    let size = |g: usize| start(g + 1) - start(g);
    let mut cell: Vec<usize> = (0..NEXTING_ACTIVE)
        .map(|g| rng.next_u32() as usize % size(g))
        .collect();
    let mut out = Vec::with_capacity(steps + 1);
    for _ in 0..=steps {
        out.push(
            cell.iter()
                .enumerate()
                .map(|(g, &c)| (start(g) + c) as u32)
                .collect(),
        );
        for (g, c) in cell.iter_mut().enumerate() {
            let u = rng.next_u32();
            if u % 10 < 3 {
                let n = size(g);
                *c = if u & 1024 == 0 {
                    (*c + 1) % n
                } else {
                    (*c + n - 1) % n
                };
            }
        }
    }
    out
}
