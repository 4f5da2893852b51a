//! `critter_learn.run_study`: many learner settings over one shared stream of experience (the
//! thesis's "same action choices", §4.3 and §6.2), each evaluated as it learns.
//!
//! In f64, GQ(λ) settings with fixed targets run together in a `Sweep` (one pass over the
//! stream updating every setting, bit for bit each setting's `Learner`); otherwise every
//! setting is its own `Learner` running the same `Learner::update` as `Learner.run` and the
//! firmware. Only the loop and the evaluation are here, so that a parameter study is one call
//! into Rust instead of one Python call per setting and run.

use super::*;
use critter_learn::learner::DEFAULT_TRACE_THRESHOLD;
use critter_learn::{Sweep, SweepStep};
use pyo3::conversion::FromPyObjectOwned;

/// One learner setting of a study.
struct Setting {
    config: LearnerConfig,
    theta_0: Option<Vec<f64>>,
    metric: usize,
}

/// An error measure ‖h + Mθ‖ (the RMSE of eq. 4.2 and the root-MSPBE of eq. 3.3 both take this
/// form), with M stored by rows as (column, value) pairs so a diagonal M costs n, not n².
struct Metric {
    cols: Vec<usize>,
    vals: Vec<f64>,
    row_start: Vec<usize>,
    h: Vec<f64>,
}

impl Metric {
    fn same_matrix(&self, other: &Metric) -> bool {
        self.cols == other.cols && self.vals == other.vals && self.row_start == other.row_start
    }

    #[inline]
    fn value<N: Numerics>(&self, theta: &[N::Theta]) -> f64 {
        let mut total = 0.0;
        for (r, &h) in self.h.iter().enumerate() {
            let mut v = h;
            for i in self.row_start[r]..self.row_start[r + 1] {
                v += self.vals[i] * N::theta_to_f64(theta[self.cols[i]]);
            }
            total += v * v;
        }
        total.sqrt()
    }
}

/// The shared stream, converted once: binary state features per step (ascending, no padding).
struct Stream {
    steps: usize,
    x_t: Vec<u32>,
    x_t_start: Vec<usize>,
    x_tp1: Vec<u32>,
    x_tp1_start: Vec<usize>,
    a_t: Vec<usize>,
    r_tp1: Vec<f64>,
    terminal: Vec<bool>,
    b_t: Vec<f64>,
}

fn rows_of(raw: &[i64], k: usize, steps: usize, name: &str) -> PyResult<(Vec<u32>, Vec<usize>)> {
    let mut idx = Vec::with_capacity(raw.len());
    let mut start = Vec::with_capacity(steps + 1);
    start.push(0);
    let mut row = Vec::with_capacity(k);
    for t in 0..steps {
        row.clear();
        row.extend(feature_indices(
            &raw[t * k..(t + 1) * k],
            &format!("{name}[{t}]"),
        )?);
        if row.windows(2).any(|w| w[0] == w[1]) {
            return Err(PyValueError::new_err(format!(
                "{name}[{t}] lists a feature twice; give each active feature once"
            )));
        }
        idx.extend_from_slice(&row);
        start.push(idx.len());
    }
    Ok((idx, start))
}

/// What the study returns, flat: errors [S, E], θ_final [S, n], recorded weights [S, E, k].
struct Output {
    errors: Vec<f64>,
    theta: Vec<f64>,
    recorded: Vec<f64>,
    saturations: Vec<u64>,
    n_eval: usize,
}

