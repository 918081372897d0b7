//! Deployments over several hosts: the services of a task split over Linux network namespaces
//! (one "machine" each, joined by veth pairs to a bridge) through `lfd router`, each host's part
//! started with `lfd run --deploy FILE --host NAME` as a user would on each machine.
//!
//! The namespace tests need root and are named `needs_root_*`: without root they print
//! `SKIPPED` and pass without checking anything; as root (CI) a set-up failure fails them
//! (`lfd_tests::netns::skip_without_root`). The `loopback` tests need no root.

use lfd_tests::netns::{Lan, deploy_part, log_in, read_log, zenoh_file};
use lfd_tests::{bin_dir, poll, temp_dir, unique_prefix};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

mod common;
use common::drivers::{driver_path, obstacle_cache, python};

/// A descriptor: the router on the first host of the LAN, then `(host, services)` on the
/// others (clients of the router); the last host supervises.
fn descriptor(task: &str, clock: &str, prefix: &str, hosts: &[(&str, &[&str])]) -> String {
    let router = Lan::addr(0);
    let mut text = format!(
        "name = \"test deployment\"\ntask = \"{task}\"\npolicy = \"expert\"\nclock = \
         \"{clock}\"\nkey_prefix = \"{prefix}\"\nliveliness_grace_secs = 15\n\n[hosts.router]\n\
         router = {{ listen = [\"tcp/{router}:7447\"], config = \"{}\" }}\n",
        zenoh_file("router.json5")
    );
    for (i, (host, services)) in hosts.iter().enumerate() {
        let list = services
            .iter()
            .map(|s| format!("\"{s}\""))
            .collect::<Vec<_>>()
            .join(", ");
        text.push_str(&format!(
            "\n[hosts.{host}]\nservices = [{list}]\nzenoh = {{ mode = \"client\", connect = \
             [\"tcp/{router}:7447\"], config = \"{}\" }}\n",
            zenoh_file("client.json5")
        ));
        if i + 1 == hosts.len() {
            text.push_str("supervisor = true\n");
        }
    }
    text
}

struct Setup {
    lan: Lan,
    dir: PathBuf,
    file: PathBuf,
    lfd: PathBuf,
}

fn setup(test: &str, hosts: &[&str], descriptor: String) -> Option<Setup> {
    // A short tag: namespace names stay readable in `ip netns list`.
    let tag = format!("lfd{}{}", std::process::id(), &test[..3]);
    let lan = Lan::for_test(test, &tag, hosts)?;
    let dir = temp_dir(test);
    let file = dir.join("deployment.toml");
    std::fs::write(&file, descriptor).unwrap();
    Some(Setup {
        lan,
        dir,
        file,
        lfd: bin_dir().join("lfd"),
    })
}

