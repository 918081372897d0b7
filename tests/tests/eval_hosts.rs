//! `lfd eval --deploy FILE`: an evaluation spread over worker hosts (Linux network namespaces
//! on one bridge, through `lfd router`), each worker host's pipelines started with
//! `lfd run --deploy FILE --host NAME` as on a real machine, the evaluator host driving the
//! trials over the network. The results must be those of one local worker (`lfd eval` without
//! `--deploy`) on the same seeds, also when a worker host dies mid-evaluation.
//!
//! The namespace tests need root and are named `needs_root_*`: without root they print
//! `SKIPPED` and pass without checking anything; as root (CI) a set-up failure fails them.
//! The error tests run on loopback.

use lfd_tests::netns::{Lan, deploy_part, log_in, read_log, zenoh_file};
use lfd_tests::{bin_dir, poll, run_lfd, temp_dir, unique_prefix};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::Duration;

/// The evaluation: obstacle, two combinations, four trials each (eight items).
const EVAL: [&str; 5] = ["obstacle", "--trials", "4", "--policies", "im+cs,gmr"];

/// An evaluation descriptor: the router on the LAN's first host, the worker hosts
/// `(name, pipelines)` and the evaluator `ev`, clients of the router; a 3 s grace.
fn descriptor(prefix: &str, workers: &[(&str, usize)]) -> String {
    let router = Lan::addr(0);
    let client = format!(
        "zenoh = {{ mode = \"client\", connect = [\"tcp/{router}:7447\"], config = \"{}\" }}\n",
        zenoh_file("client.json5")
    );
    let mut text = format!(
        "name = \"test evaluation\"\ntask = \"obstacle\"\npolicy = \"im+cs\"\nkey_prefix = \
         \"{prefix}\"\nliveliness_grace_secs = 3\n\n[hosts.router]\nrouter = {{ listen = \
         [\"tcp/{router}:7447\"], config = \"{}\" }}\n",
        zenoh_file("router.json5")
    );
    for (host, n) in workers {
        text += &format!("\n[hosts.{host}]\nworkers = {n}\n{client}");
    }
    text += &format!("\n[hosts.ev]\nsupervisor = true\n{client}");
    text
}

/// The reference: the evaluation with one local worker, on a cache it makes (13 recorded
/// demonstrations, trained); once per test process.
struct Reference {
    cache: PathBuf,
    results: serde_json::Value,
    trials: Vec<serde_json::Value>,
    report: String,
}

fn reference() -> &'static Reference {
    static REF: OnceLock<Reference> = OnceLock::new();
    REF.get_or_init(|| {
        let cache = temp_dir("evh_cache");
        let out = temp_dir("evh_local");
        let (cache_s, out_s) = (cache.display().to_string(), out.display().to_string());
        let prefix = unique_prefix("evh_local");
        let mut args = vec!["eval"];
        args.extend(EVAL);
        args.extend([
            "--cache",
            &cache_s,
            "--out",
            &out_s,
            "--key-prefix",
            &prefix,
        ]);
        let (status, log) = run_lfd(&args, Duration::from_secs(1200));
        assert!(status.is_some_and(|s| s.success()), "lfd {args:?}:\n{log}");
        eprintln!("local evaluation, one worker: {}", trials_line(&log));
        Reference {
            cache,
            results: read_json(&out, "results.json"),
            trials: trial_keys(&read_json(&out, "trials.json")),
            report: report_without_wall_time(&out),
        }
    })
}

/// `report.md` without its sentence on the wall time (the one part that differs).
fn report_without_wall_time(dir: &Path) -> String {
    let path = dir.join("report.md");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let at = text
        .find("The trials took ")
        .expect("the report's wall time");
    let end = at + text[at..].find('\n').expect("a line end");
    format!("{}{}", &text[..at], &text[end..])
}

