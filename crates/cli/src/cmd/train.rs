//! `radfuse train`: trains a detector on a prepared dataset (the `trainer` crate), showing its
//! progress events as a progress bar and log lines, and writes RUN/summary.json. With
//! `--gpus N` it is the data-parallel launcher: it starts itself N times, one rank per GPU
//! (`--rank`, NCCL), and waits for them.

use std::path::{Path, PathBuf};
use std::process::{Child, Command};

use anyhow::Context as _;
use indicatif::{ProgressBar, ProgressStyle};
use trainer::{Start, TrainConfig, TrainEvent, TrainJob, Trainer};

use crate::cmd::usage;

/// Train the fusion detector on a prepared dataset (`radfuse prepare`).
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Prepared dataset folder. Repeat it to train on several (e.g. a clean set and its foggy
    /// copy from `radfuse prepare` with `[fog] beta_range`): training draws from the train split
    /// of each; evaluation uses the first one's. All must share grid and class map.
    #[arg(long, required_unless_present = "print_config")]
    pub data: Vec<PathBuf>,
    /// Training config: the preset `paper` or `tiny`, or a TOML file (which may start from a
    /// preset with `preset = "tiny"`).
    /// (Default `tiny`; not with --resume, which continues with the run's saved config.)
    #[arg(long)]
    pub config: Option<String>,
    /// Run folder: checkpoints, metrics.jsonl, training.png, config.toml, summary.json.
    #[arg(long, required_unless_present = "print_config")]
    pub out: Option<PathBuf>,
    /// Training split: good_weather, good_and_bad_weather (both train sets), or any meta.json
    /// set name. Overrides the config's data.train_split.
    #[arg(long)]
    pub train_split: Option<String>,
    /// Total iterations. Overrides the config's run.iterations (on --resume: the new total).
    #[arg(long)]
    pub iterations: Option<usize>,
    /// Fusion mode override: radar_only, early, late, mid or lidar_only (the BEV branch alone, a
    /// diagnostic the paper does not report).
    #[arg(long)]
    pub fusion: Option<String>,
    /// Seed override.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Override one config value, `dotted.key=VALUE` (a TOML value), e.g. `--set
    /// backbone.block1.kernel=11 --set solver.steps=[1000]`; repeatable, applied after the other
    /// flags.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Continue the run in --out from its last checkpoint, exactly, with its saved config
    /// (--iterations may change its length; --config, --fusion, --seed, --train-split and --set
    /// are refused).
    #[arg(long, conflicts_with_all = ["config", "fusion", "seed", "train_split", "force", "set"])]
    pub resume: bool,
    /// Start a new run from a trained model's weights instead of the seeded initialisation
    /// (weights only: optimiser, schedule and iteration count start afresh), e.g. pretrain on
    /// synthetic data, then fine-tune on RADIATE (docs/TRAINING.md). A run folder (its best
    /// checkpoint, else its last; the weight average when it kept one), a checkpoint folder or a
    /// model.safetensors file. The config must build the same network.
    #[arg(long, value_name = "CHECKPOINT", conflicts_with = "resume")]
    pub init: Option<PathBuf>,
    /// Replace the run already in --out (its checkpoints, logs and charts are deleted).
    #[arg(long)]
    pub force: bool,
    /// Device: cpu or cuda:N.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Data-parallel training on GPUs 0..N (builds with the `cuda` feature): one process per
    /// GPU, NCCL gradient all-reduce, data.batch_size split evenly over the GPUs (it is the
    /// global batch), rank 0 writing the run folder. Replaces --device.
    #[arg(long, conflicts_with_all = ["print_config", "rank"])]
    pub gpus: Option<usize>,
    /// (Set by the --gpus launcher.) This process's data-parallel rank.
    #[arg(long, hide = true, requires_all = ["world_size", "nccl_id"])]
    pub rank: Option<usize>,
    /// (Set by the --gpus launcher.) The number of ranks.
    #[arg(long, hide = true)]
    pub world_size: Option<usize>,
    /// (Set by the --gpus launcher.) The file through which rank 0 hands out the NCCL id.
    #[arg(long, hide = true)]
    pub nccl_id: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Print the resolved training config (preset, file and flags applied) as JSON and exit
    /// without training (--data and --out are then not needed).
    #[arg(long, conflicts_with = "resume")]
    pub print_config: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if let Some(gpus) = args.gpus {
        return launch(gpus);
    }
    let start = if args.resume {
        Start::Resume { iterations: args.iterations }
    } else {
        let mut config = TrainConfig::from_name_or_path(args.config.as_deref().unwrap_or("tiny"))?;
        if let Some(split) = args.train_split {
            config.data.train_split = split;
        }
        if let Some(n) = args.iterations {
            config.run.iterations = n;
        }
        if let Some(seed) = args.seed {
            config.run.seed = seed;
        }
        if let Some(f) = &args.fusion {
            let Ok(fusion) = toml::Value::String(f.clone()).try_into() else {
                return usage!("--fusion {f:?}: expected radar_only, early, late, mid or lidar_only");
            };
            config.backbone.fusion = fusion;
        }
        if !args.set.is_empty() {
            config = config.with_overrides(&args.set)?;
        }
        config.validate()?;
        if args.print_config {
            println!("{}", serde_json::to_string_pretty(&config)?);
            return Ok(());
        }
        Start::New { config: Box::new(config), force: args.force, init: args.init }
    };
    let Some(out) = args.out else { return usage!("radfuse train needs --out") };
    let device = detector::parse_device(&args.device)?;
    let job = TrainJob { data: args.data, start, out: out.clone(), device };
    let trainer = match (args.rank, args.world_size, &args.nccl_id) {
        (Some(rank), Some(world_size), Some(id)) => data_parallel_rank(job, rank, world_size, id)?,
        _ => Trainer::new(job)?,
    };
    let lead = args.rank.unwrap_or(0) == 0;
    let bar = if args.quiet || !lead { ProgressBar::hidden() } else { ProgressBar::no_length() };
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} it  {per_sec}  ETA {eta}  {msg}")
            .expect("valid progress template"),
    );
    let summary = trainer.run(&mut |event| show(&bar, event));
    bar.finish_and_clear();
    let summary = summary?;
    if !lead {
        return Ok(());
    }
    let mut json = serde_json::to_value(&summary)?;
    json["peak_rss_bytes"] = serde_json::json!(detector::machine::peak_rss_bytes());
    let text = serde_json::to_string_pretty(&json)?;
    let summary_path = out.join("summary.json");
    radiate_io::atomic::write_atomic(&summary_path, text.as_bytes())
        .with_context(|| format!("writing {}", summary_path.display()))?;
    println!(
        "trained {} iterations ({} this run) in {:.1} s ({:.2} it/s), {} skipped steps; AP50 {}; checkpoint {}",
        summary.iterations,
        summary.iterations_this_run,
        summary.train_seconds,
        summary.iterations_per_second,
        summary.skipped_steps,
        summary.final_ap50.map_or("not evaluated".to_string(), |a| format!("{a:.4}")),
        summary.last_checkpoint.display()
    );
    Ok(())
}

