//! The robot's learner bank: critter-learn's fixed-point `ThesisBank` (8 Greedy-GQ(λ) learners
//! over the 2052-feature tile coding of §5.2.6, 3 actions) behind the application's
//! [`LearnerBank`] interface.
//!
//! Defaults are the thesis's (§5.2.1, §5.2.7): rewards are the normalized wheel 0 velocity,
//! magnetometer X, IR distance 0, 2, 7 and 9, IR beacon 0 and thermal 0; γ = 0.98, λ = 0.4,
//! α_θ = 0.1 and α_w = 0.001, each **divided by the number of active features** (6: 4 tilings,
//! the last action and the bias) when the bank is configured; accumulating traces; zero weights.
//! The tile coder joins magnetometer X, IR distance 2 and wheel 0 speed, 8 bins, 4 tilings.

use critter_learn::numerics::WIDE_FRAC;
use critter_learn::{
    BankLearnerConfig, BankSlot, Behaviour, BehaviourMode, Fixed, LearnerConfig, LearnerKind,
    LearnerStorage, RewardSource, TargetPolicy, ThesisBank, TileCoderConfig, TileInput, TraceKind,
};
use critter_protocol::messages::Argument;
use critter_protocol::sensors::SENSOR_COUNT;

use crate::bank::{BankError, LearnerBank, LearnerHealth, LearnerParams};
use crate::behaviour::PROB_ONE_Q15;
use crate::calibration::SensorRanges;

/// Learners compiled in.
pub const LEARNERS: usize = critter_learn::bank::THESIS_LEARNERS;
/// Tile-coded inputs.
pub const TILE_INPUTS: usize = 3;
/// Sensors a step log record holds at most: the tile inputs and one reward per learner.
pub const MAX_LOGGED: usize = TILE_INPUTS + LEARNERS;

/// Canonical sensor indices (protocol/src/sensors.rs).
pub mod sensor {
    pub const WHEEL_SPEED_0: u8 = 0;
    pub const MAG_X: u8 = 13;
    pub const IR_DISTANCE_0: u8 = 16;
    pub const IR_DISTANCE_2: u8 = 18;
    pub const IR_DISTANCE_7: u8 = 23;
    pub const IR_DISTANCE_9: u8 = 25;
    pub const IR_BEACON_0: u8 = 30;
    pub const THERMAL_0: u8 = 38;
}

/// The bank's configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BankConfig {
    pub learners: [LearnerParams; LEARNERS],
    /// Tile-coded sensors, in the tile coder's input order.
    pub tile_sensors: [u8; TILE_INPUTS],
    /// Learner k's stochastic-rounding generator is seeded with `seed + k`.
    pub seed: u64,
}

impl BankConfig {
    /// The thesis's bank (§5.2).
    pub const THESIS: Self = {
        use sensor::*;
        Self {
            learners: [
                LearnerParams::thesis(WHEEL_SPEED_0),
                LearnerParams::thesis(MAG_X),
                LearnerParams::thesis(IR_DISTANCE_0),
                LearnerParams::thesis(IR_DISTANCE_2),
                LearnerParams::thesis(IR_DISTANCE_7),
                LearnerParams::thesis(IR_DISTANCE_9),
                LearnerParams::thesis(IR_BEACON_0),
                LearnerParams::thesis(THERMAL_0),
            ],
            tile_sensors: [MAG_X, IR_DISTANCE_2, WHEEL_SPEED_0],
            seed: 1,
        }
    };

    /// The first parameter out of its range, if any.
    fn check(&self) -> Result<(), BankError> {
        for p in &self.learners {
            p.check().map_err(BankError::Invalid)?;
        }
        if self
            .tile_sensors
            .iter()
            .any(|&s| usize::from(s) >= SENSOR_COUNT)
        {
            return Err(BankError::Invalid(Argument::Sensor));
        }
        Ok(())
    }

