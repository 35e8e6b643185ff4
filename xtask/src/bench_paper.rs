//! `cargo xtask bench paper`: the `paper` detector at the paper's scale on this machine, every
//! number from one run: the machine's matmul rate and the FLOP limits it implies, inference
//! seconds per frame, training seconds per iteration at batch 1 (with and without activation
//! recomputation) and 4 with peak RSS, the `tiny` step, and (with `--torch-python PATH`)
//! PyTorch on the same networks
//! (crates/fusion-net/bench-scripts/torch_paper.py, torch_train_step.py). Writes
//! `target/bench/paper.json` and prints a table. docs/BENCHMARKS.md quotes it.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail};
use serde_json::{Value, json};

/// Address space allowed to the batch-4 run (GiB): the floor of the issue that asked for the
/// task is a 20 GB peak RSS on a 24 GB machine; mimalloc reserves address space ahead of use, so
/// the limit sits above the floor.
const BATCH4_LIMIT_GIB: u64 = 22;

/// Options of the task.
struct Options {
    torch_python: Option<PathBuf>,
    iterations: usize,
    frames: usize,
    skip_batch4: bool,
}

fn parse(args: &[String]) -> Result<Options> {
    let mut o = Options { torch_python: None, iterations: 3, frames: 8, skip_batch4: false };
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let mut value = || it.next().with_context(|| format!("{a} needs a value"));
        match a.as_str() {
            "--torch-python" => o.torch_python = Some(PathBuf::from(value()?)),
            "--iterations" => o.iterations = value()?.parse().context("--iterations")?,
            "--frames" => o.frames = value()?.parse().context("--frames")?,
            "--skip-batch4" => o.skip_batch4 = true,
            other => bail!(
                "cargo xtask bench paper: unknown argument {other:?} (expected --torch-python PATH, --iterations N, \
                 --frames N, --skip-batch4)"
            ),
        }
    }
    if o.iterations < 2 || o.frames < 1 {
        bail!("cargo xtask bench paper: --iterations must be >= 2 (the first step is a warm-up) and --frames >= 1");
    }
    Ok(o)
}

