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
use pyo3::exceptions::PyValueError;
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
    fn new(n_features: usize, trace_capacity: usize) -> Self {
        VecStorage {
            theta: vec![N::THETA_ZERO; n_features],
            w: vec![N::W_ZERO; n_features],
            trace: vec![TraceEntry::EMPTY; trace_capacity],
        }
    }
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

fn value_error(e: impl core::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

fn scalar_is_fixed(scalar: &str) -> PyResult<bool> {
    match scalar {
        "f64" => Ok(false),
        "fixed" => Ok(true),
        other => Err(PyValueError::new_err(format!(
            "scalar={other:?} is not known; use \"f64\" or \"fixed\""
        ))),
    }
}

/// Any array-like as a contiguous numpy array of the given dtype.
fn as_numpy<'py>(
    py: Python<'py>,
    obj: &Bound<'py, PyAny>,
    dtype: &str,
) -> PyResult<Bound<'py, PyAny>> {
    py.import("numpy")?
        .call_method1("ascontiguousarray", (obj, dtype))
}

fn array1_i64<'py>(py: Python<'py>, obj: &Bound<'py, PyAny>, name: &str) -> PyResult<Vec<i64>> {
    let arr = as_numpy(py, obj, "int64")?;
    let arr: PyReadonlyArray1<i64> = arr
        .extract()
        .map_err(|_| PyValueError::new_err(format!("{name} must be a 1-D integer array")))?;
    Ok(arr.as_slice()?.to_vec())
}

fn array1_f64<'py>(py: Python<'py>, obj: &Bound<'py, PyAny>, name: &str) -> PyResult<Vec<f64>> {
    let arr = as_numpy(py, obj, "float64")?;
    let arr: PyReadonlyArray1<f64> = arr
        .extract()
        .map_err(|_| PyValueError::new_err(format!("{name} must be a 1-D float array")))?;
    Ok(arr.as_slice()?.to_vec())
}

fn array1_bool<'py>(py: Python<'py>, obj: &Bound<'py, PyAny>, name: &str) -> PyResult<Vec<bool>> {
    let arr = as_numpy(py, obj, "bool")?;
    let arr: PyReadonlyArray1<bool> = arr
        .extract()
        .map_err(|_| PyValueError::new_err(format!("{name} must be a 1-D boolean array")))?;
    Ok(arr.as_slice()?.to_vec())
}

/// A 2-D array as (rows, columns, row-major values).
fn array2<'py, T: numpy::Element + Copy>(
    py: Python<'py>,
    obj: &Bound<'py, PyAny>,
    dtype: &str,
    name: &str,
) -> PyResult<(usize, usize, Vec<T>)> {
    let arr = as_numpy(py, obj, dtype)?;
    let arr: PyReadonlyArray2<T> = arr
        .extract()
        .map_err(|_| PyValueError::new_err(format!("{name} must be a 2-D {dtype} array")))?;
    let shape = arr.shape().to_vec();
    Ok((shape[0], shape[1], arr.as_slice()?.to_vec()))
}

fn feature_indices(raw: &[i64], name: &str) -> PyResult<Vec<u32>> {
    // -1 pads rows of a batch; other negatives are errors.
    let mut out = Vec::with_capacity(raw.len());
    for &i in raw {
        if i == -1 {
            continue;
        }
        if i < 0 || i > u32::MAX as i64 {
            return Err(PyValueError::new_err(format!(
                "{name} holds feature index {i}; pass state-feature indices >= 0 (-1 pads)"
            )));
        }
        out.push(i as u32);
    }
    // The learner takes ascending indices; callers may list them in any order.
    out.sort_unstable();
    Ok(out)
}

/// One row of a feature batch: indices without the -1 padding and their values, put in the
/// ascending order the learner takes (callers may list active features in any order).
fn fill_row<N: Numerics>(
    row: &[i64],
    values: Option<&[f64]>,
    idx: &mut Vec<u32>,
    val: &mut Vec<N::Trace>,
    sat: &mut Saturations,
) -> Result<(), String> {
    idx.clear();
    val.clear();
    for (j, &i) in row.iter().enumerate() {
        if i == -1 {
            continue;
        }
        idx.push(
            u32::try_from(i)
                .map_err(|_| format!("feature index {i}; indices are >= 0 and -1 pads"))?,
        );
        if let Some(v) = values {
            val.push(N::trace_from_f64(v[j], sat));
        }
    }
    if idx.windows(2).any(|w| w[0] >= w[1]) {
        if values.is_some() {
            let mut pairs: Vec<(u32, N::Trace)> =
                idx.iter().cloned().zip(val.iter().cloned()).collect();
            pairs.sort_by_key(|p| p.0);
            for (k, (i, v)) in pairs.into_iter().enumerate() {
                idx[k] = i;
                val[k] = v;
            }
        } else {
            idx.sort_unstable();
        }
    }
    Ok(())
}

/// The parameters every learner constructor takes.
#[derive(Clone, Copy)]
struct LearnerParams {
    config: LearnerConfig,
}

