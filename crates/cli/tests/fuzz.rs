//! Property tests over every parser and loader of user data: Lidar CSV, timestamp lists,
//! annotations.json, meta.json, config.yaml, default-calib.yaml, COCO ground truth and results,
//! the prepared format's index.json and dataset.json, prepare and training TOML, and a
//! checkpoint's state.json. Each case takes a valid document (from the vendored real fixture or
//! built here) and mutates it: random byte edits, and numbers swapped for extreme ones (`1e308`,
//! `-1`, `4294967296`, `nan`...). Every case must give a value or an error, never a panic, and
//! never allocate more than `ALLOC_CAP` bytes at once (a counting global allocator aborts).
//!
//! CI runs a bounded number of cases per target (`PROPTEST_CASES`, default 64 here) from a fixed
//! seed. A long campaign (docs/RELIABILITY.md): `PROPTEST_CASES=20000 PROPTEST_RNG_SEED=N cargo
//! test -p cli --test fuzz`, in the debug profile so that integer overflow panics as it would
//! in any debug build.

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::{Path, PathBuf};

use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed, TestRunner};

/// The largest single allocation a parser may make on these small inputs.
const ALLOC_CAP: usize = 512 << 20;

/// The system allocator, refusing any single allocation over [`ALLOC_CAP`] (the process then
/// aborts with Rust's allocation-failure message, which fails the test).
struct Capped;

unsafe impl GlobalAlloc for Capped {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if layout.size() > ALLOC_CAP {
            return std::ptr::null_mut();
        }
        // SAFETY: forwarded with the caller's layout.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc` with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if new_size > ALLOC_CAP {
            return std::ptr::null_mut();
        }
        // SAFETY: forwarded.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Capped = Capped;

/// Numbers a mutation may put where a number was.
const EXTREMES: [&str; 14] = [
    "0",
    "-1",
    "-0.0",
    "1e308",
    "-1e308",
    "1e-320",
    "nan",
    "inf",
    "4294967295",
    "4294967296",
    "18446744073709551615",
    "18446744073709551616",
    "9223372036854775807",
    "1e30",
];

/// One edit of a document.
#[derive(Clone, Debug)]
enum Edit {
    /// Replace the byte at a position.
    Set(usize, u8),
    /// Delete a byte.
    Delete(usize),
    /// Insert a byte.
    Insert(usize, u8),
    /// Cut the document at a position.
    Truncate(usize),
    /// Replace the n-th run of digits by an extreme number.
    Number(usize, usize),
}

fn edit() -> impl Strategy<Value = Edit> {
    prop_oneof![
        (any::<usize>(), any::<u8>()).prop_map(|(p, b)| Edit::Set(p, b)),
        any::<usize>().prop_map(Edit::Delete),
        (any::<usize>(), prop::sample::select(b",.:{}[]\"\n -e0123456789".to_vec()))
            .prop_map(|(p, b)| Edit::Insert(p, b)),
        any::<usize>().prop_map(Edit::Truncate),
        (any::<usize>(), 0..EXTREMES.len()).prop_map(|(n, k)| Edit::Number(n, k)),
        (any::<usize>(), 0..EXTREMES.len()).prop_map(|(n, k)| Edit::Number(n, k)),
    ]
}

fn apply(seed: &[u8], edits: &[Edit]) -> Vec<u8> {
    let mut doc = seed.to_vec();
    for e in edits {
        let len = doc.len().max(1);
        match *e {
            Edit::Set(p, b) if !doc.is_empty() => doc[p % len] = b,
            Edit::Delete(p) if !doc.is_empty() => {
                doc.remove(p % len);
            }
            Edit::Insert(p, b) => doc.insert(p % (doc.len() + 1), b),
            Edit::Truncate(p) => doc.truncate(p % (doc.len() + 1)),
            Edit::Number(n, k) => {
                let runs: Vec<(usize, usize)> = digit_runs(&doc);
                if !runs.is_empty() {
                    let (start, end) = runs[n % runs.len()];
                    doc.splice(start..end, EXTREMES[k].bytes());
                }
            }
            _ => {}
        }
    }
    doc
}

fn digit_runs(doc: &[u8]) -> Vec<(usize, usize)> {
    let mut runs = Vec::new();
    let mut i = 0;
    while i < doc.len() {
        if doc[i].is_ascii_digit() {
            let start = i;
            while i < doc.len() && (doc[i].is_ascii_digit() || doc[i] == b'.') {
                i += 1;
            }
            runs.push((start, i));
        } else {
            i += 1;
        }
    }
    runs
}

