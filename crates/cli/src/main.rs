//! `radfuse`: the command-line front end of the radar-Lidar fusion detector.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// One module per subcommand.
mod cmd;

/// mimalloc instead of glibc's malloc. Candle allocates a fresh buffer for every tensor an op
/// produces; glibc maps each large one with mmap and unmaps it on free, so every op of the paper
/// network faults its output's pages in again (31% of a paper evaluation's CPU time went to the
/// kernel zeroing pages). mimalloc reuses freed memory; [`tune_allocator`] makes it keep it.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// mimalloc's `mi_option_purge_delay` (index 15 of `mi_option_t` in mimalloc.h, v2 and v3):
/// milliseconds before freed memory is returned to the OS (v3's default 1000; -1 never).
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// Freed memory is kept for reuse instead of returned to the OS, so that a training step reuses
/// the buffers of the step before. Measured on `paper` at batch 1 (2 cores, two runs each,
/// docs/BENCHMARKS.md): a step takes 17.1-17.3 s against 19.8-21.3 s with mimalloc's 1 s delay;
/// the cost is that RSS stays at its peak (7.27 GB against 6.65 GB). Evaluation is unchanged
/// (16-17.5 s for 3 frames either way, 28-30 s with glibc). Transparent huge pages
/// (`allow_large_os_pages`) measured no faster and once stalled in compaction (8 s of system
/// time). `MIMALLOC_PURGE_DELAY` in the environment takes precedence.
fn tune_allocator() {
    if std::env::var_os("MIMALLOC_PURGE_DELAY").is_none() {
        // SAFETY: called at the start of `main`, before any other thread exists (the function
        // is not thread-safe); the option index is that of the vendored mimalloc.
        unsafe { libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1) }
    }
}

/// Radar-Lidar fusion object detection on RADIATE (Munir et al.), from raw sequences to COCO AP.
#[derive(Parser)]
#[command(name = "radfuse", version, about, long_about = None, propagate_version = true)]
struct Cli {
    /// Threads for gemm and radfuse's parallel kernels (default: one per core). Jobs that share
    /// a machine run better with a share each, since idle workers spin against the other job:
    /// `cargo xtask demo` trains its two modes side by side with `--threads 1` each on 2 cores
    /// (radar only 13% and mid fusion 6% faster than both on every core, docs/BENCHMARKS.md,
    /// session 27). Results do not depend on it.
    #[arg(long, global = true, value_name = "N", value_parser = clap::value_parser!(u16).range(1..))]
    threads: Option<u16>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    // Subcommands are added here, one variant per module of `cmd`, in pipeline order.
    /// Generate synthetic RADIATE sequences (the embedded default dataset).
    Synth(cmd::synth::Args),
    /// Compare synthetic with real RADIATE sequences on named radar and Lidar statistics.
    SynthReport(cmd::synth_report::Args),
    /// Summarise a RADIATE sequence frame by frame (sync, Lidar points, objects); --json for JSON.
    Inspect(cmd::inspect::Args),
    /// Draw a radar frame with its synced Lidar points and annotated boxes as PNG.
    Render(cmd::render::Args),
    /// Rasterise a Lidar CSV into a bird's-eye-view PNG on the radar grid.
    Bev(cmd::bev::Args),
    /// Prepare RADIATE sequences as a memory-mappable training dataset.
    Prepare(cmd::prepare::Args),
    /// Train the fusion detector on a prepared dataset.
    Train(cmd::train::Args),
    /// COCO evaluation (pycocotools / detectron2 RotatedCOCOeval rules) of detections against ground truth.
    Eval(cmd::eval::Args),
    /// Detect objects in a raw RADIATE sequence with a trained model.
    Detect(cmd::detect::Args),
    /// Convert RADIATE annotations to COCO (rotated or axis-aligned), DOTA or mmrotate le90 ground truth.
    Convert(cmd::convert::Args),
    /// Print the backbone's blocks with parameters, output shapes and FLOPs (--json for JSON).
    Model(cmd::model::Args),
    /// Diagnose a trained model: attention gates on and off objects, anchor coverage, recall by size.
    Analyze(cmd::analyze::Args),
    /// Draw a line chart described in JSON (render::Chart) as PNG.
    Chart(cmd::chart::Args),
}

fn main() -> ExitCode {
    // Candle 0.11.1 runs element-wise ops on a barrier pool whose caller spin-waits for its
    // workers; when those share cores with gemm, our rayon kernels or the data loader, the spin
    // dominates (measured: 0.21 -> 0.96 training it/s on 2 cores, docs/BENCHMARKS.md). One
    // element-wise thread avoids it; gemm and our kernels still use every rayon thread.
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        // SAFETY: first statement of main, before any other thread exists.
        unsafe { std::env::set_var("CANDLE_NUM_THREADS", "1") };
    }
    tune_allocator();
    let cli = Cli::parse();
    if let Some(n) = cli.threads {
        // Candle's gemm reads RAYON_NUM_THREADS at every product, rayon when its global pool
        // starts (on first use, after this).
        // SAFETY: argument parsing started no thread; this is still the only one.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", n.to_string()) };
    }
    let result: anyhow::Result<()> = match cli.command {
        Command::Synth(args) => cmd::synth::run(args),
        Command::SynthReport(args) => cmd::synth_report::run(args),
        Command::Inspect(args) => cmd::inspect::run(args),
        Command::Render(args) => cmd::render::run(args),
        Command::Bev(args) => cmd::bev::run(args),
        Command::Prepare(args) => cmd::prepare::run(args),
        Command::Train(args) => cmd::train::run(args),
        Command::Detect(args) => cmd::detect::run(args),
        Command::Eval(args) => cmd::eval::run(args),
        Command::Model(args) => cmd::model::run(args),
        Command::Analyze(args) => cmd::analyze::run(args),
        Command::Chart(args) => cmd::chart::run(args),
        Command::Convert(args) => cmd::convert::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err}");
            for cause in err.chain().skip(1) {
                eprintln!("  caused by: {cause}");
            }
            ExitCode::from(cmd::exit_code(&err))
        }
    }
}
