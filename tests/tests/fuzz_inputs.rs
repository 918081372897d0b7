//! The bounded part of the fuzzing (`tests/fuzz/`): property tests over the functions the fuzz
//! targets call, with a fixed number of cases. For each decoder or parser: every committed seed
//! of its corpus (`tests/fuzz/corpus/TARGET/`: `valid-*` must decode, `invalid-*` must not),
//! random bytes, mutations of the seeds (bit flips, truncations, insertions, removals) and,
//! where easy, generated valid inputs. Properties: no panic; an error names the file or the
//! message type; what decodes encodes again to an equal value.
//!
//! The seeds are written by `write_fuzz_seeds` (ignored; run it with `LFD_WRITE_FUZZ_SEEDS=1
//! cargo test --release -p lfd_tests --test fuzz_inputs -- --ignored write_fuzz_seeds`), from
//! the crates' own encoders; the message seeds are the golden bytes of
//! `services/message/tests/wire.rs`.

use lfd_data::matrix::{parse_csv, parse_npy, to_csv, write_npy};
use lfd_data::{Dataset, Demo, FileKind, PixelSource, decode_file, encode_file};
use lfd_msg::Message;
use lfd_policy::{PolicySpec, Settings};
use lfd_recorder::messages::message_type;
use lfd_recorder::reader::{RecordingReader, scan};
use lfd_tasks::{CalibrationModel, Controller, Observation, Recipe, Task, TaskModel};
use lfd_vision::input::{SourceArg, SourceSpec};
use policy::BayesianGmm;
use policy::nalgebra::DMatrix;
use proptest::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// The name given to the file decoders; their errors must contain it.
const NAME: &str = "fuzz-input.lfd";

fn corpus_dir(target: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fuzz/corpus")
        .join(target)
}

/// The committed seeds of `target`, sorted by name.
fn seeds(target: &str) -> Vec<(String, Vec<u8>)> {
    let dir = corpus_dir(target);
    let mut out: Vec<(String, Vec<u8>)> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| {
            let p = e.unwrap().path();
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            (name, std::fs::read(&p).unwrap())
        })
        .collect();
    out.sort();
    assert!(!out.is_empty(), "{}: no seeds", dir.display());
    out
}

/// The seeds' bytes of each target, read once.
type SeedCache = std::sync::Mutex<std::collections::HashMap<String, &'static [Vec<u8>]>>;

fn seed_bytes(target: &str) -> &'static [Vec<u8>] {
    static ALL: OnceLock<SeedCache> = OnceLock::new();
    let mut map = ALL.get_or_init(Default::default).lock().unwrap();
    map.entry(target.to_owned()).or_insert_with(|| {
        let v: Vec<Vec<u8>> = seeds(target).into_iter().map(|(_, b)| b).collect();
        Box::leak(v.into_boxed_slice())
    })
}

/// Every seed: `valid-*` must pass `check` (return `true`), `invalid-*` must not.
fn seeds_behave(target: &str, check: impl Fn(&[u8]) -> bool) {
    for (name, bytes) in seeds(target) {
        let ok = check(&bytes);
        if name.starts_with("valid-") {
            assert!(ok, "{target}/{name} should decode");
        } else {
            assert!(
                name.starts_with("invalid-"),
                "{target}/{name}: valid- or invalid-"
            );
            assert!(!ok, "{target}/{name} should not decode");
        }
    }
}

fn assert_names(message: &str, what: &str) {
    assert!(
        !message.is_empty() && message.contains(what),
        "the error does not name {what}: {message:?}"
    );
}

// ---------------------------------------------------------------------------------------------
// The checks, one per fuzz target (the same calls and properties as tests/fuzz/fuzz_targets/).

/// The file-input convention of the fuzz targets: first byte even, the rest is the file; odd,
/// the rest is a payload put in a valid envelope of `kind`.
fn file_input(kind: FileKind, data: &[u8]) -> Vec<u8> {
    match data.split_first() {
        None => Vec::new(),
        Some((mode, rest)) if mode & 1 == 0 => rest.to_vec(),
        Some((_, payload)) => envelope(kind, payload),
    }
}

fn envelope(kind: FileKind, payload: &[u8]) -> Vec<u8> {
    #[derive(serde::Serialize)]
    struct Envelope<'a> {
        format: &'a str,
        version: u32,
        crc32: u32,
        #[serde(with = "serde_bytes")]
        payload: &'a [u8],
    }
    serde_cbor::to_vec(&Envelope {
        format: kind.format(),
        version: kind.version(),
        crc32: lfd_data::crc32(payload),
        payload,
    })
    .unwrap()
}

