//! Trains the tiny detector on synthetic RADIATE data from Rust code, the library way: generate
//! sequences (radiate-synth), prepare them (prepare), train (trainer) and report AP50 on the test
//! split. `cargo run --release -p trainer --example train_synthetic -- OUT_DIR [ITERATIONS]`
//! (a few minutes at the default 300 iterations on 2 cores).

use std::path::Path;

use radiate_synth::{LidarFiles, SynthConfig};
use trainer::{Start, TrainConfig, TrainEvent, TrainJob, TrainSummary, Trainer};

/// What to generate and how long to train.
pub struct Plan {
    /// Synthetic sequences (3 cover a training set of each kind and the test split).
    pub sequences: usize,
    /// Radar frames per sequence.
    pub frames: usize,
    /// Down-sampling of the prepared grid (1 = RADIATE's 1152x1152).
    pub downsample: u32,
    /// Training iterations.
    pub iterations: usize,
}

/// Generates, prepares and trains under `out`; returns the training summary.
pub fn run(out: &Path, plan: &Plan) -> Result<TrainSummary, Box<dyn std::error::Error>> {
    let radiate = out.join("radiate");
    let synth = SynthConfig {
        sequences: plan.sequences,
        frames: plan.frames,
        lidar_files: LidarFiles::Synced,
        ..SynthConfig::default()
    };
    radiate_synth::generate(&radiate, &synth)?;

    let prepared = out.join("prepared");
    let prep = prepare::PrepareConfig { downsample: plan.downsample, ..prepare::PrepareConfig::default() };
    let report = prepare::prepare(&radiate, &prepared, &prep, &prepare::PrepareOptions::default(), &|_| {})?;
    eprintln!("prepared {} frames in {} sequences", report.frames, report.sequences);

    let mut config = TrainConfig::tiny();
    config.run.iterations = plan.iterations;
    config.run.eval_period = 0;
    config.run.checkpoint_period = plan.iterations;
    let side = 1152 / plan.downsample as usize;
    if config.data.crop.is_some_and(|(w, h)| w > side || h > side) {
        // Train on whole frames when they are smaller than the preset's crop.
        config.data.crop = None;
    }
    let job = TrainJob {
        data: vec![prepared],
        start: Start::New { config: Box::new(config), force: false, init: None },
        out: out.join("run"),
        device: candle_core::Device::Cpu,
    };
    let summary = Trainer::new(job)?.run(&mut |event| match event {
        TrainEvent::Step { done, log: Some(l) } => eprintln!("iteration {done}: loss {:.3}", l.loss),
        TrainEvent::Evaluated { ap50, frames, .. } => eprintln!("AP50 {ap50:.3} on {frames} test frames"),
        _ => {}
    })?;
    Ok(summary)
}

#[allow(dead_code)] // The tests include this file as a module and call `run`.
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let out = args.next().ok_or("usage: train_synthetic OUT_DIR [ITERATIONS]")?;
    let iterations = args.next().map(|n| n.parse()).transpose()?.unwrap_or(300);
    let plan = Plan { sequences: 8, frames: 20, downsample: 1, iterations };
    let summary = run(Path::new(&out), &plan)?;
    println!(
        "{} iterations in {:.0} s; AP50 {}; checkpoint {}",
        summary.iterations,
        summary.train_seconds,
        summary.final_ap50.map_or("-".into(), |a| format!("{a:.3}")),
        summary.last_checkpoint.display()
    );
    Ok(())
}
