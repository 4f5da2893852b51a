//! A horde (Sutton et al. 2011) on the thesis tile coder: many demons learning at once from one
//! stream of experience, in two banks that share the stream but not a feature layout.
//!
//! * Control demons: Greedy-GQ(λ) (thesis §5.2.7) on the thesis coder's 6,156 state-action
//!   features, each maximizing or minimizing one sensor. A minimizing demon's reward is the
//!   bank's normalization (§5.2.8) of the mirrored reading lo + hi − raw, which is 1 − the
//!   normalized reading up to the normalization's rounding, so the bank needs no new reward
//!   kind: the control bank is stepped with the 46 raw sensors followed by their 46 mirrored
//!   readings ([`MIRRORED_SENSORS`]).
//! * Prediction demons (nexting, Modayil, White & Sutton 2014): TD(λ) on the coder's
//!   one-action-block twin (the same tilings over the same inputs and ranges, one action block:
//!   4·8³ + 1 + 1 = 2,050 features, [`PREDICTION_FEATURES`]). The learner kind is TD(λ)-IS with
//!   the fixed target π = (1) and every step taken as action 0 with b = 1, so ρ_t = 1 and the
//!   importance-sampling product stays 1: the update is linear TD(λ) (Sutton 1988) of the
//!   cumulant c_{t+1}, the sensor's normalized reading. The prediction is θᵀφ(s_t). The one
//!   action block holds only action 0, so the last action does not reach these features; the
//!   tilings and the bias do.
//!
//! The host's horde replay (`critter replay --bank horde.toml`) builds the same two banks with
//! the same rounding seeds, so a demon learns the same weights here and there.

use crate::bank::{Bank, BankLearnerConfig, BankSlot, RewardSource};
use crate::bank::{THESIS_FEATURES, THESIS_TRACE_CAPACITY};
use crate::learner::{
    ArrayStorage, Behaviour, BehaviourMode, LearnerConfig, LearnerKind, LearnerStorage,
    TargetPolicy,
};
use crate::numerics::{Fixed, Numerics};
use crate::tile_coder::{TileCoder, TileCoderConfig, TileInput};
use crate::{ConfigError, StepError, MAX_ACTIONS, SENSOR_COUNT};

/// The control bank's sensor vector: the raw sensors, then each one mirrored in its range.
pub const MIRRORED_SENSORS: usize = 2 * SENSOR_COUNT;
/// Features of the thesis coder's one-action-block twin: 4 tilings of 8³ cells, one action,
/// the bias.
pub const PREDICTION_FEATURES: usize = 4 * 8 * 8 * 8 + 1 + 1;
/// Trace room of a prediction demon, as the host's replay computes it for the nexting horde: an
/// accumulating trace entry of at most 1/(1 − γλ) decays below the threshold 2⁻¹⁶ in
/// ⌈ln(2⁻¹⁶(1 − γλ)) / ln(γλ)⌉ + 1 steps, 117 for γ = 0.99 and λ = 0.9 (f32 values), each step
/// adding 6 active features: 702 entries.
pub const PREDICTION_TRACE_CAPACITY: usize = 702;

/// Weights and trace of a control demon (the thesis learner's).
pub type ControlStorage = ArrayStorage<Fixed, THESIS_FEATURES, THESIS_TRACE_CAPACITY>;
/// Weights and trace of a prediction demon.
pub type PredictionStorage = ArrayStorage<Fixed, PREDICTION_FEATURES, PREDICTION_TRACE_CAPACITY>;
/// A control demon's slot in fixed point.
pub type ControlSlot = BankSlot<Fixed, ControlStorage>;
/// A prediction demon's slot in fixed point.
pub type PredictionSlot = BankSlot<Fixed, PredictionStorage>;

/// What a control demon does with its sensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Goal {
    /// Reward = the normalized reading.
    Maximize,
    /// Reward = 1 − the normalized reading (the normalized mirrored reading).
    Minimize,
}

/// A sensor's calibrated range (raw units), max > min.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SensorRange {
    /// Maps to 0.
    pub min: i32,
    /// Maps to 1.
    pub max: i32,
}

