//! Reading the committed JSON reference fixtures (scikit-learn, SciPy) in the tests: a
//! file of `tests/fixtures/`, vectors and matrices from JSON arrays. Shared by the `policy`
//! tests and `lfd_tasks`' recipe test (through `#[path]`).
#![allow(dead_code)]

use nalgebra::DMatrix;
use serde_json::Value;

/// The JSON file `path` (absolute, e.g. from `env!("CARGO_MANIFEST_DIR")`).
pub fn read(path: &str) -> Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{path}: {e}"))
}

/// A JSON array of numbers.
pub fn vec_f(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// A JSON array of rows.
pub fn mat(v: &Value) -> DMatrix<f64> {
    let rows: Vec<Vec<f64>> = v.as_array().unwrap().iter().map(vec_f).collect();
    DMatrix::from_fn(rows.len(), rows[0].len(), |i, j| rows[i][j])
}