#[test]
fn needs_root_a_lockstep_peg_in_hole_episode_runs_across_four_hosts_through_a_router() {
    let prefix = unique_prefix("deploy4");
    let hosts = [
        ("rig", &["sim"][..]),
        ("eyes", &["vision"][..]),
        ("brain", &["expert"][..]),
    ];
    let Some(mut s) = setup(
        "four_hosts",
        &["router", "rig", "eyes", "brain"],
        descriptor("peg-in-hole", "lockstep", &prefix, &hosts),
    ) else {
        return;
    };
    let router_log = log_in(&s.dir, "router");
    s.lan.spawn(
        "router",
        "router",
        &s.lfd,
        &deploy_part(&s.file, "router", &s.dir, &[]),
        &router_log,
    );
    for host in ["rig", "eyes"] {
        s.lan.spawn(
            host,
            host,
            &s.lfd,
            &deploy_part(&s.file, host, &s.dir, &[]),
            &log_in(&s.dir, host),
        );
    }
    let brain_log = log_in(&s.dir, "brain");
    s.lan.spawn(
        "brain",
        "brain",
        &s.lfd,
        &deploy_part(&s.file, "brain", &s.dir, &["--episodes", "1"]),
        &brain_log,
    );
    let code = s.lan.wait("brain", Duration::from_secs(300));
    let out = read_log(&brain_log);
    let logs = format!(
        "brain:\n{out}\nrouter:\n{}\nrig:\n{}\neyes:\n{}",
        read_log(&router_log),
        read_log(&log_in(&s.dir, "rig")),
        read_log(&log_in(&s.dir, "eyes"))
    );
    assert_eq!(code, Some(0), "{logs}");
    assert!(
        out.contains("zenoh client connected to tcp/10.77.0.1:7447"),
        "{logs}"
    );
    assert!(out.contains("sim is alive (on another host)"), "{logs}");
    assert!(out.contains("vision is alive (on another host)"), "{logs}");
    assert!(out.contains("episode 1 (seed 1): Success"), "{logs}");
    // Every service reached the others through the router, from its own host.
    let routed = read_log(&router_log);
    for service in ["sim", "vision", "expert"] {
        assert!(
            routed.contains(&format!("{prefix}/alive/{service} is alive")),
            "{service} never joined through the router:\n{logs}"
        );
    }
    let rig = read_log(&log_in(&s.dir, "rig"));
    assert!(rig.contains("this host runs sim"), "{logs}");
}

#[test]
fn needs_root_after_a_router_restart_the_clients_reconnect_and_the_episode_goes_on() {
    let prefix = unique_prefix("restart");
    let hosts = [("rig", &["sim"][..]), ("brain", &["expert"][..])];
    let Some(mut s) = setup(
        "restart",
        &["router", "rig", "brain"],
        descriptor("obstacle", "realtime", &prefix, &hosts),
    ) else {
        return;
    };
    let router_args = deploy_part(&s.file, "router", &s.dir, &[]);
    s.lan.spawn(
        "router",
        "router",
        &s.lfd,
        &router_args,
        &log_in(&s.dir, "router"),
    );
    s.lan.spawn(
        "rig",
        "rig",
        &s.lfd,
        &deploy_part(&s.file, "rig", &s.dir, &[]),
        &log_in(&s.dir, "rig"),
    );
    let brain_log = log_in(&s.dir, "brain");
    s.lan.spawn(
        "brain",
        "brain",
        &s.lfd,
        &deploy_part(&s.file, "brain", &s.dir, &["--episodes", "1"]),
        &brain_log,
    );
    // Mid-episode: once the status line shows tick 50 or more (1 s of the real-time episode).
    let tick_before = poll(Duration::from_secs(120), || {
        read_log(&brain_log)
            .lines()
            .rev()
            .filter_map(|l| {
                l.split("  tick ")
                    .nth(1)?
                    .split_whitespace()
                    .next()?
                    .parse()
                    .ok()
            })
            .find(|t: &u64| *t >= 50)
    })
    .unwrap_or_else(|| panic!("the episode did not start:\n{}", read_log(&brain_log)));
    s.lan.signal("router", "KILL");
    // Reaped (killed by a signal: no exit code).
    s.lan.wait("router", Duration::from_secs(5));
    std::thread::sleep(Duration::from_secs(1));
    let restarted = Instant::now();
    let router2_log = log_in(&s.dir, "router2");
    s.lan
        .spawn("router", "router2", &s.lfd, &router_args, &router2_log);
    let code = s.lan.wait("brain", Duration::from_secs(120));
    let out = read_log(&brain_log);
    let logs = format!(
        "brain:\n{out}\nrouter after the restart:\n{}\nrig:\n{}",
        read_log(&router2_log),
        read_log(&log_in(&s.dir, "rig"))
    );
    assert_eq!(code, Some(0), "{logs}");
    assert!(out.contains("sim is back (out of sight for"), "{logs}");
    assert!(out.contains("expert is back (out of sight for"), "{logs}");
    assert!(out.contains("episode 1 (seed 1): Success"), "{logs}");
    let ticks: u64 = out
        .lines()
        .find(|l| l.starts_with("episode 1 (seed 1): Success"))
        .and_then(|l| l.split("ticks ").nth(1)?.split(',').next()?.parse().ok())
        .expect("the episode's ticks");
    assert!(
        ticks > tick_before,
        "{ticks} ticks, {tick_before} before the restart\n{logs}"
    );
    // The outage did cut the commands off: the simulator's watchdog held the arm meanwhile.
    let sim_log = read_log(&s.dir.join("rig").join("lfd-sim.log"));
    assert!(sim_log.contains("holding (watchdog)"), "{sim_log}\n{logs}");
    // The reconnect time: from the new router's start to both services' tokens through it.
    let back: Vec<f64> = ["sim", "expert"]
        .iter()
        .map(|service| {
            read_log(&router2_log)
                .lines()
                .find(|l| l.contains(&format!("{prefix}/alive/{service} is alive")))
                .and_then(|l| l.split(": ").nth(1)?.trim_end_matches(" s").parse().ok())
                .unwrap_or_else(|| panic!("{service} did not reconnect:\n{logs}"))
        })
        .collect();
    eprintln!(
        "router restart: the services reconnected {:.2} s and {:.2} s after the new router \
         started (the episode ended {:.1} s after the restart); episode of {ticks} ticks, {} \
         before the restart",
        back[0],
        back[1],
        restarted.elapsed().as_secs_f64(),
        tick_before
    );
}