/// A control demon: Greedy-GQ(λ) on the thesis coder. The horde sets the learner's kind,
/// target and behaviour (greedy, b taken as 1, §5.2.7); γ, λ, the step sizes (already divided
/// by the active features), the trace and the rounding seed come from `learner`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ControlDemon {
    /// The sensor (0..46).
    pub sensor: u16,
    /// Maximize or minimize it.
    pub goal: Goal,
    /// Parameters.
    pub learner: LearnerConfig,
}

/// A prediction demon: TD(λ) of the sensor's normalized reading on the one-action twin coder,
/// or GQ(λ) on policy if `learner.kind` is GQ(λ). The horde sets the target and behaviour
/// (π = (1), b = 1) and any other kind to TD(λ)-IS; `learner` gives γ (the time scale), λ,
/// α_θ and α_w (divided by the active features), the trace and the seed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PredictionDemon {
    /// The sensor (0..46) whose normalized reading is the cumulant.
    pub sensor: u16,
    /// Parameters.
    pub learner: LearnerConfig,
}

/// What a horde is built from.
#[derive(Clone, Copy, Debug)]
pub struct HordeLayout<'a> {
    /// The tile coder's three inputs (sensor indices), in the coder's order.
    pub tile_sensors: [u16; 3],
    /// Every sensor's calibrated range: the tile inputs', the rewards' and the cumulants'.
    pub ranges: &'a [SensorRange; SENSOR_COUNT],
    /// One per control slot, in slot order.
    pub control: &'a [ControlDemon],
    /// One per prediction slot, in slot order.
    pub prediction: &'a [PredictionDemon],
}

/// The control and the prediction bank, stepped together. `C` and `P` hold the slots: arrays
/// in a static of external RAM on the robot (`&'static mut [ControlSlot; N]`), vectors in a
/// test.
pub struct Horde<N, SC, SP, C, P>
where
    N: Numerics,
    SC: LearnerStorage<N>,
    SP: LearnerStorage<N>,
    C: AsRef<[BankSlot<N, SC>]> + AsMut<[BankSlot<N, SC>]>,
    P: AsRef<[BankSlot<N, SP>]> + AsMut<[BankSlot<N, SP>]>,
{
    control: Bank<N, SC, C>,
    prediction: Bank<N, SP, P>,
    /// lo + hi of each sensor's range, for its mirrored reading.
    mirror_sum: [i64; SENSOR_COUNT],
    /// The control bank's vector of the last start or step.
    mirrored: [i32; MIRRORED_SENSORS],
}

/// A fixed-point horde over slots in `C` and `P`.
pub type FixedHorde<C, P> = Horde<Fixed, ControlStorage, PredictionStorage, C, P>;

/// The learner core's configuration of a control demon.
pub fn control_config(demon: &ControlDemon, range: SensorRange) -> BankLearnerConfig {
    let offset = match demon.goal {
        Goal::Maximize => 0,
        Goal::Minimize => SENSOR_COUNT as u16,
    };
    BankLearnerConfig {
        learner: LearnerConfig {
            kind: LearnerKind::GreedyGq,
            target: TargetPolicy::Greedy,
            behaviour: BehaviourMode::AssumedOne,
            ..demon.learner
        },
        reward: RewardSource {
            sensor: demon.sensor.saturating_add(offset),
            min: range.min,
            max: range.max,
        },
    }
}

/// The learner core's configuration of a prediction demon.
pub fn prediction_config(demon: &PredictionDemon, range: SensorRange) -> BankLearnerConfig {
    let mut target = [0.0; MAX_ACTIONS];
    target[0] = 1.0;
    BankLearnerConfig {
        learner: LearnerConfig {
            // GQ(λ) on policy (GTD(λ)) if asked for; TD(λ) otherwise.
            kind: match demon.learner.kind {
                LearnerKind::Gq => LearnerKind::Gq,
                _ => LearnerKind::TdIs,
            },
            target: TargetPolicy::Fixed(target),
            behaviour: BehaviourMode::AssumedOne,
            ..demon.learner
        },
        reward: RewardSource {
            sensor: demon.sensor,
            min: range.min,
            max: range.max,
        },
    }
}

