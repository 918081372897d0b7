//! # lfd_bus: how every lfd process joins the zenoh network
//!
//! One [`BusArgs`] (flattened into each binary's clap arguments) and one [`open`] so that every
//! service starts with the same safe defaults:
//!
//! - peer mode, **multicast scouting off**, and explicit endpoints only: a process listens only
//!   where it is told (default `tcp/127.0.0.1:0`, loopback, an ephemeral port), never on all
//!   interfaces;
//! - `--connect` lists the peers or the router to reach; `--mode client` for a router set-up;
//! - a short transport lease so a frozen peer is noticed in about a second;
//! - **shared memory between processes on one machine** (zenoh's `shared-memory` transport
//!   optimisation): a message of 3 kB or more (a camera frame) is copied once into a pool of
//!   [`SHM_POOL_BYTES`] and local subscribers map it instead of reading it off the socket;
//!   subscribers on other machines get the same bytes over the network. `--shared-memory auto`
//!   (the default) turns it on only where the process may lock that memory
//!   ([`shared_memory_allowed`]); `on` and `off` force it;
//! - **TLS** (zenoh's `tls/HOST:PORT` endpoints, in `--listen` and `--connect` like `tcp/`): the
//!   certificates and keys come from the `--zenoh-config` file (`transport/link/tls`, as the
//!   secure profile of `deploy/make-credentials.sh` writes them); a file it names that cannot
//!   be read, or a `tls/` listener without a certificate, is an error naming the setting.
//!
//! Payloads go through [`lfd_msg::encode`]/[`lfd_msg::decode`] only (services do it through
//! `lfd_service`'s typed endpoints).

use zenoh::Wait;

/// The default listening endpoint: loopback, a port chosen by the OS.
pub const DEFAULT_LISTEN: &str = "tcp/127.0.0.1:0";

/// zenoh session mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Mode {
    /// Talk to other peers directly (the default; no router needed).
    Peer,
    /// Talk only through a router given with `--connect`.
    Client,
    /// Be a router for clients.
    Router,
}

impl Mode {
    /// zenoh's name of the mode.
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Peer => "peer",
            Mode::Client => "client",
            Mode::Router => "router",
        }
    }
}

/// The shared-memory pool of a session that sends large messages (bytes): 18 frames of
/// 320x240 RGB, 4 of 640x480. A message that finds the pool full goes over the socket.
pub const SHM_POOL_BYTES: usize = 4 << 20;

/// Locked memory a process needs, at least, for [`SharedMemory::Auto`] to turn shared memory
/// on (zenoh locks its own pool and every pool it maps from a publisher).
pub const SHM_MIN_MEMLOCK_BYTES: u64 = 64 << 20;

/// Whether frames between processes of one machine go through shared memory.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum SharedMemory {
    /// On where [`shared_memory_allowed`] says the process may lock the pools, else off.
    #[default]
    Auto,
    /// On (zenoh logs an error and uses the socket if it cannot create the pool).
    On,
    /// Off: every message goes over the socket.
    Off,
}

impl SharedMemory {
    /// The `--shared-memory` value.
    pub fn as_str(self) -> &'static str {
        match self {
            SharedMemory::Auto => "auto",
            SharedMemory::On => "on",
            SharedMemory::Off => "off",
        }
    }
}

impl std::str::FromStr for SharedMemory {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        [SharedMemory::Auto, SharedMemory::On, SharedMemory::Off]
            .into_iter()
            .find(|m| m.as_str() == s)
            .ok_or_else(|| format!("`{s}`: expected auto, on or off"))
    }
}