fn run_generic<N: Numerics>(
    n_state: usize,
    n_actions: usize,
    stream: &Stream,
    settings: &[Setting],
    metrics: &[Metric],
    eval_at: &[bool],
    record: &[usize],
) -> Result<Output, String> {
    let n = n_state
        .checked_mul(n_actions)
        .ok_or("n_state_features × n_actions overflows; use fewer features")?;
    let mut sat = Saturations::default();
    let r_wide: Vec<N::Wide> = stream
        .r_tp1
        .iter()
        .map(|&r| N::wide_from_f64(r, &mut sat))
        .collect();
    let mut behaviour = Vec::with_capacity(stream.steps);
    for (t, &b) in stream.b_t.iter().enumerate() {
        behaviour.push(Behaviour::<N>::from_f64(b).map_err(|e| format!("b_t[{t}]: {e}"))?);
    }
    let n_eval = eval_at.iter().filter(|&&e| e).count();
    let max_active = (0..stream.steps)
        .map(|t| stream.x_t_start[t + 1] - stream.x_t_start[t])
        .max()
        .unwrap_or(0);
    // Room for every feature at once plus one step's features: the trace never evicts.
    let capacity = n.saturating_add(max_active);
    let mut theta_out = Vec::new();
    theta_out
        .try_reserve_exact(settings.len().saturating_mul(n))
        .map_err(|_| {
            format!(
                "θ of {} settings × {n} features cannot be allocated; use fewer settings or \
                 features",
                settings.len()
            )
        })?;
    let mut out = Output {
        errors: Vec::with_capacity(settings.len() * n_eval),
        theta: theta_out,
        recorded: Vec::with_capacity(settings.len() * n_eval * record.len()),
        saturations: Vec::with_capacity(settings.len()),
        n_eval,
    };
    for (k, s) in settings.iter().enumerate() {
        let mut learner = Learner::<N, VecStorage<N>>::new(
            &s.config,
            n_state,
            n_actions,
            VecStorage::for_learner(&s.config, n_state, n_actions, capacity)
                .map_err(|e| format!("setting {k}: {e}"))?,
        )
        .map_err(|e| format!("setting {k}: {e}"))?;
        if let Some(t0) = &s.theta_0 {
            let (theta, _) = learner.weights_mut();
            for (dst, &v) in theta.iter_mut().zip(t0) {
                *dst = N::theta_from_f64(v, &mut sat);
            }
        }
        let metric = &metrics[s.metric];
        for t in 0..stream.steps {
            let tr = Transition {
                x_t: FeatureView::binary(&stream.x_t[stream.x_t_start[t]..stream.x_t_start[t + 1]]),
                a_t: stream.a_t[t],
                r_tp1: r_wide[t],
                x_tp1: FeatureView::binary(
                    &stream.x_tp1[stream.x_tp1_start[t]..stream.x_tp1_start[t + 1]],
                ),
                terminal: stream.terminal[t],
                behaviour: behaviour[t],
            };
            learner
                .update(&tr)
                .map_err(|e| format!("setting {k}, step {t}: {e}"))?;
            if eval_at[t] {
                let theta = learner.theta();
                out.errors.push(metric.value::<N>(theta));
                out.recorded
                    .extend(record.iter().map(|&j| N::theta_to_f64(theta[j])));
            }
        }
        out.theta
            .extend(learner.theta().iter().map(|&x| N::theta_to_f64(x)));
        out.saturations.push(learner.saturations().total());
    }
    Ok(out)
}

/// Which loop runs a study.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Engine {
    /// One `Sweep` over all settings (f64, GQ(λ) with fixed targets, one trace kind).
    Sweep,
    /// One `Learner` per setting.
    Learners,
}

fn sweep_runs(fixed: bool, settings: &[Setting]) -> bool {
    !fixed
        && settings.iter().all(|s| Sweep::supports(&s.config))
        && settings
            .first()
            .is_some_and(|f| settings.iter().all(|s| s.config.trace == f.config.trace))
}

