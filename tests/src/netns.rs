//! Several hosts on one machine: Linux network namespaces joined by veth pairs to a bridge, for
//! the deployment tests (a router and the services on different "machines" that reach each
//! other only over their virtual Ethernet links).
//!
//! Needs root (or CAP_NET_ADMIN) and iproute2's `ip`; [`Lan::new`] returns why not when it
//! cannot. The tests that use it are named `needs_root_*` and call [`Lan::for_test`]: without
//! root they print `SKIPPED` and pass; as root (as CI runs) a LAN that cannot be made fails the
//! test, so a `needs_root_*` test that passes as root has run. Everything is removed on drop: the processes
//! started in the namespaces (killed), then the namespaces (the veth pairs and the bridge go
//! with them).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A virtual LAN: a bridge in a namespace of its own and one namespace per host, each with an
/// `eth0` on the bridge at `10.77.0.{i + 1}/24`.
#[derive(Debug)]
pub struct Lan {
    tag: String,
    hosts: Vec<String>,
    spawned: Vec<Spawned>,
}

/// A process started in a host's namespace.
#[derive(Debug)]
struct Spawned {
    name: String,
    child: Child,
}

fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("`ip` could not be run ({e}): install iproute2"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "`ip {}` failed: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

/// Whether this process runs as root (uid 0).
pub fn is_root() -> bool {
    Command::new("id")
        .arg("-u")
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim() == "0")
        .unwrap_or(false)
}

/// The rule of the `needs_root_*` tests for a set-up that needs root (`why` says why it could
/// not be made): without root, prints `SKIPPED test: why` and the test returns (passes); as root
/// the set-up must work, so this panics naming `why`.
pub fn skip_without_root(test: &str, why: &str) {
    assert!(
        !is_root(),
        "{test} runs as root but its set-up failed (a needs_root test does not skip as root): {why}"
    );
    eprintln!("SKIPPED {test}: {why}");
}

impl Lan {
    /// [`Lan::new`] under the rule of [`skip_without_root`]: `None` (the test returns) only when
    /// not root.
    pub fn for_test(test: &str, tag: &str, hosts: &[&str]) -> Option<Lan> {
        match Lan::new(tag, hosts) {
            Ok(lan) => Some(lan),
            Err(why) => {
                skip_without_root(test, &why);
                None
            }
        }
    }

