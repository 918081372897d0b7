//! The `lfd` command line as users run it: `lfd run` with its children, a killed child, an
//! outside tool joining its bus, `lfd topic`, and the learning stages (`lfd demos record`,
//! `lfd train`, `lfd run --policy` with its cache).

use lfd_msg::topics;
use lfd_tests::{
    ChildProcess, Endpoints, TestBus, bin_path, mtime, poll, process_exists, run_lfd, temp_dir,
    unique_prefix,
};
use std::collections::BTreeSet;
use std::time::{Duration, Instant};

/// The pid `lfd run` printed for the service `name`.
fn pid_of(log: &str, name: &str) -> Option<u32> {
    let marker = format!("started {name} as ");
    let line = log.lines().find(|l| l.contains(&marker))?;
    let rest = line.split(" pid ").nth(1)?;
    rest.split_whitespace().next()?.parse().ok()
}

#[test]
fn lfd_run_obstacle_one_episode_succeeds_and_exits_0() {
    let prefix = unique_prefix("run_obstacle");
    let (status, out) = run_lfd(
        &[
            "run",
            "obstacle",
            "--policy",
            "expert",
            "--episodes",
            "1",
            "--key-prefix",
            &prefix,
        ],
        Duration::from_secs(180),
    );
    assert!(status.is_some_and(|s| s.success()), "{status:?}\n{out}");
    assert!(out.contains("episode 1 (seed 1): Success"), "{out}");
    assert!(out.contains("1 Success"), "{out}");
    for name in ["sim", "expert"] {
        let pid = pid_of(&out, name).expect("a printed pid");
        assert!(!process_exists(pid), "{name} (pid {pid}) is still running");
    }
}

