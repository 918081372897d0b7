//! Data matrices in files (CSV with an optional header row, or `.npy` 2-D little-endian
//! float64 in C or Fortran order), the inputs of `lfd bgmm fit` and `predict`, and the CSV
//! `predict` writes. Here rather than in the `policy` crate, which does no file I/O.
//!
//! Fitted models are not written here: `policy::BayesianGmm` is serde, and model files go
//! through the one file codec of this crate ([`crate::FileKind::BgmmModel`]), which records
//! the format inside the file; call `policy::BayesianGmm::validate` after decoding.
//!
//! Data errors name the place: `line 18 (data row 16), column 3 is NaN` (lines count from 1 as
//! in an editor, data rows and columns from 0 as in `--inputs`).

use std::path::Path;

use nalgebra::DMatrix;

/// An error reading or parsing a data matrix; every message names the file.
#[derive(Debug, thiserror::Error)]
pub enum MatrixError {
    /// A value that is NaN or infinite: every data value must be finite.
    #[error("non-finite value in {context}")]
    NonFinite {
        /// The file, row and column.
        context: String,
    },
    /// Reading the file failed.
    #[error("I/O error on {path}: {cause}")]
    Io {
        /// The file.
        path: String,
        /// The underlying error (shown in the message, so not also chained as a source).
        cause: std::io::Error,
    },
    /// The file could not be parsed (not UTF-8, ragged rows, a bad `.npy` header, ...).
    #[error("cannot read {path}: {reason}")]
    Format {
        /// The file.
        path: String,
        /// What is wrong with it.
        reason: String,
    },
}

/// Short alias for this module's results.
pub type Result<T, E = MatrixError> = std::result::Result<T, E>;

fn fmt_err(path: &str, reason: impl Into<String>) -> MatrixError {
    MatrixError::Format {
        path: path.to_string(),
        reason: reason.into(),
    }
}

fn io_err(path: &Path, cause: std::io::Error) -> MatrixError {
    MatrixError::Io {
        path: path.display().to_string(),
        cause,
    }
}

fn extension(path: &Path) -> String {
    path.extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase()
}

/// Reads an `N x d` data matrix (one point per row): `.npy` by extension, CSV otherwise.
pub fn read_matrix(path: &Path) -> Result<DMatrix<f64>> {
    let bytes = std::fs::read(path).map_err(|e| io_err(path, e))?;
    let name = path.display().to_string();
    if extension(path) == "npy" {
        parse_npy(&bytes, &name)
    } else {
        let text = String::from_utf8(bytes)
            .map_err(|_| fmt_err(&name, "not UTF-8 text: give a CSV or a .npy file"))?;
        parse_csv(&text, &name)
    }
}

/// Parses comma-separated numbers; the first non-empty line is a header if any of its cells
/// is not a number. Empty lines are skipped. Every value must be finite.
pub fn parse_csv(text: &str, name: &str) -> Result<DMatrix<f64>> {
    let mut rows: Vec<Vec<f64>> = Vec::new();
    let mut width: Option<(usize, usize)> = None; // (columns, line of the first data row)
    let mut first = true;
    for (idx, line) in text.lines().enumerate() {
        let line_no = idx + 1;
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        if first {
            first = false;
            if cells.iter().any(|c| c.parse::<f64>().is_err()) {
                continue; // header row
            }
        }
        let r = rows.len();
        match width {
            None => width = Some((cells.len(), line_no)),
            Some((w, l0)) if w != cells.len() => {
                return Err(fmt_err(
                    name,
                    format!(
                        "ragged rows: line {line_no} (data row {r}) has {} columns but line {l0} \
                         has {w}; every row needs the same number of columns",
                        cells.len()
                    ),
                ));
            }
            _ => {}
        }
        let mut row = Vec::with_capacity(cells.len());
        for (c, cell) in cells.iter().enumerate() {
            let v: f64 = cell.parse().map_err(|_| {
                fmt_err(
                    name,
                    format!(
                        "line {line_no} (data row {r}), column {c}: cannot parse {cell:?} as a \
                         number"
                    ),
                )
            })?;
            if !v.is_finite() {
                return Err(MatrixError::NonFinite {
                    context: format!(
                        "{name}: line {line_no} (data row {r}), column {c} is {v}; remove or fix \
                         that row"
                    ),
                });
            }
            row.push(v);
        }
        rows.push(row);
    }
    let Some((w, _)) = width else {
        return Err(fmt_err(name, "no data rows"));
    };
    Ok(DMatrix::from_fn(rows.len(), w, |i, j| rows[i][j]))
}

