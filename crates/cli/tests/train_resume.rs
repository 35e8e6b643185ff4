//! `radfuse train` end to end on a small synthetic dataset: a run of 2N iterations and a run of
//! N iterations resumed for N more end with byte-identical weights; eval and detect read the
//! checkpoints; `--init` starts a new run from a checkpoint's weights; training on a clean set
//! plus its foggy copy draws from both.

use std::path::Path;
use std::process::Command;

mod common;

fn radfuse(args: &[&str]) -> std::process::Output {
    let out = Command::new(env!("CARGO_BIN_EXE_radfuse")).args(args).output().expect("radfuse runs");
    assert!(
        out.status.success(),
        "radfuse {args:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// The micro network's run: 4 iterations, checkpoints every 2, weight averaging from 2.
const MICRO_RUN: &str = r#"iterations = 4
checkpoint_period = 2
eval_period = 0
log_period = 1
average_from = 2
average_period = 1
"#;

fn weights(run: &Path, iteration: usize) -> Vec<u8> {
    std::fs::read(run.join(format!("checkpoints/iter_{iteration:07}/model.safetensors"))).expect("checkpoint exists")
}

#[test]
fn resume_is_exact_and_checkpoints_serve_eval_and_detect() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    let p = |s: &str| root.join(s).to_string_lossy().into_owned();
    radfuse(&["synth", "--out", &p("raw"), "--sequences", "3", "--frames", "3", "--synced-lidar-only"]);
    radfuse(&["prepare", "--radiate", &p("raw"), "--out", &p("prep"), "--downsample", "4"]);
    std::fs::write(root.join("micro.toml"), common::micro(MICRO_RUN)).unwrap();
    let cfg = p("micro.toml");

    let common = ["--data", &p("prep"), "--config", &cfg, "--train-split", "good_weather", "--quiet"];
    let mut full: Vec<&str> = vec!["train"];
    full.extend_from_slice(&common);
    let full_run = p("full");
    full.extend_from_slice(&["--out", &full_run, "--iterations", "4"]);
    radfuse(&full);

    let half_run = p("half");
    let mut half: Vec<&str> = vec!["train"];
    half.extend_from_slice(&common);
    half.extend_from_slice(&["--out", &half_run, "--iterations", "2"]);
    radfuse(&half);
    // Same first half: the runs are deterministic from the seed.
    assert_eq!(weights(Path::new(&full_run), 2), weights(Path::new(&half_run), 2), "iteration 2 differs");
    // --resume refuses flags that would contradict the checkpoint.
    let refused = Command::new(env!("CARGO_BIN_EXE_radfuse"))
        .args(["train", "--data", &p("prep"), "--out", &half_run, "--resume", "--seed", "3", "--quiet"])
        .output()
        .unwrap();
    assert_eq!(refused.status.code(), Some(2), "{}", String::from_utf8_lossy(&refused.stderr));
    // Killed after a checkpoint: the metrics log holds rows past it, which the resume cuts.
    let log = Path::new(&half_run).join("metrics.jsonl");
    let mut text = std::fs::read_to_string(&log).unwrap();
    text.push_str("{\"iteration\": 2, \"loss\": 9.0}\n{\"iteration\": 3, \"loss\": 9.0}\n");
    std::fs::write(&log, text).unwrap();
    radfuse(&["train", "--data", &p("prep"), "--out", &half_run, "--iterations", "4", "--resume", "--quiet"]);
    assert!(weights(Path::new(&full_run), 4) == weights(Path::new(&half_run), 4), "2N in one go != N + resume N");
    // The weight average (snapshots at iterations 2, 3 and 4) resumes exactly too.
    let average =
        |run: &str| std::fs::read(Path::new(run).join("checkpoints/iter_0000004/average.safetensors")).unwrap();
    assert!(average(&full_run) == average(&half_run), "the weight average differs after resuming");
    assert!(average(&full_run) != weights(Path::new(&full_run), 4), "the average is not the last weights");
    assert!(
        weights(Path::new(&full_run), 2) != weights(Path::new(&full_run), 4),
        "training did not change the weights"
    );
    let state: serde_json::Value = serde_json::from_slice(
        &std::fs::read(Path::new(&half_run).join("checkpoints/iter_0000004/state.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(state["iteration"], 4);
    assert_eq!(state["average_count"], 3);
    let iterations = |run: &str| -> Vec<u64> {
        std::fs::read_to_string(Path::new(run).join("metrics.jsonl"))
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
            .filter(|v| v.get("loss").is_some())
            .map(|v| v["iteration"].as_u64().unwrap())
            .collect()
    };
    assert_eq!(iterations(&half_run), iterations(&full_run), "a resumed log has the rows of an uninterrupted one");
    // Resuming a finished run without --iterations keeps its own length: nothing to do.
    radfuse(&["train", "--data", &p("prep"), "--out", &half_run, "--resume", "--quiet"]);
    assert!(!Path::new(&half_run).join("checkpoints/iter_0000005").exists());

    // A finished run refuses to be overwritten without --resume or --force.
    let again = Command::new(env!("CARGO_BIN_EXE_radfuse")).args(&full).output().unwrap();
    assert_eq!(again.status.code(), Some(2));
    let err = String::from_utf8_lossy(&again.stderr);
    assert!(err.contains("--resume") && err.contains("--force"), "{err}");

    // The checkpoint serves eval (metrics.json with the 12 stats) and detect.
    radfuse(&["eval", "--data", &p("prep"), "--split", "test", "--checkpoint", &full_run, "--out", &p("eval")]);
    let metrics: serde_json::Value =
        serde_json::from_slice(&std::fs::read(root.join("eval/metrics.json")).unwrap()).unwrap();
    assert_eq!(metrics["stats"].as_array().unwrap().len(), 12);
    assert!(metrics["ap50"].is_number());
    assert!(root.join("eval/pr.png").is_file() && root.join("eval/detections.json").is_file());
    // --keep-ego keeps what the default drops: the detections overlapping the ego's outline (1 m
    // ahead of the sensor, 5 m behind, 1 m to each side), so every extra one reaches into it.
    radfuse(&[
        "eval",
        "--data",
        &p("prep"),
        "--split",
        "test",
        "--checkpoint",
        &full_run,
        "--out",
        &p("eval-keep"),
        "--keep-ego",
    ]);
    let dets = |dir: &str| -> Vec<serde_json::Value> {
        serde_json::from_slice(&std::fs::read(root.join(dir).join("detections.json")).unwrap()).unwrap()
    };
    let (dropped, kept) = (dets("eval"), dets("eval-keep"));
    assert!(dropped.iter().all(|d| kept.contains(d)), "the default keeps a detection --keep-ego does not");
    let grid: serde_json::Value =
        serde_json::from_slice(&std::fs::read(root.join("prep/dataset.json")).unwrap()).unwrap();
    let (col, row, m) = (
        grid["grid"]["sensor_col"].as_f64().unwrap(),
        grid["grid"]["sensor_row"].as_f64().unwrap(),
        grid["grid"]["metres_per_pixel"].as_f64().unwrap(),
    );
    for d in kept.iter().filter(|d| !dropped.contains(d)) {
        let b = d["bbox"].as_array().unwrap();
        let (x, y) = ((b[0].as_f64().unwrap() - col) * m, (row - b[1].as_f64().unwrap()) * m);
        let half_diagonal = 0.5 * b[2].as_f64().unwrap().hypot(b[3].as_f64().unwrap()) * m;
        // Distance from the box centre to the outline: no overlap is possible beyond the half diagonal.
        use radiate_io::radar::{EGO_FRONT_M, EGO_HALF_WIDTH_M, EGO_REAR_M};
        let (dx, dy) = ((x.abs() - EGO_HALF_WIDTH_M).max(0.0), (y - EGO_FRONT_M).max(-EGO_REAR_M - y).max(0.0));
        assert!(dx.hypot(dy) <= half_diagonal + 1e-6, "dropped a detection clear of the ego: {d}");
    }
    let seq = std::fs::read_dir(root.join("raw")).unwrap().next().unwrap().unwrap().path();
    radfuse(&["detect", "--checkpoint", &full_run, "--sequence", &seq.to_string_lossy(), "--out", &p("det")]);
    let det: serde_json::Value =
        serde_json::from_slice(&std::fs::read(root.join("det/detections_radiate.json")).unwrap()).unwrap();
    assert_eq!(det["frames"].as_array().unwrap().len(), 3);
    assert!(root.join("det/frames/000001.png").is_file());

    // And analyze: gate values on and off objects (the run is mid fusion), anchor coverage and
    // recall for every box of the split, by size.
    radfuse(&["analyze", "--data", &p("prep"), "--split", "test", "--checkpoint", &full_run, "--out", &p("an.json")]);
    let an: serde_json::Value = serde_json::from_slice(&std::fs::read(root.join("an.json")).unwrap()).unwrap();
    let gate = &an["gates"]["all"]["gate1"];
    let cells = gate["on_object"]["cells"].as_u64().unwrap() + gate["off_object"]["cells"].as_u64().unwrap();
    let hist: u64 = gate["off_object"]["histogram"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap()).sum();
    assert!(cells > 0 && hist == gate["off_object"]["cells"].as_u64().unwrap(), "{gate}");
    assert!(an["gates_with_blank_lidar"]["all"]["gate2"]["on_object"]["mean"].is_number());
    let boxes: u64 =
        an["anchor_coverage"]["bins"].as_array().unwrap().iter().map(|b| b["boxes"].as_u64().unwrap()).sum();
    let gt = metrics["per_class"]["vehicle"]["n_gt"].as_u64().unwrap();
    assert_eq!(boxes, gt, "anchor coverage counts every box once");
    let recalled: u64 = an["recall_by_size"].as_array().unwrap().iter().map(|b| b["boxes"].as_u64().unwrap()).sum();
    assert_eq!(recalled, gt);
    let signal = &an["sensor_signal"]["all"];
    assert_eq!(signal["boxes"].as_u64().unwrap(), gt);
    let seen = signal["lidar_seen_share"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&seen) && signal["radar_contrast"].as_f64().unwrap() > 0.0, "{signal}");

    // --init: a new run starts from the full run's weights (its weight average), every variable
    // exactly as stored, and records where they came from.
    let average_file = Path::new(&full_run).join("checkpoints/iter_0000004/average.safetensors");
    let stored = candle_core::safetensors::load(&average_file, &candle_core::Device::Cpu).unwrap();
    let config = trainer::TrainConfig::from_name_or_path(&cfg).unwrap();
    let job = trainer::TrainJob {
        data: vec![root.join("prep")],
        start: trainer::Start::New { config: Box::new(config), force: false, init: Some(full_run.clone().into()) },
        out: root.join("warm-lib"),
        device: candle_core::Device::Cpu,
    };
    let warm = trainer::Trainer::new(job).unwrap();
    let vars = warm.detector().varmap.data().lock().unwrap();
    assert_eq!(vars.len(), stored.len());
    for (name, var) in vars.iter() {
        let a: Vec<f32> = var.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
        let b: Vec<f32> = stored[name].flatten_all().unwrap().to_vec1().unwrap();
        assert!(a == b, "{name} is not the stored weight");
    }
    drop(vars);
    let warm_run = p("warm");
    let mut init: Vec<&str> = vec!["train"];
    init.extend_from_slice(&common);
    init.extend_from_slice(&["--out", &warm_run, "--iterations", "2", "--init", &full_run]);
    radfuse(&init);
    let state: serde_json::Value = serde_json::from_slice(
        &std::fs::read(Path::new(&warm_run).join("checkpoints/iter_0000002/state.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(state["iteration"], 2, "a new run counts from 0");
    assert!(state["init_from"].as_str().unwrap().ends_with("average.safetensors"), "{state}");
    // Weights of another network are refused, naming --init (exit 2: bad input).
    let mut wrong: Vec<&str> = vec!["train"];
    wrong.extend_from_slice(&common);
    let wrong_run = p("wrong");
    wrong.extend_from_slice(&["--out", &wrong_run, "--init", &full_run, "--set", "head.roi.fc_dim=24"]);
    let refused = Command::new(env!("CARGO_BIN_EXE_radfuse")).args(&wrong).output().unwrap();
    let err = String::from_utf8_lossy(&refused.stderr);
    assert_eq!(refused.status.code(), Some(2), "{err}");
    assert!(err.contains("--init") && err.contains("average.safetensors"), "{err}");
}

#[test]
fn training_draws_from_every_data_and_rejects_a_mismatched_one() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    let p = |s: &str| root.join(s).to_string_lossy().into_owned();
    radfuse(&["synth", "--out", &p("raw"), "--sequences", "3", "--frames", "3", "--synced-lidar-only"]);
    radfuse(&["prepare", "--radiate", &p("raw"), "--out", &p("clean"), "--downsample", "4"]);
    // A foggy copy of the training sequences, the way `cargo xtask demo` makes one.
    std::fs::write(
        root.join("fog.toml"),
        "splits = [\"train_good_weather\", \"train_good_and_bad_weather\"]\n[fog]\nbeta_range = [0.005, 0.08]\nseed = 1\n",
    )
    .unwrap();
    radfuse(&[
        "prepare",
        "--radiate",
        &p("raw"),
        "--out",
        &p("foggy"),
        "--downsample",
        "4",
        "--config",
        &p("fog.toml"),
    ]);
    let clean = radiate_io::prepared::PreparedDataset::open(&root.join("clean")).unwrap();
    let foggy = radiate_io::prepared::PreparedDataset::open(&root.join("foggy")).unwrap();
    assert!(foggy.frames().all(|v| v.meta.split != "test"), "splits limits the copy to training sequences");
    let mut bev_differs = false;
    for f in foggy.frames() {
        let c = clean
            .frames()
            .find(|c| c.meta.sequence == f.meta.sequence && c.meta.radar_frame == f.meta.radar_frame)
            .unwrap();
        assert_eq!(c.radar, f.radar, "fog changes the Lidar only");
        bev_differs |= c.bev != f.bev;
    }
    assert!(bev_differs, "the foggy copy's BEV equals the clean one");
    let train = |d: &radiate_io::prepared::PreparedDataset| {
        d.frames().filter(|v| v.meta.split == "train_good_weather" && !v.meta.objects.is_empty()).count()
    };
    let (a, b) = (train(&clean), train(&foggy));
    assert!(a > 0 && a == b, "{a} clean and {b} foggy training frames");

    std::fs::write(root.join("micro.toml"), common::micro(MICRO_RUN)).unwrap();
    let cfg = p("micro.toml");
    let run = p("both");
    radfuse(&[
        "train",
        "--data",
        &p("clean"),
        "--data",
        &p("foggy"),
        "--config",
        &cfg,
        "--train-split",
        "good_weather",
        "--out",
        &run,
        "--iterations",
        "2",
        "--quiet",
    ]);
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(root.join("both/summary.json")).unwrap()).unwrap();
    assert_eq!(summary["train_frames"], a + b);

    // A second --data on another grid is refused, naming it.
    radfuse(&["prepare", "--radiate", &p("raw"), "--out", &p("coarse"), "--downsample", "8"]);
    let out = Command::new(env!("CARGO_BIN_EXE_radfuse"))
        .args(["train", "--data", &p("clean"), "--data", &p("coarse"), "--config", &cfg, "--out", &p("bad"), "--quiet"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("coarse") && err.contains("grid"), "{err}");
}
