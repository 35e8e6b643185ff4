//! `radfuse train`: trains a detector on a prepared dataset (the `trainer` crate), showing its
//! progress events as a progress bar and log lines, and writes RUN/summary.json.

use std::path::PathBuf;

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
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Print the resolved training config (preset, file and flags applied) as JSON and exit
    /// without training (--data and --out are then not needed).
    #[arg(long, conflicts_with = "resume")]
    pub print_config: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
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
    let bar = if args.quiet { ProgressBar::hidden() } else { ProgressBar::no_length() };
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} it  {per_sec}  ETA {eta}  {msg}")
            .expect("valid progress template"),
    );
    let summary = Trainer::new(job)?.run(&mut |event| show(&bar, event));
    bar.finish_and_clear();
    let summary = summary?;
    let text = serde_json::to_string_pretty(&summary)?;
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