fn check_message<T: Message + PartialEq + std::fmt::Debug>(bytes: &[u8]) -> bool {
    match lfd_msg::decode::<T>(bytes) {
        Err(e) => {
            assert_names(&e.to_string(), T::NAME);
            false
        }
        Ok(value) => {
            let encoded = lfd_msg::encode(&value).unwrap();
            let back: T = lfd_msg::decode(&encoded).unwrap();
            assert_eq!(back, value);
            assert_eq!(lfd_msg::encode(&back).unwrap(), encoded);
            true
        }
    }
}

/// The `message` target: `data[0]` picks the type (the order of `lfd_msg::types::NAMES`).
fn message(data: &[u8]) -> bool {
    struct Check<'a>(&'a [u8]);
    impl lfd_msg::types::MessageFn for Check<'_> {
        type Output = bool;
        fn call<T: lfd_msg::types::AnyMessage>(&mut self) -> bool {
            check_message::<T>(self.0)
        }
    }
    let Some((&selector, bytes)) = data.split_first() else {
        return false;
    };
    let index = selector as usize % lfd_msg::types::NAMES.len();
    lfd_msg::types::with_index(index, &mut Check(bytes)).expect("an index below the count")
}

fn dataset_file(data: &[u8]) -> bool {
    match Dataset::from_bytes(&file_input(FileKind::Dataset, data), NAME) {
        Err(e) => {
            assert_names(&e.to_string(), NAME);
            false
        }
        Ok(d) => {
            let back = Dataset::from_bytes(&d.to_bytes().unwrap(), NAME).unwrap();
            assert_eq!(back, d);
            true
        }
    }
}

fn calibration_seed() -> &'static CalibrationModel {
    static CAL: OnceLock<CalibrationModel> = OnceLock::new();
    CAL.get_or_init(|| {
        let seed = std::fs::read(corpus_dir("calibration_model_file").join("valid-peg-raw"))
            .expect("the calibration seed");
        CalibrationModel::from_bytes(&seed[1..], "seed").unwrap()
    })
}

fn observation() -> Observation {
    Observation {
        t_secs: 0.5,
        q_rad: [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8],
        ee_pos_metres: [0.5, 0.0, 0.3],
        ee_vel_metres_per_sec: [0.0; 3],
        pixels: Some([12.0, -8.0, 5.0, 3.0]),
    }
}

fn task_model_file(data: &[u8]) -> bool {
    match TaskModel::from_bytes(&file_input(FileKind::TaskModel, data), NAME) {
        Err(e) => {
            assert_names(&e.to_string(), NAME);
            false
        }
        Ok(m) => {
            let encoded = m.to_bytes().unwrap();
            let back = TaskModel::from_bytes(&encoded, NAME).unwrap();
            assert_eq!(back.to_bytes().unwrap(), encoded);
            let cal = (m.task == Task::PegInHole).then(calibration_seed);
            if let Ok(mut c) = Controller::new(&m, cal, &m.task.default_combination()) {
                let _ = c.step(&observation());
            }
            true
        }
    }
}

fn calibration_model_file(data: &[u8]) -> bool {
    match CalibrationModel::from_bytes(&file_input(FileKind::CalibrationModel, data), NAME) {
        Err(e) => {
            assert_names(&e.to_string(), NAME);
            false
        }
        Ok(m) => {
            let encoded = m.to_bytes().unwrap();
            let back = CalibrationModel::from_bytes(&encoded, NAME).unwrap();
            assert_eq!(back.to_bytes().unwrap(), encoded);
            let _ = m.predict_pixels(&[0.5, 0.0, 0.3]);
            let _ = m.jacobian(&[0.5, 0.0, 0.3]);
            true
        }
    }
}

/// `true` when the file decodes and the model is valid (what `lfd bgmm predict` accepts).
fn bgmm_model_file(data: &[u8]) -> bool {
    let bytes = file_input(FileKind::BgmmModel, data);
    match decode_file::<BayesianGmm>(FileKind::BgmmModel, &bytes, NAME) {
        Err(e) => {
            assert_names(&e.to_string(), NAME);
            false
        }
        Ok(m) => {
            let encoded = encode_file(FileKind::BgmmModel, &m);
            let back: BayesianGmm = decode_file(FileKind::BgmmModel, &encoded, NAME).unwrap();
            assert_eq!(encode_file(FileKind::BgmmModel, &back), encoded);
            match m.validate() {
                Err(e) => {
                    assert!(!e.to_string().is_empty());
                    false
                }
                Ok(()) => {
                    if m.dim() >= 2
                        && let Ok(cond) = m.conditioner(&[0])
                        && let Ok(mut c) = cond.condition(&[0.0])
                    {
                        let _ = c.update(&[1.0]);
                        let _ = c.covariance();
                    }
                    true
                }
            }
        }
    }
}

