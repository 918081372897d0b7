//! Prints a dataset's demonstrations (length, duration, first and last state, the largest
//! command) and the correlation time the recipes derive the sample weight from:
//!
//! ```text
//! cargo run --release -p lfd_tasks --example dataset_info -- FILE
//! ```

fn main() {
    let path = std::env::args().nth(1).expect("usage: dataset_info FILE");
    let d = lfd_data::Dataset::load(std::path::Path::new(&path)).unwrap_or_else(|e| panic!("{e}"));
    println!(
        "{}: {} demonstrations, period {} s, {:.1} s in all, states {:?}",
        d.name,
        d.demos.len(),
        d.sample_period_secs,
        d.total_duration_secs(),
        d.state_names
    );
    for (i, demo) in d.demos.iter().enumerate() {
        let fmt = |v: Option<&Vec<f64>>| {
            v.map(|v| {
                v.iter()
                    .map(|x| format!("{x:.3}"))
                    .collect::<Vec<_>>()
                    .join(" ")
            })
            .unwrap_or_default()
        };
        let peak = demo.u.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
        println!(
            "demo {i}: {} samples, {:.2} s, first [{}], last [{}], peak |u| {peak:.3}",
            demo.len(),
            demo.t_secs.last().copied().unwrap_or(0.0)
                - demo.t_secs.first().copied().unwrap_or(0.0),
            fmt(demo.x.first()),
            fmt(demo.x.last()),
        );
    }
    let demos: Vec<&lfd_data::Demo> = d.demos.iter().collect();
    println!(
        "correlation time {} samples",
        lfd_tasks::correlation_time_samples(&demos)
    );
}
