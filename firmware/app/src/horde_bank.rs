//! A horde the host configures (`critter bank set horde.toml`): control and prediction demons
//! over critter-learn's [`critter_learn::horde`], in a pool of slots the board compiles in
//! (external RAM on the boards that have it), behind the application's [`LearnerBank`].
//!
//! Demons are addressed as learners: `0..control` are the control demons (Greedy-GQ(λ) on the
//! thesis tile coder, maximizing or minimizing a sensor; they can be evaluated), then the
//! prediction demons (TD(λ) or on-policy GQ(λ) of a sensor's normalized reading on the coder's
//! one-action twin). The rounding seeds are the host replay's: control demon k takes
//! `seed + k`, prediction demon j `seed + control + j`, so a horde whose first demons are the
//! thesis bank's learns its weights bit for bit.
//!
//! A new shape, a new demon or new ranges start a new experiment: every slot in use is
//! configured again (weights zeroed). Parameters are refused before anything changes, with the
//! argument named; a prediction whose trace would outgrow its slot is refused too
//! ([`Argument::DemonTrace`]), so no demon ever evicts a trace entry the host's replay keeps.

use critter_learn::bank::{BankSlot, THESIS_FEATURES};
use critter_learn::horde::{
    ControlDemon, ControlSlot, FixedHorde, Goal, PredictionDemon, PredictionSlot, SensorRange,
    PREDICTION_FEATURES, PREDICTION_TRACE_CAPACITY,
};
use critter_learn::learner::DEFAULT_TRACE_THRESHOLD;
use critter_learn::numerics::WIDE_FRAC;
use critter_learn::{
    Behaviour, BehaviourMode, Fixed, LearnerConfig, LearnerKind, LearnerStorage, TargetPolicy,
    TraceKind,
};
use critter_protocol::messages::{Argument, DemonConfig, DemonRole, TraceKind as WireTrace};
use critter_protocol::sensors::SENSOR_COUNT;

use crate::bank::{
    trace_from_wire, trace_to_wire, BankError, LearnerBank, LearnerHealth, LearnerParams,
};
use crate::behaviour::PROB_ONE_Q15;
use crate::calibration::SensorRanges;
use crate::thesis_bank::{read_slot, weights_crc, write_slot, BankConfig, LEARNERS};

/// Demons a horde may hold: learner indices travel as u8.
pub const MAX_DEMONS: usize = u8::MAX as usize;
/// Active features per state of both coders (4 tilings, the last action, the bias): the step
/// sizes are divided by it (§5.2.5).
const ACTIVE: f64 = 6.0;
/// Weight of a new |δ_t| in the running mean: 1/2^6.
const DELTA_MEAN_SHIFT: u32 = 6;

/// The first `len` of a board's slots: the demons in use.
pub struct Pool<'b, T> {
    slots: &'b mut [T],
    len: usize,
}

impl<'b, T> Pool<'b, T> {
    /// All of `slots`, none in use yet.
    pub fn new(slots: &'b mut [T]) -> Self {
        Self { slots, len: 0 }
    }

    /// Slots in all.
    pub fn capacity(&self) -> usize {
        self.slots.len()
    }
}

impl<T> AsRef<[T]> for Pool<'_, T> {
    fn as_ref(&self) -> &[T] {
        &self.slots[..self.len]
    }
}

impl<T> AsMut<[T]> for Pool<'_, T> {
    fn as_mut(&mut self) -> &mut [T] {
        &mut self.slots[..self.len]
    }
}

type Built<'b> = FixedHorde<Pool<'b, ControlSlot>, Pool<'b, PredictionSlot>>;

/// The thesis learner's parameters as a control demon (§5.2.7, f32 as the wire carries them).
pub const fn thesis_demon(sensor: u8) -> DemonConfig {
    DemonConfig {
        role: DemonRole::Maximize,
        sensor,
        gamma: 0.98,
        lambda: 0.4,
        alpha_theta: 0.1,
        alpha_w: 0.001,
        trace: WireTrace::Accumulating,
    }
}

/// What a new prediction place holds until the host sets it: TD(λ) of sensor 0, γ = 0.9, and
/// the nexting defaults of the host's horde files (λ = 0.9, α_θ = 0.1).
pub const DEFAULT_PREDICTION: DemonConfig = DemonConfig {
    role: DemonRole::PredictTd,
    sensor: 0,
    gamma: 0.9,
    lambda: 0.9,
    alpha_theta: 0.1,
    alpha_w: 0.001,
    trace: WireTrace::Accumulating,
};

