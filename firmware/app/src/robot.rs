//! The robot: the tick/decision loop of ARCHITECTURE.md ("Time model"), the modes, the step
//! log and safety, over a learner bank. It is a state machine fed with robot-bus frames and
//! host commands; it knows no chip, no clock (times come in as arguments) and no transport.

use critter_protocol::assembler::{AssemblyError, Sample, SampleAssembler};
use critter_protocol::bus::{
    BusFrame, MOTOR_COUNT, TICK_FLAG_LOCKSTEP, WHEEL_COMMAND_LIMIT, WHEEL_FLAG_BRAKE,
    WHEEL_FLAG_SAFETY_STOP,
};
use critter_protocol::messages::{Argument, BUS_SILENCE_MS_RANGE, SAFETY_TIMEOUT_MS_RANGE};
use critter_protocol::sensors::SENSOR_COUNT;

use crate::bank::{BankError, LearnerBank, MAX_ACTIONS};
use crate::behaviour::{BehaviourPolicy, PROB_ONE_Q15};
use crate::calibration::{Calibration, SensorRanges};
use crate::safety::{Safety, SafetyConfig};
use crate::step_log::{StepLog, FLAG_EPISODE_START, FLAG_EVALUATING, FLAG_FAULTED, FLAG_LEARNED};
use crate::TICKS_PER_DECISION;

/// The discrete actions: wheel commands for the three omni wheels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ActionSet {
    count: u8,
    wheels: [[i8; MOTOR_COUNT]; MAX_ACTIONS],
}

impl ActionSet {
    /// The thesis's actions (§5.2.2, §5.2.4): STOP, SPIN LEFT (counter-clockwise: every wheel
    /// forward) and SPIN RIGHT, at wheel speed `speed`.
    pub const fn spin(speed: i8) -> Self {
        let s = if speed > WHEEL_COMMAND_LIMIT {
            WHEEL_COMMAND_LIMIT
        } else if speed < 0 {
            0
        } else {
            speed
        };
        let mut wheels = [[0; MOTOR_COUNT]; MAX_ACTIONS];
        wheels[1] = [s; MOTOR_COUNT];
        wheels[2] = [-s; MOTOR_COUNT];
        Self { count: 3, wheels }
    }

    /// An action set from explicit wheel commands, at most `MAX_ACTIONS`, each in [-25, 25].
    pub fn new(actions: &[[i8; MOTOR_COUNT]]) -> Result<Self, CommandError> {
        if actions.is_empty() || actions.len() > MAX_ACTIONS {
            return Err(CommandError::OutOfBudget(Argument::Action));
        }
        let mut wheels = [[0; MOTOR_COUNT]; MAX_ACTIONS];
        for (slot, a) in wheels.iter_mut().zip(actions) {
            if a.iter()
                .any(|c| c.unsigned_abs() > WHEEL_COMMAND_LIMIT as u8)
            {
                return Err(CommandError::InvalidArgument(Argument::WheelCommand));
            }
            *slot = *a;
        }
        Ok(Self {
            count: actions.len() as u8,
            wheels,
        })
    }

    pub fn count(&self) -> u8 {
        self.count
    }

    pub fn wheels(&self, a: u8) -> [i8; MOTOR_COUNT] {
        self.wheels[usize::from(a.min(self.count - 1))]
    }

    /// The action that commands all wheels to 0, if the set has one (the stop of a fault).
    pub fn stop_action(&self) -> Option<u8> {
        (0..self.count).find(|&a| self.wheels(a) == [0; MOTOR_COUNT])
    }

    /// The order calibration runs the actions in (thesis §5.2.8: "the robot would spin one
    /// way more than a full revolution, stop, and spin back the other way"): the first action
    /// that moves, then the stop, then the others in index order, so that the robot ends near
    /// where it started. A set without a stop runs in index order. For the thesis's set that
    /// is LEFT, STOP, RIGHT.
    pub fn calibration_order(&self) -> ([u8; MAX_ACTIONS], u8) {
        let mut order = [0u8; MAX_ACTIONS];
        let mut n = 0;
        let stop = self.stop_action();
        let moving = (0..self.count).filter(|&a| Some(a) != stop);
        let mut moving = moving.peekable();
        if let Some(first) = moving.next() {
            order[n] = first;
            n += 1;
        }
        if let Some(stop) = stop {
            order[n] = stop;
            n += 1;
        }
        for a in moving {
            order[n] = a;
            n += 1;
        }
        (order, n as u8)
    }
}

