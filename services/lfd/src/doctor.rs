//! `lfd doctor`: one line per check, with the fix for anything missing.
//!
//! MuJoCo is checked by loading the shared library at run time (this binary does not link it),
//! EGL by opening an offscreen pbuffer context the way MuJoCo's renderer does.

// dlopen of libmujoco and EGL display creation are FFI: unsafe is confined to this module.
#![allow(unsafe_code)]

use std::ffi::{CStr, c_char};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The MuJoCo version mujoco-rs 7.0.0 wraps.
pub const MUJOCO_VERSION: &str = "3.17.0";
/// Where deploy/setup.sh installs it (the build's MUJOCO_DYNAMIC_LINK_DIR).
pub const MUJOCO_DIR: &str = match option_env!("MUJOCO_DYNAMIC_LINK_DIR") {
    Some(dir) => dir,
    None => "/opt/mujoco-3.17.0/lib",
};
const FIX_SETUP: &str = "run deploy/setup.sh (as root or with sudo)";

/// The result of one check.
#[derive(Debug)]
pub struct Check {
    /// What was checked.
    pub name: &'static str,
    /// Passed?
    pub ok: bool,
    /// What was found, or what is missing and how to fix it.
    pub detail: String,
}

impl Check {
    fn ok(name: &'static str, detail: String) -> Self {
        Check {
            name,
            ok: true,
            detail,
        }
    }
    fn fail(name: &'static str, detail: String) -> Self {
        Check {
            name,
            ok: false,
            detail,
        }
    }
}

/// Runs every check and prints one line each; returns whether all passed.
pub fn run() -> bool {
    let checks = [
        check_mujoco(Path::new(MUJOCO_DIR)),
        check_egl(),
        check_opencv(),
        check_zenoh(),
    ];
    for c in &checks {
        println!(
            "{:<4}  {:<16} {}",
            if c.ok { "ok" } else { "FAIL" },
            c.name,
            c.detail
        );
    }
    let failed = checks.iter().filter(|c| !c.ok).count();
    if failed > 0 {
        println!(
            "{failed} of {} checks failed: the fixes are above",
            checks.len()
        );
    } else {
        println!("all {} checks passed", checks.len());
    }
    failed == 0
}

/// Loads `libmujoco.so.3.17.0` from `dir` (falling back to the loader's search path) and asks
/// it for its version.
pub fn check_mujoco(dir: &Path) -> Check {
    let file = format!("libmujoco.so.{MUJOCO_VERSION}");
    check_mujoco_candidates(dir, &[dir.join(&file), PathBuf::from(&file)])
}

/// Tries each candidate path of libmujoco in turn (a bare file name searches the loader path).
fn check_mujoco_candidates(dir: &Path, candidates: &[PathBuf]) -> Check {
    const NAME: &str = "MuJoCo library";
    let file = format!("libmujoco.so.{MUJOCO_VERSION}");
    let mut errors = Vec::new();
    for path in candidates {
        // SAFETY: loading libmujoco runs no initialisers with preconditions; the symbol has the
        // C signature `const char* mj_versionString(void)` (mujoco.h) and returns a static string.
        let loaded = unsafe { libloading::Library::new(path) };
        match loaded {
            Ok(lib) => {
                let version = unsafe {
                    lib.get::<unsafe extern "C" fn() -> *const c_char>(b"mj_versionString\0")
                        .map(|f| CStr::from_ptr(f()).to_string_lossy().into_owned())
                };
                return match version {
                    Ok(v) if v == MUJOCO_VERSION => {
                        Check::ok(NAME, format!("{v} ({})", path.display()))
                    }
                    Ok(v) => Check::fail(
                        NAME,
                        format!(
                            "{} is version {v}, mujoco-rs needs {MUJOCO_VERSION}: {FIX_SETUP}",
                            path.display()
                        ),
                    ),
                    Err(e) => Check::fail(
                        NAME,
                        format!("{} is not MuJoCo ({e}): {FIX_SETUP}", path.display()),
                    ),
                };
            }
            // libloading's message names the path.
            Err(e) => errors.push(e.to_string()),
        }
    }
    Check::fail(
        NAME,
        format!(
            "{file} not found in {} nor on the loader path ({}): {FIX_SETUP}",
            dir.display(),
            errors.join("; ")
        ),
    )
}