#[allow(clippy::too_many_arguments)]
fn learner_params(
    kind: &str,
    gamma: f64,
    lam: f64,
    alpha_theta: f64,
    alpha_w: f64,
    target: Option<Vec<f64>>,
    behaviour: Option<&str>,
    trace: &str,
    trace_threshold: f64,
    seed: u64,
    n_actions: usize,
) -> PyResult<LearnerParams> {
    let kind = match kind {
        "gq" => LearnerKind::Gq,
        "greedy_gq" => LearnerKind::GreedyGq,
        "td_is" => LearnerKind::TdIs,
        "off_policy_td" => LearnerKind::OffPolicyTd,
        other => {
            return Err(PyValueError::new_err(format!(
                "kind={other:?} is not known; use \"gq\", \"greedy_gq\", \"td_is\" or \"off_policy_td\""
            )))
        }
    };
    let target = match target {
        None => TargetPolicy::Greedy,
        Some(p) => {
            if p.len() != n_actions {
                return Err(PyValueError::new_err(format!(
                    "target has {} probabilities for {n_actions} actions; give one per action",
                    p.len()
                )));
            }
            let mut probs = [0.0; MAX_ACTIONS];
            probs[..p.len()].copy_from_slice(&p);
            TargetPolicy::Fixed(probs)
        }
    };
    let behaviour = match behaviour.unwrap_or(if kind == LearnerKind::GreedyGq {
        "one"
    } else {
        "given"
    }) {
        "one" => BehaviourMode::AssumedOne,
        "given" => BehaviourMode::Given,
        other => {
            return Err(PyValueError::new_err(format!(
                "behaviour={other:?} is not known; use \"one\" (b taken as 1) or \"given\""
            )))
        }
    };
    let trace = match trace {
        "accumulating" => TraceKind::Accumulating,
        "replacing" => TraceKind::Replacing,
        other => {
            return Err(PyValueError::new_err(format!(
                "trace={other:?} is not known; use \"accumulating\" or \"replacing\""
            )))
        }
    };
    Ok(LearnerParams {
        config: LearnerConfig {
            kind,
            target,
            behaviour,
            trace,
            gamma,
            lambda: lam,
            alpha_theta,
            alpha_w,
            trace_threshold,
            seed,
        },
    })
}

fn saturations_dict<'py>(py: Python<'py>, s: &Saturations) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("theta", s.theta)?;
    d.set_item("w", s.w)?;
    d.set_item("trace", s.trace)?;
    d.set_item("wide", s.wide)?;
    Ok(d)
}