    /// Creates the namespaces of `hosts` (named `{tag}-{host}`) on one bridge; `Err(why)` when
    /// this machine does not allow it (not root, no `ip`, no netns support).
    pub fn new(tag: &str, hosts: &[&str]) -> Result<Lan, String> {
        let uid = Command::new("id")
            .arg("-u")
            .output()
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned())
            .unwrap_or_default();
        if uid != "0" {
            return Err(format!(
                "network namespaces need root (running as uid {uid}); run the tests as root"
            ));
        }
        let mut lan = Lan {
            tag: tag.to_owned(),
            hosts: Vec::new(),
            spawned: Vec::new(),
        };
        let sw = lan.ns("switch");
        ip(&["netns", "add", &sw])?;
        lan.hosts.push("switch".into());
        ip(&["-n", &sw, "link", "add", "br0", "type", "bridge"])?;
        ip(&["-n", &sw, "link", "set", "br0", "up"])?;
        for (i, host) in hosts.iter().enumerate() {
            let ns = lan.ns(host);
            ip(&["netns", "add", &ns])?;
            lan.hosts.push((*host).to_owned());
            let port = format!("p{i}");
            ip(&[
                "link", "add", &port, "netns", &sw, "type", "veth", "peer", "name", "eth0",
                "netns", &ns,
            ])?;
            ip(&["-n", &sw, "link", "set", &port, "master", "br0"])?;
            ip(&["-n", &sw, "link", "set", &port, "up"])?;
            ip(&[
                "-n",
                &ns,
                "addr",
                "add",
                &format!("{}/24", Self::addr(i)),
                "dev",
                "eth0",
            ])?;
            ip(&["-n", &ns, "link", "set", "eth0", "up"])?;
            ip(&["-n", &ns, "link", "set", "lo", "up"])?;
        }
        Ok(lan)
    }

    /// The address of the `i`-th host given to [`Lan::new`].
    pub fn addr(i: usize) -> String {
        format!("10.77.0.{}", i + 1)
    }

    fn ns(&self, host: &str) -> String {
        format!("{}-{host}", self.tag)
    }

    /// Starts `program args` in `host`'s namespace, its output into `log`.
    pub fn spawn(&mut self, host: &str, name: &str, program: &Path, args: &[String], log: &Path) {
        let out = std::fs::File::create(log).expect("creating a log file");
        let err = out.try_clone().expect("cloning a log file handle");
        let child = Command::new("ip")
            .args(["netns", "exec", &self.ns(host)])
            .arg(program)
            .args(args)
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .unwrap_or_else(|e| panic!("starting {name} in {host}: {e}"));
        self.spawned.push(Spawned {
            name: name.to_owned(),
            child,
        });
    }

    /// Sends `signal` (e.g. `KILL`) to the process started as `name`.
    pub fn signal(&self, name: &str, signal: &str) {
        let s = self
            .spawned
            .iter()
            .rev()
            .find(|s| s.name == name)
            .unwrap_or_else(|| panic!("no process `{name}`"));
        let _ = Command::new("kill")
            .args([&format!("-{signal}"), &s.child.id().to_string()])
            .status();
    }

    /// SIGKILLs every process in `host`'s namespace (a machine that loses power: its `lfd`
    /// part and the services it started); the number of processes killed.
    pub fn kill_host(&self, host: &str) -> usize {
        let Ok(out) = Command::new("ip")
            .args(["netns", "pids", &self.ns(host)])
            .output()
        else {
            return 0;
        };
        let pids = String::from_utf8_lossy(&out.stdout).to_string();
        let pids: Vec<&str> = pids.split_whitespace().collect();
        if !pids.is_empty() {
            let _ = Command::new("kill").arg("-9").args(&pids).status();
        }
        pids.len()
    }

    /// Waits up to `timeout` for the process `name` to exit; its exit code (`None`: still
    /// running, or killed by a signal).
    pub fn wait(&mut self, name: &str, timeout: Duration) -> Option<i32> {
        let deadline = Instant::now() + timeout;
        let s = self
            .spawned
            .iter_mut()
            .rev()
            .find(|s| s.name == name)
            .unwrap_or_else(|| panic!("no process `{name}`"));
        loop {
            if let Ok(Some(status)) = s.child.try_wait() {
                return status.code();
            }
            if Instant::now() >= deadline {
                return None;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Lan {
    fn drop(&mut self) {
        // Every process in the namespaces (the services the `lfd run` parts started too).
        for host in &self.hosts {
            let ns = self.ns(host);
            if let Ok(out) = Command::new("ip").args(["netns", "pids", &ns]).output() {
                for pid in String::from_utf8_lossy(&out.stdout).split_whitespace() {
                    let _ = Command::new("kill").args(["-9", pid]).status();
                }
            }
        }
        for s in &mut self.spawned {
            let _ = s.child.kill();
            let _ = s.child.wait();
        }
        for host in &self.hosts {
            let _ = ip(&["netns", "del", &self.ns(host)]);
        }
    }
}

/// The lines of a log file (empty if it does not exist yet).
pub fn read_log(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_default()
}

/// A log file path in `dir`.
pub fn log_in(dir: &Path, name: &str) -> PathBuf {
    dir.join(format!("{name}.out"))
}

/// The absolute path of `deploy/zenoh/NAME` (a descriptor's zenoh file).
pub fn zenoh_file(name: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../deploy/zenoh")
        .join(name)
        .canonicalize()
        .expect("deploy/zenoh's files")
        .display()
        .to_string()
}

/// The arguments of `lfd run --deploy FILE --host HOST` with the services' logs in
/// `dir/HOST`, then `extra`.
pub fn deploy_part(file: &Path, host: &str, dir: &Path, extra: &[&str]) -> Vec<String> {
    let mut args: Vec<String> = [
        "run",
        "--deploy",
        &file.display().to_string(),
        "--host",
        host,
        "--bin-dir",
        &crate::bin_dir().display().to_string(),
        "--log-dir",
        &dir.join(host).display().to_string(),
    ]
    .iter()
    .map(|s| (*s).to_owned())
    .collect();
    args.extend(extra.iter().map(|s| (*s).to_owned()));
    args
}
