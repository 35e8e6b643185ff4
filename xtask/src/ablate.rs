//! `cargo xtask ablate`: the paper's experiments as one resumable study (docs/ABLATION.md).
//! Fusion modes (radar only, early, late, mid, and Lidar only) on both training sets, and the
//! depthwise kernel size, each cell over several seeds; every run is `radfuse train` then
//! `radfuse eval` on the test split, and the study writes `OUT/report.json`, `OUT/report.md`
//! and plots, with the paper's numbers (`xtask/ablate/paper.json`) beside its own.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use serde_json::{Value, json};

/// The five fusion modes, in the order the report lists them.
pub const MODES: [&str; 5] = ["radar_only", "early", "late", "mid", "lidar_only"];
/// The two training sets (docs/TRAINING.md, "Splits").
pub const TRAIN_SETS: [&str; 2] = ["good_weather", "good_and_bad_weather"];
/// The kernel study's fusion mode and training set.
const KERNEL_MODE: &str = "mid";
const KERNEL_SET: &str = "good_and_bad_weather";

/// What the study runs.
#[derive(Clone, Debug, PartialEq)]
struct Plan {
    /// `quick` or `default`.
    name: String,
    seeds: Vec<u64>,
    /// Training iterations per run.
    iterations: usize,
    kernels: Vec<usize>,
    /// Which studies: `fusion`, `kernel`.
    studies: Vec<String>,
    /// Synthetic data size (ignored with `--data`).
    sequences: usize,
    frames: usize,
    /// Base training config (a preset name or a file).
    config: String,
    /// A prepared set to use instead of the synthetic one.
    data: Option<PathBuf>,
    out: PathBuf,
    /// Runs side by side.
    jobs: usize,
    /// Start over when OUT holds a study with another plan.
    fresh: bool,
    /// Write the report from the runs already finished; run nothing.
    report_only: bool,
}

impl Plan {
    /// The part of the plan that decides the numbers: a study may resume only under the same.
    fn identity(&self) -> Value {
        json!({
            "iterations": self.iterations, "config": self.config, "sequences": self.sequences,
            "frames": self.frames, "data": self.data,
        })
    }
}

fn parse(args: &[String]) -> Result<Plan> {
    let root = crate::workspace_root();
    let base = root.join("xtask").join("ablate").join("base.toml").to_string_lossy().into_owned();
    let quick = args.iter().any(|a| a == "--quick");
    let mut p = Plan {
        name: "default".into(),
        seeds: vec![0, 1],
        iterations: 800,
        kernels: vec![3, 5, 7, 9, 11, 13, 15],
        studies: vec!["fusion".into(), "kernel".into()],
        sequences: 8,
        frames: 30,
        config: base,
        data: None,
        out: root.join("target").join("ablate"),
        jobs: 2,
        fresh: false,
        report_only: false,
    };
    if quick {
        // The 30-minute plan: one seed, shorter runs, five kernel sizes, fewer frames.
        p.name = "quick".into();
        p.seeds = vec![0];
        p.iterations = 300;
        p.kernels = vec![3, 5, 7, 9, 11];
        p.frames = 12;
    }
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let mut value = |name: &str| it.next().cloned().with_context(|| format!("ablate: {name} needs a value"));
        let number = |name: &str, v: String| -> Result<usize> {
            v.parse().with_context(|| format!("ablate: {name} {v:?}: expected a number"))
        };
        match a.as_str() {
            "--quick" => {}
            "--fresh" => p.fresh = true,
            "--report-only" => p.report_only = true,
            "--seeds" => p.seeds = (0..number("--seeds", value("--seeds")?)? as u64).collect(),
            "--iterations" => p.iterations = number("--iterations", value("--iterations")?)?,
            "--sequences" => p.sequences = number("--sequences", value("--sequences")?)?,
            "--frames" => p.frames = number("--frames", value("--frames")?)?,
            "--jobs" => p.jobs = number("--jobs", value("--jobs")?)?,
            "--config" => p.config = value("--config")?,
            "--data" => p.data = Some(PathBuf::from(value("--data")?)),
            "--out" => p.out = PathBuf::from(value("--out")?),
            "--kernels" => {
                p.kernels = value("--kernels")?
                    .split(',')
                    .map(|k| number("--kernels", k.trim().to_string()))
                    .collect::<Result<_>>()?
            }
            "--only" => {
                let v = value("--only")?;
                if v != "fusion" && v != "kernel" {
                    bail!("ablate: --only {v:?}: expected fusion or kernel");
                }
                p.studies = vec![v];
            }
            other => bail!(
                "ablate: unknown option {other:?} (--quick, --seeds N, --iterations N, --kernels 3,5,..., --only \
                 fusion|kernel, --config PRESET|FILE, --data PREPARED, --out DIR, --jobs N, --sequences N, --frames N, \
                 --fresh, --report-only)"
            ),
        }
    }
    if p.seeds.is_empty() || p.iterations == 0 || p.jobs == 0 || p.kernels.is_empty() {
        bail!("ablate: --seeds, --iterations, --jobs and --kernels must be at least 1");
    }
    if let Some(k) = p.kernels.iter().find(|k| *k % 2 == 0) {
        bail!("ablate: kernel {k}: depthwise kernels are odd");
    }
    Ok(p)
}