/// The robot's operating mode (what it does; the data each mode needs lives with it, in
/// the robot's private `Activity`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Wheels stopped, nothing learned.
    Idle,
    /// Running each action in turn and recording sensor ranges (§5.2.8).
    Calibrating,
    /// The behaviour policy acts and every learner updates.
    Learning,
    /// The greedy policy of one learner acts, learning off, for a set number of steps.
    Evaluating,
}

/// What the robot is doing, with the data each mode needs (and only that mode).
#[derive(Clone, Debug)]
enum Activity {
    /// Wheels at the host's manual commands (ControlDrops), or braked after a Stop command
    /// until the next mode command.
    Idle {
        manual_wheels: Option<[i8; MOTOR_COUNT]>,
        braked: bool,
    },
    Calibrating(Calibration),
    /// With `left`, this many learning updates until Idle (`Mode::LearnFor`).
    Learning {
        left: Option<u32>,
    },
    Evaluating(Evaluation),
}

impl Activity {
    const IDLE: Self = Self::Idle {
        manual_wheels: None,
        braked: false,
    };

    fn mode(&self) -> Mode {
        match self {
            Self::Idle { .. } => Mode::Idle,
            Self::Calibrating(_) => Mode::Calibrating,
            Self::Learning { .. } => Mode::Learning,
            Self::Evaluating(_) => Mode::Evaluating,
        }
    }
}

/// Why a command was refused (a Nack's reason), with what the Nack names.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CommandError {
    /// The command cannot run in this mode (most need Idle: stop the robot, then retry).
    Busy(Mode),
    /// This argument is out of its range or names nothing.
    InvalidArgument(Argument),
    /// This argument exceeds what the firmware was compiled for (learners, actions).
    OutOfBudget(Argument),
    /// The robot is in a fault state: these [`crate::safety`] flags are active; clear their
    /// cause (host keep-alive, motors, bus) first.
    Faulted(u16),
    /// This firmware has nothing to set by this command (a horde parameter on the fixed
    /// thesis bank).
    Unsupported,
}

/// The running or last finished evaluation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Evaluation {
    pub learner: u8,
    pub steps: u32,
    pub steps_done: u32,
    /// Sum of the learner's normalized reward over the steps, Q16 (65536 = 1.0).
    pub reward_sum_q16: u64,
    pub finished: bool,
}

/// Settings of the robot that are not the bank's.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RobotConfig {
    /// Seed of the behaviour policy's generator.
    pub seed: u64,
    /// Repeat bias of the behaviour policy, Q15 (16384 = the thesis's 50%).
    pub repeat_bias_q15: u32,
    /// Ticks each action runs during calibration (500 = 5 s, §5.2.8).
    pub calibration_ticks_per_action: u32,
    pub safety: SafetyConfig,
}

impl Default for RobotConfig {
    fn default() -> Self {
        Self {
            seed: 0x00C0_FFEE,
            repeat_bias_q15: PROB_ONE_Q15 / 2,
            calibration_ticks_per_action: 500,
            safety: SafetyConfig::default(),
        }
    }
}

/// A bank's refusal as the robot's.
fn bank_refusal(e: BankError) -> CommandError {
    match e {
        BankError::Invalid(argument) => CommandError::InvalidArgument(argument),
        BankError::OutOfBudget(argument) => CommandError::OutOfBudget(argument),
        BankError::Unsupported => CommandError::Unsupported,
    }
}

/// What the robot answers to one TickMarker.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TickOutput {
    /// The sample counter of the TickMarker: the WheelCommands' TickEcho.
    pub tick: u32,
    pub wheels: [i8; MOTOR_COUNT],
    /// WheelCommand flags (brake and safety stop while faulted).
    pub flags: u8,
    /// This tick was a decision.
    pub decision: bool,
}

/// What the robot is doing now, taken once per tick (or per telemetry period while the bus is
/// silent) and cheap to take: copies of state the robot and the bank keep current, no pass
/// over the weights. All a StateDrop carries.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Snapshot {
    /// The sample counter of the last TickMarker.
    pub tick: u32,
    pub sensors: [i16; SENSOR_COUNT],
    pub wheels: [i8; MOTOR_COUNT],
    /// The action running (none in Idle).
    pub action: Option<u8>,
    pub mode: Mode,
    /// A Stop command holds the brakes.
    pub stopped: bool,
    /// The active [`crate::safety`] flags.
    pub safety_flags: u16,
    /// Saturations of every learner so far ([`LearnerBank::saturations`]).
    pub saturations: u64,
    /// Step-log chunks overwritten before a host pulled them.
    pub log_overwritten_chunks: u32,
}

