//! A missing font is a typed error naming the Debian package (own test binary: plotters' font
//! table is process-wide and no other test here registers a font first).

use lfd_didactic::DidacticError;
use lfd_didactic::plot::register_font;

#[test]
fn a_missing_font_names_the_package() {
    let e = register_font("/nonexistent/DejaVuSans.ttf".as_ref()).unwrap_err();
    assert!(matches!(e, DidacticError::FontMissing { .. }), "{e:?}");
    assert!(e.to_string().contains("fonts-dejavu-core"), "{e}");
    // A file that is not a font is a different error, and still names the package.
    let dir = tempfile::tempdir().unwrap();
    let junk = dir.path().join("junk.ttf");
    std::fs::write(&junk, b"not a font").unwrap();
    let e = register_font(&junk).unwrap_err();
    assert!(matches!(e, DidacticError::BadFont { .. }), "{e:?}");
    assert!(e.to_string().contains("fonts-dejavu-core"), "{e}");
}
