//! `lfd_policy::PolicySpec::parse` (`lfd-policy --spec FILE`, TOML), then `Settings::resolve`
//! as the server does with no flags on top.
#![no_main]

use lfd_fuzz::assert_names;
use lfd_policy::{PolicySpec, Settings};
use std::path::Path;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return; // read_to_string refuses it before parsing
    };
    let path = Path::new("fuzz/policy.toml");
    match PolicySpec::parse(text, path) {
        Err(e) => assert_names(&e.to_string(), "fuzz/policy.toml"),
        Ok(spec) => {
            if let Err(e) = Settings::resolve(spec, PolicySpec::default()) {
                assert!(!e.to_string().is_empty());
            }
        }
    }
});