/// The study as `run_generic::<F64>` computes it, every setting at once: each setting's θ is its
/// learner's bit for bit, and the errors are the same sums in the same order.
fn run_sweep(
    n_state: usize,
    n_actions: usize,
    stream: &Stream,
    settings: &[Setting],
    metrics: &[Metric],
    eval_at: &[bool],
    record: &[usize],
) -> Result<Output, String> {
    let s = settings.len();
    let n = n_state * n_actions;
    let configs: Vec<LearnerConfig> = settings.iter().map(|x| x.config).collect();
    let mut work = vec![0.0; Sweep::workspace_len(s, n_state, n_actions)];
    let mut active = vec![false; n];
    let mut sweep = Sweep::new(&configs, n_state, n_actions, &mut work, &mut active)
        .map_err(|e| e.to_string())?;
    {
        let theta = sweep.theta_mut();
        for (k, st) in settings.iter().enumerate() {
            if let Some(t0) = &st.theta_0 {
                for (j, &v) in t0.iter().enumerate() {
                    theta[j * s + k] = v;
                }
            }
        }
    }
    let n_eval = eval_at.iter().filter(|&&e| e).count();
    // One error matrix for every setting (each with its own h): evaluate all settings per row.
    let shared = metrics.iter().all(|m| m.same_matrix(&metrics[0]));
    let rows = metrics[0].h.len();
    let h_by_row: Vec<f64> = if shared {
        (0..rows)
            .flat_map(|r| settings.iter().map(move |st| metrics[st.metric].h[r]))
            .collect()
    } else {
        Vec::new()
    };
    // Rows where some setting's h is not exactly +0 (or -0) count even without terms.
    let live_row: Vec<bool> = (0..if shared { rows } else { 0 })
        .map(|r| h_by_row[r * s..(r + 1) * s].iter().any(|&x| x != 0.0))
        .collect();
    let mut v = vec![0.0; s];
    let mut total = vec![0.0; s];
    let mut errors = vec![0.0; s * n_eval];
    let mut recorded = vec![0.0; s * n_eval * record.len()];
    let mut at = 0;
    // eval_at has one entry per step.
    for (t, &evaluate) in eval_at.iter().enumerate().take(stream.steps) {
        sweep
            .update(&SweepStep {
                x_t: &stream.x_t[stream.x_t_start[t]..stream.x_t_start[t + 1]],
                a_t: stream.a_t[t],
                r_tp1: stream.r_tp1[t],
                x_tp1: &stream.x_tp1[stream.x_tp1_start[t]..stream.x_tp1_start[t + 1]],
                terminal: stream.terminal[t],
                behaviour: stream.b_t[t],
            })
            .map_err(|e| format!("step {t}: {e}"))?;
        if !evaluate {
            continue;
        }
        if shared {
            // ‖h + Mθ‖ as Metric::value sums it: rows in order, each row's terms in order.
            let m = &metrics[0];
            total.fill(0.0);
            for r in 0..rows {
                let h = &h_by_row[r * s..(r + 1) * s];
                let (first, last) = (m.row_start[r], m.row_start[r + 1]);
                if last == first && !live_row[r] {
                    // v = h = 0 for every setting: total += 0 · 0 leaves total (≥ +0) as is.
                    continue;
                }
                if last == first + 1 {
                    // One term (a tabular row), in one pass.
                    let val = m.vals[first];
                    let th = sweep.theta_row(m.cols[first]);
                    for ((tot, &hk), &t) in total.iter_mut().zip(h).zip(th) {
                        let x = hk + val * t;
                        *tot += x * x;
                    }
                    continue;
                }
                v.copy_from_slice(h);
                for i in first..last {
                    let val = m.vals[i];
                    for (x, &th) in v.iter_mut().zip(sweep.theta_row(m.cols[i])) {
                        *x += val * th;
                    }
                }
                for (tot, &x) in total.iter_mut().zip(&v) {
                    *tot += x * x;
                }
            }
            for tot in total.iter_mut() {
                *tot = tot.sqrt();
            }
            for (k, &tot) in total.iter().enumerate() {
                errors[k * n_eval + at] = tot;
            }
        } else {
            let mut theta = vec![0.0; n];
            for (k, st) in settings.iter().enumerate() {
                for (j, th) in theta.iter_mut().enumerate() {
                    *th = sweep.theta(k, j);
                }
                errors[k * n_eval + at] = metrics[st.metric].value::<F64>(&theta);
            }
        }
        for k in 0..s {
            for (i, &j) in record.iter().enumerate() {
                recorded[(k * n_eval + at) * record.len() + i] = sweep.theta(k, j);
            }
        }
        at += 1;
    }
    let mut theta = Vec::with_capacity(s * n);
    for k in 0..s {
        theta.extend((0..n).map(|j| sweep.theta(k, j)));
    }
    Ok(Output {
        errors,
        theta,
        recorded,
        // f64 never saturates.
        saturations: vec![0; s],
        n_eval,
    })
}

fn get<'py, T: FromPyObjectOwned<'py>>(
    d: &Bound<'py, PyDict>,
    key: &str,
    default: Option<T>,
    k: usize,
) -> PyResult<T> {
    match d.get_item(key)? {
        Some(v) if !v.is_none() => v.extract().map_err(|_| {
            PyValueError::new_err(format!("settings[{k}][{key:?}] has the wrong type"))
        }),
        _ => default.ok_or_else(|| {
            PyValueError::new_err(format!("settings[{k}] needs {key:?}; add it to the dict"))
        }),
    }
}