/// A learner or a bank in one of the two scalar types, chosen when it is built.
enum ByScalar<F, X> {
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

/// Converts float64 weights into a learner's weight array (θ or w). A wrong length, or a value
/// outside the scalar type's range (`range`, counted as a saturation), is refused.
fn fill_weights<T>(
    dst: &mut [T],
    values: &[f64],
    name: &str,
    range: &str,
    from_f64: impl Fn(f64, &mut Saturations) -> T,
) -> PyResult<()> {
    if values.len() != dst.len() {
        return Err(PyValueError::new_err(format!(
            "{name} has {} entries; the learner has {}",
            values.len(),
            dst.len()
        )));
    }
    if let Some(i) = values.iter().position(|x| !x.is_finite()) {
        return Err(PyValueError::new_err(format!(
            "{name}[{i}] is {}; pass finite values",
            values[i]
        )));
    }
    let mut sat = Saturations::default();
    for (t, &x) in dst.iter_mut().zip(values) {
        *t = from_f64(x, &mut sat);
    }
    if sat.total() > 0 {
        return Err(PyValueError::new_err(format!(
            "{name} values exceed the fixed-point range ({range}); scale them down"
        )));
    }
    Ok(())
}

/// A batch of transitions, converted once.
struct Batch {
    steps: usize,
    x_t: (usize, Vec<i64>),
    x_tp1: (usize, Vec<i64>),
    a_t: Vec<i64>,
    r_tp1: Vec<f64>,
    terminal: Vec<bool>,
    b_t: Vec<f64>,
    x_t_values: Option<Vec<f64>>,
    x_tp1_values: Option<Vec<f64>>,
}

/// Which steps to record θ after.
enum Record {
    Never,
    Every(usize),
    /// Ascending step indices.
    At(Vec<usize>),
}

fn run_batch<N: Numerics>(
    learner: &mut HostLearner<N>,
    batch: &Batch,
    record: &Record,
) -> PyResult<(Vec<f64>, Vec<f64>)> {
    let mut next_record = 0usize;
    let n = learner.n_features();
    let mut deltas = Vec::with_capacity(batch.steps);
    let mut thetas = Vec::new();
    let mut sat = Saturations::default();
    let (k_t, k_tp1) = (batch.x_t.0, batch.x_tp1.0);
    let mut idx_t = Vec::with_capacity(k_t);
    let mut idx_tp1 = Vec::with_capacity(k_tp1);
    let mut val_t: Vec<N::Trace> = Vec::with_capacity(k_t);
    let mut val_tp1: Vec<N::Trace> = Vec::with_capacity(k_tp1);
    for t in 0..batch.steps {
        let row_t = &batch.x_t.1[t * k_t..(t + 1) * k_t];
        let row_tp1 = &batch.x_tp1.1[t * k_tp1..(t + 1) * k_tp1];
        let vt = batch
            .x_t_values
            .as_ref()
            .map(|v| &v[t * k_t..(t + 1) * k_t]);
        let vtp1 = batch
            .x_tp1_values
            .as_ref()
            .map(|v| &v[t * k_tp1..(t + 1) * k_tp1]);
        fill_row::<N>(row_t, vt, &mut idx_t, &mut val_t, &mut sat)
            .map_err(|e| PyValueError::new_err(format!("x_t[{t}]: {e}")))?;
        fill_row::<N>(row_tp1, vtp1, &mut idx_tp1, &mut val_tp1, &mut sat)
            .map_err(|e| PyValueError::new_err(format!("x_tp1[{t}]: {e}")))?;
        let x_t = match vt {
            None => FeatureView::binary(&idx_t),
            Some(_) => FeatureView::valued(&idx_t, &val_t).map_err(value_error)?,
        };
        let x_tp1 = match vtp1 {
            None => FeatureView::binary(&idx_tp1),
            Some(_) => FeatureView::valued(&idx_tp1, &val_tp1).map_err(value_error)?,
        };
        let a_t = usize::try_from(batch.a_t[t])
            .map_err(|_| PyValueError::new_err(format!("a_t[{t}] = {} < 0", batch.a_t[t])))?;
        let behaviour = Behaviour::<N>::from_f64(batch.b_t[t])
            .map_err(|e| PyValueError::new_err(format!("b_t[{t}]: {e}")))?;
        let tr = Transition {
            x_t,
            a_t,
            r_tp1: N::wide_from_f64(batch.r_tp1[t], &mut sat),
            x_tp1,
            terminal: batch.terminal[t],
            behaviour,
        };
        let delta = learner
            .update(&tr)
            .map_err(|e| PyValueError::new_err(format!("step {t}: {e}")))?;
        deltas.push(N::wide_to_f64(delta));
        let now = match record {
            Record::Never => false,
            Record::Every(k) => (t + 1) % k == 0,
            Record::At(steps) => {
                let mut hit = false;
                while next_record < steps.len() && steps[next_record] == t {
                    hit = true;
                    next_record += 1;
                }
                hit
            }
        };
        if now {
            thetas.extend(learner.theta().iter().map(|&x| N::theta_to_f64(x)));
        }
    }
    let _ = n;
    Ok((deltas, thetas))
}

/// One learner (GQ(λ), Greedy-GQ(λ), TD(λ)-IS or off-policy TD) over `n_state_features` state
/// features and `n_actions` actions, in f64 or the robot's fixed point.
#[pyclass(name = "Learner", module = "critter_learn", unsendable)]
struct PyLearner {
    inner: AnyLearner,
    /// greedy_action calls so far that drew their own tie bits.
    tie_calls: u64,
}

#[pymethods]
impl PyLearner {
    #[new]
    #[pyo3(signature = (n_state_features, n_actions, kind="gq", *, gamma, lam, alpha_theta,
        alpha_w=0.0, target=None, behaviour=None, trace="accumulating",
        trace_threshold=1.0/65536.0, trace_capacity=1024, seed=0, scalar="f64"))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        n_state_features: usize,
        n_actions: usize,
        kind: &str,
        gamma: f64,
        lam: f64,
        alpha_theta: f64,
        alpha_w: f64,
        target: Option<Vec<f64>>,
        behaviour: Option<&str>,
        trace: &str,
        trace_threshold: f64,
        trace_capacity: usize,
        seed: u64,
        scalar: &str,
    ) -> PyResult<Self> {
        let p = learner_params(
            kind,
            gamma,
            lam,
            alpha_theta,
            alpha_w,
            target,
            behaviour,
            trace,
            trace_threshold,
            seed,
            n_actions,
        )?;
        let n = n_state_features.checked_mul(n_actions).ok_or_else(|| {
            PyValueError::new_err("n_state_features * n_actions overflows; use fewer features")
        })?;
        let inner = if scalar_is_fixed(scalar)? {
            AnyLearner::Fixed(
                Learner::new(
                    &p.config,
                    n_state_features,
                    n_actions,
                    VecStorage::new(n, trace_capacity),
                )
                .map_err(value_error)?,
            )
        } else {
            AnyLearner::F64(
                Learner::new(
                    &p.config,
                    n_state_features,
                    n_actions,
                    VecStorage::new(n, trace_capacity),
                )
                .map_err(value_error)?,
            )
        };
        Ok(PyLearner {
            inner,
            tie_calls: 0,
        })
    }

    /// One transition; returns δ_t.
    #[pyo3(signature = (x_t, a_t, r_tp1, x_tp1, terminal=false, b_t=1.0, x_t_values=None,
        x_tp1_values=None))]
    #[allow(clippy::too_many_arguments)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        x_t: &Bound<'py, PyAny>,
        a_t: usize,
        r_tp1: f64,
        x_tp1: &Bound<'py, PyAny>,
        terminal: bool,
        b_t: f64,
        x_t_values: Option<&Bound<'py, PyAny>>,
        x_tp1_values: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<f64> {
        let raw_t = array1_i64(py, x_t, "x_t")?;
        let raw_tp1 = array1_i64(py, x_tp1, "x_tp1")?;
        let vt = x_t_values
            .map(|v| array1_f64(py, v, "x_t_values"))
            .transpose()?;
        let vtp1 = x_tp1_values
            .map(|v| array1_f64(py, v, "x_tp1_values"))
            .transpose()?;
        let batch = Batch {
            steps: 1,
            x_t: (raw_t.len(), raw_t),
            x_tp1: (raw_tp1.len(), raw_tp1),
            a_t: vec![a_t as i64],
            r_tp1: vec![r_tp1],
            terminal: vec![terminal],
            b_t: vec![b_t],
            x_t_values: vt,
            x_tp1_values: vtp1,
        };
        check_batch(&batch)?;
        let (deltas, _) =
            with_scalar!(&mut self.inner, l, N => run_batch::<N>(l, &batch, &Record::Never))?;
        Ok(deltas[0])
    }

    /// A whole trajectory: x_t, x_tp1 int [T, K] (pad -1), a_t int [T], r_tp1 float [T],
    /// terminal bool [T], b_t float [T], optional feature values float [T, K]. Returns δ [T], or
    /// (δ, θ [T // record_every, n_features]) with θ after steps record_every−1, 2·record_every−1…,
    /// or (δ, θ [len(record_at), n_features]) with θ after each step index in `record_at`.
    #[pyo3(signature = (x_t, a_t, r_tp1, x_tp1, terminal=None, b_t=None, x_t_values=None,
        x_tp1_values=None, record_every=0, record_at=None))]
    #[allow(clippy::too_many_arguments)]
    fn run<'py>(
        &mut self,
        py: Python<'py>,
        x_t: &Bound<'py, PyAny>,
        a_t: &Bound<'py, PyAny>,
        r_tp1: &Bound<'py, PyAny>,
        x_tp1: &Bound<'py, PyAny>,
        terminal: Option<&Bound<'py, PyAny>>,
        b_t: Option<&Bound<'py, PyAny>>,
        x_t_values: Option<&Bound<'py, PyAny>>,
        x_tp1_values: Option<&Bound<'py, PyAny>>,
        record_every: usize,
        record_at: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let record = match (record_every, record_at) {
            (0, None) => Record::Never,
            (k, None) => Record::Every(k),
            (0, Some(at)) => {
                let at = array1_i64(py, at, "record_at")?;
                let mut steps = Vec::with_capacity(at.len());
                for w in at.windows(2) {
                    if w[1] < w[0] {
                        return Err(PyValueError::new_err("record_at must be ascending"));
                    }
                }
                for &t in &at {
                    steps.push(usize::try_from(t).map_err(|_| {
                        PyValueError::new_err(format!("record_at holds {t}; steps are >= 0"))
                    })?);
                }
                Record::At(steps)
            }
            _ => {
                return Err(PyValueError::new_err(
                    "give record_every or record_at, not both",
                ))
            }
        };
        let (rows, k_t, x_t) = array2::<i64>(py, x_t, "int64", "x_t")?;
        let (rows_tp1, k_tp1, x_tp1) = array2::<i64>(py, x_tp1, "int64", "x_tp1")?;
        let a_t = array1_i64(py, a_t, "a_t")?;
        let r_tp1 = array1_f64(py, r_tp1, "r_tp1")?;
        let terminal = match terminal {
            Some(t) => array1_bool(py, t, "terminal")?,
            None => vec![false; rows],
        };
        let b_t = match b_t {
            Some(b) => array1_f64(py, b, "b_t")?,
            None => vec![1.0; rows],
        };
        let values = |v: Option<&Bound<'py, PyAny>>,
                      name: &str,
                      k: usize|
         -> PyResult<Option<Vec<f64>>> {
            match v {
                None => Ok(None),
                Some(v) => {
                    let (r, c, data) = array2::<f64>(py, v, "float64", name)?;
                    if r != rows || c != k {
                        return Err(PyValueError::new_err(format!(
                            "{name} has shape ({r}, {c}); it must match the index array ({rows}, {k})"
                        )));
                    }
                    Ok(Some(data))
                }
            }
        };
        let batch = Batch {
            steps: rows,
            x_t_values: values(x_t_values, "x_t_values", k_t)?,
            x_tp1_values: values(x_tp1_values, "x_tp1_values", k_tp1)?,
            x_t: (k_t, x_t),
            x_tp1: (k_tp1, x_tp1),
            a_t,
            r_tp1,
            terminal,
            b_t,
        };
        if rows_tp1 != rows {
            return Err(PyValueError::new_err(format!(
                "x_t has {rows} rows but x_tp1 has {rows_tp1}; pass one row per transition"
            )));
        }
        check_batch(&batch)?;
        let n = with_scalar!(&self.inner, l, N => l.n_features());
        let (deltas, thetas) =
            with_scalar!(&mut self.inner, l, N => run_batch::<N>(l, &batch, &record))?;
        let deltas = PyArray1::from_vec(py, deltas);
        if matches!(record, Record::Never) {
            return Ok(deltas.into_any());
        }
        let recorded = thetas.len() / n.max(1);
        let thetas = Array2::from_shape_vec((recorded, n), thetas)
            .map_err(value_error)?
            .into_pyarray(py);
        Ok((deltas, thetas).into_pyobject(py)?.into_any())
    }

    /// Q(s, ·) for state features x (optional values).
    #[pyo3(signature = (x, values=None))]
    fn q<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
        values: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let raw = array1_i64(py, x, "x")?;
        let vals = values.map(|v| array1_f64(py, v, "values")).transpose()?;
        if vals.as_ref().is_some_and(|v| v.len() != raw.len()) {
            return Err(PyValueError::new_err(
                "values needs one entry per index of x",
            ));
        }
        let q = with_scalar!(&self.inner, l, N => {
            let mut sat = Saturations::default();
            let (mut idx, mut val) = (Vec::new(), Vec::new());
            fill_row::<N>(&raw, vals.as_deref(), &mut idx, &mut val, &mut sat).map_err(PyValueError::new_err)?;
            let view = match &vals {
                None => FeatureView::binary(&idx),
                Some(_) => FeatureView::valued(&idx, &val).map_err(value_error)?,
            };
            let q = l.q_values(&view).map_err(value_error)?;
            q[..l.n_actions()].iter().map(|&x| N::wide_to_f64(x)).collect::<Vec<f64>>()
        });
        Ok(PyArray1::from_vec(py, q))
    }

    /// A greedy action for binary state features x. Tied actions split evenly (thesis §3.2):
    /// by `tie_bits` (32 uniform bits, e.g. `tie_bits(seed, stream, counter)`) if given, else
    /// by `tie_bits(seed, 0, n)` with the learner's seed and n the number of earlier calls that
    /// drew their own, so a rerun makes the same choices.
    #[pyo3(signature = (x, tie_bits=None))]
    fn greedy_action<'py>(
        &mut self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
        tie_bits: Option<u32>,
    ) -> PyResult<usize> {
        let idx = feature_indices(&array1_i64(py, x, "x")?, "x")?;
        let seed = with_scalar!(&self.inner, l, N => l.config().seed);
        let bits = tie_bits.unwrap_or_else(|| {
            self.tie_calls += 1;
            ::critter_learn::tie_bits(seed, 0, self.tie_calls - 1)
        });
        with_scalar!(&self.inner, l, N => l.greedy_action(&FeatureView::binary(&idx), bits).map_err(value_error))
    }

    /// θ as float64, one block of n_state_features per action.
    #[getter]
    fn theta<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        let v = with_scalar!(&self.inner, l, N => l.theta().iter().map(|&x| N::theta_to_f64(x)).collect::<Vec<f64>>());
        PyArray1::from_vec(py, v)
    }

    /// w as float64.
    #[getter]
    fn w<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        let v = with_scalar!(&self.inner, l, N => l.w().iter().map(|&x| N::w_to_f64(x)).collect::<Vec<f64>>());
        PyArray1::from_vec(py, v)
    }

    /// θ's raw int32 words (fixed point only).
    #[getter]
    fn theta_raw<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<i32>>> {
        match &self.inner {
            AnyLearner::Fixed(l) => Ok(PyArray1::from_slice(py, l.theta())),
            AnyLearner::F64(_) => Err(PyValueError::new_err(
                "theta_raw exists only for scalar=\"fixed\"; use theta",
            )),
        }
    }

    /// w's raw int32 words (fixed point only).
    #[getter]
    fn w_raw<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<i32>>> {
        match &self.inner {
            AnyLearner::Fixed(l) => Ok(PyArray1::from_slice(py, l.w())),
            AnyLearner::F64(_) => Err(PyValueError::new_err(
                "w_raw exists only for scalar=\"fixed\"; use w",
            )),
        }
    }

    /// Sets θ (float64, length n_actions · n_state_features); the trace restarts.
    fn set_theta<'py>(&mut self, py: Python<'py>, values: &Bound<'py, PyAny>) -> PyResult<()> {
        let v = array1_f64(py, values, "theta")?;
        with_scalar!(&mut self.inner, l, N => {
            let (theta, _) = l.weights_mut();
            fill_weights(theta, &v, "theta", "±128", N::theta_from_f64)
        })
    }

    /// Sets w (float64); the trace restarts.
    fn set_w<'py>(&mut self, py: Python<'py>, values: &Bound<'py, PyAny>) -> PyResult<()> {
        let v = array1_f64(py, values, "w")?;
        with_scalar!(&mut self.inner, l, N => {
            let (_, w) = l.weights_mut();
            fill_weights(w, &v, "w", "±8", N::w_from_f64)
        })
    }

    /// Saturation counts: dict(theta=, w=, trace=, wide=).
    #[getter]
    fn saturations<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = with_scalar!(&self.inner, l, N => l.saturations());
        saturations_dict(py, &s)
    }

    /// dict(steps=, trace_evictions=, max_trace_len=).
    #[getter]
    fn counters<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let c = with_scalar!(&self.inner, l, N => l.counters());
        let d = PyDict::new(py);
        d.set_item("steps", c.steps)?;
        d.set_item("trace_evictions", c.trace_evictions)?;
        d.set_item("max_trace_len", c.max_trace_len)?;
        Ok(d)
    }

    /// Current trace length.
    #[getter]
    fn trace_len(&self) -> usize {
        with_scalar!(&self.inner, l, N => l.trace().len())
    }

    /// Number of state-action features.
    #[getter]
    fn n_features(&self) -> usize {
        with_scalar!(&self.inner, l, N => l.n_features())
    }

    /// Ends the episode without a terminal transition.
    fn reset_trace(&mut self) {
        with_scalar!(&mut self.inner, l, N => l.reset_trace())
    }

    /// FNV-1a 64 of θ then w (raw words).
    fn digest(&self) -> u64 {
        with_scalar!(&self.inner, l, N => l.digest())
    }
}

