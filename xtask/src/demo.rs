//! `cargo xtask demo`: the README's main job on the embedded default dataset. Synthesises
//! RADIATE sequences, prepares them (and a copy of the training sequences with MVDNet's Lidar
//! fog, `xtask/demo-fog.toml`), trains the tiny detector (`xtask/demo.toml`: the `tiny` preset
//! plus quarter turns) on both with mid fusion and radar only,
//! side by side, evaluates both on the test split (fog included) and on the vendored real
//! RADIATE frames (the transfer check), runs detection on a raw test sequence and writes `target/demo/report.json` plus PNGs. Sized for 2 CPU cores in 15 minutes,
//! the first release build included.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result, bail};

/// Demo settings (flags: `--iterations N`, `--sequences N`, `--frames N`, `--fusion-only`).
struct Options {
    /// Overrides `xtask/demo.toml`'s `run.iterations` when given, with its LR step and weight
    /// averaging moved to the same fraction of the run.
    iterations: Option<usize>,
    sequences: usize,
    frames: usize,
    fusion_only: bool,
}

fn parse(args: &[String]) -> Result<Options> {
    // 24 sequences (three rounds of the plan): with RADIATE-like traffic (~3 annotated objects
    // per frame, docs/SYNTHETIC.md) 8 sequences held too few training boxes; synthesis and
    // preparation stay under two minutes, training time does not depend on the data's size.
    let mut o = Options { iterations: None, sequences: 24, frames: 30, fusion_only: false };
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let mut value = |name: &str| -> Result<usize> {
            let v = it.next().with_context(|| format!("{name} needs a value"))?;
            v.parse().with_context(|| format!("{name} {v:?}: expected a number"))
        };
        match a.as_str() {
            "--iterations" => o.iterations = Some(value("--iterations")?),
            "--sequences" => o.sequences = value("--sequences")?,
            "--frames" => o.frames = value("--frames")?,
            "--fusion-only" => o.fusion_only = true,
            other => bail!("demo: unknown option {other:?} (--iterations N, --sequences N, --frames N, --fusion-only)"),
        }
    }
    Ok(o)
}