fn csv(data: &[u8]) -> bool {
    let Ok(text) = std::str::from_utf8(data) else {
        return false;
    };
    match parse_csv(text, NAME) {
        Err(e) => {
            assert_names(&e.to_string(), NAME);
            false
        }
        Ok(m) => {
            assert!(m.nrows() > 0 && m.ncols() > 0);
            assert!(m.iter().all(|v| v.is_finite()));
            let header: Vec<String> = (0..m.ncols()).map(|j| format!("c{j}")).collect();
            assert_eq!(parse_csv(&to_csv(&header, &m), NAME).unwrap(), m);
            true
        }
    }
}

fn npy(data: &[u8]) -> bool {
    match parse_npy(data, NAME) {
        Err(e) => {
            assert_names(&e.to_string(), NAME);
            false
        }
        Ok(m) => {
            assert!(m.iter().all(|v| v.is_finite()));
            for fortran in [false, true] {
                assert_eq!(parse_npy(&write_npy(&m, fortran), NAME).unwrap(), m);
            }
            true
        }
    }
}

/// `true` when the spec parses and resolves to settings.
fn policy_spec(data: &[u8]) -> bool {
    let Ok(text) = std::str::from_utf8(data) else {
        return false;
    };
    match PolicySpec::parse(text, Path::new("fuzz/policy.toml")) {
        Err(e) => {
            assert_names(&e.to_string(), "fuzz/policy.toml");
            false
        }
        Ok(spec) => match Settings::resolve(spec, PolicySpec::default()) {
            Ok(_) => true,
            Err(e) => {
                assert!(!e.to_string().is_empty());
                false
            }
        },
    }
}

fn recording_path() -> PathBuf {
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    std::env::temp_dir().join(format!(
        "lfd-fuzz-inputs-{}-{}.mcap",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ))
}

/// `true` when the recording scans with at least one message of a contract type that checks.
fn recording(data: &[u8]) -> bool {
    let path = recording_path();
    std::fs::write(&path, data).unwrap();
    let name = path.display().to_string();
    let result = match scan(&path) {
        Err(e) => {
            assert_names(&e.to_string(), &name);
            false
        }
        Ok(s) => {
            let mut r = RecordingReader::open(&path).unwrap();
            let (mut n, mut valid) = (0u64, 0u64);
            while let Some(m) = r.next_message().unwrap() {
                n += 1;
                if let Some(t) = m.channel.schema_name.as_deref().and_then(message_type) {
                    valid += u64::from(t.check(&m.data).is_ok());
                }
            }
            assert_eq!(n, s.counts.values().sum::<u64>());
            assert_eq!(r.ending(), Some(&s.ending));
            valid > 0
        }
    };
    let _ = std::fs::remove_file(&path);
    result
}

// ---------------------------------------------------------------------------------------------
// Mutations.

#[derive(Debug, Clone)]
enum Mutation {
    Flip(usize, u8),
    Set(usize, u8),
    Truncate(usize),
    Insert(usize, u8),
    Remove(usize),
    Duplicate(usize, usize),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<usize>(), 1u8..).prop_map(|(i, m)| Mutation::Flip(i, m)),
        (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Mutation::Set(i, b)),
        any::<usize>().prop_map(Mutation::Truncate),
        (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Mutation::Insert(i, b)),
        any::<usize>().prop_map(Mutation::Remove),
        (any::<usize>(), 1usize..64).prop_map(|(i, n)| Mutation::Duplicate(i, n)),
    ]
}

fn mutate(bytes: &[u8], muts: &[Mutation]) -> Vec<u8> {
    let mut b = bytes.to_vec();
    for m in muts {
        let n = b.len().max(1);
        match *m {
            Mutation::Flip(i, x) if !b.is_empty() => b[i % n] ^= x,
            Mutation::Set(i, x) if !b.is_empty() => b[i % n] = x,
            Mutation::Truncate(i) => b.truncate(i % n),
            Mutation::Insert(i, x) => b.insert(i % (b.len() + 1), x),
            Mutation::Remove(i) if !b.is_empty() => {
                b.remove(i % n);
            }
            Mutation::Duplicate(i, len) if !b.is_empty() => {
                let start = i % n;
                let end = (start + len).min(b.len());
                let piece = b[start..end].to_vec();
                b.splice(start..start, piece);
            }
            _ => {}
        }
    }
    b
}

/// The proptest strategy of one fuzz input of `target`: a mutated seed (four in five) or
/// random bytes.
fn input(target: &'static str) -> impl Strategy<Value = Vec<u8>> {
    let n = seed_bytes(target).len();
    prop_oneof![
        4 => (0..n, proptest::collection::vec(mutation(), 1..8))
            .prop_map(move |(i, muts)| mutate(&seed_bytes(target)[i], &muts)),
        1 => proptest::collection::vec(any::<u8>(), 0..512),
    ]
}

// ---------------------------------------------------------------------------------------------
// The tests.