fn check_batch(b: &Batch) -> PyResult<()> {
    let n = b.steps;
    for (name, len) in [
        ("a_t", b.a_t.len()),
        ("r_tp1", b.r_tp1.len()),
        ("terminal", b.terminal.len()),
        ("b_t", b.b_t.len()),
    ] {
        if len != n {
            return Err(PyValueError::new_err(format!(
                "{name} has {len} entries for {n} transitions; pass one per transition"
            )));
        }
    }
    Ok(())
}

/// Joint grid tilings over k raw inputs, plus last action and bias (thesis §5.2.5).
#[pyclass(name = "TileCoder", module = "critter_learn", frozen)]
#[derive(Clone)]
struct PyTileCoder {
    coder: TileCoder,
}

#[pymethods]
impl PyTileCoder {
    #[new]
    #[pyo3(signature = (inputs, bins=8, tilings=4, n_actions=3))]
    fn new(
        inputs: Vec<(u16, i32, i32)>,
        bins: u32,
        tilings: u32,
        n_actions: usize,
    ) -> PyResult<Self> {
        if inputs.is_empty() || inputs.len() > MAX_INPUTS {
            return Err(PyValueError::new_err(format!(
                "{} inputs given; use between 1 and {MAX_INPUTS} (sensor, min, max) triples",
                inputs.len()
            )));
        }
        let mut arr = [TileInput {
            sensor: 0,
            min: 0,
            max: 1,
        }; MAX_INPUTS];
        for (slot, &(sensor, min, max)) in arr.iter_mut().zip(&inputs) {
            *slot = TileInput { sensor, min, max };
        }
        let config = TileCoderConfig {
            inputs: arr,
            n_inputs: inputs.len(),
            bins,
            tilings,
            n_actions,
        };
        Ok(PyTileCoder {
            coder: TileCoder::new(&config).map_err(value_error)?,
        })
    }

