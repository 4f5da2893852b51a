//! `critter_learn.Bank`: learners sharing one tile coder, the firmware's `Bank::step` on the host.

use super::*;

pub(crate) fn build_bank<N: Numerics>(
    coder: &TileCoder,
    learners: &[BankLearnerConfig],
    trace_capacity: usize,
) -> PyResult<HostBank<N>> {
    let n_state = coder.n_state_features();
    let n_actions = coder.n_actions();
    let mut slots = Vec::with_capacity(learners.len());
    for cfg in learners {
        let storage = VecStorage::for_learner(&cfg.learner, n_state, n_actions, trace_capacity)?;
        let learner =
            Learner::new(&cfg.learner, n_state, n_actions, storage).map_err(value_error)?;
        slots.push(BankSlot::new(learner, cfg.reward).map_err(value_error)?);
    }
    Bank::from_slots(*coder, slots).map_err(value_error)
}

pub(crate) fn bank_run<N: Numerics>(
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

pub(crate) fn learner_configs_from_dicts(
    learners: &[Bound<'_, PyDict>],
    n_actions: usize,
) -> PyResult<Vec<BankLearnerConfig>> {
    let mut out = Vec::new();
    const KEYS: [&str; 11] = [
        "reward",
        "kind",
        "gamma",
        "lam",
        "alpha_theta",
        "alpha_w",
        "target",
        "behaviour",
        "trace",
        "trace_threshold",
        "seed",
    ];
    for (k, d) in learners.iter().enumerate() {
        // A misspelt key would otherwise leave its parameter at the default without a word.
        for key in d.keys() {
            let name: String = key.str()?.extract()?;
            if !KEYS.contains(&name.as_str()) {
                return Err(PyValueError::new_err(format!(
                    "learner {k} has an unknown key {name:?}; the keys are {}",
                    KEYS.join(", ")
                )));
            }
        }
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
#[pyclass(name = "Bank", module = "critter_learn")]
pub(crate) struct PyBank {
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

pub(crate) fn bank_slot<N: Numerics>(
    b: &HostBank<N>,
    i: usize,
) -> PyResult<&BankSlot<N, VecStorage<N>>> {
    let n = b.slots().len();
    b.slots()
        .get(i)
        .ok_or_else(|| PyValueError::new_err(format!("no learner {i}; the bank has {n} (0..{n})")))
}

pub(crate) fn bank_slot_mut<N: Numerics>(
    b: &mut HostBank<N>,
    i: usize,
) -> PyResult<&mut BankSlot<N, VecStorage<N>>> {
    let n = b.slots().len();
    b.slots_mut()
        .get_mut(i)
        .ok_or_else(|| PyValueError::new_err(format!("no learner {i}; the bank has {n} (0..{n})")))
}