/// Runs `check` on mutations of `seed`; `check` must return (a value or an error) for every
/// case, and the runner reports any panic with the input that caused it.
fn fuzz(name: &str, seed: &[u8], check: impl Fn(&[u8])) {
    let cases = std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(64);
    // A fixed seed per target unless PROPTEST_RNG_SEED names another: CI sees the same cases on
    // every run; a campaign explores new ones by setting the variable.
    let seed_base = std::env::var("PROPTEST_RNG_SEED").ok().and_then(|v| v.parse::<u64>().ok()).unwrap_or(0);
    let rng_seed = RngSeed::Fixed(seed_base ^ radiate_io::prepared::fnv1a64(name.as_bytes()));
    let mut runner = TestRunner::new(Config { cases, rng_seed, failure_persistence: None, ..Config::default() });
    let result = runner.run(&prop::collection::vec(edit(), 1..6), |edits| {
        let doc = apply(seed, &edits);
        check(&doc);
        Ok(())
    });
    if let Err(e) = result {
        panic!("{name}: {e}");
    }
    check(seed);
}

fn fixture(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../radiate-io/tests/fixtures").join(rel)
}

fn read(rel: &str) -> Vec<u8> {
    std::fs::read(fixture(rel)).unwrap()
}

fn text(doc: &[u8]) -> String {
    String::from_utf8_lossy(doc).into_owned()
}

#[test]
fn lidar_csv() {
    let seed = read("tiny_foggy/velo_lidar/000018.csv");
    let seed = &seed[..seed.len().min(4000)];
    fuzz("lidar csv", seed, |doc| {
        let _ = radiate_io::parse_lidar_csv(doc, Path::new("x.csv"));
    });
}

#[test]
fn timestamps() {
    fuzz("timestamps", &read("tiny_foggy/Navtech_Cartesian.txt"), |doc| {
        let _ = radiate_io::timestamp::parse_timestamps(&text(doc), Path::new("t.txt"));
    });
}

#[test]
fn annotations() {
    fuzz("annotations", &read("tiny_foggy/annotations/annotations.json"), |doc| {
        let _ = radiate_io::annotations::parse_annotations(&text(doc), Path::new("a.json"));
    });
}

#[test]
fn meta_json() {
    fuzz("meta.json", &read("tiny_foggy/meta.json"), |doc| {
        let _ = radiate_io::meta::parse_meta(&text(doc), Path::new("meta.json"));
    });
}

#[test]
fn sdk_config_and_calibration() {
    fuzz("config.yaml", &read("sdk-config/config.yaml"), |doc| {
        let _ = radiate_io::SdkConfig::from_yaml_str(&text(doc), Path::new("config.yaml"));
    });
    fuzz("default-calib.yaml", &read("sdk-config/default-calib.yaml"), |doc| {
        let _ = radiate_io::Calibration::from_yaml_str(&text(doc), Path::new("default-calib.yaml"));
    });
}

#[test]
fn coco_ground_truth_and_results() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../coco-eval/tests/fixtures/rotated_random.json");
    let fx: serde_json::Value = serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap();
    let gt = fx["gt"].to_string();
    let dt = fx["dt"].to_string();
    let dt = &dt[..dt.len().min(6000)];
    let dt = dt.rsplit_once("},").map_or(dt.to_string(), |(head, _)| format!("{head}}}]"));
    let iou = coco_eval::IouType::Rotated;
    let good_gt = coco_eval::CocoGt::from_json_str(&gt, "gt", iou).unwrap();
    fuzz("coco gt", gt.as_bytes(), |doc| {
        if let Ok(g) = coco_eval::CocoGt::from_json_str(&text(doc), "gt", iou)
            && let Ok(d) = coco_eval::CocoDt::from_json_str(&dt, "dt", iou)
            && let Ok(e) = coco_eval::Evaluator::new(&g, &d, coco_eval::Params::new(iou))
        {
            let _ = e.evaluate();
        }
    });
    fuzz("coco results", dt.as_bytes(), |doc| {
        if let Ok(d) = coco_eval::CocoDt::from_json_str(&text(doc), "dt", iou)
            && let Ok(e) = coco_eval::Evaluator::new(&good_gt, &d, coco_eval::Params::new(iou))
        {
            let _ = e.evaluate();
        }
    });
}

#[test]
fn prepare_and_training_toml() {
    let prepare_seed = toml::to_string(&prepare::PrepareConfig {
        crop: Some(prepare::CropConfig { width: 100, height: 80, col0: Some(3), row0: None }),
        fog: Some(prepare::FogSection { beta_range: Some([0.005, 0.08]), ..Default::default() }),
        ..Default::default()
    })
    .unwrap();
    fuzz("prepare toml", prepare_seed.as_bytes(), |doc| {
        if let Ok(cfg) = prepare::PrepareConfig::from_toml_str(&text(doc)) {
            let _ = prepare::Plan::new(&cfg);
        }
    });
    let train_seed = trainer::TrainConfig::tiny().to_toml_string();
    fuzz("training toml", train_seed.as_bytes(), |doc| {
        let _ = trainer::TrainConfig::from_toml_str(&text(doc));
    });
}