/// The thesis coder over `tile_sensors` with `n_actions` action blocks.
pub fn tile_coder_config(
    tile_sensors: [u16; 3],
    ranges: &[SensorRange; SENSOR_COUNT],
    n_actions: usize,
) -> TileCoderConfig {
    let input = |s: u16| {
        let r = ranges
            .get(usize::from(s))
            .copied()
            .unwrap_or(SensorRange { min: 0, max: 0 });
        TileInput {
            sensor: s,
            min: r.min,
            max: r.max,
        }
    };
    let mut config = TileCoderConfig::thesis(tile_sensors.map(input));
    config.n_actions = n_actions;
    config
}

fn range_of(ranges: &[SensorRange; SENSOR_COUNT], sensor: u16) -> Result<SensorRange, ConfigError> {
    ranges
        .get(usize::from(sensor))
        .copied()
        .ok_or(ConfigError::RewardRange { sensor })
}

fn configure_slots<N: Numerics, S: LearnerStorage<N>>(
    slots: &mut [BankSlot<N, S>],
    coder: &TileCoder,
    configs: impl ExactSizeIterator<Item = Result<BankLearnerConfig, ConfigError>>,
    kind: &'static str,
) -> Result<(), ConfigError> {
    if configs.len() != slots.len() {
        return Err(ConfigError::Demons {
            kind,
            given: configs.len(),
            slots: slots.len(),
        });
    }
    for (slot, config) in slots.iter_mut().zip(configs) {
        slot.configure(&config?, coder.n_state_features(), coder.n_actions())?;
    }
    Ok(())
}

