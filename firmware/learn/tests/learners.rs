//! Each learner against an independent dense implementation of its equations, and Baird's
//! counterexample (thesis Figure 2.2).
// Index loops read like the equations they check.
#![allow(clippy::needless_range_loop)]

use critter_learn::{
    choose_among, tie_bits, BehaviourMode, FeatureView, Fixed, Learner, LearnerConfig, LearnerKind,
    LearnerStorage, Numerics, TargetPolicy, TraceEntry, TraceKind, Transition, F64,
};
use rand_xoshiro::rand_core::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro128PlusPlus;

/// Heap storage for tests (the crate itself has none).
struct VecStorage<N: Numerics> {
    theta: Vec<N::Theta>,
    w: Vec<N::W>,
    trace: Vec<TraceEntry<N>>,
}

impl<N: Numerics> VecStorage<N> {
    fn new(n: usize, trace: usize) -> Self {
        VecStorage {
            theta: vec![N::THETA_ZERO; n],
            w: vec![N::W_ZERO; n],
            trace: vec![TraceEntry::EMPTY; trace],
        }
    }
}

impl<N: Numerics> LearnerStorage<N> for VecStorage<N> {
    fn parts_mut(&mut self) -> critter_learn::learner::LearnerParts<'_, N> {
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

fn uniform(rng: &mut Xoshiro128PlusPlus) -> f64 {
    (rng.next_u32() >> 8) as f64 / (1u32 << 24) as f64
}

/// A small episodic chain: `states` states, each with 3 fixed random active state features
/// out of `n_state`, some with real values; actions move around at random; rewards random.
struct Chain {
    features: Vec<Vec<u32>>,
    values: Vec<Vec<f64>>,
    next: Vec<Vec<usize>>,
    reward: Vec<Vec<f64>>,
    terminal: usize,
}

impl Chain {
    fn new(states: usize, n_state: usize, n_actions: usize, valued: bool, seed: u64) -> Chain {
        let mut rng = Xoshiro128PlusPlus::seed_from_u64(seed);
        let mut features = Vec::new();
        let mut values = Vec::new();
        for _ in 0..states {
            let mut f: Vec<u32> = Vec::new();
            while f.len() < 3 {
                let i = rng.next_u32() % n_state as u32;
                if !f.contains(&i) {
                    f.push(i);
                }
            }
            f.sort();
            let v = (0..3)
                .map(|_| {
                    if valued {
                        0.25 + 1.5 * uniform(&mut rng)
                    } else {
                        1.0
                    }
                })
                .collect();
            features.push(f);
            values.push(v);
        }
        let next = (0..states)
            .map(|_| {
                (0..n_actions)
                    .map(|_| rng.next_u32() as usize % states)
                    .collect()
            })
            .collect();
        let reward = (0..states)
            .map(|_| (0..n_actions).map(|_| uniform(&mut rng)).collect())
            .collect();
        Chain {
            features,
            values,
            next,
            reward,
            terminal: states - 1,
        }
    }
}

struct Step {
    s: usize,
    a: usize,
    b: f64,
    r: f64,
    s2: usize,
    terminal: bool,
}

/// A behaviour trajectory: random actions with probabilities `behaviour`; reaching the last
/// state ends the episode and the next one starts in state 0.
fn trajectory(chain: &Chain, behaviour: &[f64], steps: usize, seed: u64) -> Vec<Step> {
    let mut rng = Xoshiro128PlusPlus::seed_from_u64(seed);
    let mut s = 0;
    let mut out = Vec::new();
    for _ in 0..steps {
        let u = uniform(&mut rng);
        let mut a = 0;
        let mut acc = behaviour[0];
        while u >= acc && a + 1 < behaviour.len() {
            a += 1;
            acc += behaviour[a];
        }
        let s2 = chain.next[s][a];
        let terminal = s2 == chain.terminal;
        out.push(Step {
            s,
            a,
            b: behaviour[a],
            r: chain.reward[s][a],
            s2,
            terminal,
        });
        s = if terminal { 0 } else { s2 };
    }
    out
}

fn random_theta(n: usize, seed: u64) -> Vec<f64> {
    let mut rng = Xoshiro128PlusPlus::seed_from_u64(seed);
    (0..n).map(|_| uniform(&mut rng) - 0.5).collect()
}

/// Dense reference of Figure 3.1 and its relatives, written directly from the equations with
/// dense vectors of length n = n_actions · n_state: nothing shared with the crate.
struct Dense {
    n_state: usize,
    n_actions: usize,
    theta: Vec<f64>,
    w: Vec<f64>,
    e: Vec<f64>,
    gamma_t: f64,
    c_prev: f64,
    start: bool,
    ties: usize,
}

impl Dense {
    fn phi(&self, chain: &Chain, s: usize, a: usize) -> Vec<f64> {
        let mut v = vec![0.0; self.n_state * self.n_actions];
        for (k, &i) in chain.features[s].iter().enumerate() {
            v[a * self.n_state + i as usize] += chain.values[s][k];
        }
        v
    }
    fn dot(a: &[f64], b: &[f64]) -> f64 {
        a.iter().zip(b).map(|(x, y)| x * y).sum()
    }
    fn pi(&mut self, chain: &Chain, s: usize, target: Option<&[f64]>) -> Vec<f64> {
        match target {
            Some(p) => p.to_vec(),
            None => {
                let q: Vec<f64> = (0..self.n_actions)
                    .map(|a| Dense::dot(&self.theta, &self.phi(chain, s, a)))
                    .collect();
                let best = q.iter().cloned().fold(f64::MIN, f64::max);
                let tied = q.iter().filter(|&&x| x == best).count();
                if tied > 1 {
                    self.ties += 1;
                }
                q.iter()
                    .map(|&x| if x == best { 1.0 / tied as f64 } else { 0.0 })
                    .collect()
            }
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn dense_run(
    chain: &Chain,
    steps: &[Step],
    kind: LearnerKind,
    target: Option<&[f64]>,
    use_b: bool,
    trace: TraceKind,
    gamma: f64,
    lambda: f64,
    alpha_theta: f64,
    alpha_w: f64,
    theta0: &[f64],
    n_state: usize,
    n_actions: usize,
) -> Dense {
    let n = n_state * n_actions;
    let mut d = Dense {
        n_state,
        n_actions,
        theta: theta0.to_vec(),
        w: vec![0.0; n],
        e: vec![0.0; n],
        gamma_t: 0.0,
        c_prev: 1.0,
        start: true,
        ties: 0,
    };
    for st in steps {
        let phi_t = d.phi(chain, st.s, st.a);
        let pi_t = d.pi(chain, st.s, target);
        let rho_t = pi_t[st.a] / if use_b { st.b } else { 1.0 };
        let c_t = if d.start { 1.0 } else { d.c_prev * rho_t };
        let weight = if kind == LearnerKind::TdIs { c_t } else { 1.0 };
        for j in 0..n {
            let decayed = d.gamma_t * lambda * rho_t * d.e[j];
            d.e[j] = match trace {
                TraceKind::Accumulating => decayed + weight * phi_t[j],
                TraceKind::Replacing if phi_t[j] != 0.0 => weight * phi_t[j],
                TraceKind::Replacing => decayed,
            };
        }
        let (gamma_tp1, phi_bar) = if st.terminal {
            (0.0, vec![0.0; n])
        } else {
            let pi_tp1 = d.pi(chain, st.s2, target);
            let mut bar = vec![0.0; n];
            for a in 0..n_actions {
                let phi = d.phi(chain, st.s2, a);
                for j in 0..n {
                    bar[j] += pi_tp1[a] * phi[j];
                }
            }
            (gamma, bar)
        };
        let delta =
            st.r + gamma_tp1 * Dense::dot(&d.theta, &phi_bar) - Dense::dot(&d.theta, &phi_t);
        let w_e = Dense::dot(&d.w, &d.e);
        let w_phi = Dense::dot(&d.w, &phi_t);
        let gq = matches!(kind, LearnerKind::Gq | LearnerKind::GreedyGq);
        for j in 0..n {
            let correction = if gq {
                gamma_tp1 * (1.0 - lambda) * w_e * phi_bar[j]
            } else {
                0.0
            };
            d.theta[j] += alpha_theta * (delta * d.e[j] - correction);
            if gq {
                d.w[j] += alpha_w * (delta * d.e[j] - w_phi * phi_t[j]);
            }
        }
        if st.terminal {
            d.e.iter_mut().for_each(|x| *x = 0.0);
            d.gamma_t = 0.0;
            d.start = true;
            d.c_prev = 1.0;
        } else {
            d.gamma_t = gamma_tp1;
            d.start = false;
            d.c_prev = c_t;
        }
    }
    d
}

#[allow(clippy::too_many_arguments)]
fn sparse_run<N: Numerics>(
    chain: &Chain,
    steps: &[Step],
    config: &LearnerConfig,
    theta0: &[f64],
    n_state: usize,
    n_actions: usize,
    trace_capacity: usize,
) -> Learner<N, VecStorage<N>> {
    let n = n_state * n_actions;
    let mut learner = Learner::new(
        config,
        n_state,
        n_actions,
        VecStorage::<N>::new(n, trace_capacity),
    )
    .unwrap();
    {
        let mut sat = critter_learn::Saturations::default();
        let (theta, _) = learner.weights_mut();
        for (t, &v) in theta.iter_mut().zip(theta0) {
            *t = N::theta_from_f64(v, &mut sat);
        }
    }
    let mut sat = critter_learn::Saturations::default();
    let values: Vec<Vec<N::Trace>> = chain
        .values
        .iter()
        .map(|v| v.iter().map(|&x| N::trace_from_f64(x, &mut sat)).collect())
        .collect();
    for st in steps {
        let tr = Transition {
            x_t: FeatureView::valued(&chain.features[st.s], &values[st.s]).unwrap(),
            a_t: st.a,
            r_tp1: N::wide_from_f64(st.r, &mut sat),
            x_tp1: FeatureView::valued(&chain.features[st.s2], &values[st.s2]).unwrap(),
            terminal: st.terminal,
            behaviour: critter_learn::Behaviour::from_f64(st.b).unwrap(),
        };
        learner.update(&tr).unwrap();
    }
    learner
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

fn config(kind: LearnerKind, target: TargetPolicy, trace: TraceKind) -> LearnerConfig {
    LearnerConfig {
        kind,
        target,
        behaviour: BehaviourMode::Given,
        trace,
        gamma: 0.9,
        lambda: 0.8,
        alpha_theta: 0.05,
        alpha_w: 0.02,
        trace_threshold: 0.0,
        seed: 1,
    }
}

const N_STATE: usize = 12;
const N_ACTIONS: usize = 3;

/// The equivalence test of the GTD libraries: Greedy-GQ(λ) with α_w = 0 is Watkins' Q(λ) with
/// the same trace, because ρ_t = π(s_t, a_t)/1 is 1 after a greedy action and 0 (a cut) after a
/// non-greedy one. The reference here is written as Watkins' algorithm, not through ρ.
#[test]
fn greedy_gq_without_w_is_watkins_q_lambda() {
    for trace in [TraceKind::Accumulating, TraceKind::Replacing] {
        let chain = Chain::new(10, N_STATE, N_ACTIONS, false, 11);
        let steps = trajectory(&chain, &[0.5, 0.3, 0.2], 5000, 12);
        let theta0 = random_theta(N_STATE * N_ACTIONS, 13);
        let (gamma, lambda, alpha) = (0.9, 0.8, 0.05);

        // Watkins' Q(λ), dense: greediness of a_t judged with the weights at the time a_t is
        // taken; cut the trace after a non-greedy action, else decay it by γλ.
        let n = N_STATE * N_ACTIONS;
        let mut theta = theta0.clone();
        let mut e = vec![0.0; n];
        let mut gamma_t = 0.0;
        let q = |theta: &[f64], s: usize, a: usize| -> f64 {
            chain.features[s]
                .iter()
                .map(|&i| theta[a * N_STATE + i as usize])
                .sum()
        };
        for st in &steps {
            let q_t: Vec<f64> = (0..N_ACTIONS).map(|a| q(&theta, st.s, a)).collect();
            let best = q_t.iter().cloned().fold(f64::MIN, f64::max);
            assert_eq!(q_t.iter().filter(|&&x| x == best).count(), 1, "no ties");
            if q_t[st.a] == best {
                e.iter_mut().for_each(|x| *x *= gamma_t * lambda);
            } else {
                e.iter_mut().for_each(|x| *x = 0.0);
            }
            for &i in &chain.features[st.s] {
                let j = st.a * N_STATE + i as usize;
                match trace {
                    TraceKind::Accumulating => e[j] += 1.0,
                    TraceKind::Replacing => e[j] = 1.0,
                }
            }
            let max_next = if st.terminal {
                0.0
            } else {
                (0..N_ACTIONS)
                    .map(|a| q(&theta, st.s2, a))
                    .fold(f64::MIN, f64::max)
            };
            let gamma_tp1 = if st.terminal { 0.0 } else { gamma };
            let delta = st.r + gamma_tp1 * max_next - q_t[st.a];
            for j in 0..n {
                theta[j] += alpha * delta * e[j];
            }
            if st.terminal {
                e.iter_mut().for_each(|x| *x = 0.0);
            }
            gamma_t = gamma_tp1;
        }

        let cfg = LearnerConfig {
            kind: LearnerKind::GreedyGq,
            behaviour: BehaviourMode::AssumedOne,
            alpha_w: 0.0,
            ..config(LearnerKind::GreedyGq, TargetPolicy::Greedy, trace)
        };
        let learner = sparse_run::<F64>(&chain, &steps, &cfg, &theta0, N_STATE, N_ACTIONS, n);
        let diff = max_abs_diff(learner.theta(), &theta);
        let scale = theta.iter().map(|x| x.abs()).fold(0.0, f64::max);
        println!("Watkins Q(λ) vs Greedy-GQ(λ), α_w = 0, {trace:?}: max |Δθ| = {diff:.2e} (|θ| ≤ {scale:.2})");
        assert!(diff < 1e-9, "{trace:?}: {diff}");
        assert_eq!(learner.counters().trace_evictions, 0);
    }
}

/// GQ(λ) with α_w > 0, a fixed target and valued features, against the dense equations;
/// also greedy, and both trace kinds.
#[test]
fn gq_matches_dense_figure_3_1() {
    let target = [0.2, 0.5, 0.3];
    let mut fixed = [0.0; critter_learn::MAX_ACTIONS];
    fixed[..3].copy_from_slice(&target);
    for (policy, dense_target) in [
        (TargetPolicy::Fixed(fixed), Some(&target[..])),
        (TargetPolicy::Greedy, None),
    ] {
        for trace in [TraceKind::Accumulating, TraceKind::Replacing] {
            let chain = Chain::new(9, N_STATE, N_ACTIONS, true, 21);
            let steps = trajectory(&chain, &[0.4, 0.35, 0.25], 4000, 22);
            let theta0 = random_theta(N_STATE * N_ACTIONS, 23);
            let cfg = config(LearnerKind::Gq, policy, trace);
            let learner = sparse_run::<F64>(&chain, &steps, &cfg, &theta0, N_STATE, N_ACTIONS, 36);
            let d = dense_run(
                &chain,
                &steps,
                LearnerKind::Gq,
                dense_target,
                true,
                trace,
                cfg.gamma,
                cfg.lambda,
                cfg.alpha_theta,
                cfg.alpha_w,
                &theta0,
                N_STATE,
                N_ACTIONS,
            );
            let dt = max_abs_diff(learner.theta(), &d.theta);
            let dw = max_abs_diff(learner.w(), &d.w);
            println!(
                "GQ(λ) {policy:?} {trace:?}: max |Δθ| {dt:.2e}, max |Δw| {dw:.2e}, ties {}",
                d.ties
            );
            assert!(dt < 1e-9 && dw < 1e-9, "{dt} {dw}");
            assert!(d.w.iter().any(|&x| x.abs() > 1e-3), "w must have moved");
        }
    }
}

/// TD(λ) with importance sampling (Precup et al. 2001) against the dense equations.
#[test]
fn td_is_matches_dense_equations() {
    let target = [0.6, 0.1, 0.3];
    let mut fixed = [0.0; critter_learn::MAX_ACTIONS];
    fixed[..3].copy_from_slice(&target);
    let chain = Chain::new(8, N_STATE, N_ACTIONS, false, 31);
    let steps = trajectory(&chain, &[0.3, 0.4, 0.3], 4000, 32);
    let theta0 = vec![0.0; N_STATE * N_ACTIONS];
    let cfg = LearnerConfig {
        alpha_theta: 0.01,
        ..config(
            LearnerKind::TdIs,
            TargetPolicy::Fixed(fixed),
            TraceKind::Accumulating,
        )
    };
    let learner = sparse_run::<F64>(&chain, &steps, &cfg, &theta0, N_STATE, N_ACTIONS, 36);
    let d = dense_run(
        &chain,
        &steps,
        LearnerKind::TdIs,
        Some(&target),
        true,
        TraceKind::Accumulating,
        cfg.gamma,
        cfg.lambda,
        cfg.alpha_theta,
        0.0,
        &theta0,
        N_STATE,
        N_ACTIONS,
    );
    let dt = max_abs_diff(learner.theta(), &d.theta);
    println!("TD(λ)-IS: max |Δθ| {dt:.2e}");
    assert!(dt < 1e-9, "{dt}");
    assert!(learner.w().iter().all(|&x| x == 0.0), "TD(λ)-IS has no w");
}

/// GQ with α_w = 0 and off-policy TD take the very same steps, bit for bit, in fixed point.
#[test]
fn gq_without_w_is_off_policy_td_bit_for_bit() {
    let chain = Chain::new(10, N_STATE, N_ACTIONS, false, 41);
    let steps = trajectory(&chain, &[0.5, 0.3, 0.2], 3000, 42);
    let theta0 = random_theta(N_STATE * N_ACTIONS, 43);
    let gq = LearnerConfig {
        alpha_w: 0.0,
        ..config(
            LearnerKind::Gq,
            TargetPolicy::Greedy,
            TraceKind::Accumulating,
        )
    };
    let td = LearnerConfig {
        kind: LearnerKind::OffPolicyTd,
        ..gq
    };
    let a = sparse_run::<Fixed>(&chain, &steps, &gq, &theta0, N_STATE, N_ACTIONS, 36);
    let b = sparse_run::<Fixed>(&chain, &steps, &td, &theta0, N_STATE, N_ACTIONS, 36);
    assert_eq!(a.theta(), b.theta());
    assert_ne!(
        a.theta(),
        sparse_run::<Fixed>(&chain, &[], &gq, &theta0, N_STATE, N_ACTIONS, 36).theta()
    );
}

/// Terminal transitions: γ_{t+1} = 0 and φ̄_{t+1} = 0, so δ = r − θᵀφ; the next step starts with
/// a trace holding only φ_t.
#[test]
fn terminal_transition_bootstraps_nothing_and_restarts_the_trace() {
    let cfg = LearnerConfig {
        alpha_theta: 0.1,
        ..LearnerConfig::greedy_gq(0.9, 0.9, 0.1, 0.0)
    };
    let mut learner = Learner::new(&cfg, 4, 2, VecStorage::<F64>::new(8, 16)).unwrap();
    learner
        .weights_mut()
        .0
        .copy_from_slice(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]);
    let x0 = [0u32, 1];
    let x1 = [2u32, 3];
    let step = |learner: &mut Learner<F64, VecStorage<F64>>,
                x_t: &[u32],
                a: usize,
                x_tp1: &[u32],
                terminal: bool| {
        learner
            .update(&Transition {
                x_t: FeatureView::binary(x_t),
                a_t: a,
                r_tp1: 0.5,
                x_tp1: FeatureView::binary(x_tp1),
                terminal,
                behaviour: critter_learn::Behaviour::ONE,
            })
            .unwrap()
    };
    // Q(x0, 1) = θ4 + θ5 = 11 (greedy); terminal: δ = 0.5 − 11.
    let delta = step(&mut learner, &x0, 1, &x1, true);
    assert_eq!(delta, 0.5 - 11.0);
    assert!(
        learner.trace().is_empty(),
        "the trace is cleared after a terminal step"
    );
    // Next episode: the first trace holds φ(x1, a) only, undecayed.
    step(&mut learner, &x1, 1, &x0, false);
    let mut trace: Vec<(u32, f64)> = learner.trace().iter().map(|e| (e.index, e.value)).collect();
    trace.sort_by_key(|e| e.0);
    assert_eq!(trace, vec![(6, 1.0), (7, 1.0)]);
}

/// Baird's counterexample (thesis Figure 2.2, Sutton & Barto 1998): five upper states valued
/// 2θ_i + θ_7, one lower state θ_6 + 2θ_7, θ = (1,1,1,1,1,10,1), γ = 0.99, rewards 0. Action 0
/// (solid) goes to the lower state, action 1 (dashed) to a random upper state; the behaviour
/// takes solid with probability 1/6, the target always. Features: Baird's state features in one
/// block per action. Off-policy TD(0) diverges; GQ(0) does not.
fn baird_run<N: Numerics>(
    kind: LearnerKind,
    alpha_theta: f64,
    alpha_w: f64,
    steps: usize,
) -> (Vec<f64>, critter_learn::Saturations) {
    let n_state = 7;
    let mut state_features: Vec<(Vec<u32>, Vec<f64>)> = (0..5)
        .map(|i| (vec![i as u32, 6], vec![2.0, 1.0]))
        .collect();
    state_features.push((vec![5, 6], vec![1.0, 2.0]));
    let mut sat = critter_learn::Saturations::default();
    let values: Vec<Vec<N::Trace>> = state_features
        .iter()
        .map(|(_, v)| v.iter().map(|&x| N::trace_from_f64(x, &mut sat)).collect())
        .collect();
    let mut target = [0.0; critter_learn::MAX_ACTIONS];
    target[0] = 1.0;
    let cfg = LearnerConfig {
        kind,
        target: TargetPolicy::Fixed(target),
        behaviour: BehaviourMode::Given,
        trace: TraceKind::Accumulating,
        gamma: 0.99,
        lambda: 0.0,
        alpha_theta,
        alpha_w,
        trace_threshold: 0.0,
        seed: 5,
    };
    let mut learner = Learner::new(&cfg, n_state, 2, VecStorage::<N>::new(14, 8)).unwrap();
    {
        let theta0 = [1.0, 1.0, 1.0, 1.0, 1.0, 10.0, 1.0];
        let (theta, _) = learner.weights_mut();
        for a in 0..2 {
            for i in 0..7 {
                theta[a * 7 + i] = N::theta_from_f64(theta0[i], &mut sat);
            }
        }
    }
    let mut rng = Xoshiro128PlusPlus::seed_from_u64(99);
    let mut s = rng.next_u32() as usize % 6;
    let solid = critter_learn::Behaviour::<N>::from_f64(1.0 / 6.0).unwrap();
    let dashed = critter_learn::Behaviour::<N>::from_f64(5.0 / 6.0).unwrap();
    for _ in 0..steps {
        let (a, s2, b) = if rng.next_u32() % 6 == 0 {
            (0, 5, solid)
        } else {
            (1, rng.next_u32() as usize % 5, dashed)
        };
        learner
            .update(&Transition {
                x_t: FeatureView::valued(&state_features[s].0, &values[s]).unwrap(),
                a_t: a,
                r_tp1: N::WIDE_ZERO,
                x_tp1: FeatureView::valued(&state_features[s2].0, &values[s2]).unwrap(),
                terminal: false,
                behaviour: b,
            })
            .unwrap();
        s = s2;
    }
    let theta = learner
        .theta()
        .iter()
        .map(|&t| N::theta_to_f64(t))
        .collect();
    (theta, learner.saturations())
}

fn baird_q(theta: &[f64]) -> Vec<f64> {
    let mut q = Vec::new();
    for a in 0..2 {
        let t = &theta[a * 7..a * 7 + 7];
        for i in 0..5 {
            q.push(2.0 * t[i] + t[6]);
        }
        q.push(t[5] + 2.0 * t[6]);
    }
    q
}

fn baird_q_rms(theta: &[f64]) -> f64 {
    let q = baird_q(theta);
    (q.iter().map(|x| x * x).sum::<f64>() / q.len() as f64).sqrt()
}

/// ‖E_b[δ φ]‖ at θ: the expected TD(0) update, zero exactly at the TD fixed point (thesis
/// §3.3). The behaviour's stationary distribution: the lower state 1/6, each upper 5/36.
fn baird_expected_update(theta: &[f64]) -> f64 {
    let gamma = 0.99;
    let q = baird_q(theta);
    let q_of = |s: usize, a: usize| q[a * 6 + s];
    let phi = |s: usize| -> [f64; 7] {
        let mut f = [0.0; 7];
        if s < 5 {
            f[s] = 2.0;
            f[6] = 1.0;
        } else {
            f[5] = 1.0;
            f[6] = 2.0;
        }
        f
    };
    let upper_mean: f64 = (0..5).map(|s| q_of(s, 0)).sum::<f64>() / 5.0;
    let mut update = [0.0; 14];
    for s in 0..6 {
        let d_s = if s == 5 { 1.0 / 6.0 } else { 5.0 / 36.0 };
        for (a, b) in [(0usize, 1.0 / 6.0), (1, 5.0 / 6.0)] {
            // Target: always solid, so φ̄' = φ(s', solid); solid leads to the lower state,
            // dashed to a uniformly random upper one.
            let next = if a == 0 { q_of(5, 0) } else { upper_mean };
            let delta = gamma * next - q_of(s, a);
            for (k, f) in phi(s).iter().enumerate() {
                update[a * 7 + k] += d_s * b * delta * f;
            }
        }
    }
    update.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// max Q − min Q: the part of the error that GQ removes fast; the common level of all Q then
/// decays at the slow rate (1 − γ)·α.
fn baird_q_spread(theta: &[f64]) -> f64 {
    let q = baird_q(theta);
    q.iter().cloned().fold(f64::MIN, f64::max) - q.iter().cloned().fold(f64::MAX, f64::min)
}

#[test]
fn baird_off_policy_td_diverges_and_gq_does_not() {
    let theta0 = [
        1.0, 1.0, 1.0, 1.0, 1.0, 10.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 10.0, 1.0,
    ];
    let initial = baird_q_rms(&theta0);
    let (td, td_sat) = baird_run::<F64>(LearnerKind::OffPolicyTd, 0.05, 0.0, 30_000);
    let td_max = td.iter().map(|x| x.abs()).fold(0.0, f64::max);
    assert!(td_max > 1e6, "off-policy TD must diverge: {td_max}");
    assert_eq!(td_sat.total(), 0);
    for n in [25_000, 50_000] {
        let (gq, _) = baird_run::<F64>(LearnerKind::Gq, 0.01, 0.1, n);
        let (gq_fixed, gq_fixed_sat) = baird_run::<Fixed>(LearnerKind::Gq, 0.01, 0.1, n);
        let gq_max = gq.iter().map(|x| x.abs()).fold(0.0, f64::max);
        println!(
            "Baird GQ(0), {n} steps: max|θ| {gq_max:.3}, Q rms {:.4} (from {initial:.3}), \
             Q spread {:.2e}; fixed point: Q rms {:.4}, spread {:.2e}, saturations {}",
            baird_q_rms(&gq),
            baird_q_spread(&gq),
            baird_q_rms(&gq_fixed),
            baird_q_spread(&gq_fixed),
            gq_fixed_sat.total()
        );
        assert!(gq_max < 20.0, "GQ stays bounded: {gq_max}");
        assert!(baird_q_spread(&gq) < 0.05 && baird_q_spread(&gq_fixed) < 0.05);
        assert_eq!(gq_fixed_sat.total(), 0);
        let gap = max_abs_diff(&gq_fixed, &gq);
        assert!(gap < 0.01, "fixed GQ tracks f64 GQ: {gap}");
    }
    let rms = |n| baird_q_rms(&baird_run::<F64>(LearnerKind::Gq, 0.01, 0.1, n).0);
    assert!(
        rms(50_000) < rms(25_000) && rms(25_000) < 0.5 * initial,
        "GQ approaches Q = 0"
    );
    let start = baird_expected_update(&theta0);
    let end = baird_expected_update(&baird_run::<F64>(LearnerKind::Gq, 0.01, 0.1, 50_000).0);
    println!("Baird GQ(0): ‖E_b[δφ]‖ from {start:.3e} to {end:.3e} (0 at the TD fixed point)");
    assert!(
        end < 0.02 * start,
        "GQ approaches the TD fixed point: {start} -> {end}"
    );
    println!("Baird off-policy TD(0) f64, 30k steps: max|θ| = {td_max:.3e}");

    // Fixed point: off-policy TD runs into the ±128 limit of θ again and again (clamped, never
    // wrapped), and the counters say so.
    let (td_fixed, td_fixed_sat) = baird_run::<Fixed>(LearnerKind::OffPolicyTd, 0.05, 0.0, 30_000);
    let td_fixed_max = td_fixed.iter().map(|x| x.abs()).fold(0.0, f64::max);
    println!(
        "Baird off-policy TD(0) fixed: max|θ| = {td_fixed_max:.1}, saturations {td_fixed_sat:?}"
    );
    assert!(td_fixed_sat.total() > 100, "{td_fixed_sat:?}");
}

/// A trace that outgrows its slots evicts its smallest entries (counted), stays sorted and
/// unique, and never exceeds its capacity; with room to spare the same run evicts nothing.
#[test]
fn full_trace_evicts_smallest_entries_and_counts_them() {
    let chain = Chain::new(10, N_STATE, N_ACTIONS, true, 51);
    let steps = trajectory(&chain, &[0.5, 0.3, 0.2], 2000, 52);
    let theta0 = random_theta(N_STATE * N_ACTIONS, 53);
    let cfg = LearnerConfig {
        kind: LearnerKind::Gq,
        target: TargetPolicy::Greedy,
        behaviour: BehaviourMode::AssumedOne,
        lambda: 0.95,
        ..config(
            LearnerKind::Gq,
            TargetPolicy::Greedy,
            TraceKind::Accumulating,
        )
    };
    for capacity in [5usize, 36] {
        let n = N_STATE * N_ACTIONS;
        let mut learner = Learner::new(
            &cfg,
            N_STATE,
            N_ACTIONS,
            VecStorage::<Fixed>::new(n, capacity),
        )
        .unwrap();
        let mut sat = critter_learn::Saturations::default();
        {
            let (theta, _) = learner.weights_mut();
            for (t, &v) in theta.iter_mut().zip(&theta0) {
                *t = Fixed::theta_from_f64(v, &mut sat);
            }
        }
        let values: Vec<Vec<i32>> = chain
            .values
            .iter()
            .map(|v| {
                v.iter()
                    .map(|&x| Fixed::trace_from_f64(x, &mut sat))
                    .collect()
            })
            .collect();
        let mut longest = 0;
        for st in &steps {
            learner
                .update(&Transition {
                    x_t: FeatureView::valued(&chain.features[st.s], &values[st.s]).unwrap(),
                    a_t: st.a,
                    r_tp1: Fixed::wide_from_f64(st.r, &mut sat),
                    x_tp1: FeatureView::valued(&chain.features[st.s2], &values[st.s2]).unwrap(),
                    terminal: st.terminal,
                    behaviour: critter_learn::Behaviour::ONE,
                })
                .unwrap();
            let trace = learner.trace();
            assert!(trace.len() <= capacity);
            assert!(
                trace.windows(2).all(|w| w[0].index < w[1].index),
                "sorted, unique"
            );
            longest = longest.max(trace.len());
        }
        let evictions = learner.counters().trace_evictions;
        println!("trace capacity {capacity}: longest {longest}, evictions {evictions}");
        if capacity == 5 {
            assert!(evictions > 0 && longest == capacity);
        } else {
            assert_eq!(evictions, 0);
        }
    }
}

/// Pearson's χ² of `counts` against equal shares.
fn chi_square(counts: &[usize]) -> f64 {
    let n: usize = counts.iter().sum();
    let expected = n as f64 / counts.len() as f64;
    counts
        .iter()
        .map(|&c| (c as f64 - expected).powi(2) / expected)
        .sum()
}

/// Greedy ties split evenly (thesis §3.2): at θ = 0 every action ties, and the choice, drawn
/// from `tie_bits` with a fixed seed, is uniform over the actions (χ² below its 0.1% quantile:
/// 13.82 for 2 degrees of freedom, 24.32 for 7); a two-way tie splits between its two actions
/// only; an action that is greedy alone is chosen whatever the bits.
#[test]
fn greedy_ties_split_uniformly_and_untied_choices_stay() {
    let draws = 6000u64;
    for (n_actions, quantile) in [(3usize, 13.82), (8, 24.32)] {
        let cfg = LearnerConfig::greedy_gq(0.9, 0.0, 0.1, 0.0);
        let learner: Learner<Fixed, VecStorage<Fixed>> =
            Learner::new(&cfg, 4, n_actions, VecStorage::new(4 * n_actions, 8)).unwrap();
        let x = FeatureView::binary(&[1, 3]);
        assert_eq!(learner.greedy_set(&x).unwrap(), (1 << n_actions) - 1);
        let mut counts = vec![0usize; n_actions];
        for t in 0..draws {
            counts[learner.greedy_action(&x, tie_bits(7, 0, t)).unwrap()] += 1;
        }
        let chi2 = chi_square(&counts);
        println!("θ = 0, {n_actions} actions: counts {counts:?}, χ² {chi2:.2}");
        assert!(chi2 < quantile, "{counts:?}: χ² {chi2}");
    }
    // Q = (1, 2, 2): actions 1 and 2 tie; Q = (1, 3, 2): action 1 alone.
    let cfg = LearnerConfig::greedy_gq(0.9, 0.0, 0.1, 0.0);
    let mut learner: Learner<F64, VecStorage<F64>> =
        Learner::new(&cfg, 2, 3, VecStorage::new(6, 8)).unwrap();
    let x = FeatureView::binary(&[0]);
    learner
        .weights_mut()
        .0
        .copy_from_slice(&[1.0, 0.0, 2.0, 0.0, 2.0, 0.0]);
    let mut counts = [0usize; 3];
    for t in 0..draws {
        counts[learner.greedy_action(&x, tie_bits(7, 0, t)).unwrap()] += 1;
    }
    assert_eq!(counts[0], 0, "{counts:?}");
    assert!(chi_square(&counts[1..]) < 10.83, "{counts:?}");
    learner
        .weights_mut()
        .0
        .copy_from_slice(&[1.0, 0.0, 3.0, 0.0, 2.0, 0.0]);
    for bits in [0, 1, u32::MAX / 3, u32::MAX / 2, u32::MAX - 1, u32::MAX] {
        assert_eq!(learner.greedy_action(&x, bits).unwrap(), 1);
    }
    // The bits choose in action order: the lowest quarter of 2³² picks the first of 4 tied.
    assert_eq!(choose_among(0b1111_0000, 0), 4);
    assert_eq!(choose_among(0b1111_0000, u32::MAX / 4), 4);
    assert_eq!(choose_among(0b1111_0000, u32::MAX / 4 + 1), 5);
    assert_eq!(choose_among(0b1111_0000, u32::MAX), 7);
    assert_eq!(
        choose_among(0, 12345),
        0,
        "an empty set (NaN Q) falls back to action 0"
    );
    // tie_bits is a pure function of its three arguments.
    assert_eq!(tie_bits(1, 2, 3), tie_bits(1, 2, 3));
    assert_ne!(tie_bits(1, 2, 3), tie_bits(1, 2, 4));
    assert_ne!(tie_bits(1, 2, 3), tie_bits(1, 3, 3));
}