/// Opens an offscreen EGL context on the first device that gives one, as the renderer does.
pub fn check_egl() -> Check {
    const NAME: &str = "EGL offscreen";
    match open_egl_context() {
        Ok(detail) => Check::ok(NAME, detail),
        Err(e) => Check::fail(
            NAME,
            format!(
                "{e}: install the Mesa EGL runtime (apt-get install libegl1 libegl-mesa0 \
                 libgl1-mesa-dri, or {FIX_SETUP})"
            ),
        ),
    }
}

fn open_egl_context() -> Result<String, String> {
    use glutin::api::egl::{device::Device, display::Display};
    use glutin::config::{ConfigSurfaceTypes, ConfigTemplateBuilder};
    use glutin::context::{ContextApi, ContextAttributesBuilder, GlProfile, Version};
    use glutin::prelude::*;
    use glutin::surface::{PbufferSurface, SurfaceAttributesBuilder};
    use std::num::NonZero;

    let devices = Device::query_devices().map_err(|e| format!("no EGL ({e})"))?;
    let mut errors = Vec::new();
    for (index, device) in devices.enumerate() {
        let attempt = (|| -> Result<String, glutin::error::Error> {
            // SAFETY: `device` comes from query_devices; no native display is needed.
            let display = unsafe { Display::with_device(&device, None)? };
            let template = ConfigTemplateBuilder::new()
                .with_surface_type(ConfigSurfaceTypes::PBUFFER)
                .build();
            // SAFETY: valid display and template.
            let config = unsafe { display.find_configs(template)? }
                .next()
                .ok_or_else(|| {
                    glutin::error::Error::from(glutin::error::ErrorKind::NotSupported(
                        "no pbuffer config",
                    ))
                })?;
            let attrs = ContextAttributesBuilder::new()
                .with_profile(GlProfile::Compatibility)
                .with_context_api(ContextApi::OpenGl(Some(Version::new(2, 0))))
                .build(None);
            // SAFETY: valid display, config and attributes.
            let context = unsafe { display.create_context(&config, &attrs)? };
            let size = NonZero::new(16).expect("16 is not zero");
            let surface_attrs = SurfaceAttributesBuilder::<PbufferSurface>::new().build(size, size);
            // SAFETY: valid display, config and non-zero size.
            let surface = unsafe { display.create_pbuffer_surface(&config, &surface_attrs)? };
            let _current = context.make_current(&surface)?;
            let kind = if device.extensions().contains("EGL_MESA_device_software") {
                "software".to_owned()
            } else {
                device.name().unwrap_or("unnamed").to_owned()
            };
            Ok(format!(
                "pbuffer context on EGL device {index} ({kind}), {}",
                display.version_string()
            ))
        })();
        match attempt {
            Ok(s) => return Ok(s),
            Err(e) => errors.push(format!("device {index}: {e}")),
        }
    }
    if errors.is_empty() {
        Err("no EGL device found".into())
    } else {
        Err(format!(
            "no EGL device opened a context ({})",
            errors.join("; ")
        ))
    }
}

/// OpenCV is not linked into `lfd` (only `lfd-vision` links it): load `libopencv_core` at run
/// time and ask it for its version (`cv::getVersionMajor/Minor/Revision`, plain `int()`
/// functions), else ask `lfd-vision --version` next to this executable.
fn check_opencv() -> Check {
    const NAME: &str = "OpenCV";
    const FIX: &str = "apt-get install libopencv-dev (or run deploy/setup.sh)";
    let mut errors = Vec::new();
    for file in [
        "libopencv_core.so",
        "libopencv_core.so.406",
        "libopencv_core.so.4.6.0",
    ] {
        match opencv_version_of(file) {
            Ok((major, minor, rev)) if major >= 4 => {
                return Check::ok(NAME, format!("{major}.{minor}.{rev} ({file})"));
            }
            Ok((major, minor, rev)) => {
                return Check::fail(
                    NAME,
                    format!("{file} is {major}.{minor}.{rev}, need 4.x: {FIX}"),
                );
            }
            Err(e) => errors.push(format!("{file}: {e}")),
        }
    }
    if let Some(vision) = std::env::current_exe()
        .ok()
        .map(|e| e.with_file_name("lfd-vision"))
        .filter(|p| p.exists())
    {
        match std::process::Command::new(&vision)
            .arg("--version")
            .output()
        {
            Ok(out) if out.status.success() => {
                return Check::ok(
                    NAME,
                    format!(
                        "{} runs ({})",
                        vision.display(),
                        String::from_utf8_lossy(&out.stdout).trim()
                    ),
                );
            }
            Ok(out) => errors.push(format!("{} --version: {}", vision.display(), out.status)),
            Err(e) => errors.push(format!("{}: {e}", vision.display())),
        }
    }
    Check::fail(NAME, format!("{}: {FIX}", errors.join("; ")))
}