/// Counters of robot-bus input.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BusCounters {
    pub ticks: u32,
    pub complete_samples: u32,
    pub decisions: u32,
    pub assembly_errors: u32,
    /// Frames that did not decode (unknown id, wrong length, remote or extended).
    pub frames_rejected: u32,
    /// SLCAN lines refused (malformed, unknown command, a frame before the channel opened).
    pub lines_refused: u32,
    pub bank_config_errors: u32,
}

/// The robot application.
pub struct Robot<'a, B: LearnerBank> {
    pub bank: B,
    pub log: StepLog<'a>,
    pub safety: Safety,
    config: RobotConfig,
    actions: ActionSet,
    behaviour: BehaviourPolicy,
    ranges: SensorRanges,
    ranges_from_calibration: bool,
    activity: Activity,
    /// The last evaluation that ended (finished or stopped), for Status.
    last_evaluation: Option<Evaluation>,
    assembler: SampleAssembler,
    counters: BusCounters,
    last_sample: [i16; SENSOR_COUNT],
    last_tick: u32,
    last_tick_ms: u64,
    wheels: [i8; MOTOR_COUNT],
    /// The action commanded over the current decision period: the "last action" feature.
    a_prev: Option<u8>,
    /// Whether the bank holds an x_t from the previous decision of this episode.
    episode_running: bool,
    /// mu(a_prev | ...) of the behaviour policy, for the next update's rho.
    last_mu_q15: u16,
    ticks_since_decision: u32,
    log_epoch: u16,
    /// The behaviour policy always takes this action (BehaviourPolicy::Fixed).
    fixed_action: Option<u8>,
    /// The last TickMarker said its sender runs in lockstep ([`TICK_FLAG_LOCKSTEP`]).
    peer_lockstep: bool,
}

impl<'a, B: LearnerBank> Robot<'a, B> {
    /// A robot in Idle over `bank`, with its step log in `log_memory`.
    pub fn new(bank: B, log_memory: &'a mut [u8], config: RobotConfig, now_ms: u64) -> Self {
        let log = StepLog::new(log_memory);
        let mut safety = Safety::new(config.safety);
        safety.reset_host_timer(now_ms);
        Self {
            bank,
            log,
            safety,
            config,
            actions: ActionSet::spin(10),
            behaviour: BehaviourPolicy::new(config.seed, config.repeat_bias_q15),
            ranges: SensorRanges::FULL,
            ranges_from_calibration: false,
            activity: Activity::IDLE,
            last_evaluation: None,
            assembler: SampleAssembler::new(),
            counters: BusCounters::default(),
            last_sample: [0; SENSOR_COUNT],
            last_tick: 0,
            last_tick_ms: now_ms,
            wheels: [0; MOTOR_COUNT],
            a_prev: None,
            episode_running: false,
            last_mu_q15: PROB_ONE_Q15 as u16,
            ticks_since_decision: 0,
            log_epoch: 0,
            fixed_action: None,
            peer_lockstep: false,
        }
    }

    pub fn mode(&self) -> Mode {
        self.activity.mode()
    }
    pub fn config(&self) -> &RobotConfig {
        &self.config
    }
    pub fn ranges(&self) -> &SensorRanges {
        &self.ranges
    }
    pub fn ranges_from_calibration(&self) -> bool {
        self.ranges_from_calibration
    }
    pub fn actions(&self) -> &ActionSet {
        &self.actions
    }
    /// The running evaluation, or else the last one that ended.
    pub fn evaluation(&self) -> Option<Evaluation> {
        match &self.activity {
            Activity::Evaluating(e) => Some(*e),
            _ => self.last_evaluation,
        }
    }
    pub fn calibration_progress(&self) -> Option<(u32, u32)> {
        match &self.activity {
            Activity::Calibrating(c) => Some((c.ticks_done(), c.total_ticks())),
            _ => None,
        }
    }
    pub fn counters(&self) -> BusCounters {
        self.counters
    }
    pub fn last_sample(&self) -> &[i16; SENSOR_COUNT] {
        &self.last_sample
    }
    pub fn last_tick(&self) -> u32 {
        self.last_tick
    }
    /// Board time of the last TickMarker.
    pub fn last_tick_ms(&self) -> u64 {
        self.last_tick_ms
    }
    pub fn wheels(&self) -> [i8; MOTOR_COUNT] {
        self.wheels
    }
    pub fn last_action(&self) -> Option<u8> {
        self.a_prev
    }