/// Runs every setting over one shared stream and evaluates θ as it learns.
///
/// The stream is as `Learner.run` takes it, binary features only: x_t, x_tp1 int [T, K] (pad
/// -1), a_t int [T], r_tp1 float [T], terminal bool [T], b_t float [T]. `settings` is a list
/// of dicts: lam, alpha_theta (required), kind ("gq"), alpha_w (0), target (None = greedy),
/// trace ("accumulating"), trace_threshold, seed (0), theta_0 (zeros), metric (0). `metrics`
/// is a list of (M [r, n], h [r]) pairs; a setting's error after a step is ‖h + Mθ‖ with its
/// metric. θ is evaluated after every `eval_every`-th step, or after each step index in
/// `eval_at` (ascending). Returns dict(errors [S, E], theta [S, n] (final), saturations [S],
/// and with `record_features`, weights [S, E, len(record_features)] at the same points).
/// `engine`: "auto" runs f64 GQ(λ) settings with fixed targets and one trace kind together in
/// one sweep (the same numbers, bit for bit) and anything else one learner per setting;
/// "sweep" or "learners" asks for one of the two.
#[pyfunction]
#[pyo3(signature = (n_state_features, n_actions, gamma, x_t, a_t, r_tp1, x_tp1, terminal, b_t,
    settings, metrics, eval_every=1, eval_at=None, record_features=None, scalar="f64",
    engine="auto"))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn run_study<'py>(
    py: Python<'py>,
    n_state_features: usize,
    n_actions: usize,
    gamma: f64,
    x_t: &Bound<'py, PyAny>,
    a_t: &Bound<'py, PyAny>,
    r_tp1: &Bound<'py, PyAny>,
    x_tp1: &Bound<'py, PyAny>,
    terminal: &Bound<'py, PyAny>,
    b_t: &Bound<'py, PyAny>,
    settings: Vec<Bound<'py, PyDict>>,
    metrics: Vec<(Bound<'py, PyAny>, Bound<'py, PyAny>)>,
    eval_every: usize,
    eval_at: Option<&Bound<'py, PyAny>>,
    record_features: Option<Vec<usize>>,
    scalar: &str,
    engine: &str,
) -> PyResult<Bound<'py, PyDict>> {
    let fixed = scalar_is_fixed(scalar)?;
    if !matches!(engine, "auto" | "sweep" | "learners") {
        return Err(PyValueError::new_err(format!(
            "engine={engine:?} is not known; use \"auto\", \"sweep\" or \"learners\""
        )));
    }
    let n = n_state_features
        .checked_mul(n_actions)
        .filter(|&n| n > 0)
        .ok_or_else(|| PyValueError::new_err("n_state_features * n_actions must be > 0"))?;
    let (steps, k_t, raw_t) = array2::<i64>(py, x_t, "int64", "x_t")?;
    let (steps_tp1, k_tp1, raw_tp1) = array2::<i64>(py, x_tp1, "int64", "x_tp1")?;
    let a_raw = array1_i64(py, a_t, "a_t")?;
    let r_tp1 = array1_f64(py, r_tp1, "r_tp1")?;
    let terminal = array1_bool(py, terminal, "terminal")?;
    let b_t = array1_f64(py, b_t, "b_t")?;
    if steps_tp1 != steps
        || a_raw.len() != steps
        || r_tp1.len() != steps
        || terminal.len() != steps
        || b_t.len() != steps
    {
        return Err(PyValueError::new_err(format!(
            "x_t has {steps} rows; x_tp1, a_t, r_tp1, terminal and b_t need one entry per row"
        )));
    }
    let mut a = Vec::with_capacity(steps);
    for (t, &x) in a_raw.iter().enumerate() {
        a.push(
            usize::try_from(x)
                .map_err(|_| PyValueError::new_err(format!("a_t[{t}] = {x}; actions are >= 0")))?,
        );
    }
    let (x_t, x_t_start) = rows_of(&raw_t, k_t, steps, "x_t")?;
    let (x_tp1, x_tp1_start) = rows_of(&raw_tp1, k_tp1, steps, "x_tp1")?;
    let stream = Stream {
        steps,
        x_t,
        x_t_start,
        x_tp1,
        x_tp1_start,
        a_t: a,
        r_tp1,
        terminal,
        b_t,
    };

    let mut metric_list = Vec::with_capacity(metrics.len());
    for (i, (m, h)) in metrics.iter().enumerate() {
        let (r, c, data) = array2::<f64>(py, m, "float64", &format!("metrics[{i}] M"))?;
        let h = array1_f64(py, h, &format!("metrics[{i}] h"))?;
        if c != n || h.len() != r {
            return Err(PyValueError::new_err(format!(
                "metrics[{i}]: M is ({r}, {c}) and h has {}; M needs {n} columns (one per \
                 state-action feature) and h one entry per row of M",
                h.len()
            )));
        }
        let mut metric = Metric {
            cols: Vec::new(),
            vals: Vec::new(),
            row_start: vec![0],
            h,
        };
        for row in data.chunks(c.max(1)).take(r) {
            for (j, &v) in row.iter().enumerate() {
                if v != 0.0 {
                    metric.cols.push(j);
                    metric.vals.push(v);
                }
            }
            metric.row_start.push(metric.cols.len());
        }
        metric_list.push(metric);
    }

    let mut parsed = Vec::with_capacity(settings.len());
    for (k, d) in settings.iter().enumerate() {
        let kind: String = get(d, "kind", Some("gq".to_string()), k)?;
        let target: Option<Vec<f64>> = get(d, "target", Some(None), k)?;
        let trace: String = get(d, "trace", Some("accumulating".to_string()), k)?;
        let p = learner_params(
            &kind,
            gamma,
            get(d, "lam", None, k)?,
            get(d, "alpha_theta", None, k)?,
            get(d, "alpha_w", Some(0.0), k)?,
            target,
            Some("given"),
            &trace,
            get(d, "trace_threshold", Some(DEFAULT_TRACE_THRESHOLD), k)?,
            get(d, "seed", Some(0u64), k)?,
            n_actions,
        )?;
        let theta_0: Option<Vec<f64>> = get(d, "theta_0", Some(None), k)?;
        if theta_0.as_ref().is_some_and(|t| t.len() != n) {
            return Err(PyValueError::new_err(format!(
                "settings[{k}][\"theta_0\"] needs {n} entries, one per state-action feature"
            )));
        }
        if theta_0
            .as_ref()
            .is_some_and(|t| t.iter().any(|x| x.is_nan() || x.abs() >= 127.0))
        {
            return Err(PyValueError::new_err(format!(
                "settings[{k}][\"theta_0\"] must be finite and inside the fixed-point range (±128)"
            )));
        }
        let metric: usize = get(d, "metric", Some(0usize), k)?;
        if metric >= metric_list.len() {
            return Err(PyValueError::new_err(format!(
                "settings[{k}] uses metric {metric} but {} metrics were given",
                metric_list.len()
            )));
        }
        parsed.push(Setting {
            config: p.config,
            theta_0,
            metric,
        });
    }

    let mut eval = vec![false; steps];
    match (eval_every, eval_at) {
        (k, None) if k > 0 => {
            for t in (k - 1..steps).step_by(k) {
                eval[t] = true;
            }
        }
        (_, Some(at)) => {
            let at = array1_i64(py, at, "eval_at")?;
            if at.windows(2).any(|w| w[1] <= w[0]) {
                return Err(PyValueError::new_err(
                    "eval_at must be strictly ascending step indices",
                ));
            }
            for &t in &at {
                let t = usize::try_from(t)
                    .ok()
                    .filter(|&t| t < steps)
                    .ok_or_else(|| {
                        PyValueError::new_err(format!(
                            "eval_at holds {t}; step indices lie in [0, {steps})"
                        ))
                    })?;
                eval[t] = true;
            }
        }
        _ => {
            return Err(PyValueError::new_err(
                "eval_every must be >= 1 (or give eval_at)",
            ))
        }
    }
    let record = record_features.unwrap_or_default();
    if let Some(&bad) = record.iter().find(|&&j| j >= n) {
        return Err(PyValueError::new_err(format!(
            "record_features holds {bad}; feature indices lie in [0, {n})"
        )));
    }

    let engine =
        match engine {
            "learners" => Engine::Learners,
            _ if sweep_runs(fixed, &parsed) => Engine::Sweep,
            "sweep" => return Err(PyValueError::new_err(
                "engine=\"sweep\" runs f64 GQ(λ) settings (kind \"gq\") with fixed targets and \
                 one trace kind; use engine=\"auto\" for other studies",
            )),
            _ => Engine::Learners,
        };
    let out = py
        .detach(|| {
            if engine == Engine::Sweep {
                run_sweep(
                    n_state_features,
                    n_actions,
                    &stream,
                    &parsed,
                    &metric_list,
                    &eval,
                    &record,
                )
            } else if fixed {
                run_generic::<Fixed>(
                    n_state_features,
                    n_actions,
                    &stream,
                    &parsed,
                    &metric_list,
                    &eval,
                    &record,
                )
            } else {
                run_generic::<F64>(
                    n_state_features,
                    n_actions,
                    &stream,
                    &parsed,
                    &metric_list,
                    &eval,
                    &record,
                )
            }
        })
        .map_err(PyValueError::new_err)?;
    let s = parsed.len();
    let d = PyDict::new(py);
    d.set_item(
        "errors",
        Array2::from_shape_vec((s, out.n_eval), out.errors)
            .map_err(value_error)?
            .into_pyarray(py),
    )?;
    d.set_item(
        "theta",
        Array2::from_shape_vec((s, n), out.theta)
            .map_err(value_error)?
            .into_pyarray(py),
    )?;
    d.set_item("saturations", PyArray1::from_vec(py, out.saturations))?;
    if !record.is_empty() {
        let w = numpy::ndarray::Array3::from_shape_vec((s, out.n_eval, record.len()), out.recorded)
            .map_err(value_error)?;
        d.set_item("weights", w.into_pyarray(py))?;
    }
    Ok(d)
}