#[test]
fn with_restarts_0_a_killed_child_is_reported_and_the_rest_stopped() {
    let prefix = unique_prefix("run_killed");
    let args: Vec<String> = [
        "run",
        "obstacle",
        "--policy",
        "expert",
        "--episodes",
        "0",
        "--restarts",
        "0",
        "--key-prefix",
        &prefix,
    ]
    .iter()
    .map(|s| (*s).to_owned())
    .collect();
    let mut lfd = ChildProcess::spawn("lfd", "lfd", &args);
    // Both started and episodes running.
    let (sim, expert) = poll(Duration::from_secs(90), || {
        let log = lfd.log();
        let ok = log.contains("episode 1 (seed 1)");
        ok.then(|| (pid_of(&log, "sim"), pid_of(&log, "expert")))
    })
    .unwrap_or_else(|| panic!("no episode ran:\n{}", lfd.log()));
    let (sim, expert) = (sim.expect("sim pid"), expert.expect("expert pid"));
    std::process::Command::new("kill")
        .args(["-9", &expert.to_string()])
        .status()
        .expect("kill -9");
    let status = lfd
        .wait_timeout(Duration::from_secs(30))
        .unwrap_or_else(|| panic!("lfd run did not exit:\n{}", lfd.log()));
    let log = lfd.log();
    assert!(!status.success(), "{status:?}\n{log}");
    assert!(log.contains("a service died: expert"), "{log}");
    assert!(
        log.contains("signal: 9") || log.contains("SIGKILL") || log.contains("lost its liveliness"),
        "{log}"
    );
    assert!(
        !process_exists(sim),
        "lfd-sim (pid {sim}) was left behind\n{log}"
    );
    assert!(!process_exists(expert));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_tool_joining_lfd_run_listen_sees_every_topic_and_topic_echo_and_hz_decode_them() {
    let prefix = unique_prefix("run_listen");
    let endpoint = Endpoints::next();
    let args: Vec<String> = [
        "run",
        "obstacle",
        "--policy",
        "expert",
        "--episodes",
        "0",
        "--realtime",
        "--listen",
        &endpoint,
        "--key-prefix",
        &prefix,
    ]
    .iter()
    .map(|s| (*s).to_owned())
    .collect();
    let mut lfd = ChildProcess::spawn("lfd", "lfd", &args);
    poll(Duration::from_secs(90), || {
        lfd.log().contains("sim is alive").then_some(())
    })
    .unwrap_or_else(|| panic!("lfd run did not start its services:\n{}", lfd.log()));
    let sim = pid_of(&lfd.log(), "sim").expect("sim pid");

    let bus = TestBus::connect(&endpoint, &prefix).await;
    let sub = bus.subscribe(&format!("{prefix}/**")).await;
    let mut keys = BTreeSet::new();
    let deadline = Instant::now() + Duration::from_secs(20);
    let want: Vec<String> = [
        bus.key(topics::ROBOT_STATE, &[]),
        bus.key(topics::ROBOT_COMMAND, &[]),
        bus.key(topics::SIM_CLOCK, &[]),
        bus.key(topics::SIM_TRUTH, &[]),
        bus.key(topics::HEALTH, &["sim"]),
        bus.key(topics::HEALTH, &["expert"]),
    ]
    .into();
    while Instant::now() < deadline && !want.iter().all(|k| keys.contains(k)) {
        if let Ok(Ok(s)) = tokio::time::timeout(Duration::from_secs(1), sub.recv_async()).await {
            keys.insert(s.key_expr().as_str().to_owned());
        }
    }
    for k in &want {
        assert!(keys.contains(k), "{k} not seen; seen {keys:?}");
    }

    let (status, out) = run_lfd(
        &[
            "topic",
            "echo",
            &format!("{prefix}/**"),
            "--count",
            "20",
            "--duration-secs",
            "20",
            "--connect",
            &endpoint,
            "--key-prefix",
            &prefix,
        ],
        Duration::from_secs(40),
    );
    assert!(status.is_some_and(|s| s.success()), "{out}");
    assert!(out.contains("RobotState: {"), "{out}");
    assert!(!out.contains("UNDECODABLE"), "{out}");
    let (status, out) = run_lfd(
        &[
            "topic",
            "hz",
            &bus.key(topics::ROBOT_STATE, &[]),
            "--window",
            "1",
            "--duration-secs",
            "3",
            "--connect",
            &endpoint,
        ],
        Duration::from_secs(30),
    );
    assert!(status.is_some_and(|s| s.success()), "{out}");
    assert!(out.contains(" Hz ("), "{out}");
    let (status, out) = run_lfd(
        &[
            "topic",
            "list",
            "--connect",
            &endpoint,
            "--key-prefix",
            &prefix,
        ],
        Duration::from_secs(30),
    );
    assert!(status.is_some_and(|s| s.success()), "{out}");
    let state_row = out
        .lines()
        .find(|l| l.starts_with(&bus.key(topics::ROBOT_STATE, &[])))
        .expect("the robot state row");
    assert!(
        state_row.ends_with(&bus.key(topics::ROBOT_STATE, &[])),
        "{state_row}"
    );

    // SIGTERM stops lfd run and its children.
    lfd.signal("TERM");
    let status = lfd
        .wait_timeout(Duration::from_secs(30))
        .unwrap_or_else(|| panic!("lfd run did not stop on SIGTERM:\n{}", lfd.log()));
    assert!(
        lfd.log().contains("SIGTERM: stopping"),
        "{status:?}\n{}",
        lfd.log()
    );
    assert!(!process_exists(sim), "lfd-sim (pid {sim}) was left behind");
}

#[test]
fn topic_list_shows_every_pattern_of_the_contract() {
    let (status, out) = run_lfd(
        &["topic", "list", "--key-prefix", "pfx"],
        Duration::from_secs(30),
    );
    assert!(status.is_some_and(|s| s.success()), "{out}");
    for t in topics::all() {
        let key = format!("pfx/{}", t.pattern);
        assert!(
            out.lines().any(|l| l.starts_with(&format!("{key} "))),
            "{key} missing:\n{out}"
        );
        assert!(out.contains(t.message), "{} missing", t.message);
    }
}

#[test]
fn stage_and_policy_argument_errors_name_what_is_wrong_and_start_nothing() {
    let cases: [(&[&str], &[&str]); 6] = [
        (
            &["run", "nowhere"],
            &["invalid value 'nowhere'", "peg-in-hole"],
        ),
        (
            &["demos", "record", "nowhere"],
            &["unknown task `nowhere`", "obstacle, peg-in-hole or wiping"],
        ),
        (&["train", "nowhere"], &["unknown task `nowhere`"]),
        (
            &["run", "obstacle", "--policy", "im+xx"],
            &["unknown expert `xx`", "im, cs, oc or gmr", "`expert`"],
        ),
        (
            &["run", "obstacle", "--policy", "oc"],
            &[
                "expert `oc` is not available for obstacle",
                "it has im, cs, gmr",
            ],
        ),
        (
            &["run", "smoke", "--policy", "im"],
            &["smoke task has no controller"],
        ),
    ];
    for (args, wanted) in cases {
        let (status, out) = run_lfd(args, Duration::from_secs(30));
        assert!(
            status.is_some_and(|s| !s.success()),
            "{args:?}: {status:?}\n{out}"
        );
        for w in wanted {
            assert!(out.contains(w), "{args:?}: `{w}` missing:\n{out}");
        }
        assert!(
            !out.contains("started "),
            "{args:?} started a service:\n{out}"
        );
    }
    // The expert stays available everywhere, and the peg's `oc` is accepted for peg-in-hole
    // (the help parses; nothing runs).
    let (status, out) = run_lfd(&["run", "--help"], Duration::from_secs(30));
    assert!(status.is_some_and(|s| s.success()), "{out}");
    assert!(
        out.contains("--policy <COMBO>") && out.contains("--retrain"),
        "{out}"
    );
}

#[test]
fn lfd_train_without_a_dataset_fails_naming_the_file() {
    let cache = temp_dir("train_missing");
    let (status, out) = run_lfd(
        &["train", "obstacle", "--cache", &cache.display().to_string()],
        Duration::from_secs(30),
    );
    assert!(status.is_some_and(|s| !s.success()), "{status:?}\n{out}");
    let dataset = cache.join("obstacle.dataset");
    assert!(out.contains(&dataset.display().to_string()), "{out}");
    assert!(out.contains("lfd demos record obstacle"), "{out}");
    assert!(!cache.join("obstacle.model").exists());
}

#[test]
fn the_lfd_binary_links_neither_opencv_nor_mujoco() {
    let out = std::process::Command::new("ldd")
        .arg(bin_path("lfd"))
        .output()
        .expect("running ldd");
    let text = String::from_utf8_lossy(&out.stdout).to_lowercase();
    assert!(out.status.success() && text.contains("libc"), "{text}");
    assert!(
        !text.contains("opencv") && !text.contains("mujoco"),
        "{text}"
    );
}

/// `lfd ARGS --cache CACHE --key-prefix PREFIX`, as [`run_lfd`].
fn run_lfd_cached(
    args: &[&str],
    cache: &std::path::Path,
    prefix: &str,
    timeout: Duration,
) -> (Option<std::process::ExitStatus>, String) {
    let cache = cache.display().to_string();
    let mut all = args.to_vec();
    all.extend(["--cache", cache.as_str(), "--key-prefix", prefix]);
    run_lfd(&all, timeout)
}

/// `lfd eval ARGS --out DIR` on `cache` under a fresh key prefix (both named after `name`):
/// asserts that it succeeded and returns the output directory and what it printed.
fn run_eval(
    args: &[&str],
    cache: &std::path::Path,
    name: &str,
    timeout: Duration,
) -> (std::path::PathBuf, String) {
    let dir = temp_dir(name);
    let out_dir = dir.display().to_string();
    let mut all = vec!["eval"];
    all.extend(args);
    all.extend(["--out", out_dir.as_str()]);
    let (status, out) = run_lfd_cached(&all, cache, &unique_prefix(name), timeout);
    assert!(status.is_some_and(|s| s.success()), "lfd {all:?}: {out}");
    (dir, out)
}

/// The run's episode line, or a panic with the whole output.
fn episode_line(out: &str) -> &str {
    out.lines()
        .find(|l| l.starts_with("episode 1 (seed 1): "))
        .unwrap_or_else(|| panic!("no episode line:\n{out}"))
}

#[test]
fn record_train_then_run_with_the_learned_policy_and_a_second_run_reuses_the_cache() {
    let cache = temp_dir("stages_obstacle");
    let prefix = unique_prefix("stages_obstacle");
    let (status, out) = run_lfd_cached(
        &["demos", "record", "obstacle", "--demos", "2"],
        &cache,
        &prefix,
        Duration::from_secs(900),
    );
    assert!(status.is_some_and(|s| s.success()), "{status:?}\n{out}");
    let dataset = cache.join("obstacle.dataset");
    assert!(dataset.exists(), "{out}");
    assert!(out.contains("started learner as `lfd-learner`"), "{out}");
    assert!(
        out.contains("record finished ("),
        "no progress from the learner:\n{out}"
    );
    assert!(
        out.contains(&format!("demonstrations written to {}", dataset.display())),
        "{out}"
    );
    for name in ["sim", "expert", "learner"] {
        let pid = pid_of(&out, name).expect("a printed pid");
        assert!(!process_exists(pid), "{name} (pid {pid}) is still running");
    }

    let (status, out) = run_lfd_cached(
        &["train", "obstacle"],
        &cache,
        &prefix,
        Duration::from_secs(600),
    );
    assert!(status.is_some_and(|s| s.success()), "{status:?}\n{out}");
    let model = cache.join("obstacle.model");
    assert!(model.exists(), "{out}");
    assert!(out.contains("train finished ("), "{out}");
    let trained_at = mtime(&model);

    for run in 1..=2 {
        let (status, out) = run_lfd_cached(
            &["run", "obstacle", "--policy", "im+cs", "--episodes", "1"],
            &cache,
            &prefix,
            Duration::from_secs(900),
        );
        assert!(
            status.is_some_and(|s| s.success()),
            "run {run}: {status:?}\n{out}"
        );
        assert!(
            out.contains(&format!(
                "using the cached demonstrations {}",
                dataset.display()
            )),
            "run {run}:\n{out}"
        );
        assert!(
            out.contains(&format!("using the cached model {}", model.display())),
            "run {run}:\n{out}"
        );
        assert!(!out.contains("stage "), "run {run} ran a stage:\n{out}");
        assert!(out.contains("started policy as `lfd-policy`"), "{out}");
        assert!(!out.contains("started expert"), "{out}");
        let line = episode_line(&out);
        assert!(out.contains("1 episode(s)"), "{line}\n{out}");
        assert_eq!(mtime(&model), trained_at, "run {run} rewrote the model");
        for name in ["sim", "policy"] {
            let pid = pid_of(&out, name).expect("a printed pid");
            assert!(!process_exists(pid), "{name} (pid {pid}) is still running");
        }
    }
}

#[test]
fn lfd_run_with_a_policy_and_an_empty_cache_records_and_trains_first() {
    let cache = temp_dir("stages_first_run");
    let prefix = unique_prefix("stages_first_run");
    let (status, out) = run_lfd_cached(
        &["run", "obstacle", "--episodes", "1", "--demos", "2"],
        &cache,
        &prefix,
        Duration::from_secs(1500),
    );
    assert!(status.is_some_and(|s| s.success()), "{status:?}\n{out}");
    let (dataset, model) = (cache.join("obstacle.dataset"), cache.join("obstacle.model"));
    assert!(
        out.contains(&format!(
            "stage record ({}): not in the cache",
            dataset.display()
        )),
        "{out}"
    );
    assert!(
        out.contains(&format!(
            "stage train ({}): new demonstrations",
            model.display()
        )),
        "{out}"
    );
    assert!(dataset.exists() && model.exists(), "{out}");
    // The default combination of obstacle, then the episode.
    assert!(out.contains("lfd-policy with im+cs"), "{out}");
    episode_line(&out);
}

/// The names and bytes of the files in `dir`.
fn snapshot(dir: &std::path::Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            (
                e.file_name().to_string_lossy().into_owned(),
                std::fs::read(e.path()).unwrap(),
            )
        })
        .collect();
    v.sort();
    v
}