/// One training run of the study.
#[derive(Clone, Debug, PartialEq)]
struct Cell {
    study: &'static str,
    mode: &'static str,
    train_set: &'static str,
    /// `Some(k)`: the three depthwise kernels set to k (kernel study).
    kernel: Option<usize>,
    seed: u64,
}

impl Cell {
    fn id(&self) -> String {
        match self.kernel {
            Some(k) => format!("kernel-{k}-{}-{}-s{}", self.mode, self.train_set, self.seed),
            None => format!("fusion-{}-{}-s{}", self.mode, self.train_set, self.seed),
        }
    }
}

/// The cells of a plan, fusion study first.
fn cells(plan: &Plan) -> Vec<Cell> {
    let mut out = Vec::new();
    for &seed in &plan.seeds {
        if plan.studies.iter().any(|s| s == "fusion") {
            for mode in MODES {
                for train_set in TRAIN_SETS {
                    out.push(Cell { study: "fusion", mode, train_set, kernel: None, seed });
                }
            }
        }
        if plan.studies.iter().any(|s| s == "kernel") {
            for &k in &plan.kernels {
                out.push(Cell { study: "kernel", mode: KERNEL_MODE, train_set: KERNEL_SET, kernel: Some(k), seed });
            }
        }
    }
    out
}

/// Runs the study; everything it writes goes under `--out` (default `target/ablate/`).
pub fn run(args: &[String]) -> Result<()> {
    let plan = parse(args)?;
    let started = Instant::now();
    let bin = crate::build_radfuse()?;
    std::fs::create_dir_all(&plan.out).with_context(|| format!("creating {}", plan.out.display()))?;
    check_plan(&plan)?;
    let prepared = match &plan.data {
        Some(d) => d.clone(),
        None => synthetic_data(&bin, &plan)?,
    };
    let base = crate::resolved_config(&bin, &plan.config)?;
    let all = cells(&plan);
    println!(
        "ablate ({} plan): {} runs of {} iterations, {} side by side, into {}",
        plan.name,
        all.len(),
        plan.iterations,
        plan.jobs,
        plan.out.display()
    );
    let todo: Vec<(usize, Cell)> = all
        .iter()
        .cloned()
        .enumerate()
        .filter(|(_, c)| !plan.report_only || plan.out.join("runs").join(c.id()).join("eval/metrics.json").is_file())
        .rev()
        .collect();
    let not_run: Vec<String> = all.iter().map(Cell::id).filter(|id| !todo.iter().any(|(_, c)| &c.id() == id)).collect();
    let queue = Mutex::new(todo);
    let results: Mutex<BTreeMap<String, Value>> = Mutex::new(BTreeMap::new());
    let failures: Mutex<Vec<String>> = Mutex::new(Vec::new());
    std::thread::scope(|scope| {
        for _ in 0..plan.jobs.min(all.len()) {
            scope.spawn(|| {
                loop {
                    let next = queue.lock().expect("queue lock").pop();
                    let Some((k, cell)) = next else { break };
                    let t = Instant::now();
                    match run_cell(&bin, &plan, &prepared, &base, &cell) {
                        Ok(metrics) => {
                            println!(
                                "  [{:>3}/{}] {}: AP50 {:.4} ({:.0} s; {:.0} s in all)",
                                k + 1,
                                all.len(),
                                cell.id(),
                                metrics["ap50"].as_f64().unwrap_or(f64::NAN),
                                t.elapsed().as_secs_f64(),
                                started.elapsed().as_secs_f64()
                            );
                            results.lock().expect("results lock").insert(cell.id(), metrics);
                        }
                        Err(e) => {
                            eprintln!("  {}: failed: {e:#}", cell.id());
                            failures.lock().expect("failures lock").push(format!("{}: {e:#}", cell.id()));
                        }
                    }
                }
            });
        }
    });
    let results = results.into_inner().expect("results lock");
    let failures = failures.into_inner().expect("failures lock");
    let paper = crate::read_json(&crate::workspace_root().join("xtask").join("ablate").join("paper.json"))?;
    let mut report = aggregate(&all, &results, &paper);
    // Paths inside the workspace as relative ones, so a committed report reads the same anywhere.
    let root = crate::workspace_root();
    let shown = |p: &Path| p.strip_prefix(&root).unwrap_or(p).to_string_lossy().into_owned();
    report["plan"] = json!({
        "name": plan.name, "seeds": plan.seeds, "iterations": plan.iterations, "kernels": plan.kernels,
        "studies": plan.studies, "config": shown(Path::new(&plan.config)), "data": shown(&prepared), "synthetic": plan.data.is_none(),
        "sequences": plan.sequences, "frames": plan.frames, "jobs": plan.jobs, "kernel_study": {"mode": KERNEL_MODE, "train_set": KERNEL_SET},
    });
    report["failed"] = json!(failures);
    report["not_run"] = json!(not_run);
    let train_total: f64 = results.values().filter_map(|m| m["train_seconds"].as_f64()).sum();
    report["train_seconds_total"] = json!(train_total);
    report["runs_finished"] = json!(results.len());
    report["seconds"] = json!(started.elapsed().as_secs_f64());
    let path = plan.out.join("report.json");
    std::fs::write(&path, serde_json::to_vec_pretty(&report)?)
        .with_context(|| format!("writing {}", path.display()))?;
    let md = markdown(&report);
    std::fs::write(plan.out.join("report.md"), &md)?;
    plots(&bin, &plan.out, &report)?;
    println!("\n{md}");
    println!("report: {} ({:.0} s)", path.display(), started.elapsed().as_secs_f64());
    if !failures.is_empty() {
        bail!("{} of {} runs failed (listed in report.json; rerun to retry them)", failures.len(), all.len());
    }
    Ok(())
}