    /// Number of state features.
    #[getter]
    fn n_state_features(&self) -> usize {
        self.coder.n_state_features()
    }

    /// Active state features per state (tilings + 2).
    #[getter]
    fn active_per_state(&self) -> usize {
        self.coder.active_per_state()
    }

    /// Number of actions.
    #[getter]
    fn n_actions(&self) -> usize {
        self.coder.n_actions()
    }

    /// Active state features of one raw sensor vector.
    fn encode<'py>(
        &self,
        py: Python<'py>,
        sensors: &Bound<'py, PyAny>,
        last_action: usize,
    ) -> PyResult<Bound<'py, PyArray1<i64>>> {
        let raw = raw_sensors(&array1_i64(py, sensors, "sensors")?)?;
        let mut x = StateFeatures::<MAX_TILE_ACTIVE>::EMPTY;
        self.coder
            .encode(&raw, last_action, &mut x)
            .map_err(value_error)?;
        Ok(PyArray1::from_vec(
            py,
            x.indices().iter().map(|&i| i as i64).collect(),
        ))
    }

    /// Active state features of each row of sensors [T, m] with last_action [T] -> [T, K].
    fn encode_batch<'py>(
        &self,
        py: Python<'py>,
        sensors: &Bound<'py, PyAny>,
        last_action: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray2<i64>>> {
        let (rows, m, data) = array2::<i64>(py, sensors, "int64", "sensors")?;
        let last = array1_i64(py, last_action, "last_action")?;
        if last.len() != rows {
            return Err(PyValueError::new_err(format!(
                "last_action has {} entries for {rows} rows; pass one per row",
                last.len()
            )));
        }
        let k = self.coder.active_per_state();
        let mut out = Vec::with_capacity(rows * k);
        let mut x = StateFeatures::<MAX_TILE_ACTIVE>::EMPTY;
        for t in 0..rows {
            let raw = raw_sensors(&data[t * m..(t + 1) * m])?;
            let a = usize::try_from(last[t])
                .map_err(|_| PyValueError::new_err(format!("last_action[{t}] < 0")))?;
            self.coder
                .encode(&raw, a, &mut x)
                .map_err(|e| PyValueError::new_err(format!("row {t}: {e}")))?;
            out.extend(x.indices().iter().map(|&i| i as i64));
        }
        Ok(Array2::from_shape_vec((rows, k), out)
            .map_err(value_error)?
            .into_pyarray(py))
    }
}