/// Runs the demo; everything it writes goes under `target/demo/`.
pub fn run(args: &[String]) -> Result<()> {
    let opts = parse(args)?;
    let started = Instant::now();
    let bin = crate::build_radfuse()?;
    let out = crate::workspace_root().join("target").join("demo");
    if out.exists() {
        std::fs::remove_dir_all(&out).with_context(|| format!("clearing {}", out.display()))?;
    }
    std::fs::create_dir_all(&out)?;
    let p = |name: &str| out.join(name).to_string_lossy().into_owned();
    let (radiate, prepared, foggy) = (p("radiate"), p("prepared"), p("prepared-fog"));

    crate::radfuse(
        &bin,
        &[
            "synth",
            "--out",
            &radiate,
            "--sequences",
            &opts.sequences.to_string(),
            "--frames",
            &opts.frames.to_string(),
            "--synced-lidar-only",
        ],
    )?;
    crate::radfuse(&bin, &["inspect", &format!("{radiate}/fog_1_0")])?;
    crate::radfuse(
        &bin,
        &["render", &format!("{radiate}/fog_1_0"), "--frame", "1", "--out", &p("fog_1_0_frame_000001.png")],
    )?;
    crate::radfuse(&bin, &["prepare", "--radiate", &radiate, "--out", &prepared])?;
    let fog_config = crate::workspace_root().join("xtask").join("demo-fog.toml").to_string_lossy().into_owned();
    crate::radfuse(&bin, &["prepare", "--radiate", &radiate, "--out", &foggy, "--config", &fog_config])?;

    // Transfer: the models, trained on synthetic sequences only, on the vendored real RADIATE
    // frames (fog_6_0, crates/radiate-io/tests/fixtures/tiny_foggy; no real frame is used in
    // training). Issue 18's check; docs/SYNTHETIC.md. Prepared now so that each mode evaluates
    // on it as soon as it is trained.
    let real_seq = crate::workspace_root().join("crates/radiate-io/tests/fixtures/tiny_foggy");
    let real_prep = p("prepared-real");
    crate::radfuse(&bin, &["prepare", "--radiate", &real_seq.to_string_lossy(), "--out", &real_prep])?;

    let mut runs = vec![("mid", "run-fusion")];
    if !opts.fusion_only {
        runs.push(("radar_only", "run-radar"));
    }
    let config = crate::workspace_root().join("xtask").join("demo.toml").to_string_lossy().into_owned();
    // `--iterations N` moves the LR step and the weight averaging with the run's length.
    let schedule: Vec<String> = match opts.iterations {
        Some(n) => crate::scaled_schedule(&crate::resolved_config(&bin, &config)?, n),
        None => Vec::new(),
    };
    // The modes train side by side: one run keeps about one core busy (candle's elementwise
    // ops run on the calling thread), so two together take little longer than one
    // (docs/BENCHMARKS.md, session 4). With a share of the cores each: on every core, each
    // run's idle gemm and kernel workers spin against the other run (radar only 13% and mid
    // fusion 6% slower, session 27). Each mode's output goes to target/demo/<mode>.log.
    let threads = crate::threads_per_run(runs.len());
    // A mode's evaluations (after its training) take the share of the cores of the modes still
    // busy: the last one evaluates on all of them instead of leaving the others idle. No result
    // depends on the thread count (docs/BENCHMARKS.md, session 27).
    let busy = std::sync::atomic::AtomicUsize::new(runs.len());
    println!(
        "training {} side by side (logs: {}/<mode>.log)",
        runs.iter().map(|r| r.0).collect::<Vec<_>>().join(" and "),
        out.display()
    );
    let results: Vec<(String, f64, serde_json::Value, serde_json::Value)> = std::thread::scope(|scope| -> Result<_> {
        let handles: Vec<_> = runs
            .iter()
            .map(|&(fusion, name)| {
                let (bin, config, prepared, foggy, p, schedule, threads, busy, real_prep) =
                    (&bin, &config, &prepared, &foggy, &p, &schedule, &threads, &busy, &real_prep);
                scope.spawn(move || -> Result<(String, f64, serde_json::Value, serde_json::Value)> {
                    // Whatever happens in this mode, it is no longer busy when the thread ends.
                    struct Done<'a>(&'a std::sync::atomic::AtomicUsize);
                    impl Drop for Done<'_> {
                        fn drop(&mut self) {
                            self.0.fetch_sub(1, std::sync::atomic::Ordering::SeqCst);
                        }
                    }
                    let _done = Done(busy);
                    let run = p(name);
                    let log = std::path::PathBuf::from(p(&format!("{fusion}.log")));
                    let t = Instant::now();
                    let mut train = vec![
                        "--threads",
                        threads,
                        "train",
                        "--data",
                        prepared,
                        "--data",
                        foggy,
                        "--config",
                        config,
                        "--fusion",
                        fusion,
                        "--out",
                        &run,
                        "--train-split",
                        "good_and_bad_weather",
                        "--quiet",
                    ];
                    for set in schedule {
                        train.extend(["--set", set.as_str()]);
                    }
                    crate::radfuse_logged(bin, &train, &log)?;
                    let train_seconds = t.elapsed().as_secs_f64();
                    println!("{fusion}: trained in {train_seconds:.0} s");
                    let eval_threads = crate::threads_per_run(busy.load(std::sync::atomic::Ordering::SeqCst));
                    let eval_dir = p(&format!("eval-{fusion}"));
                    crate::radfuse_logged(
                        bin,
                        &[
                            "--threads",
                            &eval_threads,
                            "eval",
                            "--data",
                            prepared,
                            "--split",
                            "test",
                            "--checkpoint",
                            &run,
                            "--out",
                            &eval_dir,
                        ],
                        &log,
                    )?;
                    let metrics: serde_json::Value = crate::read_json(&Path::new(&eval_dir).join("metrics.json"))?;
                    let eval_threads = crate::threads_per_run(busy.load(std::sync::atomic::Ordering::SeqCst));
                    let real = real_sample_eval(
                        bin,
                        &eval_threads,
                        real_prep,
                        &run,
                        &p(&format!("eval-real-{fusion}")),
                        &log,
                    )?;
                    Ok((fusion.to_string(), train_seconds, metrics, real))
                })
            })
            .collect();
        // Progress every 30 s from each run's metrics log.
        while !handles.iter().all(|h| h.is_finished()) {
            for _ in 0..300 {
                std::thread::sleep(std::time::Duration::from_millis(100));
                if handles.iter().all(|h| h.is_finished()) {
                    break;
                }
            }
            let progress: Vec<String> = runs
                .iter()
                .zip(&handles)
                .filter_map(|((fusion, name), handle)| {
                    let run = out.join(name);
                    if handle.is_finished() {
                        return Some(format!("{fusion} done"));
                    }
                    if run.join("summary.json").exists() {
                        return Some(format!("{fusion} evaluating"));
                    }
                    last_iteration(&run).map(|i| format!("{fusion} {i} it"))
                })
                .collect();
            if !progress.is_empty() {
                println!("  {:.0} s: {}", started.elapsed().as_secs_f64(), progress.join(", "));
            }
        }
        handles.into_iter().map(|h| h.join().map_err(|_| anyhow::anyhow!("a demo thread panicked"))?).collect()
    })?;
    crate::radfuse(
        &bin,
        &[
            "detect",
            "--checkpoint",
            &p("run-fusion"),
            "--sequence",
            &format!("{radiate}/fog_1_0"),
            "--out",
            &p("detect-fog_1_0"),
        ],
    )?;

    let mut real_sample = serde_json::Map::new();
    for (fusion, _, _, real) in &results {
        real_sample.insert(fusion.clone(), real.clone());
    }

    let mut report = serde_json::Map::new();
    report.insert("real_sample".into(), serde_json::Value::Object(real_sample.clone()));
    let (_, fusion_seconds, fusion_metrics, _) = &results[0];
    report.insert("ap50".into(), fusion_metrics["ap50"].clone());
    report.insert("stats".into(), fusion_metrics["stats"].clone());
    report.insert("training_seconds".into(), serde_json::json!(fusion_seconds));
    report.insert("modes_trained_side_by_side".into(), serde_json::json!(true));
    report.insert("train_data".into(), serde_json::json!([&prepared, &foggy]));
    // The length the runs resolved (demo.toml or --iterations), from the training summary.
    let iterations = crate::read_json(&Path::new(&p("run-fusion")).join("summary.json"))?["iterations"].clone();
    report.insert("iterations".into(), iterations.clone());
    report.insert("fusion".into(), serde_json::json!("mid"));
    let mut modes = serde_json::Map::new();
    for (fusion, secs, m, _) in &results {
        modes.insert(
            fusion.clone(),
            serde_json::json!({
                "ap50": m["ap50"], "stats": m["stats"], "per_weather": m["per_weather"], "per_range": m["per_range"],
                "training_seconds": secs,
            }),
        );
    }
    report.insert("modes".into(), serde_json::Value::Object(modes));
    report.insert("detections_png_dir".into(), serde_json::json!(p("detect-fog_1_0")));
    report.insert("total_seconds".into(), serde_json::json!(started.elapsed().as_secs_f64()));
    let report = serde_json::Value::Object(report);
    std::fs::write(out.join("report.json"), serde_json::to_vec_pretty(&report)?)?;

    println!("\nradfuse demo: tiny detector, {iterations} iterations, synthetic RADIATE test split (rotated COCO)");
    println!("{:<12} {:>8} {:>8} {:>10} {:>10}", "fusion", "AP", "AP50", "fog AP50", "train s");
    for (fusion, secs, m, _) in &results {
        let fog = m["per_weather"]["fog"]["ap50"].as_f64().map_or("-".to_string(), |v| format!("{v:.4}"));
        println!(
            "{:<12} {:>8.4} {:>8.4} {:>10} {:>10.0}",
            fusion,
            m["stats"][0].as_f64().unwrap_or(f64::NAN),
            m["ap50"].as_f64().unwrap_or(f64::NAN),
            fog,
            secs
        );
    }
    println!("\non the real RADIATE sample (fog_6_0, vendored fixture; trained on synthetic only)");
    println!("{:<12} {:>8} {:>8} {:>14}", "fusion", "AP50", "GT boxes", "det>=0.5/frame");
    for (fusion, r) in &real_sample {
        println!(
            "{:<12} {:>8.4} {:>8} {:>14.1}",
            fusion,
            r["ap50"].as_f64().unwrap_or(f64::NAN),
            r["gt_boxes"],
            r["detections_ge_0_5_per_frame"].as_f64().unwrap_or(f64::NAN)
        );
    }
    println!("report: {}", out.join("report.json").display());
    println!("total {:.0} s", started.elapsed().as_secs_f64());
    Ok(())
}

