//! A bank of learners (Horde's demons) that share one feature computation per decision.
//!
//! Each decision runs in three phases, as in Horde: the tile coder encodes s_{t+1} once; each
//! learner's reward r_{t+1} is its own normalized sensor; every learner updates on
//! (x_t, a_t, r_{t+1}, x_{t+1}). Then the caller reads greedy actions or values at s_{t+1}.

use crate::features::StateFeatures;
use crate::learner::{ArrayStorage, Behaviour, Learner, LearnerConfig, LearnerStorage, Transition};
use crate::numerics::{Numerics, Saturations};
use crate::tile_coder::{TileCoder, TileCoderConfig, MAX_TILE_ACTIVE};
use crate::{ConfigError, StepError, MAX_ACTIONS};

/// A learner's reward: a raw sensor normalized by its calibrated range to [0, 1] and clamped
/// (thesis §5.2.8).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RewardSource {
    /// Index of the raw sensor in the slice passed to [`Bank::step`].
    pub sensor: u16,
    /// Calibrated minimum (raw units); maps to 0.
    pub min: i32,
    /// Calibrated maximum (raw units), > min; maps to 1.
    pub max: i32,
}

/// One learner of a bank: its parameters and its reward.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BankLearnerConfig {
    /// Algorithm and parameters.
    pub learner: LearnerConfig,
    /// Where r_{t+1} comes from.
    pub reward: RewardSource,
}

/// A learner with its reward source, as a bank holds it.
#[derive(Clone, Debug)]
pub struct BankSlot<N: Numerics, S: LearnerStorage<N>> {
    /// The learner.
    pub learner: Learner<N, S>,
    /// Its reward source.
    pub reward: RewardSource,
    /// 1 / (max − min) in the learner's number system.
    reward_scale: N::Wide,
    /// A disabled slot is skipped by [`Bank::step`] (its weights and trace stay as they are).
    pub enabled: bool,
    /// δ_t of the learner's last update.
    last_delta: N::Wide,
}

impl<N: Numerics, const F: usize, const T: usize> BankSlot<N, ArrayStorage<N, F, T>> {
    /// Unconfigured, zero weights.
    pub const UNCONFIGURED: Self = BankSlot {
        learner: Learner::UNCONFIGURED,
        reward: RewardSource {
            sensor: 0,
            min: 0,
            max: 0,
        },
        reward_scale: N::WIDE_ZERO,
        enabled: false,
        last_delta: N::WIDE_ZERO,
    };
}

impl RewardSource {
    /// Checks the range and returns 1 / (max − min).
    pub fn scale<N: Numerics>(&self) -> Result<N::Wide, ConfigError> {
        if self.max <= self.min {
            return Err(ConfigError::RewardRange {
                sensor: self.sensor,
            });
        }
        let mut sat = Saturations::default();
        let span = N::wide_from_int(self.max as i64 - self.min as i64, &mut sat);
        Ok(N::wide_recip(span, &mut sat))
    }

    /// r = clamp((raw − min) / (max − min), 0, 1) (thesis §5.2.8), exactly as a bank computes
    /// it (the bank keeps 1/(max − min) from configuration; this recomputes it).
    pub fn normalize<N: Numerics>(&self, raw: i32) -> Result<N::Wide, ConfigError> {
        Ok(self.normalize_with::<N>(raw, self.scale::<N>()?))
    }

    #[inline]
    fn normalize_with<N: Numerics>(&self, raw: i32, scale: N::Wide) -> N::Wide {
        if raw <= self.min {
            return N::WIDE_ZERO;
        }
        if raw >= self.max {
            return N::WIDE_ONE;
        }
        let mut sat = Saturations::default();
        let offset = N::wide_from_int(raw as i64 - self.min as i64, &mut sat);
        let r = N::wide_mul(offset, scale, &mut sat);
        if r > N::WIDE_ONE {
            N::WIDE_ONE
        } else {
            r
        }
    }
}