/// A training event on the progress bar.
fn show(bar: &ProgressBar, event: TrainEvent<'_>) {
    match event {
        TrainEvent::Started { iteration, total } => {
            bar.set_length(total as u64);
            bar.set_position(iteration as u64);
            bar.reset_eta();
        }
        TrainEvent::Step { done, log } => {
            if let Some(l) = log {
                bar.set_message(format!(
                    "loss {:.3} (rpn {:.3}+{:.3} roi {:.3}+{:.3}) lr {:.4}",
                    l.loss, l.rpn_cls, l.rpn_reg, l.roi_cls, l.roi_reg, l.lr
                ));
            }
            bar.set_position(done as u64);
        }
        TrainEvent::Skipped { iteration, reason, frames } => {
            bar.println(format!("iteration {iteration}: step skipped: {reason} (frames {})", frames.join(", ")));
        }
        TrainEvent::Evaluated { done, ap50, ap, frames } => {
            bar.println(format!("iteration {done}: AP50 {ap50:.4} AP {ap:.4} on {frames} frames"));
        }
        TrainEvent::Checkpoint { .. } => {}
    }
}

/// One rank of a `--gpus` run: joins the NCCL group through the launcher's id file.
#[cfg(feature = "cuda")]
fn data_parallel_rank(job: TrainJob, rank: usize, world_size: usize, id: &Path) -> anyhow::Result<Trainer> {
    let sync = trainer::parallel::NcclSync::new(&job.device, rank, world_size, id)
        .with_context(|| format!("joining the NCCL group as rank {rank} of {world_size}"))?;
    Ok(Trainer::data_parallel(job, Box::new(sync))?)
}