/// Refuses to mix two plans' runs in one folder: `OUT/plan.json` records the plan that decides
/// the numbers; another plan needs `--fresh` (which removes the old runs) or another `--out`.
fn check_plan(plan: &Plan) -> Result<()> {
    let path = plan.out.join("plan.json");
    let identity = plan.identity();
    if let Ok(old) = crate::read_json(&path)
        && old != identity
    {
        if !plan.fresh {
            bail!(
                "{} holds a study with another plan ({old}; this one is {identity}): pass --fresh to delete its runs \
                 and start over, or choose another --out",
                plan.out.display()
            );
        }
        let runs = plan.out.join("runs");
        if runs.exists() {
            std::fs::remove_dir_all(&runs).with_context(|| format!("removing {}", runs.display()))?;
        }
    }
    std::fs::write(&path, serde_json::to_vec_pretty(&identity)?).with_context(|| format!("writing {}", path.display()))
}

/// The synthetic benchmark (the demo's generator), prepared at full resolution as the demo is;
/// both steps are skipped when their output is already there.
fn synthetic_data(bin: &Path, plan: &Plan) -> Result<PathBuf> {
    let radiate = plan.out.join("radiate");
    let prepared = plan.out.join("prepared");
    let s = |p: &Path| p.to_string_lossy().into_owned();
    if !radiate.exists() {
        crate::radfuse(
            bin,
            &[
                "synth",
                "--out",
                &s(&radiate),
                "--sequences",
                &plan.sequences.to_string(),
                "--frames",
                &plan.frames.to_string(),
                "--synced-lidar-only",
            ],
        )?;
    }
    crate::radfuse(bin, &["prepare", "--radiate", &s(&radiate), "--out", &s(&prepared)])?;
    Ok(prepared)
}

/// The `--set` overrides of a cell: the run length, the LR steps (and weight averaging) scaled to
/// it, and the kernels.
fn overrides(plan: &Plan, base: &Value, cell: &Cell) -> Vec<String> {
    let mut sets = crate::scaled_schedule(base, plan.iterations);
    sets.extend(["run.eval_period=0".to_string(), "run.final_eval=false".to_string()]);
    let warmup = base["solver"]["warmup_iters"].as_u64().unwrap_or(0) as usize;
    if warmup >= plan.iterations {
        sets.push(format!("solver.warmup_iters={}", plan.iterations / 10));
    }
    if let Some(k) = cell.kernel {
        for block in ["block1", "block2", "pfs"] {
            sets.push(format!("backbone.{block}.kernel={k}"));
        }
    }
    sets
}