/// `Ok` when this process may lock the shared-memory pools zenoh maps (it has
/// `CAP_IPC_LOCK`, e.g. root, or a locked-memory limit of at least
/// [`SHM_MIN_MEMLOCK_BYTES`]); `Err` says why not (read from `/proc/self/status` and
/// `/proc/self/limits`, Linux). Without it zenoh could map a publisher's pool and then fail
/// to lock it.
pub fn shared_memory_allowed() -> Result<(), String> {
    let status = std::fs::read_to_string("/proc/self/status")
        .map_err(|e| format!("cannot read /proc/self/status: {e}"))?;
    const CAP_IPC_LOCK: u32 = 14;
    let cap_eff = status
        .lines()
        .find_map(|l| l.strip_prefix("CapEff:"))
        .and_then(|v| u64::from_str_radix(v.trim(), 16).ok())
        .ok_or("no CapEff line in /proc/self/status")?;
    if cap_eff & (1 << CAP_IPC_LOCK) != 0 {
        return Ok(());
    }
    let limits = std::fs::read_to_string("/proc/self/limits")
        .map_err(|e| format!("cannot read /proc/self/limits: {e}"))?;
    let soft = limits
        .lines()
        .find(|l| l.starts_with("Max locked memory"))
        .and_then(|l| l.split_whitespace().nth(3))
        .ok_or("no `Max locked memory` line in /proc/self/limits")?;
    if soft == "unlimited" {
        return Ok(());
    }
    let bytes: u64 = soft
        .parse()
        .map_err(|_| format!("unreadable locked-memory limit `{soft}`"))?;
    if bytes >= SHM_MIN_MEMLOCK_BYTES {
        Ok(())
    } else {
        Err(format!(
            "the locked-memory limit is {} KiB (`ulimit -l`), below {} KiB, and the process \
             has no CAP_IPC_LOCK",
            bytes >> 10,
            SHM_MIN_MEMLOCK_BYTES >> 10
        ))
    }
}

