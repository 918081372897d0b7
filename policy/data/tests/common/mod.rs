//! Shared fixtures of the lfd_data tests.
#![allow(dead_code)]

use std::path::PathBuf;

use lfd_data::{Dataset, Demo, PixelSource};

/// A fresh directory under the system's temporary directory.
pub fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("lfd-data-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The tiny dataset of the golden-bytes test: one demo of two samples.
pub fn tiny() -> Dataset {
    let mut d = Dataset::new("t", Some(PixelSource::Tracker), &["a"], &["b"]);
    d.sample_period_secs = 0.5;
    let mut demo = Demo::default();
    demo.push(0.0, vec![1.0], vec![-2.0]);
    demo.push(0.5, vec![1.5], vec![0.25]);
    d.demos.push(demo);
    d
}

/// A larger dataset: `n_demos` demos of varying lengths, 3 states, 2 commands.
pub fn sample(n_demos: usize) -> Dataset {
    let mut d = Dataset::new(
        "sample",
        None,
        &["q0_rad", "q1_rad", "q2_rad"],
        &["dq0_rad_per_sec", "dq1_rad_per_sec"],
    );
    for i in 0..n_demos {
        let mut demo = Demo::default();
        for s in 0..(5 + 3 * i) {
            let t = s as f64 * d.sample_period_secs;
            let x = (0..3).map(|j| (t + j as f64 + i as f64).sin()).collect();
            let u = (0..2).map(|j| (t * 1.7 - j as f64).cos() / 3.0).collect();
            demo.push(t, x, u);
        }
        d.demos.push(demo);
    }
    d
}
