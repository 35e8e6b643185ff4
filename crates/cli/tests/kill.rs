//! Kill tests: `radfuse prepare` and `radfuse train` are killed (SIGKILL) at several points;
//! after each kill no partial output looks complete, and a rerun (prepare) or `--resume`
//! (train) ends with the same bytes as an uninterrupted run.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use radiate_io::prepared::{PreparedDataset, PreparedSequence};

mod common;

const BIN: &str = env!("CARGO_BIN_EXE_radfuse");

fn radfuse(args: &[&str]) {
    let out = Command::new(BIN).args(args).output().expect("radfuse runs");
    assert!(out.status.success(), "radfuse {args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

/// Starts `radfuse args`, kills it after `delay` (if it is still running), and waits for it.
fn kill_after(args: &[&str], delay: Duration) {
    let mut child = Command::new(BIN).args(args).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
    std::thread::sleep(delay);
    let _ = child.kill();
    let _ = child.wait();
}

/// Kill points: early (start-up), and spread over a run of about `span`.
fn delays(span: Duration) -> Vec<Duration> {
    [0.02, 0.15, 0.35, 0.6, 0.85].iter().map(|f| span.mul_f64(*f)).collect()
}

fn timed(args: &[&str]) -> Duration {
    let start = std::time::Instant::now();
    radfuse(args);
    start.elapsed()
}

/// Whatever a killed prepare left: every sequence folder without a leading `.` opens and all
/// its records match their checksums, and a dataset.json, when present, opens.
fn nothing_partial_looks_complete(out: &Path) {
    if let Ok(entries) = std::fs::read_dir(out.join("sequences")) {
        for entry in entries.flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            if !name.starts_with('.') {
                let seq =
                    PreparedSequence::open(&entry.path()).unwrap_or_else(|e| panic!("{name} looks complete: {e}"));
                seq.verify().unwrap();
            }
        }
    }
    if out.join("dataset.json").exists() {
        PreparedDataset::open(out).unwrap().verify().unwrap();
    }
}

/// The bytes of a prepared set's files, by relative path (prepare-report.json aside: it
/// records this run's history, e.g. what was reused).
fn prepared_bytes(out: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut files = vec![(PathBuf::from("dataset.json"), std::fs::read(out.join("dataset.json")).unwrap())];
    let mut names: Vec<String> = std::fs::read_dir(out.join("sequences"))
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    for name in names {
        for file in ["index.json", "frames.bin"] {
            let rel = Path::new("sequences").join(&name).join(file);
            files.push((rel.clone(), std::fs::read(out.join(rel)).unwrap()));
        }
    }
    files
}

#[test]
fn killed_prepare_reruns_to_the_same_bytes() {
    let tmp = tempfile::tempdir().unwrap();
    let p = |s: &str| tmp.path().join(s).to_string_lossy().into_owned();
    radfuse(&["synth", "--out", &p("src"), "--sequences", "3", "--frames", "6", "--synced-lidar-only"]);
    let span = timed(&["prepare", "--radiate", &p("src"), "--out", &p("reference"), "--downsample", "2"]);
    let reference = prepared_bytes(Path::new(&p("reference")));
    for (k, delay) in delays(span).into_iter().enumerate() {
        let out = p(&format!("killed{k}"));
        let args = ["prepare", "--radiate", &p("src"), "--out", &out, "--downsample", "2"];
        kill_after(&args, delay);
        nothing_partial_looks_complete(Path::new(&out));
        radfuse(&args);
        assert!(prepared_bytes(Path::new(&out)) == reference, "killed after {delay:?}: the rerun differs");
    }
}

/// The micro network's run: checkpoints every 2 of 6 iterations.
const MICRO_RUN: &str = r#"iterations = 6
checkpoint_period = 2
eval_period = 0
final_eval = false
log_period = 1
"#;

/// The loss rows of a run's metrics log, as (iteration, loss) text.
fn loss_rows(run: &Path) -> Vec<(u64, String)> {
    std::fs::read_to_string(run.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|v| v.get("loss").is_some())
        .map(|v| (v["iteration"].as_u64().unwrap(), v["loss"].to_string()))
        .collect()
}

#[test]
fn killed_training_resumes_to_the_same_weights() {
    let tmp = tempfile::tempdir().unwrap();
    let p = |s: &str| tmp.path().join(s).to_string_lossy().into_owned();
    radfuse(&["synth", "--out", &p("raw"), "--sequences", "3", "--frames", "3", "--synced-lidar-only"]);
    radfuse(&["prepare", "--radiate", &p("raw"), "--out", &p("prep"), "--downsample", "4"]);
    std::fs::write(tmp.path().join("micro.toml"), common::micro(MICRO_RUN)).unwrap();
    let cfg = p("micro.toml");
    let train = |out: &str| {
        vec!["train", "--data", &p("prep"), "--config", &cfg, "--train-split", "good_weather", "--out", out, "--quiet"]
            .into_iter()
            .map(String::from)
            .collect::<Vec<String>>()
    };
    let reference = p("reference");
    let args: Vec<String> = train(&reference);
    let span = timed(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let final_weights =
        |run: &str| std::fs::read(Path::new(run).join("checkpoints/iter_0000006/model.safetensors")).unwrap();
    for (k, delay) in delays(span).into_iter().enumerate() {
        let out = p(&format!("killed{k}"));
        let args = train(&out);
        kill_after(&args.iter().map(String::as_str).collect::<Vec<_>>(), delay);
        // A checkpoint that last.json names is complete: it opens and its weights load.
        let resumable = Path::new(&out).join("last.json").exists();
        if resumable {
            let ckpt = detector::Checkpoint::open(Path::new(&out)).unwrap();
            ckpt.load_detector(&candle_core::Device::Cpu).unwrap();
            radfuse(&["train", "--data", &p("prep"), "--out", &out, "--resume", "--quiet"]);
        } else {
            // Killed before the first checkpoint: start over (the folder may hold its log).
            let mut again = args.clone();
            again.push("--force".into());
            radfuse(&again.iter().map(String::as_str).collect::<Vec<_>>());
        }
        assert!(final_weights(&out) == final_weights(&reference), "killed after {delay:?}: the weights differ");
        assert_eq!(loss_rows(Path::new(&out)), loss_rows(Path::new(&reference)), "killed after {delay:?}: the log");
    }
}