/// Trains and evaluates one cell, resuming whatever an earlier study left: a finished
/// evaluation is reused, a finished run only evaluated, a checkpointed run resumed.
fn run_cell(bin: &Path, plan: &Plan, prepared: &Path, base: &Value, cell: &Cell) -> Result<Value> {
    let dir = plan.out.join("runs").join(cell.id());
    let (run, eval, log) = (dir.join("run"), dir.join("eval"), dir.join("log.txt"));
    let metrics_path = eval.join("metrics.json");
    let with_time = |mut m: Value| {
        if let Ok(summary) = crate::read_json(&run.join("summary.json")) {
            m["train_seconds"] = summary["train_seconds"].clone();
        }
        m
    };
    if let Ok(m) = crate::read_json(&metrics_path) {
        return Ok(with_time(m));
    }
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let s = |p: &Path| p.to_string_lossy().into_owned();
    let (run_s, data_s) = (s(&run), s(prepared));
    // The runs side by side share the cores.
    let threads = crate::threads_per_run(plan.jobs);
    if !run.join("summary.json").exists() {
        if run.join("last.json").exists() {
            crate::radfuse_logged(
                bin,
                &["--threads", &threads, "train", "--data", &data_s, "--out", &run_s, "--resume", "--quiet"],
                &log,
            )?;
        } else {
            let seed = cell.seed.to_string();
            let mut args: Vec<String> = [
                "--threads",
                &threads,
                "train",
                "--data",
                &data_s,
                "--config",
                &plan.config,
                "--fusion",
                cell.mode,
                "--train-split",
                cell.train_set,
                "--seed",
                &seed,
                "--out",
                &run_s,
                "--quiet",
            ]
            .iter()
            .map(|a| a.to_string())
            .collect();
            for set in overrides(plan, base, cell) {
                args.push("--set".into());
                args.push(set);
            }
            if run.exists() {
                // Killed before its first checkpoint: its own files only are replaced.
                args.push("--force".into());
            }
            crate::radfuse_logged(bin, &args.iter().map(String::as_str).collect::<Vec<_>>(), &log)?;
        }
    }
    let mut args = vec!["--threads", &threads, "eval", "--data", &data_s, "--split", "test", "--checkpoint", &run_s];
    let eval_s = s(&eval);
    args.extend(["--out", &eval_s]);
    if eval.exists() {
        args.push("--force");
    }
    crate::radfuse_logged(bin, &args, &log)?;
    Ok(with_time(crate::read_json(&metrics_path)?))
}

/// Mean and sample standard deviation (0 for one value).
fn mean_std(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = if values.len() > 1 { values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0) } else { 0.0 };
    (mean, var.sqrt())
}

/// One cell's summary over its seeds: mean, spread, per seed, per weather.
fn summarise(cells: &[&Cell], results: &BTreeMap<String, Value>) -> Value {
    let runs: Vec<(u64, &Value)> = cells.iter().filter_map(|c| results.get(&c.id()).map(|m| (c.seed, m))).collect();
    let ap50: Vec<f64> = runs.iter().filter_map(|(_, m)| m["ap50"].as_f64()).collect();
    if ap50.is_empty() {
        return json!({"ap50_mean": null, "ap50_std": null, "seeds": [], "per_weather": {}});
    }
    let (mean, std) = mean_std(&ap50);
    let mut weathers: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for (_, m) in &runs {
        for (w, v) in m["per_weather"].as_object().into_iter().flatten() {
            if let Some(a) = v["ap50"].as_f64() {
                weathers.entry(w.clone()).or_default().push(a);
            }
        }
    }
    let per_weather: serde_json::Map<String, Value> = weathers
        .into_iter()
        .map(|(w, v)| {
            let (m, s) = mean_std(&v);
            (w, json!({"ap50_mean": m, "ap50_std": s}))
        })
        .collect();
    let seeds: Vec<Value> = runs
        .iter()
        .map(|(seed, m)| json!({"seed": seed, "ap50": m["ap50"], "train_seconds": m["train_seconds"]}))
        .collect();
    json!({"ap50_mean": mean, "ap50_std": std, "seeds": seeds, "per_weather": per_weather})
}

