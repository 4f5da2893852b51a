//! The horde of issue 16 against what it must equal: its 8 thesis demons against the robot's
//! 8-learner thesis bank, its minimizing demons' rewards against 1 − the maximizing ones', and
//! its prediction demons against linear TD(λ) written out densely in f64.

mod common;
use common::{calibration, narrow, with_big_stack};
use critter_app::bank::LearnerBank;
use critter_app::horde::{
    synthetic_ranges, synthetic_sensors, CONTROL, CONTROL_DEMONS, PREDICTION, PREDICTION_DEMONS,
    TILE_SENSORS,
};
use critter_app::thesis_bank::{BankConfig, ThesisLearners, LEARNERS};
use critter_learn::horde::{
    tile_coder_config, ControlSlot, FixedHorde, Goal, Horde, HordeLayout, PredictionDemon,
    PredictionSlot, SensorRange, PREDICTION_FEATURES, PREDICTION_TRACE_CAPACITY,
};
use critter_learn::numerics::WIDE_FRAC;
use critter_learn::synthetic::SyntheticThesisStream;
use critter_learn::{
    ArrayStorage, BankSlot, Behaviour, Fixed, Numerics, StateFeatures, ThesisBank, TileCoder, F64,
};
use critter_protocol::sensors::SENSOR_COUNT;

const STEPS: usize = 3000;
/// An episode starts again here (as after an evaluation on the robot).
const RESTART_AT: usize = 1700;

type VecHorde = FixedHorde<Vec<ControlSlot>, Vec<PredictionSlot>>;

fn horde_200(ranges: &[SensorRange; SENSOR_COUNT]) -> VecHorde {
    let layout = HordeLayout {
        tile_sensors: TILE_SENSORS,
        ranges,
        control: &CONTROL,
        prediction: &PREDICTION,
    };
    FixedHorde::new(
        vec![ControlSlot::UNCONFIGURED; CONTROL_DEMONS],
        vec![PredictionSlot::UNCONFIGURED; PREDICTION_DEMONS],
        &layout,
    )
    .unwrap()
}

/// a_t, b(s_t, a_t) and the sensors of s_{t+1}.
type Step = (usize, f64, [i32; SENSOR_COUNT]);

/// The seeded stream: s_0's sensors, then the steps.
fn stream(seed: u64) -> ([i32; SENSOR_COUNT], Vec<Step>) {
    let mut stream = SyntheticThesisStream::new(seed);
    let s0 = synthetic_sensors(&stream.initial_sensors());
    let steps = (0..STEPS)
        .map(|_| {
            let step = stream.next().unwrap();
            (
                step.action,
                step.behaviour_prob,
                synthetic_sensors(&step.sensors),
            )
        })
        .collect();
    (s0, steps)
}

#[test]
fn the_thesis_demons_learn_the_thesis_banks_weights_bit_for_bit() {
    with_big_stack(|| {
        let ranges = synthetic_ranges();
        let mut horde = horde_200(&ranges);
        let mut bank = Box::new(ThesisBank::UNCONFIGURED);
        let mut thesis = ThesisLearners::new(&mut bank, BankConfig::THESIS).unwrap();
        thesis.apply_ranges(&calibration(&ranges)).unwrap();
        let (s0, steps) = stream(11);
        horde.start(&s0, 0).unwrap();
        thesis.start_episode(&narrow(&s0), 0);
        for (t, &(a_t, b_t, s_tp1)) in steps.iter().enumerate() {
            if t == RESTART_AT {
                horde.start(&s_tp1, a_t).unwrap();
                thesis.start_episode(&narrow(&s_tp1), a_t as u8);
                continue;
            }
            // The robot's decision loop passes b(s_t, a_t) in Q15 (behaviour.rs).
            let mu_q15 = (b_t * 32768.0) as u16;
            thesis.learn(a_t as u8, mu_q15, &narrow(&s_tp1));
            let mu = f64::from(mu_q15) / 32768.0;
            let behaviour = Behaviour::<Fixed>::from_f64(mu).unwrap();
            horde.step(&s_tp1, a_t, behaviour, false).unwrap();
        }
        let pairs = horde.control().slots().iter().zip(bank.slots());
        for (k, (demon, learner)) in pairs.take(LEARNERS).enumerate() {
            let (demon, learner) = (&demon.learner, &learner.learner);
            assert_eq!(demon.theta(), learner.theta(), "θ of thesis demon {k}");
            assert_eq!(demon.w(), learner.w(), "w of thesis demon {k}");
            assert_eq!(demon.counters(), learner.counters());
            assert!(
                demon.theta().iter().any(|&t| t != 0),
                "demon {k} learned nothing"
            );
        }
    });
}