fn is_control(role: DemonRole) -> bool {
    matches!(role, DemonRole::Maximize | DemonRole::Minimize)
}

/// Steps an accumulating trace entry (at most 1/(1 − γλ), or 1 for a replacing trace) stays at
/// or above the trace threshold, plus the step that adds it; `None` if it never decays.
fn trace_steps(gamma: f64, lambda: f64, trace: TraceKind) -> Option<usize> {
    let gl = gamma * lambda;
    if gl >= 1.0 {
        return None;
    }
    let mut x = match trace {
        TraceKind::Accumulating => 1.0 / (1.0 - gl),
        TraceKind::Replacing => 1.0,
    };
    let mut steps = 1;
    while x >= DEFAULT_TRACE_THRESHOLD {
        x *= gl;
        steps += 1;
        if steps > PREDICTION_TRACE_CAPACITY {
            return None;
        }
    }
    Some(steps)
}

/// The first argument of `c` out of range for a demon in a control (or prediction) place.
pub fn check_demon(c: &DemonConfig, control_place: bool) -> Result<(), Argument> {
    let unit = |x: f32| (0.0..=1.0).contains(&x);
    let step = |x: f32| (0.0..=critter_protocol::messages::MAX_STEP_SIZE).contains(&f64::from(x));
    if is_control(c.role) != control_place {
        return Err(Argument::Demon);
    }
    if usize::from(c.sensor) >= SENSOR_COUNT {
        return Err(Argument::Sensor);
    }
    // A prediction's return must be finite: γ below 1.
    if !unit(c.gamma) || (!control_place && c.gamma >= 1.0) {
        return Err(Argument::Gamma);
    }
    if !unit(c.lambda) {
        return Err(Argument::Lambda);
    }
    if !step(c.alpha_theta) {
        return Err(Argument::AlphaTheta);
    }
    if !step(c.alpha_w) {
        return Err(Argument::AlphaW);
    }
    if !control_place {
        let steps = trace_steps(
            f64::from(c.gamma),
            f64::from(c.lambda),
            trace_from_wire(c.trace),
        );
        // Each step adds the 6 active features.
        if steps.is_none_or(|n| n * ACTIVE as usize > PREDICTION_TRACE_CAPACITY) {
            return Err(Argument::DemonTrace);
        }
    }
    Ok(())
}

/// The learner core's parameters of a demon (kind, target and behaviour are the horde's).
fn learner_config(c: &DemonConfig, seed: u64) -> LearnerConfig {
    LearnerConfig {
        kind: match c.role {
            DemonRole::PredictGq => LearnerKind::Gq,
            DemonRole::PredictTd => LearnerKind::TdIs,
            DemonRole::Maximize | DemonRole::Minimize => LearnerKind::GreedyGq,
        },
        target: TargetPolicy::Greedy,
        behaviour: BehaviourMode::AssumedOne,
        trace: trace_from_wire(c.trace),
        gamma: f64::from(c.gamma),
        lambda: f64::from(c.lambda),
        alpha_theta: f64::from(c.alpha_theta) / ACTIVE,
        alpha_w: f64::from(c.alpha_w) / ACTIVE,
        trace_threshold: DEFAULT_TRACE_THRESHOLD,
        seed,
    }
}

/// A calibrated range as the learner core needs it (max > min), as the thesis bank makes it.
fn range_of(ranges: &SensorRanges, s: usize) -> SensorRange {
    let min = i32::from(ranges.min[s]);
    SensorRange {
        min,
        max: i32::from(ranges.max[s]).max(min + 1),
    }
}

fn widen(sensors: &[i16; SENSOR_COUNT]) -> [i32; SENSOR_COUNT] {
    sensors.map(i32::from)
}

fn health<S: LearnerStorage<Fixed>>(slot: &BankSlot<Fixed, S>) -> LearnerHealth {
    let l = &slot.learner;
    LearnerHealth {
        updates: l.counters().steps,
        saturations: l.saturations().total(),
        trace_len: l.trace().len() as u32,
        trace_evictions: l.counters().trace_evictions,
        step_errors: 0,
        recent_abs_delta_q16: 0,
    }
}