fn header_value<'a>(header: &'a str, key: &str) -> Option<&'a str> {
    let pos = header.find(&format!("'{key}'"))?;
    let rest = &header[pos + key.len() + 2..];
    let rest = rest.trim_start().strip_prefix(':')?.trim_start();
    Some(rest)
}

/// Parses a `.npy` file holding a 2-D little-endian float64 array (C or Fortran order).
pub fn parse_npy(bytes: &[u8], name: &str) -> Result<DMatrix<f64>> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(fmt_err(name, "not a .npy file (bad magic bytes)"));
    }
    let major = bytes[6];
    let (hlen, start) = match major {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 => {
            if bytes.len() < 12 {
                return Err(fmt_err(name, "truncated .npy header"));
            }
            (
                u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
                12,
            )
        }
        v => {
            return Err(fmt_err(
                name,
                format!(".npy format version {v} is not supported"),
            ));
        }
    };
    let header = bytes
        .get(start..start + hlen)
        .ok_or_else(|| fmt_err(name, "truncated .npy header"))?;
    let header = std::str::from_utf8(header).map_err(|_| fmt_err(name, "bad .npy header"))?;
    let descr =
        header_value(header, "descr").ok_or_else(|| fmt_err(name, "no 'descr' in header"))?;
    let descr = descr.split(['\'', '"']).nth(1).unwrap_or("");
    if descr != "<f8" {
        return Err(fmt_err(
            name,
            format!(
                "dtype {descr:?} is not supported: save the array as little-endian float64 '<f8'"
            ),
        ));
    }
    let fortran = header_value(header, "fortran_order")
        .ok_or_else(|| fmt_err(name, "no 'fortran_order' in header"))?
        .starts_with("True");
    let shape =
        header_value(header, "shape").ok_or_else(|| fmt_err(name, "no 'shape' in header"))?;
    let inner = shape
        .strip_prefix('(')
        .and_then(|s| s.split(')').next())
        .ok_or_else(|| fmt_err(name, "bad 'shape' in header"))?;
    let dims: Vec<usize> = inner
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<usize>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| fmt_err(name, "bad 'shape' in header"))?;
    if dims.len() != 2 {
        return Err(fmt_err(
            name,
            format!(
                "the array has {} dimensions: give a 2-D array (points x columns)",
                dims.len()
            ),
        ));
    }
    let (n, d) = (dims[0], dims[1]);
    let data = &bytes[start + hlen..];
    let need = n.checked_mul(d).and_then(|v| v.checked_mul(8));
    if need != Some(data.len()) {
        return Err(fmt_err(
            name,
            format!(
                "truncated or oversized .npy data: shape ({n}, {d}) needs {} bytes, found {}",
                need.map_or_else(|| "too many".to_string(), |v| v.to_string()),
                data.len()
            ),
        ));
    }
    let vals: Vec<f64> = data
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
        .collect();
    let m = if fortran {
        DMatrix::from_column_slice(n, d, &vals)
    } else {
        DMatrix::from_row_slice(n, d, &vals)
    };
    for i in 0..n {
        for j in 0..d {
            if !m[(i, j)].is_finite() {
                return Err(MatrixError::NonFinite {
                    context: format!(
                        "{name}: row {i}, column {j} is {}; remove or fix that row",
                        m[(i, j)]
                    ),
                });
            }
        }
    }
    Ok(m)
}

