//! The secure profile with TLS (`deploy/make-credentials.sh --router tls/HOST:PORT`, deploy/
//! DEPLOY.md "Authentication and access control"): mutual TLS authentication under the
//! user/password login and the access-control rules.
//!
//! Over network namespaces (one "machine" each, see `tests/tests/deploy.rs`; needs root: named
//! `needs_root_*`, it prints `SKIPPED` without root and fails as root if the LAN cannot be made):
//!
//! - an obstacle episode runs end to end through `lfd router` on `tls/`, the simulator and
//!   the expert on two other hosts, each with its role's certificate;
//! - from a fourth host, a client with a certificate of another CA, and one with no
//!   certificate, cannot join, even with a valid user and password (its open fails and it
//!   prints no message), while the same client with its own certificate receives the
//!   services' messages.
//!
//! On loopback (no root needed): a client that does not check the router's name cannot be
//! fooled by a certificate naming another address (verify_name_on_connect), and a role's
//! certificate does not go with another role's password (the rules' subjects pair them).

use lfd_tests::netns::{Lan, deploy_part, log_in, read_log};
use lfd_tests::{
    ChildProcess, Endpoints, Fifo, TIMEOUT, TestBus, bin_dir, make_credentials_with, temp_dir,
    unique_prefix,
};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// `role`'s client file of the secure profile in `secrets`, with `edit` applied, the connect
/// timeout cut to 3 s, written as `name`.json5; panics if `edit` changed nothing.
fn variant(secrets: &Path, role: &str, name: &str, edit: impl Fn(&str) -> String) -> PathBuf {
    let text = std::fs::read_to_string(secrets.join(format!("{role}.json5"))).unwrap();
    let changed = edit(&text);
    assert_ne!(changed, text, "{name}: the edit changed nothing");
    let changed = changed.replace("timeout_ms: 20000", "timeout_ms: 3000");
    let path = secrets.join(format!("{name}.json5"));
    std::fs::write(&path, changed).unwrap();
    path
}

/// `role`'s file without a client certificate (no `connect_certificate`/`connect_private_key`,
/// mTLS off on its side): the router's certificate is still checked, the login is valid.
fn without_certificate(secrets: &Path, role: &str) -> PathBuf {
    variant(secrets, role, &format!("{role}-no-certificate"), |t| {
        t.lines()
            .filter(|l| !l.contains("connect_certificate") && !l.contains("connect_private_key"))
            .map(|l| l.replace("enable_mtls: true", "enable_mtls: false"))
            .collect::<Vec<_>>()
            .join("\n")
    })
}

/// `role`'s file with the certificate and key of the same role from `other` (a profile with
/// another CA): the router's certificate is still checked, the login is valid.
fn with_foreign_certificate(secrets: &Path, other: &Path, role: &str) -> PathBuf {
    variant(secrets, role, &format!("{role}-foreign-certificate"), |t| {
        let s = secrets.display().to_string();
        let o = other.display().to_string();
        t.replace(&format!("{s}/{role}.crt"), &format!("{o}/{role}.crt"))
            .replace(&format!("{s}/{role}.key"), &format!("{o}/{role}.key"))
    })
}

/// The issuer of a certificate file, as openssl prints it.
fn issuer(cert: &Path) -> String {
    let out = std::process::Command::new("openssl")
        .args(["x509", "-noout", "-issuer", "-in"])
        .arg(cert)
        .output()
        .expect("running openssl");
    String::from_utf8_lossy(&out.stdout).trim().to_owned()
}

/// A descriptor: the router on the first host at `router`, the simulator on `rig`, the expert
/// and the supervisor on `brain`; every session with its role's file of `secrets`.
fn tls_descriptor(prefix: &str, router: &str, secrets: &Path) -> String {
    let f = |role: &str| secrets.join(format!("{role}.json5")).display().to_string();
    format!(
        "name = \"obstacle over TLS\"\ntask = \"obstacle\"\npolicy = \"expert\"\nclock = \
         \"realtime\"\nkey_prefix = \"{prefix}\"\nliveliness_grace_secs = 15\n\n\
         [hosts.router]\nrouter = {{ listen = [\"{router}\"], config = \"{}\" }}\n\n\
         [hosts.rig]\nservices = [\"sim\"]\nzenoh = {{ mode = \"client\", connect = \
         [\"{router}\"], config = \"{}\" }}\n\n\
         [hosts.brain]\nservices = [\"expert\"]\nsupervisor = true\nzenoh = {{ mode = \
         \"client\", connect = [\"{router}\"], config = \"{}\" }}\n\n\
         [services.sim]\nzenoh_config = \"{}\"\n\n[services.expert]\nzenoh_config = \"{}\"\n",
        f("router"),
        f("supervisor"),
        f("supervisor"),
        f("robot"),
        f("controller"),
    )
}