    /// The robot now, for telemetry.
    pub fn snapshot(&self) -> Snapshot {
        Snapshot {
            tick: self.last_tick,
            sensors: self.last_sample,
            wheels: self.wheels,
            action: match self.activity {
                Activity::Idle { .. } => None,
                _ => self.a_prev,
            },
            mode: self.mode(),
            stopped: self.is_stopped(),
            safety_flags: self.safety.flags(),
            saturations: self.bank.saturations(),
            log_overwritten_chunks: self.log.info().overwritten_chunks,
        }
    }

    // ------------------------------------------------------------------ robot bus

    /// One robot-bus frame; a TickMarker yields the three wheel commands to send.
    pub fn on_bus_frame(&mut self, frame: &BusFrame, now_ms: u64) -> Option<TickOutput> {
        match frame {
            BusFrame::MotorStatus(status) => {
                // It belongs to the tick whose TickMarker comes next.
                self.safety.on_motor_status(
                    usize::from(status.motor),
                    self.counters.ticks.wrapping_add(1),
                    status.faults,
                );
                None
            }
            BusFrame::SensorSample(_) => {
                if self.assembler.push(frame).is_err() {
                    self.counters.assembly_errors = self.counters.assembly_errors.wrapping_add(1);
                }
                None
            }
            BusFrame::TickMarker(marker) => {
                self.peer_lockstep = marker.flags & TICK_FLAG_LOCKSTEP != 0;
                let result = self.assembler.push_marker(marker);
                Some(self.on_tick(marker.sample_counter, result, now_ms))
            }
            // Another node's wheel commands are not ours to act on.
            BusFrame::WheelCommand(_) => None,
        }
    }

    /// A robot-bus frame that did not decode (unknown id, wrong length): counted.
    pub fn on_bad_bus_frame(&mut self) {
        self.counters.frames_rejected = self.counters.frames_rejected.wrapping_add(1);
    }

    /// A bus line the SLCAN device refused (answered with the bell): counted.
    pub fn on_refused_bus_line(&mut self) {
        self.counters.lines_refused = self.counters.lines_refused.wrapping_add(1);
    }

    /// The checks that run on the robot's own clock rather than on ticks, for a board to call
    /// on every pass of its main loop: host-link silence (also checked on ticks), and a robot bus silent (no TickMarker) for longer than
    /// `bus_silence_ms` is flagged. After a tick from a peer that does not run in lockstep
    /// this is a stop: the episode ends (its transition chain is broken), no decision is made
    /// until the bus returns, and the first tick after it is answered with a braked safety
    /// stop. A lockstep peer holds its world while it is silent, and before the first tick
    /// no wheel was ever commanded: then the silence is only flagged.
    pub fn on_clock(&mut self, now_ms: u64) {
        // A host gone quiet is seen even when no tick comes.
        self.safety.check_host(now_ms);
        let silent_ms = now_ms.saturating_sub(self.last_tick_ms);
        if silent_ms <= u64::from(self.config.safety.bus_silence_ms) {
            return;
        }
        if self.peer_lockstep || self.counters.ticks == 0 {
            self.safety.on_bus_silence(false);
        } else if self.safety.on_bus_silence(true) {
            self.episode_running = false;
            self.wheels = [0; MOTOR_COUNT];
        }
    }