/// Runs the task.
pub fn run(args: &[String]) -> Result<()> {
    let opts = parse(args)?;
    let bin = crate::build_radfuse()?;
    let root = crate::workspace_root();
    let out = root.join("target").join("bench").join("paper");
    if out.exists() {
        std::fs::remove_dir_all(&out).with_context(|| format!("removing {}", out.display()))?;
    }
    std::fs::create_dir_all(&out)?;
    let p = |name: &str| out.join(name).to_string_lossy().into_owned();
    let log = out.join("radfuse.log");
    let mut r = serde_json::Map::new();

    // Two sequences at the full 1152x1152 grid: one to train on, one (train_good_weather) to
    // evaluate on.
    let frames = opts.frames.to_string();
    let synth = ["synth", "--out", &p("radiate"), "--sequences", "2", "--frames", &frames, "--synced-lidar-only"];
    crate::radfuse_logged(&bin, &synth, &log)?;
    crate::radfuse_logged(&bin, &["prepare", "--radiate", &p("radiate"), "--out", &p("prep")], &log)?;

    // The paper model's summary with this machine's matmul rate (read at the start and again at
    // the end of the run).
    let summary = || -> Result<Value> {
        let args = ["model", "--config", "paper", "--json", "--measure-matmul"];
        serde_json::from_str(&crate::radfuse_output(&bin, &args)?).context("radfuse model --json")
    };
    let model = summary()?;
    let num = |v: &Value, key: &str| v[key].as_f64().with_context(|| format!("radfuse model --json: no {key}"));
    let matmul = num(&model, "matmul_gflops")?;
    let infer_gflop = num(&model, "infer_flops")? / 1e9;
    let train_gflop = num(&model, "train_flops_per_image")? / 1e9;
    r.insert("matmul_gflops".into(), json!(matmul));
    r.insert("paper_infer_gflop".into(), json!(infer_gflop));
    r.insert("paper_train_gflop_batch1".into(), json!(train_gflop));
    r.insert("threads".into(), json!(std::thread::available_parallelism().map_or(0, |n| n.get())));

    let iters = opts.iterations.to_string();
    // `limit_gb`: an address-space limit (ulimit -v) so that a run too large for the machine
    // fails with an allocation error instead of waking the OOM killer, which may pick another
    // process.
    // `extra`: more `--set` overrides (the recomputing batch-1 run).
    let train = |name: &str,
                 config: &str,
                 batch: usize,
                 iterations: &str,
                 limit_gb: Option<u64>,
                 extra: &[&str]|
     -> Result<Value> {
        let batch = format!("data.batch_size={batch}");
        let period = format!("run.checkpoint_period={iterations}");
        let (prep, run_dir) = (p("prep"), p(name));
        let mut args = vec![
            "train",
            "--data",
            &prep,
            "--config",
            config,
            "--out",
            &run_dir,
            "--iterations",
            iterations,
            "--train-split",
            "good_and_bad_weather",
            "--set",
            &batch,
            "--set",
            "run.log_period=1",
            "--set",
            "run.final_eval=false",
            "--set",
            &period,
            "--quiet",
        ];
        for set in extra {
            args.extend(["--set", set]);
        }
        match limit_gb {
            None => crate::radfuse_logged(&bin, &args, &log)?,
            Some(gb) => {
                let script = format!("ulimit -v {} && exec \"$0\" \"$@\"", gb * 1024 * 1024);
                let mut cmd = Command::new("sh");
                cmd.arg("-c").arg(script).arg(&bin).args(&args);
                let shown = format!("radfuse {} (ulimit -v {gb} GiB)", args.join(" "));
                let text = stdout_of(&mut cmd).with_context(|| shown.clone())?;
                std::fs::write(out.join(format!("{name}.log")), text)?;
            }
        }
        let dir = out.join(name);
        Ok(json!({
            "s_per_iter": median_step(&dir.join("metrics.jsonl"))?,
            "peak_rss_gb": peak_gb(&dir.join("summary.json"))?,
        }))
    };

    let b1 = train("run-b1", "paper", 1, &iters, None, &[])?;
    r.insert("train_s_per_iter_batch1".into(), b1["s_per_iter"].clone());
    r.insert("peak_rss_gb_batch1".into(), b1["peak_rss_gb"].clone());
    // The same run with activation recomputation (`backbone.recompute`), the setting that fits
    // batch 1 in 4 GB (docs/BENCHMARKS.md).
    let b1r = train("run-b1-recompute", "paper", 1, &iters, None, &["backbone.recompute=true"])?;
    r.insert("train_s_per_iter_batch1_recompute".into(), b1r["s_per_iter"].clone());
    r.insert("peak_rss_gb_batch1_recompute".into(), b1r["peak_rss_gb"].clone());
    if opts.skip_batch4 {
        r.insert("train_batch4_error".into(), json!("skipped (--skip-batch4)"));
    } else {
        match train("run-b4", "paper", 4, "2", Some(BATCH4_LIMIT_GIB), &[]) {
            Ok(b4) => {
                r.insert("train_s_per_iter_batch4".into(), b4["s_per_iter"].clone());
                r.insert("peak_rss_gb_batch4".into(), b4["peak_rss_gb"].clone());
            }
            Err(e) => {
                // Killed for memory is a result, not a failure of the benchmark.
                r.insert("train_s_per_iter_batch4".into(), Value::Null);
                r.insert("peak_rss_gb_batch4".into(), Value::Null);
                r.insert("train_batch4_error".into(), json!(format!("{e:#}")));
            }
        }
    }

    let ckpt = out.join("run-b1").join("checkpoints").join(format!("iter_{:07}", opts.iterations));
    let ckpt = ckpt.to_string_lossy().into_owned();
    let eval =
        ["eval", "--data", &p("prep"), "--split", "train_good_weather", "--checkpoint", &ckpt, "--out", &p("eval")];
    crate::radfuse_logged(&bin, &eval, &log)?;
    let metrics = read_json(&out.join("eval").join("metrics.json"))?;
    let fps = metrics["frames_per_second"].as_f64().context("eval metrics.json: no frames_per_second")?;
    r.insert("infer_s_per_frame".into(), json!(1.0 / fps));
    r.insert("infer_frames".into(), metrics["frames"].clone());
    r.insert("peak_rss_gb_infer".into(), json!(metrics["peak_rss_bytes"].as_f64().map(|b| b / 1e9)));

    let tiny = train("run-tiny", "tiny", 2, "40", None, &[])?;
    r.insert("tiny_train_s_per_iter".into(), tiny["s_per_iter"].clone());

    if let Some(python) = &opts.torch_python {
        let scripts = root.join("crates").join("fusion-net").join("bench-scripts");
        let torch = |extra: &[&str]| -> Result<Value> {
            let mut cmd = Command::new(python);
            cmd.arg(scripts.join("torch_paper.py")).args(extra).current_dir(&scripts);
            let line = stdout_of(&mut cmd)?;
            serde_json::from_str(line.lines().last().unwrap_or_default()).context("torch_paper.py output")
        };
        let infer = torch(&["--mode", "infer", "--repeats", "3"])?;
        r.insert("torch_infer_s_per_frame".into(), infer["seconds"].clone());
        r.insert("torch_version".into(), infer["torch"].clone());
        let t1 = torch(&["--mode", "train", "--batch", "1", "--repeats", "2"])?;
        r.insert("torch_train_s_per_iter_batch1".into(), t1["seconds"].clone());
        r.insert("torch_peak_rss_gb_batch1".into(), t1["peak_rss_gb"].clone());
        let mut cmd = Command::new(python);
        cmd.arg(scripts.join("torch_train_step.py")).args(["--repeats", "20"]).current_dir(&scripts);
        let text = stdout_of(&mut cmd)?;
        let ms = text
            .lines()
            .find_map(|l| l.split("median ").nth(1)?.split(" ms").next()?.parse::<f64>().ok())
            .context("torch_train_step.py: no median line")?;
        r.insert("torch_tiny_train_s_per_iter".into(), json!(ms / 1000.0));
    }

    // The matmul rate read again at the end: the machine's state can move during the run, and
    // every ratio above is against the first read.
    r.insert("matmul_gflops_end".into(), json!(num(&summary()?, "matmul_gflops")?));

    let doc = Value::Object(r);
    std::fs::write(out.join("..").join("paper.json"), serde_json::to_vec_pretty(&doc)?)?;
    print_table(&doc);
    println!("wrote target/bench/paper.json");
    Ok(())
}