/// Encodes a matrix as a version 1.0 `.npy` file (`'<f8'`, C or Fortran order).
pub fn write_npy(m: &DMatrix<f64>, fortran_order: bool) -> Vec<u8> {
    let (n, d) = m.shape();
    let mut header = format!(
        "{{'descr': '<f8', 'fortran_order': {}, 'shape': ({n}, {d}), }}",
        if fortran_order { "True" } else { "False" }
    );
    let total = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - total % 64) % 64));
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + n * d * 8);
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    if fortran_order {
        for v in m.iter() {
            out.extend_from_slice(&v.to_le_bytes());
        }
    } else {
        for i in 0..n {
            for j in 0..d {
                out.extend_from_slice(&m[(i, j)].to_le_bytes());
            }
        }
    }
    out
}

/// CSV text with a header row; values printed with full precision (`{:?}` round-trips).
pub fn to_csv(header: &[String], m: &DMatrix<f64>) -> String {
    let mut s = header.join(",");
    s.push('\n');
    for i in 0..m.nrows() {
        let row: Vec<String> = (0..m.ncols()).map(|j| format!("{:?}", m[(i, j)])).collect();
        s.push_str(&row.join(","));
        s.push('\n');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_with_and_without_header() {
        let m = parse_csv("a,b\n1,2\n3,4.5\n", "t").unwrap();
        assert_eq!(m.shape(), (2, 2));
        assert_eq!(m[(1, 1)], 4.5);
        let m = parse_csv("1,2\n\n3,4\n", "t").unwrap();
        assert_eq!(m.shape(), (2, 2));
    }

    #[test]
    fn csv_errors_name_the_place() {
        let e = parse_csv("x,y\n1,2\n3,NaN\n", "t").unwrap_err().to_string();
        assert!(e.contains("line 3 (data row 1), column 1 is NaN"), "{e}");
        let e = parse_csv("1,2\n3\n", "t").unwrap_err().to_string();
        assert!(e.contains("line 2") && e.contains("ragged"), "{e}");
        let e = parse_csv("1,2\n3,abc\n", "t").unwrap_err().to_string();
        assert!(
            e.contains("line 2 (data row 1), column 1") && e.contains("abc"),
            "{e}"
        );
        assert!(parse_csv("a,b\n", "t").is_err());
    }

    #[test]
    fn npy_round_trip_c_and_fortran() {
        let m = DMatrix::from_fn(5, 3, |i, j| i as f64 * 10.0 + j as f64 + 0.25);
        for f in [false, true] {
            let b = write_npy(&m, f);
            assert_eq!((b.len() - m.len() * 8) % 64, 0);
            assert_eq!(parse_npy(&b, "t").unwrap(), m);
            let e = parse_npy(&b[..b.len() - 3], "t").unwrap_err();
            assert!(matches!(e, MatrixError::Format { .. }));
        }
    }

    #[test]
    fn npy_known_bytes_from_numpy() {
        // np.save of np.array([[1., 2.], [3., 4.]]) (numpy 2.x), C order.
        let mut b = b"\x93NUMPY\x01\x00v\x00".to_vec();
        let mut h = "{'descr': '<f8', 'fortran_order': False, 'shape': (2, 2), }".to_string();
        h.push_str(&" ".repeat(118 - h.len() - 1));
        h.push('\n');
        b.extend_from_slice(h.as_bytes());
        for v in [1.0f64, 2.0, 3.0, 4.0] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        let m = parse_npy(&b, "t").unwrap();
        assert_eq!(m, DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 3.0, 4.0]));
        assert_eq!(write_npy(&m, false), b);
    }

    #[test]
    fn npy_rejects_other_dtypes_and_shapes() {
        let b = write_npy(&DMatrix::from_element(2, 2, 1.0), false);
        let replace = |from: &[u8], to: &[u8]| {
            let i = b.windows(from.len()).position(|w| w == from).unwrap();
            let mut c = b.clone();
            c[i..i + to.len()].copy_from_slice(to);
            c
        };
        let e = parse_npy(&replace(b"<f8", b">f8"), "t")
            .unwrap_err()
            .to_string();
        assert!(e.contains("'<f8'"), "{e}");
        let e = parse_npy(&replace(b"(2, 2)", b"(4,)  "), "t")
            .unwrap_err()
            .to_string();
        assert!(e.contains("2-D"), "{e}");
    }
}
