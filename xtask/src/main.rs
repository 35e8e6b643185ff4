//! Project automation: `cargo xtask prepare | train | demo | ablate | bench`, and the CUDA tasks
//! `cuda-setup | cuda-check | cuda-emulate | gpu-check | gpu-dry-run` (docs/GPU.md). Thin by
//! design: it builds the release `radfuse` binary and drives it, so heavy work never runs in a
//! debug build.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail};

/// `cargo xtask ablate`: the paper's experiments as one resumable study.
mod ablate;
/// `cargo xtask bench`: whole-pipeline speed numbers from the release binary.
mod bench;
/// `cargo xtask bench paper`: the paper network at the paper's scale, against its FLOP limits
/// and PyTorch.
mod bench_paper;
/// `cargo xtask demo`: the README's main job on the embedded default dataset.
mod demo;
/// The CUDA tasks: toolchain setup, the CUDA build check, the kernel emulation, the GPU pack.
mod gpu;
/// `cargo xtask prepare`: RADIATE (or the synthetic default dataset) to a prepared dataset.
mod prepare;
/// The tidy checks (tests only): module docs, citations of files.
#[cfg(test)]
mod tidy;
/// `cargo xtask train`: train on the prepared dataset.
mod train;

const USAGE: &str = "usage: cargo xtask <task> [options]

tasks:
  demo       the main job on the embedded synthetic dataset (writes target/demo/)
  prepare    prepare RADIATE (default: the synthetic dataset) into target/prepared/
  train      train (default tiny) on target/prepared/ into target/train/run/
  ablate     the paper's experiments (fusion modes, training sets, kernel sizes) into
             target/ablate/report.{md,json} (--quick: the 30-minute plan; docs/ABLATION.md)
  bench      whole-pipeline speed numbers into target/bench/bench.json
  bench paper  the paper network at full scale: FLOP limits, inference, training at batch 1
             and 4, peak RSS, the tiny step; PyTorch beside it with --torch-python PATH
             (target/bench/paper.json; docs/BENCHMARKS.md)

CUDA (docs/GPU.md; no GPU needed):
  cuda-setup     install the CUDA 13.0 build toolchain from PyPI into .cuda/
  cuda-check     build everything with --features cuda (fails loudly), then cuda-emulate
  cuda-emulate   run the CUDA kernels on the CPU (emulated) against direct references
  gpu-check      CUDA build + pack binaries and a synthetic set into target/gpu-check/ (<= 64 MiB)
  gpu-dry-run    run target/gpu-check/gpu_check.py here in its CPU mode
";

fn main() -> Result<()> {
    let mut args = std::env::args().skip(1);
    let task = args.next();
    let rest: Vec<String> = args.collect();
    match task.as_deref() {
        Some("demo") => demo::run(&rest),
        Some("prepare") => prepare::run(&rest),
        Some("train") => train::run(&rest),
        Some("ablate") => ablate::run(&rest),
        Some("bench") if rest.first().map(String::as_str) == Some("paper") => bench_paper::run(&rest[1..]),
        Some("bench") => bench::run(&rest),
        Some("cuda-setup") => gpu::setup(&rest),
        Some("cuda-check") => gpu::check(&rest),
        Some("cuda-emulate") => gpu::emulate(&rest),
        Some("gpu-check") => gpu::pack(&rest),
        Some("gpu-dry-run") => gpu::dry_run(&rest),
        Some("-h" | "--help") | None => {
            print!("{USAGE}");
            Ok(())
        }
        Some(other) => bail!("unknown task {other:?}\n\n{USAGE}"),
    }
}

/// The workspace root (the folder above xtask/).
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("xtask lives one folder below the workspace root")
        .to_path_buf()
}

/// Builds `radfuse` in release mode and returns the binary's path.
pub fn build_radfuse() -> Result<PathBuf> {
    let root = workspace_root();
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut build = Command::new(cargo);
    build.current_dir(&root).args(["build", "--release", "--package", "cli", "--bin", "radfuse"]);
    if std::env::var_os("RADFUSE_CUDA").is_some() {
        build.args(["--features", "cuda"]);
    }
    run_checked(&mut build).context("building the release radfuse binary")?;
    let target = std::env::var_os("CARGO_TARGET_DIR").map(PathBuf::from).unwrap_or_else(|| root.join("target"));
    Ok(target.join("release").join("radfuse"))
}