/// The deployment tests that need no root: on loopback, one machine.
mod loopback {
    use super::*;
    use lfd_tests::{ChildProcess, Endpoints, run_lfd};

    #[test]
    fn a_one_machine_descriptor_runs_the_episodes_like_lfd_run() {
        let dir = temp_dir("one_machine");
        let prefix = unique_prefix("one_machine");
        let file = dir.join("here.toml");
        std::fs::write(
            &file,
            format!(
                "task = \"obstacle\"\npolicy = \"expert\"\nkey_prefix = \"{prefix}\"\n\n\
                 [hosts.here]\nservices = [\"expert\", \"sim\"]\nzenoh = {{ mode = \"peer\", \
                 config = \"{}\" }}\n",
                zenoh_file("peer.json5")
            ),
        )
        .unwrap();
        let (status, out) = run_lfd(
            &[
                "run",
                "--deploy",
                &file.display().to_string(),
                "--episodes",
                "2",
                "--log-dir",
                &dir.join("logs").display().to_string(),
            ],
            Duration::from_secs(180),
        );
        assert!(status.is_some_and(|s| s.success()), "{status:?}\n{out}");
        assert!(
            out.contains("this host runs expert, sim and supervises the episodes"),
            "{out}"
        );
        assert!(
            out.contains("zenoh peer listening on tcp/127.0.0.1:"),
            "{out}"
        );
        assert!(
            out.contains("lfd run obstacle: 2 episode(s): 2 Success"),
            "{out}"
        );
    }