/// `lfd topic echo PREFIX/health/** --count 2 --zenoh-config CONFIG`.
fn echo_health(prefix: &str, config: &Path) -> Vec<String> {
    [
        "topic",
        "echo",
        &format!("{prefix}/health/**"),
        "--count",
        "2",
        "--key-prefix",
        prefix,
        "--zenoh-config",
        &config.display().to_string(),
    ]
    .iter()
    .map(|s| (*s).to_owned())
    .collect()
}

#[test]
fn needs_root_over_tls_an_episode_runs_across_hosts_and_clients_without_the_deployment_certificate_cannot_join()
 {
    let test = "tls_hosts";
    // A tag of its own (`tls`): namespace names do not collide with deploy.rs's.
    let tag = format!("tls{}{}", std::process::id(), &test[4..7]);
    let Some(mut lan) = Lan::for_test(test, &tag, &["router", "rig", "brain", "outsider"]) else {
        return;
    };
    let dir = temp_dir(test);
    let prefix = unique_prefix(test);
    let router = format!("tls/{}:7447", Lan::addr(0));
    let secrets = dir.join("secrets");
    make_credentials_with(&secrets, &prefix, &router, 20_000, &[]);
    // A second CA: another profile's certificates, for the same roles and address.
    let other = dir.join("other-ca");
    make_credentials_with(&other, &prefix, &router, 20_000, &[]);
    assert_ne!(
        std::fs::read(secrets.join("ca.crt")).unwrap(),
        std::fs::read(other.join("ca.crt")).unwrap(),
        "the two profiles have the same CA"
    );
    let file = dir.join("deployment.toml");
    std::fs::write(&file, tls_descriptor(&prefix, &router, &secrets)).unwrap();
    let lfd = bin_dir().join("lfd");

    // (b) The episode, every link over TLS.
    let router_log = log_in(&dir, "router");
    lan.spawn(
        "router",
        "router",
        &lfd,
        &deploy_part(&file, "router", &dir, &[]),
        &router_log,
    );
    let rig_log = log_in(&dir, "rig");
    lan.spawn(
        "rig",
        "rig",
        &lfd,
        &deploy_part(&file, "rig", &dir, &[]),
        &rig_log,
    );
    let brain_log = log_in(&dir, "brain");
    lan.spawn(
        "brain",
        "brain",
        &lfd,
        &deploy_part(&file, "brain", &dir, &["--episodes", "1"]),
        &brain_log,
    );
    let code = lan.wait("brain", Duration::from_secs(300));
    let out = read_log(&brain_log);
    let logs = || {
        format!(
            "brain:\n{}\nrouter:\n{}\nrig:\n{}\nrig's lfd-sim:\n{}",
            read_log(&brain_log),
            read_log(&router_log),
            read_log(&rig_log),
            read_log(&dir.join("rig").join("lfd-sim.log"))
        )
    };
    assert_eq!(code, Some(0), "{}", logs());
    assert!(
        out.contains(&format!("zenoh client connected to {router}")),
        "{}",
        logs()
    );
    assert!(out.contains("sim is alive (on another host)"), "{}", logs());
    assert!(out.contains("episode 1 (seed 1): Success"), "{}", logs());
    let routed = read_log(&router_log);
    for service in ["sim", "expert"] {
        assert!(
            routed.contains(&format!("{prefix}/alive/{service} is alive")),
            "{service} never joined through the TLS router:\n{}",
            logs()
        );
    }

    // (a) From a fourth host, while the simulator (on rig) still publishes its health: the
    // tools role with its own certificate receives it...
    let tools = secrets.join("tools.json5");
    let ok_log = log_in(&dir, "outsider-tools");
    lan.spawn(
        "outsider",
        "tools",
        &lfd,
        &echo_health(&prefix, &tools),
        &ok_log,
    );
    let code = lan.wait("tools", TIMEOUT);
    let seen = read_log(&ok_log);
    assert_eq!(code, Some(0), "tools with its certificate:\n{seen}");
    assert_eq!(
        seen.lines()
            .filter(|l| l.starts_with(&format!("{prefix}/health/")))
            .count(),
        2,
        "tools with its certificate:\n{seen}"
    );
    // ... and the same file with another CA's certificate, or with none, cannot join: the
    // open fails after the connect timeout (3 s), nothing is printed.
    let foreign = with_foreign_certificate(&secrets, &other, "tools");
    assert_ne!(
        issuer(&other.join("tools.crt")),
        issuer(&secrets.join("tools.crt"))
    );
    for (what, config) in [
        ("another CA's certificate", foreign),
        ("no certificate", without_certificate(&secrets, "tools")),
    ] {
        let name = format!("outsider-{}", what.replace(' ', "-").replace('\'', ""));
        let log = log_in(&dir, &name);
        lan.spawn(
            "outsider",
            &name,
            &lfd,
            &echo_health(&prefix, &config),
            &log,
        );
        let code = lan.wait(&name, TIMEOUT);
        let text = read_log(&log);
        println!("a client with {what}: exit {code:?}: {}", text.trim());
        assert!(
            code.is_some_and(|c| c != 0),
            "a client with {what} exited {code:?}:\n{text}"
        );
        assert!(
            text.contains("cannot open the zenoh session") && text.contains(&router),
            "a client with {what}:\n{text}"
        );
        assert!(
            !text.contains(&format!("{prefix}/health/")),
            "a client with {what} received a message:\n{text}"
        );
    }
    drop(lan);
}

