//! Checked deserialisation of `DMatrix<f64>` fields, for `#[serde(deserialize_with = ..)]`.
//!
//! nalgebra serialises a matrix as `[data, nrows, ncols]` (data column-major) and, when
//! deserialising, compares `nrows * ncols` with the data's length unchecked: a file claiming a
//! `2^33 x 2^33` matrix overflows the product, a panic with overflow checks on (the release
//! profile of this workspace), a wrong size check without. [`deserialize`] reads the same
//! layout, so files are unchanged, and refuses such a matrix with an error.

use nalgebra::DMatrix;
use serde::de::{Deserialize, Deserializer, Error};

/// A `DMatrix<f64>` in nalgebra's layout, its size checked without overflow.
pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<DMatrix<f64>, D::Error> {
    let (data, nrows, ncols): (Vec<f64>, usize, usize) = Deserialize::deserialize(d)?;
    match nrows.checked_mul(ncols) {
        Some(n) if n == data.len() => Ok(DMatrix::from_vec(nrows, ncols, data)),
        _ => Err(D::Error::custom(format!(
            "a {nrows} x {ncols} matrix with {} entries",
            data.len()
        ))),
    }
}

/// A `Vec<DMatrix<f64>>`, each matrix as [`deserialize`].
pub fn deserialize_vec<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<DMatrix<f64>>, D::Error> {
    struct Checked(DMatrix<f64>);
    impl<'de> Deserialize<'de> for Checked {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            deserialize(d).map(Checked)
        }
    }
    let v: Vec<Checked> = Deserialize::deserialize(d)?;
    Ok(v.into_iter().map(|c| c.0).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, serde::Serialize, serde::Deserialize)]
    struct M {
        #[serde(deserialize_with = "deserialize")]
        m: DMatrix<f64>,
        #[serde(deserialize_with = "deserialize_vec")]
        v: Vec<DMatrix<f64>>,
    }

    #[test]
    fn reads_nalgebra_layout_and_refuses_overflowing_sizes() {
        let m = M {
            m: DMatrix::from_row_slice(2, 3, &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]),
            v: vec![DMatrix::identity(2, 2), DMatrix::zeros(0, 4)],
        };
        let json = serde_json::to_string(&m).unwrap();
        let back: M = serde_json::from_str(&json).unwrap();
        assert_eq!((back.m, back.v), (m.m, m.v));
        let huge = "{\"m\": [[], 8589934592, 8589934592], \"v\": []}";
        let e = serde_json::from_str::<M>(huge).unwrap_err().to_string();
        assert!(
            e.contains("8589934592 x 8589934592 matrix with 0 entries"),
            "{e}"
        );
        let short = "{\"m\": [[1.0], 1, 1], \"v\": [[[1.0, 2.0], 2, 2]]}";
        let e = serde_json::from_str::<M>(short).unwrap_err().to_string();
        assert!(e.contains("2 x 2 matrix with 2 entries"), "{e}");
    }
}