    #[test]
    fn lfd_router_on_loopback_carries_a_deployment_of_two_parts() {
        let dir = temp_dir("router_loopback");
        let prefix = unique_prefix("router_loopback");
        let endpoint = Endpoints::next();
        let mut router = ChildProcess::spawn(
            "router",
            "lfd",
            &["router".into(), "--listen".into(), endpoint.clone()],
        );
        let client = format!(
            "zenoh = {{ mode = \"client\", connect = [\"{endpoint}\"], config = \"{}\" }}",
            zenoh_file("client.json5")
        );
        let file = dir.join("two.toml");
        std::fs::write(
            &file,
            format!(
                "task = \"obstacle\"\npolicy = \"expert\"\nkey_prefix = \"{prefix}\"\n\n\
                 [hosts.rig]\nservices = [\"sim\"]\n{client}\n\n[hosts.brain]\nservices = \
                 [\"expert\"]\nsupervisor = true\n{client}\n"
            ),
        )
        .unwrap();
        let mut rig = ChildProcess::spawn("rig", "lfd", &deploy_part(&file, "rig", &dir, &[]));
        let (status, out) = run_lfd(
            &deploy_part(&file, "brain", &dir, &["--episodes", "1"])
                .iter()
                .map(String::as_str)
                .collect::<Vec<_>>(),
            Duration::from_secs(180),
        );
        assert!(status.is_some_and(|s| s.success()), "{status:?}\n{out}");
        assert!(out.contains("episode 1 (seed 1): Success"), "{out}");
        assert!(out.contains("sim is alive (on another host)"), "{out}");
        // The rig's part keeps its simulator until stopped, then stops it cleanly.
        assert!(rig.is_running(), "{}", rig.log());
        rig.signal("TERM");
        assert_eq!(
            rig.wait_timeout(Duration::from_secs(20))
                .and_then(|s| s.code()),
            Some(0),
            "{}",
            rig.log()
        );
        assert!(rig.log().contains("SIGTERM: stopping this host's services"));
        router.signal("TERM");
        router.wait_timeout(Duration::from_secs(10));
        let routed = router.log();
        assert!(
            routed.contains(&format!("listening on {endpoint}")),
            "{routed}"
        );
        assert!(
            routed.contains(&format!("{prefix}/alive/sim is alive")),
            "{routed}"
        );
    }

    #[test]
    fn a_bad_descriptor_is_refused_naming_the_line_and_field_and_starts_nothing() {
        let dir = temp_dir("bad_descriptor");
        let file = dir.join("bad.toml");
        std::fs::write(
            &file,
            "task = \"obstacle\"\n\n[hosts.here]\nservices = [\"sim\", \"policy\"]\nsupervisor \
             = true\nzenoh = { mode = \"client\", conect = [\"tcp/127.0.0.1:7447\"] }\n",
        )
        .unwrap();
        let path = file.display().to_string();
        let (status, out) = run_lfd(&["run", "--deploy", &path], Duration::from_secs(30));
        assert!(status.is_some_and(|s| !s.success()), "{out}");
        assert!(out.contains(&path) && out.contains("line 6"), "{out}");
        assert!(out.contains("unknown field `conect`"), "{out}");
        assert!(!out.contains("started"), "{out}");
        // A whole-file check: the same service on two hosts.
        std::fs::write(
            &file,
            "task = \"obstacle\"\n[hosts.a]\nservices = [\"sim\", \"policy\"]\nsupervisor = \
             true\n[hosts.b]\nservices = [\"sim\"]\n",
        )
        .unwrap();
        let (status, out) = run_lfd(
            &["run", "--deploy", &path, "--host", "a"],
            Duration::from_secs(30),
        );
        assert!(status.is_some_and(|s| !s.success()), "{out}");
        assert!(
            out.contains(&format!("{path}:6")) && out.contains("already on host `a`"),
            "{out}"
        );
        // The descriptor names the task: a task on the command line too is refused.
        let (status, out) = run_lfd(
            &["run", "obstacle", "--deploy", &path],
            Duration::from_secs(30),
        );
        assert!(status.is_some_and(|s| !s.success()), "{out}");
        assert!(out.contains("cannot be used with"), "{out}");
        let (status, out) = run_lfd(
            &["run", "--deploy", "/nonexistent/deployment.toml"],
            Duration::from_secs(30),
        );
        assert!(status.is_some_and(|s| !s.success()), "{out}");
        assert!(
            out.contains("reading the launch descriptor /nonexistent/deployment.toml"),
            "{out}"
        );
    }
}