impl<N: Numerics, S: LearnerStorage<N>> BankSlot<N, S> {
    /// A slot around a learner.
    pub fn new(learner: Learner<N, S>, reward: RewardSource) -> Result<Self, ConfigError> {
        let reward_scale = reward.scale::<N>()?;
        Ok(BankSlot {
            learner,
            reward,
            reward_scale,
            enabled: true,
            last_delta: N::WIDE_ZERO,
        })
    }

    /// (Re)configures the slot in place for a coder of `n_state_features` state features and
    /// `n_actions` actions: weights zeroed, enabled. A slot in a large static (external RAM)
    /// never moves through the stack this way.
    pub fn configure(
        &mut self,
        config: &BankLearnerConfig,
        n_state_features: usize,
        n_actions: usize,
    ) -> Result<(), ConfigError> {
        let reward_scale = config.reward.scale::<N>()?;
        self.learner
            .configure(&config.learner, n_state_features, n_actions)?;
        self.reward_scale = reward_scale;
        self.reward = config.reward;
        self.enabled = true;
        self.last_delta = N::WIDE_ZERO;
        Ok(())
    }

    /// δ_t of the last update [`Bank::step`] made (0 before the first).
    pub fn last_delta(&self) -> N::Wide {
        self.last_delta
    }

    /// r_{t+1} = clamp((raw − min) / (max − min), 0, 1) from the raw sensor vector.
    pub fn reward(&self, sensors: &[i32]) -> Result<N::Wide, StepError> {
        let raw = *sensors
            .get(self.reward.sensor as usize)
            .ok_or(StepError::SensorIndex {
                sensor: self.reward.sensor,
                len: sensors.len(),
            })?;
        Ok(self.reward.normalize_with::<N>(raw, self.reward_scale))
    }
}

/// N learners sharing one tile coder. `Slots` is `[BankSlot; L]` on the robot
/// ([`ArrayBank`]) and a vector in the host bindings; the step is the same code.
#[derive(Clone, Debug)]
pub struct Bank<
    N: Numerics,
    S: LearnerStorage<N>,
    Slots: AsRef<[BankSlot<N, S>]> + AsMut<[BankSlot<N, S>]>,
> {
    tile_coder: TileCoder,
    slots: Slots,
    x_t: StateFeatures<MAX_TILE_ACTIVE>,
    started: bool,
    _storage: core::marker::PhantomData<(N, S)>,
}

/// A bank in static memory: `L` learners, `F` state-action features each, `T` trace entries.
pub type ArrayBank<N, const L: usize, const F: usize, const T: usize> =
    Bank<N, ArrayStorage<N, F, T>, [BankSlot<N, ArrayStorage<N, F, T>>; L]>;

/// Trace capacity of the thesis bank: γλ = 0.392 halves an entry every 0.74 steps, so an entry
/// of 1 falls below the default threshold 2⁻¹⁶ in 12 steps; 12 steps × 6 active features = 72
/// entries at most, and 128 leaves room for λ up to about 0.6.
pub const THESIS_TRACE_CAPACITY: usize = 128;
/// State-action features of the thesis layout: 3 · 2052.
pub const THESIS_FEATURES: usize = 6156;
/// Learners of the thesis experiment.
pub const THESIS_LEARNERS: usize = 8;

/// The thesis robot bank in fixed point: 8 Greedy-GQ(λ) learners over 6156 features.
pub type ThesisBank =
    ArrayBank<crate::numerics::Fixed, THESIS_LEARNERS, THESIS_FEATURES, THESIS_TRACE_CAPACITY>;

impl<N: Numerics, const L: usize, const F: usize, const T: usize> ArrayBank<N, L, F, T> {
    /// All zero and unconfigured; lives in `.bss` as a `static`. Call [`Bank::configure`].
    pub const UNCONFIGURED: Self = Bank {
        tile_coder: TileCoder::UNCONFIGURED,
        slots: [BankSlot::UNCONFIGURED; L],
        x_t: StateFeatures::EMPTY,
        started: false,
        _storage: core::marker::PhantomData,
    };

