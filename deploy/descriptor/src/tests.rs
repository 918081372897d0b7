//! The descriptor's unit tests: parsing, the whole-file checks and the committed examples.

use crate::*;
use anyhow::Result;
use std::path::Path;

fn parse(text: &str) -> Result<Deployment> {
    Deployment::parse(Path::new("deploy/deployments/test.toml"), text)
}

fn err(text: &str) -> String {
    format!("{:#}", parse(text).unwrap_err())
}

const THREE_HOSTS: &str = r#"
task = "peg-in-hole"
policy = "expert"

[hosts.router]
router = { listen = ["tcp/10.0.0.1:7447"] }

[hosts.camera-pc]
services = ["sim", "vision"]
zenoh = { mode = "client", connect = ["tcp/10.0.0.1:7447"] }

[hosts.brain]
services = ["expert"]
supervisor = true
zenoh = { mode = "client", connect = ["tcp/10.0.0.1:7447"] }

[services.sim]
args = ["--camera-hz", "25"]
"#;

#[test]
fn a_three_host_descriptor_places_each_service_and_the_supervisor() {
    let d = parse(THREE_HOSTS).unwrap();
    assert_eq!(d.controller, Controller::Expert);
    assert_eq!(d.supervisor, "brain");
    assert_eq!(d.host_of["sim"], "camera-pc");
    assert_eq!(d.host_of["vision"], "camera-pc");
    assert_eq!(d.host_of["expert"], "brain");
    assert_eq!(d.descriptor.services["sim"].args, ["--camera-hz", "25"]);
    // No clock given: lockstep, the default.
    assert!(d.descriptor.clock.is_none());
    assert_eq!(d.descriptor.key_prefix, "lfd");
    let (name, host) = d.host(Some("router")).unwrap();
    assert_eq!(name, "router");
    assert!(host.services.is_empty() && host.router.is_some());
    let e = format!("{:#}", d.host(None).unwrap_err());
    assert!(
        e.contains("--host NAME") && e.contains("brain, camera-pc, router"),
        "{e}"
    );
    let e = format!("{:#}", d.host(Some("nope")).unwrap_err());
    assert!(e.contains("no host `nope`"), "{e}");
}

#[test]
fn an_unknown_field_is_an_error_naming_its_line_and_the_field() {
    let text = THREE_HOSTS.replace("supervisor = true", "supervisor = true\nservise = 1");
    let e = err(&text);
    assert!(e.contains("test.toml"), "{e}");
    assert!(e.contains("line 15"), "{e}");
    assert!(e.contains("unknown field `servise`"), "{e}");
}

#[test]
fn a_wrong_type_or_an_unknown_task_is_an_error_naming_the_line() {
    let e = err(&THREE_HOSTS.replace("supervisor = true", "supervisor = \"yes\""));
    assert!(e.contains("line 14") && e.contains("bool"), "{e}");
    let e = err(&THREE_HOSTS.replace("peg-in-hole", "peg-in-a-hole"));
    assert!(e.contains("line 2") && e.contains("peg-in-a-hole"), "{e}");
}

#[test]
fn the_whole_file_checks_name_the_line_and_the_fix() {
    let e = err(&THREE_HOSTS.replace("[\"expert\"]", "[\"expert\", \"sim\"]"));
    assert!(
        // Hosts are read in name order: brain's `sim` first, camera-pc's (line 9) second.
        e.contains("test.toml:9") && e.contains("`sim` is already on host `brain`"),
        "{e}"
    );
    let e = err(&THREE_HOSTS.replace("[\"sim\", \"vision\"]", "[\"sim\", \"camera\"]"));
    assert!(
        e.contains("test.toml:9") && e.contains("`camera` is not a service"),
        "{e}"
    );
    assert!(e.contains("vision, expert, sim"), "{e}");
    let e = err(&THREE_HOSTS.replace("[\"sim\", \"vision\"]", "[\"sim\"]"));
    assert!(e.contains("`vision` of peg-in-hole is on no host"), "{e}");
    let e = err(&THREE_HOSTS.replace("supervisor = true", ""));
    assert!(e.contains("no host has `supervisor = true`"), "{e}");
    let e = err(&THREE_HOSTS.replace("[hosts.router]", "[hosts.router]\nsupervisor = true"));
    assert!(e.contains("exactly one"), "{e}");
    let e = err(&THREE_HOSTS.replace(
        "zenoh = { mode = \"client\", connect = [\"tcp/10.0.0.1:7447\"] }\n\n[services",
        "zenoh = { mode = \"client\" }\n\n[services",
    ));
    assert!(
        e.contains("hosts.brain.zenoh") && e.contains("needs `connect`"),
        "{e}"
    );
    let e = err(&THREE_HOSTS.replace("listen = [\"tcp/10.0.0.1:7447\"]", "listen = []"));
    assert!(
        e.contains("test.toml:6") && e.contains("router.listen"),
        "{e}"
    );
    let e = err(&THREE_HOSTS.replace("policy = \"expert\"", "policy = \"im+gmr\""));
    assert!(e.contains("test.toml:3: policy"), "{e}");
    let e = err(&THREE_HOSTS.replace("[services.sim]", "[services.simulator]"));
    assert!(e.contains("[services.simulator]"), "{e}");
    let e = err(&THREE_HOSTS.replace(
        "router = { listen",
        "router = { config = \"zenoh/none.json5\", listen",
    ));
    assert!(
        e.contains("router.config") && e.contains("does not exist"),
        "{e}"
    );
}