    fn on_tick(
        &mut self,
        tick: u32,
        sample: Result<Sample, AssemblyError>,
        now_ms: u64,
    ) -> TickOutput {
        // A sample counter that does not move forward is a new robot-bus peer: a restarted
        // simulator counts again from its tick 0, in a world the running episode never saw.
        // Its transition chain is broken, so the episode ends and the next learning decision
        // starts a new one (flagged episode start in the step log: the gap's mark).
        if self.counters.ticks > 0 && (tick.wrapping_sub(self.last_tick) as i32) <= 0 {
            self.episode_running = false;
        }
        self.counters.ticks = self.counters.ticks.wrapping_add(1);
        self.last_tick = tick;
        self.last_tick_ms = now_ms;
        let complete = sample.is_ok();
        self.safety.on_tick(self.counters.ticks, now_ms, complete);
        let mut decision = false;
        match sample {
            Ok(sample) => {
                self.counters.complete_samples = self.counters.complete_samples.wrapping_add(1);
                self.last_sample = sample.sensors;
                decision = self.on_sample(tick);
            }
            Err(_) => {
                self.counters.assembly_errors = self.counters.assembly_errors.wrapping_add(1);
            }
        }
        let faulted = self.safety.is_faulted();
        let stopped = self.is_stopped();
        if let Activity::Idle { manual_wheels, .. } = &mut self.activity {
            if faulted {
                // A fault ends the manual drive: the host must command again.
                *manual_wheels = None;
            }
            self.wheels = manual_wheels.unwrap_or([0; MOTOR_COUNT]);
        }
        if faulted || stopped {
            self.wheels = [0; MOTOR_COUNT];
        }
        // This tick, the bus's return after a silence, was answered with the stop above.
        self.safety.on_bus_return();
        TickOutput {
            tick,
            wheels: self.wheels,
            flags: if faulted {
                WHEEL_FLAG_BRAKE | WHEEL_FLAG_SAFETY_STOP
            } else if stopped {
                WHEEL_FLAG_BRAKE
            } else {
                0
            },
            decision,
        }
    }

    /// A complete sample; returns whether it was a decision.
    fn on_sample(&mut self, tick: u32) -> bool {
        let faulted = self.safety.is_faulted();
        if let Activity::Calibrating(_) = self.activity {
            if !faulted {
                self.calibration_tick();
            }
            return false;
        }
        self.ticks_since_decision += 1;
        if self.ticks_since_decision < TICKS_PER_DECISION {
            return false;
        }
        self.ticks_since_decision = 0;
        self.counters.decisions = self.counters.decisions.wrapping_add(1);
        match self.mode() {
            Mode::Learning | Mode::Evaluating if faulted => self.fault_decision(tick),
            Mode::Learning => {
                // The decision updates the learners when an episode is running.
                let learns = self.episode_running;
                self.learning_decision(tick);
                if learns {
                    self.count_learning_budget();
                }
            }
            Mode::Evaluating => self.evaluation_decision(tick),
            Mode::Idle | Mode::Calibrating => {}
        }
        true
    }

    fn calibration_tick(&mut self) {
        let Activity::Calibrating(cal) = &mut self.activity else {
            return;
        };
        match cal.on_sample(&self.last_sample) {
            Some(ranges) => {
                self.activity = Activity::IDLE;
                self.wheels = [0; MOTOR_COUNT];
                self.a_prev = None;
                // A bank that refuses the measured ranges keeps the old ones (counted).
                self.apply_ranges(ranges, true);
            }
            None => {
                let a = cal.action();
                self.wheels = self.actions.wheels(a);
                self.a_prev = Some(a);
            }
        }
    }

    fn a_prev_feature(&self) -> u8 {
        self.a_prev.or(self.actions.stop_action()).unwrap_or(0)
    }

    fn log_decision(&mut self, tick: u32, a_t: u8, flags: u8, mu_q15: u32) {
        // Every raw sensor is logged, so any demon can be learned offline from the log.
        // The last-action feature rides in the flags' high nibble (actions < 16).
        let flags = flags | (self.a_prev_feature() << 4);
        self.log.append(
            tick,
            a_t,
            flags,
            mu_q15.min(u32::from(u16::MAX)) as u16,
            &self.last_sample,
        );
    }

    fn learning_decision(&mut self, tick: u32) {
        let sensors = self.last_sample;
        let flags = if self.episode_running {
            let a_t = self.a_prev_feature();
            self.bank.learn(a_t, self.last_mu_q15, &sensors);
            FLAG_LEARNED
        } else {
            let a_prev = self.a_prev_feature();
            self.bank.start_episode(&sensors, a_prev);
            self.episode_running = true;
            FLAG_EPISODE_START
        };
        let (a_t, mu_q15) = match self.fixed_action {
            Some(a) => (a, PROB_ONE_Q15),
            None => self.behaviour.sample(self.a_prev, self.actions.count()),
        };
        self.log_decision(tick, a_t, flags, mu_q15);
        self.last_mu_q15 = mu_q15.min(u32::from(u16::MAX)) as u16;
        self.a_prev = Some(a_t);
        self.wheels = self.actions.wheels(a_t);
    }