#[test]
fn a_minimizing_demons_reward_is_one_minus_the_maximizing_ones() {
    with_big_stack(|| {
        let ranges = synthetic_ranges();
        let mut horde = horde_200(&ranges);
        let place = |sensor: usize, goal: Goal| {
            CONTROL
                .iter()
                .position(|d| usize::from(d.sensor) == sensor && d.goal == goal)
                .unwrap()
        };
        let one = 1i64 << WIDE_FRAC;
        let mut worst = 0i64;
        let (s0, steps) = stream(5);
        let mut check = |horde: &VecHorde| {
            let wide = horde.mirrored_sensors();
            let slots = horde.control().slots();
            for s in 0..SENSOR_COUNT {
                let r_max = slots[place(s, Goal::Maximize)].reward(wide).unwrap();
                let r_min = slots[place(s, Goal::Minimize)].reward(wide).unwrap();
                worst = worst.max((r_max + r_min - one).abs());
            }
        };
        horde.start(&s0, 0).unwrap();
        check(&horde);
        for &(a_t, _, s_tp1) in steps.iter().take(500) {
            horde.step(&s_tp1, a_t, Behaviour::ONE, false).unwrap();
            check(&horde);
        }
        // Every reading of the range and beyond it, in every sensor at once.
        for raw in -50..1100 {
            horde.start(&[raw; SENSOR_COUNT], 0).unwrap();
            check(&horde);
        }
        // r = (raw − lo) · 1/(hi − lo) with 1/(hi − lo) rounded once to 2⁻⁴⁰: the two rewards
        // miss 1 by at most (hi − lo) · 2⁻⁴⁰ + 2⁻⁴⁰, far inside the 2⁻¹⁶ the step log keeps.
        println!("largest |r_max + r_min − 1| = {worst} · 2^-{WIDE_FRAC}");
        assert!(worst <= 2048, "{worst}");
    });
}

/// Linear TD(λ) with accumulating traces (Sutton 1988), every vector dense: θᵀφ(s) for the
/// value, e ← γλe + φ_t (entries below the threshold dropped, as a sparse trace drops them),
/// θ ← θ + α δ e; the first step of an episode starts with e = φ_t.
struct DenseTd {
    theta: Vec<f64>,
    e: Vec<f64>,
    gamma: f64,
    gamma_lambda: f64,
    alpha: f64,
    threshold: f64,
    started: bool,
}

impl DenseTd {
    fn new(d: &PredictionDemon) -> Self {
        DenseTd {
            theta: vec![0.0; PREDICTION_FEATURES],
            e: vec![0.0; PREDICTION_FEATURES],
            gamma: d.learner.gamma,
            gamma_lambda: d.learner.gamma * d.learner.lambda,
            alpha: d.learner.alpha_theta,
            threshold: d.learner.trace_threshold,
            started: false,
        }
    }

    fn value(&self, x: &[u32]) -> f64 {
        x.iter().map(|&i| self.theta[i as usize]).sum()
    }

    fn update(&mut self, x_t: &[u32], c_tp1: f64, x_tp1: &[u32]) {
        let delta = c_tp1 + self.gamma * self.value(x_tp1) - self.value(x_t);
        let decay = if self.started { self.gamma_lambda } else { 0.0 };
        for e in &mut self.e {
            *e *= decay;
            if e.abs() < self.threshold {
                *e = 0.0;
            }
        }
        for &i in x_t {
            self.e[i as usize] += 1.0;
        }
        let alpha_delta = self.alpha * delta;
        for (theta, e) in self.theta.iter_mut().zip(&self.e) {
            *theta += alpha_delta * e;
        }
        self.started = true;
    }
}

