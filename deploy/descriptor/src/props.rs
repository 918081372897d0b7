//! The bounded fuzzing of the launch descriptors (`Deployment::parse`), a proptest (not a
//! libFuzzer target of `tests/fuzz`): the committed
//! descriptors `deploy/deployments/*.toml`, mutated (bytes flipped, cut, inserted, lines
//! dropped or repeated), never panic, and an error names the file.

use crate::Deployment;
use proptest::prelude::*;
use std::path::{Path, PathBuf};

fn descriptors() -> Vec<(PathBuf, String)> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deployments");
    let mut v: Vec<(PathBuf, String)> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .map(|p| {
            let text = std::fs::read_to_string(&p).unwrap();
            (p, text)
        })
        .collect();
    v.sort();
    assert!(!v.is_empty(), "no descriptors in {}", dir.display());
    v
}

#[derive(Debug, Clone)]
enum Mutation {
    Flip(usize, u8),
    Truncate(usize),
    Insert(usize, u8),
    DropLine(usize),
    RepeatLine(usize),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<usize>(), 1u8..).prop_map(|(i, m)| Mutation::Flip(i, m)),
        any::<usize>().prop_map(Mutation::Truncate),
        (
            any::<usize>(),
            prop::sample::select(b"[]{}=\",.\n#'0-ax".to_vec())
        )
            .prop_map(|(i, b)| Mutation::Insert(i, b)),
        any::<usize>().prop_map(Mutation::DropLine),
        any::<usize>().prop_map(Mutation::RepeatLine),
    ]
}

fn mutate(text: &str, muts: &[Mutation]) -> Vec<u8> {
    let mut b = text.as_bytes().to_vec();
    for m in muts {
        let n = b.len().max(1);
        match *m {
            Mutation::Flip(i, x) if !b.is_empty() => b[i % n] ^= x,
            Mutation::Truncate(i) => b.truncate(i % n),
            Mutation::Insert(i, x) => b.insert(i % (b.len() + 1), x),
            Mutation::DropLine(i) | Mutation::RepeatLine(i) => {
                let mut lines: Vec<Vec<u8>> =
                    b.split(|&c| c == b'\n').map(<[u8]>::to_vec).collect();
                let k = i % lines.len();
                if matches!(m, Mutation::DropLine(_)) {
                    lines.remove(k);
                } else {
                    let l = lines[k].clone();
                    lines.insert(k, l);
                }
                b = lines.join(&b'\n');
            }
            _ => {}
        }
    }
    b
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn mutated_descriptors_never_panic_and_errors_name_the_file(
        which: usize,
        muts in proptest::collection::vec(mutation(), 1..6),
    ) {
        let all = descriptors();
        let (path, text) = &all[which % all.len()];
        let bytes = mutate(text, &muts);
        // `Deployment::load` reads with read_to_string: what is not UTF-8 never gets parsed.
        if let Ok(text) = std::str::from_utf8(&bytes)
            && let Err(e) = Deployment::parse(path, text)
        {
            let e = format!("{e:#}");
            prop_assert!(e.contains(&path.display().to_string()), "{}", e);
        }
    }
}