/// The zenoh flags every lfd binary accepts.
#[derive(Debug, Clone, clap::Args)]
pub struct BusArgs {
    /// zenoh mode (default: the config file's, else peer).
    #[arg(long = "zenoh-mode", value_enum)]
    pub mode: Option<Mode>,
    /// A zenoh JSON5 configuration file; the other flags are applied on top of it. Multicast
    /// scouting stays off whatever the file says.
    #[arg(long = "zenoh-config", value_name = "FILE")]
    pub zenoh_config: Option<std::path::PathBuf>,
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447` or `tls/10.0.0.1:7447` (TLS: the
    /// certificates in the --zenoh-config file) (repeatable). Default: loopback with an
    /// ephemeral port. Give an address other than loopback only on purpose.
    #[arg(long = "listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Endpoints of peers or of a router to connect to (repeatable).
    #[arg(long = "connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Prefix of every key expression (several systems can share one network).
    #[arg(long = "key-prefix", default_value = lfd_msg::topics::DEFAULT_PREFIX)]
    pub prefix: String,
    /// Shared memory with the other processes of this machine (see the crate docs). `auto`
    /// keeps a `--zenoh-config` file's setting.
    #[arg(long = "shared-memory", value_enum, default_value = "auto")]
    pub shared_memory: SharedMemory,
}

impl Default for BusArgs {
    fn default() -> Self {
        BusArgs {
            mode: None,
            zenoh_config: None,
            listen: Vec::new(),
            connect: Vec::new(),
            prefix: lfd_msg::topics::DEFAULT_PREFIX.to_owned(),
            shared_memory: SharedMemory::Auto,
        }
    }
}

/// Errors opening the session or exchanging messages.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// A flag is not a valid endpoint or the configuration was rejected.
    #[error("invalid zenoh configuration ({what}): {reason}")]
    Config {
        /// Which setting.
        what: String,
        /// zenoh's message.
        reason: String,
    },
    /// The session could not be opened (e.g. client mode and no router reachable).
    #[error(
        "cannot open the zenoh session (mode {mode}, listen {listen:?}, connect {connect:?}): {reason}"
    )]
    Open {
        /// Mode.
        mode: &'static str,
        /// Listen endpoints.
        listen: Vec<String>,
        /// Connect endpoints.
        connect: Vec<String>,
        /// zenoh's message.
        reason: String,
    },
    /// A zenoh operation failed.
    #[error("zenoh {op} on `{key}` failed: {reason}")]
    Zenoh {
        /// The operation.
        op: &'static str,
        /// The key expression.
        key: String,
        /// zenoh's message.
        reason: String,
    },
    /// A payload could not be encoded or decoded.
    #[error(transparent)]
    Codec(#[from] lfd_msg::CodecError),
}

impl BusArgs {
    /// Arguments for tests and embedded use: peer mode, listening on `listen` (if any) and
    /// connecting to `connect`.
    pub fn loopback(listen: &[&str], connect: &[&str]) -> Self {
        BusArgs {
            listen: listen.iter().map(|s| (*s).to_owned()).collect(),
            connect: connect.iter().map(|s| (*s).to_owned()).collect(),
            ..BusArgs::default()
        }
    }

    /// The session mode these arguments give (the flag, else the file's, else peer).
    pub fn effective_mode(&self, config: &zenoh::Config) -> Mode {
        self.mode.unwrap_or_else(|| {
            match config
                .get_json("mode")
                .ok()
                .as_deref()
                .map(|m| m.trim_matches('"'))
            {
                Some("client") => Mode::Client,
                Some("router") => Mode::Router,
                _ => Mode::Peer,
            }
        })
    }

    /// The zenoh configuration these arguments describe: the `--zenoh-config` file if given
    /// (else zenoh's defaults), then the flags on top. Without a file, a peer listens on
    /// loopback only ([`DEFAULT_LISTEN`]); multicast scouting is always off.
    pub fn config(&self) -> Result<zenoh::Config, BusError> {
        let mut config = match &self.zenoh_config {
            Some(path) => zenoh::Config::from_file(path).map_err(|e| BusError::Config {
                what: format!("--zenoh-config {}", path.display()),
                reason: e.to_string(),
            })?,
            None => zenoh::Config::default(),
        };
        let mode = self.effective_mode(&config);
        let from_file = self.zenoh_config.is_some();
        let mut set = |key: &str, value: String| {
            config
                .insert_json5(key, &value)
                .map_err(|e| BusError::Config {
                    what: format!("{key} = {value}"),
                    reason: e.to_string(),
                })
        };
        let json_list = |v: &[String]| {
            format!(
                "[{}]",
                v.iter()
                    .map(|s| format!("{s:?}"))
                    .collect::<Vec<_>>()
                    .join(",")
            )
        };
        set("mode", format!("{:?}", mode.as_str()))?;
        set("scouting/multicast/enabled", "false".into())?;
        if !self.listen.is_empty() {
            set("listen/endpoints", json_list(&self.listen))?;
        } else if !from_file {
            // A client does not listen; peers and routers listen on loopback by default.
            let listen = if mode == Mode::Client {
                Vec::new()
            } else {
                vec![DEFAULT_LISTEN.to_owned()]
            };
            set("listen/endpoints", json_list(&listen))?;
        }
        if !self.connect.is_empty() || !from_file {
            set("connect/endpoints", json_list(&self.connect))?;
        }
        if !from_file {
            set("transport/link/tx/lease", "1000".into())?;
            set("transport/link/tx/keep_alive", "4".into())?;
        }
        let shm = match self.shared_memory {
            SharedMemory::On => Some(true),
            SharedMemory::Off => Some(false),
            SharedMemory::Auto if from_file => None,
            SharedMemory::Auto => Some(shared_memory_allowed().is_ok()),
        };
        if let Some(on) = shm {
            set("transport/shared_memory/enabled", on.to_string())?;
            if on && !from_file {
                set(
                    "transport/shared_memory/transport_optimization/pool_size",
                    SHM_POOL_BYTES.to_string(),
                )?;
            }
        }
        check_tls(&config, self.zenoh_config.as_deref())?;
        Ok(config)
    }
}

/// The TLS settings that name files (under `transport/link/tls/`).
pub const TLS_FILE_SETTINGS: [&str; 5] = [
    "root_ca_certificate",
    "listen_certificate",
    "listen_private_key",
    "connect_certificate",
    "connect_private_key",
];

/// A JSON string's value (`"a\\b"` -> `a\b`); `None` for anything else (`null`).
fn json_string(json: &str) -> Option<String> {
    let inner = json.strip_prefix('"')?.strip_suffix('"')?;
    let mut out = String::with_capacity(inner.len());
    let mut chars = inner.chars();
    while let Some(c) = chars.next() {
        if c == '\\' {
            out.extend(chars.next());
        } else {
            out.push(c);
        }
    }
    Some(out)
}

/// The TLS transport's settings (zenoh's `tls/HOST:PORT` endpoints), checked before zenoh
/// reads them: every file they name must be readable, and a `tls/` listening endpoint needs
/// a certificate and its key. zenoh's own errors would not name the file or the setting.
fn check_tls(config: &zenoh::Config, file: Option<&std::path::Path>) -> Result<(), BusError> {
    let origin = file.map_or_else(String::new, |f| format!(" in {}", f.display()));
    let setting = |name: &str| {
        config
            .get_json(&format!("transport/link/tls/{name}"))
            .ok()
            .as_deref()
            .and_then(json_string)
    };
    for name in TLS_FILE_SETTINGS {
        if let Some(path) = setting(name) {
            std::fs::File::open(&path).map_err(|e| BusError::Config {
                what: format!("transport/link/tls/{name} = {path:?}{origin}"),
                reason: format!("cannot read {path}: {e}"),
            })?;
        }
    }
    let listen = config.get_json("listen/endpoints").unwrap_or_default();
    if listen.contains("\"tls/") {
        for name in ["listen_certificate", "listen_private_key"] {
            if setting(name).is_none() {
                return Err(BusError::Config {
                    what: format!("listen/endpoints = {listen}{origin}"),
                    reason: format!(
                        "a tls/ endpoint to listen on needs transport/link/tls/{name} (the \
                         secure profile's router.json5, deploy/make-credentials.sh, has it)"
                    ),
                });
            }
        }
    }
    Ok(())
}

/// Opens a session with these arguments.
pub fn open(args: &BusArgs) -> Result<zenoh::Session, BusError> {
    let config = args.config()?;
    let mode = args.effective_mode(&config).as_str();
    zenoh::open(config).wait().map_err(|e| BusError::Open {
        mode,
        listen: args.listen.clone(),
        connect: args.connect.clone(),
        reason: e.to_string(),
    })
}

/// Opens a session with these arguments, from async code.
pub async fn open_async(args: &BusArgs) -> Result<zenoh::Session, BusError> {
    let config = args.config()?;
    let mode = args.effective_mode(&config).as_str();
    zenoh::open(config).await.map_err(|e| BusError::Open {
        mode,
        listen: args.listen.clone(),
        connect: args.connect.clone(),
        reason: e.to_string(),
    })
}

/// A `tcp/127.0.0.1:PORT` endpoint on a port that was free a moment ago (the OS picks it), for
/// a process that must tell others where it listens. Another process could take the port in
/// between; the session's `open` then fails and says so.
pub fn free_loopback_endpoint() -> Result<String, BusError> {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").map_err(|e| BusError::Config {
        what: "a free loopback port".into(),
        reason: e.to_string(),
    })?;
    let port = listener.local_addr().map_err(|e| BusError::Config {
        what: "a free loopback port".into(),
        reason: e.to_string(),
    })?;
    Ok(format!("tcp/127.0.0.1:{}", port.port()))
}

/// Waits until at least one subscriber matches a publisher on `key`, up to `timeout`; returns
/// whether one did. Puts made before a subscriber is known are lost without error, so a
/// publisher that must not lose its first messages waits here first.
pub fn wait_for_subscriber(
    publisher: &zenoh::pubsub::Publisher<'_>,
    timeout: std::time::Duration,
) -> bool {
    let deadline = std::time::Instant::now() + timeout;
    loop {
        if publisher
            .matching_status()
            .wait()
            .map(|s| s.matching())
            .unwrap_or(false)
        {
            return true;
        }
        if std::time::Instant::now() >= deadline {
            return false;
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_listen_on_loopback_only_and_scout_without_multicast() {
        let c = BusArgs::default().config().unwrap();
        let json = format!("{c}");
        assert!(json.contains("tcp/127.0.0.1:0"), "{json}");
        assert!(!json.contains("[::]"), "{json}");
        let multicast = c.get_json("scouting/multicast/enabled").unwrap();
        assert_eq!(multicast, "false");
    }

    #[test]
    fn shared_memory_follows_the_flag_and_auto_follows_the_locked_memory_check() {
        let enabled = |shared_memory| {
            let c = BusArgs {
                shared_memory,
                ..BusArgs::default()
            }
            .config()
            .unwrap();
            c.get_json("transport/shared_memory/enabled").unwrap()
        };
        assert_eq!(enabled(SharedMemory::On), "true");
        assert_eq!(enabled(SharedMemory::Off), "false");
        assert_eq!(
            enabled(SharedMemory::Auto),
            shared_memory_allowed().is_ok().to_string()
        );
        let on = BusArgs {
            shared_memory: SharedMemory::On,
            ..BusArgs::default()
        }
        .config()
        .unwrap();
        assert_eq!(
            on.get_json("transport/shared_memory/transport_optimization/pool_size")
                .unwrap(),
            SHM_POOL_BYTES.to_string()
        );
    }

    #[test]
    fn the_shared_memory_flag_parses_what_it_prints() {
        for m in [SharedMemory::Auto, SharedMemory::On, SharedMemory::Off] {
            assert_eq!(m.as_str().parse::<SharedMemory>(), Ok(m));
        }
        assert!("yes".parse::<SharedMemory>().unwrap_err().contains("`yes`"));
    }

    #[test]
    fn tls_endpoints_are_accepted_with_the_same_safe_defaults() {
        let c = BusArgs {
            mode: Some(Mode::Client),
            ..BusArgs::loopback(&[], &["tls/10.0.0.1:7447"])
        }
        .config()
        .unwrap();
        assert_eq!(
            c.get_json("connect/endpoints").unwrap(),
            r#"["tls/10.0.0.1:7447"]"#
        );
        assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "false");
        assert_eq!(c.get_json("transport/link/tx/lease").unwrap(), "1000");
    }

    /// A zenoh file named after the test, with `text`.
    fn config_file(name: &str, text: &str) -> std::path::PathBuf {
        let path =
            std::env::temp_dir().join(format!("lfd-bus-{}-{name}.json5", std::process::id()));
        std::fs::write(&path, text).unwrap();
        path
    }

    #[test]
    fn a_missing_tls_file_is_an_error_naming_the_setting_and_the_file() {
        let file = config_file(
            "missing-cert",
            r#"{ mode: "client", connect: { endpoints: ["tls/127.0.0.1:7447"] },
                 transport: { link: { tls: { root_ca_certificate: "/nonexistent/ca.crt" } } } }"#,
        );
        let args = BusArgs {
            zenoh_config: Some(file.clone()),
            ..BusArgs::default()
        };
        let err = args.config().unwrap_err().to_string();
        std::fs::remove_file(&file).unwrap();
        assert!(
            err.contains("transport/link/tls/root_ca_certificate")
                && err.contains("/nonexistent/ca.crt")
                && err.contains(&file.display().to_string())
                && err.contains("No such file"),
            "{err}"
        );
    }

    #[test]
    fn a_tls_listener_without_a_certificate_is_an_error_naming_what_is_missing() {
        let err = BusArgs::loopback(&["tls/127.0.0.1:0"], &[])
            .config()
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("tls/127.0.0.1:0")
                && err.contains("transport/link/tls/listen_certificate"),
            "{err}"
        );
    }

    #[test]
    fn json_strings_are_unescaped_and_null_is_none() {
        assert_eq!(json_string(r#""/a/b c""#).as_deref(), Some("/a/b c"));
        assert_eq!(json_string(r#""a\\b\"c""#).as_deref(), Some(r#"a\b"c"#));
        assert_eq!(json_string("null"), None);
    }

    #[test]
    fn bad_endpoint_is_a_config_error_naming_it() {
        let args = BusArgs::loopback(&["not-an-endpoint"], &[]);
        let err = args.config().unwrap_err().to_string();
        assert!(err.contains("listen/endpoints"), "{err}");
    }
}
