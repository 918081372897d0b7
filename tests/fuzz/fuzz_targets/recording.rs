//! An MCAP recording as `lfd replay` reads it: `lfd_recorder::reader::scan`, then
//! `RecordingReader` front to back; each message of a channel with a contract schema is also
//! checked as its type. The input is written to a temporary file (the reader takes a path).
#![no_main]

use lfd_fuzz::assert_names;
use lfd_recorder::messages::message_type;
use lfd_recorder::reader::{RecordingReader, scan};
use std::path::PathBuf;
use std::sync::OnceLock;

fn path() -> &'static PathBuf {
    static PATH: OnceLock<PathBuf> = OnceLock::new();
    PATH.get_or_init(|| {
        let dir = if std::path::Path::new("/dev/shm").is_dir() {
            PathBuf::from("/dev/shm")
        } else {
            std::env::temp_dir()
        };
        dir.join(format!("lfd-fuzz-recording-{}.mcap", std::process::id()))
    })
}

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let path = path();
    std::fs::write(path, data).expect("write the temporary recording");
    let name = path.display().to_string();
    match scan(path) {
        Err(e) => assert_names(&e.to_string(), &name),
        Ok(s) => {
            let mut r = RecordingReader::open(path).expect("scan opened it");
            let mut n = 0u64;
            while let Some(m) = r.next_message().expect("scan read it") {
                n += 1;
                if let Some(t) = m.channel.schema_name.as_deref().and_then(message_type) {
                    let _ = t.check(&m.data);
                }
            }
            assert_eq!(n, s.counts.values().sum::<u64>());
            assert_eq!(r.ending(), Some(&s.ending));
        }
    }
});