    fn evaluation_decision(&mut self, tick: u32) {
        let sensors = self.last_sample;
        let Activity::Evaluating(mut eval) = self.activity else {
            return;
        };
        let k = usize::from(eval.learner);
        if eval.steps_done > 0 {
            eval.reward_sum_q16 += u64::from(self.bank.reward_q16(k, &sensors));
        }
        if eval.steps_done >= eval.steps {
            self.activity = Activity::Evaluating(eval);
            self.enter_idle();
            return;
        }
        let a_prev = self.a_prev_feature();
        self.bank.observe(&sensors, a_prev);
        // Greedy ties split evenly (thesis §3.2), by bits that every copy of the run shares:
        // the behaviour seed, the learner and this decision's tick (replays, boards in lockstep).
        let tie_bits = critter_learn::tie_bits(self.config.seed, k as u64, u64::from(tick));
        let a_t = self.bank.greedy_action(k, tie_bits);
        self.log_decision(tick, a_t, FLAG_EVALUATING, PROB_ONE_Q15);
        eval.steps_done += 1;
        self.activity = Activity::Evaluating(eval);
        self.a_prev = Some(a_t);
        self.wheels = self.actions.wheels(a_t);
    }

    fn fault_decision(&mut self, tick: u32) {
        // Learning pauses; the episode ends, since the stop breaks the transition chain.
        self.episode_running = false;
        self.a_prev = self.actions.stop_action();
        let a = self.a_prev_feature();
        self.log_decision(tick, a, FLAG_FAULTED, 0);
    }

    // ------------------------------------------------------------------ host side

    /// An authenticated host-link message arrived (it passed the verifier with a valid tag):
    /// the silence timer restarts.
    pub fn on_authenticated_frame(&mut self, now_ms: u64) {
        self.safety.on_host_frame(now_ms);
    }

    /// An invalid or unauthenticated command: the wheels stop until a valid one arrives.
    pub fn on_bad_command(&mut self) {
        self.safety.on_bad_command();
        self.wheels = [0; MOTOR_COUNT];
        self.episode_running = false;
    }

    /// A valid authenticated command arrived.
    pub fn on_valid_command(&mut self) {
        self.safety.on_valid_command();
    }

    /// The next activity; an evaluation that it ends is kept, finished, for Status.
    fn set_activity(&mut self, next: Activity) {
        if let Activity::Evaluating(mut e) = self.activity {
            e.finished = true;
            self.last_evaluation = Some(e);
        }
        self.activity = next;
    }

    fn enter_idle(&mut self) {
        self.set_activity(Activity::IDLE);
        self.wheels = [0; MOTOR_COUNT];
        self.a_prev = None;
        self.episode_running = false;
        self.log.close_open_chunk();
    }

    /// Back to Idle from any mode, wheels stopped.
    pub fn idle(&mut self) {
        self.enter_idle();
    }

    /// Brake now: Idle, wheels braked until the next mode command.
    pub fn stop(&mut self) {
        self.enter_idle();
        self.activity = Activity::Idle {
            manual_wheels: None,
            braked: true,
        };
    }

    /// Whether a Stop command holds the brakes.
    pub fn is_stopped(&self) -> bool {
        matches!(self.activity, Activity::Idle { braked: true, .. })
    }

    /// Wheel commands from a host ControlDrop (Idle only; each in [-25, 25]).
    pub fn control_wheels(&mut self, wheels: [i8; MOTOR_COUNT]) -> Result<(), CommandError> {
        if wheels
            .iter()
            .any(|c| c.unsigned_abs() > WHEEL_COMMAND_LIMIT as u8)
        {
            return Err(CommandError::InvalidArgument(Argument::WheelCommand));
        }
        self.require_not_faulted()?;
        self.require_idle()?;
        self.activity = Activity::Idle {
            manual_wheels: Some(wheels),
            braked: false,
        };
        Ok(())
    }

    /// A discrete action from a host ControlDrop (Idle only).
    pub fn control_action(&mut self, a: u8) -> Result<(), CommandError> {
        if a >= self.actions.count() {
            return Err(CommandError::InvalidArgument(Argument::Action));
        }
        self.control_wheels(self.actions.wheels(a))
    }

