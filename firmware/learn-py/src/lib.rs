//! Python module `critter_learn`: bindings of `critter-learn`, the learner code the firmware
//! runs. Only the storage differs (vectors here, static arrays on the robot); every update goes
//! through the same `Learner::update` and `Bank::step`.
use critter_learn::bank::{BankSlot, THESIS_FEATURES, THESIS_LEARNERS, THESIS_TRACE_CAPACITY};
use critter_learn::learner::LearnerParts;
use critter_learn::numerics::{THETA_FRAC, TRACE_FRAC, WIDE_FRAC, W_FRAC};
use critter_learn::synthetic::{SyntheticThesisStream, SYNTHETIC_SENSORS};
use critter_learn::tile_coder::{MAX_INPUTS, MAX_TILE_ACTIVE};
use critter_learn::{
    Bank, BankLearnerConfig, Behaviour, BehaviourMode, FeatureView, Fixed, Learner, LearnerConfig,
    LearnerKind, LearnerStorage, Numerics, RewardSource, Saturations, StateFeatures, TargetPolicy,
    ThesisBank, TileCoder, TileCoderConfig, TileInput, TraceEntry, TraceKind, Transition, F64,
    MAX_ACTIONS,
};
use numpy::ndarray::Array2;
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyMemoryError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// Heap storage for a learner on the host.
#[derive(Clone, Debug)]
struct VecStorage<N: Numerics> {
    theta: Vec<N::Theta>,
    w: Vec<N::W>,
    trace: Vec<TraceEntry<N>>,
}

impl<N: Numerics> VecStorage<N> {
    /// θ and w of `n_features` entries and `trace_capacity` trace slots, or a MemoryError
    /// naming the size when the allocation is refused (a size from Python must not abort the
    /// interpreter).
    fn new(n_features: usize, trace_capacity: usize) -> PyResult<Self> {
        Ok(VecStorage {
            theta: filled(n_features, N::THETA_ZERO, "θ")?,
            w: filled(n_features, N::W_ZERO, "w")?,
            trace: filled(trace_capacity, TraceEntry::EMPTY, "the trace")?,
        })
    }

    /// The storage of a learner of `config` over `n_state` state features and `n_actions`
    /// actions, the configuration checked first, so that a bad parameter is named before any
    /// memory is taken for it.
    fn for_learner(
        config: &LearnerConfig,
        n_state: usize,
        n_actions: usize,
        trace_capacity: usize,
    ) -> PyResult<Self> {
        if n_state == 0 {
            return Err(PyValueError::new_err(
                "n_state_features = 0; a learner needs at least one state feature",
            ));
        }
        let n = config.check(n_state, n_actions).map_err(|e| match e {
            critter_learn::ConfigError::Storage { .. } => PyValueError::new_err(format!(
                "{n_state} state features × {n_actions} actions is more than 2³² − 1 \
                 state-action features; use fewer features"
            )),
            other => value_error(other),
        })?;
        Self::new(n, trace_capacity)
    }
}

/// A vector of `n` copies of `value`, or a MemoryError naming what could not be allocated.
fn filled<T: Clone>(n: usize, value: T, what: &str) -> PyResult<Vec<T>> {
    let mut out = Vec::new();
    out.try_reserve_exact(n).map_err(|_| {
        PyMemoryError::new_err(format!(
            "{what} of {n} entries ({} bytes) cannot be allocated; use fewer features or a \
             smaller trace_capacity",
            n.saturating_mul(core::mem::size_of::<T>())
        ))
    })?;
    out.resize(n, value);
    Ok(out)
}

