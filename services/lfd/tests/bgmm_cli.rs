//! `lfd bgmm fit|predict` end to end, through the built binary, including every bad input of
//! issue 3 (NaN, ragged rows, wrong column count, K = 0, fewer points than dimensions) and the
//! model files through `lfd_data`'s codec (truncated, wrong kind, old format, missing).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("lfd-bgmm-cli-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn lfd(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_lfd"))
        .args(args)
        .output()
        .unwrap()
}

fn p(path: &Path) -> &str {
    path.to_str().unwrap()
}

/// `lfd bgmm predict --model MODEL --inputs INPUTS --query QUERY` (CSV on stdout).
fn predict(model: &Path, inputs: &str, query: &Path) -> Output {
    lfd(&[
        "bgmm",
        "predict",
        "--model",
        p(model),
        "--inputs",
        inputs,
        "--query",
        p(query),
    ])
}

/// `lfd bgmm fit --data DATA --k K --out OUT` with the default priors.
fn fit(data: &Path, k: &str, out: &Path) -> Output {
    lfd(&["bgmm", "fit", "--data", p(data), "--k", k, "--out", p(out)])
}

/// Two clusters in 3-D: y (column 2) = x0 + x1 on the left, -(x0 + x1) on the right.
fn training_csv(dir: &Path) -> PathBuf {
    let mut s = String::from("x0,x1,y\n");
    for i in 0..200 {
        let t = (i as f64 * 0.37).sin();
        let u = (i as f64 * 0.91).cos();
        let (x0, x1) = if i % 2 == 0 {
            (-4.0 + t, u)
        } else {
            (4.0 + t, u)
        };
        let y = if i % 2 == 0 { x0 + x1 } else { -(x0 + x1) } + 0.05 * (i as f64 * 1.7).sin();
        s.push_str(&format!("{x0},{x1},{y}\n"));
    }
    let path = dir.join("train.csv");
    std::fs::write(&path, s).unwrap();
    path
}

fn fails_with(out: &Output, needles: &[&str]) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "expected failure, got success; stderr: {err}"
    );
    for n in needles {
        assert!(err.contains(n), "stderr lacks {n:?}: {err}");
    }
}

#[test]
fn fit_then_predict_csv() {
    let dir = tmp("ok");
    let data = training_csv(&dir);
    let model = dir.join("m.lfd");
    let out = fit(&data, "4", &model);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let q = dir.join("q.csv");
    std::fs::write(&q, "-4,0\n4,0\n1000,-1000\n").unwrap();
    let pred = dir.join("pred.csv");
    let out = lfd(&[
        "bgmm",
        "predict",
        "--model",
        p(&model),
        "--inputs",
        "0..2",
        "--query",
        p(&q),
        "--out",
        p(&pred),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&pred).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next().unwrap(), "mean_0,cov_0_0,log_px");
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 3);
    assert!((rows[0][0] + 4.0).abs() < 0.5, "left: {:?}", rows[0]);
    assert!((rows[1][0] + 4.0).abs() < 0.5, "right: {:?}", rows[1]);
    assert!(rows[0][1] > 0.0 && rows[0][1] < 0.5);
    // Far away: finite, broad, unlikely.
    assert!(rows[2].iter().all(|v| v.is_finite()));
    assert!(rows[2][1] > rows[0][1] && rows[2][2] < rows[0][2]);
}