/// Median seconds between consecutive logged iterations of a run's `metrics.jsonl`, leaving out
/// the first (warm-up) step.
fn median_step(path: &Path) -> Result<f64> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let elapsed: Vec<f64> = text
        .lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .filter_map(|v| v["elapsed_s"].as_f64())
        .collect();
    let mut steps: Vec<f64> = elapsed.windows(2).map(|w| w[1] - w[0]).collect();
    if steps.is_empty() {
        bail!("{}: fewer than two logged iterations", path.display());
    }
    steps.sort_by(f64::total_cmp);
    Ok(steps[steps.len() / 2])
}

fn peak_gb(summary: &Path) -> Result<Option<f64>> {
    Ok(read_json(summary)?["peak_rss_bytes"].as_f64().map(|b| b / 1e9))
}

fn read_json(path: &Path) -> Result<Value> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

fn stdout_of(cmd: &mut Command) -> Result<String> {
    let shown = format!("{cmd:?}");
    println!("$ {shown}");
    let out = cmd.stderr(std::process::Stdio::inherit()).output().with_context(|| format!("running {shown}"))?;
    if !out.status.success() {
        bail!("{shown} exited with {}", out.status);
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

/// The floors of the issue that asked for this task, as ratios of the same run's numbers.
fn print_table(d: &Value) {
    let f = |k: &str| d[k].as_f64();
    let show = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.3}"));
    let matmul = f("matmul_gflops").unwrap_or(f64::NAN);
    let infer_limit = f("paper_infer_gflop").map(|g| g / matmul);
    let train_limit = f("paper_train_gflop_batch1").map(|g| g / matmul);
    match f("matmul_gflops_end") {
        Some(end) => println!("matmul {matmul:.1} GFLOP/s at the start, {end:.1} at the end (limits use the start)"),
        None => println!("matmul {matmul:.1} GFLOP/s"),
    }
    println!("{:<28} {:>10} {:>10} {:>10} {:>10}", "", "radfuse", "limit", "x limit", "torch");
    let row = |name: &str, ours: Option<f64>, limit: Option<f64>, torch: Option<f64>| {
        let ratio = ours.zip(limit).map(|(a, b)| a / b);
        println!("{name:<28} {:>10} {:>10} {:>10} {:>10}", show(ours), show(limit), show(ratio), show(torch));
    };
    row("inference s/frame", f("infer_s_per_frame"), infer_limit, f("torch_infer_s_per_frame"));
    row("train s/iter batch 1", f("train_s_per_iter_batch1"), train_limit, f("torch_train_s_per_iter_batch1"));
    row("train s/iter b1 recompute", f("train_s_per_iter_batch1_recompute"), train_limit, None);
    row("train s/iter batch 4", f("train_s_per_iter_batch4"), train_limit.map(|l| 4.0 * l), None);
    row("peak RSS GB batch 1", f("peak_rss_gb_batch1"), None, f("torch_peak_rss_gb_batch1"));
    row("peak RSS GB b1 recompute", f("peak_rss_gb_batch1_recompute"), None, None);
    row("peak RSS GB batch 4", f("peak_rss_gb_batch4"), None, None);
    row("tiny train s/iter", f("tiny_train_s_per_iter"), None, f("torch_tiny_train_s_per_iter"));
}