fn raw_sensors(raw: &[i64]) -> PyResult<Vec<i32>> {
    raw.iter()
        .map(|&v| {
            i32::try_from(v).map_err(|_| {
                PyValueError::new_err(format!("raw sensor value {v} does not fit in 32 bits"))
            })
        })
        .collect()
}

fn build_bank<N: Numerics>(
    coder: &TileCoder,
    learners: &[BankLearnerConfig],
    trace_capacity: usize,
) -> PyResult<HostBank<N>> {
    let n_state = coder.n_state_features();
    let n_actions = coder.n_actions();
    let mut slots = Vec::with_capacity(learners.len());
    for cfg in learners {
        let storage = VecStorage::new(n_state * n_actions, trace_capacity);
        let learner =
            Learner::new(&cfg.learner, n_state, n_actions, storage).map_err(value_error)?;
        slots.push(BankSlot::new(learner, cfg.reward).map_err(value_error)?);
    }
    Bank::from_slots(*coder, slots).map_err(value_error)
}

fn bank_run<N: Numerics>(
    bank: &mut HostBank<N>,
    sensors: &(usize, usize, Vec<i64>),
    actions: &[i64],
    behaviour: &[f64],
    terminal: &[bool],
    last_action: usize,
) -> PyResult<()> {
    let (rows, m, data) = sensors;
    let steps = actions.len();
    if *rows != steps + 1 {
        return Err(PyValueError::new_err(format!(
            "sensors has {rows} rows for {steps} actions; pass one more row than actions (s_0..s_T)"
        )));
    }
    let row = |t: usize| raw_sensors(&data[t * m..(t + 1) * m]);
    bank.start(&row(0)?, last_action).map_err(value_error)?;
    for t in 0..steps {
        let a = usize::try_from(actions[t])
            .map_err(|_| PyValueError::new_err(format!("actions[{t}] < 0")))?;
        let b = Behaviour::<N>::from_f64(behaviour[t])
            .map_err(|e| PyValueError::new_err(format!("behaviour[{t}]: {e}")))?;
        let s_tp1 = row(t + 1)?;
        bank.step(&s_tp1, a, b, terminal[t])
            .map_err(|e| PyValueError::new_err(format!("step {t}: {e}")))?;
        if terminal[t] && t + 1 < steps {
            // The row after a terminal step also starts the next episode.
            bank.start(&s_tp1, a).map_err(value_error)?;
        }
    }
    Ok(())
}