/// A horde over a board's pool of slots, configured from the host.
pub struct HordeLearners<'b> {
    /// `None` only if no horde could be built over the pool (then `spare` holds it).
    horde: Option<Built<'b>>,
    spare: Option<(Pool<'b, ControlSlot>, Pool<'b, PredictionSlot>)>,
    capacity: (usize, usize),
    n_control: usize,
    n_prediction: usize,
    demons: [DemonConfig; MAX_DEMONS],
    ranges: SensorRanges,
    seed: u64,
    logged: [u8; SENSOR_COUNT],
    step_errors: u32,
    recent_abs_delta_q16: [u32; MAX_DEMONS],
    saturations: u64,
}

impl<'b> HordeLearners<'b> {
    /// A horde over the board's slots (each written `UNCONFIGURED` first), holding the thesis
    /// bank's 8 learners as its control demons until the host sets another make-up.
    pub fn new(
        control: &'b mut [ControlSlot],
        prediction: &'b mut [PredictionSlot],
    ) -> Result<Self, BankError> {
        let capacity = (
            control.len(),
            prediction
                .len()
                .min(MAX_DEMONS - control.len().min(MAX_DEMONS)),
        );
        if capacity.0 > MAX_DEMONS || capacity.0 < LEARNERS {
            return Err(BankError::OutOfBudget(Argument::HordeShape));
        }
        let mut demons = [DEFAULT_PREDICTION; MAX_DEMONS];
        for (d, p) in demons.iter_mut().zip(&BankConfig::THESIS.learners) {
            *d = thesis_demon(p.reward_sensor);
        }
        let mut bank = Self {
            horde: None,
            spare: Some((Pool::new(control), Pool::new(prediction))),
            capacity,
            n_control: LEARNERS,
            n_prediction: 0,
            demons,
            ranges: SensorRanges::FULL,
            seed: BankConfig::THESIS.seed,
            logged: core::array::from_fn(|s| s as u8),
            step_errors: 0,
            recent_abs_delta_q16: [0; MAX_DEMONS],
            saturations: 0,
        };
        bank.configure()?;
        Ok(bank)
    }

    fn demons(&self) -> usize {
        self.n_control + self.n_prediction
    }

    /// Builds the horde of the current make-up over the pool: every slot in use configured,
    /// weights zeroed.
    fn configure(&mut self) -> Result<(), BankError> {
        let pools = match (self.horde.take(), self.spare.take()) {
            (Some(h), _) => h.into_slots(),
            (None, Some(pools)) => pools,
            (None, None) => return Err(BankError::Invalid(Argument::LearnerConfig)),
        };
        let (mut cp, mut pp) = pools;
        cp.len = self.n_control.min(cp.capacity());
        pp.len = self.n_prediction.min(pp.capacity());
        let ranges: [SensorRange; SENSOR_COUNT] =
            core::array::from_fn(|s| range_of(&self.ranges, s));
        let ts = BankConfig::THESIS.tile_sensors.map(u16::from);
        let (n_c, seed) = (cp.len, self.seed);
        let demons = &self.demons;
        let control = demons[..n_c].iter().enumerate().map(|(k, d)| ControlDemon {
            sensor: u16::from(d.sensor),
            goal: match d.role {
                DemonRole::Minimize => Goal::Minimize,
                _ => Goal::Maximize,
            },
            learner: learner_config(d, seed.wrapping_add(k as u64)),
        });
        let prediction =
            demons[n_c..n_c + pp.len]
                .iter()
                .enumerate()
                .map(|(j, d)| PredictionDemon {
                    sensor: u16::from(d.sensor),
                    learner: learner_config(d, seed.wrapping_add((n_c + j) as u64)),
                });
        match FixedHorde::build(cp, pp, ts, &ranges, control, prediction) {
            Ok(h) => {
                self.horde = Some(h);
                self.step_errors = 0;
                self.recent_abs_delta_q16 = [0; MAX_DEMONS];
                self.refresh_saturations();
                Ok(())
            }
            Err((_, cp, pp)) => {
                self.spare = Some((cp, pp));
                Err(BankError::Invalid(Argument::LearnerConfig))
            }
        }
    }

    /// Configures again after a change, or puts the old make-up back if the new one fails.
    fn reconfigure(&mut self, undo: impl FnOnce(&mut Self)) -> Result<(), BankError> {
        match self.configure() {
            Ok(()) => Ok(()),
            Err(e) => {
                undo(self);
                let _ = self.configure();
                Err(e)
            }
        }
    }