#[test]
fn message_seeds_decode_or_are_refused_as_named() {
    seeds_behave("message", message);
    // Every message type has a valid seed.
    let count = lfd_msg::types::NAMES.len();
    let mut types: Vec<usize> = seeds("message")
        .into_iter()
        .filter(|(n, _)| n.starts_with("valid-"))
        .map(|(_, b)| b[0] as usize % count)
        .collect();
    types.sort();
    types.dedup();
    assert_eq!(types, (0..count).collect::<Vec<usize>>());
}

#[test]
fn file_seeds_decode_or_are_refused_as_named() {
    seeds_behave("dataset_file", dataset_file);
    seeds_behave("task_model_file", task_model_file);
    seeds_behave("calibration_model_file", calibration_model_file);
    seeds_behave("bgmm_model_file", bgmm_model_file);
}

#[test]
fn data_and_spec_seeds_parse_or_are_refused_as_named() {
    seeds_behave("csv", csv);
    seeds_behave("npy", npy);
    seeds_behave("policy_spec", policy_spec);
    seeds_behave("recording", recording);
}

#[test]
fn every_task_has_a_valid_model_seed() {
    let tasks: Vec<Task> = seeds("task_model_file")
        .into_iter()
        .filter(|(n, _)| n.starts_with("valid-"))
        .map(|(_, b)| TaskModel::from_bytes(&file_input(FileKind::TaskModel, &b), NAME).unwrap())
        .map(|m| m.task)
        .collect();
    for t in Task::ALL {
        assert!(tasks.contains(&t), "no valid {t} model seed");
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(3000))]

    #[test]
    fn messages_never_panic(data in input("message")) {
        message(&data);
    }

    #[test]
    fn datasets_never_panic(data in input("dataset_file")) {
        dataset_file(&data);
    }

    #[test]
    fn csv_never_panics(data in input("csv")) {
        csv(&data);
    }

    #[test]
    fn npy_never_panics(data in input("npy")) {
        npy(&data);
    }

    #[test]
    fn policy_specs_never_panic(data in input("policy_spec")) {
        policy_spec(&data);
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(500))]

    #[test]
    fn task_models_never_panic(data in input("task_model_file")) {
        task_model_file(&data);
    }

    #[test]
    fn calibration_models_never_panic(data in input("calibration_model_file")) {
        calibration_model_file(&data);
    }

    #[test]
    fn bgmm_models_never_panic(data in input("bgmm_model_file")) {
        bgmm_model_file(&data);
    }

    #[test]
    fn recordings_never_panic(data in input("recording")) {
        recording(&data);
    }
}

// Generated valid inputs.

fn finite() -> impl Strategy<Value = f64> {
    prop_oneof![
        -1e6f64..1e6,
        any::<f64>().prop_filter("finite", |v| v.is_finite()),
        Just(0.0),
        Just(-0.0),
    ]
}