    /// The behaviour policy always takes `action` (mu = 1), or `None` for the biased
    /// equal-random policy.
    pub fn set_fixed_behaviour(&mut self, action: Option<u8>) -> Result<(), CommandError> {
        self.require_idle()?;
        if action.is_some_and(|a| a >= self.actions.count()) {
            return Err(CommandError::InvalidArgument(Argument::Action));
        }
        self.fixed_action = action;
        Ok(())
    }

    pub fn fixed_behaviour(&self) -> Option<u8> {
        self.fixed_action
    }

    /// New parameters for learner `k` (Idle only): zeroes the weights, starts a log epoch.
    pub fn set_learner_params(
        &mut self,
        k: usize,
        params: crate::bank::LearnerParams,
    ) -> Result<(), CommandError> {
        self.require_idle()?;
        if k >= self.bank.learners() {
            return Err(CommandError::OutOfBudget(Argument::Learner));
        }
        self.bank
            .set_learner_params(k, params)
            .map_err(bank_refusal)?;
        self.new_log_epoch();
        Ok(())
    }

    /// A new make-up of the horde (Idle only): zeroes the weights, starts a log epoch.
    pub fn set_horde_shape(
        &mut self,
        control: usize,
        prediction: usize,
    ) -> Result<(), CommandError> {
        self.require_idle()?;
        self.bank
            .set_horde_shape(control, prediction)
            .map_err(bank_refusal)?;
        self.new_log_epoch();
        Ok(())
    }

    /// Demon `k`'s configuration (Idle only): zeroes the weights, starts a log epoch.
    pub fn set_demon(
        &mut self,
        k: usize,
        config: critter_protocol::messages::DemonConfig,
    ) -> Result<(), CommandError> {
        self.require_idle()?;
        self.bank.set_demon(k, config).map_err(bank_refusal)?;
        self.new_log_epoch();
        Ok(())
    }

    /// Writes weights (Idle only).
    pub fn write_weights(
        &mut self,
        k: usize,
        offset: usize,
        values: &[i32],
    ) -> Result<(), CommandError> {
        self.require_idle()?;
        if k >= self.bank.learners() {
            return Err(CommandError::InvalidArgument(Argument::Learner));
        }
        if offset.saturating_add(values.len()) > self.bank.learner_weights_len(k) {
            return Err(CommandError::InvalidArgument(Argument::WeightsRange));
        }
        self.bank.write_weights(k, offset, values);
        Ok(())
    }

    /// Starts calibration: each action for `calibration_ticks_per_action` ticks.
    pub fn start_calibration(&mut self) -> Result<(), CommandError> {
        self.require_idle()?;
        self.require_not_faulted()?;
        let (order, n) = self.actions.calibration_order();
        self.set_activity(Activity::Calibrating(Calibration::new(
            &order[..usize::from(n)],
            self.config.calibration_ticks_per_action,
        )));
        Ok(())
    }

    /// Starts learning under the behaviour policy; an episode starts at the next decision.
    pub fn start_learning(&mut self) -> Result<(), CommandError> {
        self.begin_learning(None)
    }

    /// Learning for exactly `decisions` learning updates, then Idle with the wheels stopped
    /// (the update that makes `decisions` is the last: its action is never driven).
    pub fn start_learning_for(&mut self, decisions: u32) -> Result<(), CommandError> {
        if decisions == 0 {
            return Err(CommandError::InvalidArgument(Argument::Steps));
        }
        self.begin_learning(Some(decisions))
    }

    fn count_learning_budget(&mut self) {
        if let Activity::Learning { left: Some(left) } = &mut self.activity {
            *left = left.saturating_sub(1);
            if *left == 0 {
                self.enter_idle();
            }
        }
    }

    fn begin_learning(&mut self, left: Option<u32>) -> Result<(), CommandError> {
        self.require_not_faulted()?;
        if self.mode() == Mode::Calibrating {
            return Err(CommandError::Busy(Mode::Calibrating));
        }
        if self.mode() != Mode::Learning {
            self.episode_running = false;
            self.ticks_since_decision = 0;
        }
        self.set_activity(Activity::Learning { left });
        Ok(())
    }