#[test]
fn npy_data_and_stdout() {
    let dir = tmp("npy");
    // 2-D points on two clusters, as a C-order '<f8' .npy.
    let n = 120;
    let mut vals = Vec::new();
    for i in 0..n {
        let c = if i % 2 == 0 { -3.0 } else { 3.0 };
        vals.push(c + 0.2 * (i as f64 * 0.7).sin());
        vals.push(2.0 * c + 0.2 * (i as f64 * 1.3).cos());
    }
    let m = policy::nalgebra::DMatrix::from_row_slice(n, 2, &vals);
    let data = dir.join("d.npy");
    std::fs::write(&data, lfd_data::matrix::write_npy(&m, false)).unwrap();
    let model = dir.join("m.lfd");
    let out = lfd(&[
        "bgmm",
        "fit",
        "--data",
        p(&data),
        "--k",
        "3",
        "--prior",
        "dd",
        "--cov-prior",
        "0.1",
        "--seed",
        "3",
        "--out",
        p(&model),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let q = dir.join("q.npy");
    std::fs::write(
        &q,
        lfd_data::matrix::write_npy(
            &policy::nalgebra::DMatrix::from_row_slice(1, 1, &[3.0]),
            true,
        ),
    )
    .unwrap();
    let out = predict(&model, "0", &q);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let row: Vec<f64> = text
        .lines()
        .nth(1)
        .unwrap()
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    assert!((row[0] - 6.0).abs() < 0.5, "{text}");
}

#[test]
fn nan_in_data_names_line_and_column() {
    let dir = tmp("nan");
    let data = dir.join("d.csv");
    std::fs::write(&data, "a,b\n1,2\n3,NaN\n5,6\n").unwrap();
    let out = fit(&data, "1", &dir.join("m.lfd"));
    fails_with(&out, &["line 3 (data row 1), column 1 is NaN"]);
}

#[test]
fn ragged_rows_name_the_line() {
    let dir = tmp("ragged");
    let data = dir.join("d.csv");
    std::fs::write(&data, "1,2,3\n4,5,6\n7,8\n").unwrap();
    let out = fit(&data, "1", &dir.join("m.lfd"));
    fails_with(&out, &["ragged", "line 3 (data row 2) has 2 columns"]);
}

#[test]
fn unparsable_cell_names_line_and_column() {
    let dir = tmp("parse");
    let data = dir.join("d.csv");
    std::fs::write(&data, "1,2\n3,x7\n").unwrap();
    let out = fit(&data, "1", &dir.join("m.lfd"));
    fails_with(&out, &["line 2 (data row 1), column 1", "x7"]);
}

#[test]
fn k_zero_is_refused() {
    let dir = tmp("k0");
    let data = training_csv(&dir);
    let out = fit(&data, "0", &dir.join("m.lfd"));
    fails_with(&out, &["K = 0", "at least 1"]);
}

#[test]
fn fewer_points_than_dimensions_is_refused() {
    let dir = tmp("few");
    let data = dir.join("d.csv");
    std::fs::write(&data, "1,2,3,4\n5,6,7,9\n").unwrap();
    let out = fit(&data, "1", &dir.join("m.lfd"));
    fails_with(
        &out,
        &["2 points in 4 dimensions", "fewer points than dimensions"],
    );
}

#[test]
fn wrong_query_column_count_is_refused() {
    let dir = tmp("cols");
    let data = training_csv(&dir);
    let model = dir.join("m.lfd");
    assert!(fit(&data, "2", &model).status.success());
    let q = dir.join("q.csv");
    std::fs::write(&q, "1,2,3\n").unwrap();
    let out = predict(&model, "0,1", &q);
    fails_with(&out, &["wrong column count", "3 columns", "lists 2"]);
    // An input column that the model does not have.
    let out = predict(&model, "0,5", &q);
    fails_with(&out, &["input column 5 does not exist"]);
    // A malformed --inputs.
    let out = predict(&model, "0;1", &q);
    fails_with(&out, &["--inputs", "0..4"]);
}

/// A fitted model in `dir/m.lfd` and a query of two input columns.
fn fitted(dir: &Path) -> (PathBuf, PathBuf) {
    let data = training_csv(dir);
    let model = dir.join("m.lfd");
    assert!(fit(&data, "2", &model).status.success());
    let q = dir.join("q.csv");
    std::fs::write(&q, "1,2\n").unwrap();
    (model, q)
}

#[test]
fn the_model_file_is_an_lfd_envelope_whatever_its_extension() {
    let dir = tmp("envelope");
    let data = training_csv(&dir);
    // The extension chooses nothing: `.json` gets the same envelope.
    let model = dir.join("m.json");
    assert!(fit(&data, "2", &model).status.success());
    let bytes = std::fs::read(&model).unwrap();
    let m: policy::BayesianGmm =
        lfd_data::decode_file(lfd_data::FileKind::BgmmModel, &bytes, "m.json").unwrap();
    m.validate().unwrap();
    assert_eq!(m.dim(), 3);
    // A failed fit leaves the previous model file as it was.
    assert!(!fit(&data, "0", &model).status.success());
    assert_eq!(std::fs::read(&model).unwrap(), bytes);
}

#[test]
fn corrupt_model_is_a_format_error() {
    let dir = tmp("corrupt");
    let (model, q) = fitted(&dir);
    let bytes = std::fs::read(&model).unwrap();
    std::fs::write(&model, &bytes[..bytes.len() / 2]).unwrap();
    let out = predict(&model, "0..2", &q);
    fails_with(&out, &["--model", "m.lfd: truncated", "write it again"]);
    // A flipped payload byte.
    let mut bad = bytes.clone();
    let i = bad.len() - 5;
    bad[i] ^= 0x01;
    std::fs::write(&model, &bad).unwrap();
    let out = predict(&model, "0..2", &q);
    fails_with(&out, &["m.lfd: checksum mismatch"]);
}

#[test]
fn a_dataset_is_not_a_model() {
    let dir = tmp("dataset");
    let (_, q) = fitted(&dir);
    let mut d = lfd_data::Dataset::new("t", None, &["a"], &["b"]);
    let mut demo = lfd_data::Demo::default();
    demo.push(0.0, vec![1.0], vec![2.0]);
    d.demos.push(demo);
    let path = dir.join("demos.lfd");
    d.save(&path).unwrap();
    let out = predict(&path, "0..2", &q);
    fails_with(
        &out,
        &[
            "demos.lfd: wrong kind of file",
            "expected a Bayesian GMM model",
            "a demonstration dataset",
        ],
    );
}

#[test]
fn an_old_format_model_file_says_to_refit() {
    let dir = tmp("old");
    let (_, q) = fitted(&dir);
    // The head of a model file `lfd bgmm fit` wrote before the envelope (JSON).
    let old = dir.join("old.json");
    std::fs::write(
        &old,
        r#"{"format": "lfd-policy-bgmm", "format_version": 1, "model": {}}"#,
    )
    .unwrap();
    let out = predict(&old, "0..2", &q);
    fails_with(
        &out,
        &[
            "old.json: this looks like an lfd model file of the old format",
            "lfd bgmm fit",
        ],
    );
}

#[test]
fn a_missing_model_names_the_path() {
    let dir = tmp("missing");
    let (_, q) = fitted(&dir);
    let out = predict(&dir.join("nope.lfd"), "0..2", &q);
    fails_with(&out, &["--model", "nope.lfd: no such file"]);
}