#[cfg(not(feature = "cuda"))]
fn data_parallel_rank(_: TrainJob, _: usize, _: usize, _: &Path) -> anyhow::Result<Trainer> {
    usage!("--rank: data-parallel training needs a radfuse built with --features cuda (NCCL)")
}

/// `--gpus N`: starts this program once per GPU with the same arguments, `--device cuda:R`
/// and the rank flags, and waits for all; when one fails the others are stopped.
fn launch(gpus: usize) -> anyhow::Result<()> {
    if !cfg!(feature = "cuda") {
        return usage!("--gpus: data-parallel training needs a radfuse built with --features cuda (NCCL)");
    }
    if gpus == 0 {
        return usage!("--gpus 0: expected at least one GPU");
    }
    let exe = std::env::current_exe().context("finding the radfuse executable")?;
    let id = std::env::temp_dir().join(format!("radfuse-nccl-{}.id", std::process::id()));
    let _ = std::fs::remove_file(&id);
    let args = rank_args(std::env::args().skip(1));
    let mut children: Vec<(usize, Child)> = Vec::with_capacity(gpus);
    for rank in 0..gpus {
        let mut cmd = Command::new(&exe);
        cmd.args(&args)
            .args(["--device", &format!("cuda:{rank}"), "--rank", &rank.to_string()])
            .args(["--world-size", &gpus.to_string(), "--nccl-id"])
            .arg(&id);
        let child = cmd.spawn().with_context(|| format!("starting rank {rank}: {}", exe.display()))?;
        children.push((rank, child));
    }
    // Wait for every rank; the first failure stops the rest (a rank waiting in a collective
    // for a dead peer would otherwise wait forever).
    let mut failed: Option<String> = None;
    while !children.is_empty() {
        let mut k = 0;
        while k < children.len() {
            match children[k].1.try_wait().context("waiting for a rank")? {
                Some(status) => {
                    let (rank, _) = children.remove(k);
                    if !status.success() && failed.is_none() {
                        failed = Some(format!("rank {rank} exited with {status}"));
                        for (_, other) in &mut children {
                            let _ = other.kill();
                        }
                    }
                }
                None => k += 1,
            }
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    let _ = std::fs::remove_file(&id);
    match failed {
        Some(why) => anyhow::bail!("data-parallel training failed: {why} (its error is above)"),
        None => Ok(()),
    }
}

/// The launcher's arguments without `--gpus N` and `--device D` (in either `--flag value` or
/// `--flag=value` form), which each rank gets its own of.
fn rank_args(args: impl Iterator<Item = String>) -> Vec<String> {
    let mut out = Vec::new();
    let mut skip_value = false;
    for arg in args {
        if std::mem::take(&mut skip_value) {
            continue;
        }
        match arg.as_str() {
            "--gpus" | "--device" => skip_value = true,
            a if a.starts_with("--gpus=") || a.starts_with("--device=") => {}
            _ => out.push(arg),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    #[test]
    fn rank_args_drop_the_launcher_flags() {
        let args = ["train", "--gpus", "2", "--data", "d", "--device=cuda:0", "--out", "o", "--device", "cpu"];
        let got = super::rank_args(args.iter().map(|s| s.to_string()));
        assert_eq!(got, ["train", "--data", "d", "--out", "o"]);
    }
}
