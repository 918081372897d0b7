//! `render` writes five non-empty PNGs (checked from their signature and IHDR header).

use lfd_didactic::figures::Figures;
use lfd_didactic::plot::{DEFAULT_FONT, FILE_NAMES, render};

#[test]
fn render_writes_five_pngs() {
    let figs = Figures::compute(7).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("figs");
    let paths = render(&figs, &out, DEFAULT_FONT.as_ref()).unwrap();
    assert_eq!(paths.len(), 5);
    for (path, name) in paths.iter().zip(FILE_NAMES) {
        assert_eq!(path.file_name().unwrap(), name);
        let bytes = std::fs::read(path).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{name}: not a PNG");
        assert_eq!(&bytes[12..16], b"IHDR", "{name}: no IHDR first");
        let width = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
        let height = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
        assert!(width >= 1000 && height >= 500, "{name}: {width} x {height}");
        // A blank image compresses to a few kB; drawn panels do not.
        assert!(bytes.len() > 50_000, "{name}: only {} bytes", bytes.len());
    }
}