fn read_json(dir: &Path, name: &str) -> serde_json::Value {
    let path = dir.join(name);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// What a trial's outcome is, without its wall-time fields: the whole entry of `trials.json`
/// (combination, seed, outcome, reason, ticks, simulated time, metrics, holds).
fn trial_keys(trials: &serde_json::Value) -> Vec<serde_json::Value> {
    trials.as_array().expect("trials.json is a list").clone()
}

/// `lfd eval: 8 trials in 12.3 s, ...` from an evaluation's output.
fn trials_line(log: &str) -> String {
    log.lines()
        .find(|l| l.starts_with("lfd eval: ") && l.contains(" trials in "))
        .unwrap_or("(no summary line)")
        .to_owned()
}

/// The trials' wall time (seconds) of the summary line.
fn trials_secs(log: &str) -> f64 {
    trials_line(log)
        .split(" trials in ")
        .nth(1)
        .and_then(|r| r.split(" s,").next()?.parse().ok())
        .unwrap_or_else(|| panic!("no trials' wall time in:\n{log}"))
}

struct Setup {
    lan: Lan,
    dir: PathBuf,
    lfd: PathBuf,
}

/// The LAN `router`, `w1`, `w2`, `ev` (namespaces `ev{pid}{tag}-HOST`), the router and the
/// two worker hosts' parts of `file` started.
fn setup(test: &str, tag: &str, file_text: &str) -> Option<(Setup, PathBuf)> {
    let lan = Lan::for_test(
        test,
        &format!("ev{}{tag}", std::process::id()),
        &["router", "w1", "w2", "ev"],
    )?;
    let dir = temp_dir(test);
    let file = dir.join("evaluation.toml");
    std::fs::write(&file, file_text).unwrap();
    let mut s = Setup {
        lan,
        dir,
        lfd: bin_dir().join("lfd"),
    };
    for host in ["router", "w1", "w2"] {
        let args = deploy_part(&file, host, &s.dir, &[]);
        let log = log_in(&s.dir, host);
        s.lan.spawn(host, host, &s.lfd, &args, &log);
    }
    Some((s, file))
}

/// `lfd eval EVAL --deploy FILE --host ev --out OUT` on the reference's cache.
fn evaluator(s: &Setup, file: &Path, out: &Path, name: &str) -> Vec<String> {
    let mut args = strings(&["eval"]);
    args.extend(strings(&EVAL));
    args.extend(strings(&[
        "--deploy",
        &file.display().to_string(),
        "--host",
        "ev",
        "--cache",
        &reference().cache.display().to_string(),
        "--out",
        &out.display().to_string(),
        "--bin-dir",
        &bin_dir().display().to_string(),
        "--log-dir",
        &s.dir.join(name).display().to_string(),
    ]));
    args
}

fn strings(args: &[&str]) -> Vec<String> {
    args.iter().map(|s| (*s).to_owned()).collect()
}

fn logs(s: &Setup, names: &[&str]) -> String {
    names
        .iter()
        .map(|n| format!("--- {n}:\n{}", read_log(&log_in(&s.dir, n))))
        .collect::<Vec<_>>()
        .join("\n")
}

/// `hosts.json`'s `ran_on`: every (combination, trial) once, and the pipelines that ran them.
fn ran_on(out: &Path) -> Vec<(String, u64, String)> {
    let hosts = read_json(out, "hosts.json");
    let ran: Vec<(String, u64, String)> = serde_json::from_value(hosts["ran_on"].clone())
        .unwrap_or_else(|e| panic!("hosts.json ran_on: {e}: {hosts}"));
    let mut items: Vec<(&str, u64)> = ran.iter().map(|(c, i, _)| (c.as_str(), *i)).collect();
    items.sort();
    let n = items.len();
    items.dedup();
    assert_eq!(items.len(), n, "a trial counted twice: {hosts}");
    assert_eq!(n, 8, "{hosts}");
    ran
}

fn assert_same_as_reference(out: &Path, log: &str) {
    let r = reference();
    assert_eq!(read_json(out, "results.json"), r.results, "{log}");
    assert_eq!(
        trial_keys(&read_json(out, "trials.json")),
        r.trials,
        "{log}"
    );
    assert_eq!(report_without_wall_time(out), r.report, "{log}");
}

#[test]
fn needs_root_an_evaluation_over_two_worker_hosts_gives_the_results_of_one_local_worker() {
    let prefix = unique_prefix("evh_two");
    let text = descriptor(&prefix, &[("w1", 1), ("w2", 1)]);
    let Some((mut s, file)) = setup("evh_two", "a", &text) else {
        return;
    };
    let _ = reference();
    let out = s.dir.join("two-hosts");
    let args = evaluator(&s, &file, &out, "ev");
    let ev_log = log_in(&s.dir, "ev");
    s.lan.spawn("ev", "ev", &s.lfd, &args, &ev_log);
    let code = s.lan.wait("ev", Duration::from_secs(600));
    let log = logs(&s, &["ev", "w1", "w2", "router"]);
    assert_eq!(code, Some(0), "{log}");
    let ev = read_log(&ev_log);
    assert!(
        ev.contains("zenoh client connected to tcp/10.77.0.1:7447"),
        "{log}"
    );
    assert!(
        ev.contains("pipeline w1-w0 of `w1` has the models"),
        "{log}"
    );
    assert!(
        ev.contains("pipeline w2-w0 of `w2` has the models"),
        "{log}"
    );
    assert!(ev.contains("2 pipelines on 2 worker hosts"), "{log}");
    assert_same_as_reference(&out, &log);
    let ran = ran_on(&out);
    for p in ["w1-w0", "w2-w0"] {
        assert!(ran.iter().any(|r| r.2 == p), "{p} ran nothing: {ran:?}");
    }
    // The worker hosts ran the services; the evaluator host none (no child was started there
    // after the stages, which the cache made unnecessary).
    assert!(!ev.contains("started sim"), "{log}");
    for w in ["w1", "w2"] {
        let part = read_log(&log_in(&s.dir, w));
        assert!(
            part.contains(&format!(
                "obstacle pipeline ready (policy, sim) under the key prefix `{prefix}/{w}-w0`"
            )),
            "{log}"
        );
    }
    // The same trials on one worker host (w2's part idles): the wall time of one against two.
    let one_file = s.dir.join("one-host.toml");
    std::fs::write(&one_file, descriptor(&prefix, &[("w1", 1)])).unwrap();
    let one_out = s.dir.join("one-host");
    let args = evaluator(&s, &one_file, &one_out, "ev1");
    let ev1_log = log_in(&s.dir, "ev1");
    s.lan.spawn("ev", "ev1", &s.lfd, &args, &ev1_log);
    let code = s.lan.wait("ev1", Duration::from_secs(600));
    let log1 = logs(&s, &["ev1", "w1"]);
    assert_eq!(code, Some(0), "{log1}");
    let ev1 = read_log(&ev1_log);
    assert!(ev1.contains("1 pipeline on 1 worker host"), "{log1}");
    assert_same_as_reference(&one_out, &log1);
    assert!(ran_on(&one_out).iter().all(|r| r.2 == "w1-w0"));
    eprintln!(
        "evaluation over worker hosts (namespaces on one machine, sharing its cores): 1 host \
         {:.1} s, 2 hosts {:.1} s for the same 8 trials\n  1 host: {}\n  2 hosts: {}",
        trials_secs(&ev1),
        trials_secs(&ev),
        trials_line(&ev1),
        trials_line(&ev)
    );
}

#[test]
fn needs_root_a_worker_host_killed_mid_evaluation_gives_its_trial_to_the_other() {
    let prefix = unique_prefix("evh_kill");
    // Two pipelines on w1, one on w2.
    let text = descriptor(&prefix, &[("w1", 2), ("w2", 1)]);
    let Some((mut s, file)) = setup("evh_kill", "b", &text) else {
        return;
    };
    let _ = reference();
    let out = s.dir.join("out");
    let args = evaluator(&s, &file, &out, "ev");
    let ev_log = log_in(&s.dir, "ev");
    s.lan.spawn("ev", "ev", &s.lfd, &args, &ev_log);
    // Once w2 has started a trial: it has one in flight.
    let started = poll(Duration::from_secs(300), || {
        read_log(&ev_log)
            .contains("lfd eval: w2-w0 runs ")
            .then_some(())
    });
    assert!(started.is_some(), "{}", logs(&s, &["ev", "w1", "w2"]));
    let killed = s.lan.kill_host("w2");
    assert!(
        killed >= 3,
        "{killed} processes in w2 (its part, policy, sim)"
    );
    let code = s.lan.wait("ev", Duration::from_secs(600));
    let log = logs(&s, &["ev", "w1", "w2"]);
    assert_eq!(code, Some(0), "{log}");
    let ev = read_log(&ev_log);
    assert!(
        ev.contains("worker host `w2` lost (pipeline w2-w0)"),
        "{log}"
    );
    assert!(ev.contains("goes back to the queue"), "{log}");
    assert!(ev.contains("worker host(s) lost: w2"), "{log}");
    assert!(ev.contains("3 pipelines on 2 worker hosts"), "{log}");
    assert_same_as_reference(&out, &log);
    let ran = ran_on(&out);
    let hosts = read_json(&out, "hosts.json");
    assert_eq!(hosts["lost_hosts"], serde_json::json!(["w2"]), "{hosts}");
    let requeued: Vec<(String, u64, String)> =
        serde_json::from_value(hosts["requeued"].clone()).expect("requeued");
    assert_eq!(requeued.len(), 1, "{hosts}");
    let (combo, trial, from) = &requeued[0];
    assert_eq!(from, "w2-w0");
    // The trial w2 lost was run by a pipeline of w1, once.
    assert!(
        ran.iter()
            .any(|r| (&r.0, r.1) == (combo, *trial) && r.2.starts_with("w1-w")),
        "{ran:?}"
    );
    // w2 died during its first trial (or, if the kill came late, its second); w1's two
    // pipelines ran the rest.
    let by_w2 = ran.iter().filter(|r| r.2 == "w2-w0").count();
    assert!(by_w2 <= 1, "{ran:?}");
    for p in ["w1-w0", "w1-w1"] {
        assert!(ran.iter().any(|r| r.2 == p), "{p} ran nothing: {ran:?}");
    }
}

/// The errors a user meets first, on loopback: a descriptor without worker hosts, a host that
/// is not the evaluator, an unknown host, another task, an unreachable router, and
/// `lfd run --deploy` on the evaluator host.
#[test]
fn evaluation_descriptor_errors_say_what_to_do() {
    let dir = temp_dir("evh_errors");
    let cache = dir.join("cache").display().to_string();
    let out = dir.join("out").display().to_string();
    // A client that gives up on its router after 1 s, a router nobody runs.
    let client = dir.join("client.json5");
    std::fs::write(
        &client,
        "{ mode: \"client\", connect: { timeout_ms: 1000, exit_on_failure: true } }",
    )
    .unwrap();
    let text = format!(
        "task = \"obstacle\"\npolicy = \"im+cs\"\n[hosts.w1]\nworkers = 1\nzenoh = {{ mode = \
         \"client\", connect = [\"tcp/127.0.0.1:9\"], config = \"{0}\" }}\n[hosts.ev]\n\
         supervisor = true\nzenoh = {{ mode = \"client\", connect = [\"tcp/127.0.0.1:9\"], \
         config = \"{0}\" }}\n",
        client.display()
    );
    let file = dir.join("eval.toml");
    std::fs::write(&file, text).unwrap();
    let file = file.display().to_string();
    let one = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../deploy/deployments/one-machine.toml")
        .display()
        .to_string();
    let eval = |extra: &[&str]| {
        let mut args = vec!["eval", "obstacle", "--trials", "1", "--cache", &cache];
        args.extend(["--out", &out]);
        args.extend(extra);
        run_lfd(&args, Duration::from_secs(60))
    };
    let cases: [(Vec<&str>, &[&str]); 5] = [
        (
            vec!["--deploy", &one],
            &["has no worker host", "workers = N"],
        ),
        (
            vec!["--deploy", &file, "--host", "w1"],
            &[
                "the evaluator host is `ev`",
                "lfd run --deploy",
                "--host w1",
            ],
        ),
        (
            vec!["--deploy", &file, "--host", "nope"],
            &["no host `nope`", "ev, w1"],
        ),
        (
            vec!["--deploy", &file, "--workers", "2"],
            &["--workers", "cannot be used with"],
        ),
        (
            vec!["--deploy", &file],
            &["through the router at tcp/127.0.0.1:9", "is it running"],
        ),
    ];
    for (extra, wanted) in cases {
        let (status, log) = eval(&extra);
        assert_eq!(
            status.and_then(|s| s.code()),
            Some(if extra.contains(&"--workers") { 2 } else { 1 }),
            "{extra:?}: {log}"
        );
        for w in wanted {
            assert!(log.contains(w), "{extra:?}: `{w}` not in:\n{log}");
        }
    }
    let (status, log) = run_lfd(
        &[
            "eval", "wiping", "--trials", "1", "--cache", &cache, "--out", &out, "--deploy", &file,
        ],
        Duration::from_secs(60),
    );
    assert_eq!(status.and_then(|s| s.code()), Some(1), "{log}");
    assert!(
        log.contains("describes an evaluation of obstacle, not wiping"),
        "{log}"
    );
    let (status, log) = run_lfd(
        &["run", "--deploy", &file, "--host", "ev"],
        Duration::from_secs(60),
    );
    assert_eq!(status.and_then(|s| s.code()), Some(1), "{log}");
    assert!(
        log.contains("is the evaluator") && log.contains("lfd eval obstacle --deploy"),
        "{log}"
    );
}