    fn refresh_saturations(&mut self) {
        self.saturations = self.horde.as_ref().map_or(0, |h| {
            h.control().saturations().total() + h.prediction().saturations().total()
        });
    }

    /// The control bank's vector for `sensors`: raw, then each mirrored in its range.
    fn mirrored(&self, sensors: &[i16; SENSOR_COUNT]) -> [i32; 2 * SENSOR_COUNT] {
        core::array::from_fn(|i| {
            let s = i % SENSOR_COUNT;
            let raw = i32::from(sensors[s]);
            if i < SENSOR_COUNT {
                raw
            } else {
                let r = range_of(&self.ranges, s);
                (i64::from(r.min) + i64::from(r.max) - i64::from(raw))
                    .clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32
            }
        })
    }
}

impl LearnerBank for HordeLearners<'_> {
    fn learners(&self) -> usize {
        self.demons()
    }

    fn actions(&self) -> usize {
        3
    }

    fn logged_sensors(&self) -> &[u8] {
        &self.logged
    }

    fn apply_ranges(&mut self, ranges: &SensorRanges) -> Result<(), BankError> {
        let old = core::mem::replace(&mut self.ranges, *ranges);
        self.reconfigure(|b| b.ranges = old)
            .map_err(|_| BankError::Invalid(Argument::CalibrationRange))
    }

    fn start_episode(&mut self, sensors: &[i16; SENSOR_COUNT], a_prev: u8) {
        let ok = self
            .horde
            .as_mut()
            .is_some_and(|h| h.start(&widen(sensors), usize::from(a_prev)).is_ok());
        if !ok {
            self.step_errors = self.step_errors.wrapping_add(1);
        }
    }

    fn learn(&mut self, a_t: u8, mu_q15: u16, sensors: &[i16; SENSOR_COUNT]) {
        let mu = f64::from(mu_q15.max(1)) / f64::from(PROB_ONE_Q15);
        let behaviour = Behaviour::<Fixed>::from_f64(mu.min(1.0)).unwrap_or(Behaviour::ONE);
        let Some(h) = self.horde.as_mut() else {
            self.step_errors = self.step_errors.wrapping_add(1);
            return;
        };
        if h.step(&widen(sensors), usize::from(a_t), behaviour, false)
            .is_err()
        {
            self.step_errors = self.step_errors.wrapping_add(1);
            return;
        }
        let deltas = h
            .control()
            .slots()
            .iter()
            .map(|s| s.last_delta())
            .chain(h.prediction().slots().iter().map(|s| s.last_delta()));
        for (mean, delta) in self.recent_abs_delta_q16.iter_mut().zip(deltas) {
            // δ_t is Q40 (WIDE_FRAC); |δ| in Q16, saturated to u32.
            let abs_delta = (delta.unsigned_abs() >> (WIDE_FRAC - 16)).min(u64::from(u32::MAX));
            let m = i64::from(*mean);
            *mean = (m + ((abs_delta as i64 - m) >> DELTA_MEAN_SHIFT)).max(0) as u32;
        }
        self.refresh_saturations();
    }

    fn observe(&mut self, sensors: &[i16; SENSOR_COUNT], a_prev: u8) {
        self.start_episode(sensors, a_prev);
    }

    fn controls(&self, k: usize) -> bool {
        k < self.n_control
    }

    fn greedy_action(&self, k: usize, tie_bits: u32) -> u8 {
        self.horde
            .as_ref()
            .and_then(|h| h.control().greedy_action(k, tie_bits).ok())
            .unwrap_or(0) as u8
    }

    fn reward_q16(&self, k: usize, sensors: &[i16; SENSOR_COUNT]) -> u32 {
        let Some(h) = self.horde.as_ref() else {
            return 0;
        };
        let r = if k < self.n_control {
            h.control()
                .slots()
                .get(k)
                .map(|s| s.reward(&self.mirrored(sensors)))
        } else {
            let slots = h.prediction().slots();
            slots
                .get(k - self.n_control)
                .map(|s| s.reward(&widen(sensors)))
        };
        match r {
            Some(Ok(r)) => (r >> (WIDE_FRAC - 16)).clamp(0, 1 << 16) as u32,
            _ => 0,
        }
    }

    fn weights_len(&self) -> usize {
        2 * THESIS_FEATURES
    }

    fn learner_weights_len(&self, k: usize) -> usize {
        if k < self.n_control {
            2 * THESIS_FEATURES
        } else {
            2 * PREDICTION_FEATURES
        }
    }

    fn read_weights(&self, k: usize, offset: usize, out: &mut [i32]) -> usize {
        let Some(h) = self.horde.as_ref() else {
            return 0;
        };
        if k < self.n_control {
            h.control()
                .slots()
                .get(k)
                .map_or(0, |s| read_slot(s, offset, out))
        } else {
            let slots = h.prediction().slots();
            slots
                .get(k - self.n_control)
                .map_or(0, |s| read_slot(s, offset, out))
        }
    }

    fn write_weights(&mut self, k: usize, offset: usize, values: &[i32]) -> usize {
        let n_c = self.n_control;
        let Some(h) = self.horde.as_mut() else {
            return 0;
        };
        if k < n_c {
            h.control_mut()
                .slots_mut()
                .get_mut(k)
                .map_or(0, |s| write_slot(s, offset, values))
        } else {
            let slots = h.prediction_mut().slots_mut();
            slots
                .get_mut(k - n_c)
                .map_or(0, |s| write_slot(s, offset, values))
        }
    }

    fn status(&self, k: usize) -> LearnerHealth {
        let Some(h) = self.horde.as_ref() else {
            return LearnerHealth::default();
        };
        let mut health = if k < self.n_control {
            h.control().slots().get(k).map(health)
        } else {
            let slots = h.prediction().slots();
            slots.get(k - self.n_control).map(health)
        }
        .unwrap_or_default();
        health.step_errors = self.step_errors;
        health.recent_abs_delta_q16 = self.recent_abs_delta_q16.get(k).copied().unwrap_or(0);
        health
    }

    fn saturations(&self) -> u64 {
        self.saturations
    }

    fn weights_crc(&self, k: usize) -> u32 {
        let Some(h) = self.horde.as_ref() else {
            return 0;
        };
        let crc = |l: (&[i32], &[i32])| weights_crc(l.0, l.1);
        if k < self.n_control {
            h.control()
                .slots()
                .get(k)
                .map_or(0, |s| crc((s.learner.theta(), s.learner.w())))
        } else {
            let slots = h.prediction().slots();
            slots
                .get(k - self.n_control)
                .map_or(0, |s| crc((s.learner.theta(), s.learner.w())))
        }
    }

    fn reset(&mut self) {
        let _ = self.configure();
    }

    fn learner_params(&self, k: usize) -> Option<LearnerParams> {
        // A maximizing control demon is a thesis-bank learner; the rest only a demon.
        let d = self.demons.get(..self.n_control)?.get(k)?;
        (d.role == DemonRole::Maximize).then_some(LearnerParams {
            kind: LearnerKind::GreedyGq,
            reward_sensor: d.sensor,
            gamma: f64::from(d.gamma),
            lambda: f64::from(d.lambda),
            alpha_theta: f64::from(d.alpha_theta),
            alpha_w: f64::from(d.alpha_w),
            trace: trace_from_wire(d.trace),
        })
    }

    fn set_learner_params(&mut self, k: usize, p: LearnerParams) -> Result<(), BankError> {
        if k >= self.n_control {
            return Err(BankError::Invalid(Argument::Learner));
        }
        if p.kind != LearnerKind::GreedyGq {
            // The horde's control demons are Greedy-GQ(λ) (§5.2.7).
            return Err(BankError::Invalid(Argument::LearnerConfig));
        }
        p.check().map_err(BankError::Invalid)?;
        let config = DemonConfig {
            role: DemonRole::Maximize,
            sensor: p.reward_sensor,
            gamma: p.gamma as f32,
            lambda: p.lambda as f32,
            alpha_theta: p.alpha_theta as f32,
            alpha_w: p.alpha_w as f32,
            trace: trace_to_wire(p.trace),
        };
        self.set_demon(k, config)
    }

    fn config_hash(&self) -> u32 {
        let mut digest = critter_protocol::link::CRC32.digest();
        digest.update(b"critter horde v1");
        digest.update(&[self.n_control as u8, self.n_prediction as u8]);
        digest.update(&BankConfig::THESIS.tile_sensors);
        digest.update(&self.seed.to_le_bytes());
        for d in &self.demons[..self.demons()] {
            let role = match d.role {
                DemonRole::Maximize => 0u8,
                DemonRole::Minimize => 1,
                DemonRole::PredictTd => 2,
                DemonRole::PredictGq => 3,
            };
            let trace = match d.trace {
                WireTrace::Accumulating => 0u8,
                WireTrace::Replacing => 1,
            };
            digest.update(&[role, d.sensor, trace]);
            for x in [d.gamma, d.lambda, d.alpha_theta, d.alpha_w] {
                digest.update(&x.to_bits().to_le_bytes());
            }
        }
        digest.finalize()
    }

    fn horde_shape(&self) -> Option<(usize, usize)> {
        Some((self.n_control, self.n_prediction))
    }

    fn horde_capacity(&self) -> Option<(usize, usize)> {
        Some(self.capacity)
    }

    fn set_horde_shape(&mut self, control: usize, prediction: usize) -> Result<(), BankError> {
        if control > self.capacity.0 || prediction > self.capacity.1 {
            return Err(BankError::OutOfBudget(Argument::HordeShape));
        }
        let (old_c, old_p, old_demons) = (self.n_control, self.n_prediction, self.demons);
        // The control demons keep their places; the predictions move to follow them, and
        // places new to a kind take its default.
        let mut demons = [DEFAULT_PREDICTION; MAX_DEMONS];
        for (k, d) in demons[..control].iter_mut().enumerate() {
            *d = match old_demons[..old_c].get(k) {
                Some(old) => *old,
                None => thesis_demon((k % SENSOR_COUNT) as u8),
            };
        }
        for (j, d) in demons[control..control + prediction].iter_mut().enumerate() {
            if let Some(old) = old_demons[old_c..old_c + old_p].get(j) {
                *d = *old;
            }
        }
        self.demons = demons;
        self.n_control = control;
        self.n_prediction = prediction;
        self.reconfigure(|b| {
            b.demons = old_demons;
            b.n_control = old_c;
            b.n_prediction = old_p;
        })
    }

    fn demon(&self, k: usize) -> Option<DemonConfig> {
        self.demons.get(..self.demons())?.get(k).copied()
    }

    fn set_demon(&mut self, k: usize, config: DemonConfig) -> Result<(), BankError> {
        if k >= self.demons() {
            return Err(BankError::Invalid(Argument::Demon));
        }
        check_demon(&config, k < self.n_control).map_err(BankError::Invalid)?;
        let old = core::mem::replace(&mut self.demons[k], config);
        self.reconfigure(|b| b.demons[k] = old)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_prediction_trace_bound_matches_the_slot() {
        // γ = 0.99, λ = 0.9 as f32: 117 steps of 6 features fill the 702 entries exactly.
        assert_eq!(
            trace_steps(
                f64::from(0.99f32),
                f64::from(0.9f32),
                TraceKind::Accumulating
            ),
            Some(117)
        );
        let mut c = DEFAULT_PREDICTION;
        c.gamma = 0.99;
        assert_eq!(check_demon(&c, false), Ok(()));
        // λ = 0.91: an accumulating trace keeps its entries 130 steps, a replacing one 108
        // (host/tests/test_horde.py holds the host's copy of this check to the same bounds).
        let (g, l) = (f64::from(0.99f32), f64::from(0.91f32));
        assert_eq!(trace_steps(g, l, TraceKind::Accumulating), Some(130));
        assert_eq!(trace_steps(g, l, TraceKind::Replacing), Some(108));
        c.lambda = 0.91;
        assert_eq!(check_demon(&c, false), Err(Argument::DemonTrace));
        c.trace = WireTrace::Replacing;
        assert_eq!(check_demon(&c, false), Ok(()));
        c.gamma = 1.0;
        assert_eq!(check_demon(&c, false), Err(Argument::Gamma));
        assert_eq!(check_demon(&thesis_demon(3), false), Err(Argument::Demon));
        assert_eq!(check_demon(&DEFAULT_PREDICTION, true), Err(Argument::Demon));
        let mut t = thesis_demon(46);
        assert_eq!(check_demon(&t, true), Err(Argument::Sensor));
        t.sensor = 45;
        t.alpha_w = f32::NAN;
        assert_eq!(check_demon(&t, true), Err(Argument::AlphaW));
        // A step size past MAX_STEP_SIZE saturates the fixed point: refused as well.
        t.alpha_w = 0.001;
        t.alpha_theta = 3e38;
        assert_eq!(check_demon(&t, true), Err(Argument::AlphaTheta));
        t.alpha_theta = 1.0e6;
        assert_eq!(check_demon(&t, true), Ok(()));
    }
}