/// report.json: the cells' summaries, the paper's numbers (as fractions) and the claims.
fn aggregate(all: &[Cell], results: &BTreeMap<String, Value>, paper: &Value) -> Value {
    let mut fusion = serde_json::Map::new();
    for mode in MODES {
        let mut sets = serde_json::Map::new();
        for set in TRAIN_SETS {
            let cells: Vec<&Cell> =
                all.iter().filter(|c| c.study == "fusion" && c.mode == mode && c.train_set == set).collect();
            if cells.is_empty() {
                continue;
            }
            let mut s = summarise(&cells, results);
            s["paper"] = paper["fusion"][mode][set].as_f64().map_or(Value::Null, |p| json!(p / 100.0));
            sets.insert(set.into(), s);
        }
        if !sets.is_empty() {
            fusion.insert(mode.into(), Value::Object(sets));
        }
    }
    let mut kernel = serde_json::Map::new();
    let mut kernels: Vec<usize> = all.iter().filter_map(|c| c.kernel).collect();
    kernels.sort_unstable();
    kernels.dedup();
    for k in kernels {
        let cells: Vec<&Cell> = all.iter().filter(|c| c.kernel == Some(k)).collect();
        kernel.insert(k.to_string(), summarise(&cells, results));
    }
    let paper_fractions: serde_json::Map<String, Value> = MODES
        .iter()
        .filter_map(|m| {
            let sets = paper["fusion"][*m].as_object()?;
            let sets: serde_json::Map<String, Value> =
                sets.iter().filter_map(|(s, v)| Some((s.clone(), json!(v.as_f64()? / 100.0)))).collect();
            Some((m.to_string(), Value::Object(sets)))
        })
        .collect();
    let mut report = json!({
        "fusion": fusion,
        "kernel": kernel,
        "paper": {"fusion": paper_fractions, "kernel_best": paper["kernel_best"], "source": paper["source"],
                  "unit": "AP50 as a fraction (the paper's percent / 100)"},
    });
    report["claims"] = claims(&report);
    report
}

/// The paper's orderings, each marked reproduced or not (and whether every gap it needs is
/// larger than the seed spread of both cells), or not run.
fn claims(report: &Value) -> Value {
    let cell = |mode: &str, set: &str| -> Option<(f64, f64)> {
        let c = &report["fusion"][mode][set];
        Some((c["ap50_mean"].as_f64()?, c["ap50_std"].as_f64()?))
    };
    let order = |name: String, chain: &[&str], set: &str| -> Value {
        let values: Option<Vec<(f64, f64)>> = chain.iter().map(|m| cell(m, set)).collect();
        let Some(values) = values else { return json!({"claim": name, "train_set": set, "status": "not run"}) };
        let holds = values.windows(2).all(|w| w[0].0 < w[1].0);
        let separated = values.windows(2).all(|w| w[1].0 - w[0].0 > w[0].1.max(w[1].1));
        // One seed has no spread to compare against.
        let seeded = chain.iter().all(|m| report["fusion"][*m][set]["seeds"].as_array().is_some_and(|s| s.len() >= 2));
        let means: Vec<String> = values.iter().map(|v| format!("{:.4}", v.0)).collect();
        json!({
            "claim": name, "train_set": set,
            "status": if holds { "reproduced" } else { "not reproduced" },
            "beyond_seed_spread": if seeded { json!(holds && separated) } else { Value::Null },
            "means": means.join(" / "),
        })
    };
    let mut out = Vec::new();
    for set in TRAIN_SETS {
        out.push(order("early < late < mid".into(), &["early", "late", "mid"], set));
        out.push(order("radar only < mid".into(), &["radar_only", "mid"], set));
    }
    let kernels: Vec<(usize, f64)> = report["kernel"]
        .as_object()
        .into_iter()
        .flatten()
        .filter_map(|(k, v)| Some((k.parse().ok()?, v["ap50_mean"].as_f64()?)))
        .collect();
    let best = report["paper"]["kernel_best"].as_u64().unwrap_or(11) as usize;
    if kernels.iter().any(|(k, _)| *k == best) && kernels.len() > 1 {
        let (top, top_ap) = kernels.iter().copied().fold((0, f64::NEG_INFINITY), |a, b| if b.1 > a.1 { b } else { a });
        out.push(json!({
            "claim": format!("kernel {best} is the best size"), "train_set": KERNEL_SET,
            "status": if top == best { "reproduced" } else { "not reproduced" },
            "means": format!("best here: {top} ({top_ap:.4})"),
        }));
    } else {
        out.push(json!({"claim": format!("kernel {best} is the best size"), "status": "not run"}));
    }
    Value::Array(out)
}