/// A router with the TLS profile on loopback, for one test.
struct Loopback {
    secrets: PathBuf,
    router: String,
    prefix: String,
    _router: ChildProcess,
}

impl Loopback {
    async fn start(test: &str) -> Loopback {
        let dir = temp_dir(test);
        let tcp = Endpoints::next();
        let router = tcp.replacen("tcp/", "tls/", 1);
        let prefix = unique_prefix(test);
        let secrets = dir.join("secrets");
        make_credentials_with(&secrets, &prefix, &router, 20_000, &[]);
        let child = ChildProcess::spawn(
            "router",
            "lfd",
            &[
                "router".into(),
                "--zenoh-config".into(),
                secrets.join("router.json5").display().to_string(),
            ],
        );
        let lo = Loopback {
            secrets,
            router,
            prefix,
            _router: child,
        };
        if let Err(e) = lo.session(&lo.secrets.join("tools.json5")).await {
            panic!("a tools session did not open over TLS: {e}");
        }
        lo
    }

    async fn session(&self, config: &Path) -> Result<TestBus, String> {
        TestBus::client(config, &self.router, &self.prefix).await
    }
}

/// The payload of the next sample on `sub` (at most [`TIMEOUT`]); panics naming `what`.
async fn next_payload(sub: &Fifo, what: &str) -> Vec<u8> {
    tokio::time::timeout(TIMEOUT, sub.recv_async())
        .await
        .unwrap_or_else(|_| panic!("{what} did not arrive within {TIMEOUT:?}"))
        .expect("a sample")
        .payload()
        .to_bytes()
        .to_vec()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_checks_the_routers_name_and_a_certificate_goes_with_its_roles_password() {
    let lo = Loopback::start("tls_names").await;
    // The router's certificate names 127.0.0.1 only: reached as `localhost`, the client
    // refuses it (verify_name_on_connect).
    let by_name = lo.router.replacen("127.0.0.1", "localhost", 1);
    let tools = lo.secrets.join("tools.json5");
    let quick = variant(&lo.secrets, "tools", "tools-quick", |t| {
        t.replace("timeout_ms: 20000", "timeout_ms: 3000")
    });
    match TestBus::client(&quick, &by_name, &lo.prefix).await {
        Ok(_) => panic!("the client accepted a certificate that does not name {by_name}"),
        Err(e) => assert!(e.contains("cannot open the zenoh session"), "{e}"),
    }
    // A certificate for the name too (--san localhost) makes it reachable by that name.
    make_credentials_with(
        &lo.secrets,
        &lo.prefix,
        &lo.router,
        20_000,
        &["--san", "localhost"],
    );
    // The router reads its certificate when it starts: a second router with the new one.
    let second = Endpoints::next();
    let second_tls = second.replacen("tcp/", "tls/", 1);
    let _router2 = ChildProcess::spawn(
        "router2",
        "lfd",
        &[
            "router".into(),
            "--zenoh-config".into(),
            lo.secrets.join("router.json5").display().to_string(),
            "--listen".into(),
            second_tls.clone(),
        ],
    );
    let second_by_name = second_tls.replacen("127.0.0.1", "localhost", 1);
    let reached = TestBus::client(&tools, &second_by_name, &lo.prefix).await;
    assert!(reached.is_ok(), "with --san localhost: {:?}", reached.err());

    // The vision certificate with the controller's password: the session opens (both are
    // valid) but matches no subject of the rules, so the router takes nothing from it: its
    // robot commands reach nobody, while the controller's own do.
    let dict = std::fs::read_to_string(lo.secrets.join("dictionary.txt")).unwrap();
    let password = |user: &str| {
        dict.lines()
            .find_map(|l| l.strip_prefix(&format!("{user}:")))
            .expect("a password")
            .to_owned()
    };
    let mixed = variant(&lo.secrets, "vision", "vision-cert-controller-login", |t| {
        t.replace("user: \"vision\"", "user: \"controller\"")
            .replace(&password("vision"), &password("controller"))
    });
    let watch = lo.session(&tools).await.expect("a tools session");
    let key = watch.key(lfd_msg::topics::ROBOT_COMMAND, &[]);
    let commands = watch.subscribe(&key).await;
    let impostor = lo
        .session(&mixed)
        .await
        .expect("vision's certificate with controller's login opens a session");
    let controller = lo
        .session(&lo.secrets.join("controller.json5"))
        .await
        .expect("a controller session");
    // The controller's publisher matches the subscriber; the impostor's never does (the
    // router passes it no declaration), and what it puts is dropped.
    let from_controller = controller.matched_publisher(&key, TIMEOUT).await;
    let from_impostor = impostor
        .session
        .declare_publisher(key.clone())
        .await
        .expect("a publisher");
    for _ in 0..3 {
        from_impostor
            .put(b"impostor".to_vec())
            .await
            .expect("a local put");
    }
    from_controller
        .put(b"controller".to_vec())
        .await
        .expect("a put");
    let mut seen = vec![next_payload(&commands, "the controller's command").await];
    // Then one more from the impostor and from the controller: the controller's arrives, the
    // impostor's never.
    from_impostor
        .put(b"impostor".to_vec())
        .await
        .expect("a local put");
    from_controller
        .put(b"controller again".to_vec())
        .await
        .expect("a put");
    while !seen.iter().any(|b| b == b"controller again") {
        seen.push(next_payload(&commands, "the controller's second command").await);
    }
    assert!(
        seen.iter().all(|b| b != b"impostor"),
        "the impostor's command arrived: {seen:?}"
    );
    assert!(
        !from_impostor
            .matching_status()
            .await
            .map(|s| s.matching())
            .unwrap_or(false),
        "the impostor's publisher was told of a subscriber"
    );
}

/// The interpreter of the interoperability venv (`deploy/python-env.sh`: eclipse-zenoh 1.10.2).
fn python() -> String {
    lfd_tests::interop_python()
}

/// A Python client: opens `zenoh.Config.from_file(argv[1])`, subscribes to argv[2] and prints
/// the first payload it receives.
const PYTHON_CLIENT: &str = r#"import sys, zenoh
conf = zenoh.Config.from_file(sys.argv[1])
with zenoh.open(conf) as s:
    sub = s.declare_subscriber(sys.argv[2])
    print("subscribed", flush=True)
    sample = sub.recv()
    print("received " + sample.payload.to_bytes().decode(), flush=True)
"#;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_python_client_joins_over_tls_with_its_roles_file() {
    let lo = Loopback::start("tls_python").await;
    let key = format!("{}/robot/command", lo.prefix);
    let mut client = ChildProcess::spawn(
        "python",
        &python(),
        &[
            "-c".into(),
            PYTHON_CLIENT.into(),
            lo.secrets.join("tools.json5").display().to_string(),
            key.clone(),
        ],
    );
    let controller = lo
        .session(&lo.secrets.join("controller.json5"))
        .await
        .expect("a controller session");
    // Its subscription reaches the controller through the router: then the put is not lost.
    let publisher = controller.matched_publisher(&key, TIMEOUT).await;
    publisher
        .put(b"a command over TLS".to_vec())
        .await
        .expect("a put");
    let deadline = std::time::Instant::now() + TIMEOUT;
    while client.is_running() && std::time::Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let status = client.wait_timeout(Duration::from_secs(1));
    let log = client.log();
    assert!(status.is_some_and(|s| s.success()), "{status:?}:\n{log}");
    assert!(log.contains("received a command over TLS"), "{log}");
}