const EVAL: &str = r#"
task = "obstacle"
policy = "im+cs"

[hosts.router]
router = { listen = ["tcp/10.0.0.1:7447"] }

[hosts.w1]
workers = 2
zenoh = { mode = "client", connect = ["tcp/10.0.0.1:7447"] }

[hosts.w2]
workers = 1
zenoh = { mode = "client", connect = ["tcp/10.0.0.1:7447"] }

[hosts.ev]
supervisor = true
zenoh = { mode = "client", connect = ["tcp/10.0.0.1:7447"] }
"#;

#[test]
fn an_evaluation_descriptor_names_its_worker_hosts_and_their_pipelines() {
    let d = parse(EVAL).unwrap();
    assert_eq!(d.supervisor, "ev");
    assert_eq!(d.workers, [("w1".to_owned(), 2), ("w2".to_owned(), 1)]);
    assert!(d.host_of.is_empty());
    assert!(parse(THREE_HOSTS).unwrap().workers.is_empty());
    assert_eq!(crate::pipeline_prefix("lfd", "w1", 1), "lfd/w1-w1");
}

#[test]
fn the_evaluation_descriptor_checks_name_the_line_and_the_fix() {
    let e = err(&EVAL.replace("workers = 1", "workers = 1\nservices = [\"sim\"]"));
    assert!(
        e.contains("test.toml:14") && e.contains("no host lists `services`"),
        "{e}"
    );
    let e = err(&EVAL.replace("workers = 1", "workers = 0"));
    assert!(
        e.contains("test.toml:13") && e.contains("hosts.w2.workers: 0"),
        "{e}"
    );
    let e = err(&EVAL.replace("supervisor = true", "supervisor = true\nworkers = 1"));
    assert!(
        e.contains("hosts.ev") && e.contains("runs no pipeline"),
        "{e}"
    );
    let e = err(&EVAL.replace("policy = \"im+cs\"", "policy = \"expert\""));
    assert!(e.contains("evaluates the learned policy"), "{e}");
    let e = err(&EVAL.replace(
        "policy = \"im+cs\"",
        "policy = \"im+cs\"\nclock = \"realtime\"",
    ));
    assert!(e.contains("runs in lockstep"), "{e}");
    let e = err(&EVAL.replace("[hosts.w2]", "[hosts.\"w*2\"]"));
    assert!(e.contains("not a valid key prefix"), "{e}");
    let peer = EVAL.replace(
        "workers = 2\nzenoh = { mode = \"client\", connect = [\"tcp/10.0.0.1:7447\"] }",
        "workers = 2\nzenoh = { listen = [\"tcp/10.0.0.2:7447\"] }",
    );
    let e = err(&peer);
    assert!(
        e.contains("hosts.w1.zenoh.listen") && e.contains("2 zenoh sessions"),
        "{e}"
    );
}

#[test]
fn one_host_supervises_by_default() {
    let d = parse("task = \"obstacle\"\n[hosts.here]\nservices = [\"policy\", \"sim\"]\n").unwrap();
    assert_eq!(d.supervisor, "here");
    assert!(matches!(d.controller, Controller::Policy(_)));
    assert_eq!(d.host(None).unwrap().0, "here");
}

#[test]
fn an_external_robot_is_on_no_host_and_keeps_its_own_clock() {
    let text = "task = \"obstacle\"\nrobot = \"external\"\nrobot_name = \"panda\"\n\
                [hosts.brain]\nservices = [\"policy\"]\n";
    let d = parse(text).unwrap();
    assert_eq!(d.descriptor.robot, RobotSource::External);
    assert_eq!(d.descriptor.robot_name, "panda");
    assert!(!d.host_of.contains_key("sim"));
    // `sim` on a host, or a clock, is an error naming the line and why.
    let e = err(&text.replace("[\"policy\"]", "[\"policy\", \"sim\"]"));
    assert!(
        e.contains("test.toml:5") && e.contains("no host runs the simulator"),
        "{e}"
    );
    let e = err(&text.replace("robot_name", "clock = \"realtime\"\nrobot_name"));
    assert!(
        e.contains("test.toml:3") && e.contains("keeps its own clock"),
        "{e}"
    );
    // Cameras are external only with peg-in-hole's services.
    let d = parse(
        "task = \"peg-in-hole\"\nrobot = \"external\"\ncameras = \"external\"\n\
         camera_sources = [\"cam1=v4l2:/dev/video0\"]\n[hosts.brain]\n\
         services = [\"vision\", \"policy\"]\n",
    )
    .unwrap();
    assert_eq!(d.descriptor.cameras, CameraSource::External);
    assert_eq!(d.descriptor.camera_sources, ["cam1=v4l2:/dev/video0"]);
}