impl<N: Numerics> LearnerStorage<N> for VecStorage<N> {
    fn parts_mut(&mut self) -> LearnerParts<'_, N> {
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

type HostLearner<N> = Learner<N, VecStorage<N>>;
type HostBank<N> = Bank<N, VecStorage<N>, Vec<BankSlot<N, VecStorage<N>>>>;

/// A learner or a bank in one of the two scalar types, chosen when it is built.
pub(crate) enum ByScalar<F, X> {
    F64(F),
    Fixed(X),
}

type AnyLearner = ByScalar<HostLearner<F64>, HostLearner<Fixed>>;
type AnyBank = ByScalar<HostBank<F64>, HostBank<Fixed>>;

/// Runs `$body` with `$v` bound to the learner or bank inside and `$N` to its scalar type.
macro_rules! with_scalar {
    ($any:expr, $v:ident, $N:ident => $body:expr) => {
        match $any {
            ByScalar::F64($v) => {
                #[allow(unused)]
                type $N = F64;
                $body
            }
            ByScalar::Fixed($v) => {
                #[allow(unused)]
                type $N = Fixed;
                $body
            }
        }
    };
}

mod bank;
mod conversion;
mod learner;
mod study;
mod tile_coder;

use bank::*;
use conversion::*;
use learner::*;
use tile_coder::*;

#[pyfunction]
#[pyo3(name = "tie_bits")]
/// 32 uniform bits for breaking a greedy tie, a pure function of (seed, stream, counter):
/// the firmware's evaluation uses (robot seed, learner, tick).
fn py_tie_bits(seed: u64, stream: u64, counter: u64) -> u32 {
    ::critter_learn::tie_bits(seed, stream, counter)
}

/// The seeded synthetic thesis stream: dict(sensors int32 [steps+1, 11], actions int64 [steps],
/// behaviour float64 [steps]).
#[pyfunction]
#[pyo3(signature = (steps, seed=1))]
fn synthetic_thesis_stream(py: Python<'_>, steps: usize, seed: u64) -> PyResult<Bound<'_, PyDict>> {
    let stream = SyntheticThesisStream::new(seed);
    let mut sensors: Vec<i32> = stream.initial_sensors().to_vec();
    let mut actions = Vec::with_capacity(steps);
    let mut behaviour = Vec::with_capacity(steps);
    for s in stream.take(steps) {
        sensors.extend_from_slice(&s.sensors);
        actions.push(s.action as i64);
        behaviour.push(s.behaviour_prob);
    }
    let d = PyDict::new(py);
    d.set_item(
        "sensors",
        Array2::from_shape_vec((steps + 1, SYNTHETIC_SENSORS), sensors)
            .map_err(value_error)?
            .into_pyarray(py),
    )?;
    d.set_item("actions", PyArray1::from_vec(py, actions))?;
    d.set_item("behaviour", PyArray1::from_vec(py, behaviour))?;
    Ok(d)
}

/// The configuration the Rust tests and benchmarks use with the synthetic stream:
/// dict(tile_inputs=[(sensor, min, max)] * 3, bins, tilings, n_actions, learners=[dict] * 8).
#[pyfunction]
#[pyo3(signature = (seed=2026))]
fn synthetic_thesis_config(py: Python<'_>, seed: u64) -> PyResult<Bound<'_, PyDict>> {
    let coder = SyntheticThesisStream::tile_coder_config();
    let d = PyDict::new(py);
    let inputs: Vec<(u16, i32, i32)> = coder.inputs[..coder.n_inputs]
        .iter()
        .map(|i| (i.sensor, i.min, i.max))
        .collect();
    d.set_item("tile_inputs", inputs)?;
    d.set_item("bins", coder.bins)?;
    d.set_item("tilings", coder.tilings)?;
    d.set_item("n_actions", coder.n_actions)?;
    let mut learners = Vec::new();
    for cfg in SyntheticThesisStream::bank_config(seed) {
        let l = PyDict::new(py);
        let c = cfg.learner;
        l.set_item(
            "reward",
            (cfg.reward.sensor, cfg.reward.min, cfg.reward.max),
        )?;
        l.set_item("kind", "greedy_gq")?;
        l.set_item("gamma", c.gamma)?;
        l.set_item("lam", c.lambda)?;
        l.set_item("alpha_theta", c.alpha_theta)?;
        l.set_item("alpha_w", c.alpha_w)?;
        l.set_item("trace_threshold", c.trace_threshold)?;
        l.set_item("seed", c.seed)?;
        learners.push(l);
    }
    d.set_item("learners", learners)?;
    Ok(d)
}

/// Runs the firmware's own `ThesisBank` type (fixed point, static arrays) natively on the
/// synthetic stream and returns (bank digest, [learner digests], saturations dict).
#[pyfunction]
#[pyo3(signature = (steps, stream_seed=1, bank_seed=2026))]
fn thesis_bank_digest(
    py: Python<'_>,
    steps: usize,
    stream_seed: u64,
    bank_seed: u64,
) -> PyResult<(u64, Vec<u64>, Bound<'_, PyDict>)> {
    let mut bank: Box<ThesisBank> = Box::new(ThesisBank::UNCONFIGURED);
    bank.configure(
        &SyntheticThesisStream::tile_coder_config(),
        &SyntheticThesisStream::bank_config(bank_seed),
    )
    .map_err(value_error)?;
    let stream = SyntheticThesisStream::new(stream_seed);
    bank.start(&stream.initial_sensors(), stream.initial_last_action())
        .map_err(value_error)?;
    for s in stream.take(steps) {
        let b = Behaviour::from_f64(s.behaviour_prob).map_err(value_error)?;
        bank.step(&s.sensors, s.action, b, false)
            .map_err(value_error)?;
    }
    let learners = bank.slots().iter().map(|s| s.learner.digest()).collect();
    let sat = saturations_dict(py, &bank.saturations())?;
    Ok((bank.digest(), learners, sat))
}

#[pymodule]
#[pyo3(name = "critter_learn")]
fn critter_learn_module(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("SENSOR_COUNT", ::critter_learn::SENSOR_COUNT)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("MAX_ACTIONS", MAX_ACTIONS)?;
    m.add("THESIS_FEATURES", THESIS_FEATURES)?;
    m.add("THESIS_LEARNERS", THESIS_LEARNERS)?;
    let formats = PyDict::new(m.py());
    formats.set_item("theta", (32 - 1 - THETA_FRAC, THETA_FRAC))?;
    formats.set_item("w", (32 - 1 - W_FRAC, W_FRAC))?;
    formats.set_item("trace", (32 - 1 - TRACE_FRAC, TRACE_FRAC))?;
    formats.set_item("wide", (64 - 1 - WIDE_FRAC, WIDE_FRAC))?;
    m.add("FORMATS", formats)?;
    m.add("THESIS_BANK_BYTES", core::mem::size_of::<ThesisBank>())?;
    m.add_class::<PyLearner>()?;
    m.add_class::<PyTileCoder>()?;
    m.add_class::<PyBank>()?;
    m.add_function(wrap_pyfunction!(synthetic_thesis_stream, m)?)?;
    m.add_function(wrap_pyfunction!(synthetic_thesis_config, m)?)?;
    m.add_function(wrap_pyfunction!(thesis_bank_digest, m)?)?;
    m.add_function(wrap_pyfunction!(py_tie_bits, m)?)?;
    m.add_function(wrap_pyfunction!(study::run_study, m)?)?;
    Ok(())
}