/// Runs `radfuse` with `args`, failing when it exits non-zero.
pub fn radfuse(bin: &Path, args: &[&str]) -> Result<()> {
    println!("$ radfuse {}", args.join(" "));
    run_checked(Command::new(bin).args(args)).with_context(|| format!("radfuse {}", args.join(" ")))
}

/// Runs `radfuse` with `args`, its standard output and error appended to `log`, failing (with
/// the log's path) when it exits non-zero.
pub fn radfuse_logged(bin: &Path, args: &[&str], log: &Path) -> Result<()> {
    use std::io::Write as _;
    let mut file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .with_context(|| format!("opening {}", log.display()))?;
    writeln!(file, "$ radfuse {}", args.join(" "))?;
    let err = file.try_clone()?;
    run_checked(Command::new(bin).args(args).stdout(file).stderr(err))
        .with_context(|| format!("radfuse {} (output in {})", args.join(" "), log.display()))
}

/// `radfuse --threads` for each of `runs` side-by-side runs: an equal share of the cores, at
/// least one. On every core, each run's idle rayon workers spin against the others
/// (docs/BENCHMARKS.md, session 27); no result depends on the count.
pub fn threads_per_run(runs: usize) -> String {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    (cores / runs.max(1)).max(1).to_string()
}

/// Runs `radfuse` with `args` and returns its standard output.
pub fn radfuse_output(bin: &Path, args: &[&str]) -> Result<String> {
    println!("$ radfuse {}", args.join(" "));
    let out = Command::new(bin)
        .args(args)
        .stderr(std::process::Stdio::inherit())
        .output()
        .with_context(|| format!("starting {}", bin.display()))?;
    if !out.status.success() {
        bail!("radfuse {} exited with {}", args.join(" "), out.status);
    }
    String::from_utf8(out.stdout).context("radfuse printed non-UTF-8 output")
}

pub fn run_checked(cmd: &mut Command) -> Result<()> {
    let status = cmd.status().with_context(|| format!("starting {:?}", cmd.get_program()))?;
    if !status.success() {
        bail!("{:?} exited with {status}", cmd.get_program());
    }
    Ok(())
}

/// Reads a JSON file.
pub fn read_json(path: &Path) -> Result<serde_json::Value> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))
}

/// A training config resolved by `radfuse train --print-config` (a preset or a TOML file).
pub fn resolved_config(bin: &Path, config: &str) -> Result<serde_json::Value> {
    let text = radfuse_output(bin, &["train", "--config", config, "--print-config"])?;
    serde_json::from_str(&text).context("radfuse train --print-config printed no JSON")
}

/// `--set` overrides that run the resolved training config `base` (`radfuse train
/// --print-config`) for `iterations` instead: the run length, and the LR steps and the start of
/// weight averaging (`run.average_from`, when set) moved to the same fraction of the run.
pub fn scaled_schedule(base: &serde_json::Value, iterations: usize) -> Vec<String> {
    let base_iterations = base["run"]["iterations"].as_u64().unwrap_or(1).max(1) as f64;
    let scale = |at: f64| ((at * iterations as f64 / base_iterations).round() as usize).clamp(1, iterations);
    let steps: Vec<String> = base["solver"]["steps"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(serde_json::Value::as_f64)
        .map(|s| scale(s).to_string())
        .collect();
    let mut sets = vec![format!("run.iterations={iterations}"), format!("solver.steps=[{}]", steps.join(", "))];
    if let Some(from) = base["run"]["average_from"].as_f64() {
        sets.push(format!("run.average_from={}", scale(from)));
    }
    sets
}

#[cfg(test)]
mod tests {
    #[test]
    fn scaled_schedule_keeps_the_fractions() {
        let base = serde_json::json!({"run": {"iterations": 2800, "average_from": 2380}, "solver": {"steps": [2380]}});
        let sets = super::scaled_schedule(&base, 5600);
        assert_eq!(sets, ["run.iterations=5600", "solver.steps=[4760]", "run.average_from=4760"]);
        let none = serde_json::json!({"run": {"iterations": 1500, "average_from": null}, "solver": {"steps": [1200]}});
        assert_eq!(super::scaled_schedule(&none, 300), ["run.iterations=300", "solver.steps=[240]"]);
    }
}