    /// The sensors a replay needs, ascending.
    fn logged_sensors(&self) -> ([u8; MAX_LOGGED], usize) {
        let mut set = [false; SENSOR_COUNT];
        for &s in &self.tile_sensors {
            set[usize::from(s)] = true;
        }
        for l in &self.learners {
            set[usize::from(l.reward_sensor)] = true;
        }
        let mut out = [0u8; MAX_LOGGED];
        let mut n = 0;
        for (i, _) in set.iter().enumerate().filter(|(_, on)| **on) {
            out[n] = i as u8;
            n += 1;
        }
        (out, n)
    }
}

/// A calibrated [min, max] as the learner core needs it (max > min): a sensor that never
/// changed during calibration gets a range one unit wide, so it normalizes to 0.
fn range_of(ranges: &SensorRanges, sensor: u8) -> (i32, i32) {
    let i = usize::from(sensor);
    let lo = i32::from(ranges.min[i]);
    let hi = i32::from(ranges.max[i]);
    (lo, hi.max(lo + 1))
}

fn widen(sensors: &[i16; SENSOR_COUNT]) -> [i32; SENSOR_COUNT] {
    sensors.map(i32::from)
}

/// CRC-32 (ISO-HDLC, as zlib.crc32) over θ then w as little-endian i32 words: LearnerStatus's
/// `weights_crc`, which a host compares with its replay.
pub fn weights_crc(theta: &[i32], w: &[i32]) -> u32 {
    let mut digest = critter_protocol::link::CRC32.digest();
    for word in theta.iter().chain(w) {
        digest.update(&word.to_le_bytes());
    }
    digest.finalize()
}

/// Copies a slot's weights (θ then w, one array) from `offset` into `out`; returns how many.
pub(crate) fn read_slot<S: LearnerStorage<Fixed>>(
    slot: &BankSlot<Fixed, S>,
    offset: usize,
    out: &mut [i32],
) -> usize {
    let (theta, w) = (slot.learner.theta(), slot.learner.w());
    let mut n = 0;
    for (i, o) in out.iter_mut().enumerate() {
        let at = offset + i;
        *o = match (
            theta.get(at),
            at.checked_sub(theta.len()).and_then(|j| w.get(j)),
        ) {
            (Some(t), _) => *t,
            (None, Some(x)) => *x,
            (None, None) => break,
        };
        n += 1;
    }
    n
}

/// Writes a slot's weights (θ then w, one array) at `offset`; returns how many were written.
pub(crate) fn write_slot<S: LearnerStorage<Fixed>>(
    slot: &mut BankSlot<Fixed, S>,
    offset: usize,
    values: &[i32],
) -> usize {
    let (theta, w) = slot.learner.weights_mut();
    let mut n = 0;
    for (i, v) in values.iter().enumerate() {
        let at = offset + i;
        if let Some(t) = theta.get_mut(at) {
            *t = *v;
        } else if let Some(x) = at.checked_sub(theta.len()).and_then(|j| w.get_mut(j)) {
            *x = *v;
        } else {
            break;
        }
        n += 1;
    }
    n
}

/// The thesis bank in static memory, with its configuration.
pub struct ThesisLearners<'b> {
    bank: &'b mut ThesisBank,
    config: BankConfig,
    ranges: SensorRanges,
    logged: [u8; MAX_LOGGED],
    n_logged: usize,
    step_errors: [u32; LEARNERS],
    /// Running mean of |δ_t| per learner, Q16: m ← m + (|δ| − m)/64, about the last 64
    /// decisions (6.4 s).
    recent_abs_delta_q16: [u32; LEARNERS],
    /// Saturations of every learner together, refreshed after each step (a sum of eight
    /// counters, not a pass over the weights).
    saturations: u64,
}

/// Weight of a new |δ_t| in the running mean: 1/2^6.
const DELTA_MEAN_SHIFT: u32 = 6;

impl<'b> ThesisLearners<'b> {
    /// Wraps a bank (normally `ThesisBank::UNCONFIGURED` in a static) and configures it with
    /// `config` over the full i16 ranges until calibration or an upload sets real ones.
    pub fn new(bank: &'b mut ThesisBank, config: BankConfig) -> Result<Self, BankError> {
        let (logged, n_logged) = config.logged_sensors();
        let mut learners = Self {
            bank,
            config,
            ranges: SensorRanges::FULL,
            logged,
            n_logged,
            step_errors: [0; LEARNERS],
            recent_abs_delta_q16: [0; LEARNERS],
            saturations: 0,
        };
        learners.configure()?;
        Ok(learners)
    }