/// `robot = "external"` in a descriptor: the Python kinematic driver on its own host (a
/// client of the router, as a real arm's driver would be), the learned policy and the
/// supervisor on another; the supervising host waits for the driver, shows its ticks, survives
/// the driver frozen for 3 s (its token gone after the lease, back within the grace) and runs
/// the episodes to the driver's outcomes.
#[test]
fn needs_root_an_external_robot_driver_on_its_own_host_runs_the_episodes_of_a_deployment() {
    let prefix = unique_prefix("deployext");
    let router = Lan::addr(0);
    let text = format!(
        "name = \"external robot\"\ntask = \"obstacle\"\nrobot = \"external\"\n\
         key_prefix = \"{prefix}\"\nliveliness_grace_secs = 15\n\n[hosts.router]\n\
         router = {{ listen = [\"tcp/{router}:7447\"], config = \"{}\" }}\n\n[hosts.brain]\n\
         services = [\"policy\"]\nsupervisor = true\ncache = \"{}\"\n\
         zenoh = {{ mode = \"client\", connect = [\"tcp/{router}:7447\"], config = \"{}\" }}\n",
        zenoh_file("router.json5"),
        obstacle_cache().display(),
        zenoh_file("client.json5")
    );
    let Some(mut s) = setup("extrobot", &["router", "arm", "brain"], text) else {
        return;
    };
    s.lan.spawn(
        "router",
        "router",
        &s.lfd,
        &deploy_part(&s.file, "router", &s.dir, &[]),
        &log_in(&s.dir, "router"),
    );
    let driver_log = log_in(&s.dir, "arm");
    let driver_args: Vec<String> = [
        driver_path().as_str(),
        "--zenoh-mode",
        "client",
        "--connect",
        &format!("tcp/{router}:7447"),
        "--key-prefix",
        &prefix,
        "--realtime",
        "--time-limit-secs",
        "8",
    ]
    .iter()
    .map(|a| (*a).to_owned())
    .collect();
    s.lan.spawn(
        "arm",
        "driver",
        Path::new(&python()),
        &driver_args,
        &driver_log,
    );
    let brain_log = log_in(&s.dir, "brain");
    s.lan.spawn(
        "brain",
        "brain",
        &s.lfd,
        &deploy_part(
            &s.file,
            "brain",
            &s.dir,
            &["--episodes", "2", "--external-grace-secs", "10"],
        ),
        &brain_log,
    );
    // Freeze the driver for 3 s during the first episode.
    let started = poll(Duration::from_secs(120), || {
        read_log(&driver_log)
            .contains("episode 1 started")
            .then_some(())
    });
    let logs = |s: &Setup| {
        format!(
            "brain:\n{}\narm:\n{}\nrouter:\n{}",
            read_log(&brain_log),
            read_log(&driver_log),
            read_log(&log_in(&s.dir, "router"))
        )
    };
    assert!(started.is_some(), "{}", logs(&s));
    std::thread::sleep(Duration::from_secs(1));
    s.lan.signal("driver", "STOP");
    std::thread::sleep(Duration::from_secs(3));
    s.lan.signal("driver", "CONT");
    let code = s.lan.wait("brain", Duration::from_secs(300));
    let out = read_log(&brain_log);
    assert_eq!(code, Some(0), "{}", logs(&s));
    assert!(
        out.contains("the external robot driver `sim`: connected"),
        "{}",
        logs(&s)
    );
    assert!(!out.contains("started sim"), "{}", logs(&s));
    assert!(
        out.contains("sim is back (out of sight for "),
        "{}",
        logs(&s)
    );
    // The status line (every 2 s without a terminal) shows the driver's ticks.
    assert!(
        out.lines()
            .any(|l| l.starts_with("episode 1/2 (seed 1)  tick ")),
        "{}",
        logs(&s)
    );
    for e in ["episode 1 (seed 1): ", "episode 2 (seed 2): "] {
        assert!(out.contains(e), "{}", logs(&s));
    }
    assert!(!out.contains("Aborted"), "{}", logs(&s));
    s.lan.signal("driver", "TERM");
    s.lan.wait("driver", Duration::from_secs(10));
}