/// `x` as a percentage with two decimals, or `-`.
fn pct(x: &Value) -> String {
    x.as_f64().map_or("-".into(), |v| format!("{:.2}", 100.0 * v))
}

/// report.md: the tables of report.json for a reader, AP50 in percent.
fn markdown(report: &Value) -> String {
    let plan = &report["plan"];
    let mut md = String::new();
    md.push_str("# Ablation report (`cargo xtask ablate`)\n\n");
    md.push_str(&format!(
        "Plan `{}`: {} iterations per run, seeds {}, config `{}`, data {} ({}). AP50 in percent on the test split, \
         mean ± sample standard deviation over the seeds; the paper's number (Tables III and IV, \
         docs/PAPER_RESULTS.md) beside it. {} runs, {:.0} s of training in all ({} side by side).\n\n",
        plan["name"].as_str().unwrap_or("?"),
        plan["iterations"],
        plan["seeds"],
        plan["config"].as_str().unwrap_or("?"),
        plan["data"].as_str().unwrap_or("?"),
        if plan["synthetic"].as_bool() == Some(true) { "synthetic benchmark" } else { "given prepared set" },
        report["runs_finished"],
        report["train_seconds_total"].as_f64().unwrap_or(0.0),
        plan["jobs"]
    ));
    let mut weathers: Vec<String> = report["fusion"]
        .as_object()
        .into_iter()
        .flatten()
        .flat_map(|(_, sets)| sets.as_object().into_iter().flatten())
        .flat_map(|(_, c)| c["per_weather"].as_object().into_iter().flatten().map(|(w, _)| w.clone()))
        .collect();
    weathers.sort();
    weathers.dedup();
    md.push_str("## Fusion modes\n\n| mode | train set | AP50 | paper |");
    for w in &weathers {
        md.push_str(&format!(" {w} |"));
    }
    md.push_str("\n|---|---|---|---|");
    md.push_str(&"---|".repeat(weathers.len()));
    md.push('\n');
    for mode in MODES {
        for set in TRAIN_SETS {
            let c = &report["fusion"][mode][set];
            if c.is_null() {
                continue;
            }
            md.push_str(&format!(
                "| {mode} | {set} | {} ± {} | {} |",
                pct(&c["ap50_mean"]),
                pct(&c["ap50_std"]),
                pct(&c["paper"])
            ));
            for w in &weathers {
                md.push_str(&format!(" {} |", pct(&c["per_weather"][w]["ap50_mean"])));
            }
            md.push('\n');
        }
    }
    if let Some(kernel) = report["kernel"].as_object().filter(|k| !k.is_empty()) {
        md.push_str(&format!(
            "\n## Depthwise kernel size ({} fusion, {}; blocks I, II and the PFS together)\n\n| kernel | AP50 | per seed |\n|---|---|---|\n",
            KERNEL_MODE, KERNEL_SET
        ));
        let mut rows: Vec<(usize, &Value)> = kernel.iter().filter_map(|(k, v)| Some((k.parse().ok()?, v))).collect();
        rows.sort_by_key(|r| r.0);
        for (k, c) in rows {
            let seeds: Vec<String> = c["seeds"].as_array().into_iter().flatten().map(|s| pct(&s["ap50"])).collect();
            md.push_str(&format!(
                "| {k} | {} ± {} | {} |\n",
                pct(&c["ap50_mean"]),
                pct(&c["ap50_std"]),
                seeds.join(", ")
            ));
        }
    }
    md.push_str(
        "\n## The paper's claims\n\n| claim | train set | here | beyond seed spread | means |\n|---|---|---|---|---|\n",
    );
    for c in report["claims"].as_array().into_iter().flatten() {
        md.push_str(&format!(
            "| {} | {} | {} | {} | {} |\n",
            c["claim"].as_str().unwrap_or(""),
            c["train_set"].as_str().unwrap_or("-"),
            c["status"].as_str().unwrap_or(""),
            c["beyond_seed_spread"].as_bool().map_or("-", |b| if b { "yes" } else { "no" }),
            c["means"].as_str().unwrap_or("-")
        ));
    }
    if let Some(n) = report["not_run"].as_array().filter(|n| !n.is_empty()) {
        md.push_str(&format!(
            "\n{} runs of the plan were not run yet (report.json `not_run`; `--report-only` wrote this report from the \
             finished ones); their cells average the seeds that did run.\n",
            n.len()
        ));
    }
    if let Some(f) = report["failed"].as_array().filter(|f| !f.is_empty()) {
        md.push_str(&format!("\n{} runs failed (report.json `failed`); rerun the study to retry them.\n", f.len()));
    }
    md
}