    pub fn config(&self) -> &BankConfig {
        &self.config
    }

    /// The learner core's configuration of learner `k` as configured (step sizes divided by
    /// the active features), for a host that rebuilds the bank for a replay.
    pub fn learner_config(&self, k: usize) -> Option<LearnerConfig> {
        self.bank.slots().get(k).map(|slot| *slot.learner.config())
    }

    /// A new configuration (weights zeroed). Refused when invalid; the old one stays.
    pub fn set_config(&mut self, config: BankConfig) -> Result<(), BankError> {
        config.check()?;
        let old = self.config;
        self.config = config;
        if let Err(e) = self.configure() {
            self.config = old;
            let _ = self.configure();
            return Err(e);
        }
        let (logged, n) = config.logged_sensors();
        self.logged = logged;
        self.n_logged = n;
        Ok(())
    }

    fn configure(&mut self) -> Result<(), BankError> {
        self.config.check()?;
        let input = |s: u8| {
            let (min, max) = range_of(&self.ranges, s);
            TileInput {
                sensor: u16::from(s),
                min,
                max,
            }
        };
        let ts = self.config.tile_sensors;
        let tiles = TileCoderConfig::thesis([input(ts[0]), input(ts[1]), input(ts[2])]);
        // α_θ and α_w are per active feature: 4 tilings + last action + bias (§5.2.5).
        let active = f64::from(tiles.tilings) + 2.0;
        let learners: [BankLearnerConfig; LEARNERS] = core::array::from_fn(|k| {
            let p = self.config.learners[k];
            let (min, max) = range_of(&self.ranges, p.reward_sensor);
            let mut learner = LearnerConfig::greedy_gq(
                p.gamma,
                p.lambda,
                p.alpha_theta / active,
                p.alpha_w / active,
            );
            learner.kind = p.kind;
            learner.behaviour = match p.kind {
                LearnerKind::GreedyGq => BehaviourMode::AssumedOne,
                LearnerKind::Gq | LearnerKind::TdIs | LearnerKind::OffPolicyTd => {
                    BehaviourMode::Given
                }
            };
            learner.target = TargetPolicy::Greedy;
            learner.trace = p.trace;
            learner.seed = self.config.seed.wrapping_add(k as u64);
            BankLearnerConfig {
                learner,
                reward: RewardSource {
                    sensor: u16::from(p.reward_sensor),
                    min,
                    max,
                },
            }
        });
        self.bank
            .configure(&tiles, &learners)
            .map_err(|_| BankError::Invalid(Argument::LearnerConfig))?;
        self.saturations = self.bank.saturations().total();
        Ok(())
    }

    fn count_error(&mut self) {
        for e in &mut self.step_errors {
            *e = e.wrapping_add(1);
        }
    }
}