fn opencv_version_of(file: &str) -> Result<(i32, i32, i32), String> {
    // SAFETY: loading libopencv_core runs its static initialisers, which have no
    // preconditions; the three symbols are `int cv::getVersionMajor()` (and Minor, Revision)
    // of opencv2/core/utility.hpp, mangled by the Itanium C++ ABI, taking nothing and
    // returning an int.
    unsafe {
        let lib = libloading::Library::new(file).map_err(|e| e.to_string())?;
        let get = |sym: &[u8]| -> Result<i32, String> {
            let f: libloading::Symbol<unsafe extern "C" fn() -> i32> =
                lib.get(sym).map_err(|e| e.to_string())?;
            Ok(f())
        };
        Ok((
            get(b"_ZN2cv15getVersionMajorEv")?,
            get(b"_ZN2cv15getVersionMinorEv")?,
            get(b"_ZN2cv18getVersionRevisionEv")?,
        ))
    }
}

/// Opens two peer sessions on loopback (multicast scouting off), one listening on an ephemeral
/// port and one connecting to it, and sends a message from one to the other.
fn check_zenoh() -> Check {
    const NAME: &str = "zenoh loopback";
    match zenoh_round_trip() {
        Ok(detail) => Check::ok(NAME, detail),
        Err(e) => Check::fail(
            NAME,
            format!(
                "{e}: check that the loopback interface is up and no firewall blocks 127.0.0.1"
            ),
        ),
    }
}

fn zenoh_round_trip() -> Result<String, String> {
    use zenoh::Wait;
    let endpoint = lfd_bus::free_loopback_endpoint().map_err(|e| e.to_string())?;
    let listener =
        lfd_bus::open(&lfd_bus::BusArgs::loopback(&[&endpoint], &[])).map_err(|e| e.to_string())?;
    let key = "lfd/doctor/ping";
    let subscriber = listener
        .declare_subscriber(key)
        .wait()
        .map_err(|e| e.to_string())?;
    let talker = lfd_bus::open(&lfd_bus::BusArgs::loopback(&[], &[endpoint.as_str()]))
        .map_err(|e| e.to_string())?;
    let publisher = talker
        .declare_publisher(key)
        .wait()
        .map_err(|e| e.to_string())?;
    if !lfd_bus::wait_for_subscriber(&publisher, Duration::from_secs(5)) {
        return Err(format!(
            "the second session did not see the first at {endpoint} within 5 s"
        ));
    }
    let start = Instant::now();
    publisher
        .put(b"ping".to_vec())
        .wait()
        .map_err(|e| e.to_string())?;
    let sample = subscriber
        .recv_timeout(Duration::from_secs(5))
        .map_err(|e| e.to_string())?
        .ok_or("no message within 5 s")?;
    let latency = start.elapsed();
    if sample.payload().to_bytes().as_ref() != b"ping" {
        return Err("the message arrived corrupted".into());
    }
    let _ = talker.close().wait();
    let _ = listener.close().wait();
    Ok(format!(
        "peer sessions on {endpoint}, message delivered in {latency:.1?}"
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_mujoco_names_the_library_and_the_fix() {
        let dir = Path::new("/nonexistent/mujoco/lib");
        let c = check_mujoco_candidates(dir, &[dir.join("libmujoco.so.3.17.0")]);
        assert!(!c.ok);
        assert!(
            c.detail
                .contains("libmujoco.so.3.17.0 not found in /nonexistent"),
            "{}",
            c.detail
        );
        assert!(c.detail.contains("deploy/setup.sh"), "{}", c.detail);
    }

    #[test]
    fn a_library_that_is_not_mujoco_is_reported() {
        // libm exists everywhere and has no mj_versionString.
        let c = check_mujoco_candidates(Path::new("/"), &[PathBuf::from("libm.so.6")]);
        assert!(!c.ok);
        assert!(c.detail.contains("is not MuJoCo"), "{}", c.detail);
    }

    #[test]
    fn installed_mujoco_reports_its_version() {
        let c = check_mujoco(Path::new(MUJOCO_DIR));
        assert!(c.ok, "{}", c.detail);
        assert!(c.detail.starts_with("3.17.0 ("), "{}", c.detail);
    }

    #[test]
    fn zenoh_check_delivers_a_message() {
        let c = check_zenoh();
        assert!(c.ok, "{}", c.detail);
        assert!(c.detail.contains("tcp/127.0.0.1:"), "{}", c.detail);
    }
}