#[test]
fn lfd_run_with_a_damaged_cached_file_refuses_naming_it_and_leaves_the_cache_alone() {
    use lfd_data::{Dataset, Demo, FileKind, encode_file};
    let mut ds = Dataset::new("obstacle", None, &["x_metres"], &["vx_metres_per_sec"]);
    let mut demo = Demo::default();
    demo.push(0.0, vec![0.0], vec![0.5]);
    demo.push(0.02, vec![0.01], vec![0.5]);
    ds.demos.push(demo);
    let dataset = encode_file(FileKind::Dataset, &ds);
    // Any task model envelope: each case below breaks the envelope before its payload is read.
    let model = encode_file(FileKind::TaskModel, &vec![1.5f64; 64]);
    let version2 = |bytes: &[u8]| {
        let at = bytes
            .windows(9)
            .position(|w| w == b"\x67version\x01")
            .expect("the envelope's version field");
        let mut v = bytes.to_vec();
        v[at + 8] = 0x02;
        v
    };
    let flipped = |bytes: &[u8]| {
        let mut v = bytes.to_vec();
        let i = v.len() - 10;
        v[i] ^= 0x10;
        v
    };
    // (case, dataset bytes, model bytes, the damaged file, what the error says)
    type Case = (&'static str, Vec<u8>, Vec<u8>, &'static str, &'static str);
    let cases: Vec<Case> = vec![
        (
            "dataset flipped",
            flipped(&dataset),
            model.clone(),
            "obstacle.dataset",
            "checksum mismatch",
        ),
        (
            "model truncated",
            dataset.clone(),
            model[..model.len() / 2].to_vec(),
            "obstacle.model",
            "truncated",
        ),
        (
            "model version 2",
            dataset.clone(),
            version2(&model),
            "obstacle.model",
            "version 2 is not supported",
        ),
        (
            "dataset as model",
            dataset.clone(),
            dataset.clone(),
            "obstacle.model",
            "wrong kind of file",
        ),
    ];
    for (case, d, m, bad, says) in cases {
        let cache = temp_dir("damaged_cache");
        std::fs::write(cache.join("obstacle.dataset"), &d).unwrap();
        std::fs::write(cache.join("obstacle.model"), &m).unwrap();
        let before = snapshot(&cache);
        let (status, out) = run_lfd_cached(
            &["run", "obstacle", "--episodes", "1"],
            &cache,
            &unique_prefix("damaged_cache"),
            Duration::from_secs(60),
        );
        assert!(
            status.is_some_and(|s| !s.success()),
            "{case}: {status:?}\n{out}"
        );
        let path = cache.join(bad).display().to_string();
        for w in [path.as_str(), says, "is unusable", "--retrain"] {
            assert!(out.contains(w), "{case}: `{w}` missing:\n{out}");
        }
        assert!(
            !out.contains("started "),
            "{case}: started a service:\n{out}"
        );
        assert!(!out.contains("stage "), "{case}: ran a stage:\n{out}");
        assert_eq!(snapshot(&cache), before, "{case}: the cache changed");
    }
}

/// The README's main command on an empty cache, once per test process (the eval test reuses
/// its cache): the exit status, the output and the cache directory.
fn readme_peg_run() -> &'static (Option<std::process::ExitStatus>, String, std::path::PathBuf) {
    static RUN: std::sync::OnceLock<(
        Option<std::process::ExitStatus>,
        String,
        std::path::PathBuf,
    )> = std::sync::OnceLock::new();
    RUN.get_or_init(|| {
        let cache = temp_dir("readme_peg");
        let prefix = unique_prefix("readme_peg");
        let (status, out) = run_lfd_cached(
            &["run", "peg-in-hole", "--episodes", "2"],
            &cache,
            &prefix,
            Duration::from_secs(900),
        );
        (status, out, cache)
    })
}