#[test]
fn the_committed_descriptors_are_valid() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deployments");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        let secure = path
            .file_name()
            .is_some_and(|n| n.to_string_lossy().starts_with("secure-"));
        // The secure descriptors name credentials made by deploy/make-credentials.sh:
        // checked below with freshly made ones.
        if path.extension().is_some_and(|e| e == "toml") && !secure {
            Deployment::load(&path).unwrap_or_else(|e| panic!("{e:#}"));
            n += 1;
        }
    }
    assert!(n >= 2, "{n} descriptors in {}", dir.display());
}

#[test]
fn the_secure_descriptor_gives_each_service_its_credentials() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let tmp = std::env::temp_dir().join(format!("lfd-secure-descriptor-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(tmp.join("deployments")).unwrap();
    let made = std::process::Command::new(root.join("deploy/make-credentials.sh"))
        .arg(tmp.join("secrets"))
        .output()
        .unwrap();
    assert!(made.status.success(), "{made:?}");
    let name = "secure-one-machine.toml";
    let text = std::fs::read_to_string(root.join("deploy/deployments").join(name)).unwrap();
    let file = tmp.join("deployments").join(name);
    std::fs::write(&file, &text).unwrap();
    let d = Deployment::load(&file).unwrap_or_else(|e| panic!("{e:#}"));
    let (_, host) = d.host(None).unwrap();
    let secrets = tmp.join("deployments/../secrets");
    assert_eq!(
        d.zenoh_config_of(host, "sim"),
        Some(secrets.join("robot.json5"))
    );
    assert_eq!(
        d.zenoh_config_of(host, "expert"),
        Some(secrets.join("controller.json5"))
    );
    assert_eq!(host.zenoh.mode, ZenohMode::Client);
    let supervisor = host.zenoh.config.as_ref().map(|c| d.resolve(c.get_ref()));
    assert_eq!(supervisor, Some(secrets.join("supervisor.json5")));
    let router = host.router.as_ref().and_then(|r| r.config.as_ref());
    assert_eq!(
        router.map(|c| d.resolve(c.get_ref())),
        Some(secrets.join("router.json5"))
    );
    // Over three machines, on TLS: each service its role's file, each host the
    // supervisor's, the router its own.
    let name = "secure-three-machines.toml";
    let text = std::fs::read_to_string(root.join("deploy/deployments").join(name)).unwrap();
    assert!(text.contains("tls/10.0.0.1:7447") && !text.contains("tcp/"));
    let file = tmp.join("deployments").join(name);
    std::fs::write(&file, &text).unwrap();
    let d = Deployment::load(&file).unwrap_or_else(|e| panic!("{e:#}"));
    for (host, services) in [
        ("rig", &[("sim", "robot"), ("vision", "vision")][..]),
        ("brain", &[("policy", "controller")][..]),
    ] {
        let (_, h) = d.host(Some(host)).unwrap();
        assert_eq!(h.zenoh.mode, ZenohMode::Client);
        for (service, role) in services {
            assert_eq!(
                d.zenoh_config_of(h, service),
                Some(secrets.join(format!("{role}.json5"))),
                "{host}: {service}"
            );
        }
        let supervisor = h.zenoh.config.as_ref().map(|c| d.resolve(c.get_ref()));
        assert_eq!(supervisor, Some(secrets.join("supervisor.json5")));
    }
    let (_, h) = d.host(Some("router")).unwrap();
    let router = h.router.as_ref().and_then(|r| r.config.as_ref());
    assert_eq!(
        router.map(|c| d.resolve(c.get_ref())),
        Some(secrets.join("router.json5"))
    );
    std::fs::remove_dir_all(&tmp).unwrap();
}

#[test]
fn a_service_zenoh_config_replaces_the_host_one_and_must_exist() {
    let dir = std::env::temp_dir().join(format!("lfd-service-config-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("host.json5"), "{}").unwrap();
    std::fs::write(dir.join("sim.json5"), "{}").unwrap();
    let text = "task = \"obstacle\"\npolicy = \"expert\"\n[hosts.here]\nservices =                     [\"expert\", \"sim\"]\nzenoh = { config = \"host.json5\" }\n\
                [services.sim]\nzenoh_config = \"sim.json5\"\n";
    let d = Deployment::parse(&dir.join("d.toml"), text).unwrap();
    let (_, host) = d.host(None).unwrap();
    assert_eq!(d.zenoh_config_of(host, "sim"), Some(dir.join("sim.json5")));
    assert_eq!(
        d.zenoh_config_of(host, "expert"),
        Some(dir.join("host.json5"))
    );
    let e = format!(
        "{:#}",
        Deployment::parse(
            &dir.join("d.toml"),
            &text.replace("sim.json5", "none.json5")
        )
        .unwrap_err()
    );
    assert!(
        e.contains("d.toml:7") && e.contains("services.sim.zenoh_config"),
        "{e}"
    );
    assert!(e.contains("none.json5 does not exist"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}