impl LearnerBank for ThesisLearners<'_> {
    fn learners(&self) -> usize {
        LEARNERS
    }

    fn actions(&self) -> usize {
        self.bank.tile_coder().n_actions()
    }

    fn logged_sensors(&self) -> &[u8] {
        &self.logged[..self.n_logged]
    }

    fn apply_ranges(&mut self, ranges: &SensorRanges) -> Result<(), BankError> {
        let old = self.ranges;
        self.ranges = *ranges;
        if self.configure().is_err() {
            self.ranges = old;
            let _ = self.configure();
            return Err(BankError::Invalid(Argument::CalibrationRange));
        }
        self.step_errors = [0; LEARNERS];
        self.recent_abs_delta_q16 = [0; LEARNERS];
        Ok(())
    }

    fn start_episode(&mut self, sensors: &[i16; SENSOR_COUNT], a_prev: u8) {
        if self
            .bank
            .start(&widen(sensors), usize::from(a_prev))
            .is_err()
        {
            self.count_error();
        }
    }

    fn learn(&mut self, a_t: u8, mu_q15: u16, sensors: &[i16; SENSOR_COUNT]) {
        let mu = f64::from(mu_q15.max(1)) / f64::from(PROB_ONE_Q15);
        let behaviour = Behaviour::<Fixed>::from_f64(mu.min(1.0)).unwrap_or(Behaviour::ONE);
        if self
            .bank
            .step(&widen(sensors), usize::from(a_t), behaviour, false)
            .is_err()
        {
            self.count_error();
            return;
        }
        self.saturations = self.bank.saturations().total();
        for (mean, slot) in self.recent_abs_delta_q16.iter_mut().zip(self.bank.slots()) {
            // δ_t is Q40 (WIDE_FRAC); |δ| in Q16, saturated to u32.
            let abs_delta =
                (slot.last_delta().unsigned_abs() >> (WIDE_FRAC - 16)).min(u64::from(u32::MAX));
            let m = i64::from(*mean);
            *mean = (m + ((abs_delta as i64 - m) >> DELTA_MEAN_SHIFT)).max(0) as u32;
        }
    }

    fn observe(&mut self, sensors: &[i16; SENSOR_COUNT], a_prev: u8) {
        // A start keeps x_t and clears the traces; with learning off that is all it does.
        self.start_episode(sensors, a_prev);
    }

    fn greedy_action(&self, k: usize, tie_bits: u32) -> u8 {
        self.bank.greedy_action(k, tie_bits).unwrap_or(0) as u8
    }

    fn reward_q16(&self, k: usize, sensors: &[i16; SENSOR_COUNT]) -> u32 {
        match self.bank.slots().get(k).map(|s| s.reward(&widen(sensors))) {
            Some(Ok(r)) => (r >> (WIDE_FRAC - 16)).clamp(0, 1 << 16) as u32,
            _ => 0,
        }
    }

    fn weights_len(&self) -> usize {
        2 * critter_learn::bank::THESIS_FEATURES
    }

    fn read_weights(&self, k: usize, offset: usize, out: &mut [i32]) -> usize {
        self.bank
            .slots()
            .get(k)
            .map_or(0, |slot| read_slot(slot, offset, out))
    }

    fn write_weights(&mut self, k: usize, offset: usize, values: &[i32]) -> usize {
        self.bank
            .slots_mut()
            .get_mut(k)
            .map_or(0, |slot| write_slot(slot, offset, values))
    }

    fn status(&self, k: usize) -> LearnerHealth {
        let Some(slot) = self.bank.slots().get(k) else {
            return LearnerHealth::default();
        };
        let l = &slot.learner;
        let c = l.counters();
        LearnerHealth {
            updates: c.steps,
            saturations: l.saturations().total(),
            trace_len: l.trace().len() as u32,
            trace_evictions: c.trace_evictions,
            step_errors: self.step_errors[k],
            recent_abs_delta_q16: self.recent_abs_delta_q16[k],
        }
    }

    fn saturations(&self) -> u64 {
        self.saturations
    }

    fn weights_crc(&self, k: usize) -> u32 {
        self.bank.slots().get(k).map_or(0, |slot| {
            weights_crc(slot.learner.theta(), slot.learner.w())
        })
    }

    fn reset(&mut self) {
        let _ = self.configure();
    }

    fn learner_params(&self, k: usize) -> Option<LearnerParams> {
        self.config.learners.get(k).copied()
    }

    fn set_learner_params(&mut self, k: usize, params: LearnerParams) -> Result<(), BankError> {
        if k >= LEARNERS {
            return Err(BankError::Invalid(Argument::Learner));
        }
        let mut config = self.config;
        config.learners[k] = params;
        self.set_config(config)
    }

    fn config_hash(&self) -> u32 {
        let mut digest = critter_protocol::link::CRC32.digest();
        digest.update(b"critter thesis bank v1");
        for p in &self.config.learners {
            // The codes of the first release, so that a configuration keeps its hash.
            let kind: u8 = match p.kind {
                LearnerKind::GreedyGq => 0,
                LearnerKind::Gq => 1,
                LearnerKind::TdIs => 2,
                LearnerKind::OffPolicyTd => 3,
            };
            let trace = u8::from(p.trace == TraceKind::Replacing);
            digest.update(&[kind, p.reward_sensor, trace]);
            for x in [p.gamma, p.lambda, p.alpha_theta, p.alpha_w] {
                digest.update(&x.to_le_bytes());
            }
        }
        digest.update(&self.config.tile_sensors);
        digest.update(&self.config.seed.to_le_bytes());
        digest.finalize()
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::boxed::Box;

    fn bank() -> Box<ThesisBank> {
        Box::new(ThesisBank::UNCONFIGURED)
    }

    #[test]
    fn thesis_defaults_log_the_eight_sensors_the_bank_reads() {
        let mut b = bank();
        let l = ThesisLearners::new(&mut b, BankConfig::THESIS).unwrap();
        assert_eq!(l.logged_sensors(), &[0, 13, 16, 18, 23, 25, 30, 38]);
        assert_eq!(l.learners(), 8);
        // α_θ and α_w are divided by the 6 active features when configured.
        let c = l.learner_config(1).unwrap();
        assert_eq!(c.alpha_theta, f64::from(0.1f32) / 6.0);
        assert_eq!(c.alpha_w, f64::from(0.001f32) / 6.0);
        assert_eq!(c.seed, 2);
    }

    /// At checkpoint 0 (zero weights) every action ties, and the evaluation's choice splits
    /// evenly (thesis §3.2) instead of always taking STOP: over 3,000 ticks with the default
    /// seed, each of the 3 actions within a χ² bound (13.82, the 0.1% quantile for 2 degrees of
    /// freedom). The same bits give the same action (replays agree).
    #[test]
    fn greedy_ties_at_zero_weights_split_evenly() {
        let mut b = bank();
        let mut l = ThesisLearners::new(&mut b, BankConfig::THESIS).unwrap();
        l.start_episode(&[0i16; SENSOR_COUNT], 0);
        for k in [0usize, 5] {
            let mut counts = [0u32; 3];
            for tick in (0..30_000u64).step_by(10) {
                let bits = critter_learn::tie_bits(0x00C0_FFEE, k as u64, tick);
                let a = l.greedy_action(k, bits);
                assert_eq!(a, l.greedy_action(k, bits));
                counts[usize::from(a)] += 1;
            }
            let chi2: f64 = counts
                .iter()
                .map(|&c| (f64::from(c) - 1000.0).powi(2) / 1000.0)
                .sum();
            assert!(chi2 < 13.82, "learner {k}: {counts:?}, χ² {chi2}");
        }
    }

    #[test]
    fn rewards_are_sensors_normalized_by_their_ranges() {
        let mut b = bank();
        let mut l = ThesisLearners::new(&mut b, BankConfig::THESIS).unwrap();
        let mut r = SensorRanges::FULL;
        r.min[13] = 100;
        r.max[13] = 900;
        l.apply_ranges(&r).unwrap();
        let mut s = [0i16; SENSOR_COUNT];
        for (raw, want) in [
            (100, 0u32),
            (900, 65536),
            (500, 32768),
            (2000, 65536),
            (-5, 0),
        ] {
            s[13] = raw;
            let got = l.reward_q16(1, &s);
            assert!(got.abs_diff(want) <= 1, "raw {raw}: {got} vs {want}");
        }
    }

    #[test]
    fn learner_parameters_are_checked_and_change_the_config_hash() {
        let mut b = bank();
        let mut l = ThesisLearners::new(&mut b, BankConfig::THESIS).unwrap();
        let hash = l.config_hash();
        let mut p = l.learner_params(2).unwrap();
        p.gamma = 1.5;
        assert_eq!(
            l.set_learner_params(2, p),
            Err(BankError::Invalid(Argument::Gamma))
        );
        assert_eq!(l.config_hash(), hash, "a refused config leaves the old one");
        p.gamma = 0.9;
        p.alpha_w = f64::NAN;
        assert_eq!(
            l.set_learner_params(2, p),
            Err(BankError::Invalid(Argument::AlphaW)),
            "the Nack names the parameter"
        );
        p.alpha_w = 0.001;
        p.alpha_theta = 3e38; // finite, but it would saturate every fixed-point product
        assert_eq!(
            l.set_learner_params(2, p),
            Err(BankError::Invalid(Argument::AlphaTheta))
        );
        p.alpha_theta = 0.1;
        p.reward_sensor = 46;
        assert_eq!(
            l.set_learner_params(2, p),
            Err(BankError::Invalid(Argument::RewardSensor))
        );
        p.reward_sensor = 40;
        l.set_learner_params(2, p).unwrap();
        assert_ne!(l.config_hash(), hash);
        assert!(l.logged_sensors().contains(&40));
        assert!(
            !l.logged_sensors().contains(&16),
            "IR distance 0 is no longer read"
        );
        assert_eq!(
            l.set_learner_params(8, p),
            Err(BankError::Invalid(Argument::Learner))
        );
    }

    #[test]
    fn the_config_hash_is_that_of_the_first_release_and_kinds_map_one_to_one() {
        let mut b = bank();
        let mut l = ThesisLearners::new(&mut b, BankConfig::THESIS).unwrap();
        // A host that pinned the thesis configuration's hash keeps it.
        assert_eq!(l.config_hash(), 0x7e7e_45bf);
        let mut p = l.learner_params(3).unwrap();
        p.kind = LearnerKind::TdIs;
        p.trace = TraceKind::Replacing;
        l.set_learner_params(3, p).unwrap();
        assert_eq!(l.config_hash(), 0x151f_62b9);
        assert_eq!(l.learner_config(3).unwrap().kind, LearnerKind::TdIs);
        assert_eq!(l.learner_config(3).unwrap().trace, TraceKind::Replacing);
        assert_eq!(
            l.learner_config(3).unwrap().behaviour,
            BehaviourMode::Given,
            "TD(λ)-IS uses the true behaviour probability"
        );
        assert_eq!(
            l.learner_config(0).unwrap().behaviour,
            BehaviourMode::AssumedOne,
            "Greedy-GQ(λ) takes it as 1 (§5.2.7)"
        );
        // The prediction kind is not a control learner: refused, naming the configuration.
        p.kind = LearnerKind::OffPolicyTd;
        assert_eq!(
            l.set_learner_params(3, p),
            Err(BankError::Invalid(Argument::LearnerConfig))
        );
    }

    #[test]
    fn learning_moves_weights_and_they_read_and_write_back() {
        let mut b = bank();
        let mut l = ThesisLearners::new(&mut b, BankConfig::THESIS).unwrap();
        let mut s = [0i16; SENSOR_COUNT];
        s[0] = 30; // wheel 0 turning: learner 0's reward is above 0
        l.start_episode(&s, 0);
        for t in 0..20 {
            s[13] = (t * 500) as i16;
            l.learn((t % 3) as u8, 10922, &s);
        }
        let status = l.status(0);
        assert_eq!(status.updates, 20);
        assert!(
            status.recent_abs_delta_q16 > 0,
            "learner 0 saw nonzero TD errors"
        );
        assert_eq!(status.step_errors, 0);
        let mut w = std::vec![0i32; l.weights_len()];
        assert_eq!(l.read_weights(0, 0, &mut w), l.weights_len());
        assert!(w.iter().any(|v| *v != 0), "learner 0 learned");
        let crc = l.weights_crc(0);
        let mut changed = w.clone();
        changed[5] += 1;
        assert_eq!(l.write_weights(0, 0, &changed), l.weights_len());
        assert_ne!(l.weights_crc(0), crc);
        l.write_weights(0, 0, &w);
        assert_eq!(l.weights_crc(0), crc);
        // Past the end nothing is written.
        assert_eq!(l.write_weights(0, l.weights_len(), &[1, 2]), 0);
        assert!(l.greedy_action(0, 0) < 3);
    }
}