/// A one-sequence prepared set of 2 frames on an 16x16 grid, in `dir`.
fn small_prepared(dir: &Path) {
    use radiate_io::prepared::{self, ClassMap, FrameMeta, Grid, SequenceIndex, SequenceWriter, Stamp};
    let grid = Grid::new((1152, 1152), (576.0, 576.0), 0.173611, 72, None).unwrap();
    let mut writer = SequenceWriter::create(dir, "fog_1_0", &grid).unwrap();
    for f in 1..=2u32 {
        let meta = FrameMeta {
            sequence: "fog_1_0".into(),
            radar_frame: f,
            radar_time: Stamp { secs: 100, nanos: f },
            lidar_frame: f,
            lidar_time: Stamp { secs: 100, nanos: 0 },
            split: "test".into(),
            weather: "fog".into(),
            objects: vec![prepared::PreparedObject {
                track_id: 1,
                class_id: 0,
                class_name: "vehicle".into(),
                cx: 8.0,
                cy: 8.0,
                w: 2.0,
                h: 4.0,
                angle: 10.0,
            }],
        };
        writer.push(meta, &[f as u8; 256], &[7u8; 768]).unwrap();
    }
    let header = SequenceIndex {
        format: String::new(),
        version: 0,
        sequence: String::new(),
        split: "test".into(),
        weather: "fog".into(),
        config: serde_json::json!({}),
        config_hash: "0".into(),
        source: "x".into(),
        inputs: vec![],
        grid: grid.clone(),
        classes: ClassMap::Vehicle.names(),
        bev_channels: vec![],
        record_bytes: 0,
        n_frames: 0,
        frames: vec![],
        checksums: vec![],
        skipped: vec![],
    };
    let index = writer.finish(header).unwrap();
    let idx = prepared::read_existing_index(dir, "fog_1_0").unwrap();
    let info = prepared::dataset_info(&[&idx], &grid, &ClassMap::Vehicle.names(), "0");
    prepared::write_dataset_info(dir, &info).unwrap();
    assert!(index.is_dir());
}

#[test]
fn prepared_index_and_dataset_json() {
    let tmp = tempfile::tempdir().unwrap();
    small_prepared(tmp.path());
    let index_path = tmp.path().join("sequences/fog_1_0/index.json");
    let dataset_path = tmp.path().join("dataset.json");
    let (index_seed, dataset_seed) = (std::fs::read(&index_path).unwrap(), std::fs::read(&dataset_path).unwrap());
    let open_all = || {
        if let Ok(ds) = radiate_io::prepared::PreparedDataset::open(tmp.path()) {
            // A dataset that opens can be read everywhere without a panic.
            for i in 0..ds.len() {
                let f = ds.frame(i);
                let _ = (f.radar.len(), f.bev.len(), ds.verify_frame(i));
            }
            let _ = ds.split_frames("test", true);
        }
    };
    fuzz("index.json", &index_seed, |doc| {
        std::fs::write(&index_path, doc).unwrap();
        open_all();
    });
    std::fs::write(&index_path, &index_seed).unwrap();
    fuzz("dataset.json", &dataset_seed, |doc| {
        std::fs::write(&dataset_path, doc).unwrap();
        open_all();
    });
}

#[test]
fn checkpoint_state_json() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    std::fs::write(dir.join("model.safetensors"), b"").unwrap();
    let prep = prepare::PrepareConfig { downsample: 8, ..Default::default() };
    let state = detector::TrainState {
        iteration: 3,
        seed: 1,
        skipped_steps: 0,
        best_ap50: Some(0.5),
        best_iteration: Some(3),
        config_toml: trainer::TrainConfig::tiny().to_toml_string(),
        data: detector::DataProvenance {
            grid: prepare::Plan::new(&prep).unwrap().grid,
            classes: vec!["vehicle".into()],
            prepare_config: serde_json::to_value(&prep).unwrap(),
        },
        average_count: None,
        init_from: None,
    };
    let seed = serde_json::to_vec_pretty(&state).unwrap();
    fuzz("state.json", &seed, |doc| {
        std::fs::write(dir.join("state.json"), doc).unwrap();
        if let Ok(ckpt) = detector::Checkpoint::open(dir) {
            let _ = ckpt.model_config();
            if let Ok(p) = ckpt.prepare_config() {
                let _ = prepare::Plan::new(&p);
            }
            let _ = trainer::TrainConfig::from_toml_str(&ckpt.state.config_toml);
        }
    });
}