fn matrix() -> impl Strategy<Value = DMatrix<f64>> {
    (1usize..6, 1usize..6).prop_flat_map(|(n, d)| {
        proptest::collection::vec(finite(), n * d)
            .prop_map(move |v| DMatrix::from_row_slice(n, d, &v))
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(500))]

    #[test]
    fn generated_csv_and_npy_round_trip(m in matrix(), fortran: bool, header: bool) {
        let names: Vec<String> = (0..m.ncols()).map(|j| format!("x{j}")).collect();
        let mut text = to_csv(&names, &m);
        if !header {
            text = text.split_once('\n').unwrap().1.to_owned();
        }
        prop_assert_eq!(parse_csv(&text, NAME).unwrap(), m.clone());
        prop_assert_eq!(parse_npy(&write_npy(&m, fortran), NAME).unwrap(), m);
    }

    #[test]
    fn generated_datasets_round_trip(
        dx in 1usize..4,
        du in 1usize..3,
        lens in proptest::collection::vec(0usize..6, 0..4),
        v in finite(),
        pixels: bool,
    ) {
        let x: Vec<String> = (0..dx).map(|i| format!("x{i}")).collect();
        let u: Vec<String> = (0..du).map(|i| format!("u{i}")).collect();
        let xs: Vec<&str> = x.iter().map(String::as_str).collect();
        let us: Vec<&str> = u.iter().map(String::as_str).collect();
        let mut d = Dataset::new("gen", pixels.then_some(PixelSource::Tracker), &xs, &us);
        for (k, &n) in lens.iter().enumerate() {
            let mut demo = Demo::default();
            for s in 0..n {
                let t = s as f64 * 0.02;
                demo.push(t, vec![v + k as f64; dx], vec![t; du]);
            }
            d.demos.push(demo);
        }
        let bytes = d.to_bytes().unwrap();
        prop_assert!(dataset_file(&[[0u8].as_slice(), &bytes].concat()));
        prop_assert_eq!(Dataset::from_bytes(&bytes, NAME).unwrap(), d);
    }

    #[test]
    fn generated_policy_specs_parse(
        task in prop::sample::select(vec!["obstacle", "peg-in-hole", "peg_in_hole", "wiping"]),
        model in proptest::option::of("[a-z]{1,8}\\.model"),
        timeout in proptest::option::of(0u64..100_000),
        age in proptest::option::of(0u64..100_000),
    ) {
        let mut text = format!("task = \"{task}\"\n");
        if let Some(m) = &model {
            text.push_str(&format!("model = \"{m}\"\n"));
        }
        if let Some(t) = timeout {
            text.push_str(&format!("input_timeout_ms = {t}\n"));
        }
        if let Some(a) = age {
            text.push_str(&format!("pixel_max_age_ms = {a}\n"));
        }
        let spec = PolicySpec::parse(&text, Path::new("dir/p.toml")).unwrap();
        prop_assert_eq!(spec.task, Some(task.parse::<Task>().unwrap()));
        prop_assert_eq!(spec.model, model.map(|m| Path::new("dir").join(m)));
        prop_assert_eq!(spec.input_timeout_ms, timeout);
        prop_assert_eq!(spec.pixel_max_age_ms, age);
        policy_spec(text.as_bytes());
    }

    /// `lfd-vision --source CAMERA=SPEC`: tiny parsers in a crate that links OpenCV, so not a
    /// libFuzzer target; generated and arbitrary strings here.
    #[test]
    fn source_args_parse_or_name_the_argument(
        camera in "[a-z0-9_]{1,12}",
        kind in 0u8..3,
        n in 0i32..64,
        path in "[a-zA-Z0-9_./-]{1,20}",
        junk in ".{0,40}",
    ) {
        let (text, spec) = match kind {
            0 => (format!("v4l2:/dev/video{n}"), SourceSpec::V4l2(n)),
            1 => (format!("video:{path}"), SourceSpec::Video(path.clone().into())),
            _ => (format!("images:{path}"), SourceSpec::Images(path.clone().into())),
        };
        let arg: SourceArg = format!("{camera}={text}").parse().unwrap();
        prop_assert_eq!(arg, SourceArg { camera: camera.clone(), spec });
        for s in [junk.clone(), format!("{camera}={junk}"), format!("{junk}={text}")] {
            if let Err(e) = s.parse::<SourceArg>() {
                prop_assert!(!e.is_empty());
            }
        }
        // A bad SPEC's error quotes it.
        if let Err(e) = junk.parse::<SourceSpec>() {
            prop_assert!(e.contains(&format!("`{junk}`")), "{}", e);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The seed writer.

fn rng(seed: u64) -> rand_chacha::ChaCha8Rng {
    use rand::SeedableRng;
    rand_chacha::ChaCha8Rng::seed_from_u64(seed)
}

/// Synthetic demonstrations of `task`: states decaying to a goal with noise, commands the
/// state's velocity (enough for the training code; not a physical demonstration).
fn synthetic_demos(task: Task, seed: u64) -> Dataset {
    use rand::Rng;
    let mut r = rng(seed);
    let (dx, du) = (task.state_dim(), task.command_dim());
    let x: Vec<String> = (0..dx).map(|i| format!("x{i}")).collect();
    let u: Vec<String> = (0..du).map(|i| format!("u{i}")).collect();
    let xs: Vec<&str> = x.iter().map(String::as_str).collect();
    let us: Vec<&str> = u.iter().map(String::as_str).collect();
    let mut d = Dataset::new(task.name(), None, &xs, &us);
    if task == Task::PegInHole {
        d.pixel_source = Some(PixelSource::ProjectedGroundTruth);
    }
    for _ in 0..4 {
        let mut demo = Demo::default();
        let mut state: Vec<f64> = (0..dx).map(|_| r.random_range(-1.0..1.0)).collect();
        for s in 0..40 {
            let cmd: Vec<f64> = (0..du)
                .map(|i| -state[i % dx] + 0.05 * r.random_range(-1.0..1.0))
                .collect();
            demo.push(s as f64 * 0.02, state.clone(), cmd.clone());
            for (i, v) in state.iter_mut().enumerate() {
                *v += 0.02 * cmd[i % du] + 0.01 * r.random_range(-1.0..1.0);
            }
        }
        d.demos.push(demo);
    }
    d
}

/// Synthetic random motion for the calibration: `[x, y, z, u1, v1, u2, v2]`, pixels linear in
/// the tip position plus noise.
fn synthetic_motion(seed: u64) -> Dataset {
    use rand::Rng;
    let mut r = rng(seed);
    let names = ["x", "y", "z", "u1", "v1", "u2", "v2"];
    let mut d = Dataset::new(
        "jacobian",
        Some(PixelSource::ProjectedGroundTruth),
        &names,
        &[],
    );
    let mut demo = Demo::default();
    for s in 0..300 {
        let p = [
            r.random_range(0.3..0.7),
            r.random_range(-0.2..0.2),
            r.random_range(0.1..0.5),
        ];
        let mut x = p.to_vec();
        for (a, b) in [
            (800.0, -400.0),
            (600.0, 300.0),
            (-700.0, 500.0),
            (500.0, 650.0),
        ] {
            x.push(a * p[0] + b * p[1] + 100.0 * p[2] + r.random_range(-1.0..1.0));
        }
        demo.push(s as f64 * 0.02, x, vec![]);
    }
    d.demos.push(demo);
    d
}

fn write_seed(target: &str, name: &str, bytes: &[u8]) {
    let dir = corpus_dir(target);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join(name), bytes).unwrap();
}

/// A file seed in both modes: raw (`0x00` + file) and payload (`0x01` + payload).
fn write_file_seed(target: &str, name: &str, file: &[u8]) {
    write_seed(
        target,
        &format!("{name}-raw"),
        &[[0u8].as_slice(), file].concat(),
    );
    #[derive(serde::Deserialize)]
    struct Envelope {
        #[serde(with = "serde_bytes")]
        payload: Vec<u8>,
    }
    if let Ok(e) = serde_cbor::from_slice::<Envelope>(file) {
        write_seed(
            target,
            &format!("{name}-payload"),
            &[[1u8].as_slice(), &e.payload].concat(),
        );
    }
}

#[test]
#[ignore = "writes the fuzz seeds; run with LFD_WRITE_FUZZ_SEEDS=1"]
fn write_fuzz_seeds() {
    assert!(
        std::env::var_os("LFD_WRITE_FUZZ_SEEDS").is_some(),
        "set LFD_WRITE_FUZZ_SEEDS=1 to overwrite tests/fuzz/corpus"
    );
    // Datasets.
    let mut d = Dataset::new("reach", Some(PixelSource::Tracker), &["x", "y"], &["vx"]);
    for k in 0..2 {
        let mut demo = Demo::default();
        for s in 0..3 {
            demo.push(s as f64 * 0.02, vec![k as f64, s as f64], vec![0.5]);
        }
        d.demos.push(demo);
    }
    write_file_seed("dataset_file", "valid-reach", &d.to_bytes().unwrap());
    write_file_seed(
        "dataset_file",
        "valid-empty",
        &Dataset::new("empty", None, &[], &[]).to_bytes().unwrap(),
    );
    let mut bad = d.clone();
    bad.demos[1].x[2][1] = f64::NAN;
    write_file_seed(
        "dataset_file",
        "invalid-nan",
        &encode_file(FileKind::Dataset, &bad),
    );
    let mut bad = d.clone();
    bad.demos[0].u[1].push(1.0);
    write_file_seed(
        "dataset_file",
        "invalid-ragged",
        &encode_file(FileKind::Dataset, &bad),
    );
    let mut bad = d.clone();
    bad.sample_period_secs = 0.0;
    write_file_seed(
        "dataset_file",
        "invalid-period",
        &encode_file(FileKind::Dataset, &bad),
    );
    let good = d.to_bytes().unwrap();
    write_seed(
        "dataset_file",
        "invalid-truncated",
        &[&[0u8], &good[..good.len() / 2]].concat(),
    );
    let mut crc = good.clone();
    let last = crc.len() - 1;
    crc[last] ^= 1;
    write_seed(
        "dataset_file",
        "invalid-checksum",
        &[[0u8].as_slice(), &crc].concat(),
    );
    // A payload whose demos array claims 2^60 entries.
    write_seed(
        "dataset_file",
        "invalid-array-claims-2e60-payload",
        &[
            [1u8].as_slice(),
            b"\xa6\x64name\x61r\x72sample_period_secs\xf9\x3c\x00\x6cpixel_source\xf6",
            b"\x6bstate_names\x80\x6dcommand_names\x80\x65demos\x9b\x10\0\0\0\0\0\0\0",
        ]
        .concat(),
    );
    write_seed(
        "dataset_file",
        "invalid-deep-nesting-payload",
        &[[1u8].as_slice(), &[0x81; 5000]].concat(),
    );

    // Task and calibration models, trained on synthetic data.
    let mut obstacle_imitation = None;
    for task in Task::ALL {
        let mut recipe = Recipe::default_for(task);
        recipe.imitation.n_components = 2;
        let m = lfd_tasks::train(&[synthetic_demos(task, 1)], &recipe, &mut |_| {})
            .unwrap_or_else(|e| panic!("training {task}: {e}"));
        write_file_seed(
            "task_model_file",
            &format!("valid-{}", task.name()),
            &m.to_bytes().unwrap(),
        );
        if task == Task::Obstacle {
            let mut bad = m.clone();
            bad.dt_secs = -1.0;
            write_file_seed(
                "task_model_file",
                "invalid-negative-period",
                &bad.to_bytes().unwrap(),
            );
            let mut bad = m.clone();
            bad.task = Task::Wiping;
            write_file_seed(
                "task_model_file",
                "invalid-wrong-dimension",
                &bad.to_bytes().unwrap(),
            );
            write_file_seed(
                "bgmm_model_file",
                "valid-obstacle-imitation",
                &encode_file(FileKind::BgmmModel, &m.imitation),
            );
            obstacle_imitation = Some(m.imitation.clone());
            write_file_seed(
                "calibration_model_file",
                "invalid-task-model",
                &m.to_bytes().unwrap(),
            );
        }
        if task == Task::PegInHole {
            let calibration = recipe.calibration.as_ref().unwrap();
            let c = CalibrationModel::fit(&synthetic_motion(2), calibration, &mut |_| {}).unwrap();
            write_file_seed(
                "calibration_model_file",
                "valid-peg",
                &c.to_bytes().unwrap(),
            );
            // Peg-in-hole's imitation BGMM is 7-D too: a valid calibration as far as the file
            // can tell; the obstacle's (14-D) is not.
            write_file_seed(
                "calibration_model_file",
                "valid-peg-imitation-bgmm",
                &encode_file(
                    FileKind::CalibrationModel,
                    &CalibrationModel {
                        bgmm: m.imitation.clone(),
                        ..c.clone()
                    },
                ),
            );
            write_file_seed(
                "calibration_model_file",
                "invalid-dimension-14",
                &encode_file(
                    FileKind::CalibrationModel,
                    &CalibrationModel {
                        bgmm: obstacle_imitation.clone().unwrap(),
                        ..c.clone()
                    },
                ),
            );
        }
    }
    // BGMM models.
    {
        use rand::Rng;
        let mut r = rng(3);
        let data = DMatrix::from_fn(60, 2, |i, j| {
            (if i % 2 == 0 { 1.0 } else { -1.0 }) * (j as f64 + 1.0)
                + 0.1 * r.random_range(-1.0..1.0)
        });
        let m = policy::BgmmParams::new(2)
            .check()
            .unwrap()
            .fit(&data)
            .unwrap();
        write_file_seed(
            "bgmm_model_file",
            "valid-2d",
            &encode_file(FileKind::BgmmModel, &m),
        );
        write_file_seed("bgmm_model_file", "invalid-dataset", &d.to_bytes().unwrap());
    }
    // A matrix (`[data, nrows, ncols]`) claiming 2^33 x 2^33 entries: nalgebra's
    // deserializer multiplies the two unchecked.
    let huge = b"\x83\x80\x1b\0\0\0\x02\0\0\0\0\x1b\0\0\0\x02\0\0\0\0";
    write_seed(
        "bgmm_model_file",
        "invalid-matrix-claims-2e66-payload",
        &[b"\x01\xa1\x69cov_prior".as_slice(), huge].concat(),
    );
    write_seed(
        "task_model_file",
        "invalid-matrix-claims-2e66-payload",
        &[b"\x01\xa1\x6ccontrol_cost".as_slice(), huge].concat(),
    );

    // CSV and npy.
    for (name, text) in [
        ("valid-header", "a,b\n1,2\n3.5,-4e3\n"),
        ("valid-no-header", "1, 2 ,3\n\n4,5,6\n"),
        ("valid-one-cell", "7"),
        ("invalid-ragged", "1,2\n3\n"),
        ("invalid-nan", "x\n1\nNaN\n"),
        ("invalid-inf", "1,inf\n"),
        ("invalid-text-cell", "a,b\n1,two\n"),
        ("invalid-header-only", "a,b\n"),
        ("invalid-empty", ""),
    ] {
        write_seed("csv", name, text.as_bytes());
    }
    let m = DMatrix::from_row_slice(3, 2, &[1.0, 2.0, 3.0, -4.0, 0.5, 1e300]);
    write_seed("npy", "valid-c-order", &write_npy(&m, false));
    write_seed("npy", "valid-fortran-order", &write_npy(&m, true));
    let mut v2 = b"\x93NUMPY\x02\x00".to_vec();
    let header = "{'descr': '<f8', 'fortran_order': False, 'shape': (1, 1), }\n";
    v2.extend_from_slice(&(header.len() as u32).to_le_bytes());
    v2.extend_from_slice(header.as_bytes());
    v2.extend_from_slice(&2.5f64.to_le_bytes());
    write_seed("npy", "valid-version-2", &v2);
    let c = write_npy(&m, false);
    write_seed("npy", "invalid-truncated", &c[..c.len() - 3]);
    write_seed("npy", "invalid-magic", &[b"\x93NUMPX", &c[6..]].concat());
    let as_text = String::from_utf8_lossy(&c).into_owned();
    write_seed(
        "npy",
        "invalid-dtype",
        as_text.replace("<f8", "<f4").as_bytes(),
    );
    write_seed(
        "npy",
        "invalid-3d",
        as_text.replace("(3, 2)", "(3,2,1)").as_bytes(),
    );
    write_seed(
        "npy",
        "invalid-shape-claims-2e64",
        as_text
            .replace("(3, 2)", "(4294967296, 4294967296)")
            .as_bytes(),
    );
    let mut nan = write_npy(&m, false);
    let at = nan.len() - 8;
    nan[at..].copy_from_slice(&f64::NAN.to_le_bytes());
    write_seed("npy", "invalid-nan", &nan);

    // Policy specs; the deployment descriptors are valid TOML but not specs.
    for (name, text) in [
        (
            "valid-peg",
            "task = \"peg-in-hole\"\ncombination = \"im+oc\"\nmodel = \"peg.model\"\ncalibration = \"/abs/cal.model\"\n",
        ),
        (
            "valid-all-fields",
            "task = \"obstacle\"\ncombination = \"im+cs+gmr\"\nmodel = \"o.model\"\ninput_timeout_ms = 500\npixel_max_age_ms = 50\n",
        ),
        ("valid-wiping", "# comment\ntask = 'wiping'\n"),
        ("invalid-empty", ""),
        ("invalid-typo", "tsak = \"wiping\"\n"),
        ("invalid-task", "task = \"juggling\"\n"),
        (
            "invalid-combination",
            "task = \"wiping\"\ncombination = \"im+gmr\"\n",
        ),
        ("invalid-type", "task = \"wiping\"\ninput_timeout_ms = -1\n"),
        ("invalid-syntax", "task = \"wiping\n"),
    ] {
        write_seed("policy_spec", name, text.as_bytes());
    }
    write_seed(
        "policy_spec",
        "invalid-deep-arrays",
        format!("task = {}{}", "[".repeat(3000), "]".repeat(3000)).as_bytes(),
    );
    write_seed(
        "policy_spec",
        "invalid-deep-inline-tables",
        format!("task = {}1{}", "{a=".repeat(2000), "}".repeat(2000)).as_bytes(),
    );
    let deployments = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/deployments");
    for e in std::fs::read_dir(&deployments).unwrap() {
        let p = e.unwrap().path();
        let name = format!(
            "invalid-deployment-{}",
            p.file_name().unwrap().to_string_lossy()
        );
        write_seed("policy_spec", &name, &std::fs::read(&p).unwrap());
    }

    // Recordings: the golden messages through the recorder's writer.
    let keys = [
        "lfd/robot/state",
        "lfd/robot/command",
        "lfd/camera/c/frame",
        "lfd/sim/clock",
        "lfd/health/sim",
    ];
    let types = [0u8, 1, 2, 5, 16];
    let golden: Vec<(String, Vec<u8>)> = seeds("message")
        .into_iter()
        .filter(|(n, b)| n.starts_with("valid-") && types.contains(&b[0]))
        .map(|(n, b)| (n, b[1..].to_vec()))
        .collect();
    for (name, compression) in [
        ("valid-uncompressed", lfd_recorder::Compression::None),
        ("valid-zstd", lfd_recorder::Compression::Zstd),
    ] {
        let path = recording_path();
        let options = lfd_recorder::WriterOptions {
            compression,
            chunk_bytes: 600,
            fsync: false,
            ..Default::default()
        };
        let mut w = lfd_recorder::writer::RecordingWriter::create(&path, "lfd", options).unwrap();
        for (i, (_, payload)) in golden.iter().enumerate() {
            let sel = seeds("message")
                .into_iter()
                .find(|(_, b)| &b[1..] == payload.as_slice())
                .unwrap()
                .1[0];
            let key = keys[types.iter().position(|&t| t == sel).unwrap()];
            w.write(key, payload, 1_000 + i as u64).unwrap();
        }
        w.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let _ = std::fs::remove_file(&path);
        write_seed("recording", name, &bytes);
        if compression == lfd_recorder::Compression::None {
            // Cut in its summary: still readable (the messages are before the cut).
            write_seed(
                "recording",
                "valid-cut-in-summary",
                &bytes[..bytes.len() - 40],
            );
            write_seed("recording", "invalid-cut-after-magic", &bytes[..20]);
        }
    }
    write_seed("recording", "invalid-empty", b"");
    write_seed(
        "recording",
        "invalid-not-mcap",
        b"PK\x03\x04 a zip file, not a recording",
    );
    // A record header claiming 2^60 bytes.
    write_seed(
        "recording",
        "invalid-record-claims-2e60",
        &[
            b"\x89MCAP0\r\n".as_slice(),
            &[0x01],
            &(1u64 << 60).to_le_bytes(),
        ]
        .concat(),
    );
}