fn learner_configs_from_dicts(
    learners: &[Bound<'_, PyDict>],
    n_actions: usize,
) -> PyResult<Vec<BankLearnerConfig>> {
    let mut out = Vec::new();
    for (k, d) in learners.iter().enumerate() {
        let get = |key: &str| d.get_item(key);
        let reward: (u16, i32, i32) = get("reward")?
            .ok_or_else(|| {
                PyValueError::new_err(format!("learner {k} has no reward=(sensor, min, max)"))
            })?
            .extract()?;
        let f = |key: &str, default: Option<f64>| -> PyResult<f64> {
            match get(key)? {
                Some(v) => v.extract(),
                None => default
                    .ok_or_else(|| PyValueError::new_err(format!("learner {k} needs {key}="))),
            }
        };
        let kind: String = match get("kind")? {
            Some(v) => v.extract()?,
            None => "greedy_gq".into(),
        };
        let target: Option<Vec<f64>> = match get("target")? {
            Some(v) if !v.is_none() => Some(v.extract()?),
            _ => None,
        };
        let behaviour: Option<String> = match get("behaviour")? {
            Some(v) if !v.is_none() => Some(v.extract()?),
            _ => None,
        };
        let trace: String = match get("trace")? {
            Some(v) => v.extract()?,
            None => "accumulating".into(),
        };
        let seed: u64 = match get("seed")? {
            Some(v) => v.extract()?,
            None => 0,
        };
        let p = learner_params(
            &kind,
            f("gamma", None)?,
            f("lam", None)?,
            f("alpha_theta", None)?,
            f("alpha_w", Some(0.0))?,
            target,
            behaviour.as_deref(),
            &trace,
            f("trace_threshold", Some(1.0 / 65536.0))?,
            seed,
            n_actions,
        )?;
        out.push(BankLearnerConfig {
            learner: p.config,
            reward: RewardSource {
                sensor: reward.0,
                min: reward.1,
                max: reward.2,
            },
        });
    }
    Ok(out)
}

/// N learners sharing one tile coder: the firmware's `Bank::step`, on the host.
#[pyclass(name = "Bank", module = "critter_learn", unsendable)]
struct PyBank {
    inner: AnyBank,
    /// Per learner: greedy_action calls so far that drew their own tie bits.
    tie_calls: Vec<u64>,
}

#[pymethods]
impl PyBank {
    /// `learners`: dicts with reward=(sensor, min, max) and the Learner parameters
    /// (kind="greedy_gq", gamma, lam, alpha_theta, alpha_w, target, behaviour, trace,
    /// trace_threshold, seed).
    #[new]
    #[pyo3(signature = (tile_coder, learners, scalar="fixed", trace_capacity=THESIS_TRACE_CAPACITY))]
    fn new(
        tile_coder: &PyTileCoder,
        learners: Vec<Bound<'_, PyDict>>,
        scalar: &str,
        trace_capacity: usize,
    ) -> PyResult<Self> {
        let configs = learner_configs_from_dicts(&learners, tile_coder.coder.n_actions())?;
        let inner = if scalar_is_fixed(scalar)? {
            AnyBank::Fixed(build_bank::<Fixed>(
                &tile_coder.coder,
                &configs,
                trace_capacity,
            )?)
        } else {
            AnyBank::F64(build_bank::<F64>(
                &tile_coder.coder,
                &configs,
                trace_capacity,
            )?)
        };
        let tie_calls = vec![0; configs.len()];
        Ok(PyBank { inner, tie_calls })
    }

    /// Starts at the raw sensors of s_0.
    #[pyo3(signature = (sensors, last_action=0))]
    fn start<'py>(
        &mut self,
        py: Python<'py>,
        sensors: &Bound<'py, PyAny>,
        last_action: usize,
    ) -> PyResult<()> {
        let raw = raw_sensors(&array1_i64(py, sensors, "sensors")?)?;
        with_scalar!(&mut self.inner, b, N => b.start(&raw, last_action).map_err(value_error))
    }

    /// One decision: raw sensors of s_{t+1}, the action a_t taken in s_t, b(s_t, a_t).
    #[pyo3(signature = (sensors_tp1, a_t, b_t=1.0, terminal=false))]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        sensors_tp1: &Bound<'py, PyAny>,
        a_t: usize,
        b_t: f64,
        terminal: bool,
    ) -> PyResult<()> {
        let raw = raw_sensors(&array1_i64(py, sensors_tp1, "sensors_tp1")?)?;
        with_scalar!(&mut self.inner, b, N => {
            let behaviour = Behaviour::<N>::from_f64(b_t).map_err(value_error)?;
            b.step(&raw, a_t, behaviour, terminal).map_err(value_error)
        })
    }

    /// A trajectory in one call: sensors [T+1, m] (s_0..s_T), actions [T], behaviour [T]
    /// (default 1), terminal [T] (default False). Starts at s_0 with `last_action`.
    #[pyo3(signature = (sensors, actions, behaviour=None, terminal=None, last_action=0))]
    fn run<'py>(
        &mut self,
        py: Python<'py>,
        sensors: &Bound<'py, PyAny>,
        actions: &Bound<'py, PyAny>,
        behaviour: Option<&Bound<'py, PyAny>>,
        terminal: Option<&Bound<'py, PyAny>>,
        last_action: usize,
    ) -> PyResult<()> {
        let sensors = array2::<i64>(py, sensors, "int64", "sensors")?;
        let actions = array1_i64(py, actions, "actions")?;
        let n = actions.len();
        let behaviour = match behaviour {
            Some(b) => array1_f64(py, b, "behaviour")?,
            None => vec![1.0; n],
        };
        let terminal = match terminal {
            Some(t) => array1_bool(py, t, "terminal")?,
            None => vec![false; n],
        };
        if behaviour.len() != n || terminal.len() != n {
            return Err(PyValueError::new_err(
                "behaviour and terminal need one entry per action",
            ));
        }
        with_scalar!(&mut self.inner, b, N => bank_run::<N>(b, &sensors, &actions, &behaviour, &terminal, last_action))
    }

    /// Number of learners.
    #[getter]
    fn n_learners(&self) -> usize {
        with_scalar!(&self.inner, b, N => b.slots().len())
    }

    /// Q(s_t, ·) of learner i at the current state.
    fn q<'py>(&self, py: Python<'py>, i: usize) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let q = with_scalar!(&self.inner, b, N => {
            let q = b.q_values(i).map_err(value_error)?;
            q[..b.tile_coder().n_actions()].iter().map(|&x| N::wide_to_f64(x)).collect::<Vec<f64>>()
        });
        Ok(PyArray1::from_vec(py, q))
    }

    /// A greedy action of learner i at the current state; tied actions split evenly by
    /// `tie_bits` if given, else by `tie_bits(seed_i, i, n)` (seed_i: learner i's seed, n: its
    /// earlier calls that drew their own). To make the firmware's evaluation choices, pass
    /// `tie_bits(robot_seed, i, tick)`.
    #[pyo3(signature = (i, tie_bits=None))]
    fn greedy_action(&mut self, i: usize, tie_bits: Option<u32>) -> PyResult<usize> {
        let bits = self.tie_bits_for(i, tie_bits)?;
        with_scalar!(&self.inner, b, N => b.greedy_action(i, bits).map_err(value_error))
    }

    /// Q(s, ·) of learner i at the state of raw `sensors` with `last_action` in the features,
    /// for evaluation: the bank's current state, traces and weights stay as they are (a
    /// Python-side evaluator for studies; the robot's own evaluation runs in the firmware).
    #[pyo3(signature = (i, sensors, last_action=0))]
    fn q_at<'py>(
        &self,
        py: Python<'py>,
        i: usize,
        sensors: &Bound<'py, PyAny>,
        last_action: usize,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let raw = raw_sensors(&array1_i64(py, sensors, "sensors")?)?;
        let q = with_scalar!(&self.inner, b, N => {
            let q = b.q_values_at(i, &raw, last_action).map_err(value_error)?;
            q[..b.tile_coder().n_actions()].iter().map(|&x| N::wide_to_f64(x)).collect::<Vec<f64>>()
        });
        Ok(PyArray1::from_vec(py, q))
    }

    /// A greedy action of learner i at the state of raw `sensors` with `last_action` in the
    /// features, ties split as in `greedy_action`; leaves the bank as it is, like `q_at`.
    #[pyo3(signature = (i, sensors, last_action=0, tie_bits=None))]
    fn greedy_action_at<'py>(
        &mut self,
        py: Python<'py>,
        i: usize,
        sensors: &Bound<'py, PyAny>,
        last_action: usize,
        tie_bits: Option<u32>,
    ) -> PyResult<usize> {
        let raw = raw_sensors(&array1_i64(py, sensors, "sensors")?)?;
        let bits = self.tie_bits_for(i, tie_bits)?;
        with_scalar!(&self.inner, b, N => b.greedy_action_at(i, &raw, last_action, bits).map_err(value_error))
    }

    /// Raw int32 w words of learner i (fixed point only).
    fn w_raw<'py>(&self, py: Python<'py>, i: usize) -> PyResult<Bound<'py, PyArray1<i32>>> {
        match &self.inner {
            AnyBank::Fixed(b) => Ok(PyArray1::from_slice(py, bank_slot(b, i)?.learner.w())),
            AnyBank::F64(_) => Err(PyValueError::new_err(
                "w_raw exists only for scalar=\"fixed\"; use w",
            )),
        }
    }

    /// Sets learner i's θ (float64, n_actions · n_state_features, a checkpoint's θ); its trace
    /// restarts. Wrong lengths, NaN or values outside ±128 (fixed point) are refused and
    /// change nothing.
    fn set_theta<'py>(
        &mut self,
        py: Python<'py>,
        i: usize,
        values: &Bound<'py, PyAny>,
    ) -> PyResult<()> {
        let v = array1_f64(py, values, "theta")?;
        with_scalar!(&mut self.inner, b, N => {
            let learner = &mut bank_slot_mut(b, i)?.learner;
            let mut theta = learner.theta().to_vec();
            fill_weights(&mut theta, &v, "theta", "±128", N::theta_from_f64)?;
            learner.weights_mut().0.copy_from_slice(&theta);
            Ok(())
        })
    }

    /// Sets learner i's w (float64); as `set_theta`, with the range ±8 in fixed point.
    fn set_w<'py>(
        &mut self,
        py: Python<'py>,
        i: usize,
        values: &Bound<'py, PyAny>,
    ) -> PyResult<()> {
        let v = array1_f64(py, values, "w")?;
        with_scalar!(&mut self.inner, b, N => {
            let learner = &mut bank_slot_mut(b, i)?.learner;
            let mut w = learner.w().to_vec();
            fill_weights(&mut w, &v, "w", "±8", N::w_from_f64)?;
            learner.weights_mut().1.copy_from_slice(&w);
            Ok(())
        })
    }

    /// Learner i's stochastic-rounding generator state (4 ints): with θ and w, what a
    /// checkpoint needs to continue bit for bit from an episode start.
    fn rounding_state(&self, i: usize) -> PyResult<[u32; 4]> {
        with_scalar!(&self.inner, b, N => Ok(bank_slot(b, i)?.learner.rounding_state()))
    }

    /// Restores learner i's rounding state from `rounding_state`.
    fn set_rounding_state(&mut self, i: usize, state: [u32; 4]) -> PyResult<()> {
        with_scalar!(&mut self.inner, b, N => bank_slot_mut(b, i)?.learner.set_rounding_state(state).map_err(value_error))
    }

    /// θ of learner i as float64.
    fn theta<'py>(&self, py: Python<'py>, i: usize) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let v = with_scalar!(&self.inner, b, N => {
            let s = b.slots().get(i).ok_or_else(|| PyValueError::new_err(format!("no learner {i}")))?;
            s.learner.theta().iter().map(|&x| N::theta_to_f64(x)).collect::<Vec<f64>>()
        });
        Ok(PyArray1::from_vec(py, v))
    }

    /// w of learner i as float64.
    fn w<'py>(&self, py: Python<'py>, i: usize) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let v = with_scalar!(&self.inner, b, N => {
            let s = b.slots().get(i).ok_or_else(|| PyValueError::new_err(format!("no learner {i}")))?;
            s.learner.w().iter().map(|&x| N::w_to_f64(x)).collect::<Vec<f64>>()
        });
        Ok(PyArray1::from_vec(py, v))
    }

    /// Raw int32 θ words of learner i (fixed point only).
    fn theta_raw<'py>(&self, py: Python<'py>, i: usize) -> PyResult<Bound<'py, PyArray1<i32>>> {
        match &self.inner {
            AnyBank::Fixed(b) => {
                let s = b
                    .slots()
                    .get(i)
                    .ok_or_else(|| PyValueError::new_err(format!("no learner {i}")))?;
                Ok(PyArray1::from_slice(py, s.learner.theta()))
            }
            AnyBank::F64(_) => Err(PyValueError::new_err(
                "theta_raw exists only for scalar=\"fixed\"",
            )),
        }
    }

    /// Saturations summed over the learners.
    #[getter]
    fn saturations<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = with_scalar!(&self.inner, b, N => b.saturations());
        saturations_dict(py, &s)
    }

    /// FNV-1a over every learner's digest.
    fn digest(&self) -> u64 {
        with_scalar!(&self.inner, b, N => b.digest())
    }

    /// Digest of learner i.
    fn learner_digest(&self, i: usize) -> PyResult<u64> {
        with_scalar!(&self.inner, b, N => {

            b.slots().get(i).map(|s| s.learner.digest()).ok_or_else(|| PyValueError::new_err(format!("no learner {i}")))
        })
    }
}