    /// Starts evaluating learner `k`'s greedy policy for `steps` decisions, learning off.
    pub fn start_evaluation(&mut self, k: usize, steps: u32) -> Result<(), CommandError> {
        self.require_not_faulted()?;
        if self.mode() == Mode::Calibrating {
            return Err(CommandError::Busy(Mode::Calibrating));
        }
        if k >= self.bank.learners() || !self.bank.controls(k) {
            return Err(CommandError::InvalidArgument(Argument::Learner));
        }
        if steps == 0 {
            return Err(CommandError::InvalidArgument(Argument::Steps));
        }
        self.log.close_open_chunk();
        self.episode_running = false;
        self.ticks_since_decision = 0;
        self.set_activity(Activity::Evaluating(Evaluation {
            learner: k as u8,
            steps,
            steps_done: 0,
            reward_sum_q16: 0,
            finished: false,
        }));
        Ok(())
    }

    /// Host-uploaded ranges instead of a calibration run.
    pub fn set_ranges(&mut self, ranges: SensorRanges) -> Result<(), CommandError> {
        self.require_idle()?;
        if !ranges.is_valid() || !self.apply_ranges(ranges, false) {
            return Err(CommandError::InvalidArgument(Argument::CalibrationRange));
        }
        Ok(())
    }

    fn apply_ranges(&mut self, ranges: SensorRanges, from_calibration: bool) -> bool {
        if self.bank.apply_ranges(&ranges).is_err() {
            self.counters.bank_config_errors = self.counters.bank_config_errors.wrapping_add(1);
            return false;
        }
        self.ranges = ranges;
        self.ranges_from_calibration = from_calibration;
        self.new_log_epoch();
        true
    }

    /// Starts a new step-log epoch: the log's records are only valid under one bank config
    /// and one set of ranges, so a change of either empties it.
    pub fn new_log_epoch(&mut self) {
        self.log_epoch = self.log_epoch.wrapping_add(1);
        self.log.start_epoch(self.log_epoch);
        self.episode_running = false;
    }

    /// A new action set (Idle only); the bank's action count must match.
    pub fn set_actions(&mut self, actions: ActionSet) -> Result<(), CommandError> {
        self.require_idle()?;
        if usize::from(actions.count()) != self.bank.actions() {
            return Err(CommandError::OutOfBudget(Argument::Action));
        }
        self.actions = actions;
        self.new_log_epoch();
        Ok(())
    }

    /// New behaviour settings (Idle only).
    pub fn set_behaviour(&mut self, seed: u64, repeat_bias_q15: u32) -> Result<(), CommandError> {
        self.require_idle()?;
        if repeat_bias_q15 > PROB_ONE_Q15 {
            return Err(CommandError::InvalidArgument(Argument::RepeatBias));
        }
        self.config.seed = seed;
        self.config.repeat_bias_q15 = repeat_bias_q15;
        self.behaviour = BehaviourPolicy::new(seed, repeat_bias_q15);
        Ok(())
    }

    /// The host-link silence that stops the wheels (Idle only, within
    /// [`SAFETY_TIMEOUT_MS_RANGE`]: 0 would disable the stop).
    pub fn set_host_timeout(&mut self, ms: u16) -> Result<(), CommandError> {
        if !SAFETY_TIMEOUT_MS_RANGE.contains(&ms) {
            return Err(CommandError::InvalidArgument(Argument::SafetyTimeout));
        }
        self.require_idle()?;
        self.config.safety.host_timeout_ms = u32::from(ms);
        self.safety.config = self.config.safety;
        Ok(())
    }

    /// The robot-bus silence that is flagged and stops (Idle only, within
    /// [`BUS_SILENCE_MS_RANGE`]).
    pub fn set_bus_silence(&mut self, ms: u16) -> Result<(), CommandError> {
        if !BUS_SILENCE_MS_RANGE.contains(&ms) {
            return Err(CommandError::InvalidArgument(Argument::BusSilence));
        }
        self.require_idle()?;
        self.config.safety.bus_silence_ms = u32::from(ms);
        self.safety.config = self.config.safety;
        Ok(())
    }

    /// Whether the robot is Idle (the bank may be reconfigured).
    pub fn require_idle(&self) -> Result<(), CommandError> {
        match self.mode() {
            Mode::Idle => Ok(()),
            busy => Err(CommandError::Busy(busy)),
        }
    }

    fn require_not_faulted(&self) -> Result<(), CommandError> {
        if self.safety.is_faulted() {
            Err(CommandError::Faulted(self.safety.flags()))
        } else {
            Ok(())
        }
    }
}
