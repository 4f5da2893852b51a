//! `critter_learn.Learner`: one learner, step by step or over a batch.

use super::*;

/// The parameters every learner constructor takes.
#[derive(Clone, Copy)]
pub(crate) struct LearnerParams {
    pub(crate) config: LearnerConfig,
}

#[allow(clippy::too_many_arguments)]
pub(crate) fn learner_params(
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

/// A batch of transitions, converted once.
pub(crate) struct Batch {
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
pub(crate) enum Record {
    Never,
    Every(usize),
    /// Ascending step indices.
    At(Vec<usize>),
}

pub(crate) fn run_batch<N: Numerics>(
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
        // One row of θ per entry of record_at that names this step (a repeated step, a
        // repeated row).
        let rows = match record {
            Record::Never => 0,
            Record::Every(k) => usize::from((t + 1) % k == 0),
            Record::At(steps) => {
                let first = next_record;
                while next_record < steps.len() && steps[next_record] == t {
                    next_record += 1;
                }
                next_record - first
            }
        };
        for _ in 0..rows {
            thetas.extend(learner.theta().iter().map(|&x| N::theta_to_f64(x)));
        }
    }
    let _ = n;
    Ok((deltas, thetas))
}

/// One learner (GQ(λ), Greedy-GQ(λ), TD(λ)-IS or off-policy TD) over `n_state_features` state
/// features and `n_actions` actions, in f64 or the robot's fixed point.
#[pyclass(name = "Learner", module = "critter_learn")]
pub(crate) struct PyLearner {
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
        let (c, n_s, n_a, cap) = (&p.config, n_state_features, n_actions, trace_capacity);
        let inner = if scalar_is_fixed(scalar)? {
            AnyLearner::Fixed(
                Learner::new(c, n_s, n_a, VecStorage::for_learner(c, n_s, n_a, cap)?)
                    .map_err(value_error)?,
            )
        } else {
            AnyLearner::F64(
                Learner::new(c, n_s, n_a, VecStorage::for_learner(c, n_s, n_a, cap)?)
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
        if let Record::At(steps) = &record {
            if let Some(&last) = steps.last().filter(|&&t| t >= rows) {
                return Err(PyValueError::new_err(format!(
                    "record_at holds step {last}, past the batch's {rows} transitions; \
                     give steps from 0 to {}",
                    rows.saturating_sub(1)
                )));
            }
        }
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

pub(crate) fn check_batch(b: &Batch) -> PyResult<()> {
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
    for (name, values, k) in [
        ("x_t_values", &b.x_t_values, b.x_t.0),
        ("x_tp1_values", &b.x_tp1_values, b.x_tp1.0),
    ] {
        let Some(values) = values else { continue };
        if values.len() != n * k {
            return Err(PyValueError::new_err(format!(
                "{name} has {} entries for {} feature indices; give one value per index",
                values.len(),
                n * k
            )));
        }
        if let Some(v) = values.iter().find(|v| !v.is_finite()) {
            return Err(PyValueError::new_err(format!(
                "{name} holds {v}; feature values must be finite"
            )));
        }
    }
    if let Some((t, r)) = b.r_tp1.iter().enumerate().find(|(_, r)| !r.is_finite()) {
        return Err(PyValueError::new_err(format!(
            "r_tp1[{t}] = {r}; rewards must be finite"
        )));
    }
    Ok(())
}