impl<N, SC, SP, C, P> Horde<N, SC, SP, C, P>
where
    N: Numerics,
    SC: LearnerStorage<N>,
    SP: LearnerStorage<N>,
    C: AsRef<[BankSlot<N, SC>]> + AsMut<[BankSlot<N, SC>]>,
    P: AsRef<[BankSlot<N, SP>]> + AsMut<[BankSlot<N, SP>]>,
{
    /// Configures every slot in place (weights zeroed) and builds the two banks. `layout`
    /// names one demon per slot.
    pub fn new(
        control_slots: C,
        prediction_slots: P,
        layout: &HordeLayout<'_>,
    ) -> Result<Self, ConfigError> {
        Self::build(
            control_slots,
            prediction_slots,
            layout.tile_sensors,
            layout.ranges,
            layout.control.iter().copied(),
            layout.prediction.iter().copied(),
        )
        .map_err(|(e, _, _)| e)
    }

    /// As [`Horde::new`], with the demons as iterators (one per slot, so a board configures
    /// hundreds without a table of them on its stack); a refusal hands the slots back, for a
    /// board to build the horde it had.
    pub fn build(
        mut control_slots: C,
        mut prediction_slots: P,
        tile_sensors: [u16; 3],
        ranges: &[SensorRange; SENSOR_COUNT],
        control: impl ExactSizeIterator<Item = ControlDemon>,
        prediction: impl ExactSizeIterator<Item = PredictionDemon>,
    ) -> Result<Self, (ConfigError, C, P)> {
        let mut mirror_sum = [0i64; SENSOR_COUNT];
        for (sum, r) in mirror_sum.iter_mut().zip(ranges) {
            *sum = i64::from(r.min) + i64::from(r.max);
        }
        let coders = TileCoder::new(&tile_coder_config(tile_sensors, ranges, 3)).and_then(|c| {
            Ok((
                c,
                TileCoder::new(&tile_coder_config(tile_sensors, ranges, 1))?,
            ))
        });
        let (control_coder, prediction_coder) = match coders {
            Ok(coders) => coders,
            Err(e) => return Err((e, control_slots, prediction_slots)),
        };
        let control = control.map(|d| Ok(control_config(&d, range_of(ranges, d.sensor)?)));
        if let Err(e) = configure_slots(control_slots.as_mut(), &control_coder, control, "control")
        {
            return Err((e, control_slots, prediction_slots));
        }
        let prediction = prediction.map(|d| Ok(prediction_config(&d, range_of(ranges, d.sensor)?)));
        if let Err(e) = configure_slots(
            prediction_slots.as_mut(),
            &prediction_coder,
            prediction,
            "prediction",
        ) {
            return Err((e, control_slots, prediction_slots));
        }
        let control = match Bank::try_from_slots(control_coder, control_slots) {
            Ok(bank) => bank,
            Err((e, slots)) => return Err((e, slots, prediction_slots)),
        };
        match Bank::try_from_slots(prediction_coder, prediction_slots) {
            Ok(prediction) => Ok(Horde {
                control,
                prediction,
                mirror_sum,
                mirrored: [0; MIRRORED_SENSORS],
            }),
            Err((e, slots)) => Err((e, control.into_slots(), slots)),
        }
    }

    /// Writes the control bank's vector: the raw sensors, then lo + hi − raw for each.
    fn mirror(&mut self, sensors: &[i32]) -> Result<(), StepError> {
        let raw = sensors.get(..SENSOR_COUNT).ok_or(StepError::SensorIndex {
            sensor: SENSOR_COUNT as u16 - 1,
            len: sensors.len(),
        })?;
        let (direct, mirrored) = self.mirrored.split_at_mut(SENSOR_COUNT);
        direct.copy_from_slice(raw);
        for ((m, &r), &sum) in mirrored.iter_mut().zip(raw).zip(&self.mirror_sum) {
            *m = (sum - i64::from(r)).clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32;
        }
        Ok(())
    }

    /// Starts an episode in both banks at the raw sensors of s_0 (at least 46), with
    /// `last_action` in the control features (the prediction features hold action 0).
    pub fn start(&mut self, sensors: &[i32], last_action: usize) -> Result<(), StepError> {
        self.mirror(sensors)?;
        self.control.start(&self.mirrored, last_action)?;
        self.prediction.start(&self.mirrored[..SENSOR_COUNT], 0)
    }

    /// One decision of every demon: [`Horde::step_control`] then [`Horde::step_prediction`].
    pub fn step(
        &mut self,
        sensors_tp1: &[i32],
        a_t: usize,
        behaviour: Behaviour<N>,
        terminal: bool,
    ) -> Result<(), StepError> {
        self.step_control(sensors_tp1, a_t, behaviour, terminal)?;
        self.step_prediction(sensors_tp1, terminal)
    }

    /// The control demons' update on (s_t, a_t, r_{t+1}, s_{t+1}), `sensors_tp1` the raw
    /// sensors of s_{t+1} (at least 46).
    pub fn step_control(
        &mut self,
        sensors_tp1: &[i32],
        a_t: usize,
        behaviour: Behaviour<N>,
        terminal: bool,
    ) -> Result<(), StepError> {
        self.mirror(sensors_tp1)?;
        self.control.step(&self.mirrored, a_t, behaviour, terminal)
    }

    /// The prediction demons' update: action 0 with b = 1 (ρ_t = 1).
    pub fn step_prediction(
        &mut self,
        sensors_tp1: &[i32],
        terminal: bool,
    ) -> Result<(), StepError> {
        self.prediction
            .step(sensors_tp1, 0, Behaviour::ONE, terminal)
    }

    /// The slots back, to build a horde of another make-up over them.
    pub fn into_slots(self) -> (C, P) {
        (self.control.into_slots(), self.prediction.into_slots())
    }

    /// Prediction demon `j`'s θᵀφ(s_t) at the current state.
    pub fn prediction_value(&self, j: usize) -> Result<N::Wide, StepError> {
        Ok(self.prediction.q_values(j)?[0])
    }

    /// The control bank.
    pub fn control(&self) -> &Bank<N, SC, C> {
        &self.control
    }

    /// The prediction bank.
    pub fn prediction(&self) -> &Bank<N, SP, P> {
        &self.prediction
    }

    /// The control bank, to write weights pushed from the host.
    pub fn control_mut(&mut self) -> &mut Bank<N, SC, C> {
        &mut self.control
    }

    /// The prediction bank, to write weights pushed from the host.
    pub fn prediction_mut(&mut self) -> &mut Bank<N, SP, P> {
        &mut self.prediction
    }

    /// The control bank's vector (raw then mirrored sensors) of the last start or step.
    pub fn mirrored_sensors(&self) -> &[i32; MIRRORED_SENSORS] {
        &self.mirrored
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learner::DEFAULT_TRACE_THRESHOLD;
    use std::vec;
    use std::vec::Vec;

    #[test]
    fn prediction_features_are_the_twin_coders() {
        let ranges = [SensorRange { min: 0, max: 1000 }; SENSOR_COUNT];
        let twin = TileCoder::new(&tile_coder_config([13, 18, 0], &ranges, 1)).unwrap();
        assert_eq!(twin.n_state_features(), PREDICTION_FEATURES);
        let coder = TileCoder::new(&tile_coder_config([13, 18, 0], &ranges, 3)).unwrap();
        assert_eq!(coder.n_state_features() * 3, THESIS_FEATURES);
    }

    #[test]
    fn trace_capacity_is_the_hosts_bound_for_nexting() {
        // host/src/critter/horde_replay.py, _prediction_trace_capacity, with f32 γ and λ.
        let gl = f64::from(0.99f32) * f64::from(0.9f32);
        let steps = ((2f64.powi(-16) * (1.0 - gl)).ln() / gl.ln()).ceil() as usize + 1;
        assert_eq!(6 * steps, PREDICTION_TRACE_CAPACITY);
    }

    #[test]
    fn a_layout_with_the_wrong_number_of_demons_is_refused() {
        let ranges = [SensorRange { min: 0, max: 1000 }; SENSOR_COUNT];
        let demon = ControlDemon {
            sensor: 3,
            goal: Goal::Minimize,
            learner: LearnerConfig::THESIS,
        };
        let layout = HordeLayout {
            tile_sensors: [13, 18, 0],
            ranges: &ranges,
            control: &[demon],
            prediction: &[],
        };
        let control: Vec<ControlSlot> = vec![ControlSlot::UNCONFIGURED; 2];
        let prediction: Vec<PredictionSlot> = Vec::new();
        let err = FixedHorde::new(control, prediction, &layout).err();
        assert_eq!(
            err,
            Some(ConfigError::Demons {
                kind: "control",
                given: 1,
                slots: 2
            })
        );
    }

    #[test]
    fn mirrored_readings_and_short_vectors() {
        let mut ranges = [SensorRange { min: 0, max: 1000 }; SENSOR_COUNT];
        ranges[5] = SensorRange {
            min: -100,
            max: 300,
        };
        let layout = HordeLayout {
            tile_sensors: [13, 18, 0],
            ranges: &ranges,
            control: &[ControlDemon {
                sensor: 5,
                goal: Goal::Minimize,
                learner: LearnerConfig::THESIS,
            }],
            prediction: &[PredictionDemon {
                sensor: 5,
                learner: LearnerConfig {
                    trace_threshold: DEFAULT_TRACE_THRESHOLD,
                    ..LearnerConfig::THESIS
                },
            }],
        };
        let mut horde = FixedHorde::new(
            vec![ControlSlot::UNCONFIGURED; 1],
            vec![PredictionSlot::UNCONFIGURED; 1],
            &layout,
        )
        .unwrap();
        let mut sensors = [500i32; SENSOR_COUNT];
        sensors[5] = 0;
        horde.start(&sensors, 0).unwrap();
        assert_eq!(horde.mirrored_sensors()[SENSOR_COUNT + 5], 200);
        assert_eq!(
            horde.control().slots()[0].reward.sensor,
            SENSOR_COUNT as u16 + 5
        );
        // A vector shorter than 46 sensors changes nothing and names the problem.
        let before = horde.control().digest();
        assert!(matches!(
            horde.step(&sensors[..10], 0, Behaviour::ONE, false),
            Err(StepError::SensorIndex { len: 10, .. })
        ));
        assert_eq!(horde.control().digest(), before);
    }
}