/// The last iteration `RUN/metrics.jsonl` logged, if any.
fn last_iteration(run: &Path) -> Option<u64> {
    let text = std::fs::read_to_string(run.join("metrics.jsonl")).ok()?;
    text.lines().rev().find_map(|l| serde_json::from_str::<serde_json::Value>(l).ok()?.get("iteration")?.as_u64())
}

/// Evaluates the run in `run_dir` on the prepared real sample (the transfer check) into
/// `eval_dir`, and returns its line of the report: AP50, the COCO stats, the number of real
/// boxes and the detections per frame at score >= 0.5.
fn real_sample_eval(
    bin: &Path,
    threads: &str,
    real_prep: &str,
    run_dir: &str,
    eval_dir: &str,
    log: &Path,
) -> Result<serde_json::Value> {
    crate::radfuse_logged(
        bin,
        &[
            "--threads",
            threads,
            "eval",
            "--data",
            real_prep,
            "--split",
            "test",
            "--checkpoint",
            run_dir,
            "--out",
            eval_dir,
        ],
        log,
    )?;
    let dir = Path::new(eval_dir);
    let metrics = crate::read_json(&dir.join("metrics.json"))?;
    let detections = crate::read_json(&dir.join("detections.json"))?;
    let gt = crate::read_json(&dir.join("gt.json"))?;
    let frames = metrics["frames"].as_f64().unwrap_or(f64::NAN);
    let confident =
        detections.as_array().map_or(0, |d| d.iter().filter(|d| d["score"].as_f64().is_some_and(|s| s >= 0.5)).count());
    Ok(serde_json::json!({
        "ap50": metrics["ap50"],
        "stats": metrics["stats"],
        "per_range": metrics["per_range"],
        "frames": metrics["frames"],
        "gt_boxes": gt["annotations"].as_array().map_or(0, Vec::len),
        "detections_ge_0_5_per_frame": confident as f64 / frames,
    }))
}