/// `OUT/fusion.png` and `OUT/kernel.png`, drawn by `radfuse chart`.
fn plots(bin: &Path, out: &Path, report: &Value) -> Result<()> {
    let palette = [[31, 119, 180], [214, 39, 40], [44, 160, 44], [255, 127, 14]];
    let dots = |values: Vec<Option<(f64, f64)>>| -> Value {
        // A point alone between breaks is drawn as a dot.
        let mut pts = Vec::new();
        for v in values.into_iter().flatten() {
            pts.push(json!([v.0, v.1]));
            pts.push(Value::Null);
        }
        Value::Array(pts)
    };
    let mut series = Vec::new();
    for (k, set) in TRAIN_SETS.iter().enumerate() {
        let ours = MODES
            .iter()
            .enumerate()
            .map(|(x, m)| report["fusion"][*m][*set]["ap50_mean"].as_f64().map(|v| (x as f64, 100.0 * v)))
            .collect();
        let short = if *set == "good_weather" { "good" } else { "good+bad" };
        series.push(json!({"label": format!("ours, {short}"), "points": dots(ours), "color": palette[k]}));
        let theirs = MODES
            .iter()
            .enumerate()
            .map(|(x, m)| report["paper"]["fusion"][*m][*set].as_f64().map(|v| (x as f64 + 0.15, 100.0 * v)))
            .collect();
        series.push(json!({"label": format!("paper, {short}"), "points": dots(theirs), "color": palette[k + 2]}));
    }
    let fusion = json!({
        "title": "AP50 by fusion mode (test split)", "x_label": "fusion mode", "y_label": "AP50 (%)",
        "x_range": [-0.5, 4.7], "y_range": [0.0, 100.0], "x_names": MODES, "series": series,
    });
    let mut kernel_series = Vec::new();
    let rows: Vec<(f64, &Value)> = report["kernel"]
        .as_object()
        .into_iter()
        .flatten()
        .filter_map(|(k, v)| Some((k.parse::<f64>().ok()?, v)))
        .collect();
    let mut mean: Vec<(f64, f64)> =
        rows.iter().filter_map(|(k, v)| Some((*k, 100.0 * v["ap50_mean"].as_f64()?))).collect();
    mean.sort_by(|a, b| a.0.total_cmp(&b.0));
    let top = mean.iter().map(|p| p.1).fold(1.0f64, f64::max);
    kernel_series.push(json!({"label": "mean", "points": mean.iter().map(|p| json!([p.0, p.1])).collect::<Vec<_>>(), "color": palette[0]}));
    let seeds: Vec<Option<(f64, f64)>> = rows
        .iter()
        .flat_map(|(k, v)| {
            v["seeds"].as_array().into_iter().flatten().map(move |s| s["ap50"].as_f64().map(|a| (*k, 100.0 * a)))
        })
        .collect();
    kernel_series.push(json!({"label": "one seed", "points": dots(seeds), "color": palette[1]}));
    let kernel = json!({
        "title": "AP50 by depthwise kernel size (mid fusion)", "x_label": "kernel", "y_label": "AP50 (%)",
        "y_range": [0.0, (top * 1.15).min(100.0)], "series": kernel_series,
    });
    for (name, spec) in [("fusion", fusion), ("kernel", kernel)] {
        let spec_path = out.join(format!("{name}-chart.json"));
        std::fs::write(&spec_path, serde_json::to_vec_pretty(&spec)?)?;
        let png = out.join(format!("{name}.png"));
        crate::radfuse(
            bin,
            &["chart", "--spec", &spec_path.to_string_lossy(), "--out", &png.to_string_lossy(), "--force"],
        )?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan(args: &[&str]) -> Plan {
        parse(&args.iter().map(|a| a.to_string()).collect::<Vec<_>>()).unwrap()
    }

    #[test]
    fn plans_cover_five_modes_two_sets_and_the_kernels() {
        let quick = plan(&["--quick"]);
        let c = cells(&quick);
        assert_eq!(c.len(), 5 * 2 + 5);
        assert!(quick.kernels.len() >= 5 && quick.kernels.contains(&11));
        let full = plan(&["--seeds", "3", "--only", "kernel"]);
        assert_eq!(cells(&full).len(), 3 * 7);
        let ids: std::collections::BTreeSet<String> = cells(&plan(&[])).iter().map(Cell::id).collect();
        assert_eq!(ids.len(), cells(&plan(&[])).len(), "cell ids are unique");
        for bad in [&["--kernels", "4"][..], &["--seeds", "0"], &["--only", "x"], &["--bogus"]] {
            assert!(parse(&bad.iter().map(|a| a.to_string()).collect::<Vec<_>>()).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn overrides_scale_the_schedule_and_set_all_three_kernels() {
        let p = plan(&["--iterations", "300"]);
        let base = json!({"run": {"iterations": 1500}, "solver": {"steps": [1200], "warmup_iters": 100}});
        let cell = Cell { study: "kernel", mode: "mid", train_set: "good_weather", kernel: Some(9), seed: 1 };
        let sets = overrides(&p, &base, &cell);
        assert!(sets.contains(&"run.iterations=300".to_string()));
        assert!(sets.contains(&"solver.steps=[240]".to_string()), "{sets:?}");
        for block in ["block1", "block2", "pfs"] {
            assert!(sets.contains(&format!("backbone.{block}.kernel=9")));
        }
        let short = plan(&["--iterations", "50"]);
        assert!(overrides(&short, &base, &cell).contains(&"solver.warmup_iters=5".to_string()));
    }

    #[test]
    fn aggregation_gives_mean_spread_paper_and_claims() {
        let p = plan(&["--seeds", "2"]);
        let all = cells(&p);
        let mut results = BTreeMap::new();
        let ap = |mode: &str| match mode {
            "early" => 0.30,
            "late" => 0.40,
            "mid" => 0.50,
            "radar_only" => 0.55,
            _ => 0.10,
        };
        for c in &all {
            let v = match c.kernel {
                Some(k) => 0.4 - 0.01 * (k as f64 - 7.0).abs(),
                None => ap(c.mode) + 0.02 * c.seed as f64,
            };
            results.insert(c.id(), json!({"ap50": v, "per_weather": {"fog": {"ap50": v / 2.0}}}));
        }
        let paper = crate::read_json(&crate::workspace_root().join("xtask/ablate/paper.json")).unwrap();
        let r = aggregate(&all, &results, &paper);
        let mid = &r["fusion"]["mid"]["good_weather"];
        assert!((mid["ap50_mean"].as_f64().unwrap() - 0.51).abs() < 1e-12);
        assert!((mid["ap50_std"].as_f64().unwrap() - 0.02f64.hypot(0.0) / 2f64.sqrt()).abs() < 1e-12);
        assert_eq!(mid["seeds"].as_array().unwrap().len(), 2);
        assert!((mid["paper"].as_f64().unwrap() - 0.6714).abs() < 1e-12);
        assert!((mid["per_weather"]["fog"]["ap50_mean"].as_f64().unwrap() - 0.255).abs() < 1e-12);
        assert!(r["fusion"]["lidar_only"]["good_weather"]["paper"].is_null());
        assert!(r["kernel"]["11"]["ap50_mean"].is_number());
        let claims = r["claims"].as_array().unwrap();
        let status = |name: &str| -> Vec<&str> {
            claims.iter().filter(|c| c["claim"] == name).map(|c| c["status"].as_str().unwrap()).collect()
        };
        assert_eq!(status("early < late < mid"), ["reproduced", "reproduced"]);
        assert_eq!(status("radar only < mid"), ["not reproduced", "not reproduced"]);
        assert_eq!(status("kernel 11 is the best size"), ["not reproduced"]);
        let md = markdown(&r);
        assert!(md.contains("| mid | good_weather | 51.00 ± 1.41 | 67.14 |"), "{md}");
        // A missing run leaves its cell empty, not wrong.
        let mut partial = results.clone();
        partial.retain(|k, _| !k.starts_with("fusion-early"));
        let r = aggregate(&all, &partial, &paper);
        assert!(r["fusion"]["early"]["good_weather"]["ap50_mean"].is_null());
        assert_eq!(r["claims"][0]["status"], "not run");
    }
}