    /// Configures every learner in place (no large value on the stack).
    pub fn configure(
        &mut self,
        tile_coder: &TileCoderConfig,
        learners: &[BankLearnerConfig; L],
    ) -> Result<(), ConfigError> {
        let coder = TileCoder::new(tile_coder)?;
        let n_state = coder.n_state_features();
        let n_actions = coder.n_actions();
        for (slot, cfg) in self.slots.iter_mut().zip(learners) {
            slot.configure(cfg, n_state, n_actions)?;
        }
        self.tile_coder = coder;
        self.x_t.clear();
        self.started = false;
        Ok(())
    }
}

impl<
        N: Numerics,
        S: LearnerStorage<N>,
        Slots: AsRef<[BankSlot<N, S>]> + AsMut<[BankSlot<N, S>]>,
    > Bank<N, S, Slots>
{
    /// A bank from configured slots (the host bindings build them on the heap).
    pub fn from_slots(tile_coder: TileCoder, slots: Slots) -> Result<Self, ConfigError> {
        Self::try_from_slots(tile_coder, slots).map_err(|(e, _)| e)
    }

    /// As [`Bank::from_slots`], but a refusal hands the slots back.
    pub fn try_from_slots(
        tile_coder: TileCoder,
        slots: Slots,
    ) -> Result<Self, (ConfigError, Slots)> {
        for slot in slots.as_ref() {
            let l = &slot.learner;
            if l.n_state_features() != tile_coder.n_state_features()
                || l.n_actions() != tile_coder.n_actions()
            {
                let e = ConfigError::Storage {
                    needed: tile_coder.n_state_features() * tile_coder.n_actions(),
                    capacity: l.n_features(),
                };
                return Err((e, slots));
            }
        }
        Ok(Bank {
            tile_coder,
            slots,
            x_t: StateFeatures::EMPTY,
            started: false,
            _storage: core::marker::PhantomData,
        })
    }

    /// The slots back, to configure again (a horde whose make-up the host changes).
    pub fn into_slots(self) -> Slots {
        self.slots
    }

    /// Starts an episode at the raw sensors of s_0, with `last_action` in the features.
    pub fn start(&mut self, sensors: &[i32], last_action: usize) -> Result<(), StepError> {
        self.tile_coder
            .encode(sensors, last_action, &mut self.x_t)?;
        for slot in self.slots.as_mut() {
            slot.learner.reset_trace();
        }
        self.started = true;
        Ok(())
    }

    /// Cuts every trace (the next step starts fresh traces); weights stay.
    pub fn reset_traces(&mut self) {
        for slot in self.slots.as_mut() {
            slot.learner.reset_trace();
        }
    }

    /// True between [`Bank::start`] and a terminal step.
    pub fn is_started(&self) -> bool {
        self.started
    }

    /// One decision: `sensors_tp1` are the raw sensors of s_{t+1}, `a_t` the action taken in
    /// s_t with probability `behaviour`. Tile-codes s_{t+1} once, computes each learner's
    /// reward, updates every learner; s_{t+1} becomes the current state. After a terminal
    /// transition call [`Bank::start`] again.
    pub fn step(
        &mut self,
        sensors_tp1: &[i32],
        a_t: usize,
        behaviour: Behaviour<N>,
        terminal: bool,
    ) -> Result<(), StepError> {
        if !self.started {
            return Err(StepError::NotStarted);
        }
        // Phase 1: features of s_{t+1}, once for every learner.
        let mut x_tp1 = StateFeatures::<MAX_TILE_ACTIVE>::EMPTY;
        self.tile_coder.encode(sensors_tp1, a_t, &mut x_tp1)?;
        // Check every reward sensor before any learner moves, so a bad vector changes nothing.
        for slot in self.slots.as_ref() {
            slot.reward(sensors_tp1)?;
        }
        // The feature views, once for every learner of the coder's size.
        let n_state = self.tile_coder.n_state_features();
        self.x_t.view::<N>().check(n_state)?;
        x_tp1.view::<N>().check(n_state)?;
        // Phases 2 and 3: each learner's reward, then its update.
        for slot in self.slots.as_mut() {
            if !slot.enabled {
                continue;
            }
            let r_tp1 = slot.reward(sensors_tp1)?;
            let transition = Transition {
                x_t: self.x_t.view(),
                a_t,
                r_tp1,
                x_tp1: x_tp1.view(),
                terminal,
                behaviour,
            };
            slot.last_delta = slot.learner.update_prechecked(&transition, n_state)?;
        }
        self.x_t = x_tp1;
        if terminal {
            self.started = false;
        }
        Ok(())
    }

    /// Q(s_t, ·) of learner `i` at the current state.
    pub fn q_values(&self, i: usize) -> Result<[N::Wide; MAX_ACTIONS], StepError> {
        if !self.started {
            return Err(StepError::NotStarted);
        }
        self.slot(i)?.learner.q_values(&self.x_t.view())
    }

    fn slot(&self, i: usize) -> Result<&BankSlot<N, S>, StepError> {
        let slots = self.slots.as_ref();
        slots.get(i).ok_or(StepError::Learner {
            index: i,
            learners: slots.len(),
        })
    }

    /// A greedy action of learner `i` at the current state, ties split evenly by `tie_bits`
    /// ([`Learner::greedy_action`]).
    pub fn greedy_action(&self, i: usize, tie_bits: u32) -> Result<usize, StepError> {
        if !self.started {
            return Err(StepError::NotStarted);
        }
        self.slot(i)?
            .learner
            .greedy_action(&self.x_t.view(), tie_bits)
    }

    /// The greedy set of learner `i` at the current state ([`Learner::greedy_set`]).
    pub fn greedy_set(&self, i: usize) -> Result<u32, StepError> {
        if !self.started {
            return Err(StepError::NotStarted);
        }
        self.slot(i)?.learner.greedy_set(&self.x_t.view())
    }

    /// Q(s, ·) of learner `i` at the state of raw `sensors` with `last_action` in the
    /// features, for evaluation: the bank's current state and every trace stay as they are.
    pub fn q_values_at(
        &self,
        i: usize,
        sensors: &[i32],
        last_action: usize,
    ) -> Result<[N::Wide; MAX_ACTIONS], StepError> {
        let slot = self.slot(i)?;
        let mut x = StateFeatures::<MAX_TILE_ACTIVE>::EMPTY;
        self.tile_coder.encode(sensors, last_action, &mut x)?;
        slot.learner.q_values(&x.view())
    }

    /// A greedy action of learner `i` at the state of raw `sensors` with `last_action` in
    /// the features, ties split by `tie_bits` ([`Learner::greedy_action`]); like
    /// [`Bank::q_values_at`], it leaves the bank as it is.
    pub fn greedy_action_at(
        &self,
        i: usize,
        sensors: &[i32],
        last_action: usize,
        tie_bits: u32,
    ) -> Result<usize, StepError> {
        let slot = self.slot(i)?;
        let mut x = StateFeatures::<MAX_TILE_ACTIVE>::EMPTY;
        self.tile_coder.encode(sensors, last_action, &mut x)?;
        slot.learner.greedy_action(&x.view(), tie_bits)
    }

    /// The tile coder.
    pub fn tile_coder(&self) -> &TileCoder {
        &self.tile_coder
    }
    /// The learners.
    pub fn slots(&self) -> &[BankSlot<N, S>] {
        self.slots.as_ref()
    }
    /// The learners, for writing weights.
    pub fn slots_mut(&mut self) -> &mut [BankSlot<N, S>] {
        self.slots.as_mut()
    }
    /// The current state's active features.
    pub fn features(&self) -> &[u32] {
        self.x_t.indices()
    }
    /// FNV-1a over every learner's digest in order: equal digests mean bit-identical banks.
    pub fn digest(&self) -> u64 {
        let mut hash = crate::learner::Fnv1a::new();
        for s in self.slots.as_ref() {
            hash.write(s.learner.digest(), 8);
        }
        hash.finish()
    }

    /// Saturations summed over the learners.
    pub fn saturations(&self) -> Saturations {
        let mut total = Saturations::default();
        for s in self.slots.as_ref() {
            total.accumulate(&s.learner.saturations());
        }
        total
    }
}