impl PyBank {
    /// The given tie bits, or learner i's next own: `tie_bits(seed_i, i, n)`.
    fn tie_bits_for(&mut self, i: usize, given: Option<u32>) -> PyResult<u32> {
        let seed = with_scalar!(&self.inner, b, N => bank_slot(b, i)?.learner.config().seed);
        Ok(given.unwrap_or_else(|| {
            self.tie_calls[i] += 1;
            ::critter_learn::tie_bits(seed, i as u64, self.tie_calls[i] - 1)
        }))
    }
}

fn bank_slot<N: Numerics>(b: &HostBank<N>, i: usize) -> PyResult<&BankSlot<N, VecStorage<N>>> {
    let n = b.slots().len();
    b.slots()
        .get(i)
        .ok_or_else(|| PyValueError::new_err(format!("no learner {i}; the bank has {n} (0..{n})")))
}

fn bank_slot_mut<N: Numerics>(
    b: &mut HostBank<N>,
    i: usize,
) -> PyResult<&mut BankSlot<N, VecStorage<N>>> {
    let n = b.slots().len();
    b.slots_mut()
        .get_mut(i)
        .ok_or_else(|| PyValueError::new_err(format!("no learner {i}; the bank has {n} (0..{n})")))
}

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
    Ok(())
}