/// The README's main command on an empty cache: `lfd run peg-in-hole` calibrates the cameras,
/// records the 19 demonstrations through lfd-vision, trains, then runs the episodes with
/// im+cs+oc (the default), every service its own process. Episodes from the default seeds 1
/// and 2 insert the peg (clean or after a touch that displaced nothing).
#[test]
fn lfd_run_peg_in_hole_calibrates_records_trains_and_inserts_the_peg() {
    let (status, out, cache) = readme_peg_run();
    assert!(status.is_some_and(|s| s.success()), "{out}");
    for file in [
        "calibration.model",
        "peg_in_hole.dataset",
        "peg_in_hole.model",
    ] {
        assert!(cache.join(file).exists(), "{file} missing: {out}");
    }
    let episodes: Vec<&str> = out
        .lines()
        .filter(|l| l.starts_with("episode ") && l.contains("(seed ") && l.contains(": "))
        .filter(|l| !l.contains("tick "))
        .collect();
    assert_eq!(episodes.len(), 2, "{out}");
    for e in &episodes {
        assert!(
            e.contains("): Success") || e.contains("): SuccessTouch"),
            "an episode did not insert the peg: {e}\n{out}"
        );
    }
}

/// `DIR/name` parsed as JSON, or a panic naming the file.
fn read_json(dir: &std::path::Path, name: &str) -> serde_json::Value {
    let bytes = std::fs::read(dir.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
    serde_json::from_slice(&bytes).unwrap_or_else(|e| panic!("{name} is not JSON: {e}"))
}

/// The report links `DIR/png`, and it is a PNG of some substance.
fn assert_figure(dir: &std::path::Path, report: &str, png: &str) {
    assert!(report.contains(png), "{report}");
    let bytes = std::fs::read(dir.join(png)).expect(png);
    assert!(
        bytes.starts_with(b"\x89PNG") && bytes.len() > 10_000,
        "{png}"
    );
}

/// `lfd eval peg-in-hole` on the README run's cache: two combinations on the same two
/// trials (the second with the receptacle moving), `results.json` in the shape,
/// `trials.json`, `report.md` shaped like Table I with the paper's rows, one PNG per
/// combination; and the paper's claim on these fixed trials (the default first seeds): the
/// fused policy im+cs+oc succeeds in more of them than imitation alone.
#[test]
fn lfd_eval_peg_in_hole_writes_results_report_and_plots() {
    let (status, out, cache) = readme_peg_run();
    assert!(
        status.is_some_and(|s| s.success()),
        "the README run failed: {out}"
    );
    let (dir, out) = run_eval(
        &["peg-in-hole", "--trials", "2", "--policies", "im,im+cs+oc"],
        cache,
        "eval_peg",
        Duration::from_secs(600),
    );
    assert!(out.contains("using the cached model"), "{out}");
    let results: serde_json::Value = read_json(&dir, "results.json");
    let obj = results.as_object().expect("an object");
    assert_eq!(
        obj.keys().cloned().collect::<Vec<_>>(),
        vec!["im".to_owned(), "im+cs+oc".to_owned()]
    );
    for (combo, c) in obj {
        let n = |k: &str| c[k].as_u64().unwrap_or_else(|| panic!("{combo}.{k}: {c}"));
        assert_eq!(n("trials"), 2, "{combo}: {c}");
        assert_eq!(
            n("success_clean") + n("success_touch") + n("failure"),
            2,
            "{combo}: {c}"
        );
        assert_eq!(c.as_object().map(|o| o.len()), Some(4), "{combo}: {c}");
    }
    let successes = |combo: &str| {
        let c = &obj[combo];
        c["success_clean"].as_u64().unwrap() + c["success_touch"].as_u64().unwrap()
    };
    assert!(
        successes("im+cs+oc") > successes("im"),
        "the fused policy does not beat imitation alone on seeds 1-2: {results}"
    );
    let trials: serde_json::Value = read_json(&dir, "trials.json");
    let trials = trials.as_array().expect("an array");
    assert_eq!(trials.len(), 4);
    for t in trials {
        let seed = t["seed"].as_u64().expect("seed");
        assert!(seed == 1 || seed == 2, "{t}");
        // Every second trial moves the receptacle, at the episode's start.
        assert_eq!(t["moved_to_metres"].is_array(), seed == 2, "{t}");
        assert_eq!(t["moved_at_tick"].is_u64(), seed == 2, "{t}");
        assert!(t["outcome"].is_string() && t["reason"].is_string(), "{t}");
    }
    let report = std::fs::read_to_string(dir.join("report.md")).expect("report.md");
    assert!(
        report.contains("| combination | no touch | touch | failure |"),
        "{report}"
    );
    assert!(
        report.contains("| im | ") && report.contains("0.3 / 0.1 / 0.6"),
        "{report}"
    );
    assert!(
        report.contains("| im+cs+oc | ") && report.contains("0.8 / 0.1 / 0.1"),
        "{report}"
    );
    for png in ["pixels_im.png", "pixels_im_cs_oc.png"] {
        assert_figure(&dir, &report, png);
    }
}

/// `lfd eval obstacle` on an empty cache: records the 13 demonstrations and trains, then
/// im+cs and gmr on the same two far starts; `results.json` per combination (successes,
/// collisions, time-outs, time to goal, peak joint speed, the fraction of clamped commands),
/// `trials.json`, `report.md` and one PNG per combination.
#[test]
fn lfd_eval_obstacle_writes_results_report_and_plots() {
    let (dir, _) = run_eval(
        &["obstacle", "--trials", "2", "--policies", "im+cs,gmr"],
        &temp_dir("eval_obstacle_cache"),
        "eval_obstacle",
        Duration::from_secs(900),
    );
    let results: serde_json::Value = read_json(&dir, "results.json");
    let obj = results.as_object().expect("an object");
    assert_eq!(
        obj.keys().cloned().collect::<Vec<_>>(),
        vec!["gmr".to_owned(), "im+cs".to_owned()]
    );
    for (combo, c) in obj {
        let n = |k: &str| c[k].as_u64().unwrap_or_else(|| panic!("{combo}.{k}: {c}"));
        assert_eq!(n("trials"), 2, "{combo}: {c}");
        assert_eq!(
            n("success") + n("collision") + n("timeout"),
            2,
            "{combo}: {c}"
        );
        let peak = c["peak_joint_speed_rad_per_sec"]
            .as_f64()
            .expect("peak speed");
        assert!(peak > 0.0 && peak.is_finite(), "{combo}: {c}");
        let limited = c["command_limited_fraction"].as_f64().expect("limited");
        assert!((0.0..=1.0).contains(&limited), "{combo}: {c}");
        assert_eq!(
            c["mean_time_to_goal_secs"].is_f64(),
            n("success") > 0,
            "{combo}: {c}"
        );
    }
    let trials: serde_json::Value = read_json(&dir, "trials.json");
    assert_eq!(trials.as_array().map(Vec::len), Some(4));
    let report = std::fs::read_to_string(dir.join("report.md")).expect("report.md");
    assert!(
        report.contains("| combination | success | collision | time-out |"),
        "{report}"
    );
    for png in ["joints_im_cs.png", "joints_gmr.png"] {
        assert_figure(&dir, &report, png);
    }
}

/// `lfd eval wiping`: imitation, conservative and their product on the same two trials, the
/// second pushed mid-episode (a push scheduled in episode time): `results.json` with the
/// wiping measures, `trials.json`, `report.md`, the Fig. 8 force plot and one PNG per
/// combination.
#[test]
fn lfd_eval_wiping_writes_results_report_and_plots() {
    let (dir, _) = run_eval(
        &["wiping", "--trials", "2"],
        &temp_dir("eval_wiping_cache"),
        "eval_wiping",
        Duration::from_secs(900),
    );
    let results: serde_json::Value = read_json(&dir, "results.json");
    let obj = results.as_object().expect("an object");
    assert_eq!(
        obj.keys().cloned().collect::<Vec<_>>(),
        vec!["cs".to_owned(), "im".to_owned(), "im+cs".to_owned()]
    );
    let mut forces = Vec::new();
    for (combo, c) in obj {
        let n = |k: &str| c[k].as_u64().unwrap_or_else(|| panic!("{combo}.{k}: {c}"));
        let x = |k: &str| c[k].as_f64().unwrap_or_else(|| panic!("{combo}.{k}: {c}"));
        assert_eq!(n("trials"), 2, "{combo}: {c}");
        assert_eq!(n("pushed"), 1, "{combo}: the second trial is pushed: {c}");
        assert!(n("recovered") <= 1 && n("success") <= 2, "{combo}: {c}");
        assert_eq!(
            c["mean_recovery_secs"].is_f64(),
            n("recovered") == 1,
            "{combo}: {c}"
        );
        let demo = x("demonstrated_normal_force_newtons");
        assert!(
            (3.0..30.0).contains(&demo),
            "{combo}: demonstrated force {demo}"
        );
        for k in ["wiped_fraction", "pressing_fraction"] {
            assert!((0.0..=1.0).contains(&x(k)), "{combo}.{k}: {c}");
        }
        assert!(x("normal_force_error_newtons") >= 0.0, "{combo}: {c}");
        assert!(x("radial_error_metres") >= 0.0, "{combo}: {c}");
        forces.push((combo.clone(), x("mean_normal_force_newtons")));
    }
    // The paper's observation that holds here from any start: the conservative policy alone
    // does not press (it converges to the demonstrated states, not to their forces).
    let cs = forces.iter().find(|(c, _)| c == "cs").map(|(_, f)| *f);
    assert!(cs.is_some_and(|f| f.abs() < 3.0), "{forces:?}");
    let trials: serde_json::Value = read_json(&dir, "trials.json");
    let trials = trials.as_array().expect("an array");
    assert_eq!(trials.len(), 6);
    for t in trials {
        assert_eq!(t["pushed_newtons"].is_array(), t["trial"] == 1, "{t}");
        assert!(t["metrics"]["wiped_fraction"].is_f64(), "{t}");
    }
    let report = std::fs::read_to_string(dir.join("report.md")).expect("report.md");
    assert!(
        report.contains("| combination | success | normal force (N) | force error (N) |"),
        "{report}"
    );
    for png in [
        "force.png",
        "wiping_im.png",
        "wiping_cs.png",
        "wiping_im_cs.png",
    ] {
        assert_figure(&dir, &report, png);
    }
}

/// `lfd eval --workers 2`: two independent pipelines (each under its own key prefix) share the
/// trials, and the results are those of one worker: the same summaries, and every trial with
/// the same outcome, reason and tick count, in the same order.
#[test]
fn lfd_eval_with_two_workers_gives_the_results_of_one() {
    let cache = temp_dir("eval_workers_cache");
    let mut runs = Vec::new();
    for workers in ["1", "2"] {
        let (dir, out) = run_eval(
            &[
                "obstacle",
                "--trials",
                "3",
                "--policies",
                "im+cs,gmr",
                "--workers",
                workers,
            ],
            &cache,
            &format!("eval_workers_{workers}"),
            Duration::from_secs(900),
        );
        if workers == "2" {
            assert!(
                out.contains("worker 0: ") && out.contains("worker 1: "),
                "{out}"
            );
            assert!(out.contains("2 workers"), "{out}");
        }
        runs.push(dir);
    }
    let results: Vec<serde_json::Value> =
        runs.iter().map(|d| read_json(d, "results.json")).collect();
    assert_eq!(results[0], results[1]);
    let trials: Vec<serde_json::Value> = runs.iter().map(|d| read_json(d, "trials.json")).collect();
    let key = |t: &serde_json::Value| {
        (
            t["combination"].clone(),
            t["seed"].clone(),
            t["outcome"].clone(),
            t["reason"].clone(),
            t["ticks"].clone(),
        )
    };
    let a: Vec<_> = trials[0]
        .as_array()
        .expect("trials")
        .iter()
        .map(key)
        .collect();
    let b: Vec<_> = trials[1]
        .as_array()
        .expect("trials")
        .iter()
        .map(key)
        .collect();
    assert_eq!(a.len(), 6);
    assert_eq!(a, b);
}

/// `lfd eval all` (one trial each, on the README run's cache): the three experiments into
/// their sub-directories, and one combined report whose every figure link resolves to a PNG.
#[test]
fn lfd_eval_all_writes_the_three_reports_and_a_combined_one() {
    let (status, out, cache) = readme_peg_run();
    assert!(
        status.is_some_and(|s| s.success()),
        "the README run failed: {out}"
    );
    let (dir, out) = run_eval(
        &["all", "--trials", "1"],
        cache,
        "eval_all",
        Duration::from_secs(1200),
    );
    assert!(
        out.contains("trials, about"),
        "no time-left estimate: {out}"
    );
    for (sub, combos) in [
        (
            "peg-in-hole",
            vec!["im", "im+cs", "im+cs+oc", "im+oc", "oc"],
        ),
        ("obstacle", vec!["gmr", "im", "im+cs"]),
        ("wiping", vec!["cs", "im", "im+cs"]),
    ] {
        let results: serde_json::Value = read_json(&dir.join(sub), "results.json");
        let keys: Vec<&str> = results
            .as_object()
            .expect("an object")
            .keys()
            .map(String::as_str)
            .collect();
        assert_eq!(keys, combos, "{sub}");
    }
    let report = std::fs::read_to_string(dir.join("report.md")).expect("report.md");
    for heading in [
        "## Peg-in-hole: the paper's Table I",
        "## Obstacle navigation from far starts",
        "## Board wiping through the services",
        "| peg-in-hole | ",
    ] {
        assert!(report.contains(heading), "{heading}: {report}");
    }
    let links: Vec<&str> = report
        .split("](")
        .skip(1)
        .filter_map(|rest| rest.split(')').next())
        .filter(|l| l.ends_with(".png"))
        .collect();
    assert_eq!(links.len(), 5 + 3 + 4, "{links:?}");
    for link in links {
        let bytes = std::fs::read(dir.join(link)).unwrap_or_else(|e| panic!("{link}: {e}"));
        assert!(bytes.starts_with(b"\x89PNG"), "{link}");
    }
}

/// `lfd run peg-in-hole --camera-hz 25` (README run's cache): the simulator is started at
/// 25 frames per second (its log says so) and the episode runs to the simulator's outcome
/// (how lfd-policy pairs states with older frames is tested in `policy.rs`); `--camera-hz` on
/// a scene without cameras is refused before anything starts.
#[test]
fn lfd_run_peg_in_hole_at_half_camera_rate() {
    let (status, out, cache) = readme_peg_run();
    assert!(
        status.is_some_and(|s| s.success()),
        "the README run failed: {out}"
    );
    let logs = temp_dir("camera_hz_logs");
    let prefix = unique_prefix("camera_hz");
    let logs_arg = logs.display().to_string();
    let (status, out) = run_lfd_cached(
        &[
            "run",
            "peg-in-hole",
            "--episodes",
            "1",
            "--camera-hz",
            "25",
            "--log-dir",
            &logs_arg,
        ],
        cache,
        &prefix,
        Duration::from_secs(600),
    );
    assert!(status.is_some_and(|s| s.success()), "{out}");
    assert!(out.contains("episode 1"), "{out}");
    let sim_log = std::fs::read_to_string(logs.join("lfd-sim.log")).expect("the sim's log");
    assert!(
        sim_log.contains("camera_hz=25") && sim_log.contains("simulator configured"),
        "{sim_log}"
    );
    let (status, out) = run_lfd(
        &["run", "obstacle", "--camera-hz", "25"],
        Duration::from_secs(30),
    );
    assert!(status.is_some_and(|s| !s.success()), "{out}");
    assert!(
        out.contains("--camera-hz is for peg-in-hole and smoke"),
        "{out}"
    );
}