type F64Slot<const F: usize, const T: usize> = BankSlot<F64, ArrayStorage<F64, F, T>>;
type ControlF64 = F64Slot<{ critter_learn::bank::THESIS_FEATURES }, 128>;
type PredictionF64 = F64Slot<PREDICTION_FEATURES, PREDICTION_TRACE_CAPACITY>;

#[test]
fn a_prediction_demon_is_linear_td_lambda() {
    with_big_stack(|| {
        let ranges = synthetic_ranges();
        // The three time scales of IR distance 0 (demons 12, 13, 14 of the nexting list).
        let demons: Vec<PredictionDemon> = PREDICTION
            .iter()
            .filter(|d| d.sensor == 16)
            .copied()
            .collect();
        assert_eq!(demons.len(), 3);
        let layout = HordeLayout {
            tile_sensors: TILE_SENSORS,
            ranges: &ranges,
            control: &[],
            prediction: &demons,
        };
        let mut f64_horde: Horde<F64, _, _, Vec<ControlF64>, Vec<PredictionF64>> =
            Horde::new(Vec::new(), vec![PredictionF64::UNCONFIGURED; 3], &layout).unwrap();
        let mut fixed_horde: FixedHorde<Vec<ControlSlot>, Vec<PredictionSlot>> =
            Horde::new(Vec::new(), vec![PredictionSlot::UNCONFIGURED; 3], &layout).unwrap();
        let twin = TileCoder::new(&tile_coder_config(TILE_SENSORS, &ranges, 1)).unwrap();
        let features = |s: &[i32; SENSOR_COUNT]| {
            let mut x = StateFeatures::<8>::EMPTY;
            twin.encode(s, 0, &mut x).unwrap();
            x.indices().to_vec()
        };
        let r = ranges[16];
        let cumulant = |s: &[i32; SENSOR_COUNT]| {
            let raw = s[16].clamp(r.min, r.max);
            f64::from(raw - r.min) * (1.0 / f64::from(r.max - r.min))
        };
        let mut reference: Vec<DenseTd> = demons.iter().map(DenseTd::new).collect();
        let (s0, steps) = stream(3);
        f64_horde.start(&s0, 0).unwrap();
        fixed_horde.start(&s0, 0).unwrap();
        let mut x_t = features(&s0);
        let mut worst_fixed = 0f64;
        for (t, &(a_t, _, s_tp1)) in steps.iter().enumerate() {
            if t == RESTART_AT {
                f64_horde.start(&s_tp1, a_t).unwrap();
                fixed_horde.start(&s_tp1, a_t).unwrap();
                reference.iter_mut().for_each(|d| d.started = false);
                x_t = features(&s_tp1);
                continue;
            }
            // The action taken reaches neither the features nor ρ of a prediction demon.
            f64_horde.step(&s_tp1, a_t, Behaviour::ONE, false).unwrap();
            fixed_horde
                .step(&s_tp1, a_t, Behaviour::ONE, false)
                .unwrap();
            let x_tp1 = features(&s_tp1);
            for (j, d) in reference.iter_mut().enumerate() {
                d.update(&x_t, cumulant(&s_tp1), &x_tp1);
                let v = d.value(&x_tp1);
                assert_eq!(
                    f64_horde.prediction_value(j).unwrap(),
                    v,
                    "demon {j}, step {t}"
                );
                let fixed = Fixed::wide_to_f64(fixed_horde.prediction_value(j).unwrap());
                worst_fixed = worst_fixed.max((fixed - v).abs() * (1.0 - d.gamma));
            }
            x_t = x_tp1;
        }
        for (j, d) in reference.iter().enumerate() {
            let theta = f64_horde.prediction().slots()[j].learner.theta();
            assert_eq!(theta, &d.theta[..], "θ of demon {j}");
        }
        // The robot's fixed point follows the same TD(λ) within its rounding, measured in
        // units of the return's scale 1/(1 − γ).
        println!("fixed point vs f64 TD(λ): largest |error| · (1 − γ) = {worst_fixed:.2e}");
        assert!(worst_fixed < 1e-3, "{worst_fixed}");
    });
}
