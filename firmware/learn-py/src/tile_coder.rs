//! `critter_learn.TileCoder`: the thesis tile coder.

use super::*;

/// Joint grid tilings over k raw inputs, plus last action and bias (thesis §5.2.5).
#[pyclass(name = "TileCoder", module = "critter_learn", frozen)]
#[derive(Clone)]
pub(crate) struct PyTileCoder {
    pub(crate) coder: TileCoder,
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
