//! Conversion of Python inputs (array-likes, dicts of weights) into the learner core's types, with errors that name the fix.

use super::*;

pub(crate) fn value_error(e: impl core::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

pub(crate) fn scalar_is_fixed(scalar: &str) -> PyResult<bool> {
    match scalar {
        "f64" => Ok(false),
        "fixed" => Ok(true),
        other => Err(PyValueError::new_err(format!(
            "scalar={other:?} is not known; use \"f64\" or \"fixed\""
        ))),
    }
}

/// Any array-like as a contiguous numpy array of the given dtype.
pub(crate) fn as_numpy<'py>(
    py: Python<'py>,
    obj: &Bound<'py, PyAny>,
    dtype: &str,
) -> PyResult<Bound<'py, PyAny>> {
    py.import("numpy")?
        .call_method1("ascontiguousarray", (obj, dtype))
}

pub(crate) fn array1_i64<'py>(
    py: Python<'py>,
    obj: &Bound<'py, PyAny>,
    name: &str,
) -> PyResult<Vec<i64>> {
    refuse_fractions(py, obj, name)?;
    let arr = as_numpy(py, obj, "int64")?;
    let arr: PyReadonlyArray1<i64> = arr
        .extract()
        .map_err(|_| PyValueError::new_err(format!("{name} must be a 1-D integer array")))?;
    Ok(arr.as_slice()?.to_vec())
}

pub(crate) fn array1_f64<'py>(
    py: Python<'py>,
    obj: &Bound<'py, PyAny>,
    name: &str,
) -> PyResult<Vec<f64>> {
    let arr = as_numpy(py, obj, "float64")?;
    let arr: PyReadonlyArray1<f64> = arr
        .extract()
        .map_err(|_| PyValueError::new_err(format!("{name} must be a 1-D float array")))?;
    Ok(arr.as_slice()?.to_vec())
}

pub(crate) fn array1_bool<'py>(
    py: Python<'py>,
    obj: &Bound<'py, PyAny>,
    name: &str,
) -> PyResult<Vec<bool>> {
    let arr = as_numpy(py, obj, "bool")?;
    let arr: PyReadonlyArray1<bool> = arr
        .extract()
        .map_err(|_| PyValueError::new_err(format!("{name} must be a 1-D boolean array")))?;
    Ok(arr.as_slice()?.to_vec())
}

/// An error for a float array-like with a value that is not a whole number (an index of 1.7,
/// say), which numpy's cast to int64 would cut to 1 without a word.
fn refuse_fractions<'py>(py: Python<'py>, obj: &Bound<'py, PyAny>, name: &str) -> PyResult<()> {
    let np = py.import("numpy")?;
    let arr = np.call_method1("asarray", (obj,))?;
    let kind: String = arr.getattr("dtype")?.getattr("kind")?.extract()?;
    if kind != "f" && kind != "c" {
        return Ok(());
    }
    let whole: bool = np
        .call_method1(
            "all",
            (np.call_method1("equal", (&arr, np.call_method1("trunc", (&arr,))?))?,),
        )?
        .extract()?;
    if whole {
        return Ok(());
    }
    Err(PyValueError::new_err(format!(
        "{name} holds a value that is not a whole number; pass integers"
    )))
}

/// A 2-D array as (rows, columns, row-major values).
pub(crate) fn array2<'py, T: numpy::Element + Copy>(
    py: Python<'py>,
    obj: &Bound<'py, PyAny>,
    dtype: &str,
    name: &str,
) -> PyResult<(usize, usize, Vec<T>)> {
    if dtype == "int64" {
        refuse_fractions(py, obj, name)?;
    }
    let arr = as_numpy(py, obj, dtype)?;
    let arr: PyReadonlyArray2<T> = arr
        .extract()
        .map_err(|_| PyValueError::new_err(format!("{name} must be a 2-D {dtype} array")))?;
    let shape = arr.shape().to_vec();
    Ok((shape[0], shape[1], arr.as_slice()?.to_vec()))
}

pub(crate) fn feature_indices(raw: &[i64], name: &str) -> PyResult<Vec<u32>> {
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
pub(crate) fn fill_row<N: Numerics>(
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

pub(crate) fn saturations_dict<'py>(
    py: Python<'py>,
    s: &Saturations,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("theta", s.theta)?;
    d.set_item("w", s.w)?;
    d.set_item("trace", s.trace)?;
    d.set_item("wide", s.wide)?;
    Ok(d)
}

/// Converts float64 weights into a learner's weight array (θ or w). A wrong length, or a value
/// outside the scalar type's range (`range`, counted as a saturation), is refused.
pub(crate) fn fill_weights<T>(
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

pub(crate) fn raw_sensors(raw: &[i64]) -> PyResult<Vec<i32>> {
    raw.iter()
        .map(|&v| {
            i32::try_from(v).map_err(|_| {
                PyValueError::new_err(format!("raw sensor value {v} does not fit in 32 bits"))
            })
        })
        .collect()
}
